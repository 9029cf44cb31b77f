"""The whole pipeline: range views -> triangulate -> merge -> segment -> select -> search -> constraints.

A :class:`Planner` is built once per worker process from plain configuration (a gripper file or
:class:`~graspsearch.gripper.Gripper`, URDF text or path, tool frame name, the arm's base pose, and each
stage's frozen parameter dataclass); it holds the arm model and data. :meth:`Planner.plan` answers one
request on range views, :meth:`Planner.plan_scene` the same with the segmented merged scene it planned on
(a :class:`ScenePlan`, to draw or save), :meth:`Planner.plan_mesh` on one object given as a mesh.

Every answer is a :class:`graspsearch.result.Plan`: up to k grasps ranked by quality, or
``"not_graspable"`` with the prominent optima refused, counted by reason, and the reason in words.

Frames and units: world frame z up, metres; poses ``world_M_tool`` (4, 4).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from .collision import (
    PART_COLLISION,
    CollisionParams,
    FreeSpace,
    FreeSpaceParams,
    SceneCollider,
    gripper_radius,
)
from .constraints import ConstraintParams, Constraints
from .features import QualityParams, quality
from .gripper import Gripper, load_gripper
from .kinematics import Arm, IKParams
from .mesh import Mesh, edge_counts, estimate_cog, face_normals, simplify_clustered
from .result import REJECT_REASONS, Grasp, ObjectInfo, Plan, SearchStats
from .search import Accepted, TabuParams, in_region, pair_region, pairs_at_q_min, tabu_search

if TYPE_CHECKING:  # segmentation imports merging, which imports Open3D: only when views are planned on
    from .segment import Segmentation

__all__ = [
    "Planner",
    "PlannerConfig",
    "ScenePlan",
    "SearchOutcome",
    "ResampleParams",
    "HandFit",
    "hand_fit",
    "object_info",
    "search_mesh",
    "fitted_normals",
    "ring_cones",
    "UNTRIED",
    "PART_TABU",
    "PART_SWEEP",
]

STAGES: tuple[str, ...] = ("triangulate", "merge", "segment", "search", "constraints", "total")

#: The words a plan's reason carries when free objects were left untried for want of time (such a plan
#: answers its own request; with more time another object might have been grasped).
UNTRIED = "not tried within the time budget"

#: How :meth:`Planner.plan_mesh` searches a part's own mesh, as changes to the planner's tabu parameters
#: (its ``part_tabu`` unless given). A part's exact surface has many more prominent optima the hand cannot
#: take than the paper's objects (the part's own bumps under a finger; the band a millimetre or two high
#: that a flat part leaves the finger tips above the table): ``l = 10`` checks about twice as many of them
#: within the budget; later grasps keep their contacts 5 mm from earlier ones (10 mm left many 40-80 mm
#: parts without a third grasp).
PART_TABU: dict = {"l": 10, "distinct": 0.005}
#: After the tabu search on a part's own mesh ends with fewer than k grasps, :meth:`Planner.plan_mesh`
#: checks up to this many of the part's best pairs at q_min (every one there is:
#: :func:`graspsearch.search.pairs_at_q_min`) that the search left; 0 for none. The search reaches few of
#: the rare pairs the hand can take on an irregular part: on three development parts it missed, 9-82 of
#: their pairs at q_min passed every check, and the 23rd-34th of the opposed pairs checked, best first,
#: was one of them. On the 127 parts of ``bench parts``, three generator seeds each, 120 checks instead of
#: 60 gave 3 more parts a valid grasp and 14 more valid grasps in all, for 5 % more mean plan time.
PART_SWEEP = 120


@dataclass(frozen=True)
class HandFit:
    """Whether a part can fit between the fingers at all, measured before any search.

    width : metres, the part's smallest width found over the directions measured (the extent of up to
        :data:`FIT_VERTICES` of its hull's vertices: at most the true width along each)
    width_bound : metres, a lower bound of its smallest width over every direction (``width`` less what
        the sampling may have missed)
    max_contact_distance : metres, the widest contact distance the hand takes (``max_opening - clearance``)
    solidity : the part's volume over its convex hull's (1 for a convex part; NaN when the surface is not
        closed)
    fits : False only when the part is convex (solidity >= :data:`CONVEX_SOLIDITY`) and ``width_bound``
        exceeds ``max_contact_distance``: flat pads on a convex part touch it where they are tangent, so its
        whole width along the closing axis lies between them and no grasp exists.  A non-convex part may
        have a narrower handle, rim or knob to take: it is left to the search.
    """

    width: float
    width_bound: float
    max_contact_distance: float
    solidity: float
    fits: bool


#: The solidity (volume / convex hull volume) from which a part counts as convex for :func:`hand_fit`.
CONVEX_SOLIDITY = 0.97
#: The most hull-vertex x direction products :func:`hand_fit` spends on refining its bound.
FIT_BUDGET = 6_000_000
#: The most hull vertices :func:`hand_fit` measures (evenly chosen from the hull's)
FIT_VERTICES = 512


def _fibonacci_cap(axis: np.ndarray, n: int, angle: float) -> np.ndarray:
    """(n, 3) unit vectors spread evenly by area over the spherical cap of ``angle`` radians around the
    unit vector ``axis`` (the half sphere around z for ``angle = pi / 2``)."""
    k = np.arange(n) + 0.5
    cz = 1.0 - (1.0 - math.cos(angle)) * k / n
    r = np.sqrt(np.maximum(1.0 - cz * cz, 0.0))
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    local = np.column_stack([r * np.cos(phi), r * np.sin(phi), cz])
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return local @ np.vstack([e1, np.cross(axis, e1), axis])


def hand_fit(mesh: Mesh, gripper: Gripper, *, n_coarse: int = 1000, n_fine: int = 300) -> HandFit:
    """Whether ``mesh`` (world frame, metres) can fit the hand's opening: see :class:`HandFit`.

    The width along a unit vector u is the extent of the convex hull's vertices along it; it changes by at
    most ``2 R |u - v|`` between u and v (R: the hull's radius about its centroid).  It is measured along
    up to 2000 of the hull's face normals and ``n_coarse`` directions over the half sphere (every direction
    lies within ``2 sqrt(2 / n_coarse)`` radians of one: about 1.4 times the covering angle measured), and
    around each direction whose bound could still reach the hand's limit, ``n_fine`` more over a cap of
    that angle (while the work stays under :data:`FIT_BUDGET` vertex-direction products; beyond it the
    part is left to the search).
    Vectorised: 1-15 ms for hulls of a few hundred to a few thousand vertices.
    """
    from scipy.spatial import ConvexHull, QhullError

    limit = float(gripper.max_contact_distance)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    try:
        hull = ConvexHull(v)
    except (QhullError, ValueError):  # flat or degenerate: thin in some direction
        return HandFit(0.0, 0.0, limit, float("nan"), True)
    hv = v[hull.vertices]
    if len(hv) > FIT_VERTICES:  # a subset's width is at most the whole's: the bound stays a lower bound
        hv = hv[np.linspace(0, len(hv) - 1, FIT_VERTICES).astype(np.int64)]
    lip = 2.0 * float(np.linalg.norm(hv - hv.mean(axis=0), axis=1).max())  # metres per radian

    def widths(dirs: np.ndarray) -> np.ndarray:
        proj = hv @ dirs.T
        return proj.max(axis=0) - proj.min(axis=0)

    coarse = _fibonacci_cap(np.array([0.0, 0.0, 1.0]), n_coarse, 0.5 * math.pi)
    angle = 2.0 * math.sqrt(2.0 / n_coarse)
    w_coarse = widths(coarse)
    normals = hull.equations[:, :3]  # exact at a face-vertex minimum (a box's faces, say)
    normals = normals[np.linspace(0, len(normals) - 1, min(len(normals), 2000)).astype(np.int64)]
    width = float(min(w_coarse.min(), widths(normals).min()))
    low = w_coarse - lip * angle
    near = np.flatnonzero(low <= limit)
    if width <= limit or len(near) * n_fine * len(hv) > FIT_BUDGET:
        # narrow enough along a direction measured (it fits), or close to the limit in many directions:
        # the coarse bound is all that is needed, or all that is affordable (the part is left to the search)
        bound = float(low.min())
    else:
        bound = float(low.min()) if len(near) == 0 else float("inf")
        fine_angle = 2.0 * angle / math.sqrt(n_fine)
        for j in near:
            w_fine = widths(_fibonacci_cap(coarse[j], n_fine, angle))
            width = min(width, float(w_fine.min()))
            bound = min(bound, float(w_fine.min()) - lip * fine_angle)
        rest = np.setdiff1d(np.arange(n_coarse), near)
        if len(rest):
            bound = min(bound, float(low[rest].min()))
    bound = max(min(bound, width), 0.0)
    closed = bool(np.all(edge_counts(mesh.faces, mesh.n_vertices) == 2))
    solidity = float("nan")
    if closed and hull.volume > 0:
        tri = v[mesh.faces]
        volume = float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6.0
        solidity = abs(volume) / float(hull.volume)
    fits = not (bound > limit and solidity >= CONVEX_SOLIDITY)
    return HandFit(width, bound, limit, solidity, fits)


@dataclass(frozen=True)
class SearchOutcome:
    """What the search with step (E) gave on one object (before it becomes a :class:`Plan`).

    grasps : accepted grasps, best first; rejected : prominent optima refused, by reason (every key of
    :data:`~graspsearch.result.REJECT_REASONS`); stats : the search's counters; reason : the search's
    own reason in words ("" when it found k grasps); ms : {"search": ms, "constraints": ms}; swept : what
    the check of the best pairs at q_min after the search gave, or that a finer surface has no pair at
    q_min, in words ("" when neither applies).
    """

    grasps: tuple[Grasp, ...]
    rejected: dict[str, int]
    stats: SearchStats
    reason: str
    ms: dict[str, float]
    swept: str = ""


@dataclass(frozen=True)
class PlannerConfig:
    """Everything a worker needs to build a :class:`Planner`: plain values only (picklable, no models)."""

    gripper: Gripper | str | None = None  #: a Gripper, a gripper JSON path, or None for the default
    urdf: str | None = None  #: URDF text or path; None for the shipped default arm
    tool_frame: str = "tool0"  #: the URDF frame the gripper is mounted on
    world_M_base: tuple | None = None  #: (4, 4) nested sequence; None for the default base pose
    reachability: bool = True  #: False skips the arm (collision only)


@dataclass(frozen=True)
class ResampleParams:
    """How an object's surface is prepared for the search.

    Range data gives thousands of vertices per object, 1-2 mm apart, with noisy normals; the paper's
    objects had 437-744 vertices. The object is searched on a vertex clustering of its surface with about
    ``vertices`` vertices (cell means, averaged normals); collision is still checked on the full scene.

    Normals of the searched surface are fitted to the ``normal_neighbours`` nearest data points of the
    object (the smallest principal axis of their scatter, oriented like the averaged normal): on
    simulated heaps this lifted the best reachable q of small flat objects from 0.75-0.94 to 0.95-0.99,
    as the oppositeness of two contacts is only as good as their normals.

    The centre of gravity is the object mesh's own: segmentation estimates it down to the object's own
    lowest point (:class:`graspsearch.segment.SegmentParams` ``cog_own_base``), so an object resting on
    others does not get a centre of gravity centimetres too low. ``own_base`` re-estimates it that way
    here, for meshes that come from elsewhere with an estimate down to a lower plane.
    """

    vertices: int = 800  #: target vertex count of the searched surface; 0 searches the full mesh
    min_cell: float = 0.0015  #: metres: never cluster finer than this
    own_base: bool = False  #: re-estimate the centre of gravity down to the object's lowest point
    normal_neighbours: int = 32  #: data points per fitted normal; 0 keeps the averaged normals
    #: fit each normal a second time to only the neighbours whose first normal is within acos(this) of
    #: its own (:func:`fitted_normals`); 0 fits once
    normal_same_side_cos: float = 0.8
    #: when the search finds no grasp, search once more on a finer resampling of about this many vertices
    #: (the full mesh when it has fewer); 0 for no second search
    retry_vertices: int = 2400
    #: give each vertex of the searched surface the normal cone of its 1-ring (:func:`ring_cones`) in
    #: every round over a scene's objects; see ``cone_rounds`` for the first rounds only
    ring_cones: bool = False
    #: when a part given as its own mesh (:meth:`Planner.plan_mesh`) has no grasp, search it once more
    #: with every edge longer than this times its mean edge split (about 2.7 times the vertices, each on
    #: the part's surface; :func:`graspsearch.meshfile.refine_part`); 0 for no second search. On the 20
    #: development parts the oracle could grasp and the planner could not, 1.0 found a valid grasp on 7 of
    #: 12 tried, at 0.3-0.7 s more for each part that needs it
    part_retry_edge: float = 1.0
    #: rounds over a scene's candidate objects: when none is graspable, each is searched again from fresh
    #: starts (a new random sample of opposed pairs, :class:`graspsearch.search.TabuParams` ``seeds``)
    #: while the budget lasts; 1 for one round. The search is random, so an object missed in one round
    #: is often found in the next (on 30 settled heaps of real parts, see the README)
    scene_rounds: int = 3
    #: the first this many rounds search with the 1-ring normal cones (``ring_cones``), the later ones
    #: without. A contact where the fitted normals turn within a few millimetres often lies on a facet or
    #: an edge tilted from the fit, which the finger touches instead; with the cones the search prefers
    #: flat contacts and returns fewer grasps that do not hold, and the later rounds still find a grasp
    #: where only curved contacts are left. On 30 settled heaps of real parts (``bench heaps``): cones in
    #: no round 24 valid of 27 grasps returned; in every round 21 of 21 but grasps on only 21 heaps; in the
    #: first of three rounds 26 of 27 (README, Measured)
    cone_rounds: int = 1
    #: a scene object's grasps are taken at once when its best grasp's quality reaches this; below it the
    #: next free objects of the round are searched as well and the best grasp of all is taken (None: the
    #: first object with a grasp). A grasp just above the search's ``q_min`` holds less often: on 150
    #: settled heaps of real parts, 26 of 34 returned grasps with q in [0.95, 0.96) held, 279 of 287 with
    #: q of 0.96 or more (README, Measured)
    scene_q_good: float | None = 0.96
    #: fit a scene object's normals to the full-resolution pixels behind its vertices (every pixel of each
    #: vertex's stride x stride block, :func:`graspsearch.merge.dense_points`) instead of to the vertices:
    #: four times the points at stride 2; on the steep sides of settled heaps' parts the share of normals
    #: within 20 degrees of the true faces rose from 0.64 to 0.81
    dense_normals: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.vertices, bool) or not isinstance(self.vertices, int) or self.vertices < 0:
            raise ValueError(f"resample.vertices must be an integer >= 0, got {self.vertices!r}")
        if not (isinstance(self.min_cell, int | float) and self.min_cell > 0):
            raise ValueError(f"resample.min_cell must be a number > 0, got {self.min_cell!r}")
        r = self.retry_vertices
        if isinstance(r, bool) or not isinstance(r, int) or r < 0:
            raise ValueError(f"resample.retry_vertices must be an integer >= 0, got {r!r}")
        k = self.normal_neighbours
        if isinstance(k, bool) or not isinstance(k, int) or k < 0 or 0 < k < 3:
            raise ValueError(f"resample.normal_neighbours must be 0 or an integer >= 3, got {k!r}")
        r = self.scene_rounds
        if isinstance(r, bool) or not isinstance(r, int) or r < 1:
            raise ValueError(f"resample.scene_rounds must be an integer >= 1, got {r!r}")
        c = self.cone_rounds
        if isinstance(c, bool) or not isinstance(c, int) or c < 0:
            raise ValueError(f"resample.cone_rounds must be an integer >= 0, got {c!r}")
        cs = self.normal_same_side_cos
        if isinstance(cs, bool) or not (isinstance(cs, int | float) and 0 <= cs < 1):
            raise ValueError(f"resample.normal_same_side_cos must be a number in [0, 1), got {cs!r}")
        e = self.part_retry_edge
        if isinstance(e, bool) or not (isinstance(e, int | float) and math.isfinite(e) and e >= 0):
            raise ValueError(f"resample.part_retry_edge must be a finite number >= 0, got {e!r}")
        g = self.scene_q_good
        if g is not None and (isinstance(g, bool) or not (isinstance(g, int | float) and 0 <= g <= 1)):
            raise ValueError(f"resample.scene_q_good must be None or a number in [0, 1], got {g!r}")


def fitted_normals(
    points: np.ndarray,
    normals: np.ndarray,
    data: np.ndarray,
    k: int,
    data_normals: np.ndarray | None = None,
    same_side_cos: float = 0.0,
) -> np.ndarray:
    """Unit normals at ``points`` (n, 3) fitted to their ``k`` nearest ``data`` points (m, 3): the
    eigenvector of the smallest eigenvalue of each neighbourhood's scatter, turned to agree with
    ``normals`` (n, 3). Returns (n, 3) float64; all in one batch (k-d tree query, batched ``eigh``).

    With ``same_side_cos`` > 0 (and ``data_normals`` (m, 3), the orientation of the data points) the fit
    is made twice: first as above, at the points and at the data points, then at each point again with
    only the neighbours whose first normal is within ``acos(same_side_cos)`` of the point's own. Near an
    edge, or where an object meets what it rests on, the plain fit tilts towards the other side; the
    second uses one side only."""
    k = min(int(k), len(data))
    tree = cKDTree(data)
    _, idx = tree.query(points, k=k)
    idx = idx.reshape(len(points), k)
    # np.take gathers the (n, k, 3) neighbourhoods about 5x faster than fancy indexing (same values)
    nb = np.take(data, idx, axis=0)
    first = _plane_normals(nb, normals)
    if same_side_cos <= 0 or data_normals is None:
        return first
    _, didx = tree.query(data, k=k)
    at_data = _plane_normals(np.take(data, didx.reshape(len(data), k), axis=0), data_normals)
    same = np.einsum("nkj,nj->nk", np.take(at_data, idx, axis=0), first) > same_side_cos
    return _plane_normals(nb, first, same)


def _plane_normals(nb: np.ndarray, orient: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
    """The least-spread direction of each neighbourhood ``nb`` (n, k, 3), of its points where ``keep``
    (n, k) when given, turned to agree with ``orient`` (n, 3); ``orient`` where fewer than 3 are kept."""
    w = np.ones(nb.shape[:2]) if keep is None else keep.astype(np.float64)
    sw = w.sum(axis=1)
    mu = np.einsum("nk,nkj->nj", w, nb) / np.maximum(sw, 1.0)[:, None]
    dev = nb - mu[:, None, :]
    _, vec = np.linalg.eigh(np.einsum("nk,nki,nkj->nij", w, dev, dev))
    n = vec[:, :, 0]
    n = n * np.where(np.einsum("ij,ij->i", n, orient) < 0, -1.0, 1.0)[:, None]
    return np.where((sw >= 3)[:, None], n, orient)


def ring_cones(normals: np.ndarray, indptr: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Normal cones of a surface whose normals were fitted to data: at each vertex half the largest angle
    between its normal and those of its 1-ring neighbours (CSR ``indptr``, ``indices``), radians, (n,).

    Fitted normals are smooth, so a crease shows as neighbours a few millimetres apart whose normals
    differ: a flat pad there may rest on either side (as :func:`graspsearch.meshfile.contact_cones` says
    of a part's exact faces)."""
    n = len(normals)
    rows = np.repeat(np.arange(n), np.diff(indptr))
    cos = np.einsum("ij,ij->i", normals[rows], normals[indices])
    worst = np.ones(n)
    np.minimum.at(worst, rows, np.clip(cos, -1.0, 1.0))
    return 0.5 * np.arccos(worst)


