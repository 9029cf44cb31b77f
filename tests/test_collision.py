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
