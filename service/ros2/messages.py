"""ROS 2 messages (``rosbags`` objects) to and from this project's arrays.

In: a depth ``sensor_msgs/msg/Image`` (16UC1 millimetres or 32FC1 metres) and its
``sensor_msgs/msg/CameraInfo`` become a depth array in metres and pinhole intrinsics; a static transform
from the command line, a file or ``/tf_static`` (``tf2_msgs/msg/TFMessage``) becomes ``world_M_sensor``.
Out: a plan's grasps become ``geometry_msgs/msg/PoseArray`` (best first) and
``visualization_msgs/msg/MarkerArray`` (each grasp's gripper boxes as one LINE_LIST marker).

Frames: ROS camera optical frames are x right, y down, z forward, like this project's sensor frame, so
``world_M_sensor`` is the transform from the world frame to the image's ``header.frame_id``. ROS pixel
centres are at integer coordinates, like this project's. Quaternions are (x, y, z, w), the ROS order.
Every refusal is a ``ValueError`` whose message names the message field that is wrong.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from client.rotations import matrix_from_quaternion
from client.rotations import quaternion_xyzw as _quaternion_xyzw
from graspsearch.render import BOX_EDGES, RANK_COLOURS

__all__ = [
    "DEPTH_ENCODINGS",
    "TfBuffer",
    "camera_intrinsics",
    "default_message",
    "depth_from_image",
    "grasp_markers",
    "grasp_pose_array",
    "matrix_from_tq",
    "quaternion_xyzw",
    "read_transform_file",
    "stamp_seconds",
    "time_msg",
]

#: depth encodings taken, with the factor to metres
DEPTH_ENCODINGS = {"16UC1": 0.001, "mono16": 0.001, "32FC1": 1.0}
#: distortion models whose all-zero coefficients mean a rectified image
RECTIFIED_MODELS = ("plumb_bob", "rational_polynomial", "")

_BASE_DTYPES = {
    "bool": np.bool_,
    "byte": np.uint8,
    "char": np.uint8,
    "octet": np.uint8,
    "uint8": np.uint8,
    "int8": np.int8,
    "uint16": np.uint16,
    "int16": np.int16,
    "uint32": np.uint32,
    "int32": np.int32,
    "uint64": np.uint64,
    "int64": np.int64,
    "float32": np.float32,
    "float64": np.float64,
}


def default_message(typestore, msgtype: str, **fields):
    """A ``msgtype`` message with every field zero or empty except ``fields`` (recursively built from the
    typestore's definitions, so the same code serves distributions whose messages differ)."""
    _, defs = typestore.fielddefs[msgtype]
    values = {}
    for name, (kind, spec) in defs:
        if name in fields:
            values[name] = fields[name]
            continue
        values[name] = _default_value(typestore, int(kind), spec)
    unknown = set(fields) - {n for n, _ in defs}
    if unknown:
        raise ValueError(f"{msgtype} has no field(s) {sorted(unknown)}")
    return typestore.types[msgtype](**values)


def _default_value(typestore, kind: int, spec):
    # rosbags Nodetype: 1 BASE, 2 NAME, 3 ARRAY, 4 SEQUENCE
    if kind == 1:
        base = spec[0]
        if base in ("string", "wstring"):
            return ""
        if base == "bool":
            return False
        return 0.0 if base.startswith("float") else 0
    if kind == 2:
        return default_message(typestore, spec)
    (ekind, espec), count = spec
    if int(ekind) == 1 and espec[0] in _BASE_DTYPES:
        return np.zeros(count if kind == 3 else 0, dtype=_BASE_DTYPES[espec[0]])
    return [_default_value(typestore, int(ekind), espec) for _ in range(count if kind == 3 else 0)]


# -- time ---------------------------------------------------------------------------------------------
def stamp_seconds(stamp) -> float:
    """A ``builtin_interfaces/msg/Time`` as float seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def time_msg(typestore, seconds: float):
    """Float seconds as a ``builtin_interfaces/msg/Time`` (nanoseconds rounded)."""
    ns = round(float(seconds) * 1e9)
    return typestore.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


# -- rotations ----------------------------------------------------------------------------------------
def matrix_from_tq(translation: Sequence[float], quaternion_xyzw: Sequence[float]) -> np.ndarray:
    """(4, 4) float64 transform from a translation (3,) metres and a quaternion (x, y, z, w).

    The quaternion is normalised; ``ValueError`` when it is zero or not finite."""
    t = np.asarray(translation, dtype=np.float64).reshape(-1)
    q = np.asarray(quaternion_xyzw, dtype=np.float64).reshape(-1)
    if t.shape != (3,) or not np.isfinite(t).all():
        raise ValueError(f"translation must be 3 finite numbers (metres), got {[float(x) for x in t]}")
    if q.shape != (4,) or not np.isfinite(q).all() or float(np.linalg.norm(q)) < 1e-9:
        raise ValueError(
            f"quaternion must be 4 finite numbers (x, y, z, w), not all zero, got {[float(x) for x in q]}"
        )
    m = np.eye(4)
    m[:3, :3] = matrix_from_quaternion(q)
    m[:3, 3] = t
    return m


def quaternion_xyzw(rotation: np.ndarray) -> np.ndarray:
    """(..., 4) float64 unit quaternions (x, y, z, w), w >= 0, of rotation matrices (..., 3, 3) or of the
    rotation part of transforms (..., 4, 4) (:func:`client.rotations.quaternion_xyzw`)."""
    return _quaternion_xyzw(np.asarray(rotation, dtype=np.float64)[..., :3, :3])


def read_transform_file(path: str | Path) -> np.ndarray:
    """``world_M_sensor`` (4, 4) from a JSON file: ``{"translation": [x, y, z], "quaternion_xyzw": [...]}``
    or ``{"world_M_sensor": 4x4 rows}`` (metres)."""
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except FileNotFoundError:
        raise ValueError(f"transform file not found: {str(p)!r}") from None
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"transform file {str(p)!r} is not readable JSON: {e}") from None
    if isinstance(d, dict) and "world_M_sensor" in d:
        m = np.asarray(d["world_M_sensor"], dtype=np.float64)
        if m.shape != (4, 4) or not np.isfinite(m).all():
            raise ValueError(f"{p}: world_M_sensor must be 4 rows of 4 finite numbers")
        if not np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-6) or not np.allclose(
            m[3], [0, 0, 0, 1]
        ):
            raise ValueError(f"{p}: world_M_sensor is not a rigid transform (rotation not orthonormal)")
        return m
    if isinstance(d, dict) and "translation" in d and "quaternion_xyzw" in d:
        try:
            return matrix_from_tq(d["translation"], d["quaternion_xyzw"])
        except (TypeError, ValueError) as e:
            raise ValueError(f"{p}: {e}") from None
    raise ValueError(f"{p}: expected keys translation + quaternion_xyzw, or world_M_sensor")


class TfBuffer:
    """Static transforms (``geometry_msgs/msg/TransformStamped``), looked up along the tree.

    ``add`` keeps the newest transform per (parent, child) pair; ``lookup(target, source)`` returns
    ``target_M_source`` (4, 4) float64, chaining edges in either direction.
    """

    def __init__(self) -> None:
        self._edges: dict[tuple[str, str], np.ndarray] = {}

    def add(self, tf_message) -> int:
        """Take every transform of a ``tf2_msgs/msg/TFMessage``; returns how many."""
        for t in tf_message.transforms:
            parent, child = t.header.frame_id.lstrip("/"), t.child_frame_id.lstrip("/")
            tr, rot = t.transform.translation, t.transform.rotation
            self._edges[(parent, child)] = matrix_from_tq([tr.x, tr.y, tr.z], [rot.x, rot.y, rot.z, rot.w])
        return len(tf_message.transforms)

    @property
    def frames(self) -> list[str]:
        return sorted({f for e in self._edges for f in e})

    def lookup(self, target: str, source: str) -> np.ndarray:
        """``target_M_source``; ``ValueError`` naming both frames when no chain of transforms joins them."""
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return np.eye(4)
        adj: dict[str, list[tuple[str, np.ndarray]]] = {}
        for (p, c), m in self._edges.items():  # parent_M_child
            adj.setdefault(p, []).append((c, m))
            adj.setdefault(c, []).append((p, np.linalg.inv(m)))
        seen = {target: np.eye(4)}
        todo = [target]
        while todo:  # breadth first over frames (a handful)
            f = todo.pop(0)
            for g, m in adj.get(f, []):
                if g not in seen:
                    seen[g] = seen[f] @ m
                    todo.append(g)
        if source not in seen:
            raise ValueError(
                f"no transform from frame {target!r} to frame {source!r} in /tf_static "
                f"(frames known: {self.frames or 'none'})"
            )
        return seen[source]


# -- depth in -----------------------------------------------------------------------------------------
def depth_from_image(img) -> np.ndarray:
    """(H, W) float32 metres from a depth ``sensor_msgs/msg/Image`` (0 = no return).

    16UC1 (and mono16) is millimetres, 32FC1 metres; NaN, infinities and negative values become 0.
    Row padding (``step``) and big-endian data are honoured. Any other encoding is refused."""
    enc = str(img.encoding)
    if enc not in DEPTH_ENCODINGS:
        raise ValueError(
            f"image.encoding {enc!r} is not a depth encoding: the bridge takes 16UC1 (millimetres) or "
            "32FC1 (metres)"
        )
    h, w, step = int(img.height), int(img.width), int(img.step)
    item = 2 if enc != "32FC1" else 4
    if h <= 0 or w <= 0:
        raise ValueError(f"image.height and image.width must be positive, got {h} x {w}")
    if step < w * item:
        raise ValueError(f"image.step {step} is shorter than a row of {w} {enc} pixels ({w * item} bytes)")
    data = np.asarray(img.data, dtype=np.uint8)
    if data.size < step * (h - 1) + w * item:
        raise ValueError(f"image.data holds {data.size} bytes, fewer than {h} rows of step {step}")
    order = ">" if img.is_bigendian else "<"
    dtype = np.dtype(f"{order}u2") if item == 2 else np.dtype(f"{order}f4")
    rows = np.lib.stride_tricks.as_strided(data, shape=(h, w * item), strides=(step, 1))
    raw = np.ascontiguousarray(rows).view(dtype).reshape(h, w)
    depth = raw.astype(np.float32) * np.float32(DEPTH_ENCODINGS[enc])
    depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    return depth


def camera_intrinsics(info, width: int, height: int) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` pixels of a rectified image from its ``sensor_msgs/msg/CameraInfo``.

    Taken from the projection matrix P (the rectified camera), or from K when P is all zero. Refused
    (``ValueError`` naming the field): a size that differs from the image, non-zero distortion (a
    plumb_bob or rational_polynomial image that is not rectified; or a model this bridge cannot undo),
    a rectification rotation R other than identity, binning or a region of interest.
    """
    if (int(info.width), int(info.height)) != (int(width), int(height)):
        raise ValueError(
            f"camera_info.width x height {info.width} x {info.height} differs from the image's "
            f"{width} x {height}"
        )
    d = np.asarray(info.d, dtype=np.float64)
    model = str(info.distortion_model)
    if d.size and np.any(d != 0):
        if model in RECTIFIED_MODELS:
            raise ValueError(
                f"the image is not rectified: camera_info.d has non-zero {model or 'distortion'} "
                f"coefficients {[float(x) for x in np.round(d, 6)]}; subscribe to the rectified depth image "
                "(e.g. image_rect) instead"
            )
        raise ValueError(
            f"camera_info.distortion_model {model!r} with non-zero coefficients cannot be handled: the "
            "bridge needs a rectified image (all-zero d)"
        )
    r = np.asarray(info.r, dtype=np.float64).reshape(-1)
    if r.size == 9 and np.any(r != 0) and not np.allclose(r.reshape(3, 3), np.eye(3), atol=1e-9):
        raise ValueError("camera_info.r is not the identity: a stereo-rectified camera's R is not supported")
    if int(info.binning_x) > 1 or int(info.binning_y) > 1:
        raise ValueError(
            f"camera_info.binning_x/y {info.binning_x}/{info.binning_y}: binned images are not supported"
        )
    roi = info.roi
    if int(roi.width) or int(roi.height) or int(roi.x_offset) or int(roi.y_offset):
        raise ValueError("camera_info.roi is set: images of a region of interest are not supported")
    p = np.asarray(info.p, dtype=np.float64).reshape(-1)
    k = np.asarray(info.k, dtype=np.float64).reshape(-1)
    if p.size == 12 and p[0] > 0 and p[5] > 0:
        if p[3] != 0 or p[7] != 0:
            raise ValueError(
                "camera_info.p has a non-zero Tx/Ty: the right camera of a stereo pair is not supported"
            )
        fx, fy, cx, cy = p[0], p[5], p[2], p[6]
    elif k.size == 9 and k[0] > 0 and k[4] > 0:
        fx, fy, cx, cy = k[0], k[4], k[2], k[5]
    else:
        raise ValueError("camera_info.p and camera_info.k hold no positive focal lengths")
    vals = (float(fx), float(fy), float(cx), float(cy))
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"camera_info intrinsics must be finite, got {vals}")
    return vals


