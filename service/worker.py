"""The worker-process side of the service: pure functions over plain values and bytes.

A worker process is spawned (never forked) and initialised once by :func:`init_worker`, which caps the
numeric libraries' threads BEFORE numpy or Open3D is imported, then builds the library's ``Planner`` from
plain configuration (a dict of :class:`service.config.ServiceConfig` fields: paths, names, numbers).
:func:`plan_job` decodes the wire views, runs the pipeline and returns a plain tuple:

- ``("ok", body, ms, job_ms, complete)``: ``body`` the plan reply's field dict
  (:meth:`client.protocol.PlanReply.body`), ``ms`` the library's wall time and ``job_ms`` the whole
  job's (decoding included), milliseconds; ``complete`` false when the time budget left free objects
  untried (the service does not cache such a plan);
- ``("error", code, message, field)``: a stable error code of :data:`client.errors.ERROR_CODES`.

This module imports only the standard library at import time: the heavy imports happen in the worker.
"""

from __future__ import annotations

import os
import time
from typing import Any

__all__ = ["THREAD_ENV", "init_worker", "warm", "plan_job", "view_ref"]

#: Environment that caps every numeric library to one thread (set before they are imported).
THREAD_ENV: dict[str, str] = {
    "OMP_NUM_THREADS": "1",
    "OMP_WAIT_POLICY": "PASSIVE",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}

_STAGES = ("quality", "tabu", "constraints", "collision", "ik", "resample", "merge", "segment")
_state: dict[str, Any] = {}


def _watch_parent(parent: int, period_s: float = 0.5) -> None:
    """Exit this worker once its service process is gone (SIGKILL leaves workers orphaned otherwise:
    they would hold the shared resource tracker open, which then never unlinks the dead service's
    shared-memory blocks)."""
    while True:
        time.sleep(period_s)
        if os.getppid() != parent:
            os._exit(0)


def init_worker(config: dict[str, Any]) -> None:
    """Initialiser of each worker process: cap threads, import the library, build the planner."""
    import threading

    os.environ.update(THREAD_ENV)
    threading.Thread(target=_watch_parent, args=(os.getppid(),), name="watch-parent", daemon=True).start()
    _state.clear()
    _state["config"] = dict(config)
    _state["planners"] = {}
    _state["base"] = _build_planner({}, {})
    # import every stage and the wire code now, so the first plan does not pay for it
    import graspsearch.collision  # noqa: F401
    import graspsearch.merge  # noqa: F401
    import graspsearch.segment  # noqa: F401
    import service.convert  # noqa: F401


def _stage_params(stage: str, overrides: dict[str, Any]):
    from dataclasses import fields

    from graspsearch import collision, constraints, features, kinematics, merge, pipeline, search, segment

    cls = {
        "quality": features.QualityParams,
        "tabu": search.TabuParams,
        "constraints": constraints.ConstraintParams,
        "collision": collision.CollisionParams,
        "ik": kinematics.IKParams,
        "resample": pipeline.ResampleParams,
        "merge": merge.MergeParams,
        "segment": segment.SegmentParams,
    }[stage]
    known = {f.name: f for f in fields(cls)}
    kw = {}
    for name, v in overrides.items():
        if name not in known:
            raise ValueError(f"{stage}.{name} is not a parameter (known: {sorted(known)})")
        default = getattr(cls(), name)
        kw[name] = (
            int(v)
            if isinstance(default, int) and not isinstance(default, bool) and float(v).is_integer()
            else v
        )
    return cls(**kw)


def _build_planner(gripper_over: dict[str, float], constraint_over: dict[str, float]):
    from dataclasses import replace

    from graspsearch.gripper import load_gripper
    from graspsearch.pipeline import Planner

    cfg = _state["config"]
    stages = {k: dict(v) for k, v in (cfg.get("planner") or {}).items()}
    unknown = sorted(set(stages) - set(_STAGES))
    if unknown:
        raise ValueError(f"planner has unknown stages {unknown} (known: {list(_STAGES)})")
    if constraint_over:
        stages["constraints"] = {**stages.get("constraints", {}), **constraint_over}
    gripper = load_gripper(cfg.get("gripper"))
    if gripper_over:
        from dataclasses import fields

        known = {f.name for f in fields(gripper)} - {"name", "palm_size"}
        bad = sorted(set(gripper_over) - known)
        if bad:
            raise ValueError(f"gripper.{bad[0]} is not a gripper parameter (known: {sorted(known)})")
        gripper = replace(gripper, **gripper_over)
    base = cfg.get("world_M_base")
    import numpy as np

    return Planner(
        gripper,
        cfg.get("urdf"),
        cfg.get("tool_frame", "tool0"),
        None if base is None else np.asarray(base, dtype=np.float64),
        arm=bool(cfg.get("reachability", True)),
        **{stage: _stage_params(stage, kw) for stage, kw in stages.items()},
    )