def search_mesh(
    mesh: Mesh, params: ResampleParams | None = None, data: tuple[np.ndarray, np.ndarray] | None = None
) -> Mesh:
    """The surface the search runs on: ``mesh`` clustered to about ``params.vertices`` vertices (on a grid
    of cell ``sqrt(area / vertices)``) unless it is already that small, with normals fitted to the data
    (``params.normal_neighbours``): ``data`` ``(points (m, 3), normals (m, 3))``, the object's
    measurements at full resolution with their outward orientation (:func:`graspsearch.merge.
    dense_points`), else the mesh's own vertices; the centre of gravity is ``mesh.cog``, or re-estimated
    down to the object's own lowest point when ``params.own_base``."""
    p = params if params is not None else ResampleParams()
    v, f = mesh.vertices, mesh.faces
    cog = estimate_cog(v, f, float(v[:, 2].min())) if p.own_base else mesh.cog
    if p.normal_neighbours:
        # the clustering and the fitted normals depend on neither the cones nor the round: kept with the
        # mesh (and the data they were fitted to) for the next round over a scene's objects
        key = ("pipeline", "search_mesh", p.vertices, p.min_cell, p.own_base, p.normal_neighbours)
        key += (p.normal_same_side_cos,)
        pts = None if data is None or len(data[0]) < 3 else data[0]
        kept = mesh.memo(key, dict)
        if "out" not in kept or kept["data"] is not pts:
            kept.clear()
            out = _clustered(mesh, p, cog)
            src, orient = (v, mesh.normals) if pts is None else data
            kept.update(
                data=pts,
                out=out,
                normals=fitted_normals(
                    out.vertices, out.normals, src, p.normal_neighbours, orient, p.normal_same_side_cos
                ),
            )
        out, nrm = kept["out"], kept["normals"]
        cone = ring_cones(nrm, out.adj_indptr, out.adj_indices) if p.ring_cones else False
        return Mesh.from_arrays(out.vertices, out.faces, nrm, base_z=out.base_z, cog=cog, normal_cone=cone)
    out = _clustered(mesh, p, cog)
    if out is mesh and p.own_base:
        return Mesh.from_arrays(v, f, mesh.normals, base_z=mesh.base_z, cog=cog)
    return out


