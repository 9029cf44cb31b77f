"""The zenoh grasp service: views in, plans out, the pipeline in worker processes of its own.

Threads and processes::

    zenoh callbacks ──put──> events queue ──> loop thread (all scene state, cache, deadlines, replies)
                                 ^               │  jobs to idle workers (one at a time each)
            pool reader threads ─┘ results       v
                                        worker processes (spawn, started before zenoh.open, 1 thread each)
    loop thread ──> store queue ──> store thread (durable view store: file writes, fsync)

The zenoh callbacks only copy the payload and put an event on an unbounded queue, so zenoh's receive path
never blocks.  The loop thread owns every piece of state (scenes, their revisions, the plan cache, pending
queries, waiting and running jobs, the budgets): no locks.  Every plan query is answered exactly once:
with a plan, or an error reply (unknown scene, bad request, deadline passed, worker crashed twice,
shutting down); never silence.

Views.  Each scene keeps the latest view of each of at most ``max_sensors_per_scene`` sensors (default:
the views the planner merges, 3); a view of a further sensor is refused (``too_many_sensors``) until one of
the held ones expires or is deleted.  Within one publisher session (``ViewMsg.session``) a view must be
newer than the held one (``seq``); a view from another session replaces the held one whatever its seq, so
a sensor that restarts, or whose clock steps back, is accepted again.  A view expires ``view_max_age_s``
after its capture stamp (``ViewMsg.stamp``; a stamp of 0, or more than ``stamp_skew_s`` in the future, is
replaced by the time of receipt); the stamp is stored with the view, so ages survive a restart.  Across
all scenes the service holds at most ``max_scenes`` scenes, ``max_views`` views (and no more than the file
descriptors allow: each held view costs 2 and a shared-memory block) and ``max_view_bytes`` bytes; a view
beyond any of these is refused (``over_budget``, its field naming the limit) and every held scene goes on
being served; views received but not yet looked at are bounded too (4 x ``max_message_bytes``: beyond, a
view is dropped unread and refused with field ``receive_queue``).  Every accepted view raises the
scene's revision and empties its plan cache.  An authorised client deletes a scene, or one sensor's
view, with a query on ``svc/{instance}/delete/{scene}[/{sensor}]`` (``*`` for the instance reaches every
instance); the reply is the scene's status after it.

Plans.  The cache and the jobs are keyed by the request (k, target, seed, overrides, with_scene): a plan
made with the scene mesh also answers, or joins, the same request without it.  Overrides are checked
against their bounds before a job is queued.  Jobs wait in the loop until a worker is idle; one whose
every waiter has given up is dropped before it runs; the planner stops trying objects after 0.8 of the
deadline, the worker checks the deadline before it starts, and a worker still busy ``job_grace_s`` after
the last waiter's deadline is killed and replaced.  A worker that dies mid-job is replaced and the job
retried ``retry_crashed`` times, then refused with ``worker_crashed``.

Keys with wildcards: status queries (``svc/*/status/SCENE``, ``svc/**``) are answered by every instance,
one reply per held scene that matches; plan queries must name one instance and one scene, else they are
refused naming the key to use.  Every reply, error reply and published error declares its encoding
(``application/msgpack``).
"""

from __future__ import annotations

import heapq
import itertools
import json
import logging
import math
import os
import queue
import resource
import sys
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field, replace
from multiprocessing import shared_memory
from typing import Any

import numpy as np
import zenoh

from client import keys
from client.client import MSGPACK, RX_FRAMING_BYTES, RX_MESSAGE_LIMIT, zenoh_config
from client.errors import ProtocolError
from client.protocol import (
    ErrorReply,
    PlanReply,
    PlanRequest,
    SensorStatus,
    StatusReply,
    StatusRequest,
    ViewMsg,
    decode,
    encode,
    encode_body,
)

from . import worker
from .config import ServiceConfig

__all__ = ["Service", "json_logger", "session_config", "MSGPACK"]

# ------------------------------------------------------------------------------------------------ logs
class _JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        d = {"ts": round(record.created, 6), "level": record.levelname.lower(), "event": record.getMessage()}
        d.update(getattr(record, "fields", {}))
        return json.dumps(d, default=str)


def json_logger(name: str = "graspsearch.service", level: str = "info", stream=None) -> logging.Logger:
    """A logger writing one JSON object per line (``ts, level, event, ...fields``) to ``stream``."""
    log = logging.getLogger(name)
    log.setLevel(level.upper())
    if not any(getattr(h, "_graspsearch", False) for h in log.handlers):
        h = logging.StreamHandler(stream or sys.stderr)
        h.setFormatter(_JsonFormatter())
        h._graspsearch = True  # type: ignore[attr-defined]
        log.addHandler(h)
        log.propagate = False
    return log


def session_config(cfg: ServiceConfig) -> zenoh.Config:
    """The zenoh configuration of an instance: its zenoh file (if any) with the flags over it.

    ``mode``: ``cfg.mode`` when given, else the zenoh file's, else "peer".  ``listen``: ``cfg.listen``
    unless a zenoh file is given and ``cfg.listen`` is empty (the file's then).  ``connect``: ``cfg.connect``
    when given or when there is no file.

    ``transport/link/rx/max_message_size`` (the largest message zenoh reassembles from fragments, bytes):
    the protocol's limit ``client.protocol.MAX_MESSAGE_BYTES``, or ``cfg.max_message_bytes`` when that is
    larger, plus 64 KiB for zenoh's own framing (key expression, encoding); a smaller value in the zenoh
    file is kept.  Zenoh drops a larger message once its fragments pass the limit, so it never reaches
    the service's callback and the link stays up; a link holds at most about twice the limit while it
    reassembles (zenoh's default limit is 1 GiB).  Views between ``cfg.max_message_bytes`` and that
    limit still reach the service and are refused on the errors key with ``too_large``.
    """
    listen = None if (cfg.zenoh_config and not cfg.listen) else list(cfg.listen)
    zc = zenoh_config(
        cfg.zenoh_config,
        endpoints=list(cfg.connect) if cfg.connect or not cfg.zenoh_config else None,
        listen=listen,
        mode=cfg.mode or (None if cfg.zenoh_config else "peer"),
    )
    key = "transport/link/rx/max_message_size"
    limit = max(cfg.max_message_bytes + RX_FRAMING_BYTES, RX_MESSAGE_LIMIT)
    if cfg.zenoh_config:  # a smaller limit in the user's file is kept
        limit = min(limit, int(json.loads(zc.get_json(key))))
    zc.insert_json5(key, json.dumps(limit))
    return zc


