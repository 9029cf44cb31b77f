"""The client works with only eclipse-zenoh, msgpack and numpy: in a subprocess where importing the
planning library's heavy dependencies (and the library and service themselves) fails, it publishes views
and gets a plan from the real service."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

BLOCKED = ("open3d", "pinocchio", "fcl", "trimesh", "scipy", "graspsearch", "service", "coal", "eigenpy")

SCRIPT = textwrap.dedent(
    """
    import importlib.abc, json, sys, time

    BLOCKED = {blocked!r}

    class Blocker(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{{name}} is blocked in this test")
            return None

    sys.meta_path.insert(0, Blocker())
    for name in BLOCKED:
        try:
            __import__(name)
        except ImportError:
            pass
        else:
            raise SystemExit(f"the blocker failed for {{name}}")

    import numpy as np
    from client import GraspClient, ViewPublisher

    data = np.load({npz!r})
    with ViewPublisher("isolated", endpoints=[{endpoint!r}], prefix="test/cell") as pub:
        for i in range(int(data["n"])):
            name, noise = str(data[f"name{{i}}"]), tuple(data[f"noise{{i}}"])
            pub.publish(data[f"depth{{i}}"], *data[f"k{{i}}"], data[f"pose{{i}}"], sensor=name, noise=noise)
        time.sleep(0.2)
    with GraspClient(endpoints=[{endpoint!r}], prefix="test/cell") as c:
        end = time.monotonic() + 10
        while c.scene_status("isolated").revision < int(data["n"]) and time.monotonic() < end:
            time.sleep(0.05)
        reply = c.plan("isolated", k=3, deadline_s=120)
    loaded = sorted(m.split(".")[0] for m in sys.modules if m.split(".")[0] in BLOCKED)
    print(json.dumps({{"status": reply.status, "n": len(reply.grasps), "quality": reply.grasps[0].quality,
                      "contacts": reply.grasps[0].contacts.tolist(), "views": [list(v) for v in reply.views],
                      "loaded": loaded}}))
    """
)


def test_client_publishes_and_plans_without_the_heavy_stack(
    service, heap_views, library_plans, tmp_path: Path
):
    _, views = heap_views[1]
    arrays = {"n": np.array(len(views))}
    for i, v in enumerate(views):
        arrays[f"depth{i}"] = v.depth
        arrays[f"k{i}"] = np.array([v.fx, v.fy, v.cx, v.cy])
        arrays[f"pose{i}"] = v.world_M_sensor
        arrays[f"name{i}"] = np.array(v.sensor_id)
        arrays[f"noise{i}"] = np.array([v.noise.sigma0, v.noise.k])
    npz = tmp_path / "views.npz"
    np.savez(npz, **arrays)
    script = SCRIPT.format(blocked=BLOCKED, npz=str(npz), endpoint=service.endpoint)
    proc = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=180,
        cwd=Path(__file__).parents[1],
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["loaded"] == []
    assert sorted(s for s, _ in out["views"]) == sorted(v.sensor_id for v in views)
    lib = library_plans[1]
    assert out["status"] == lib.status == "ok" and out["n"] == len(lib.grasps)
    np.testing.assert_allclose(out["contacts"], lib.grasps[0].contacts, atol=1e-9)
    assert out["quality"] == lib.grasps[0].quality
