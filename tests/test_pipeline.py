"""Constraints (step E) and the whole pipeline: poses from contact pairs, collision and reachability
verdicts, forward kinematics at the returned joints, and grasps on a heap checked independently."""

import numpy as np
import pytest
import trimesh

from graspsearch import objects
from graspsearch.collision import SceneCollider
from graspsearch.constraints import Constraints, approach_directions, grasp_poses, pregrasp_poses
from graspsearch.gripper import Gripper
from graspsearch.mesh import Mesh
from graspsearch.pipeline import Planner
from graspsearch.result import REJECT_REASONS

G = Gripper()


@pytest.fixture(scope="module")
def planner():
    return Planner()


def _box(size, centre):
    b = trimesh.creation.box(size)
    b.apply_translation(centre)
    return b


def test_approach_directions_are_perpendicular_unit_and_never_from_below():
    rng = np.random.default_rng(1)
    for _ in range(20):
        c = rng.normal(size=(2, 3)) * 0.03
        y = (c[1] - c[0]) / np.linalg.norm(c[1] - c[0])
        d = approach_directions(c, away=rng.normal(size=3), mean_normal=rng.normal(size=3))
        assert len(d) >= 3
        np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-9)
        assert np.abs(d @ y).max() < 1e-9
        assert d[:, 2].max() <= 1e-9
        # the first is "from above": the steepest downward direction perpendicular to the closing axis
        assert d[0, 2] == pytest.approx(-np.sqrt(1 - y[2] ** 2), abs=1e-9)