def _raise_fd_limit() -> int:
    """Raise this process's soft limit of open files to its hard limit (at most 65 536); the soft limit."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = min(hard if hard != resource.RLIM_INFINITY else 65536, 65536)
    if soft != resource.RLIM_INFINITY and soft < want:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
            soft = want
        except (ValueError, OSError):
            pass
    return 65536 if soft == resource.RLIM_INFINITY else int(soft)


def _open_fds() -> int | None:
    """How many file descriptors this process has open (None where /proc is not there)."""
    try:
        return len(os.listdir("/proc/self/fd"))
    except OSError:
        return None


# ------------------------------------------------------------------------------------------------ state
@dataclass
class _Held:
    """One held view: its order (session, seq), capture stamp (s since the epoch), and what it costs."""

    seq: int
    session: str
    stamp: float
    shape: tuple[int, int]
    nbytes: int  # what it costs in memory: its depth image (shared memory) or wire payload, bytes
    ref: worker.ViewRef  # what a worker job gets


@dataclass
class _Scene:
    revision: int = 0
    views: dict[str, _Held] = field(default_factory=dict)
    # request key (k, target, seed, gripper, constraints, with_scene) -> reply body (this revision)
    cache: OrderedDict = field(default_factory=OrderedDict)


@dataclass(eq=False)
class _Pending:
    query: zenoh.Query
    request: PlanRequest
    received: float  # monotonic
    deadline: float  # monotonic
    job: _Job | None = None
    answered: bool = False


@dataclass(eq=False)
class _Job:
    id: int
    key: tuple
    scene: str
    revision: int
    views: tuple[tuple[str, int], ...]
    job: worker.PlanJob  # what a worker gets (its deadline set when handed over)
    pendings: list[_Pending] = field(default_factory=list)
    attempts: int = 0
    submitted: float = 0.0  # monotonic, last hand-over
    running: bool = False

    @property
    def deadline(self) -> float:
        """The last waiter's deadline, monotonic seconds."""
        return max((p.deadline for p in self.pendings), default=0.0)

    def abandoned(self) -> bool:
        return all(p.answered for p in self.pendings)


class _SharedViews:
    """Depth images of held views in shared memory, so a plan job hands workers names, not megabytes.

    Each accepted view gets one block; a block is unlinked once its view is replaced (or its scene
    dropped) and no job that uses it is in flight.  Used from the loop thread only.  When shared memory
    is not available the view's wire bytes are sent instead (``ViewRef.payload``).
    """

    def __init__(self, warn) -> None:
        self._blocks: dict[str, shared_memory.SharedMemory] = {}
        self._refs: dict[str, int] = {}
        self._retired: set[str] = set()
        self._warn = warn
        self._enabled = True

    def share(self, msg: ViewMsg, payload: bytes) -> worker.ViewRef:
        if self._enabled:
            try:
                block = shared_memory.SharedMemory(create=True, size=max(msg.depth.nbytes, 1))
            except OSError as e:
                self._enabled = False
                self._warn("shared_memory_unavailable", error=str(e))
            else:
                np.ndarray(msg.depth.shape, np.float32, buffer=block.buf)[:] = msg.depth
                self._blocks[block.name] = block
                return worker.view_ref(block.name, msg)
        return worker.ViewRef(shape=tuple(msg.depth.shape), payload=payload)

    def hold(self, refs) -> None:
        for r in refs:
            if r.block:
                self._refs[r.block] = self._refs.get(r.block, 0) + 1

    def release(self, refs) -> None:
        for r in refs:
            if r.block:
                self._refs[r.block] -= 1
                if self._refs[r.block] <= 0:
                    del self._refs[r.block]
                    if r.block in self._retired:
                        self._unlink(r.block)

    def retire(self, ref: worker.ViewRef) -> None:
        if ref.block:
            if ref.block in self._refs:
                self._retired.add(ref.block)
            else:
                self._unlink(ref.block)

    def _unlink(self, name: str) -> None:
        self._retired.discard(name)
        block = self._blocks.pop(name, None)
        if block is not None:
            block.close()
            try:
                block.unlink()
            except FileNotFoundError:
                pass

    def close(self) -> None:
        for name in list(self._blocks):
            self._unlink(name)


