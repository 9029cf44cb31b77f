"""The worker side of the service: a typed contract and a pool of worker processes of the service's own.

The contract (every object crossing to a worker or back is a small frozen dataclass, picklable):

- :class:`WorkerConfig`: what a worker builds its planner from, made and checked by :func:`build_config`
  in the service BEFORE any worker starts (a bad setting is refused there, naming its field): the
  library's :class:`graspsearch.pipeline.PlannerConfig` (the gripper already loaded) and each stage's
  frozen parameters, plus the reply's ``frame_id``.
- :class:`PlanJob`: one plan; its views as :class:`ViewRef` (a shared-memory block name, or the wire
  bytes), the request's k, target, seed, bounded overrides (:func:`check_overrides`, run by the service
  before the job is queued), the planner's time budget and the monotonic deadline of its last waiter.
- :class:`PlanDone` or :class:`JobFailed` back (``job_id`` says which job), and :class:`Ready` once a
  worker has built its planner (or why it could not).

:class:`WorkerPool` runs ``n`` spawned processes (never forked: zenoh may be open), each with one duplex
pipe and one reader thread.  The caller hands a job to an idle worker only, so waiting work stays with
the caller (which drops a job whose every waiter has given up before it runs), and a worker stuck on a
job is killed and replaced alone (:meth:`WorkerPool.replace`).  The processes' handles are the pool's
own: no private API of the standard library.

Deadlines are ``time.monotonic()`` values: on Linux that is CLOCK_MONOTONIC, the same clock in every
process of the machine.  A worker checks the deadline before it loads the views and before it plans;
the planner stops trying further objects after ``budget_s``.

In a worker there is one :class:`_WorkerState` (the base planner, a bounded cache of planners with
per-request overrides that share the base planner's arm model, a bounded cache of loaded views).

This module imports only the standard library (and :mod:`graspsearch.stages`, which does too) at import
time: the library is imported in the service by :func:`build_config` and in the workers by
:func:`init_worker`.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

from graspsearch.stages import planner_overrides, stage_class

__all__ = [
    "THREAD_ENV",
    "OVERRIDES",
    "Bound",
    "OverrideError",
    "WorkerConfig",
    "ViewRef",
    "PlanJob",
    "PlanDone",
    "JobFailed",
    "Ready",
    "WorkerPool",
    "WorkerStartError",
    "build_config",
    "check_overrides",
    "init_worker",
    "run_job",
    "view_ref",
]

#: Environment that caps every numeric library to one thread (set before they are imported).
THREAD_ENV: dict[str, str] = {
    "OMP_NUM_THREADS": "1",
    "OMP_WAIT_POLICY": "PASSIVE",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}


@dataclass(frozen=True)
class Bound:
    """The range a per-request override may take: ``lo <= value <= hi`` (``kind`` int, float or bool),
    ``stage``: the planner stage it sets (gripper overrides set the gripper)."""

    lo: float
    hi: float
    kind: str = "float"
    stage: str = ""
    unit: str = ""


#: Per-request overrides a plan request may carry, each with its bounds: request map -> name -> Bound.
#: Gripper overrides leave the tool frame where it is (finger_length and pad_from_tip would move it off
#: the arm model the worker shares between requests: configure another hand on the service instead).
OVERRIDES: dict[str, dict[str, Bound]] = {
    "gripper": {
        "min_opening": Bound(0.0, 0.3, unit="m"),
        "max_opening": Bound(0.005, 0.3, unit="m"),
        "clearance": Bound(0.0, 0.05, unit="m"),
        "finger_width": Bound(0.001, 0.1, unit="m"),
        "finger_thickness": Bound(0.001, 0.05, unit="m"),
        "pregrasp_distance": Bound(0.0, 0.3, unit="m"),
    },
    "constraints": {
        "n_fan": Bound(1, 64, "int", "constraints"),
        "max_rise": Bound(-1.0, 1.0, stage="constraints", unit="cosine"),
        "min_separation_deg": Bound(0.0, 90.0, stage="constraints", unit="degrees"),
        "max_ik_tries": Bound(1, 16, "int", "constraints"),
        "max_joint_step": Bound(0.01, 2 * math.pi, stage="constraints", unit="rad"),
        "link_radius": Bound(0.0, 0.2, stage="constraints", unit="m"),
        "check_links": Bound(0, 1, "bool", "constraints"),
        "q_min": Bound(0.0, 1.0, stage="tabu"),
        "max_iter": Bound(1, 5000, "int", "tabu", "iterations"),
    },
}

#: Distinct override sets a worker keeps a planner for (least recently used dropped first).
OVERRIDE_CACHE = 8
#: Loaded views a worker keeps (by shared-memory block name).
VIEW_CACHE = 24


class OverrideError(ValueError):
    """A per-request override is refused; ``field`` is its dotted name (``plan_request.gripper.x``)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


