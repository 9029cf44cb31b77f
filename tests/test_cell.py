"""A robot cell of real processes on loopback: a router, two service instances, sensors and a controller.

``graspsearch router`` listens on a free 127.0.0.1 port (scouting off); instance "cell-a" runs
``graspsearch serve --mode client --connect ...``, instance "cell-b" ``graspsearch serve --zenoh-config FILE``
alone (client mode from the file); ``graspsearch sensors`` publishes (and records) the simulated views;
``graspsearch publish`` publishes the recorded files; the controller is a ``GraspClient``.
The last test that uses the cell kills an instance with SIGKILL: keep it after the others.
"""

from __future__ import annotations

import json
import re
import subprocess
import threading
import time
from collections import Counter

import numpy as np
import pytest

from client.errors import NoServiceError
from graspsearch.bench.cell import Cell, command_argv, wait_views
from graspsearch.io import read_camera, read_depth

PREFIX = "test/cellrun"
SEED = 3  # the heap of the simulated sensors


def finish(proc: subprocess.Popen, timeout_s: float = 120.0) -> tuple[str, str]:
    """``proc``'s stdout and stderr once it exits (killed after ``timeout_s``, also on any failure)."""
    try:
        return proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def views_or_why(c: Cell, controller, scene: str, seqs: list[int], sensor_out: tuple[str, str]) -> None:
    """Wait until both instances hold ``seqs`` of ``scene``; else fail with everything that tells why: the
    sensors' output (a refusal is printed there) and what each instance logged of the scene."""
    try:
        wait_views(controller, scene, ["cell-a", "cell-b"], seqs)
    except TimeoutError as e:
        logged = {}
        for name, inst in c.instances.items():
            logged[name] = [ev for ev in inst.events() if scene in json.dumps(ev)][-20:]
        out, err = sensor_out
        why = f"sensors stdout:\n{out}\nsensors stderr:\n{err}\nthe instances' last log lines of it: {logged}"
        pytest.fail(f"{e}\n{why}")


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """The running cell, its controller, and the sensors' published and recorded views."""
    d = tmp_path_factory.mktemp("cell")
    with Cell(PREFIX, workers=1) as c:
        zfile = c.client_zenoh_file(str(d / "service-b.json5"))
        a, b = c.start("cell-a"), c.start("cell-b", zenoh_file=zfile)
        a.wait_serving(180)
        b.wait_serving(180)
        controller = c.client()
        try:
            sensors = {}  # the same heap recorded exactly (npy) and millimetre-quantised (png)
            procs = {
                fmt: c.command("sensors", "--scene", f"cell-{fmt}", "--seed", str(SEED),
                               "--record", str(d / fmt), "--record-format", fmt)
                for fmt in ("npy", "png")
            }
            outs = {fmt: finish(p) for fmt, p in procs.items()}  # every child ends before any assert
            for fmt, (out, err) in outs.items():
                assert procs[fmt].returncode == 0, err
                seqs = [int(s) for s in re.findall(r" seq (\d+) ", out)]
                assert len(seqs) == 3, out
                sensors[fmt] = (seqs, d / fmt)
            for fmt, (seqs, _) in sensors.items():
                views_or_why(c, controller, f"cell-{fmt}", seqs, outs[fmt])
            yield c, controller, sensors
        finally:
            controller.close()


def test_instances_connect_as_clients_of_the_router_and_the_file_alone_sets_the_mode(cell):
    c, controller, _ = cell
    assert controller.instances(wait_s=5.0) == ["cell-a", "cell-b"]
    for name in ("cell-a", "cell-b"):
        (serving,) = c.instances[name].events("serving")
        assert serving["mode"] == "client", name  # cell-b was given no --mode: the file's is used
        assert serving["listen"] == [], name  # a client listens nowhere (two on a host would clash)
        assert serving["prefix"] == PREFIX


def test_every_instance_receives_every_view(cell):
    _, controller, sensors = cell
    for fmt, (seqs, _) in sensors.items():
        got = wait_views(controller, f"cell-{fmt}", ["cell-a", "cell-b"], seqs)
        for name, st in got.items():
            assert st.instance == name
            assert st.revision == 3  # three accepted views, nothing refused or duplicated
            assert [v.sensor for v in st.views] == sorted(v.sensor for v in st.views)
            assert all(v.shape == got["cell-a"].views[0].shape for v in st.views)


def test_plans_are_spread_over_both_instances_and_agree(cell):
    _, controller, sensors = cell
    wait_views(controller, "cell-npy", ["cell-a", "cell-b"], sensors["npy"][0])
    replies = [controller.plan("cell-npy", k=2, seed=s, deadline_s=60) for s in (10, 10, 11, 11)]
    assert Counter(r.instance for r in replies) == {"cell-a": 2, "cell-b": 2}
    for first, second in (replies[:2], replies[2:]):  # the same request, answered by each instance
        assert {first.instance, second.instance} == {"cell-a", "cell-b"}
        assert first.status == second.status == "ok" and not second.cached
        assert len(first.grasps) == len(second.grasps) >= 1
        for g, h in zip(first.grasps, second.grasps, strict=True):
            np.testing.assert_array_equal(g.contacts, h.contacts)
            assert g.quality == h.quality
        assert sorted(first.views) == sorted(second.views)
    for name in ("cell-a", "cell-b"):
        plans = [e for e in cell[0].instances[name].events("plan") if e["scene"] == "cell-npy"]
        assert len(plans) >= 2, name


