"""Merging up to three triangulated range views into one surface (paper section 3).

1. Optional registration refinement: projective point-to-plane ICP of each view onto the others (view 0
   is the reference), on the heap only (points above the base plane, which would otherwise let the views
   slide), with the same gated correspondences as the fusion; the corrections are reported.
2. Minimum-variance fusion: every vertex of a view is projected into each other view; where that view
   has a surface there (bilinear in its range grid, no depth jump, similar orientation, within a gate of
   the combined noise) the two surfaces measure the same place. Along the vertex's smoothed normal n, the
   other surface lies at offset ``d_j``; each sensor's noise along its viewing ray r, projected on n
   (``sigma |n . r|``), is the variance of its estimate of where the surface is. The inverse-variance
   (Kalman) estimate of the offset moves the vertex along its own viewing ray, so it stays the data point
   of its pixel. All views are updated from the unfused measurements.
3. Retriangulation: views are taken in order; a vertex of a later view that an earlier kept surface
   already covers is redundant and dropped with its triangles. The remaining pieces are stitched along
   their borders with triangles to the nearest border vertices of the earlier pieces, giving one mesh
   whose vertices are all data points, with outward normals.

Frames and units: world frame z up, metres.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import uniform_filter
from scipy.spatial import cKDTree

from graspsearch.mesh import Mesh
from graspsearch.rangeview import RangeView, rotate
from graspsearch.rangeview import row_norm as _norm
from graspsearch.triangulate import TriangulateParams, ViewSurface, triangulate

__all__ = [
    "DEFAULT_WORKSPACE",
    "MergeParams",
    "MergeResult",
    "merge_views",
    "check_views",
    "correspondences",
    "dense_points",
]


#: The work volume of the default cell: 40 cm square around the origin (the default rig's centre),
#: from 2 cm below the base plane z = 0 to 50 cm above it.
DEFAULT_WORKSPACE: tuple[float, float, float, float, float, float] = (-0.2, 0.2, -0.2, 0.2, -0.02, 0.5)


@dataclass(frozen=True)
class MergeParams:
    """Parameters of merging (metres, degrees)."""

    fuse: bool = True  #: push overlapping points together by the minimum-variance estimate
    gate_sigma: float = 3.0  #: a correspondence's offset must be within this many combined sigmas ...
    gate_abs: float = 0.001  #: ... plus this (metres; absorbs interpolation and pose error)
    max_normal_angle_deg: float = 60.0  #: corresponding surfaces must face within this angle
    min_cos: float = 0.2  #: a surface seen more obliquely than acos(min_cos) from a sensor is not fused
    normal_window: int = 5  #: pixels, box window smoothing the normals used for fusion weights
    stitch: bool = True  #: join the pieces of different views with triangles
    stitch_radius: float = 0.004  #: metres, largest edge of a stitching triangle (times the stride)
    workspace: tuple[float, float, float, float, float, float] | None = DEFAULT_WORKSPACE
    """(xmin, xmax, ymin, ymax, zmin, zmax), metres: keep only data points inside (the robot cell's
    work volume; the default is the 40 cm square around the default rig's centre); None keeps all"""
    max_views: int = 3  #: the paper uses up to three views
    icp: bool = False  #: refine the poses of views 1.. against view 0 by point-to-plane ICP
    icp_gates: tuple[float, ...] = (0.01, 0.01, 0.005, 0.005, 0.003, 0.002, 0.002, 0.001)
    """metres, the correspondence gate of each ICP step (added to the noise gate)"""
    icp_min_height: float = 0.005  #: ICP uses points this far above the base plane (the heap)
    base_z: float | None = None  #: the base plane height when known (else estimated for ICP)
    triangulate: TriangulateParams = field(default_factory=TriangulateParams)

    def __post_init__(self) -> None:
        if self.max_views < 1:
            raise ValueError(f"max_views must be >= 1, got {self.max_views}")
        if self.gate_sigma <= 0 or self.gate_abs < 0:
            raise ValueError(
                f"gate_sigma must be > 0 and gate_abs >= 0, got {self.gate_sigma}, {self.gate_abs}"
            )
        if not self.icp_gates or min(self.icp_gates) <= 0:
            raise ValueError(
                f"icp_gates must be a non-empty tuple of positive metres, got {self.icp_gates!r}"
            )
        if self.workspace is not None and len(self.workspace) != 6:
            raise ValueError(
                f"workspace must be (xmin, xmax, ymin, ymax, zmin, zmax), got {self.workspace!r}"
            )


@dataclass(frozen=True, eq=False)
class MergeResult:
    """The merged scene.

    Attributes
    ----------
    mesh : the whole merged scene (objects and base plane), outward normals
    corrections : (k, 4, 4) float64, the rigid correction applied to each view's pose (identity when
        ICP is off): ``corrected world_M_sensor = corrections[i] @ world_M_sensor``
    timings_ms : per step, milliseconds
    source_view : (n,) int64, index of the view each mesh vertex comes from
    source_pixel : (n,) int64, its flat pixel index ``v * W + u`` in that view
    n_seen : (n,) int64, how many views measured the place of each vertex (1 = no overlap)
    surfaces : the per-view triangulated surfaces (after ICP, before fusion), for evaluation
    surface_seen : per surface, (n_i,) int64: how many views measured the place of each of its vertices
    """

    mesh: Mesh
    corrections: np.ndarray
    timings_ms: dict[str, float]
    source_view: np.ndarray
    source_pixel: np.ndarray
    n_seen: np.ndarray
    surfaces: tuple[ViewSurface, ...] = ()
    surface_seen: tuple[np.ndarray, ...] = ()


def check_views(views: Sequence, max_views: int = 3) -> None:
    """Raise ``ValueError`` naming the problem: no views, too many, wrong type, duplicate (sensor_id, seq)."""
    if views is None or len(views) == 0:
        raise ValueError(f"views: no views given (need 1 to {max_views})")
    if len(views) > max_views:
        raise ValueError(f"views: {len(views)} views given, at most {max_views} are merged")
    seen = {}
    for i, v in enumerate(views):
        rv = v.view if isinstance(v, ViewSurface) else v
        if not isinstance(rv, RangeView):
            raise ValueError(f"views[{i}] must be a RangeView or ViewSurface, got {type(v).__name__}")
        key = (rv.sensor_id, rv.seq)
        if key in seen:
            raise ValueError(
                f"views[{i}] and views[{seen[key]}] have the same sensor_id {rv.sensor_id!r} and seq {rv.seq}"
            )
        seen[key] = i


def _smoothed_normals(s: ViewSurface, window: int) -> np.ndarray:
    """(n, 3) unit normals of ``s`` averaged over a ``window`` x ``window`` pixel box."""
    h, w = s.grid_shape
    img = np.zeros((h * w, 3))
    img[s.grid] = s.normals
    img = uniform_filter(img.reshape(h, w, 3), size=(window, window, 1), mode="constant")
    n = img.reshape(-1, 3)[s.grid]
    ln = _norm(n)[:, None]
    return np.where(ln > 1e-12, n / np.maximum(ln, 1e-12), s.normals)


@dataclass(frozen=True, eq=False)
class _Corr:
    ok: np.ndarray  # (n,) bool, a correspondence exists
    d: np.ndarray  # (n,) offset of the other surface along the normal, metres
    var: np.ndarray  # (n,) variance of that estimate, m^2
    corners: np.ndarray  # (n, 4) flat pixel indices of the bilinear corners in the other view


def correspondences(
    src: ViewSurface, src_n: np.ndarray, dst: ViewSurface, dst_n: np.ndarray, p: MergeParams
) -> _Corr:
    """Where the surface of ``dst`` lies relative to each vertex of ``src``, along ``src_n`` (n, 3).

    The vertex is projected into ``dst``'s image; ``dst``'s depth, bilinear over the four surrounding
    pixels (all vertices of ``dst``, no depth jump), gives the point q of ``dst``'s surface on the ray of
    ``dst`` through the vertex. ``d = n . (q - vertex)`` and its variance is ``dst``'s noise along its
    ray projected on n, shrunk by the bilinear weights.
    """
    v = dst.view
    h, w = dst.grid_shape
    st = dst.stride
    r, t = v.world_M_sensor[:3, :3], v.world_M_sensor[:3, 3]
    n_src = src.n_vertices
    rel = src.vertices - t  # world vector from dst's sensor to each vertex
    ps = rotate(r.T, rel)  # into dst's sensor frame
    z = ps[:, 2]
    zs = np.where(z > 1e-6, z, 1.0)
    u = (v.fx * ps[:, 0] / zs + v.cx) / st  # grid coordinates
    vv = (v.fy * ps[:, 1] / zs + v.cy) / st
    inside = (z > 1e-6) & (u >= 0) & (vv >= 0) & (u < w - 1) & (vv < h - 1)
    fu0, fv0 = np.floor(u), np.floor(vv)
    c00 = np.zeros(n_src, dtype=np.int64)
    c00[inside] = fv0[inside].astype(np.int64) * w + fu0[inside].astype(np.int64)
    corners = c00[:, None] + np.array([0, 1, w, w + 1])
    # np.take gathers 3x faster than fancy indexing (same values)
    vid = np.take(dst.pixel_map(), corners)  # (n, 4)
    cand = np.flatnonzero(inside & (vid[:, 0] >= 0) & (vid[:, 1] >= 0) & (vid[:, 2] >= 0) & (vid[:, 3] >= 0))
    # the rest only on the candidates
    cc, zc = np.take(corners, cand, axis=0), z[cand]
    fu = u[cand] - fu0[cand]
    fv = vv[cand] - fv0[cand]
    dz = np.take(dst.grid_depth().reshape(-1), cc).astype(np.float64)  # (k, 4)
    wts = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], axis=1)
    dmax = np.maximum(np.maximum(dz[:, 0], dz[:, 1]), np.maximum(dz[:, 2], dz[:, 3]))
    dmin = np.minimum(np.minimum(dz[:, 0], dz[:, 1]), np.minimum(dz[:, 2], dz[:, 3]))
    ok = (dmax - dmin) <= p.triangulate.max_jump + p.triangulate.max_jump_rel * dmax
    zi = np.einsum("ij,ij->i", dz, wts)
    nc = np.take(src_n, cand, axis=0)
    relc = np.take(rel, cand, axis=0)
    reln = np.einsum("ij,ij->i", relc, nc)  # n . (vertex - sensor)
    dist = _norm(relc)
    # q - vertex = (zi / z - 1) (vertex - sensor)
    d = (zi / zc - 1.0) * reln
    cj = np.abs(reln) / dist
    var = v.noise.sigma(zi) ** 2 * cj**2 * np.einsum("ij,ij->i", wts, wts)
    ok &= cj >= p.min_cos
    nn = np.take(dst_n, vid[cand, 0], axis=0)
    ok &= np.einsum("ij,ij->i", nn, nc) >= math.cos(math.radians(p.max_normal_angle_deg))
    ci = np.abs(np.einsum("ij,ij->i", np.take(src.rays(), cand, axis=0), nc))
    var_i = (src.sigma[cand] * ci) ** 2
    ok &= np.abs(d) <= p.gate_sigma * np.sqrt(var + var_i) + p.gate_abs
    good = cand[ok]
    out_ok = np.zeros(n_src, dtype=bool)
    out_ok[good] = True
    out_d = np.zeros(n_src)
    out_d[good] = d[ok]
    out_var = np.full(n_src, np.inf)
    out_var[good] = var[ok]
    return _Corr(ok=out_ok, d=out_d, var=out_var, corners=corners)


