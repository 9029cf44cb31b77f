"""`pip install ./client`: a wheel of the client alone, needing eclipse-zenoh, msgpack and numpy only.

The wheel is built from a copy of ``client/`` (an in-tree build would leave build/ and egg-info there),
its metadata and file list checked, then installed with ``--no-deps`` into a fresh virtual environment
without the system's or this environment's packages, where only those three are made importable: the
client imports, encodes and decodes there.
"""

from __future__ import annotations

import email
import json
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
THREE = ("zenoh", "msgpack", "numpy")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("client-wheel")
    shutil.copytree(
        ROOT / "client", tmp / "src", ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info")
    )
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", str(tmp / "src"), "-w", str(tmp / "dist")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (whl,) = (tmp / "dist").glob("*.whl")
    return whl


def test_the_wheel_holds_the_client_alone_and_requires_the_three(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        (meta,) = [n for n in names if n.endswith(".dist-info/METADATA")]
        md = email.message_from_bytes(z.read(meta))
    assert md["Name"] == "graspsearch-client" and md["License-Expression"] == "MIT"
    requires = sorted(
        r.split(";")[0].split("<")[0].split(">")[0].strip() for r in md.get_all("Requires-Dist")
    )
    assert requires == ["eclipse-zenoh", "msgpack", "numpy"]
    code = sorted(n for n in names if ".dist-info/" not in n)
    mine = sorted(
        f"client/{p.name}" for p in (ROOT / "client").iterdir() if p.suffix == ".py" or p.name == "py.typed"
    )
    assert code == mine  # every module of client/, nothing else
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)


def test_the_installed_wheel_imports_and_works_with_only_the_three(wheel, tmp_path):
    env = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False, system_site_packages=False).create(env)
    py = env / "bin" / "python"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(py),
            "install",
            "-q",
            "--no-deps",
            "--no-index",
            str(wheel),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    # only the three dependencies, linked from this environment, are importable there besides the client
    deps = tmp_path / "deps"
    deps.mkdir()
    here = Path(sysconfig.get_paths()["purelib"])
    for name in (*THREE, "numpy.libs"):
        if (here / name).exists():
            (deps / name).symlink_to(here / name)
    site = Path(
        subprocess.check_output(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True
        ).strip()
    )
    (site / "three.pth").write_text(str(deps) + "\n")
    script = textwrap.dedent(
        """
        import json, sys
        import numpy as np
        import client
        from client import GraspClient, ViewPublisher
        from client.planfile import load_plan, save_plan
        from client.protocol import PlanReply, ViewMsg, decode, encode
        blocked = []
        for name in ("scipy", "open3d", "trimesh", "graspsearch", "service"):
            try:
                __import__(name)
            except ImportError:
                blocked.append(name)
        v = ViewMsg("cam", np.full((2, 2), 0.5, np.float32), 1.0, 1.0, 0.5, 0.5, np.eye(4))
        back = decode(encode(v))
        reply = PlanReply("s", "not_graspable", reason="nothing", rejected={"collision": 2})
        for suffix in (".json", ".msgpack"):
            saved = load_plan(save_plan("plan" + suffix, reply))
            assert (saved.reason, saved.rejected, saved.frame_id) == ("nothing", {"collision": 2}, "world")
        files = {n.split(".")[0] for n, m in sys.modules.items() if getattr(m, "__file__", None)}
        top = sorted(files - set(sys.stdlib_module_names) - {"__main__"})  # the packages loaded from files
        out = {"file": client.__file__, "blocked": blocked, "depth": back.depth.tolist(), "top": top}
        print(json.dumps(out))
        """
    )
    out = subprocess.run(
        [str(py), "-I", "-c", script], capture_output=True, text=True, timeout=60, cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr[-3000:]
    d = json.loads(out.stdout)
    assert d["file"].startswith(str(env)) and d["blocked"] == [
        "scipy",
        "open3d",
        "trimesh",
        "graspsearch",
        "service",
    ]
    assert d["depth"] == [[0.5, 0.5], [0.5, 0.5]]
    assert d["top"] == sorted({"client", *THREE})  # nothing else was loaded from a file
