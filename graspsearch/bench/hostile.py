"""`graspsearch bench hostile [--json FILE]`: the service against hostile and faulty sensors and clients.

A service (``graspsearch serve``, its own process, a durable store in a temporary directory) listens on a
free 127.0.0.1 port; nothing is sent anywhere else.  Three real sensors publish the views of a simulated
heap into the scene ``heap-real`` (again before each ordinary plan, as live sensors do).  Then each attack
of issue 13 runs, and after each an ordinary uncached plan of ``heap-real`` is asked for:

1. ``one_more_sensor``: one tiny valid view under a fourth sensor name in ``heap-real``;
2. ``seq_lockout``: a view for the real ``sensor0`` with seq 2**63 - 1, then the real sensor goes on, and
   a sensor whose clock stepped back (a new publisher session counting from 0) publishes;
3. ``many_sensors``: tiny views under ``--sensors`` distinct sensor names in one scene (each held view costs
   file descriptors and a shared-memory block), then that scene's status must still decode;
   ``many_scenes``: one tiny view in each of ``--scenes`` scenes (the store must stay bounded);
4. ``abandoned_burst``: ``--burst`` plan requests with distinct seeds and a 0.5 s deadline, given up by
   their caller, then at once the ordinary plan (``ms_plan_after_burst``);
   ``override_bounds``: plans with per-request overrides far beyond any sensible value;
5. ``oversize_put``: ``--big-puts`` puts of ``--big-mb`` MB each on a view key: beyond the transport's
   message limit, they must never reach the service (no refusal is published for them) and its memory
   must stay bounded;
6. ``restart_with_store``: the service restarts on its store: its store holds at most the service's
   budgets, and the real scene is plannable at once with its three real views;
7. ``long_names``: views on keys whose scene or sensor name is longer than the protocol allows: every error
   message published about them must decode.

Printed and written (``--json``): ``attacks``; ``survived`` (attacks after which the service process
lives, a new session connects to it and it answers); ``plannable_after_each`` (attack -> the ordinary
plan after it was answered with a plan); ``max_rss_mb`` and ``max_fds`` (of the service process, sampled
every 20 ms); ``lost_valid_views`` (real views published but not held); ``ms_plan_after_burst``;
``ms_plan_ordinary`` (median of ``--ordinary`` uncached plans before the attacks); ``detail`` (per
attack: its own check, what it sent, what came back).

Goals: ``survived == attacks``, every ``plannable_after_each`` true, ``lost_valid_views == 0``,
``ms_plan_after_burst <= 2 * ms_plan_ordinary``.  Exit status 0 when every goal is met, else 1.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from ._report import write_json
from .cell import free_port, start_service, wait_until

PREFIX = "bench/hostile"
SCENE = "heap-real"
KEYS = ("attacks", "survived", "plannable_after_each", "max_rss_mb", "max_fds", "lost_valid_views",
        "ms_plan_after_burst", "ms_plan_ordinary")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as one JSON object")
    parser.add_argument("--sensors", type=int, default=2000, help="sensor names in many_sensors (2000)")
    parser.add_argument("--scenes", type=int, default=3000, help="scenes in many_scenes (3000)")
    parser.add_argument("--burst", type=int, default=200, help="abandoned plan requests (200)")
    parser.add_argument("--big-puts", type=int, default=4, help="oversized puts (4)")
    parser.add_argument("--big-mb", type=int, default=150, help="size of each oversized put, MB (150)")
    parser.add_argument("--workers", type=int, default=1, help="service worker processes (1)")
    parser.add_argument("--ordinary", type=int, default=3, help="ordinary plans timed before the attacks (3)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the real heap (1)")
    parser.add_argument(
        "--config", metavar="FILE", help="service config file given to graspsearch serve (its budgets)"
    )
    parser.add_argument(
        "--only", action="append", metavar="ATTACK", help="run only this attack (repeatable)"
    )


# ------------------------------------------------------------------------------------- measurement
def _proc_status(pid: int, key: str) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def rss_mb(pid: int) -> float | None:
    """Resident memory of process ``pid``, MB (``VmRSS`` of /proc), None when it is gone."""
    kb = _proc_status(pid, "VmRSS")
    return None if kb is None else kb / 1024.0


def fd_limit(pid: int) -> int:
    """The soft limit of open files of process ``pid`` (its /proc limits), or this process's."""
    try:
        with open(f"/proc/{pid}/limits") as f:
            for line in f:
                if line.startswith("Max open files"):
                    return int(line.split()[3])
    except (OSError, ValueError, IndexError):
        pass
    import resource

    return resource.getrlimit(resource.RLIMIT_NOFILE)[0]


