"""Unit quaternions of rotation matrices and back, batched over leading axes.

Quaternions are ``(x, y, z, w)`` (the order ROS 2 messages use), unit length, with ``w >= 0``: a rotation
and its quaternion correspond one to one except for half-turns (``w = 0``), where the sign is chosen so
that the first non-zero of ``x, y, z`` is positive.
"""

from __future__ import annotations

import numpy as np

__all__ = ["quaternion_xyzw", "matrix_from_quaternion"]


def quaternion_xyzw(rotation: np.ndarray) -> np.ndarray:
    """The unit quaternion of each rotation matrix.

    rotation : (..., 3, 3) float64, proper rotation matrices (small departures from orthonormality are
        absorbed by the normalisation)
    returns : (..., 4) float64, ``(x, y, z, w)``, unit length, ``w >= 0``

    Each quaternion is computed from the largest of its four squared components (numerically stable for
    every angle, half-turns included).
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f"rotation must have shape (..., 3, 3), got {r.shape}")
    r00, r01, r02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    r10, r11, r12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    r20, r21, r22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    # 4 * q_i * q_j for the row of each candidate pivot i in (x, y, z, w), columns (x, y, z, w)
    rows = np.stack(
        [
            np.stack([1 + r00 - r11 - r22, r01 + r10, r02 + r20, r21 - r12], -1),
            np.stack([r01 + r10, 1 - r00 + r11 - r22, r12 + r21, r02 - r20], -1),
            np.stack([r02 + r20, r12 + r21, 1 - r00 - r11 + r22, r10 - r01], -1),
            np.stack([r21 - r12, r02 - r20, r10 - r01, 1 + r00 + r11 + r22], -1),
        ],
        -2,
    )  # (..., 4, 4)
    pivot = np.argmax(np.diagonal(rows, axis1=-2, axis2=-1), axis=-1)
    q = np.take_along_axis(rows, pivot[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    # w >= 0; at w = 0 the first non-zero of x, y, z positive
    lead = np.where(np.abs(q[..., 3]) > 1e-15, q[..., 3], 0.0)
    for i in (0, 1, 2):
        lead = np.where(lead == 0, np.where(np.abs(q[..., i]) > 1e-15, q[..., i], 0.0), lead)
    return np.where((lead < 0)[..., None], -q, q)


def matrix_from_quaternion(quaternion: np.ndarray) -> np.ndarray:
    """The rotation matrix of each quaternion.

    quaternion : (..., 4) float64, ``(x, y, z, w)``, any non-zero length (normalised first)
    returns : (..., 3, 3) float64, proper rotation matrices
    """
    q = np.asarray(quaternion, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternion must have shape (..., 4), got {q.shape}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not (n > 0).all():
        raise ValueError("quaternion must not be zero")
    x, y, z, w = np.moveaxis(q / n, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