class WorkerStartError(RuntimeError):
    """The worker processes could not be started: the message says why (a worker's own words)."""


# ------------------------------------------------------------------------------------- the contract
@dataclass(frozen=True)
class WorkerConfig:
    """What every worker builds its planner from (picklable; plain values and frozen dataclasses).

    planner : :class:`graspsearch.pipeline.PlannerConfig`, its ``gripper`` a loaded ``Gripper``
    stages : (stage name, its frozen parameters) pairs, keywords of ``Planner``
    frame_id : the frame plan replies name for their poses
    """

    planner: Any
    stages: tuple[tuple[str, Any], ...] = ()
    frame_id: str = "world"


@dataclass(frozen=True)
class ViewRef:
    """One held view as a job carries it.

    block : name of the shared-memory block holding the depth image ((h, w) float32, metres), or ""
    shape : (h, w) of that image
    fields : (name, value) pairs of the view message's other fields (already validated by the service)
    payload : the view's wire message when shared memory is unavailable (``block`` is then "")
    """

    block: str = ""
    shape: tuple[int, int] = (0, 0)
    fields: tuple[tuple[str, Any], ...] = ()
    payload: bytes = b""


@dataclass(frozen=True)
class PlanJob:
    """One plan for a worker.

    target : None, a selection rank, or a (x, y, z) world point, metres
    gripper, constraints : (name, value) override pairs, checked by :func:`check_overrides`
    budget_s : seconds after which the planner tries no further free object
    deadline : ``time.monotonic()`` of the last waiter's deadline; a worker past it plans nothing
    """

    job_id: int
    views: tuple[ViewRef, ...]
    scene: str
    k: int = 3
    target: None | int | tuple[float, float, float] = None
    seed: int = 0
    gripper: tuple[tuple[str, float], ...] = ()
    constraints: tuple[tuple[str, float], ...] = ()
    with_scene: bool = False
    budget_s: float | None = None
    deadline: float = math.inf


@dataclass(frozen=True)
class PlanDone:
    """A plan made: ``body`` the plan reply's fields (:meth:`client.protocol.PlanReply.body`),
    ``library_ms`` the pipeline's wall time and ``job_ms`` the whole job's, milliseconds; ``complete``
    false when the time budget left free objects untried (such a plan is not cached)."""

    job_id: int
    body: dict = field(repr=False)
    library_ms: float = 0.0
    job_ms: float = 0.0
    complete: bool = True


@dataclass(frozen=True)
class JobFailed:
    """A job refused: ``code`` one of :data:`client.errors.ERROR_CODES`, ``field`` the dotted field."""

    job_id: int
    code: str
    message: str
    field: str = ""


@dataclass(frozen=True)
class Ready:
    """A worker's first message: its pid, and ``error`` "" or why its planner could not be built."""

    pid: int
    error: str = ""


# ------------------------------------------------------------------------------ service-side checks


