"""rmw_zenoh's names on zenoh, so that ROS 2 nodes using rmw_zenoh and this process see each other.

What rmw_zenoh does (read from its sources; the facts, not its code):

- **Data keys.** A topic's samples are put on ``<domain>/<topic>/<type>/<type hash>``: the domain id,
  the fully qualified topic name without its leading (and trailing) slash, the DDS-style type name
  ``<package>::msg::dds_::<Name>_`` and the type hash ``RIHS01_<64 hex>`` (REP 2011; Humble, which has
  none, writes ``TypeHashNotSupported``).  Payloads are CDR with the 4-byte encapsulation header, as
  ``rosbags`` writes them.
- **Attachment.** Every sample carries zenoh's serialisation of ``(int64 sequence number, int64 source
  timestamp in ns, uint8[16] publisher gid)``: two little-endian int64, then the array as a sequence (a
  LEB128 length, 16, and the bytes).  rmw_zenoh subscribers drop samples without it.
- **Liveliness tokens** declare the graph: ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/
  <namespace>/<node>[/<topic>/<type>/<hash>/<qos>]`` with kind ``NN`` (node), ``MP`` (publisher),
  ``MS`` (subscription); every ``/`` inside a name becomes ``%`` (so the root namespace is ``%``), the
  zid is the session id as zenoh prints it, nid the node's and eid the entity's number in the session.
- **QoS in the token**: ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,
  <ns>:<liveliness>,<lease s>,<ns>``; rmw_zenoh leaves a field empty when it equals its default and reads
  an empty field as its default. The defaults moved between releases (durability was transient local
  in late 2024, volatile since), so reliability, durability, history and depth are always written
  here; the empty rest means infinite deadline, lifespan and lease and automatic liveliness in every
  release. Enum values are those of rmw's ``types.h`` (reliable 1, best effort 2; transient local 1,
  volatile 2; keep last 1, keep all 2).

The gid of an entity here is 16 bytes of BLAKE2b over its token key (rmw_zenoh hashes the same key with
XXH3-128; subscribers only copy it into the message info).

Callbacks only queue raw samples; decoding and every other piece of work happen in the caller's thread.
"""

from __future__ import annotations

import hashlib
import itertools
import re
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass

import zenoh
import zenoh.ext

__all__ = [
    "DISTROS",
    "Distro",
    "Qos",
    "RawSample",
    "Ros2Node",
    "Ros2Publisher",
    "Ros2Subscription",
    "attachment",
    "dds_type_name",
    "liveliness_key",
    "mangle",
    "parse_attachment",
    "resolve_topic",
    "topic_key",
]

ADMIN_SPACE = "@ros2_lv"


@dataclass(frozen=True)
class Distro:
    """What differs between ROS 2 distributions on the wire."""

    name: str
    store: str  #: the rosbags typestore (``rosbags.typesys.Stores`` value)
    type_hashes: bool  #: RIHS01 type hashes in the keys (Iron and later); Humble writes a placeholder
    gid_size: int  #: RMW_GID_STORAGE_SIZE: 16 from Iron on, 24 on Humble


DISTROS = {
    "humble": Distro("humble", "ros2_humble", False, 24),
    "jazzy": Distro("jazzy", "ros2_jazzy", True, 16),
    "kilted": Distro("kilted", "ros2_kilted", True, 16),
}

_RELIABILITY = {"reliable": 1, "best_effort": 2}
_DURABILITY = {"transient_local": 1, "volatile": 2}
_HISTORY = {"keep_last": 1, "keep_all": 2}


@dataclass(frozen=True)
class Qos:
    """A topic's quality of service, as far as rmw_zenoh uses it."""

    reliability: str = "reliable"  #: "reliable" or "best_effort"
    durability: str = "volatile"  #: "volatile" or "transient_local"
    history: str = "keep_last"  #: "keep_last" or "keep_all"
    depth: int = 10  #: history depth (keep_last)

    def __post_init__(self) -> None:
        for name, table in (
            ("reliability", _RELIABILITY),
            ("durability", _DURABILITY),
            ("history", _HISTORY),
        ):
            if getattr(self, name) not in table:
                raise ValueError(f"qos.{name} must be one of {sorted(table)}, got {getattr(self, name)!r}")
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or self.depth < 0:
            raise ValueError(f"qos.depth must be an integer >= 0, got {self.depth!r}")

    def token(self) -> str:
        """The QoS part of a liveliness token: reliability, durability, history and depth written out (read
        the same by every rmw_zenoh release), the defaults of the rest left empty."""
        parts = (
            str(_RELIABILITY[self.reliability]),
            str(_DURABILITY[self.durability]),
            f"{_HISTORY[self.history]},{self.depth}",
            ",",  # deadline: infinite
            ",",  # lifespan: infinite
            ",,",  # liveliness automatic, lease infinite
        )
        return ":".join(parts)


