"""Arm kinematics (the only module that imports pinocchio): forward kinematics and inverse kinematics.

An :class:`Arm` is built once per worker process from URDF text or a URDF path: the immutable pinocchio
``model`` and its mutable ``data`` live in it. Poses handed in and out are ``world_M_tool`` (4, 4): the
arm's base sits at ``world_M_base`` in the world and the gripper's tool frame at ``flange_M_tool`` from the
URDF frame named ``tool_frame`` (the flange).

Inverse kinematics is damped least squares on the frame error ``log6(flange^-1 target)`` with the frame
Jacobian in the LOCAL frame, damping ``damping + damping_err * |err|^2``, each step capped at
``step_cap`` radians (without the cap it often diverges), joints clipped to their limits, and a few
random restarts.

Frames and units: world frame z up, metres, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import pinocchio as pin

from .rangeview import check_pose

__all__ = ["IKParams", "IKResult", "Arm", "DEFAULT_URDF_PATH", "DEFAULT_WORLD_M_BASE", "HOME"]

#: The shipped default arm: standard DH kinematics of a common six-axis collaborative arm, 850 mm reach.
DEFAULT_URDF_PATH = Path(str(resources.files("graspsearch") / "data" / "arm6.urdf"))

#: Default base pose: on the base plane 45 cm from the world origin (the heap's centre), turned half a turn
#: about z so that the arm, which reaches along its base's -x at zero shoulder pan, faces the heap.
DEFAULT_WORLD_M_BASE = np.array([[-1.0, 0, 0, -0.45], [0, -1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])

#: A home configuration of the default arm with the flange pointing down in front of the base (radians).
HOME = np.array([0.0, -1.9, 1.9, -1.57079633, -1.57079633, 0.0])


@dataclass(frozen=True)
class IKParams:
    """Damped-least-squares inverse kinematics."""

    max_iter: int = 80  #: iterations per start
    tol_pos: float = 1e-4  #: metres: converged when the position error is below this ...
    tol_rot: float = 5e-4  #: radians: ... and the rotation error below this
    damping: float = 1e-6
    damping_err: float = 1e-2  #: damping grows with the squared error
    step_cap: float = 0.5  #: radians: largest joint change per iteration
    restarts: int = 6  #: random starts after the seed and the home configuration
    reach_margin: float = 0.05  #: metres beyond the nominal reach before a target is refused at once

    def __post_init__(self) -> None:
        for name in ("max_iter", "restarts"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"ik.{name} must be an integer >= 0, got {v!r}")
        for name in ("tol_pos", "tol_rot", "damping", "damping_err", "step_cap", "reach_margin"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"ik.{name} must be a finite number >= 0, got {v!r}")
        if self.step_cap <= 0 or self.tol_pos <= 0 or self.tol_rot <= 0:
            raise ValueError("ik.step_cap, ik.tol_pos and ik.tol_rot must be > 0")


@dataclass(frozen=True, eq=False)
class IKResult:
    """One inverse-kinematics answer."""

    ok: bool
    q: np.ndarray  #: (nq,) float64, radians (the best found even when not ok)
    pos_err: float  #: metres, distance between the reached and the asked tool position
    rot_err: float  #: radians, angle between the reached and the asked tool orientation
    iterations: int  #: total over all starts


def _load_urdf_text(urdf: str | Path) -> str:
    s = str(urdf)
    if s.lstrip().startswith("<"):
        return s
    p = Path(s)
    if not p.is_file():
        raise ValueError(f"URDF file not found: {s!r}")
    return p.read_text()


class Arm:
    """A serial arm: pinocchio model and data, base pose, tool frame.

    Parameters
    ----------
    urdf : URDF text (starting with ``<``) or path to a URDF file; ``None`` for the shipped default
    tool_frame : name of the URDF frame the gripper is mounted on
    world_M_base : (4, 4) pose of the URDF root in the world; default :data:`DEFAULT_WORLD_M_BASE`
    flange_M_tool : (4, 4) pose of the gripper's tool frame in ``tool_frame``; default identity
    params : :class:`IKParams`
    home : (nq,) starting configuration for IK; default :data:`HOME` for a six-joint arm, else the middle
        of the joint range

    Raises
    ------
    ValueError
        unknown URDF path, unparsable URDF, a URDF without ``tool_frame`` (the message lists the frames),
        a bad pose.
    """

    def __init__(
        self,
        urdf: str | Path | None = None,
        tool_frame: str = "tool0",
        world_M_base: np.ndarray | None = None,
        flange_M_tool: np.ndarray | None = None,
        params: IKParams | None = None,
        home: np.ndarray | None = None,
    ) -> None:
        text = _load_urdf_text(DEFAULT_URDF_PATH if urdf is None else urdf)
        try:
            self.model = pin.buildModelFromXML(text)
        except (RuntimeError, ValueError) as e:
            raise ValueError(f"URDF could not be parsed: {e}") from None
        if not self.model.existFrame(tool_frame):
            names = [f.name for f in self.model.frames if f.name != "universe"]
            raise ValueError(f"URDF has no frame named tool_frame={tool_frame!r}; its frames are {names}")
        self.tool_frame = tool_frame
        self.flange_id = self.model.getFrameId(tool_frame)
        self.world_M_base = check_pose(
            DEFAULT_WORLD_M_BASE if world_M_base is None else world_M_base, "world_M_base"
        ).copy()
        self.base_M_world = np.linalg.inv(self.world_M_base)
        f_M_t = np.eye(4) if flange_M_tool is None else flange_M_tool
        self.flange_M_tool = check_pose(f_M_t, "flange_M_tool")
        self.tool_M_flange = np.linalg.inv(self.flange_M_tool)
        # the gripper's tool frame becomes a frame of the model, so IK converges on the tool pose itself
        flange = self.model.frames[self.flange_id]
        placement = flange.placement * pin.SE3(
            self.flange_M_tool[:3, :3].copy(), self.flange_M_tool[:3, 3].copy()
        )
        self.frame_id = self.model.addFrame(
            pin.Frame(
                "_graspsearch_tool", flange.parentJoint, self.flange_id, placement, pin.FrameType.OP_FRAME
            )
        )
        self.data = self.model.createData()
        self.params = params if params is not None else IKParams()
        lo = np.asarray(self.model.lowerPositionLimit, dtype=np.float64).copy()
        hi = np.asarray(self.model.upperPositionLimit, dtype=np.float64).copy()
        # continuous or unlimited joints: sample within one turn
        lo = np.where(np.isfinite(lo) & (lo > -1e10), lo, -math.pi)
        hi = np.where(np.isfinite(hi) & (hi < 1e10), hi, math.pi)
        self.lower, self.upper = lo, hi
        self.nq = self.model.nq
        if home is not None:
            h = np.asarray(home, dtype=np.float64).reshape(-1)
            if h.shape != (self.nq,) or not np.isfinite(h).all():
                raise ValueError(f"home must be {self.nq} finite joint values, got {home!r}")
            self.home = np.clip(h, lo, hi)
        elif self.nq == len(HOME):
            self.home = np.clip(HOME, lo, hi)
        else:
            self.home = 0.5 * (lo + hi)
        # nominal reach: sum of the joint-to-joint distances plus the tool offset, measured at the home pose
        pin.framesForwardKinematics(self.model, self.data, self.home)
        origins = np.array([self.data.oMi[j].translation for j in range(1, self.model.njoints)])
        chain = np.vstack(
            [origins, self.data.oMf[self.flange_id].translation, self.data.oMf[self.frame_id].translation]
        )
        self.shoulder = origins[min(1, len(origins) - 1)].copy() if len(origins) else np.zeros(3)
        self.reach = float(np.linalg.norm(np.diff(chain, axis=0), axis=1).sum())

    # -- forward ------------------------------------------------------------------------------------
    def fk(self, q: np.ndarray) -> np.ndarray:
        """``world_M_tool`` (4, 4) float64 at joints ``q`` (nq,) radians."""
        q = np.asarray(q, dtype=np.float64).reshape(self.nq)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.world_M_base @ self.data.oMf[self.frame_id].homogeneous

    def joint_positions(self, q: np.ndarray) -> np.ndarray:
        """World positions of the joint origins and the tool origin at ``q``: ``(nq + 1, 3)`` float64."""
        q = np.asarray(q, dtype=np.float64).reshape(self.nq)
        pin.framesForwardKinematics(self.model, self.data, q)
        p = np.array([self.data.oMi[j].translation for j in range(1, self.model.njoints)])
        p = np.vstack([p, self.data.oMf[self.frame_id].translation])
        return p @ self.world_M_base[:3, :3].T + self.world_M_base[:3, 3]

    # -- inverse ------------------------------------------------------------------------------------
    def _solve_from(self, target: pin.SE3, q0: np.ndarray) -> tuple[bool, np.ndarray, float, float, int]:
        model, data, fid, p = self.model, self.data, self.frame_id, self.params
        q = q0.copy()
        eye = np.eye(6)
        for it in range(1, p.max_iter + 1):
            pin.framesForwardKinematics(model, data, q)
            err = pin.log6(data.oMf[fid].actInv(target)).vector
            ep, er = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
            if ep < p.tol_pos and er < p.tol_rot:
                return True, q, ep, er, it
            jac = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)
            lam = p.damping + p.damping_err * float(err @ err)
            dq = jac.T @ np.linalg.solve(jac @ jac.T + lam * eye, err)
            big = np.abs(dq).max()
            if big > p.step_cap:
                dq *= p.step_cap / big
            q = np.clip(pin.integrate(model, q, dq), self.lower, self.upper)
        pin.framesForwardKinematics(model, data, q)
        err = pin.log6(data.oMf[fid].actInv(target)).vector
        ep, er = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        return (ep < p.tol_pos and er < p.tol_rot), q, ep, er, p.max_iter

    def ik(
        self,
        world_M_tool: np.ndarray,
        *,
        seed: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        restarts: int | None = None,
    ) -> IKResult:
        """Joints that put the tool at ``world_M_tool`` (4, 4).

        Starts from ``seed`` (when given), then the home configuration, then up to ``restarts`` (default
        ``params.restarts``) uniform random configurations within the joint limits drawn from ``rng``.
        A target farther from the shoulder than the arm's reach (plus ``reach_margin``) and non-finite
        targets fail at once.
        """
        m = np.asarray(world_M_tool, dtype=np.float64)
        if m.shape != (4, 4):
            raise ValueError(f"world_M_tool must have shape (4, 4), got {m.shape}")
        fail = IKResult(False, self.home.copy(), math.inf, math.inf, 0)
        if not np.isfinite(m).all():
            return fail
        shoulder = self.world_M_base[:3, :3] @ self.shoulder + self.world_M_base[:3, 3]
        if np.linalg.norm(m[:3, 3] - shoulder) > self.reach + self.params.reach_margin:
            return fail
        base_M_tool = self.base_M_world @ m
        target = pin.SE3(base_M_tool[:3, :3].copy(), base_M_tool[:3, 3].copy())
        starts = [] if seed is None else [np.asarray(seed, dtype=np.float64).reshape(self.nq)]
        starts.append(self.home)
        n_rand = self.params.restarts if restarts is None else int(restarts)
        if n_rand > 0:
            g = rng if rng is not None else np.random.default_rng(0)
            starts += list(g.uniform(self.lower, self.upper, size=(n_rand, self.nq)))
        best, total = None, 0
        for q0 in starts:
            ok, q, ep, er, it = self._solve_from(target, np.clip(q0, self.lower, self.upper))
            total += it
            if best is None or ep + er < best[2] + best[3]:
                best = (ok, q, ep, er)
            if ok:
                break
        ok, q, ep, er = best
        return IKResult(bool(ok), q, ep, er, total)
