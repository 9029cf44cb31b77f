"""`--out FILE` on the commands that print a plan from the service (`plan`, `demo`), and render of it."""

from __future__ import annotations

import json
import time

import numpy as np
from scipy.spatial import cKDTree

from client import GraspClient, UnknownSceneError, ViewPublisher
from graspsearch import io
from service.cli import main
from service.planfile import load_plan

PREFIX = "test/cell"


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


def test_plan_out_saves_the_service_plan(service, heap_views, tmp_path, capsys):
    _publish_and_wait(service.endpoint, "plan-out", heap_views[1][1])
    out = tmp_path / "plan.msgpack"
    argv = ["plan", "--scene", "plan-out", "--connect", service.endpoint, "--prefix", PREFIX]
    assert main([*argv, "--json", "--out", str(out)]) == 0
    d = json.loads(capsys.readouterr().out)
    saved = load_plan(out)
    plan = saved.plan
    assert plan.status == d["status"] == "ok" and plan.target == d["target"]
    assert len(plan.grasps) == len(d["grasps"]) >= 1 and len(plan.objects) == len(d["objects"])
    for g, gd in zip(plan.grasps, d["grasps"], strict=True):
        np.testing.assert_array_equal(g.contacts, gd["contacts"])
        np.testing.assert_array_equal(g.pose, gd["pose"])
        np.testing.assert_array_equal(g.joints, gd["joints"])
        assert g.quality == gd["quality"] and g.width == gd["width"] and g.features == gd["features"]
    assert plan.rejected == d["rejected"] and plan.timings_ms == d["timings_ms"]
    assert saved.meta["scene"] == "plan-out" and saved.meta["revision"] == d["revision"] == 3
    assert saved.meta["source"] == "plan" and saved.meta["instance"] == service.instance
    # the reply carries no surface: the file says so, and render refuses it with that reason
    assert saved.vertices is None and saved.faces is None
    assert main(["render", str(out), "--png", str(tmp_path / "p.png")]) == 2
    assert "no surface" in capsys.readouterr().err
    # a file name that is neither .json nor .msgpack is refused before asking the service
    assert main([*argv, "--out", str(tmp_path / "plan.txt")]) == 2
    assert "--out must end in .json or .msgpack" in capsys.readouterr().err
    assert not (tmp_path / "plan.txt").exists()


def test_demo_out_saves_the_plan_with_its_scene_and_render_draws_it(tmp_path, capsys):
    out = tmp_path / "demo.json"
    assert main(["demo", "--json", "--no-png", "--out", str(out)]) == 0
    d = json.loads(capsys.readouterr().out)
    saved = load_plan(out)
    plan = saved.plan
    assert plan.status == d["status"] == "ok" and plan.target == d["target"]
    for g, gd in zip(plan.grasps, d["grasps"], strict=True):
        np.testing.assert_allclose(g.contacts, gd["contacts"], rtol=0, atol=1e-12)
    assert saved.meta["source"] == "demo" and saved.meta["scene"] == "demo-heap"
    # the scene, merged and segmented again in the demo process, is the one the service planned on:
    # every contact lies on the surface, on vertices labelled with the target's id
    v, lab = saved.vertices, saved.labels
    assert len(lab) == len(v) > 10000 and saved.faces.max() < len(v)
    assert saved.gripper is not None
    tree = cKDTree(v)
    for g in plan.grasps:
        dist, idx = tree.query(g.contacts, k=8)
        assert dist[:, 0].max() < 0.003
        assert (lab[idx] == plan.target).mean() > 0.8
    png = tmp_path / "r.png"
    assert main(["render", str(out), "--png", str(png), "--width", "320", "--height", "240"]) == 0
    assert io.read_png(png).shape == (240, 320, 3)
    assert main(["demo", "--out", str(tmp_path / "x.yaml")]) == 2
    assert "--out must end in .json or .msgpack" in capsys.readouterr().err
