"""Segmentation of the merged scene into objects, and selection of the object to pick (paper section 3).

1. Base plane: the known plane ``z = base_z`` when given, else a seeded RANSAC plane (numpy) refined by
   least squares. Vertices on it (or below it) are not objects.
2. Patches: the object vertices are smoothed (Taubin, only to measure orientation) and the mesh edges are
   cut at surface discontinuities (an edge longer than ``max_edge``: a gap) and at orientation
   discontinuities (normals more than ``angle_deg`` apart, or more than the smaller ``concave_deg``
   across a concave crease: smoothing rounds the crease where two objects touch over several edges, so
   each edge turns by less than a sharp crease would). Connected components are the patches.
3. Objects: over-segmentation (the paper's "phantom" objects) is undone in three steps. Tiny patches
   join the neighbour they share most edges with, and only it (their creases to others would chain
   objects together); the other patches merge when their common crease is convex (the edges of one
   object bend outwards, the creases where two objects touch bend inwards). Fragments still too small
   to be an object join neighbours greedily, strongest border first (:func:`_grow_fragments`: the
   pieces of one small object share long creases, two objects touch along short ones), counting only
   short edges (an edge across a depth jump is no reason to join); a group still too small joins the
   neighbour it shares most edges with, or is dropped when isolated. Object-sized segments join when
   their border is a shallow seam on the outside of their union (:func:`_join_segments`: a mug's handle,
   a cross's arm); where two objects touch, the border lies deep in a notch of their convex hull. Given
   the range views, segments also join where the views see their common border with no depth jump
   (:func:`_join_seen_continuous`; where two objects touch, one occludes the other along it). A
   long convex or concave border alone is no such evidence (the pieces of an irregular part meet at
   concave creases as deep as two such parts touching; on heaps of settled parts, joining across long
   convex borders joined more pairs of objects than pieces of one).
   An object has at least ``min_object_vertices`` vertices, or, in a scene of small parts only (its
   largest group of patches smaller than ``min_object_vertices / min_object_fraction``), that fraction of
   the group's (at least ``min_object_floor``).
4. Centre of gravity: each object's is estimated from its visible surface (:func:`graspsearch.mesh.
   estimate_cog`) as the solid between that surface and the object's OWN lowest point, not the base
   plane: an object resting on others would otherwise get prisms down to the floor and a centre of
   gravity centimetres too low (on 16 simulated heaps the error against the true centroids fell from
   37 mm to 4 mm at the 90th percentile; objects on the floor lose nothing, their lowest visible point
   is within a few millimetres of it).
5. Selection: an object rests on another when its lowest part touches the other's upward-facing
   surface; objects that nothing rests on come first, highest first.

Frames and units: world frame z up, metres.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from graspsearch.merge import MergeParams, MergeResult, check_views, merge_views
from graspsearch.mesh import Mesh, estimate_cog
from graspsearch.rangeview import RangeView, row_norm
from graspsearch.result import ObjectInfo
from graspsearch.triangulate import ViewSurface, triangulate

__all__ = [
    "SegmentParams",
    "SegmentedObject",
    "Segmentation",
    "segment",
    "fit_base_plane",
    "scene_objects",
]


@dataclass(frozen=True)
class SegmentParams:
    """Parameters of segmentation and selection (metres, degrees)."""

    base_tol: float = 0.003  #: a vertex this close to the base plane with an upward normal is base
    base_tol_any: float = 0.0015  #: a vertex this close to the base plane is base whatever its normal
    thin_grow: int = 4  #: edges deep a thin object's level top is grown back out of the base band
    thin_dh: float = 0.0008  #: ... through edges whose ends differ in height by less than this
    base_normal_cos: float = 0.8  #: "upward" normal: cosine to the plane normal at least this
    ransac_iters: int = 200  #: RANSAC hypotheses (when the base plane is not given)
    ransac_tol: float = 0.002  #: RANSAC inlier distance
    ransac_points: int = 5000  #: points RANSAC scores each hypothesis on
    seed: int = 0  #: seed of the RANSAC generator (deterministic results)
    taubin_iters: int = 8  #: Taubin smoothing passes before measuring normal angles
    taubin_lambda: float = 0.5
    taubin_mu: float = -0.53
    angle_deg: float = 25.0  #: orientation discontinuity: normals further apart than this
    concave_deg: float = 10.0  #: ... or, across a concave crease (where objects touch), than this
    max_edge: float = 0.004  #: surface discontinuity: an edge longer than this (about 2 grid steps at 0.6 m)
    min_patch: int = 50  #: patches with fewer vertices are merged into their main neighbour
    convex_frac: float = 0.5  #: adjacent patches merge when this fraction of their crease is convex
    min_crease_edges: int = 4  #: ... and the crease has at least this many edges
    min_object_vertices: int = 150  #: smaller segments join neighbours or are dropped
    #: a heap of small parts: when the scene's largest group of patches (after the crease step) is smaller
    #: than ``min_object_vertices`` / this fraction, the smallest object is this fraction of it instead,
    #: down to ``min_object_floor`` (0: always ``min_object_vertices``). Hand-sized parts never reach it
    #: (the largest group of each of 180 heaps of the development set and of our own parts: 310 vertices
    #: or more, so 150 stands); a bin of 19 mm nuts, whose largest group is 75-209, keeps its nuts
    min_object_fraction: float = 0.5
    min_object_floor: int = 50  #: vertices: the smallest object a heap of small parts keeps
    #: a group of fragments still too small joins the neighbour it shares most edges with, counting edges
    #: across depth jumps up to this long (metres; 0 drops it instead)
    gap_join_edge: float = 0.006
    #: object-sized segments join when their border lies this close to the convex hull of the two (times
    #: the smaller one's extent): a shallow seam of one object, not the notch where two objects meet
    join_hull_rel: float = 0.02
    join_border_edge: float = 0.012  #: metres, the longest edge (across a small depth jump) a border counts
    #: object-sized segments join when the views see their border continuous at this many pixel pairs
    #: per square root of the smaller one's vertex count (0: views not used) ...
    view_join_cont: float = 2.3
    view_join_frac: float = 0.6  #: ... and this fraction of its pixel pairs continuous
    view_stride: int = 2  #: pixels between the grid points compared (a triangulated surface: its stride)
    view_jump: float = 0.004  #: metres: a depth step of more than this ...
    view_jump_rel: float = 0.005  #: ... plus this fraction of the depth is a jump
    support_radius: float = 0.006  #: contact distance for "rests on"
    support_band: float = 0.015  #: a contact counts if within this height of the object's lowest point
    support_min: int = 5  #: contact vertex pairs needed for "rests on"
    support_lift: float = 0.002  #: metres: "a rests on b" needs a's lowest point this far above b's
    cog_own_base: bool = True  #: estimate the centre of gravity down to the object's lowest point

    def __post_init__(self) -> None:
        if not (0 < self.angle_deg < 180):
            raise ValueError(f"angle_deg must be in (0, 180), got {self.angle_deg}")
        names = ("base_tol", "base_tol_any", "ransac_tol", "max_edge", "support_radius", "join_border_edge")
        for name in names:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.min_patch < 1 or self.min_object_vertices < 1 or self.min_crease_edges < 1:
            raise ValueError(
                f"min_patch, min_object_vertices and min_crease_edges must be >= 1, got {self.min_patch}, "
                f"{self.min_object_vertices}, {self.min_crease_edges}"
            )
        if not (0 <= self.convex_frac <= 1) or self.gap_join_edge < 0 or self.join_hull_rel < 0:
            raise ValueError(
                f"need 0 <= convex_frac <= 1, gap_join_edge >= 0 and join_hull_rel >= 0, "
                f"got {self.convex_frac}, {self.gap_join_edge}, {self.join_hull_rel}"
            )
        fr, fl = self.min_object_fraction, self.min_object_floor
        if not (isinstance(fr, int | float) and 0 <= fr <= 1) or isinstance(fl, bool) or not 1 <= fl:
            raise ValueError(
                f"need 0 <= min_object_fraction <= 1 and min_object_floor >= 1, got {fr!r}, {fl!r}"
            )
        if self.ransac_iters < 1 or self.ransac_points < 3:
            raise ValueError("ransac_iters must be >= 1 and ransac_points >= 3")
        for name in ("view_join_cont", "view_join_frac", "view_jump", "view_jump_rel"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not (isinstance(self.support_lift, int | float) and math.isfinite(self.support_lift)):
            raise ValueError(f"support_lift must be a finite number, got {self.support_lift!r}")
        vs = self.view_stride
        if isinstance(vs, bool) or not isinstance(vs, int) or vs < 1:
            raise ValueError(f"view_stride must be an integer >= 1, got {self.view_stride!r}")


@dataclass(frozen=True, eq=False)
class SegmentedObject:
    """One object hypothesis.

    Attributes
    ----------
    id : segment id (>= 1), equal to its label in :attr:`Segmentation.labels`
    mesh : its own mesh (vertices, faces, normals, adjacency); ``base_z`` is the scene's base plane,
        ``cog`` is estimated from its surface down to its own lowest point (``SegmentParams.cog_own_base``)
    vertex_ids : (n,) int64, the ids of ``mesh``'s vertices in the scene mesh
    info : summary (rank, bounding box, support relations)
    """

    id: int
    mesh: Mesh
    vertex_ids: np.ndarray
    info: ObjectInfo


@dataclass(frozen=True, eq=False)
class Segmentation:
    """The segmented scene.

    Attributes
    ----------
    objects : ranked for picking: rank 0 first (nothing rests on it, highest such)
    base_z : height of the base plane at the scene's centre, metres
    base_plane : (4,) float64, plane ``n . x + d = 0`` with unit n pointing up
    labels : (n,) int32 per scene-mesh vertex: object id, 0 = base plane, -1 = unassigned
    scene : the whole merged mesh (for collision checks of the gripper against everything else)
    timings_ms : per step, milliseconds
    """

    objects: tuple[SegmentedObject, ...]
    base_z: float
    base_plane: np.ndarray
    labels: np.ndarray
    scene: Mesh
    timings_ms: dict[str, float] = field(default_factory=dict)

    def by_id(self, object_id: int) -> SegmentedObject:
        """The object with this id; ``KeyError`` if there is none."""
        for o in self.objects:
            if o.id == object_id:
                return o
        raise KeyError(object_id)


def fit_base_plane(
    vertices: np.ndarray, normals: np.ndarray, params: SegmentParams | None = None
) -> np.ndarray:
    """The dominant plane of the scene by seeded RANSAC, refined by least squares.

    Hypotheses are drawn from vertices whose normal is within acos(base_normal_cos) of vertical when
    there are enough. Returns ``(4,) float64`` (a, b, c, d) with unit normal (a, b, c), c >= 0.
    """
    p = params or SegmentParams()
    rng = np.random.default_rng(p.seed)
    up = np.flatnonzero(normals[:, 2] > p.base_normal_cos)
    pool = up if len(up) >= 100 else np.arange(len(vertices))
    pts = vertices[pool[rng.integers(0, len(pool), size=min(p.ransac_points, len(pool)))]]
    tri = vertices[pool[rng.integers(0, len(pool), size=(p.ransac_iters, 3))]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ln = row_norm(n)
    ok = ln > 1e-12
    n = n / np.where(ok, ln, 1.0)[:, None]
    d = -np.einsum("ij,ij->i", n, tri[:, 0])
    score = (np.abs(pts @ n.T + d) < p.ransac_tol).sum(axis=0) * ok  # (iters,)
    b = int(np.argmax(score))
    inl = pts[np.abs(pts @ n[b] + d[b]) < p.ransac_tol]
    c = inl.mean(axis=0)
    _, _, vt = np.linalg.svd(inl - c, full_matrices=False)
    nn = vt[2] if vt[2, 2] >= 0 else -vt[2]
    return np.r_[nn, -nn @ c]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (k, 3) arrays (faster than numpy.cross on large arrays)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


def _normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    c = _cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    acc = np.stack([np.bincount(f.ravel(), np.repeat(c[:, k], 3), minlength=len(v)) for k in range(3)], 1)
    return acc / np.maximum(row_norm(acc), 1e-18)[:, None]


def _edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both endpoints of the three directed edges of every face (repeats kept: graphs do not mind)."""
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    return e[:, 0], e[:, 1]


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    g = sp.coo_array((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n, n)).tocsr()
    return connected_components(g, directed=False)[1]


