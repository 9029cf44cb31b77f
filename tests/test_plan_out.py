"""`--out FILE` on the commands that print a plan from the service (`plan`, `demo`), and render of it."""

from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from client import GraspClient, UnknownSceneError, ViewPublisher
from client.planfile import load_plan
from client.protocol import as_json, from_json
from client.rotations import matrix_from_quaternion
from graspsearch import io
from graspsearch.cli import main
from graspsearch.gripper import load_gripper
from graspsearch.render import RenderParams, _project, label_colours, look_at

PREFIX = "test/cell"
#: the outline colours of grasps by rank (best first), as the renderer draws them
RANK_COLOURS = np.array([[215, 25, 40], [25, 90, 200], [60, 140, 230], [110, 170, 240], [150, 195, 245]])


def _publish_and_wait(endpoint: str, scene: str, views) -> None:
    with ViewPublisher(scene, endpoints=[endpoint], prefix=PREFIX) as pub:
        for v in views:
            pub.publish(v, seq=time.time_ns() // 1000)
        time.sleep(0.1)  # let the session deliver before it closes
    with GraspClient(endpoints=[endpoint], prefix=PREFIX) as c:
        end = time.monotonic() + 10
        while time.monotonic() < end:
            try:
                if c.scene_status(scene).revision >= len(views):
                    return
            except UnknownSceneError:
                pass
            time.sleep(0.05)
    raise AssertionError(f"scene {scene} never reached revision {len(views)}")


def _on_the_target(saved) -> None:
    """Every contact of the saved plan lies on its surface, on vertices labelled with the target's id."""
    v, lab = saved.scene_mesh.vertices, saved.scene_mesh.labels
    assert len(lab) == len(v) > 10000 and saved.scene_mesh.faces.max() < len(v)
    dist, idx = cKDTree(v).query(np.concatenate([g.contacts for g in saved.grasps]), k=8)
    assert dist[:, 0].max() < 0.003
    assert (lab[idx] == saved.target).mean() > 0.8


def _in_ros_terms(d: dict) -> None:
    """The JSON plan names its frame and stamp, and each grasp's pose as position and quaternion."""
    assert d["frame_id"] == "world" and time.time() - 600 < d["stamp"] <= time.time()
    for g in d["grasps"]:
        pose = np.asarray(g["pose"])
        assert g["position"] == pose[:3, 3].tolist() and g["quaternion_xyzw"][3] >= 0
        np.testing.assert_allclose(matrix_from_quaternion(g["quaternion_xyzw"]), pose[:3, :3], atol=1e-12)


def _shows_the_plan(img: np.ndarray, saved, prm: RenderParams) -> None:
    """The picture of a saved plan shows the target in its segment colour and each grasp's outline in its
    rank colour, the best grasp's where its gripper projects (the predicates of test_render)."""
    plan, v, lab = saved, saved.scene_mesh.vertices, saved.scene_mesh.labels
    shade = img / np.maximum(img.max(axis=2, keepdims=True), 1)
    hues = {o.id: label_colours(np.array([o.id]))[0] for o in plan.objects}
    seen = {i: int((np.linalg.norm(shade - h / h.max(), axis=2) < 0.05).sum()) for i, h in hues.items()}
    # in its colour where no outline covers it
    assert seen[plan.target] > 50, (plan.target, seen, plan.reason)
    # the selected object stands out: the others are muted, their own colour is (almost) nowhere
    assert all(n < 0.1 * seen[plan.target] for i, n in seen.items() if i != plan.target), seen
    legend = np.zeros(img.shape[:2], bool)
    legend[: 4 + 14 * len(plan.grasps), :100] = True  # one line per grasp, top left, at scale 2
    for r in range(len(plan.grasps)):
        mine = np.all(np.abs(img.astype(int) - RANK_COLOURS[r]) <= 2, axis=2) & ~legend
        assert mine.sum() > 30, f"grasp {r} has no outline"
    red = np.all(np.abs(img.astype(int) - RANK_COLOURS[0]) <= 2, axis=2) & ~legend
    grip = load_gripper(None)
    corners = np.stack([grip.box_corners(g.pose, g.width) for g in plan.grasps]).reshape(-1, 3)
    pts = np.concatenate([v[lab > 0], corners])  # what the renderer frames
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    k, world_M_camera = look_at((lo + hi) / 2, 0.5 * np.linalg.norm(hi - lo), prm)
    best = grip.box_corners(plan.grasps[0].pose, plan.grasps[0].width).reshape(-1, 3)
    uv, _ = _project(best, k, np.linalg.inv(world_M_camera))
    ys, xs = np.nonzero(red)
    pad = prm.line_px + 2  # the contact marks are one pixel wider than the outlines
    assert xs.min() >= uv[:, 0].min() - pad and xs.max() <= uv[:, 0].max() + pad
    assert ys.min() >= uv[:, 1].min() - pad and ys.max() <= uv[:, 1].max() + pad


def test_plan_out_saves_the_plan_with_its_scene_and_render_draws_it(
    service, heap_views, tmp_path, capsys, monkeypatch
):
    _publish_and_wait(service.endpoint, "plan-out", heap_views[1][1])
    out = tmp_path / "plan.msgpack"
    argv = ["plan", "--scene", "plan-out", "--connect", service.endpoint, "--prefix", PREFIX]
    assert main([*argv, "--json", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    d = json.loads(captured.out)
    assert d["scene_mesh"] is None and "sent no scene" not in captured.err  # the mesh goes to the file
    saved = plan = load_plan(out)
    assert plan.status == d["status"] == "ok" and plan.target == d["target"]
    _in_ros_terms(d)
    assert (plan.frame_id, plan.stamp) == (d["frame_id"], d["stamp"])
    assert len(plan.grasps) == len(d["grasps"]) >= 1 and len(plan.objects) == len(d["objects"])
    for g, gd in zip(plan.grasps, d["grasps"], strict=True):
        np.testing.assert_array_equal(g.contacts, gd["contacts"])
        np.testing.assert_array_equal(g.pose, gd["pose"])
        np.testing.assert_array_equal(g.joints, gd["joints"])
        assert g.quality == gd["quality"] and g.width == gd["width"] and g.features == gd["features"]
    assert plan.rejected == d["rejected"] and plan.timings_ms == d["timings_ms"]
    assert saved.scene == "plan-out" and saved.revision == d["revision"] == 3
    # what --json printed is the same reply, without its mesh and the file's metadata
    printed = as_json(from_json(d))
    assert printed == as_json(replace(saved, scene_mesh=None, meta={}))
    assert saved.meta == {"source": "plan"} and saved.instance == service.instance
    # the scene is the one the service planned on, and render draws the plan on it
    _on_the_target(saved)
    png = tmp_path / "p.png"
    assert main(["render", str(out), "--png", str(png), "--width", "640", "--height", "480"]) == 0
    img = io.read_png(png)
    assert img.shape == (480, 640, 3)
    _shows_the_plan(img, saved, RenderParams(width=640, height=480))
    # a service that sends no scene (protocol 1.0): the plan alone is saved, the command says so, and
    # render refuses the file with that reason
    plan_with = GraspClient.plan
    monkeypatch.setattr(GraspClient, "plan", lambda *a, **kw: replace(plan_with(*a, **kw), scene_mesh=None))
    old = tmp_path / "old.json"
    assert main([*argv, "--out", str(old)]) == 0
    assert "sent no scene" in capsys.readouterr().err
    assert load_plan(old).scene_mesh is None
    assert main(["render", str(old), "--png", str(tmp_path / "o.png")]) == 2
    assert "no surface" in capsys.readouterr().err
    # a file name that is neither .json nor .msgpack is refused before asking the service
    assert main([*argv, "--out", str(tmp_path / "plan.txt")]) == 2
    assert "--out must end in .json or .msgpack" in capsys.readouterr().err
    assert not (tmp_path / "plan.txt").exists()


def test_demo_out_saves_the_plan_with_its_scene_and_render_draws_it(tmp_path, capsys):
    out = tmp_path / "demo.json"
    assert main(["demo", "--json", "--no-png", "--out", str(out)]) == 0
    d = json.loads(capsys.readouterr().out)
    saved = plan = load_plan(out)
    assert plan.status == d["status"] == "ok" and plan.target == d["target"]
    _in_ros_terms(d)
    for g, gd in zip(plan.grasps, d["grasps"], strict=True):
        np.testing.assert_allclose(g.contacts, gd["contacts"], rtol=0, atol=1e-12)
    assert saved.meta["source"] == "demo" and saved.scene == "demo-heap"
    # the scene came from the service with the plan: the one it planned on
    _on_the_target(saved)
    assert saved.gripper is not None
    png = tmp_path / "r.png"
    assert main(["render", str(out), "--png", str(png), "--width", "640", "--height", "480"]) == 0
    _shows_the_plan(io.read_png(png), saved, RenderParams(width=640, height=480))
    assert main(["demo", "--out", str(tmp_path / "x.yaml")]) == 2
    assert "--out must end in .json or .msgpack" in capsys.readouterr().err


def test_grasp_json_and_its_saved_plan_carry_the_frame_and_the_hand(tmp_path, capsys):
    """`grasp --json` prints the plan reply's JSON form (plus the part's counts) and `--out` saves that
    reply with the part's surface, the hand and where it came from; render draws it."""
    import trimesh

    from service.convert import gripper_from_msg

    part = tmp_path / "my box.stl"
    box = trimesh.creation.box([0.06, 0.05, 0.07])
    box.apply_translation([0.0, 0.0, 0.2])
    box.export(part)
    out = tmp_path / "box.json"
    assert main(["grasp", str(part), "--json", "--k", "2", "--no-arm", "--out", str(out)]) == 0
    d = json.loads(capsys.readouterr().out)
    _in_ros_terms(d)
    assert d["scene"] == "my_box" and d["scene_mesh"] is None and d["vertices"] >= 250
    printed = from_json(d)  # the printed JSON reads as the reply itself (the extra counts are ignored)
    saved = load_plan(out)
    assert (saved.scene, saved.status, saved.stamp) == (printed.scene, "ok", printed.stamp)
    assert saved.meta["source"] == "grasp" and saved.meta["part"] == str(part)
    assert gripper_from_msg(saved.gripper) == load_gripper(None)
    assert len(saved.scene_mesh.vertices) == d["vertices"] and set(saved.scene_mesh.labels.tolist()) == {1}
    for g, gd in zip(saved.grasps, d["grasps"], strict=True):
        assert g.quaternion_xyzw.tolist() == gd["quaternion_xyzw"] and g.position.tolist() == gd["position"]
    small = ["--width", "160", "--height", "120"]
    assert main(["render", str(out), "--png", str(tmp_path / "b.png"), *small]) == 0
    assert io.read_png(tmp_path / "b.png").shape == (120, 160, 3)
