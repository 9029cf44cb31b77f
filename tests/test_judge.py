"""The independent grasp judge and its oracle (graspsearch.bench.judge) on meshes built here, whose
contacts, normals and friction needs are known in closed form, and on parts of the shared object set."""

from __future__ import annotations

import ast
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from graspsearch.bench.judge import MU_GRID, Judge, OracleResult, oracle
from graspsearch.gripper import Gripper

ROOT = Path(__file__).resolve().parents[1]
OBJECTS = ROOT.parent / "shared" / "objects"
HAND = Gripper()
PLANNER_MODULES = (
    "features",
    "search",
    "constraints",
    "collision",
    "pipeline",
    "mesh",
    "meshfile",
    "gripper",
    "segment",
    "merge",
)


def tool_pose(origin, y, z) -> np.ndarray:
    """(4, 4) world_M_tool with closing axis ``y`` and approach ``z`` (made orthogonal to y)."""
    y = np.asarray(y, float) / np.linalg.norm(y)
    z = np.asarray(z, float)
    z = z - (z @ y) * y
    z /= np.linalg.norm(z)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = np.cross(y, z), y, z, origin
    return m


def box(extents, centre) -> trimesh.Trimesh:
    b = trimesh.creation.box(extents=extents)
    b.apply_translation(centre)
    return b


def cube40() -> trimesh.Trimesh:
    """A 40 mm cube resting on the table (z = 0) centred on the z axis."""
    return box((0.04, 0.04, 0.04), (0.0, 0.0, 0.02))


DOWN = (0.0, 0.0, -1.0)
# a face squeeze from above: closing along world x at 25 mm height, the pads 5 mm clear of each face
FACE_POSE = tool_pose((0.0, 0.0, 0.025), (1.0, 0.0, 0.0), DOWN)


def outer_surface(meshes_bodies, point, normal, eps=1e-6) -> bool:
    """Whether ``point`` is on the outer surface of a union of closed bodies (trimesh's own inside test):
    just outside along ``normal`` no body contains it, just inside one does."""
    out = point + eps * normal
    inn = point - eps * normal
    return not any(b.contains(out[None])[0] for b in meshes_bodies) and any(
        b.contains(inn[None])[0] for b in meshes_bodies
    )


# -- contacts, normals, friction -------------------------------------------------------------------


def test_face_squeeze_of_a_cube_is_valid_at_the_lowest_friction():
    j = Judge([cube40()], HAND).judge(FACE_POSE, 0.05)
    assert j.valid and j.reason == "" and j.kind == "" and j.collision_free
    assert j.mu == MU_GRID[0] == 0.1
    np.testing.assert_allclose(j.contacts, [[-0.02, 0.0, 0.025], [0.02, 0.0, 0.025]], atol=1e-12)
    np.testing.assert_allclose(j.normals, [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], atol=1e-12)


def test_squeeze_across_opposite_vertical_edges_needs_friction_one():
    pose = tool_pose((0.0, 0.0, 0.025), (1.0, 1.0, 0.0), DOWN)  # the diagonal through two vertical edges
    j = Judge([cube40()], HAND).judge(pose, 0.0566 + 0.01)
    assert j.mu >= 1.0 and j.mu == 1.0  # 45 degrees from either face normal: tan = 1
    assert not j.valid and j.reason == "needs friction 1.0 > 0.4" and j.kind == "friction"
    assert j.collision_free
    np.testing.assert_allclose(j.contacts, [[-0.02, -0.02, 0.025], [0.02, 0.02, 0.025]], atol=1e-12)
    # each normal is a true face normal (a face beside the edge), never the average across the edge
    assert np.all(np.isin(np.round(np.abs(j.normals), 12), (0.0, 1.0)))


