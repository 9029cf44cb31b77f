"""The durable view store: round trip, atomicity, bounds, and corrupt entries skipped with a log line."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import textwrap

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.store import ViewStore, decode_frame, encode_frame


class Clock:
    """A wall clock the test moves by hand, seconds."""

    def __init__(self, t: float = 1_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def make(tmp_path, clock=None, max_age_s=3600.0, max_per_scene=10):
    return ViewStore(tmp_path / "views", max_age_s=max_age_s, max_per_scene=max_per_scene,
                     clock=clock or Clock())


def test_round_trip_survives_a_new_instance(tmp_path):
    clock = Clock()
    store = make(tmp_path, clock)
    written = []
    for i, (scene, sensor) in enumerate([("heap-1", "cam_a"), ("heap-1", "cam.b"), ("Heap_2", "cam_a")]):
        payload = os.urandom(1000 + i) + b"\x00" * i
        store.put(scene, sensor, 7 + i, payload)
        written.append((scene, sensor, 7 + i, payload))
        clock.t += 1.0
    again = make(tmp_path, clock)
    assert again.load() == written  # oldest stored first, payloads byte-exact
    assert len(again) == 3


def test_same_key_is_replaced_not_duplicated(tmp_path):
    store = make(tmp_path)
    store.put("s", "c", 1, b"old")
    store.put("s", "c", 1, b"new")
    assert store.load() == [("s", "c", 1, b"new")]
    assert sorted(p.name for p in (tmp_path / "views").iterdir()) == ["s~c~00000000000000000001.view"]


def test_count_bound_per_scene_drops_the_oldest(tmp_path):
    clock = Clock()
    store = make(tmp_path, clock, max_per_scene=3)
    for seq in range(6):
        store.put("a", "cam", seq, b"a%d" % seq)
        store.put("b", "cam", seq, b"b%d" % seq)
        clock.t += 1.0
    got = store.load()
    assert [(s, q) for s, _, q, _ in got] == [("a", 3), ("b", 3), ("a", 4), ("b", 4), ("a", 5), ("b", 5)]
    assert len(list((tmp_path / "views").glob("*.view"))) == 6  # evicted files are gone from disk


def test_age_bound_on_put_and_on_load(tmp_path):
    clock = Clock()
    store = make(tmp_path, clock, max_age_s=10.0)
    store.put("a", "cam", 1, b"1")
    clock.t += 6.0
    store.put("a", "cam", 2, b"2")
    store.put("b", "cam", 1, b"b")
    clock.t += 5.0  # view a/1 is now 11 s old
    store.put("a", "cam", 3, b"3")
    assert not (tmp_path / "views" / "a~cam~00000000000000000001.view").exists()
    clock.t += 5.5  # a/2 and b/1 are 11.5 s old, a/3 5.5 s
    reopened = make(tmp_path, clock, max_age_s=10.0)
    assert reopened.load() == [("a", "cam", 3, b"3")]
    assert sorted(p.name for p in (tmp_path / "views").iterdir()) == ["a~cam~00000000000000000003.view"]


def test_corrupt_and_truncated_entries_are_skipped_with_a_log_line(tmp_path, caplog):
    clock = Clock()
    store = make(tmp_path, clock)
    for seq in range(4):
        store.put("s", "cam", seq, bytes(range(256)) * 4)
        clock.t += 1
    d = tmp_path / "views"
    flipped = d / "s~cam~00000000000000000001.view"
    data = bytearray(flipped.read_bytes())
    data[600] ^= 0x01  # one bit in the payload
    flipped.write_bytes(bytes(data))
    truncated = d / "s~cam~00000000000000000002.view"
    truncated.write_bytes(truncated.read_bytes()[:-3])
    renamed = d / "s~cam~00000000000000000003.view"
    renamed.rename(d / "s~cam~00000000000000000009.view")  # contents of seq 3 under the name of seq 9
    (d / "s~cam~00000000000000000004.view").write_bytes(b"")  # empty file
    with caplog.at_level(logging.WARNING, logger="service.store"):
        got = make(tmp_path, clock).load()
    assert [q for _, _, q, _ in got] == [0]
    messages = [r.getMessage() for r in caplog.records]
    assert any("00001.view" in m and "checksum mismatch" in m for m in messages)
    assert any("00002.view" in m and "truncated" in m for m in messages)
    assert any("00009.view" in m and "not of this file" in m for m in messages)
    assert any("00004.view" in m and "truncated" in m for m in messages)
    assert len(list(d.glob("*.corrupt"))) == 4
    assert make(tmp_path, clock).load() == got  # moved aside: not reported again


def test_interrupted_write_leaves_the_old_view_and_its_temporary_is_removed(tmp_path):
    """A writer killed between writing the temporary and the rename leaves the previous view intact."""
    d = tmp_path / "views"
    store = make(tmp_path)
    store.put("s", "cam", 1, b"first")
    script = textwrap.dedent(f"""
        import os, signal
        from service import store as m
        real_replace = os.replace
        def die(src, dst):
            os.kill(os.getpid(), signal.SIGKILL)
        m.os.replace = die
        s = m.ViewStore({str(d)!r}, max_age_s=1e9, max_per_scene=10)
        s.put("s", "cam", 1, b"second" * 1000)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=60)
    assert proc.returncode == -9, proc.stderr.decode()
    assert len(list(d.glob(".tmp-*"))) == 1  # the orphan temporary, fully written
    assert make(tmp_path).load() == [("s", "cam", 1, b"first")]
    assert list(d.glob(".tmp-*")) == []


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"max_age_s": 0}, "max_age_s"),
        ({"max_age_s": float("nan")}, "max_age_s"),
        ({"max_age_s": "1"}, "max_age_s"),
        ({"max_per_scene": 0}, "max_per_scene"),
        ({"max_per_scene": 2.5}, "max_per_scene"),
    ],
)
def test_constructor_names_the_bad_bound(tmp_path, kwargs, field):
    args = {"max_age_s": 10.0, "max_per_scene": 3} | kwargs
    with pytest.raises((ValueError, TypeError), match=field):
        ViewStore(tmp_path, **args)


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (("../x", "c", 1, b""), "scene"),
        (("", "c", 1, b""), "scene"),
        (("s~t", "c", 1, b""), "scene"),
        (("s", "a/b", 1, b""), "sensor"),
        (("s", "c" * 129, 1, b""), "sensor"),
        (("s", "c", -1, b""), "seq"),
        (("s", "c", 2**64, b""), "seq"),
        (("s", "c", True, b""), "seq"),
        (("s", "c", 1, "text"), "payload"),
    ],
)
def test_put_names_the_bad_argument_and_writes_nothing(tmp_path, args, field):
    store = make(tmp_path)
    with pytest.raises((ValueError, TypeError), match=field):
        store.put(*args)
    assert list((tmp_path / "views").iterdir()) == []


