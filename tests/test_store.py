"""The durable view store: round trip, atomicity, bounds overall, streaming load, names that cannot collide
with the store's own files, quarantine with structured warnings, version-1 stores still loading."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import textwrap
import tracemalloc
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.store import StoredView, ViewStore, decode_frame, encode_frame


class Clock:
    """A wall clock the test moves by hand, seconds."""

    def __init__(self, t: float = 1_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class Warnings(list):
    """The ``warn(event, **fields)`` callable of the service, recording ``(event, fields)``."""

    def __call__(self, event: str, **fields) -> None:
        self.append((event, fields))

    def events(self, event: str) -> list[dict]:
        return [f for e, f in self if e == event]


def make(tmp_path, clock=None, warn=None, max_age_s=3600.0, max_per_scene=10, **bounds):
    return ViewStore(tmp_path / "views", max_age_s=max_age_s, max_per_scene=max_per_scene,
                     clock=clock or Clock(), warn=warn if warn is not None else Warnings(), **bounds)


def rows(store):
    """``(scene, sensor, seq, payload)`` of every view ``load`` yields, in its order."""
    return [(v.scene, v.sensor, v.seq, v.payload) for v in store.load()]


def entries(tmp_path):
    return sorted(p.name for p in (tmp_path / "views").glob("*.view"))


def test_round_trip_survives_a_new_instance_with_session_and_capture_stamp(tmp_path):
    clock = Clock()
    store = make(tmp_path, clock)
    written = []
    for i, (scene, sensor) in enumerate([("heap-1", "cam_a"), ("heap-1", "cam.b"), ("Heap_2", "cam_a")]):
        payload = os.urandom(1000 + i) + b"\x00" * i
        store.put(scene, sensor, 7 + i, payload, session=f"s{i}", stamp=clock.t - 0.25 * i)
        written.append(StoredView(scene, sensor, f"s{i}", 7 + i, clock.t - 0.25 * i, clock.t, payload))
        clock.t += 1.0
    again = make(tmp_path, clock)
    assert list(again.load()) == written  # oldest stored first, payloads byte-exact, stamps kept
    files = list((tmp_path / "views").glob("*.view"))
    assert len(again) == 3 and again.nbytes == sum(p.stat().st_size for p in files)


def test_the_latest_view_of_a_sensor_replaces_the_stored_one_whatever_its_seq(tmp_path):
    """One file per (scene, sensor): a restarted sensor (a new session, seq from 0) replaces the old view,
    so a stored view with a huge seq cannot outlive the sensor's next accepted view."""
    store = make(tmp_path)
    store.put("s", "c", 2**63 - 1, b"old", session="a")
    store.put("s", "c", 0, b"new", session="b")
    assert [(v.session, v.seq, v.payload) for v in make(tmp_path).load()] == [("b", 0, b"new")]
    assert entries(tmp_path) == ["s~c.view"]


def test_load_is_a_generator_holding_one_payload_at_a_time(tmp_path):
    store = make(tmp_path, max_bytes=1 << 30)
    for i in range(6):
        store.put("s", f"cam{i}", i, bytes([i]) * (4 << 20))  # 6 x 4 MiB
    tracemalloc.start()
    try:
        it = make(tmp_path, max_bytes=1 << 30).load()
        assert iter(it) is it
        peak_per_view = []
        for view in it:
            assert view.payload == bytes([int(view.sensor[3:])]) * (4 << 20)
            del view
            peak_per_view.append(tracemalloc.get_traced_memory()[1])
    finally:
        tracemalloc.stop()
    assert len(peak_per_view) == 6
    # the peak since the start: one frame as read, its payload and the expected bytes above (12 MiB);
    # a list of every payload would be 24 MiB and more
    assert max(peak_per_view) < 4 * (4 << 20)


