"""Client logic against scripted instances: round-robin, failover within the deadline, typed errors.

The scripted instances are plain zenoh queryables and liveliness tokens on the documented keys; they test
the client's choice of instance and its error translation only (the real service is in test_service.py).
"""

from __future__ import annotations

import json
import threading
import time
from collections import Counter

import numpy as np
import pytest
import zenoh
from conftest import free_port

from client import (
    GraspClient,
    InvalidRequestError,
    NoServiceError,
    NotGraspableError,
    PlanTimeoutError,
    ServiceError,
    UnknownSceneError,
    ViewPublisher,
    keys,
)
from client.client import zenoh_config
from client.errors import ERROR_CODES, error_from_reply
from client.protocol import (
    ErrorReply,
    PlanReply,
    PlanRequest,
    StatusReply,
    StatusRequest,
    ViewMsg,
    decode,
    encode,
)

PREFIX = "test/fake"


class Instance:
    """A scripted instance: ``behaviour(request) -> bytes | ErrorReply | None`` (None: finalise silently)."""

    def __init__(
        self, session: zenoh.Session, name: str, behaviour, jobs: int | None = None, holds: bool = True
    ) -> None:
        self.name = name
        self.calls: list[PlanRequest] = []
        self.encodings: list[str] = []  # of the queries' payloads
        self.behaviour = behaviour
        self.jobs = jobs  # the load its status replies report (None: no status queryable)
        self.holds = holds  # False: it holds no view of any scene (status answers unknown_scene)
        self.status_asked: list[tuple[str, str]] = []  # (key, encoding) of each status query
        self._q = session.declare_queryable(keys.plan_all(PREFIX, name), self._on_query)
        self._status = None
        if jobs is not None:
            self._status = session.declare_queryable(keys.status_all(PREFIX, name), self._on_status)
        self._token = session.liveliness().declare_token(keys.alive_key(PREFIX, name))

    def _on_status(self, query: zenoh.Query) -> None:
        req = decode(query.payload.to_bytes(), expect=StatusRequest)
        self.status_asked.append((str(query.key_expr), str(query.encoding)))
        with query:
            if not self.holds:
                err = ErrorReply(
                    "unknown_scene", f"no view of {req.scene}", "scene", req.scene, instance=self.name
                )
                query.reply_err(encode(err))
                return
            st = StatusReply(scene=req.scene, revision=4, instance=self.name, jobs=self.jobs, workers=2)
            query.reply(keys.status_key(PREFIX, self.name, req.scene), encode(st))

    def _on_query(self, query: zenoh.Query) -> None:
        req = decode(query.payload.to_bytes(), expect=PlanRequest)
        self.encodings.append(str(query.encoding))
        self.calls.append(req)
        out = self.behaviour(req)
        with query:
            if isinstance(out, ErrorReply):
                query.reply_err(encode(out))
            elif out is not None:
                query.reply(query.key_expr, out)

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._q.undeclare()
            if self._status is not None:
                self._status.undeclare()
            self._token = None


def ok_reply(name: str):
    return lambda req: encode(
        PlanReply(scene=req.scene, status="ok", instance=name, request_id=req.request_id)
    )


@pytest.fixture()
def cell():
    """A peer session listening on a free port (instances live here) and a client connected to it."""
    port = free_port()
    host = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    made: list[Instance] = []

    def add(name, behaviour, jobs=None, holds=True):
        made.append(Instance(host, name, behaviour, jobs, holds))
        return made[-1]

    c = GraspClient(endpoints=[f"tcp/127.0.0.1:{port}"], prefix=PREFIX)
    yield c, add
    c.close()
    for i in made:
        i.close()
    host.close()


def wait_instances(c: GraspClient, n: int) -> list[str]:
    end = time.monotonic() + 5
    while len(c.instances()) < n and time.monotonic() < end:
        time.sleep(0.01)
    return c.instances()


def test_queries_are_spread_round_robin(cell):
    c, add = cell
    a, b = add("a", ok_reply("a")), add("b", ok_reply("b"))
    assert wait_instances(c, 2) == ["a", "b"]
    got = Counter(c.plan("s", deadline_s=5).instance for _ in range(6))
    assert got == {"a": 3, "b": 3}
    assert len(a.calls) == len(b.calls) == 3


