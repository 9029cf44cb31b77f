"""Gripper collision against the scene, the base plane and the approach path."""

import numpy as np
import pytest
import trimesh

from graspsearch.collision import SceneCollider
from graspsearch.gripper import Gripper

G = Gripper()


def _box(size, centre):
    b = trimesh.creation.box(size)
    b.apply_translation(centre)
    return b


def _down(p, closing=(0.0, 1.0, 0.0)):
    """Tool pose at p approaching straight down with the given horizontal closing axis."""
    y = np.asarray(closing, dtype=float)
    z = np.array([0.0, 0.0, -1.0])
    m = np.eye(4)
    m[:3, :3] = np.column_stack([np.cross(y, z), y, z])
    m[:3, 3] = p
    return m


def test_grasp_wider_than_object_is_free_narrower_collides():
    box = _box((0.05, 0.05, 0.05), (0, 0, 0.025))
    sc = SceneCollider.from_meshes([box], base_z=0.0)
    m = _down((0, 0, 0.035))
    assert not sc.collides(G, m, 0.06)[0]
    assert sc.collides(G, m, 0.045)[0]


def test_gap_narrower_than_fingers_is_collision():
    # a 4 cm box with neighbours 6 mm away on both sides along y: fingers are 12 mm thick
    target = _box((0.04, 0.04, 0.05), (0, 0, 0.025))
    left = _box((0.04, 0.04, 0.05), (0, -0.046, 0.025))
    right = _box((0.04, 0.04, 0.05), (0, 0.046, 0.025))
    sc = SceneCollider.from_meshes([target, left, right], base_z=0.0)
    across_gap = _down((0, 0, 0.035), closing=(0, 1, 0))
    along_free = _down((0, 0, 0.035), closing=(1, 0, 0))
    res = sc.collides(G, np.stack([across_gap, along_free]), 0.05)
    assert res.tolist() == [True, False]


def test_fingers_below_the_base_plane_collide():
    sc = SceneCollider.from_meshes([], base_z=0.0)
    ok = _down((0, 0, G.pad_from_tip + 0.005))
    low = _down((0, 0, G.pad_from_tip - 0.001))
    assert sc.collides(G, np.stack([ok, low]), 0.05).tolist() == [False, True]


def test_approach_path_is_checked():
    box = _box((0.05, 0.05, 0.05), (0, 0, 0.025))
    # a plate hanging above the box, between the grasp and the pre-grasp pose of the palm
    m = _down((0, 0, 0.035))
    palm_top = 0.035 + G.flange_offset
    plate = _box((0.3, 0.3, 0.004), (0, 0, palm_top + 0.5 * G.pregrasp_distance))
    sc = SceneCollider.from_meshes([box, plate], base_z=0.0)
    assert not sc.collides(G, m, 0.06, approach=False)[0]
    assert sc.collides(G, m, 0.06, approach=True)[0]


def test_non_finite_pose_is_rejected_not_crashed():
    sc = SceneCollider.from_meshes([_box((0.05, 0.05, 0.05), (0, 0, 0.025))], base_z=0.0)
    good = _down((0, 0, 0.035))
    bad = good.copy()
    bad[0, 3] = np.nan
    inf = good.copy()
    inf[1, 1] = np.inf
    assert sc.collides(G, np.stack([good, bad, inf]), 0.06).tolist() == [False, True, True]


def test_bad_scene_raises():
    with pytest.raises(ValueError, match="non-finite"):
        SceneCollider(np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]), 0.0)
    with pytest.raises(ValueError, match="out of range"):
        SceneCollider(np.zeros((3, 3)), np.array([[0, 1, 3]]), 0.0)


def test_clustering_keeps_the_surface_and_cuts_the_triangles():
    from graspsearch.mesh import cluster_vertices

    s = trimesh.creation.icosphere(subdivisions=5, radius=0.05)
    v, f = cluster_vertices(s.vertices, s.faces, 0.003)
    assert len(f) < len(s.faces) / 2
    r = np.linalg.norm(v, axis=1)
    assert np.abs(r - 0.05).max() < 0.0005
    assert f.min() >= 0 and f.max() < len(v)
    assert np.all((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2]))


def test_simplified_scene_agrees_with_the_exact_one_away_from_the_margin():
    from graspsearch.collision import CollisionParams

    s = trimesh.creation.icosphere(subdivisions=5, radius=0.03)
    s.apply_translation((0, 0, 0.03))
    exact = SceneCollider(s.vertices, s.faces, 0.0, CollisionParams(cell=0.0, inflate=0.0))
    simple = SceneCollider(s.vertices, s.faces, 0.0)
    assert simple.n_faces < exact.n_faces / 3
    # equator grasps, fingers opened from 4 to 8 cm: the sphere is 6 cm wide
    widths = [0.04, 0.05, 0.058, 0.066, 0.075, 0.085]
    m = _down((0, 0, 0.03))
    got = [(exact.collides(G, m, w)[0], simple.collides(G, m, w)[0]) for w in widths]
    assert [a for a, _ in got] == [True, True, True, False, False, False]
    assert [b for _, b in got] == [True, True, True, False, False, False]


