"""The only place that converts between the library's objects and the wire messages of :mod:`client.protocol`.

The library's records and the wire messages carry the same field names (``Grasp`` and ``GraspMsg``,
``ObjectInfo`` and ``ObjectMsg``, ``SearchStats`` and ``SearchStatsMsg``, ``Gripper`` and
``GripperMsg``, ``Plan`` and ``PlanReply``), so each record is copied field by field by name; the
message declarations say how each field is written (dtype, shape, bounds) and a test checks that every
library field has its wire field.  What differs is spelt out here: a range view's noise model, the
segmented scene, and the fields only one side has.

Library -> wire: :func:`view_to_msg`, :func:`plan_to_reply` (with the surface, the hand, the frame and
the stamp).  Wire -> library: :func:`view_from_msg`, :func:`plan_from_reply`, :func:`gripper_from_msg`,
:func:`surface_from_reply`.
"""

from __future__ import annotations

import time
from dataclasses import fields
from typing import TYPE_CHECKING, Any

import numpy as np

from client.protocol import (
    GraspMsg,
    GripperMsg,
    ObjectMsg,
    PlanReply,
    SceneMeshMsg,
    SearchStatsMsg,
    ViewMsg,
)
from client.rotations import quaternion_xyzw
from graspsearch.gripper import Gripper
from graspsearch.rangeview import NoiseModel, RangeView
from graspsearch.result import Grasp, ObjectInfo, Plan, SearchStats

if TYPE_CHECKING:  # only named in annotations: importing it would load segmentation and merging
    from graspsearch.segment import Segmentation

__all__ = [
    "view_from_msg",
    "view_to_msg",
    "plan_to_reply",
    "plan_from_reply",
    "scene_to_msg",
    "surface_to_msg",
    "surface_from_reply",
    "gripper_to_msg",
    "gripper_from_msg",
    "RECORD_PAIRS",
]

#: (library record, wire message) pairs copied field by field by name
RECORD_PAIRS: tuple[tuple[type, type], ...] = (
    (Grasp, GraspMsg),
    (ObjectInfo, ObjectMsg),
    (SearchStats, SearchStatsMsg),
    (Gripper, GripperMsg),
)


def _copy(src: Any, cls: type, **given: Any) -> Any:
    """A ``cls`` with every field ``src`` has under the same name (``given`` fields as given)."""
    kw = {f.name: getattr(src, f.name) for f in fields(cls) if f.name not in given and hasattr(src, f.name)}
    return cls(**kw, **given)


# -- views ------------------------------------------------------------------------------------------------
def view_from_msg(msg: ViewMsg, *, trusted: bool = False) -> RangeView:
    """A validated :class:`RangeView`; raises ``ValueError`` naming the field the library refuses.

    ``trusted``: the message was decoded by :func:`client.protocol.decode` (which checks every field the
    library checks), so the view is built without validating again.
    """
    noise = NoiseModel(msg.noise_sigma0, msg.noise_k)
    if trusted:
        depth = np.asarray(msg.depth, dtype=np.float32)
        pose = np.array(msg.world_M_sensor, dtype=np.float64)
        depth.flags.writeable = False
        pose.flags.writeable = False
        return RangeView(
            depth, float(msg.fx), float(msg.fy), float(msg.cx), float(msg.cy), pose, msg.sensor_id,
            int(msg.seq), float(msg.stamp), noise,
        )  # fmt: skip
    return RangeView.create(
        msg.depth, msg.fx, msg.fy, msg.cx, msg.cy, msg.world_M_sensor, msg.sensor_id, msg.seq, msg.stamp,
        noise,
    )  # fmt: skip


def view_to_msg(view: RangeView, *, session: str = "") -> ViewMsg:
    """The wire message of a range view (every field), from publisher session ``session``."""
    return _copy(view, ViewMsg, noise_sigma0=view.noise.sigma0, noise_k=view.noise.k, session=session)


# -- the hand ---------------------------------------------------------------------------------------------
def gripper_to_msg(g: Gripper) -> GripperMsg:
    return _copy(g, GripperMsg, palm_size=tuple(float(x) for x in g.palm_size))


def gripper_from_msg(msg: GripperMsg) -> Gripper:
    """The library's :class:`Gripper` (validated by its constructor: ``ValueError`` naming the field)."""
    return _copy(msg, Gripper)


