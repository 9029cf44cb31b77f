"""The zenoh grasp service: views in, plans out, the pipeline in a pool of worker processes.

Threads and processes::

    zenoh callbacks ──put──> events queue ──> loop thread (all scene state, cache, deadlines, replies)
                                                 │  submit / done
                                                 v
                                        process pool (spawn, started before zenoh.open, 1 thread each)
    loop thread ──> store queue ──> store thread (durable view store: file writes, fsync)

The zenoh callbacks only copy the payload and put an event on an unbounded queue, so zenoh's receive path
never blocks.  The loop thread owns every piece of state (scenes, their revisions, the plan cache, pending
queries, running jobs): no locks.  Each scene keeps the latest view of each sensor; every accepted view
raises the scene's revision and empties its plan cache.  The cache and the running jobs are keyed by the
request (k, target, seed, overrides, with_scene): a plan made with the scene mesh also answers, or joins,
the same request without it (the mesh left out), never the other way round.  Every plan query is
answered exactly once: with a plan, or an error reply (unknown scene, bad request, deadline passed, worker
crashed twice, shutting down); never silence.  A worker killed mid-job breaks the pool: the pool is
rebuilt and the job retried ``retry_crashed`` times, then refused with ``worker_crashed``.
"""

from __future__ import annotations

import concurrent.futures as cf
import heapq
import itertools
import json
import logging
import multiprocessing
import os
import queue
import sys
import threading
import time
from collections import OrderedDict
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from multiprocessing import shared_memory
from typing import Any

import numpy as np
import zenoh

from client import keys
from client.client import zenoh_config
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

__all__ = ["Service", "json_logger", "session_config"]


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
    from client.protocol import MAX_MESSAGE_BYTES

    key = "transport/link/rx/max_message_size"
    limit = max(cfg.max_message_bytes, MAX_MESSAGE_BYTES) + 64 * 1024
    zc.insert_json5(key, json.dumps(min(limit, int(json.loads(zc.get_json(key))))))
    return zc


def _shutdown_pool(pool: cf.ProcessPoolExecutor, timeout_s: float) -> None:
    """Shut ``pool`` down, waiting at most ``timeout_s`` for running jobs; then kill what is left.

    ``shutdown(wait=True)`` would wait for a running job however long it takes (a stuck worker hangs the
    stop for ever).  The executor keeps its processes in ``_processes`` (pid -> Process).
    """
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    end = time.monotonic() + timeout_s
    for proc in procs:
        proc.join(max(end - time.monotonic(), 0.0))
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)


# ------------------------------------------------------------------------------------------------ state
@dataclass
class _Held:
    seq: int
    stamp: float
    shape: tuple[int, int]
    payload: bytes
    received: float  # monotonic
    ref: tuple = ()  # what a worker job gets: worker.view_ref(...) (shared memory) or ("bytes", payload)


@dataclass
class _Scene:
    revision: int = 0
    views: dict[str, _Held] = field(default_factory=dict)
    # request key (k, target, seed, gripper, constraints, with_scene) -> reply body (this revision)
    cache: OrderedDict = field(default_factory=OrderedDict)


@dataclass
class _Pending:
    query: zenoh.Query
    request: PlanRequest
    received: float  # monotonic
    deadline: float  # monotonic
    answered: bool = False


@dataclass
class _Job:
    key: tuple
    scene: str
    revision: int
    views: tuple[tuple[str, int], ...]
    args: tuple
    pendings: list[_Pending] = field(default_factory=list)
    attempts: int = 0
    submitted: float = 0.0  # monotonic, last submission


