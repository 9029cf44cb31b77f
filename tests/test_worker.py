"""The service-worker contract: typed config checked before any worker starts, bounded overrides, a pool
of the service's own processes (a start failure reported in the worker's words, a stuck worker killed and
replaced alone), overrides that share the base planner's arm model."""

from __future__ import annotations

import os
import pickle
import queue
import time
from dataclasses import fields

import pytest

from graspsearch.stages import stage_class
from service import worker
from service.config import ServiceConfig


def _config(**kw) -> ServiceConfig:
    return ServiceConfig(instance="tw", listen=("tcp/127.0.0.1:1",), **kw)


# -- functions the test pools run in their spawned workers (module level: picklable by reference) ----
def sleepy_init(config) -> None:
    if config == "refuse":
        raise ValueError("planner.tabu.max_iter must be an integer >= 1, got 0")


def sleepy_run(job):
    time.sleep(job.budget_s)
    return worker.JobFailed(job.job_id, "internal", f"slept {job.budget_s} s in {os.getpid()}")


def test_a_bad_planner_setting_is_refused_before_any_worker_starts_naming_its_field():
    with pytest.raises(ValueError, match=r"planner\.tabu\.max_iter"):
        worker.build_config(_config(planner={"tabu": {"max_iter": 0}}))
    with pytest.raises(ValueError, match=r"planner\.tabu\.nope is not a parameter"):
        worker.build_config(_config(planner={"tabu": {"nope": 1}}))
    with pytest.raises(ValueError, match=r"planner\.wings is not a stage"):
        worker.build_config(_config(planner={"wings": {}}))
    with pytest.raises(ValueError, match="tool_frame='no_such_frame'"):
        worker.build_config(_config(tool_frame="no_such_frame"))
    with pytest.raises(ValueError, match="gripper"):
        worker.build_config(_config(gripper="/no/such/gripper.json"))


def test_the_worker_config_is_typed_and_picklable():
    from graspsearch.gripper import Gripper
    from graspsearch.pipeline import PlannerConfig
    from graspsearch.search import TabuParams

    wc = worker.build_config(_config(planner={"tabu": {"max_iter": 300}}, frame_id="cell"))
    assert isinstance(wc.planner, PlannerConfig) and isinstance(wc.planner.gripper, Gripper)
    assert dict(wc.stages) == {"tabu": TabuParams(max_iter=300)} and wc.frame_id == "cell"
    assert pickle.loads(pickle.dumps(wc)) == wc


def test_every_override_is_bounded_and_refused_by_its_field_name():
    wc = worker.build_config(_config())
    ok_g, ok_c = worker.check_overrides(wc, {"clearance": 0.004}, {"n_fan": 32.0, "q_min": 0.3})
    assert ok_g == (("clearance", 0.004),) and ok_c == (("n_fan", 32), ("q_min", 0.3))
    assert isinstance(ok_c[0][1], int)
    refused = [
        ({}, {"n_fan": 8000}, "plan_request.constraints.n_fan"),
        ({}, {"n_fan": 2.5}, "plan_request.constraints.n_fan"),
        ({}, {"max_iter": 10**6}, "plan_request.constraints.max_iter"),
        ({}, {"link_radius": float("inf")}, "plan_request.constraints.link_radius"),
        ({}, {"check_links": 0.5}, "plan_request.constraints.check_links"),
        ({}, {"segments": 1.0}, "plan_request.constraints.segments"),
        ({"max_opening": 5.0}, {}, "plan_request.gripper.max_opening"),
        ({"finger_length": 0.05}, {}, "plan_request.gripper.finger_length"),  # would move the tool frame
        ({"min_opening": 0.09}, {}, "plan_request.gripper.min_opening"),  # above max_opening (cross check)
    ]
    for g, c, name in refused:
        with pytest.raises(worker.OverrideError, match=name.replace(".", r"\.")) as ei:
            worker.check_overrides(wc, g, c)
        assert ei.value.field == name
    # every bounded name is a field of the stage it sets (or of the gripper)
    from graspsearch.gripper import Gripper

    gripper_fields = {f.name for f in fields(Gripper)}
    assert set(worker.OVERRIDES["gripper"]) <= gripper_fields
    for name, b in worker.OVERRIDES["constraints"].items():
        assert name in {f.name for f in fields(stage_class(b.stage))}, name