@pytest.mark.parametrize("tan", [0.05, 0.15, 0.35, 0.4, 0.45, 0.72, 0.95, 1.15, 1.2, 1.25, 3.0])
def test_friction_is_the_grid_value_at_or_above_the_tangent(tan):
    """A 20 x 100 mm bar turned by atan(tan) about z, squeezed along world x through its centre: both
    contacts lie on its long faces, whose normals are atan(tan) from the closing line."""
    bar = trimesh.creation.box(extents=(0.02, 0.1, 0.04))
    bar.apply_transform(trimesh.transformations.rotation_matrix(math.atan(tan), (0, 0, 1)))
    bar.apply_translation((0.0, 0.0, 0.02))
    narrow = replace(HAND, finger_width=0.004)  # fingers that pass beside the turned bar
    j = Judge([bar], narrow).judge(FACE_POSE, 0.085)
    expect = next((m for m in MU_GRID if m >= tan - 1e-9), math.inf)
    assert j.mu == expect
    x = 0.01 / math.cos(math.atan(tan))  # where the line through the centre meets the turned faces
    np.testing.assert_allclose(j.contacts[:, 0], [-x, x], atol=1e-12)
    assert j.collision_free
    if expect <= 0.4:
        assert j.valid and j.reason == ""
    elif math.isfinite(expect):
        assert not j.valid and j.reason == f"needs friction {expect:.1f} > 0.4"
    else:
        assert not j.valid and j.reason == "needs friction above 1.2" and j.kind == "friction"


def test_a_line_that_misses_has_no_contacts():
    pose = tool_pose((0.2, 0.0, 0.025), (1.0, 0.0, 0.0), DOWN)
    j = Judge([cube40()], HAND).judge(pose, 0.05)
    assert not j.valid and j.contacts is None and j.normals is None and j.mu == math.inf
    assert j.reason == "the closing line misses the target" and j.kind == "missed" and j.collision_free


def test_fingers_opened_inside_the_part():
    """Opened to 30 mm in the middle of the 40 mm cube: no surface between the fingers, and they are
    inside it."""
    j = Judge([cube40()], HAND).judge(FACE_POSE, 0.03)
    assert not j.valid and j.contacts is None and not j.collision_free
    assert j.reason == "the fingers start inside object 0" and j.kind == "missed"


def test_two_overlapping_pieces_in_one_file_touch_on_the_outer_surface():
    """A 40 mm cube and a 60 x 20 x 20 mm bar through it, concatenated as one mesh: the bar's faces
    inside the cube are not contacts, its ends outside it are."""
    part = trimesh.util.concatenate([cube40(), box((0.06, 0.02, 0.02), (0.0, 0.0, 0.02))])
    assert part.body_count == 2 and len(part.faces) == 24
    judge = Judge([part], HAND)
    across_y = judge.judge(tool_pose((0.0, 0.0, 0.02), (0.0, 1.0, 0.0), (1.0, 0.0, -1.0)), 0.05)
    np.testing.assert_allclose(across_y.contacts, [[0.0, -0.02, 0.02], [0.0, 0.02, 0.02]], atol=1e-12)
    np.testing.assert_allclose(across_y.normals, [[0.0, -1.0, 0.0], [0.0, 1.0, 0.0]], atol=1e-12)
    assert across_y.mu == 0.1
    along_x = judge.judge(tool_pose((0.0, 0.0, 0.02), (1.0, 0.0, 0.0), DOWN), 0.07)
    np.testing.assert_allclose(along_x.contacts, [[-0.03, 0.0, 0.02], [0.03, 0.0, 0.02]], atol=1e-12)
    assert along_x.mu == 0.1


