"""`graspsearch bench calibrate`: the ROC of the quality q against the independent judge on real parts."""

from __future__ import annotations

import argparse
import os

from service.commands._report import write_json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as one JSON object")
    parser.add_argument("--objects", metavar="DIR", help="directory of blobNNN.obj parts (default: shared)")
    parser.add_argument("--every", type=int, default=2, help="every N-th part of the set (default 2)")
    parser.add_argument("--pairs", type=int, default=400, help="judged pairs per part (default 400)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pairs and poses (default 0)")
    parser.add_argument(
        "--spreads",
        choices=["calibrated", "paper"],
        default="calibrated",
        help="the quality's spreads: the calibrated defaults, or those chosen on the paper's objects",
    )


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from tqdm import tqdm

    from graspsearch.bench.calibrate import KEYS
    from graspsearch.bench.calibrate import run as calibrate
    from graspsearch.bench.objectset import default_objects_dir, load_shared_parts
    from graspsearch.features import PAPER_QUALITY, QualityParams

    if args.every < 1 or args.pairs < 1:
        print("bench calibrate: need --every >= 1 and --pairs >= 1")
        return 2
    d = args.objects or default_objects_dir()
    if d is None:
        print("bench calibrate: no object directory (give --objects DIR)")
        return 2
    try:
        parts = load_shared_parts(d)[:: args.every]
    except ValueError as e:
        print(f"bench calibrate: {e}")
        return 2
    quality = PAPER_QUALITY if args.spreads == "paper" else QualityParams()
    res = calibrate(
        parts, quality=quality, seed=args.seed, n_pairs=args.pairs, progress=lambda it: tqdm(it, unit="part")
    )
    print(f"parts {res['parts']}, pairs {res['pairs']}, of which hold {res['valid_fraction']:.3f}")
    for title, auc, rows in (
        ("q (six features)", res["auc"], res["thresholds"]),
        ("q without its height feature (the contact alone)", res["contact_auc"], res["contact_thresholds"]),
    ):
        print(f"{title}: AUC {auc:.3f}")
        print(f"  {'q >=':>6s} {'pairs':>7s} {'precision':>10s} {'recall':>7s}")
        for t in rows:
            p = "-" if t["precision"] is None else f"{t['precision']:.3f}"
            print(f"  {t['q']:6.2f} {t['pairs']:7d} {p:>10s} {t['recall']:7.3f}")
    write_json(args.json, {k: res[k] for k in KEYS})
    return 0