def _crop(s: ViewSurface, ws) -> ViewSurface:
    if ws is None:
        return s
    x, y, z = s.vertices.T
    keep = (x >= ws[0]) & (x <= ws[1]) & (y >= ws[2]) & (y <= ws[3]) & (z >= ws[4]) & (z <= ws[5])
    return s if keep.all() else s.select(keep)


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of the rotation vector ``w`` (radians)."""
    th = float(np.linalg.norm(w))
    if th < 1e-15:
        return np.eye(3)
    k = w / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * kx + (1 - math.cos(th)) * kx @ kx


def _icp(surfaces: list[ViewSurface], p: MergeParams) -> list[np.ndarray]:
    """Corrections (4, 4) of views 1.. (view 0 is the reference): projective point-to-plane ICP.

    Each view is registered on the heap (its points ``icp_min_height`` above the base plane) onto the
    other views, those already corrected in their corrected place. Correspondences are the ones the
    fusion uses (:func:`correspondences`: the other surface along the other sensor's ray, similar
    orientation, within a gate), so a point seen by only one sensor is never pulled onto a neighbouring
    surface, which is what biases nearest-neighbour ICP between sensors 120 degrees apart. Each step
    solves the 6x6 weighted normal equations of ``n . (w x (p - c) + t) = d`` for all pairs at once;
    the gate shrinks from ``icp_gates[0]`` to the last one.
    """
    allz = np.concatenate([s.vertices[:, 2] for s in surfaces])
    base = p.base_z if p.base_z is not None else float(np.median(allz[allz <= np.percentile(allz, 30)]))
    sn = [_smoothed_normals(s, p.normal_window) for s in surfaces]
    out = [np.eye(4) for _ in surfaces]
    cur = list(surfaces)
    cur_n = list(sn)
    for j in range(1, len(surfaces)):  # one registration per view
        heap = surfaces[j].vertices[:, 2] > base + p.icp_min_height
        if heap.sum() < 10:
            continue
        src0 = surfaces[j].select(heap)
        n0 = _smoothed_normals(src0, p.normal_window)
        centre = src0.vertices.mean(axis=0)
        m = np.eye(4)
        for gate in p.icp_gates:  # a fixed schedule of Gauss-Newton steps
            src = src0.transformed(m)
            nrm = rotate(m[:3, :3], n0)
            pg = dataclasses.replace(p, gate_abs=gate)
            a = np.zeros((6, 6))
            b = np.zeros(6)
            for i in range(len(surfaces)):
                if i == j:
                    continue
                c = correspondences(src, nrm, cur[i], cur_n[i], pg)
                sel = c.ok
                if sel.sum() < 6:
                    continue
                pts, nn, d = src.vertices[sel] - centre, nrm[sel], c.d[sel]
                ci = np.abs(np.einsum("ij,ij->i", src.rays()[sel], nn))
                w = 1.0 / (c.var[sel] + (src.sigma[sel] * ci) ** 2)
                jac = np.hstack([np.cross(pts, nn), nn])  # (k, 6)
                a += jac.T @ (jac * w[:, None])
                b += jac.T @ (w * d)
            if not np.isfinite(a).all() or np.linalg.matrix_rank(a) < 6:
                break
            x = np.linalg.solve(a, b)
            step = np.eye(4)
            step[:3, :3] = _rodrigues(x[:3])
            step[:3, 3] = centre + x[3:] - step[:3, :3] @ centre
            m = step @ m
        out[j] = m
        cur[j] = surfaces[j].transformed(m)
        cur_n[j] = rotate(m[:3, :3], sn[j])
    return out


def _boundary_edges(faces: np.ndarray, n: int) -> np.ndarray:
    """(k, 2) directed edges (as wound in their face) used by exactly one face."""
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = np.minimum(e[:, 0], e[:, 1]) * np.int64(n) + np.maximum(e[:, 0], e[:, 1])
    order = np.argsort(key, kind="stable")
    k = key[order]
    first = np.r_[True, k[1:] != k[:-1]]
    last = np.r_[k[1:] != k[:-1], True]
    single = order[first & last]
    return e[single]


def _stitch(
    verts: np.ndarray, normals: np.ndarray, faces: np.ndarray, piece: np.ndarray, radius: float
) -> np.ndarray:
    """Triangles (k, 3) joining the border of each piece to the border vertices of the earlier pieces."""
    n = len(verts)
    be = _boundary_edges(faces, n)
    if len(be) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    bp = piece[be[:, 0]]
    same = bp == piece[be[:, 1]]
    be, bp = be[same], bp[same]
    on_border = np.zeros(n, dtype=bool)
    on_border[be.ravel()] = True
    out = []
    for j in range(1, int(piece.max()) + 1):  # one step per view
        mine = be[bp == j]
        cand = np.flatnonzero(on_border & (piece < j))
        if len(mine) == 0 or len(cand) == 0:
            continue
        tree = cKDTree(verts[cand])
        a, b = mine[:, 0], mine[:, 1]
        dist, k = tree.query(0.5 * (verts[a] + verts[b]), distance_upper_bound=radius)
        ok = np.isfinite(dist)
        c = cand[np.where(ok, k, 0)]
        ok &= (_norm(verts[c] - verts[a]) <= radius) & (_norm(verts[c] - verts[b]) <= radius)
        a, b, c = a[ok], b[ok], c[ok]
        tri = np.stack([b, a, c], axis=1)
        cr = np.cross(verts[a] - verts[b], verts[c] - verts[b])
        flip = np.einsum("ij,ij->i", cr, normals[a] + normals[b]) < 0
        tri[flip] = tri[flip][:, [1, 0, 2]]
        out.append(tri)
    return np.concatenate(out) if out else np.zeros((0, 3), dtype=np.int64)


def merge_views(views: Sequence[RangeView | ViewSurface], params: MergeParams | None = None) -> MergeResult:
    """Merge up to three views into one triangulated surface.

    Parameters
    ----------
    views : range views (triangulated here with ``params.triangulate``) or already triangulated surfaces
    params : merging parameters

    Raises
    ------
    ValueError
        no views, more than ``params.max_views``, two views with the same sensor id and sequence number,
        or nothing left inside the workspace.
    """
    p = params or MergeParams()
    check_views(views, p.max_views)
    tm: dict[str, float] = {}
    t0 = time.perf_counter()
    surfaces = [
        v if isinstance(v, ViewSurface) else triangulate(v, p.triangulate, workspace=p.workspace)
        for v in views
    ]
    tm["triangulate"] = 1e3 * (time.perf_counter() - t0)
    t1 = time.perf_counter()
    surfaces = [_crop(s, p.workspace) for s in surfaces]
    for i, s in enumerate(surfaces):
        if s.n_vertices == 0:
            raise ValueError(f"views[{i}] ({s.view.sensor_id!r}) has no surface inside the workspace")
    k = len(surfaces)
    corrections = np.tile(np.eye(4), (k, 1, 1))
    if p.icp and k > 1:
        corr = _icp(surfaces, p)
        corrections = np.stack(corr)
        surfaces = [s.transformed(c) for s, c in zip(surfaces, corr, strict=True)]
    tm["icp"] = 1e3 * (time.perf_counter() - t1)
    t2 = time.perf_counter()
    sn = [_smoothed_normals(s, p.normal_window) for s in surfaces]
    corr = {
        (i, j): correspondences(surfaces[i], sn[i], surfaces[j], sn[j], p)
        for i in range(k)
        for j in range(k)
        if i != j
    }
    fused = []
    n_seen = []
    for i, s in enumerate(surfaces):  # one step per view
        ci = np.abs(np.einsum("ij,ij->i", s.rays(), sn[i]))
        w_self = 1.0 / np.maximum((s.sigma * np.maximum(ci, p.min_cos)) ** 2, 1e-18)
        num = np.zeros(s.n_vertices)
        den = w_self.copy()
        seen = np.ones(s.n_vertices, dtype=np.int64)
        for j in range(k):
            if j != i:
                c = corr[(i, j)]
                wj = np.where(c.ok, 1.0 / np.maximum(c.var, 1e-18), 0.0)
                num += wj * c.d
                den += wj
                seen += c.ok
        v = s.vertices
        if p.fuse:
            delta = num / den  # along the normal
            rdotn = np.einsum("ij,ij->i", s.rays(), sn[i])
            move = (ci >= p.min_cos) & (seen > 1)
            tr = np.where(move, delta / np.where(move, rdotn, -1.0), 0.0)
            tr = np.clip(tr, -5 * s.sigma, 5 * s.sigma)
            v = v + s.rays() * tr[:, None]
        fused.append(v)
        n_seen.append(seen)
    tm["fuse"] = 1e3 * (time.perf_counter() - t2)
    t3 = time.perf_counter()
    # redundancy: a vertex of view j is dropped where an earlier view's kept surface covers it
    kept_pix = []
    keep = []
    for j, s in enumerate(surfaces):
        covered = np.zeros(s.n_vertices, dtype=bool)
        for i in range(j):
            c = corr[(j, i)]
            kc = kept_pix[i][c.corners]
            covered |= c.ok & kc[:, 0] & kc[:, 1] & kc[:, 2] & kc[:, 3]
        kept = ~covered
        gh, gw = s.grid_shape
        kp = np.zeros(gh * gw, dtype=bool)
        kp[s.grid[kept]] = True
        kept_pix.append(kp)
        keep.append(kept)
    vs, ns, fs, piece, sview, spix, seen = [], [], [], [], [], [], []
    off = 0
    for j, s in enumerate(surfaces):
        kf = keep[j][s.faces]
        f = s.faces[kf[:, 0] & kf[:, 1] & kf[:, 2]]
        used = np.zeros(s.n_vertices, dtype=bool)
        used[f.ravel()] = True
        remap = np.cumsum(used) - 1
        vs.append(fused[j][used])
        ns.append(sn[j][used])
        fs.append(remap[f] + off)
        piece.append(np.full(int(used.sum()), j, dtype=np.int64))
        sview.append(np.full(int(used.sum()), j, dtype=np.int64))
        spix.append(s.pixel[used])
        seen.append(n_seen[j][used])
        off += int(used.sum())
    verts = np.concatenate(vs)
    faces = np.concatenate(fs)
    normals = np.concatenate(ns)
    pieces = np.concatenate(piece)
    if p.stitch and k > 1:
        radius = p.stitch_radius * max(s.stride for s in surfaces)
        faces = np.concatenate([faces, _stitch(verts, normals, faces, pieces, radius)])
    tm["retriangulate"] = 1e3 * (time.perf_counter() - t3)
    t4 = time.perf_counter()
    # normals: each view's normals smoothed over a small pixel window (outward, much less noisy than
    # the raw faces'); the scene's cog is only its vertex mean (objects get theirs from segmentation)
    mesh = Mesh.from_arrays(verts, faces, normals, base_z=p.base_z, cog=verts.mean(axis=0))
    tm["mesh"] = 1e3 * (time.perf_counter() - t4)
    tm["total"] = 1e3 * (time.perf_counter() - t0)
    return MergeResult(
        mesh=mesh,
        corrections=corrections,
        timings_ms=tm,
        source_view=np.concatenate(sview),
        source_pixel=np.concatenate(spix),
        n_seen=np.concatenate(seen),
        surfaces=tuple(surfaces),
        surface_seen=tuple(n_seen),
    )


def dense_points(
    merged: MergeResult, vertex_ids: np.ndarray, max_step: float = 0.003, max_step_rel: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    """The full-resolution data behind some vertices of a merged scene: every pixel of the stride x stride
    block of its view's depth image that each vertex was taken from (the vertex's own pixel first in its
    block), back-projected to the world frame.

    A triangulated view keeps every ``stride``-th pixel; the pixels between are measurements of the same
    surface, and a plane fitted to all of them has a quarter of the noise variance at stride 2. A pixel
    whose depth differs from its vertex pixel's by more than ``max_step + max_step_rel * depth`` (metres)
    lies across a depth jump and is left out.

    merged : the merge of the views; vertex_ids : (k,) int indices into ``merged.mesh.vertices``.
    Returns ``(points (m, 3) float64 metres, owner (m,) int64)``: ``owner`` indexes ``vertex_ids``.
    """
    ids = np.asarray(vertex_ids, dtype=np.int64).reshape(-1)
    pts, own = [], []
    if not merged.surfaces:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    for k, surf in enumerate(merged.surfaces):  # one step per view
        mine = np.flatnonzero(merged.source_view[ids] == k)
        if len(mine) == 0:
            continue
        view, st = surf.view, int(surf.stride)
        h, w = view.depth.shape
        m = view.world_M_sensor

        def depth_at(r: np.ndarray, c: np.ndarray, depth=view.depth) -> np.ndarray:
            # only the pixels asked for, in metres (NaN, no return, as 0): not the whole image per object
            return np.nan_to_num(depth[r, c].astype(np.float64))

        pix = merged.source_pixel[ids[mine]]
        r0, c0 = pix // w, pix % w
        d0 = depth_at(r0, c0)
        for dr in range(st):
            for dc in range(st):
                r, c = r0 + dr, c0 + dc
                inside = (r < h) & (c < w)
                rr, cc = np.where(inside, r, 0), np.where(inside, c, 0)
                d = depth_at(rr, cc)
                ok = inside & (d > 0) & (np.abs(d - d0) <= max_step + max_step_rel * d0)
                x = (cc[ok] - view.cx) * d[ok] / view.fx
                y = (rr[ok] - view.cy) * d[ok] / view.fy
                local = np.stack([x, y, d[ok]], axis=1)
                pts.append(local @ m[:3, :3].T + m[:3, 3])
                own.append(mine[ok])
    if not pts:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    return np.concatenate(pts), np.concatenate(own)