def test_an_open_mesh_gets_normals_facing_the_fingers():
    """A cube without its top (not closed) and a cube wound inside-out: the contacts and the normals are
    those of the closed cube."""
    cup = cube40()
    cup.update_faces(np.flatnonzero(cup.face_normals[:, 2] < 0.5))  # the two top triangles removed
    assert not cup.is_watertight
    inverted = cube40()
    inverted.invert()
    for mesh in (cup, inverted):
        j = Judge([mesh], HAND).judge(FACE_POSE, 0.05)
        assert j.valid and j.mu == 0.1
        np.testing.assert_allclose(j.contacts, [[-0.02, 0.0, 0.025], [0.02, 0.0, 0.025]], atol=1e-12)
        np.testing.assert_allclose(j.normals, [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], atol=1e-12)
    res = oracle(Judge([cup], HAND), rng=np.random.default_rng(0))
    assert res.graspable and Judge([cup], HAND).judge(res.pose, res.width).valid


def test_contacts_on_another_object_are_refused():
    small = box((0.004, 0.01, 0.01), (-0.024, 0.0, 0.025))  # between finger 1 and the cube
    j = Judge([cube40(), small], HAND).judge(FACE_POSE, 0.06)
    assert not j.valid and j.reason == "the contacts lie on object 1, not the target"
    assert j.kind == "other_object"
    np.testing.assert_allclose(j.contacts[0], [-0.026, 0.0, 0.025], atol=1e-12)
    # the same cube judged as the target object 1 is not: its contacts lie on object 0
    assert Judge([small, cube40()], HAND).judge(FACE_POSE, 0.06, target=1).reason.startswith(
        "the contacts lie on object 0"
    )


def test_contacts_wider_than_the_hand():
    wide = box((0.095, 0.04, 0.04), (0.0, 0.0, 0.02))
    j = Judge([wide], HAND).judge(FACE_POSE, 0.1)
    assert not j.valid and j.reason == "the contacts are 95 mm apart, wider than the 85 mm opening"
    assert j.kind == "opening"


# -- collision -------------------------------------------------------------------------------------


def test_fingers_below_the_table():
    deep = replace(HAND, pad_from_tip=0.012)  # the contacts 12 mm back from the finger tips
    low = tool_pose((0.0, 0.0, 0.005), (1.0, 0.0, 0.0), DOWN)  # so the tips reach z = -7 mm
    j = Judge([cube40()], deep).judge(low, 0.05)
    assert not j.valid and not j.collision_free and j.reason == "the hand goes below the table"
    assert j.kind == "below_table"
    assert j.mu == 0.1
    # a table 8 mm lower lets the same grasp through, and so does the default hand, whose tips reach 4 mm
    assert Judge([cube40()], deep, base_z=-0.008).judge(low, 0.05).valid
    assert HAND.pad_from_tip == 0.004 and Judge([cube40()], HAND).judge(low, 0.05).valid
    assert not Judge([cube40()], HAND).judge(tool_pose((0, 0, 0.003), (1, 0, 0), DOWN), 0.05).valid


def test_palm_hits_an_object_beside():
    """A 10 mm post beside the cube, outside the fingers but under the 135 mm palm."""
    post = box((0.01, 0.01, 0.15), (0.055, 0.0, 0.075))
    j = Judge([cube40(), post], HAND).judge(FACE_POSE, 0.05)
    assert not j.valid and not j.collision_free and j.reason == "the hand collides with object 1"
    assert j.kind == "collision"
    assert j.mu == 0.1
    short = box((0.01, 0.01, 0.06), (0.055, 0.0, 0.03))  # below the palm: clear
    assert Judge([cube40(), short], HAND).judge(FACE_POSE, 0.05).valid


def test_the_approach_is_swept():
    """A plate over the cube that the palm meets only on its way down from the pre-grasp pose."""
    # at the grasp the palm spans z 73..173 mm; 60 mm back it reaches 233 mm
    plate = box((0.03, 0.03, 0.005), (0.0, 0.0, 0.2))
    assert Judge([cube40(), plate], HAND).judge(FACE_POSE, 0.05).reason == "the hand collides with object 1"
    no_sweep = SimpleNamespace(**{**HAND.to_dict(), "pregrasp_distance": 0.0})  # any gripper-like object
    assert Judge([cube40(), plate], no_sweep).judge(FACE_POSE, 0.05).valid