class _SharedViews:
    """Depth images of held views in shared memory, so a plan job hands workers names, not megabytes.

    Each accepted view gets one block; a block is unlinked once its view is replaced (or its scene
    dropped) and no job that uses it is in flight.  Used from the loop thread only.  When shared memory
    is not available the view's wire bytes are sent instead (``("bytes", payload)``).
    """

    def __init__(self, warn) -> None:
        self._blocks: dict[str, shared_memory.SharedMemory] = {}
        self._refs: dict[str, int] = {}
        self._retired: set[str] = set()
        self._warn = warn
        self._enabled = True

    def share(self, msg: ViewMsg, payload: bytes) -> tuple:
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
        return ("bytes", payload)

    def hold(self, refs) -> None:
        for r in refs:
            if r[0] == "shm":
                self._refs[r[1]] = self._refs.get(r[1], 0) + 1

    def release(self, refs) -> None:
        for r in refs:
            if r[0] == "shm":
                self._refs[r[1]] -= 1
                if self._refs[r[1]] <= 0:
                    del self._refs[r[1]]
                    if r[1] in self._retired:
                        self._unlink(r[1])

    def retire(self, ref: tuple) -> None:
        if ref and ref[0] == "shm":
            if ref[1] in self._refs:
                self._retired.add(ref[1])
            else:
                self._unlink(ref[1])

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
    opened from the configuration after the worker pool is up.
    """

    def __init__(self, config: ServiceConfig, *, log: logging.Logger | None = None) -> None:
        self.cfg = config
        self.log = log or json_logger(level=config.log_level)
        self.instance = config.instance
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._scenes: OrderedDict[str, _Scene] = OrderedDict()
        self._jobs: dict[tuple, _Job] = {}
        self._heap: list[tuple[float, int, _Pending]] = []
        self._tick = itertools.count()
        self._stopping = False
        self._stopped = threading.Event()
        self._pool: cf.ProcessPoolExecutor | None = None
        self._pool_gen = 0
        self._store = None
        self._store_q: queue.SimpleQueue = queue.SimpleQueue()
        self._threads: list[threading.Thread] = []
        self.session: zenoh.Session | None = None
        self._entities: list[Any] = []
        self._shm = _SharedViews(self._warn)
        self.counters = {"views": 0, "views_refused": 0, "plans": 0, "cached": 0, "errors": 0, "crashes": 0}

    def _info(self, event: str, **fields) -> None:
        self.log.info(event, extra={"fields": {"instance": self.instance, **fields}})

    def _warn(self, event: str, **fields) -> None:
        self.log.warning(event, extra={"fields": {"instance": self.instance, **fields}})

    # -- pool -----------------------------------------------------------------------------------------
    def _new_pool(self) -> cf.ProcessPoolExecutor:
        # children inherit the environment: cap their threads before they import numpy or Open3D
        os.environ.update(worker.THREAD_ENV)
        plain = asdict(self.cfg)
        pool = cf.ProcessPoolExecutor(
            max_workers=self.cfg.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=worker.init_worker,
            initargs=(plain,),
        )
        self._pool_gen += 1
        return pool

    def _warm(self, timeout_s: float = 300.0) -> list[int]:
        futs = [self._pool.submit(worker.warm, i) for i in range(self.cfg.workers)]
        return [f.result(timeout=timeout_s) for f in futs]

    # -- life cycle -----------------------------------------------------------------------------------
    def start(self, session: zenoh.Session | None = None) -> Service:
        """Start the pool (and wait until every worker has built its planner), then open zenoh and serve."""
        t0 = time.perf_counter()
        self._pool = self._new_pool()
        try:
            pids = self._warm()
        except BrokenProcessPool:
            raise RuntimeError(
                "worker processes failed to start: the planner configuration is refused (see the log above)"
            ) from None
        self._info(
            "workers_ready", workers=len(pids), pids=pids, ms=round((time.perf_counter() - t0) * 1e3, 1)
        )
        if self.cfg.store:
            self._open_store()
        self._own_session = session is None
        mode = self.cfg.mode
        if session is None:
            zc = session_config(self.cfg)
            mode = json.loads(zc.get_json("mode"))
            session = zenoh.open(zc)
        self.session = session
        p, inst = self.cfg.prefix, self.instance
        self._errors_pub = session.declare_publisher(
            keys.errors_key(p, inst), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._entities = [
            session.declare_subscriber(keys.views_all(p), self._on_view),
            session.declare_queryable(keys.plan_all(p, inst), self._on_query, complete=True),
            session.declare_queryable(keys.status_all(p, inst), self._on_query, complete=True),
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
            c.store, max_age_s=c.store_max_age_s, max_per_scene=c.store_max_per_scene,
            max_scenes=c.max_scenes, warn=self._warn,
        )
        n = 0
        for stored in self._store.load():  # one payload in memory at a time
            if self._accept_view(stored.scene, stored.sensor, stored.payload, from_store=True):
                n += 1
        self._info("store_loaded", directory=self.cfg.store, views=n, scenes=len(self._scenes))

    def request_stop(self) -> None:
        """Ask the service to stop (safe from a signal handler): refuse new work, finish the rest."""
        self._events.put(("stop",))

    def stop(self, timeout_s: float = 30.0) -> None:
        """Stop and wait: in-flight plans are answered or refused, entities undeclared, the pool shut down."""
        if self.session is None:
            if self._pool is not None:
                self._pool.shutdown(wait=False, cancel_futures=True)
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
            _shutdown_pool(self._pool, timeout_s=10.0)
        self._shm.close()
        self._info("stopped", **self.counters)

    # -- zenoh callbacks: copy and hand off, nothing else ---------------------------------------------
    def _on_view(self, sample: zenoh.Sample) -> None:
        self._events.put(("view", str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))

    def _on_query(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        self._events.put(("query", query, str(query.key_expr), payload, time.monotonic()))

    # -- the loop -------------------------------------------------------------------------------------
    def _loop(self) -> None:
        while True:
            timeout = None
            if self._heap:
                timeout = max(self._heap[0][0] - time.monotonic(), 0.0)
            if self._stopping:
                timeout = 0.05 if timeout is None else min(timeout, 0.05)
            try:
                ev = self._events.get(timeout=timeout)
            except queue.Empty:
                ev = None
            try:
                if ev is not None:
                    self._handle(ev)
                self._expire()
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
                parsed = keys.parse_view_key(self.cfg.prefix, key)
                if parsed is None:
                    self._refuse_view("", "", ProtocolError("invalid_field", f"bad view key {key!r}", "key"))
                    return
                self._accept_view(parsed[0], parsed[1], payload)
            case "query":
                _, query, key, payload, t = ev
                self._on_request(query, key, payload, t)
            case "done":
                _, job, gen, fut = ev
                self._on_done(job, gen, fut)
            case "stop":
                if not self._stopping:
                    self._stopping = True
                    self._stop_by = time.monotonic() + 10.0
                    try:
                        self._token.undeclare()  # clients stop choosing this instance
                    except zenoh.ZError:
                        pass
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
            self._errors_pub.put(encode(msg))
        except zenoh.ZError as e:
            self._warn("error_publish_failed", error=str(e))

    def _accept_view(self, scene: str, sensor: str, payload: bytes, *, from_store: bool = False) -> bool:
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
        st = self._scenes.get(scene)
        held = st.views.get(sensor) if st is not None else None
        if held is not None and msg.seq <= held.seq:
            err = ProtocolError(
                "stale_view", f"view.seq {msg.seq} is not newer than the held seq {held.seq}", "view.seq"
            )
            if not from_store:
                self._refuse_view(scene, sensor, err, msg.seq)
            return False
        if st is None:
            st = self._scenes[scene] = _Scene()
            while len(self._scenes) > self.cfg.max_scenes:
                dropped, gone = self._scenes.popitem(last=False)
                for h in gone.views.values():
                    self._shm.retire(h.ref)
                self._warn("scene_dropped", scene=dropped, reason="max_scenes")
        self._scenes.move_to_end(scene)
        old = st.views.get(sensor)
        if old is not None:
            self._shm.retire(old.ref)
        ref = self._shm.share(msg, payload)
        st.views[sensor] = _Held(msg.seq, msg.stamp, tuple(msg.depth.shape), payload, time.monotonic(), ref)
        st.revision += 1
        st.cache.clear()
        self.counters["views"] += 1
        self._info("view", scene=scene, sensor=sensor, seq=msg.seq, revision=st.revision, bytes=len(payload))
        if self._store is not None and not from_store:
            self._store_q.put((scene, sensor, msg.seq, payload, msg.session, msg.stamp))
        return True

    def _store_loop(self) -> None:
        while True:
            item = self._store_q.get()
            if item is None:
                return
            try:
                self._store.put(*item[:4], session=item[4], stamp=item[5])
            except (OSError, ValueError, TypeError) as e:
                self._warn("store_put_failed", scene=item[0], sensor=item[1], error=str(e))

    # -- queries --------------------------------------------------------------------------------------
    def _reply_error(self, query: zenoh.Query, code: str, message: str, field: str = "", **ctx) -> None:
        self.counters["errors"] += 1
        msg = ErrorReply(code=code, message=message, field=field, instance=self.instance, **ctx)
        self._warn("request_refused", code=code, field=field, error=message, **ctx)
        try:
            with query:
                query.reply_err(encode(msg))
        except zenoh.ZError as e:
            self._warn("reply_failed", error=str(e))

    def _on_request(self, query: zenoh.Query, key: str, payload: bytes, t: float) -> None:
        parsed = keys.parse_scene_key(self.cfg.prefix, key)
        if parsed is None:
            self._reply_error(query, "invalid_field", f"bad query key {key!r}", "key")
            return
        _, kind, scene = parsed
        if self._stopping:
            self._reply_error(query, "shutting_down", "the service instance is stopping", scene=scene)
            return
        if kind == "status":
            self._on_status(query, scene, payload)
            return
        try:
            req = decode(payload, expect=PlanRequest, max_bytes=1 << 20)
            if req.scene != scene:
                raise ProtocolError(
                    "invalid_field",
                    f"plan_request.scene {req.scene!r} differs from the key's scene {scene!r}",
                    "plan_request.scene",
                )
        except ProtocolError as e:
            self._reply_error(query, e.code, str(e), e.field, scene=scene)
            return
        st = self._scenes.get(scene)
        if st is None or not st.views:
            self._reply_error(
                query,
                "unknown_scene",
                f"scene {scene!r} is unknown: no view of it was received",
                "scene",
                scene=scene,
                request_id=req.request_id,
            )
            return
        p = _Pending(query, req, t, t + req.deadline_s)
        tgt = (
            req.target if req.target is None or isinstance(req.target, int) else tuple(map(float, req.target))
        )
        seed = 0 if req.seed is None else req.seed
        g, c = tuple(sorted(req.gripper.items())), tuple(sorted(req.constraints.items()))
        # a reply made with the scene also answers the same request without it (the scene is left out
        # of the answer), never the other way round: look for the plain variant first, then that one
        rkey = (req.k, tgt, seed, g, c, req.with_scene)
        variants = (rkey,) if req.with_scene else (rkey, (*rkey[:-1], True))
        for ckey in variants:
            body = st.cache.get(ckey)
            if body is not None:
                st.cache.move_to_end(ckey)
                self.counters["cached"] += 1
                self._answer(p, body, cached=True)
                return
        job = next(
            (j for j in (self._jobs.get((scene, st.revision, v)) for v in variants) if j is not None), None
        )
        if job is None:
            jkey = (scene, st.revision, rkey)
            sensors = sorted(st.views)
            views = tuple((s, st.views[s].seq) for s in sensors)
            args = (
                [st.views[s].ref for s in sensors],
                scene,
                req.k,
                tgt if tgt is None or isinstance(tgt, int) else list(tgt),
                seed,
                dict(req.gripper),
                dict(req.constraints),
                req.with_scene,
                # the free objects are tried while most of the deadline is left (the reply needs the rest)
                0.8 * req.deadline_s,
            )
            job = _Job(jkey, scene, st.revision, views, args)
            self._shm.hold(args[0])
            self._jobs[jkey] = job
            self._submit(job)
        job.pendings.append(p)
        heapq.heappush(self._heap, (p.deadline, next(self._tick), p))

    def _submit(self, job: _Job) -> None:
        job.attempts += 1
        job.submitted = time.monotonic()
        gen = self._pool_gen
        try:
            fut = self._pool.submit(worker.plan_job, *job.args)
        except (BrokenProcessPool, RuntimeError):
            self._rebuild_pool(gen)
            gen = self._pool_gen
            fut = self._pool.submit(worker.plan_job, *job.args)
        fut.add_done_callback(lambda f, job=job, gen=gen: self._events.put(("done", job, gen, f)))

    def _rebuild_pool(self, broken_gen: int) -> None:
        if broken_gen != self._pool_gen:
            return  # already rebuilt
        self.counters["crashes"] += 1
        self._warn("pool_rebuilt", reason="a worker process died")
        old = self._pool
        self._pool = self._new_pool()
        old.shutdown(wait=False, cancel_futures=True)

    def _on_done(self, job: _Job, gen: int, fut: cf.Future) -> None:
        try:
            res = fut.result()
        except BrokenProcessPool:
            self._rebuild_pool(gen)
            if job.attempts <= self.cfg.retry_crashed and not self._stopping:
                self._warn("job_retried", scene=job.scene, revision=job.revision, attempt=job.attempts + 1)
                self._submit(job)
                return
            res = (
                "error",
                "worker_crashed",
                f"the worker process died {job.attempts} times on this plan",
                "",
            )
        except Exception as e:  # a bug in the worker: refuse with the reason rather than stay silent
            res = ("error", "internal", f"{type(e).__name__}: {e}", "")
        if self._jobs.pop(job.key, None) is not None:
            self._shm.release(job.args[0])
        if res[0] == "ok":
            _, body, ms, job_ms, complete = res
            body.update(revision=job.revision, views=[[s, q] for s, q in job.views])
            st = self._scenes.get(job.scene)
            if st is not None and st.revision == job.revision and complete:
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
                library_ms=round(ms, 1),
                job_ms=round(job_ms, 1),
                round_trip_ms=round((time.monotonic() - job.submitted) * 1e3, 1),
            )
            for p in job.pendings:
                self._answer(p, body, cached=False)
        else:
            _, code, message, fld = res
            for p in job.pendings:
                if not p.answered:
                    p.answered = True
                    self._reply_error(
                        p.query, code, message, fld, scene=job.scene, request_id=p.request.request_id
                    )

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
                p.query.reply(p.query.key_expr, encode_body(PlanReply.TYPE, out))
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

    def _refuse_all(self, message: str) -> None:
        for job in self._jobs.values():
            for p in job.pendings:
                if not p.answered:
                    p.answered = True
                    self._reply_error(p.query, "shutting_down", message, scene=job.scene)
            self._shm.release(job.args[0])
        self._jobs.clear()
        # queries still queued behind the stop event
        while True:
            try:
                ev = self._events.get_nowait()
            except queue.Empty:
                return
            if ev[0] == "query":
                self._reply_error(ev[1], "shutting_down", message)

    def _on_status(self, query: zenoh.Query, scene: str, payload: bytes) -> None:
        try:
            decode(payload, expect=StatusRequest, max_bytes=1 << 16)
        except ProtocolError as e:
            self._reply_error(query, e.code, str(e), e.field, scene=scene)
            return
        st = self._scenes.get(scene)
        now = time.monotonic()
        views = ()
        if st is not None:
            views = tuple(
                SensorStatus(s, h.seq, h.stamp, now - h.received, h.shape)
                for s, h in sorted(st.views.items())
            )
        reply = StatusReply(
            scene=scene,
            revision=st.revision if st else 0,
            views=views,
            cached=bool(st and st.cache),
            instance=self.instance,
            jobs=len(self._jobs),
            workers=self.cfg.workers,
        )
        try:
            with query:
                query.reply(query.key_expr, encode(reply))
        except zenoh.ZError as e:
            self._warn("reply_failed", error=str(e))