_NAME_PART = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def resolve_topic(name: str, namespace: str = "/", *, field: str = "topic") -> str:
    """The fully qualified ROS name of ``name`` (relative names are put under ``namespace``).

    Raises ``ValueError`` naming ``field`` when it is not a valid ROS name (tokens of letters, digits and
    underscores, not starting with a digit, separated by single slashes).
    """
    if not isinstance(name, str) or not name or name.endswith("/") and name != "/":
        raise ValueError(f"{field} must be a ROS name such as '/camera/depth/image_rect', got {name!r}")
    ns = namespace if namespace.startswith("/") else "/" + namespace
    full = name if name.startswith("/") else (ns.rstrip("/") + "/" + name)
    parts = full.split("/")[1:]
    if not parts or not all(_NAME_PART.match(p) for p in parts):
        raise ValueError(
            f"{field} {name!r} is not a valid ROS name (tokens of letters, digits and underscores, not "
            "starting with a digit, separated by single slashes)"
        )
    return full


def mangle(name: str) -> str:
    """A name as one key chunk: every ``/`` becomes ``%`` (the root namespace is ``%``)."""
    return name.replace("/", "%")


def dds_type_name(msgtype: str) -> str:
    """``'sensor_msgs/msg/Image'`` -> ``'sensor_msgs::msg::dds_::Image_'`` (the name in rmw_zenoh's keys)."""
    parts = msgtype.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"message type must be 'package/msg/Name', got {msgtype!r}")
    return f"{parts[0]}::{parts[1]}::dds_::{parts[2]}_"


def topic_key(domain: int, topic: str, msgtype: str, type_hash: str) -> str:
    """The data key of a topic: ``<domain>/<topic without slashes at the ends>/<dds type>/<hash>``."""
    return f"{int(domain)}/{topic.strip('/')}/{dds_type_name(msgtype)}/{type_hash}"


def liveliness_key(
    domain: int,
    zid: str,
    nid: int,
    eid: int,
    kind: str,
    node: str,
    *,
    namespace: str = "/",
    enclave: str = "/",
    topic: str | None = None,
    msgtype: str | None = None,
    type_hash: str | None = None,
    qos: Qos | None = None,
) -> str:
    """An entity's liveliness token key (``kind``: "NN" node, "MP" publisher, "MS" subscription)."""
    if kind not in ("NN", "MP", "MS"):
        raise ValueError(f"kind must be 'NN', 'MP' or 'MS', got {kind!r}")
    parts = [
        ADMIN_SPACE,
        str(int(domain)),
        zid,
        str(int(nid)),
        str(int(eid)),
        kind,
        mangle(enclave),
        mangle(namespace),
        mangle(node),
    ]
    if kind != "NN":
        if topic is None or msgtype is None or type_hash is None:
            raise ValueError("a publisher or subscription token needs topic, msgtype and type_hash")
        parts += [mangle(topic), dds_type_name(msgtype), type_hash, (qos or Qos()).token()]
    return "/".join(parts)


def attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's sample attachment: int64 seq, int64 source time (ns), gid as a length-prefixed array."""
    if not 0 < len(gid) < 128:
        raise ValueError(f"gid must be 1..127 bytes, got {len(gid)}")
    return struct.pack("<qqB", int(seq), int(stamp_ns), len(gid)) + bytes(gid)


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """``(seq, source time ns, gid)`` from an rmw_zenoh attachment; ``ValueError`` if it is not one."""
    if len(data) < 17:
        raise ValueError(f"attachment of {len(data)} bytes is too short for rmw_zenoh's (seq, stamp, gid)")
    seq, stamp = struct.unpack_from("<qq", data, 0)
    n = data[16]
    if n >= 128 or len(data) != 17 + n:
        raise ValueError(f"attachment gid length {n} does not match its {len(data) - 17} bytes")
    return seq, stamp, bytes(data[17:])


@dataclass(frozen=True)
class RawSample:
    """One received sample, not yet decoded."""

    topic: str  #: fully qualified topic name
    msgtype: str  #: e.g. "sensor_msgs/msg/Image"
    type_hash: str  #: the hash in the sample's key (may differ from ours: a different message definition)
    payload: bytes  #: CDR bytes with the encapsulation header
    seq: int  #: publisher's sequence number (-1 without an attachment)
    source_ns: int  #: publisher's time, ns since the epoch (-1 without an attachment)
    received: float  #: time.monotonic() at reception