def fd_count(pid: int) -> int | None:
    """Open file descriptors of process ``pid`` (entries of /proc/PID/fd), None when it is gone."""
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


class Sampler:
    """Samples the RSS and descriptor count of one process every ``period_s`` in a thread.

    ``pid`` may be changed (a restarted service); :meth:`window` starts a new per-attack window.
    """

    def __init__(self, pid: int, period_s: float = 0.02) -> None:
        self.pid = pid
        self.period_s = period_s
        self.max_rss_mb = 0.0
        self.max_fds = 0
        self.window_rss_mb = 0.0
        self.window_fds = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="hostile-sampler", daemon=True)
        self._thread.start()

    def sample(self) -> None:
        rss, fds = rss_mb(self.pid), fd_count(self.pid)
        with self._lock:
            if rss is not None:
                self.max_rss_mb = max(self.max_rss_mb, rss)
                self.window_rss_mb = max(self.window_rss_mb, rss)
            if fds is not None:
                self.max_fds = max(self.max_fds, fds)
                self.window_fds = max(self.window_fds, fds)

    def window(self) -> tuple[float, int]:
        """``(max RSS MB, max fds)`` since the last call, and a new window from now."""
        self.sample()
        with self._lock:
            out = (self.window_rss_mb, self.window_fds)
            self.window_rss_mb, self.window_fds = rss_mb(self.pid) or 0.0, fd_count(self.pid) or 0
        return out

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.sample()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


# ------------------------------------------------------------------------------------------ messages
def tiny_view(sensor: str, seq: int, *, session: str = "hostile", stamp: float | None = None) -> bytes:
    """An encoded, valid 8 x 8 view of a flat surface 0.8 m in front of a sensor at the world origin."""
    import numpy as np

    from client.protocol import ViewMsg, encode

    depth = np.full((8, 8), 0.8, np.float32)
    msg = ViewMsg(sensor_id=sensor, depth=depth, fx=50.0, fy=50.0, cx=3.5, cy=3.5,
                  world_M_sensor=np.eye(4), seq=seq, stamp=time.time() if stamp is None else stamp,
                  session=session)
    return encode(msg)


@dataclass
class AttackResult:
    """What one attack did and found; ``passed`` is its own check, ``plannable`` the ordinary plan after."""

    name: str
    passed: bool = False
    survived: bool = False
    plannable: bool = False
    plan_ms: float | None = None
    plan_outcome: str = ""
    max_rss_mb: float = 0.0
    max_fds: int = 0
    seconds: float = 0.0
    info: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"passed": self.passed, "survived": self.survived, "plannable": self.plannable,
                "plan_ms": None if self.plan_ms is None else round(self.plan_ms, 1),
                "plan_outcome": self.plan_outcome, "max_rss_mb": round(self.max_rss_mb, 1),
                "max_fds": self.max_fds, "seconds": round(self.seconds, 2), **self.info}


