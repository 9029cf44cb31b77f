"""Reproduce the paper's Table 1: the tabu search on the four test objects, against exhaustive search.

For each object the search runs ``samples`` times from random adjacent pairs (one seeded
``numpy.random.Generator`` for the whole table) and once from the centre-of-gravity start (timed over a few
repeats, it is deterministic). Every row has exactly the keys of :data:`KEYS`.
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Callable, Iterable
from dataclasses import replace

import numpy as np

from ..commands.exit import BAD_INPUT, CHECK_FAILED, OK
from ..features import QualityParams
from ..objects import TEST_OBJECTS
from ..search import TabuParams, exhaustive_search, jump_points, tabu_search
from ._report import add_spreads_argument, write_json

__all__ = ["KEYS", "PAPER", "PAPER_N_ITER", "configure", "measure", "run", "checks"]

#: The keys of each row, in order.
KEYS: tuple[str, ...] = (
    "object",
    "init",
    "vertices",
    "samples",
    "q_max",
    "q_best_mean",
    "q_best_std",
    "n_iter_mean",
    "n_iter_std",
    "n_down_mean",
    "n_pairs_pct",
    "ms_median",
)

#: The paper's Table 1 (random starts), same keys where it gives them.
PAPER: dict[str, dict[str, float]] = {
    "box": dict(vertices=605, q_max=0.9998, q_best_mean=0.9994, q_best_std=2.8e-05, n_iter_mean=36.1,
                n_iter_std=6.7, n_down_mean=18.4, n_pairs_pct=1.2, samples=210),
    "sphere": dict(vertices=713, q_max=0.9923, q_best_mean=0.9998, q_best_std=3.5e-05, n_iter_mean=39.8,
                   n_iter_std=8.2, n_down_mean=17.6, n_pairs_pct=0.7, samples=238),
    "cylinder": dict(vertices=437, q_max=0.9994, q_best_mean=0.9920, q_best_std=2.1e-02, n_iter_mean=29.5,
                     n_iter_std=6.1, n_down_mean=13.6, n_pairs_pct=1.3, samples=145),
    "aso": dict(vertices=744, q_max=0.9698, q_best_mean=0.9530, q_best_std=1.1e-02, n_iter_mean=117.9,
                n_iter_std=137.0, n_down_mean=57.6, n_pairs_pct=1.4, samples=255),
}

#: The paper's n_iter with the centre-of-gravity start (given for the ASO only).
PAPER_N_ITER: dict[str, float] = {"aso": 44.0}


def _row(name: str, init: str, n: int, q_max: float, results: list, ms: list[float]) -> dict:
    qb = np.array([r.q_best for r in results])
    it = np.array([r.n_iter for r in results], dtype=np.float64)
    return {
        "object": name,
        "init": init,
        "vertices": n,
        "samples": len(results),
        "q_max": q_max,
        "q_best_mean": float(qb.mean()),
        "q_best_std": float(qb.std()),
        "n_iter_mean": float(it.mean()),
        "n_iter_std": float(it.std()),
        "n_down_mean": float(np.mean([r.n_down for r in results])),
        "n_pairs_pct": float(100.0 * np.mean([r.stats.pairs_fraction for r in results])),
        "ms_median": float(statistics.median(ms)),
    }


def measure(
    samples: int | None = None,
    *,
    seed: int = 0,
    quality: QualityParams | None = None,
    tabu: TabuParams | None = None,
    objects: Iterable[str] = tuple(TEST_OBJECTS),
    progress: Callable[[int], None] | None = None,
    cog_repeats: int = 5,
) -> list[dict]:
    """Measure Table 1; returns rows (dicts with :data:`KEYS`), a ``random`` and a ``cog`` row per object.

    ``samples`` overrides the paper's sample count per object; ``progress(k)`` is called after every k
    searches (for a progress bar). ``quality`` defaults to the library's (calibrated on real parts; pass
    :data:`graspsearch.features.PAPER_QUALITY` for the spreads first chosen on these four objects),
    ``tabu`` to the library's defaults (its ``init`` is overridden: ``random`` rows, then the ``cog``
    row).
    """
    quality = QualityParams() if quality is None else quality
    tabu = TabuParams() if tabu is None else tabu
    tabu_random, tabu_cog = replace(tabu, init="random"), replace(tabu, init="cog")
    rng = np.random.default_rng(seed)
    rows = []
    for name in objects:
        mesh = TEST_OBJECTS[name]()
        jump = jump_points(mesh)
        q_max, _, _ = exhaustive_search(mesh, quality)
        n_s = int(PAPER[name]["samples"] if samples is None else samples)
        res = []
        for _ in range(n_s):
            res.append(tabu_search(mesh, quality, tabu_random, rng=rng, jump=jump))
            if progress:
                progress(1)
        rows.append(_row(name, "random", mesh.n_vertices, q_max, res, [r.stats.ms for r in res]))
        cog = [tabu_search(mesh, quality, tabu_cog, jump=jump) for _ in range(max(cog_repeats, 1))]
        if progress:
            progress(1)
        rows.append(_row(name, "cog", mesh.n_vertices, q_max, cog[:1], [r.stats.ms for r in cog]))
    return rows


def checks(rows: list[dict]) -> list[tuple[str, bool]]:
    """The predicates the issue asks Table 1 to show, each as (statement, holds)."""
    out = []
    for r in rows:
        o, init = r["object"], r["init"]
        out.append((f"{o}/{init}: q_best_mean {r['q_best_mean']:.4f} >= 0.95", r["q_best_mean"] >= 0.95))
        out.append(
            (
                f"{o}/{init}: q_best_mean within 0.005 of q_max {r['q_max']:.4f}",
                r["q_best_mean"] >= r["q_max"] - 0.005,
            )
        )
        out.append((f"{o}/{init}: n_pairs_pct {r['n_pairs_pct']:.2f} <= 1.5", r["n_pairs_pct"] <= 1.5))
        if init == "random":
            paper = PAPER[o]["n_iter_mean"]
            out.append((f"{o}/random: n_iter_mean {r['n_iter_mean']:.1f} <= paper {paper}",
                        r["n_iter_mean"] <= paper))
        elif o in PAPER_N_ITER:
            paper = PAPER_N_ITER[o]
            holds = r["n_iter_mean"] <= paper
            out.append((f"{o}/cog: n_iter {r['n_iter_mean']:.0f} <= paper {paper:.0f}", holds))
    return out


# ---- the command line: `graspsearch bench table1` ----


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--samples", type=int, metavar="N", help="random starts per object (default: the paper's counts)"
    )
    parser.add_argument("--json", metavar="FILE", help="also write the rows to FILE as a JSON list")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random starts (default 0)")
    add_spreads_argument(parser)


def run(args: argparse.Namespace) -> int:
    from graspsearch.features import PAPER_QUALITY, QualityParams

    from ._report import progress as tqdm

    if args.samples is not None and args.samples < 1:
        print("graspsearch bench table1: --samples must be >= 1")
        return BAD_INPUT
    per_object = [int(p["samples"]) if args.samples is None else args.samples for p in PAPER.values()]
    total = sum(per_object) + len(PAPER)
    with tqdm(total=total, desc="searches", unit="search") as bar:
        quality = PAPER_QUALITY if args.spreads == "paper" else QualityParams()
        rows = measure(args.samples, seed=args.seed, quality=quality, progress=bar.update)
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
    return CHECK_FAILED if failed else OK