def _clustered(mesh: Mesh, p: ResampleParams, cog: np.ndarray) -> Mesh:
    """``mesh`` clustered to about ``p.vertices`` vertices, or ``mesh`` itself when it is that small (or
    the clustering leaves too few)."""
    v, f = mesh.vertices, mesh.faces
    if p.vertices and mesh.n_vertices > 1.25 * p.vertices:
        _, area = face_normals(v, f)
        cell = max(float(np.sqrt(area.sum() / p.vertices)), p.min_cell)
        try:
            small = simplify_clustered(mesh, cell, cog=cog)
        except ValueError:
            small = None
        if small is not None and small.n_vertices >= 0.25 * p.vertices:
            return small
    return mesh


def object_info(mesh: Mesh, id: int = 0, rank: int = 0) -> ObjectInfo:
    """An :class:`ObjectInfo` for one object mesh (no support relations)."""
    v = mesh.vertices
    return ObjectInfo(
        id=int(id),
        rank=int(rank),
        n_vertices=mesh.n_vertices,
        centroid=v.mean(axis=0),
        cog=np.asarray(mesh.cog, dtype=np.float64).copy(),
        bbox_min=v.min(axis=0),
        bbox_max=v.max(axis=0),
        top_z=float(v[:, 2].max()),
    )


