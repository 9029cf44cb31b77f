"""The only place that converts between the library's objects and the wire messages of :mod:`client.protocol`.

Views: :class:`client.protocol.ViewMsg` <-> :class:`graspsearch.rangeview.RangeView`.
Plans: :class:`graspsearch.result.Plan` -> :class:`client.protocol.PlanReply`, field by field; the segmented
scene (:class:`graspsearch.segment.Segmentation`) -> :class:`client.protocol.SceneMeshMsg` when asked for.
"""

from __future__ import annotations

import numpy as np

from client.protocol import GraspMsg, ObjectMsg, PlanReply, SceneMeshMsg, SearchStatsMsg, ViewMsg
from graspsearch.rangeview import NoiseModel, RangeView
from graspsearch.result import Grasp, ObjectInfo, Plan, SearchStats
from graspsearch.segment import Segmentation

__all__ = ["view_from_msg", "view_to_msg", "grasp_to_msg", "object_to_msg", "scene_to_msg", "plan_to_reply"]


def view_from_msg(msg: ViewMsg, *, trusted: bool = False) -> RangeView:
    """A validated :class:`RangeView`; raises ``ValueError`` naming the field the library refuses.

    ``trusted``: the message was decoded by :func:`client.protocol.decode` (which checks every field the
    library checks), so the view is built without validating again.
    """
    if trusted:
        depth = np.asarray(msg.depth, dtype=np.float32)
        pose = np.array(msg.world_M_sensor, dtype=np.float64)
        depth.flags.writeable = False
        pose.flags.writeable = False
        return RangeView(
            depth=depth,
            fx=float(msg.fx),
            fy=float(msg.fy),
            cx=float(msg.cx),
            cy=float(msg.cy),
            world_M_sensor=pose,
            sensor_id=msg.sensor_id,
            seq=int(msg.seq),
            stamp=float(msg.stamp),
            noise=NoiseModel(msg.noise_sigma0, msg.noise_k),
        )
    return RangeView.create(
        msg.depth,
        msg.fx,
        msg.fy,
        msg.cx,
        msg.cy,
        msg.world_M_sensor,
        msg.sensor_id,
        msg.seq,
        msg.stamp,
        NoiseModel(msg.noise_sigma0, msg.noise_k),
    )


def view_to_msg(view: RangeView) -> ViewMsg:
    """The wire message of a range view (every field)."""
    return ViewMsg(
        sensor_id=view.sensor_id,
        depth=np.asarray(view.depth, dtype=np.float32),
        fx=view.fx,
        fy=view.fy,
        cx=view.cx,
        cy=view.cy,
        world_M_sensor=np.asarray(view.world_M_sensor, dtype=np.float64),
        seq=view.seq,
        stamp=view.stamp,
        noise_sigma0=view.noise.sigma0,
        noise_k=view.noise.k,
    )


def grasp_to_msg(g: Grasp) -> GraspMsg:
    return GraspMsg(
        object_id=int(g.object_id),
        vertices=np.asarray(g.vertices, dtype=np.int64),
        contacts=np.asarray(g.contacts, dtype=np.float64),
        normals=np.asarray(g.normals, dtype=np.float64),
        quality=float(g.quality),
        features={k: float(v) for k, v in g.features.items()},
        primary={k: float(v) for k, v in g.primary.items()},
        pose=np.asarray(g.pose, dtype=np.float64),
        pregrasp=np.asarray(g.pregrasp, dtype=np.float64),
        width=float(g.width),
        joints=np.asarray(g.joints, dtype=np.float64).reshape(-1),
        pregrasp_joints=np.asarray(g.pregrasp_joints, dtype=np.float64).reshape(-1),
    )


def object_to_msg(o: ObjectInfo) -> ObjectMsg:
    return ObjectMsg(
        id=int(o.id),
        rank=int(o.rank),
        n_vertices=int(o.n_vertices),
        centroid=np.asarray(o.centroid, dtype=np.float64),
        cog=np.asarray(o.cog, dtype=np.float64),
        bbox_min=np.asarray(o.bbox_min, dtype=np.float64),
        bbox_max=np.asarray(o.bbox_max, dtype=np.float64),
        top_z=float(o.top_z),
        supported_by=tuple(int(x) for x in o.supported_by),
        supports=tuple(int(x) for x in o.supports),
    )


def stats_to_msg(s: SearchStats) -> SearchStatsMsg:
    return SearchStatsMsg(
        n_iter=int(s.n_iter),
        n_down=int(s.n_down),
        n_pairs=int(s.n_pairs),
        pairs_fraction=float(s.pairs_fraction),
        n_optima=int(s.n_optima),
        q_best=float(s.q_best),
        ms=float(s.ms),
    )


def scene_to_msg(seg: Segmentation) -> SceneMeshMsg:
    """The wire message of a segmented scene: its merged mesh (vertices as float32, faces as int32) and
    per-vertex labels."""
    return SceneMeshMsg(
        vertices=np.asarray(seg.scene.vertices, dtype=np.float32),
        faces=np.asarray(seg.scene.faces, dtype=np.int32),
        labels=np.asarray(seg.labels, dtype=np.int32),
    )


def plan_to_reply(
    plan: Plan, scene: str, *, segmentation: Segmentation | None = None, **service_fields
) -> PlanReply:
    """The plan reply of a library plan, with the scene mesh when ``segmentation`` is given (what the plan
    was made on); ``service_fields`` fill the fields the service adds (revision, views, cached, instance,
    request_id, service_ms)."""
    return PlanReply(
        scene=scene,
        status=plan.status,
        grasps=tuple(grasp_to_msg(g) for g in plan.grasps),
        objects=tuple(object_to_msg(o) for o in plan.objects),
        target=None if plan.target is None else int(plan.target),
        rejected={k: int(v) for k, v in plan.rejected.items()},
        reason=plan.reason,
        search=stats_to_msg(plan.search),
        timings_ms={k: float(v) for k, v in plan.timings_ms.items()},
        scene_mesh=None if segmentation is None else scene_to_msg(segmentation),
        **service_fields,
    )