def test_a_hand_wholly_inside_a_closed_body_collides():
    """A 1 m closed box around everything: no triangle touches the boxes, the inside test refuses them.
    (A second small body makes it non-convex: trimesh hands convex meshes to fcl as solids, others as
    surfaces.)"""
    shell = trimesh.util.concatenate([box((1.0, 1.0, 1.0), (0, 0, 0)), box((0.1, 0.1, 0.1), (0.8, 0, 0))])
    assert not shell.is_convex
    judge = Judge([cube40(), shell], HAND, base_z=-1.0)
    sizes, centres = HAND.boxes(0.05, HAND.pregrasp_distance)
    manager = trimesh.collision.CollisionManager()
    manager.add_object("shell", shell)
    for s, c in zip(sizes, centres, strict=True):
        local = np.eye(4)
        local[:3, 3] = c
        assert not manager.in_collision_single(trimesh.creation.box(extents=s), transform=FACE_POSE @ local)
    j = judge.judge(FACE_POSE, 0.05)
    assert j.mu == 0.1 and not j.collision_free and j.reason == "the hand collides with object 1"
    assert Judge([cube40()], HAND, base_z=-1.0).judge(FACE_POSE, 0.05).valid
    # the same shell wound inside-out (normals inwards) is still a closed body around the hand
    inverted = shell.copy()
    inverted.invert()
    j = Judge([cube40(), inverted], HAND, base_z=-1.0).judge(FACE_POSE, 0.05)
    assert not j.collision_free and j.reason == "the hand collides with object 1"


def test_a_finger_inside_one_piece_of_a_multibody_part_collides():
    """A part of two pieces, the cube and a tall block beside it that wholly holds finger 2 (a hand with
    a tiny palm, so that only the inside test can see it)."""
    block = box((0.028, 0.04, 0.3), (0.036, 0.0, 0.05))  # x 22..50 mm, y +-20 mm, z -100..200 mm
    part = trimesh.util.concatenate([cube40(), block])
    hand = SimpleNamespace(**{**HAND.to_dict(), "palm_size": (0.001, 0.001, 0.001)})
    judge = Judge([part], hand, base_z=-1.0)
    centres = judge.hand.box_centres(np.array([0.05]))[0]
    manager = trimesh.collision.CollisionManager()
    manager.add_object("part", part)
    for s, c in zip(judge.hand.box_sizes(), centres, strict=True):
        local = np.eye(4)
        local[:3, 3] = c
        assert not manager.in_collision_single(trimesh.creation.box(extents=s), transform=FACE_POSE @ local)
    j = judge.judge(FACE_POSE, 0.05)
    assert j.mu == 0.1 and not j.collision_free and j.reason == "the hand collides with object 0"
    np.testing.assert_allclose(j.contacts[:, 0], [-0.02, 0.022], atol=1e-12)
    # without the block the same hand and grasp are fine
    assert Judge([cube40()], hand, base_z=-1.0).judge(FACE_POSE, 0.05).valid


def test_judge_many_agrees_with_judge():
    rng = np.random.default_rng(3)
    judge = Judge([cube40(), box((0.02, 0.02, 0.08), (0.05, 0.03, 0.04))], HAND)
    poses = []
    for _ in range(40):
        y = rng.normal(size=3)
        z = rng.normal(size=3) + (0.0, 0.0, -1.5)
        poses.append(tool_pose(rng.uniform(-0.03, 0.03, 3) + (0, 0, 0.03), y, z))
    poses = np.array(poses)
    widths = rng.uniform(0.03, 0.085, 40)
    many = judge.judge_many(poses, widths)
    one = [judge.judge(p, w) for p, w in zip(poses, widths, strict=True)]
    assert len({j.reason for j in many}) >= 3  # the batch covers several verdicts
    for a, b in zip(many, one, strict=True):
        fields = ("valid", "mu", "collision_free", "reason", "kind")
        assert [getattr(a, f) for f in fields] == [getattr(b, f) for f in fields]
        assert (a.contacts is None) == (b.contacts is None)
        if a.contacts is not None:
            np.testing.assert_array_equal(a.contacts, b.contacts)