def test_grasp_poses_follow_the_tool_convention():
    c = np.array([[0.01, -0.02, 0.04], [0.02, 0.03, 0.05]])
    d = approach_directions(c)
    poses = grasp_poses(c, d)
    for m in poses:
        r = m[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        half = 0.5 * np.linalg.norm(c[1] - c[0])
        np.testing.assert_allclose(m[:3, 3] - half * r[:, 1], c[0], atol=1e-12)  # finger 1 at -y
        np.testing.assert_allclose(m[:3, 3] + half * r[:, 1], c[1], atol=1e-12)
    pre = pregrasp_poses(poses, 0.06)
    np.testing.assert_allclose(pre[:, :3, 3], poses[:, :3, 3] - 0.06 * poses[:, :3, 2])


def test_grasp_inside_a_gap_narrower_than_the_fingers_is_collision():
    # 4 cm box with neighbours 6 mm away along y (the fingers are 12 mm thick); along x it is free
    target = _box((0.04, 0.04, 0.05), (0, 0, 0.025))
    sides = [_box((0.04, 0.04, 0.05), (0, s * 0.046, 0.025)) for s in (-1, 1)]
    collider = SceneCollider.from_meshes([target, *sides], 0.0)
    check = Constraints(G, collider, arm=None)
    across = check.check_pair(np.array([[0, -0.02, 0.035], [0, 0.02, 0.035]]))
    along = check.check_pair(np.array([[-0.02, 0, 0.035], [0.02, 0, 0.035]]))
    assert not across.ok and across.reason == "collision"
    assert across.placement is None and across.tally.approaches >= 8 and across.tally.collision_free == 0
    assert along.ok and along.tally.collision_free >= 1
    assert not collider.collides(G, along.placement.pose[None], along.placement.width)[0]


def test_contacts_wider_than_the_gripper_are_outside_opening():
    check = Constraints(G, SceneCollider.from_meshes([], 0.0), arm=None)
    v = check.check_pair(np.array([[0.0, -0.05, 0.05], [0.0, 0.05, 0.05]]))
    assert not v.ok and v.reason == "outside_opening"


def test_fk_at_returned_joints_matches_the_gripper_pose(planner):
    plan = planner.plan_mesh(objects.box(), k=3, rng=np.random.default_rng(0))
    assert plan.status == "ok" and len(plan.grasps) == 3
    qs = [g.quality for g in plan.grasps]
    assert qs == sorted(qs, reverse=True)
    for g in plan.grasps:
        assert g.joints.shape == (6,) and g.pregrasp_joints.shape == (6,)
        for q, pose in ((g.joints, g.pose), (g.pregrasp_joints, g.pregrasp)):
            reached = planner.arm.fk(q)
            assert np.linalg.norm(reached[:3, 3] - pose[:3, 3]) < 1e-4
            assert np.abs(reached[:3, :3] - pose[:3, :3]).max() < 1e-3
        d = np.linalg.norm(g.contacts[1] - g.contacts[0])
        assert g.width == pytest.approx(d + G.clearance)
        assert set(g.features) == set(g.primary) and g.quality >= 0.95
        assert np.prod(list(g.features.values())) == pytest.approx(g.quality, rel=1e-6)
        assert g.flat_contacts is True  # a part's own faces give every contact its normal cone


def test_target_outside_the_workspace_is_unreachable(planner):
    m = objects.box()
    far = Mesh.from_arrays(m.vertices + np.array([2.0, 0.0, 0.0]), m.faces, base_z=m.base_z)
    plan = planner.plan_mesh(far, k=1)
    assert plan.status == "not_graspable" and plan.grasps == ()
    assert set(plan.rejected) == set(REJECT_REASONS)
    assert plan.rejected["unreachable"] >= 1 and plan.rejected["collision"] == 0
    assert "unreachable" in plan.reason


def test_without_an_arm_no_joints_and_no_unreachable():
    plan = Planner(arm=None).plan_mesh(objects.cylinder(), k=2)
    assert plan.status == "ok"
    assert all(g.joints.size == 0 and g.pregrasp_joints.size == 0 for g in plan.grasps)
    assert plan.rejected["unreachable"] == 0


def test_obstacles_are_avoided():
    # a cylinder boxed in on all four sides at 6 mm: no approach fits
    m = objects.cylinder()
    walls = [_box((0.2, 0.04, 0.12), (0, s * 0.051, 0.06)) for s in (-1, 1)]
    walls += [_box((0.04, 0.2, 0.12), (s * 0.051, 0, 0.06)) for s in (-1, 1)]
    plan = Planner(arm=None).plan_mesh(m, k=1, obstacles=walls)
    assert plan.status == "not_graspable"
    assert plan.rejected["collision"] >= 1 and "collision" in plan.reason


def test_bad_configuration_errors():
    with pytest.raises(ValueError, match="URDF file not found"):
        Planner(urdf="/nonexistent/arm.urdf")
    with pytest.raises(ValueError, match="tool_frame"):
        Planner(tool_frame="no_such_frame")
    with pytest.raises(ValueError, match="gripper file not found"):
        Planner(gripper="/nonexistent/gripper.json")
    with pytest.raises(ValueError, match="k must be"):
        Planner(arm=None).plan_mesh(objects.box(), k=0)


@pytest.fixture(scope="module")
def heap_and_views():
    from graspsearch.heap import make_heap
    from graspsearch.sensors import simulate_views

    rng = np.random.default_rng(7)
    heap = make_heap(4, rng)
    return heap, [v for v, _ in simulate_views(heap, rng)]


def test_pipeline_on_a_fixed_heap_passes_the_independent_check(heap_and_views):
    from dataclasses import replace

    from graspsearch.bench.grasps import independent_collision_free
    from graspsearch.search import TabuParams

    heap, views = heap_and_views
    planner = Planner(tabu=replace(TabuParams(), q_min=0.5))
    plan = planner.plan(views, k=2, rng=np.random.default_rng(0))
    assert plan.status == "ok", plan.reason
    assert set(plan.timings_ms) == {"triangulate", "merge", "segment", "search", "constraints", "total"}
    assert plan.timings_ms["total"] >= plan.timings_ms["search"] + plan.timings_ms["segment"]
    assert plan.target == plan.objects[0].id
    assert not plan.reason.startswith("found in round")  # the first round: contacts with their cones
    for g in plan.grasps:
        assert g.object_id == plan.target and g.quality >= 0.5 and g.flat_contacts is True
        assert independent_collision_free(heap, planner.gripper, g)
        assert np.linalg.norm(planner.arm.fk(g.joints)[:3, 3] - g.pose[:3, 3]) < 1e-4
        # the contacts lie on the ground-truth surface of one object (within the reconstruction error)
        d = [np.abs(trimesh.proximity.signed_distance(o.mesh, g.contacts)).max() for o in heap.objects]
        assert min(d) < 0.004


def test_target_by_rank_and_by_point(heap_and_views):
    _, views = heap_and_views
    planner = Planner(arm=None)
    first = planner.plan(views, k=1, target=1)
    assert first.target == first.objects[1].id
    c = first.objects[2].centroid
    by_point = planner.plan(views, k=1, target=c)
    assert by_point.target == first.objects[2].id
    with pytest.raises(ValueError, match="target rank"):
        planner.plan(views, target=len(first.objects))
    with pytest.raises(ValueError, match="target must be"):
        planner.plan(views, target=(np.nan, 0, 0))


def test_fallback_grasps_the_next_free_object_only_when_the_selected_one_fails(heap_and_views):
    _, views = heap_and_views
    strict = Planner(arm=None, fallback=0).plan(views, k=1)
    assert strict.target == strict.objects[0].id
    plan = Planner(arm=None, fallback=2).plan(views, k=1)
    if strict.status == "ok":
        assert plan.target == strict.target and plan.status == "ok"
    else:
        free = [o.id for o in plan.objects[1:] if not o.supports][:2]
        assert plan.target in [strict.target, *free]
        assert f"object {strict.target}:" in plan.reason
    with pytest.raises(ValueError, match="fallback"):
        Planner(arm=None, fallback=-1)


def test_arm_links_blocked_by_a_wall_make_the_grasp_unreachable():
    from graspsearch.constraints import ConstraintParams
    from graspsearch.search import TabuParams

    # a wall between the arm's base (behind -x) and the object, well above and behind the gripper's reach
    wall = _box((0.02, 1.2, 0.75), (-0.2, 0.0, 0.25 + 0.375))
    m = objects.box()
    # one check per prominent optimum: every optimum the search offers is unreachable past the wall (the
    # pairs of their basins a few millimetres away may still be reached)
    single = TabuParams(basin_checks=0)
    blocked = Planner(tabu=single, part_tabu=single).plan_mesh(m, k=1, obstacles=[wall])
    assert blocked.status == "not_graspable" and blocked.rejected["unreachable"] >= 1
    unchecked = Planner(tabu=single, part_tabu=single, constraints=ConstraintParams(check_links=False))
    assert unchecked.plan_mesh(m, k=1, obstacles=[wall]).status == "ok"


def test_independent_check_catches_a_colliding_grasp(heap_and_views):
    from dataclasses import replace

    from graspsearch.bench.grasps import independent_collision_free

    heap, _ = heap_and_views
    plan = Planner(arm=None).plan_mesh(objects.box(), k=1)
    g = plan.grasps[0]
    # move the grasp onto the centre of a ground-truth object, fingers closed tighter than it is wide
    pose = g.pose.copy()
    pose[:3, 3] = heap.objects[0].mesh.centroid
    assert not independent_collision_free(heap, G, replace(g, pose=pose, width=0.01))
    # and far away from everything, above the plane, it is free
    pose[:3, 3] = (2.0, 2.0, 0.2)
    assert independent_collision_free(heap, G, replace(g, pose=pose))


def test_planner_from_plain_config(tmp_path):
    from graspsearch.pipeline import PlannerConfig

    p = tmp_path / "g.json"
    p.write_text('{"max_opening": 0.1, "palm_size": [0.065, 0.14, 0.1]}')
    pl = Planner.from_config(PlannerConfig(gripper=str(p), reachability=False))
    assert pl.arm is None and pl.gripper.max_opening == 0.1
    assert pl.quality.max_opening == pytest.approx(0.1 - pl.gripper.clearance)
    base = np.eye(4)
    base[:3, 3] = (0.0, -0.5, 0.0)
    pl = Planner.from_config(PlannerConfig(world_M_base=base.tolist()))
    np.testing.assert_allclose(pl.arm.world_M_base, base)


def test_plan_scene_returns_the_plan_and_the_scene_it_was_made_on(heap_and_views):
    from graspsearch.merge import merge_views
    from graspsearch.segment import segment

    _, views = heap_and_views
    planner = Planner(arm=None)
    res = planner.plan_scene(views, k=2, rng=np.random.default_rng(3))
    plain = planner.plan(views, k=2, rng=np.random.default_rng(3))
    assert res.plan.status == plain.status == "ok" and res.plan.target == plain.target
    for a, b in zip(res.plan.grasps, plain.grasps, strict=True):
        np.testing.assert_array_equal(a.contacts, b.contacts)
    seg = res.segmentation
    again = segment(merge_views(views).mesh)
    np.testing.assert_array_equal(seg.scene.vertices, again.scene.vertices)
    np.testing.assert_array_equal(seg.labels, again.labels)
    assert [o.info.id for o in seg.objects] == [o.id for o in res.plan.objects]
    # the grasps' contacts are data points of the target's segment
    target = seg.by_id(res.plan.target)
    for g in res.plan.grasps:
        assert (seg.labels[target.vertex_ids[g.vertices]] == res.plan.target).all()
        assert np.linalg.norm(target.mesh.vertices[g.vertices] - g.contacts, axis=1).max() < 0.004


def test_bench_grasps_reports_the_rank0_fraction_apart_from_the_fallback():
    from graspsearch.bench.grasps import KEYS, measure

    with_fb = measure(3, seed=5, planner=Planner(arm=None, fallback=2))
    without = measure(3, seed=5, planner=Planner(arm=None, fallback=0))
    assert tuple(with_fb) == KEYS and "graspable_fraction_rank0" in KEYS
    # without a fallback both fractions are the same; the fallback only adds heaps, never the rank-0 ones
    assert without["graspable_fraction"] == without["graspable_fraction_rank0"]
    assert with_fb["graspable_fraction_rank0"] == without["graspable_fraction_rank0"]
    assert with_fb["graspable_fraction"] >= with_fb["graspable_fraction_rank0"]
    assert with_fb["objects_tried"] == 3 and with_fb["independent_collision_free"] == 1.0


def _first_search_refused(monkeypatch) -> list[int]:
    """Make the pipeline's first tabu search find nothing the hand can take (every optimum it offers is
    refused for collision) and the later ones run as they would; the vertex count of each searched
    surface is appended to the list returned."""
    import graspsearch.pipeline as pipeline
    from graspsearch.search import Verdict

    sizes: list[int] = []
    real = pipeline.tabu_search

    def first_refuses(mesh, quality, params, *, check, rng):
        sizes.append(mesh.n_vertices)
        if len(sizes) == 1:
            check = lambda m, i, j: Verdict(False, "collision")  # noqa: E731
        return real(mesh, quality, params, check=check, rng=rng)

    monkeypatch.setattr(pipeline, "tabu_search", first_refuses)
    return sizes


def test_a_finer_resampling_is_searched_when_the_coarse_one_has_no_grasp(monkeypatch):
    from graspsearch.bench.grasps import independent_collision_free
    from graspsearch.heap import make_heap
    from graspsearch.pipeline import ResampleParams
    from graspsearch.sensors import simulate_views

    rng = np.random.default_rng([0, 3])
    heap = make_heap(5, rng)
    views = [v for v, _ in simulate_views(heap, rng)]
    # the first search (on the coarse resampling) finds nothing the hand can take: every optimum it
    # offers is refused; the second must run on the finer resampling and its grasp is real
    sizes = _first_search_refused(monkeypatch)
    coarse = ResampleParams(vertices=300, retry_vertices=900)  # the objects here have about 1 000 vertices
    planner = Planner(fallback=0, resample=coarse)
    twice = planner.plan(views, k=1, rng=np.random.default_rng(1))
    assert len(sizes) == 2 and abs(sizes[0] - 300) < 0.3 * 300
    assert sizes[1] > 2 * sizes[0]
    assert twice.status == "ok", twice.reason
    assert twice.target == twice.objects[0].id
    # the refusals of the first search are counted with the second's
    assert twice.rejected["collision"] >= 1
    g = twice.grasps[0]
    assert g.quality >= planner.tabu.q_min and independent_collision_free(heap, planner.gripper, g)
    # without retry_vertices there is no second search
    sizes.clear()
    once = Planner(fallback=0, resample=ResampleParams(vertices=300, retry_vertices=0, scene_rounds=1)).plan(
        views, k=1, rng=np.random.default_rng(1)
    )
    assert len(sizes) == 1 and once.status == "not_graspable" and once.rejected["collision"] >= 1
    with pytest.raises(ValueError, match="retry_vertices"):
        ResampleParams(retry_vertices=-1)


def test_every_free_object_is_tried_in_turn_and_a_time_budget_stops_the_turns(heap_and_views):
    from graspsearch.pipeline import UNTRIED, ResampleParams
    from graspsearch.search import TabuParams

    _, views = heap_and_views
    hopeless = TabuParams(q_min=1.0, max_iter=60)  # nothing reaches q = 1: every object is refused
    plan = Planner(arm=None, tabu=hopeless).plan(views, k=1)
    free = [plan.objects[0].id, *(o.id for o in plan.objects[1:] if not o.supports)]
    assert plan.status == "not_graspable" and len(free) >= 2
    for oid in free:  # each free object's own reason, in order
        assert f"object {oid}:" in plan.reason
    assert UNTRIED not in plan.reason
    # q = 1 needs exactly opposed normals: no pair of these scans has them, as the screen says of every
    # object before its search (nothing was searched, so no optimum was refused)
    assert plan.reason.count("no vertex pair reaches q_min=1.0") >= len(free)
    assert sum(plan.rejected.values()) == 0 and plan.search.n_iter == 0
    # a budget that has run out once the first object is searched: the others are named as untried
    short = Planner(arm=None, tabu=hopeless).plan(views, k=1, budget_s=1e-6)
    assert short.status == "not_graspable" and short.target == free[0]
    assert f"{len(free) - 1} more free object(s) {UNTRIED} of 1e-06 s" in short.reason
    # one object asked for: its first round always runs, the later rounds the budget leaves out are named
    # too (a service does not cache such a plan)
    one = Planner(arm=None, tabu=hopeless).plan(views, k=1, target=0, budget_s=1e-6)
    left = ResampleParams().scene_rounds - 1
    assert one.status == "not_graspable"
    assert one.reason.endswith(f"; {left} more round(s) {UNTRIED} of 1e-06 s")
    with pytest.raises(ValueError, match="budget_s"):
        Planner(arm=None).plan(views, k=1, budget_s=0)


def test_a_best_grasp_below_scene_q_good_makes_the_next_free_objects_be_searched_too(
    heap_and_views, monkeypatch
):
    from graspsearch.pipeline import ResampleParams

    _, views = heap_and_views
    searched: list[tuple[int, object]] = []  # (object id, its plan) in the order searched
    real_plan_object = Planner._plan_object

    def recorded(self, *a, **kw):
        pl = real_plan_object(self, *a, **kw)
        searched.append((a[2], pl))
        return pl

    monkeypatch.setattr(Planner, "_plan_object", recorded)
    first = Planner(arm=None, resample=ResampleParams(scene_q_good=None)).plan(
        views, k=1, rng=np.random.default_rng(3)
    )
    assert first.status == "ok" and "scene_q_good" not in first.reason
    assert [oid for oid, _ in searched][-1] == first.target  # the first object with a grasp, no further
    assert [pl.status for _, pl in searched[:-1]] == ["not_graspable"] * (len(searched) - 1)
    # nothing reaches q = 1: every free object of the round is searched, and the best grasp of all is taken
    searched.clear()
    best = Planner(arm=None, resample=ResampleParams(scene_q_good=1.0)).plan(
        views, k=1, rng=np.random.default_rng(3)
    )
    free = [best.objects[0].id, *(o.id for o in best.objects[1:] if not o.supports)]
    assert len(free) >= 2 and [oid for oid, _ in searched] == free
    ok = [(pl.grasps[0].quality, oid) for oid, pl in searched if pl.status == "ok"]
    assert len(ok) >= 2, "the heap needs two graspable free objects"
    assert best.status == "ok" and best.grasps[0].quality == max(ok)[0] and best.target == max(ok)[1]
    assert best.reason.startswith("no free object has a grasp of q >= scene_q_good 1;")
    # its time runs until the last search ended, also when that was another object's
    assert best.timings_ms["total"] == max(pl.timings_ms["total"] for _, pl in searched)
    for q, oid in ok:  # the objects passed over, each with its best grasp's quality
        assert (f"object {oid}'s q {q:.4f}" in best.reason) == (oid != best.target)
    # at 0 every grasp is good enough: the first object with one is taken, as without the setting
    searched.clear()
    again = Planner(arm=None, resample=ResampleParams(scene_q_good=0.0)).plan(
        views, k=1, rng=np.random.default_rng(3)
    )
    assert again.target == first.target and again.grasps[0].quality == first.grasps[0].quality
    for bad in (1.5, -0.1, True, "0.96"):
        with pytest.raises(ValueError, match="scene_q_good"):
            ResampleParams(scene_q_good=bad)


def test_best_last_moves_the_best_graspable_plan_to_the_end_unless_the_last_is_good():
    from types import SimpleNamespace

    from graspsearch.pipeline import _best_last

    def plan(q):
        if q is None:
            return SimpleNamespace(status="not_graspable", grasps=())
        return SimpleNamespace(status="ok", grasps=(SimpleNamespace(quality=q),))

    a, b, c, d = plan(None), plan(0.955), plan(0.952), plan(None)
    assert _best_last([a, b, c, d], 0.96) == [a, c, d, b]  # the best of those short of 0.96, last
    good = plan(0.97)
    assert _best_last([a, b, good], 0.96) == [a, b, good]  # the search stopped at a good one
    assert _best_last([a, d], 0.96) == [a, d]  # nothing graspable: as it was
    assert _best_last([b, c], None) == [b, c]
    same = plan(0.955)
    assert _best_last([b, same, c], 0.96) == [same, c, b]  # of equal ones, the first tried


def test_later_rounds_search_every_free_object_again_from_fresh_starts_without_cones(
    heap_and_views, monkeypatch
):
    from dataclasses import replace

    import graspsearch.pipeline as pipeline
    from graspsearch.pipeline import ResampleParams
    from graspsearch.search import TabuParams

    _, views = heap_and_views
    hopeless = TabuParams(q_min=1.0, max_iter=60, screen=False)  # every round searches, and refuses
    cones_seen = []
    real_search_mesh = pipeline.search_mesh

    def recording(mesh, params=None, data=None):
        cones_seen.append(params.ring_cones)
        return real_search_mesh(mesh, params, data)

    monkeypatch.setattr(pipeline, "search_mesh", recording)
    rounds = ResampleParams().scene_rounds
    assert rounds >= 3
    plan = Planner(arm=None, tabu=hopeless).plan(views, k=1)  # every round, the first with the cones
    free = [plan.objects[0].id, *(o.id for o in plan.objects[1:] if not o.supports)]
    later = [f"; round {r} from fresh starts, without the normal cones: " for r in range(2, rounds + 1)]
    assert f"; round {rounds + 1} " not in plan.reason and all(plan.reason.count(w) == 1 for w in later)
    texts, rest = [], plan.reason
    for w in later:
        head, rest = rest.split(w)
        texts.append(head)
    texts.append(rest)
    for text in texts:  # every free object once in each round
        for oid in free:
            assert text.count(f"object {oid}:") == 1
    n = len(free)
    assert len(cones_seen) >= rounds * n and cones_seen[:n] == [True] * n and not any(cones_seen[-n:])
    one = Planner(arm=None, tabu=hopeless, resample=ResampleParams(scene_rounds=1)).plan(views, k=1)
    assert "round 2" not in one.reason
    assert sum(plan.rejected.values()) > sum(one.rejected.values())
    # the first round finds nothing (q_min 1), the second searches with the real threshold: a grasp
    objects_searched = []
    real_search, real_plan_object = pipeline.tabu_search, Planner._plan_object

    def counted(self, *a, **kw):
        objects_searched.append(a[2])  # the object id
        return real_plan_object(self, *a, **kw)

    def first_round_hopeless(mesh, qp, params, **kw):
        hopeless = len(objects_searched) <= len(free)
        return real_search(mesh, qp, replace(params, q_min=1.0) if hopeless else params, **kw)

    monkeypatch.setattr(Planner, "_plan_object", counted)
    monkeypatch.setattr(pipeline, "tabu_search", first_round_hopeless)
    two = ResampleParams(scene_rounds=2, cone_rounds=0)
    found = Planner(arm=None, tabu=TabuParams(max_iter=300), resample=two).plan(views, k=1)
    assert found.status == "ok" and found.reason.startswith("found in round 2 from fresh starts (before: ")
    assert all(g.flat_contacts is False for g in found.grasps)  # no round searched with the cones
    assert objects_searched[:n] == free and objects_searched[n] == free[0]
    with pytest.raises(ValueError, match="cone_rounds"):
        ResampleParams(cone_rounds=-1)


def test_normals_fitted_to_the_full_resolution_pixels_lean_less_near_edges(monkeypatch):
    import dataclasses

    import graspsearch.pipeline as pipeline
    from graspsearch.bench.scene import truth_labels
    from graspsearch.heap import Heap, HeapObject
    from graspsearch.merge import dense_points, merge_views
    from graspsearch.pipeline import ResampleParams, search_mesh
    from graspsearch.segment import segment
    from graspsearch.sensors import simulate_views

    # a box turned on the table: its steep sides are what a two-finger grasp touches
    box = trimesh.creation.box(extents=(0.05, 0.035, 0.04))
    box.apply_transform(trimesh.transformations.rotation_matrix(0.5, (0, 0, 1)))
    box.apply_translation((0.0, 0.0, 0.02))
    heap = Heap(objects=(HeapObject(id=1, mesh=box, kind="box"),))
    rendered = simulate_views(heap, np.random.default_rng(11))
    merged = merge_views([v for v, _ in rendered])
    truth = truth_labels(merged, [lab for _, lab in rendered])
    obj = max(segment(merged.mesh).objects, key=lambda o: (truth[o.vertex_ids] == 1).sum())
    pts, owner = dense_points(merged, obj.vertex_ids)
    dense = (pts, obj.mesh.normals[owner])
    p = ResampleParams()

    def side_errors(sm):
        _, _, face = trimesh.proximity.closest_point(box, sm.vertices)
        true = box.face_normals[face]
        side = np.abs(true[:, 2]) < 0.5
        return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", sm.normals, true), -1, 1)))[side]

    sparse_err = side_errors(search_mesh(obj.mesh, p))
    calls = []
    real = pipeline.fitted_normals
    monkeypatch.setattr(pipeline, "fitted_normals", lambda *a: calls.append(len(a[2])) or real(*a))
    fine = search_mesh(obj.mesh, p, dense)
    dense_err = side_errors(fine)
    # the same 32 neighbours span a smaller patch: near the edges (the worst tenth) the fits lean much
    # less over them, inside a face they are a little noisier (3 degrees against 2)
    assert np.percentile(dense_err, 90) < 0.8 * np.percentile(sparse_err, 90)
    assert np.median(dense_err) < 4.0
    assert calls == [len(pts)]  # fitted to the dense points
    # the next round reuses the fit (cones or not); other data is fitted anew
    again = search_mesh(obj.mesh, dataclasses.replace(p, ring_cones=True), dense)
    np.testing.assert_array_equal(again.normals, fine.normals)
    assert calls == [len(pts)] and again.normal_cone.max() > 0 and fine.normal_cone.max() == 0
    search_mesh(obj.mesh, p, (pts[::2].copy(), dense[1][::2].copy()))
    assert calls == [len(pts), len(pts[::2])]
    # without dense data the fit to the vertices is kept too
    search_mesh(obj.mesh, p)
    search_mesh(obj.mesh, p)
    assert calls == [len(pts), len(pts[::2]), obj.mesh.n_vertices]
    with pytest.raises(ValueError, match="normal_same_side_cos"):
        ResampleParams(normal_same_side_cos=1.0)


def test_ring_cones_are_half_the_widest_angle_to_a_neighbour():
    from graspsearch.pipeline import ring_cones

    # a path 0 - 1 - 2 whose normals turn by 30 and 60 degrees
    a = np.radians([0.0, 30.0, 90.0])
    nrm = np.column_stack([np.sin(a), np.zeros(3), np.cos(a)])
    indptr, indices = np.array([0, 1, 3, 4]), np.array([1, 0, 2, 1])
    np.testing.assert_allclose(np.degrees(ring_cones(nrm, indptr, indices)), [15.0, 30.0, 30.0])


def test_same_side_refit_keeps_a_normal_near_an_edge_on_its_own_face():
    from graspsearch.pipeline import fitted_normals

    # noisy samples 2 mm apart of a box edge: the top z = 0 (x < 0) and the side x = 0 (z < 0), 1 mm noise
    rng = np.random.default_rng(3)
    g = np.arange(-0.02, 0.0, 0.002) + 0.001
    y = np.arange(-0.01, 0.0101, 0.002)
    top = np.array([(x, yy, 0.0) for x in g for yy in y])
    side = np.array([(0.0, yy, z) for z in g for yy in y])
    pts = np.concatenate([top, side]) + rng.normal(scale=0.0005, size=(len(top) + len(side), 3))
    orient = np.concatenate(
        [np.tile([0.0, 0.0, 1.0], (len(top), 1)), np.tile([1.0, 0.0, 0.0], (len(side), 1))]
    )
    # the side's points 3 and 5 mm below the edge, mid-way along it (nearer than the noise allows, a
    # point's side is not known)
    q = np.flatnonzero((np.abs(side[:, 1]) < 1e-9) & (side[:, 2] < -0.002) & (side[:, 2] > -0.006)) + len(top)
    plain = fitted_normals(pts[q], orient[q], pts, 32)
    refit = fitted_normals(pts[q], orient[q], pts, 32, orient, 0.8)
    tilt = np.degrees(np.arccos(np.clip(plain[:, 0], -1, 1)))
    kept = np.degrees(np.arccos(np.clip(refit[:, 0], -1, 1)))
    assert tilt.max() > 25.0  # the plain fit leans towards the top face (30 degrees 3 mm from the edge)
    assert (kept < 10.0).all() and (tilt > 2.5 * kept).all()  # the refit leans a third as much


def _part_mesh(tm: trimesh.Trimesh) -> Mesh:
    """A trimesh as a search mesh resting on z = 0."""
    tm = tm.copy()
    tm.apply_translation([0.0, 0.0, -tm.vertices[:, 2].min()])
    return Mesh.from_arrays(tm.vertices, tm.faces, tm.vertex_normals, base_z=0.0)


def _true_min_width(v: np.ndarray, n: int = 200_000, seed: int = 0) -> float:
    """The smallest width of points ``v`` over ``n`` random directions (an upper bound of the true one)."""
    d = np.random.default_rng(seed).normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    p = v @ d.T
    return float((p.max(axis=0) - p.min(axis=0)).min())


def test_hand_fit_bound_is_below_the_true_width_of_random_convex_parts():
    from scipy.spatial.transform import Rotation

    from graspsearch.pipeline import hand_fit

    rng = np.random.default_rng(3)
    g = Gripper()
    for _ in range(12):
        pts = rng.normal(size=(40, 3)) * rng.uniform(0.02, 0.08, size=3)
        hull = trimesh.convex.convex_hull(Rotation.random(random_state=rng).apply(pts))
        fit = hand_fit(_part_mesh(hull), g)
        true = _true_min_width(np.asarray(hull.vertices))
        # bound <= the true smallest width <= this estimate; a measured width is never below the truth
        assert fit.width_bound <= true + 1e-12 and fit.width_bound <= fit.width
        assert fit.width >= true - 5e-4
        assert fit.solidity == pytest.approx(1.0)
        assert fit.fits == (fit.width_bound <= g.max_contact_distance)


def test_a_convex_part_wider_than_the_hand_is_refused_before_the_search():
    from graspsearch.pipeline import hand_fit

    g = Gripper()
    cube = _part_mesh(trimesh.creation.box((0.1, 0.1, 0.1)).subdivide().subdivide())
    plan = Planner(arm=None).plan_mesh(cube, k=3)
    assert plan.status == "not_graspable" and plan.grasps == ()
    assert plan.rejected == {**dict.fromkeys(REJECT_REASONS, 0), "too_wide": 1}
    assert plan.search.n_iter == 0 and plan.timings_ms["total"] < 200
    fit = hand_fit(cube, g)
    assert 0.0750 < fit.width_bound <= 0.1 and fit.width == pytest.approx(0.1, abs=1e-9)
    assert f"{fit.width:.4f} m across" in plan.reason and f"{g.max_contact_distance:.4f} m" in plan.reason
    # just narrower than the hand takes: searched, and grasped across its narrow side
    slab = _part_mesh(trimesh.creation.box((0.07, 0.12, 0.1)).subdivide().subdivide())
    assert hand_fit(slab, g).fits
    assert Planner(arm=None).plan_mesh(slab, k=1).status == "ok"


def test_a_wide_part_that_is_not_convex_is_left_to_the_search():
    from graspsearch.pipeline import CONVEX_SOLIDITY, hand_fit

    # a 0.12 m ring (torus) lying flat: wider than the hand everywhere but through its tube
    ring = _part_mesh(trimesh.creation.torus(0.05, 0.012))
    fit = hand_fit(ring, Gripper())
    assert fit.fits and fit.solidity < CONVEX_SOLIDITY
    # an L of two 0.1 m bars: the hull is wider than the hand in every direction, the part is not convex
    bar = trimesh.creation.box((0.1, 0.03, 0.1))
    other = bar.copy()
    other.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 0, 1]))
    other.apply_translation([0.035, 0.035, 0.0])
    ell = trimesh.util.concatenate([bar, other])
    fit = hand_fit(_part_mesh(ell), Gripper())
    assert fit.fits