def test_a_silent_instance_is_skipped_within_the_deadline(cell):
    c, add = cell
    add("a", lambda req: None)  # finalises the query without a reply, like an instance that died mid-query
    add("b", ok_reply("b"))
    wait_instances(c, 2)
    for _ in range(4):
        assert c.plan("s", deadline_s=5).instance == "b"


def test_retryable_errors_move_on_and_others_are_raised(cell):
    c, add = cell
    add("a", lambda req: ErrorReply("worker_crashed", "died twice", instance="a"))
    add("b", ok_reply("b"))
    wait_instances(c, 2)
    assert {c.plan("s", deadline_s=5).instance for _ in range(4)} == {"b"}


@pytest.mark.parametrize(
    "code, exc",
    [
        ("unknown_scene", UnknownSceneError),
        ("invalid_field", InvalidRequestError),
        ("deadline_exceeded", PlanTimeoutError),
        ("stale_view", ServiceError),
    ],
)
def test_error_replies_become_typed_errors(cell, code, exc):
    c, add = cell
    add("a", lambda req: ErrorReply(code, f"because {code}", field="plan_request.k", instance="a"))
    wait_instances(c, 1)
    with pytest.raises(exc, match=code):
        c.plan("s", deadline_s=5)


def test_not_graspable_carries_counts_and_reason(cell):
    c, add = cell
    reply = PlanReply(
        scene="s", status="not_graspable", rejected={"collision": 5, "unreachable": 2}, reason="why"
    )
    add("a", lambda req: encode(reply))
    wait_instances(c, 1)
    with pytest.raises(NotGraspableError) as ei:
        c.plan("s", deadline_s=5)
    assert ei.value.rejected == {"collision": 5, "unreachable": 2}
    assert ei.value.reason == "why" and ei.value.status == "not_graspable"
    assert "collision=5" in str(ei.value)


def test_every_instance_silent_ends_in_a_timeout_at_the_deadline(cell):
    c, add = cell
    add("a", lambda req: time.sleep(0.3))  # answers nothing, slowly
    wait_instances(c, 1)
    t0 = time.monotonic()
    with pytest.raises(PlanTimeoutError):
        c.plan("s", deadline_s=1.0)
    assert 0.9 < time.monotonic() - t0 < 1.6


def test_request_carries_the_arguments_and_a_budget_inside_the_deadline(cell):
    c, add = cell
    a = add("a", ok_reply("a"))
    wait_instances(c, 1)
    c.plan("s", k=5, target=[0.1, 0.2, 0.3], deadline_s=2.0, gripper={"max_opening": 0.07}, seed=4)
    req = a.calls[-1]
    assert req.scene == "s" and req.k == 5 and req.seed == 4 and req.gripper == {"max_opening": 0.07}
    np.testing.assert_array_equal(req.target, [0.1, 0.2, 0.3])
    assert 1.0 <= req.deadline_s < 2.0
    c.plan("s", target=2, deadline_s=2.0)
    assert a.calls[-1].target == 2


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"scene": "a/b"}, "scene"),
        ({"k": 0}, "k"),
        ({"k": 10**9}, "k"),
        ({"deadline_s": -1.0}, "deadline_s"),
        ({"target": [0.0, float("nan"), 0.0]}, "target"),
        ({"target": -2}, "target"),
    ],
)
def test_bad_arguments_are_refused_before_sending(cell, kw, field):
    c, add = cell
    a = add("a", ok_reply("a"))
    wait_instances(c, 1)
    args = {"scene": "s", **kw}
    with pytest.raises(InvalidRequestError) as ei:
        c.plan(args.pop("scene"), **args)
    assert ei.value.field == field and isinstance(ei.value, ValueError)
    assert a.calls == []


def test_instances_follow_liveliness(cell):
    c, add = cell
    a = add("a", ok_reply("a"))
    assert wait_instances(c, 1) == ["a"]
    a.close()
    end = time.monotonic() + 5
    while c.instances() and time.monotonic() < end:
        time.sleep(0.01)
    assert c.instances() == []
    with pytest.raises(NoServiceError):
        c.plan("s", deadline_s=1.0)


