"""The wire protocol: versioned msgpack messages as typed dataclasses, one encoder, one validating decoder.

Every message is a msgpack map ``{"v": [major, minor], "t": TYPE, ...fields}``.  A reader accepts any
minor version of its major version and ignores fields it does not know (fields are only ever appended,
with defaults); another major version is refused with ``unsupported_version``.

Arrays travel as maps ``{"dtype": "<f4", "shape": [H, W], "data": <raw little-endian bytes>}``.

:func:`decode` validates everything: message size, msgpack structure, types, array dtypes, shapes and
sizes, finite values and ranges.  It raises :class:`client.errors.ProtocolError` with a stable ``code`` and
the dotted ``field`` path of the first bad field.  Frames and units follow the library: world frame z up,
metres, poses are 4x4 ``world_M_x`` float64.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, fields
from typing import Any

import msgpack
import numpy as np

from .errors import ERROR_CODES, ProtocolError

__all__ = [
    "PROTOCOL_VERSION",
    "MAX_MESSAGE_BYTES",
    "MAX_PIXELS",
    "MAX_K",
    "MAX_SCENE_VERTICES",
    "MAX_SCENE_FACES",
    "ViewMsg",
    "PlanRequest",
    "GraspMsg",
    "ObjectMsg",
    "SceneMeshMsg",
    "SearchStatsMsg",
    "PlanReply",
    "StatusRequest",
    "SensorStatus",
    "StatusReply",
    "ErrorReply",
    "encode",
    "encode_body",
    "decode",
    "error_reply",
    "as_json",
]

#: (major, minor) written by this module.  1.1: ``PlanRequest.with_scene`` and ``PlanReply.scene_mesh``;
#: 1.2: ``ViewMsg.session``.
PROTOCOL_VERSION: tuple[int, int] = (1, 2)
#: Default upper bound of an encoded message, bytes (a 4096 x 4096 float32 depth image plus headroom).
MAX_MESSAGE_BYTES: int = 72 * 1024 * 1024
#: Upper bound of a depth image's pixel count (the library's own limit).
MAX_PIXELS: int = 4096 * 4096
#: Upper bound of the number of grasps one may ask for.
MAX_K: int = 100
#: Upper bound of a request's deadline, seconds.
MAX_DEADLINE_S: float = 600.0
#: Upper bound of the vertices of a scene mesh in a plan reply (a merged heap has about 40 000).
MAX_SCENE_VERTICES: int = 2_000_000
#: Upper bound of the faces of a scene mesh in a plan reply.
MAX_SCENE_FACES: int = 4_000_000

_NAME_RE = re.compile(r"[A-Za-z0-9_.-]{1,128}")
_MAX_LIST = 10_000  # entries of any list or map inside a message (objects, grasps, views)
_DTYPES = {"<f4": np.float32, "<f8": np.float64, "<i8": np.int64, "<i4": np.int32}


# --------------------------------------------------------------------------------------------- reading
class _Reader:
    """Typed access to one decoded msgpack map; every error names ``path.field``."""

    def __init__(self, d: object, path: str) -> None:
        if not isinstance(d, dict):
            raise ProtocolError(
                "bad_message", f"{path or 'message'} must be a map, got {type(d).__name__}", path
            )
        self.d = d
        self.path = path

    def _name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def _bad(self, key: str, what: str, code: str = "invalid_field") -> ProtocolError:
        return ProtocolError(code, f"{self._name(key)} {what}", self._name(key))

    def get(self, key: str, default: Any = ..., *, required: bool = True) -> Any:
        if key in self.d:
            return self.d[key]
        if default is ...:
            raise self._bad(key, "is missing")
        return default

    def str(self, key: str, default: Any = ..., *, name: bool = False, max_len: int = 4096) -> str:
        v = self.get(key, default)
        if not isinstance(v, str):
            raise self._bad(key, f"must be a string, got {type(v).__name__}")
        if len(v) > max_len:
            raise self._bad(key, f"is longer than {max_len} characters")
        if name and not _NAME_RE.fullmatch(v):
            raise self._bad(key, f"must match [A-Za-z0-9_.-]+ (1-128 characters), got {v[:64]!r}")
        return v

    def bool(self, key: str, default: Any = ...) -> bool:
        v = self.get(key, default)
        if not isinstance(v, bool):
            raise self._bad(key, f"must be a boolean, got {type(v).__name__}")
        return v

    def int(self, key: str, default: Any = ..., *, lo: int | None = None, hi: int | None = None) -> int:
        v = self.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self._bad(key, f"must be an integer, got {type(v).__name__}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise self._bad(key, f"must be in [{lo}, {hi}], got {v}")
        return v

    def float(
        self, key: str, default: Any = ..., *, lo: float | None = None, hi: float | None = None, open_lo=False
    ) -> float:
        v = self.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self._bad(key, f"must be a number, got {type(v).__name__}")
        v = float(v)
        if not math.isfinite(v):
            raise self._bad(key, f"must be finite, got {v}")
        if lo is not None and (v < lo or (open_lo and v == lo)):
            raise self._bad(key, f"must be {'>' if open_lo else '>='} {lo}, got {v}")
        if hi is not None and v > hi:
            raise self._bad(key, f"must be <= {hi}, got {v}")
        return v

    def list(self, key: str, default: Any = ..., *, max_len: int = _MAX_LIST) -> list:
        v = self.get(key, default)
        if not isinstance(v, list):
            raise self._bad(key, f"must be a list, got {type(v).__name__}")
        if len(v) > max_len:
            raise self._bad(key, f"has {len(v)} entries, more than {max_len}", "too_large")
        return v

    def _map(self, key: str, default: Any, read) -> dict:
        """A map of at most 256 name -> value entries, each value read by ``read(reader, name)``."""
        v = self.get(key, default)
        r = _Reader(v, self._name(key))
        if len(v) > 256:
            raise self._bad(key, f"has {len(v)} entries, more than 256", "too_large")
        out = {}
        for k in v:
            if not isinstance(k, str) or not _NAME_RE.fullmatch(k):
                raise self._bad(key, f"has a bad key {k!r}")
            out[k] = read(r, k)
        return out

    def float_map(self, key: str, default: Any = ..., *, lo: float | None = None) -> dict[str, float]:
        return self._map(key, default, lambda r, k: r.float(k, lo=lo))

    def int_map(self, key: str, default: Any = ...) -> dict[str, int]:
        return self._map(key, default, lambda r, k: r.int(k, lo=0))

    def ints(self, key: str, default: Any = ...) -> tuple[int, ...]:
        lst = self.list(key, default)
        for i, x in enumerate(lst):
            if isinstance(x, bool) or not isinstance(x, int):
                raise self._bad(f"{key}[{i}]", f"must be an integer, got {type(x).__name__}")
        return tuple(lst)

    def array(
        self,
        key: str,
        dtype: str | tuple[str, ...],
        shape: tuple[int | None, ...],
        default: Any = ...,
        *,
        finite: bool = True,
        max_elems: int = MAX_PIXELS,
    ) -> np.ndarray:
        """A read-only array; ``shape`` entries of None are free; float arrays must be finite if asked."""
        v = self.get(key, default)
        if isinstance(v, np.ndarray):  # a default
            return v
        r = _Reader(v, self._name(key))
        dt = r.str("dtype", max_len=8)
        allowed = (dtype,) if isinstance(dtype, str) else dtype
        if dt not in allowed:
            raise r._bad("dtype", f"must be one of {list(allowed)}, got {dt!r}")
        shp = r.ints("shape")
        if len(shp) != len(shape) or any(s is not None and s != x for s, x in zip(shape, shp, strict=False)):
            want = tuple("*" if s is None else s for s in shape)
            raise r._bad("shape", f"must be {want}, got {list(shp)}")
        if any(x < 0 for x in shp):
            raise r._bad("shape", f"must not be negative, got {list(shp)}")
        n = math.prod(shp)
        if n > max_elems:
            raise r._bad("shape", f"has {n} elements, more than the maximum {max_elems}", "too_large")
        data = r.get("data")
        if not isinstance(data, bytes):
            raise r._bad("data", f"must be raw bytes, got {type(data).__name__}")
        np_dt = np.dtype(_DTYPES[dt])
        if len(data) != n * np_dt.itemsize:
            raise r._bad("data", f"has {len(data)} bytes, expected {n * np_dt.itemsize} for {dt} {list(shp)}")
        a = np.frombuffer(data, dtype=np_dt).reshape(shp)
        if finite and np_dt.kind == "f" and not np.isfinite(a).all():
            raise self._bad(key, "contains NaN or infinite values")
        return a


def _pack_array(a: np.ndarray) -> dict:
    a = np.asarray(a)
    kind = {"f": "f", "i": "i", "u": "i", "b": "i"}[a.dtype.kind]
    dt = {("f", 4): "<f4", ("f", 8): "<f8", ("i", 4): "<i4"}.get(
        (kind, a.dtype.itemsize), "<i8" if kind == "i" else "<f8"
    )
    b = np.ascontiguousarray(a, dtype=np.dtype(dt))
    return {"dtype": dt, "shape": list(b.shape), "data": b.tobytes()}


def _f64(shape: tuple[int, ...]) -> np.ndarray:
    return np.zeros(shape)


def _check_pose(r: _Reader, key: str) -> np.ndarray:
    m = r.array(key, "<f8", (4, 4))
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise r._bad(key, "is not rigid: last row must be [0, 0, 0, 1]")
    rot = m[:3, :3]
    if np.abs(rot).max() > 1.01 or np.abs(rot.T @ rot - np.eye(3)).max() > 1e-2 or np.linalg.det(rot) < 0:
        raise r._bad(key, "is not rigid: rotation part is not a proper orthonormal matrix")
    return m


# --------------------------------------------------------------------------------------------- messages
@dataclass(frozen=True, eq=False)
class ViewMsg:
    """One range view published by a sensor on ``{prefix}/scenes/{scene}/views/{sensor}``."""

    TYPE = "view"
    #: name of the sensor, unique within the scene; must equal the key's sensor chunk
    sensor_id: str
    #: (H, W) float32, metres along the optical axis; 0 where there is no return (NaN is refused)
    depth: np.ndarray
    #: focal length along x, pixels (> 0)
    fx: float
    #: focal length along y, pixels (> 0)
    fy: float
    #: principal point x, pixels (pixel centres at integers)
    cx: float
    #: principal point y, pixels
    cy: float
    #: (4, 4) float64, sensor pose in the world (rigid)
    world_M_sensor: np.ndarray
    #: sequence number of this view from its sensor (increasing), >= 0
    seq: int = 0
    #: acquisition time, seconds since the Unix epoch
    stamp: float = 0.0
    #: depth-independent noise, metres (sigma(z) = sigma0 + k z^2)
    noise_sigma0: float = 0.0005
    #: quadratic noise coefficient, 1/metre
    noise_k: float = 0.0012
    #: publisher session id (1.2): seq is ordered within one session, a new session replaces the old;
    #: "" for publishers older than 1.2
    session: str = ""

    def body(self) -> dict:
        return {
            "sensor_id": self.sensor_id,
            "depth": _pack_array(np.asarray(self.depth, dtype=np.float32)),
            "fx": float(self.fx),
            "fy": float(self.fy),
            "cx": float(self.cx),
            "cy": float(self.cy),
            "world_M_sensor": _pack_array(np.asarray(self.world_M_sensor, dtype=np.float64)),
            "seq": int(self.seq),
            "stamp": float(self.stamp),
            "noise_sigma0": float(self.noise_sigma0),
            "noise_k": float(self.noise_k),
            "session": self.session,
        }

    @classmethod
    def read(cls, r: _Reader) -> ViewMsg:
        depth = r.array("depth", "<f4", (None, None))
        if depth.shape[0] < 2 or depth.shape[1] < 2:
            raise r._bad("depth", f"must be at least 2x2 pixels, got {list(depth.shape)}")
        if (depth < 0).any():
            raise r._bad("depth", "contains negative values")
        if not (depth > 0).any():
            raise r._bad("depth", "is empty: no pixel has a return")
        s0 = r.float("noise_sigma0", 0.0005, lo=0.0, hi=1.0)
        k = r.float("noise_k", 0.0012, lo=0.0, hi=1.0)
        if s0 == 0 and k == 0:
            raise r._bad("noise_sigma0", "and noise_k must not both be 0")
        return cls(
            sensor_id=r.str("sensor_id", name=True),
            depth=depth,
            fx=r.float("fx", lo=0.0, open_lo=True),
            fy=r.float("fy", lo=0.0, open_lo=True),
            cx=r.float("cx"),
            cy=r.float("cy"),
            world_M_sensor=_check_pose(r, "world_M_sensor"),
            seq=r.int("seq", 0, lo=0, hi=2**63 - 1),
            stamp=r.float("stamp", 0.0),
            noise_sigma0=s0,
            noise_k=k,
            session=r.str("session", "", max_len=128),
        )


@dataclass(frozen=True, eq=False)
class PlanRequest:
    """A plan query on ``{prefix}/svc/{instance}/plan/{scene}``."""

    TYPE = "plan_request"
    #: scene to plan in; must equal the key's scene chunk
    scene: str
    #: how many grasps to return at most, 1..MAX_K
    k: int = 3
    #: which object: None = the one selection picks, int = a selection rank, (3,) float64 = nearest object
    target: int | np.ndarray | None = None
    #: time budget from reception, seconds (0 < deadline_s <= MAX_DEADLINE_S); the service answers within it
    deadline_s: float = 10.0
    #: caller's id, echoed in the reply
    request_id: str = ""
    #: gripper parameter overrides, name -> value (SI units), e.g. {"max_opening": 0.08}
    gripper: dict[str, float] = field(default_factory=dict)
    #: constraint parameter overrides, name -> value, e.g. {"q_min": 0.3}
    constraints: dict[str, float] = field(default_factory=dict)
    #: seed of the planner's random generator; None lets the service choose (a fixed one per scene revision)
    seed: int | None = None
    #: True to get the segmented scene the plan was made on in the reply (``PlanReply.scene_mesh``)
    with_scene: bool = False

    def body(self) -> dict:
        t = self.target
        if t is not None and not isinstance(t, int):
            t = _pack_array(np.asarray(t, dtype=np.float64))
        return {
            "scene": self.scene,
            "k": int(self.k),
            "target": t,
            "deadline_s": float(self.deadline_s),
            "request_id": self.request_id,
            "gripper": dict(self.gripper),
            "constraints": dict(self.constraints),
            "seed": self.seed,
            "with_scene": bool(self.with_scene),
        }

    @classmethod
    def read(cls, r: _Reader) -> PlanRequest:
        t = r.get("target", None)
        if t is None:
            target = None
        elif isinstance(t, int) and not isinstance(t, bool):
            target = r.int("target", lo=0, hi=_MAX_LIST)
        elif isinstance(t, dict):
            target = r.array("target", "<f8", (3,))
        else:
            raise r._bad("target", f"must be null, a rank (int) or a (3,) point, got {type(t).__name__}")
        seed = r.get("seed", None)
        return cls(
            scene=r.str("scene", name=True),
            k=r.int("k", 3, lo=1, hi=MAX_K),
            target=target,
            deadline_s=r.float("deadline_s", 10.0, lo=0.0, hi=MAX_DEADLINE_S, open_lo=True),
            request_id=r.str("request_id", "", max_len=128),
            gripper=r.float_map("gripper", {}),
            constraints=r.float_map("constraints", {}),
            seed=None if seed is None else r.int("seed", lo=0, hi=2**63 - 1),
            with_scene=r.bool("with_scene", False),
        )


@dataclass(frozen=True, eq=False)
class GraspMsg:
    """One grasp (every field of the library's ``Grasp``); world frame, metres."""

    #: id of the object (segment) it grasps
    object_id: int
    #: (2,) int64, contact vertex ids in the object's mesh
    vertices: np.ndarray
    #: (2, 3) float64, contact points, metres, world frame
    contacts: np.ndarray
    #: (2, 3) float64, outward unit normals at the contacts
    normals: np.ndarray
    #: grasp quality q in [0, 1]
    quality: float
    #: normalised feature values in [0, 1], by feature name
    features: dict[str, float]
    #: primary feature values, by feature name
    primary: dict[str, float]
    #: (4, 4) float64, world_M_tool at the grasp (tool z = approach, tool y = closing axis)
    pose: np.ndarray
    #: (4, 4) float64, world_M_tool at the pre-grasp
    pregrasp: np.ndarray
    #: finger opening before closing, metres
    width: float
    #: (dof,) float64, arm joints at the grasp, radians; empty without an arm model
    joints: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: (dof,) float64, arm joints at the pre-grasp, radians; empty without an arm model
    pregrasp_joints: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def body(self) -> dict:
        return {
            "object_id": int(self.object_id),
            "vertices": _pack_array(np.asarray(self.vertices, dtype=np.int64)),
            "contacts": _pack_array(self.contacts),
            "normals": _pack_array(self.normals),
            "quality": float(self.quality),
            "features": {k: float(v) for k, v in self.features.items()},
            "primary": {k: float(v) for k, v in self.primary.items()},
            "pose": _pack_array(self.pose),
            "pregrasp": _pack_array(self.pregrasp),
            "width": float(self.width),
            "joints": _pack_array(np.asarray(self.joints, dtype=np.float64)),
            "pregrasp_joints": _pack_array(np.asarray(self.pregrasp_joints, dtype=np.float64)),
        }

    @classmethod
    def read(cls, r: _Reader) -> GraspMsg:
        return cls(
            object_id=r.int("object_id"),
            vertices=r.array("vertices", ("<i8", "<i4"), (2,)).astype(np.int64),
            contacts=r.array("contacts", "<f8", (2, 3)),
            normals=r.array("normals", "<f8", (2, 3)),
            quality=r.float("quality", lo=0.0, hi=1.0),
            features=r.float_map("features"),
            primary=r.float_map("primary"),
            pose=_check_pose(r, "pose"),
            pregrasp=_check_pose(r, "pregrasp"),
            width=r.float("width", lo=0.0),
            joints=r.array("joints", "<f8", (None,), np.zeros(0), max_elems=64),
            pregrasp_joints=r.array("pregrasp_joints", "<f8", (None,), np.zeros(0), max_elems=64),
        )


@dataclass(frozen=True, eq=False)
class ObjectMsg:
    """One object hypothesis found by segmentation (every field of the library's ``ObjectInfo``)."""

    #: segment id, stable within one plan
    id: int
    #: selection rank: 0 is picked first
    rank: int
    #: number of mesh vertices of the segment
    n_vertices: int
    #: (3,) float64, mean of its vertices, metres, world frame
    centroid: np.ndarray
    #: (3,) float64, estimated centre of gravity, metres, world frame
    cog: np.ndarray
    #: (3,) float64, lower corner of the axis-aligned bounding box
    bbox_min: np.ndarray
    #: (3,) float64, upper corner
    bbox_max: np.ndarray
    #: highest point, metres
    top_z: float
    #: ids of objects it rests on
    supported_by: tuple[int, ...] = ()
    #: ids of objects resting on it (empty = free to pick)
    supports: tuple[int, ...] = ()

    def body(self) -> dict:
        return {
            "id": int(self.id),
            "rank": int(self.rank),
            "n_vertices": int(self.n_vertices),
            "centroid": _pack_array(self.centroid),
            "cog": _pack_array(self.cog),
            "bbox_min": _pack_array(self.bbox_min),
            "bbox_max": _pack_array(self.bbox_max),
            "top_z": float(self.top_z),
            "supported_by": [int(x) for x in self.supported_by],
            "supports": [int(x) for x in self.supports],
        }

    @classmethod
    def read(cls, r: _Reader) -> ObjectMsg:
        return cls(
            id=r.int("id"),
            rank=r.int("rank", lo=0),
            n_vertices=r.int("n_vertices", lo=0),
            centroid=r.array("centroid", "<f8", (3,)),
            cog=r.array("cog", "<f8", (3,)),
            bbox_min=r.array("bbox_min", "<f8", (3,)),
            bbox_max=r.array("bbox_max", "<f8", (3,)),
            top_z=r.float("top_z"),
            supported_by=r.ints("supported_by", []),
            supports=r.ints("supports", []),
        )


@dataclass(frozen=True, eq=False)
class SearchStatsMsg:
    """Statistics of the tabu search (the library's ``SearchStats``)."""

    #: iterations done
    n_iter: int = 0
    #: moves that decreased q
    n_down: int = 0
    #: distinct vertex pairs evaluated
    n_pairs: int = 0
    #: n_pairs / (n (n - 1) / 2)
    pairs_fraction: float = 0.0
    #: prominent optima checked
    n_optima: int = 0
    #: best q of an accepted grasp (0 when none)
    q_best: float = 0.0
    #: wall time of the search, milliseconds
    ms: float = 0.0

    def body(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def read(cls, r: _Reader) -> SearchStatsMsg:
        return cls(
            n_iter=r.int("n_iter", 0, lo=0),
            n_down=r.int("n_down", 0, lo=0),
            n_pairs=r.int("n_pairs", 0, lo=0),
            pairs_fraction=r.float("pairs_fraction", 0.0, lo=0.0),
            n_optima=r.int("n_optima", 0, lo=0),
            q_best=r.float("q_best", 0.0),
            ms=r.float("ms", 0.0, lo=0.0),
        )


@dataclass(frozen=True, eq=False)
class SceneMeshMsg:
    """The segmented merged scene a plan was made on (the library's ``Segmentation.scene`` and ``labels``).

    Sent only when the request asks for it (``PlanRequest.with_scene``); about 1.5 MB for a merged heap of
    40 000 vertices.
    """

    #: (n, 3) float32, vertex positions, metres, world frame (finite)
    vertices: np.ndarray
    #: (m, 3) int32, vertex indices of each triangle, each in [0, n)
    faces: np.ndarray
    #: (n,) int32, per vertex: object id (the ``ObjectMsg.id`` and ``GraspMsg.object_id``), 0 = base plane,
    #: -1 = unassigned
    labels: np.ndarray

    def body(self) -> dict:
        return {
            "vertices": _pack_array(np.asarray(self.vertices, dtype=np.float32)),
            "faces": _pack_array(np.asarray(self.faces, dtype=np.int32)),
            "labels": _pack_array(np.asarray(self.labels, dtype=np.int32)),
        }

    @classmethod
    def read(cls, r: _Reader) -> SceneMeshMsg:
        v = r.array("vertices", "<f4", (None, 3), max_elems=3 * MAX_SCENE_VERTICES)
        f = r.array("faces", "<i4", (None, 3), max_elems=3 * MAX_SCENE_FACES)
        lab = r.array("labels", "<i4", (len(v),), max_elems=MAX_SCENE_VERTICES)
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise r._bad("faces", f"must index vertices in [0, {len(v)}), got [{f.min()}, {f.max()}]")
        if lab.size and lab.min() < -1:
            raise r._bad("labels", f"must be >= -1 (-1 = unassigned), got {lab.min()}")
        return cls(vertices=v, faces=f, labels=lab)


PLAN_STATUSES = ("ok", "not_graspable", "no_objects")


@dataclass(frozen=True, eq=False)
class PlanReply:
    """The answer to a plan request: the library's ``Plan`` plus what the service adds."""

    TYPE = "plan_reply"
    #: scene planned in
    scene: str
    #: "ok" (1..k grasps), "not_graspable" (see rejected, reason) or "no_objects"
    status: str
    #: grasps ranked by quality, best first
    grasps: tuple[GraspMsg, ...] = ()
    #: object hypotheses in selection order
    objects: tuple[ObjectMsg, ...] = ()
    #: id of the object the grasps are for, or None
    target: int | None = None
    #: refused prominent optima per reason
    rejected: dict[str, int] = field(default_factory=dict)
    #: why there is no grasp, in words ("" when status is "ok")
    reason: str = ""
    #: tabu search statistics
    search: SearchStatsMsg = field(default_factory=SearchStatsMsg)
    #: library time per stage, milliseconds (triangulate, merge, segment, search, constraints, total)
    timings_ms: dict[str, float] = field(default_factory=dict)
    #: the scene revision planned on (it grows by one with every accepted view)
    revision: int = 0
    #: views planned on as (sensor, seq) pairs
    views: tuple[tuple[str, int], ...] = ()
    #: True when answered from the service's cache without recomputing
    cached: bool = False
    #: name of the service instance that answered
    instance: str = ""
    #: request id echoed back
    request_id: str = ""
    #: time inside the service from reception to reply, milliseconds
    service_ms: float = 0.0
    #: the segmented scene the plan was made on, when the request asked for it (``with_scene``), else None
    scene_mesh: SceneMeshMsg | None = None

    def body(self) -> dict:
        return {
            "scene": self.scene,
            "status": self.status,
            "grasps": [g.body() for g in self.grasps],
            "objects": [o.body() for o in self.objects],
            "target": None if self.target is None else int(self.target),
            "rejected": {k: int(v) for k, v in self.rejected.items()},
            "reason": self.reason,
            "search": self.search.body(),
            "timings_ms": {k: float(v) for k, v in self.timings_ms.items()},
            "revision": int(self.revision),
            "views": [[s, int(q)] for s, q in self.views],
            "cached": bool(self.cached),
            "instance": self.instance,
            "request_id": self.request_id,
            "service_ms": float(self.service_ms),
            "scene_mesh": None if self.scene_mesh is None else self.scene_mesh.body(),
        }

    @classmethod
    def read(cls, r: _Reader) -> PlanReply:
        status = r.str("status")
        if status not in PLAN_STATUSES:
            raise r._bad("status", f"must be one of {list(PLAN_STATUSES)}, got {status!r}")
        grasps = tuple(
            GraspMsg.read(_Reader(g, f"{r._name('grasps')}[{i}]")) for i, g in enumerate(r.list("grasps", []))
        )
        objects = tuple(
            ObjectMsg.read(_Reader(o, f"{r._name('objects')}[{i}]"))
            for i, o in enumerate(r.list("objects", []))
        )
        views = []
        for i, v in enumerate(r.list("views", [])):
            if not (isinstance(v, list) and len(v) == 2 and isinstance(v[0], str) and isinstance(v[1], int)):
                raise r._bad(f"views[{i}]", "must be a [sensor, seq] pair")
            views.append((v[0], v[1]))
        tgt = r.get("target", None)
        mesh = r.get("scene_mesh", None)
        return cls(
            scene=r.str("scene", name=True),
            status=status,
            grasps=grasps,
            objects=objects,
            target=None if tgt is None else r.int("target"),
            rejected=r.int_map("rejected", {}),
            reason=r.str("reason", ""),
            search=SearchStatsMsg.read(_Reader(r.get("search", {}), r._name("search"))),
            timings_ms=r.float_map("timings_ms", {}),
            revision=r.int("revision", 0, lo=0),
            views=tuple(views),
            cached=r.bool("cached", False),
            instance=r.str("instance", "", max_len=128),
            request_id=r.str("request_id", "", max_len=128),
            service_ms=r.float("service_ms", 0.0, lo=0.0),
            scene_mesh=None if mesh is None else SceneMeshMsg.read(_Reader(mesh, r._name("scene_mesh"))),
        )


@dataclass(frozen=True, eq=False)
class StatusRequest:
    """A scene-status query on ``{prefix}/svc/{instance}/status/{scene}``."""

    TYPE = "status_request"
    #: scene asked about
    scene: str

    def body(self) -> dict:
        return {"scene": self.scene}

    @classmethod
    def read(cls, r: _Reader) -> StatusRequest:
        return cls(scene=r.str("scene", name=True))


@dataclass(frozen=True, eq=False)
class SensorStatus:
    """What the service holds of one sensor of a scene."""

    #: sensor name
    sensor: str
    #: sequence number of the view held
    seq: int
    #: the view's own acquisition stamp, seconds since the Unix epoch
    stamp: float
    #: seconds since the service received it
    age_s: float
    #: (H, W) of its depth image
    shape: tuple[int, int]

    def body(self) -> dict:
        return {
            "sensor": self.sensor,
            "seq": self.seq,
            "stamp": self.stamp,
            "age_s": self.age_s,
            "shape": list(self.shape),
        }

    @classmethod
    def read(cls, r: _Reader) -> SensorStatus:
        shape = r.ints("shape")
        if len(shape) != 2:
            raise r._bad("shape", "must be [H, W]")
        return cls(
            sensor=r.str("sensor", name=True),
            seq=r.int("seq", lo=0),
            stamp=r.float("stamp"),
            age_s=r.float("age_s"),
            shape=(shape[0], shape[1]),
        )


@dataclass(frozen=True, eq=False)
class StatusReply:
    """The answer to a status request."""

    TYPE = "status_reply"
    #: scene asked about
    scene: str
    #: scene revision (0 = no view held)
    revision: int = 0
    #: views held, one per sensor
    views: tuple[SensorStatus, ...] = ()
    #: True when a plan for the current revision is cached
    cached: bool = False
    #: name of the answering instance
    instance: str = ""
    #: plan jobs running or queued at the answering instance (all scenes): its load
    jobs: int = 0
    #: worker processes of the answering instance (0: not said)
    workers: int = 0

    def body(self) -> dict:
        return {
            "scene": self.scene,
            "revision": self.revision,
            "views": [v.body() for v in self.views],
            "cached": self.cached,
            "instance": self.instance,
            "jobs": self.jobs,
            "workers": self.workers,
        }

    @classmethod
    def read(cls, r: _Reader) -> StatusReply:
        views = tuple(
            SensorStatus.read(_Reader(v, f"{r._name('views')}[{i}]"))
            for i, v in enumerate(r.list("views", []))
        )
        return cls(
            scene=r.str("scene", name=True),
            revision=r.int("revision", 0, lo=0),
            views=views,
            cached=r.bool("cached", False),
            instance=r.str("instance", "", max_len=128),
            jobs=r.int("jobs", 0, lo=0),
            workers=r.int("workers", 0, lo=0),
        )


@dataclass(frozen=True, eq=False)
class ErrorReply:
    """An error: the reply to a refused query, or what an instance publishes when it refuses a view."""

    TYPE = "error"
    #: stable code, one of client.errors.ERROR_CODES
    code: str
    #: what is wrong, in words, naming the bad field
    message: str
    #: dotted path of the bad field ("" when the whole message is bad)
    field: str = ""
    #: scene concerned ("" if unknown)
    scene: str = ""
    #: sensor concerned, for a refused view ("" otherwise)
    sensor: str = ""
    #: request id of the refused request, or the refused view's seq as a string
    request_id: str = ""
    #: name of the instance that refused
    instance: str = ""

    def body(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def read(cls, r: _Reader) -> ErrorReply:
        code = r.str("code", max_len=64)
        if code not in ERROR_CODES:
            code = "internal"  # a newer code this reader does not know
        return cls(
            code=code,
            message=r.str("message", max_len=65536),
            field=r.str("field", "", max_len=1024),
            scene=r.str("scene", "", max_len=128),
            sensor=r.str("sensor", "", max_len=128),
            request_id=r.str("request_id", "", max_len=128),
            instance=r.str("instance", "", max_len=128),
        )


MESSAGE_TYPES: dict[str, type] = {
    c.TYPE: c for c in (ViewMsg, PlanRequest, PlanReply, StatusRequest, StatusReply, ErrorReply)
}
Message = ViewMsg | PlanRequest | PlanReply | StatusRequest | StatusReply | ErrorReply


def encode(msg: Message) -> bytes:
    """The wire bytes of a message (a msgpack map with version and type)."""
    return encode_body(msg.TYPE, msg.body())


def encode_body(type_name: str, body: dict) -> bytes:
    """The wire bytes of a message given as its type name and field dict (``msg.body()``)."""
    d = {"v": list(PROTOCOL_VERSION), "t": type_name}
    d.update(body)
    return msgpack.packb(d, use_bin_type=True)


def decode(
    data: object, *, expect: type | tuple[type, ...] | None = None, max_bytes: int = MAX_MESSAGE_BYTES
) -> Message:
    """Decode and validate one message; raise :class:`ProtocolError` naming the first bad field.

    ``expect`` restricts the accepted message classes (``wrong_type`` otherwise); ``max_bytes`` bounds the
    encoded size (``too_large``).
    """
    if not isinstance(data, bytes | bytearray):
        raise ProtocolError("bad_message", f"payload must be bytes, got {type(data).__name__}")
    if len(data) > max_bytes:
        raise ProtocolError("too_large", f"message has {len(data)} bytes, more than the maximum {max_bytes}")
    try:
        d = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, use_list=True)
    except Exception as e:  # msgpack raises several unrelated types (FormatError, StackError, ExtraData, ...)
        raise ProtocolError("bad_message", f"payload is not valid msgpack: {type(e).__name__}: {e}") from None
    r = _Reader(d, "")
    v = r.get("v", None)
    if not (
        isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in v)
    ):
        raise ProtocolError("bad_message", "v (protocol version) must be [major, minor]", "v")
    if v[0] != PROTOCOL_VERSION[0]:
        raise ProtocolError(
            "unsupported_version",
            f"protocol major version {v[0]} is not supported (this side speaks {PROTOCOL_VERSION[0]}.x)",
            "v",
        )
    t = r.get("t", None)
    cls = MESSAGE_TYPES.get(t) if isinstance(t, str) else None
    if cls is None:
        raise ProtocolError(
            "bad_message", f"t (message type) must be one of {sorted(MESSAGE_TYPES)}, got {t!r}", "t"
        )
    if expect is not None and not issubclass(cls, expect):
        names = [c.TYPE for c in (expect if isinstance(expect, tuple) else (expect,))]
        raise ProtocolError("wrong_type", f"expected a message of type {names}, got {t!r}", "t")
    r.path = cls.TYPE
    try:
        return cls.read(r)
    except ProtocolError:
        raise
    except (TypeError, ValueError, KeyError, OverflowError) as e:  # a type the readers did not foresee
        raise ProtocolError("bad_message", f"{cls.TYPE}: {type(e).__name__}: {e}") from None


def error_reply(err: ProtocolError | Exception, **context: str) -> ErrorReply:
    """An :class:`ErrorReply` for a decode error (or ``internal`` for anything else)."""
    if isinstance(err, ProtocolError):
        return ErrorReply(code=err.code, message=str(err), field=err.field, **context)
    return ErrorReply(code="internal", message=f"{type(err).__name__}: {err}", **context)


def as_json(msg: object) -> Any:
    """A JSON-ready copy of a message: dataclasses as dicts, arrays as nested lists, tuples as lists."""
    if hasattr(msg, "__dataclass_fields__"):
        return {f.name: as_json(getattr(msg, f.name)) for f in fields(msg)}
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    if isinstance(msg, dict):
        return {str(k): as_json(v) for k, v in msg.items()}
    if isinstance(msg, list | tuple):
        return [as_json(v) for v in msg]
    if isinstance(msg, np.generic):
        return msg.item()
    return msg
