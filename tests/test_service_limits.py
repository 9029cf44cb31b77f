"""Hostile and faulty sensors and clients (issue 13): sensors per scene, sequence sessions, budgets,
expiry, deadlines that cancel work, bounded overrides, long names; delete queries; wildcard keys and
declared encodings (issue 14).  Each test starts its own service on 127.0.0.1 (free port, no scouting)."""

from __future__ import annotations

import os
import resource
import time

import numpy as np
import pytest
import zenoh
from conftest import start_service
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from client import GraspClient, InvalidRequestError, UnknownSceneError, ViewPublisher, keys
from client.client import zenoh_config
from client.errors import ERROR_CODES
from client.protocol import ErrorReply, PlanRequest, StatusReply, ViewMsg, decode, encode

PREFIX = "test/limits"
MSGPACK = "application/msgpack"


def tiny(
    sensor: str, *, seq: int = 1, session: str = "", stamp: float | None = None, shape=(8, 8)
) -> ViewMsg:
    """A small valid view (depth 0.8 m everywhere)."""
    return ViewMsg(
        sensor_id=sensor,
        depth=np.full(shape, 0.8, np.float32),
        fx=50.0,
        fy=50.0,
        cx=3.5,
        cy=3.5,
        world_M_sensor=np.eye(4),
        seq=seq,
        stamp=time.time() if stamp is None else stamp,
        session=session,
    )


def wait_for(pred, timeout_s: float = 10.0, what: str = "condition"):
    end = time.monotonic() + timeout_s
    while True:
        got = pred()
        if got:
            return got
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.02)


def joined(session: zenoh.Session, prefix: str) -> None:
    """Wait until ``session`` sees a service's liveliness token: the service declares its subscriber and
    queryables before the token, so from then on a put from this session reaches it."""
    wait_for(
        lambda: any(True for _ in session.liveliness().get(keys.alive_all(prefix), timeout=2.0)),
        20.0,
        "the service's liveliness token",
    )


