"""The approximate convex decomposition of one body, run as a process of its own
(``python -m graspsearch._cut``) so that :func:`graspsearch.settle.convex_pieces` can stop it after a
time limit: CoACD has none, and took more than 5 minutes on a closed CAD part of 3 878 triangles.

Reads an ``.npz`` from standard input (``v`` (n, 3) float64, ``f`` (m, 3) int64, ``threshold``, ``seed``,
``max_pieces``)
and writes one to standard output: the pieces' points, ``p0``, ``p1``, ... Imports only numpy and coacd.
"""

from __future__ import annotations

import io
import sys

import numpy as np


def cut(v: np.ndarray, f: np.ndarray, threshold: float, seed: int, max_pieces: int = -1) -> list[np.ndarray]:
    """CoACD's pieces of the body (their points, float64), with the project's settings; at most
    ``max_pieces`` (CoACD merges the closest beyond that; -1: no limit)."""
    import coacd

    coacd.set_log_level("error")
    # CoACD's faster settings (1 000 samples, 60 tree-search iterations two deep): at its threshold 0.05,
    # 1.5-1.9 s for the bowl and the torus (400 and 2 000 triangles) against 3.7-4.0 s with its defaults,
    # and pieces as close to the body (at most 1.9-2.2 mm outside it, against 1.7-1.9 mm)
    out = coacd.run_coacd(
        coacd.Mesh(v, f),
        threshold=float(threshold),
        seed=int(seed),
        resolution=1000,
        mcts_iterations=60,
        mcts_max_depth=2,
        max_convex_hull=int(max_pieces),
    )
    return [np.asarray(pv, dtype=np.float64) for pv, _ in out]


def save_points(fh, points: list[np.ndarray]) -> None:
    """The pieces' points to ``fh`` as an ``.npz`` (``p0``, ``p1``, ...): the child's reply and the cache."""
    np.savez(fh, **{f"p{i}": pv for i, pv in enumerate(points)})


def load_points(fh) -> list[np.ndarray]:
    """The pieces' points :func:`save_points` wrote, in their order."""
    with np.load(fh) as z:
        return [z[name] for name in sorted(z.files, key=lambda n: int(n[1:]))]


def main() -> int:
    with np.load(io.BytesIO(sys.stdin.buffer.read())) as z:
        points = cut(z["v"], z["f"], float(z["threshold"]), int(z["seed"]), int(z["max_pieces"]))
    buf = io.BytesIO()
    save_points(buf, points)
    sys.stdout.buffer.write(buf.getvalue())
    return 0


if __name__ == "__main__":
    sys.exit(main())