def build_config(cfg) -> WorkerConfig:
    """The typed, checked worker configuration of a :class:`service.config.ServiceConfig`.

    Builds each stage's parameters and one trial ``Planner`` (its gripper and arm model: milliseconds),
    so a bad setting is refused here, before any worker starts.  Raises ``ValueError`` naming the setting
    (``planner.tabu.max_iter``, ``gripper``, ``urdf``, ``tool_frame``, ``world_M_base``).
    """
    import numpy as np

    from graspsearch.gripper import load_gripper
    from graspsearch.pipeline import Planner, PlannerConfig

    stages = tuple(planner_overrides(cfg.planner).items())
    try:
        gripper = load_gripper(cfg.gripper)
    except (OSError, TypeError, ValueError) as e:
        raise ValueError(f"gripper {cfg.gripper!r} is refused: {e}") from None
    base = None
    if cfg.world_M_base is not None:
        base = np.asarray(cfg.world_M_base, dtype=np.float64)
        if base.shape != (4, 4) or not np.isfinite(base).all():
            raise ValueError(f"world_M_base must be 4 x 4 finite numbers, got {cfg.world_M_base!r}")
        base = tuple(map(tuple, base.tolist()))
    planner = PlannerConfig(
        gripper=gripper,
        urdf=cfg.urdf,
        tool_frame=cfg.tool_frame,
        world_M_base=base,
        reachability=bool(cfg.reachability),
    )
    try:
        Planner.from_config(planner, **dict(stages))
    except (OSError, TypeError, ValueError) as e:
        what = "urdf/tool_frame/world_M_base" if cfg.reachability else "planner"
        raise ValueError(f"{what}: the planner cannot be built: {e}") from None
    return WorkerConfig(planner=planner, stages=stages, frame_id=cfg.frame_id)


def _check_value(where: str, name: str, value: float, b: Bound) -> float | int | bool:
    f = f"plan_request.{where}.{name}"
    if not (isinstance(value, int | float) and math.isfinite(value)):
        raise OverrideError(f, f"{f} must be a finite number, got {value!r}")
    if b.kind == "bool":
        if value not in (0, 1):
            raise OverrideError(f, f"{f} must be 0 or 1 (false or true), got {value!r}")
        return bool(value)
    if b.kind == "int" and not float(value).is_integer():
        raise OverrideError(f, f"{f} must be an integer, got {value!r}")
    if not b.lo <= value <= b.hi:
        unit = f" {b.unit}" if b.unit else ""
        raise OverrideError(f, f"{f} = {value!r} is outside [{b.lo:g}, {b.hi:g}]{unit}")
    return int(value) if b.kind == "int" else float(value)


def check_overrides(
    config: WorkerConfig, gripper: dict[str, float], constraints: dict[str, float]
) -> tuple[tuple[tuple[str, Any], ...], tuple[tuple[str, Any], ...]]:
    """The per-request overrides of a plan request, checked against :data:`OVERRIDES` and against the
    planner they change (the gripper's own cross checks, each stage's): sorted (name, value) pairs.

    Raises :class:`OverrideError` naming the field (``plan_request.constraints.n_fan``).
    """
    out = []
    for where, given in (("gripper", gripper), ("constraints", constraints)):
        allowed = OVERRIDES[where]
        pairs = []
        for name in sorted(given):
            if name not in allowed:
                f = f"plan_request.{where}.{name}"
                raise OverrideError(
                    f, f"{f} is not a per-request {where} override (allowed: {sorted(allowed)})"
                )
            pairs.append((name, _check_value(where, name, given[name], allowed[name])))
        out.append(tuple(pairs))
    g, c = out
    if g:
        try:
            replace(config.planner.gripper, **dict(g))
        except ValueError as e:
            name = next((n for n, _ in g if f"gripper.{n}" in str(e)), g[0][0])
            raise OverrideError(f"plan_request.gripper.{name}", f"plan_request.{e}") from None
    if c:
        try:
            _override_stages(config, c)
        except ValueError as e:
            f = f"plan_request.constraints.{c[0][0]}"
            raise OverrideError(f, f"plan_request.constraints: {e}") from None
    return g, c


def _override_stages(config: WorkerConfig, constraints: tuple[tuple[str, Any], ...]) -> dict[str, Any]:
    """The stage parameters of ``config`` with constraint overrides applied (each to its stage)."""
    stages = dict(config.stages)
    for stage in {OVERRIDES["constraints"][n].stage for n, _ in constraints}:
        over = {n: v for n, v in constraints if OVERRIDES["constraints"][n].stage == stage}
        base = stages.get(stage) or stage_class(stage)()
        stages[stage] = replace(base, **over)
    return stages