# -- surfaces ---------------------------------------------------------------------------------------------
def scene_to_msg(seg: Segmentation) -> SceneMeshMsg:
    """The wire message of a segmented scene: its merged mesh (vertices as float32, faces as int32) and
    per-vertex labels."""
    return surface_to_msg(seg.scene.vertices, seg.scene.faces, seg.labels)


def surface_to_msg(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray | None = None) -> SceneMeshMsg:
    """A surface as a scene mesh message: ``vertices`` (n, 3) metres, world frame, ``faces`` (m, 3)
    indices, ``labels`` (n,) per-vertex object ids (None: every vertex unassigned, -1)."""
    n = len(vertices)
    lab = np.full(n, -1, np.int32) if labels is None else np.asarray(labels)
    return SceneMeshMsg(
        vertices=np.asarray(vertices, dtype=np.float32),
        faces=np.asarray(faces, dtype=np.int32),
        labels=lab.astype(np.int32),
    )


def surface_from_reply(reply: PlanReply) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The surface a reply carries: vertices (n, 3) float64 metres, faces (m, 3) int64, labels (n,)
    int32; None when it carries none."""
    m = reply.scene_mesh
    if m is None:
        return None
    return m.vertices.astype(np.float64), m.faces.astype(np.int64), m.labels.astype(np.int32)


# -- plans ------------------------------------------------------------------------------------------------
def plan_to_reply(
    plan: Plan,
    scene: str,
    *,
    segmentation: Segmentation | None = None,
    surface: SceneMeshMsg | None = None,
    gripper: Gripper | None = None,
    frame_id: str = "world",
    stamp: float | None = None,
    meta: dict[str, Any] | None = None,
    **service_fields: Any,
) -> PlanReply:
    """The plan reply of a library plan.

    ``segmentation``: the segmented scene the plan was made on, sent as ``scene_mesh`` (or ``surface``,
    a scene mesh message already made: a part's surface); ``gripper``: the hand the grasps are for;
    ``frame_id``: the frame of every pose and point (the service's world frame); ``stamp``: when the
    plan was made, seconds since the Unix epoch (default: now); ``meta``: a saved plan's metadata;
    ``service_fields`` fill the fields the service adds (revision, views, cached, instance, request_id,
    service_ms).
    """
    if segmentation is not None:
        surface = scene_to_msg(segmentation)
    return PlanReply(
        scene=scene,
        status=plan.status,
        grasps=_grasps_to_msgs(plan.grasps),
        objects=tuple(_copy(o, ObjectMsg) for o in plan.objects),
        target=None if plan.target is None else int(plan.target),
        rejected=dict(plan.rejected),
        reason=plan.reason,
        search=_copy(plan.search, SearchStatsMsg),
        timings_ms=dict(plan.timings_ms),
        scene_mesh=surface,
        frame_id=frame_id,
        stamp=time.time() if stamp is None else float(stamp),
        gripper=None if gripper is None else gripper_to_msg(gripper),
        meta=dict(meta or {}),
        **service_fields,
    )


def _grasps_to_msgs(grasps: tuple[Grasp, ...]) -> tuple[GraspMsg, ...]:
    """The grasps' messages, the quaternions of all their poses computed in one batch."""
    if not grasps:
        return ()
    poses = np.stack([np.asarray(g.pose, dtype=np.float64) for g in grasps])  # (k, 4, 4)
    quats = quaternion_xyzw(poses[:, :3, :3])
    return tuple(
        _copy(g, GraspMsg, position=p[:3, 3].copy(), quaternion_xyzw=q)
        for g, p, q in zip(grasps, poses, quats, strict=True)
    )


def plan_from_reply(reply: PlanReply) -> Plan:
    """The library's :class:`Plan` of a plan reply (a saved plan, or one from the service)."""
    return _copy(
        reply,
        Plan,
        grasps=tuple(_copy(g, Grasp) for g in reply.grasps),
        objects=tuple(_copy(o, ObjectInfo) for o in reply.objects),
        search=_copy(reply.search, SearchStats),
        rejected=dict(reply.rejected),
        timings_ms=dict(reply.timings_ms),
    )
