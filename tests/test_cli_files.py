"""The file commands end to end: grasp on a box file, plan-files on recorded views, render a saved plan."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from client.planfile import load_plan
from graspsearch import io
from graspsearch.bench.cell import free_port
from graspsearch.cli import main
from graspsearch.result import REJECT_REASONS

HALF = np.array([0.03, 0.025, 0.035])


@pytest.fixture(scope="module")
def box_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("parts") / "box.stl"
    b = trimesh.creation.box(2 * HALF)
    b.apply_translation([0.0, 0.0, 0.2])
    b.export(p)
    return p


def test_grasp_json_on_a_box_file_grasps_opposite_faces(box_file, tmp_path, capsys):
    out, png = tmp_path / "plan.msgpack", tmp_path / "p.png"
    code = main(["grasp", str(box_file), "--json", "--k", "2", "--out", str(out), "--png", str(png)])
    d = json.loads(capsys.readouterr().out)
    assert code == 0 and d["status"] == "ok"
    assert {"status", "grasps", "vertices", "timings_ms"} <= set(d)
    assert d["vertices"] >= 250 and d["resampled"] is True
    assert 1 <= len(d["grasps"]) <= 2
    centre = np.array([0.0, 0.0, HALF[2]])  # rests on z = 0
    for g in d["grasps"]:
        assert {"quality", "contacts", "pose", "width"} <= set(g)
        c = np.asarray(g["contacts"]) - centre
        on_face = np.abs(np.abs(c) - HALF) < 1e-6  # (2, 3): which face each contact lies on
        axis = np.flatnonzero(on_face[0] & on_face[1])
        assert axis.size >= 1  # both on faces normal to the same axis ...
        a = axis[0]
        assert np.sign(c[0, a]) == -np.sign(c[1, a])  # ... on opposite sides
        n = np.asarray(g["normals"])
        assert n[0] @ n[1] < -0.99
        assert g["width"] >= 2 * HALF[a]
        pose = np.asarray(g["pose"])
        np.testing.assert_allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3), atol=1e-9)
        assert abs(abs(pose[:3, 1] @ np.eye(3)[a]) - 1) < 1e-6  # closing axis along the face normal
    saved = load_plan(out)
    assert saved.status == "ok" and len(saved.scene_mesh.vertices) == d["vertices"]
    np.testing.assert_allclose(saved.grasps[0].contacts, d["grasps"][0]["contacts"])
    assert io.read_png(png).shape == (720, 960, 3)
    small = ["--width", "200", "--height", "150"]
    assert main(["render", str(out), "--png", str(tmp_path / "r.png"), *small]) == 0
    assert io.read_png(tmp_path / "r.png").shape == (150, 200, 3)


def test_grasp_on_a_broken_file_is_one_clear_line(tmp_path, capsys):
    (tmp_path / "bad.ply").write_bytes(b"\x00garbage")
    assert main(["grasp", str(tmp_path / "bad.ply")]) == 2
    err = capsys.readouterr().err
    assert "bad.ply: cannot read the mesh file" in err and "Traceback" not in err
    assert main(["render", str(tmp_path / "none.json"), "--png", str(tmp_path / "x.png")]) == 2
    assert "plan file not found" in capsys.readouterr().err


def test_plan_files_runs_the_pipeline_on_recorded_views(tmp_path, capsys):
    from graspsearch.heap import make_heap
    from graspsearch.sensors import simulate_views

    rng = np.random.default_rng(11)
    heap = make_heap(3, rng)
    argv = ["plan-files", "--json", "--out", str(tmp_path / "plan.json"), "--no-arm"]
    for i, (view, _) in enumerate(simulate_views(heap, rng)):
        fmt = "png" if i % 2 == 0 else "npy"  # both depth formats in one plan
        d, c = io.record_view(view, tmp_path, fmt=fmt)
        argv += ["--depth", str(d), "--camera", str(c)]
    code = main(argv)
    d = json.loads(capsys.readouterr().out)
    assert len(d["views"]) == 3 and d["status"] in ("ok", "not_graspable")
    assert code == (0 if d["status"] == "ok" else 1)
    assert len(d["objects"]) >= 1 and d["vertices"] > 1000
    saved = load_plan(tmp_path / "plan.json")
    mesh = saved.scene_mesh
    assert mesh is not None and len(mesh.labels) == len(mesh.vertices) == d["vertices"]
    assert saved.target in set(mesh.labels.tolist())  # the target is a segment of the saved scene
    assert main(["render", str(tmp_path / "plan.json"), "--png", str(tmp_path / "s.png")]) == 0
    # a wrong file among the views is named, with exit code 2
    bad = argv[:]
    bad[bad.index("--depth") + 1] = str(tmp_path / "missing.png")
    assert main(bad) == 2
    assert "missing.png" in capsys.readouterr().err


def test_plan_files_argument_errors(tmp_path, capsys):
    assert main(["plan-files", "--depth", "a.png", "--depth", "b.png", "--camera", "a.json"]) == 2
    assert "one --camera per --depth" in capsys.readouterr().err
    four = sum((["--depth", f"{i}.png", "--camera", f"{i}.json"] for i in range(4)), [])
    assert main(["plan-files", *four]) == 2
    assert "at most three views" in capsys.readouterr().err


def test_publish_sends_the_file_view_over_zenoh(tmp_path, capsys):
    import time

    import zenoh

    from client import keys, zenoh_config
    from client.protocol import ViewMsg, decode
    from graspsearch.rangeview import RangeView

    port = free_port()
    depth = np.full((48, 64), 0.8, np.float32)
    depth[:4] = 0.0
    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.2, 0.9]
    view = RangeView.create(depth, 60.0, 60.0, 31.5, 23.5, pose, "left", seq=3, stamp=1.0e9)  # 2001
    d, c = io.write_view(view, tmp_path / "d.png", tmp_path / "c.json")
    got = []
    t_start = time.time()
    with zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"])) as session:
        key = keys.view_key(keys.DEFAULT_PREFIX, "bench", "right")
        sub = session.declare_subscriber(key, lambda smp: got.append(smp.payload.to_bytes()))
        argv = ["publish", "--scene", "bench", "--depth", str(d), "--camera", str(c), "--sensor", "right"]
        assert main([*argv, "--connect", f"tcp/127.0.0.1:{port}", "--wait", "0"]) == 0
        # the same through a zenoh config file alone, and with --connect repeated (a dead endpoint first)
        zfile = tmp_path / "sensor.json5"
        zfile.write_text(
            json.dumps(
                {
                    "mode": "client",
                    "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                    "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
                }
            )
        )
        assert main([*argv, "--zenoh-config", str(zfile), "--wait", "0"]) == 0
        dead = f"tcp/127.0.0.1:{free_port()}"
        assert main([*argv, "--connect", dead, "--connect", f"tcp/127.0.0.1:{port}", "--wait", "0"]) == 0
        # the file's own capture stamp only when asked for
        assert main([*argv, "--connect", f"tcp/127.0.0.1:{port}", "--wait", "0", "--stamp", "file"]) == 0
        deadline = time.monotonic() + 5.0
        while len(got) < 4 and time.monotonic() < deadline:
            time.sleep(0.02)
        sub.undeclare()
    assert capsys.readouterr().out.count("published") == 4
    assert len(got) == 4
    stamps = []
    for payload in got:  # the same view each time (each publisher has its own session id)
        msg = decode(payload, expect=ViewMsg)
        assert msg.sensor_id == "right" and msg.seq == 3
        stamps.append(msg.stamp)
        np.testing.assert_array_equal(msg.depth, view.depth)
        np.testing.assert_array_equal(msg.world_M_sensor, pose)
    # by default a recording is sent as captured now (the service expires views by their capture stamp)
    assert sorted(stamps)[0] == 1.0e9 and all(t_start <= t <= time.time() for t in sorted(stamps)[1:])
    # a bad camera file is refused before anything is sent
    (tmp_path / "bad.json").write_text("{}")
    bad = ["publish", "--scene", "bench", "--depth", str(d), "--camera", str(tmp_path / "bad.json")]
    assert main(bad) == 2
    assert "missing keys" in capsys.readouterr().err


def test_grasp_with_a_small_gripper_says_why_not(box_file, tmp_path, capsys):
    (tmp_path / "g.json").write_text(json.dumps({"max_opening": 0.045}))  # 35 mm of contacts: box is 50+
    code = main(["grasp", str(box_file), "--json", "--gripper", str(tmp_path / "g.json"), "--no-arm"])
    d = json.loads(capsys.readouterr().out)
    assert code == 1 and d["status"] == "not_graspable" and d["grasps"] == []
    assert d["reason"] and set(d["rejected"]) == set(REJECT_REASONS)
    assert main(["grasp", str(box_file), "--gripper", str(tmp_path / "g.json"), "--no-arm"]) == 1
    assert "not graspable:" in capsys.readouterr().out
    (tmp_path / "bad.json").write_text(json.dumps({"fingers": 3}))
    assert main(["grasp", str(box_file), "--gripper", str(tmp_path / "bad.json")]) == 2
    assert "unknown gripper field" in capsys.readouterr().err


def test_version_license_and_type_markers_are_shipped():
    import subprocess
    import sys
    from importlib.metadata import metadata, version
    from pathlib import Path

    out = subprocess.run(
        [sys.executable, "-m", "graspsearch.cli", "--version"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0 and out.stdout.strip() == f"graspsearch {version('graspsearch')}"
    md = metadata("graspsearch")
    assert md["License-Expression"] == "MIT"
    root = Path(__file__).resolve().parents[1]
    assert (root / "LICENSE").read_text().startswith("MIT License")
    for package in ("graspsearch", "client", "service"):
        assert (root / package / "py.typed").is_file()


def test_grasp_loads_only_what_it_plans_with(box_file):
    """`graspsearch grasp` on an STL: no Open3D, trimesh, zenoh, graph algorithms or benchmarks (each
    tens of milliseconds of every run's start), the numerics, collision and arm it plans with, and
    OpenBLAS asked for one thread before numpy loads."""
    import os
    import subprocess
    import sys

    heavy = ("open3d", "trimesh", "zenoh", "tqdm", "matplotlib", "scipy.sparse.csgraph")
    heavy += ("scipy.sparse.linalg",)
    heavy += ("graspsearch.bench", "graspsearch.segment", "graspsearch.merge")
    used = ("numpy", "scipy.sparse", "scipy.spatial", "fcl", "pinocchio")
    code = (
        "import contextlib, io, sys\nfrom graspsearch.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    code = main(['grasp', {str(box_file)!r}, '--json'])\n"
        f"print(code, sorted(m for m in sys.modules if m.startswith({heavy!r})))\n"
        f"print(sorted(m for m in {used!r} if m in sys.modules))\n"
        "import os\nprint(os.environ.get('OPENBLAS_NUM_THREADS'))"
    )
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 0, p.stderr
    assert p.stdout.splitlines()[-3:] == ["0 []", str(sorted(used)), "1"]


def test_grasp_and_plan_files_take_planner_settings_from_a_file(box_file, tmp_path, capsys, monkeypatch):
    import graspsearch.pipeline as pipeline
    from graspsearch.segment import SegmentParams

    built = []

    class Recording(pipeline.Planner):
        def __init__(self, *args, **kwargs):
            built.append(kwargs)
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(pipeline, "Planner", Recording)
    settings = tmp_path / "small.toml"
    settings.write_text("[planner]\nsegment = { min_object_vertices = 60 }\n")  # a service config's table
    assert main(["grasp", str(box_file), "--no-arm", "--planner", str(settings)]) == 0
    assert built[-1]["segment"] == SegmentParams(min_object_vertices=60)
    capsys.readouterr()
    bad = tmp_path / "bad.toml"
    bad.write_text("quality = { max_opening = 0.02 }\n")
    assert main(["grasp", str(box_file), "--planner", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: planner.quality.max_opening is set by the planner from the gripper" in err
    depth, camera = tmp_path / "none.npy", tmp_path / "none.json"
    code = main(["plan-files", "--depth", str(depth), "--camera", str(camera), "--planner", str(bad)])
    assert code == 2 and "bad.toml: planner.quality" in capsys.readouterr().err  # before reading views
