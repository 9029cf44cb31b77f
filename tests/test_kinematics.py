"""Arm kinematics: loading, forward kinematics at IK solutions, unreachable targets, clear errors."""

import numpy as np
import pytest

from graspsearch.gripper import Gripper
from graspsearch.kinematics import DEFAULT_URDF_PATH, Arm

G = Gripper()


@pytest.fixture(scope="module")
def arm():
    return Arm(flange_M_tool=np.linalg.inv(G.tool_M_flange()))


def _random_down_poses(rng, n):
    out = []
    for _ in range(n):
        z = np.r_[rng.normal(0, 0.5, 2), -1.0]
        z /= np.linalg.norm(z)
        y = np.cross(z, rng.normal(size=3))
        y /= np.linalg.norm(y)
        m = np.eye(4)
        m[:3, :3] = np.column_stack([np.cross(y, z), y, z])
        m[:3, 3] = np.r_[rng.uniform(-0.15, 0.15, 2), rng.uniform(0.02, 0.15)]
        out.append(m)
    return out


def test_fk_at_ik_joints_matches_target(arm):
    rng = np.random.default_rng(3)
    for m in _random_down_poses(rng, 25):
        r = arm.ik(m, rng=rng)
        assert r.ok
        reached = arm.fk(r.q)
        assert np.linalg.norm(reached[:3, 3] - m[:3, 3]) < 1e-4
        assert np.abs(reached[:3, :3] - m[:3, :3]).max() < 2e-3
        assert np.all(r.q >= arm.lower - 1e-12) and np.all(r.q <= arm.upper + 1e-12)


def test_heap_centre_is_well_inside_reach(arm):
    shoulder = arm.joint_positions(arm.home)[1]
    assert np.linalg.norm(shoulder - np.array([0, 0, 0.05])) < 0.6


def test_target_outside_workspace_is_unreachable(arm):
    m = _random_down_poses(np.random.default_rng(0), 1)[0]
    m[:3, 3] = (2.0, 0.0, 0.1)
    r = arm.ik(m, rng=np.random.default_rng(0))
    assert not r.ok and r.pos_err > 0.5
    # just outside the reach, not caught by the quick distance test: IK itself must fail
    m[:3, 3] = (0.55, 0.0, 0.0)
    r = arm.ik(m, rng=np.random.default_rng(0))
    assert not r.ok


def test_non_finite_target_fails_cleanly(arm):
    m = np.eye(4)
    m[0, 3] = np.nan
    assert not arm.ik(m).ok


def test_unknown_urdf_path():
    with pytest.raises(ValueError, match="URDF file not found"):
        Arm("/nonexistent/arm.urdf")


def test_urdf_without_tool_frame():
    with pytest.raises(ValueError, match="no frame named tool_frame='gripper_tcp'.*tool0"):
        Arm(tool_frame="gripper_tcp")


def test_urdf_text_is_accepted_and_bad_text_rejected():
    a = Arm(DEFAULT_URDF_PATH.read_text())
    assert a.nq == 6
    with pytest.raises(ValueError, match="URDF"):
        Arm("<robot name='x'><link name='a'/><joint name='j' type='revolute'></robot>")


def test_base_pose_moves_the_arm():
    base = np.eye(4)
    base[:3, 3] = (1.0, 2.0, 0.0)
    a = Arm(world_M_base=base)
    b = Arm(world_M_base=np.eye(4))
    np.testing.assert_allclose(a.fk(a.home)[:3, 3], b.fk(b.home)[:3, 3] + (1.0, 2.0, 0.0))
    with pytest.raises(ValueError, match="world_M_base"):
        Arm(world_M_base=np.full((4, 4), np.nan))
