"""Saved plan files, ``.json`` or ``.msgpack``, chosen by the file's extension.

The document is :func:`graspsearch.planio.saved_to_dict`'s tree. JSON is written by the library
(:mod:`graspsearch.planio`); msgpack is written here, because the library knows nothing of msgpack: array
leaves become ``{"__nd__": True, "dtype", "shape", "data"}`` with little-endian raw bytes (the wire
protocol's convention for arrays; integer arrays as int32 when they fit), every other leaf as it is.
A plan reply on the wire carries the scene surface only when the request asked for it
(``PlanRequest.with_scene``), and a saved plan also holds the gripper and free metadata, so a saved plan
is its own document rather than a wire message.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graspsearch import planio
from graspsearch.planio import SavedPlan

__all__ = ["save_plan", "load_plan", "saved_from_reply", "SUFFIXES"]

SUFFIXES = (".json", ".msgpack")
_DTYPES = {"<f8", "<f4", "<i8", "<i4", "|u1", "<u2", "<u4"}
_MAX_BYTES = 1 << 30


def _pack_tree(x):
    if isinstance(x, np.ndarray):
        a = np.ascontiguousarray(x)
        if a.dtype.kind in "iu" and a.size and -(2**31) <= a.min() and a.max() < 2**31:
            a = a.astype(np.int32)  # face indices and labels: half the bytes
        a = a.astype(a.dtype.newbyteorder("<"), copy=False)
        return {"__nd__": True, "dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}
    if isinstance(x, dict):
        return {k: _pack_tree(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_pack_tree(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def _unpack_tree(x, where: str):
    if isinstance(x, dict):
        if x.get("__nd__") is True:
            dtype, shape, data = x.get("dtype"), x.get("shape"), x.get("data")
            if dtype not in _DTYPES:
                raise ValueError(f"{where}: array of unsupported dtype {dtype!r}")
            if not isinstance(shape, list) or not all(isinstance(s, int) and s >= 0 for s in shape):
                raise ValueError(f"{where}: array shape must be a list of integers >= 0, got {shape!r}")
            if not isinstance(data, bytes) or len(data) != int(np.prod(shape)) * np.dtype(dtype).itemsize:
                raise ValueError(f"{where}: array data does not match its shape {shape} and dtype {dtype}")
            return np.frombuffer(data, dtype=dtype).reshape(shape)
        return {k: _unpack_tree(v, where) for k, v in x.items()}
    if isinstance(x, list):
        return [_unpack_tree(v, where) for v in x]
    return x


def save_plan(path: str | Path, saved: SavedPlan) -> Path:
    """Write ``saved`` to ``path`` as JSON or msgpack by its extension; returns the path."""
    import msgpack

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".json":
        return planio.write_json(p, saved)
    if suffix == ".msgpack":
        p.write_bytes(msgpack.packb(_pack_tree(planio.saved_to_dict(saved)), use_bin_type=True))
        return p
    raise ValueError(f"{p}: a plan file must end in .json or .msgpack, got {p.suffix!r}")


def load_plan(path: str | Path) -> SavedPlan:
    """Read a saved plan (``.json`` or ``.msgpack``); ``ValueError`` naming the file and the problem."""
    import msgpack

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"plan file not found: {str(p)!r}")
    suffix = p.suffix.lower()
    if suffix == ".json":
        return planio.read_json(p)
    if suffix != ".msgpack":
        raise ValueError(f"{p}: a plan file must end in .json or .msgpack, got {p.suffix!r}")
    if p.stat().st_size > _MAX_BYTES:
        raise ValueError(f"{p}: plan file is larger than {_MAX_BYTES >> 20} MB")
    try:
        tree = msgpack.unpackb(p.read_bytes(), raw=False, strict_map_key=True)
    except (msgpack.ExtraData, msgpack.FormatError, msgpack.StackError, ValueError, TypeError) as e:
        raise ValueError(f"{p}: not a msgpack plan file ({type(e).__name__}: {e})") from None
    return planio.saved_from_dict(_unpack_tree(tree, str(p)), str(p))


def saved_from_reply(
    reply, *, vertices=None, faces=None, labels=None, gripper=None, meta: dict | None = None
) -> SavedPlan:
    """A :class:`SavedPlan` of a service's plan reply (:class:`client.protocol.PlanReply`).

    The reply's plan fields have the saved document's names, so its JSON form is read as the document's
    ``plan`` (validated the same way). The surface is the reply's ``scene_mesh`` (asked for with
    ``with_scene``) unless ``vertices`` (n, 3) float64, ``faces`` (m, 3) int64 and ``labels`` (n,) int32
    are given; with neither the file holds the plan alone. The service's fields (scene, revision, views,
    instance, cached) go into ``meta``.
    """
    from dataclasses import replace

    from client.protocol import as_json

    mesh = getattr(reply, "scene_mesh", None)
    if mesh is not None and vertices is None and faces is None:
        vertices, faces = mesh.vertices.astype(np.float64), mesh.faces.astype(np.int64)
        labels = mesh.labels if labels is None else labels
    d = as_json(replace(reply, scene_mesh=None) if mesh is not None else reply)
    plan = planio.plan_from_dict(d, "plan reply")
    m = {k: d[k] for k in ("scene", "revision", "views", "instance", "cached", "service_ms") if k in d}
    m.update(meta or {})
    return SavedPlan(plan=plan, vertices=vertices, faces=faces, labels=labels, gripper=gripper, meta=m)


# -- what the commands print ----------------------------------------------------------------------------


def grasp_json(g) -> dict:
    """One grasp as a JSON object: ``quality, contacts, pose, width`` and every other field."""
    return {
        "object_id": int(g.object_id),
        "quality": float(g.quality),
        "contacts": np.asarray(g.contacts).tolist(),
        "pose": np.asarray(g.pose).tolist(),
        "width": float(g.width),
        "normals": np.asarray(g.normals).tolist(),
        "vertices": np.asarray(g.vertices).tolist(),
        "features": {k: float(v) for k, v in g.features.items()},
        "primary": {k: float(v) for k, v in g.primary.items()},
        "pregrasp": np.asarray(g.pregrasp).tolist(),
        "joints": np.asarray(g.joints).tolist(),
        "pregrasp_joints": np.asarray(g.pregrasp_joints).tolist(),
    }


def plan_json(plan, **extra) -> dict:
    """A plan as the commands' JSON object: ``status, grasps, timings_ms``, the reasons, then ``extra``."""
    d = {
        "status": plan.status,
        "grasps": [grasp_json(g) for g in plan.grasps],
        "target": plan.target,
        "objects": len(plan.objects),
        "reason": plan.reason,
        "rejected": {k: int(v) for k, v in plan.rejected.items()},
        "search": {"n_iter": int(plan.search.n_iter), "n_pairs": int(plan.search.n_pairs)},
        "timings_ms": {k: round(float(v), 3) for k, v in plan.timings_ms.items()},
    }
    d.update(extra)
    return d