def test_concurrent_plans_from_threads_all_answered(cell):
    c, add = cell
    add("a", ok_reply("a"))
    add("b", ok_reply("b"))
    wait_instances(c, 2)
    results: list[str] = []
    ths = [
        threading.Thread(target=lambda: results.append(c.plan("s", deadline_s=5).instance)) for _ in range(20)
    ]
    for t in ths:
        t.start()
    for t in ths:
        t.join(30)  # each plan is bounded by its 5 s deadline
    assert not any(t.is_alive() for t in ths)
    assert len(results) == 20 and set(results) == {"a", "b"}


def test_every_error_code_maps_to_a_documented_class():
    for code in ERROR_CODES:
        e = error_from_reply(code, "m", "f", "i")
        assert isinstance(e, ServiceError | PlanTimeoutError)
        assert code in str(e)


def test_plans_go_to_the_least_loaded_instance_and_ties_keep_round_robin(cell):
    c, add = cell
    busy = add("a", ok_reply("a"), jobs=6)  # 3 jobs per worker
    idle = add("b", ok_reply("b"), jobs=0)
    add("c", ok_reply("c"))  # answers no load probe: tried last
    assert wait_instances(c, 3) == ["a", "b", "c"]
    assert {c.plan("s", deadline_s=5).instance for _ in range(6)} == {"b"}
    busy.jobs = 0  # now a tie between a and b: round-robin between them, c still last
    assert Counter(c.plan("s", deadline_s=5).instance for _ in range(6)) == {"a": 3, "b": 3}
    idle.jobs = busy.jobs = 1
    c.balance = False  # plain round-robin over all three
    assert Counter(c.plan("s", deadline_s=5).instance for _ in range(6)) == {"a": 2, "b": 2, "c": 2}


def test_each_publisher_draws_its_own_session_and_numbers_seq_from_zero():
    """Views carry the publisher's random session id (16 hex characters) and seq 0, 1, ... within it."""
    port = free_port()
    host = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    got: list = []
    key = keys.view_key(PREFIX, "s", "cam")
    encodings: list[str] = []

    def on_view(sample: zenoh.Sample) -> None:
        got.append(sample.payload.to_bytes())
        encodings.append(str(sample.encoding))

    sub = host.declare_subscriber(key, on_view)
    try:
        depth, pose = np.full((4, 4), 0.5, np.float32), np.eye(4)
        sessions = []
        for _ in range(2):
            with ViewPublisher("s", "cam", endpoints=[f"tcp/127.0.0.1:{port}"], prefix=PREFIX) as pub:
                time.sleep(0.1)
                assert [pub.publish(depth, 50.0, 50.0, 1.5, 1.5, pose) for _ in range(3)] == [0, 1, 2]
                sessions.append(pub.session_id)
                end = time.monotonic() + 5
                while len(got) < 3 * len(sessions) and time.monotonic() < end:
                    time.sleep(0.01)
        views = [decode(b, expect=ViewMsg) for b in got]
        assert [(v.session, v.seq) for v in views] == [(s, i) for s in sessions for i in range(3)]
        assert set(encodings) == {"application/msgpack"}
        assert all(len(s) == 16 and int(s, 16) >= 0 for s in sessions) and sessions[0] != sessions[1]
    finally:
        sub.undeclare()
        host.close()