def test_a_part_without_a_grasp_is_searched_again_on_a_finer_surface(monkeypatch, tmp_path):
    from graspsearch.meshfile import load_part, refine_part
    from graspsearch.pipeline import ResampleParams

    box = trimesh.creation.box((0.05, 0.04, 0.06))
    box.export(tmp_path / "box.obj")
    part = load_part(tmp_path / "box.obj", units="m").mesh
    fine = refine_part(part, part.mean_edge)
    # the refined surface: more vertices, every one on the box's faces, the same base plane and cog
    assert fine.n_vertices > 2 * part.n_vertices
    half = np.array([0.025, 0.02, 0.03])
    rel = np.abs(fine.vertices - (part.vertices.min(axis=0) + half))
    assert (rel <= half + 1e-9).all() and (np.isclose(rel, half, atol=1e-9).any(axis=1)).all()
    assert fine.base_z == part.base_z and np.array_equal(fine.cog, part.cog)
    assert np.allclose(np.linalg.norm(fine.normals, axis=1), 1.0)
    sizes = _first_search_refused(monkeypatch)
    # without the check of the opposed pairs the search left, which would find the grasp on the part itself
    plan = Planner(arm=False, part_sweep=0).plan_mesh(part, k=1, rng=np.random.default_rng(0))
    assert sizes == [part.n_vertices, fine.n_vertices]
    assert plan.status == "ok" and plan.rejected["collision"] >= 1, plan.reason
    assert "finer surface" in plan.reason
    g = plan.grasps[0]
    # the contact vertices are named in the part's own mesh, nearest the contacts
    d = np.linalg.norm(part.vertices[g.vertices] - g.contacts, axis=1)
    assert (d <= part.mean_edge).all() and g.vertices.max() < part.n_vertices
    sizes.clear()
    off = Planner(arm=False, part_sweep=0, resample=ResampleParams(part_retry_edge=0.0))
    assert off.plan_mesh(part, k=1, rng=np.random.default_rng(0)).status == "not_graspable"
    assert sizes == [part.n_vertices]
    with pytest.raises(ValueError, match="part_retry_edge"):
        ResampleParams(part_retry_edge=-1.0)


