"""Saved plan files: a plan reply message (:class:`client.protocol.PlanReply`) in a file.

A ``.msgpack`` file holds exactly the message's wire bytes (:func:`client.protocol.encode`), a ``.json``
file its JSON form (:func:`client.protocol.as_json`, arrays as nested lists); both are read back by the
protocol's one validating decoder, so a plan saved by a command, one received from the service and one a
controller reads are the same thing.  A file made to be drawn again carries the surface the plan was made
on (``scene_mesh``: the merged scene with its segment labels, or the part), the hand (``gripper``) and
where it came from (``meta``: the command, its input files, units, notes).

Files of the earlier document format (``{"format": "graspsearch-plan", "version": 1, ...}``) are still
read: they become the same message.
"""

from __future__ import annotations

import json
import re
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from .errors import ProtocolError
from .protocol import (
    MAX_MESSAGE_BYTES,
    PROTOCOL_VERSION,
    PlanReply,
    SceneMeshMsg,
    as_json,
    decode,
    encode,
    from_json,
)

__all__ = ["SUFFIXES", "check_plan_path", "save_plan", "load_plan", "plan_json", "scene_name"]

#: The suffixes of plan files, each naming its encoding.
SUFFIXES: tuple[str, ...] = (".json", ".msgpack")
#: Largest plan file read, bytes (a plan with a merged scene of a few 100 000 vertices is 10-40 MB).
MAX_FILE_BYTES: int = 1 << 30


def check_plan_path(path: str | Path) -> Path:
    """``path`` as a Path if it ends in one of :data:`SUFFIXES`; ``ValueError`` otherwise."""
    p = Path(path)
    if p.suffix.lower() not in SUFFIXES:
        raise ValueError(f"{p}: a plan file must end in .json or .msgpack, got {p.suffix!r}")
    return p


def save_plan(path: str | Path, reply: PlanReply) -> Path:
    """Write ``reply`` to ``path``: its wire bytes (``.msgpack``) or its JSON form (``.json``)."""
    p = check_plan_path(path)
    if p.suffix.lower() == ".msgpack":
        p.write_bytes(encode(reply))
    else:
        p.write_text(json.dumps(as_json(reply), separators=(",", ":")) + "\n")
    return p


def load_plan(path: str | Path) -> PlanReply:
    """Read a plan file; ``ValueError`` naming the file and, for a bad field, its dotted path."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"plan file not found: {str(p)!r}")
    check_plan_path(p)
    if p.stat().st_size > MAX_FILE_BYTES:
        raise ValueError(f"{p}: plan file is larger than {MAX_FILE_BYTES >> 20} MB")
    data = p.read_bytes()
    js = p.suffix.lower() == ".json"
    try:
        tree = json.loads(data) if js else None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{p}: not a JSON plan file ({e})") from None
    try:
        if not js:
            try:
                return decode(data, expect=PlanReply, max_bytes=max(MAX_MESSAGE_BYTES, len(data)))
            except ProtocolError as e:
                tree = msgpack.unpackb(data, raw=False, strict_map_key=True) if e.field == "v" else None
                if not _is_document_v1(tree):
                    raise
        if _is_document_v1(tree):
            return _reply_of_document_v1(tree, js)
        return from_json(tree, expect=PlanReply)
    except ProtocolError as e:
        raise ValueError(f"{p}: {e}") from None


# -- the earlier document format --------------------------------------------------------------------------
def _is_document_v1(tree: Any) -> bool:
    return isinstance(tree, dict) and tree.get("format") == "graspsearch-plan" and tree.get("version") == 1


#: the plan reply fields the earlier format kept in ``meta``
_REPLY_FIELDS_IN_META = ("scene", "revision", "views", "instance", "cached", "service_ms")


def _reply_of_document_v1(doc: dict, js: bool) -> PlanReply:
    """The plan reply of an earlier saved document: its plan fields carry the reply's names already,
    arrays as nested lists (JSON) or as ``{"__nd__", dtype, shape, data}`` maps (msgpack: the wire's
    array maps with one more key, read as wire arrays)."""
    plan, meta = doc.get("plan"), doc.get("meta") or {}
    if not isinstance(plan, dict) or not isinstance(meta, dict):
        raise ProtocolError("bad_message", "plan and meta must be maps", "plan")
    tree = {"v": list(PROTOCOL_VERSION), "t": PlanReply.TYPE, **plan, "gripper": doc.get("gripper")}
    tree.update({k: meta[k] for k in _REPLY_FIELDS_IN_META if k in meta})
    tree.setdefault("scene", "saved")
    tree["meta"] = {k: v for k, v in meta.items() if k not in _REPLY_FIELDS_IN_META}
    scene = doc.get("scene")
    if isinstance(scene, dict):
        mesh = {k: _old_array(scene.get(k), js, k) for k in ("vertices", "faces", "labels")}
        if mesh["labels"] is None and mesh["vertices"] is not None:
            mesh["labels"] = np.full(len(mesh["vertices"]), -1, np.int32)  # unassigned
        tree["scene_mesh"] = {
            k: None if a is None else (spec.to_json(a) if js else spec.encode(a))
            for (k, a), spec in zip(mesh.items(), _SCENE_ARRAYS, strict=True)
        }
    if js:
        return from_json(tree, expect=PlanReply)
    return decode(msgpack.packb(tree, use_bin_type=True), expect=PlanReply, max_bytes=MAX_FILE_BYTES)


#: the wire specs of the scene mesh's arrays, in the order vertices, faces, labels
_SCENE_ARRAYS = tuple(f.metadata["wire"] for f in fields(SceneMeshMsg))


def _old_array(x: Any, js: bool, name: str) -> np.ndarray | None:
    if x is None:
        return None
    try:
        if js:
            return np.asarray(x, dtype=np.float64)
        a = np.frombuffer(x["data"], dtype=np.dtype(x["dtype"])).reshape(x["shape"])
        return a.astype(np.float64) if a.dtype.kind == "f" else a.astype(np.int64)
    except (KeyError, TypeError, ValueError) as e:
        raise ProtocolError("invalid_field", f"scene.{name} is not an array: {e}", f"scene.{name}") from None


def plan_json(reply: PlanReply, **extra: Any) -> dict:
    """The JSON form of a plan reply without its scene mesh (megabytes of numbers), then the ``extra``
    keys of the command that prints it (vertex counts, input files)."""
    d = as_json(replace(reply, scene_mesh=None))
    d.update(extra)
    return d


def scene_name(text: str) -> str:
    """A scene name (``[A-Za-z0-9_.-]``, 1-128 characters) made of ``text``: a part file's stem, say;
    other characters become ``_``."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", text)[:128] or "part"
