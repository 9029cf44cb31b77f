"""`graspsearch bench heaps`: heaps of real parts settled by physics, planned on and judged on the truth."""

from __future__ import annotations

import argparse
import os

from service.commands._report import print_values, write_json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--heaps", type=int, default=30, help="number of settled heaps (default 30)")
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as one JSON object")
    parser.add_argument("--seed", type=int, default=0, help="seed of the heaps (default 0)")
    parser.add_argument(
        "--objects", metavar="DIR", help="directory of shared parts (default ../shared/objects when present)"
    )
    parser.add_argument("--min-objects", type=int, default=4, help="fewest objects per heap (default 4)")
    parser.add_argument("--max-objects", type=int, default=8, help="most objects per heap (default 8)")


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from tqdm import tqdm

    from graspsearch.bench.heaps import KEYS, HeapsBenchParams
    from graspsearch.bench.heaps import run as bench

    if args.heaps < 1 or not 1 <= args.min_objects <= args.max_objects:
        print("bench heaps: need --heaps >= 1 and 1 <= --min-objects <= --max-objects")
        return 2
    params = HeapsBenchParams(n_min=args.min_objects, n_max=args.max_objects, seed=args.seed)
    try:
        res = bench(
            args.heaps,
            params=params,
            objects_dir=args.objects,
            progress=lambda it: tqdm(it, desc="heaps", unit="heap"),
        )
    except ValueError as e:
        print(f"bench heaps: {e}")
        return 2
    print_values(res, KEYS)
    write_json(args.json, res)
    return 0
