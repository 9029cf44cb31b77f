"""`graspsearch bench parts`: single parts through the path of `graspsearch grasp`, judged on their true
meshes (see :mod:`graspsearch.bench.parts`)."""

from __future__ import annotations

import argparse
import os

from service.commands._report import print_values, write_json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as one JSON object")
    parser.add_argument(
        "--objects",
        metavar="DIR",
        help="directory of blobNNN.obj parts (default: ../shared/objects beside the repo, when present)",
    )
    parser.add_argument(
        "--no-builtin", action="store_true", help="leave out the built-in parts of our own kinds"
    )
    parser.add_argument("--limit", type=int, default=None, metavar="N", help="only the first N parts")


def _print_extras(res: dict) -> None:
    print("by kind (parts, planned, valid, oracle graspable, false not graspable, k3 valid mean):")
    for kind, v in res["by_kind"].items():
        print(
            f"  {kind:10s} {v['parts']:4d} {v['planned_fraction']:6.2f} {v['valid_fraction']:6.2f} "
            f"{v['oracle_graspable_fraction']:6.2f} {v['false_not_graspable']:6.2f} {v['k3_valid_mean']:6.2f}"
        )
    print(f"errors: {len(res['errors'])}")
    for e in res["errors"]:
        where = f" ({e['where']})" if e["where"] else ""
        orc = {True: "graspable", False: "not graspable", None: "not run"}[e["oracle_graspable"]]
        print(f"  {e['name']}: {e['stage']}: {e['type']}: {e['message']}{where}; oracle: {orc}")
    print(f"failures: {len(res['failures'])}")
    for f in res["failures"]:
        mu = "-" if f["mu"] is None else f"{f['mu']:.1f}"
        print(f"  {f['name']}: {f['what']}: {f['reason']} (mu {mu})")
    print("failures by reason:")
    for reason, n in res["failure_counts"].items():
        print(f"  {n:4d}  {reason}")
    print(f"seconds {res['seconds']:.1f}")


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from tqdm import tqdm

    from graspsearch.bench.parts import KEYS, default_parts
    from graspsearch.bench.parts import run as bench

    if args.limit is not None and args.limit < 1:
        print("bench parts: --limit must be >= 1")
        return 2
    try:
        parts = default_parts(args.objects, builtin=not args.no_builtin)
    except ValueError as e:
        print(f"bench parts: {e}")
        return 2
    if args.limit is not None:
        parts = parts[: args.limit]
    res = bench(parts, progress=lambda it: tqdm(it, total=len(parts), desc="parts", unit="part"))
    print_values(res, KEYS)
    _print_extras(res)
    write_json(args.json, res)
    return 0