def test_a_view_published_with_no_subscriber_is_named_and_the_first_view_waits_for_one():
    """A declared publisher sends only where a subscriber matches: the first view of each sensor waits up
    to match_timeout_s for one, and ``unmatched`` names the sensors whose latest view found none."""
    port = free_port()
    router = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"], mode="router"))
    depth, pose = np.full((4, 4), 0.5, np.float32), np.eye(4)
    got: list[bytes] = []
    try:
        ep = [f"tcp/127.0.0.1:{port}"]
        with ViewPublisher("s", endpoints=ep, prefix=PREFIX, match_timeout_s=0.3) as pub:
            t0 = time.monotonic()
            pub.publish(depth, 50.0, 50.0, 1.5, 1.5, pose, sensor="cam")
            assert time.monotonic() - t0 >= 0.3  # it waited for a subscriber, and none came
            assert pub.unmatched == {"cam"}
            t0 = time.monotonic()
            pub.publish(depth, 50.0, 50.0, 1.5, 1.5, pose, sensor="side")  # no second wait in vain
            assert time.monotonic() - t0 < 0.25 and pub.unmatched == {"cam", "side"}
            sub_session = zenoh.open(zenoh_config(endpoints=ep))
            sub = sub_session.declare_subscriber(
                keys.views_all(PREFIX), lambda sample: got.append(sample.payload.to_bytes())
            )
            try:
                assert pub.wait_matched("cam", timeout_s=5.0) and pub.wait_matched("side", timeout_s=5.0)
                pub.publish(depth, 50.0, 50.0, 1.5, 1.5, pose, sensor="cam")
                pub.publish(depth, 50.0, 50.0, 1.5, 1.5, pose, sensor="side")
                assert pub.unmatched == set()
                t0 = time.monotonic()
                pub.publish(depth, 50.0, 50.0, 1.5, 1.5, pose, sensor="cam2")  # a new sensor, matched at once
                assert time.monotonic() - t0 < 0.3 and pub.unmatched == set()
                end = time.monotonic() + 5
                while len(got) < 3 and time.monotonic() < end:
                    time.sleep(0.01)
                assert sorted(decode(b, expect=ViewMsg).sensor_id for b in got) == ["cam", "cam2", "side"]
            finally:
                sub.undeclare()
                sub_session.close()
        with pytest.raises(ValueError, match="match_timeout_s"):
            ViewPublisher("s", endpoints=ep, prefix=PREFIX, match_timeout_s=-1)
    finally:
        router.close()


def test_status_of_every_instance_with_one_wildcard_query(cell):
    """status() asks svc/*/status/SCENE once; each instance answers on its own key (one that holds no
    view of the scene with unknown_scene), and every answer comes back, typed, sorted by instance."""
    c, add = cell
    made = [
        add("b", ok_reply("b"), jobs=2),
        add("a", ok_reply("a"), jobs=1),
        add("c", None, jobs=0, holds=False),
    ]
    assert wait_instances(c, 3) == ["a", "b", "c"]
    got = c.status("heap-1", timeout_s=5)
    assert [(s.instance, s.revision, s.jobs) for s in got] == [("a", 4, 1), ("b", 4, 2), ("c", 0, 0)]
    assert all(isinstance(s, StatusReply) and s.scene == "heap-1" for s in got)
    assert got[2].views == () and got[2].workers == 0  # holds no view: revision 0, nothing held
    # one wildcard query reached each instance, with the msgpack encoding
    assert [i.status_asked for i in made] == [[(f"{PREFIX}/svc/*/status/heap-1", "application/msgpack")]] * 3
    with pytest.raises(InvalidRequestError):
        c.status("a/b")


def test_queries_declare_the_msgpack_encoding(cell):
    c, add = cell
    inst = add("a", ok_reply("a"))
    wait_instances(c, 1)
    c.plan("heap-1", deadline_s=5)
    assert inst.encodings == ["application/msgpack"]


def test_default_zenoh_config_reassembles_no_more_than_the_protocol_allows(tmp_path):
    """The safe default bounds zenoh's reassembly at the protocol's limit plus framing (zenoh's own default
    is 1 GiB); a config file keeps its own value."""
    from client.protocol import MAX_MESSAGE_BYTES

    key = "transport/link/rx/max_message_size"
    assert json.loads(zenoh_config().get_json(key)) == MAX_MESSAGE_BYTES + 64 * 1024
    connecting = zenoh_config(endpoints=["tcp/127.0.0.1:7447"])
    assert json.loads(connecting.get_json(key)) == MAX_MESSAGE_BYTES + 64 * 1024
    f = tmp_path / "z.json5"
    f.write_text('{"mode": "client", "transport": {"link": {"rx": {"max_message_size": 1048576}}}}')
    assert json.loads(zenoh_config(str(f)).get_json(key)) == 1048576


def test_the_package_names_resolve_lazily_and_plan_files_need_no_zenoh():
    """Every public name of ``client`` resolves to its module's object; reading plan files (what the local
    commands do) loads neither zenoh nor the client's session code."""
    import subprocess
    import sys

    import client

    assert set(client.__all__) == set(client._WHERE)
    for name in client.__all__:
        obj = getattr(client, name)
        assert getattr(__import__(f"client.{client._WHERE[name]}", fromlist=[name]), name) is obj
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        client.nope  # noqa: B018
    code = (
        "import sys, client.planfile, client.protocol; "
        "print('zenoh' in sys.modules, 'client.client' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]
