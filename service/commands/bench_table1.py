"""`graspsearch bench table1`: the paper's Table 1 on the four test objects, ours beside the paper's."""

from __future__ import annotations

import argparse

from service.commands._report import write_json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--samples", type=int, metavar="N", help="random starts per object (default: the paper's counts)"
    )
    parser.add_argument("--json", metavar="FILE", help="also write the rows to FILE as a JSON list")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random starts (default 0)")
    parser.add_argument(
        "--spreads",
        choices=["calibrated", "paper"],
        default="calibrated",
        help="the quality's spreads: the defaults (calibrated on real parts) or those first chosen here",
    )


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from graspsearch.bench.table1 import KEYS, PAPER, PAPER_N_ITER, checks
    from graspsearch.bench.table1 import run as table1
    from graspsearch.features import PAPER_QUALITY, QualityParams

    if args.samples is not None and args.samples < 1:
        print("graspsearch bench table1: --samples must be >= 1")
        return 2
    per_object = [int(p["samples"]) if args.samples is None else args.samples for p in PAPER.values()]
    total = sum(per_object) + len(PAPER)
    with tqdm(total=total, desc="searches", unit="search") as bar:
        quality = PAPER_QUALITY if args.spreads == "paper" else QualityParams()
        rows = table1(args.samples, seed=args.seed, quality=quality, progress=bar.update)
    head = (
        f"{'object':9s}{'init':7s}{'vert':>6s}{'q_max':>8s}{'q_best':>8s}{'sigma':>9s}"
        f"{'n_iter':>8s}{'sigma':>7s}{'n_down':>7s}{'pairs%':>7s}{'n_s':>5s}{'ms':>7s}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r['object']:9s}{r['init']:7s}{r['vertices']:6d}{r['q_max']:8.4f}{r['q_best_mean']:8.4f}"
            f"{r['q_best_std']:9.1e}{r['n_iter_mean']:8.1f}{r['n_iter_std']:7.1f}{r['n_down_mean']:7.1f}"
            f"{r['n_pairs_pct']:7.2f}{r['samples']:5d}{r['ms_median']:7.2f}"
        )
        p = PAPER[r["object"]]
        if r["init"] == "random":
            print(
                f"{'  paper':9s}{'random':7s}{p['vertices']:6d}{p['q_max']:8.4f}{p['q_best_mean']:8.4f}"
                f"{p['q_best_std']:9.1e}{p['n_iter_mean']:8.1f}{p['n_iter_std']:7.1f}{p['n_down_mean']:7.1f}"
                f"{p['n_pairs_pct']:7.2f}{int(p['samples']):5d}{'-':>7s}"
            )
        elif r["object"] in PAPER_N_ITER:
            print(f"{'  paper':9s}{'cog':7s}{'':6s}{'':8s}{'':8s}{'':9s}{PAPER_N_ITER[r['object']]:8.1f}")
    print()
    failed = 0
    for text, ok in checks(rows):
        failed += not ok
        print(f"{'ok  ' if ok else 'FAIL'} {text}")
    print("(times are wall clock on a shared machine: noisy)")
    write_json(args.json, [{k: r[k] for k in KEYS} for r in rows])
    return 1 if failed else 0
