"""Range views: one depth image of a pinhole range sensor with its intrinsics, pose and noise model.

The sensor frame is the usual camera frame (x right, y down, z forward along the optical axis);
``world_M_sensor`` maps sensor coordinates into the world (z up, metres). Pixel (u, v) looks along
``((u - cx) / fx, (v - cy) / fy, 1)``: pixel centres sit at integer coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["NoiseModel", "RangeView", "check_pose", "backproject", "rotate", "apply_rigid", "row_norm"]


@dataclass(frozen=True)
class NoiseModel:
    """Standard deviation of a depth measurement along the viewing ray, as a function of depth.

    ``sigma(z) = sigma0 + k * z**2`` (metres), the shape of structured-light and stereo sensors, whose
    error grows with the square of the range. The defaults are those of a common structured-light camera
    at 0.5-1.5 m.
    """

    sigma0: float = 0.0005  #: metres, the depth-independent part
    k: float = 0.0012  #: 1/metre, the quadratic part

    def __post_init__(self) -> None:
        for name in ("sigma0", "k"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"noise.{name} must be a finite number >= 0, got {v!r}")
        if self.sigma0 == 0 and self.k == 0:
            raise ValueError(
                "noise model must have sigma0 > 0 or k > 0 (a sensor without noise has no weight)"
            )

    def sigma(self, z: np.ndarray) -> np.ndarray:
        """Standard deviation of depth at depth ``z`` (metres), same shape as ``z``."""
        return self.sigma0 + self.k * np.square(z)


def check_pose(m: np.ndarray, name: str = "world_M_sensor", tol: float = 1e-5) -> np.ndarray:
    """Return ``m`` as a (4, 4) float64 rigid transform or raise ``ValueError`` naming what is wrong."""
    a = np.asarray(m, dtype=np.float64) if not isinstance(m, np.ndarray) else m.astype(np.float64, copy=False)
    if a.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains non-finite values")
    if not np.allclose(a[3], [0, 0, 0, 1], atol=tol):
        raise ValueError(f"{name} is not rigid: last row is {a[3].tolist()}, expected [0, 0, 0, 1]")
    r = a[:3, :3]
    err = np.abs(r.T @ r - np.eye(3)).max()
    if err > 1e3 * tol:
        raise ValueError(f"{name} is not rigid: rotation part is not orthonormal (|R^T R - I| = {err:.3g})")
    if np.linalg.det(r) < 0:
        raise ValueError(f"{name} is not rigid: rotation part is a reflection (det < 0)")
    return a


@dataclass(frozen=True, eq=False)
class RangeView:
    """One depth image of a range sensor.

    Attributes
    ----------
    depth : (H, W) float32, metres along the optical axis (z-depth); 0 or NaN where there is no return
    fx, fy, cx, cy : pinhole intrinsics, pixels
    world_M_sensor : (4, 4) float64, sensor pose in the world
    sensor_id : name of the sensor, unique within a scene
    seq : sequence number of this view from its sensor (increasing)
    stamp : acquisition time, seconds since the Unix epoch
    noise : the sensor's depth noise model

    Build it with :meth:`create`, which validates every field; the constructor trusts its inputs.
    """

    depth: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    world_M_sensor: np.ndarray
    sensor_id: str
    seq: int = 0
    stamp: float = 0.0
    noise: NoiseModel = field(default_factory=NoiseModel)

    @classmethod
    def create(
        cls,
        depth: np.ndarray,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        world_M_sensor: np.ndarray,
        sensor_id: str,
        seq: int = 0,
        stamp: float = 0.0,
        noise: NoiseModel | None = None,
        *,
        max_pixels: int = 4096 * 4096,
    ) -> RangeView:
        """Validate and build a view; raises ``ValueError`` naming the bad field."""
        d = np.asarray(depth)
        if d.ndim != 2:
            raise ValueError(f"depth must be a 2-D image (H, W), got shape {d.shape}")
        if d.shape[0] < 2 or d.shape[1] < 2:
            raise ValueError(f"depth must be at least 2x2 pixels, got shape {d.shape}")
        if d.size > max_pixels:
            raise ValueError(f"depth has {d.size} pixels, more than the maximum {max_pixels}")
        if d.dtype != np.float32:
            if d.dtype == np.float64:
                d = d.astype(np.float32)
            else:
                raise ValueError(f"depth must be float32 metres, got dtype {d.dtype}")
        if np.isinf(d).any():
            raise ValueError("depth contains infinite values (use 0 or NaN for no return)")
        if (d < 0).any():
            raise ValueError("depth contains negative values")
        valid = np.isfinite(d) & (d > 0)
        if not valid.any():
            raise ValueError("depth is empty: no pixel has a return (all 0 or NaN)")
        for name, v in (("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)):
            if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
                raise ValueError(f"intrinsics {name} must be a number, got {type(v).__name__}")
            if not math.isfinite(float(v)):
                raise ValueError(f"intrinsics {name} must be finite, got {v}")
        if fx <= 0 or fy <= 0:
            raise ValueError(f"intrinsics fx, fy must be positive, got fx={fx}, fy={fy}")
        if not isinstance(sensor_id, str) or not sensor_id:
            raise ValueError(f"sensor_id must be a non-empty string, got {sensor_id!r}")
        if isinstance(seq, bool) or not isinstance(seq, int | np.integer) or seq < 0:
            raise ValueError(f"seq must be an integer >= 0, got {seq!r}")
        if not isinstance(stamp, int | float | np.floating) or not math.isfinite(float(stamp)):
            raise ValueError(f"stamp must be a finite number of seconds, got {stamp!r}")
        pose = check_pose(world_M_sensor)
        d = np.where(valid, d, np.float32(0)).astype(np.float32)
        d.flags.writeable = False
        pose = pose.copy()
        pose.flags.writeable = False
        return cls(
            depth=d,
            fx=float(fx),
            fy=float(fy),
            cx=float(cx),
            cy=float(cy),
            world_M_sensor=pose,
            sensor_id=sensor_id,
            seq=int(seq),
            stamp=float(stamp),
            noise=noise if noise is not None else NoiseModel(),
        )

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool, pixels with a return."""
        return self.depth > 0

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 intrinsic matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def points_sensor(self) -> np.ndarray:
        """(H, W, 3) float64 points in the sensor frame; NaN where there is no return."""
        return backproject(self.depth, self.fx, self.fy, self.cx, self.cy)

    def points_world(self) -> np.ndarray:
        """(H, W, 3) float64 points in the world frame; NaN where there is no return."""
        p = self.points_sensor()
        r, t = self.world_M_sensor[:3, :3], self.world_M_sensor[:3, 3]
        return p @ r.T + t

    @property
    def origin(self) -> np.ndarray:
        """(3,) the sensor's optical centre in the world."""
        return self.world_M_sensor[:3, 3].copy()


