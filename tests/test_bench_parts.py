"""`graspsearch bench parts`: single parts through the CLI's path, judged on their true meshes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from graspsearch.bench import parts as bench
from graspsearch.bench.objectset import Part, builtin_parts


@pytest.fixture(scope="module")
def planner():
    from graspsearch.pipeline import Planner

    return Planner(None, arm=True)


@pytest.fixture(scope="module")
def three(planner):
    parts = [p for p in builtin_parts() if p.name in ("plate-15mm", "multibody-clamp", "L-60")]
    return bench.measure(parts, planner=planner, cli_every=10, cli_at_least=1)


def test_three_parts_every_key_and_consistent_counts(three):
    res = three
    assert list(res)[: len(bench.KEYS)] == list(bench.KEYS)
    assert res["parts"] == 3
    fractions = ("planned_fraction", "valid_fraction", "oracle_graspable_fraction", "false_not_graspable")
    for k in fractions:
        assert 0.0 <= res[k] <= 1.0, k
        assert round(res[k] * 3, 9) == int(round(res[k] * 3)), k  # a count of parts over 3
    assert res["valid_fraction"] <= res["planned_fraction"]
    assert res["false_not_graspable"] <= res["oracle_graspable_fraction"]
    assert res["false_not_graspable"] <= 1.0 - res["planned_fraction"] + 1e-12
    assert 0.0 <= res["k3_valid_mean"] <= 3.0
    assert res["k3_valid_mean"] >= res["valid_fraction"]  # the best grasp is one of the three
    # the oracle's distinct valid grasps, up to 3 a part: at least one on each part it can grasp
    assert res["oracle_graspable_fraction"] <= res["oracle_k3_mean"] <= 3.0 * res["oracle_graspable_fraction"]
    assert list(res).index("oracle_k3_mean") >= len(bench.KEYS)
    n = [r["oracle"]["n_valid"] for r in res["per_part"]]
    assert all(0 <= x <= bench.K for x in n) and res["oracle_k3_mean"] == pytest.approx(sum(n) / 3)
    if res["planned_fraction"] > 0:
        vr = res["valid_of_returned"]
        assert 0.0 <= vr <= 1.0
        assert vr == pytest.approx(res["valid_fraction"] / res["planned_fraction"])
    else:
        assert res["valid_of_returned"] is None
    for k in ("ms_plan_median", "ms_load_median", "ms_cli_median"):
        assert res[k] > 0.0, k
    assert res["errors"] == []
    per = {r["name"]: r for r in res["per_part"]}
    assert set(per) == {"plate-15mm", "multibody-clamp", "L-60"}
    assert sum("cli" in r for r in per.values()) == 1  # cli_at_least=1 of 3 parts: part 0 only
    assert all(r["cli"]["exit"] in (0, 1) for r in per.values() if "cli" in r)
    # the per-kind breakdown covers the three kinds and adds up
    assert set(res["by_kind"]) == {"plate", "multibody", "L"}
    assert sum(v["parts"] for v in res["by_kind"].values()) == 3
    n_valid = sum(v["valid_fraction"] * v["parts"] for v in res["by_kind"].values())
    assert n_valid == pytest.approx(res["valid_fraction"] * 3)
    # failures: exactly the parts whose best grasp is refused or that were wrongly called not graspable
    expect = {
        n
        for n, r in per.items()
        if (r["judged"] and not r["judged"][0]["valid"])
        or (r["status"] == "not_graspable" and r["oracle"]["graspable"])
    }
    assert {f["name"] for f in res["failures"]} == expect
    for f in res["failures"]:
        assert f["reason"] and "mu" in f and f["what"]
    assert sum(res["failure_counts"].values()) == len(res["failures"])
    json.dumps(res)  # the whole object is JSON


def test_a_cube_gets_a_grasp_the_judge_accepts(planner):
    cube = Part("cube-40", "multibody", (trimesh.creation.box(extents=[0.04, 0.04, 0.04]),))
    res = bench.measure([cube], planner=planner, cli_every=0)
    rec = res["per_part"][0]
    assert rec["errors"] == []
    assert rec["status"] == "ok", rec["reason"]
    assert rec["judged"][0]["valid"], rec["judged"][0]
    assert res["valid_fraction"] == 1.0 and res["valid_of_returned"] == 1.0
    assert res["ms_cli_median"] is None


def test_a_planner_exception_is_recorded_and_the_run_goes_on(planner):
    class Flaky:
        gripper = planner.gripper

        def __init__(self):
            self.calls = 0

        def plan_mesh(self, mesh, **kw):
            self.calls += 1
            if self.calls == 1:
                raise RuntimeError("boom in the search")
            return planner.plan_mesh(mesh, **kw)

    box = trimesh.creation.box(extents=[0.04, 0.03, 0.05])
    parts = [Part("a", "multibody", (box,)), Part("b", "multibody", (box.copy(),))]
    res = bench.measure(parts, planner=Flaky(), cli_every=0)
    assert res["errors"][0]["name"] == "a"
    assert res["errors"][0]["stage"] == "plan"
    assert res["errors"][0]["message"] == "boom in the search"
    assert res["errors"][0]["type"] == "RuntimeError"
    assert len(res["errors"]) == 1
    assert res["parts"] == 2
    a, b = res["per_part"]
    assert a["status"] == "error" and a["n_grasps"] == 0 and a["judged"] == []
    assert b["status"] in ("ok", "not_graspable") and b["errors"] == []
    assert res["planned_fraction"] == (b["n_grasps"] > 0) / 2  # the errored part is not planned
    # the oracle runs on the errored part's true mesh too: the same box, the same answer
    assert a["oracle"] is not None and a["oracle"]["graspable"] == b["oracle"]["graspable"]
    assert res["errors"][0]["oracle_graspable"] == a["oracle"]["graspable"]
    assert res["oracle_graspable_fraction"] == (2 if a["oracle"]["graspable"] else 0) / 2


def test_bad_arguments():
    with pytest.raises(ValueError, match="no parts"):
        bench.measure([])
    p = builtin_parts()[0]
    with pytest.raises(ValueError, match="unique"):
        bench.measure([p, p])
    with pytest.raises(ValueError, match="cli_indices"):
        bench.cli_indices(0)


def test_cli_indices():
    assert bench.cli_indices(125) == list(range(0, 125, 10))
    assert bench.cli_indices(30) == [0, 6, 12, 18, 24]
    assert bench.cli_indices(3) == [0, 1, 2]
    assert bench.cli_indices(3, at_least=1) == [0]
    for n in (5, 12, 49, 50, 51, 126):
        idx = bench.cli_indices(n)
        assert len(idx) >= 5 and len(idx) >= n // 10 and idx == sorted(set(idx)) and idx[-1] < n


def test_default_parts(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        bench.default_parts(tmp_path / "missing")
    names = [p.name for p in bench.default_parts(builtin=True)]
    assert names[-len(builtin_parts()) :] == [p.name for p in builtin_parts()]
    # a directory of meshes of one's own, in millimetres
    trimesh.creation.box(extents=(20, 30, 40)).export(tmp_path / "brick.stl")
    (brick,) = bench.default_parts(tmp_path, builtin=False, units="mm")
    assert brick.name == "brick" and brick.kind == "mesh" and brick.surface is None
    assert np.allclose(np.sort(brick.mesh.extents), (0.02, 0.03, 0.04))


def test_command_refuses_bad_options(tmp_path, capsys):
    from graspsearch.cli import main

    assert main(["bench", "parts", "--limit", "0"]) == 2
    assert "--limit" in capsys.readouterr().out
    assert main(["bench", "parts", "--objects", str(tmp_path / "missing")]) == 2
    assert "not found" in capsys.readouterr().out
    assert main(["bench", "parts", "--objects", str(tmp_path), "--no-builtin"]) == 2
    assert "no mesh files" in capsys.readouterr().out
    with pytest.raises(SystemExit):  # argparse: an unknown unit is a usage error
        main(["bench", "parts", "--units", "furlong"])


def test_command_runs_and_writes_the_json(tmp_path, capsys):
    from graspsearch.cli import main

    objects = tmp_path / "objects"
    objects.mkdir()
    shape = next(p for p in builtin_parts() if p.name == "L-60")
    shape.mesh.export(objects / "blob001.obj")
    out = tmp_path / "parts.json"
    assert main(["bench", "parts", "--objects", str(objects), "--no-builtin", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    res = json.loads(out.read_text())
    assert list(res)[: len(bench.KEYS)] == list(bench.KEYS)
    assert res["parts"] == 1 and [r["name"] for r in res["per_part"]] == ["blob001"]
    assert res["per_part"][0]["pieces"] == 2  # the file's two bodies
    assert res["ms_cli_median"] > 0  # the one part is also timed through the CLI
    lines = printed.splitlines()
    for k in bench.KEYS:
        assert any(line.split()[:1] == [k] for line in lines), k
