"""Saved plans: a :class:`~graspsearch.result.Plan` with what it takes to draw it again later.

A :class:`SavedPlan` holds the plan, the surface it was planned on (the merged scene's vertices and faces,
or the part's), per-vertex segment labels, the gripper and free-form metadata (source files, units,
notes). :func:`saved_to_dict` turns it into one plain tree of dicts, lists, strings, numbers and numpy
arrays (the arrays left as ``numpy.ndarray`` leaves); :func:`saved_from_dict` validates such a tree and
builds the objects back. The encodings differ only in how they write an array leaf:

- JSON (this module, :func:`write_json` / :func:`read_json`): arrays as nested lists;
- msgpack (``service/planfile.py``, outside the library, which knows nothing of msgpack): arrays as
  ``{dtype, shape, data}`` raw bytes, the wire protocol's convention.

Document layout (version 1)::

    {"format": "graspsearch-plan", "version": 1,
     "plan": {"status", "grasps": [...], "objects": [...], "target", "rejected", "reason", "search",
              "timings_ms"},
     "scene": {"vertices": (n, 3) float64, "faces": (m, 3) int64, "labels": (n,) int32} | null,
     "gripper": {...gripper fields...} | null,
     "meta": {...}}

Fields are appended with defaults, never renamed; a reader ignores keys it does not know and refuses a
newer major version with a clear error.
"""

from __future__ import annotations

import json
import math
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path

import numpy as np

from .gripper import Gripper
from .result import Grasp, ObjectInfo, Plan, SearchStats

__all__ = [
    "FORMAT",
    "VERSION",
    "SavedPlan",
    "plan_to_dict",
    "plan_from_dict",
    "saved_to_dict",
    "saved_from_dict",
    "write_json",
    "read_json",
    "to_jsonable",
]

FORMAT = "graspsearch-plan"
VERSION = 1
_INT_ARRAYS = {"vertices", "faces"}


@dataclass(frozen=True, eq=False)
class SavedPlan:
    """A plan and the scene it was made on.

    Attributes
    ----------
    plan : the plan
    vertices : (n, 3) float64, metres, world frame: the surface planned on, or ``None``
    faces : (m, 3) int64, or ``None``
    labels : (n,) int32 per vertex: object id (>= 1), 0 base plane, -1 unassigned; or ``None``
    gripper : the gripper the grasps are for (its boxes are drawn), or ``None``
    meta : free-form JSON-able metadata (source files, units, notes)
    """

    plan: Plan
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    labels: np.ndarray | None = None
    gripper: Gripper | None = None
    meta: dict = field(default_factory=dict)


def _plain(x):
    if isinstance(x, np.ndarray):
        return x
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    return x


def _record_to_dict(obj) -> dict:
    return {f.name: _plain(getattr(obj, f.name)) for f in fields(obj)}


def plan_to_dict(plan: Plan) -> dict:
    """A :class:`Plan` as a tree of dicts, lists, scalars and numpy arrays."""
    return {
        "status": plan.status,
        "grasps": [_record_to_dict(g) for g in plan.grasps],
        "objects": [_record_to_dict(o) for o in plan.objects],
        "target": None if plan.target is None else int(plan.target),
        "rejected": {k: int(v) for k, v in plan.rejected.items()},
        "reason": plan.reason,
        "search": _record_to_dict(plan.search),
        "timings_ms": {k: float(v) for k, v in plan.timings_ms.items()},
    }


def _array(d: dict, key: str, where: str, shape: tuple, dtype) -> np.ndarray:
    try:
        a = np.asarray(d[key], dtype=dtype)
    except (TypeError, ValueError):
        raise ValueError(f"{where}.{key} must be an array of numbers") from None
    if a.size == 0 and shape[0] == -1 and len(shape) == 1:
        return a.reshape(0)
    if len(shape) != a.ndim or any(s != -1 and s != n for s, n in zip(shape, a.shape, strict=True)):
        raise ValueError(f"{where}.{key} must have shape {shape} (-1: any), got {a.shape}")
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        raise ValueError(f"{where}.{key} contains non-finite values")
    return a


def _record_from_dict(cls, d, where: str, shapes: dict[str, tuple]):
    if not isinstance(d, dict):
        raise ValueError(f"{where} must be an object, got {type(d).__name__}")
    kw = {}
    for f in fields(cls):
        if f.name not in d:
            if f.default is not MISSING or f.default_factory is not MISSING:
                continue
            raise ValueError(f"{where}: missing key {f.name}")
        if f.name in shapes:
            dtype = np.int64 if f.name in _INT_ARRAYS else np.float64
            kw[f.name] = _array(d, f.name, where, shapes[f.name], dtype)
        elif f.type.startswith("tuple"):
            kw[f.name] = tuple(int(x) for x in d[f.name])
        elif f.type.startswith("dict"):
            if not isinstance(d[f.name], dict):
                raise ValueError(f"{where}.{f.name} must be an object")
            kw[f.name] = {str(k): float(v) for k, v in d[f.name].items()}
        elif f.type == "int":
            kw[f.name] = int(d[f.name])
        elif f.type == "float":
            v = float(d[f.name])
            if not math.isfinite(v):
                raise ValueError(f"{where}.{f.name} must be finite, got {v}")
            kw[f.name] = v
        else:
            kw[f.name] = d[f.name]
    try:
        return cls(**kw)
    except TypeError as e:
        raise ValueError(f"{where}: {e}") from None