def format_plan(plan, *, unit: str = "mm", scale: float = 1000.0) -> str:
    """A plan as text: a block per grasp (quality and its features, contacts, width, pose) or the reasons."""
    lines = []
    if plan.status != "ok":
        lines.append(f"not graspable: {plan.reason}" if plan.status == "not_graspable" else plan.reason)
        rej = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in plan.rejected.items() if v)
        if rej:
            lines.append(f"  refused optima: {rej}")
    for r, g in enumerate(plan.grasps):
        feats = " ".join(f"{k}={v:.3f}" for k, v in g.features.items())
        lines.append(f"grasp {r + 1}: quality {g.quality:.4f}  width {g.width * scale:.1f} {unit}  ({feats})")
        for i, c in enumerate(np.asarray(g.contacts)):
            lines.append(f"  contact {i + 1}: " + " ".join(f"{x * scale:9.2f}" for x in c) + f" {unit}")
        pose = np.asarray(g.pose)
        pos = " ".join(f"{x * scale:.2f}" for x in pose[:3, 3])
        approach = " ".join(f"{x:+.3f}" for x in pose[:3, 2])
        closing = " ".join(f"{x:+.3f}" for x in pose[:3, 1])
        lines.append(f"  pose: position {pos} {unit}, approach {approach}, closing {closing}")
    t = plan.timings_ms
    lines.append("timings: " + ", ".join(f"{k} {v:.1f} ms" for k, v in t.items() if v))
    return "\n".join(lines)
