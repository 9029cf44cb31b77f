# Set-up and entry points. `make demo` and `make test` each prepare a fresh machine first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test lint bench clean sysdeps

# The project's bytecode is compiled here: where PYTHONDONTWRITEBYTECODE is set, Python never writes it
# on import, and each command would compile the modules it loads anew (about 60 ms of a CLI run).
setup: sysdeps $(STAMP)
	$(BIN)/python -m compileall -q graspsearch client service >/dev/null

# System packages: Open3D's wheels link libusb-1.0.so.0 (the one library a fresh machine lacks);
# deploy/make-dev-certs and its tests need openssl.
sysdeps:
	@missing=""; \
	/sbin/ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || missing="$$missing libusb-1.0-0"; \
	command -v openssl >/dev/null 2>&1 || missing="$$missing openssl"; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = "0" ]; then \
	    echo "installing the Debian packages:$$missing"; \
	    (apt-get install -y -qq $$missing >/dev/null 2>&1 || \
	     (apt-get update -qq && apt-get install -y -qq $$missing >/dev/null)) || exit 1; \
	  else \
	    echo "missing system packages:$$missing; install them with 'sudo apt-get install$$missing' and run make again" >&2; \
	    exit 1; \
	  fi; \
	fi

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: setup
	$(BIN)/graspsearch demo

lint: setup
	$(BIN)/ruff check graspsearch client service tests

# The suite runs in TEST_JOBS processes, a test file per process (its module fixtures are built once);
# each test's own servers and workers stay on 127.0.0.1 with their own free ports.
TEST_JOBS ?= 2
test: setup lint
	OMP_WAIT_POLICY=PASSIVE $(BIN)/python -m pytest -q tests -n $(TEST_JOBS) --dist loadfile

# Every benchmark, each printing its numbers and writing them to out/bench-*.json. A benchmark whose
# printed checks or goals do not all hold exits 1: the others still run, and `make bench` fails at the end
# naming them.
BENCH_ENV := OMP_WAIT_POLICY=PASSIVE OPENBLAS_NUM_THREADS=1
bench: setup
	mkdir -p out
	@failed=""; \
	run() { echo "graspsearch bench $$*"; $(BENCH_ENV) $(BIN)/graspsearch bench "$$@" || failed="$$failed $$1"; }; \
	run table1 --json out/bench-table1.json; \
	run search --json out/bench-search.json; \
	run scene --heaps 20 --json out/bench-scene.json; \
	run grasps --heaps 20 --json out/bench-grasps.json; \
	run parts --json out/bench-parts.json; \
	run heaps --heaps 30 --json out/bench-heaps.json; \
	run calibrate --json out/bench-calibrate.json; \
	run service --json out/bench-service.json; \
	run cell --json out/bench-cell.json; \
	run hostile --json out/bench-hostile.json; \
	if [ -n "$$failed" ]; then echo "benchmarks whose checks or goals do not all hold:$$failed"; exit 1; fi

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