# -- grasps out ---------------------------------------------------------------------------------------
def _header(typestore, frame_id: str, stamp: float):
    return typestore.types["std_msgs/msg/Header"](stamp=time_msg(typestore, stamp), frame_id=frame_id)


def _poses_of(grasps) -> tuple[np.ndarray, np.ndarray]:
    """(k, 3) positions and (k, 4) quaternions (x, y, z, w): the grasps' own fields when they carry
    them (protocol 1.2), else computed from ``pose``."""
    k = len(grasps)
    pos = np.zeros((k, 3))
    quat = np.zeros((k, 4))
    for i, g in enumerate(grasps):  # k grasps, a handful
        pose = np.asarray(g.pose, dtype=np.float64)
        p = getattr(g, "position", None)
        q = getattr(g, "quaternion_xyzw", None)
        pos[i] = pose[:3, 3] if p is None or np.size(p) != 3 else np.asarray(p, dtype=np.float64)
        quat[i] = quaternion_xyzw(pose) if q is None or np.size(q) != 4 else np.asarray(q, dtype=np.float64)
    return pos, quat


def grasp_pose_array(typestore, grasps: Sequence, frame_id: str, stamp: float):
    """``geometry_msgs/msg/PoseArray`` of the grasps' tool poses (world_M_tool), best first."""
    t = typestore.types
    pos, quat = _poses_of(grasps)
    poses = [
        t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=t["geometry_msgs/msg/Quaternion"](
                x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
            ),
        )
        for p, q in zip(pos, quat, strict=True)
    ]
    return t["geometry_msgs/msg/PoseArray"](header=_header(typestore, frame_id, stamp), poses=poses)


