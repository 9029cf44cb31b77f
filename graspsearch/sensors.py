"""Simulated range sensors: depth images of a heap by ray casting, with range-dependent noise.

A :class:`SensorSpec` is a pinhole range sensor (pose, intrinsics, image size, noise model).
:func:`render_view` casts one ray per pixel through the pixel centre (integer pixel coordinates, the
convention of :mod:`graspsearch.rangeview`: pixel (u, v) looks along ``((u - cx)/fx, (v - cy)/fy, 1)``)
into the heap and its base plane with Open3D's ``RaycastingScene``, perturbs each range along its ray by
the sensor's noise ``sigma(z)``, and returns the :class:`~graspsearch.rangeview.RangeView` with the
ground-truth label image.

Frames and units: world frame z up, metres; sensor frame x right, y down, z forward.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from graspsearch.heap import Heap
from graspsearch.rangeview import NoiseModel, RangeView, check_pose, rotate, row_norm

__all__ = [
    "SensorSpec", "look_at", "default_rig", "render_view", "simulate_views", "simulated_views", "NO_RETURN",
    "BASE_LABEL",
]

NO_RETURN = -1  #: label of a pixel without a return
BASE_LABEL = 0  #: label of a pixel on the base plane


@dataclass(frozen=True, eq=False)
class SensorSpec:
    """A simulated pinhole range sensor.

    Attributes
    ----------
    name : sensor id, unique within a rig
    world_M_sensor : (4, 4) float64 pose (also available as ``pose``)
    fx, fy, cx, cy : intrinsics, pixels (pixel centres at integer coordinates)
    width, height : image size, pixels
    noise : depth noise model (standard deviation along the viewing ray)
    max_range : returns farther than this (metres) are dropped
    """

    name: str
    world_M_sensor: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    width: int = 640
    height: int = 480
    noise: NoiseModel = field(default_factory=NoiseModel)
    max_range: float = 3.0

    def __post_init__(self) -> None:
        check_pose(self.world_M_sensor, "world_M_sensor")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"intrinsics fx, fy must be positive, got {self.fx}, {self.fy}")
        if self.width < 2 or self.height < 2:
            raise ValueError(f"image size must be at least 2x2, got {self.width}x{self.height}")

    @property
    def pose(self) -> np.ndarray:
        """(4, 4) float64 ``world_M_sensor``."""
        return self.world_M_sensor

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy), pixels."""
        return (self.fx, self.fy, self.cx, self.cy)


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0, 0, 1)) -> np.ndarray:
    """``world_M_sensor`` (4, 4) of a camera at ``eye`` whose optical axis (z) points at ``target``.

    The image x axis is horizontal (``forward x up``) and y points down the image.
    """
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def default_rig(
    center: Sequence[float] = (0.0, 0.0, 0.0),
    *,
    n: int = 3,
    distance: float = 0.6,
    elevation_deg: float = 50.0,
    azimuth0_deg: float = 90.0,
    width: int = 640,
    height: int = 480,
    hfov_deg: float = 58.0,
    noise: NoiseModel | None = None,
) -> list[SensorSpec]:
    """``n`` sensors equally spaced in azimuth (120 degrees apart for three) looking down at ``center``.

    Each sits ``distance`` metres from ``center`` (3,), ``elevation_deg`` above the horizontal, with the
    horizontal field of view ``hfov_deg`` and the principal point at the image centre.
    """
    c = np.asarray(center, dtype=np.float64).reshape(3)
    fx = 0.5 * width / math.tan(math.radians(hfov_deg) / 2)
    el = math.radians(elevation_deg)
    out = []
    for k in range(n):
        az = math.radians(azimuth0_deg) + 2 * math.pi * k / n
        eye = c + distance * np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        out.append(
            SensorSpec(
                name=f"sensor{k}",
                world_M_sensor=look_at(eye, c),
                fx=fx,
                fy=fx,
                cx=(width - 1) / 2,
                cy=(height - 1) / 2,
                width=width,
                height=height,
                noise=noise or NoiseModel(),
            )
        )
    return out


def _scene(heap: Heap, base_half: float):
    """The heap's ray-casting scene (cached on the heap) and the label of each geometry id."""
    return heap.memo(("sensors", "raycast", base_half), lambda: _make_scene(heap, base_half))


