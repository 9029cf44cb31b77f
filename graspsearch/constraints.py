"""Step (E) of the search: can the robot carry out the grasp on a contact pair? (collision, reachability)

From a contact pair the closing axis is fixed (the line through the contacts); the approach direction is
free around it. :func:`approach_directions` lists candidates in order of preference: from above, from the
side facing away from the other objects, against the mean of the object's surface normals, then a fan
around the closing axis, steepest first. :func:`grasp_poses` turns them into tool poses; a
:class:`Constraints` object checks them against the scene (:mod:`graspsearch.collision`) and the arm
(:mod:`graspsearch.kinematics`) and is the ``check`` callable :func:`graspsearch.search.tabu_search`
calls on every prominent optimum. It keeps the first approach that passes every check.

Frames and units: world frame z up, metres, radians; poses ``world_M_tool`` (4, 4) as in
:class:`graspsearch.result.Grasp` (tool z = approach, tool y = closing axis from contact 1 to contact 2,
origin midway between the contacts).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from .collision import FreeSpace, SceneCollider
from .gripper import Gripper
from .kinematics import Arm
from .mesh import Mesh
from .search import CheckTally, Placement, Verdict

__all__ = ["ConstraintParams", "Constraints", "approach_directions", "grasp_poses", "pregrasp_poses"]

_DOWN = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class ConstraintParams:
    """How approach directions are tried and what the arm must satisfy."""

    n_fan: int = 16  #: approach directions spread evenly around the closing axis (after the named ones)
    max_rise: float = 0.0  #: skip approaches whose tool z points upwards more than this (cosine)
    min_separation_deg: float = 8.0  #: drop a candidate this close to an earlier one
    max_ik_tries: int = 4  #: collision-free approaches handed to IK per contact pair at most
    max_joint_step: float = 1.0  #: radians: pre-grasp and grasp joints may differ by at most this per joint
    link_radius: float = 0.045  #: metres: the arm's links from the shoulder to the flange as capsules
    check_links: bool = True  #: check those capsules against the scene and the base plane

    def __post_init__(self) -> None:
        for name in ("n_fan", "max_ik_tries"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"constraints.{name} must be an integer >= 1, got {v!r}")
        for name in ("max_rise", "min_separation_deg", "link_radius", "max_joint_step"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"constraints.{name} must be a finite number, got {v!r}")


def _unit_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(a, axis=-1)
    return a / np.where(n > 1e-12, n, 1.0)[..., None], n > 1e-9


def approach_directions(
    contacts: np.ndarray,
    *,
    away: np.ndarray | None = None,
    mean_normal: np.ndarray | None = None,
    params: ConstraintParams | None = None,
) -> np.ndarray:
    """Candidate approach directions (tool z) for one contact pair, in order of preference.

    Parameters
    ----------
    contacts : (2, 3) float64, the contact points, metres, world frame
    away : (3,) direction from the other objects towards this one (the free side), or None
    mean_normal : (3,) mean outward surface normal of the object, or None

    Returns
    -------
    (k, 3) float64 unit vectors, each perpendicular to the closing axis; none points upwards more than
    ``params.max_rise``; no two closer than ``params.min_separation_deg``.
    """
    p = params if params is not None else ConstraintParams()
    y = contacts[1] - contacts[0]
    y = y / max(float(np.linalg.norm(y)), 1e-12)
    # a basis of the plane perpendicular to the closing axis: e0 as close to "down" as possible
    e0 = _DOWN - (_DOWN @ y) * y
    if np.linalg.norm(e0) < 1e-6:  # vertical closing axis: any horizontal direction
        e0 = np.cross(y, [1.0, 0.0, 0.0]) if abs(y[0]) < 0.9 else np.cross(y, [0.0, 1.0, 0.0])
    e0 /= np.linalg.norm(e0)
    e1 = np.cross(y, e0)
    named = [_DOWN]
    if away is not None:
        a = -np.asarray(away, dtype=np.float64)
        named += [a, a + _DOWN]  # straight in from the free side, and from the free side and above
    if mean_normal is not None:
        named.append(-np.asarray(mean_normal, dtype=np.float64))
    named = np.asarray(named, dtype=np.float64)
    named = named - (named @ y)[:, None] * y
    named, ok = _unit_rows(named)
    theta = 2 * np.pi * np.arange(p.n_fan) / p.n_fan
    fan = np.cos(theta)[:, None] * e0 + np.sin(theta)[:, None] * e1
    fan = fan[np.argsort(-(fan @ _DOWN), kind="stable")]
    cand = np.vstack([named[ok], fan])
    cand = cand[cand[:, 2] <= p.max_rise + 1e-12]
    if len(cand) == 0:
        return cand
    # drop near-duplicates, keeping the first of each cluster
    close = (cand @ cand.T) > math.cos(math.radians(p.min_separation_deg))
    earlier = np.tril(close, k=-1).any(axis=1)
    return cand[~earlier]


def grasp_poses(contacts: np.ndarray, approaches: np.ndarray) -> np.ndarray:
    """Tool poses for one contact pair and k approach directions: ``(k, 4, 4)`` float64, world frame.

    Tool y runs from contact 1 to contact 2, tool z is the approach (projected perpendicular to y), tool
    x = y cross z, origin at the midpoint of the contacts.
    """
    c = np.asarray(contacts, dtype=np.float64)
    y = c[1] - c[0]
    y = y / max(float(np.linalg.norm(y)), 1e-12)
    z = approaches - (approaches @ y)[:, None] * y
    z, _ = _unit_rows(z)
    x = np.cross(y[None, :], z)
    out = np.zeros((len(z), 4, 4))
    out[:, :3, 0], out[:, :3, 1], out[:, :3, 2] = x, y, z
    out[:, :3, 3] = 0.5 * (c[0] + c[1])
    out[:, 3, 3] = 1.0
    return out


def pregrasp_poses(poses: np.ndarray, distance: float) -> np.ndarray:
    """The poses ``(..., 4, 4)`` moved ``distance`` metres back along their own -z (the approach)."""
    out = np.array(poses, dtype=np.float64, copy=True)
    out[..., :3, 3] -= distance * out[..., :3, 2]
    return out


class Constraints:
    """The global constraints of one scene, callable as the search's ``check(mesh, i, j) -> Verdict``.

    Parameters
    ----------
    gripper : the hand
    collider : the scene (all objects, the target included, and the base plane), built once per scene;
        or a function of no arguments that builds it, called at the first check (an object whose optima
        all fall below q_min then never pays for the BVH)
    arm : the arm, or None to skip reachability
    params : :class:`ConstraintParams`
    away : (3,) direction from the other objects towards the target (free side), or None
    rng : generator for the IK restarts
    free_space : the space the range views saw, or None; a gripper (with its approach) reaching into
        occluded space (behind every view's measured surface by more than its tolerance,
        :meth:`graspsearch.collision.FreeSpace.unknown`) is refused as a collision: the occluded gaps
        between touching objects have no triangles

    ``detail`` of an accepted verdict is a dict with ``pose`` and ``pregrasp`` (4, 4), ``width`` (metres),
    ``joints`` and ``pregrasp_joints`` ((dof,) radians, empty without an arm), ``approach`` (3,) and
    ``ik_pos_err`` (metres). A rejected verdict's ``detail`` says how many approaches were tried and why
    they failed. ``counts`` accumulates the approaches tried and refused over all calls.
    """

    def __init__(
        self,
        gripper: Gripper,
        collider: SceneCollider | Callable[[], SceneCollider],
        arm: Arm | None = None,
        params: ConstraintParams | None = None,
        *,
        away: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        free_space: FreeSpace | None = None,
    ) -> None:
        self.gripper = gripper
        self._collider = collider
        self.arm = arm
        self.params = params if params is not None else ConstraintParams()
        self.away = None if away is None else np.asarray(away, dtype=np.float64)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.free_space = free_space
        self.counts = {"calls": 0, "approaches": 0, "collision": 0, "unreachable": 0}
        self.ms = 0.0
        self._mean_normal: dict[int, np.ndarray] = {}

    @property
    def collider(self) -> SceneCollider:
        """The scene collider (built now if it was given as a function)."""
        if not isinstance(self._collider, SceneCollider):
            self._collider = self._collider()
        return self._collider

    def _object_normal(self, mesh: Mesh) -> np.ndarray:
        key = id(mesh)
        if key not in self._mean_normal:
            self._mean_normal[key] = mesh.normals.mean(axis=0)
        return self._mean_normal[key]

    def _reach(self, pose: np.ndarray, pre: np.ndarray):
        """IK at the grasp and the pre-grasp pose, then the arm's links against the scene;
        (ok, q, q_pre, err)."""
        arm, p = self.arm, self.params
        r = arm.ik(pose, rng=self.rng)
        if not r.ok:
            return False, None, None, r.pos_err
        r_pre = arm.ik(pre, seed=r.q, rng=self.rng, restarts=0)
        if not r_pre.ok or np.abs(r_pre.q - r.q).max() > p.max_joint_step:
            return False, None, None, r.pos_err
        if p.check_links:
            flange = self.gripper.tool_M_flange()[:3, 3]
            for q, m in ((r.q, pose), (r_pre.q, pre)):
                # DH frame origins from the shoulder on, then the flange: the links as a polyline
                pts = np.vstack([arm.joint_positions(q)[1:-1], m[:3, :3] @ flange + m[:3, 3]])
                if self.collider.capsules_hit(pts[:-1], pts[1:], p.link_radius):
                    return False, None, None, r.pos_err
        return True, r.q, r_pre.q, r.pos_err

    def check_pair(self, contacts: np.ndarray, mesh: Mesh | None = None) -> Verdict:
        """Check one contact pair given as (2, 3) world points (the core of :meth:`__call__`)."""
        t0 = time.perf_counter()
        self.counts["calls"] += 1
        g, p = self.gripper, self.params
        c = np.asarray(contacts, dtype=np.float64)
        if c.shape != (2, 3) or not np.isfinite(c).all():
            return Verdict(False, "collision", tally=CheckTally(error="non-finite or malformed contacts"))
        dist = float(np.linalg.norm(c[1] - c[0]))
        width = dist + g.clearance
        if dist < g.min_opening or width > g.max_opening + 1e-12:
            self.ms += 1e3 * (time.perf_counter() - t0)
            return Verdict(False, "outside_opening", tally=CheckTally(distance=dist, width=width))
        normal = None if mesh is None else self._object_normal(mesh)
        dirs = approach_directions(c, away=self.away, mean_normal=normal, params=p)
        poses = grasp_poses(c, dirs)
        hit = self.collider.collides(g, poses, width, approach=True)
        n_unseen = 0
        if self.free_space is not None and (~hit).any():
            rest = np.flatnonzero(~hit)
            unseen = self.free_space.gripper_unknown(g, poses[rest], width, g.pregrasp_distance)
            hit[rest[unseen]] = True
            n_unseen = int(unseen.sum())
        free = np.flatnonzero(~hit)
        self.counts["approaches"] += len(poses)
        self.counts["collision"] += int(hit.sum())
        tally = CheckTally(
            approaches=len(poses), collision_free=len(free), unseen=n_unseen, distance=dist, width=width
        )
        if free.size == 0:
            self.ms += 1e3 * (time.perf_counter() - t0)
            return Verdict(False, "collision", tally=tally)
        pres = pregrasp_poses(poses, g.pregrasp_distance)
        empty = np.zeros(0)
        for k in free[: p.max_ik_tries] if self.arm is not None else free[:1]:
            if self.arm is None:
                q = q_pre = empty
                err = 0.0
            else:
                ok, q, q_pre, err = self._reach(poses[k], pres[k])
                if not ok:
                    self.counts["unreachable"] += 1
                    continue
            self.ms += 1e3 * (time.perf_counter() - t0)
            placement = Placement(
                pose=poses[k].copy(),
                pregrasp=pres[k].copy(),
                width=width,
                joints=np.asarray(q, dtype=np.float64),
                pregrasp_joints=np.asarray(q_pre, dtype=np.float64),
                approach=dirs[k].copy(),
                ik_pos_err=float(err),
            )
            return Verdict(True, "", placement, tally)
        self.ms += 1e3 * (time.perf_counter() - t0)
        tally = replace(tally, ik_tried=int(min(len(free), p.max_ik_tries)))
        return Verdict(False, "unreachable", tally=tally)

    def __call__(self, mesh: Mesh, i: int, j: int) -> Verdict:
        """The search's check on vertex pair (i, j) of ``mesh`` (the object being searched)."""
        return self.check_pair(mesh.vertices[[int(i), int(j)]], mesh)