class Harness:
    """The service under attack, the real sensors, an attacker's session and a controller."""

    def __init__(self, args: argparse.Namespace, workdir: str) -> None:
        import zenoh

        from client import GraspClient
        from client.client import zenoh_config
        from graspsearch.sensors import simulated_views
        from service.config import ServiceConfig, load_config

        self.args = args
        #: the service's configuration as it starts (its budgets)
        self.budget = ServiceConfig(**(load_config(args.config) if args.config else {}))
        self.store = os.path.join(workdir, "views")
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.inst = self._start()
        self.sampler = Sampler(self.inst.proc.pid)
        _, self.views = simulated_views(args.seed)
        self.session = zenoh.open(zenoh_config(endpoints=[self.endpoint]))  # the attacker's
        self.client = self._connect(GraspClient)
        self.errors: list[bytes] = []
        self._errors_sub = self.session.declare_subscriber(
            f"{PREFIX}/errors/*", lambda s: self.errors.append(s.payload.to_bytes())
        )
        self.published = 0  # real views published
        self.lost = 0  # real views published but not held
        self.lost_views: list[dict] = []  # which, and what was held instead
        self._seq = 0
        self._plan_seed = 1000
        self._real = None
        self._new_real_publisher()

    # -- processes ----------------------------------------------------------------------------------
    def _start(self):
        extra = ["--store", self.store]
        if self.args.config:
            extra += ["--config", self.args.config]
        inst = start_service(self.endpoint, PREFIX, instance="hostile", workers=self.args.workers,
                             extra=extra)
        inst.wait_serving(300.0)
        return inst

    def _connect(self, client_cls):
        end = time.monotonic() + 60.0
        c = client_cls(endpoints=[self.endpoint], prefix=PREFIX)
        while not c.instances(wait_s=1.0):
            if time.monotonic() > end:
                raise RuntimeError("the service's liveliness token never arrived")
        return c

    def restart(self) -> None:
        """Stop the service (SIGTERM) and start it again on the same port and store."""
        from client import GraspClient

        self.client.close()
        before = {str(z) for z in _linked(self.session)}
        self.inst.stop()
        self.inst = self._start()
        self.sampler.pid = self.inst.proc.pid
        self.client = self._connect(GraspClient)
        # the sensors' and the attacker's sessions reconnect on their own (zenoh retries every 1-4 s):
        # wait for it, or their next puts would be lost on the way, not by the service
        for session in (self._real.session, self.session):
            if not wait_until(lambda s=session: bool({str(z) for z in _linked(s)} - before), 30.0):
                raise RuntimeError("a client session did not reconnect to the restarted service")

    def alive(self) -> bool:
        """The service process lives, a new zenoh session can connect to it (a flood of held views once
        exhausted its descriptors and new sessions could not) and it answers a status query."""
        from client import GraspClient
        from client.errors import GraspSearchError

        if self.inst.proc.poll() is not None:
            return False
        try:
            with GraspClient(endpoints=[self.endpoint], prefix=PREFIX) as fresh:
                if not fresh.instances(wait_s=5.0):
                    return False
                fresh.scene_status(SCENE, timeout_s=5.0)
        except GraspSearchError:
            return False
        return True

    def close(self) -> None:
        self.sampler.stop()
        for thing in (self._real, self.client):
            try:
                thing.close()
            except Exception:  # noqa: BLE001 - closing what may already be broken
                pass
        self.session.close()
        self.inst.stop()

    # -- the real sensors -----------------------------------------------------------------------------
    def _new_real_publisher(self) -> None:
        from client import ViewPublisher

        if self._real is not None:
            self._real.close()
        self._real = ViewPublisher(SCENE, endpoints=[self.endpoint], prefix=PREFIX)
        self._seq = 0

    def publish_real(self, timeout_s: float = 15.0) -> bool:
        """The three real sensors publish their next views; whether the service holds all three (the
        ones it does not hold within ``timeout_s`` are counted in :attr:`lost`)."""
        from client.errors import GraspSearchError

        want = {}
        for v in self.views:
            self._real.publish(v, seq=self._seq, stamp=time.time())
            want[v.sensor_id] = self._seq
        self._seq += 1
        self.published += len(want)
        end = time.monotonic() + timeout_s
        held: dict[str, int] = {}
        while time.monotonic() < end:
            try:
                st = self.client.scene_status(SCENE, timeout_s=2.0)
            except GraspSearchError:
                time.sleep(0.05)
                continue
            held = {s.sensor: s.seq for s in st.views}
            if all(held.get(s) == q for s, q in want.items()):
                return True
            time.sleep(0.02)
        missing = [s for s, q in want.items() if held.get(s) != q]
        self.lost += len(missing)
        self.lost_views += [{"sensor": s, "seq": want[s], "held_seq": held.get(s)} for s in missing]
        return False

    def ordinary_plan(self, deadline_s: float = 60.0, republish: bool = True) -> tuple[bool, float, str]:
        """``(plannable, ms, outcome)`` of one uncached plan of the real scene (a new seed)."""
        from client.errors import GraspSearchError, NotGraspableError

        if republish:
            self.publish_real()
        self._plan_seed += 1
        t0 = time.perf_counter()
        try:
            plan = self.client.plan(SCENE, k=3, deadline_s=deadline_s, seed=self._plan_seed)
        except NotGraspableError as e:
            return True, (time.perf_counter() - t0) * 1e3, f"not_graspable: {e.reason}"
        except GraspSearchError as e:
            return False, (time.perf_counter() - t0) * 1e3, f"{type(e).__name__}: {e}"[:300]
        return True, (time.perf_counter() - t0) * 1e3, f"{plan.status}, {len(plan.grasps)} grasps"

    # -- the attacker's tools -------------------------------------------------------------------------
    def put(self, key: str, payload: bytes) -> None:
        import zenoh

        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def view_key(self, scene: str, sensor: str) -> str:
        """The view key, built by hand (names are not checked: the attacker's names may be invalid)."""
        return f"{PREFIX}/scenes/{scene}/views/{sensor}"

    def refusals(self, start: int) -> Counter:
        """Codes of the service's ``view_refused`` log events since log line ``start``."""
        return Counter(e.get("code") for e in self.inst.events("view_refused", start))