# --------------------------------------------------------------------------------- in the worker
class _WorkerState:
    """Everything one worker process keeps: its planners and the views it has loaded."""

    def __init__(self, config: WorkerConfig) -> None:
        from graspsearch.pipeline import Planner

        self.config = config
        self.base = Planner.from_config(config.planner, **dict(config.stages))
        self.planners: OrderedDict[tuple, Any] = OrderedDict()
        self.views: OrderedDict[str, Any] = OrderedDict()

    def planner(self, gripper: tuple, constraints: tuple):
        """The base planner, or one with the overrides that shares the base planner's arm model."""
        if not gripper and not constraints:
            return self.base
        key = (gripper, constraints)
        p = self.planners.get(key)
        if p is None:
            from graspsearch.pipeline import Planner

            g = replace(self.base.gripper, **dict(gripper))
            stages = _override_stages(self.config, constraints)
            p = Planner(g, arm=self.base.arm, **stages)
            while len(self.planners) >= OVERRIDE_CACHE:
                self.planners.popitem(last=False)
            self.planners[key] = p
        self.planners.move_to_end(key)
        return p

    def view(self, ref: ViewRef):
        """A library range view from a job's view reference (shared memory, or the wire bytes)."""
        from client.protocol import ViewMsg, decode

        from .convert import view_from_msg

        if not ref.block:
            return view_from_msg(decode(ref.payload, expect=ViewMsg))
        if ref.block in self.views:
            self.views.move_to_end(ref.block)
            return self.views[ref.block]
        from multiprocessing import shared_memory

        import numpy as np

        # attaching registers the name again with the resource tracker this spawned worker shares with
        # the service: a no-op (the tracker keeps a set), so the service's unlink stays the only clean-up
        block = shared_memory.SharedMemory(name=ref.block)
        try:
            depth = np.ndarray(ref.shape, np.float32, buffer=block.buf).copy()
        finally:
            block.close()
        f = dict(ref.fields)
        f["world_M_sensor"] = np.asarray(f["world_M_sensor"], dtype=np.float64)
        msg = ViewMsg(depth=depth, **f)
        view = view_from_msg(msg, trusted=True)
        while len(self.views) >= VIEW_CACHE:
            self.views.popitem(last=False)
        self.views[ref.block] = view
        return view


_state: _WorkerState | None = None


def init_worker(config: WorkerConfig) -> None:
    """Build this worker's state (the planner) and import every stage, so the first plan pays for none."""
    global _state
    _state = _WorkerState(config)
    import graspsearch.collision  # noqa: F401
    import graspsearch.merge  # noqa: F401
    import graspsearch.segment  # noqa: F401


def view_ref(block: str, msg) -> ViewRef:
    """The reference a job carries for a view whose depth image is in shared-memory block ``block``."""
    import numpy as np

    other = tuple(
        (f.name, np.asarray(v).tolist() if f.name == "world_M_sensor" else v)
        for f in fields(msg)
        if f.name != "depth"
        for v in (getattr(msg, f.name),)
    )
    return ViewRef(block=block, shape=tuple(msg.depth.shape), fields=other)


def _late(job: PlanJob, stage: str) -> JobFailed | None:
    if time.monotonic() <= job.deadline:
        return None
    return JobFailed(
        job.job_id,
        "deadline_exceeded",
        f"the request's deadline passed before the plan {stage}",
        "plan_request.deadline_s",
    )


def run_job(job: PlanJob) -> PlanDone | JobFailed:
    """Run the pipeline on a job's views (in a worker process, after :func:`init_worker`)."""
    import numpy as np

    from graspsearch.pipeline import UNTRIED

    from .convert import plan_to_reply

    state = _state
    t_job = time.perf_counter()
    late = _late(job, "started")
    if late is not None:
        return late
    try:
        views = [state.view(r) for r in job.views]
    except (ValueError, FileNotFoundError) as e:  # ProtocolError is a ValueError too
        return JobFailed(job.job_id, "invalid_view", f"a held view was refused by the library: {e}", "view")
    try:
        planner = state.planner(job.gripper, job.constraints)
    except (ValueError, TypeError) as e:  # checked by the service already: this would be our bug
        return JobFailed(job.job_id, "internal", f"overrides the service accepted were refused: {e}")
    late = _late(job, "could be made")
    if late is not None:
        return late
    target = job.target
    if target is not None and not isinstance(target, int):
        target = np.asarray(target, dtype=np.float64)
    t0 = time.perf_counter()
    try:
        planned = planner.plan_scene(
            views, k=int(job.k), target=target, rng=np.random.default_rng(job.seed), budget_s=job.budget_s
        )
    except ValueError as e:  # the library names the bad input
        if "target" in str(e):
            return JobFailed(job.job_id, "invalid_field", str(e), "plan_request.target")
        return JobFailed(job.job_id, "invalid_view", str(e), "view")
    ms = (time.perf_counter() - t0) * 1e3
    seg = planned.segmentation if job.with_scene else None
    reply = plan_to_reply(
        planned.plan,
        job.scene,
        segmentation=seg,
        gripper=planner.gripper,  # the hand the grasps are for, per-request overrides included
        frame_id=state.config.frame_id,
        stamp=time.time(),
    )
    body = reply.body()
    # a plan that left free objects untried for want of time is an answer for this request only
    complete = UNTRIED not in planned.plan.reason
    return PlanDone(job.job_id, body, ms, (time.perf_counter() - t_job) * 1e3, complete)


