"""bench heaps: settled heaps planned and judged on the truth; the service plans them as plan-files does."""

import json

import numpy as np
import pytest
from standin_parts import Part, piece

from graspsearch.bench.heaps import (
    GOALS,
    HEAP_KINDS,
    KEYS,
    HeapsBenchParams,
    failure_kinds,
    free_objects,
    goals,
    measure,
    object_set,
    target_object,
    wilson_interval,
)
from graspsearch.bench.judge import KINDS
from graspsearch.cli import main
from graspsearch.heap import make_heap_of, support_pairs

PREFIX = "test/cell"


def _parts():
    """Small parts of the kinds the object set holds: a cross, a T, an L, a 5 mm plate, a block."""
    return [
        Part(
            "cross", "cross", [piece((0.07, 0.022, 0.02), (0, 0, 0)), piece((0.022, 0.07, 0.02), (0, 0, 0))]
        ),
        Part(
            "T",
            "T",
            [piece((0.065, 0.022, 0.025), (0, 0.02, 0)), piece((0.022, 0.045, 0.025), (0, -0.01, 0))],
        ),
        Part(
            "L", "L", [piece((0.06, 0.02, 0.03), (0.02, 0, 0)), piece((0.02, 0.05, 0.03), (0, 0.015, 0))]
        ),
        Part("plate", "plate", [piece((0.06, 0.05, 0.005), (0, 0, 0))]),
        Part("block", "block", [piece((0.05, 0.035, 0.03), (0, 0, 0))]),
    ]


def test_bench_heaps_on_two_heaps_returns_every_key():
    bp = HeapsBenchParams(n_min=4, n_max=4, oracle_points=200, oracle_approach=8)
    res = measure(2, params=bp, parts=_parts())
    assert list(res)[: len(KEYS)] == list(KEYS)
    assert res["heaps"] == 2 and res["objects_per_heap"] == 4.0
    for k in KEYS[2:9]:
        assert 0.0 <= res[k] <= 1.0, k
    assert res["valid_fraction"] <= res["planned_fraction"]
    assert res["false_not_graspable"] <= res["oracle_graspable_fraction"]
    assert res["false_not_graspable"] <= 1.0 - res["planned_fraction"]
    assert 0 < res["ms_total_median"] <= res["ms_total_p90"]
    assert res["settle_at_rest_fraction"] == 1.0 and res["settle_max_penetration_mm"] < 1.0
    # every heap is at rest: no fastest body to report
    assert res["settle_unrested_max_speed_mm_s"] == res["settle_unrested_max_spin_rad_s"] == 0.0
    rows = res["per_heap"]
    assert len(rows) == 2 and all(r["n_objects"] == 4 for r in rows)
    for r in rows:
        assert r["n_visible"] <= 4 and r["status"] in ("ok", "not_graspable", "no_objects")
        assert set(r["free_objects"]) <= {p.name for p in _parts()} and r["free_objects"]
        assert (r["status"] == "ok") == bool(r["target_object"]) or r["judge_reason"]
        if not r["valid"] or r["n_segments"] != r["n_visible"]:
            assert r["heap"] in [f["heap"] for f in res["failures"]]
        # every returned grasp judged, the best first: its verdict is the heap's
        if r["status"] == "ok":
            assert 1 <= len(r["grasps_valid"]) <= bp.k and r["grasps_valid"][0] == r["valid"]
        else:
            assert r["grasps_valid"] == [] and not r["valid"]
    returned = [v for r in rows for v in r["grasps_valid"]]
    assert res["returned_grasps"] == len(returned) >= sum(r["status"] == "ok" for r in rows)
    assert res["returned_valid_fraction"] == pytest.approx(np.mean(returned) if returned else 0.0)
    # what each heap whose best grasp is not valid failed on, counted once
    for r in rows:
        assert (r["judge_kind"] == "") == r["valid"]
        assert r["judge_kind"] in ("", *HEAP_KINDS, *KINDS)
        assert (r["judge_kind"] == "not_planned") == (r["status"] != "ok")
    assert sum(res["failures_by_kind"].values()) == sum(not r["valid"] for r in rows)
    # the best grasps on flat and on curved contacts, apart
    for r in rows:
        assert len(r["grasps_flat"]) == len(r["grasps_valid"])
    best = [(r["grasps_flat"][0], r["valid"]) for r in rows if r["grasps_flat"]]
    assert res["best_flat"] == sum(f for f, _ in best)
    flat, curved = [v for f, v in best if f], [v for f, v in best if not f]
    assert res["best_flat_valid_fraction"] == pytest.approx(np.mean(flat) if flat else 0.0)
    assert res["best_curved_valid_fraction"] == pytest.approx(np.mean(curved) if curved else 0.0)
    # the intervals hold the fractions, and each goal is judged on the numbers
    for key in ("valid_fraction", "oracle_graspable_fraction"):
        lo, hi = res[f"{key}_ci95"]
        assert 0.0 <= lo <= res[key] <= hi <= 1.0
    assert list(res["goals"]) == [name for name, *_ in GOALS]
    assert res["goals"]["valid_fraction >= 0.9"] == (res["valid_fraction"] >= 0.9)
    assert res["goals"]["coverage >= 0.9"] == (res["coverage"] >= 0.9)
    json.dumps(res)  # all plain values


def test_a_set_of_fewer_parts_than_a_heap_holds_is_drawn_with_replacement():
    # a bin of one kind of part: every heap holds copies of it
    bp = HeapsBenchParams(n_min=3, n_max=3, oracle_points=200, oracle_approach=8)
    block = [p for p in _parts() if p.name == "block"]
    res = measure(1, params=bp, parts=block)
    (row,) = res["per_heap"]
    assert row["parts"] == ["block"] * 3 and row["n_objects"] == 3
    with pytest.raises(ValueError, match="holds no parts"):
        measure(1, params=bp, parts=[])