_GRASP_SHAPES = {
    "vertices": (2,),
    "contacts": (2, 3),
    "normals": (2, 3),
    "pose": (4, 4),
    "pregrasp": (4, 4),
    "joints": (-1,),
    "pregrasp_joints": (-1,),
}
_OBJECT_SHAPES = {"centroid": (3,), "cog": (3,), "bbox_min": (3,), "bbox_max": (3,)}


def plan_from_dict(d: dict, where: str = "plan") -> Plan:
    """Validate a plan tree (as :func:`plan_to_dict` gives, arrays as lists or ndarrays) and build it."""
    if not isinstance(d, dict):
        raise ValueError(f"{where} must be an object, got {type(d).__name__}")
    for key in ("status", "grasps", "objects"):
        if key not in d:
            raise ValueError(f"{where}: missing key {key}")
    if d["status"] not in ("ok", "not_graspable", "no_objects"):
        raise ValueError(f"{where}.status must be ok, not_graspable or no_objects, got {d['status']!r}")
    if not isinstance(d["grasps"], list) or not isinstance(d["objects"], list):
        raise ValueError(f"{where}.grasps and {where}.objects must be lists")
    grasps = tuple(
        _record_from_dict(Grasp, g, f"{where}.grasps[{i}]", _GRASP_SHAPES) for i, g in enumerate(d["grasps"])
    )
    objects = tuple(
        _record_from_dict(ObjectInfo, o, f"{where}.objects[{i}]", _OBJECT_SHAPES)
        for i, o in enumerate(d["objects"])
    )
    target = d.get("target")
    return Plan(
        status=d["status"],
        grasps=grasps,
        objects=objects,
        target=None if target is None else int(target),
        rejected={str(k): int(v) for k, v in (d.get("rejected") or {}).items()},
        reason=str(d.get("reason", "")),
        search=_record_from_dict(SearchStats, d.get("search") or {}, f"{where}.search", {}),
        timings_ms={str(k): float(v) for k, v in (d.get("timings_ms") or {}).items()},
    )


def saved_to_dict(saved: SavedPlan) -> dict:
    """The whole document as a tree with numpy array leaves (see the module doc)."""
    scene = None
    if saved.vertices is not None and saved.faces is not None:
        scene = {
            "vertices": np.asarray(saved.vertices, dtype=np.float64),
            "faces": np.asarray(saved.faces, dtype=np.int64),
            "labels": None if saved.labels is None else np.asarray(saved.labels, dtype=np.int32),
        }
    return {
        "format": FORMAT,
        "version": VERSION,
        "plan": plan_to_dict(saved.plan),
        "scene": scene,
        "gripper": None if saved.gripper is None else saved.gripper.to_dict(),
        "meta": _plain(dict(saved.meta)),
    }


def saved_from_dict(d: dict, where: str = "plan file") -> SavedPlan:
    """Validate a document tree and build the :class:`SavedPlan`; ``ValueError`` names the bad field."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
    if d.get("format") != FORMAT:
        raise ValueError(f"{where}: not a saved plan (format is {d.get('format')!r}, expected {FORMAT!r})")
    version = d.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise ValueError(f"{where}: version must be an integer, got {version!r}")
    if version > VERSION:
        raise ValueError(f"{where}: version {version} is newer than this reader (version {VERSION})")
    if "plan" not in d:
        raise ValueError(f"{where}: missing key plan")
    plan = plan_from_dict(d["plan"], f"{where}: plan")
    v = f = lab = None
    scene = d.get("scene")
    if scene is not None:
        if not isinstance(scene, dict):
            raise ValueError(f"{where}: scene must be an object or null")
        v = _array(scene, "vertices", f"{where}: scene", (-1, 3), np.float64)
        f = _array(scene, "faces", f"{where}: scene", (-1, 3), np.int64)
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"{where}: scene.faces index vertices out of range [0, {len(v)})")
        if scene.get("labels") is not None:
            lab = _array(scene, "labels", f"{where}: scene", (len(v),), np.int64).astype(np.int32)
    gripper = None
    if d.get("gripper") is not None:
        try:
            gripper = Gripper.from_dict(d["gripper"])
        except (ValueError, TypeError) as e:
            raise ValueError(f"{where}: gripper: {e}") from None
    meta = d.get("meta") or {}
    if not isinstance(meta, dict):
        raise ValueError(f"{where}: meta must be an object")
    return SavedPlan(plan=plan, vertices=v, faces=f, labels=lab, gripper=gripper, meta=meta)


def to_jsonable(tree):
    """Replace numpy array and scalar leaves of a tree by lists and Python numbers."""
    if isinstance(tree, np.ndarray):
        return tree.tolist()
    if isinstance(tree, np.generic):
        return tree.item()
    if isinstance(tree, dict):
        return {k: to_jsonable(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return [to_jsonable(v) for v in tree]
    return tree


def write_json(path: str | Path, saved: SavedPlan) -> Path:
    """Write a saved plan as JSON (arrays as nested lists)."""
    p = Path(path)
    p.write_text(json.dumps(to_jsonable(saved_to_dict(saved)), separators=(",", ":")) + "\n")
    return p


def read_json(path: str | Path) -> SavedPlan:
    """Read a saved plan from JSON; ``ValueError`` naming the file and the problem."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"plan file not found: {str(p)!r}")
    try:
        d = json.loads(p.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{p}: not a JSON plan file ({e})") from None
    return saved_from_dict(d, str(p))