def lumpy_part() -> trimesh.Trimesh:
    """A non-convex part of four overlapping closed bodies in one mesh (internal faces included)."""
    pieces = [
        trimesh.creation.icosphere(2, radius=0.018).apply_translation((0.0, 0.0, 0.018)),
        trimesh.creation.icosphere(2, radius=0.012).apply_translation((0.02, 0.01, 0.015)),
        box((0.05, 0.012, 0.012), (0.0, -0.012, 0.006)),
        trimesh.creation.cylinder(0.006, 0.05, sections=16).apply_translation((-0.01, 0.01, 0.025)),
    ]
    return trimesh.util.concatenate(pieces)


def random_grasps(rng, centre, k):
    poses = [
        tool_pose(centre + rng.uniform(-0.015, 0.015, 3), rng.normal(size=3), rng.normal(size=3) + (0, 0, -1))
        for _ in range(k)
    ]
    return np.array(poses), rng.uniform(0.02, 0.085, k)


def test_first_touch_agrees_with_trimesh_ray_casting():
    part = lumpy_part()
    judge = Judge([part], HAND)
    rays = trimesh.ray.ray_triangle.RayMeshIntersector(part)
    poses, widths = random_grasps(np.random.default_rng(5), part.bounds.mean(0), 120)
    misses = 0
    for j, pose, w in zip(judge.judge_many(poses, widths), poses, widths, strict=True):
        y = pose[:3, 1]
        start = pose[:3, 3] - 0.5 * w * y
        loc, _, _ = rays.intersects_location(start[None], y[None], multiple_hits=True)
        t = (np.asarray(loc).reshape(-1, 3) - start) @ y
        t = t[(t >= 0) & (t <= w)]
        if len(t) == 0:
            misses += 1
            assert j.contacts is None
            continue
        np.testing.assert_allclose(j.contacts, [start + t.min() * y, start + t.max() * y], atol=1e-9)
    assert 0 < misses < 60


def test_swept_collision_agrees_with_a_stepped_check():
    """The swept boxes against poses every 2 mm along the approach (trimesh's manager, the same hand
    boxes): a swept box holds every stepped one, so free when swept means free at every step."""
    part = lumpy_part()
    judge = Judge([part], HAND)
    manager = trimesh.collision.CollisionManager()
    manager.add_object("part", part)
    poses, widths = random_grasps(np.random.default_rng(6), part.bounds.mean(0), 40)
    poses[:, :3, 3] += poses[:, :3, 2] * -0.02  # 2 cm back along the approach: about half are free
    boxes = [trimesh.creation.box(extents=s) for s in HAND.boxes(0.05)[0]]  # sizes do not depend on width
    agree = free = 0
    for j, pose, w in zip(judge.judge_many(poses, widths), poses, widths, strict=True):
        centres = HAND.boxes(w)[1]
        stepped = HAND.box_corners(pose, w, HAND.pregrasp_distance)[..., 2].min() >= 0.0
        for back in np.linspace(0.0, HAND.pregrasp_distance, 31):
            at = pose.copy()
            at[:3, 3] -= back * pose[:3, 2]
            for b, c in zip(boxes, centres, strict=True):
                local = np.eye(4)
                local[:3, 3] = c
                stepped = stepped and not manager.in_collision_single(b, transform=at @ local)
        assert stepped or not j.collision_free
        agree += stepped == j.collision_free
        free += j.collision_free
    assert 5 <= free <= 35 and agree >= 38