def test_wilson_intervals_and_goals_at_their_bounds():
    assert wilson_interval(29, 30) == pytest.approx((0.8333, 0.9941), abs=1e-4)
    assert wilson_interval(284, 300) == pytest.approx((0.9151, 0.9669), abs=1e-4)
    lo, hi = wilson_interval(30, 30)
    assert hi == 1.0 and lo == pytest.approx(0.8865, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    at = {
        "valid_fraction": 27 / 30, "oracle_graspable_fraction": 0.93, "false_not_graspable": 0.03,
        "seg_count_exact_fraction": 0.8, "purity": 0.95, "coverage": 0.9, "ms_total_median": 400.0,
    }
    assert all(goals(at).values())  # every bound itself meets its goal (27 / 30 is 0.9 in floating point)
    for key, worse in (("valid_fraction", 0.89), ("oracle_graspable_fraction", 0.94), ("purity", 0.9499),
                       ("ms_total_median", 400.1), ("false_not_graspable", 0.0334)):
        failed = [name for name, met in goals(dict(at, **{key: worse})).items() if not met]
        assert len(failed) == (2 if key == "valid_fraction" else 1), (key, failed)


def test_failure_kinds_count_the_heaps_whose_best_grasp_fails():
    rows = [
        {"valid": True, "judge_kind": ""},
        {"valid": False, "judge_kind": "friction"},
        {"valid": False, "judge_kind": "not_planned"},
        {"valid": False, "judge_kind": "friction"},
        {"valid": False, "judge_kind": "collision"},
    ]
    assert failure_kinds(rows) == {"not_planned": 1, "friction": 2, "collision": 1}
    assert list(failure_kinds(rows)) == ["not_planned", "friction", "collision"]  # the documented order
    assert failure_kinds(rows[:1]) == {}


def test_free_objects_and_segment_targets():
    heap, _ = make_heap_of(_parts(), 5, np.random.default_rng(6))
    rests = support_pairs(heap)
    free = free_objects(heap, rests)
    below = {b for _, b in rests}
    assert [heap.objects[i].id for i in free] == [
        o.id
        for o in sorted((o for o in heap.objects if o.id not in below), key=lambda o: -o.mesh.bounds[1, 2])
    ]
    truth = np.array([0, 2, 2, 3, 2, -1], dtype=np.int32)
    assert heap.objects[target_object(heap, np.array([1, 2, 3, 4]), truth)].id == 2
    assert target_object(heap, np.array([0, 5]), truth) is None


def _wait_for_revision(endpoint: str, scene: str, revision: int) -> None:
    from client import GraspClient
    from graspsearch.bench.cell import wait_revision

    with GraspClient(endpoints=[endpoint], prefix=PREFIX) as c:
        wait_revision(c, scene, revision, timeout_s=10.0)


def test_the_service_plans_a_settled_heap_as_plan_files_does(service, tmp_path, capsys):
    from graspsearch import io
    from graspsearch.sensors import simulate_views

    rng = np.random.default_rng(0)  # a heap the planner finds grasps on, so the grasps are compared
    heap, res = make_heap_of(_parts(), 5, rng)
    assert res.at_rest
    files = []
    for view, _ in simulate_views(heap, rng):
        files.append(io.record_view(view, tmp_path, fmt="png"))
    # through the service: serve (the session's service on loopback), publish each file, plan
    for d, c in files:
        argv = ["publish", "--scene", "settled", "--depth", str(d), "--camera", str(c)]
        assert main([*argv, "--connect", service.endpoint, "--prefix", PREFIX]) == 0
    _wait_for_revision(service.endpoint, "settled", len(files))
    capsys.readouterr()
    code = main(["plan", "--scene", "settled", "--json", "--connect", service.endpoint, "--prefix", PREFIX])
    remote = json.loads(capsys.readouterr().out)
    # locally on the same files
    argv = ["plan-files", "--json"]
    for d, c in files:
        argv += ["--depth", str(d), "--camera", str(c)]
    local_code = main(argv)
    local = json.loads(capsys.readouterr().out)
    assert remote["status"] == local["status"] and (code == 0) == (local_code == 0)
    assert remote["target"] == local["target"] and remote["reason"] == local["reason"]
    assert remote["rejected"] == local["rejected"]
    assert remote["status"] == "ok" and len(remote["grasps"]) == len(local["grasps"]) >= 1
    for a, b in zip(remote["grasps"], local["grasps"], strict=True):
        np.testing.assert_allclose(a["contacts"], b["contacts"], atol=1e-6)
        np.testing.assert_allclose(a["pose"], b["pose"], atol=1e-6)
        assert a["quality"] == pytest.approx(b["quality"], abs=1e-6)
        assert a["width"] == pytest.approx(b["width"], abs=1e-6)


def test_the_object_set_is_every_mesh_file_of_a_directory_with_or_without_our_kinds(tmp_path):
    import trimesh

    from graspsearch.bench.objectset import builtin_parts

    trimesh.creation.box(extents=(20, 30, 40)).export(tmp_path / "brick.stl")
    trimesh.creation.icosphere(radius=15).export(tmp_path / "ball.ply")
    alone = object_set(tmp_path, units="mm", builtin=False)
    assert [p.name for p in alone] == ["ball", "brick"]
    assert np.allclose(np.sort(alone[1].mesh.extents), (0.02, 0.03, 0.04))  # millimetres read as such
    both = object_set(tmp_path, units="mm")
    assert [p.name for p in both] == [p.name for p in builtin_parts()] + ["ball", "brick"]
