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

Bottom left, the world axes as the camera sees them (x red, y green, z blue, labelled); bottom right,
a scale bar of a round length (1, 2 or 5 x 10^n m) as long as that length appears at the depth of the
framed centre (nearer things look larger: perspective).

:func:`write_glb` writes the same scene as glTF binary for 3D viewers: the segments coloured, the gripper
boxes at each grasp, the world axes; :func:`read_glb` reads such a file back.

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

__all__ = [
    "RenderParams",
    "render_plan",
    "render_arrays",
    "look_at",
    "label_colours",
    "write_glb",
    "read_glb",
    "GlbScene",
    "RANK_COLOURS",
    "BOX_EDGES",
    "AXIS_COLOURS",
    "scale_bar_length",
]

#: Edges of a box as pairs of corner indices, corners ordered as ``Gripper.box_corners`` gives them
#: (sign of x, y, z over (-1, 1) with z fastest).
BOX_EDGES = np.array(
    [[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]]
)
#: outline colours of the grasps by rank, best first (RGB 0-255): red, then blues
RANK_COLOURS = np.array([[215, 25, 40], [25, 90, 200], [60, 140, 230], [110, 170, 240], [150, 195, 245]])
#: colours of the world axes x, y, z (RGB), in the picture and in the glTF file
AXIS_COLOURS = np.array([[240, 0, 0], [0, 170, 0], [0, 0, 240]])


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
    axes: bool = True  #: draw the world axes bottom left
    scale_bar: bool = True  #: draw a scale bar bottom right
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
        scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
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
        a = corners[:, :, BOX_EDGES[:, 0]].reshape(-1, 3)  # (k * 3 boxes * 12 edges, 3)
        b = corners[:, :, BOX_EDGES[:, 1]].reshape(-1, 3)
        rank = np.repeat(np.arange(kk), 3 * len(BOX_EDGES))
        uv, z, seg = _segment_samples(a, b, k_mat, camera_M_world, 4 * (w + h))
        colour = RANK_COLOURS[np.minimum(rank[seg], len(RANK_COLOURS) - 1)]
        _draw_points(out, uv, z, colour, t_hit, prm.line_px, tol=0.004)
        if contacts is not None:
            c = np.asarray(contacts, dtype=np.float64).reshape(-1, 3)
            cuv, cz = _project(c, k_mat, camera_M_world)
            crank = np.repeat(np.arange(len(c) // 2), 2)
            ccol = RANK_COLOURS[np.minimum(crank, len(RANK_COLOURS) - 1)]
            _draw_points(out, cuv, cz, np.full_like(ccol, 20), t_hit, prm.line_px + 5, tol=0.004)
            _draw_points(out, cuv, cz, np.full_like(ccol, 255), t_hit, prm.line_px + 3, tol=0.004)
            _draw_points(out, cuv, cz, ccol, t_hit, prm.line_px + 1, tol=0.004)
    if prm.legend and qualities is not None and len(qualities):
        _legend(out, np.asarray(qualities, dtype=np.float64))
    if prm.axes:
        _axes_gizmo(out, camera_M_world)
    if prm.scale_bar:
        depth = float((camera_M_world[:3, :3] @ centre + camera_M_world[:3, 3])[2])
        _scale_bar(out, k_mat[0, 0], depth)
    return out


def _gizmo_geometry(shape: tuple[int, ...], camera_M_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Where the axes go: centre (2,) pixels, the (3, 2) image directions of world x, y, z (unit length
    for an axis across the view), and the length in pixels of an axis across the view."""
    h, _ = shape[:2]
    length = max(12, h // 10)
    centre = np.array([length + h // 30 + 4, h - length - h // 30 - 4], dtype=np.float64)
    return centre, camera_M_world[:2, :3].T.copy(), length  # rows: world axis -> (u, v) in camera x, y


def _axes_gizmo(img: np.ndarray, camera_M_world: np.ndarray) -> None:
    """The world axes as seen from the camera, bottom left, each labelled (in place). An axis pointing
    away from the camera is drawn first, so the nearer ones cover it."""
    centre, dirs, length = _gizmo_geometry(img.shape, camera_M_world)
    scale = max(1, img.shape[0] // 240)
    depth_of = camera_M_world[2, :3]  # camera z of each world axis
    for a in np.argsort(-depth_of):  # farthest first
        end = centre + length * dirs[a]
        n = int(np.ceil(np.abs(end - centre).max())) + 1
        t = np.linspace(0.0, 1.0, n)[:, None]
        pts = centre + t * (end - centre)
        _splat(img, pts, AXIS_COLOURS[a], max(2, scale + 1))
        tip = centre + (length + 4 * scale + 2) * dirs[a]
        mask = _text_mask("xyz"[a], scale)
        _stamp_text(img, mask, int(round(tip[0] - mask.shape[1] / 2)), int(round(tip[1] - mask.shape[0] / 2)),
                    AXIS_COLOURS[a])  # fmt: skip


def scale_bar_length(pixels_per_metre: float, target_px: float) -> float:
    """The round length (1, 2 or 5 x 10^n metres) whose image comes closest below ``target_px`` pixels."""
    raw = target_px / max(pixels_per_metre, 1e-12)
    e = math.floor(math.log10(raw))
    best = 10.0**e
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10.0**e <= raw:
            best = m * 10.0**e
    return best


def _length_label(metres: float) -> str:
    if metres >= 1.0:
        return f"{metres:g} m"
    if metres >= 0.01:
        return f"{metres * 100:g} cm"
    return f"{metres * 1000:g} mm"


def _scale_bar(img: np.ndarray, focal_px: float, depth_m: float) -> None:
    """Bottom right, a bar of a round length as it appears at ``depth_m`` and its label (in place)."""
    h, w = img.shape[:2]
    scale = max(1, h // 240)
    ppm = focal_px / max(depth_m, 1e-6)
    metres = scale_bar_length(ppm, 0.2 * w)
    n = int(round(metres * ppm))
    margin = h // 30 + 4
    x1 = w - margin
    x0 = x1 - n
    y = h - margin
    thick = max(2, scale + 1)
    img[y - thick + 1 : y + 1, x0 : x1 + 1] = (30, 30, 30)
    img[y - 3 * thick : y + 1, x0 : x0 + thick] = (30, 30, 30)  # end ticks
    img[y - 3 * thick : y + 1, x1 - thick + 1 : x1 + 1] = (30, 30, 30)
    mask = _text_mask(_length_label(metres), scale)
    _stamp_text(
        img, mask, int((x0 + x1) / 2 - mask.shape[1] / 2), y - 3 * thick - mask.shape[0] - scale, (30, 30, 30)
    )


def _stamp_text(img: np.ndarray, mask: np.ndarray, x0: int, y0: int, colour) -> None:
    """Paint ``mask`` (h, w) bool at (x0, y0), clipped to the image (in place)."""
    ys, xs = np.nonzero(mask)
    ys, xs = ys + y0, xs + x0
    ok = (ys >= 0) & (ys < img.shape[0]) & (xs >= 0) & (xs < img.shape[1])
    img[ys[ok], xs[ok]] = colour


def _splat(img: np.ndarray, pts: np.ndarray, colour, size: int) -> None:
    """(n, 2) pixel positions as size x size squares of one colour, no depth test (in place)."""
    base = np.round(pts).astype(np.int64) - (size - 1) // 2
    off = np.stack(np.meshgrid(np.arange(size), np.arange(size)), -1).reshape(-1, 2)
    px = (base[:, None, :] + off[None]).reshape(-1, 2)
    ok = (px[:, 0] >= 0) & (px[:, 0] < img.shape[1]) & (px[:, 1] >= 0) & (px[:, 1] < img.shape[0])
    img[px[ok, 1], px[ok, 0]] = colour


#: A 3 x 5 pixel font for the legend, axes and scale bar: digits, ".", "q", "=", " ", "x", "y", "z", "c",
#: "m" (rows top to bottom, 3 bits each).
_FONT = {
    "0": (7, 5, 5, 5, 7), "1": (2, 6, 2, 2, 7), "2": (7, 1, 7, 4, 7), "3": (7, 1, 7, 1, 7),
    "4": (5, 5, 7, 1, 1), "5": (7, 4, 7, 1, 7), "6": (7, 4, 7, 5, 7), "7": (7, 1, 1, 1, 1),
    "8": (7, 5, 7, 5, 7), "9": (7, 5, 7, 1, 7), ".": (0, 0, 0, 0, 2), "q": (0, 7, 5, 7, 1),
    "=": (0, 7, 0, 7, 0), " ": (0, 0, 0, 0, 0), "x": (5, 5, 2, 5, 5), "y": (5, 5, 7, 1, 6),
    "z": (7, 1, 2, 4, 7), "c": (0, 7, 4, 4, 7), "m": (0, 5, 7, 5, 5),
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
        colour = RANK_COLOURS[min(r, len(RANK_COLOURS) - 1)]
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


# -- glTF binary --------------------------------------------------------------------------------------
#: glTF's +y is up; this node's rotation stands the z-up world upright in any glTF viewer
GLTF_M_WORLD = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
_BOX_NAMES = ("finger_1", "finger_2", "palm")


def _segment_name(label: int) -> str:
    return "scene/base" if label == 0 else "scene/unassigned" if label < 0 else f"scene/segment_{label}"


def write_glb(
    path: str | Path,
    scene_mesh,
    labels: np.ndarray | None,
    grasps: Sequence,
    gripper,
    *,
    axes_length: float = 0.1,
    contacts: bool = True,
) -> Path:
    """Write a plan as glTF binary: the surface by segment, the gripper at each grasp, the world axes.

    Nodes (every transform relative to the node ``world_z_up``, metres, world frame z up):

    - ``world_z_up``: the world frame; its own transform (:data:`GLTF_M_WORLD`, below the file's root)
      turns z up into glTF's y up, so viewers show the scene upright;
    - ``scene/segment_<id>`` (one mesh per object, in :func:`label_colours`' colour), ``scene/base``
      (the base plane), ``scene/unassigned``: the faces whose first vertex has that label;
    - ``grasp_<rank>`` (an empty node at ``world_M_tool``, best first) with children
      ``grasp_<rank>/finger_1`` (-y), ``grasp_<rank>/finger_2`` (+y), ``grasp_<rank>/palm`` (boxes of
      the hand opened to the grasp's width, each at the box centre in the tool frame) and
      ``grasp_<rank>/contact_1``, ``contact_2`` (2 mm spheres) when ``contacts``;
    - ``axes/x``, ``axes/y``, ``axes/z``: boxes ``axes_length`` long along each world axis from the origin.

    Parameters as :func:`render_plan`. Returns the path written.
    """
    import trimesh

    v, f = _as_vertices_faces(scene_mesh)
    lab = np.full(len(v), 1, np.int64) if labels is None else np.asarray(labels, dtype=np.int64).reshape(-1)
    if lab.shape != (len(v),):
        raise ValueError(f"labels must have one entry per vertex ({len(v)}), got {lab.shape}")
    gs = list(grasps)
    if gs and gripper is None:
        raise ValueError("a gripper is needed to draw grasps")
    if not (math.isfinite(axes_length) and axes_length > 0):
        raise ValueError(f"axes_length must be a positive number of metres, got {axes_length!r}")
    scene = trimesh.Scene(base_frame="gltf_root")
    scene.graph.update(frame_to="world_z_up", frame_from="gltf_root", matrix=GLTF_M_WORLD)

    def rgba(rgb01) -> np.ndarray:
        return np.append(np.round(np.asarray(rgb01, dtype=np.float64) * 255), 255).astype(np.uint8)

    def add(mesh, name: str, colour, parent: str = "world_z_up", transform=None) -> None:
        mesh.visual = trimesh.visual.ColorVisuals(
            mesh, vertex_colors=np.tile(colour, (len(mesh.vertices), 1))
        )
        scene.add_geometry(
            mesh,
            geom_name=name,
            node_name=name,
            parent_node_name=parent,
            transform=np.eye(4) if transform is None else transform,
        )

    face_lab = lab[f[:, 0]] if len(f) else np.zeros(0, np.int64)
    for label in np.unique(face_lab):  # one mesh per segment: a few dozen
        sel = f[face_lab == label]
        used, inverse = np.unique(sel.reshape(-1), return_inverse=True)
        mesh = trimesh.Trimesh(v[used], inverse.reshape(-1, 3), process=False)
        add(mesh, _segment_name(int(label)), rgba(label_colours(np.array([label]))[0]))
    for rank, g in enumerate(gs):  # k grasps
        pose = np.asarray(g.pose, dtype=np.float64)
        name = f"grasp_{rank}"
        scene.graph.update(frame_to=name, frame_from="world_z_up", matrix=pose)
        colour = np.append(RANK_COLOURS[min(rank, len(RANK_COLOURS) - 1)], 255).astype(np.uint8)
        sizes, centres = gripper.boxes(float(g.width))
        for box_name, size, c in zip(_BOX_NAMES, sizes, centres, strict=True):
            m = np.eye(4)
            m[:3, 3] = c
            add(trimesh.creation.box(extents=size), f"{name}/{box_name}", colour, name, m)
        if contacts and getattr(g, "contacts", None) is not None:
            tool_M_world = np.linalg.inv(pose)
            for i, p in enumerate(np.asarray(g.contacts, dtype=np.float64).reshape(-1, 3)[:2]):
                m = np.eye(4)
                m[:3, 3] = tool_M_world[:3, :3] @ p + tool_M_world[:3, 3]
                add(
                    trimesh.creation.icosphere(1, 0.002),
                    f"{name}/contact_{i + 1}",
                    np.array([250, 250, 250, 255], np.uint8),
                    name,
                    m,
                )
    thick = 0.05 * axes_length
    for a, axis in enumerate("xyz"):
        ext = np.full(3, thick)
        ext[a] = axes_length
        m = np.eye(4)
        m[a, 3] = axes_length / 2
        add(
            trimesh.creation.box(extents=ext),
            f"axes/{axis}",
            np.append(AXIS_COLOURS[a], 255).astype(np.uint8),
            "world_z_up",
            m,
        )
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(scene.export(file_type="glb"))
    return out


@dataclass(frozen=True)
class GlbScene:
    """What :func:`read_glb` reads back from a file of :func:`write_glb`; world frame, metres."""

    vertices: np.ndarray  #: (n, 3) float64, the scene surface
    faces: np.ndarray  #: (m, 3) int64
    labels: np.ndarray  #: (n,) int64 segment label per vertex (from the node names)
    poses: np.ndarray  #: (k, 4, 4) float64 world_M_tool of the grasps, best first
    widths: np.ndarray  #: (k,) float64 finger openings (from the fingers' distance), metres
    nodes: dict  #: node name -> (4, 4) world_M_node for every named node


def read_glb(path: str | Path, gripper) -> GlbScene:
    """Read a file of :func:`write_glb` back (with the gripper it was written for, to recover widths)."""
    import trimesh

    scene = trimesh.load(str(path), force="scene")
    graph = scene.graph
    world_M = {}
    for name in graph.nodes:
        if name == "world_z_up" or name.startswith(("scene/", "grasp_", "axes/")):
            world_M[name] = np.asarray(graph.get(frame_to=name, frame_from="world_z_up")[0], dtype=np.float64)
    verts, faces, labels = [], [], []
    n0 = 0
    for name in sorted(n for n in world_M if n.startswith("scene/")):
        geom = scene.geometry[graph[name][1]]
        m = world_M[name]
        vv = np.asarray(geom.vertices, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]
        tail = name.split("/", 1)[1]
        label = 0 if tail == "base" else -1 if tail == "unassigned" else int(tail.rsplit("_", 1)[1])
        verts.append(vv)
        faces.append(np.asarray(geom.faces, dtype=np.int64) + n0)
        labels.append(np.full(len(vv), label, np.int64))
        n0 += len(vv)
    ranks = sorted(int(n.split("_")[1]) for n in world_M if n.startswith("grasp_") and "/" not in n)
    poses = np.array([world_M[f"grasp_{r}"] for r in ranks]).reshape(-1, 4, 4)
    widths = np.array(
        [
            np.linalg.norm(world_M[f"grasp_{r}/finger_2"][:3, 3] - world_M[f"grasp_{r}/finger_1"][:3, 3])
            - gripper.finger_thickness
            for r in ranks
        ]
    )
    cat = lambda xs, shape: np.concatenate(xs) if xs else np.zeros(shape)  # noqa: E731
    return GlbScene(
        cat(verts, (0, 3)),
        cat(faces, (0, 3)).astype(np.int64),
        cat(labels, (0,)).astype(np.int64),
        poses,
        widths,
        world_M,
    )
