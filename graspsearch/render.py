"""Draw a plan to a picture, headless, on the CPU: the surface coloured by segment, the chosen object
highlighted, the grasps drawn as gripper outlines.

A virtual pinhole camera looks at the objects from above and aside. Open3D's
``t.geometry.RaycastingScene`` casts one ray per pixel on the CPU and returns per-pixel depth, triangle id,
barycentric coordinates and face normal; everything else is numpy: each pixel takes the label of the
triangle's nearest vertex, is shaded by a head light and a key light, the target object keeps its full
colour while the others are muted and it gets a dark outline; a floor quad with a faint 5 cm checker
shows the base plane (faces labelled 0, the reconstructed base plane, are left out unless
``RenderParams.base_faces``: casting rays costs in proportion to the triangles, and the plane is most of
them). The camera frames every object and the grippers.

Each grasp's three gripper boxes (two fingers, palm; see :meth:`graspsearch.gripper.Gripper.box_corners`)
are projected and their edges rasterised, solid where they are in front of the surface, faint where it
hides them; the contacts are marked with dots. Rank 0 (the best grasp) is drawn in red, the others in
blues; a legend top left gives each one's quality.

Camera frame as everywhere: x right, y down, z forward; ``world_M_camera`` maps it into the world
(z up, metres).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .io import write_png

__all__ = ["RenderParams", "render_plan", "render_arrays", "look_at", "label_colours"]

#: Edges of a box as pairs of corner indices, corners ordered as ``Gripper.box_corners`` gives them
#: (sign of x, y, z over (-1, 1) with z fastest).
_BOX_EDGES = np.array(
    [[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]]
)
_RANK_COLOURS = np.array([[215, 25, 40], [25, 90, 200], [60, 140, 230], [110, 170, 240], [150, 195, 245]])


@dataclass(frozen=True)
class RenderParams:
    """How the picture is framed and drawn."""

    width: int = 960  #: pixels
    height: int = 720  #: pixels
    azimuth_deg: float = -60.0  #: direction of the camera around world z, from +x, degrees
    elevation_deg: float = 40.0  #: height of the camera above the horizon, degrees
    fov_deg: float = 40.0  #: vertical field of view, degrees
    margin: float = 1.1  #: the framed bounding sphere fills 1 / margin of the view
    line_px: int = 2  #: thickness of gripper outlines, pixels
    muted: float = 0.55  #: how far non-target objects are blended towards grey, 0..1
    floor: bool = True  #: draw a floor quad at the base plane
    legend: bool = True  #: print each grasp's rank colour and quality top left
    base_faces: bool = False  #: draw faces labelled 0 (the base plane); else the floor quad stands for them
    background: tuple[int, int, int] = (250, 250, 250)

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 16 <= v <= 8192:
                raise ValueError(f"render.{name} must be a whole number of pixels in [16, 8192], got {v!r}")
        if not 1.0 <= self.fov_deg <= 150.0:
            raise ValueError(f"render.fov_deg must be in [1, 150], got {self.fov_deg!r}")
        if not -89.0 <= self.elevation_deg <= 89.0:
            raise ValueError(f"render.elevation_deg must be in [-89, 89], got {self.elevation_deg!r}")
        if not self.margin >= 1.0:
            raise ValueError(f"render.margin must be >= 1, got {self.margin!r}")
        if isinstance(self.line_px, bool) or not isinstance(self.line_px, int) or not 1 <= self.line_px <= 8:
            raise ValueError(f"render.line_px must be an integer in [1, 8], got {self.line_px!r}")
        if not 0.0 <= self.muted <= 1.0:
            raise ValueError(f"render.muted must be in [0, 1], got {self.muted!r}")


def label_colours(labels: np.ndarray) -> np.ndarray:
    """A distinct, stable colour per label: ``(n,) int -> (n, 3) float64`` in [0, 1].

    Labels follow the segmentation's convention: objects >= 1 (label 1 orange), 0 the base plane and -1
    unassigned, both grey."""
    lab = np.asarray(labels, dtype=np.int64)
    h = (lab * 0.61803398875 + 0.462) % 1.0
    s = np.full(lab.shape, 0.6)
    v = np.where(lab % 2 == 0, 0.92, 0.78)
    i = np.floor(h * 6).astype(np.int64) % 6
    f = h * 6 - np.floor(h * 6)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    table = np.stack(
        [np.stack([v, t, p], -1), np.stack([q, v, p], -1), np.stack([p, v, t], -1),
         np.stack([p, q, v], -1), np.stack([t, p, v], -1), np.stack([v, p, q], -1)], 0
    )  # fmt: skip
    rgb = np.take_along_axis(table, i[None, ..., None].repeat(3, -1), 0)[0]
    return np.where((lab <= 0)[..., None], 0.72, rgb)


def look_at(centre: np.ndarray, radius: float, params: RenderParams) -> tuple[np.ndarray, np.ndarray]:
    """The camera that frames a sphere (``centre`` (3,), ``radius`` metres) from the params' direction.

    Returns ``K`` (3, 3) float64 intrinsics (pixel centres at integer coordinates) and ``world_M_camera``
    (4, 4) float64.
    """
    az, el = math.radians(params.azimuth_deg), math.radians(params.elevation_deg)
    back = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    half = math.radians(params.fov_deg) / 2
    aspect = params.width / params.height
    half_min = min(half, math.atan(math.tan(half) * aspect))
    dist = params.margin * max(radius, 1e-3) / math.sin(half_min)
    eye = np.asarray(centre, dtype=np.float64) + dist * back
    z = -back
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    f = (params.height / 2) / math.tan(half)
    k = np.array([[f, 0, (params.width - 1) / 2], [0, f, (params.height - 1) / 2], [0, 0, 1.0]])
    return k, m


def _project(points: np.ndarray, k: np.ndarray, camera_M_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3) world points -> ((..., 2) pixel coordinates, (...,) camera z)."""
    pc = points @ camera_M_world[:3, :3].T + camera_M_world[:3, 3]
    z = pc[..., 2]
    zs = np.where(np.abs(z) > 1e-9, z, 1e-9)
    uv = np.stack([k[0, 0] * pc[..., 0] / zs + k[0, 2], k[1, 1] * pc[..., 1] / zs + k[1, 2]], -1)
    return uv, z


