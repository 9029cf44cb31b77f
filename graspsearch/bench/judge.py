"""An independent judge of two-finger grasps on the TRUE meshes, and an antipodal oracle beside it.

Written apart from the planner: this module imports none of its modules (no quality features, search,
constraints, collision, mesh or gripper code) so that it can grade the planner.  The hand comes in as any
object with the attributes of a parallel-jaw gripper description (``min_opening, max_opening, clearance,
finger_length, finger_width, finger_thickness, pad_from_tip, palm_size, pregrasp_distance``, metres); the
boxes are built here from the documented tool-frame convention:

- tool z is the approach (palm towards object), tool y the closing axis, finger 1 at -y, finger 2 at +y,
  the origin midway between the contacts, on the fingers' inner faces;
- along z: ``+pad_from_tip`` finger tips, 0 the contacts, ``-(finger_length - pad_from_tip)`` finger roots =
  palm front, the palm (``palm_size`` along x, y, z) behind that;
- opened to width ``w`` the fingers' inner faces are at ``y = -w/2`` and ``y = +w/2``;
- the pre-grasp pose lies ``pregrasp_distance`` back along the pose's own -z, the approach is the straight
  line between the two, so each box swept along it is the box lengthened backwards by that distance.

A grasp (pose ``world_M_tool`` (4, 4), opening ``w``) is judged as grasp data sets score grasps:

1. **Contacts.** Along the closing line the fingers close from the opened width: one ray from finger 1's
   inner face towards +y and one from finger 2's towards -y, over the opening; the first hit on ANY mesh
   from each side is that finger's contact.  Rays that start outside hit the outer surface first, so the
   internal faces of a part stored as overlapping closed pieces never become contacts.  The normal there is
   the hit triangle's face normal, turned to face the finger.
2. **Friction.** Two point contacts with friction coefficient ``mu`` are in force closure when the line
   between them lies inside both friction cones: the angle ``alpha_i`` between contact i's inward normal
   and the direction to the other contact is at most ``atan(mu)``.  The judgement's ``mu`` is the smallest
   value of :data:`MU_GRID` at or above ``max(tan alpha_1, tan alpha_2)``, ``inf`` above 1.2.
3. **Collision.** The two finger boxes (at the width) and the palm box, each swept along the approach,
   against every mesh (the target too) with trimesh's collision manager; every swept corner at or above
   the table (``z >= base_z``); and no box centre inside a closed body (a box wholly inside a body touches
   no triangle), by signed ray crossings.

A grasp is valid when its contacts lie on the target, ``mu <= mu_valid`` (0.4 by default) and it is
collision-free.  :func:`oracle` samples the true target surface densely for antipodal pairs and judges its
candidates with the same :meth:`Judge.judge_many`, so the oracle and the judge cannot disagree.

Ray casting is done here in two passes: a float32 cull (all lines against all faces' bounding spheres, as
matrix products), then an exact float64 test with line coordinates (direction, moment): the side of a line
against a triangle edge is the sum ``d . m_e + e . m`` of the line's direction ``d`` and moment ``m`` with
the edge's ``e``, ``m_e``, and a line crosses a triangle where its three sides share a sign (zero
included, so a line through an edge hits both faces beside it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import trimesh

__all__ = ["KINDS", "MU_GRID", "Judgement", "Judge", "OracleResult", "oracle"]

#: What a grasp that is not valid failed on (:attr:`Judgement.kind`), in the order the judge tests them:
#: no contact on a surface between the fingers, contacts on another object, contacts or opening outside
#: the hand's range, too little friction, the hand below the table, the hand colliding.
KINDS: tuple[str, ...] = ("missed", "other_object", "opening", "friction", "below_table", "collision")
#: Friction coefficients at which force closure is tested, in increasing order.
MU_GRID: tuple[float, ...] = tuple(round(0.1 * i, 1) for i in range(1, 13))
_MU = np.array(MU_GRID)
_MU_TOL = 1e-9
#: A generic direction for the inside tests (no simple ratio between its components, so a ray from a
#: point on a symmetry axis of an axis-aligned box does not run along an edge or a diagonal).
_PARITY_DIR = np.array([0.3193, 0.5557, 0.7677]) / np.linalg.norm([0.3193, 0.5557, 0.7677])
#: Lines x faces per chunk of the ray caster's culling pass (about 8 MB of float32 scratch).
_CHUNK = 1 << 20
_HAND_LENGTHS = (
    "min_opening",
    "max_opening",
    "clearance",
    "finger_length",
    "finger_width",
    "finger_thickness",
    "pad_from_tip",
    "pregrasp_distance",
)


@dataclass(frozen=True, eq=False)
class Judgement:
    """The verdict on one grasp.

    ``contacts`` (2, 3) float64, metres, world frame: finger 1's (-y) and finger 2's (+y) first touch on
    the true surface, ``None`` when no surface lies between the opened fingers (the line misses, or
    the fingers start inside a body); ``normals`` (2, 3) float64, unit, world frame: the true face
    normals there, each facing its finger.
    """

    valid: bool  #: mu <= mu_valid, collision-free and both contacts on the target
    mu: float  #: smallest MU_GRID value at which the contacts are in force closure; inf if none
    collision_free: bool  #: hand boxes at the grasp and along the approach clear of every mesh and the table
    contacts: np.ndarray | None
    normals: np.ndarray | None
    reason: str  #: '' when valid, else one short sentence saying why not
    kind: str = ""  #: '' when valid, else which test failed, one of :data:`KINDS`


@dataclass(frozen=True, eq=False)
class OracleResult:
    """What :func:`oracle` found on a target.

    ``pose`` (4, 4) float64 world_M_tool and ``width`` (metres) of the first valid grasp, with its
    judgement ``best``; all three ``None`` when no valid grasp was found.
    """

    graspable: bool  #: a valid grasp exists among the candidates
    n_candidates: int  #: closing lines cast (samples on the outer surface x closing directions)
    n_force_closure: (
        int  #: lines whose outermost contacts lie on the target, fit the opening, hold at mu_valid
    )
    n_valid: int  #: valid grasps found (the search stops at max_valid)
    best: Judgement | None
    pose: np.ndarray | None
    width: float | None
    #: the first-touch contacts (2, 3) of each valid grasp counted, in the order found
    counted: tuple[np.ndarray, ...] = ()


@dataclass(frozen=True)
class _Hand:
    """The hand's numbers, metres, read from any gripper-like object."""

    min_opening: float
    max_opening: float
    clearance: float
    finger_length: float
    finger_width: float
    finger_thickness: float
    pad_from_tip: float
    pregrasp_distance: float
    palm: tuple[float, float, float]

    @classmethod
    def read(cls, hand) -> _Hand:
        kw = {}
        for name in _HAND_LENGTHS:
            if not hasattr(hand, name):
                raise ValueError(f"hand has no attribute {name!r}")
            v = getattr(hand, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ValueError(f"hand.{name} must be a finite number >= 0, got {v!r}")
            kw[name] = float(v)
        for name in ("max_opening", "finger_length", "finger_width", "finger_thickness"):
            if kw[name] <= 0:
                raise ValueError(f"hand.{name} must be > 0, got {kw[name]!r}")
        if kw["min_opening"] >= kw["max_opening"]:
            raise ValueError(f"hand.min_opening ({kw['min_opening']}) must be below max_opening")
        if kw["pad_from_tip"] >= kw["finger_length"]:
            raise ValueError(f"hand.pad_from_tip ({kw['pad_from_tip']}) must be shorter than finger_length")
        palm = getattr(hand, "palm_size", None)
        try:
            palm = tuple(float(v) for v in palm)
        except TypeError:
            raise ValueError(f"hand.palm_size must be 3 positive numbers, got {palm!r}") from None
        if len(palm) != 3 or not all(math.isfinite(v) and v > 0 for v in palm):
            raise ValueError(f"hand.palm_size must be 3 positive numbers, got {palm!r}")
        return cls(palm=palm, **kw)

    def box_sizes(self) -> np.ndarray:
        """(3, 3) float64: full extents (x, y, z) of [finger 1, finger 2, palm], each swept, metres."""
        s = self.pregrasp_distance
        f = [self.finger_width, self.finger_thickness, self.finger_length + s]
        return np.array([f, f, [self.palm[0], self.palm[1], self.palm[2] + s]])

    def box_centres(self, widths: np.ndarray) -> np.ndarray:
        """(k, 3, 3) float64: centres of the swept boxes in the tool frame at openings ``widths`` (k,)."""
        s = self.pregrasp_distance
        tip = self.pad_from_tip
        root = -(self.finger_length - self.pad_from_tip)
        back = root - self.palm[2]
        c = np.zeros((len(widths), 3, 3))
        fy = 0.5 * widths + 0.5 * self.finger_thickness
        c[:, 0, 1] = -fy
        c[:, 1, 1] = fy
        c[:, :2, 2] = 0.5 * (tip + root - s)
        c[:, 2, 2] = 0.5 * (root + back - s)
        return c


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _perp_basis(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (k, 3) each, orthogonal to the unit vectors ``v`` (k, 3) and to each other."""
    a = np.zeros_like(v)
    use_y = np.abs(v[:, 0]) > 0.9
    a[~use_y, 0] = 1.0
    a[use_y, 1] = 1.0
    b1 = _unit(a - np.sum(a * v, axis=1, keepdims=True) * v)
    return b1, np.cross(v, b1)


def _mu_from_cos(cos1: np.ndarray, cos2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """From the cosines (k,) of the angles between each inward normal and the line to the other contact:
    the friction needed, max(tan alpha_1, tan alpha_2) (k,), and its MU_GRID value (k,), inf beyond."""
    c = np.minimum(cos1, cos2)  # the larger angle decides
    with np.errstate(divide="ignore", invalid="ignore"):
        need = np.where(c > 0, np.sqrt(np.clip(1.0 - c * c, 0.0, None)) / c, np.inf)
    idx = np.searchsorted(_MU, need - _MU_TOL, side="left")
    grid = np.where(idx < len(_MU), _MU[np.minimum(idx, len(_MU) - 1)], np.inf)
    return need, grid


class Judge:
    """Judges grasps of ``hand`` on the true ``meshes`` resting on a table at ``z = base_z``.

    ``meshes``: the scene's true meshes, world frame, metres; object ``i`` in the reasons is
    ``meshes[i]``.  A mesh may hold several bodies (overlapping closed pieces in one file).  Everything
    that depends only on the scene (triangle tables, bodies, collision objects) is built here, once: do
    not change the meshes afterwards.  A judge moves its own hand boxes in its collision manager, so use
    one judge per thread.
    """

    def __init__(
        self, meshes: Sequence[trimesh.Trimesh], hand, *, base_z: float = 0.0, mu_valid: float = 0.4
    ) -> None:
        if isinstance(meshes, trimesh.Trimesh) or not isinstance(meshes, Sequence) or len(meshes) == 0:
            raise ValueError("meshes must be a non-empty sequence of trimesh.Trimesh")
        for i, m in enumerate(meshes):
            if not isinstance(m, trimesh.Trimesh):
                raise ValueError(f"meshes[{i}] must be a trimesh.Trimesh, got {type(m).__name__}")
            if len(m.faces) == 0:
                raise ValueError(f"meshes[{i}] has no faces")
            if not np.all(np.isfinite(m.vertices)):
                raise ValueError(f"meshes[{i}] has non-finite vertices")
        if not (isinstance(base_z, int | float) and math.isfinite(base_z)):
            raise ValueError(f"base_z must be a finite number, got {base_z!r}")
        if not (isinstance(mu_valid, int | float) and 0 < mu_valid <= MU_GRID[-1]):
            raise ValueError(f"mu_valid must be in (0, {MU_GRID[-1]}], got {mu_valid!r}")
        self.meshes = list(meshes)
        self.hand = _Hand.read(hand)
        self.base_z = float(base_z)
        self.mu_valid = float(mu_valid)
        self._build_tables()
        self._scene = trimesh.collision.CollisionManager()
        for i, m in enumerate(self.meshes):
            self._scene.add_object(str(i), m)
        self._box_sizes = self.hand.box_sizes()
        self._hand_mgr = trimesh.collision.CollisionManager()
        for name, size in zip(("finger1", "finger2", "palm"), self._box_sizes, strict=True):
            self._hand_mgr.add_object(name, trimesh.creation.box(extents=size))
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
        self._corner_offsets = 0.5 * self._box_sizes[:, None, :] * signs[None]  # (3, 8, 3)

    # -- scene tables -------------------------------------------------------------------------------
    def _build_tables(self) -> None:
        """Triangles of all meshes in one table, centred for precision; bodies and their closedness."""
        tris, mesh_of, body_of, closed, nb = [], [], [], [], 0
        for i, m in enumerate(self.meshes):
            v = np.asarray(m.vertices, dtype=np.float64)
            f = np.asarray(m.faces, dtype=np.int64)
            # vertices equal in position are one vertex (a file may repeat them per face)
            _, vid = np.unique(np.round(v, 12), axis=0, return_inverse=True)
            f = vid.reshape(-1)[f]
            t = v[np.asarray(m.faces)]
            keep = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1) > 0
            f, t = f[keep], t[keep]
            labels, n = _face_bodies(f)
            body_closed, body_flip = _closed_bodies(f, t, labels, n)
            flip = body_flip[labels]
            t = np.where(flip[:, None, None], t[:, [0, 2, 1]], t)  # closed bodies wound outward
            tris.append(t)
            mesh_of.append(np.full(len(t), i))
            body_of.append(labels + nb)
            closed.append(body_closed)
            nb += n
        tri = np.concatenate(tris)
        self._centre = 0.5 * (tri.reshape(-1, 3).min(0) + tri.reshape(-1, 3).max(0))
        tri = tri - self._centre
        self._tri = tri  # (F, 3, 3) centred world coordinates
        self._face_mesh = np.concatenate(mesh_of)  # (F,) mesh index
        self._face_body = np.concatenate(body_of)  # (F,) global body index
        self._body_closed = np.concatenate(closed)  # (B,) bool
        self._body_mesh = np.zeros(nb, dtype=np.int64)
        self._body_mesh[self._face_body] = self._face_mesh
        self._n_bodies = nb
        self._face_closed = self._body_closed[self._face_body]
        self._normals = _unit(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))  # (F, 3) outward
        self._plane = np.sum(self._normals * tri[:, 0], axis=1)  # (F,) n . v0
        # line coordinates of the edges v0->v1, v1->v2, v2->v0: (moment, direction) per edge
        blocks = []
        for a, b in ((0, 1), (1, 2), (2, 0)):
            pa, pb = tri[:, a], tri[:, b]
            blocks.append(np.concatenate([np.cross(pa, pb), pb - pa], axis=1))  # (F, 6)
        self._edges = np.stack(blocks, axis=1)  # (F, 3, 6)
        r = float(np.abs(tri).max())
        self._eps = 1e-13 * max(r, 1e-3) ** 2
        # bounding spheres of the faces for the culling pass, float32 (centroid, squared radius + margin)
        cen = tri.mean(axis=1)
        rad = np.linalg.norm(tri - cen[:, None], axis=2).max(axis=1) + 1e-5 * max(r, 1e-3)
        self._cen32 = np.ascontiguousarray(cen.T, dtype=np.float32)  # (3, F)
        self._cc32 = np.sum(cen * cen, axis=1).astype(np.float32)  # (F,)
        self._rr32 = (rad * rad).astype(np.float32)  # (F,)
        self._face_area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)

    def _cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All crossings of the infinite lines ``origins + t dirs`` with the scene's triangles.

        origins, dirs : (k, 3) float64, world frame, metres; dirs unit.
        Returns line index (h,) int64, face index (h,) int64 and t (h,) float64 metres along dirs.
        A line through an edge or a vertex crosses every face there; lines in a face's plane do not.
        """
        o = origins - self._centre
        nf = len(self._tri)
        # culling pass, float32: faces whose bounding sphere the line passes through
        o32 = o.astype(np.float32)
        d32 = dirs.astype(np.float32)
        od = np.sum(o32 * d32, axis=1)
        oo = np.sum(o32 * o32, axis=1) - od * od
        step = max(1, _CHUNK // nf)
        li, fi = [], []
        for s in range(0, len(o), step):
            e = s + step
            co = o32[s:e] @ self._cen32  # (c, F): centroid . origin
            cd = d32[s:e] @ self._cen32  # (c, F): centroid . direction
            # squared distance of each centroid from the line: |c - o|^2 - ((c - o) . d)^2
            cd -= od[s:e, None]
            cd *= cd
            co *= -2.0
            co += self._cc32
            co += (oo[s:e] + od[s:e] * od[s:e])[:, None]
            co -= cd
            r, f = np.nonzero(co <= self._rr32)
            li.append(r + s)
            fi.append(f)
        li = np.concatenate(li)
        fi = np.concatenate(fi)
        # exact pass, float64: the line's side against each edge, d . m_e + e . m
        lines = np.concatenate([dirs, np.cross(o, dirs)], axis=1)  # (k, 6): (direction, moment)
        side = np.einsum("nj,nej->ne", lines[li], self._edges[fi])  # (n, 3)
        a, b, c = side[:, 0], side[:, 1], side[:, 2]
        ok = (np.minimum(np.minimum(a, b), c) >= -self._eps) | (np.maximum(np.maximum(a, b), c) <= self._eps)
        li, fi = li[ok], fi[ok]
        nd = np.sum(self._normals[fi] * dirs[li], axis=1)
        ok = np.abs(nd) > 1e-12
        li, fi, nd = li[ok], fi[ok], nd[ok]
        t = (self._plane[fi] - np.sum(self._normals[fi] * o[li], axis=1)) / nd
        return li, fi, t

    def _inside(self, points: np.ndarray, li: np.ndarray, fi: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Mesh index (k,) int64 of a closed body containing each point, -1 for none, from the crossings
        (li, fi, t) of rays from ``points`` (k, 3) along ``_PARITY_DIR`` (signed crossing count)."""
        keep = (t > 0) & self._face_closed[fi]
        li, fi = li[keep], fi[keep]
        sign = np.sign(self._normals[fi] @ _PARITY_DIR)
        w = np.bincount(
            li * self._n_bodies + self._face_body[fi], weights=sign, minlength=len(points) * self._n_bodies
        ).reshape(len(points), self._n_bodies)
        inside = np.abs(w) > 0.5
        first = np.argmax(inside, axis=1)
        return np.where(inside.any(axis=1), self._body_mesh[first], -1)

    # -- judging ------------------------------------------------------------------------------------
    def judge(self, pose: np.ndarray, width: float, target: int = 0) -> Judgement:
        """Judge one grasp: ``pose`` (4, 4) float64 world_M_tool, ``width`` the opening in metres,
        ``target`` the index into ``meshes`` of the object meant to be grasped."""
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4):
            raise ValueError(f"pose must be (4, 4), got shape {pose.shape}")
        return self.judge_many(pose[None], np.array([width], dtype=np.float64), target)[0]

    def judge_many(self, poses: np.ndarray, widths: np.ndarray, target: int = 0) -> list[Judgement]:
        """Judge k grasps at once: ``poses`` (k, 4, 4) float64 world_M_tool, ``widths`` (k,) metres (or
        one number for all).  The ray casting and the table test run batched, the collision manager per
        grasp.  Returns k :class:`Judgement`, in order."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ValueError(f"poses must be (k, 4, 4), got shape {poses.shape}")
        k = len(poses)
        try:
            widths = np.broadcast_to(np.asarray(widths, dtype=np.float64), (k,)).copy()
        except ValueError:
            raise ValueError(f"widths must be one number or ({k},), got shape {np.shape(widths)}") from None
        if (
            isinstance(target, bool)
            or not isinstance(target, int | np.integer)
            or not (0 <= target < len(self.meshes))
        ):
            raise ValueError(f"target must be an index in [0, {len(self.meshes)}), got {target!r}")
        _check_poses(poses)
        bad = ~(np.isfinite(widths) & (widths > 0))
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"widths[{i}] must be a finite number > 0 metres, got {widths[i]!r}")
        if k == 0:
            return []
        h = self.hand
        R = poses[:, :3, :3]
        p = poses[:, :3, 3]
        y = R[:, :, 1]
        # the boxes' centres and corners, world frame
        centres_t = h.box_centres(widths)  # (k, 3, 3)
        centres = np.einsum("kij,kbj->kbi", R, centres_t) + p[:, None, :]
        corners_t = centres_t[:, :, None, :] + self._corner_offsets[None]  # (k, 3, 8, 3)
        corner_z = np.einsum("kj,kbcj->kbc", R[:, 2, :], corners_t) + p[:, 2, None, None]
        below = corner_z.min(axis=(1, 2)) < self.base_z
        # one batch of lines: the closing lines, then the inside-test rays from the box centres
        start = p - 0.5 * widths[:, None] * y  # finger 1's inner face on the closing line
        # (and from finger 1's inner face: a closing line with no hit may lie wholly inside a body)
        probes = np.concatenate([centres, start[:, None]], axis=1).reshape(-1, 3)  # (4k, 3)
        origins = np.concatenate([start, probes])
        dirs = np.concatenate([y, np.broadcast_to(_PARITY_DIR, (4 * k, 3))])
        li, fi, t = self._cast(origins, dirs)
        closing = li < k
        inside = self._inside(probes, li[~closing] - k, fi[~closing], t[~closing]).reshape(k, 4)
        start_in = inside[:, 3]
        inside = inside[:, :3]
        li, fi, t = li[closing], fi[closing], t[closing]
        tol = 1e-12
        on = (t >= -tol) & (t <= widths[li] + tol)
        li, fi, t = li[on], fi[on], t[on]
        order = np.lexsort((t, li))
        li, fi, t = li[order], fi[order], t[order]
        hit = np.zeros(k, dtype=bool)
        hit[li] = True
        f1 = np.zeros(k, dtype=np.int64)
        f2 = np.zeros(k, dtype=np.int64)
        t1 = np.zeros(k)
        t2 = np.zeros(k)
        if len(li):
            first = np.r_[True, li[1:] != li[:-1]]
            last = np.r_[li[1:] != li[:-1], True]
            f1[li[first]], t1[li[first]] = fi[first], t[first]
            f2[li[last]], t2[li[last]] = fi[last], t[last]
        c1 = start + t1[:, None] * y
        c2 = start + t2[:, None] * y
        n1 = self._normals[f1] * np.where(np.sum(self._normals[f1] * y, axis=1) > 0, -1.0, 1.0)[:, None]
        n2 = self._normals[f2] * np.where(np.sum(self._normals[f2] * y, axis=1) < 0, -1.0, 1.0)[:, None]
        # the line between the contacts runs along +y from contact 1 to contact 2
        _, mu = _mu_from_cos(-np.sum(n1 * y, axis=1), np.sum(n2 * y, axis=1))
        mu = np.where(hit, mu, np.inf)
        dist = t2 - t1
        per = dict(hit=hit, f1=f1, f2=f2, c1=c1, c2=c2, n1=n1, n2=n2, mu=mu, dist=dist, width=widths)
        per["start_in"] = start_in
        out = []
        for i in range(k):
            free, obj = self._collision_free(poses[i], centres_t[i], below[i], inside[i])
            at = {key: v[i] for key, v in per.items()}
            out.append(self._verdict(target, at, free, bool(below[i]), obj))
        return out

    def _collision_free(self, pose, centres_t, below, inside) -> tuple[bool, int]:
        """Whether the swept boxes at ``pose`` (4, 4) with tool-frame centres ``centres_t`` (3, 3) are free
        of the table (``below``), of the meshes, and not inside a closed body (``inside`` (3,) mesh index
        or -1); and the smallest index of a mesh they hit (-1: none named)."""
        hit = [int(m) for m in inside if m >= 0]
        for name, c in zip(("finger1", "finger2", "palm"), centres_t, strict=True):
            local = np.eye(4)
            local[:3, 3] = c
            self._hand_mgr.set_transform(name, pose @ local)
        collides = bool(hit) or self._hand_mgr.in_collision_other(self._scene)
        if collides and not hit:
            _, names = self._hand_mgr.in_collision_other(self._scene, return_names=True)
            hit = [int(b) for _, b in names]
        return (not below and not collides), min(hit, default=-1)

    def _verdict(self, target: int, g: dict, free: bool, below: bool, obj: int) -> Judgement:
        """The judgement of one grasp from its contact geometry ``g`` (the values of :meth:`judge_many`
        at that grasp) and its collision results; the reason names the first failed check."""
        hit, f1, f2, c1, c2, n1, n2 = (g[key] for key in ("hit", "f1", "f2", "c1", "c2", "n1", "n2"))
        mu, dist, width = float(g["mu"]), float(g["dist"]), float(g["width"])
        h = self.hand
        contacts = np.stack([c1, c2]) if hit else None
        normals = np.stack([n1, n2]) if hit else None
        on_target = hit and self._face_mesh[f1] == target and self._face_mesh[f2] == target
        reason, kind = "", ""
        if not hit and g["start_in"] >= 0:
            reason, kind = f"the fingers start inside object {int(g['start_in'])}", "missed"
        elif not hit:
            reason, kind = "the closing line misses the target", "missed"
        elif not on_target:
            other = int(self._face_mesh[f1] if self._face_mesh[f1] != target else self._face_mesh[f2])
            reason, kind = f"the contacts lie on object {other}, not the target", "other_object"
        elif dist > h.max_opening + 1e-12:
            kind = "opening"
            reason = (
                f"the contacts are {1e3 * dist:.0f} mm apart, wider than the "
                f"{1e3 * h.max_opening:.0f} mm opening"
            )
        elif width > h.max_opening + 1e-12:
            kind = "opening"
            reason = (
                f"the opening of {1e3 * width:.0f} mm is wider than the hand's {1e3 * h.max_opening:.0f} mm"
            )
        elif dist < h.min_opening - 1e-12:
            kind = "opening"
            reason = (
                f"the contacts are {1e3 * dist:.0f} mm apart, narrower than the hand's smallest "
                f"opening of {1e3 * h.min_opening:.0f} mm"
            )
        elif width < h.min_opening - 1e-12:
            kind = "opening"
            reason = (
                f"the opening of {1e3 * width:.0f} mm is narrower than the hand's smallest, "
                f"{1e3 * h.min_opening:.0f} mm"
            )
        elif mu > self.mu_valid + _MU_TOL:
            kind = "friction"
            reason = (
                f"needs friction {mu:.1f} > {self.mu_valid:g}"
                if math.isfinite(mu)
                else f"needs friction above {MU_GRID[-1]:.1f}"
            )
        elif below:
            reason, kind = "the hand goes below the table", "below_table"
        elif not free:
            kind = "collision"
            reason = (
                f"the hand collides with object {obj}" if obj >= 0 else "the hand collides with the scene"
            )
        return Judgement(
            valid=reason == "",
            mu=mu,
            collision_free=bool(free),
            contacts=contacts,
            normals=normals,
            reason=reason,
            kind=kind,
        )


def _face_bodies(faces: np.ndarray) -> tuple[np.ndarray, int]:
    """Connected components of faces (m, 3) int64 sharing a vertex: labels (m,) int64 and their count."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = len(faces)
    nv = int(faces.max()) + 1
    rows = np.repeat(np.arange(m), 3)
    g = coo_matrix((np.ones(3 * m), (rows, faces.reshape(-1))), shape=(m, nv)).tocsr()
    n, lab = connected_components(g @ g.T, directed=False)
    return lab.astype(np.int64), int(n)


def _closed_bodies(faces, tris, labels, n) -> tuple[np.ndarray, np.ndarray]:
    """Per body (n,): closed (every edge met once in each direction) and wound inside-out (negative
    signed volume) flags."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    body = np.tile(labels, 3)
    sign = np.where(e[:, 0] < e[:, 1], 1, -1)
    key = np.stack([body, e.min(1), e.max(1)], axis=1)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    bal = np.bincount(inv, weights=sign)
    cnt = np.bincount(inv)
    edge_ok = (bal == 0) & (cnt >= 2)
    body_of_edge = np.zeros(len(bal), dtype=np.int64)
    body_of_edge[inv] = body
    closed = np.bincount(body_of_edge, weights=~edge_ok, minlength=n) == 0
    vol = np.bincount(
        labels, weights=np.einsum("ij,ij->i", tris[:, 0], np.cross(tris[:, 1], tris[:, 2])), minlength=n
    )
    return closed, closed & (vol < 0)


def _check_poses(poses: np.ndarray) -> None:
    """ValueError naming the first pose (k, 4, 4) that is not a finite rigid transform."""
    fin = np.isfinite(poses).all(axis=(1, 2))
    safe = np.where(fin[:, None, None], poses, np.eye(4))
    R = safe[:, :3, :3]
    ortho = np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max(axis=(1, 2)) <= 1e-6
    rot = ortho & (np.linalg.det(R) > 0)
    row = np.abs(safe[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) <= 1e-9
    for ok, what in (
        (fin, "has non-finite entries"),
        (rot, "has a rotation part that is not a rotation (orthonormal, det +1)"),
        (row, "must have the last row [0, 0, 0, 1]"),
    ):
        if not ok.all():
            i = int(np.argmin(ok))
            raise ValueError(f"pose {i} {what}")


def oracle(
    judge: Judge,
    target: int = 0,
    *,
    rng: np.random.Generator,
    n_points: int = 600,
    n_approach: int = 16,
    max_valid: int = 1,
    n_tilt: int = 6,
    tilt_deg: float = 12.0,
    distinct: float = 0.0,
) -> OracleResult:
    """Whether any valid grasp of ``judge``'s hand exists on mesh ``target``, by dense antipodal sampling
    of its true outer surface (no arm).

    1. ``n_points`` points by area on the target's outer surface (samples inside another closed body of
       the scene, such as another piece of the same file, are not on it and are replaced).
    2. Per point, closing lines along the inward normal and ``n_tilt`` more at ``tilt_deg`` around it; one
       batched cast; the fingers close from outside, so the contacts are each line's outermost hits.
    3. Lines whose contacts lie on the target, at most ``max_opening - clearance`` apart (and at least
       ``min_opening``) and in force closure at ``judge.mu_valid`` give grasps: origin midway, tool y from
       contact 1 to contact 2, ``n_approach`` approach directions around it (those pointing up by more than
       about 6 degrees skipped), width = distance + clearance clipped to the hand's range.
    4. Those whose swept boxes stay above the table go, least friction and then the most downward
       approaches first, to :meth:`Judge.judge_many`; the search stops at ``max_valid`` valid grasps.
       With ``distinct`` > 0 (metres) a valid grasp counts only when it is distinct from every grasp
       counted before: in neither order of its first-touch contacts do both lie within ``distinct`` of
       the other grasp's (so ``n_valid`` says how many such grasps exist, up to ``max_valid``).
    """
    if not isinstance(judge, Judge):
        raise ValueError(f"judge must be a Judge, got {type(judge).__name__}")
    if (
        isinstance(target, bool)
        or not isinstance(target, int | np.integer)
        or not (0 <= target < len(judge.meshes))
    ):
        raise ValueError(f"target must be an index in [0, {len(judge.meshes)}), got {target!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    for name, v, lo in (
        ("n_points", n_points, 1),
        ("n_approach", n_approach, 1),
        ("max_valid", max_valid, 1),
        ("n_tilt", n_tilt, 0),
    ):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    if not (isinstance(tilt_deg, int | float) and 0 <= tilt_deg < 90):
        raise ValueError(f"tilt_deg must be in [0, 90) degrees, got {tilt_deg!r}")
    if not (isinstance(distinct, int | float) and math.isfinite(distinct) and distinct >= 0):
        raise ValueError(f"distinct must be a finite number of metres >= 0, got {distinct!r}")
    h = judge.hand
    points, normals = _sample_outer(judge, target, n_points, rng)
    # closing directions: the inward normal, then a ring around it with a random phase per point
    d0 = -normals
    b1, b2 = _perp_basis(d0)
    phase = rng.uniform(0.0, 2 * np.pi, len(d0))[:, None] + 2 * np.pi * np.arange(n_tilt)[None] / max(
        n_tilt, 1
    )
    th = math.radians(tilt_deg)
    ring = math.cos(th) * d0[:, None] + math.sin(th) * (
        np.cos(phase)[..., None] * b1[:, None] + np.sin(phase)[..., None] * b2[:, None]
    )
    dirs = np.concatenate([d0[:, None], ring], axis=1).reshape(-1, 3)
    origins = np.repeat(points, 1 + n_tilt, axis=0)
    n_lines = len(dirs)
    li, fi, t = judge._cast(origins, dirs)
    order = np.lexsort((t, li))
    li, fi, t = li[order], fi[order], t[order]
    first = np.r_[True, li[1:] != li[:-1]]
    last = np.r_[li[1:] != li[:-1], True]
    lines = li[first]
    f1, t1, f2, t2 = fi[first], t[first], fi[last], t[last]
    d = dirs[lines]
    fm = judge._face_mesh
    dist = t2 - t1
    n1 = judge._normals[f1] * np.where(np.sum(judge._normals[f1] * d, axis=1) > 0, -1.0, 1.0)[:, None]
    n2 = judge._normals[f2] * np.where(np.sum(judge._normals[f2] * d, axis=1) < 0, -1.0, 1.0)[:, None]
    _, mu = _mu_from_cos(-np.sum(n1 * d, axis=1), np.sum(n2 * d, axis=1))
    good = (
        (fm[f1] == target)
        & (fm[f2] == target)
        & (dist <= h.max_opening - h.clearance + 1e-12)
        & (dist >= h.min_opening)
        & (mu <= judge.mu_valid + _MU_TOL)
    )
    n_fc = int(good.sum())
    none = OracleResult(False, n_lines, n_fc, 0, None, None, None)
    if n_fc == 0:
        return none
    o = origins[lines[good]]
    y = d[good]
    mid = o + 0.5 * (t1[good] + t2[good])[:, None] * y
    width = np.clip(dist[good] + h.clearance, h.min_opening, h.max_opening)
    # approach directions around each closing axis, angle 0 the most downward one
    down = np.array([0.0, 0.0, -1.0])
    a1 = down - (y @ down)[:, None] * y
    flat = np.linalg.norm(a1, axis=1) < 1e-6
    a1[flat] = _perp_basis(y[flat])[0]
    a1 = _unit(a1)
    a2 = np.cross(y, a1)
    ang = 2 * np.pi * np.arange(n_approach) / n_approach
    z = np.cos(ang)[None, :, None] * a1[:, None] + np.sin(ang)[None, :, None] * a2[:, None]  # (g, a, 3)
    y = np.broadcast_to(y[:, None], z.shape)
    x = np.cross(y, z)
    poses = np.zeros(z.shape[:2] + (4, 4))
    poses[..., :3, 0], poses[..., :3, 1], poses[..., :3, 2] = x, y, z
    poses[..., :3, 3] = mid[:, None]
    poses[..., 3, 3] = 1.0
    widths = np.broadcast_to(width[:, None], z.shape[:2])
    lmu = np.broadcast_to(mu[good][:, None], z.shape[:2])
    keep = z[..., 2] <= 0.1
    poses, widths, zz, lmu = poses[keep], widths[keep], z[..., 2][keep], lmu[keep]
    # the table test of the judge, batched, so that only grasps above the table are judged one by one
    ct = h.box_centres(widths)[:, :, None, :] + judge._corner_offsets[None]
    low = np.einsum("kj,kbcj->kbc", poses[:, 2, :3], ct).min(axis=(1, 2)) + poses[:, 2, 3]
    above = low >= judge.base_z
    poses, widths, zz, lmu = poses[above], widths[above], zz[above], lmu[above]
    # least friction first, then the most downward approaches (randomly among similar ones)
    order = np.lexsort((zz + 0.2 * rng.random(len(zz)), lmu))
    poses, widths = poses[order], widths[order]
    found: list[tuple[Judgement, np.ndarray, float]] = []

    def apart(jd: Judgement) -> bool:  # from every grasp found so far, in both orders of the contacts
        a = jd.contacts
        for other, _, _ in found:
            b = other.contacts
            near = [np.linalg.norm(a - c, axis=1).max() < distinct for c in (b, b[::-1])]
            if any(near):
                return False
        return True

    step = 16
    for s in range(0, len(poses), step):
        for j, jd in enumerate(judge.judge_many(poses[s : s + step], widths[s : s + step], target)):
            if jd.valid and (distinct <= 0 or apart(jd)):
                found.append((jd, poses[s + j], float(widths[s + j])))
                if len(found) >= max_valid:
                    break
        if len(found) >= max_valid:
            break
    if not found:
        return none
    best, pose, w = found[0]
    counted = tuple(jd.contacts.copy() for jd, _, _ in found)
    return OracleResult(True, n_lines, n_fc, len(found), best, pose.copy(), w, counted)


def _sample_outer(
    judge: Judge, target: int, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points (n, 3) float64 world metres drawn by area on mesh ``target``'s outer surface, and the
    outward face normals there (n, 3).  A draw that lies inside another closed body of the scene (found
    by signed crossings of a ray leaving its own face outwards) is dropped and more are drawn."""
    faces = np.flatnonzero(judge._face_mesh == target)
    area = judge._face_area[faces]
    prob = area / area.sum()
    pts, nrm, have = [], [], 0
    frac = 1.0
    for _ in range(8):
        m = int(math.ceil(1.2 * (n - have) / max(frac, 0.05))) + 8
        f = faces[rng.choice(len(faces), size=m, p=prob)]
        r1, r2 = rng.random(m), rng.random(m)
        s = np.sqrt(r1)
        bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
        tri = judge._tri[f]
        q = np.einsum("mi,mij->mj", bary, tri) + judge._centre
        nq = judge._normals[f]
        wob = rng.normal(size=(m, 3))
        ray = _unit(nq + 0.6 * _unit(wob))  # leaves its own face outwards
        li, fi, t = judge._cast(q, ray)
        keep = (t > 1e-9) & (fi != f[li]) & judge._face_closed[fi]
        li, fi = li[keep], fi[keep]
        sign = np.sign(np.sum(judge._normals[fi] * ray[li], axis=1))
        w = np.bincount(
            li * judge._n_bodies + judge._face_body[fi], weights=sign, minlength=m * judge._n_bodies
        ).reshape(m, judge._n_bodies)
        out = ~(np.abs(w) > 0.5).any(axis=1)
        frac = max(out.mean(), 0.0)
        pts.append(q[out])
        nrm.append(nq[out])
        have += int(out.sum())
        if have >= n:
            break
    pts = np.concatenate(pts)[:n]
    nrm = np.concatenate(nrm)[:n]
    return pts, nrm