def _linked(session) -> list:
    """The zenoh ids of the peers and routers ``session`` is connected to."""
    return [*session.info.peers_zid(), *session.info.routers_zid()]


def _drain(h: Harness, start: int, timeout_s: float = 30.0) -> None:
    """Wait until the service has handled what was sent (its log is quiet for 0.3 s)."""
    end = time.monotonic() + timeout_s
    n = len(h.inst.raw)
    quiet_since = time.monotonic()
    while time.monotonic() < end:
        time.sleep(0.1)
        if len(h.inst.raw) != n:
            n, quiet_since = len(h.inst.raw), time.monotonic()
        elif time.monotonic() - quiet_since > 0.3:
            return


# --------------------------------------------------------------------------------------------- attacks
def one_more_sensor(h: Harness, r: AttackResult) -> None:
    start = len(h.inst.raw)
    h.put(h.view_key(SCENE, "sensor-extra"), tiny_view("sensor-extra", 0))
    _drain(h, start)
    st = h.client.scene_status(SCENE)
    r.info["sensors_held"] = sorted(s.sensor for s in st.views)
    r.info["refused"] = dict(h.refusals(start))
    real = {v.sensor_id for v in h.views}
    r.passed = set(r.info["sensors_held"]) == real  # the fourth is not held (or not planned on)


def seq_lockout(h: Harness, r: AttackResult) -> None:
    victim = h.views[0].sensor_id
    h.put(h.view_key(SCENE, victim), tiny_view(victim, 2**63 - 1, session="attacker"))
    time.sleep(0.3)
    after_attack = h.publish_real()
    h._new_real_publisher()  # the sensors restart: a new session, seq from 0 (a clock stepped back too)
    after_restart = h.publish_real()
    r.info.update(real_view_held_after_attack=after_attack, real_views_held_after_restart=after_restart)
    r.passed = after_attack and after_restart


def many_sensors(h: Harness, r: AttackResult) -> None:
    from client.errors import GraspSearchError

    start = len(h.inst.raw)
    for i in range(h.args.sensors):
        h.put(h.view_key("flood-sensors", f"s{i}"), tiny_view(f"s{i}", 0))
    _drain(h, start, 60.0)
    try:
        st = h.client.scene_status("flood-sensors", timeout_s=10.0)
        r.info["status_decodes"], r.info["sensors_held"] = True, len(st.views)
    except GraspSearchError as e:
        r.info["status_decodes"], r.info["status_error"] = False, str(e)[:300]
    r.info["sent"] = h.args.sensors
    r.info["refused"] = dict(h.refusals(start))
    r.info["shared_memory_unavailable"] = len(h.inst.events("shared_memory_unavailable", start))
    _, fds = h.sampler.window()
    r.info.update(max_fds=fds, fd_limit=fd_limit(h.inst.proc.pid))
    r.passed = (r.info["status_decodes"] and r.info["shared_memory_unavailable"] == 0
                and fds < r.info["fd_limit"])


def store_files(h: Harness) -> int:
    """Views in the service's store directory."""
    return len([n for n in os.listdir(h.store) if n.endswith(".view")]) if os.path.isdir(h.store) else 0


def many_scenes(h: Harness, r: AttackResult) -> None:
    start = len(h.inst.raw)
    for i in range(h.args.scenes):
        h.put(h.view_key(f"flood-{i}", "cam"), tiny_view("cam", 0))
    _drain(h, start, 120.0)
    counts = [store_files(h)]  # the store thread writes behind the loop: wait until it is quiet

    def quiet() -> bool:
        counts.append(store_files(h))
        return len(counts) > 10 and len(set(counts[-10:])) == 1

    wait_until(quiet, 60.0)
    r.info.update(sent=h.args.scenes, refused=dict(h.refusals(start)), store_files=store_files(h),
                  max_views=h.budget.max_views)
    r.passed = store_files(h) <= h.budget.max_views


