"""`--glb FILE` on the commands that plan through the service (`plan`, `demo`): the file holds the scene
the service planned on, by segment, and the reply's grasps."""

from __future__ import annotations

import json
import time

import numpy as np

from client import GraspClient, UnknownSceneError, ViewPublisher
from graspsearch.cli import main
from graspsearch.gripper import load_gripper
from graspsearch.render import read_glb

PREFIX = "test/cell"


def _poses(d: dict) -> np.ndarray:
    return np.array([g["pose"] for g in d["grasps"]], dtype=np.float64).reshape(-1, 4, 4)


def test_plan_glb_holds_the_services_scene_and_grasps(service, heap_views, tmp_path, capsys):
    views = heap_views[2][1]
    with ViewPublisher("glb-plan", endpoints=[service.endpoint], prefix=PREFIX) as pub:
        for v in views:
            pub.publish(v)
        time.sleep(0.1)
    with GraspClient(endpoints=[service.endpoint], prefix=PREFIX) as c:
        end = time.monotonic() + 10
        while time.monotonic() < end:
            try:
                if c.scene_status("glb-plan").revision >= len(views):
                    break
            except UnknownSceneError:
                pass
            time.sleep(0.05)
    glb = tmp_path / "plan.glb"
    argv = ["plan", "--scene", "glb-plan", "--connect", service.endpoint, "--prefix", PREFIX, "--json"]
    code = main([*argv, "--glb", str(glb), "--deadline", "120"])
    d = json.loads(capsys.readouterr().out)
    assert code == (0 if d["status"] == "ok" else 1)
    back = read_glb(glb, load_gripper(None))
    np.testing.assert_allclose(back.poses, _poses(d), atol=1e-6)
    np.testing.assert_allclose(back.widths, [g["width"] for g in d["grasps"]], atol=1e-6)
    assert {f"scene/segment_{o['id']}" for o in d["objects"]} <= set(back.nodes)
    assert len(back.vertices) > 10000
    # a file that cannot be written is bad input, said in one line
    assert main([*argv, "--glb", str(tmp_path / "no" / "such" / "dir" / "\0.glb")]) == 2
    assert capsys.readouterr().err.startswith("graspsearch plan: ")


def test_demo_glb(tmp_path, capsys):
    glb = tmp_path / "demo.glb"
    code = main(["demo", "--no-png", "--json", "--glb", str(glb), "--scene", "glb-demo"])
    captured = capsys.readouterr()
    d = json.loads(captured.out)
    assert code == (0 if d["status"] == "ok" else 1)
    assert f"wrote {glb}" in captured.err
    back = read_glb(glb, load_gripper(None))
    np.testing.assert_allclose(back.poses, _poses(d), atol=1e-6)
    assert {"axes/x", "axes/y", "axes/z"} <= set(back.nodes) and len(back.poses) == len(d["grasps"])
