"""`graspsearch objects`: the tabu search on the four test objects, printing the grasps it found.

Each object rests on the plane z = 0; the search starts at the centre of gravity and returns up to
``--k`` distinct grasps ranked by quality, each with its contacts (metres) and the six normalised
features.  Exit status (:mod:`graspsearch.commands.exit`): 0 when every object has a grasp, 1 when one has
none, 2 for a bad flag.
"""

from __future__ import annotations

import argparse
import sys

from graspsearch.commands.exit import BAD_INPUT, NOT_GRASPABLE, OK


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--k", type=int, default=3, help="grasps wanted per object (default 3)")
    parser.add_argument("--seed", type=int, default=None, help="start from random pairs drawn with this seed")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from graspsearch.features import quality
    from graspsearch.objects import TEST_OBJECTS
    from graspsearch.result import FEATURE_NAMES
    from graspsearch.search import TabuParams, tabu_search

    if args.k < 1:
        print("graspsearch objects: --k must be >= 1", file=sys.stderr)
        return BAD_INPUT
    rng = None if args.seed is None else np.random.default_rng(args.seed)
    params = TabuParams(k=args.k, init="cog" if rng is None else "random")
    short = {"opposite": "opp", "opening": "open", "friction": "fric", "torque": "torq",
             "concavity": "conc", "height": "hgt"}
    missed = 0
    for name, factory in TEST_OBJECTS.items():
        mesh = factory()
        res = tabu_search(mesh, params=params, rng=rng)
        s = res.stats
        print(
            f"{name}: {mesh.n_vertices} vertices, {res.status}, {len(res.accepted)} grasp(s), "
            f"{s.n_iter} iterations, {100 * s.pairs_fraction:.2f} % of pairs, {s.ms:.1f} ms"
        )
        missed += res.status != "ok"
        if res.reason:
            print(f"  {res.reason}")
        for rank, g in enumerate(res.accepted):
            _, _, norm = quality(mesh, [g.i], [g.j], explain=True)
            p1, p2 = mesh.vertices[g.i], mesh.vertices[g.j]
            width = np.linalg.norm(p2 - p1)
            feats = " ".join(f"{short[k]}={norm[k][0]:.3f}" for k in FEATURE_NAMES)
            print(
                f"  #{rank + 1} q={g.q:.4f} contacts (m) [{p1[0]:+.4f} {p1[1]:+.4f} {p1[2]:+.4f}] "
                f"[{p2[0]:+.4f} {p2[1]:+.4f} {p2[2]:+.4f}] distance {width:.4f} m  {feats}"
            )
    return NOT_GRASPABLE if missed else OK