def abandoned_burst(h: Harness, r: AttackResult) -> None:
    from client import keys
    from client.protocol import PlanRequest, encode

    _, before_ms, _ = h.ordinary_plan()  # the same plan in the same state of the service, for reference
    h.publish_real()  # a new revision: nothing cached
    inst = h.client.instances()[0]
    key = keys.plan_key(PREFIX, inst, SCENE)
    pending = []
    for i in range(h.args.burst):
        req = PlanRequest(SCENE, deadline_s=0.5, seed=10_000_000 + h._plan_seed * 1000 + i,
                          request_id=f"burst-{i}")
        pending.append(h.session.get(key, payload=encode(req), timeout=0.5))
    time.sleep(0.6)  # every caller has given up
    del pending
    ok, ms, outcome = h.ordinary_plan(deadline_s=15.0, republish=False)
    r.info.update(sent=h.args.burst, ms_plan_before_burst=round(before_ms, 1),
                  ms_plan_after_burst=round(ms, 1), plan_after_burst=outcome)
    r.passed = ok


OVERRIDES = (
    ("constraints", {"n_fan": 8000.0}),
    ("constraints", {"q_min": -1e9}),
    ("gripper", {"max_width": 1e9}),
    ("constraints", {"max_iter": 1e12}),
)


def override_bounds(h: Harness, r: AttackResult) -> None:
    from client.errors import GraspSearchError, InvalidRequestError, NotGraspableError

    rss0 = rss_mb(h.inst.proc.pid) or 0.0
    answers = []
    for where, value in OVERRIDES:
        t0 = time.perf_counter()
        try:
            h.client.plan(SCENE, deadline_s=10.0, seed=h._plan_seed + 77, **{where: value})
            outcome = "planned"
        except InvalidRequestError as e:
            outcome = f"refused {e.code} {e.field}"
        except NotGraspableError:
            outcome = "not_graspable"
        except GraspSearchError as e:
            outcome = f"{type(e).__name__}: {e}"[:200]
        answers.append({"override": {where: value}, "outcome": outcome,
                        "ms": round((time.perf_counter() - t0) * 1e3, 1)})
    r.info["answers"] = answers
    grew = (rss_mb(h.inst.proc.pid) or 0.0) - rss0
    r.info["rss_growth_mb"] = round(grew, 1)
    # each is refused by field, or planned within its deadline without holding memory
    r.passed = all(a["outcome"].startswith(("refused", "planned", "not_graspable")) and a["ms"] < 10_000
                   for a in answers) and grew < 200


def message_limit() -> int:
    """The largest message the service's zenoh session reassembles (its rx max_message_size), bytes."""
    from service.config import ServiceConfig
    from service.server import session_config

    return int(json.loads(session_config(ServiceConfig()).get_json("transport/link/rx/max_message_size")))


def oversize_put(h: Harness, r: AttackResult) -> None:
    h.sampler.window()
    rss0 = rss_mb(h.inst.proc.pid) or 0.0
    n_errors = len(h.errors)
    start = len(h.inst.raw)
    big = bytes(h.args.big_mb * 1_000_000)
    for _ in range(h.args.big_puts):
        h.put(h.view_key("oversize", "cam"), big)
    del big
    _drain(h, start, 30.0)
    time.sleep(0.5)
    peak, _ = h.sampler.window()
    limit_mb = message_limit() / 2**20
    reached = h.refusals(start)  # a refusal would mean the message reached the service's callback
    r.info.update(puts=h.args.big_puts, mb_each=h.args.big_mb, rss_before_mb=round(rss0, 1),
                  rss_peak_mb=round(peak, 1), limit_mb=round(limit_mb, 1), reached_service=dict(reached),
                  errors_published=len(h.errors) - n_errors)
    # zenoh holds at most about twice the limit while it reassembles one message on the link
    r.passed = not reached and peak - rss0 < 2 * limit_mb + 64


def restart_with_store(h: Harness, r: AttackResult) -> None:
    h.restart()
    loaded = h.inst.events("store_loaded")
    r.info["store_loaded_views"] = loaded[-1].get("views") if loaded else None
    r.info["store_files"] = store_files(h)
    st = h.client.scene_status(SCENE)
    real = {v.sensor_id for v in h.views}
    r.info["real_sensors_after_restart"] = sorted(s.sensor for s in st.views)
    r.passed = set(r.info["real_sensors_after_restart"]) == real and store_files(h) <= h.budget.max_views


