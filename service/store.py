"""A durable local store of accepted range views, so a restarted service still knows its scenes.

The store holds the latest accepted view of each sensor of each scene: one file per (scene, sensor) in
one directory, named ``{scene}~{sensor}.view`` (``~`` and ``/`` cannot occur in a name, so no name can
escape the directory or collide with another; when that exceeds 255 bytes, ``{scene[:60]}~~{digest}.view``
with a digest of both names, the doubled ``~`` keeping it apart from every plain name).  Each file is one
frame::

    header  "<4sBHHHQddQ": magic b"GSVW", version 2, len(scene), len(sensor), len(session), seq,
            stamp (the view's capture stamp, s since the epoch), stored_at (s since the epoch), len(payload)
    scene, sensor, session   utf-8 bytes
    payload the view message exactly as received (opaque bytes)
    crc32   "<I" of everything above

Version-1 frames (no session, no stamp; files named ``{scene}~{sensor}~{seq:020d}.view``) of earlier
releases still load: the newest of each sensor is rewritten as a version-2 file, the others removed.

Only ``*.view`` files directly in the directory are entries.  Writes go to a temporary file in the
subdirectory ``.tmp/`` (same file system), are fsync'ed, renamed over the final name, and the directory is
fsync'ed: a crash leaves either the old file or the new one, and the leftovers in ``.tmp/`` are removed at
the next start; no scene or sensor name can look like one of them.  A truncated or corrupted file, and one
whose payload the service refuses (:meth:`ViewStore.reject`), is moved into ``quarantine/`` (kept for
inspection, never loaded again) with a warning.

Bounds, enforced after every ``put`` and before ``load`` yields anything, oldest stored first:

- ``max_age_s``: a view stored longer ago than this is dropped;
- ``max_per_scene``: at most this many sensors' views per scene;
- ``max_scenes``: the views of at most this many scenes (those stored to most recently);
- ``max_views`` and ``max_bytes``: views and file bytes in the whole store.

Warnings go through ``warn(event, **fields)`` (the service passes its JSON logger's), one per file
dropped, quarantined or removed: ``store_evicted`` (``reason`` ``max_age_s``, ``max_per_scene``,
``max_scenes``, ``max_views`` or ``max_bytes``), ``store_quarantined``, ``store_temporary_removed``.

``put`` does file I/O and an fsync: call it from a worker thread, never from a zenoh callback.  One process
owns a directory at a time; the methods are thread-safe within that process.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import struct
import tempfile
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from client.keys import MAX_NAME_LEN, check_name

__all__ = ["ViewStore", "StoredView", "MAX_NAME_LEN", "encode_frame", "decode_frame"]

log = logging.getLogger(__name__)

_MAGIC = b"GSVW"
_VERSION = 2
_HEADER = struct.Struct("<4sBHHHQddQ")
_HEADER_V1 = struct.Struct("<4sBHHQdQ")
_CRC = struct.Struct("<I")
_SUFFIX = ".view"
_TMP_DIR = ".tmp"
_QUARANTINE_DIR = "quarantine"
_LEGACY_TMP_PREFIX = ".tmp-"  # temporaries of version-1 stores (never end in .view)
_MAX_SEQ = 2**64 - 1
_MAX_SESSION_LEN = 128  # the protocol's limit of ViewMsg.session


@dataclass(frozen=True)
class StoredView:
    """One stored view, as :meth:`ViewStore.load` yields it.

    scene, sensor : names; session : the publisher session of the view ("" when not given)
    seq : the sensor's sequence number; stamp : the view's capture stamp, seconds since the Unix epoch
    stored_at : when it was stored, seconds since the Unix epoch; payload : the view message, bytes
    """

    scene: str
    sensor: str
    session: str
    seq: int
    stamp: float
    stored_at: float
    payload: bytes


@dataclass(frozen=True)
class _Entry:
    path: Path
    scene: str
    sensor: str
    stored_at: float
    size: int  # bytes on disk
    legacy: bool = False  # a version-1 file, to be rewritten when loaded


def _file_name(scene: str, sensor: str) -> str:
    """``{scene}~{sensor}.view``, or ``{scene[:60]}~~{digest}.view`` when that exceeds 255 bytes."""
    name = f"{scene}~{sensor}{_SUFFIX}"
    if len(name) <= 255:
        return name
    digest = hashlib.blake2b(f"{scene}~{sensor}".encode(), digest_size=16).hexdigest()
    return f"{scene[:60]}~~{digest}{_SUFFIX}"


def _legacy_file_name(scene: str, sensor: str, seq: int) -> str:
    """The file name of a version-1 store."""
    name = f"{scene}~{sensor}~{seq:020d}{_SUFFIX}"
    if len(name) <= 255:
        return name
    digest = hashlib.blake2b(f"{scene}~{sensor}".encode(), digest_size=16).hexdigest()
    return f"{scene[:60]}~{digest}~{seq:020d}{_SUFFIX}"


def encode_frame(
    scene: str, sensor: str, seq: int, stored_at: float, payload: bytes, *, session: str = "",
    stamp: float | None = None,
) -> bytes:
    """One version-2 store frame (see the module docstring); the inputs are assumed valid.

    ``stamp`` (the capture stamp, s since the epoch) defaults to ``stored_at``.
    """
    s, n, e = scene.encode(), sensor.encode(), session.encode()
    stamp = stored_at if stamp is None else stamp
    head = _HEADER.pack(_MAGIC, _VERSION, len(s), len(n), len(e), seq, stamp, stored_at, len(payload))
    crc = zlib.crc32(payload, zlib.crc32(e, zlib.crc32(n, zlib.crc32(s, zlib.crc32(head)))))
    return b"".join((head, s, n, e, payload, _CRC.pack(crc)))


def decode_frame(data: bytes) -> StoredView:
    """The :class:`StoredView` of one frame (version 2, or 1 with session "" and stamp = stored_at);
    ``ValueError`` saying what is wrong."""
    if len(data) < 5:
        raise ValueError(f"truncated: {len(data)} bytes, shorter than an empty frame")
    magic, version = data[:4], data[4]
    if magic != _MAGIC:
        raise ValueError(f"bad magic {magic!r}")
    if version not in (1, 2):
        raise ValueError(f"unknown version {version}")
    head = _HEADER if version == 2 else _HEADER_V1
    if len(data) < head.size + _CRC.size:
        raise ValueError(f"truncated: {len(data)} bytes, shorter than an empty frame")
    if version == 2:
        _, _, ls, ln, le, seq, stamp, stored_at, lp = head.unpack_from(data)
    else:
        _, _, ls, ln, seq, stored_at, lp = head.unpack_from(data)
        le, stamp = 0, stored_at
    expected = head.size + ls + ln + le + lp + _CRC.size
    if len(data) != expected:
        raise ValueError(f"length {len(data)} bytes, header says {expected} (truncated or appended)")
    (crc,) = _CRC.unpack_from(data, len(data) - _CRC.size)
    if zlib.crc32(memoryview(data)[: len(data) - _CRC.size]) != crc:
        raise ValueError("checksum mismatch")
    o = head.size
    try:
        scene = data[o : o + ls].decode()
        sensor = data[o + ls : o + ls + ln].decode()
        session = data[o + ls + ln : o + ls + ln + le].decode()
    except UnicodeDecodeError as exc:
        raise ValueError(f"name is not utf-8: {exc}") from None
    for name, value in (("stored_at", stored_at), ("stamp", stamp)):
        if not math.isfinite(value):
            raise ValueError(f"{name} is {value}")
    o += ls + ln + le
    return StoredView(scene, sensor, session, seq, stamp, stored_at, bytes(data[o : o + lp]))


def _warn_to_log(event: str, **fields) -> None:
    log.warning(event, extra={"fields": fields})


def _check_bound(name: str, value: object, lo: float, *, integer: bool) -> None:
    kinds = int if integer else int | float
    if isinstance(value, bool) or not isinstance(value, kinds):
        what = "an int" if integer else "a number"
        raise TypeError(f"{name} must be {what}, got {type(value).__name__}")
    if not (math.isfinite(value) and value >= lo) or (not integer and value <= 0):
        raise ValueError(f"{name} must be a finite number {'>=' if integer else '>'} {lo}, got {value!r}")


class ViewStore:
    """Durable views on local disk: the latest of each sensor of each scene, bounded overall.

    Parameters
    ----------
    directory : where the view files live; created (with parents) if missing
    max_age_s : views stored longer ago than this many seconds are dropped; > 0
    max_per_scene : at most this many sensors' views per scene; >= 1
    max_scenes : at most this many scenes (the most recently stored to are kept); >= 1
    max_views : at most this many views in the whole store; >= 1
    max_bytes : at most this many bytes of view files in the whole store; >= 1
    warn : ``warn(event, **fields)`` for every file dropped or moved aside (default: this module's logger)
    clock : wall-clock time in seconds (``time.time``); an argument so tests can move time
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        *,
        max_age_s: float,
        max_per_scene: int,
        max_scenes: int = 256,
        max_views: int = 1024,
        max_bytes: int = 4 << 30,
        warn: Callable[..., None] | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        _check_bound("max_age_s", max_age_s, 0, integer=False)
        for name, value in (("max_per_scene", max_per_scene), ("max_scenes", max_scenes),
                            ("max_views", max_views), ("max_bytes", max_bytes)):
            _check_bound(name, value, 1, integer=True)
        self.directory = Path(directory)
        self.max_age_s = float(max_age_s)
        self.max_per_scene = max_per_scene
        self.max_scenes = max_scenes
        self.max_views = max_views
        self.max_bytes = max_bytes
        self._warn = warn if warn is not None else _warn_to_log
        self._clock = clock
        self._lock = threading.Lock()
        self.directory.mkdir(parents=True, exist_ok=True)
        (self.directory / _TMP_DIR).mkdir(exist_ok=True)
        self._index: dict[Path, _Entry] = {}
        self._scan()

    # ------------------------------------------------------------------ public
    def put(
        self, scene: str, sensor: str, seq: int, payload: bytes, *, session: str = "",
        stamp: float | None = None,
    ) -> None:
        """Store one view durably, replacing the stored view of the same scene and sensor.

        scene, sensor : names matching ``[A-Za-z0-9_.-]+``, at most :data:`MAX_NAME_LEN` characters
        seq : the sensor's sequence number of the view, 0 <= seq < 2**64
        payload : the view message, bytes (or bytearray / memoryview), stored verbatim
        session : the publisher session of the view, at most 128 characters ("" when not known)
        stamp : the view's capture stamp, seconds since the Unix epoch, finite (default: now)

        Returns once the view is on disk (fsync'ed); then drops views beyond the bounds, oldest first.
        Raises ``TypeError`` / ``ValueError`` naming the bad argument (a payload whose file alone would
        exceed ``max_bytes`` too), ``OSError`` when the disk fails.
        """
        check_name("scene", scene)
        check_name("sensor", sensor)
        if isinstance(seq, bool) or not isinstance(seq, int):
            raise TypeError(f"seq must be an int, got {type(seq).__name__}")
        if not 0 <= seq <= _MAX_SEQ:
            raise ValueError(f"seq must be in [0, 2**64), got {seq}")
        if not isinstance(payload, bytes | bytearray | memoryview):
            raise TypeError(f"payload must be bytes, got {type(payload).__name__}")
        if not isinstance(session, str) or len(session) > _MAX_SESSION_LEN:
            raise ValueError(f"session must be a string of at most {_MAX_SESSION_LEN} characters")
        stored_at = float(self._clock())
        if stamp is not None and (isinstance(stamp, bool) or not isinstance(stamp, int | float)
                                  or not math.isfinite(stamp)):
            raise ValueError(f"stamp must be a finite number of seconds, got {stamp!r}")
        frame = encode_frame(scene, sensor, seq, stored_at, bytes(payload), session=session,
                             stamp=None if stamp is None else float(stamp))
        if len(frame) > self.max_bytes:
            raise ValueError(
                f"payload of {len(payload)} bytes: its file exceeds max_bytes = {self.max_bytes}"
            )
        path = self.directory / _file_name(scene, sensor)
        with self._lock:
            self._write_atomic(path, frame)
            self._index[path] = _Entry(path, scene, sensor, stored_at, len(frame))
            self._enforce(stored_at)

    def load(self) -> Iterator[StoredView]:
        """Every stored view within the bounds, oldest stored first, read one file at a time.

        The bounds are applied first (from the headers alone); then each file is read, checked and yielded,
        so only one payload is in memory at a time.  Corrupt or truncated files are moved into
        ``quarantine/`` with a ``store_quarantined`` warning; version-1 files are rewritten.
        """
        with self._lock:
            self._scan()
            self._enforce(float(self._clock()))
            entries = sorted(self._index.values(), key=lambda e: (e.stored_at, e.scene, e.sensor))
        for entry in entries:
            with self._lock:
                if self._index.get(entry.path) is not entry:
                    continue  # removed (or replaced) meanwhile
                try:
                    view = self._read(entry)
                except (OSError, ValueError) as exc:
                    self._quarantine(entry, str(exc))
                    continue
                if entry.legacy:
                    view = self._migrate(entry, view)
            yield view

    def reject(self, scene: str, sensor: str, reason: str) -> bool:
        """Move the stored view of ``scene`` / ``sensor`` into ``quarantine/``: its frame is intact but the
        service refuses its payload (``reason`` is logged).  Whether there was one."""
        with self._lock:
            entry = self._index.get(self.directory / _file_name(scene, sensor))
            if entry is None:
                return False
            self._quarantine(entry, reason)
            return True

    def delete(self, scene: str, sensor: str | None = None) -> int:
        """Remove the stored views of ``scene`` (only ``sensor``'s when given); how many were removed."""
        with self._lock:
            gone = [e for e in self._index.values()
                    if e.scene == scene and (sensor is None or e.sensor == sensor)]
            for e in gone:
                self._remove(e)
            if gone:
                self._fsync_directory()
            return len(gone)

    def __len__(self) -> int:
        """Number of views currently stored (and not yet dropped)."""
        with self._lock:
            return len(self._index)

    @property
    def nbytes(self) -> int:
        """Bytes of the view files currently stored."""
        with self._lock:
            return sum(e.size for e in self._index.values())

    # ----------------------------------------------------------------- private
    def _scan(self) -> None:
        """Rebuild the index from the file headers and names alone (no payload is read); remove leftover
        temporaries; quarantine files whose header is unreadable or names another file."""
        self._remove_temporaries()
        index: dict[Path, _Entry] = {}
        newest_legacy: dict[tuple[str, str], _Entry] = {}
        for path in sorted(self.directory.glob("*" + _SUFFIX)):
            if not path.is_file():
                continue
            try:
                entry = self._read_header(path)
            except (OSError, ValueError, struct.error, UnicodeDecodeError) as exc:
                self._quarantine(_Entry(path, "", "", 0.0, 0), f"unreadable header: {exc}")
                continue
            if not entry.legacy:
                index[path] = entry
                continue
            key = (entry.scene, entry.sensor)
            old = newest_legacy.get(key)
            if old is None or (entry.stored_at, str(entry.path)) > (old.stored_at, str(old.path)):
                if old is not None:
                    self._remove(old)
                newest_legacy[key] = entry
            else:
                self._remove(entry)
        for entry in newest_legacy.values():
            current = self.directory / _file_name(entry.scene, entry.sensor)
            if current in index:
                self._remove(entry)  # a version-2 file of the same sensor is newer by construction
            else:
                index[entry.path] = entry
        self._index = index

    def _read_header(self, path: Path) -> _Entry:
        with path.open("rb") as f:
            start = f.read(_HEADER.size)
            if len(start) < 5 or start[:4] != _MAGIC:
                raise ValueError("bad magic or truncated header")
            if start[4] == 2:
                _, _, ls, ln, le, seq, _, stored_at, _ = _HEADER.unpack(start)
                f.seek(_HEADER.size)
            elif start[4] == 1:
                _, _, ls, ln, seq, stored_at, _ = _HEADER_V1.unpack(start[: _HEADER_V1.size])
                f.seek(_HEADER_V1.size)
            else:
                raise ValueError(f"unknown version {start[4]}")
            names = f.read(ls + ln)
            size = os.fstat(f.fileno()).st_size
        scene, sensor = names[:ls].decode(), names[ls:].decode()
        check_name("scene", scene)
        check_name("sensor", sensor)
        legacy = start[4] == 1
        expected = _legacy_file_name(scene, sensor, seq) if legacy else _file_name(scene, sensor)
        if path.name != expected:
            raise ValueError(f"contents are of {expected}, not of this file")
        return _Entry(path, scene, sensor, stored_at, size, legacy)

    def _read(self, entry: _Entry) -> StoredView:
        view = decode_frame(entry.path.read_bytes())
        if (view.scene, view.sensor) != (entry.scene, entry.sensor):
            raise ValueError(f"contents are of {_file_name(view.scene, view.sensor)}, not of this file")
        return view

    def _migrate(self, entry: _Entry, view: StoredView) -> StoredView:
        """Rewrite a version-1 file as a version-2 one (same stored_at), and drop the old file."""
        frame = encode_frame(view.scene, view.sensor, view.seq, view.stored_at, view.payload,
                             stamp=view.stamp)
        path = self.directory / _file_name(view.scene, view.sensor)
        self._write_atomic(path, frame)
        del self._index[entry.path]
        entry.path.unlink(missing_ok=True)
        self._index[path] = _Entry(path, view.scene, view.sensor, view.stored_at, len(frame))
        return view

    def _write_atomic(self, path: Path, frame: bytes) -> None:
        fd, tmp = tempfile.mkstemp(dir=self.directory / _TMP_DIR)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(frame)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        self._fsync_directory()

    def _fsync_directory(self) -> None:
        dfd = os.open(self.directory, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)

    def _remove(self, entry: _Entry) -> None:
        entry.path.unlink(missing_ok=True)
        self._index.pop(entry.path, None)

    def _evict(self, entries, reason: str) -> None:
        for e in entries:
            self._remove(e)
            self._warn("store_evicted", scene=e.scene, sensor=e.sensor, reason=reason, file=e.path.name)

    def _enforce(self, now: float) -> None:
        """Drop what is beyond the bounds, oldest stored first (see the module docstring)."""
        ordered = sorted(self._index.values(), key=lambda e: (e.stored_at, e.scene, e.sensor))
        self._evict([e for e in ordered if now - e.stored_at > self.max_age_s], "max_age_s")
        by_scene: dict[str, list[_Entry]] = {}
        for e in ordered:
            if e.path in self._index:
                by_scene.setdefault(e.scene, []).append(e)
        for scene_entries in by_scene.values():
            self._evict(scene_entries[: max(0, len(scene_entries) - self.max_per_scene)], "max_per_scene")
        # scenes by their newest store time: the oldest scenes beyond the cap go
        newest = sorted(by_scene, key=lambda s: max(e.stored_at for e in by_scene[s]))
        for scene in newest[: max(0, len(newest) - self.max_scenes)]:
            self._evict([e for e in by_scene[scene] if e.path in self._index], "max_scenes")
        alive = [e for e in ordered if e.path in self._index]
        self._evict(alive[: max(0, len(alive) - self.max_views)], "max_views")
        alive = alive[max(0, len(alive) - self.max_views) :]
        total = sum(e.size for e in alive)
        surplus = []
        for e in alive:
            if total <= self.max_bytes:
                break
            surplus.append(e)
            total -= e.size
        self._evict(surplus, "max_bytes")

    def _remove_temporaries(self) -> None:
        leftovers = [p for p in (self.directory / _TMP_DIR).iterdir() if p.is_file()]
        # a version-1 store wrote its temporaries beside the views, named .tmp-XXXX (never *.view)
        leftovers += [p for p in self.directory.glob(_LEGACY_TMP_PREFIX + "*")
                      if p.is_file() and not p.name.endswith(_SUFFIX)]
        for tmp in leftovers:
            self._warn("store_temporary_removed", file=str(tmp), reason="left by an interrupted write")
            tmp.unlink(missing_ok=True)

    def _quarantine(self, entry: _Entry, reason: str) -> None:
        self._index.pop(entry.path, None)
        target = self.directory / _QUARANTINE_DIR / entry.path.name
        try:
            target.parent.mkdir(exist_ok=True)
            os.replace(entry.path, target)
        except OSError as exc:
            self._warn("store_quarantine_failed", file=entry.path.name, error=str(exc))
            entry.path.unlink(missing_ok=True)
            return
        self._warn("store_quarantined", scene=entry.scene, sensor=entry.sensor, file=entry.path.name,
                   reason=reason, moved_to=str(target))