def _make_scene(heap: Heap, base_half: float):
    import open3d as o3d

    rc = o3d.t.geometry.RaycastingScene()
    labels = {}
    for o in heap.objects:
        gid = rc.add_triangles(
            o3d.core.Tensor(np.asarray(o.mesh.vertices, np.float32)),
            o3d.core.Tensor(np.asarray(o.mesh.faces, np.uint32)),
        )
        labels[gid] = o.id
    cx, cy = heap.center
    h, z = base_half, heap.base_z
    bv = np.array([[cx - h, cy - h, z], [cx + h, cy - h, z], [cx + h, cy + h, z], [cx - h, cy + h, z]])
    gid = rc.add_triangles(
        o3d.core.Tensor(bv.astype(np.float32)),
        o3d.core.Tensor(np.array([[0, 1, 2], [0, 2, 3]], np.uint32)),
    )
    labels[gid] = BASE_LABEL
    lut = np.full(max(labels) + 1, NO_RETURN, dtype=np.int32)
    lut[list(labels)] = list(labels.values())
    return rc, lut


def pixel_rays(spec: SensorSpec) -> np.ndarray:
    """(H, W, 3) float64 ray directions in the sensor frame with z = 1, through integer pixel centres."""
    u = (np.arange(spec.width) - spec.cx) / spec.fx
    v = (np.arange(spec.height) - spec.cy) / spec.fy
    d = np.ones((spec.height, spec.width, 3))
    d[..., 0] = u[None, :]
    d[..., 1] = v[:, None]
    return d


def render_view(
    heap: Heap,
    spec: SensorSpec,
    rng: np.random.Generator,
    *,
    seq: int = 0,
    stamp: float = 0.0,
    base_half: float = 1.0,
) -> tuple[RangeView, np.ndarray]:
    """Render one noisy depth image of ``heap`` (and its base plane, a square of half-size ``base_half``).

    Returns
    -------
    view : RangeView, depth (H, W) float32 metres, 0 where there is no return
    labels : (H, W) int32, object id per pixel, 0 = base plane, -1 = no return
    """
    import open3d as o3d

    rc, lut = _scene(heap, base_half)
    d_s = pixel_rays(spec)
    r, t = spec.world_M_sensor[:3, :3], spec.world_M_sensor[:3, 3]
    d_w = rotate(r, d_s.reshape(-1, 3))
    rays = np.empty((len(d_w), 6), dtype=np.float32)
    rays[:, :3] = t
    rays[:, 3:] = d_w
    hit = rc.cast_rays(o3d.core.Tensor(rays))
    z = hit["t_hit"].numpy().astype(np.float64)  # ray z component is 1 in the sensor frame: z-depth
    gid = hit["geometry_ids"].numpy().astype(np.int64)
    ok = np.isfinite(z) & (gid < len(lut))
    ray_len = row_norm(d_s.reshape(-1, 3))
    ok &= z * ray_len <= spec.max_range
    zc = np.where(ok, z, 1.0)
    # noise along the viewing ray: range r = z |d| gets N(0, sigma(z)), i.e. z gets sigma(z) / |d|
    zn = zc + rng.standard_normal(len(zc)) * spec.noise.sigma(zc) / ray_len
    ok &= zn > 0
    depth = np.where(ok, zn, 0.0).astype(np.float32).reshape(spec.height, spec.width)
    labels = np.where(ok, lut[np.where(ok, gid, 0)], NO_RETURN).astype(np.int32).reshape(depth.shape)
    view = RangeView.create(
        depth, spec.fx, spec.fy, spec.cx, spec.cy, spec.world_M_sensor, spec.name, seq, stamp, spec.noise
    )
    return view, labels


def simulate_views(
    heap: Heap, rng: np.random.Generator, rig: Sequence[SensorSpec] | None = None, *, seq: int = 0
) -> list[tuple[RangeView, np.ndarray]]:
    """One (view, labels) per sensor of ``rig`` (the :func:`default_rig` around the heap when omitted)."""
    if rig is None:
        rig = default_rig((heap.center[0], heap.center[1], heap.base_z))
    return [render_view(heap, s, rng, seq=seq) for s in rig]


def simulated_views(seed: int, n_objects: int = 5, parts=None) -> tuple[Heap, list[RangeView]]:
    """The simulated heap of ``seed`` and its views from the :func:`default_rig` (sensor noise drawn with
    seed ``seed + 1``): ``n_objects`` random convex objects (:func:`graspsearch.heap.make_heap`), or, given
    ``parts`` (:func:`graspsearch.partset.load_parts`, or anything :func:`graspsearch.heap.make_heap_of`
    takes), ``n_objects`` of them dropped and settled by the physics engine (drawn again when there are
    fewer parts than that).

    The heap of the demo, ``graspsearch sensors --seed N [--parts DIR]``, the service benchmarks and the
    tests.
    """
    from graspsearch.heap import make_heap, make_heap_of

    rng = np.random.default_rng(seed)
    if parts is None:
        heap = make_heap(n_objects, rng)
    else:
        parts = list(parts)
        heap, _ = make_heap_of(parts, n_objects, rng, replace=n_objects > len(parts))
    return heap, [v for v, _ in simulate_views(heap, np.random.default_rng(seed + 1))]