# ------------------------------------------------------------------------------------- the pool
def _watch_parent(parent: int, period_s: float = 0.5) -> None:
    """Exit this worker once its service process is gone (SIGKILL leaves workers orphaned otherwise:
    they would hold the shared resource tracker open, which then never unlinks the dead service's
    shared-memory blocks)."""
    while True:
        time.sleep(period_s)
        if os.getppid() != parent:
            os._exit(0)


def _worker_main(conn, init: Callable[[Any], None], config: Any, run: Callable[[Any], Any]) -> None:
    """A worker process: cap threads, initialise, then answer one job at a time until told to stop."""
    os.environ.update(THREAD_ENV)
    threading.Thread(target=_watch_parent, args=(os.getppid(),), name="watch-parent", daemon=True).start()
    try:
        init(config)
    except Exception as e:  # reported to the service, which refuses to start with this reason
        conn.send(Ready(os.getpid(), f"{type(e).__name__}: {e}"))
        return
    conn.send(Ready(os.getpid()))
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        try:
            out = run(job)
        except Exception as e:  # a bug in the job: refuse it with the reason rather than stay silent
            out = JobFailed(getattr(job, "job_id", -1), "internal", f"{type(e).__name__}: {e}")
        conn.send(out)


@dataclass(eq=False)
class _Slot:
    index: int
    generation: int
    process: Any
    conn: Any
    pid: int = 0
    ready: bool = False
    job: Any = None  # the job it runs, or None
    started: float = 0.0  # monotonic, when that job was handed over
    killed: bool = False


