"""Speed of one tabu search and of the exhaustive search against mesh size.

For each test object at about 700 (its Table 1 size), 5 000 and 50 000 vertices of the same shape: the
one-off preparation (jump points, per-vertex arrays), the median wall time of one search from the
centre-of-gravity start and from random starts, and the time of the exhaustive search over all pairs.
Above ``exhaustive_limit`` vertices the exhaustive time is extrapolated from evenly spaced rows of the
pair matrix (marked ``exhaustive_estimated``), as the full run would take minutes.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Iterable
from dataclasses import replace

import numpy as np

from ..commands.exit import BAD_INPUT, OK
from ..features import QualityParams, pair_energy, prepare
from ..objects import PAPER_VERTICES, TEST_OBJECTS
from ..search import TabuParams, exhaustive_search, jump_points, tabu_search
from ._report import write_json

__all__ = ["KEYS", "configure", "measure", "run", "exhaustive_time"]

#: The keys of each row, in order.
KEYS: tuple[str, ...] = (
    "object",
    "vertices",
    "prepare_ms",
    "search_ms_median",
    "search_ms_median_random",
    "n_iter_median_random",
    "ok_fraction_random",
    "q_best_cog",
    "exhaustive_ms",
    "exhaustive_estimated",
)


def exhaustive_time(
    mesh, quality: QualityParams, *, limit: int, sample_rows: int = 256
) -> tuple[float, bool]:
    """Milliseconds of the exhaustive search, measured (n <= limit) or extrapolated from sampled rows."""
    n = mesh.n_vertices
    if n <= limit:
        t = time.perf_counter()
        exhaustive_search(mesh, quality)
        return 1000.0 * (time.perf_counter() - t), False
    prep = prepare(mesh, quality)
    rows = np.linspace(0, n - 2, sample_rows).astype(np.int64)
    done = 0
    t = time.perf_counter()
    for i in rows:
        j = np.arange(i + 1, n)
        pair_energy(prep, np.full(len(j), i), j).min()
        done += len(j)
    dt = time.perf_counter() - t
    return 1000.0 * dt * (n * (n - 1) / 2) / done, True


def measure(
    sizes: Iterable[int] = (0, 5000, 50000),
    *,
    objects: Iterable[str] = tuple(TEST_OBJECTS),
    repeats: int = 21,
    seed: int = 0,
    quality: QualityParams | None = None,
    tabu: TabuParams | None = None,
    exhaustive_limit: int = 6000,
    progress: Callable[[int], None] | None = None,
) -> list[dict]:
    """Measure; one row (keys :data:`KEYS`) per object and size. Size 0 means the Table 1 size.

    ``repeats`` searches per row from random starts (seeded) and ``repeats`` from the centre of gravity
    (deterministic: repeated only for the timing); ``progress(1)`` after each row.
    """
    quality = QualityParams() if quality is None else quality
    tabu = TabuParams() if tabu is None else tabu
    rng = np.random.default_rng(seed)
    out = []
    for size in sizes:
        for name in objects:
            scale = 1.0 if size == 0 else size / PAPER_VERTICES[name]
            mesh = TEST_OBJECTS[name](scale=scale)
            t = time.perf_counter()
            jump = jump_points(mesh)
            prepare(mesh, quality)
            prep_ms = 1000.0 * (time.perf_counter() - t)
            cog = [tabu_search(mesh, quality, replace(tabu, init="cog"), jump=jump) for _ in range(repeats)]
            rnd = [
                tabu_search(mesh, quality, replace(tabu, init="random"), rng=rng, jump=jump)
                for _ in range(repeats)
            ]
            ex_ms, est = exhaustive_time(mesh, quality, limit=exhaustive_limit)
            out.append(
                {
                    "object": name,
                    "vertices": mesh.n_vertices,
                    "prepare_ms": prep_ms,
                    "search_ms_median": statistics.median(r.stats.ms for r in cog),
                    "search_ms_median_random": statistics.median(r.stats.ms for r in rnd),
                    "n_iter_median_random": statistics.median(r.n_iter for r in rnd),
                    "ok_fraction_random": sum(r.status == "ok" for r in rnd) / len(rnd),
                    "q_best_cog": cog[0].q_best,
                    "exhaustive_ms": ex_ms,
                    "exhaustive_estimated": est,
                }
            )
            if progress:
                progress(1)
    return out


# ---- the command line: `graspsearch bench search` ----


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="also write the rows to FILE as a JSON list")
    parser.add_argument("--repeats", type=int, default=21, help="searches per object and size (default 21)")
    parser.add_argument(
        "--sizes", type=int, nargs="+", default=[0, 5000, 50000],
        help="vertex counts (0: the Table 1 size; default 0 5000 50000)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the random starts (default 0)")


def run(args: argparse.Namespace) -> int:
    from graspsearch.objects import TEST_OBJECTS

    from ._report import progress as tqdm

    if args.repeats < 1 or any(s < 0 for s in args.sizes):
        print("graspsearch bench search: need --repeats >= 1 and sizes >= 0")
        return BAD_INPUT
    with tqdm(total=len(args.sizes) * len(TEST_OBJECTS), desc="objects x sizes", unit="row") as bar:
        rows = measure(args.sizes, repeats=args.repeats, seed=args.seed, progress=bar.update)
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
    return OK
