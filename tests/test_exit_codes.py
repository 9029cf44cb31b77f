"""One set of exit codes for every command (graspsearch.commands.exit): each command's failure paths.

0 ok, 1 not graspable, 2 bad input, 3 service or network error, 4 graspsearch's own failure.  The commands
run in this process through ``graspsearch.cli.main`` (as the console script does); a service, where one is
needed, runs here on a free loopback port with scouting off.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspsearch import io
from graspsearch.bench.cell import free_port
from graspsearch.cli import main
from graspsearch.commands import exit as codes
from graspsearch.rangeview import RangeView


def test_the_codes_are_the_documented_ones():
    assert (codes.OK, codes.NOT_GRASPABLE, codes.BAD_INPUT, codes.SERVICE_ERROR) == (0, 1, 2, 3)
    assert codes.INTERNAL_ERROR == 4
    assert codes.for_plan_status("ok") == 0
    assert codes.for_plan_status("not_graspable") == codes.for_plan_status("no_objects") == 1
    from service.commands import router

    assert (router.EXIT_CONFIG, router.EXIT_OPEN) == (codes.BAD_INPUT, codes.SERVICE_ERROR)


def _closed() -> str:
    """A loopback endpoint nothing listens on."""
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture(scope="module")
def view_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("view")
    depth = np.full((48, 64), 0.8, np.float32)
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, 0.9]
    view = RangeView.create(depth, 60.0, 60.0, 31.5, 23.5, pose, "cam0", seq=1)
    return io.write_view(view, d / "d.png", d / "c.json")


# -- local commands --------------------------------------------------------------------------------------
def test_grasp_bad_input_is_2_and_a_part_too_wide_is_1(tmp_path, capsys):
    assert main(["grasp", str(tmp_path / "missing.stl")]) == codes.BAD_INPUT
    assert "not found" in capsys.readouterr().err
    box = tmp_path / "cube.stl"
    trimesh.creation.box((100.0, 100.0, 100.0)).export(box)  # millimetres: 0.1 m, wider than 85 mm opens
    assert main(["grasp", str(box), "--k", "0"]) == codes.BAD_INPUT
    with pytest.raises(SystemExit) as e:
        main(["grasp", str(box), "--units", "furlong"])
    assert e.value.code == codes.BAD_INPUT
    capsys.readouterr()
    assert main(["grasp", str(box), "--no-arm"]) == codes.NOT_GRASPABLE
    out = capsys.readouterr().out
    assert "units: mm (guessed from the size: 100 units across" in out
    assert "too wide for the hand" in out and "0.0750 m" in out and "refused optima: too wide 1" in out


def test_plan_files_and_render_and_objects_refuse_bad_input_with_2(tmp_path, capsys, view_files):
    d, c = view_files
    assert main(["plan-files", "--depth", str(d), "--camera", str(c), "--depth", str(d)]) == 2
    assert main(["plan-files", "--depth", str(tmp_path / "none.png"), "--camera", str(c)]) == 2
    assert main(["render", str(tmp_path / "none.json"), "--png", str(tmp_path / "p.png")]) == 2
    assert main(["objects", "--k", "0"]) == 2
    assert main(["bench", "table1", "--samples", "0"]) == 2
    err = capsys.readouterr().err
    assert "graspsearch plan-files:" in err and "graspsearch render:" in err and "Traceback" not in err


def test_a_failure_of_graspsearch_itself_is_4_not_1_or_2(tmp_path, capsys, monkeypatch, view_files):
    """A crash after the input was accepted is neither "no grasp" (1) nor the input's fault (2)."""
    import graspsearch.meshfile as meshfile
    from graspsearch.pipeline import Planner

    box = tmp_path / "box.stl"
    trimesh.creation.box((0.04, 0.03, 0.02)).export(box)

    def boom(*args, **kwargs):
        raise IndexError("index 7 is out of bounds")

    with monkeypatch.context() as m:  # the search fails on a part that loaded
        m.setattr(Planner, "plan_mesh", boom)
        assert main(["grasp", str(box), "--no-arm"]) == codes.INTERNAL_ERROR
    err = capsys.readouterr().err
    assert "graspsearch grasp: internal error: IndexError: index 7 is out of bounds" in err
    assert "not of the input" in err and "Traceback" in err
    with monkeypatch.context() as m:  # preparing a file that was read fails: ours, said with the file's name
        m.setattr(meshfile, "_resample", lambda *a: (_ for _ in ()).throw(RuntimeError("no convergence")))
        assert main(["grasp", str(box), "--no-arm"]) == codes.INTERNAL_ERROR
    err = capsys.readouterr().err
    assert f"{box}: graspsearch could not resample the part's surface (RuntimeError: no convergence)" in err
    assert "Traceback" not in err
    d, c = view_files
    with monkeypatch.context() as m:  # the scene's planning fails on views that were read
        m.setattr(Planner, "plan_scene", boom)
        assert main(["plan-files", "--depth", str(d), "--camera", str(c), "--no-arm"]) == codes.INTERNAL_ERROR
    assert "graspsearch plan-files: internal error: IndexError" in capsys.readouterr().err
    with monkeypatch.context() as m:  # the reader of the output went away: stopped, not failed, no message
        m.setattr(Planner, "plan_mesh", lambda *a, **k: (_ for _ in ()).throw(BrokenPipeError(32, "pipe")))
        assert main(["grasp", str(box), "--no-arm"]) == codes.INTERRUPTED
    assert "internal error" not in capsys.readouterr().err
    # and the same part, unpatched, plans: the codes above came from the failures alone
    assert main(["grasp", str(box), "--no-arm"]) == codes.OK


