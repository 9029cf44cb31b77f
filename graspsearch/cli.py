"""graspsearch: grasp planning on unmodelled objects from range views.

The console entry (``graspsearch = "graspsearch.cli:main"``).  Every subcommand lives in a module of its own
that defines ``configure(parser)`` and ``run(args) -> int``: local commands that need no service in
``graspsearch/commands/``, networked ones in ``service/commands/``, benchmarks in ``graspsearch/bench/``.
This file only maps names to module paths and imports the one asked for, so ``graspsearch plan`` does not
load Open3D and ``graspsearch --help`` loads neither zenoh nor Open3D.  A registered module that is not
part of this build is reported as such (exit code 2), never as a crash.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
from types import ModuleType

#: subcommand -> module path.  ``bench`` has subcommands of its own (:data:`BENCHMARKS`).
COMMANDS: dict[str, str] = {
    # networked: they talk to a service over zenoh
    "demo": "service.commands.demo_service",
    "serve": "service.commands.serve",
    "sensors": "service.commands.sensors",
    "plan": "service.commands.plan",
    "publish": "service.commands.publish",
    "router": "service.commands.router",
    "bridge": "service.commands.bridge",
    # local: the library alone, no service
    "grasp": "graspsearch.commands.grasp",
    "plan-files": "graspsearch.commands.plan_files",
    "render": "graspsearch.commands.render",
    "objects": "graspsearch.commands.objects",
}

#: ``graspsearch bench NAME`` -> module path; every benchmark lives in ``graspsearch/bench/``.
BENCHMARKS: dict[str, str] = {
    "service": "graspsearch.bench.service",
    "table1": "graspsearch.bench.table1",
    "search": "graspsearch.bench.search",
    "grasps": "graspsearch.bench.grasps",
    "scene": "graspsearch.bench.scene",
    "cell": "graspsearch.bench.cell",
    "parts": "graspsearch.bench.parts",
    "heaps": "graspsearch.bench.heaps",
    "calibrate": "graspsearch.bench.calibrate",
    "hostile": "graspsearch.bench.hostile",
}

_HELP: dict[str, str] = {
    "serve": "run a zenoh grasp service instance (workers, views in, plans out)",
    "sensors": "simulate the three sensors of a heap and publish their views",
    "plan": "ask the service for grasps and print them as a table or JSON",
    "service": "service latency, overhead over the library, cached plans, throughput",
    "demo": "run the main job on an embedded default and print the grasps",
    "grasp": "grasps on a part from a mesh file (obj, stl, ply, off, glb) resting on a base plane",
    "plan-files": "plan on up to three depth images + camera files, locally, without a service",
    "render": "draw a saved plan (.json or .msgpack) to a PNG",
    "publish": "publish one depth image + camera file as a range view to a running service",
    "router": "run a routing-only zenoh router (stands in for zenohd) from a config file or endpoints",
    "objects": "the grasp search alone on the paper's four test objects (no sensors, no service)",
    "bridge": "ROS 2 depth images in as views, grasps out as ROS 2 messages, over zenoh",
    "hostile": "hostile and malformed input against a running service: each refused, the service serves on",
    "table1": "reproduce the paper's Table 1 on the four test objects",
    "search": "time one search and the exhaustive search against mesh size",
    "grasps": "plan on simulated heaps: graspable fraction, independent collision check, IK error, timings",
    "scene": "range views of simulated heaps to segmented objects: merge accuracy, segmentation, timings",
    "cell": "router, 1 and 2 instances, concurrent clients on loopback: plans/s, latency, kill -9, failover",
    "parts": "single parts through `grasp`, judged on the true meshes: valid grasps, oracle, timings",
    "heaps": "heaps of real parts settled by physics: segmentation, plans judged on the truth, oracle",
    "calibrate": "the ROC of the grasp quality q against the independent judge on real parts",
}


def _version() -> str:
    """The installed distribution's version ("unknown" when the package is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("graspsearch")
    except PackageNotFoundError:
        return "unknown (not installed)"


class _VersionAction(argparse.Action):
    """``--version``: the installed version, looked up only when asked for (importlib.metadata takes
    20-50 ms to import, on every command otherwise)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        print(f"graspsearch {_version()}")
        parser.exit()


class NotInBuild(Exception):
    """A registered subcommand whose module is not part of this build."""


def _load(module: str) -> ModuleType:
    """Import a command module; :class:`NotInBuild` when the module itself does not exist (an import
    error inside an existing module is a bug and propagates)."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name is not None and (module == e.name or module.startswith(e.name + ".")):
            raise NotInBuild(module) from None
        raise


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """Build the parser; only the module of the subcommand named in ``argv`` is imported."""
    parser = argparse.ArgumentParser(prog="graspsearch", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action=_VersionAction, nargs=0, help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = argv[0] if argv else None
    for name, module in COMMANDS.items():
        p = sub.add_parser(name, help=_HELP.get(name), description=_HELP.get(name))
        p.set_defaults(_module=module)
        if name == chosen:
            _configure(p, module)
    bench = sub.add_parser("bench", help="benchmarks that print numbers (and write JSON with --json)")
    bsub = bench.add_subparsers(dest="benchmark", required=True, metavar="BENCHMARK")
    chosen_bench = argv[1] if chosen == "bench" and len(argv) > 1 else None
    for name, module in BENCHMARKS.items():
        p = bsub.add_parser(name, help=_HELP.get(name), description=_HELP.get(name))
        p.set_defaults(_module=module)
        if name == chosen_bench:
            _configure(p, module)
    return parser


def _configure(parser: argparse.ArgumentParser, module: str) -> None:
    try:
        _load(module).configure(parser)
    except NotInBuild:
        parser.description = f"{parser.description} (not installed in this build: no module {module})"
        parser.set_defaults(_missing=module)  # reported by main, after --help has had its say


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (``sys.argv[1:]`` when None), run the chosen command; its exit code
    (:mod:`graspsearch.commands.exit`)."""
    from graspsearch.commands.exit import BAD_INPUT, INTERNAL_ERROR, INTERRUPTED

    argv = list(sys.argv[1:] if argv is None else argv)
    # before numpy, Open3D or OpenBLAS load: spinning OpenMP threads make every stage slow and noisy
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    if argv[:1] in (["bench"], ["grasp"]):
        # one part's arrays are small: OpenBLAS's threads only slow numpy's import by about 50 ms
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    args = build_parser(argv).parse_args(argv)
    name = " ".join(argv[:2]) if argv[:1] == ["bench"] else argv[0]  # as the messages name the command
    missing = getattr(args, "_missing", None)
    if missing is not None:
        print(f"graspsearch {name}: not installed in this build (no module {missing})", file=sys.stderr)
        return BAD_INPUT
    try:
        module = _load(args._module)
    except NotInBuild:
        print(f"graspsearch: {args._module} is not installed in this build", file=sys.stderr)
        return BAD_INPUT
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        return INTERRUPTED
    except BrokenPipeError:  # the reader of the output went away (``| head``): stopped, not failed
        with contextlib.suppress(OSError):  # nothing more reaches it, the interpreter's last flush included
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        return INTERRUPTED
    except Exception as e:  # noqa: BLE001 - a failure of our own: said so, with its traceback, exit 4
        import traceback

        traceback.print_exc(file=sys.stderr)
        print(
            f"graspsearch {name}: internal error: {type(e).__name__}: {e} (a failure of graspsearch itself, "
            "not of the input; please report it with the command line and the traceback above)",
            file=sys.stderr,
        )
        return INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())