def grasp_markers(
    typestore,
    grasps: Sequence,
    gripper,
    frame_id: str,
    stamp: float,
    *,
    ns: str = "graspsearch",
    line_width: float = 0.002,
):
    """``visualization_msgs/msg/MarkerArray``: a DELETEALL marker (so earlier grasps vanish), then one
    LINE_LIST marker per grasp (id = rank) outlining the gripper's three boxes (two fingers, palm) opened
    to the grasp's width, in ``frame_id`` coordinates; best red, the others blue."""
    t = typestore.types
    header = _header(typestore, frame_id, stamp)
    ident = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    markers = [
        default_message(
            typestore, "visualization_msgs/msg/Marker", header=header, ns=ns, id=0, action=3, pose=ident
        )
    ]
    for rank, g in enumerate(grasps):  # k grasps
        corners = gripper.box_corners(np.asarray(g.pose, dtype=np.float64), float(g.width))  # (3, 8, 3)
        seg = corners[:, BOX_EDGES].reshape(-1, 3)  # (3 boxes * 12 edges * 2, 3)
        rgb = RANK_COLOURS[min(rank, len(RANK_COLOURS) - 1)] / 255.0
        markers.append(
            default_message(
                typestore,
                "visualization_msgs/msg/Marker",
                header=header,
                ns=ns,
                id=rank,
                type=5,
                action=0,
                pose=ident,
                scale=t["geometry_msgs/msg/Vector3"](x=float(line_width), y=0.0, z=0.0),
                color=t["std_msgs/msg/ColorRGBA"](r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=1.0),
                points=[t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z)) for x, y, z in seg],
            )
        )
    return t["visualization_msgs/msg/MarkerArray"](markers=markers)
