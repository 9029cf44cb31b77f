"""A durable local store of accepted range views, so a restarted service still knows its scenes.

One file per view in one flat directory, named ``{scene}~{sensor}~{seq:020d}.view`` (``~`` and ``/``
cannot occur in a name, so no name can escape the directory; names too long for a file name are
replaced by a digest). Each file is one frame::

    header  "<4sBHHQdQ": magic b"GSVW", version 1, len(scene), len(sensor), seq, stored_at, len(payload)
    scene   utf-8 bytes
    sensor  utf-8 bytes
    payload the view message exactly as received (opaque bytes)
    crc32   "<I" of everything above

so a truncated or corrupted file is detected on load, logged and moved aside (renamed ``*.corrupt``).
Writes are atomic: the frame goes to a temporary file in the same directory, is fsync'ed, renamed over
the final name, and the directory is fsync'ed; a crash leaves either the old file or the new one.

The store is bounded per scene: at most ``max_per_scene`` views (the oldest by store time are deleted
first) none older than ``max_age_s`` seconds. ``put`` does file I/O and an fsync: call it from a worker
thread, never from a zenoh callback. One process owns a directory at a time; the methods are thread-safe
within that process.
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
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from client.keys import check_name

__all__ = ["ViewStore", "MAX_NAME_LEN", "encode_frame", "decode_frame"]

log = logging.getLogger(__name__)

#: Longest scene or sensor name, characters (the wire protocol's limit).
MAX_NAME_LEN = 128

_MAGIC = b"GSVW"
_VERSION = 1
_HEADER = struct.Struct("<4sBHHQdQ")
_CRC = struct.Struct("<I")
_SUFFIX = ".view"
_TMP_PREFIX = ".tmp-"
_MAX_SEQ = 2**64 - 1


@dataclass(frozen=True)
class _Entry:
    path: Path
    scene: str
    sensor: str
    seq: int
    stored_at: float


def _check_name(field: str, value: object) -> str:
    """The wire protocol's rule for names (``ValueError`` naming ``field``), checked by the store too."""
    return check_name(field, value)


def _file_name(scene: str, sensor: str, seq: int) -> str:
    """``{scene}~{sensor}~{seq:020d}.view``, or a digest of the names when that exceeds 255 bytes."""
    name = f"{scene}~{sensor}~{seq:020d}{_SUFFIX}"
    if len(name) <= 255:
        return name
    digest = hashlib.blake2b(f"{scene}~{sensor}".encode(), digest_size=16).hexdigest()
    return f"{scene[:60]}~{digest}~{seq:020d}{_SUFFIX}"


def encode_frame(scene: str, sensor: str, seq: int, stored_at: float, payload: bytes) -> bytes:
    """One store frame (see the module docstring); the inputs are assumed valid."""
    s, n = scene.encode(), sensor.encode()
    head = _HEADER.pack(_MAGIC, _VERSION, len(s), len(n), seq, stored_at, len(payload))
    crc = zlib.crc32(payload, zlib.crc32(n, zlib.crc32(s, zlib.crc32(head))))
    return b"".join((head, s, n, payload, _CRC.pack(crc)))


def decode_frame(data: bytes) -> tuple[str, str, int, float, bytes]:
    """``(scene, sensor, seq, stored_at, payload)`` of one frame; ``ValueError`` saying what is wrong."""
    if len(data) < _HEADER.size + _CRC.size:
        raise ValueError(f"truncated: {len(data)} bytes, shorter than an empty frame")
    magic, version, ls, ln, seq, stored_at, lp = _HEADER.unpack_from(data)
    if magic != _MAGIC:
        raise ValueError(f"bad magic {magic!r}")
    if version != _VERSION:
        raise ValueError(f"unknown version {version}")
    expected = _HEADER.size + ls + ln + lp + _CRC.size
    if len(data) != expected:
        raise ValueError(f"length {len(data)} bytes, header says {expected} (truncated or appended)")
    (crc,) = _CRC.unpack_from(data, len(data) - _CRC.size)
    if zlib.crc32(memoryview(data)[: len(data) - _CRC.size]) != crc:
        raise ValueError("checksum mismatch")
    o = _HEADER.size
    try:
        scene = data[o : o + ls].decode()
        sensor = data[o + ls : o + ls + ln].decode()
    except UnicodeDecodeError as exc:
        raise ValueError(f"name is not utf-8: {exc}") from None
    if not math.isfinite(stored_at):
        raise ValueError(f"stored_at is {stored_at}")
    payload = bytes(data[o + ls + ln : o + ls + ln + lp])
    return scene, sensor, seq, stored_at, payload