def test_crop_keeps_only_the_neighbourhood():
    near = _box((0.05, 0.05, 0.05), (0, 0, 0.025))
    far = _box((0.05, 0.05, 0.05), (1.0, 0, 0.025))
    sc = SceneCollider.from_meshes(
        [near, far], 0.0, crop=(np.array([-0.3, -0.3, -0.1]), np.array([0.3, 0.3, 0.3]))
    )
    assert sc.n_faces == len(near.faces)
    m = _down((1.0, 0, 0.035))
    assert not sc.collides(G, m, 0.045)[0]


def test_capsules_for_arm_links():
    sc = SceneCollider.from_meshes([_box((0.1, 0.1, 0.1), (0, 0, 0.3))], 0.0)
    through = sc.capsules_hit(np.array([[-0.2, 0, 0.3]]), np.array([[0.2, 0, 0.3]]), 0.02)
    beside = sc.capsules_hit(np.array([[-0.2, 0.1, 0.3]]), np.array([[0.2, 0.1, 0.3]]), 0.02)
    grazing = sc.capsules_hit(np.array([[-0.2, 0.065, 0.3]]), np.array([[0.2, 0.065, 0.3]]), 0.02)
    low = sc.capsules_hit(np.array([[0.5, 0, 0.01]]), np.array([[0.6, 0, 0.01]]), 0.02)
    bad = sc.capsules_hit(np.array([[np.nan, 0, 0.3]]), np.array([[0.6, 0, 0.3]]), 0.02)
    assert (through, beside, grazing, low, bad) == (True, False, True, True, True)


def test_capsules_clear_of_the_scene_box_are_answered_as_fcl_answers_them():
    sc = SceneCollider.from_meshes([_box((0.1, 0.06, 0.08), (0, 0, 0.3))], 0.0)
    every = SceneCollider.from_meshes([_box((0.1, 0.06, 0.08), (0, 0, 0.3))], 0.0)
    every._box = (np.full(3, -np.inf), np.full(3, np.inf))  # no capsule skipped: each one goes to fcl
    rng = np.random.default_rng(5)
    hits = 0
    for _ in range(400):  # links of 2-4 segments around the box, some through it, most beside it
        k = int(rng.integers(2, 5))
        pts = np.array([0.0, 0.0, 0.3]) + rng.uniform(-0.12, 0.12, (k + 1, 3))
        radius = float(rng.uniform(0.005, 0.05))
        got = sc.capsules_hit(pts[:-1], pts[1:], radius)
        assert got == every.capsules_hit(pts[:-1], pts[1:], radius)
        hits += got
    assert 50 < hits < 350


def test_free_space_from_range_views():
    from graspsearch.collision import FreeSpace
    from graspsearch.heap import make_heap
    from graspsearch.sensors import simulate_views

    rng = np.random.default_rng(2)
    heap = make_heap(1, rng)
    views = [v for v, _ in simulate_views(heap, rng)]
    fs = FreeSpace(views)
    obj = heap.objects[0].mesh
    top = obj.vertices[:, 2].max()
    pts = np.array(
        [
            obj.center_mass,  # inside the object: behind every measured surface
            [*obj.center_mass[:2], top + 0.05],  # above it: seen empty
            [obj.bounds[1][0] + 0.05, obj.center_mass[1], 0.02],  # beside it over the seen floor
            [obj.center_mass[0], obj.center_mass[1], -0.02],  # under the floor
            [5.0, 5.0, 0.1],  # outside every view: not known either way, passes
        ]
    )
    assert fs.unknown(pts).tolist() == [True, False, False, True, False]
    # on the ray of view 0 to the centre: 1 mm behind the surface it measured there is within the
    # tolerance (the mesh check's business), 1 mm in front is seen free
    v0 = views[0]
    m = v0.world_M_sensor
    ray = obj.center_mass - m[:3, 3]
    ps = m[:3, :3].T @ ray
    u, r = (int(round(v0.fx * ps[0] / ps[2] + v0.cx)), int(round(v0.fy * ps[1] / ps[2] + v0.cy)))
    surface = m[:3, 3] + ray * (float(v0.depth[r, u]) / ps[2])
    unit = ray / np.linalg.norm(ray)
    assert fs.unknown(np.stack([surface + 0.001 * unit, surface - 0.001 * unit])).tolist() == [False, False]
    g = Gripper()
    inside = _down(obj.center_mass)
    above = _down((*obj.center_mass[:2], top + 0.02))
    assert fs.gripper_unknown(g, np.stack([inside, above]), 0.02).tolist() == [True, False]