class WorkerPool:
    """``n`` worker processes, each running ``run(job)`` one job at a time after ``init(config)``.

    Events go to ``on_event(kind, slot, generation, value)`` from reader threads: ``("ready", i, g,
    Ready)`` when a replacement worker is up (``"start_failed"`` when it could not build its planner),
    ``("result", i, g, result)`` for a finished job, ``("died", i, g, None)`` when a worker's process
    ended (its pipe closed: :meth:`reap` it, :meth:`replace` it).  Every other method is for one
    thread (the service's loop) only.  ``init``, ``run`` and ``config`` must be picklable (module-level
    functions).
    """

    def __init__(
        self,
        n: int,
        config: Any,
        on_event: Callable[[str, int, int, Any], None],
        *,
        init: Callable[[Any], None] = init_worker,
        run: Callable[[Any], Any] = run_job,
    ) -> None:
        self.n = n
        self._config = config
        self._on_event = on_event
        self._init, self._run = init, run
        self._ctx = multiprocessing.get_context("spawn")
        self._slots: list[_Slot] = []
        self._closing = False

    # -- life cycle -----------------------------------------------------------------------------------
    def start(self, timeout_s: float = 300.0) -> list[int]:
        """Spawn every worker and wait until each has built its planner; their pids.

        Raises :class:`WorkerStartError` with a worker's own reason (or that it died or timed out).
        """
        # children inherit the environment: cap their threads before they import numpy or Open3D
        os.environ.update(THREAD_ENV)
        self._slots = [self._spawn(i, 0) for i in range(self.n)]
        end = time.monotonic() + timeout_s
        try:
            for s in self._slots:
                if not s.conn.poll(max(end - time.monotonic(), 0.0)):
                    raise WorkerStartError(f"worker {s.index} was not ready within {timeout_s:g} s")
                try:
                    msg = s.conn.recv()
                except (EOFError, OSError):
                    raise WorkerStartError(
                        f"worker {s.index} died while starting (exit code {s.process.exitcode})"
                    ) from None
                if msg.error:
                    raise WorkerStartError(f"worker {s.index} could not build its planner: {msg.error}")
                s.pid, s.ready = msg.pid, True
        except BaseException:
            self.close(0.0)
            raise
        for s in self._slots:
            self._read(s)
        return [s.pid for s in self._slots]

    def _spawn(self, index: int, generation: int) -> _Slot:
        ours, theirs = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(
            target=_worker_main,
            args=(theirs, self._init, self._config, self._run),
            name=f"graspsearch-worker-{index}",
            daemon=True,
        )
        proc.start()
        theirs.close()
        return _Slot(index, generation, proc, ours)

    def _read(self, s: _Slot) -> None:
        name = f"graspsearch-pool-{s.index}"
        threading.Thread(target=self._reader, args=(s,), name=name, daemon=True).start()

    def _reader(self, s: _Slot) -> None:
        while True:
            try:
                msg = s.conn.recv()
            except (EOFError, OSError):
                break
            if isinstance(msg, Ready):
                self._on_event("ready" if not msg.error else "start_failed", s.index, s.generation, msg)
            else:
                self._on_event("result", s.index, s.generation, msg)
        # the process is reaped by the loop thread (reap): two threads joining one process race
        self._on_event("died", s.index, s.generation, None)

    def close(self, timeout_s: float = 10.0) -> None:
        """Ask every worker to stop, wait at most ``timeout_s`` for running jobs, then kill what is left."""
        self._closing = True
        for s in self._slots:
            try:
                s.conn.send(None)
            except (OSError, ValueError):
                pass
        end = time.monotonic() + timeout_s
        for s in self._slots:
            s.process.join(max(end - time.monotonic(), 0.0))
            if s.process.is_alive():
                s.process.kill()
                s.process.join(5.0)
            s.conn.close()

    # -- the loop thread's view -----------------------------------------------------------------------
    def slot(self, index: int, generation: int) -> _Slot | None:
        """The slot of an event, or None when that process has been replaced since."""
        s = self._slots[index] if 0 <= index < len(self._slots) else None
        return s if s is not None and s.generation == generation else None

    def idle(self) -> list[_Slot]:
        return [s for s in self._slots if s.ready and s.job is None and not s.killed]

    def busy(self) -> list[_Slot]:
        return [s for s in self._slots if s.job is not None]

    def pids(self) -> list[int]:
        """Process ids of the live workers (ready or starting)."""
        return [s.process.pid for s in self._slots if s.process.is_alive()]

    def submit(self, s: _Slot, job: Any) -> bool:
        """Hand ``job`` to the idle worker ``s``; False if its pipe is broken (it died: an event follows)."""
        try:
            s.conn.send(job)
        except (OSError, ValueError):
            return False
        s.job, s.started = job, time.monotonic()
        return True

    def finished(self, s: _Slot) -> Any:
        """Mark the job of ``s`` done (a result arrived); the job it was."""
        job, s.job = s.job, None
        return job

    def ready(self, s: _Slot, pid: int) -> None:
        s.pid, s.ready = pid, True

    def kill(self, s: _Slot) -> None:
        """Kill the worker of ``s`` (stuck on a job nobody waits for); its "died" event replaces it."""
        s.killed = True
        s.process.kill()

    def reap(self, s: _Slot, timeout_s: float = 2.0) -> int | None:
        """Wait (at most ``timeout_s``) for the ended process of ``s``; its exit code (None if not yet)."""
        s.process.join(timeout_s)
        return s.process.exitcode

    def replace(self, s: _Slot) -> _Slot | None:
        """Start a new process in the place of the dead ``s`` (none while closing): its job is dropped."""
        self.reap(s)
        s.conn.close()
        if self._closing:
            return None
        new = self._spawn(s.index, s.generation + 1)
        self._slots[s.index] = new
        self._read(new)
        return new