def _planner(gripper_over: dict[str, float], constraint_over: dict[str, float]):
    if not gripper_over and not constraint_over:
        return _state["base"]
    key = (tuple(sorted(gripper_over.items())), tuple(sorted(constraint_over.items())))
    cache = _state["planners"]
    if key not in cache:
        if len(cache) >= 8:
            cache.pop(next(iter(cache)))
        cache[key] = _build_planner(gripper_over, constraint_over)
    return cache[key]


def view_ref(block: str, msg) -> tuple:
    """What a job carries for one view whose depth image is in the shared-memory block ``block``:
    ``("shm", block, shape, fields)`` with the view's other fields as plain values (already validated)."""
    fields = {
        "sensor_id": msg.sensor_id,
        "fx": msg.fx,
        "fy": msg.fy,
        "cx": msg.cx,
        "cy": msg.cy,
        "world_M_sensor": msg.world_M_sensor.tolist(),
        "seq": msg.seq,
        "stamp": msg.stamp,
        "noise_sigma0": msg.noise_sigma0,
        "noise_k": msg.noise_k,
    }
    return ("shm", block, tuple(msg.depth.shape), fields)


def _load_view(ref: tuple):
    """A library range view from a job's view reference (shared memory, or the wire bytes)."""
    import numpy as np

    from client.protocol import ViewMsg, decode

    from .convert import view_from_msg

    if ref[0] == "bytes":
        return view_from_msg(decode(ref[1], expect=ViewMsg))
    cache = _state.setdefault("views", {})
    if ref[1] in cache:
        return cache[ref[1]]
    from multiprocessing import shared_memory

    _, name, shape, f = ref
    # attaching registers the name again with the resource tracker this spawned worker shares with the
    # service: a no-op (the tracker keeps a set), so the service's unlink stays the only clean-up
    block = shared_memory.SharedMemory(name=name)
    try:
        depth = np.ndarray(shape, np.float32, buffer=block.buf).copy()
    finally:
        block.close()
    msg = ViewMsg(depth=depth, **{**f, "world_M_sensor": np.asarray(f["world_M_sensor"], dtype=np.float64)})
    view = view_from_msg(msg, trusted=True)
    if len(cache) >= 24:
        cache.pop(next(iter(cache)))
    cache[name] = view
    return view


def warm(_: int = 0) -> int:
    """A no-op job: returns this worker's process id once the initialiser has run."""
    return os.getpid()


def plan_job(
    views: list[tuple],
    scene: str,
    k: int,
    target: Any,
    seed: int,
    gripper_over: dict[str, float],
    constraint_over: dict[str, float],
    with_scene: bool = False,
    budget_s: float | None = None,
) -> tuple:
    """Run the pipeline on ``views`` (references from :func:`view_ref`, or ``("bytes", wire message)``).

    ``target`` is None, an int rank or a list of 3 floats (world point, metres).  ``with_scene``: the
    reply body also carries the segmented scene the plan was made on (``scene_mesh``). ``budget_s``:
    after this many seconds no further free object is tried (:meth:`Planner.plan_scene`).
    """
    import numpy as np

    from .convert import plan_to_reply

    t_job = time.perf_counter()
    try:
        rviews = [_load_view(r) for r in views]
    except (ValueError, FileNotFoundError) as e:  # ProtocolError is a ValueError too
        return ("error", "invalid_view", f"a held view was refused by the library: {e}", "view")
    try:
        planner = _planner(gripper_over, constraint_over)
    except (ValueError, TypeError) as e:
        field = "plan_request.gripper" if "gripper" in str(e) else "plan_request.constraints"
        return ("error", "invalid_field", f"{field}: {e}", field)
    tgt = target if target is None or isinstance(target, int) else np.asarray(target, dtype=np.float64)
    t0 = time.perf_counter()
    try:
        planned = planner.plan_scene(
            rviews, k=int(k), target=tgt, rng=np.random.default_rng(seed), budget_s=budget_s
        )
    except ValueError as e:  # the library names the bad input
        field = "plan_request.target" if "target" in str(e) else "view"
        return ("error", "invalid_field" if field.endswith("target") else "invalid_view", str(e), field)
    ms = (time.perf_counter() - t0) * 1e3
    seg = planned.segmentation if with_scene else None
    body = plan_to_reply(planned.plan, scene, segmentation=seg).body()
    # a plan that left free objects untried for want of time is an answer for this request only
    from graspsearch.pipeline import UNTRIED

    complete = UNTRIED not in planned.plan.reason
    return ("ok", body, ms, (time.perf_counter() - t_job) * 1e3, complete)
