"""`graspsearch bench search`: time of one search and of the exhaustive search against mesh size."""

from __future__ import annotations

import argparse

from service.commands._report import write_json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="also write the rows to FILE as a JSON list")
    parser.add_argument("--repeats", type=int, default=21, help="searches per object and size (default 21)")
    parser.add_argument(
        "--sizes", type=int, nargs="+", default=[0, 5000, 50000],
        help="vertex counts (0: the Table 1 size; default 0 5000 50000)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the random starts (default 0)")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from graspsearch.bench.search import KEYS
    from graspsearch.bench.search import run as bench
    from graspsearch.objects import TEST_OBJECTS

    if args.repeats < 1 or any(s < 0 for s in args.sizes):
        print("graspsearch bench search: need --repeats >= 1 and sizes >= 0")
        return 2
    with tqdm(total=len(args.sizes) * len(TEST_OBJECTS), desc="objects x sizes", unit="row") as bar:
        rows = bench(args.sizes, repeats=args.repeats, seed=args.seed, progress=bar.update)
    head = (
        f"{'object':9s}{'vertices':>9s}{'prep ms':>9s}{'cog ms':>8s}{'rand ms':>9s}{'rand it':>8s}"
        f"{'rand ok':>8s}{'q cog':>7s}{'exhaustive ms':>15s}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        ex = f"{r['exhaustive_ms']:.0f}" + (" (est.)" if r["exhaustive_estimated"] else "")
        print(
            f"{r['object']:9s}{r['vertices']:9d}{r['prepare_ms']:9.1f}{r['search_ms_median']:8.2f}"
            f"{r['search_ms_median_random']:9.2f}{r['n_iter_median_random']:8.0f}{r['ok_fraction_random']:8.2f}"
            f"{r['q_best_cog']:7.3f}{ex:>15s}"
        )
    print("median wall times of one search (cog: centre-of-gravity start, rand: random starts);")
    print("goal: < 5 ms at ~700 vertices, < 100 ms at 50 000. Shared machine: timings are noisy.")
    write_json(args.json, [{k: r[k] for k in KEYS} for r in rows])
    return 0
