"""The secure cell on loopback: TLS only, mutual TLS with per-role certificates, and the router's ACL.

A router runs from ``deploy/zenoh/router-secure.json5`` in a child process (``graspsearch router``); the
roles are client sessions opened from their ``deploy/zenoh/*-secure.json5`` files. Only the endpoints
(127.0.0.1 and a free port) and the certificate paths (a temporary directory filled by
``deploy/make-dev-certs``) are overridden; the TLS settings and the ACL are the shipped ones.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from client import GraspClient, keys
from client.errors import NoServiceError
from graspsearch.bench.cell import free_port, spawn_router, wait_until

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
PREFIX = keys.DEFAULT_PREFIX
INSTANCE = "inst-1"
SCENE = "heap-1"
ROLES = ("service", "sensor", "controller")
WAIT_S = 1.0  # how long to wait for a message that must NOT arrive (loopback delivers in < 10 ms)




def make_certs(directory: Path) -> Path:
    subprocess.run([str(DEPLOY / "make-dev-certs"), str(directory), "--test-extras"], check=True,
                   capture_output=True, timeout=60)
    return directory


def secure_router_argv(certs: Path, port: int) -> list[str]:
    """``graspsearch router`` arguments: the shipped secure config, on 127.0.0.1:port, with ``certs``."""
    return [
        "--config", str(DEPLOY / "zenoh" / "router-secure.json5"),
        "--cfg", f"listen/endpoints:{json.dumps([f'tls/127.0.0.1:{port}'])}",
        "--cfg", f"transport/link/tls/root_ca_certificate:{json.dumps(str(certs / 'router' / 'ca.crt'))}",
        "--cfg", f"transport/link/tls/listen_certificate:{json.dumps(str(certs / 'router' / 'router.crt'))}",
        "--cfg", f"transport/link/tls/listen_private_key:{json.dumps(str(certs / 'router' / 'router.key'))}",
    ]


def role_config(role: str, port: int, certs: Path, *, cert: str | None = None, ca: str = "ca",
                secure: bool = True, endpoint: str | None = None) -> zenoh.Config:
    """The shipped config of ``role`` pointed at 127.0.0.1:port, presenting certificate ``cert`` (its own
    directory's, from ``make-dev-certs``) and trusting the CA ``ca`` (the cell's copy in that directory)."""
    name = f"{role}-secure.json5" if secure else f"{role}.json5"
    config = zenoh.Config.from_file(str(DEPLOY / "zenoh" / name))
    proto = "tls" if secure else "tcp"
    config.insert_json5("connect/endpoints", json.dumps([endpoint or f"{proto}/127.0.0.1:{port}"]))
    if secure:
        cert = cert or role
        root = certs / cert / "ca.crt" if ca == "ca" else certs / ca / f"{ca}.crt"
        config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(root)))
        own = certs / cert
        config.insert_json5("transport/link/tls/connect_certificate", json.dumps(str(own / f"{cert}.crt")))
        config.insert_json5("transport/link/tls/connect_private_key", json.dumps(str(own / f"{cert}.key")))
    return config


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """``(port, certs)`` of a secure router running for the whole module."""
    certs = make_certs(tmp_path_factory.mktemp("certs"))
    port = free_port()
    proc, endpoints = spawn_router(secure_router_argv(certs, port))
    assert endpoints == [f"tls/127.0.0.1:{port}"]
    yield port, certs
    proc.terminate()
    assert proc.wait(timeout=10) == 0


@pytest.fixture
def open_role(cell):
    """``open_role(role, cert=None)`` opens a client session; all are closed after the test."""
    port, certs = cell
    sessions = []

    def open_(role: str, cert: str | None = None) -> zenoh.Session:
        session = zenoh.open(role_config(role, port, certs, cert=cert))
        sessions.append(session)
        return session

    yield open_
    for s in sessions:
        s.close()


class Instance:
    """A genuine service instance: views received, queries counted, liveliness token held."""

    def __init__(self, session: zenoh.Session, name: str = INSTANCE, answer: bytes = b"plan") -> None:
        self.views: list[tuple[str, bytes]] = []
        self.queries: list[str] = []
        self.got_view = threading.Event()
        self.session = session
        self.sub = session.declare_subscriber(keys.views_all(PREFIX), self._on_view)
        self.plan = session.declare_queryable(keys.plan_all(PREFIX, name), self._answer(answer))
        self.status = session.declare_queryable(keys.status_all(PREFIX, name), self._answer(b"status"))
        self.delete = session.declare_queryable(keys.delete_all(PREFIX, name), self._answer(b"deleted"))
        self.token = session.liveliness().declare_token(keys.alive_key(PREFIX, name))

    def _on_view(self, sample: zenoh.Sample) -> None:
        self.views.append((str(sample.key_expr), sample.payload.to_bytes()))
        self.got_view.set()

    def _answer(self, payload: bytes):
        def reply(query: zenoh.Query) -> None:
            self.queries.append(str(query.key_expr))
            with query:
                query.reply(query.key_expr, payload)

        return reply


def get_ok(session: zenoh.Session, key: str, timeout_s: float = 2.0) -> list[bytes]:
    """Payloads of the ok replies to a get on ``key`` (no reply at all gives [])."""
    return [r.ok.payload.to_bytes() for r in session.get(key, timeout=timeout_s) if r.ok is not None]


def alive(session: zenoh.Session) -> set[str]:
    replies = session.liveliness().get(keys.alive_all(PREFIX), timeout=2.0)
    return {str(r.ok.key_expr) for r in replies if r.ok is not None}


def settle(predicate) -> bool:
    """``predicate`` polled every 20 ms for up to 5 s (declarations propagate)."""
    return wait_until(predicate, 5.0, 0.02)


def test_each_role_can_do_its_job(open_role):
    inst = Instance(open_role("service"))
    sensor, controller = open_role("sensor"), open_role("controller")
    refusals: list[bytes] = []
    got_refusal = threading.Event()

    def on_error(sample):
        refusals.append(sample.payload.to_bytes())
        got_refusal.set()

    errors_sub = sensor.declare_subscriber(keys.errors_all(PREFIX), on_error)
    assert settle(lambda: alive(controller) == {keys.alive_key(PREFIX, INSTANCE)})
    view = bytes(range(256)) * 4096  # 1 MiB, fragmented
    sensor.put(keys.view_key(PREFIX, SCENE, "cam_a"), view, congestion_control=zenoh.CongestionControl.BLOCK)
    assert inst.got_view.wait(5.0)
    assert inst.views == [(keys.view_key(PREFIX, SCENE, "cam_a"), view)]
    assert get_ok(controller, keys.plan_key(PREFIX, INSTANCE, SCENE)) == [b"plan"]
    assert get_ok(controller, keys.status_key(PREFIX, INSTANCE, SCENE)) == [b"status"]
    errors = inst.session.declare_publisher(keys.errors_key(PREFIX, INSTANCE))  # as the service does

    def refuse() -> bool:  # repeated until the sensor's subscriber has reached the router
        errors.put(b"view refused: bad shape")
        return got_refusal.wait(0.1)

    assert settle(refuse)
    assert set(refusals) == {b"view refused: bad shape"}
    del errors_sub


def test_a_sensor_cannot_query_plans_or_status(open_role):
    inst = Instance(open_role("service"))
    sensor, controller = open_role("sensor"), open_role("controller")
    assert settle(lambda: get_ok(controller, keys.plan_key(PREFIX, INSTANCE, SCENE), 0.5) == [b"plan"])
    before = len(inst.queries)
    assert get_ok(sensor, keys.plan_key(PREFIX, INSTANCE, SCENE), WAIT_S) == []
    assert get_ok(sensor, keys.status_key(PREFIX, INSTANCE, SCENE), WAIT_S) == []
    assert alive(sensor) == set()
    assert len(inst.queries) == before  # the query never reached the service


def test_only_sensors_can_publish_views(open_role):
    inst = Instance(open_role("service"))
    sensor = open_role("sensor")
    others = [open_role("controller"), open_role("sensor", "intruder"), open_role("service")]
    genuine = keys.view_key(PREFIX, SCENE, "cam_a")

    def first_view_arrives() -> bool:  # the service's subscriber has reached the router
        sensor.put(genuine, b"genuine", congestion_control=zenoh.CongestionControl.BLOCK)
        return inst.got_view.wait(0.1)

    assert settle(first_view_arrives)
    time.sleep(0.3)  # the other sessions' declarations settle too
    n = len(inst.views)
    for session in others:
        session.put(keys.view_key(PREFIX, SCENE, "forged"), b"forged",
                    congestion_control=zenoh.CongestionControl.BLOCK)
    sensor.put(genuine, b"last", congestion_control=zenoh.CongestionControl.BLOCK)
    assert settle(lambda: len(inst.views) == n + 1)
    time.sleep(WAIT_S)  # anything forged would have arrived by now
    assert inst.views == [(genuine, b"genuine")] * n + [(genuine, b"last")]


def test_only_a_controller_can_delete_views(open_role):
    """The delete keys (every instance forgets a scene, or one sensor's view) are a controller's: a sensor,
    a service and a certificate named in no ACL get no reply, and their queries never reach the instance."""
    inst = Instance(open_role("service"))
    controller = open_role("controller")
    scene_key = keys.delete_key(PREFIX, "*", SCENE)
    view_key = keys.delete_key(PREFIX, INSTANCE, SCENE, "cam_a")
    assert settle(lambda: get_ok(controller, scene_key, 0.5) == [b"deleted"])
    assert get_ok(controller, view_key) == [b"deleted"]
    n = len(inst.queries)
    for role, cert in (("sensor", None), ("sensor", "intruder"), ("service", None)):
        other = open_role(role, cert)
        time.sleep(0.2)  # its declarations settle
        assert get_ok(other, scene_key, WAIT_S) == [] and get_ok(other, view_key, WAIT_S) == [], (role, cert)
    assert inst.queries[n:] == []


@pytest.mark.parametrize("impostor", [("sensor", None), ("controller", None), ("service", "intruder")])
def test_an_impostor_cannot_answer_plan_queries_or_pose_as_an_instance(open_role, impostor):
    inst = Instance(open_role("service"))
    controller = open_role("controller")
    fake = Instance(open_role(*impostor), name="fake", answer=b"forged plan")
    forged = Instance(open_role(*impostor), name=INSTANCE, answer=b"forged plan")  # on the genuine keys
    assert settle(lambda: get_ok(controller, keys.plan_key(PREFIX, INSTANCE, SCENE), 0.5) == [b"plan"])
    time.sleep(0.5)  # the impostors' declarations, made after the genuine ones, settle too
    assert alive(controller) == {keys.alive_key(PREFIX, INSTANCE)}
    assert get_ok(controller, keys.plan_key(PREFIX, "fake", SCENE), WAIT_S) == []
    assert get_ok(controller, keys.status_key(PREFIX, "fake", SCENE), WAIT_S) == []
    for _ in range(5):
        assert get_ok(controller, keys.plan_key(PREFIX, INSTANCE, SCENE)) == [b"plan"]
    assert fake.queries == [] and forged.queries == []
    assert inst.queries  # the genuine one answered


@pytest.mark.parametrize(
    ("case", "overrides"),
    [
        ("no client certificate", {"transport/link/tls/connect_certificate": "null",
                                   "transport/link/tls/connect_private_key": "null",
                                   "transport/link/tls/enable_mtls": "false"}),
        ("mutual TLS not enabled on the client", {"transport/link/tls/enable_mtls": "false"}),
        ("certificate of another CA", {"cert": "other-controller"}),
        ("router not trusted by the client", {"ca": "other-ca"}),
        ("plain tcp to the TLS port", {"secure": False}),
    ],
)
def test_a_client_without_a_valid_certificate_cannot_connect(cell, case, overrides):
    port, certs = cell
    kwargs = {k: v for k, v in overrides.items() if "/" not in k}
    config = role_config("controller", port, certs, **kwargs)
    for key, value in overrides.items():
        if "/" in key:
            config.insert_json5(key, value)
    config.insert_json5("scouting/timeout", "1000")
    config.insert_json5("connect/timeout_ms", "1000")
    started = time.monotonic()
    with pytest.raises(zenoh.ZError):
        zenoh.open(config).close()
    assert time.monotonic() - started < 15.0, case


def shipped_copy(role: str, port: int, certs: Path, out: Path) -> Path:
    """The shipped secure config of ``role`` with only the router address and the certificate directory
    replaced (for commands that take a config file)."""
    text = (DEPLOY / "zenoh" / f"{role}-secure.json5").read_text()
    assert text.count("tls/graspsearch-router:7447") == 1 and "/etc/graspsearch/certs/" in text
    text = text.replace("tls/graspsearch-router:7447", f"tls/127.0.0.1:{port}")
    path = out / f"{role}-secure.json5"
    path.write_text(text.replace("/etc/graspsearch/certs/", f"{certs}/"))
    return path


class Serve:
    """``graspsearch serve`` in a child process; waits for its "serving" log line."""

    def __init__(self, config: Path, store: Path, instance: str) -> None:
        env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE", OMP_NUM_THREADS="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "graspsearch.cli", "serve", "--mode", "client", "--instance", instance,
             "--workers", "1", "--zenoh-config", str(config), "--store", str(store)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
        self.lines: list[str] = []
        self.serving = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()
        if not self.serving.wait(120):
            self.stop()
            raise RuntimeError("graspsearch serve did not start:\n" + "".join(self.lines[-20:]))

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)
            if '"event": "serving"' in line:
                self.serving.set()

    def stop(self) -> int:
        self.proc.terminate()
        return self.proc.wait(timeout=60)


def test_the_real_service_sensors_and_client_work_through_the_secure_router(cell, tmp_path):
    """``graspsearch serve`` and ``graspsearch sensors`` with their shipped secure configs, GraspClient
    with the controller's; a client holding the sensor's certificate finds no instance; after a restart
    the instance answers from its view store without the sensors publishing again."""
    port, certs = cell
    files = {role: shipped_copy(role, port, certs, tmp_path) for role in ROLES}
    store = tmp_path / "views"
    serve = Serve(files["service"], store, "real-a")
    try:
        sensors = subprocess.run(
            [sys.executable, "-m", "graspsearch.cli", "sensors", "--scene", SCENE, "--seed", "3",
             "--zenoh-config", str(files["sensor"])],
            capture_output=True, text=True, timeout=300, env=dict(os.environ, OMP_WAIT_POLICY="PASSIVE"))
        assert sensors.returncode == 0, sensors.stderr
        with GraspClient(str(files["controller"])) as client:
            assert client.instances(wait_s=5.0) == ["real-a"]
            plan = client.plan(SCENE, k=2, deadline_s=120.0)
            assert plan.status == "ok" and 1 <= len(plan.grasps) <= 2 and plan.instance == "real-a"
            assert len(plan.views) == 3
        with GraspClient(str(files["sensor"])) as wrong:
            assert wrong.instances(wait_s=WAIT_S) == []
            with pytest.raises(NoServiceError):
                wrong.plan(SCENE, k=1, deadline_s=WAIT_S)
        assert serve.stop() == 0
        assert len(list(store.glob("*.view"))) == 3
        serve = Serve(files["service"], store, "real-a")
        with GraspClient(str(files["controller"])) as client:
            assert client.instances(wait_s=5.0) == ["real-a"]
            again = client.plan(SCENE, k=2, deadline_s=120.0)
            assert again.status == "ok" and sorted(again.views) == sorted(plan.views)
            with GraspClient(str(files["sensor"])) as wrong:  # the ACL keeps deletes from a sensor
                assert wrong.delete(SCENE, timeout_s=WAIT_S) == []
            assert len(client.scene_status(SCENE).views) == 3
            one = sorted(again.views)[0][0]
            (after,) = client.delete(SCENE, one)  # through the secure router, as a controller
            assert sorted(v.sensor for v in after.views) == sorted(s for s, _ in again.views if s != one)
            assert settle(lambda: len(list(store.glob("*.view"))) == 2)  # and from the store
    finally:
        serve.stop()