def test_an_unknown_command_or_flag_is_2():
    for argv in (["nosuch"], ["plan"], ["grasp"], ["plan", "--scene", "x", "--k", "three"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == codes.BAD_INPUT, argv


# -- networked commands without a service -----------------------------------------------------------------
def test_networked_commands_without_a_service_are_3_and_bad_flags_2(tmp_path, capsys, view_files):
    d, c = view_files
    assert main(["plan", "--scene", "s", "--connect", _closed()]) == codes.SERVICE_ERROR
    assert "NoServiceError" in capsys.readouterr().err
    assert main(["plan", "--scene", "s", "--target", "left", "--connect", _closed()]) == codes.BAD_INPUT
    assert "--target must be a rank" in capsys.readouterr().err
    assert main(["plan", "--scene", "s", "--out", str(tmp_path / "p.txt")]) == codes.BAD_INPUT
    assert main(["plan", "--scene", "s", "--zenoh-config", str(tmp_path / "none.json5")]) == codes.BAD_INPUT
    argv = ["publish", "--scene", "s", "--depth", str(d), "--camera", str(c)]
    assert main([*argv, "--connect", _closed(), "--wait", "0"]) == codes.SERVICE_ERROR
    assert main([*argv[:4], str(tmp_path / "none.png"), *argv[5:]]) == codes.BAD_INPUT
    assert main(["sensors", "--scene", "s", "--connect", _closed()]) == codes.SERVICE_ERROR
    assert main(["serve", "--workers", "0"]) == codes.BAD_INPUT
    assert main(["demo", "--out", str(tmp_path / "plan.txt")]) == codes.BAD_INPUT
    err = capsys.readouterr().err
    assert "Traceback" not in err and "graspsearch publish:" in err and "graspsearch sensors:" in err
    # a directory of parts that is not there: refused before anything is simulated or published
    missing = str(tmp_path / "no-parts")
    assert main(["sensors", "--scene", "s", "--parts", missing, "--connect", _closed()]) == codes.BAD_INPUT
    assert f"graspsearch sensors: object directory not found: {missing!r}" in capsys.readouterr().err


def test_views_published_where_no_service_subscribes_are_3_and_say_so(capsys, view_files):
    """A router with no service instance behind it: the views go nowhere, and the commands say so."""
    import zenoh

    from client.client import zenoh_config

    d, c = view_files
    endpoint = _closed()
    router = zenoh.open(zenoh_config(listen=[endpoint], mode="router"))
    try:
        argv = ["publish", "--scene", "nobody", "--depth", str(d), "--camera", str(c), "--wait", "0"]
        assert main([*argv, "--connect", endpoint, "--prefix", "test/nosub"]) == codes.SERVICE_ERROR
        err = capsys.readouterr().err
        assert "graspsearch publish: no service instance subscribed to the views of scene 'nobody'" in err
        assert "'test/nosub'" in err  # the prefix it published under: the first thing to check
        assert main(["sensors", "--scene", "nobody", "--connect", endpoint]) == codes.SERVICE_ERROR
        out, err = capsys.readouterr()
        assert out.count("published scene 'nobody'") == 3  # published all the same
        assert "graspsearch sensors: no service instance subscribed" in err and "Traceback" not in err
    finally:
        router.close()


def test_the_default_endpoint_is_where_serve_listens_by_default():
    import argparse

    from service.commands import _net
    from service.config import ServiceConfig

    assert _net.DEFAULT_ENDPOINT == ServiceConfig().listen[0] == "tcp/127.0.0.1:7447"
    ns = argparse.Namespace
    assert _net.endpoints(ns(connect=None, zenoh_config=None)) == [_net.DEFAULT_ENDPOINT]
    assert _net.endpoints(ns(connect=None, zenoh_config="cell.json5")) is None  # the file's endpoints
    assert _net.endpoints(ns(connect=["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"], zenoh_config=None)) == [
        "tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"
    ]


# -- with a service ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def wide_box_service():
    """A service holding the views of one convex box wider than the hand opens (scene ``wide``) and of
    the simulated heap of seed 1 (scene ``heap``); ``(running service, prefix)``."""
    import time

    from conftest import start_service

    from client import ViewPublisher
    from graspsearch.heap import Heap, HeapObject
    from graspsearch.sensors import simulate_views, simulated_views

    prefix = "test/exitcodes"
    rs = start_service(prefix, view_max_age_s=3600.0)
    try:
        box = trimesh.creation.box((0.14, 0.12, 0.1))
        box.apply_translation([0.0, 0.0, 0.05])
        wide = Heap((HeapObject(1, box, "box"),))
        scenes = {
            "wide": [v for v, _ in simulate_views(wide, np.random.default_rng(0))],
            "heap": simulated_views(1)[1],
        }
        for scene, views in scenes.items():
            with ViewPublisher(scene, endpoints=[rs.endpoint], prefix=prefix) as pub:
                for v in views:
                    pub.publish(v)
                time.sleep(0.2)  # let the puts leave before the session closes
        _wait_views(rs.endpoint, prefix, {s: len(v) for s, v in scenes.items()})
        yield rs, prefix
    finally:
        rs.svc.stop()


def _wait_views(endpoint: str, prefix: str, want: dict[str, int]) -> None:
    """Wait until the service holds ``want[scene]`` views of each scene (its revision counts them)."""
    from client import GraspClient
    from graspsearch.bench.cell import wait_revision

    with GraspClient(endpoints=[endpoint], prefix=prefix) as c:
        for scene, n in want.items():
            wait_revision(c, scene, n)


def test_plan_exit_codes_against_a_service(wide_box_service, capsys, monkeypatch):
    rs, prefix = wide_box_service
    base = ["plan", "--prefix", prefix, "--connect", rs.endpoint, "--deadline", "120"]
    assert main([*base, "--scene", "wide"]) == codes.NOT_GRASPABLE
    assert "not graspable:" in capsys.readouterr().err
    assert main([*base, "--scene", "never-published"]) == codes.SERVICE_ERROR
    assert "UnknownSceneError" in capsys.readouterr().err
    assert main([*base, "--scene", "heap", "--k", "0"]) == codes.BAD_INPUT
    # without --connect the command asks the default endpoint (here: this service's)
    from service.commands import _net

    monkeypatch.setattr(_net, "DEFAULT_ENDPOINT", rs.endpoint)
    assert main(["plan", "--prefix", prefix, "--scene", "heap", "--deadline", "120"]) == codes.OK
    out = capsys.readouterr().out
    assert "width_m" in out and "contact 1 (m)" in out and f"by {rs.instance}" in out


def test_a_service_benchmark_whose_service_fails_says_so_with_3(capsys):
    from client.errors import NoServiceError
    from graspsearch.bench._report import against_service

    def fails(exc):
        def body(_args):
            raise exc

        return body

    for exc in (RuntimeError("instance bench did not start"), NoServiceError("nothing at tcp/127.0.0.1:1")):
        assert against_service("service", fails(exc), None) == codes.SERVICE_ERROR
        assert f"graspsearch bench service: {type(exc).__name__}: {exc}" in capsys.readouterr().err
    assert against_service("cell", lambda _args: codes.OK, None) == codes.OK
    with pytest.raises(KeyError):  # anything else is a bug of ours and keeps its traceback
        against_service("cell", fails(KeyError("x")), None)
    assert main(["bench", "cell", "--clients", "0"]) == main(["bench", "service", "--workers", "0"]) == 2