def _segment_samples(
    a: np.ndarray, b: np.ndarray, k: np.ndarray, camera_M_world: np.ndarray, max_samples: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample 3-D segments ``a``-``b`` (s, 3) densely enough for one sample per pixel after projection.

    Segments are first clipped to the camera's near plane. Returns pixel coordinates (t, 2) float64,
    camera depth (t,) and the segment index (t,) of every sample.
    """
    near = 1e-3
    ca = a @ camera_M_world[:3, :3].T + camera_M_world[:3, 3]
    cb = b @ camera_M_world[:3, :3].T + camera_M_world[:3, 3]
    keep = (ca[:, 2] > near) | (cb[:, 2] > near)
    ca, cb, seg = ca[keep], cb[keep], np.flatnonzero(keep)
    ta = np.clip((near - ca[:, 2]) / np.where(cb[:, 2] != ca[:, 2], cb[:, 2] - ca[:, 2], 1), 0, 1)
    ta = np.where(ca[:, 2] < near, ta, 0.0)
    tb = np.clip((near - cb[:, 2]) / np.where(ca[:, 2] != cb[:, 2], ca[:, 2] - cb[:, 2], 1), 0, 1)
    tb = np.where(cb[:, 2] < near, tb, 0.0)
    ca, cb = ca + ta[:, None] * (cb - ca), cb + tb[:, None] * (ca - cb)
    ident = np.eye(4)
    ua, _ = _project(ca, k, ident)
    ub, _ = _project(cb, k, ident)
    n = np.clip(np.ceil(np.abs(ub - ua).max(axis=1)).astype(np.int64) + 1, 2, max_samples)
    owner = np.repeat(np.arange(len(n)), n)
    start = np.repeat(np.cumsum(n) - n, n)
    t = (np.arange(owner.size) - start) / (n[owner] - 1)
    p = ca[owner] + t[:, None] * (cb[owner] - ca[owner])
    uv, z = _project(p, k, ident)
    return uv, z, seg[owner]


def _as_vertices_faces(scene_mesh) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(scene_mesh, tuple | list) and len(scene_mesh) == 2:
        v, f = scene_mesh
    else:
        v, f = scene_mesh.vertices, scene_mesh.faces
    v, f = np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"scene mesh needs (n, 3) vertices and (m, 3) faces, got {v.shape} and {f.shape}")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError("scene mesh faces index vertices out of range")
    return v, f


def render_arrays(
    vertices: np.ndarray,
    faces: np.ndarray,
    labels: np.ndarray | None,
    poses: np.ndarray,
    widths: np.ndarray,
    gripper,
    *,
    contacts: np.ndarray | None = None,
    target: int | None = None,
    base_z: float | None = None,
    qualities: np.ndarray | None = None,
    params: RenderParams | None = None,
) -> np.ndarray:
    """Render a labelled surface and gripper outlines to an RGB image.

    Parameters
    ----------
    vertices : (n, 3) float, metres, world frame
    faces : (m, 3) int
    labels : (n,) int segment label per vertex (objects >= 1; 0 base plane and -1 unassigned are drawn
        grey), or ``None`` (one colour)
    poses : (k, 4, 4) float64, ``world_M_tool`` of the grasps, best first
    widths : (k,) float64, finger openings, metres
    gripper : a :class:`graspsearch.gripper.Gripper` (its ``box_corners`` is drawn); may be ``None`` when
        ``k == 0``
    contacts : (k, 2, 3) float64 contact points to mark, or ``None``
    target : label of the object to highlight; ``None`` highlights nothing (every object in full colour)
    base_z : height of the floor quad; the lowest vertex when ``None``
    qualities : (k,) grasp qualities, printed in a legend top left (none when ``None``)
    params : framing and style

    Returns
    -------
    (H, W, 3) uint8 image
    """
    import open3d as o3d  # the raycaster; imported here so the module loads without it

    prm = params or RenderParams()
    v, f = _as_vertices_faces((vertices, faces))
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    widths = np.asarray(widths, dtype=np.float64).reshape(-1)
    if len(widths) != len(poses):
        raise ValueError(f"got {len(poses)} grasp poses but {len(widths)} widths")
    if len(poses) and gripper is None:
        raise ValueError("a gripper is needed to draw grasps")
    if not np.isfinite(poses).all() or not np.isfinite(widths).all():
        raise ValueError("grasp poses and widths must be finite")
    lab = np.full(len(v), -1, np.int64) if labels is None else np.asarray(labels, dtype=np.int64).reshape(-1)
    if lab.shape != (len(v),):
        raise ValueError(f"labels must have one entry per vertex ({len(v)}), got {lab.shape}")
    if labels is None and len(v):
        lab[:] = 1
    if target is not None and not (lab == target).any():
        target = None  # e.g. a single part (labels all 1) whose grasps name object 0: nothing to single out
    corners = (
        np.stack([gripper.box_corners(p, float(w)) for p, w in zip(poses, widths, strict=True)])  # k grasps
        if len(poses)
        else np.zeros((0, 3, 8, 3))
    )

    # -- framing: every object and the grippers -------------------------------------------------------
    focus = v[lab > 0]
    if len(focus) == 0:
        focus = v
    pts = np.concatenate([focus, corners.reshape(-1, 3)]) if len(focus) or corners.size else np.zeros((1, 3))
    if len(pts) == 0:
        pts = np.zeros((1, 3))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    k_mat, world_M_camera = look_at(centre, radius, prm)
    camera_M_world = np.linalg.inv(world_M_camera)
    bz = float(v[:, 2].min()) if base_z is None and len(v) else float(base_z or 0.0)

    # -- ray casting ---------------------------------------------------------------------------------
    w, h = prm.width, prm.height
    # only what can be in the picture: faces near the framed sphere (the floor quad shows the rest)
    if len(f):
        d = np.linalg.norm(v[f].mean(axis=1) - centre, axis=1)
        keep = d < 4.0 * max(radius, 0.05)
        if not prm.base_faces and prm.floor:
            keep &= ~(lab[f] == 0).all(axis=1)
        f = f[keep]
    scene = o3d.t.geometry.RaycastingScene()
    if len(f):
        scene.add_triangles(
            o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32))
        )
    floor_id = -2
    if prm.floor:
        s = max(4.0 * radius, 0.2)
        quad = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]]) + [centre[0], centre[1], bz - 5e-4]
        tris = np.array([[0, 1, 2], [0, 2, 3]], np.uint32)
        floor_id = scene.add_triangles(o3d.core.Tensor(quad.astype(np.float32)), o3d.core.Tensor(tris))
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d_cam = np.stack([(uu - k_mat[0, 2]) / k_mat[0, 0], (vv - k_mat[1, 2]) / k_mat[1, 1], np.ones((h, w))], 2)
    d_world = d_cam @ world_M_camera[:3, :3].T
    rays = np.concatenate([np.broadcast_to(world_M_camera[:3, 3], d_world.shape), d_world], -1)
    hit = scene.cast_rays(o3d.core.Tensor(rays.reshape(-1, 6).astype(np.float32)))
    t_hit = hit["t_hit"].numpy().reshape(h, w).astype(np.float64)  # = camera z (direction z is 1)
    geom = hit["geometry_ids"].numpy().reshape(h, w).astype(np.int64)
    prim = hit["primitive_ids"].numpy().reshape(h, w).astype(np.int64)
    uvs = hit["primitive_uvs"].numpy().reshape(h, w, 2).astype(np.float64)
    nrm = hit["primitive_normals"].numpy().reshape(h, w, 3).astype(np.float64)
    invalid = np.iinfo(np.uint32).max
    on_mesh = np.isfinite(t_hit) & (geom == 0) & (geom != invalid) & bool(len(f))
    on_floor = np.isfinite(t_hit) & (geom == floor_id)

    # -- colour and shade ----------------------------------------------------------------------------
    img = np.empty((h, w, 3))
    img[:] = np.asarray(prm.background, dtype=np.float64) / 255.0
    view_dir = d_world / np.linalg.norm(d_world, axis=-1, keepdims=True)
    key = np.array([0.35, -0.45, 0.82])
    key /= np.linalg.norm(key)
    lambert = 0.3 + 0.45 * np.abs(np.einsum("hwc,hwc->hw", nrm, view_dir)) + 0.3 * np.abs(nrm @ key)
    pix_label = np.full((h, w), -1, np.int64)
    if on_mesh.any():
        pr = prim[on_mesh]
        bary = np.column_stack([1 - uvs[on_mesh].sum(axis=1), uvs[on_mesh]])
        vid = f[pr, np.argmax(bary, axis=1)]
        pix_label[on_mesh] = lab[vid]
        col = label_colours(pix_label[on_mesh])
        if target is not None:
            mute = (pix_label[on_mesh] != target)[:, None] * prm.muted
            col = col * (1 - mute) + 0.8 * mute
        img[on_mesh] = np.clip(col * lambert[on_mesh, None], 0, 1)
    if on_floor.any():
        p = world_M_camera[:3, 3] + t_hit[on_floor, None] * d_world[on_floor]
        checker = (np.floor(p[:, 0] / 0.05) + np.floor(p[:, 1] / 0.05)) % 2
        img[on_floor] = (0.86 + 0.04 * checker)[:, None] * np.array([1.0, 1.0, 0.98])
    if target is not None:
        tgt = pix_label == target
        inner = tgt.copy()
        inner[1:-1, 1:-1] = tgt[1:-1, 1:-1] & tgt[:-2, 1:-1] & tgt[2:, 1:-1] & tgt[1:-1, :-2] & tgt[1:-1, 2:]
        img[tgt & ~inner] = 0.1
    out = np.round(img * 255).astype(np.uint8)

    # -- grippers: outlines, solid where visible -----------------------------------------------------
    if len(poses):
        kk = len(poses)
        a = corners[:, :, _BOX_EDGES[:, 0]].reshape(-1, 3)  # (k * 3 boxes * 12 edges, 3)
        b = corners[:, :, _BOX_EDGES[:, 1]].reshape(-1, 3)
        rank = np.repeat(np.arange(kk), 3 * len(_BOX_EDGES))
        uv, z, seg = _segment_samples(a, b, k_mat, camera_M_world, 4 * (w + h))
        colour = _RANK_COLOURS[np.minimum(rank[seg], len(_RANK_COLOURS) - 1)]
        _draw_points(out, uv, z, colour, t_hit, prm.line_px, tol=0.004)
        if contacts is not None:
            c = np.asarray(contacts, dtype=np.float64).reshape(-1, 3)
            cuv, cz = _project(c, k_mat, camera_M_world)
            crank = np.repeat(np.arange(len(c) // 2), 2)
            ccol = _RANK_COLOURS[np.minimum(crank, len(_RANK_COLOURS) - 1)]
            _draw_points(out, cuv, cz, np.full_like(ccol, 20), t_hit, prm.line_px + 5, tol=0.004)
            _draw_points(out, cuv, cz, np.full_like(ccol, 255), t_hit, prm.line_px + 3, tol=0.004)
            _draw_points(out, cuv, cz, ccol, t_hit, prm.line_px + 1, tol=0.004)
    if prm.legend and qualities is not None and len(qualities):
        _legend(out, np.asarray(qualities, dtype=np.float64))
    return out


#: A 3 x 5 pixel font for the legend: digits, '.', 'q', '=', ' ' (rows top to bottom, 3 bits each).
_FONT = {
    "0": (7, 5, 5, 5, 7), "1": (2, 6, 2, 2, 7), "2": (7, 1, 7, 4, 7), "3": (7, 1, 7, 1, 7),
    "4": (5, 5, 7, 1, 1), "5": (7, 4, 7, 1, 7), "6": (7, 4, 7, 5, 7), "7": (7, 1, 1, 1, 1),
    "8": (7, 5, 7, 5, 7), "9": (7, 5, 7, 1, 7), ".": (0, 0, 0, 0, 2), "q": (0, 7, 5, 7, 1),
    "=": (0, 7, 0, 7, 0), " ": (0, 0, 0, 0, 0),
}  # fmt: skip


def _text_mask(text: str, scale: int) -> np.ndarray:
    """(5 scale, 4 scale len(text)) bool: ``text`` in the legend font (one loop over characters)."""
    rows = np.array([_FONT.get(c, _FONT[" "]) for c in text], dtype=np.int64).reshape(-1, 5)  # (n, 5)
    bits = (rows[:, :, None] >> np.array([2, 1, 0])) & 1  # (n, 5, 3)
    glyphs = np.concatenate([bits, np.zeros((len(text), 5, 1), np.int64)], axis=2)  # 1 px spacing
    mask = glyphs.transpose(1, 0, 2).reshape(5, -1).astype(bool)
    return np.kron(mask, np.ones((scale, scale), bool))


def _legend(img: np.ndarray, qualities: np.ndarray) -> None:
    """Draw, top left, one line per grasp: a swatch of its colour and its quality (in place)."""
    scale = max(2, img.shape[0] // 240)
    y = 2 * scale
    for r, q in enumerate(qualities):  # k grasps, a handful
        colour = _RANK_COLOURS[min(r, len(_RANK_COLOURS) - 1)]
        mask = _text_mask(f"{r + 1} q={q:.3f}", scale)
        h, w = mask.shape
        x0 = 2 * scale + 3 * scale
        if y + h + scale > img.shape[0] or x0 + w > img.shape[1]:
            break
        img[y : y + h, 2 * scale : 2 * scale + 2 * scale] = colour
        region = img[y : y + h, x0 : x0 + w]
        region[mask] = (30, 30, 30)
        y += h + 2 * scale


def _draw_points(
    img: np.ndarray,
    uv: np.ndarray,
    z: np.ndarray,
    colour: np.ndarray,
    depth: np.ndarray,
    size: int,
    tol: float,
) -> None:
    """Splat (t, 2) pixel positions as size x size squares into ``img`` (in place): full colour where the
    point is in front of the surface (``z <= depth + tol``), blended 35 % where the surface hides it.
    Later points overwrite earlier ones, so draw the most important last."""
    h, w = depth.shape
    ok = (z > 0) & np.isfinite(uv).all(axis=1)
    uv, z, colour = uv[ok], z[ok], colour[ok]
    base = np.round(uv).astype(np.int64) - (size - 1) // 2
    off = np.stack(np.meshgrid(np.arange(size), np.arange(size)), -1).reshape(-1, 2)
    px = (base[:, None, :] + off[None]).reshape(-1, 2)
    zz = np.repeat(z, len(off))
    cc = np.repeat(colour, len(off), axis=0)
    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    px, zz, cc = px[inside], zz[inside], cc[inside]
    visible = zz <= depth[px[:, 1], px[:, 0]] + tol
    # hidden first, visible last, so a visible sample wins a pixel both touch
    order = np.argsort(visible, kind="stable")
    px, cc, visible = px[order], cc[order], visible[order]
    old = img[px[:, 1], px[:, 0]].astype(np.float64)
    new = np.where(visible[:, None], cc, 0.35 * cc + 0.65 * old)
    img[px[:, 1], px[:, 0]] = np.round(new).astype(np.uint8)


def render_plan(
    scene_mesh,
    labels: np.ndarray | None,
    grasps: Sequence,
    gripper,
    path: str | Path | None = None,
    *,
    target: int | None = None,
    width: int = 960,
    height: int = 720,
    params: RenderParams | None = None,
) -> np.ndarray:
    """Draw a plan and write it as PNG to ``path`` (when given); returns the (H, W, 3) uint8 image.

    Parameters
    ----------
    scene_mesh : a :class:`graspsearch.mesh.Mesh` or a ``(vertices (n, 3), faces (m, 3))`` pair, metres,
        world frame: the merged scene surface (or one part)
    labels : (n,) int per-vertex segment labels (objects >= 1, 0 base plane, -1 unassigned), or ``None``
    grasps : sequence of :class:`graspsearch.result.Grasp` (anything with ``pose`` (4, 4), ``width`` and
        ``contacts`` (2, 3)), best first
    gripper : :class:`graspsearch.gripper.Gripper` whose boxes are drawn
    target : label of the selected object, highlighted; defaults to the first grasp's ``object_id``
    width, height : picture size in pixels (ignored when ``params`` is given)
    """
    prm = params or RenderParams(width=width, height=height)
    v, f = _as_vertices_faces(scene_mesh)
    gs = list(grasps)
    poses = np.array([g.pose for g in gs], dtype=np.float64).reshape(-1, 4, 4)
    widths = np.array([g.width for g in gs], dtype=np.float64)
    contacts = np.array([g.contacts for g in gs], dtype=np.float64).reshape(-1, 2, 3) if gs else None
    if target is None and gs and hasattr(gs[0], "object_id"):
        target = int(gs[0].object_id)
    base_z = getattr(scene_mesh, "base_z", None)
    qualities = np.array([float(getattr(g, "quality", 0.0)) for g in gs])
    img = render_arrays(
        v, f, labels, poses, widths, gripper, contacts=contacts, target=target, base_z=base_z,
        qualities=qualities, params=prm,
    )  # fmt: skip
    if path is not None:
        write_png(path, img)
    return img