class ViewStore:
    """Durable views on local disk, bounded by age and by count per scene.

    Parameters
    ----------
    directory : where the view files live; created (with parents) if missing
    max_age_s : views stored longer ago than this many seconds are dropped (on put and on load); > 0
    max_per_scene : at most this many views are kept per scene, the oldest by store time go first; >= 1
    clock : wall-clock time in seconds (``time.time``); an argument so tests can move time
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        *,
        max_age_s: float,
        max_per_scene: int,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if isinstance(max_age_s, bool) or not isinstance(max_age_s, int | float):
            raise TypeError(f"max_age_s must be a number of seconds, got {type(max_age_s).__name__}")
        if not (max_age_s > 0 and math.isfinite(max_age_s)):
            raise ValueError(f"max_age_s must be a finite number of seconds > 0, got {max_age_s!r}")
        if isinstance(max_per_scene, bool) or not isinstance(max_per_scene, int):
            raise TypeError(f"max_per_scene must be an int, got {type(max_per_scene).__name__}")
        if max_per_scene < 1:
            raise ValueError(f"max_per_scene must be >= 1, got {max_per_scene}")
        self.directory = Path(directory)
        self.max_age_s = float(max_age_s)
        self.max_per_scene = max_per_scene
        self._clock = clock
        self._lock = threading.Lock()
        self.directory.mkdir(parents=True, exist_ok=True)
        self._index: dict[str, dict[Path, _Entry]] = {}
        for entry in self._scan_headers():
            self._index.setdefault(entry.scene, {})[entry.path] = entry

    # ------------------------------------------------------------------ public
    def put(self, scene: str, sensor: str, seq: int, payload: bytes) -> None:
        """Store one view durably (replacing a stored view of the same scene, sensor and seq).

        scene, sensor : names matching ``[A-Za-z0-9_.-]+``, at most :data:`MAX_NAME_LEN` characters
        seq : the sensor's sequence number of the view, 0 <= seq < 2**64
        payload : the view message, bytes (or bytearray / memoryview), stored verbatim

        Returns once the view is on disk (fsync'ed). Then drops this scene's views beyond the bounds.
        Raises ``TypeError`` / ``ValueError`` naming the bad argument, ``OSError`` when the disk fails.
        """
        _check_name("scene", scene)
        _check_name("sensor", sensor)
        if isinstance(seq, bool) or not isinstance(seq, int):
            raise TypeError(f"seq must be an int, got {type(seq).__name__}")
        if not 0 <= seq <= _MAX_SEQ:
            raise ValueError(f"seq must be in [0, 2**64), got {seq}")
        if not isinstance(payload, bytes | bytearray | memoryview):
            raise TypeError(f"payload must be bytes, got {type(payload).__name__}")
        stored_at = float(self._clock())
        frame = encode_frame(scene, sensor, seq, stored_at, bytes(payload))
        path = self.directory / _file_name(scene, sensor, seq)
        with self._lock:
            self._write_atomic(path, frame)
            self._index.setdefault(scene, {})[path] = _Entry(path, scene, sensor, seq, stored_at)
            self._prune_scene(scene, stored_at)

    def load(self) -> list[tuple[str, str, int, bytes]]:
        """Every stored view within the bounds, as ``(scene, sensor, seq, payload)``, oldest stored first.

        Corrupt or truncated files are logged (warning, with the file and the reason), renamed to
        ``*.corrupt`` and skipped; leftovers of interrupted writes are deleted; expired views are deleted.
        """
        now = float(self._clock())
        good: list[tuple[float, str, str, int, bytes]] = []
        with self._lock:
            self._remove_temporaries()
            index: dict[str, dict[Path, _Entry]] = {}
            for path in sorted(self.directory.glob("*" + _SUFFIX)):
                try:
                    scene, sensor, seq, stored_at, payload = self._read(path)
                except (OSError, ValueError) as exc:
                    self._quarantine(path, exc)
                    continue
                entry = _Entry(path, scene, sensor, seq, stored_at)
                index.setdefault(scene, {})[path] = entry
                good.append((stored_at, scene, sensor, seq, payload))
            self._index = index
            for scene in list(index):
                self._prune_scene(scene, now)
            kept = {e.path for entries in self._index.values() for e in entries.values()}
        good = [g for g in good if self._path_of(g) in kept]
        good.sort(key=lambda g: (g[0], g[1], g[2], g[3]))
        return [(scene, sensor, seq, payload) for _, scene, sensor, seq, payload in good]

    def __len__(self) -> int:
        """Number of views currently indexed (stored and not yet dropped)."""
        with self._lock:
            return sum(len(v) for v in self._index.values())

    # ----------------------------------------------------------------- private
    def _path_of(self, g: tuple[float, str, str, int, bytes]) -> Path:
        return self.directory / _file_name(g[1], g[2], g[3])

    def _read(self, path: Path) -> tuple[str, str, int, float, bytes]:
        scene, sensor, seq, stored_at, payload = decode_frame(path.read_bytes())
        if path.name != _file_name(scene, sensor, seq):
            raise ValueError(f"contents are of {_file_name(scene, sensor, seq)}, not of this file")
        _check_name("scene", scene)
        _check_name("sensor", sensor)
        return scene, sensor, seq, stored_at, payload

    def _scan_headers(self) -> list[_Entry]:
        """Index entries from the headers and names only (cheap); full checks happen in :meth:`load`."""
        entries = []
        for path in self.directory.glob("*" + _SUFFIX):
            try:
                with path.open("rb") as f:
                    head = f.read(_HEADER.size)
                    magic, version, ls, ln, seq, stored_at, _ = _HEADER.unpack(head)
                    names = f.read(ls + ln)
                scene, sensor = names[:ls].decode(), names[ls:].decode()
            except (OSError, struct.error, UnicodeDecodeError):
                continue
            if magic == _MAGIC and version == _VERSION and path.name == _file_name(scene, sensor, seq):
                entries.append(_Entry(path, scene, sensor, seq, stored_at))
        return entries

    def _write_atomic(self, path: Path, frame: bytes) -> None:
        fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, dir=self.directory)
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

    def _prune_scene(self, scene: str, now: float) -> None:
        entries = self._index.get(scene, {})
        ordered = sorted(entries.values(), key=lambda e: (e.stored_at, e.sensor, e.seq))
        expired = [e for e in ordered if now - e.stored_at > self.max_age_s]
        alive = [e for e in ordered if now - e.stored_at <= self.max_age_s]
        surplus = alive[: max(0, len(alive) - self.max_per_scene)]
        for e in expired + surplus:
            e.path.unlink(missing_ok=True)
            del entries[e.path]
        if not entries:
            self._index.pop(scene, None)

    def _remove_temporaries(self) -> None:
        for tmp in self.directory.glob(_TMP_PREFIX + "*"):
            log.warning("view store: removing %s, left by an interrupted write", tmp)
            tmp.unlink(missing_ok=True)

    def _quarantine(self, path: Path, exc: Exception) -> None:
        log.warning("view store: skipping corrupt entry %s: %s", path, exc)
        try:
            path.rename(path.with_name(path.name + ".corrupt"))
        except OSError as rename_exc:
            log.warning("view store: could not move %s aside: %s", path, rename_exc)