def test_one_judgement_takes_milliseconds():
    import time

    part = lumpy_part()
    judge = Judge([part], HAND)
    poses, widths = random_grasps(np.random.default_rng(7), part.bounds.mean(0), 30)
    times = []
    for pose, w in zip(poses, widths, strict=True):
        t = time.perf_counter()
        judge.judge(pose, w)
        times.append(time.perf_counter() - t)
    assert np.median(times) < 0.01  # measured 0.4-0.8 ms; building collision objects per call would not fit


def test_bad_input_names_the_problem():
    judge = Judge([cube40()], HAND)
    with pytest.raises(ValueError, match="pose must be"):
        judge.judge(np.eye(3), 0.05)
    bent = FACE_POSE.copy()
    bent[:3, 0] *= 2
    with pytest.raises(ValueError, match="pose 0 has a rotation part"):
        judge.judge(bent, 0.05)
    nan = FACE_POSE.copy()
    nan[0, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        judge.judge(nan, 0.05)
    with pytest.raises(ValueError, match=r"widths\[0\]"):
        judge.judge(FACE_POSE, -0.01)
    with pytest.raises(ValueError, match="target"):
        judge.judge(FACE_POSE, 0.05, target=1)
    fingerless = SimpleNamespace(**{k: v for k, v in HAND.to_dict().items() if k != "finger_length"})
    with pytest.raises(ValueError, match="finger_length"):
        Judge([cube40()], fingerless)
    with pytest.raises(ValueError, match="meshes"):
        Judge([], HAND)
    with pytest.raises(ValueError, match="mu_valid"):
        Judge([cube40()], HAND, mu_valid=2.0)
    with pytest.raises(ValueError, match="rng"):
        oracle(judge, rng=0)


# -- the oracle ------------------------------------------------------------------------------------


def check_found(judge: Judge, res: OracleResult, mesh: trimesh.Trimesh) -> None:
    """The oracle's grasp is valid when judged again, and its contacts lie on the true outer surface."""
    assert res.graspable and res.n_valid == 1 and res.best.valid
    assert 0 < res.n_force_closure <= res.n_candidates
    again = judge.judge(res.pose, res.width)
    assert again.valid and again.mu == res.best.mu <= 0.4
    hand = judge.hand
    assert hand.min_opening <= res.width <= hand.max_opening
    bodies = mesh.split(only_watertight=False)
    for c, n in zip(res.best.contacts, res.best.normals, strict=True):
        assert outer_surface(bodies, c, n)


@pytest.mark.parametrize(
    "name, mesh",
    [
        ("cube", cube40()),
        ("sphere", trimesh.creation.icosphere(3, radius=0.025).apply_translation((0, 0, 0.025))),
        ("cylinder", trimesh.creation.cylinder(0.02, 0.06, sections=48).apply_translation((0, 0, 0.03))),
    ],
)
def test_oracle_finds_a_grasp_on_simple_solids(name, mesh):
    judge = Judge([mesh], HAND)
    res = oracle(judge, rng=np.random.default_rng(0))
    check_found(judge, res, mesh)
    assert res.best.mu == 0.1  # the least friction first: these solids have exactly opposed faces
    again = oracle(judge, rng=np.random.default_rng(0))  # the same generator state, the same grasp
    np.testing.assert_array_equal(again.pose, res.pose)
    assert (again.n_candidates, again.n_force_closure, again.width) == (
        res.n_candidates,
        res.n_force_closure,
        res.width,
    )


def test_oracle_counts_distinct_grasps_up_to_max_valid():
    judge = Judge([cube40()], HAND)
    one = oracle(judge, rng=np.random.default_rng(0))
    three = oracle(judge, rng=np.random.default_rng(0), max_valid=3, distinct=0.005)
    assert one.n_valid == len(one.counted) == 1 and three.n_valid == len(three.counted) == 3
    np.testing.assert_array_equal(three.pose, one.pose)  # the first grasp found is the same
    for m, a in enumerate(three.counted):
        for b in three.counted[:m]:  # in neither order are both contacts within 5 mm of the other's
            assert min(np.linalg.norm(a - c, axis=1).max() for c in (b, b[::-1])) >= 0.005
    # without the rule, grasps a hair apart count alike
    loose = oracle(judge, rng=np.random.default_rng(0), max_valid=3)
    assert loose.n_valid == 3
    with pytest.raises(ValueError, match="distinct"):
        oracle(judge, rng=np.random.default_rng(0), distinct=-1.0)


def test_oracle_finds_none_on_a_part_wider_than_the_hand():
    wide = box((0.1, 0.1, 0.1), (0.0, 0.0, 0.05))
    res = oracle(Judge([wide], HAND), rng=np.random.default_rng(0))
    assert not res.graspable and res.n_valid == 0 and res.best is None and res.pose is None
    assert res.n_force_closure == 0 and res.n_candidates >= 600


def test_oracle_samples_only_the_outer_surface():
    from graspsearch.bench.judge import _sample_outer

    part = trimesh.util.concatenate([cube40(), box((0.06, 0.02, 0.02), (0.0, 0.0, 0.02))])
    pts, nrm = _sample_outer(Judge([part], HAND), 0, 600, np.random.default_rng(1))
    assert pts.shape == nrm.shape == (600, 3)
    bodies = part.split(only_watertight=False)
    assert all(outer_surface(bodies, p, n) for p, n in zip(pts, nrm, strict=True))
    # the bar's ends stick out: some samples are on them, none on its faces inside the cube
    assert np.sum(np.abs(pts[:, 0]) > 0.02 + 1e-9) > 0


def test_oracle_grasp_respects_another_object():
    """A cube boxed in by four tall walls 10 mm away: nothing fits; without the walls a grasp does."""
    walls = [box((0.01, 0.08, 0.3), (sx * 0.035, 0.0, 0.15)) for sx in (-1, 1)]
    walls += [box((0.08, 0.01, 0.3), (0.0, sy * 0.035, 0.15)) for sy in (-1, 1)]
    res = oracle(Judge([cube40(), *walls], HAND), rng=np.random.default_rng(0))
    assert not res.graspable and res.n_force_closure > 0


@pytest.mark.skipif(not OBJECTS.is_dir(), reason=f"the shared object set is missing at {OBJECTS}")
@pytest.mark.parametrize("name", ["blob500.obj", "blob505.obj", "blob990.obj"])
def test_oracle_finds_a_grasp_on_shared_parts(name):
    mesh = trimesh.load(OBJECTS / name, force="mesh")
    mesh.apply_translation((0.0, 0.0, -mesh.bounds[0, 2]))
    assert mesh.body_count > 1  # several overlapping bodies in one file
    judge = Judge([mesh], HAND)
    res = oracle(judge, rng=np.random.default_rng(0))
    check_found(judge, res, mesh)


# -- independence from the planner -----------------------------------------------------------------


def test_judge_imports_no_planner_module():
    src = ROOT / "graspsearch" / "bench" / "judge.py"
    tree = ast.parse(src.read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = ["graspsearch", "bench"][: 2 - (node.level - 1)] if node.level else []
            mod = ".".join([*base, *(node.module.split(".") if node.module else [])])
            imported.add(mod)
            imported.update(f"{mod}.{a.name}" for a in node.names)
    assert imported  # the walk saw the imports
    planner = tuple(f"graspsearch.{p}" for p in PLANNER_MODULES)
    bad = {m for m in imported if m in planner or m.startswith(tuple(p + "." for p in planner))}
    assert not bad, bad
    assert not any(m.split(".")[0] in ("fcl", "pinocchio") for m in imported)
    # and at run time: importing the judge loads none of them
    code = (
        "import sys, graspsearch.bench.judge; "
        f"print([m for m in sys.modules if m in {['graspsearch.' + p for p in PLANNER_MODULES]!r}])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"