class Ros2Node:
    """A ROS 2 node on an open zenoh session: declares itself, its publishers and its subscriptions.

    Parameters
    ----------
    session : an open zenoh session (not closed by :meth:`close`)
    name : node name (letters, digits, underscores)
    namespace : node namespace, "/" by default; relative topic names resolve under it
    domain : ROS_DOMAIN_ID
    distro : "humble", "jazzy" or "kilted" (type hashes, gid size and message definitions)
    """

    def __init__(
        self,
        session: zenoh.Session,
        name: str,
        *,
        namespace: str = "/",
        domain: int = 0,
        distro: str = "jazzy",
        enclave: str = "/",
    ) -> None:
        from rosbags.typesys import Stores, get_typestore

        if not _NAME_PART.match(name or ""):
            raise ValueError(f"node name must be letters, digits and underscores, got {name!r}")
        if namespace != "/":
            resolve_topic(namespace, field="namespace")
        if isinstance(domain, bool) or not isinstance(domain, int) or not 0 <= domain <= 232:
            raise ValueError(f"domain must be a ROS_DOMAIN_ID in [0, 232], got {domain!r}")
        if distro not in DISTROS:
            raise ValueError(f"distro must be one of {sorted(DISTROS)}, got {distro!r}")
        self.session = session
        self.name, self.namespace, self.domain, self.enclave = name, namespace, domain, enclave
        self.distro = DISTROS[distro]
        self.typestore = get_typestore(Stores(self.distro.store))
        self.zid = str(session.info.zid())
        self._ids = itertools.count(_node_counter())
        self.nid = next(self._ids)
        self.token_key = liveliness_key(
            domain, self.zid, self.nid, self.nid, "NN", name, namespace=namespace, enclave=enclave
        )
        self._token = session.liveliness().declare_token(self.token_key)
        self._entities: list = []

    def type_hash(self, msgtype: str) -> str:
        """The type hash rmw_zenoh puts in keys for ``msgtype`` on this node's distribution."""
        if msgtype not in self.typestore.types:
            raise ValueError(f"message type {msgtype!r} is not known to ROS 2 {self.distro.name}")
        return self.typestore.hash_rihs01(msgtype) if self.distro.type_hashes else "TypeHashNotSupported"

    def _token_for(self, kind: str, eid: int, topic: str, msgtype: str, qos: Qos) -> str:
        return liveliness_key(
            self.domain,
            self.zid,
            self.nid,
            eid,
            kind,
            self.name,
            namespace=self.namespace,
            enclave=self.enclave,
            topic=topic,
            msgtype=msgtype,
            type_hash=self.type_hash(msgtype),
            qos=qos,
        )

    def publisher(self, topic: str, msgtype: str, qos: Qos | None = None) -> Ros2Publisher:
        """Declare a publisher of ``msgtype`` on ``topic`` (and its liveliness token)."""
        full = resolve_topic(topic, self.namespace)
        q = qos or Qos()
        eid = next(self._ids)
        pub = Ros2Publisher(self, full, msgtype, q, self._token_for("MP", eid, full, msgtype, q))
        self._entities.append(pub)
        return pub

    def subscription(
        self,
        topic: str,
        msgtype: str,
        qos: Qos | None = None,
        *,
        maxlen: int = 4,
        wake: threading.Event | None = None,
    ) -> Ros2Subscription:
        """Subscribe to ``msgtype`` on ``topic``; the newest ``maxlen`` samples wait in the subscription.
        ``wake`` (shared by several subscriptions) is set whenever a sample arrives."""
        full = resolve_topic(topic, self.namespace)
        q = qos or Qos()
        eid = next(self._ids)
        token = self._token_for("MS", eid, full, msgtype, q)
        sub = Ros2Subscription(self, full, msgtype, q, token, maxlen, wake)
        self._entities.append(sub)
        return sub

    def close(self) -> None:
        """Undeclare every entity and the node token (the session stays open)."""
        for ent in reversed(self._entities):
            ent.close()
        self._entities.clear()
        _undeclare(self._token)

    def __enter__(self) -> Ros2Node:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _undeclare(*entities) -> None:
    """Undeclare zenoh entities, ignoring those a closed session already dropped."""
    for ent in entities:
        try:
            ent.undeclare()
        except zenoh.ZError:
            pass


_NODE_IDS = itertools.count(0)
_NODE_LOCK = threading.Lock()


def _node_counter() -> int:
    """Entity numbers of successive nodes in this process start 1000 apart (ids stay unique per session)."""
    with _NODE_LOCK:
        return 1000 * next(_NODE_IDS)


