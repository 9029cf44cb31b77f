# Set-up and entry points. `make demo` and `make test` each prepare a fresh machine first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test lint bench clean sysdeps

setup: sysdeps $(STAMP)

# Open3D's wheels link libusb-1.0.so.0; it is the one system library a fresh machine lacks.
sysdeps:
	@if ! /sbin/ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = "0" ]; then \
	    echo "installing the Debian package libusb-1.0-0 (Open3D needs it)"; \
	    (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || \
	     (apt-get update -qq && apt-get install -y -qq libusb-1.0-0 >/dev/null)) || exit 1; \
	  else \
	    echo "Open3D needs libusb-1.0.so.0: install it with 'sudo apt-get install libusb-1.0-0' and run make again" >&2; \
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

test: setup lint
	OMP_WAIT_POLICY=PASSIVE $(BIN)/python -m pytest -q tests

bench: setup
	$(BIN)/graspsearch bench table1
	$(BIN)/graspsearch bench search

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