def _pair_table(la: np.ndarray, lb: np.ndarray, vals: np.ndarray, n_labels: int):
    """Group edges by unordered label pair: (pairs (k, 2), edge count (k,), sum of vals (k,))."""
    lo, hi = np.minimum(la, lb), np.maximum(la, lb)
    key = lo.astype(np.int64) * n_labels + hi
    order = np.argsort(key, kind="stable")
    k = key[order]
    if len(k) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0)
    start = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    cnt = np.diff(np.r_[start, len(k)])
    s = np.add.reduceat(vals[order], start)
    uk = k[start]
    return np.stack([uk // n_labels, uk % n_labels], axis=1), cnt, s


def _absorb(small: np.ndarray, pairs: np.ndarray, cnt: np.ndarray) -> np.ndarray:
    """(n_labels,) map: each label flagged in ``small`` goes to the neighbour it shares most edges with,
    preferring neighbours that are not small themselves; other labels map to themselves."""
    target = np.arange(len(small))
    if len(pairs) == 0:
        return target
    a = np.concatenate([pairs[:, 0], pairs[:, 1]])
    b = np.concatenate([pairs[:, 1], pairs[:, 0]])
    c = np.concatenate([cnt, cnt])
    sel = small[a] & (a != b)
    a, b, c = a[sel], b[sel], c[sel]
    order = np.lexsort((-c, small[b], a))  # by a, then big neighbours first, then most edges
    a, b = a[order], b[order]
    first = np.r_[True, a[1:] != a[:-1]] if len(a) else np.zeros(0, dtype=bool)
    target[a[first]] = b[first]
    return target


def _reclaim_thin(h: np.ndarray, up: np.ndarray, f: np.ndarray, on_base: np.ndarray, p: SegmentParams):
    """The top of a thin object lying flat (a plate a few millimetres thick) is level and faces up like
    the base plane, and its noisy vertices dip into the base plane's band. A vertex that is base only by
    that band (higher than ``base_tol_any``) but is joined by a mesh edge to an upward-facing object
    vertex, and is less than ``thin_dh`` higher or lower than the object vertex the growth started from,
    is object: the plate's top, continued level across the band (not down the ramp of its edge). The
    plane itself is not reached: between it and a plate's top lies the plate's edge, a step of its whole
    thickness, and a seed needs two object neighbours (a lone noisy vertex of the plane that rose above
    the band is no plate). Grown ``thin_grow`` edges deep. Returns the new (n,) on-base mask."""
    banded = on_base & (np.abs(h) >= p.base_tol_any) & (up > p.base_normal_cos)
    if not banded.any():
        return on_base
    near = f[banded[f].any(axis=1)]
    a = near[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    a = np.concatenate([a, a[:, ::-1]])  # both directions
    obj_nb = np.bincount(a[:, 0], weights=(~on_base[a[:, 1]]).astype(np.float64), minlength=len(h))
    grown = ~on_base & (obj_nb >= 2)
    a = a[banded[a[:, 0]] & (up[a[:, 1]] > p.base_normal_cos)]
    level = h.copy()  # the height of the seed each grown vertex continues: level, not down a ramp
    out = on_base.copy()
    for _ in range(p.thin_grow):  # a few steps over all the band's edges at once
        step = a[grown[a[:, 1]] & out[a[:, 0]] & (np.abs(h[a[:, 0]] - level[a[:, 1]]) < p.thin_dh)]
        if len(step) == 0:
            break
        out[step[:, 0]] = False
        grown[step[:, 0]] = True
        level[step[:, 0]] = level[step[:, 1]]
    return out


def _join_segments(seg, ea, eb, elen, vo, p: SegmentParams) -> np.ndarray:
    """Join object-sized segments whose common border is a shallow seam of one object.

    The border of two segments is the set of mesh edges between them up to ``join_border_edge`` long
    (short ones, and ones across the small depth jumps a seam seen obliquely makes). Two segments of at
    least ``min_object_vertices`` join when their border has at least ``min_crease_edges`` edges and its
    vertices lie, at the median, within ``join_hull_rel`` times the smaller segment's extent (its
    bounding-box diagonal) of the convex hull of the two together: the handle of a mug, an arm of a cross
    or one body of a multi-body part meets the rest on the outside of their union. Where two objects
    touch, the border lies deep in a notch of the union (two spheres side by side touch a radius inside
    their hull); a concave crease alone is no evidence either way (the pieces of an irregular part meet at
    concave creases as deep as the contacts of two such parts).
    ``seg`` (m,) labels of the object vertices ``vo`` (m, 3); ``ea``, ``eb`` the mesh edges that may
    cross a border (any subset holding those), ``elen`` their lengths, metres.
    Returns the new (m,) segment labels of the object vertices."""
    from scipy.spatial import ConvexHull, QhullError

    n_seg = int(seg.max()) + 1
    size = np.bincount(seg, minlength=n_seg)
    big = size >= p.min_object_vertices
    sa, sb = seg[ea], seg[eb]
    sel = (sa != sb) & (elen <= p.join_border_edge) & big[sa] & big[sb]
    if not sel.any():
        return seg
    lo, hi = np.minimum(sa[sel], sb[sel]), np.maximum(sa[sel], sb[sel])
    key = lo.astype(np.int64) * n_seg + hi
    order = np.argsort(key, kind="stable")
    key = key[order]
    start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    stop = np.r_[start[1:], len(key)]
    ends = np.stack([ea[sel][order], eb[sel][order]], axis=1)
    vorder = np.argsort(seg, kind="stable")
    vb = np.searchsorted(seg[vorder], np.arange(n_seg + 1))
    ext = np.zeros(n_seg)
    hull_pts: dict[int, np.ndarray] = {}  # each segment's own hull vertices: the union's hull is theirs
    ja, jb = [], []
    for s0, s1 in zip(start.tolist(), stop.tolist(), strict=True):  # one step per pair of big segments
        if s1 - s0 < 2 * p.min_crease_edges:  # each edge is listed once per face
            continue
        a, b = divmod(int(key[s0]), n_seg)
        for x in (a, b):
            if x not in hull_pts:
                px = vo[vorder[vb[x] : vb[x + 1]]]
                ext[x] = float(np.linalg.norm(np.ptp(px, axis=0)))
                try:
                    hull_pts[x] = px[ConvexHull(px).vertices]
                except QhullError:  # flat: all its points
                    hull_pts[x] = px
        try:
            eq = ConvexHull(np.concatenate([hull_pts[a], hull_pts[b]])).equations
        except QhullError:  # flat or degenerate union: the border lies on its hull
            eq = None
        border = vo[np.unique(ends[s0:s1])]
        depth = 0.0 if eq is None else float(np.median(-(border @ eq[:, :3].T + eq[:, 3]).max(axis=1)))
        if depth <= p.join_hull_rel * min(ext[a], ext[b]):
            ja.append(a)
            jb.append(b)
    if not ja:
        return seg
    return _components(n_seg, np.array(ja), np.array(jb))[seg]


def _border_continuity(seg: np.ndarray, vo: np.ndarray, views: Sequence, p: SegmentParams):
    """How the range views see the borders between segments: for every pair of neighbouring grid
    pixels (``view_stride`` apart, or a triangulated surface's own stride) whose points belong to two
    different segments, whether the depth steps between them by less than ``view_jump + view_jump_rel *
    depth`` (continuous) or more (a jump: one occludes the other). A vertex labels the pixel of a view
    it projects to when that view measured it there (its depth within the same tolerance).

    ``seg`` (m,) labels >= 0 of the object vertices ``vo`` (m, 3) (metres, world frame); ``views`` range
    views or triangulated surfaces. Returns ``(pairs (k, 2), continuous (k,), jumps (k,))``, each
    unordered pair of labels once."""
    n_seg = int(seg.max()) + 1
    keys, cont = [], []
    for view in views:  # one step per view
        st = int(getattr(view, "stride", p.view_stride))  # a triangulated surface: its own grid step
        view = getattr(view, "view", view)  # ... and its range view
        m = view.world_M_sensor
        ps = (vo - m[:3, 3]) @ m[:3, :3]
        z = ps[:, 2]
        zs = np.where(z > 1e-6, z, 1.0)
        h, w = view.depth.shape
        gh, gw = (h + st - 1) // st, (w + st - 1) // st
        u = np.rint((view.fx * ps[:, 0] / zs + view.cx) / st).astype(np.int64)
        r = np.rint((view.fy * ps[:, 1] / zs + view.cy) / st).astype(np.int64)
        ok = (z > 1e-6) & (u >= 0) & (u < gw) & (r >= 0) & (r < gh)
        if not ok.any():
            continue
        r0, u0 = int(r[ok].min()), int(u[ok].min())  # only the window the objects project to
        r1, u1 = (int(r[ok].max()) + 1) * st, (int(u[ok].max()) + 1) * st
        dep = np.nan_to_num(view.depth[r0 * st : r1 : st, u0 * st : u1 : st].astype(np.float64))
        r, u = r - r0, u - u0
        d = np.zeros(len(vo))
        d[ok] = dep[r[ok], u[ok]]
        ok &= (d > 0) & (np.abs(z - d) < p.view_jump + p.view_jump_rel * d)
        img = np.full(dep.shape, -1, dtype=np.int64)
        img[r[ok], u[ok]] = seg[ok]
        for a, b, da, db in (
            (img[:, :-1], img[:, 1:], dep[:, :-1], dep[:, 1:]),
            (img[:-1, :], img[1:, :], dep[:-1, :], dep[1:, :]),
        ):
            sel = (a >= 0) & (b >= 0) & (a != b)
            dd = np.maximum(da[sel], db[sel])
            cont.append(np.abs(da[sel] - db[sel]) < p.view_jump + p.view_jump_rel * dd)
            keys.append(np.minimum(a[sel], b[sel]) * n_seg + np.maximum(a[sel], b[sel]))
    key = np.concatenate(keys) if keys else np.zeros(0, dtype=np.int64)
    if len(key) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0), np.zeros(0)
    uk, inv = np.unique(key, return_inverse=True)
    c = np.bincount(inv, np.concatenate(cont).astype(np.float64), minlength=len(uk))
    total = np.bincount(inv, minlength=len(uk)).astype(np.float64)
    return np.stack([uk // n_seg, uk % n_seg], axis=1), c, total - c


def _join_seen_continuous(seg: np.ndarray, vo: np.ndarray, views: Sequence, p: SegmentParams) -> np.ndarray:
    """Join object-sized segments whose common border the views see with no depth jump.

    Where two objects touch, each view that sees their border sees one in front of the other along most
    of it (a depth jump); the concave seam between two pieces of one object is seen continuous. Two
    segments of at least ``min_object_vertices`` join when the views see at least ``view_join_cont``
    times the square root of the smaller one's vertex count continuous pixel pairs across their border
    (:func:`_border_continuity`), and at least ``view_join_frac`` of all its pixel pairs continuous.
    Returns the new (m,) labels."""
    pairs, cont, jump = _border_continuity(seg, vo, views, p)
    if len(pairs) == 0:
        return seg
    size = np.bincount(seg, minlength=int(seg.max()) + 1)
    small = np.minimum(size[pairs[:, 0]], size[pairs[:, 1]])
    join = (small >= p.min_object_vertices) & (cont >= p.view_join_cont * np.sqrt(small))
    join &= cont >= p.view_join_frac * (cont + jump)
    if not join.any():
        return seg
    return _components(len(size), pairs[join, 0], pairs[join, 1])[seg]


def _grow_fragments(size: np.ndarray, pairs: np.ndarray, cnt: np.ndarray, p: SegmentParams) -> np.ndarray:
    """Fragments (segments of fewer than ``min_object_vertices``) join neighbours greedily, strongest
    border first.

    The pair holding a fragment whose common border (``cnt`` short edges) is longest for the size of
    the smaller segment, ``cnt / sqrt(min size)``, is joined, its borders with the others are summed,
    and so on while a pair holds a fragment. The pieces of one small object share long creases and join
    each other before the short contact with a neighbouring object is reached; joined, they are big
    enough to stay an object (joining each fragment to the neighbour it shares most edges with instead
    gives a small object's pieces away one by one).

    Parameters
    ----------
    size : (n,) int, vertices per segment
    pairs : (k, 2) int, segment pairs with a common border (each unordered pair once)
    cnt : (k,) float, short mesh edges on each pair's border

    Returns the (n,) int64 group of each segment (the id of one segment of its group).
    """
    n = len(size)
    parent = np.arange(n)
    sz = size.astype(np.float64)
    version = np.zeros(n, dtype=np.int64)  # a queued pair is stale once either side has grown
    nb: list[dict[int, float]] = [{} for _ in range(n)]
    for (a, b), c in zip(pairs.tolist(), cnt.tolist(), strict=True):  # one step per segment pair
        nb[a][b] = nb[a].get(b, 0.0) + c
        nb[b][a] = nb[b].get(a, 0.0) + c
    small = p.min_object_vertices

    def entry(a: int, b: int) -> tuple:
        return (-nb[a][b] / math.sqrt(min(sz[a], sz[b])), a, b, int(version[a]), int(version[b]))

    queue = [entry(a, b) for a in range(n) for b in nb[a] if a < b and min(sz[a], sz[b]) < small]
    heapq.heapify(queue)
    while queue:  # one queued pair per step; at most one join per segment
        _, a, b, va, vb = heapq.heappop(queue)
        if parent[a] != a or parent[b] != b or version[a] != va or version[b] != vb:
            continue
        keep, gone = (a, b) if sz[a] >= sz[b] else (b, a)
        parent[gone] = keep
        sz[keep] += sz[gone]
        version[keep] += 1
        for x, c in nb[gone].items():
            if x != keep:
                nb[keep][x] = nb[keep].get(x, 0.0) + c
                nb[x][keep] = nb[x].get(keep, 0.0) + c
                del nb[x][gone]
        del nb[keep][gone]
        nb[gone] = {}
        for x in nb[keep]:
            if min(sz[keep], sz[x]) < small:
                heapq.heappush(queue, entry(keep, x))
    while True:  # path compression: every segment to the root of its group
        nxt = parent[parent]
        if np.array_equal(nxt, parent):
            return parent
        parent = nxt


def segment(
    mesh: Mesh, params: SegmentParams | None = None, *, base_z: float | None = None, views: Sequence = ()
) -> Segmentation:
    """Segment the merged scene ``mesh`` into objects on the base plane, ranked for picking.

    Parameters
    ----------
    mesh : the merged scene (objects and base plane), outward normals
    params : segmentation parameters
    base_z : the known height of a horizontal base plane (metres); estimated by RANSAC when None
    views : the range views (or their triangulated surfaces) the mesh was merged from: where they see
        the border of two segments continuous, the two are one object (:func:`_join_seen_continuous`);
        without them that evidence is not used
    """
    p = params or SegmentParams()
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh must be a graspsearch.mesh.Mesh, got {type(mesh).__name__}")
    if base_z is not None and not math.isfinite(float(base_z)):
        raise ValueError(f"base_z must be finite, got {base_z}")
    views = tuple(views)
    for i, vw in enumerate(views):
        if not isinstance(getattr(vw, "view", vw), RangeView):
            raise ValueError(
                f"views[{i}] must be a RangeView or a triangulated ViewSurface, got {type(vw).__name__}"
            )
    tm: dict[str, float] = {}
    t0 = time.perf_counter()
    v, f, nrm = mesh.vertices, mesh.faces, mesh.normals
    n = len(v)
    plane = np.array([0.0, 0.0, 1.0, -float(base_z)]) if base_z is not None else fit_base_plane(v, nrm, p)
    h = v @ plane[:3] + plane[3]  # signed height above the plane
    up = nrm @ plane[:3]
    on_base = (np.abs(h) < p.base_tol_any) | ((np.abs(h) < p.base_tol) & (up > p.base_normal_cos))
    if p.thin_grow > 0:
        on_base = _reclaim_thin(h, up, f, on_base, p)
    obj = (h > 0) & ~on_base
    labels = np.full(n, -1, dtype=np.int32)
    labels[on_base] = 0
    tm["base"] = 1e3 * (time.perf_counter() - t0)
    t1 = time.perf_counter()
    # sub-graph of object vertices
    oid = np.flatnonzero(obj)
    remap = np.full(n, -1, dtype=np.int64)
    remap[oid] = np.arange(len(oid))
    of = obj[f]
    fo = f[of[:, 0] & of[:, 1] & of[:, 2]]
    m = len(oid)
    if m == 0 or len(fo) == 0:
        tm["total"] = 1e3 * (time.perf_counter() - t0)
        return Segmentation((), _base_height(plane), plane, labels, mesh, tm)
    fo = remap[fo]
    vo = v[oid]
    ea, eb = _edges(fo)
    adj = sp.csr_array((np.ones(len(ea)), (ea, eb)), shape=(m, m))
    adj = ((adj + adj.T) > 0).astype(np.float64)
    deg = np.asarray(adj.sum(axis=1)).ravel()
    walk = sp.diags_array(1.0 / np.maximum(deg, 1)) @ adj
    xs = vo.copy()
    for _ in range(p.taubin_iters):  # a few sparse passes over all vertices at once
        xs = xs + p.taubin_lambda * (walk @ xs - xs)
        xs = xs + p.taubin_mu * (walk @ xs - xs)
    ns = _normals(xs, fo)
    elen = row_norm(vo[ea] - vo[eb])
    cosang = np.einsum("ij,ij->i", ns[ea], ns[eb])
    concave_e = np.einsum("ij,ij->i", ns[eb] - ns[ea], vo[eb] - vo[ea]) < 0
    smooth = (cosang >= math.cos(math.radians(p.angle_deg))) & (elen <= p.max_edge)
    smooth &= ~concave_e | (cosang >= math.cos(math.radians(p.concave_deg)))
    patch = _components(m, ea[smooth], eb[smooth])
    n_patch = int(patch.max()) + 1
    tm["patches"] = 1e3 * (time.perf_counter() - t1)
    t2 = time.perf_counter()
    # creases between patches: convex when the normals open outwards along the edge
    cut = ~smooth & (elen <= p.max_edge) & (patch[ea] != patch[eb])
    ca, cb = ea[cut], eb[cut]
    dv = vo[cb] - vo[ca]
    convex = np.einsum("ij,ij->i", ns[cb] - ns[ca], dv) > 0
    pairs, cnt, n_convex = _pair_table(patch[ca], patch[cb], convex.astype(np.float64), n_patch)
    size = np.bincount(patch, minlength=n_patch)
    # tiny patches join their main neighbour first, and only it: their creases to others would chain
    # objects together
    tiny = size < p.min_patch
    tgt = _absorb(tiny, pairs, cnt)
    merge = (n_convex >= p.convex_frac * cnt) & (cnt >= p.min_crease_edges)
    merge &= ~tiny[pairs[:, 0]] & ~tiny[pairs[:, 1]]
    ga = np.concatenate([np.arange(n_patch), pairs[merge, 0]])
    gb = np.concatenate([tgt, pairs[merge, 1]])
    group = _components(n_patch, ga, gb)
    seg = group[patch]
    n_seg = int(seg.max()) + 1
    size = np.bincount(seg, minlength=n_seg)
    p = _scene_scaled(p, int(size.max()))
    # fragments too small to be objects join neighbours, strongest border first (a border across a depth
    # jump is no reason to join), or are dropped
    short = ~smooth & (elen <= p.max_edge)
    sp_, scnt, _ = _pair_table(seg[ea[short]], seg[eb[short]], np.zeros(int(short.sum())), n_seg)
    inner = sp_[:, 0] != sp_[:, 1]
    tgt = _grow_fragments(size, sp_[inner], scnt[inner], p)
    if p.gap_join_edge > 0:
        # a group still too small joins the group it shares most edges with, across depth jumps too
        ge = ~smooth & (elen <= p.gap_join_edge)
        lp, lcnt, _ = _pair_table(tgt[seg[ea[ge]]], tgt[seg[eb[ge]]], np.zeros(int(ge.sum())), n_seg)
        inner = lp[:, 0] != lp[:, 1]
        gsz = np.bincount(tgt, weights=size, minlength=n_seg)
        tgt = _absorb(gsz < p.min_object_vertices, lp[inner], lcnt[inner])[tgt]
    ce = np.flatnonzero(~smooth & (elen <= p.join_border_edge))  # smooth edges lie inside a patch
    seg2 = _join_segments(tgt[seg], ea[ce], eb[ce], elen[ce], vo, p)
    if len(views) and p.view_join_cont > 0:
        seg2 = _join_seen_continuous(seg2, vo, views, p)
    size2 = np.bincount(seg2, minlength=n_seg)
    alive = size2 >= p.min_object_vertices
    new_id = np.full(n_seg, -1, dtype=np.int32)
    # ids 1..K in order of decreasing size (stable, deterministic)
    order = np.argsort(-size2, kind="stable")
    order = order[alive[order]]
    new_id[order] = np.arange(1, len(order) + 1, dtype=np.int32)
    labels[oid] = new_id[seg2]
    tm["objects"] = 1e3 * (time.perf_counter() - t2)
    t3 = time.perf_counter()
    snorm = np.zeros_like(v)
    snorm[oid] = ns
    objects = _build_objects(mesh, labels, snorm, plane, p)
    tm["select"] = 1e3 * (time.perf_counter() - t3)
    tm["total"] = 1e3 * (time.perf_counter() - t0)
    return Segmentation(objects, _base_height(plane), plane, labels, mesh, tm)


def _scene_scaled(p: SegmentParams, largest: int) -> SegmentParams:
    """``p`` with the smallest object scaled to the scene (``min_object_fraction`` of its ``largest``
    group of patches, between ``min_object_floor`` and ``min_object_vertices``)."""
    if p.min_object_fraction <= 0:
        return p
    low = max(int(round(p.min_object_fraction * largest)), min(p.min_object_floor, p.min_object_vertices))
    return replace(p, min_object_vertices=low) if low < p.min_object_vertices else p


def _base_height(plane: np.ndarray) -> float:
    """z of the plane at x = y = 0 (for the nearly horizontal base planes this handles)."""
    return float(-plane[3] / plane[2]) if abs(plane[2]) > 1e-6 else 0.0


def _supports(v: np.ndarray, labels: np.ndarray, snorm: np.ndarray, faces: np.ndarray, p: SegmentParams):
    """Set of (a, b): object a rests on object b."""
    ea, eb = _edges(faces)
    la, lb = labels[ea], labels[eb]
    border = np.zeros(len(v), dtype=bool)
    diff = la != lb
    border[ea[diff]] = True
    border[eb[diff]] = True
    cand = np.flatnonzero(border & (labels > 0))
    if len(cand) < 2:
        return set()
    k = int(labels.max()) + 1
    zmin = np.full(k, np.inf)
    np.minimum.at(zmin, labels[labels > 0], v[labels > 0, 2])  # one pass over labelled vertices
    pr = cKDTree(v[cand]).query_pairs(p.support_radius, output_type="ndarray")
    i, j = cand[pr[:, 0]], cand[pr[:, 1]]
    # orient each pair so i is the upper vertex
    swap = v[i, 2] < v[j, 2]
    i, j = np.where(swap, j, i), np.where(swap, i, j)
    li, lj = labels[i], labels[j]
    ok = (li != lj) & (snorm[j, 2] > 0.5) & (v[i, 2] <= zmin[li] + p.support_band)
    # an object resting on another has its lowest point above the other's: one that only leans on its
    # side, or under whose overhang the other lies, does not (and two objects never rest on each other)
    ok &= zmin[li] > zmin[lj] + p.support_lift
    key = li[ok].astype(np.int64) * k + lj[ok]
    ks = np.sort(key)
    if len(ks) == 0:
        return set()
    start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    c = np.diff(np.r_[start, len(ks)])
    good = ks[start][c >= p.support_min]
    return {(int(x // k), int(x % k)) for x in good}


def _build_objects(mesh: Mesh, labels: np.ndarray, snorm: np.ndarray, plane: np.ndarray, p: SegmentParams):
    v, f = mesh.vertices, mesh.faces
    k = int(labels.max())
    if k < 1:
        return ()
    rest = _supports(v, labels, snorm, f, p)
    fl = labels[f]
    same = (fl[:, 0] == fl[:, 1]) & (fl[:, 1] == fl[:, 2]) & (fl[:, 0] > 0)
    fi = np.flatnonzero(same)
    fo = fl[fi, 0]
    order = np.argsort(fo, kind="stable")
    fi, fo = fi[order], fo[order]
    bounds = np.searchsorted(fo, np.arange(1, k + 2))
    base = _base_height(plane)
    built = []
    for oid in range(1, k + 1):  # one step per object
        faces = f[fi[bounds[oid - 1] : bounds[oid]]]
        if len(faces) == 0:
            continue
        used = np.zeros(len(v), dtype=bool)
        used[faces.ravel()] = True
        ids = np.flatnonzero(used)
        remap = np.cumsum(used) - 1
        try:
            vi, fi_ = v[ids], remap[faces]
            cog = estimate_cog(vi, fi_, float(vi[:, 2].min()) if p.cog_own_base else base)
            om = Mesh.from_arrays(vi, fi_, mesh.normals[ids], base_z=base, cog=cog)
        except ValueError:
            continue
        built.append((oid, om, ids))
    top = {oid: float(om.vertices[:, 2].max()) for oid, om, _ in built}
    ids_alive = set(top)
    supported_by = {o: tuple(sorted(b for a, b in rest if a == o and b in ids_alive)) for o in ids_alive}
    supports = {o: tuple(sorted(a for a, b in rest if b == o and a in ids_alive)) for o in ids_alive}
    rank_order = sorted(ids_alive, key=lambda o: (len(supports[o]) > 0, -top[o], o))
    rank = {o: r for r, o in enumerate(rank_order)}
    out = []
    for oid, om, ids in sorted(built, key=lambda t: rank[t[0]]):
        info = ObjectInfo(
            id=oid,
            rank=rank[oid],
            n_vertices=om.n_vertices,
            centroid=om.vertices.mean(axis=0),
            cog=om.cog.copy(),
            bbox_min=om.vertices.min(axis=0),
            bbox_max=om.vertices.max(axis=0),
            top_z=top[oid],
            supported_by=supported_by[oid],
            supports=supports[oid],
        )
        out.append(SegmentedObject(id=oid, mesh=om, vertex_ids=ids, info=info))
    return tuple(out)


def scene_objects(
    views: Sequence,
    *,
    merge_params: MergeParams | None = None,
    segment_params: SegmentParams | None = None,
    base_z: float | None = None,
) -> tuple[Segmentation, MergeResult]:
    """Range views to ranked objects: triangulate -> merge -> segment.

    ``views`` are up to ``merge_params.max_views`` range views (or already triangulated surfaces).
    Returns ``(segmentation, merge_result)``; ``segmentation.timings_ms`` holds ``triangulate``,
    ``merge``, ``segment`` and the pipeline's ``total`` in milliseconds (and segmentation's own steps).
    """
    mp = merge_params or MergeParams()
    check_views(views, mp.max_views)
    t0 = time.perf_counter()
    surfaces = [
        v if isinstance(v, ViewSurface) else triangulate(v, mp.triangulate, workspace=mp.workspace)
        for v in views
    ]
    t1 = time.perf_counter()
    merged = merge_views(surfaces, mp)
    t2 = time.perf_counter()
    seg = segment(merged.mesh, segment_params, base_z=base_z, views=merged.surfaces)
    t3 = time.perf_counter()
    seg.timings_ms.update(
        triangulate=1e3 * (t1 - t0), merge=1e3 * (t2 - t1), segment=1e3 * (t3 - t2), total=1e3 * (t3 - t0)
    )
    return seg, merged
