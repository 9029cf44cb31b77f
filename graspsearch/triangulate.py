"""Triangulation of one range view with its data points as vertices.

Every 2x2 cell of the range grid gives up to two triangles; a triangle is dropped when one of its pixels
has no return, when it spans a depth jump, or when it is seen nearly edge-on from the sensor (both mark
a surface discontinuity: an occluding contour or a gap). The triangles are wound so that their normals
point towards the sensor, which for a surface seen from outside is the outward normal.

The grid may skip pixels (``TriangulateParams.stride``): the default 2 keeps every second pixel in u and
v (a quarter of the data points, about 2 mm apart at 0.6 m), which is what keeps three 640x480 views
under the pipeline's 400 ms on two cores; ``stride=1`` triangulates every pixel.

Frames and units: world frame z up, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from graspsearch.rangeview import RangeView, rotate, row_norm

__all__ = ["TriangulateParams", "ViewSurface", "triangulate"]


@dataclass(frozen=True)
class TriangulateParams:
    """When a grid triangle is kept."""

    max_jump: float = 0.006  #: metres, largest depth difference within a triangle
    max_jump_rel: float = 0.01  #: plus this fraction of the depth (the pixel footprint grows with range)
    max_view_angle_deg: float = 80.0  #: largest angle between the triangle's normal and its viewing ray
    stride: int = 2  #: use every stride-th pixel in u and v (1 = every pixel; 2, the default, a quarter)

    def __post_init__(self) -> None:
        if not (self.max_jump > 0 and self.max_jump_rel >= 0):
            raise ValueError(
                f"max_jump must be > 0 and max_jump_rel >= 0, got {self.max_jump}, {self.max_jump_rel}"
            )
        if isinstance(self.stride, bool) or not isinstance(self.stride, int) or self.stride < 1:
            raise ValueError(f"stride must be an integer >= 1, got {self.stride!r}")
        if not (0 < self.max_view_angle_deg < 90):
            raise ValueError(f"max_view_angle_deg must be in (0, 90), got {self.max_view_angle_deg}")


@dataclass(frozen=True, eq=False)
class ViewSurface:
    """The triangulated surface of one range view.

    Attributes
    ----------
    vertices : (n, 3) float64, metres, world frame: the view's data points that some triangle uses
    faces : (m, 3) int64, wound so the normals point towards the sensor (outward)
    normals : (n, 3) float64, outward unit vertex normals (area-weighted over the faces)
    sigma : (n,) float64, metres, standard deviation of each point along its viewing ray
    pixel : (n,) int64, flat pixel index ``v * W + u`` of each vertex in the depth image
    view : the range view it was built from
    stride : the grid step in pixels (vertices sit at pixels (stride i, stride j))
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    sigma: np.ndarray
    pixel: np.ndarray
    view: RangeView
    stride: int = 1
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    def rays(self) -> np.ndarray:
        """(n, 3) float64 unit viewing directions (sensor to point), world frame."""
        if "rays" not in self._cache:
            d = self.vertices - self.view.world_M_sensor[:3, 3]
            self._cache["rays"] = d / row_norm(d)[:, None]
        return self._cache["rays"]

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(h, w) of the triangulated grid: the image subsampled by ``stride``."""
        h, w = self.view.shape
        s = self.stride
        return (h + s - 1) // s, (w + s - 1) // s

    @property
    def grid(self) -> np.ndarray:
        """(n,) int64 flat index ``j * w + i`` of each vertex in the grid of :attr:`grid_shape`."""
        if "grid" not in self._cache:
            s, w_full = self.stride, self.view.shape[1]
            gw = self.grid_shape[1]
            self._cache["grid"] = (self.pixel // w_full // s) * gw + (self.pixel % w_full) // s
        return self._cache["grid"]

    def grid_depth(self) -> np.ndarray:
        """(h, w) float32 depth of the grid pixels (the view's depth subsampled by ``stride``)."""
        return self.view.depth[:: self.stride, :: self.stride]

    def pixel_map(self) -> np.ndarray:
        """(h * w,) int64 over the grid: the vertex index of each grid pixel, -1 where it is not a vertex."""
        if "pixel_map" not in self._cache:
            gh, gw = self.grid_shape
            m = np.full(gh * gw, -1, dtype=np.int64)
            m[self.grid] = np.arange(self.n_vertices)
            self._cache["pixel_map"] = m
        return self._cache["pixel_map"]

    def select(self, keep: np.ndarray) -> ViewSurface:
        """The surface made of the faces whose three vertices are all in ``keep`` ((n,) bool)."""
        kf = keep[self.faces]
        f = self.faces[kf[:, 0] & kf[:, 1] & kf[:, 2]]
        used = np.zeros(self.n_vertices, dtype=bool)
        used[f.ravel()] = True
        remap = np.cumsum(used) - 1
        return ViewSurface(
            vertices=self.vertices[used],
            faces=remap[f],
            normals=self.normals[used],
            sigma=self.sigma[used],
            pixel=self.pixel[used],
            view=self.view,
            stride=self.stride,
        )

    def transformed(self, world_M_world: np.ndarray) -> ViewSurface:
        """The same surface moved by a rigid (4, 4) correction; the view's pose is corrected too."""
        r, t = world_M_world[:3, :3], world_M_world[:3, 3]
        v = self.view
        view = RangeView(
            depth=v.depth,
            fx=v.fx,
            fy=v.fy,
            cx=v.cx,
            cy=v.cy,
            world_M_sensor=world_M_world @ v.world_M_sensor,
            sensor_id=v.sensor_id,
            seq=v.seq,
            stamp=v.stamp,
            noise=v.noise,
        )
        return ViewSurface(
            rotate(r, self.vertices) + t,
            self.faces,
            rotate(r, self.normals),
            self.sigma,
            self.pixel,
            view,
            self.stride,
        )


def triangulate(
    view: RangeView,
    params: TriangulateParams | None = None,
    *,
    workspace: tuple[float, float, float, float, float, float] | None = None,
) -> ViewSurface:
    """Triangulate the range grid of ``view`` (vectorised; tens of milliseconds for 640x480).

    ``workspace`` (xmin, xmax, ymin, ymax, zmin, zmax), metres, world frame: only data points inside it
    become vertices (a robot cell's work volume; it keeps most of a large base plane out).

    Raises ``ValueError`` when no triangle survives (nothing but isolated returns).
    """
    p = params or TriangulateParams()
    if not isinstance(view, RangeView):
        raise ValueError(f"view must be a RangeView, got {type(view).__name__}")
    st = p.stride
    z = view.depth[::st, ::st]  # float32: the grid tests run in single precision
    h, w = z.shape
    ok = z > 0
    uu = ((st * np.arange(w) - view.cx) / view.fx).astype(np.float32)[None, :]
    vv = ((st * np.arange(h) - view.cy) / view.fy).astype(np.float32)[:, None]
    X, Y = z * uu, z * vv  # sensor frame, metres
    # cell corners: a = (v, u), b = (v, u+1), c = (v+1, u), d = (v+1, u+1); triangles (a, c, b), (b, c, d)
    idx = np.arange(h * w, dtype=np.int64).reshape(h, w)
    corners = {
        "a": (slice(0, -1), slice(0, -1)),
        "b": (slice(0, -1), slice(1, None)),
        "c": (slice(1, None), slice(0, -1)),
        "d": (slice(1, None), slice(1, None)),
    }
    if workspace is not None:
        r, t = view.world_M_sensor[:3, :3].astype(np.float32), view.world_M_sensor[:3, 3]
        for k in range(3):  # world coordinate k of every pixel, one image at a time
            ck = z * (r[k, 0] * uu + r[k, 1] * vv + r[k, 2]) + np.float32(t[k])
            ok &= (ck >= workspace[2 * k]) & (ck <= workspace[2 * k + 1])
    cos2 = np.float32(math.cos(math.radians(p.max_view_angle_deg)) ** 2)
    jump, jump_rel = np.float32(p.max_jump), np.float32(p.max_jump_rel)
    faces = []
    acc = np.zeros(
        (3, h, w), dtype=np.float32
    )  # per pixel: sum of its triangles' area-weighted normals (sensor frame)
    for tri in (("a", "c", "b"), ("b", "c", "d")):  # two triangle shapes, each a whole-grid operation
        sl = [corners[k] for k in tri]
        valid = ok[sl[0]] & ok[sl[1]] & ok[sl[2]]
        zs = [z[s] for s in sl]
        zmax = np.maximum(np.maximum(zs[0], zs[1]), zs[2])
        zmin = np.minimum(np.minimum(zs[0], zs[1]), zs[2])
        valid &= (zmax - zmin) <= jump + jump_rel * zmax
        xs = [X[s] for s in sl]
        ys = [Y[s] for s in sl]
        e1 = (xs[1] - xs[0], ys[1] - ys[0], zs[1] - zs[0])
        e2 = (xs[2] - xs[0], ys[2] - ys[0], zs[2] - zs[0])
        n = (
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        )
        cen = (xs[0] + xs[1] + xs[2], ys[0] + ys[1] + ys[2], zs[0] + zs[1] + zs[2])
        # normal towards the sensor: n . (-centroid) > 0; edge-on when the cosine is small
        num = -(n[0] * cen[0] + n[1] * cen[1] + n[2] * cen[2])
        den2 = (n[0] ** 2 + n[1] ** 2 + n[2] ** 2) * (cen[0] ** 2 + cen[1] ** 2 + cen[2] ** 2)
        valid &= (num > 0) & (num * num > cos2 * den2)
        for k in range(3):
            nk = np.where(valid, n[k], np.float32(0))
            for s in sl:
                acc[k][s] += nk
        sel = np.flatnonzero(valid.ravel())
        faces.append(np.stack([idx[s].ravel()[sel] for s in sl], axis=1))
    f = np.concatenate(faces)
    if len(f) == 0:
        raise ValueError(f"view {view.sensor_id!r} seq {view.seq}: no triangle survives (depth too sparse)")
    used = np.zeros(h * w, dtype=bool)
    used[f.ravel()] = True
    grid = np.flatnonzero(used)
    remap = np.cumsum(used) - 1
    faces_v = remap[f]
    gu, gv = st * (grid % w), st * (grid // w)  # image pixel coordinates
    pixel = gv * view.shape[1] + gu
    r, t = view.world_M_sensor[:3, :3], view.world_M_sensor[:3, 3]
    zp = z.reshape(-1)[grid].astype(np.float64)
    vs = np.empty((len(grid), 3))
    vs[:, 0] = zp * ((gu - view.cx) / view.fx)  # full precision for the vertices themselves
    vs[:, 1] = zp * ((gv - view.cy) / view.fy)
    vs[:, 2] = zp
    ns = acc.reshape(3, -1)[:, grid].T.astype(np.float64)
    ns /= np.maximum(row_norm(ns), 1e-18)[:, None]
    return ViewSurface(
        vertices=rotate(r, vs) + t,
        faces=faces_v,
        normals=rotate(r, ns),
        sigma=view.noise.sigma(vs[:, 2]),
        pixel=pixel,
        view=view,
        stride=st,
    )
