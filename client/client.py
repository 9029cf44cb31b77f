"""The client library: :class:`GraspClient` for robot controllers, :class:`ViewPublisher` for sensors.

Only eclipse-zenoh, msgpack and numpy are needed.  Errors of zenoh are translated here into the tree of
:mod:`client.errors`.

Discovery: a client watches the liveliness tokens ``{prefix}/alive/*`` of the service instances and sends
each plan to one instance's own key: the least loaded (jobs per worker, from a status probe of each live
instance sent at once), the least loaded taking turns, else round-robin.  An instance that gives no reply
(it died mid-query: zenoh ends the get within milliseconds after a kill, at lease expiry after a hang),
or an error that belongs to the instance (a crashed worker, a shutdown), is skipped and another is tried
while the caller's deadline lasts; each such move is recorded in :attr:`GraspClient.failovers`.
:meth:`GraspClient.status` asks every instance at once, on the wildcard key ``{prefix}/svc/*/status/{scene}``.

Every payload sent (views, queries) declares the encoding ``application/msgpack``
(:data:`client.protocol.ENCODING`).  A :class:`ViewPublisher` is one publisher session: a random id
(:attr:`ViewPublisher.session_id`) that every view carries, and sequence numbers 0, 1, 2, ... within it.
"""

from __future__ import annotations

import collections
import itertools
import json
import os
import random
import threading
import time
import uuid
from collections.abc import Sequence

import numpy as np
import zenoh

from . import keys
from .errors import (
    RETRYABLE_CODES,
    GraspSearchError,
    InvalidRequestError,
    NoServiceError,
    NotGraspableError,
    PlanTimeoutError,
    ProtocolError,
    error_from_reply,
)
from .protocol import (
    ENCODING,
    MAX_DEADLINE_S,
    MAX_K,
    MAX_MESSAGE_BYTES,
    ErrorReply,
    PlanReply,
    PlanRequest,
    StatusReply,
    StatusRequest,
    ViewMsg,
    decode,
    encode,
)

__all__ = ["GraspClient", "ViewPublisher", "PlanResult", "SceneStatus", "zenoh_config"]

#: What :meth:`GraspClient.plan` returns: a plan reply with status "ok".
PlanResult = PlanReply
#: What :meth:`GraspClient.scene_status` returns.
SceneStatus = StatusReply
#: The encoding of every payload this client sends (msgpack), declared on each put and query (and on the
#: service's replies).
MSGPACK = zenoh.Encoding(ENCODING)
#: Bytes zenoh adds to a message around its payload (key expression, encoding), allowed beyond the limit.
RX_FRAMING_BYTES: int = 64 * 1024
#: The largest message a default config lets zenoh reassemble (``transport/link/rx/max_message_size``).
RX_MESSAGE_LIMIT: int = MAX_MESSAGE_BYTES + RX_FRAMING_BYTES


def zenoh_config(
    config: zenoh.Config | str | None = None,
    *,
    endpoints: Sequence[str] | None = None,
    listen: Sequence[str] | None = None,
    mode: str | None = None,
    scouting: bool = False,
) -> zenoh.Config:
    """A zenoh configuration: from a file path or a given ``zenoh.Config``, or a safe default.

    The default never listens on all interfaces: ``listen`` endpoints are set explicitly (none unless
    given), ``endpoints`` are connected to, multicast and gossip scouting are off unless ``scouting``, and
    zenoh reassembles no message larger than the protocol allows (``transport/link/rx/max_message_size``:
    :data:`client.protocol.MAX_MESSAGE_BYTES` plus 64 KiB of framing, instead of zenoh's 1 GiB), as in every
    config of ``deploy/``.  ``mode`` defaults to "client" when connecting only, else "peer".  Explicit
    arguments override the file.
    """
    if isinstance(config, zenoh.Config):
        c = config
    elif isinstance(config, str):
        try:
            c = zenoh.Config.from_file(config)
        except Exception as e:  # zenoh raises ZError with the parser's message
            raise ValueError(f"zenoh config file {config!r} cannot be read: {e}") from None
    elif config is None:
        c = zenoh.Config()
        c.insert_json5("scouting/multicast/enabled", json.dumps(bool(scouting)))
        c.insert_json5("scouting/gossip/enabled", json.dumps(bool(scouting)))
        c.insert_json5("listen/endpoints", json.dumps(list(listen or [])))
        c.insert_json5("transport/link/rx/max_message_size", json.dumps(RX_MESSAGE_LIMIT))
        if mode is None:
            mode = "client" if endpoints and not listen else "peer"
    else:
        raise ValueError(f"config must be a zenoh.Config, a file path or None, got {type(config).__name__}")
    if endpoints is not None:
        c.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
    if listen is not None and config is not None:
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if mode is not None:
        if mode not in ("client", "peer", "router"):
            raise ValueError(f"mode must be 'client', 'peer' or 'router', got {mode!r}")
        c.insert_json5("mode", json.dumps(mode))
    return c