def test_per_scene_bound_drops_the_oldest_sensor(tmp_path):
    clock, warn = Clock(), Warnings()
    store = make(tmp_path, clock, warn, max_per_scene=3)
    for i in range(5):
        store.put("a", f"cam{i}", i, b"a%d" % i)
        store.put("b", f"cam{i}", i, b"b%d" % i)
        clock.t += 1.0
    got = rows(store)
    assert [(s, n) for s, n, _, _ in got] == [("a", "cam2"), ("b", "cam2"), ("a", "cam3"), ("b", "cam3"),
                                              ("a", "cam4"), ("b", "cam4")]
    assert len(entries(tmp_path)) == 6  # evicted files are gone from disk
    assert sorted((f["scene"], f["sensor"]) for f in warn.events("store_evicted")) == [
        ("a", "cam0"), ("a", "cam1"), ("b", "cam0"), ("b", "cam1")]
    assert {f["reason"] for f in warn.events("store_evicted")} == {"max_per_scene"}


def test_scene_cap_keeps_the_most_recently_stored_scenes_and_removes_the_files_of_the_others(tmp_path,
                                                                                            monkeypatch):
    """3 000 scenes through a store capped at 256 leave 256 scenes' files, not 3 000 (issue 13, item 6)."""
    monkeypatch.setattr(os, "fsync", lambda fd: None)  # durability is tested elsewhere; 3 000 puts fast
    clock, warn = Clock(), Warnings()
    store = make(tmp_path, clock, warn, max_scenes=256, max_views=10_000)
    for i in range(3000):
        store.put(f"scene{i}", "cam", 1, b"x")
        clock.t += 0.01
    assert len(entries(tmp_path)) == 256 == len(store)
    reopened = make(tmp_path, clock, max_scenes=256, max_views=10_000)
    assert [v.scene for v in reopened.load()] == [f"scene{i}" for i in range(3000 - 256, 3000)]
    assert len(warn.events("store_evicted")) == 3000 - 256
    assert {f["reason"] for f in warn.events("store_evicted")} == {"max_scenes"}
    # a smaller cap at restart drops the oldest scenes before anything is yielded
    small = make(tmp_path, clock, max_scenes=10, max_views=10_000)
    assert [v.scene for v in small.load()] == [f"scene{i}" for i in range(2990, 3000)]
    assert len(entries(tmp_path)) == 10