class Cell:
    """A running service with a plain zenoh session (the 'attacker'), a client and the errors it publishes."""

    def __init__(self, prefix: str = PREFIX, **cfg) -> None:
        self.prefix = prefix
        self.rs = start_service(prefix=prefix, **cfg)
        self.svc = self.rs.svc
        self.z = zenoh.open(zenoh_config(endpoints=[self.rs.endpoint]))
        self.errors: list[tuple[ErrorReply, str]] = []
        self._sub = self.z.declare_subscriber(
            keys.errors_all(prefix),
            lambda s: self.errors.append((decode(s.payload.to_bytes(), expect=ErrorReply), str(s.encoding))),
        )
        self.c = GraspClient(endpoints=[self.rs.endpoint], prefix=prefix)
        assert self.c.instances(wait_s=5) == [self.svc.instance]
        joined(self.z, prefix)

    def put(self, scene: str, msg: ViewMsg) -> None:
        # BLOCK, as sensors publish: a put with zenoh's default DROP may be lost when the machine is busy
        # (once, with the suite's other process running, a 9 MB view got no refusal within 10 s; the
        # service publishes its refusals with BLOCK); these tests are about the service's answers
        self.z.put(
            keys.view_key(self.prefix, scene, msg.sensor_id),
            encode(msg),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    def accepted_or_refused(self, n_views: int, n_refused: int, timeout_s: float = 20.0) -> None:
        c = self.svc.counters
        wait_for(
            lambda: (
                c["views"] >= n_views and c["views_refused"] >= n_refused and len(self.errors) >= n_refused
            ),
            timeout_s,
            f"{n_views} views accepted and {n_refused} refused (now {c['views']}, {c['views_refused']}; "
            f"the service's last events: {[r['event'] for r in self.rs.log_lines()[-8:]]})",
        )

    def refusal(self, before: int = 0) -> ErrorReply:
        """The next error published after the first ``before`` (its encoding checked)."""
        wait_for(lambda: len(self.errors) > before, 10.0, "an error on the errors key")
        err, enc = self.errors[before]
        assert enc == MSGPACK
        return err

    def status(self, scene: str) -> StatusReply | None:
        """The scene's status, None when no view of it is held."""
        try:
            st = self.c.scene_status(scene)
        except UnknownSceneError:
            return None
        return st if st.views else None

    def close(self) -> None:
        self.c.close()
        self._sub.undeclare()
        self.z.close()
        self.svc.stop()


def publish_views(cell: Cell, scene: str, views) -> None:
    before = cell.svc.counters["views"]
    with ViewPublisher(scene, endpoints=[cell.rs.endpoint], prefix=cell.prefix) as pub:
        joined(pub.session, cell.prefix)
        for v in views:
            pub.publish(v)
        cell.accepted_or_refused(before + len(views), 0)


@pytest.fixture(scope="module")
def cell(heap_views):
    """A service with small budgets (6 scenes, 10 views, 12 MB; a stuck worker killed 0.5 s after the
    deadline) holding the real heap "keep" (3 views). Its search runs without the screen, so a request
    no pair can satisfy (q_min 1) spends its whole budget: the stuck worker of the deadline test."""
    c = Cell(
        max_scenes=6,
        max_views=10,
        max_view_bytes=12 << 20,
        view_max_age_s=3600.0,
        job_grace_s=0.5,
        planner={"tabu": {"screen": False}},
    )
    publish_views(c, "keep", heap_views[1][1])
    yield c
    c.close()


def real_sensors(heap_views) -> list[str]:
    return sorted(v.sensor_id for v in heap_views[1][1])


# -- issue 13 item 1: a fourth sensor -------------------------------------------------------------------
def test_a_fourth_sensor_is_refused_and_the_scene_stays_plannable_until_deleted(cell, heap_views):
    publish_views(cell, "poison", heap_views[1][1])
    n = len(cell.errors)
    cell.put("poison", tiny("intruder"))
    err = cell.refusal(n)
    assert (err.code, err.field, err.scene, err.sensor) == (
        "too_many_sensors",
        "view.sensor_id",
        "poison",
        "intruder",
    )
    assert "svc/*/delete/poison/SENSOR" in err.message
    st = cell.status("poison")
    assert sorted(v.sensor for v in st.views) == real_sensors(heap_views)
    assert cell.c.plan("poison", deadline_s=120).status == "ok"
    # an authorised client deletes one sensor's view: the intruder's view is then taken in its place
    gone = real_sensors(heap_views)[0]
    (after,) = cell.c.delete("poison", gone)
    assert after.revision == st.revision + 1 and gone not in {v.sensor for v in after.views}
    before = cell.svc.counters["views"]
    cell.put("poison", tiny("intruder"))
    cell.accepted_or_refused(before + 1, 0)
    assert "intruder" in {v.sensor for v in cell.status("poison").views}
    (after,) = cell.c.delete("poison")
    assert after.views == () and after.revision == 0
    with pytest.raises(UnknownSceneError):
        cell.c.plan("poison", deadline_s=10)
    assert cell.c.plan("keep", deadline_s=120).status == "ok"


def test_a_zenoh_delete_on_a_view_key_names_the_delete_query_and_deletes_nothing(cell, heap_views):
    sensor = real_sensors(heap_views)[0]
    n = len(cell.errors)
    cell.z.delete(keys.view_key(PREFIX, "keep", sensor))
    err = cell.refusal(n)
    assert (err.code, err.field, err.scene, err.sensor) == ("bad_message", "key", "keep", sensor)
    assert keys.delete_key(PREFIX, "*", "keep", sensor) in err.message
    assert len(cell.status("keep").views) == 3


# -- issue 13 item 2: sequence numbers ordered within a publisher session ------------------------------
def test_a_huge_seq_from_another_session_cannot_lock_the_real_sensor_out(cell):
    v0 = cell.svc.counters["views"]
    cell.put("seq", tiny("cam", seq=2**63 - 1, session="attacker"))
    cell.accepted_or_refused(v0 + 1, 0)
    n, v0 = len(cell.errors), cell.svc.counters["views"]
    depth = np.full((8, 8), 0.8, np.float32)
    with ViewPublisher("seq", "cam", endpoints=[cell.rs.endpoint], prefix=PREFIX) as pub:
        joined(pub.session, PREFIX)
        assert pub.publish(depth, 50.0, 50.0, 3.5, 3.5, np.eye(4)) == 0  # a new session starts at 0
        assert pub.publish(depth, 50.0, 50.0, 3.5, 3.5, np.eye(4)) == 1
        cell.accepted_or_refused(v0 + 2, 0)
        assert [(v.sensor, v.seq) for v in cell.status("seq").views] == [("cam", 1)]
        pub.publish(depth, 50.0, 50.0, 3.5, 3.5, np.eye(4), seq=0)  # a step back within one session
        err = cell.refusal(n)
        assert (err.code, err.field) == ("stale_view", "view.seq") and pub.session_id in err.message
    with ViewPublisher("seq", "cam", endpoints=[cell.rs.endpoint], prefix=PREFIX) as again:  # a restart
        joined(again.session, PREFIX)
        again.publish(depth, 50.0, 50.0, 3.5, 3.5, np.eye(4))
        cell.accepted_or_refused(v0 + 3, 1)
    assert [(v.sensor, v.seq) for v in cell.status("seq").views] == [("cam", 0)]
    cell.c.delete("seq")


# -- issue 13 item 3: budgets across all scenes ---------------------------------------------------------
def test_scenes_views_and_bytes_are_budgeted_and_held_scenes_keep_serving(cell):
    base = cell.svc._n_views
    assert base == 3 and len(cell.svc._scenes) == 1  # "keep" only (earlier tests delete theirs)
    n = len(cell.errors)
    big = tiny("b0", shape=(1500, 1500))  # 9 MB: with the heap's 3.7 MB past the 12 MB budget
    cell.put("big", big)
    err = cell.refusal(n)
    assert (err.code, err.field, err.scene) == ("over_budget", "bytes", "big")
    v0 = cell.svc.counters["views"]
    for i in range(5):  # 6 scenes in all, the budget
        cell.put(f"f{i}", tiny("s0"))
    cell.accepted_or_refused(v0 + 5, 0)
    cell.put("f5", tiny("s0"))
    err = cell.refusal(n + 1)
    assert (err.code, err.field, err.scene) == ("over_budget", "scenes", "f5")
    cell.put("f0", tiny("s1"))
    cell.put("f0", tiny("s2"))  # 3 + 5 + 2 = 10 views, the budget
    cell.accepted_or_refused(v0 + 7, 0)
    cell.put("f1", tiny("s1"))
    err = cell.refusal(n + 2)
    assert (err.code, err.field, err.scene) == ("over_budget", "views", "f1")
    st = cell.status("f0")  # a full scene's status lists its 3 sensors (the cap bounds every reply)
    assert sorted(v.sensor for v in st.views) == ["s0", "s1", "s2"]
    assert cell.svc._n_views == 10 and len(cell.svc._scenes) == 6
    assert cell.c.plan("keep", seed=3, deadline_s=120).status == "ok"
    for i in range(5):
        cell.c.delete(f"f{i}")
    assert cell.svc._n_views == 3 and cell.svc._n_bytes < 4 << 20


def test_views_are_refused_before_the_file_descriptors_run_out():
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    limit = min(hard if hard != resource.RLIM_INFINITY else 65536, 65536)
    room = 200  # descriptors left to the service above those this process has open now
    c = Cell(prefix="test/fds", fd_reserve=limit - len(os.listdir("/proc/self/fd")) - room)
    try:
        n = 150  # 300 descriptors: more than the room left once the service and its sessions took theirs
        v0, r0 = c.svc.counters["views"], c.svc.counters["views_refused"]
        for i in range(n):
            c.put(f"s{i}", tiny("cam"))
        wait_for(
            lambda: c.svc.counters["views"] - v0 + c.svc.counters["views_refused"] - r0 >= n, 30, f"{n} views"
        )
        held = c.svc.counters["views"] - v0
        assert 1 <= held < min(n, c.svc.max_views)  # refused for the descriptors before the view count
        wait_for(lambda: len(c.errors) >= n - held, 10, "every refusal published")
        assert {(e.code, e.field) for e, _ in c.errors} == {("over_budget", "file_descriptors")}
        assert c.status("s0") is not None  # held scenes still answer
        with GraspClient(endpoints=[c.rs.endpoint], prefix="test/fds") as fresh:  # a new session connects
            assert fresh.instances(wait_s=5) == [c.svc.instance]
            assert len(fresh.scene_status(f"s{held - 1}").views) == 1
    finally:
        c.close()


# -- issue 13 item 4: deadlines cancel work; overrides bounded ------------------------------------------
def test_abandoned_requests_are_dropped_and_the_next_plan_runs_at_once(cell):
    t0 = time.monotonic()
    assert cell.c.plan("keep", seed=11, deadline_s=120).status == "ok"
    ordinary = time.monotonic() - t0
    n_events = len([r for r in cell.rs.log_lines() if r["event"] == "plan"])
    c = cell.svc.counters
    dropped, late, plans, killed = c["jobs_dropped"], c["jobs_late"], c["plans"], c["workers_killed"]
    key = keys.plan_key(PREFIX, cell.svc.instance, "keep")
    t_send = time.monotonic()
    gets = [
        cell.z.get(key, payload=encode(PlanRequest("keep", seed=1000 + i, deadline_s=0.5)), timeout=10.0)
        for i in range(20)
    ]
    spread = time.monotonic() - t_send
    codes = []
    for replies in gets:
        for r in replies:
            codes.append(decode(r.err.payload.to_bytes(), expect=ErrorReply).code if r.err else "ok")
    assert len(codes) == 20 and codes.count("deadline_exceeded") >= 19
    t1 = time.monotonic()
    assert cell.c.plan("keep", seed=12, deadline_s=120).status == "ok"
    after = time.monotonic() - t1
    # each abandoned job was dropped before it ran, or handed to the worker in time and skipped there as its
    # deadline had passed when the worker read it (a busy machine), or ran (to its end or killed) as it had
    # started in time: with one worker, only the jobs started within their 0.5 s ran, one after the other,
    # each taking at least the shortest plan's time in the worker (the plans of one scene take 0.35-0.7 s
    # by their seed)
    ran = c["plans"] - plans - 1 + c["workers_killed"] - killed
    assert c["jobs_dropped"] - dropped + c["jobs_late"] - late + ran == 20
    events = [r for r in cell.rs.log_lines() if r["event"] == "plan"][n_events - 1 :]  # seed 11's on
    job_s = min(r["job_ms"] for r in events) / 1e3
    assert ran <= 1 + int((0.5 + spread) / (0.8 * job_s)), (ran, job_s, spread)
    # the next plan waits at most for the jobs that had started (old code: for all 20)
    assert after < (1 + ran) * ordinary + cell.svc.cfg.job_grace_s + 1.0, (after, ordinary)


def test_a_worker_still_busy_past_the_deadline_is_killed_and_replaced(cell):
    c = cell.svc.counters
    pids, killed = cell.svc.worker_pids(), c["workers_killed"]
    # q_min 1 is reached by no pair: the unscreened search runs its 5000 iterations, seconds past the
    # 0.3 s deadline
    slow = PlanRequest("keep", seed=77, deadline_s=0.3, constraints={"q_min": 1.0, "max_iter": 5000.0})
    (r,) = list(
        cell.z.get(keys.plan_key(PREFIX, cell.svc.instance, "keep"), payload=encode(slow), timeout=10)
    )
    assert decode(r.err.payload.to_bytes(), expect=ErrorReply).code == "deadline_exceeded"
    wait_for(lambda: c["workers_killed"] > killed, 10.0, "the stuck worker to be killed")
    assert any(e["event"] == "worker_killed" for e in cell.rs.log_lines())
    wait_for(lambda: cell.svc._pool.idle(), 60.0, "its replacement to be ready")
    assert cell.svc.worker_pids() and not set(pids) & set(cell.svc.worker_pids())
    assert cell.c.plan("keep", seed=78, deadline_s=120).status == "ok"


def test_views_waiting_for_the_loop_are_bounded_in_bytes():
    from types import SimpleNamespace

    from service.config import ServiceConfig
    from service.server import Service

    svc = Service(ServiceConfig(instance="rx", listen=("tcp/127.0.0.1:1",), max_message_bytes=4096))
    key = keys.view_key(PREFIX, "s", "cam")
    for _ in range(8):  # nothing takes them off the queue: 5 x 3000 bytes fit in 4 x 4096
        payload = SimpleNamespace(to_bytes=lambda: b"x" * 3000)
        svc._on_view(SimpleNamespace(key_expr=key, kind=zenoh.SampleKind.PUT, payload=payload))
    events = [svc._events.get_nowait() for _ in range(8)]
    assert [e[0] for e in events] == ["view"] * 5 + ["view_dropped"] * 3
    assert svc._rx_bytes == 5 * 3000 and all(e[1:] == (key, 3000) for e in events[5:])


def test_overrides_beyond_their_bounds_are_refused_by_field_before_any_job(cell):
    for constraints, name in (({"n_fan": 8000}, "n_fan"), ({"max_iter": 10**7}, "max_iter")):
        t0 = time.monotonic()
        with pytest.raises(InvalidRequestError) as ei:
            cell.c.plan("keep", constraints=constraints, deadline_s=60)
        assert ei.value.field == f"plan_request.constraints.{name}" and time.monotonic() - t0 < 2.0
    assert cell.svc._jobs == {}
    reply = cell.c.plan("keep", constraints={"q_min": 0.9, "n_fan": 8}, deadline_s=120)  # in bounds
    assert reply.status == "ok" and all(g.quality >= 0.9 for g in reply.grasps)


# -- issue 13 item 7: long names ------------------------------------------------------------------------
def test_names_longer_than_128_are_refused_on_every_path(cell):
    long = "x" * 129
    assert keys.view_key(PREFIX, "y" * 128, "cam")  # 128 is allowed
    for build in (
        lambda: keys.view_key(PREFIX, long, "cam"),
        lambda: keys.plan_key(PREFIX, "i", long),
        lambda: keys.status_key(PREFIX, "i", long),
        lambda: keys.delete_key(PREFIX, "*", "keep", long),
    ):
        with pytest.raises(ValueError, match="at most 128 characters"):
            build()
    n, scenes = len(cell.errors), set(cell.svc._scenes)
    key = f"{PREFIX}/scenes/{long}/views/cam"
    cell.z.put(key, encode(tiny("cam")), congestion_control=zenoh.CongestionControl.BLOCK)
    err = cell.refusal(n)
    assert (err.code, err.field) == ("invalid_field", "key") and "at most 128 characters" in err.message
    assert set(cell.svc._scenes) == scenes
    inst = cell.svc.instance
    for kind in ("plan", "status", "delete"):
        (r,) = list(cell.z.get(f"{PREFIX}/svc/{inst}/{kind}/{long}", payload=b"", timeout=5.0))
        assert r.err is not None and str(r.err.encoding) == MSGPACK
        e = decode(r.err.payload.to_bytes(), expect=ErrorReply)
        assert (e.code, e.field) == ("invalid_field", "key") and "128" in e.message, kind


# -- issue 14 item 6: wildcards and encodings -----------------------------------------------------------
def test_status_wildcards_are_answered_and_plan_wildcards_refused_naming_the_key(cell):
    inst = cell.svc.instance
    (r,) = list(cell.z.get(f"{PREFIX}/svc/*/status/keep", timeout=5.0))
    assert str(r.ok.key_expr) == keys.status_key(PREFIX, inst, "keep") and str(r.ok.encoding) == MSGPACK
    assert len(decode(r.ok.payload.to_bytes(), expect=StatusReply).views) == 3
    replies = list(cell.z.get(f"{PREFIX}/svc/**", timeout=5.0))
    assert all(r.ok is not None and str(r.ok.encoding) == MSGPACK for r in replies)
    got = {decode(r.ok.payload.to_bytes(), expect=StatusReply).scene for r in replies}
    assert got == set(cell.svc._scenes) and "keep" in got
    (r,) = list(cell.z.get(f"{PREFIX}/svc/*/plan/keep", payload=encode(PlanRequest("keep")), timeout=5.0))
    e = decode(r.err.payload.to_bytes(), expect=ErrorReply)
    assert (e.code, e.field) == ("invalid_field", "key") and str(r.err.encoding) == MSGPACK
    assert keys.plan_key(PREFIX, inst, "keep") in e.message
    (r,) = list(
        cell.z.get(keys.plan_key(PREFIX, inst, "keep"), payload=encode(PlanRequest("keep")), timeout=60)
    )
    assert str(r.ok.encoding) == MSGPACK


# -- restarts: the store keeps the order, the cap and the capture stamps --------------------------------
def test_after_a_restart_the_scene_is_plannable_and_a_new_session_accepted(heap_views, tmp_path):
    store = str(tmp_path / "views")
    c = Cell(prefix="test/lrestart", store=store)
    try:
        publish_views(c, "p", heap_views[1][1])
        n = len(c.errors)
        c.put("p", tiny("intruder"))
        assert c.refusal(n).code == "too_many_sensors"
        c.put("q", tiny("cam", seq=2**63 - 1, session="attacker"))
        c.accepted_or_refused(4, 1)
        time.sleep(0.5)  # the store thread writes
    finally:
        c.close()
    c = Cell(prefix="test/lrestart", store=store, frame_id="cell_base")
    try:
        assert sorted(v.sensor for v in c.status("p").views) == real_sensors(heap_views)
        reply = c.c.plan("p", deadline_s=120)
        assert reply.status == "ok" and reply.frame_id == "cell_base"  # the service's configured frame
        assert abs(reply.stamp - time.time()) < 60
        with ViewPublisher("q", "cam", endpoints=[c.rs.endpoint], prefix="test/lrestart") as pub:
            joined(pub.session, "test/lrestart")
            pub.publish(np.full((8, 8), 0.8, np.float32), 50.0, 50.0, 3.5, 3.5, np.eye(4))
            c.accepted_or_refused(5, 0)
        assert [(v.sensor, v.seq) for v in c.status("q").views] == [("cam", 0)]
    finally:
        c.close()


def test_views_expire_from_their_capture_stamp_also_across_a_restart(tmp_path):
    store = str(tmp_path / "views")
    c = Cell(prefix="test/expiry", store=store, view_max_age_s=6.0)
    try:
        t_pub = time.time()
        c.put("old", tiny("cam", stamp=t_pub - 2.0))
        c.put("nostamp", tiny("cam", stamp=0.0))  # no stamp: aged from its receipt
        c.put("future", tiny("cam", stamp=t_pub + 3600.0))  # a clock far ahead: from its receipt too
        c.accepted_or_refused(3, 0)
        c.put("ancient", tiny("cam", stamp=t_pub - 60.0))
        err = c.refusal(0)
        assert (err.code, err.field, err.scene) == ("expired_view", "view.stamp", "ancient")
        ages = {s: c.status(s).views[0].age_s for s in ("old", "nostamp", "future")}
        assert 2.0 <= ages["old"] < 2.0 + (time.time() - t_pub) + 0.01
        assert 0 <= ages["nostamp"] < 1.0 and 0 <= ages["future"] < 1.0
        time.sleep(0.5)
    finally:
        c.close()
    c = Cell(prefix="test/expiry", store=store, view_max_age_s=6.0)
    try:
        st = c.status("old")
        if st is not None:  # reloaded (the restart took less than its remaining 4 s)
            assert st.views[0].age_s >= 2.0 + (time.time() - t_pub) - 0.5  # aged from capture, not reload
        wait_for(lambda: c.status("old") is None, 8.0 - (time.time() - t_pub), "the old view to expire")
        assert time.time() - t_pub >= 3.9  # not before its 6 s from capture
        wait_for(lambda: c.status("nostamp") is None, 10.0, "the unstamped view to expire")
        assert time.time() - t_pub >= 5.9 and c.svc.counters["views_expired"] >= 1
    finally:
        c.close()


# -- fuzzing with valid but hostile views ---------------------------------------------------------------
names = st.text("abcXYZ019_.-", min_size=1, max_size=128)
extreme = st.sampled_from([1e-9, 1e-3, 1.0, 1e3, 1e9])


@st.composite
def hostile_views(draw):
    h, w = draw(st.integers(2, 12)), draw(st.integers(2, 12))
    depth = np.full((h, w), draw(st.sampled_from([1e-6, 0.5, 1e3, 1e6])), np.float32)
    pose = np.eye(4)
    pose[:3, 3] = draw(st.sampled_from([0.0, -1e6, 1e6]))
    stamp = draw(st.sampled_from([0.0, time.time(), time.time() - 1e9, time.time() + 1e9]))
    msg = ViewMsg(
        sensor_id=draw(names),
        depth=depth,
        fx=draw(extreme),
        fy=draw(extreme),
        cx=draw(st.sampled_from([-1e6, 0.0, 3.5, 1e6])),
        cy=3.5,
        world_M_sensor=pose,
        seq=draw(st.sampled_from([0, 1, 2**62, 2**63 - 1])),
        stamp=stamp,
        session=draw(st.sampled_from(["", "a", "b" * 128])),
    )
    return draw(st.sampled_from(["h0", "h1", "h2"]) | names.filter(lambda s: s != "keep")), msg


@settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.lists(hostile_views(), min_size=1, max_size=25))
def test_fuzzed_valid_but_hostile_views_are_each_accounted_for_within_the_caps(cell, batch):
    svc = cell.svc
    v0, r0, e0 = svc.counters["views"], svc.counters["views_refused"], len(cell.errors)
    for scene, msg in batch:
        cell.put(scene, msg)
    wait_for(
        lambda: (
            svc.counters["views"] - v0 + svc.counters["views_refused"] - r0 >= len(batch)
            and len(cell.errors) - e0 >= svc.counters["views_refused"] - r0
        ),
        30.0,
        "every view accepted or refused",
    )
    assert svc.counters["views"] - v0 + svc.counters["views_refused"] - r0 == len(batch)
    assert all(
        e.code in ERROR_CODES and e.message and e.instance == svc.instance for e, _ in cell.errors[e0:]
    )
    assert len(svc._scenes) <= 6 and svc._n_views <= 10 and svc._n_bytes <= 12 << 20
    assert all(len(s.views) <= 3 for s in svc._scenes.values())
    assert len(cell.status("keep").views) == 3
    for scene in list(svc._scenes):
        if scene != "keep":
            cell.c.delete(scene)


def test_after_the_fuzzing_the_kept_scene_still_plans(cell):
    assert cell.c.plan("keep", seed=5, deadline_s=120).status == "ok"