def test_overrides_share_the_base_planners_arm_model_and_are_cached_with_a_bound():
    wc = worker.build_config(_config())
    state = worker._WorkerState(wc)
    g, c = worker.check_overrides(wc, {"clearance": 0.004}, {"n_fan": 8})
    p = state.planner(g, c)
    assert p is not state.base and p.arm is state.base.arm  # the same pinocchio model and data
    assert p.gripper.clearance == 0.004 and p.constraint_params.n_fan == 8
    assert state.planner(g, c) is p
    for i in range(worker.OVERRIDE_CACHE + 3):
        state.planner((), (("n_fan", i + 1),))
    assert len(state.planners) == worker.OVERRIDE_CACHE and (g, c) not in state.planners


def _pool(n, config, events):
    return worker.WorkerPool(n, config, lambda *e: events.put(e), init=sleepy_init, run=sleepy_run)


def test_a_worker_that_cannot_start_is_reported_in_its_own_words():
    events: queue.Queue = queue.Queue()
    pool = _pool(1, "refuse", events)
    with pytest.raises(worker.WorkerStartError, match=r"planner\.tabu\.max_iter must be an integer"):
        pool.start(timeout_s=60)
    assert pool.pids() == []


def test_a_stuck_worker_is_killed_and_replaced_alone_and_the_others_go_on():
    events: queue.Queue = queue.Queue()
    pool = _pool(2, "ok", events)
    pids = pool.start(timeout_s=60)
    try:
        assert len(set(pids)) == 2 and len(pool.idle()) == 2
        stuck, other = pool.idle()
        assert pool.submit(stuck, worker.PlanJob(job_id=1, views=(), scene="s", budget_s=60.0))
        assert pool.submit(other, worker.PlanJob(job_id=2, views=(), scene="s", budget_s=0.2))
        assert pool.idle() == [] and {s.job.job_id for s in pool.busy()} == {1, 2}
        kind, index, gen, res = events.get(timeout=30)
        assert (kind, index, res.job_id) == ("result", other.index, 2)
        assert str(other.process.pid) in res.message
        pool.finished(pool.slot(index, gen))
        pool.kill(stuck)
        kind, index, gen, _ = events.get(timeout=30)
        assert (kind, index) == ("died", stuck.index)
        new = pool.replace(pool.slot(index, gen))
        kind, index, gen, ready = events.get(timeout=60)
        assert (kind, index, gen) == ("ready", new.index, new.generation) and ready.pid == new.process.pid
        pool.ready(new, ready.pid)
        assert stuck.process.pid not in pool.pids() and other.process.pid in pool.pids()
        assert len(pool.idle()) == 2
        assert pool.slot(stuck.index, stuck.generation) is None  # events of the old process are ignored
    finally:
        pool.close(5.0)
    assert pool.pids() == []


def test_serve_refuses_a_bad_planner_setting_by_name_without_starting_workers(tmp_path):
    import subprocess
    import sys

    cfg = tmp_path / "svc.toml"
    cfg.write_text('instance = "bad"\n[planner]\ntabu = { max_iter = 0 }\n')
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "graspsearch.cli",
            "serve",
            "--config",
            str(cfg),
            "--listen",
            "tcp/127.0.0.1:1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr[-2000:]
    assert "planner.tabu.max_iter must be an integer >= 1, got 0" in out.stderr
    assert "workers_ready" not in out.stderr and "worker processes failed" not in out.stderr


def test_service_settings_are_checked_by_name():
    from service.server import Service

    for kw, name in (
        ({"frame_id": ""}, "frame_id"),
        ({"view_max_age_s": 0}, "view_max_age_s"),
        ({"stamp_skew_s": -1.0}, "stamp_skew_s"),
        ({"job_grace_s": float("nan")}, "job_grace_s"),
        ({"max_sensors_per_scene": 0}, "max_sensors_per_scene"),
        ({"max_views": 0}, "max_views"),
        ({"max_view_bytes": 10}, "max_view_bytes"),
    ):
        with pytest.raises(ValueError, match=name):
            _config(**kw)
    # more sensors per scene than the planner merges: every plan of a full scene would fail
    svc = Service(_config(max_sensors_per_scene=4))
    with pytest.raises(ValueError, match=r"max_sensors_per_scene = 4 exceeds .*max_views = 3"):
        svc.start()
    assert svc.worker_pids() == []