def backproject(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Back-project a z-depth image to (H, W, 3) float64 sensor-frame points; NaN where depth is 0/NaN."""
    h, w = depth.shape
    z = depth.astype(np.float64)
    z = np.where(z > 0, z, np.nan)
    u = (np.arange(w, dtype=np.float64) - cx) / fx
    v = (np.arange(h, dtype=np.float64) - cy) / fy
    out = np.empty((h, w, 3))
    out[..., 0] = u[None, :] * z
    out[..., 1] = v[:, None] * z
    out[..., 2] = z
    return out


def rotate(r: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``pts @ r.T`` for (..., 3) points and a (3, 3) matrix, without BLAS.

    Small-matrix products through a threaded BLAS can cost 50x more than this when other processes
    keep the cores busy; multiply-adds column by column do not depend on the BLAS threads. Each output
    column is ``x r[i, 0] + y r[i, 1] + z r[i, 2]``, summed in that order, written in place (2.5x faster
    than broadcasting (n, 1) slices against rows of ``r``, with the same bits).
    """
    pts = np.asarray(pts)
    r = np.asarray(r)
    flat = pts.reshape(-1, 3)
    out = np.empty(flat.shape, dtype=np.result_type(pts, r))
    x, y, z = flat[:, 0], flat[:, 1], flat[:, 2]
    for i in range(3):
        col = out[:, i]
        np.multiply(x, r[i, 0], out=col)
        col += y * r[i, 1]
        col += z * r[i, 2]
    return out.reshape(pts.shape)


def apply_rigid(a_M_b: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map (..., 3) points from frame b to frame a by the (4, 4) rigid transform ``a_M_b``."""
    return rotate(a_M_b[:3, :3], pts) + a_M_b[:3, 3]


def row_norm(a: np.ndarray) -> np.ndarray:
    """Euclidean norm of each row of a (k, 3) array, ``(k,) float`` (faster than ``linalg.norm(axis=1)``)."""
    return np.sqrt(a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1] + a[:, 2] * a[:, 2])
