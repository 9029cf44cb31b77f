"""End to end on loopback: simulated sensors publish, the real pipeline plans in the service's workers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh
from conftest import free_port, start_service

from client import (
    GraspClient,
    InvalidRequestError,
    NotGraspableError,
    PlanTimeoutError,
    ServiceError,
    UnknownSceneError,
    ViewPublisher,
    keys,
)
from client.client import zenoh_config
from client.errors import ERROR_CODES, NoServiceError
from client.protocol import ErrorReply, PlanRequest, decode, encode
from service.convert import view_to_msg

PREFIX = "test/cell"


def publish(endpoint: str, scene: str, views, prefix: str = PREFIX) -> list[int]:
    with ViewPublisher(scene, endpoints=[endpoint], prefix=prefix) as pub:
        # each sensor's publisher first sees the service's subscriber (a view put before that is lost):
        # waited for here as long as a busy machine may take, so that a test fails on the service's
        # answers, not on a view that never left (the publisher's own wait is 2 s)
        for v in views:
            assert pub.wait_matched(v.sensor_id, timeout_s=30.0), f"no service matched {v.sensor_id}"
        seqs = [pub.publish(v, seq=time.time_ns() // 1000) for v in views]
        assert not pub.unmatched
        time.sleep(0.1)
    return seqs


def wait_revision(client: GraspClient, scene: str, revision: int, timeout_s: float = 30.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            st = client.scene_status(scene)
            if st.revision >= revision:
                return st
        except UnknownSceneError:
            pass
        time.sleep(0.05)
    raise AssertionError(f"scene {scene} did not reach revision {revision}")


@pytest.fixture(scope="module")
def client(service):
    with GraspClient(endpoints=[service.endpoint], prefix=PREFIX) as c:
        assert c.instances(wait_s=5.0) == [service.instance]
        yield c


@pytest.fixture(scope="module")
def two_scenes(service, client, heap_views):
    """Scenes "heap-a" (seed 1) and "heap-b" (seed 2), published at the same time."""
    seqs = {}
    threads = [
        threading.Thread(
            target=lambda n=n, s=s: seqs.__setitem__(n, publish(service.endpoint, n, heap_views[s][1]))
        )
        for n, s in (("heap-a", 1), ("heap-b", 2))
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)  # a publish is bounded by zenoh's block timeout; never wait for ever
    assert not any(t.is_alive() for t in threads) and sorted(seqs) == ["heap-a", "heap-b"]
    for name in seqs:
        wait_revision(client, name, 3)
    return seqs


def test_plan_matches_the_library_on_the_same_views(client, two_scenes, library_plans, heap_views):
    reply = client.plan("heap-a", k=3, deadline_s=120)
    lib = library_plans[1]
    assert reply.status == lib.status == "ok"
    assert reply.target == lib.target
    assert len(reply.grasps) == len(lib.grasps) >= 1
    for g, h in zip(reply.grasps, lib.grasps, strict=True):
        assert g.object_id == h.object_id
        np.testing.assert_allclose(g.contacts, h.contacts, atol=1e-9)
        np.testing.assert_allclose(g.pose, h.pose, atol=1e-9)
        assert g.quality == pytest.approx(h.quality, abs=1e-12)
        assert g.width == pytest.approx(h.width, abs=1e-12)
        np.testing.assert_allclose(g.joints, h.joints, atol=1e-9)
        assert set(g.features) == set(h.features)
    assert [o.id for o in reply.objects] == [o.id for o in lib.objects]
    assert reply.rejected == lib.rejected
    assert set(reply.timings_ms) >= {"merge", "segment", "search", "total"}
    sensors = sorted(v.sensor_id for v in heap_views[1][1])
    assert [s for s, _ in reply.views] == sensors
    assert sorted(q for _, q in reply.views) == sorted(two_scenes["heap-a"])
    assert reply.instance == client.instances()[0] and not reply.cached


def test_repeated_plan_is_cached_and_a_new_view_invalidates_it(service, client, two_scenes, heap_views):
    first = client.plan("heap-b", deadline_s=120)
    again = client.plan("heap-b", deadline_s=120)
    assert not first.cached and again.cached
    assert again.revision == first.revision
    np.testing.assert_array_equal(again.grasps[0].contacts, first.grasps[0].contacts)
    st = client.scene_status("heap-b")
    assert st.cached and st.revision == first.revision
    publish(service.endpoint, "heap-b", heap_views[2][1][:1])
    st = wait_revision(client, "heap-b", first.revision + 1)
    assert not st.cached


def test_two_scenes_stay_apart(client, two_scenes, library_plans):
    a, b = client.scene_status("heap-a"), client.scene_status("heap-b")
    assert {v.seq for v in a.views} == set(two_scenes["heap-a"])
    assert {v.seq for v in b.views} >= set(two_scenes["heap-b"]) - {min(two_scenes["heap-b"])}
    assert not {v.seq for v in a.views} & {v.seq for v in b.views}
    plan_b = client.plan("heap-b", deadline_s=120)
    lib_b = library_plans[2]
    np.testing.assert_allclose(
        [o.centroid for o in plan_b.objects], [o.centroid for o in lib_b.objects], atol=0.02
    )
    assert plan_b.grasps[0].object_id == lib_b.grasps[0].object_id


def errors_listener(service):
    got: list[ErrorReply] = []
    s = zenoh.open(zenoh_config(endpoints=[service.endpoint]))
    sub = s.declare_subscriber(
        keys.errors_key(PREFIX, service.instance),
        lambda smp: got.append(decode(smp.payload.to_bytes(), expect=ErrorReply)),
    )
    return s, sub, got


def test_malformed_views_are_refused_logged_published_and_service_goes_on(
    service, client, two_scenes, heap_views
):
    session, sub, got = errors_listener(service)
    time.sleep(0.2)
    good = view_to_msg(heap_views[1][1][0])
    raw = msgpack.unpackb(encode(good), raw=False)
    wrong_shape = dict(raw, depth=dict(raw["depth"], shape=[640 * 480]))
    nan_pose = dict(raw, world_M_sensor=dict(raw["world_M_sensor"], data=np.full((4, 4), np.nan).tobytes()))
    big = np.ones((1200, 1000), np.float32)  # 4.8 MB: beyond the fixture's 4 MB limit
    oversized = dict(raw, depth={"dtype": "<f4", "shape": [1200, 1000], "data": big.tobytes()})
    before = client.scene_status("heap-a").revision
    cases = [
        (b"\x93\x01\x02", "bad_message", ""),
        (msgpack.packb(wrong_shape), "invalid_field", "view.depth.shape"),
        (msgpack.packb(nan_pose), "invalid_field", "view.world_M_sensor"),
        (msgpack.packb(oversized), "too_large", ""),
    ]
    with ViewPublisher("heap-a", good.sensor_id, endpoints=[service.endpoint], prefix=PREFIX) as pub:
        time.sleep(0.2)
        for payload, _, _ in cases:
            pub.publish_raw(payload)
        end = time.monotonic() + 10
        while len(pub.errors) < len(cases) and time.monotonic() < end:
            time.sleep(0.05)
        seen = list(pub.errors)
    assert [(e.code, e.field) for e in seen] == [(c, f) for _, c, f in cases]
    assert all(
        e.scene == "heap-a" and e.sensor == good.sensor_id and e.instance == service.instance for e in seen
    )
    assert [(e.code, e.field) for e in got] == [(c, f) for _, c, f in cases]
    refusals = [r for r in service.log_lines() if r["event"] == "view_refused"]
    assert [(r["code"], r["field"]) for r in refusals[-len(cases) :]] == [(c, f) for _, c, f in cases]
    assert client.scene_status("heap-a").revision == before
    assert client.plan("heap-a", deadline_s=120).status == "ok"  # cached or not, it still serves
    sub.undeclare()
    session.close()


def test_unknown_scene_gets_an_error_naming_it(client):
    with pytest.raises(UnknownSceneError, match="no-such-scene") as ei:
        client.plan("no-such-scene", deadline_s=5)
    assert ei.value.code == "unknown_scene" and ei.value.field == "scene"


def test_query_past_its_deadline_gets_an_error_reply(service, client, two_scenes, heap_views):
    publish(service.endpoint, "heap-a", heap_views[1][1][1:2])  # a new revision: nothing cached
    wait_revision(client, "heap-a", client.scene_status("heap-a").revision)
    req = PlanRequest("heap-a", deadline_s=0.05, request_id="late", seed=12345)
    key = keys.plan_key(PREFIX, service.instance, "heap-a")
    t0 = time.monotonic()
    replies = list(client.session.get(key, payload=encode(req), timeout=10.0))
    dt = time.monotonic() - t0
    assert len(replies) == 1 and replies[0].err is not None
    err = decode(replies[0].err.payload.to_bytes(), expect=ErrorReply)
    assert (
        err.code == "deadline_exceeded"
        and err.field == "plan_request.deadline_s"
        and err.request_id == "late"
    )
    assert dt < 1.0
    with pytest.raises(PlanTimeoutError, match="deadline"):
        client.plan("heap-a", deadline_s=0.2, seed=999)


def test_bad_plan_request_is_refused_with_the_field(service, client):
    key = keys.plan_key(PREFIX, service.instance, "heap-a")
    d = msgpack.unpackb(encode(PlanRequest("heap-a")), raw=False)
    d["k"] = 10**9
    replies = list(client.session.get(key, payload=msgpack.packb(d), timeout=5.0))
    err = decode(replies[0].err.payload.to_bytes(), expect=ErrorReply)
    assert (err.code, err.field) == ("invalid_field", "plan_request.k")
    replies = list(client.session.get(key, payload=encode(PlanRequest("other")), timeout=5.0))
    err = decode(replies[0].err.payload.to_bytes(), expect=ErrorReply)
    assert (err.code, err.field) == ("invalid_field", "plan_request.scene")


def test_client_raises_no_service_when_nothing_runs():
    with pytest.raises(NoServiceError):
        GraspClient(endpoints=[f"tcp/127.0.0.1:{free_port()}"], prefix=PREFIX)
    port = free_port()
    lone = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    try:
        with GraspClient(endpoints=[f"tcp/127.0.0.1:{port}"], prefix=PREFIX) as c:
            t0 = time.monotonic()
            with pytest.raises(NoServiceError, match="no grasp service"):
                c.plan("heap-a", deadline_s=5)
            assert time.monotonic() - t0 < 2.0
    finally:
        lone.close()


def wait_job(svc, timeout_s: float = 10.0) -> None:
    """Until the service has a plan job in its pool (it is then killed mid-job)."""
    end = time.monotonic() + timeout_s
    while not svc._jobs:
        assert time.monotonic() < end, "no job was submitted"
        time.sleep(0.002)
    time.sleep(0.05)


def test_worker_killed_mid_job_is_survived(heap_views):
    rs = start_service(prefix="test/kill", workers=1)
    try:
        with GraspClient(endpoints=[rs.endpoint], prefix="test/kill") as c:
            c.instances(wait_s=5)
            publish(rs.endpoint, "k", heap_views[1][1], prefix="test/kill")
            wait_revision(c, "k", 3)
            pids = rs.svc.worker_pids()
            out = {}
            t = threading.Thread(target=lambda: out.setdefault("r", c.plan("k", deadline_s=120)))
            t.start()
            wait_job(rs.svc)
            os.kill(pids[0], signal.SIGKILL)
            t.join(130)
            assert out["r"].status == "ok" and not out["r"].cached
            assert rs.svc.counters["crashes"] == 1
            assert any(r["event"] == "job_retried" for r in rs.log_lines())
            assert rs.svc.worker_pids() != pids
    finally:
        rs.svc.stop()


def test_sigterm_answers_or_refuses_what_is_in_flight(heap_views, tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "graspsearch.cli",
            "serve",
            "--listen",
            ep,
            "--workers",
            "1",
            "--prefix",
            "test/term",
            "--instance",
            "term",
        ],
        stderr=open(tmp_path / "serve.log", "w"),
        env=env,
    )
    try:
        end = time.monotonic() + 60
        while True:  # the subprocess listens once its worker is ready
            try:
                c = GraspClient(endpoints=[ep], prefix="test/term")
                break
            except NoServiceError:
                assert time.monotonic() < end and proc.poll() is None
                time.sleep(0.2)
        with c:
            assert c.instances(wait_s=10) == ["term"]
            publish(ep, "t", heap_views[2][1], prefix="test/term")
            wait_revision(c, "t", 3)
            out = {}

            def ask():
                try:
                    out["r"] = c.plan("t", deadline_s=60)
                except ServiceError as e:
                    out["e"] = e

            th = threading.Thread(target=ask)
            th.start()
            time.sleep(0.3)
            proc.send_signal(signal.SIGTERM)
            th.join(70)
            assert ("r" in out and out["r"].status == "ok") or out["e"].code == "shutting_down"
            assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    log = (tmp_path / "serve.log").read_text()
    assert '"event": "stopping"' in log and '"event": "stopped"' in log


def test_plan_command_prints_json_and_a_table(service, two_scenes):
    import json

    base = [sys.executable, "-m", "graspsearch.cli", "plan", "--scene", "heap-a"]
    base += ["--connect", service.endpoint]
    base += ["--prefix", PREFIX]
    out = subprocess.run([*base, "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert d["status"] == "ok" and d["scene"] == "heap-a" and d["grasps"]
    assert np.asarray(d["grasps"][0]["pose"]).shape == (4, 4)
    table = subprocess.run(base, capture_output=True, text=True, timeout=120)
    assert table.returncode == 0 and "quality" in table.stdout and "heap-a" in table.stdout
    gone = subprocess.run([*base[:5], "nowhere", *base[6:]], capture_output=True, text=True, timeout=120)
    assert gone.returncode == 3 and "nowhere" in gone.stderr  # exit 3: the service holds no such scene


def test_networked_demo_prints_the_plan_reply_and_draws_it(tmp_path):
    import json

    png = tmp_path / "plan.png"
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE")
    out = subprocess.run(
        [sys.executable, "-m", "graspsearch.cli", "demo", "--json", "--png", str(png)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    d = json.loads(out.stdout)
    assert d["status"] == "ok" and d["scene"] == "demo-heap" and 1 <= len(d["grasps"]) <= 3
    for g in d["grasps"]:
        assert {"quality", "contacts", "pose", "width", "joints"} <= set(g)
        assert np.asarray(g["contacts"]).shape == (2, 3) and 0 < g["quality"] <= 1
    assert d["objects"] and {"merge", "segment", "search", "total"} <= set(d["timings_ms"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_crash_beyond_the_retries_is_refused_with_a_clear_error_and_the_service_goes_on(heap_views):
    rs = start_service(prefix="test/crash", workers=1, retry_crashed=0)
    try:
        with GraspClient(endpoints=[rs.endpoint], prefix="test/crash") as c:
            c.instances(wait_s=5)
            publish(rs.endpoint, "k", heap_views[2][1], prefix="test/crash")
            wait_revision(c, "k", 3)
            key = keys.plan_key("test/crash", rs.instance, "k")
            pids = rs.svc.worker_pids()
            out = {}
            t = threading.Thread(
                target=lambda: out.setdefault(
                    "r", list(c.session.get(key, payload=encode(PlanRequest("k")), timeout=60))
                )
            )
            t.start()
            wait_job(rs.svc)
            os.kill(pids[0], signal.SIGKILL)
            t.join(70)
            (reply,) = out["r"]
            err = decode(reply.err.payload.to_bytes(), expect=ErrorReply)
            assert err.code == "worker_crashed" and "died" in err.message
            assert c.plan("k", deadline_s=120).status == "ok"  # the rebuilt pool serves
    finally:
        rs.svc.stop()


def test_views_survive_a_restart_with_a_store(heap_views, tmp_path, library_plans):
    store = str(tmp_path / "views")
    rs = start_service(prefix="test/store", store=store)
    try:
        with GraspClient(endpoints=[rs.endpoint], prefix="test/store") as c:
            c.instances(wait_s=5)
            seqs = publish(rs.endpoint, "kept", heap_views[1][1], prefix="test/store")
            wait_revision(c, "kept", 3)
    finally:
        rs.svc.stop()
    rs = start_service(prefix="test/store", store=store)
    try:
        assert any(r["event"] == "store_loaded" and r["views"] == 3 for r in rs.log_lines())
        with GraspClient(endpoints=[rs.endpoint], prefix="test/store") as c:
            c.instances(wait_s=5)
            st = c.scene_status("kept")
            assert sorted(v.seq for v in st.views) == sorted(seqs)
            reply = c.plan("kept", deadline_s=120)
            np.testing.assert_allclose(
                reply.grasps[0].contacts, library_plans[1].grasps[0].contacts, atol=1e-9
            )
    finally:
        rs.svc.stop()


def test_fuzzed_views_are_each_refused_or_accepted_and_valid_ones_kept(service, client, two_scenes):
    """1200 mutated or random messages with valid views between them: every message is accounted for
    (accepted, or refused with a published error naming a code), no valid view is lost, the service serves."""
    rng = np.random.default_rng(7)
    depth = rng.uniform(0.5, 1.0, (8, 8)).astype(np.float32)
    good = dict(depth=depth, fx=50.0, fy=50.0, cx=3.5, cy=3.5, world_M_sensor=np.eye(4))
    from client.protocol import ViewMsg

    template = encode(ViewMsg("fz", seq=1, **good))
    session, sub, got = errors_listener(service)
    time.sleep(0.2)
    try:
        before = client.scene_status("fuzz").revision if "fuzz" in service.svc._scenes else 0
        n_bad, valid_seqs = 0, []
        with ViewPublisher("fuzz", endpoints=[service.endpoint], prefix=PREFIX) as pub:
            for i in range(1200):
                if i % 100 == 99:
                    seq = 10**6 + i
                    pub.publish(good["depth"], 50.0, 50.0, 3.5, 3.5, np.eye(4), seq=seq, sensor="ok")
                    valid_seqs.append(seq)
                    continue
                if i % 3 == 0:
                    data = rng.integers(0, 256, rng.integers(0, 300)).astype(np.uint8).tobytes()
                else:
                    data = bytearray(template)
                    for pos in rng.integers(0, len(data), rng.integers(1, 6)):
                        data[pos] = rng.integers(0, 256)
                    data = bytes(data)
                pub.publish_raw(data, sensor="fz")
                n_bad += 1
            end = time.monotonic() + 60
            while time.monotonic() < end:
                st = client.scene_status("fuzz")
                if st.revision - before + len(got) >= n_bad + len(valid_seqs):
                    break
                time.sleep(0.1)
        st = client.scene_status("fuzz")
        assert st.revision - before + len(got) == n_bad + len(valid_seqs)
        assert all(e.code in ERROR_CODES and e.message for e in got)
        ok = [v for v in st.views if v.sensor == "ok"]
        assert len(ok) == 1 and ok[0].seq == valid_seqs[-1]
        assert st.revision - before >= len(valid_seqs)  # every valid view was accepted
        assert client.plan("heap-a", deadline_s=120).status == "ok"
    finally:
        sub.undeclare()
        session.close()


def test_shared_memory_blocks_follow_the_held_views(service, client):
    time.sleep(0.5)  # idle: no job in flight
    held = sum(len(st.views) for st in service.svc._scenes.values())
    blocks = service.svc._shm._blocks
    assert len(blocks) == held and not service.svc._shm._refs
    assert all(os.path.exists(f"/dev/shm/{name}") for name in blocks)


def test_a_burst_of_ten_10_mb_views_from_several_sensors_loses_none():
    rs = start_service(prefix="test/burst")
    try:
        h, w = 1600, 1600  # 10.24 MB of float32 depth per view
        rng = np.random.default_rng(3)
        depth = rng.uniform(0.5, 1.5, (h, w)).astype(np.float32)
        pose = np.eye(4)
        sent: dict[tuple[str, str], int] = {}

        def sensor(i: int) -> None:  # three sensors a scene, as many as a scene holds
            scene = f"burst{i // 3}"
            with ViewPublisher(scene, f"s{i}", endpoints=[rs.endpoint], prefix="test/burst") as pub:
                sent[scene, f"s{i}"] = pub.publish(depth, 1000.0, 1000.0, 799.5, 799.5, pose, seq=100 + i)
                time.sleep(0.5)

        threads = [threading.Thread(target=sensor, args=(i,)) for i in range(10)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        got = {}
        with GraspClient(endpoints=[rs.endpoint], prefix="test/burst") as c:
            c.instances(wait_s=5)
            for scene in sorted({s for s, _ in sent}):
                n = sum(1 for s, _ in sent if s == scene)
                st = wait_revision(c, scene, n, timeout_s=60)
                assert all(v.shape == (h, w) for v in st.views)
                got.update({(scene, v.sensor): v.seq for v in st.views})
        assert got == sent and len(got) == 10
        assert rs.svc.counters["views_refused"] == 0
    finally:
        rs.svc.stop()


def test_target_by_rank_and_by_point_and_overrides(client, two_scenes):
    first = client.plan("heap-a", deadline_s=120)
    other = next(o for o in first.objects if o.rank == 1)

    def planned(**kw):  # the reply, grasps or not
        try:
            return client.plan("heap-a", deadline_s=120, **kw)
        except NotGraspableError as e:
            return e.reply

    by_rank, by_point = planned(target=1), planned(target=other.centroid)
    assert by_rank.target == by_point.target == other.id
    assert all(g.object_id == other.id for g in by_rank.grasps + by_point.grasps)
    with pytest.raises(InvalidRequestError, match="target") as ei:
        client.plan("heap-a", target=50, deadline_s=120)
    assert ei.value.field == "plan_request.target"
    with pytest.raises(InvalidRequestError, match="nope") as ei:
        client.plan("heap-a", gripper={"nope": 1.0}, deadline_s=120)
    assert ei.value.field == "plan_request.gripper.nope"
    for clearance in (0.01, 0.004):  # the default, then an override: the opening is contact distance + it
        reply = client.plan("heap-a", gripper={"clearance": clearance}, deadline_s=120)
        for g in reply.grasps:
            gap = np.linalg.norm(g.contacts[0] - g.contacts[1])
            assert g.width == pytest.approx(gap + clearance, abs=1e-6)


@pytest.mark.parametrize(
    "file_mode, flags, mode, listen",
    [
        ("client", [], "client", ["tcp/127.0.0.1:7999"]),  # the file's mode (and listen) without --mode
        ("peer", [], "peer", ["tcp/127.0.0.1:7999"]),
        ("client", ["--mode", "peer"], "peer", ["tcp/127.0.0.1:7999"]),  # the flag over the file
        (None, [], "peer", ["tcp/127.0.0.1:7447"]),  # no file: peer on the default endpoint
        (None, ["--mode", "client"], "client", []),  # a client of a router listens nowhere
        (None, ["--mode", "client", "--listen", "tcp/127.0.0.1:7998"], "client", ["tcp/127.0.0.1:7998"]),
    ],
)
def test_zenoh_session_of_an_instance_takes_the_files_mode_unless_mode_is_given(
    tmp_path, file_mode, flags, mode, listen
):
    import json

    from graspsearch.cli import build_parser
    from service.config import from_args
    from service.server import session_config

    argv = ["serve", "--connect", "tcp/127.0.0.1:7997", *flags]
    if file_mode is not None:
        path = tmp_path / "zenoh.json5"
        path.write_text(
            json.dumps({"mode": file_mode, "listen": {"endpoints": ["tcp/127.0.0.1:7999"]},
                        "scouting": {"multicast": {"enabled": False}}})
        )
        argv += ["--zenoh-config", str(path)]
    cfg = from_args(build_parser(argv).parse_args(argv))
    zc = session_config(cfg)
    assert json.loads(zc.get_json("mode")) == mode
    assert json.loads(zc.get_json("listen/endpoints")) == listen
    assert json.loads(zc.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7997"]


def test_status_reports_the_jobs_in_flight_as_the_instance_load(client, two_scenes):
    idle = client.scene_status("heap-a")
    assert (idle.jobs, idle.workers) == (0, 1)
    got = {}
    t = threading.Thread(
        target=lambda: got.setdefault("plan", client.plan("heap-a", seed=4242, deadline_s=120))
    )
    t.start()
    seen = set()
    while t.is_alive():
        seen.add(client.scene_status("heap-a", timeout_s=5.0).jobs)
        time.sleep(0.01)
    t.join(130)
    assert got["plan"].status == "ok" and not got["plan"].cached
    assert 1 in seen and seen <= {0, 1}  # the uncached plan was one job while it ran
    assert client.scene_status("heap-a").jobs == 0


def test_a_plan_with_the_scene_is_never_answered_by_one_without_it(service, client, heap_views):
    from scipy.spatial import cKDTree

    publish(service.endpoint, "with-scene", heap_views[1][1])
    wait_revision(client, "with-scene", 3)
    plain = client.plan("with-scene", deadline_s=120)
    full = client.plan("with-scene", deadline_s=120, with_scene=True)
    assert plain.scene_mesh is None and not plain.cached
    assert not full.cached and full.scene_mesh is not None  # not the cached plain reply
    np.testing.assert_array_equal(full.grasps[0].contacts, plain.grasps[0].contacts)
    m = full.scene_mesh
    assert len(m.labels) == len(m.vertices) > 10000 and m.faces.max() < len(m.vertices)
    ids = {o.id for o in full.objects}
    assert ids <= set(np.unique(m.labels).tolist()) <= ids | {-1, 0}
    # the scene is the one planned on: every contact lies on vertices labelled with the target's id
    dist, idx = cKDTree(m.vertices).query(np.concatenate([g.contacts for g in full.grasps]), k=8)
    assert dist[:, 0].max() < 0.003 and (m.labels[idx] == full.target).mean() > 0.8
    again = client.plan("with-scene", deadline_s=120, with_scene=True)
    assert again.cached and np.array_equal(again.scene_mesh.vertices, m.vertices)
    assert client.plan("with-scene", deadline_s=120).scene_mesh is None
    # a plain request arriving while the same plan with the scene runs joins that job, without the scene
    before = service.svc.counters["plans"]
    got = {}
    t = threading.Thread(
        target=lambda: got.setdefault("full", client.plan("with-scene", seed=99, with_scene=True))
    )
    t.start()
    wait_job(service.svc)
    got["plain"] = client.plan("with-scene", seed=99, deadline_s=120)
    t.join(130)
    assert got["full"].scene_mesh is not None and not got["full"].cached
    assert got["plain"].scene_mesh is None and not got["plain"].cached
    assert service.svc.counters["plans"] == before + 1
