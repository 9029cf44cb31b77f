"""`graspsearch bench grasps`: the whole pipeline on simulated heaps, with an independent collision check."""

from __future__ import annotations

import argparse
import os

from service.commands._report import add_heap_arguments, print_values, write_json


def configure(parser: argparse.ArgumentParser) -> None:
    add_heap_arguments(parser)
    parser.add_argument("--q-min", type=float, default=None, help="accept optima from this q (default 0.95)")
    parser.add_argument(
        "--fallback",
        type=int,
        default=2,
        help="next free objects tried when the selected one fails (default 2)",
    )


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from dataclasses import replace

    from tqdm import tqdm

    from graspsearch.bench.grasps import KEYS
    from graspsearch.bench.grasps import run as bench
    from graspsearch.pipeline import Planner
    from graspsearch.search import TabuParams

    if args.heaps < 1 or args.fallback < 0 or not 1 <= args.min_objects <= args.max_objects:
        print("bench grasps: need --heaps >= 1, --fallback >= 0, 1 <= --min-objects <= --max-objects")
        return 2
    tabu = TabuParams() if args.q_min is None else replace(TabuParams(), q_min=args.q_min)
    res = bench(
        args.heaps,
        planner=Planner(tabu=tabu, fallback=args.fallback),
        seed=args.seed,
        n_min=args.min_objects,
        n_max=args.max_objects,
        progress=lambda it: tqdm(it, desc="heaps", unit="heap"),
    )
    print_values(res, KEYS)
    write_json(args.json, {k: res[k] for k in KEYS})
    return 0
