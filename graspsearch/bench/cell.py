"""A robot cell of real processes on loopback, for the tests and the benchmarks alike; ``bench cell``.

The one place that starts the project's processes the way a user would (``python -m graspsearch.cli ...``),
all on 127.0.0.1 with free ports and zenoh multicast and gossip scouting off:

- :func:`free_port`: a free TCP port on 127.0.0.1 (the only definition; the tests import it);
- :func:`spawn_router`: ``graspsearch router`` as a child, waiting for its ready line;
- :class:`InstanceProcess`: one ``graspsearch serve`` child (its own process group) and its JSON log;
- :func:`start_service`: one instance listening on a loopback endpoint (``bench service``);
- :class:`Cell`: a router and service instances in zenoh client mode connected to it; it can start
  ``graspsearch sensors`` and ``publish`` children against the router (:meth:`Cell.command`), kill an
  instance with SIGKILL, and stops everything it started (also as a context manager exiting on an error).

:func:`run_clients` drives concurrent controllers (one ``GraspClient`` and one zenoh session per thread,
each on its own scene, a new seed per plan so the plan caches do not answer) and measures each plan as the
controller sees it; it can kill an instance once a given number of plans is done.  :func:`configure` and
:func:`run` are ``graspsearch bench cell``: plans/s with one and two instances and a kill -9 mid-run.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from ..commands.exit import BAD_INPUT, CHECK_FAILED, OK
from ._report import against_service, write_json

__all__ = [
    "Cell",
    "InstanceProcess",
    "PlanRecord",
    "RunResult",
    "command_argv",
    "configure",
    "free_port",
    "run",
    "run_clients",
    "spawn_router",
    "start_service",
    "summarise",
    "wait_revision",
    "wait_until",
    "wait_views",
]

#: environment of every process the cell starts: numeric libraries on one passive thread
CHILD_ENV = {"OMP_WAIT_POLICY": "PASSIVE", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def command_argv(*argv: str) -> list[str]:
    """``graspsearch ARGV...`` as this interpreter runs it (``python -m graspsearch.cli``)."""
    return [sys.executable, "-m", "graspsearch.cli", *argv]


def spawn_router(
    argv: Sequence[str], *, timeout_s: float = 20.0, env: dict[str, str] | None = None
) -> tuple[subprocess.Popen, list[str]]:
    """Start ``graspsearch router ARGV...`` as a child process and wait for its ready line.

    Returns ``(process, endpoints it listens on)``. Raises ``RuntimeError`` with the router's stderr
    when it exits or prints no ready line within ``timeout_s`` seconds (the child is then killed).
    Stop it with ``process.terminate(); process.wait()``.
    """
    from service.commands.router import READY

    err_file = tempfile.TemporaryFile(mode="w+")
    proc = subprocess.Popen(
        command_argv("router", *argv), stdout=subprocess.PIPE, stderr=err_file, text=True, env=env
    )
    ready: list[str] = []

    def read_ready() -> None:
        line = proc.stdout.readline()
        if line.startswith(READY):
            ready.append(line)

    reader = threading.Thread(target=read_ready, daemon=True)
    reader.start()
    reader.join(timeout_s)
    if not ready:
        proc.kill()
        proc.wait(timeout=10)
        err_file.seek(0)
        err = err_file.read()
        raise RuntimeError(f"graspsearch router {' '.join(argv)} did not start: {err.strip()[-2000:]}")
    return proc, json.loads(ready[0].split(" listening on ", 1)[1])


class InstanceProcess:
    """One ``graspsearch serve`` child process and the JSON lines of its log (stderr)."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str]) -> None:
        self.name = name
        self.proc = subprocess.Popen(
            command_argv("serve", "--instance", name, *argv),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            start_new_session=True,  # its own process group: its workers can be reaped with it
        )
        self.raw: list[str] = []
        self.serving = threading.Event()
        self.ended = threading.Event()
        self._reader = threading.Thread(target=self._read, name=f"log-{name}", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.raw.append(line)
            if '"event": "serving"' in line:
                self.serving.set()
        self.ended.set()

    def events(self, event: str | None = None, start: int = 0) -> list[dict]:
        """The parsed JSON log lines from line ``start`` on (only those whose ``event`` is ``event`` when
        given)."""
        out = []
        for line in list(self.raw[start:]):
            try:
                d = json.loads(line)
            except ValueError:
                continue
            if isinstance(d, dict) and (event is None or d.get("event") == event):
                out.append(d)
        return out

    def wait_serving(self, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while not self.serving.wait(0.1):
            if self.proc.poll() is not None or time.monotonic() > end:
                self.ended.wait(2.0)
                tail = "".join(self.raw[-20:])
                raise RuntimeError(f"instance {self.name} did not start (exit {self.proc.poll()}):\n{tail}")

    def kill(self) -> float:
        """SIGKILL of the instance's main process (not its workers); returns ``time.monotonic()`` of it."""
        t = time.monotonic()
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)
        return t

    def stop(self, timeout_s: float = 30.0) -> int | None:
        """SIGTERM and wait (SIGKILL after ``timeout_s``); then reap the process group.  The exit code."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._reap_group(5.0)
        self.ended.wait(5.0)
        return self.proc.returncode

    def group_alive(self) -> bool:
        """Whether any process of the instance's process group (main, workers, resource tracker) lives."""
        try:
            os.killpg(self.proc.pid, 0)
        except ProcessLookupError:
            return False
        return True

    def wait_group_gone(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the whole process group to exit; whether it did."""
        end = time.monotonic() + timeout_s
        while self.group_alive():
            if time.monotonic() > end:
                return False
            time.sleep(0.05)
        return True

    def _reap_group(self, grace_s: float) -> None:
        """Wait up to ``grace_s`` for the group's other processes (workers, resource tracker) to leave on
        their own (the tracker then unlinks the shared memory), then SIGKILL the rest."""
        if self.wait_group_gone(grace_s):
            return
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


class Cell:
    """A router and service instances on loopback.  ``with Cell(prefix) as cell: cell.add("a") ...``."""

    def __init__(self, prefix: str = "bench/cell", *, workers: int = 1, start_timeout_s: float = 180.0):
        self.prefix = prefix
        self.workers = int(workers)
        self.start_timeout_s = start_timeout_s
        self.env = dict(os.environ, **CHILD_ENV)
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.router, _ = spawn_router(["--listen", self.endpoint], env=self.env)
        self.instances: dict[str, InstanceProcess] = {}

    def start(
        self, name: str, *, zenoh_file: str | None = None, extra: Sequence[str] = ()
    ) -> InstanceProcess:
        """Start one instance without waiting for it (see :meth:`InstanceProcess.wait_serving`).

        It connects to the router with ``--mode client --connect ENDPOINT``, or, given ``zenoh_file``, with
        ``--zenoh-config FILE`` alone (the file's mode and endpoints).
        """
        if zenoh_file:
            argv = ["--zenoh-config", zenoh_file]
        else:
            argv = ["--mode", "client", "--connect", self.endpoint]
        inst = InstanceProcess(
            name, [*argv, "--prefix", self.prefix, "--workers", str(self.workers), *extra], self.env
        )
        self.instances[name] = inst
        return inst

    def add(self, *names: str) -> list[InstanceProcess]:
        """Start instances (in parallel) and wait until each serves."""
        started = [self.start(name) for name in names]
        for inst in started:
            inst.wait_serving(self.start_timeout_s)
        return started

    def command(self, *argv: str, **popen) -> subprocess.Popen:
        """Start ``graspsearch ARGV... --connect ROUTER --prefix PREFIX`` (e.g. ``sensors``, ``publish``)
        with the cell's environment, stdout and stderr piped as text; the caller waits for it."""
        return subprocess.Popen(
            command_argv(*argv, "--connect", self.endpoint, "--prefix", self.prefix),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=self.env, **popen,
        )

    def client_zenoh_file(self, path: str) -> str:
        """Write a zenoh JSON5 file for a process in client mode connected to this router; returns path."""
        conf = {
            "mode": "client",
            "connect": {"endpoints": [self.endpoint]},
            "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
        with open(path, "w") as f:
            json.dump(conf, f, indent=2)
        return path

    def client(self):
        """A new ``GraspClient`` connected to the router (close it)."""
        from client import GraspClient

        return GraspClient(endpoints=[self.endpoint], prefix=self.prefix)

    def publish(self, scene: str, views) -> list[int]:
        """Publish library range views into ``scene`` through the router; the seqs sent."""
        from client import ViewPublisher

        with ViewPublisher(scene, endpoints=[self.endpoint], prefix=self.prefix) as pub:
            seqs = [pub.publish(v, seq=time.time_ns() // 1000) for v in views]
            time.sleep(0.1)  # let the puts leave before the session closes
        return seqs

    def close(self) -> None:
        """Stop every instance (SIGTERM, then SIGKILL of its group) and the router; never raises for one."""
        for inst in self.instances.values():
            try:
                inst.stop()
            except (OSError, subprocess.SubprocessError) as e:
                print(f"cell: stopping {inst.name} failed: {e}", file=sys.stderr)
        if self.router.poll() is None:
            self.router.terminate()
            try:
                self.router.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.router.kill()
                self.router.wait(timeout=10)

    def __enter__(self) -> Cell:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def start_service(
    endpoint: str, prefix: str, *, instance: str = "bench", workers: int = 1, extra: Sequence[str] = ()
) -> InstanceProcess:
    """One ``graspsearch serve --listen ENDPOINT`` instance (peer mode, listening on loopback), with the
    cell's thread-capped environment; wait for it with :meth:`InstanceProcess.wait_serving`."""
    argv = ["--listen", endpoint, "--prefix", prefix, "--workers", str(workers), *extra]
    return InstanceProcess(instance, argv, dict(os.environ, **CHILD_ENV))


def wait_until(predicate: Callable[[], bool], timeout_s: float, interval_s: float = 0.05) -> bool:
    """Poll ``predicate`` every ``interval_s`` seconds until it holds or ``timeout_s`` pass (declarations
    and routes propagate); whether it held, asked once more at the end."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(interval_s)
    return predicate()


def wait_revision(client, scene: str, revision: int, timeout_s: float = 30.0) -> None:
    """Wait until the service behind ``client`` holds ``scene`` at ``revision`` or later (one more per
    accepted view); ``TimeoutError`` naming the scene otherwise."""
    from client.errors import UnknownSceneError

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            if client.scene_status(scene).revision >= revision:
                return
        except UnknownSceneError:
            pass
        time.sleep(0.01)
    raise TimeoutError(f"scene {scene!r} never reached revision {revision} in {timeout_s} s")


def wait_views(client, scene: str, instances: Sequence[str], seqs: Sequence[int], timeout_s: float = 30.0):
    """Wait until every one of ``instances`` holds exactly the views ``seqs`` of ``scene``; their statuses."""
    from client.errors import GraspSearchError

    want = sorted(seqs)
    end = time.monotonic() + timeout_s
    got: dict[str, object] = {}
    while time.monotonic() < end:
        for name in instances:
            if name in got:
                continue
            try:
                st = client.scene_status(scene, instance=name, timeout_s=2.0)
            except GraspSearchError:
                continue
            if sorted(v.seq for v in st.views) == want:
                got[name] = st
        if len(got) == len(instances):
            return got
        time.sleep(0.05)
    missing = sorted(set(instances) - set(got))
    raise TimeoutError(f"instances {missing} did not receive the views {want} of {scene!r} in {timeout_s} s")


@dataclass(frozen=True)
class PlanRecord:
    """One plan as a controller saw it: times are ``time.monotonic()`` seconds."""

    client: int
    scene: str
    seed: int
    t_start: float
    t_end: float
    ok: bool  #: a plan reply came back within the deadline (grasps, or none with the reason)
    instance: str  #: the instance that answered ("" when none did)
    failed_over: bool  #: the query moved on from an instance that gave no reply (or a retryable error)
    error: str = ""  #: why no plan reply came (the exception)
    status: str = ""  #: the plan reply's status: "ok", "not_graspable" or "no_objects"

    @property
    def ms(self) -> float:
        return (self.t_end - self.t_start) * 1e3


@dataclass
class RunResult:
    records: list[PlanRecord] = field(default_factory=list)
    failovers: list[tuple[float, str, str]] = field(default_factory=list)  #: (monotonic_s, instance, reason)
    t_start: float = 0.0
    t_end: float = 0.0
    t_kill: float | None = None
    killed: str = ""


def _plan_once(c, ci: int, scene: str, seed: int, k: int, deadline_s: float) -> PlanRecord:
    """One plan of controller ``c``, recorded; a reply without grasps is an answer, an exception is not."""
    from client.errors import GraspSearchError, NotGraspableError

    n_fail = len(c.failovers)
    t0 = time.monotonic()
    try:
        r = c.plan(scene, k=k, seed=seed, deadline_s=deadline_s)
    except NotGraspableError as e:  # the service answered: this heap has no grasp for this seed
        r = e.reply
    except GraspSearchError as e:
        moved = len(c.failovers) > n_fail
        return PlanRecord(ci, scene, seed, t0, time.monotonic(), False, "", moved, f"{type(e).__name__}: {e}")
    moved = len(c.failovers) > n_fail
    return PlanRecord(ci, scene, seed, t0, time.monotonic(), True, r.instance, moved, status=r.status)


def run_clients(
    cell: Cell,
    scenes: Sequence[str],
    plans_per_client: int,
    *,
    deadline_s: float = 60.0,
    k: int = 3,
    seed0: int = 0,
    kill: str | None = None,
    kill_after: int = 0,
    on_plan: Callable[[PlanRecord], None] | None = None,
) -> RunResult:
    """One controller thread per scene, each planning ``plans_per_client`` times (seeds ``seed0 + i``).

    With ``kill``, that instance gets SIGKILL once ``kill_after`` plans are done (all clients together).
    Every plan is recorded, failed or not; a plan that raises is recorded with ``ok=False``.
    """
    res = RunResult()
    lock = threading.Lock()
    done = threading.Condition(lock)
    clients = [cell.client() for _ in scenes]
    try:
        for c in clients:  # every controller sees every live instance before the clock starts
            end = time.monotonic() + 10
            while len(c.instances()) < len([i for i in cell.instances.values() if i.proc.poll() is None]):
                if time.monotonic() > end:
                    break
                time.sleep(0.01)

        def work(ci: int) -> None:
            c, scene = clients[ci], scenes[ci]
            for i in range(plans_per_client):
                seed = seed0 + ci * 1000 + i
                rec = _plan_once(c, ci, scene, seed, k, deadline_s)
                with done:
                    res.records.append(rec)
                    done.notify_all()
                if on_plan is not None:
                    on_plan(rec)

        threads = [threading.Thread(target=work, args=(i,), daemon=True) for i in range(len(scenes))]
        res.t_start = time.monotonic()
        for t in threads:
            t.start()
        if kill is not None:
            with done:
                done.wait_for(lambda: len(res.records) >= kill_after, timeout=deadline_s * plans_per_client)
            res.t_kill = cell.instances[kill].kill()
            res.killed = kill
        for t in threads:
            t.join(deadline_s * plans_per_client + 30)
        res.t_end = time.monotonic()
        for c in clients:
            res.failovers.extend(c.failovers)
    finally:
        for c in clients:
            c.close()
    return res


def percentile(xs: Sequence[float], q: float) -> float:
    """The ``q`` quantile of ``xs`` (0 <= q <= 1) as the nearest sample, nan when there is none."""
    s = sorted(xs)
    if not s:
        return float("nan")
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def summarise(res: RunResult, instances: int, clients: int) -> dict:
    """The benchmark's numbers of one run.

    ``plans``: plans asked; ``lost``: those that got no plan reply within the deadline (a reply that found
    no grasp is an answer: counted in ``statuses``); ``plans_per_s``: answered plans over the wall time of
    the run; ``p50_ms, p99_ms``: the controllers' latency of the answered plans;
    ``failover_ms``: kill -> the last query in flight on the killed instance re-sent to a live one (the
    longest; 0 without a kill); ``failover_answer_ms``: kill -> the last such query answered.
    """
    ok = [r for r in res.records if r.ok]
    wall = max(res.t_end - res.t_start, 1e-9)
    out = {
        "instances": instances,
        "clients": clients,
        "plans": len(res.records),
        "plans_per_s": round(len(ok) / wall, 3),
        "p50_ms": round(percentile([r.ms for r in ok], 0.5), 1),
        "p99_ms": round(percentile([r.ms for r in ok], 0.99), 1),
        "lost": len(res.records) - len(ok),
        "failover_ms": 0.0,
        "killed": res.killed,
        "failed_over": sum(r.failed_over for r in res.records),
        "answered_by": dict(sorted(Counter(r.instance for r in ok).items())),
        "statuses": dict(sorted(Counter(r.status for r in ok).items())),
        "errors": sorted({r.error for r in res.records if not r.ok})[:5],
    }
    if res.t_kill is not None:
        after = [t for t, inst, _ in res.failovers if inst == res.killed and t >= res.t_kill]
        out["failover_ms"] = round((max(after) - res.t_kill) * 1e3, 1) if after else 0.0
        moved = [r.t_end for r in res.records if r.failed_over and r.ok and r.t_end >= res.t_kill]
        out["failover_answer_ms"] = round((max(moved) - res.t_kill) * 1e3, 1) if moved else 0.0
    if ok:
        out["mean_ms"] = round(statistics.fmean(r.ms for r in ok), 1)
    return out



# ---- the command line: `graspsearch bench cell` (plans/s with 1 and 2 instances, a kill) ----

#: the keys of ``bench cell --json`` at the top level (the kill run's numbers)
KEYS = ("instances", "clients", "plans", "plans_per_s", "p50_ms", "p99_ms", "lost", "failover_ms")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as one JSON object")
    parser.add_argument(
        "--clients", type=int, default=4, help="concurrent controllers, one scene each (default 4)"
    )
    parser.add_argument("--plans", type=int, default=6, help="plans per client and run (default 6)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes per instance (default 1)")
    parser.add_argument("--objects", type=int, default=5, help="objects per simulated heap (default 5)")
    parser.add_argument("--deadline", type=float, default=60.0, help="deadline of each plan, s (default 60)")


def cores() -> dict:
    """The cores of this machine and those this process may run on, and the load when measured."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = os.cpu_count() or 1
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {"cpu_count": os.cpu_count(), "usable": usable, "loadavg_1m": round(load[0], 2)}


def _row(label: str, r: dict) -> str:
    return (
        f"{label:<22} {r['instances']:>9} {r['clients']:>7} {r['plans']:>5} {r['plans_per_s']:>11.2f} "
        f"{r['p50_ms']:>8.0f} {r['p99_ms']:>8.0f} {r['lost']:>4} {r['failover_ms']:>11.1f}"
    )


def run(args: argparse.Namespace) -> int:
    """``graspsearch bench cell [--json FILE]``: a router, instances (``serve --mode client``, ``--workers``
    worker processes each) and ``--clients`` concurrent controllers (threads of this process, one simulated
    heap each, a new seed per plan so no cache answers).  Three runs of ``--plans`` plans per client: one
    instance; two instances; two, one killed with SIGKILL once half of the run's plans are done.

    Printed as a table; ``--json FILE`` writes one object: the kill run's :data:`KEYS` at the top level,
    every run under ``runs``, the usable cores under ``cores`` and ``speedup_2_vs_1``.  The goal of 1.6x
    with two instances needs cores for both: with fewer cores than instances x workers it is capped.
    """
    return against_service("cell", _run, args)


def _run(args: argparse.Namespace) -> int:
    for name in ("clients", "plans", "workers", "objects"):
        if getattr(args, name) < 1:
            print(f"graspsearch bench cell: --{name} must be >= 1", file=sys.stderr)
            return BAD_INPUT
    if not args.deadline > 0:
        print("graspsearch bench cell: --deadline must be > 0", file=sys.stderr)
        return BAD_INPUT
    from graspsearch.sensors import simulated_views

    from ._report import progress as tqdm

    info = cores()
    print(
        f"cores: {info['cpu_count']} on the machine, {info['usable']} usable by this process "
        f"(load {info['loadavg_1m']}); {args.workers} worker(s) per instance; timings are noisy when "
        "other work shares the cores",
        flush=True,
    )
    scenes = [f"bench-{i}" for i in range(args.clients)]
    heaps = [simulated_views(100 + i, args.objects)[1] for i in range(args.clients)]
    runs: list[tuple[str, dict]] = []
    with Cell("bench/cell", workers=args.workers) as cell, tqdm(
        total=3 * args.clients * args.plans, desc="plans", unit="plan", file=sys.stderr
    ) as bar:

        def publish_all(names: list[str]) -> None:
            with cell.client() as c:
                for scene, views in zip(scenes, heaps, strict=True):
                    wait_views(c, scene, names, cell.publish(scene, views))

        def one(label: str, n: int, seed0: int, kill: str | None = None) -> None:
            res = run_clients(
                cell,
                scenes,
                args.plans,
                deadline_s=args.deadline,
                seed0=seed0,
                kill=kill,
                kill_after=args.clients * args.plans // 2,
                on_plan=lambda _rec: bar.update(1),
            )
            runs.append((label, summarise(res, n, args.clients)))

        cell.add("bench-a")
        publish_all(["bench-a"])
        one("1 instance", 1, 0)
        cell.add("bench-b")
        publish_all(["bench-a", "bench-b"])  # new revisions on both: nothing cached
        one("2 instances", 2, 100_000)
        one("2 instances, 1 killed", 2, 200_000, kill="bench-a")
    print(
        f"{'run':<22} {'instances':>9} {'clients':>7} {'plans':>5} {'plans_per_s':>11} "
        f"{'p50_ms':>8} {'p99_ms':>8} {'lost':>4} {'failover_ms':>11}"
    )
    for label, r in runs:
        print(_row(label, r))
    one_, two, killed = (r for _, r in runs)
    speedup = two["plans_per_s"] / one_["plans_per_s"] if one_["plans_per_s"] > 0 else float("nan")
    print(
        f"2 instances / 1: {speedup:.2f}x plans per second (goal 1.6x with cores for both: "
        f"{info['usable']} usable core(s) for 2 x {args.workers} worker(s))"
    )
    print(
        f"kill run: {killed['failed_over']} plan(s) failed over from {killed['killed']}, "
        f"lost {killed['lost']}, kill -> last re-send {killed['failover_ms']:.1f} ms, "
        f"kill -> its answer {killed['failover_answer_ms']:.1f} ms"
    )
    out = {k: killed[k] for k in KEYS}
    out.update(
        cores=info,
        workers_per_instance=args.workers,
        plans_per_client=args.plans,
        speedup_2_vs_1=round(speedup, 3),
        measured_at=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        runs=[{"run": label, **r} for label, r in runs],
    )
    write_json(args.json, out)
    if args.json:
        print(f"wrote {args.json}")
    return OK if all(r["lost"] == 0 for _, r in runs) else CHECK_FAILED