@dataclass(frozen=True, eq=False)
class ScenePlan:
    """A plan with the scene it was made on (what :meth:`Planner.plan_scene` returns).

    Attributes
    ----------
    plan : the plan
    segmentation : the segmented merged scene the plan was made on: ``segmentation.scene`` is the merged
        surface (metres, world frame), ``segmentation.labels`` (n,) int32 its per-vertex segment labels,
        and ``plan.target`` is one of those labels
    """

    plan: Plan
    segmentation: Segmentation


def _ms(t0: float) -> float:
    return 1e3 * (time.perf_counter() - t0)


class Planner:
    """Grasp planner for one gripper and one arm; build once per worker process.

    Parameters
    ----------
    gripper : :class:`Gripper`, path of a gripper JSON file, or None for the shipped default
    urdf : URDF text or path, or None for the shipped default arm
    tool_frame : URDF frame of the flange the gripper is mounted on
    world_M_base : (4, 4) arm base pose in the world; None for the default (heaps around the origin lie
        well inside the reach)
    arm : True to build the arm from ``urdf``/``tool_frame``/``world_M_base``, an :class:`Arm` (its tool
        frame must already be the gripper's), or None / False to skip reachability
    free_space : with range views, refuse grippers reaching into occluded space (behind what the views saw);
        True for the default :class:`FreeSpaceParams`, False to skip
    fallback : with ``target=None``, when the selected object is not graspable, how many of the next
        objects that nothing rests on to try (in rank order), grasping the first graspable one (the first
        whose best grasp reaches ``ResampleParams.scene_q_good``, else the best of them); None (the
        default) tries every free object, within the time budget of :meth:`plan_scene`
    part_collision : the collision margins of :meth:`plan_mesh` (a part's own mesh: exact, smaller
        margins; :data:`graspsearch.collision.PART_COLLISION`)
    part_tabu : the tabu search's parameters in :meth:`plan_mesh`; default ``tabu`` with the changes of
        :data:`PART_TABU`
    part_sweep : in :meth:`plan_mesh`, how many of the part's best pairs at q_min to check after
        a search that found fewer than k grasps (:data:`PART_SWEEP`; 0 for none)
    quality, tabu, constraints, collision, ik, resample, merge, segment : each stage's parameters; the
        quality's opening range is always taken from the gripper (``[min_opening, max_opening -
        clearance]``), and so is the finger clearance its height feature asks for above the base plane
        (``clear_tip``: the finger tip beyond the pad; ``clear_side``: the finger's thickness and half the
        clearance; ``clear_margin``: the collision check's plane margin and inflation, those of
        ``part_collision`` in :meth:`plan_mesh`)

    Raises
    ------
    ValueError
        bad gripper file, unknown URDF path, URDF without the tool frame, bad pose (the message names it).
    """

    def __init__(
        self,
        gripper: Gripper | str | Path | None = None,
        urdf: str | Path | None = None,
        tool_frame: str = "tool0",
        world_M_base: np.ndarray | None = None,
        *,
        arm: bool | Arm | None = True,
        quality: QualityParams | None = None,
        tabu: TabuParams | None = None,
        constraints: ConstraintParams | None = None,
        collision: CollisionParams | None = None,
        part_collision: CollisionParams | None = None,
        part_tabu: TabuParams | None = None,
        part_sweep: int = PART_SWEEP,
        ik: IKParams | None = None,
        resample: ResampleParams | None = None,
        fallback: int | None = None,
        free_space: FreeSpaceParams | bool = True,
        merge=None,
        segment=None,
    ) -> None:
        self.gripper = load_gripper(gripper)
        g = self.gripper
        q = quality if quality is not None else QualityParams()
        self.tabu = tabu if tabu is not None else TabuParams()
        self.constraint_params = constraints if constraints is not None else ConstraintParams()
        self.collision_params = collision if collision is not None else CollisionParams()
        self.part_collision_params = part_collision if part_collision is not None else PART_COLLISION
        self.part_tabu = part_tabu if part_tabu is not None else replace(self.tabu, **PART_TABU)
        if isinstance(part_sweep, bool) or not isinstance(part_sweep, int) or part_sweep < 0:
            raise ValueError(f"part_sweep must be an integer >= 0, got {part_sweep!r}")
        self.part_sweep = part_sweep
        c = self.collision_params
        self.quality = replace(
            q,
            min_opening=g.min_opening,
            max_opening=g.max_contact_distance,
            clear_tip=g.pad_from_tip,
            clear_side=g.finger_thickness + 0.5 * g.clearance,
            clear_margin=c.plane_margin + c.inflate,
        )
        self.resample = resample if resample is not None else ResampleParams()
        bad = isinstance(fallback, bool) or not isinstance(fallback, int) or fallback < 0
        if fallback is not None and bad:
            raise ValueError(f"fallback must be None or an integer >= 0, got {fallback!r}")
        self.fallback = fallback
        if free_space is True:
            free_space = FreeSpaceParams()
        self.free_space_params = free_space if isinstance(free_space, FreeSpaceParams) else None
        self.merge_params = merge
        self.segment_params = segment
        if isinstance(arm, Arm):
            self.arm: Arm | None = arm
        elif arm:
            self.arm = Arm(
                urdf,
                tool_frame=tool_frame,
                world_M_base=world_M_base,
                flange_M_tool=np.linalg.inv(g.tool_M_flange()),
                params=ik,
            )
        else:
            self.arm = None

    @classmethod
    def from_config(cls, config: PlannerConfig, **params) -> Planner:
        """Build from a :class:`PlannerConfig` (what the service sends to its workers)."""
        base = None if config.world_M_base is None else np.asarray(config.world_M_base, dtype=np.float64)
        return cls(
            config.gripper,
            config.urdf,
            config.tool_frame,
            base,
            arm=config.reachability,
            **params,
        )

    # -- the stages ---------------------------------------------------------------------------------
    def _search(
        self,
        mesh: Mesh,
        collider,
        object_id: int,
        k: int,
        away,
        rng: np.random.Generator,
        free=None,
        resample: bool = True,
        quality_params: QualityParams | None = None,
        tabu: TabuParams | None = None,
        cones: bool = False,
        sweep: int = 0,
        dense: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        """Tabu search on ``mesh`` (resampled, unless ``resample`` is false: a part's surface already
        prepared for the search, with the 1-ring normal cones when ``cones`` and normals fitted to the
        ``dense`` data when given, see :func:`search_mesh`) with the constraints as step (E); with fewer
        than ``k`` grasps, up to ``sweep`` more of its pairs at q_min checked
        (:func:`graspsearch.search.pairs_at_q_min`).

        Returns a :class:`SearchOutcome`.
        """
        t0 = time.perf_counter()
        check = Constraints(
            self.gripper, collider, self.arm, self.constraint_params, away=away, rng=rng, free_space=free
        )
        p = replace(self.resample, ring_cones=True) if cones else self.resample
        qp = self.quality if quality_params is None else quality_params
        tp = replace(self.tabu if tabu is None else tabu, k=int(k))
        smesh = search_mesh(mesh, p, dense) if resample else mesh
        res = tabu_search(smesh, qp, tp, check=check, rng=rng)
        rejected = {r: int(res.rejected.get(r, 0)) for r in REJECT_REASONS}
        fine = replace(p, vertices=p.retry_vertices)
        retry = resample and p.retry_vertices > p.vertices > 0 and mesh.n_vertices > 1.25 * p.vertices
        finer = ""
        if not res.accepted and retry:
            # pairs reaching q_min are rare on the objects that fail (0-22 of ~350 000 on simulated heaps,
            # most of them colliding): a finer grid of contacts has pairs the coarse one lacks
            fine_mesh = search_mesh(mesh, fine, dense)
            res_fine = tabu_search(fine_mesh, qp, tp, check=check, rng=rng)
            rejected = {r: rejected[r] + int(res_fine.rejected.get(r, 0)) for r in REJECT_REASONS}
            if res_fine.screened and not res.screened:  # the coarse search's account stands
                finer = f"none on a finer surface of {fine_mesh.n_vertices} vertices: {res_fine.reason}"
            else:
                smesh, res = fine_mesh, res_fine
        accepted, reason, more = list(res.accepted), res.reason, finer
        if sweep > 0 and len(accepted) < k and not res.screened:  # screened: no pair at q_min to sweep
            extra, n_checked = _sweep(smesh, qp, tp, check, accepted, sweep)
            accepted += extra
            swept = f"{len(extra)} from the {n_checked} best pairs at q_min checked after the search"
            more = f"{more}; {swept}" if more else swept
            reason = f"{reason}; {swept}" if len(accepted) < k else ""
        # flat contacts: the search widened every contact's normal by its cone (the 1-ring cones of a
        # scene object's first rounds), or searched a part's own surface, whose faces' cones are exact
        flat = bool(cones or not resample)
        grasps = []
        for i, j, qv, placement in accepted:
            ij = np.array([int(i), int(j)])
            _, primary, normalised = quality(smesh, ij[:1], ij[1:], qp, explain=True)
            contacts = smesh.vertices[ij]
            near = _nearest_vertices(mesh, contacts)  # the object's data points nearest the contacts
            grasps.append(
                Grasp(
                    object_id=int(object_id),
                    vertices=near,
                    contacts=contacts.copy(),
                    normals=smesh.normals[ij].copy(),
                    quality=float(qv),
                    features={n: float(v[0]) for n, v in normalised.items()},
                    primary={n: float(v[0]) for n, v in primary.items()},
                    pose=np.asarray(placement.pose),
                    pregrasp=np.asarray(placement.pregrasp),
                    width=float(placement.width),
                    joints=np.asarray(placement.joints, dtype=np.float64),
                    pregrasp_joints=np.asarray(placement.pregrasp_joints, dtype=np.float64),
                    flat_contacts=flat,
                )
            )
        grasps.sort(key=lambda gr: -gr.quality)
        total = _ms(t0)
        ms = {"search": max(total - check.ms, 0.0), "constraints": check.ms}
        return SearchOutcome(tuple(grasps), rejected, res.stats, reason, ms, more)

    @staticmethod
    def _explain(rejected: dict[str, int], stats: SearchStats, search_reason: str) -> str:
        n = sum(rejected.values())
        if n == 0 and stats.n_iter == 0 and search_reason:  # screened: no pair reaches q_min at all
            return search_reason
        if n == 0:
            return f"no prominent optimum within the search budget ({stats.n_iter} iterations)" + (
                f": {search_reason}" if search_reason else ""
            )
        parts = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in rejected.items() if v)
        worst = max(rejected, key=rejected.get).replace("_", " ")
        return f"all {n} prominent optima refused ({parts}); mostly {worst}, after {stats.n_iter} iterations"

    def _plan_object(
        self,
        mesh,
        collider,
        obj_id,
        objects,
        k,
        away,
        rng,
        timings,
        t_start,
        free=None,
        resample=True,
        quality_params=None,
        tabu=None,
        cones=False,
        sweep=0,
        dense=None,
    ) -> Plan:
        out = self._search(
            mesh,
            collider,
            obj_id,
            k,
            away,
            rng,
            free,
            resample,
            quality_params,
            tabu,
            cones,
            sweep=sweep,
            dense=dense,
        )
        timings.update(out.ms)
        timings["total"] = _ms(t_start)
        ok = len(out.grasps) > 0
        if ok:
            reason = "" if len(out.grasps) >= k else out.reason
        else:
            reason = self._explain(out.rejected, out.stats, out.reason)
            if out.swept and out.swept not in reason:
                reason = f"{reason}; {out.swept}"  # the pairs checked after the search found none either
        return Plan(
            status="ok" if ok else "not_graspable",
            grasps=out.grasps,
            objects=objects,
            target=int(obj_id),
            rejected=out.rejected,
            reason=reason,
            search=out.stats,
            timings_ms=timings,
        )

    def _crop(self, mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
        """The part of the scene the gripper can touch while grasping ``mesh``: its bounding box grown by
        the gripper's radius (the fcl BVH is built of that part only)."""
        r = gripper_radius(self.gripper)
        return mesh.vertices.min(axis=0) - r, mesh.vertices.max(axis=0) + r

    # -- public -------------------------------------------------------------------------------------
    def plan(
        self,
        views: Sequence,
        *,
        k: int = 3,
        target: int | Sequence[float] | np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        budget_s: float | None = None,
    ) -> Plan:
        """Grasps for one object of the scene seen in ``views`` (up to three range views).

        Parameters
        ----------
        views : :class:`graspsearch.rangeview.RangeView` (or already triangulated surfaces)
        k : at most this many grasps, ranked by quality
        target : None for the selected object (rank 0; when it is not graspable, or its best grasp falls
            short of ``ResampleParams.scene_q_good``, the next objects nothing rests on, up to ``fallback``
            of them: ``Plan.target`` says which one the grasps are for), an int selection rank, or a (3,)
            world point (the object nearest to it)
        rng : generator for the search's start and the IK restarts (default: seeded 0, deterministic)
        budget_s : seconds from the call after which no further object is tried (the one being searched
            finishes; the first is always tried): the reason then names the free objects left untried.
            None: no limit

        Raises
        ------
        ValueError
            bad views (as :func:`graspsearch.merge.merge_views` says), ``k < 1``, a bad ``target`` or
            ``budget_s``.
        """
        return self.plan_scene(views, k=k, target=target, rng=rng, budget_s=budget_s).plan

    def plan_scene(
        self,
        views: Sequence,
        *,
        k: int = 3,
        target: int | Sequence[float] | np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        budget_s: float | None = None,
    ) -> ScenePlan:
        """As :meth:`plan`, and also the segmented merged scene the plan was made on (to draw or save it
        without merging and segmenting the views again). Same parameters and errors as :meth:`plan`."""
        from .merge import dense_points, merge_views
        from .segment import segment

        _check_k(k)
        if budget_s is not None and not (
            isinstance(budget_s, int | float) and not isinstance(budget_s, bool) and budget_s > 0
        ):
            raise ValueError(f"budget_s must be None or a number of seconds > 0, got {budget_s!r}")
        rng = rng if rng is not None else np.random.default_rng(0)
        t_start = time.perf_counter()
        timings = dict.fromkeys(STAGES, 0.0)
        t0 = time.perf_counter()
        merged = merge_views(views) if self.merge_params is None else merge_views(views, self.merge_params)
        merge_total = _ms(t0)
        timings["triangulate"] = float(merged.timings_ms.get("triangulate", 0.0))
        timings["merge"] = max(merge_total - timings["triangulate"], 0.0)
        t0 = time.perf_counter()
        seg = segment(merged.mesh, self.segment_params, views=merged.surfaces)
        timings["segment"] = _ms(t0)
        objects = tuple(o.info for o in seg.objects)
        if not seg.objects:
            timings["total"] = _ms(t_start)
            reason = "segmentation found no object on the base plane"
            empty = dict.fromkeys(REJECT_REASONS, 0)
            return ScenePlan(Plan("no_objects", (), (), None, empty, reason, SearchStats(), timings), seg)
        if target is None:
            # the selected object first, then the next objects nothing rests on (the paper marks a
            # non-graspable object and the robot picks another)
            free = [o for o in seg.objects[1:] if not o.info.supports]
            candidates = [seg.objects[0], *(free if self.fallback is None else free[: self.fallback])]
        else:
            candidates = [self._select(seg.objects, target)]
        # the base plane is checked exactly as a plane: its triangles stay out of the BVH
        scene = seg.scene
        faces = scene.faces[~(seg.labels[scene.faces] == 0).all(axis=1)]
        free = None
        if self.free_space_params is not None:
            free = FreeSpace([getattr(v, "view", v) for v in views], self.free_space_params)
        plans: list[list[Plan]] = []
        untried = 0  # free objects of the first round left for want of time
        rounds_left = 0  # later rounds left (or cut short) for want of time
        colliders = {}  # per object, what does not change between the rounds
        aways: dict[int, np.ndarray | None] = {}
        dense: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        good = self.resample.scene_q_good if len(candidates) > 1 else None
        for rnd in range(self.resample.scene_rounds):  # one step per round over the candidates
            plans.append([])
            for n_tried, chosen in enumerate(candidates):
                if (rnd or n_tried) and budget_s is not None and time.perf_counter() - t_start > budget_s:
                    if rnd == 0:
                        untried = len(candidates) - n_tried
                    else:
                        rounds_left = self.resample.scene_rounds - rnd
                    break
                if chosen.id not in colliders:
                    crop = self._crop(chosen.mesh)

                    def collider(crop=crop) -> SceneCollider:
                        return SceneCollider(
                            scene.vertices, faces, seg.base_z, self.collision_params, crop=crop
                        )

                    colliders[chosen.id] = collider
                    aways[chosen.id] = _away(chosen.mesh, [o.mesh for o in seg.objects if o is not chosen])
                    if self.resample.dense_normals:
                        pts, owner = dense_points(merged, chosen.vertex_ids)
                        dense[chosen.id] = (pts, chosen.mesh.normals[owner])
                t = dict(timings)
                cones = rnd < self.resample.cone_rounds
                pl = self._plan_object(
                    chosen.mesh,
                    colliders[chosen.id],
                    chosen.id,
                    objects,
                    k,
                    aways[chosen.id],
                    rng,
                    t,
                    t_start,
                    free,
                    cones=cones,
                    dense=dense.get(chosen.id),
                )
                plans[-1].append(pl)
                if pl.status == "ok" and (good is None or pl.grasps[0].quality >= good):
                    break
            plans[-1] = _best_last(plans[-1], good)
            if not plans[-1] or plans[-1][-1].status == "ok" or untried or rounds_left:
                break
        if not plans[-1]:
            plans.pop()
        every = [pl for rnd in plans for pl in rnd]
        for key in ("search", "constraints"):
            every[-1].timings_ms[key] = sum(pl.timings_ms[key] for pl in every)
        # the chosen plan is last, but need not be the last searched (_best_last): the time is the latest
        every[-1].timings_ms["total"] = max(pl.timings_ms["total"] for pl in every)
        plan = self._combine(plans[0], good)
        for n_round, rnd in enumerate(plans[1:], start=2):
            again = self._combine(rnd, good)
            cones_off = self.resample.cone_rounds and n_round > self.resample.cone_rounds
            how = "from fresh starts" + (", without the normal cones" if cones_off else "")
            if again.status == "ok":
                note = f"found in round {n_round} {how} (before: {plan.reason})"
                plan = replace(again, reason=f"{note}; {again.reason}" if again.reason else note)
            else:
                rejected = {r: plan.rejected[r] + again.rejected[r] for r in REJECT_REASONS}
                plan = replace(
                    plan,
                    rejected=rejected,
                    reason=f"{plan.reason}; round {n_round} {how}: {again.reason}",
                    timings_ms=again.timings_ms,
                )
        if untried:
            plan = replace(
                plan,
                reason=f"{plan.reason}; {untried} more free object(s) {UNTRIED} of {budget_s:g} s",
            )
        elif rounds_left and plan.status != "ok":
            plan = replace(
                plan, reason=f"{plan.reason}; {rounds_left} more round(s) {UNTRIED} of {budget_s:g} s"
            )
        return ScenePlan(plan, seg)

    @staticmethod
    def _combine(plans: list[Plan], good: float | None = None) -> Plan:
        """One plan of the objects tried in turn (the last one is graspable, or none was; one with a grasp
        below ``scene_q_good`` before it was passed over for a better one, :func:`_best_last`)."""
        if len(plans) == 1:
            return plans[0]
        last = plans[-1]
        tried = "; ".join(f"object {pl.target}: {pl.reason}" for pl in plans if pl.status != "ok")
        marginal = [pl for pl in plans[:-1] if pl.status == "ok"]
        if last.status == "ok" and marginal:
            passed = ", ".join(f"object {pl.target}'s q {pl.grasps[0].quality:.4f}" for pl in marginal)
            q = last.grasps[0].quality
            head = (
                f"a better grasp (q {q:.4f}) than {passed}, below scene_q_good {good:g}"
                if good is not None and q >= good
                else f"no free object has a grasp of q >= scene_q_good {good:g}; this one's (q {q:.4f}) is "
                f"the best, before {passed}"
            )
            return replace(last, reason=f"{head}; not graspable: {tried}" if tried else head)
        if last.status == "ok":
            return replace(
                last, reason=f"selected object(s) not graspable, grasping the next free one ({tried})"
            )
        first = plans[0]
        rejected = {r: sum(pl.rejected[r] for pl in plans) for r in REJECT_REASONS}
        return replace(
            first, rejected=rejected, reason=f"no free object graspable ({tried})", timings_ms=last.timings_ms
        )

    def plan_mesh(
        self,
        mesh: Mesh,
        *,
        k: int = 3,
        obstacles: Sequence | None = None,
        rng: np.random.Generator | None = None,
        resample: bool = False,
        surface=None,
    ) -> Plan:
        """Grasps for one object given as a mesh resting on its base plane ``mesh.base_z`` (world frame).

        The search runs on ``mesh`` itself: its vertices are the candidate contacts, its normals and
        normal cones their normals (a part from :func:`graspsearch.meshfile.load_part` is prepared for
        that); ``resample=True`` thins and refits it first as range data is (:func:`search_mesh`).
        Collision is checked against the object itself (exactly, not simplified), the base plane and
        ``obstacles`` (meshes with ``vertices`` and ``faces``, world frame); ``surface`` (``vertices``,
        ``faces``), when given, is the object's same surface in fewer triangles to check it against
        (:class:`graspsearch.meshfile.LoadedMesh` ``surface``: the file's own triangles, whose edges the
        search's mesh split).
        """
        if not isinstance(mesh, Mesh):
            raise ValueError(f"mesh must be a graspsearch.mesh.Mesh, got {type(mesh).__name__}")
        _check_k(k)
        rng = rng if rng is not None else np.random.default_rng(0)
        t_start = time.perf_counter()
        timings = dict.fromkeys(STAGES, 0.0)
        fit = hand_fit(mesh, self.gripper)
        if not fit.fits:  # refused before the search: no grasp can exist (see HandFit)
            timings["total"] = _ms(t_start)
            return Plan(
                status="not_graspable",
                grasps=(),
                objects=(object_info(mesh),),
                target=0,
                rejected={**dict.fromkeys(REJECT_REASONS, 0), "too_wide": 1},
                reason=(
                    f"the part is too wide for the hand: about {fit.width:.4f} m across at its narrowest (at "
                    f"least {fit.width_bound:.4f} m in every direction), and the hand takes at most "
                    f"{fit.max_contact_distance:.4f} m between its "
                    f"contacts ({self.gripper.max_opening:.4f} m opening less {self.gripper.clearance:.4f} m "
                    "clearance); the part is convex, so no grasp exists"
                ),
                search=SearchStats(),
                timings_ms=timings,
            )
        obs = list(obstacles or ())
        crop = self._crop(mesh)
        # a part's mesh is its true surface (not range data to thin out): collide with it as it is
        exact = self.part_collision_params
        qp = replace(self.quality, clear_margin=exact.plane_margin + exact.inflate)

        built: list[SceneCollider] = []

        def collider() -> SceneCollider:  # built once, for the second search too
            if not built:
                own = mesh if surface is None else surface
                built.append(SceneCollider.from_meshes([own, *obs], mesh.base_z, exact, crop=crop))
            return built[0]

        away = _away(mesh, obs)
        info = (object_info(mesh),)
        kw = {"quality_params": qp, "tabu": self.part_tabu, "sweep": self.part_sweep}
        plan = self._plan_object(
            mesh, collider, 0, info, k, away, rng, timings, t_start, resample=resample, **kw
        )
        edge = self.resample.part_retry_edge
        if plan.status != "not_graspable" or resample or edge <= 0:
            return plan
        # no grasp on the part's own vertices: once more on a finer grid of contacts on the same surface
        from .meshfile import refine_part

        fine = refine_part(mesh, edge * float(mesh.mean_edge))
        second = self._plan_object(
            fine, collider, 0, info, k, away, rng, dict(timings), t_start, resample=False, **kw
        )
        rejected = {r: plan.rejected[r] + second.rejected[r] for r in REJECT_REASONS}
        ms = dict(second.timings_ms)
        for key in ("search", "constraints"):
            ms[key] = plan.timings_ms[key] + second.timings_ms[key]
        # the contact vertices named in the part's own mesh (the refined one is the planner's)
        grasps = tuple(replace(g, vertices=_nearest_vertices(mesh, g.contacts)) for g in second.grasps)
        again = f"again on a finer surface of {fine.n_vertices} vertices"
        if second.status == "ok":
            note = f"none on the part's {mesh.n_vertices} vertices ({plan.reason}), found {again}"
            reason = note if not second.reason else f"{note}: {second.reason}"
        else:
            reason = f"{plan.reason}; {again}: {second.reason}"
        return replace(second, grasps=grasps, rejected=rejected, reason=reason, timings_ms=ms)

    @staticmethod
    def _select(objects, target):
        if target is None:
            return objects[0]
        if isinstance(target, int | np.integer) and not isinstance(target, bool):
            if not 0 <= int(target) < len(objects):
                raise ValueError(f"target rank {int(target)} out of range: {len(objects)} objects found")
            return objects[int(target)]
        p = np.asarray(target, dtype=np.float64).reshape(-1)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ValueError(f"target must be None, an int rank or a (3,) finite world point, got {target!r}")
        d = [float(np.min(np.linalg.norm(o.mesh.vertices - p, axis=1))) for o in objects]
        return objects[int(np.argmin(d))]


def _best_last(plans: list[Plan], good: float | None) -> list[Plan]:
    """``plans`` of one round over the candidates, the chosen one last: as they are when the last has a
    grasp of quality ``good`` or more (or none has a grasp); else the one whose best grasp is best (the
    first of equals) is moved to the end, after those tried after it (the others keep their order)."""
    ok = [i for i, pl in enumerate(plans) if pl.status == "ok"]
    if not ok or good is None or (ok[-1] == len(plans) - 1 and plans[-1].grasps[0].quality >= good):
        return plans
    best = max(ok, key=lambda i: (plans[i].grasps[0].quality, -i))
    return [*plans[:best], *plans[best + 1 :], plans[best]]


def _nearest_vertices(mesh: Mesh, points: np.ndarray) -> np.ndarray:
    """(k,) int64: the index of the vertex of ``mesh`` nearest to each of ``points`` (k, 3)."""
    return np.linalg.norm(mesh.vertices[None] - points[:, None], axis=2).argmin(axis=1).astype(np.int64)


def _sweep(mesh: Mesh, qp: QualityParams, tp: TabuParams, check, accepted, max_checks: int):
    """Check the best pairs at ``tp.q_min`` (all of them, :func:`graspsearch.search.pairs_at_q_min`,
    within the opening range) until ``tp.k`` grasps with the ``accepted`` ones or ``max_checks`` checks:
    a pair is skipped when both its contacts lie within ``tp.basin_separation`` (at least the mean edge)
    of a pair checked before, or within ``tp.distinct`` of an accepted grasp's. Returns the new
    :class:`graspsearch.search.Accepted` and how many pairs were checked."""
    i, j, q = pairs_at_q_min(mesh, qp, tp.q_min)
    v = mesh.vertices
    length = np.linalg.norm(v[j] - v[i], axis=1)
    fits = (length >= qp.min_opening) & (length <= qp.max_opening)
    i, j, q = i[fits], j[fits], q[fits]
    alive = np.ones(len(i), dtype=bool)

    def drop_near(x: int, y: int, radius: float) -> None:
        alive[:] &= ~in_region(pair_region(v, x, y, radius), i, j)

    for g in accepted:
        drop_near(int(g.i), int(g.j), tp.distinct)
    found: list[Accepted] = []
    n_checked = 0
    sep = max(tp.basin_separation, float(mesh.mean_edge))
    while n_checked < max_checks and len(accepted) + len(found) < tp.k and alive.any():
        m = int(np.argmax(alive))
        x, y = int(i[m]), int(j[m])
        verdict = check(mesh, x, y)
        n_checked += 1
        if verdict.ok:
            found.append(Accepted(x, y, float(q[m]), verdict.placement))
            drop_near(x, y, max(tp.distinct, sep))
        else:
            drop_near(x, y, sep)
        alive[m] = False
    return found, n_checked


def _check_k(k) -> None:
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
        raise ValueError(f"k must be an integer >= 1, got {k!r}")


def _away(mesh: Mesh, others: Sequence) -> np.ndarray | None:
    """Horizontal unit direction from the nearby other objects towards ``mesh``, or None."""
    if not others:
        return None
    c = mesh.vertices.mean(axis=0)
    cents = np.array([np.asarray(o.vertices).mean(axis=0) for o in others])
    d = np.linalg.norm(cents[:, :2] - c[:2], axis=1)
    w = 1.0 / np.maximum(d, 0.01) ** 2
    a = c - (w[:, None] * cents).sum(axis=0) / w.sum()
    a[2] = 0.0
    n = np.linalg.norm(a)
    return a / n if n > 1e-6 else None
