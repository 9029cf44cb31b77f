"""Measurement of the scene stages (range views -> merged mesh -> segmented objects) on simulated heaps.

For each heap: three views of the default rig are rendered with ground truth, then triangulated, merged
and segmented (:func:`graspsearch.segment.scene_objects`), and measured against the truth:

- ``view_rms_mm`` / ``merged_rms_mm``: RMS distance (mm) to the true object surfaces of the object
  vertices in the overlap regions (places measured by two or more sensors), for the best single view
  and for the merged mesh;
- ``view_coverage`` / ``merged_coverage``: fraction of points sampled uniformly on the true object
  surfaces that have a vertex within 2 mm, best single view and merged mesh;
- ``purity`` / ``coverage``: for every visible object (at least ``min_visible`` merged vertices carry its
  ground-truth label) the largest segment whose majority label it is: the fraction of that segment's
  vertices that are the object's (purity) and the fraction of the object's visible vertices in it
  (coverage, 0 when no segment matches);
- ``phantoms``: segments whose majority label is the base plane or nothing, or an object that a larger
  segment already matched (over-segmentation).

Times are wall-clock milliseconds of triangulation, merging, segmentation and their sum.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from graspsearch.heap import Heap, HeapParams, make_heap, sample_surface
from graspsearch.merge import MergeParams, MergeResult
from graspsearch.segment import Segmentation, SegmentParams, scene_objects
from graspsearch.sensors import default_rig, simulate_views

from ..commands.exit import BAD_INPUT, OK
from ._report import add_heap_arguments, print_values, write_json

__all__ = [
    "KEYS",
    "SceneBenchParams",
    "measure_heap",
    "score_scene",
    "run_scene_bench",
    "segmentation_scores",
    "truth_labels",
    "configure",
    "run",
]

KEYS = (
    "heaps",
    "view_rms_mm",
    "merged_rms_mm",
    "view_coverage",
    "merged_coverage",
    "purity",
    "coverage",
    "phantoms_per_heap",
    "ms_triangulate",
    "ms_merge",
    "ms_segment",
    "ms_total",
)


@dataclass(frozen=True)
class SceneBenchParams:
    """What the scene benchmark simulates and how it measures."""

    n_min: int = 4  #: fewest objects per heap
    n_max: int = 8  #: most objects per heap
    seed: int = 0  #: heap i uses seed (seed, i)
    workspace_half: float = 0.2  #: metres, half-width of the square work area around the heap centre
    coverage_tol: float = 0.002  #: metres, "covered" distance
    n_truth_samples: int = 20000  #: points sampled on the true object surfaces for coverage
    min_visible: int = 50  #: an object needs this many merged vertices to count as visible
    known_base: bool = False  #: give segmentation the true base plane instead of RANSAC
    merge: MergeParams | None = None  #: merging parameters (the workspace is set around each heap)
    segment: SegmentParams | None = None  #: segmentation parameters


def workspace(heap: Heap, half: float) -> tuple[float, float, float, float, float, float]:
    cx, cy = heap.center
    return (cx - half, cx + half, cy - half, cy + half, heap.base_z - 0.02, heap.base_z + 0.5)


def truth_labels(merged: MergeResult, labels: list[np.ndarray]) -> np.ndarray:
    """(n,) int32 ground-truth label of every merged vertex, from the label image of its source view."""
    out = np.empty(len(merged.source_view), dtype=np.int32)
    for j, lab in enumerate(labels):  # one step per view
        sel = merged.source_view == j
        out[sel] = lab.reshape(-1)[merged.source_pixel[sel]]
    return out


def segmentation_scores(pred: np.ndarray, truth: np.ndarray, min_visible: int = 50) -> dict[str, float]:
    """Purity, coverage (means over visible objects) and phantom count of a vertex labelling.

    ``pred`` (n,) segment ids (>= 1 objects), ``truth`` (n,) true object ids (>= 1 objects).
    """
    kp = int(max(pred.max(), 0)) + 1
    kt = int(max(truth.max(), 0)) + 2
    t = np.where(truth > 0, truth, 0)
    seg = pred > 0
    # contingency table segment x truth (truth 0 = base or nothing)
    table = np.bincount(pred[seg].astype(np.int64) * kt + t[seg], minlength=kp * kt).reshape(kp, kt)
    visible = np.bincount(t[truth > 0], minlength=kt)
    seg_size = table.sum(axis=1)
    major = np.argmax(table, axis=1)
    purities, coverages = [], []
    matched = set()
    phantoms = 0
    for s in np.argsort(-seg_size, kind="stable"):  # segments, largest first
        if s == 0 or seg_size[s] == 0:
            continue
        o = int(major[s])
        if o == 0 or o in matched or visible[o] < min_visible:
            phantoms += 1
            continue
        matched.add(o)
    for o in np.flatnonzero(visible >= min_visible):  # visible objects
        if o == 0:
            continue
        cand = np.flatnonzero((major == o) & (seg_size > 0))
        cand = cand[cand > 0]
        if len(cand) == 0:
            coverages.append(0.0)
            continue
        s = cand[np.argmax(table[cand, o])]
        purities.append(table[s, o] / seg_size[s])
        coverages.append(table[s, o] / visible[o])
    return {
        "purity": float(np.mean(purities)) if purities else 0.0,
        "coverage": float(np.mean(coverages)) if coverages else 0.0,
        "phantoms": float(phantoms),
        "n_visible": float(len(coverages)),
    }


def _distance_scene(heap: Heap):
    import open3d as o3d

    sm = heap.scene_mesh()
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(
        o3d.core.Tensor(np.asarray(sm.vertices, np.float32)), o3d.core.Tensor(np.asarray(sm.faces, np.uint32))
    )
    return lambda pts: rc.compute_distance(o3d.core.Tensor(np.asarray(pts, np.float32))).numpy()


def _coverage(tree_pts: np.ndarray, samples: np.ndarray, tol: float) -> float:
    from scipy.spatial import cKDTree

    if len(tree_pts) == 0:
        return 0.0
    d, _ = cKDTree(tree_pts).query(samples, distance_upper_bound=tol)
    return float(np.isfinite(d).mean())


def measure_heap(heap: Heap, rng: np.random.Generator, bp: SceneBenchParams) -> dict[str, float]:
    """All measurements of one heap (see the module docstring)."""
    rig = default_rig((heap.center[0], heap.center[1], heap.base_z))
    rendered = simulate_views(heap, rng, rig)
    views = [v for v, _ in rendered]
    labels = [lab for _, lab in rendered]
    mp = dataclasses.replace(bp.merge or MergeParams(), workspace=workspace(heap, bp.workspace_half))
    seg, merged = scene_objects(
        views, merge_params=mp, segment_params=bp.segment, base_z=heap.base_z if bp.known_base else None
    )
    return score_scene(heap, rng, bp, merged, seg, labels)


def score_scene(
    heap: Heap,
    rng: np.random.Generator,
    bp: SceneBenchParams,
    merged: MergeResult,
    seg: Segmentation,
    labels: list[np.ndarray],
) -> dict[str, float]:
    """The measurements of one heap from its merge and segmentation results and label images."""
    dist = _distance_scene(heap)
    sm = heap.scene_mesh()
    samples = sample_surface(np.asarray(sm.vertices), np.asarray(sm.faces), bp.n_truth_samples, rng)
    truth = truth_labels(merged, labels)
    ov = (merged.n_seen > 1) & (truth > 0)
    d = dist(merged.mesh.vertices[ov])
    merged_rms = float(np.sqrt(np.mean(d**2))) if len(d) else float("nan")
    merged_cov = _coverage(merged.mesh.vertices[truth > 0], samples, bp.coverage_tol)
    view_rms, view_cov = [], []
    for j, s in enumerate(merged.surfaces):  # one step per view
        lab = labels[j].reshape(-1)[s.pixel]
        seen = merged.surface_seen[j] > 1  # its vertices that another view also measures
        sel = seen & (lab > 0)
        dd = dist(s.vertices[sel])
        view_rms.append(float(np.sqrt(np.mean(dd**2))) if len(dd) else float("inf"))
        view_cov.append(_coverage(s.vertices[lab > 0], samples, bp.coverage_tol))
    sc = segmentation_scores(seg.labels, truth, bp.min_visible)
    tm = seg.timings_ms
    return {
        "view_rms_mm": 1e3 * min(view_rms),
        "merged_rms_mm": 1e3 * merged_rms,
        "view_coverage": max(view_cov),
        "merged_coverage": merged_cov,
        "purity": sc["purity"],
        "coverage": sc["coverage"],
        "phantoms": sc["phantoms"],
        "ms_triangulate": tm["triangulate"],
        "ms_merge": tm["merge"],
        "ms_segment": tm["segment"],
        "ms_total": tm["total"],
    }


def run_scene_bench(
    n_heaps: int, bp: SceneBenchParams | None = None, *, progress: Callable[[int], None] | None = None
) -> dict[str, float]:
    """Measure ``n_heaps`` heaps; returns the benchmark's JSON object (keys :data:`KEYS`).

    Quality numbers are means over heaps, times are medians per heap.
    """
    bp = bp or SceneBenchParams()
    if n_heaps < 1:
        raise ValueError(f"heaps must be >= 1, got {n_heaps}")
    rows = []
    for i in range(n_heaps):  # one step per heap
        rng = np.random.default_rng((bp.seed, i))
        heap = make_heap(int(rng.integers(bp.n_min, bp.n_max + 1)), rng, params=HeapParams())
        rows.append(measure_heap(heap, rng, bp))
        if progress is not None:
            progress(i + 1)
    col = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    out: dict[str, float] = {"heaps": n_heaps}
    for k in ("view_rms_mm", "merged_rms_mm", "view_coverage", "merged_coverage", "purity", "coverage"):
        out[k] = float(np.mean(col[k]))
    out["phantoms_per_heap"] = float(np.mean(col["phantoms"]))
    for k in ("ms_triangulate", "ms_merge", "ms_segment", "ms_total"):
        out[k] = float(np.median(col[k]))
    return out


# ---- the command line: `graspsearch bench scene` ----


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
    from graspsearch.merge import MergeParams
    from graspsearch.triangulate import TriangulateParams

    from ._report import progress as tqdm

    if args.heaps < 1 or not 1 <= args.min_objects <= args.max_objects:
        print("graspsearch bench scene: need --heaps >= 1 and 1 <= --min-objects <= --max-objects")
        return BAD_INPUT
    if args.stride is not None and args.stride < 1:
        print("graspsearch bench scene: need --stride >= 1")
        return BAD_INPUT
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
    return OK