class Service:
    """One service instance.  ``start()``, then ``stop()``; or ``serve_forever()`` from a command.

    ``session`` may be given for tests (an open zenoh session, not closed by ``stop``); otherwise one is
    opened from the configuration after the workers are up.
    """

    def __init__(self, config: ServiceConfig, *, log: logging.Logger | None = None) -> None:
        self.cfg = config
        self.log = log or json_logger(level=config.log_level)
        self.instance = config.instance
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._scenes: OrderedDict[str, _Scene] = OrderedDict()
        self._jobs: dict[tuple, _Job] = {}
        self._waiting: deque[_Job] = deque()
        self._running: dict[int, _Job] = {}  # job id -> job, while a worker has it
        self._job_ids = itertools.count(1)
        self._heap: list[tuple[float, int, _Pending]] = []
        self._tick = itertools.count()
        self._stopping = False
        self._stopped = threading.Event()
        self._pool: worker.WorkerPool | None = None
        self._respawn: list[tuple[float, Any]] = []  # (monotonic time, slot) of workers to start again
        self._store = None
        self._store_q: queue.SimpleQueue = queue.SimpleQueue()
        self._threads: list[threading.Thread] = []
        self.session: zenoh.Session | None = None
        self._entities: list[Any] = []
        self._shm = _SharedViews(self._warn)
        self._n_views = 0
        self._n_bytes = 0
        self._rx_lock = threading.Lock()
        self._rx_bytes = 0  # views received by zenoh's callbacks and not yet looked at by the loop
        self._rx_limit = 4 * config.max_message_bytes
        self._next_expiry = 0.0
        self.counters = {
            "views": 0,
            "views_refused": 0,
            "views_expired": 0,
            "plans": 0,
            "cached": 0,
            "errors": 0,
            "crashes": 0,
            "jobs_dropped": 0,  # nobody waited any more when a worker was free: never handed over
            "jobs_late": 0,  # handed over in time, but the worker found the deadline passed: not planned
            "workers_killed": 0,
        }

    def _info(self, event: str, **fields) -> None:
        self.log.info(event, extra={"fields": {"instance": self.instance, **fields}})

    def _warn(self, event: str, **fields) -> None:
        self.log.warning(event, extra={"fields": {"instance": self.instance, **fields}})

    # -- life cycle -----------------------------------------------------------------------------------
    def start(self, session: zenoh.Session | None = None) -> Service:
        """Check the planner's configuration, start the workers (and wait until each has built its
        planner), then open zenoh and serve.

        Raises ``ValueError`` naming the setting when the configuration is refused (before any worker
        starts), :class:`service.worker.WorkerStartError` when a worker cannot start.
        """
        t0 = time.perf_counter()
        wc = worker.build_config(self.cfg)
        self._worker_config = wc
        merged = dict(wc.stages).get("merge")
        planner_views = merged.max_views if merged is not None else _default_max_views()
        self.max_sensors = self.cfg.max_sensors_per_scene or planner_views
        if self.max_sensors > planner_views:
            raise ValueError(
                f"max_sensors_per_scene = {self.max_sensors} exceeds the views the planner merges "
                f"(planner.merge.max_views = {planner_views}): every plan of a full scene would fail"
            )
        self._fd_limit = _raise_fd_limit()
        self.max_views = min(self.cfg.max_views, max((self._fd_limit - self.cfg.fd_reserve) // 2, 1))
        self._pool = worker.WorkerPool(self.cfg.workers, wc, self._on_worker)
        pids = self._pool.start()
        self._info(
            "workers_ready", workers=len(pids), pids=pids, ms=round((time.perf_counter() - t0) * 1e3, 1)
        )
        self._info(
            "budgets",
            max_scenes=self.cfg.max_scenes,
            max_sensors_per_scene=self.max_sensors,
            max_views=self.max_views,
            max_view_bytes=self.cfg.max_view_bytes,
            fd_limit=self._fd_limit,
            view_max_age_s=self.cfg.view_max_age_s,
        )
        try:
            if self.cfg.store:
                self._open_store()
            self._own_session = session is None
            mode = self.cfg.mode
            if session is None:
                zc = session_config(self.cfg)
                mode = json.loads(zc.get_json("mode"))
                session = zenoh.open(zc)
        except BaseException:  # the workers are ours: end them before the failure goes up
            self._pool.close(0.0)
            raise
        self.session = session
        p, inst = self.cfg.prefix, self.instance
        self._errors_pub = session.declare_publisher(
            keys.errors_key(p, inst), encoding=MSGPACK, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._entities = [
            session.declare_subscriber(keys.views_all(p), self._on_view),
            session.declare_queryable(keys.plan_all(p, inst), self._on_plan_query, complete=True),
            session.declare_queryable(keys.status_all(p, inst), self._on_status_query, complete=True),
            session.declare_queryable(keys.delete_all(p, inst), self._on_delete_query, complete=True),
            self._errors_pub,
        ]
        for name, target in (("loop", self._loop), ("store", self._store_loop)):
            t = threading.Thread(target=target, name=f"graspsearch-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        self._token = session.liveliness().declare_token(keys.alive_key(p, inst))
        self._info(
            "serving", prefix=p, mode=mode, listen=list(self.cfg.listen), connect=list(self.cfg.connect)
        )
        return self

    def _open_store(self) -> None:
        from .store import ViewStore

        c = self.cfg
        self._store = ViewStore(
            c.store,
            # a view stored longer ago than it may be held has expired (its capture came before)
            max_age_s=min(c.store_max_age_s, c.view_max_age_s),
            max_per_scene=c.store_max_per_scene,
            max_scenes=c.max_scenes,
            max_views=c.max_views,
            max_bytes=c.max_view_bytes,
            warn=self._warn,
        )
        n = 0
        for stored in self._store.load():  # one payload in memory at a time
            if self._accept_view(
                stored.scene, stored.sensor, stored.payload, from_store=True, stamp=stored.stamp
            ):
                n += 1
        self._info("store_loaded", directory=c.store, views=n, scenes=len(self._scenes))

    def request_stop(self) -> None:
        """Ask the service to stop (safe from a signal handler): refuse new work, finish the rest."""
        self._events.put(("stop",))

    def stop(self, timeout_s: float = 30.0) -> None:
        """Stop and wait: in-flight plans are answered or refused, entities undeclared, the workers ended."""
        if self.session is None:
            if self._pool is not None:
                self._pool.close(0.0)
            return
        self.request_stop()
        self._stopped.wait(timeout_s)
        self._teardown()

    def serve_forever(self) -> None:
        """Block until stopped (SIGINT/SIGTERM handlers call :meth:`request_stop`), then tear down."""
        while not self._stopped.wait(0.2):
            pass
        self._teardown()

    def _teardown(self) -> None:
        if self.session is None:
            return
        for ent in [self._token, *self._entities]:
            try:
                ent.undeclare()
            except zenoh.ZError:
                pass
        self._store_q.put(None)
        for t in self._threads:
            t.join(timeout=10)
        if self._own_session:
            try:
                self.session.close()  # zenoh bounds it, and raises when its close times out
            except zenoh.ZError as e:
                self._warn("session_close_failed", error=str(e))
        self.session = None
        if self._pool is not None:
            self._pool.close(timeout_s=10.0)
        self._shm.close()
        self._info("stopped", **self.counters)

    def worker_pids(self) -> list[int]:
        """Process ids of the live worker processes."""
        return self._pool.pids() if self._pool is not None else []

    # -- callbacks: copy and hand off, nothing else ---------------------------------------------------
    def _on_view(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self._events.put(("view_delete_sample", str(sample.key_expr)))
            return
        payload = sample.payload.to_bytes()
        with self._rx_lock:  # views received and not yet looked at are bounded in bytes
            full = self._rx_bytes + len(payload) > self._rx_limit
            if not full:
                self._rx_bytes += len(payload)
        if full:
            self._events.put(("view_dropped", str(sample.key_expr), len(payload)))
        else:
            self._events.put(("view", str(sample.key_expr), payload, time.monotonic()))

    def _on_query(self, kind: str, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        self._events.put(("query", kind, query, str(query.key_expr), payload, time.monotonic()))

    def _on_plan_query(self, query: zenoh.Query) -> None:
        self._on_query("plan", query)

    def _on_status_query(self, query: zenoh.Query) -> None:
        self._on_query("status", query)

    def _on_delete_query(self, query: zenoh.Query) -> None:
        self._on_query("delete", query)

    def _on_worker(self, kind: str, index: int, generation: int, value: Any) -> None:
        self._events.put(("worker", kind, index, generation, value))

    # -- the loop -------------------------------------------------------------------------------------
    def _loop(self) -> None:
        while True:
            timeout = 0.25  # expiry of views and stuck workers are looked at this often at least
            if self._heap:
                timeout = min(timeout, max(self._heap[0][0] - time.monotonic(), 0.0))
            if self._stopping:
                timeout = min(timeout, 0.05)
            try:
                ev = self._events.get(timeout=timeout)
            except queue.Empty:
                ev = None
            try:
                if ev is not None:
                    self._handle(ev)
                self._expire()
                self._dispatch()
            except Exception as e:  # the loop must survive anything: log it and go on
                self.log.exception("loop_error", extra={"fields": {"error": repr(e)}})
            if self._stopping and (not self._jobs or time.monotonic() > self._stop_by):
                self._refuse_all("the service instance is stopping")
                self._stopped.set()
                return

    def _handle(self, ev: tuple) -> None:
        match ev[0]:
            case "view":
                _, key, payload, _t = ev
                with self._rx_lock:
                    self._rx_bytes -= len(payload)
                parsed = keys.parse_view_key(self.cfg.prefix, key)
                if parsed is None:
                    err = ProtocolError(
                        "invalid_field",
                        f"bad view key {key[:300]!r}: scene and sensor must match [A-Za-z0-9_.-]+ "
                        f"with at most {keys.MAX_NAME_LEN} characters",
                        "key",
                    )
                    self._refuse_view("", "", err)
                    return
                self._accept_view(parsed[0], parsed[1], payload)
            case "view_delete_sample":
                _, key = ev
                parsed = keys.parse_view_key(self.cfg.prefix, key) or ("SCENE", "SENSOR")
                err = ProtocolError(
                    "bad_message",
                    f"a zenoh DELETE on the view key {key[:300]!r} deletes nothing: to forget a view, query "
                    f"{keys.delete_key(self.cfg.prefix, '*', *parsed)}",
                    "key",
                )
                self._refuse_view(*(("", "") if parsed == ("SCENE", "SENSOR") else parsed), err)
            case "view_dropped":
                _, key, n = ev
                parsed = keys.parse_view_key(self.cfg.prefix, key) or ("", "")
                err = ProtocolError(
                    "over_budget",
                    f"a view of {n} bytes arrived while {self._rx_limit} bytes of views waited to be looked "
                    "at (4 x max_message_bytes): it is dropped unread; publish more slowly",
                    "receive_queue",
                )
                self._refuse_view(parsed[0], parsed[1], err)
            case "query":
                _, kind, query, key, payload, t = ev
                if self._stopping:
                    self._reply_error(query, "shutting_down", "the service instance is stopping")
                elif kind == "plan":
                    self._on_request(query, key, payload, t)
                elif kind == "status":
                    self._on_status(query, key, payload)
                else:
                    self._on_delete(query, key)
            case "worker":
                self._on_worker_event(*ev[1:])
            case "stop":
                if not self._stopping:
                    self._stopping = True
                    self._stop_by = time.monotonic() + 10.0
                    try:
                        self._token.undeclare()  # clients stop choosing this instance
                    except zenoh.ZError:
                        pass
                    while self._waiting:  # not started: refused now; the running ones finish
                        job = self._waiting.popleft()
                        self._refuse_job(job, "shutting_down", "the service instance is stopping")
                        self._finish(job)
                    self._info("stopping", in_flight=len(self._jobs))

    # -- views ----------------------------------------------------------------------------------------
    def _refuse_view(self, scene: str, sensor: str, err: ProtocolError, seq: int | None = None) -> None:
        self.counters["views_refused"] += 1
        self._warn("view_refused", scene=scene, sensor=sensor, code=err.code, field=err.field, error=str(err))
        msg = ErrorReply(
            code=err.code,
            message=str(err),
            field=err.field,
            scene=scene,
            sensor=sensor,
            request_id="" if seq is None else str(seq),
            instance=self.instance,
        )
        try:
            self._errors_pub.put(encode(msg), encoding=MSGPACK)
        except zenoh.ZError as e:
            self._warn("error_publish_failed", error=str(e))

    def _capture_stamp(self, stamp: float, received: float) -> float:
        """The capture time a view is aged from: its stamp, or ``received`` (wall seconds) when the stamp
        is 0 (not given) or more than ``stamp_skew_s`` in the future."""
        if not (math.isfinite(stamp) and 0 < stamp <= received + self.cfg.stamp_skew_s):
            return received
        return stamp

    def _admit(self, scene: str, sensor: str, msg: ViewMsg, nbytes: int) -> ProtocolError | None:
        """Why a view may not be held (order, sensor cap, budgets), or None."""
        st = self._scenes.get(scene)
        held = st.views.get(sensor) if st is not None else None
        if held is not None and held.session == msg.session and msg.seq <= held.seq:
            return ProtocolError(
                "stale_view",
                f"view.seq {msg.seq} is not newer than the held seq {held.seq} of publisher session "
                f"{msg.session!r} (a view from a new session replaces it)",
                "view.seq",
            )
        if st is None and len(self._scenes) >= self.cfg.max_scenes:
            return ProtocolError(
                "over_budget",
                f"the service holds {len(self._scenes)} scenes, its limit (max_scenes): a view of a new "
                "scene is refused until a scene expires or is deleted",
                "scenes",
            )
        if held is None and st is not None and len(st.views) >= self.max_sensors:
            return ProtocolError(
                "too_many_sensors",
                f"scene {scene!r} holds views of {len(st.views)} sensors ({', '.join(sorted(st.views))}), "
                f"as many as the service plans on (max_sensors_per_scene = {self.max_sensors}): a view of "
                f"sensor {sensor!r} is refused until one of them expires ({self.cfg.view_max_age_s:g} s "
                f"after capture) or is deleted ({keys.delete_key(self.cfg.prefix, '*', scene, 'SENSOR')})",
                "view.sensor_id",
            )
        if held is None and self._n_views >= self.max_views:
            return ProtocolError(
                "over_budget",
                f"the service holds {self._n_views} views, its limit (max_views {self.cfg.max_views}, "
                f"file descriptors {self._fd_limit}): the view is refused",
                "views",
            )
        more = nbytes - (held.nbytes if held is not None else 0)
        if self._n_bytes + more > self.cfg.max_view_bytes:
            return ProtocolError(
                "over_budget",
                f"holding this view ({nbytes} bytes) would take the service past its limit of "
                f"{self.cfg.max_view_bytes} bytes of views (max_view_bytes; {self._n_bytes} held)",
                "bytes",
            )
        fds = _open_fds()
        if fds is not None and fds + 2 > self._fd_limit - self.cfg.fd_reserve:
            return ProtocolError(
                "over_budget",
                f"the service has {fds} file descriptors open of its {self._fd_limit} "
                f"({self.cfg.fd_reserve} kept free): the view is refused",
                "file_descriptors",
            )
        return None

    def _accept_view(
        self,
        scene: str,
        sensor: str,
        payload: bytes,
        *,
        from_store: bool = False,
        stamp: float | None = None,
    ) -> bool:
        """Decode, check and hold one view; ``stamp``: the capture stamp the store kept (a reload)."""
        try:
            msg = decode(payload, expect=ViewMsg, max_bytes=self.cfg.max_message_bytes)
            if msg.sensor_id != sensor:
                raise ProtocolError(
                    "invalid_field",
                    f"view.sensor_id {msg.sensor_id!r} differs from the key's sensor {sensor!r}",
                    "view.sensor_id",
                )
        except ProtocolError as e:
            if from_store:
                self._warn("stored_view_skipped", scene=scene, sensor=sensor, error=str(e))
                self._store.reject(scene, sensor, str(e))
            else:
                self._refuse_view(scene, sensor, e)
            return False
        now = time.time()
        captured = stamp if stamp is not None else self._capture_stamp(float(msg.stamp), now)
        age = now - captured
        session = msg.session
        if age > self.cfg.view_max_age_s:
            if from_store:
                return False  # expired while the service was down
            err = ProtocolError(
                "expired_view",
                f"view.stamp {msg.stamp:.6f} is {age:.1f} s old, older than the service keeps views "
                f"(view_max_age_s = {self.cfg.view_max_age_s:g})",
                "view.stamp",
            )
            self._refuse_view(scene, sensor, err, msg.seq)
            return False
        nbytes = max(len(payload), msg.depth.nbytes)  # held once: in shared memory, or as the payload
        err = self._admit(scene, sensor, msg, nbytes)
        if err is not None:
            if from_store:
                self._warn("stored_view_skipped", scene=scene, sensor=sensor, code=err.code, error=str(err))
            else:
                self._refuse_view(scene, sensor, err, msg.seq)
            return False
        st = self._scenes.get(scene)
        if st is None:
            st = self._scenes[scene] = _Scene()
        self._scenes.move_to_end(scene)
        old = st.views.pop(sensor, None)
        if old is not None:
            self._forget(old)
        ref = self._shm.share(msg, payload)
        st.views[sensor] = _Held(msg.seq, session, captured, tuple(msg.depth.shape), nbytes, ref)
        self._n_views += 1
        self._n_bytes += nbytes
        st.revision += 1
        st.cache.clear()
        self.counters["views"] += 1
        self._info(
            "view", scene=scene, sensor=sensor, seq=msg.seq, revision=st.revision, bytes=len(payload)
        )
        if self._store is not None and not from_store:
            self._store_q.put(("put", scene, sensor, msg.seq, payload, session, captured))
        return True

    def _forget(self, held: _Held) -> None:
        self._shm.retire(held.ref)
        self._n_views -= 1
        self._n_bytes -= held.nbytes

    def _drop_views(self, scene: str, sensors: list[str], reason: str) -> None:
        """Drop held views of ``scene`` (the scene too once it has none): a new revision, no cache."""
        st = self._scenes.get(scene)
        if st is None:
            return
        gone = [s for s in sensors if s in st.views]
        for s in gone:
            self._forget(st.views.pop(s))
        if gone:
            st.revision += 1
            st.cache.clear()
            self._info("views_dropped", scene=scene, sensors=gone, reason=reason, revision=st.revision)
        if not st.views:
            del self._scenes[scene]

    def _expire_views(self) -> None:
        now = time.time()
        for scene in list(self._scenes):
            st = self._scenes[scene]
            old = [s for s, h in st.views.items() if now - h.stamp > self.cfg.view_max_age_s]
            if old:
                self.counters["views_expired"] += len(old)
                self._drop_views(scene, old, "expired")

    def _store_loop(self) -> None:
        while True:
            item = self._store_q.get()
            if item is None:
                return
            try:
                if item[0] == "put":
                    _, scene, sensor, seq, payload, session, stamp = item
                    self._store.put(scene, sensor, seq, payload, session=session, stamp=stamp)
                else:
                    _, scene, sensor = item
                    self._store.delete(scene, sensor)
            except (OSError, ValueError, TypeError) as e:
                self._warn(f"store_{item[0]}_failed", scene=item[1], sensor=item[2], error=str(e))

    # -- queries --------------------------------------------------------------------------------------
    def _reply_error(self, query: zenoh.Query, code: str, message: str, field: str = "", **ctx) -> None:
        self.counters["errors"] += 1
        msg = ErrorReply(code=code, message=message, field=field, instance=self.instance, **ctx)
        self._warn("request_refused", code=code, field=field, error=message, **ctx)
        try:
            with query:
                query.reply_err(encode(msg), encoding=MSGPACK)
        except zenoh.ZError as e:
            self._warn("reply_failed", error=str(e))

    def _drop_query(self, query: zenoh.Query) -> None:
        try:
            query.drop()
        except zenoh.ZError:
            pass

    def _on_request(self, query: zenoh.Query, key: str, payload: bytes, t: float) -> None:
        p = self.cfg.prefix
        parsed = keys.parse_scene_key(p, key)
        if parsed is None or parsed[1] != "plan" or parsed[0] != self.instance:
            parts = key.split("/")
            if "plan" not in parts:
                self._drop_query(query)  # a wildcard that is no plan query (svc/**): the status answers
                return
            scene = parts[-1] if keys.is_name(parts[-1]) else "SCENE"
            self._reply_error(
                query,
                "invalid_field",
                f"plan query key {key[:300]!r} is refused: a plan query names one instance and one "
                f"scene, {p}/svc/{{instance}}/plan/{{scene}} (names [A-Za-z0-9_.-]+, at most "
                f"{keys.MAX_NAME_LEN} characters); for this instance: "
                f"{keys.plan_key(p, self.instance, scene)}; live instances hold liveliness tokens on "
                f"{keys.alive_all(p)}",
                "key",
            )
            return
        scene = parsed[2]
        try:
            req = decode(payload, expect=PlanRequest, max_bytes=1 << 20)
            if req.scene != scene:
                raise ProtocolError(
                    "invalid_field",
                    f"plan_request.scene {req.scene!r} differs from the key's scene {scene!r}",
                    "plan_request.scene",
                )
            g, c = worker.check_overrides(self._worker_config, req.gripper, req.constraints)
        except ProtocolError as e:
            self._reply_error(query, e.code, str(e), e.field, scene=scene)
            return
        except worker.OverrideError as e:
            self._reply_error(query, "invalid_field", str(e), e.field, scene=scene, request_id=req.request_id)
            return
        st = self._scenes.get(scene)
        if st is None or not st.views:
            self._reply_error(
                query,
                "unknown_scene",
                f"scene {scene!r} is unknown: no view of it is held",
                "scene",
                scene=scene,
                request_id=req.request_id,
            )
            return
        pend = _Pending(query, req, t, t + req.deadline_s)
        tgt = (
            req.target if req.target is None or isinstance(req.target, int) else tuple(map(float, req.target))
        )
        seed = 0 if req.seed is None else req.seed
        # a reply made with the scene also answers the same request without it (the scene is left out
        # of the answer), never the other way round: look for the plain variant first, then that one
        rkey = (req.k, tgt, seed, g, c, req.with_scene)
        variants = (rkey,) if req.with_scene else (rkey, (*rkey[:-1], True))
        for ckey in variants:
            body = st.cache.get(ckey)
            if body is not None:
                st.cache.move_to_end(ckey)
                self.counters["cached"] += 1
                self._answer(pend, body, cached=True)
                return
        job = next(
            (j for j in (self._jobs.get((scene, st.revision, v)) for v in variants) if j is not None), None
        )
        if job is None:
            jkey = (scene, st.revision, rkey)
            sensors = sorted(st.views)
            refs = tuple(st.views[s].ref for s in sensors)
            jid = next(self._job_ids)
            spec = worker.PlanJob(
                job_id=jid,
                views=refs,
                scene=scene,
                k=req.k,
                target=tgt,
                seed=seed,
                gripper=g,
                constraints=c,
                with_scene=req.with_scene,
                # the free objects are tried while most of the deadline is left (the reply needs the rest)
                budget_s=0.8 * req.deadline_s,
            )
            views = tuple((s, st.views[s].seq) for s in sensors)
            job = _Job(jid, jkey, scene, st.revision, views, spec)
            self._shm.hold(refs)
            self._jobs[jkey] = job
            self._waiting.append(job)
        pend.job = job
        job.pendings.append(pend)
        heapq.heappush(self._heap, (pend.deadline, next(self._tick), pend))

    # -- jobs and workers -----------------------------------------------------------------------------
    def _finish(self, job: _Job) -> None:
        """Forget a job (done, dropped or refused): its views' blocks may go."""
        if self._jobs.get(job.key) is job:
            del self._jobs[job.key]
            self._shm.release(job.job.views)
        self._running.pop(job.id, None)

    def _dispatch(self) -> None:
        """Hand waiting jobs to idle workers; drop the ones nobody waits for any more."""
        if self._stopping or self._pool is None:
            return
        now = time.monotonic()
        for when, s in list(self._respawn):
            if when <= now:
                self._respawn.remove((when, s))
                self._start_worker(s)
        idle = self._pool.idle()
        while idle and self._waiting:
            job = self._waiting.popleft()
            if job.abandoned():
                self.counters["jobs_dropped"] += 1
                self._finish(job)
                continue
            s = idle.pop()
            job.attempts += 1
            job.submitted = now
            job.running = True
            self._running[job.id] = job
            if not self._pool.submit(s, replace(job.job, deadline=job.deadline)):
                job.running = False
                self._running.pop(job.id, None)
                job.attempts -= 1
                self._waiting.appendleft(job)

    def _start_worker(self, s) -> None:
        new = self._pool.replace(s)
        if new is not None:
            self._info("worker_started", slot=new.index, pid=new.process.pid)

    def _on_worker_event(self, kind: str, index: int, generation: int, value: Any) -> None:
        s = self._pool.slot(index, generation) if self._pool is not None else None
        if s is None:
            return  # an event of a process replaced since
        if kind == "ready":
            self._pool.ready(s, value.pid)
            self._info("worker_ready", slot=index, pid=value.pid)
        elif kind == "start_failed":
            self._warn("worker_start_failed", slot=index, error=value.error)
        elif kind == "result":
            self._pool.finished(s)
            job = self._running.pop(value.job_id, None)
            if job is not None:
                job.running = False
                self._on_result(job, value)
        elif kind == "died":
            value = self._pool.reap(s)  # its exit code
            spec = s.job
            job = self._running.pop(spec.job_id, None) if spec is not None else None
            if s.killed:
                pass  # killed for a deadline: its job was abandoned and is forgotten
            elif job is not None:
                self.counters["crashes"] += 1
                self._warn("worker_died", slot=index, exit_code=value, scene=job.scene)
                job.running = False
                if job.attempts <= self.cfg.retry_crashed and not self._stopping and not job.abandoned():
                    n = job.attempts + 1
                    self._warn("job_retried", scene=job.scene, revision=job.revision, attempt=n)
                    self._waiting.appendleft(job)
                else:
                    why = f"the worker process died {job.attempts} times on this plan"
                    self._on_result(job, worker.JobFailed(job.id, "worker_crashed", why))
            if job is not None and job.abandoned():
                self._finish(job)
            if self._stopping:
                return
            if s.ready:
                self._start_worker(s)
            else:  # it died before it was ready: try again a little later, not in a tight loop
                self._respawn.append((time.monotonic() + 5.0, s))

    def _kill_stuck(self) -> None:
        now = time.monotonic()
        for s in self._pool.busy() if self._pool is not None else ():
            job = self._running.get(s.job.job_id)
            deadline = job.deadline if job is not None else s.started
            if not s.killed and now > deadline + self.cfg.job_grace_s:
                self.counters["workers_killed"] += 1
                self._warn(
                    "worker_killed",
                    slot=s.index,
                    pid=s.process.pid,
                    scene=job.scene if job is not None else "",
                    over_deadline_s=round(now - deadline, 3),
                )
                if job is not None:
                    self._finish(job)
                self._pool.kill(s)

    def _on_result(self, job: _Job, res) -> None:
        self._finish(job)
        if isinstance(res, worker.PlanDone):
            body = dict(res.body)
            body.update(revision=job.revision, views=[[s, q] for s, q in job.views])
            st = self._scenes.get(job.scene)
            if st is not None and st.revision == job.revision and res.complete:
                st.cache[job.key[2]] = body
                while len(st.cache) > self.cfg.cache_per_scene:
                    st.cache.popitem(last=False)
            self.counters["plans"] += 1
            self._info(
                "plan",
                scene=job.scene,
                revision=job.revision,
                status=body["status"],
                grasps=len(body["grasps"]),
                library_ms=round(res.library_ms, 1),
                job_ms=round(res.job_ms, 1),
                round_trip_ms=round((time.monotonic() - job.submitted) * 1e3, 1),
            )
            for p in job.pendings:
                self._answer(p, body, cached=False)
            return
        if res.code == "deadline_exceeded":
            self.counters["jobs_late"] += 1
        self._refuse_job(job, res.code, res.message, res.field)

    def _refuse_job(self, job: _Job, code: str, message: str, fld: str = "") -> None:
        """An error reply to every waiter of ``job`` not answered yet."""
        for p in job.pendings:
            if not p.answered:
                p.answered = True
                rid = p.request.request_id
                self._reply_error(p.query, code, message, fld, scene=job.scene, request_id=rid)

    def _answer(self, p: _Pending, body: dict, *, cached: bool) -> None:
        if p.answered:
            return
        p.answered = True
        out = dict(body)
        if not p.request.with_scene:
            out["scene_mesh"] = None
        out.update(
            cached=cached,
            instance=self.instance,
            request_id=p.request.request_id,
            service_ms=(time.monotonic() - p.received) * 1e3,
        )
        try:
            with p.query:
                p.query.reply(p.query.key_expr, encode_body(PlanReply.TYPE, out), encoding=MSGPACK)
        except zenoh.ZError as e:
            self._warn("reply_failed", error=str(e))

    def _expire(self) -> None:
        now = time.monotonic()
        while self._heap and self._heap[0][0] <= now:
            _, _, p = heapq.heappop(self._heap)
            if not p.answered:
                p.answered = True
                self._reply_error(
                    p.query,
                    "deadline_exceeded",
                    f"no plan within plan_request.deadline_s = {p.request.deadline_s:.3f} s",
                    "plan_request.deadline_s",
                    scene=p.request.scene,
                    request_id=p.request.request_id,
                )
            job = p.job
            if job is not None and not job.running and job.abandoned() and self._jobs.get(job.key) is job:
                # nobody waits for it: it never runs (the queue skips it) and its views may go
                self.counters["jobs_dropped"] += 1
                self._finish(job)
                try:
                    self._waiting.remove(job)
                except ValueError:
                    pass
        self._kill_stuck()
        if time.monotonic() >= self._next_expiry:
            self._next_expiry = time.monotonic() + 0.5
            self._expire_views()

    def _refuse_all(self, message: str) -> None:
        for job in list(self._jobs.values()):
            self._refuse_job(job, "shutting_down", message)
            self._finish(job)
        self._waiting.clear()
        # queries still queued behind the stop event
        while True:
            try:
                ev = self._events.get_nowait()
            except queue.Empty:
                return
            if ev[0] == "query":
                self._reply_error(ev[2], "shutting_down", message)

    # -- status and delete ----------------------------------------------------------------------------
    def _status_of(self, scene: str) -> StatusReply:
        st = self._scenes.get(scene)
        now = time.time()
        views = ()
        if st is not None:
            views = tuple(
                SensorStatus(sensor=s, seq=h.seq, stamp=h.stamp, age_s=max(now - h.stamp, 0.0), shape=h.shape)
                for s, h in sorted(st.views.items())
            )
        return StatusReply(
            scene=scene,
            revision=st.revision if st else 0,
            views=views,
            cached=bool(st and st.cache),
            instance=self.instance,
            jobs=len(self._jobs),
            workers=self.cfg.workers,
        )

    def _on_status(self, query: zenoh.Query, key: str, payload: bytes) -> None:
        if payload:  # zenoh's own tools send none
            try:
                decode(payload, expect=StatusRequest, max_bytes=1 << 16)
            except ProtocolError as e:
                self._reply_error(query, e.code, str(e), e.field)
                return
        p = self.cfg.prefix
        asked = zenoh.KeyExpr(key)
        last = key.rsplit("/", 1)[-1]
        if "*" not in last and "$" not in last:  # one scene named
            if not keys.is_name(last):
                self._reply_error(
                    query,
                    "invalid_field",
                    f"status query key {key[:300]!r}: a scene name matches [A-Za-z0-9_.-]+ with at most "
                    f"{keys.MAX_NAME_LEN} characters",
                    "key",
                )
                return
            scenes = [last]
        else:
            scenes = sorted(self._scenes)
        try:
            with query:
                for scene in scenes:
                    reply_key = keys.status_key(p, self.instance, scene)
                    if asked.intersects(zenoh.KeyExpr(reply_key)):
                        query.reply(reply_key, encode(self._status_of(scene)), encoding=MSGPACK)
        except zenoh.ZError as e:
            self._warn("reply_failed", error=str(e))

    def _on_delete(self, query: zenoh.Query, key: str) -> None:
        p = self.cfg.prefix
        parsed = keys.parse_delete_key(p, key)
        if parsed is None or parsed[0] not in ("*", self.instance):
            if "delete" not in key.split("/"):
                self._drop_query(query)  # a wildcard that is no delete query (svc/**)
                return
            self._reply_error(
                query,
                "invalid_field",
                f"delete query key {key[:300]!r} is refused: it names one scene, and one sensor or none: "
                f"{p}/svc/{{instance or *}}/delete/{{scene}}[/{{sensor}}] (names [A-Za-z0-9_.-]+, at most "
                f"{keys.MAX_NAME_LEN} characters)",
                "key",
            )
            return
        _, scene, sensor = parsed
        st = self._scenes.get(scene)
        sensors = [] if st is None else ([sensor] if sensor is not None else sorted(st.views))
        held = [s for s in sensors if st is not None and s in st.views]
        self._drop_views(scene, held, "deleted")
        self._info("deleted", scene=scene, sensor=sensor or "", views=len(held))
        if self._store is not None:
            self._store_q.put(("delete", scene, sensor))
        reply_key = keys.delete_key(p, self.instance, scene, sensor)
        try:
            with query:
                query.reply(reply_key, encode(self._status_of(scene)), encoding=MSGPACK)
        except zenoh.ZError as e:
            self._warn("reply_failed", error=str(e))


def _default_max_views() -> int:
    from graspsearch.merge import MergeParams

    return MergeParams().max_views