class Ros2Publisher:
    """Publishes messages (rosbags objects) on one topic, with rmw_zenoh's attachment."""

    def __init__(self, node: Ros2Node, topic: str, msgtype: str, qos: Qos, token_key: str) -> None:
        self.node, self.topic, self.msgtype, self.qos = node, topic, msgtype, qos
        self.key = topic_key(node.domain, topic, msgtype, node.type_hash(msgtype))
        self.token_key = token_key
        self.gid = (
            hashlib.blake2b(token_key.encode(), digest_size=16).digest().ljust(node.distro.gid_size, b"\0")
        )
        self._seq = itertools.count(1)
        opts = {
            "encoding": zenoh.Encoding.APPLICATION_CDR,
            "reliability": zenoh.Reliability.RELIABLE
            if qos.reliability == "reliable"
            else zenoh.Reliability.BEST_EFFORT,
            "congestion_control": zenoh.CongestionControl.BLOCK
            if qos.history == "keep_all"
            else zenoh.CongestionControl.DROP,
        }
        if qos.durability == "transient_local":  # as rmw_zenoh: a cache late joiners query, and detection
            try:
                self._pub = zenoh.ext.declare_advanced_publisher(
                    node.session,
                    self.key,
                    cache=zenoh.ext.CacheConfig(max_samples=max(qos.depth, 1)),
                    publisher_detection=True,
                    **opts,
                )
            except zenoh.ZError as e:
                raise ValueError(
                    f"{topic}: a transient-local publisher needs zenoh timestamping (timestamping/enabled: "
                    f"true in the session's config, as rmw_zenoh's config has it): {e}"
                ) from None
        else:
            self._pub = node.session.declare_publisher(self.key, **opts)
        self._token = node.session.liveliness().declare_token(token_key)

    def publish(self, msg) -> int:
        """Serialise ``msg`` to CDR and put it; returns the sequence number sent."""
        payload = bytes(self.node.typestore.serialize_cdr(msg, self.msgtype))
        seq = next(self._seq)
        self._pub.put(payload, attachment=attachment(seq, time.time_ns(), self.gid))
        return seq

    def close(self) -> None:
        _undeclare(self._token, self._pub)


class Ros2Subscription:
    """Receives one topic's samples of any type hash; the newest ``maxlen`` wait in :meth:`take`.

    ``transient_local`` durability uses zenoh's advanced subscriber with history, so samples that
    rmw_zenoh's transient-local publishers (``/tf_static``) keep in their cache reach a late joiner.
    """

    def __init__(
        self,
        node: Ros2Node,
        topic: str,
        msgtype: str,
        qos: Qos,
        token_key: str,
        maxlen: int,
        wake: threading.Event | None = None,
    ) -> None:
        self.node, self.topic, self.msgtype, self.qos = node, topic, msgtype, qos
        self.key = topic_key(node.domain, topic, msgtype, "*")
        self.token_key = token_key
        self._queue: deque[RawSample] = deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self._event = threading.Event()
        self._wake = wake
        self.bad_attachments = 0
        if qos.durability == "transient_local":
            self._sub = zenoh.ext.declare_advanced_subscriber(
                node.session,
                self.key,
                self._on_sample,
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=max(qos.depth, 1)),
            )
        else:
            self._sub = node.session.declare_subscriber(self.key, self._on_sample)
        self._token = node.session.liveliness().declare_token(token_key)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        att = sample.attachment
        seq, source = -1, -1
        if att is not None:
            try:
                seq, source, _ = parse_attachment(att.to_bytes())
            except ValueError:
                self.bad_attachments += 1
        type_hash = str(sample.key_expr).rsplit("/", 1)[-1]
        raw = RawSample(
            self.topic, self.msgtype, type_hash, sample.payload.to_bytes(), seq, source, time.monotonic()
        )
        with self._lock:
            self._queue.append(raw)
        self._event.set()
        if self._wake is not None:
            self._wake.set()

    def take(self) -> list[RawSample]:
        """The samples received since the last call, oldest first."""
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
            self._event.clear()
        return out

    def wait(self, timeout_s: float) -> bool:
        """Block until a sample is waiting (True) or ``timeout_s`` passes (False)."""
        return self._event.wait(timeout_s)

    def decode(self, raw: RawSample):
        """The rosbags message of a raw sample; ``ValueError`` naming the topic when it is not one."""
        from rosbags.serde import SerdeError

        try:
            return self.node.typestore.deserialize_cdr(raw.payload, self.msgtype)
        except (SerdeError, ValueError, IndexError) as e:
            raise ValueError(f"{self.topic}: a sample is not a CDR {self.msgtype} ({e})") from None

    def close(self) -> None:
        _undeclare(self._token, self._sub)
