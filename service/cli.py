"""graspsearch: grasp planning on unmodelled objects from range views.

Every subcommand lives in a module of its own that defines ``configure(parser)`` and ``run(args) -> int``;
this file only maps names to modules and imports the one asked for, so ``graspsearch plan`` does not load
Open3D and ``graspsearch --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: subcommand -> module path.  ``bench`` has subcommands of its own.
COMMANDS: dict[str, str] = {
    "demo": "service.commands.demo_service",
    "serve": "service.commands.serve",
    "sensors": "service.commands.sensors",
    "plan": "service.commands.plan",
    "grasp": "service.commands.grasp",
    "plan-files": "service.commands.plan_files",
    "render": "service.commands.render",
    "publish": "service.commands.publish",
    "router": "service.commands.router",
    "objects": "service.commands.objects",
}

BENCHMARKS: dict[str, str] = {
    "service": "service.commands.bench_service",
    "table1": "service.commands.bench_table1",
    "search": "service.commands.bench_search",
    "grasps": "service.commands.bench_grasps",
    "scene": "service.commands.bench_scene",
    "cell": "service.commands.bench_cell",
    "parts": "service.commands.bench_parts",
    "heaps": "service.commands.bench_heaps",
    "calibrate": "service.commands.bench_calibrate",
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


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """Build the parser; only the module of the subcommand named in ``argv`` is imported."""
    parser = argparse.ArgumentParser(prog="graspsearch", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"graspsearch {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = argv[0] if argv else None
    for name, module in COMMANDS.items():
        p = sub.add_parser(name, help=_HELP.get(name), description=_HELP.get(name))
        p.set_defaults(_module=module)
        if name == chosen:
            importlib.import_module(module).configure(p)
    bench = sub.add_parser("bench", help="benchmarks that print numbers (and write JSON with --json)")
    bsub = bench.add_subparsers(dest="benchmark", required=True, metavar="BENCHMARK")
    chosen_bench = argv[1] if chosen == "bench" and len(argv) > 1 else None
    for name, module in BENCHMARKS.items():
        p = bsub.add_parser(name, help=_HELP.get(name), description=_HELP.get(name))
        p.set_defaults(_module=module)
        if name == chosen_bench:
            importlib.import_module(module).configure(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(argv).parse_args(argv)
    module = importlib.import_module(args._module)
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