names = st.from_regex(r"[A-Za-z0-9_.-]{1,20}", fullmatch=True)


@settings(max_examples=200, deadline=None)
@given(scene=names, sensor=names, seq=st.integers(0, 2**64 - 1), payload=st.binary(max_size=300),
       cut=st.integers(0, 400), bit=st.integers(0, 8 * 400))
def test_frame_round_trips_and_every_truncation_or_bit_flip_is_detected(scene, sensor, seq, payload, cut,
                                                                         bit):
    frame = encode_frame(scene, sensor, seq, 12.5, payload)
    assert decode_frame(frame) == (scene, sensor, seq, 12.5, payload)
    if cut < len(frame):
        with pytest.raises(ValueError):
            decode_frame(frame[:cut])
    if bit < 8 * len(frame):
        damaged = bytearray(frame)
        damaged[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(ValueError):
            decode_frame(bytes(damaged))


def test_longest_names_fit_in_a_file_name(tmp_path):
    scene, sensor = "s" * 128, "c" * 128
    clock = Clock()
    store = make(tmp_path, clock)
    store.put(scene, sensor, 2**64 - 1, b"x")
    clock.t += 1
    store.put(scene, sensor, 5, b"y")
    (name_a, name_b) = sorted(p.name for p in (tmp_path / "views").iterdir())
    assert max(len(name_a), len(name_b)) <= 255
    assert make(tmp_path, clock).load() == [(scene, sensor, 2**64 - 1, b"x"), (scene, sensor, 5, b"y")]
