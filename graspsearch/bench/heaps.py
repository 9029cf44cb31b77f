"""Benchmark on heaps of real parts settled by physics: segmentation, plans and their truth.

For each heap: 4-8 parts drawn from the object set (the built-in kinds and the shared parts) are dropped
and settled by MuJoCo (:func:`graspsearch.heap.make_heap_of`), the default rig renders three views
(:func:`graspsearch.sensors.simulate_views`), and ``Planner().plan_scene(views, k=3, rng=...)`` plans.

- Segmentation is scored against the renderer's labels exactly as ``bench scene`` does
  (:func:`graspsearch.bench.scene.segmentation_scores`: purity and coverage per visible object, means
  per heap); ``seg_count_exact_fraction`` counts the heaps with one segment per visible object (an
  object is visible with at least ``min_visible`` merged vertices carrying its label).
- The best grasp is judged on the true meshes by the independent judge (:class:`graspsearch.bench.judge.
  Judge`, every true mesh and the table), with ``target`` the true object the plan's segment is: the
  majority of its vertices' true labels (each merged vertex's label is the object its pixel's ray hit,
  i.e. the true surface nearest to it). So is every other grasp the plan returned (up to ``k``):
  ``returned_valid_fraction`` of all ``returned_grasps``, and each heap's ``grasps_valid``, best first.
  ``best_flat`` counts the heaps whose best grasp has flat contacts (``Grasp.flat_contacts``, each row's
  ``grasps_flat``), ``best_flat_valid_fraction`` and ``best_curved_valid_fraction`` how often those and
  the others hold. ``failures_by_kind`` counts what the heaps whose best grasp is not valid failed on
  (each row's ``judge_kind``: the judge's :data:`graspsearch.bench.judge.KINDS`, or ``not_planned`` and
  ``no_true_object``).
- The oracle (:func:`graspsearch.bench.judge.oracle`) tries every FREE true object (nothing rests on it,
  from the settled meshes: :func:`graspsearch.heap.support_pairs`, where two parts touching side by
  side rest on neither), highest first, until one is graspable. A "not graspable" answer on a heap
  where the oracle found one is a false "not graspable".

Fractions are over heaps; times are the planner's ``timings_ms["total"]`` (views to grasps), median and
90th percentile, milliseconds. Every heap is planned before the first is judged (see :func:`measure`).
``valid_fraction_ci95`` and ``oracle_graspable_fraction_ci95`` are 95 % Wilson intervals: on 30 heaps one
heap is 0.033, and 29 of 30 lies anywhere in 0.83-0.99. ``goals`` says which of :data:`GOALS` the numbers
meet; the command prints them and exits 1 (``CHECK_FAILED``) when one is not met.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..commands.exit import BAD_INPUT, CHECK_FAILED, OK
from ..commands.options import add_planner_file_argument, planner_settings
from ..heap import Heap, make_heap_of, settle_report, support_pairs
from ..merge import merge_views
from ..pipeline import Planner
from ..sensors import simulate_views
from ..settle import default_cache_dir
from ._report import add_object_arguments, print_values, write_json
from .scene import segmentation_scores, truth_labels

__all__ = [
    "KEYS",
    "EXTRA_KEYS",
    "HeapsBenchParams",
    "object_set",
    "configure",
    "measure",
    "run",
    "free_objects",
    "target_object",
    "failure_kinds",
    "goals",
    "wilson_interval",
    "GOALS",
]

#: The keys of the benchmark's JSON object, in order (extra keys follow them).
KEYS: tuple[str, ...] = (
    "heaps",
    "objects_per_heap",
    "seg_count_exact_fraction",
    "purity",
    "coverage",
    "planned_fraction",
    "valid_fraction",
    "oracle_graspable_fraction",
    "false_not_graspable",
    "ms_total_median",
    "ms_total_p90",
)
#: Further keys the command prints: every grasp a plan returned (up to ``k``), judged as the best one is;
#: the heaps whose best grasp has flat contacts (``Grasp.flat_contacts``) and how often it holds, apart
#: from those on curved contacts; and what the heaps whose best grasp is not valid failed on
#: (:func:`failure_kinds`).
EXTRA_KEYS: tuple[str, ...] = (
    "returned_grasps",
    "returned_valid_fraction",
    "best_flat",
    "best_flat_valid_fraction",
    "best_curved_valid_fraction",
    "failures_by_kind",
)
#: The benchmark's goals on a 2-core machine, as ``(name, key, comparison, bound)``: ``key`` is a key of
#: the JSON object, or ``oracle_minus_valid`` (``oracle_graspable_fraction - valid_fraction``).
GOALS: tuple[tuple[str, str, str, float], ...] = (
    ("valid_fraction >= 0.9", "valid_fraction", ">=", 0.9),
    ("oracle_graspable_fraction - valid_fraction <= 0.03", "oracle_minus_valid", "<=", 0.03),
    ("false_not_graspable <= 0.03", "false_not_graspable", "<=", 0.03),
    ("seg_count_exact_fraction >= 0.8", "seg_count_exact_fraction", ">=", 0.8),
    ("purity >= 0.95", "purity", ">=", 0.95),
    ("coverage >= 0.9", "coverage", ">=", 0.9),
    ("ms_total_median <= 400", "ms_total_median", "<=", 400.0),
)
#: Why a heap's best grasp is not valid, besides the judge's :data:`graspsearch.bench.judge.KINDS`: no
#: plan at all, or a plan for a segment that is no true object.
HEAP_KINDS: tuple[str, ...] = ("not_planned", "no_true_object")


@dataclass(frozen=True)
class HeapsBenchParams:
    """What the heaps benchmark builds and how it measures."""

    n_min: int = 4  #: fewest objects per heap
    n_max: int = 8  #: most objects per heap
    seed: int = 0  #: heap i uses the generator seeded (seed, i)
    k: int = 3  #: grasps asked for
    min_visible: int = 50  #: merged vertices an object needs to count as visible
    oracle_points: int = 600  #: the oracle's samples on each object's surface
    oracle_approach: int = 16  #: the oracle's approach directions per closing line

    def __post_init__(self) -> None:
        if not (1 <= self.n_min <= self.n_max):
            raise ValueError(f"need 1 <= n_min <= n_max, got {self.n_min}, {self.n_max}")
        if self.k < 1 or self.min_visible < 1 or self.oracle_points < 1 or self.oracle_approach < 1:
            raise ValueError("k, min_visible, oracle_points and oracle_approach must be >= 1")


def object_set(
    objects_dir: str | Path | None = None,
    *,
    units: str = "m",
    builtin: bool = True,
    cache_dir=None,
    progress: Callable | None = None,
) -> tuple:
    """The parts heaps are drawn from: the built-in kinds (unless ``builtin`` is False) and every mesh
    file of ``objects_dir`` (the default shared directory when None and present;
    :func:`graspsearch.bench.objectset.load_parts`, the files in ``units``, decompositions kept in
    ``cache_dir``; ``progress`` wraps the iterator over its files)."""
    from .objectset import builtin_parts, default_objects_dir, load_parts

    d = Path(objects_dir) if objects_dir is not None else default_objects_dir()
    if objects_dir is not None and not Path(objects_dir).is_dir():
        raise ValueError(f"objects directory {str(objects_dir)!r} does not exist")
    shared = load_parts(d, units=units, cache_dir=cache_dir, progress=progress) if d is not None else ()
    return (tuple(builtin_parts()) if builtin else ()) + tuple(shared)


def free_objects(heap: Heap, rests: set) -> list[int]:
    """Indices (into ``heap.objects``) of the objects nothing rests on, highest top first; ``rests`` are
    (a, b) id pairs: a rests on b."""
    below = {b for _, b in rests}
    idx = [i for i, o in enumerate(heap.objects) if o.id not in below]
    return sorted(idx, key=lambda i: -float(heap.objects[i].mesh.bounds[1, 2]))


def target_object(heap: Heap, vertex_ids: np.ndarray, truth: np.ndarray) -> int | None:
    """Index into ``heap.objects`` of the true object a segment is: the majority true label of its
    scene vertices ``vertex_ids`` (``truth`` (n,) int32 per scene vertex); None when none is an object."""
    lab = truth[vertex_ids]
    lab = lab[lab > 0]
    if len(lab) == 0:
        return None
    oid = int(np.bincount(lab).argmax())
    ids = [o.id for o in heap.objects]
    return ids.index(oid) if oid in ids else None


def failure_kinds(rows: Sequence[dict]) -> dict[str, int]:
    """How many heaps' best grasps failed on each kind (``judge_kind`` of the rows whose best grasp is not
    valid): the judge's :data:`graspsearch.bench.judge.KINDS` and :data:`HEAP_KINDS`, only those that
    occur, in that order."""
    from .judge import KINDS

    kinds = [r["judge_kind"] for r in rows if not r["valid"]]
    return {k: kinds.count(k) for k in HEAP_KINDS + KINDS if k in kinds}


def measure(
    heaps: int = 30,
    *,
    params: HeapsBenchParams | None = None,
    objects_dir: str | Path | None = None,
    parts: Sequence | None = None,
    planner: Planner | None = None,
    progress: Callable | None = None,
) -> dict:
    """Build, plan and judge ``heaps`` heaps; returns the benchmark's numbers (keys :data:`KEYS` first,
    then ``per_heap`` rows, ``settle`` summaries and ``rejected_by_reason``).

    ``parts`` overrides the object set (else :func:`object_set` of ``objects_dir``); ``progress`` wraps
    the heap iterator (e.g. ``tqdm``).
    """
    from .judge import Judge, oracle

    bp = params or HeapsBenchParams()
    if isinstance(heaps, bool) or not isinstance(heaps, int) or heaps < 1:
        raise ValueError(f"heaps must be an integer >= 1, got {heaps!r}")
    parts = tuple(parts) if parts is not None else object_set(objects_dir)
    if not parts:
        raise ValueError("the object set holds no parts")
    # a set of fewer parts than a heap holds (a bin of one kind of part) is drawn with replacement
    replace = len(parts) < bp.n_max
    planner = planner if planner is not None else Planner()
    # Every heap is planned before any is judged. Judged in between, the same plans took 1.4 times as
    # long (median heap, 30 heaps): the judge's and the oracle's work slows the next plan, which a
    # service worker, doing only plans, never pays. The judging draws no number from the planner's
    # generators, so the plans are the same either way.
    planned = []
    it = range(heaps) if progress is None else progress(range(heaps))
    for h in it:  # one step per heap: build, render, plan, score the segmentation
        rng = np.random.default_rng([bp.seed, h])
        heap, res = make_heap_of(parts, int(rng.integers(bp.n_min, bp.n_max + 1)), rng, replace=replace)
        rendered = simulate_views(heap, rng)
        views = [v for v, _ in rendered]
        sp = planner.plan_scene(views, k=bp.k, rng=rng)
        plan, seg = sp.plan, sp.segmentation
        mp = planner.merge_params
        merged = merge_views(views) if mp is None else merge_views(views, mp)  # for the source pixels
        if merged.mesh.n_vertices != seg.scene.n_vertices:
            raise RuntimeError("merging the same views twice gave different meshes")
        truth = truth_labels(merged, [lab for _, lab in rendered])
        sc = segmentation_scores(seg.labels, truth, bp.min_visible)
        visible = np.bincount(truth[truth > 0], minlength=len(heap.objects) + 2)
        n_visible = int((visible >= bp.min_visible).sum())
        row = {
            "heap": h,
            "parts": [o.name for o in heap.objects],
            "n_objects": len(heap.objects),
            "n_visible": n_visible,
            "n_segments": len(seg.objects),
            "purity": sc["purity"],
            "coverage": sc["coverage"],
            "status": plan.status,
            "planner_reason": plan.reason,
            "rejected": dict(plan.rejected),
            "ms_total": float(plan.timings_ms.get("total", 0.0)),
            "settle": settle_report(res),
            "valid": False,
            "judge_reason": "",
            "judge_kind": "" if plan.status == "ok" and plan.grasps else "not_planned",
            "target_object": None,
        }
        target = None
        if plan.status == "ok" and plan.grasps:
            target = target_object(heap, seg.by_id(plan.target).vertex_ids, truth)
        planned.append((h, heap, plan, target, row))
    rows = []
    for h, heap, plan, ti, row in planned:  # then judge each heap's plan and run its oracle
        judge = Judge([o.mesh for o in heap.objects], planner.gripper, base_z=heap.base_z)
        row["grasps_valid"] = []  # every returned grasp, best first
        row["grasps_flat"] = [bool(g.flat_contacts) for g in plan.grasps]  # the same order
        if plan.status == "ok" and plan.grasps:
            row["target_object"] = None if ti is None else heap.objects[ti].name
            if ti is None:
                row["judge_reason"] = "the grasped segment is no true object"
                row["judge_kind"] = "no_true_object"
                row["grasps_valid"] = [False] * len(plan.grasps)
            else:
                poses = np.stack([g.pose for g in plan.grasps])
                verdicts = judge.judge_many(poses, np.array([g.width for g in plan.grasps]), target=ti)
                j = verdicts[0]
                row["valid"] = bool(j.valid)
                row["judge_reason"] = j.reason
                row["judge_kind"] = j.kind
                row["judge_mu"] = float(j.mu)
                row["grasps_valid"] = [bool(v.valid) for v in verdicts]
        free = free_objects(heap, support_pairs(heap))
        row["free_objects"] = [heap.objects[i].name for i in free]
        row["oracle_graspable"] = False
        row["oracle_object"] = None
        # the oracle's own generator: its samples do not depend on how many numbers the planner drew
        orng = np.random.default_rng([bp.seed, h, 1])
        for i in free:  # one oracle per free object, until one is graspable
            orc = oracle(judge, i, rng=orng, n_points=bp.oracle_points, n_approach=bp.oracle_approach)
            if orc.graspable:
                row["oracle_graspable"] = True
                row["oracle_object"] = heap.objects[i].name
                break
        rows.append(row)
    return _summary(rows)


def _summary(rows: list[dict]) -> dict:
    n = len(rows)
    ms = np.array([r["ms_total"] for r in rows])
    planned = [r["status"] == "ok" for r in rows]
    out: dict = {
        "heaps": n,
        "objects_per_heap": float(np.mean([r["n_objects"] for r in rows])),
        "seg_count_exact_fraction": float(np.mean([r["n_segments"] == r["n_visible"] for r in rows])),
        "purity": float(np.mean([r["purity"] for r in rows])),
        "coverage": float(np.mean([r["coverage"] for r in rows])),
        "planned_fraction": float(np.mean(planned)),
        "valid_fraction": float(np.mean([r["valid"] for r in rows])),
        "oracle_graspable_fraction": float(np.mean([r["oracle_graspable"] for r in rows])),
        "false_not_graspable": float(
            np.mean([(not p) and r["oracle_graspable"] for p, r in zip(planned, rows, strict=True)])
        ),
        "ms_total_median": float(np.median(ms)),
        "ms_total_p90": float(np.percentile(ms, 90)),
    }
    returned = [v for r in rows for v in r["grasps_valid"]]
    out["returned_grasps"] = len(returned)
    out["returned_valid_fraction"] = float(np.mean(returned)) if returned else 0.0
    best = [(r["grasps_flat"][0], r["valid"]) for r in rows if r["grasps_flat"]]
    flat = [v for f, v in best if f]
    curved = [v for f, v in best if not f]
    out["best_flat"] = len(flat)
    out["best_flat_valid_fraction"] = float(np.mean(flat)) if flat else 0.0
    out["best_curved_valid_fraction"] = float(np.mean(curved)) if curved else 0.0
    out["failures_by_kind"] = failure_kinds(rows)
    for key, flags in (
        ("valid_fraction", [r["valid"] for r in rows]),
        ("oracle_graspable_fraction", [r["oracle_graspable"] for r in rows]),
    ):
        out[f"{key}_ci95"] = [round(x, 4) for x in wilson_interval(int(sum(flags)), n)]
    out["goals"] = goals(out)
    out["settle_at_rest_fraction"] = float(np.mean([r["settle"]["at_rest"] for r in rows]))
    out["settle_max_penetration_mm"] = float(max(r["settle"]["max_penetration_mm"] for r in rows))
    out["settle_min_height_mm"] = float(min(r["settle"]["min_height_mm"] for r in rows))
    # the fastest body at the end of the heaps not at rest, along its path and in spin (0 when all are)
    for key in ("max_speed_mm_s", "max_spin_rad_s"):
        out[f"settle_unrested_{key}"] = float(
            max((r["settle"][key] for r in rows if not r["settle"]["at_rest"]), default=0.0)
        )
    rej: dict[str, int] = {}
    for r in rows:
        for k, v in r["rejected"].items():
            rej[k] = rej.get(k, 0) + int(v)
    out["rejected_by_reason"] = rej
    out["failures"] = [
        {
            k: r.get(k)
            for k in (
                "heap",
                "parts",
                "n_visible",
                "n_segments",
                "status",
                "planner_reason",
                "target_object",
                "judge_reason",
                "judge_kind",
                "oracle_graspable",
                "oracle_object",
            )
        }
        for r in rows
        if not r["valid"] or r["n_segments"] != r["n_visible"]
    ]
    out["per_heap"] = rows
    return out


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of ``k`` successes in ``n`` trials (95 % for the default ``z``): where a
    fraction measured on a few dozen heaps may lie; ``(0.0, 1.0)`` for ``n == 0``."""
    if n <= 0:
        return 0.0, 1.0
    f = k / n
    centre = (f + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(f * (1 - f) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(max(centre - half, 0.0)), float(min(centre + half, 1.0))


def goals(summary: dict) -> dict[str, bool]:
    """Each of :data:`GOALS`, met or not, for a summary of :func:`measure` (its keys of :data:`KEYS`)."""
    value = dict(summary, oracle_minus_valid=summary["oracle_graspable_fraction"] - summary["valid_fraction"])
    out = {}
    for name, key, op, bound in GOALS:
        v = value[key]
        out[name] = bool(v >= bound - 1e-12 if op == ">=" else v <= bound + 1e-12)  # 27 / 30 is 0.9
    return out


# ---- the command line: `graspsearch bench heaps` ----


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--heaps", type=int, default=30, help="number of settled heaps (default 30)")
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as one JSON object")
    parser.add_argument("--seed", type=int, default=0, help="seed of the heaps (default 0)")
    add_object_arguments(parser, "heaps of the --objects files alone, without our own kinds")
    parser.add_argument("--min-objects", type=int, default=4, help="fewest objects per heap (default 4)")
    parser.add_argument("--max-objects", type=int, default=8, help="most objects per heap (default 8)")
    add_planner_file_argument(parser)


def run(args: argparse.Namespace) -> int:
    from ._report import progress as tqdm

    if args.heaps < 1 or not 1 <= args.min_objects <= args.max_objects:
        print("bench heaps: need --heaps >= 1 and 1 <= --min-objects <= --max-objects")
        return BAD_INPUT
    params = HeapsBenchParams(n_min=args.min_objects, n_max=args.max_objects, seed=args.seed)
    try:
        planner = Planner(**planner_settings(args))  # the defaults without --planner
        res = measure(
            args.heaps,
            params=params,
            planner=planner,
            parts=object_set(
                args.objects,
                units=args.units,
                builtin=not args.no_builtin,
                cache_dir=default_cache_dir(),
                progress=lambda it: tqdm(it, desc="parts", unit="part"),
            ),
            progress=lambda it: tqdm(it, desc="heaps", unit="heap"),
        )
    except ValueError as e:
        print(f"bench heaps: {e}")
        return BAD_INPUT
    settle = ("settle_at_rest_fraction", "settle_max_penetration_mm")
    settle += ("settle_unrested_max_speed_mm_s", "settle_unrested_max_spin_rad_s")
    print_values(res, KEYS + EXTRA_KEYS + ("valid_fraction_ci95", "oracle_graspable_fraction_ci95") + settle)
    width = max(len(name) for name in res["goals"]) + 1
    for name, met in res["goals"].items():
        print(f"goal {name:{width}s} {'met' if met else 'NOT MET'}")
    write_json(args.json, res)
    return OK if all(res["goals"].values()) else CHECK_FAILED