def test_count_and_byte_bounds_overall_drop_the_oldest_first(tmp_path):
    clock, warn = Clock(), Warnings()
    store = make(tmp_path, clock, warn, max_views=5)
    for i in range(8):
        store.put(f"s{i % 4}", f"c{i}", i, b"v")
        clock.t += 1
    assert [n for _, n, _, _ in rows(store)] == ["c3", "c4", "c5", "c6", "c7"]
    assert [f["sensor"] for f in warn.events("store_evicted")] == ["c0", "c1", "c2"]
    frame = len(encode_frame("s0", "c0", 0, 0.0, b"p" * 1000))
    sized = make(tmp_path / "b", clock, warn, max_bytes=3 * frame + frame // 2)
    for i in range(6):
        sized.put("s0", f"c{i}", i, b"p" * 1000)
        clock.t += 1
    assert [n for _, n, _, _ in rows(sized)] == ["c3", "c4", "c5"]
    assert sized.nbytes == 3 * frame <= sized.max_bytes
    assert {f["reason"] for f in warn.events("store_evicted")} == {"max_views", "max_bytes"}
    with pytest.raises(ValueError, match="max_bytes"):
        sized.put("s0", "huge", 1, b"p" * (4 * frame))
    assert [n for _, n, _, _ in rows(sized)] == ["c3", "c4", "c5"]  # nothing was evicted for it


def test_age_bound_on_put_and_on_load(tmp_path):
    clock = Clock()
    store = make(tmp_path, clock, max_age_s=10.0)
    store.put("a", "cam1", 1, b"1")
    clock.t += 6.0
    store.put("a", "cam2", 2, b"2")
    store.put("b", "cam", 1, b"b")
    clock.t += 5.0  # view a/cam1 is now 11 s old
    store.put("a", "cam3", 3, b"3")
    assert not (tmp_path / "views" / "a~cam1.view").exists()
    clock.t += 5.5  # a/cam2 and b/cam are 11.5 s old, a/cam3 5.5 s
    reopened = make(tmp_path, clock, max_age_s=10.0)
    assert rows(reopened) == [("a", "cam3", 3, b"3")]
    assert entries(tmp_path) == ["a~cam3.view"]


@pytest.mark.parametrize("scene", [".tmp-x", ".tmp", "quarantine", "..", ".tmp-1234abcd"])
def test_no_scene_name_collides_with_the_stores_own_files(tmp_path, scene):
    """A scene named like a temporary or like a subdirectory is stored and reloaded, never deleted."""
    warn = Warnings()
    make(tmp_path).put(scene, "cam", 1, b"mine")
    assert [(v.scene, v.payload) for v in make(tmp_path, warn=warn).load()] == [(scene, b"mine")]
    assert warn == []
    assert [(v.scene, v.payload) for v in make(tmp_path).load()] == [(scene, b"mine")]


def test_corrupt_truncated_and_misnamed_files_are_quarantined_with_a_structured_warning(tmp_path):
    clock = Clock()
    store = make(tmp_path, clock)
    for i in range(5):
        store.put("s", f"cam{i}", i, bytes(range(256)) * 4)
        clock.t += 1
    d = tmp_path / "views"
    flipped = d / "s~cam1.view"
    data = bytearray(flipped.read_bytes())
    data[600] ^= 0x01  # one bit in the payload
    flipped.write_bytes(bytes(data))
    truncated = d / "s~cam2.view"
    truncated.write_bytes(truncated.read_bytes()[:-3])
    (d / "s~cam3.view").rename(d / "s~cam9.view")  # contents of cam3 under the name of cam9
    (d / "s~cam4.view").write_bytes(b"")  # empty file
    warn = Warnings()
    got = rows(make(tmp_path, clock, warn))
    assert [n for _, n, _, _ in got] == ["cam0"]
    reasons = {f["file"]: f["reason"] for f in warn.events("store_quarantined")}
    assert set(reasons) == {"s~cam1.view", "s~cam2.view", "s~cam9.view", "s~cam4.view"}
    assert "checksum mismatch" in reasons["s~cam1.view"]
    assert "truncated" in reasons["s~cam2.view"] and "truncated" in reasons["s~cam4.view"]
    assert "not of this file" in reasons["s~cam9.view"]
    assert sorted(p.name for p in (d / "quarantine").iterdir()) == sorted(reasons)
    assert entries(tmp_path) == ["s~cam0.view"]
    again = Warnings()
    assert rows(make(tmp_path, clock, again)) == got and again == []  # moved aside: not reported again


def test_a_frame_whose_payload_the_service_refuses_is_quarantined_not_left_in_place(tmp_path):
    warn = Warnings()
    store = make(tmp_path, warn=warn)
    store.put("s", "good", 1, b"a view")
    store.put("s", "bad", 1, b"checksum-valid, but no view message")
    for view in make(tmp_path, warn=warn).load():
        if view.sensor == "bad":
            assert store.reject(view.scene, view.sensor, "bad_message: not msgpack")
    assert [f["reason"] for f in warn.events("store_quarantined")] == ["bad_message: not msgpack"]
    assert [n for _, n, _, _ in rows(make(tmp_path))] == ["good"]
    assert (tmp_path / "views" / "quarantine" / "s~bad.view").is_file()
    assert not store.reject("s", "bad", "again")  # gone


def test_delete_a_scene_or_one_sensor(tmp_path):
    store = make(tmp_path)
    for scene in ("a", "b"):
        for cam in ("c1", "c2"):
            store.put(scene, cam, 1, b"v")
    assert store.delete("a", "c1") == 1
    assert store.delete("b") == 2
    assert store.delete("b") == 0
    assert [(s, n) for s, n, _, _ in rows(make(tmp_path))] == [("a", "c2")]


def test_interrupted_write_leaves_the_old_view_and_its_temporary_is_removed(tmp_path):
    """A writer killed between writing the temporary and the rename leaves the previous view intact."""
    d = tmp_path / "views"
    store = make(tmp_path)
    store.put("s", "cam", 1, b"first")
    script = textwrap.dedent(f"""
        import os, signal
        from service import store as m
        def die(src, dst):
            os.kill(os.getpid(), signal.SIGKILL)
        m.os.replace = die
        s = m.ViewStore({str(d)!r}, max_age_s=1e9, max_per_scene=10)
        s.put("s", "cam", 2, b"second" * 1000)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=60)
    assert proc.returncode == -9, proc.stderr.decode()
    assert len(list((d / ".tmp").iterdir())) == 1  # the orphan temporary, fully written
    warn = Warnings()
    assert rows(make(tmp_path, warn=warn)) == [("s", "cam", 1, b"first")]
    assert list((d / ".tmp").iterdir()) == []
    assert [e for e, _ in warn] == ["store_temporary_removed"]


def v1_frame(scene: str, sensor: str, seq: int, stored_at: float, payload: bytes) -> bytes:
    """A frame as version 1 of the store wrote it (written out here, independently of the module)."""
    s, n = scene.encode(), sensor.encode()
    head = struct.pack("<4sBHHQdQ", b"GSVW", 1, len(s), len(n), seq, stored_at, len(payload))
    body = head + s + n + payload
    return body + struct.pack("<I", zlib.crc32(body))


def test_a_version_1_store_loads_and_is_rewritten(tmp_path):
    d = tmp_path / "views"
    d.mkdir()
    for seq, t in ((3, 10.0), (5, 20.0)):  # two views of one sensor: the newer one is kept
        (d / f"s~cam~{seq:020d}.view").write_bytes(v1_frame("s", "cam", seq, 1e6 + t, b"v%d" % seq))
    (d / f"t~cam~{1:020d}.view").write_bytes(v1_frame("t", "cam", 1, 1e6 + 15, b"t1"))
    (d / ".tmp-abc123").write_bytes(b"half a frame")  # a version-1 temporary
    got = list(make(tmp_path, Clock(1e6 + 30)).load())
    assert [(v.scene, v.seq, v.payload, v.session, v.stamp) for v in got] == [
        ("t", 1, b"t1", "", 1e6 + 15), ("s", 5, b"v5", "", 1e6 + 20)]
    assert entries(tmp_path) == ["s~cam.view", "t~cam.view"]
    assert not (d / ".tmp-abc123").exists()
    assert list(make(tmp_path, Clock(1e6 + 30)).load()) == got  # the same views from the new files


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"max_age_s": 0}, "max_age_s"),
        ({"max_age_s": float("nan")}, "max_age_s"),
        ({"max_age_s": "1"}, "max_age_s"),
        ({"max_per_scene": 0}, "max_per_scene"),
        ({"max_per_scene": 2.5}, "max_per_scene"),
        ({"max_scenes": 0}, "max_scenes"),
        ({"max_views": True}, "max_views"),
        ({"max_bytes": 0}, "max_bytes"),
    ],
)
def test_constructor_names_the_bad_bound(tmp_path, kwargs, field):
    args = {"max_age_s": 10.0, "max_per_scene": 3} | kwargs
    with pytest.raises((ValueError, TypeError), match=field):
        ViewStore(tmp_path, **args)


@pytest.mark.parametrize(
    ("args", "kwargs", "field"),
    [
        (("../x", "c", 1, b""), {}, "scene"),
        (("", "c", 1, b""), {}, "scene"),
        (("s~t", "c", 1, b""), {}, "scene"),
        (("s", "a/b", 1, b""), {}, "sensor"),
        (("s", "c" * 129, 1, b""), {}, "sensor"),
        (("s", "c", -1, b""), {}, "seq"),
        (("s", "c", 2**64, b""), {}, "seq"),
        (("s", "c", True, b""), {}, "seq"),
        (("s", "c", 1, "text"), {}, "payload"),
        (("s", "c", 1, b""), {"session": "x" * 129}, "session"),
        (("s", "c", 1, b""), {"stamp": float("inf")}, "stamp"),
    ],
)
def test_put_names_the_bad_argument_and_writes_nothing(tmp_path, args, kwargs, field):
    store = make(tmp_path)
    with pytest.raises((ValueError, TypeError), match=field):
        store.put(*args, **kwargs)
    assert entries(tmp_path) == [] and list((tmp_path / "views" / ".tmp").iterdir()) == []


names = st.from_regex(r"[A-Za-z0-9_.-]{1,20}", fullmatch=True)


@settings(max_examples=200, deadline=None)
@given(scene=names, sensor=names, seq=st.integers(0, 2**64 - 1), payload=st.binary(max_size=300),
       session=st.from_regex(r"[0-9a-f]{0,16}", fullmatch=True),
       stamp=st.floats(allow_nan=False, allow_infinity=False), cut=st.integers(0, 400),
       bit=st.integers(0, 8 * 400))
def test_frame_round_trips_and_every_truncation_or_bit_flip_is_detected(scene, sensor, seq, payload, session,
                                                                         stamp, cut, bit):
    frame = encode_frame(scene, sensor, seq, 12.5, payload, session=session, stamp=stamp)
    assert decode_frame(frame) == StoredView(scene, sensor, session, seq, stamp, 12.5, payload)
    if cut < len(frame):
        with pytest.raises(ValueError):
            decode_frame(frame[:cut])
    if bit < 8 * len(frame):
        damaged = bytearray(frame)
        damaged[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(ValueError):
            decode_frame(bytes(damaged))


def test_longest_names_fit_in_a_file_name_and_stay_apart(tmp_path):
    clock = Clock()
    store = make(tmp_path, clock)
    long_pairs = [("s" * 128, "c" * 128), ("s" * 128, "c" * 127 + "d")]
    for i, (scene, sensor) in enumerate(long_pairs):
        store.put(scene, sensor, 2**64 - 1 - i, b"x%d" % i)
        clock.t += 1
    names = entries(tmp_path)
    assert len(names) == 2 and max(map(len, names)) <= 255
    assert rows(make(tmp_path, clock)) == [(s, n, 2**64 - 1 - i, b"x%d" % i)
                                           for i, (s, n) in enumerate(long_pairs)]


def test_a_service_quarantines_a_stored_view_it_refuses_and_reloads_a_scene_named_like_a_temporary(tmp_path):
    """Through a real service (in-process, loopback): a checksum-valid frame with a payload that is no view
    is moved into quarantine/ with JSON warnings at start-up, not left in place; a scene named ``.tmp-x``
    is reloaded with its capture stamp, not deleted as an interrupted write (issue 13, item 8)."""
    from conftest import start_service

    from client import GraspClient
    from graspsearch.bench.hostile import tiny_view

    directory = tmp_path / "views"
    stamp = 1.7e9 + 0.25  # capture stamps are kept to the bit
    seed = ViewStore(directory, max_age_s=1e12, max_per_scene=3)
    seed.put(".tmp-x", "cam", 4, tiny_view("cam", 4, session="s1", stamp=stamp), session="s1", stamp=stamp)
    seed.put("junk", "cam", 1, b"a checksum-valid frame, but no view message")
    rs = start_service(prefix="test/storeq", store=str(directory), store_max_age_s=1e12, view_max_age_s=1e12)
    try:
        lines = rs.log_lines()
        (skipped,) = [r for r in lines if r["event"] == "stored_view_skipped"]
        (moved,) = [r for r in lines if r["event"] == "store_quarantined"]
        assert (skipped["scene"], moved["scene"], moved["sensor"]) == ("junk", "junk", "cam")
        assert moved["level"] == "warning" and moved["reason"] == skipped["error"]  # the decoder's words
        assert sorted(p.name for p in (directory / "quarantine").iterdir()) == ["junk~cam.view"]
        assert entries(tmp_path) == [".tmp-x~cam.view"]
        with GraspClient(endpoints=[rs.endpoint], prefix="test/storeq") as c:
            c.instances(wait_s=5)
            (view,) = c.scene_status(".tmp-x").views
            assert (view.sensor, view.seq, view.stamp) == ("cam", 4, stamp)
    finally:
        rs.svc.stop()