def test_recorded_views_published_again_give_the_same_plan(cell):
    c, controller, sensors = cell
    seqs, npy_dir = sensors["npy"]
    pairs = sorted((p, p.with_suffix(".json")) for p in npy_dir.glob("*.npy"))
    assert len(pairs) == 3 and all(cam.exists() for _, cam in pairs)
    assert sorted(read_camera(cam).seq for _, cam in pairs) == sorted(seqs)
    procs = [
        c.command("publish", "--scene", "cell-rec", "--depth", str(depth), "--camera", str(cam))
        for depth, cam in pairs
    ]
    outs = [finish(p) for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], [err for _, err in outs]
    wait_views(controller, "cell-rec", ["cell-a", "cell-b"], seqs)
    live = controller.plan("cell-npy", k=2, seed=20, deadline_s=60)
    replay = controller.plan("cell-rec", k=2, seed=20, deadline_s=60)
    assert live.status == replay.status == "ok"
    assert sorted(live.views) == sorted(replay.views)  # the same sensors with the same seqs
    assert len(live.grasps) == len(replay.grasps) >= 1
    for g, h in zip(live.grasps, replay.grasps, strict=True):
        np.testing.assert_array_equal(g.contacts, h.contacts)
        np.testing.assert_array_equal(g.pose, h.pose)
        assert g.quality == h.quality


def test_png_recording_is_the_exact_recording_quantised_to_millimetres(cell):
    _, _, sensors = cell
    npy = {read_camera(p.with_suffix(".json")).sensor_id: p for p in sensors["npy"][1].glob("*.npy")}
    png = {read_camera(p.with_suffix(".json")).sensor_id: p for p in sensors["png"][1].glob("*.png")}
    assert sorted(npy) == sorted(png) and len(npy) == 3
    for sensor in npy:
        exact, quant = read_depth(npy[sensor]), read_depth(png[sensor])
        ce, cq = read_camera(npy[sensor].with_suffix(".json")), read_camera(png[sensor].with_suffix(".json"))
        for name in ("width", "height", "fx", "fy", "cx", "cy", "noise"):
            assert getattr(ce, name) == getattr(cq, name), name
        np.testing.assert_array_equal(ce.world_M_sensor, cq.world_M_sensor)
        assert cq.depth_scale == 0.001
        hit = exact > 0
        assert hit.mean() > 0.5
        np.testing.assert_array_equal(quant > 0, hit)
        assert np.abs(quant[hit] - exact[hit]).max() <= 0.0005 + 1e-6


def test_kill_9_of_one_instance_mid_query_loses_no_query(cell):
    c, controller, sensors = cell
    wait_views(controller, "cell-npy", ["cell-a", "cell-b"], sensors["npy"][0])
    deadline_s = 60.0
    results: dict[int, object] = {}
    elapsed: dict[int, float] = {}

    def ask(seed: int) -> None:
        t0 = time.monotonic()
        try:
            results[seed] = controller.plan("cell-npy", k=2, seed=seed, deadline_s=deadline_s)
        except Exception as e:  # recorded and asserted on below
            results[seed] = e
        elapsed[seed] = time.monotonic() - t0

    seeds = list(range(100, 106))
    threads = [threading.Thread(target=ask, args=(s,), daemon=True) for s in seeds]
    for t in threads:
        t.start()
    time.sleep(0.3)  # the six queries are spread over both instances; cell-a's worker runs one at a time
    t_kill = c.instances["cell-a"].kill()
    for t in threads:
        t.join(deadline_s + 10)
    assert not any(t.is_alive() for t in threads)
    bad = {s: r for s, r in results.items() if isinstance(r, Exception)}
    assert not bad and sorted(results) == seeds
    assert all(r.status == "ok" and len(r.grasps) >= 1 for r in results.values())
    assert max(elapsed.values()) < deadline_s
    moved = [(t, inst) for t, inst, why in controller.failovers if why == "no_reply" and t >= t_kill]
    assert moved and {inst for _, inst in moved} == {"cell-a"}  # queries in flight on cell-a failed over
    after = [r for r in results.values() if r.instance == "cell-a"]
    assert len(after) <= 6 - len(moved)  # each moved query was answered by cell-b
    end = time.monotonic() + 5
    while controller.instances() != ["cell-b"] and time.monotonic() < end:
        time.sleep(0.01)
    assert controller.instances() == ["cell-b"]
    again = controller.plan("cell-npy", k=2, seed=200, deadline_s=deadline_s)
    assert again.instance == "cell-b" and again.status == "ok"
    with pytest.raises(NoServiceError):
        controller.scene_status("cell-npy", instance="cell-a", timeout_s=1.0)
    # its orphaned workers leave on their own, so the resource tracker unlinks its shared memory
    assert c.instances["cell-a"].wait_group_gone(10.0)


def test_sensors_refuse_a_record_directory_they_cannot_write_before_publishing(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    p = subprocess.run(
        command_argv("sensors", "--scene", "x", "--connect", "tcp/127.0.0.1:1",
                     "--record", str(blocker / "views")),
        capture_output=True, text=True, timeout=120,
    )
    assert p.returncode == 2
    assert "graspsearch sensors:" in p.stderr and str(blocker) in p.stderr and "Traceback" not in p.stderr
    assert "published" not in p.stdout