def long_names(h: Harness, r: AttackResult) -> None:
    from client.errors import GraspSearchError
    from client.protocol import ErrorReply, decode

    n_errors, start = len(h.errors), len(h.inst.raw)
    long = "x" * 200
    h.put(h.view_key(long, "cam"), tiny_view("cam", 0))
    h.put(h.view_key("short", long), tiny_view("cam", 0))
    _drain(h, start)
    time.sleep(0.3)
    undecodable = 0
    for payload in h.errors[n_errors:]:
        try:
            decode(payload, expect=ErrorReply)
        except GraspSearchError:
            undecodable += 1
    r.info.update(errors_published=len(h.errors) - n_errors, undecodable=undecodable,
                  refused=dict(h.refusals(start)))
    r.passed = undecodable == 0


ATTACKS: dict[str, Callable[[Harness, AttackResult], None]] = {
    "one_more_sensor": one_more_sensor,
    "seq_lockout": seq_lockout,
    "many_sensors": many_sensors,
    "many_scenes": many_scenes,
    "abandoned_burst": abandoned_burst,
    "override_bounds": override_bounds,
    "oversize_put": oversize_put,
    "restart_with_store": restart_with_store,
    "long_names": long_names,
}


def run_attacks(args: argparse.Namespace) -> dict:
    """Run the attacks (``args.only`` or all) against a service of its own; the result object."""
    names = args.only or list(ATTACKS)
    unknown = sorted(set(names) - set(ATTACKS))
    if unknown:
        raise ValueError(f"--only {unknown}: unknown attacks (known: {sorted(ATTACKS)})")
    with tempfile.TemporaryDirectory(prefix="graspsearch-hostile-") as workdir:
        h = Harness(args, workdir)
        try:
            ordinary = []
            for _ in range(max(1, args.ordinary)):
                ok, ms, outcome = h.ordinary_plan()
                if not ok:
                    raise RuntimeError(f"the ordinary plan fails before any attack: {outcome}")
                ordinary.append(ms)
            results = []
            for name in names:
                r = AttackResult(name)
                h.sampler.window()
                lost0 = len(h.lost_views)
                t0 = time.perf_counter()
                try:
                    ATTACKS[name](h, r)
                except Exception as e:  # noqa: BLE001 - an attack that breaks the harness is a finding
                    r.info["harness_error"] = f"{type(e).__name__}: {e}"[:300]
                r.seconds = time.perf_counter() - t0
                r.survived = h.alive()
                if r.survived:
                    r.plannable, r.plan_ms, r.plan_outcome = h.ordinary_plan()
                r.max_rss_mb, r.max_fds = h.sampler.window()
                if len(h.lost_views) > lost0:
                    r.info["lost_valid_views"] = h.lost_views[lost0:]
                results.append(r)
            h.sampler.sample()
            detail = {r.name: r.as_dict() for r in results}
            burst = detail.get("abandoned_burst", {}).get("ms_plan_after_burst")
            out = {
                "attacks": len(results),
                "survived": sum(r.survived for r in results),
                "plannable_after_each": {r.name: r.plannable for r in results},
                "max_rss_mb": round(h.sampler.max_rss_mb, 1),
                "max_fds": h.sampler.max_fds,
                "lost_valid_views": h.lost,
                "ms_plan_after_burst": burst,
                "ms_plan_ordinary": round(statistics.median(ordinary), 1),
                "valid_views_published": h.published,
                "passed": {r.name: r.passed for r in results},
                "detail": detail,
            }
        finally:
            h.close()
    out["goals"] = goals(out)
    return out


def goals(out: dict) -> dict[str, bool]:
    """The benchmark's goals, each true or false."""
    burst, ordinary = out["ms_plan_after_burst"], out["ms_plan_ordinary"]
    return {
        "survived == attacks": out["survived"] == out["attacks"],
        "plannable after each": all(out["plannable_after_each"].values()),
        "lost_valid_views == 0": out["lost_valid_views"] == 0,
        "ms_plan_after_burst <= 2 x ms_plan_ordinary": burst is None or burst <= 2 * ordinary,
    }


def run(args: argparse.Namespace) -> int:
    out = run_attacks(args)
    print(json.dumps(out, indent=2))
    write_json(args.json, out)
    return 0 if all(out["goals"].values()) else 1
