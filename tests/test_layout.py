"""The layout the project keeps: the algorithm library knows no wire or service, service/ holds only the
runtime, every benchmark lives in graspsearch/bench, one table of commands, one ``free_port``.

Read from the source with ``ast`` (imports inside functions count too), so a lazy import cannot hide.
"""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

from graspsearch import cli

ROOT = Path(__file__).resolve().parents[1]
#: top-level packages the algorithm library must not import
FORBIDDEN = {"zenoh", "msgpack", "client", "service"}


def _imports(path: Path) -> set[str]:
    """Every absolute module name imported anywhere in ``path`` (``import a.b``, ``from a.b import c``)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module)
    return out


def _algorithm_modules() -> list[Path]:
    lib = ROOT / "graspsearch"
    skip = (lib / "bench", lib / "commands")
    return sorted(
        p for p in lib.rglob("*.py") if p != lib / "cli.py" and not any(s in p.parents for s in skip)
    )


def test_the_algorithm_modules_import_no_zenoh_msgpack_client_or_service():
    modules = _algorithm_modules()
    assert len(modules) >= 20 and ROOT / "graspsearch" / "search.py" in modules
    bad = {
        str(p.relative_to(ROOT)): sorted(m for m in _imports(p) if m.split(".")[0] in FORBIDDEN)
        for p in modules
    }
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_ast_check_sees_a_lazy_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from client.protocol import encode\n    import zenoh.ext\n")
    assert _imports(f) == {"client.protocol", "zenoh.ext"}


def test_service_holds_no_benchmark_and_no_local_command():
    service = ROOT / "service"
    files = sorted(p.relative_to(ROOT).as_posix() for p in service.rglob("*.py"))
    assert not [f for f in files if "bench" in Path(f).name], files
    assert not (service / "cli.py").exists() and not (service / "cellbench.py").exists()
    for p in service.glob("*.py"):  # the runtime (a networked command may start a loopback cell)
        assert not [m for m in _imports(p) if m.startswith("graspsearch.bench")], p
    for name in ("grasp", "plan_files", "render", "objects"):
        assert not (service / "commands" / f"{name}.py").exists(), name
        assert (ROOT / "graspsearch" / "commands" / f"{name}.py").exists(), name


def test_one_table_places_every_command_and_benchmark_where_it_belongs():
    local = {"grasp", "plan-files", "render", "objects"}
    for name, module in cli.COMMANDS.items():
        want = "graspsearch.commands." if name in local else "service.commands."
        assert module.startswith(want), (name, module)
    assert all(m.startswith("graspsearch.bench.") for m in cli.BENCHMARKS.values())
    # every benchmark module with a command line is registered (judge and objectset are libraries)
    bench = ROOT / "graspsearch" / "bench"
    with_cli = {p.stem for p in bench.glob("*.py") if "def configure(" in p.read_text()}
    assert with_cli <= {m.rsplit(".", 1)[1] for m in cli.BENCHMARKS.values()}
    want = {"table1", "search", "scene", "grasps", "parts", "heaps", "calibrate", "service", "cell"}
    assert want <= with_cli


@pytest.mark.parametrize("module", sorted({*cli.COMMANDS.values(), *cli.BENCHMARKS.values()}))
def test_every_registered_module_has_configure_and_run_or_is_reported_missing(module):
    try:
        mod = cli._load(module)
    except cli.NotInBuild:  # registered ahead of its module (bench hostile, bridge): said so, no crash
        name = next(k for k, v in {**cli.COMMANDS, **cli.BENCHMARKS}.items() if v == module)
        argv = ["bench", name] if module in cli.BENCHMARKS.values() else [name]
        p = subprocess.run([sys.executable, "-m", "graspsearch.cli", *argv], capture_output=True, text=True,
                           timeout=60)
        assert p.returncode == 2 and "not installed in this build" in p.stderr and "Traceback" not in p.stderr
        return
    assert callable(mod.configure) and callable(mod.run)


def test_help_loads_neither_zenoh_nor_open3d():
    code = (
        "import sys\nfrom graspsearch.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('zenoh', 'open3d', 'msgpack', 'numpy')))"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "[]"
    assert "bench" in p.stdout and "plan-files" in p.stdout


def test_free_port_is_defined_once_and_the_tests_use_it():
    defs = []
    for top in ("graspsearch", "service", "client", "tests"):
        for p in (ROOT / top).rglob("*.py"):
            for node in ast.walk(ast.parse(p.read_text(), str(p))):
                if isinstance(node, ast.FunctionDef) and node.name.lstrip("_") == "free_port":
                    defs.append(p.relative_to(ROOT).as_posix())
                # an inline free port: a socket bound to port 0 on loopback
                if isinstance(node, ast.Tuple) and ast.unparse(node) == "('127.0.0.1', 0)":
                    defs.append(p.relative_to(ROOT).as_posix())
    assert defs == ["graspsearch/bench/cell.py", "graspsearch/bench/cell.py"]
    conftest = importlib.import_module("conftest")
    from graspsearch.bench.cell import free_port

    assert conftest.free_port is free_port


def test_tqdm_is_imported_by_the_benchmarks_alone_and_they_run_without_it(monkeypatch):
    users = sorted(
        p.relative_to(ROOT).as_posix()
        for top in ("graspsearch", "service", "client")
        for p in (ROOT / top).rglob("*.py")
        if any(m.split(".")[0] == "tqdm" for m in _imports(p))
    )
    assert users == ["graspsearch/bench/_report.py"]
    from graspsearch.bench._report import progress

    monkeypatch.setitem(sys.modules, "tqdm", None)  # as if the `bench` extra were not installed
    seen = []
    with progress(total=3, desc="x") as bar:
        for i in progress(range(3), desc="y"):
            seen.append(i)
            bar.update(1)
    assert seen == [0, 1, 2]