def test_a_part_with_no_grasp_says_the_pairs_at_q_min_were_checked_too():
    from graspsearch.pipeline import PART_SWEEP
    from graspsearch.search import TabuParams

    # a box in a closed case 3 mm around it: no finger fits in, every pair the search or the sweep offers
    # collides
    m = objects.box()
    lo, hi = m.vertices.min(axis=0), m.vertices.max(axis=0)
    c, e, gap, t = (lo + hi) / 2, hi - lo, 0.003, 0.005
    case = [_box((e[0] + 2 * (gap + t), e[1] + 2 * (gap + t), t), (c[0], c[1], hi[2] + gap + t / 2))]
    for ax in (0, 1):
        for side in (-1, 1):
            ext = [e[0] + 2 * (gap + t), e[1] + 2 * (gap + t), e[2] + gap]
            ext[ax] = t
            pos = [c[0], c[1], lo[2] + (e[2] + gap) / 2]
            pos[ax] = c[ax] + side * (e[ax] / 2 + gap + t / 2)
            case.append(_box(tuple(ext), tuple(pos)))
    quick = TabuParams(max_iter=150)
    plan = Planner(arm=None, part_tabu=quick).plan_mesh(m, k=1, obstacles=case)
    assert plan.status == "not_graspable" and plan.rejected["collision"] >= 1
    assert plan.reason.count(f"0 from the {PART_SWEEP} best pairs at q_min checked after the search") == 2
    none = Planner(arm=None, part_tabu=quick, part_sweep=0).plan_mesh(m, k=1, obstacles=case)
    assert none.status == "not_graspable" and "pairs at q_min checked" not in none.reason