def _open(config, endpoints) -> zenoh.Session:
    try:
        return zenoh.open(zenoh_config(config, endpoints=endpoints))
    except zenoh.ZError as e:
        where = f" {list(endpoints)}" if endpoints else ""
        raise NoServiceError(f"cannot open a zenoh session to{where}: {e}") from None


class _Instances:
    """The live service instances, kept from liveliness tokens (the callback only edits a set)."""

    def __init__(self, session: zenoh.Session, prefix: str) -> None:
        self._prefix = prefix
        self._lock = threading.Lock()
        self._live: dict[str, None] = {}
        self._sub = session.liveliness().declare_subscriber(
            keys.alive_all(prefix), self._on_token, history=True
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        name = keys.parse_alive_key(self._prefix, str(sample.key_expr))
        if name is None:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live[name] = None
            else:
                self._live.pop(name, None)

    def snapshot(self) -> list[str]:
        with self._lock:
            return sorted(self._live)

    def undeclare(self) -> None:
        self._sub.undeclare()


class GraspClient:
    """Ask the grasp service for plans and scene status.

    Parameters
    ----------
    config : a ``zenoh.Config``, the path of a zenoh config file, or None for a loopback-safe default
    endpoints : zenoh endpoints to connect to, e.g. ``["tcp/127.0.0.1:7447"]`` (a router or a service)
    prefix : the cell's key prefix
    session : an open zenoh session to use instead (not closed by :meth:`close`)
    balance : before each plan, ask every live instance for its load (one status query each, in
        parallel, bounded by ``probe_s``) and send the plan to the least loaded first; ties, and instances
        that do not answer the probe, keep the round-robin order.  False: plain round-robin.
    probe_s : longest wait for the load probes, seconds

    Raises :class:`NoServiceError` when the session cannot be opened (nothing listens on ``endpoints``).
    """

    def __init__(
        self,
        config: zenoh.Config | str | None = None,
        *,
        endpoints: Sequence[str] | None = None,
        prefix: str = keys.DEFAULT_PREFIX,
        session: zenoh.Session | None = None,
        balance: bool = True,
        probe_s: float = 0.1,
    ) -> None:
        self.prefix = keys.check_prefix(prefix)
        if not (isinstance(probe_s, int | float) and 0 < probe_s <= 10):
            raise ValueError(f"probe_s must be in (0, 10] seconds, got {probe_s!r}")
        self.balance = bool(balance)
        self.probe_s = float(probe_s)
        self._own = session is None
        self.session = _open(config, endpoints) if session is None else session
        self._instances = _Instances(self.session, self.prefix)
        self._rr = itertools.count(random.randrange(1 << 16))  # processes that plan once spread too
        self._turn = itertools.count(random.randrange(1 << 16))
        self._rr_lock = threading.Lock()
        #: ``(monotonic_s, instance, reason)`` of each query moved on to another instance, newest last:
        #: reason "no_reply" (the instance died or is unreachable) or a retryable error code.
        self.failovers: collections.deque[tuple[float, str, str]] = collections.deque(maxlen=1024)

    # -- discovery ------------------------------------------------------------------------------------
    def instances(self, wait_s: float = 0.0) -> list[str]:
        """Names of the live service instances, waiting up to ``wait_s`` seconds for one to appear."""
        end = time.monotonic() + max(wait_s, 0.0)
        while True:
            live = self._instances.snapshot()
            if live or time.monotonic() >= end:
                return live
            time.sleep(0.01)

    def _order(self, live: list[str]) -> list[str]:
        with self._rr_lock:
            start = next(self._rr)
        return [live[(start + i) % len(live)] for i in range(len(live))]

    def _by_load(self, order: list[str], scene: str, t: float) -> list[str]:
        """``order`` sorted by each instance's load (jobs per worker, from one status query each, sent at
        once, each waited for at most ``t`` seconds); the least loaded take turns first; no answer sorts
        last."""
        payload = encode(StatusRequest(scene=scene))
        load: dict[str, float] = {}
        try:
            pending = [(i, self._get(keys.status_key(self.prefix, i, scene), payload, t)) for i in order]
            for inst, replies in pending:
                for reply in replies:
                    if reply.ok is not None:
                        try:
                            st = decode(reply.ok.payload.to_bytes(), expect=StatusReply)
                        except ProtocolError:
                            break
                        load[inst] = st.jobs / max(st.workers, 1)
                    break
        except zenoh.ZError:
            return order
        ranked = sorted(order, key=lambda i: load.get(i, float("inf")))
        least = [i for i in sorted(order) if load.get(i, float("inf")) == load.get(ranked[0], float("inf"))]
        with self._rr_lock:
            first = least[next(self._turn) % len(least)]  # the least loaded take turns
        return [first, *(i for i in ranked if i != first)]

    def _get(self, key: str, payload: bytes | None, timeout_s: float, *, every: bool = False):
        """A get whose payload declares the msgpack encoding; ``every``: one reply from each queryable
        that matches (query target ALL, no consolidation), as wildcard keys need."""
        kw = {"target": zenoh.QueryTarget.ALL, "consolidation": zenoh.ConsolidationMode.NONE} if every else {}
        if payload is not None:
            kw.update(payload=payload, encoding=MSGPACK)
        return self.session.get(key, timeout=max(timeout_s, 0.001), **kw)

    def _query(self, key: str, payload: bytes, timeout_s: float) -> bytes | ErrorReply | None:
        """One get; the first reply's bytes, an ErrorReply for an error reply, None for no reply."""
        try:
            replies = self._get(key, payload, timeout_s)
            for reply in replies:
                if reply.ok is not None:
                    return reply.ok.payload.to_bytes()
                data = reply.err.payload.to_bytes()
                try:
                    return decode(data, expect=ErrorReply)
                except ProtocolError:
                    return None  # an error of zenoh itself (e.g. b"Timeout"), not of the service: no reply
        except zenoh.ZError as e:
            return ErrorReply(code="internal", message=f"zenoh: {e}")
        return None

    def _ask(
        self, kind: str, scene: str, payload: bytes, deadline_s: float, expect: type, only: str | None = None
    ):
        """Send to live instances round-robin (or to ``only``) until one answers or the deadline passes."""
        t_end = time.monotonic() + deadline_s
        tried: list[str] = []
        last: ErrorReply | None = None
        seen_any = False
        while True:
            left = t_end - time.monotonic()
            if left <= 0:
                break
            live = self.instances(wait_s=min(left, 0.5) if not seen_any else 0.0)
            if only is not None:
                live = [i for i in live if i == only]
            if not live:
                if not seen_any:
                    raise NoServiceError(f"no grasp service instance is alive under {self.prefix!r}")
                time.sleep(min(0.05, max(t_end - time.monotonic(), 0.0)))
                continue
            fresh = [i for i in self._order(live) if i not in tried]
            seen_any = True
            if not fresh:  # every live instance failed once: start over while the deadline lasts
                tried.clear()
                time.sleep(min(0.02, max(t_end - time.monotonic(), 0)))
                continue
            if kind == "plan" and self.balance and len(fresh) > 1:
                fresh = self._by_load(fresh, scene, min(self.probe_s, max(left * 0.1, 0.001)))
            inst = fresh[0]
            tried.append(inst)
            key = (
                keys.plan_key(self.prefix, inst, scene)
                if kind == "plan"
                else keys.status_key(self.prefix, inst, scene)
            )
            got = self._query(key, payload, t_end - time.monotonic())
            if got is None:  # no reply: the instance died or is unreachable; try another
                self.failovers.append((time.monotonic(), inst, "no_reply"))
                continue
            if isinstance(got, ErrorReply):
                if got.code in RETRYABLE_CODES:
                    self.failovers.append((time.monotonic(), inst, got.code))
                    last = got
                    continue
                raise error_from_reply(got.code, got.message, got.field, got.instance or inst)
            try:
                return decode(got, expect=expect)
            except ProtocolError as e:
                last = ErrorReply(code=e.code, message=f"bad reply from {inst}: {e}", field=e.field)
                continue
        if not seen_any:
            raise NoServiceError(f"no grasp service instance is alive under {self.prefix!r}")
        if last is not None:
            raise error_from_reply(last.code, last.message + " (deadline passed while retrying)", last.field)
        raise PlanTimeoutError(f"no answer for {kind} of scene {scene!r} within {deadline_s:.3f} s")

    # -- public -------------------------------------------------------------------------------------
    def plan(
        self,
        scene: str,
        *,
        k: int = 3,
        target: int | Sequence[float] | np.ndarray | None = None,
        deadline_s: float = 30.0,
        gripper: dict[str, float] | None = None,
        constraints: dict[str, float] | None = None,
        seed: int | None = None,
        with_scene: bool = False,
    ) -> PlanResult:
        """Grasps for one object of ``scene``, best first.

        ``target``: None for the object the service selects, an int selection rank, or a (3,) world point
        (metres) near the object.  ``deadline_s`` bounds the whole call, retries included.
        ``with_scene``: the reply also carries the segmented scene the plan was made on
        (:attr:`PlanReply.scene_mesh`: vertices, faces, per-vertex labels; about 1.5 MB for a heap), to
        draw or save it; a service older than protocol 1.1 leaves it None.

        Raises :class:`NoServiceError`, :class:`PlanTimeoutError` (a ``TimeoutError``),
        :class:`InvalidRequestError` (also for bad arguments), :class:`UnknownSceneError`,
        :class:`NotGraspableError` (with ``rejected`` counts and ``reason``), :class:`ServiceError`.
        """
        try:
            keys.check_name("scene", scene)
        except ValueError as e:
            raise InvalidRequestError("invalid_field", str(e), "scene") from None
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 1 <= k <= MAX_K:
            raise InvalidRequestError(
                "invalid_field", f"k must be an integer in [1, {MAX_K}], got {k!r}", "k"
            )
        if (
            isinstance(deadline_s, bool)
            or not isinstance(deadline_s, int | float)
            or not (0 < deadline_s <= MAX_DEADLINE_S)
        ):
            raise InvalidRequestError(
                "invalid_field",
                f"deadline_s must be in (0, {MAX_DEADLINE_S}] seconds, got {deadline_s!r}",
                "deadline_s",
            )
        if target is not None and not (isinstance(target, int | np.integer) and not isinstance(target, bool)):
            p = np.asarray(target, dtype=np.float64).reshape(-1)
            if p.shape != (3,) or not np.isfinite(p).all():
                raise InvalidRequestError(
                    "invalid_field",
                    f"target must be None, a rank or a finite (3,) point, got {target!r}",
                    "target",
                )
            target = p
        elif target is not None:
            if target < 0:
                raise InvalidRequestError(
                    "invalid_field", f"target rank must be >= 0, got {target}", "target"
                )
            target = int(target)
        if not isinstance(with_scene, bool):
            raise InvalidRequestError(
                "invalid_field", f"with_scene must be True or False, got {with_scene!r}", "with_scene"
            )
        rid = uuid.uuid4().hex[:16]

        def request(budget: float) -> bytes:
            return encode(
                PlanRequest(
                    scene=scene,
                    k=int(k),
                    target=target,
                    deadline_s=budget,
                    request_id=rid,
                    gripper=dict(gripper or {}),
                    constraints=dict(constraints or {}),
                    seed=seed,
                    with_scene=with_scene,
                )
            )

        # the service answers within its budget; the client waits a little longer for that answer
        budget = max(float(deadline_s) * 0.95 - 0.01, float(deadline_s) * 0.5)
        reply = self._ask("plan", scene, request(budget), float(deadline_s), PlanReply)
        if reply.status != "ok":
            raise NotGraspableError(reply.status, reply.reason, reply.rejected, reply)
        return reply

    def scene_status(self, scene: str, *, timeout_s: float = 5.0, instance: str | None = None) -> SceneStatus:
        """Which views one live instance holds of ``scene`` (sensors, seq, ages) and its revision.

        ``instance``: ask this instance only (every instance holds its own copy of the views); by default
        any live one.
        """
        for name, value in (("scene", scene), ("instance", instance)):
            try:
                if value is not None or name == "scene":
                    keys.check_name(name, value)
            except ValueError as e:
                raise InvalidRequestError("invalid_field", str(e), name) from None
        return self._ask(
            "status", scene, encode(StatusRequest(scene=scene)), float(timeout_s), StatusReply, only=instance
        )

    def status(self, scene: str, *, timeout_s: float = 2.0) -> list[SceneStatus]:
        """What every live instance holds of ``scene``: one status reply per instance that answers within
        ``timeout_s``, sorted by instance name.

        One query on the wildcard key ``{prefix}/svc/*/status/{scene}``, which every instance answers
        (each holds its own copy of the views).  An instance that holds no view of the scene answers with
        revision 0 and no views.  Raises :class:`NoServiceError` when no instance is alive,
        :class:`InvalidRequestError` for a bad scene name, :class:`ServiceError` for another refusal.
        """
        try:
            keys.check_name("scene", scene)
        except ValueError as e:
            raise InvalidRequestError("invalid_field", str(e), "scene") from None
        if not self.instances(wait_s=min(float(timeout_s), 0.5)):
            raise NoServiceError(f"no grasp service instance is alive under {self.prefix!r}")
        key = f"{self.prefix}/svc/*/status/{scene}"
        got: dict[str, StatusReply] = {}
        try:
            for reply in self._get(key, encode(StatusRequest(scene=scene)), float(timeout_s), every=True):
                if reply.ok is not None:
                    try:
                        st = decode(reply.ok.payload.to_bytes(), expect=StatusReply)
                    except ProtocolError:
                        continue  # a malformed answer: that instance's problem, not the others'
                    got[st.instance] = st
                    continue
                try:
                    err = decode(reply.err.payload.to_bytes(), expect=ErrorReply)
                except ProtocolError:
                    continue  # zenoh's own (a timeout), not an instance's
                if err.code != "unknown_scene":
                    raise error_from_reply(err.code, err.message, err.field, err.instance)
                got[err.instance] = StatusReply(scene=scene, instance=err.instance)
        except zenoh.ZError as e:
            raise NoServiceError(f"status of {scene!r} failed: {e}") from None
        return [got[i] for i in sorted(got)]

    def delete(self, scene: str, sensor: str | None = None, *, timeout_s: float = 5.0) -> list[SceneStatus]:
        """Make every live instance forget the views of ``scene`` (only ``sensor``'s when given), and the
        copies in their stores; each instance's status of the scene afterwards (ACLs may restrict who can).

        Raises :class:`InvalidRequestError` for a bad name, :class:`ServiceError` for an instance's refusal.
        """
        for name, value in (("scene", scene), ("sensor", sensor)):
            if value is not None or name == "scene":
                try:
                    keys.check_name(name, value)
                except ValueError as e:
                    raise InvalidRequestError("invalid_field", str(e), name) from None
        out = []
        try:
            key = keys.delete_key(self.prefix, "*", scene, sensor)
            for reply in self._get(key, None, float(timeout_s), every=True):
                if reply.ok is None:
                    try:
                        err = decode(reply.err.payload.to_bytes(), expect=ErrorReply)
                    except ProtocolError:
                        continue  # zenoh's own (a timeout), not an instance's
                    raise error_from_reply(err.code, err.message, err.field, err.instance)
                out.append(decode(reply.ok.payload.to_bytes(), expect=StatusReply))
        except zenoh.ZError as e:
            raise NoServiceError(f"delete of {scene!r} failed: {e}") from None
        return out

    def close(self) -> None:
        """Undeclare everything and close the session (if this client opened it)."""
        try:
            self._instances.undeclare()
        except zenoh.ZError:
            pass
        if self._own:
            try:
                self.session.close()  # bounded by zenoh ("close operation timed out" after a few s)
            except zenoh.ZError:
                pass

    def __enter__(self) -> GraspClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _wait_matched(pub: zenoh.Publisher, timeout_s: float) -> bool:
    """Whether a subscriber matches ``pub`` (its matching status), waiting up to ``timeout_s`` seconds."""
    end = time.monotonic() + max(float(timeout_s), 0.0)
    while not pub.matching_status.matching:
        if time.monotonic() >= end:
            return False
        time.sleep(0.005)
    return True


class ViewPublisher:
    """Publish range views into one scene, with congestion control BLOCK and reliable delivery.

    ``sensor`` fixes the sensor name; when None, each view's own ``sensor_id`` names its key.  ``connect``
    is a shorthand for one endpoint.  Refusals published by service instances on ``{prefix}/errors/*`` for
    this scene are kept in :attr:`errors` (the newest last, at most 100).

    A declared zenoh publisher sends only where its router has announced a matching subscriber, so a view
    published while no service instance subscribes is lost without a word.  The first view of each sensor
    therefore waits up to ``match_timeout_s`` seconds for a match (:meth:`wait_matched`; a service that is
    up matches within milliseconds), or 50 ms once an earlier sensor's wait found none;
    ``match_timeout_s=0`` never waits.  A view is published either way,
    and :attr:`unmatched` names the sensors whose latest view went out with no match.
    """

    def __init__(
        self,
        scene: str,
        sensor: str | None = None,
        config: zenoh.Config | str | None = None,
        *,
        endpoints: Sequence[str] | None = None,
        connect: str | None = None,
        prefix: str = keys.DEFAULT_PREFIX,
        session: zenoh.Session | None = None,
        match_timeout_s: float = 2.0,
    ) -> None:
        self.prefix = keys.check_prefix(prefix)
        self.scene = keys.check_name("scene", scene)
        self.sensor = None if sensor is None else keys.check_name("sensor", sensor)
        mt = match_timeout_s
        if isinstance(mt, bool) or not isinstance(mt, int | float) or not (0 <= mt < float("inf")):
            raise ValueError(f"match_timeout_s must be a finite number >= 0, got {match_timeout_s!r}")
        self.match_timeout_s = float(mt)
        #: sensors whose latest view went out with no matching subscriber (no service instance): nothing
        #: may hold it
        self.unmatched: set[str] = set()
        self._first_sent: set[str] = set()
        self._waited_in_vain = False
        if connect is not None:
            endpoints = [*(endpoints or []), connect]
        self._own = session is None
        self.session = _open(config, endpoints) if session is None else session
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()
        self.errors: collections.deque[ErrorReply] = collections.deque(maxlen=100)
        self._err_sub = self.session.declare_subscriber(keys.errors_all(self.prefix), self._on_error)
        #: random id of this publisher's session (16 hex characters): seq counts from 0 within it, and the
        #: service orders views by seq within one session; a new session replaces the old
        self.session_id = os.urandom(8).hex()
        self._seq = itertools.count(0)
        if self.sensor is not None:
            self._publisher(self.sensor)

    def _publisher(self, sensor: str) -> zenoh.Publisher:
        with self._lock:
            pub = self._pubs.get(sensor)
            if pub is None:
                pub = self.session.declare_publisher(
                    keys.view_key(self.prefix, self.scene, sensor),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE,
                    encoding=MSGPACK,
                )
                self._pubs[sensor] = pub
            return pub

    def _on_error(self, sample: zenoh.Sample) -> None:
        try:
            err = decode(sample.payload.to_bytes(), expect=ErrorReply)
        except GraspSearchError:
            return
        if err.scene == self.scene and (self.sensor is None or err.sensor == self.sensor):
            self.errors.append(err)

    def publish(
        self,
        depth,
        fx: float | None = None,
        fy: float | None = None,
        cx: float | None = None,
        cy: float | None = None,
        world_M_sensor: np.ndarray | None = None,
        *,
        seq: int | None = None,
        stamp: float | None = None,
        noise: tuple[float, float] = (0.0005, 0.0012),
        sensor: str | None = None,
    ) -> int:
        """Publish one view; returns the seq sent.

        Either pass a view object as ``depth`` (anything with ``depth, fx, fy, cx, cy, world_M_sensor,
        sensor_id, seq, stamp`` and ``noise.sigma0, noise.k``, e.g. the library's range view), or the
        fields: ``depth`` (H, W) float32 metres (0 or NaN = no return), pinhole intrinsics in pixels,
        ``world_M_sensor`` (4, 4) float64.  ``seq`` defaults to this publisher session's counter (0, 1, ...).
        """
        if hasattr(depth, "depth") and hasattr(depth, "world_M_sensor"):
            v = depth
            nz = getattr(v, "noise", None)
            noise = (float(nz.sigma0), float(nz.k)) if nz is not None else noise
            sensor = sensor or getattr(v, "sensor_id", None)
            seq = int(v.seq) if seq is None else seq
            stamp = float(v.stamp) if stamp is None and getattr(v, "stamp", 0.0) else stamp
            depth, fx, fy, cx, cy, world_M_sensor = v.depth, v.fx, v.fy, v.cx, v.cy, v.world_M_sensor
        name = sensor or self.sensor
        if name is None:
            raise ValueError("sensor must be given (to the publisher, or as the view's sensor_id)")
        keys.check_name("sensor", name)
        if any(x is None for x in (fx, fy, cx, cy, world_M_sensor)):
            raise ValueError("fx, fy, cx, cy and world_M_sensor are required with a bare depth image")
        s = next(self._seq) if seq is None else int(seq)
        d = np.asarray(depth, dtype=np.float32)
        if np.isnan(d).any():  # NaN means "no return" to sensors; the wire says it with 0
            d = np.where(np.isnan(d), np.float32(0), d)
        msg = ViewMsg(
            sensor_id=name,
            depth=d,
            fx=float(fx),
            fy=float(fy),
            cx=float(cx),
            cy=float(cy),
            world_M_sensor=np.asarray(world_M_sensor, dtype=np.float64),
            seq=s,
            stamp=time.time() if stamp is None else float(stamp),
            noise_sigma0=float(noise[0]),
            noise_k=float(noise[1]),
            session=self.session_id,
        )
        self.publish_raw(encode(msg), sensor=name)
        return s

    def publish_raw(self, payload: bytes, *, sensor: str | None = None) -> None:
        """Put already encoded bytes on a sensor's key (replaying recorded messages, or testing)."""
        name, pub = self._sensor_publisher(sensor)
        first = name not in self._first_sent
        self._first_sent.add(name)
        # only a sensor's first view waits; once a wait found no service, the next sensors' first views
        # wait only as long as a router takes to announce a subscriber that is there (milliseconds)
        wait = self.match_timeout_s if first else 0.0
        if first and self._waited_in_vain:
            wait = min(wait, 0.05)
        matched = _wait_matched(pub, wait)
        self._waited_in_vain |= first and not matched
        (self.unmatched.discard if matched else self.unmatched.add)(name)
        pub.put(bytes(payload))

    def wait_matched(self, sensor: str | None = None, timeout_s: float = 2.0) -> bool:
        """Whether a subscriber (a service instance) matches this sensor's view key, waiting up to
        ``timeout_s`` seconds for one: zenoh's matching status of the sensor's publisher, which the router
        announces (the secure router's ACL lets it announce the views' subscribers to sensors)."""
        return _wait_matched(self._sensor_publisher(sensor)[1], timeout_s)

    def _sensor_publisher(self, sensor: str | None) -> tuple[str, zenoh.Publisher]:
        """The sensor's name (``sensor``, else the publisher's own) and its declared publisher."""
        name = sensor or self.sensor
        if name is None:
            raise ValueError("sensor must be given")
        return name, self._publisher(keys.check_name("sensor", name))

    def close(self) -> None:
        for ent in (self._err_sub, *self._pubs.values()):
            try:
                ent.undeclare()
            except zenoh.ZError:
                pass
        if self._own:
            try:
                self.session.close()
            except zenoh.ZError:
                pass

    def __enter__(self) -> ViewPublisher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
