"""`graspsearch bench scene`: range views of simulated heaps to segmented objects, measured against truth."""

from __future__ import annotations

import argparse
import os

from service.commands._report import add_heap_arguments, print_values, write_json


def configure(parser: argparse.ArgumentParser) -> None:
    add_heap_arguments(parser)
    parser.add_argument(
        "--stride",
        type=int,
        default=None,
        help="triangulate every STRIDE-th pixel (default: the library's, 2)",
    )
    parser.add_argument("--known-base", action="store_true", help="give segmentation the true base plane")


def run(args: argparse.Namespace) -> int:
    # before numpy and Open3D load: spinning OpenMP / BLAS threads make the timings noisy and slow
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from tqdm import tqdm

    from graspsearch.bench.scene import KEYS, SceneBenchParams, run_scene_bench
    from graspsearch.merge import MergeParams
    from graspsearch.triangulate import TriangulateParams

    if args.heaps < 1 or not 1 <= args.min_objects <= args.max_objects:
        print("graspsearch bench scene: need --heaps >= 1 and 1 <= --min-objects <= --max-objects")
        return 2
    if args.stride is not None and args.stride < 1:
        print("graspsearch bench scene: need --stride >= 1")
        return 2
    merge = MergeParams(triangulate=TriangulateParams(stride=args.stride)) if args.stride else None
    bp = SceneBenchParams(
        n_min=args.min_objects,
        n_max=args.max_objects,
        seed=args.seed,
        known_base=args.known_base,
        merge=merge,
    )
    with tqdm(total=args.heaps, desc="heaps", unit="heap") as bar:
        res = run_scene_bench(args.heaps, bp, progress=lambda i: bar.update(1))
    print_values(res, KEYS)
    write_json(args.json, {k: res[k] for k in KEYS})
    return 0
