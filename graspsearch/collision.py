"""Collision of the gripper with the scene (the only module that imports fcl).

A :class:`SceneCollider` holds one BVH of the scene's triangles (every object, the one to grasp included)
and the base plane ``z = base_z``; it is built once per scene and then answers, for gripper poses, whether
the opened gripper collides at the pose or anywhere on the straight approach from the pre-grasp pose.

The approach is a translation along tool z, so the volume a box sweeps is that box lengthened backwards
by the approach distance: one exact check per box (see :meth:`graspsearch.gripper.Gripper.boxes`).
The finger pads stand ``clearance / 2`` off the contacts when opened, so the object itself is checked like
any other obstacle: nothing but the empty pad zone is exempt.

Frames and units: world frame, z up, metres; poses are ``world_M_tool`` (4, 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import fcl
import numpy as np

from .gripper import Gripper
from .mesh import cluster_vertices

__all__ = [
    "CollisionParams",
    "PART_COLLISION",
    "SceneCollider",
    "FreeSpaceParams",
    "FreeSpace",
    "finite_poses",
    "cluster_vertices",
    "gripper_radius",
    "box_surface_points",
]


@dataclass(frozen=True)
class CollisionParams:
    """Margins of the collision check, metres."""

    plane_margin: float = 0.002  #: every gripper box must stay this far above the base plane
    cell: float = 0.004  #: the scene is simplified by vertex clustering on a grid this fine (0: not at all)
    inflate: float = 0.0015  #: every gripper box grows by this on each side (covers the simplification)

    def __post_init__(self) -> None:
        for name in ("plane_margin", "cell", "inflate"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"collision.{name} must be a finite number, got {v!r}")
        if self.cell < 0 or self.inflate < 0:
            raise ValueError(
                f"collision.cell and collision.inflate must be >= 0, got {self.cell}, {self.inflate}"
            )


#: The margins for a part given as its own mesh (``Planner.plan_mesh``): the mesh is the true surface, so
#: nothing is simplified and the margins only cover numerical error (the united bodies of a multi-body
#: file already stand 0.2 mm proud of the true surface). On 50 development parts, margins of 1 mm and
#: 0.5 mm found a grasp the judge accepts on 0.60 of them, 0.5 mm and 0.2 mm inflation on 0.64 (the
#: oracle: 0.80). With the contacts 12 mm back from the finger tips (the hand's default then), parts
#: 12-15 mm tall left the tips a millimetre or two above the table: of the 20 parts the oracle could
#: grasp and the planner could not with those margins, 0.1 mm and 0.1 mm found a grasp the judge accepts
#: on 10 (0.2 mm inflation: 8), and every grasp returned on all 127 parts of ``bench parts`` still held
#: (README, Measured).
PART_COLLISION = CollisionParams(plane_margin=0.0001, cell=0.0, inflate=0.0001)


def gripper_radius(gripper: Gripper, sweep: float | None = None) -> float:
    """Largest distance from the tool origin of any corner of the opened, swept gripper boxes, metres:
    scene parts farther than this from every contact can never touch the gripper."""
    d = gripper.pregrasp_distance if sweep is None else sweep
    sizes, centres = gripper.boxes(gripper.max_opening, d)
    return float(np.linalg.norm(np.abs(centres) + 0.5 * sizes, axis=1).max())


def finite_poses(world_M_tool: np.ndarray) -> np.ndarray:
    """``(...,) bool``: which of the poses ``(..., 4, 4)`` are finite (NaN or inf crash fcl)."""
    m = np.asarray(world_M_tool, dtype=np.float64)
    return np.isfinite(m).all(axis=(-2, -1))


class SceneCollider:
    """The scene's triangles as one fcl BVH, plus the base plane.

    Parameters
    ----------
    vertices : (n, 3) float, metres, world frame
    faces : (m, 3) int, triangles; may be empty (then only the plane is an obstacle)
    base_z : height of the base plane, metres
    params : :class:`CollisionParams` (the scene is simplified to ``params.cell`` first)
    crop : ((3,), (3,)) world box (lo, hi): only faces whose bounding box meets it are kept, or None
    """

    def __init__(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        base_z: float,
        params: CollisionParams | None = None,
        *,
        crop: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
        f = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
        if not np.isfinite(v).all():
            raise ValueError("scene vertices contain non-finite values")
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"scene faces index vertices out of range [0, {len(v)})")
        if not math.isfinite(float(base_z)):
            raise ValueError(f"base_z must be finite, got {base_z!r}")
        self.params = params if params is not None else CollisionParams()
        self.base_z = float(base_z)
        if crop is not None and len(f):
            lo, hi = (np.asarray(c, dtype=np.float64).reshape(3) for c in crop)
            tri = v[f]
            f = f[np.all((tri.min(axis=1) <= hi) & (tri.max(axis=1) >= lo), axis=1)]
        if self.params.cell > 0 and len(f):
            v, f = cluster_vertices(v, f, self.params.cell)
        if len(f):
            # only the vertices of the kept faces (the clustering keeps every cell of the whole scene):
            # the same triangles, and fcl builds its tree in half the time
            used = np.zeros(len(v), dtype=bool)
            used[f.ravel()] = True
            v, f = v[used], (np.cumsum(used) - 1)[f]
        self.n_faces = len(f)
        self._scene = None
        self._box = None  # the scene triangles' bounding box (lo, hi), world frame
        if len(f):
            self._box = (v.min(axis=0), v.max(axis=0))
            bvh = fcl.BVHModel()
            bvh.beginModel(len(f), len(v))
            bvh.addSubModel(v, f.astype(np.int32))
            bvh.endModel()
            self._scene = fcl.CollisionObject(bvh, fcl.Transform())
        self._request = fcl.CollisionRequest()

    @classmethod
    def from_meshes(
        cls, meshes, base_z: float, params: CollisionParams | None = None, *, crop=None
    ) -> SceneCollider:
        """One collider over several meshes (anything with ``vertices`` and ``faces`` arrays)."""
        vs, fs, off = [], [], 0
        for m in meshes:
            v = np.asarray(m.vertices, dtype=np.float64)
            vs.append(v)
            fs.append(np.asarray(m.faces, dtype=np.int64) + off)
            off += len(v)
        if not vs:
            return cls(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), base_z, params)
        return cls(np.concatenate(vs), np.concatenate(fs), base_z, params, crop=crop)

    # -- checks -------------------------------------------------------------------------------------
    def below_plane(self, gripper: Gripper, world_M_tool: np.ndarray, width: float, sweep: float = 0.0):
        """``(k,) bool``: which poses ``(k, 4, 4)`` put a (swept) box below ``base_z + plane_margin``.

        Non-finite poses count as below (rejected)."""
        m = np.asarray(world_M_tool, dtype=np.float64).reshape(-1, 4, 4)
        ok = finite_poses(m)
        out = np.ones(len(m), dtype=bool)
        if ok.any():
            corners = gripper.box_corners(m[ok], width, sweep)  # (k, 3, 8, 3)
            out[ok] = corners[..., 2].min(axis=(1, 2)) < self.base_z + self.params.plane_margin
        return out

    def hits_scene(self, gripper: Gripper, world_M_tool: np.ndarray, width: float, sweep: float = 0.0):
        """``(k,) bool``: which poses ``(k, 4, 4)`` make a (swept) gripper box touch a scene triangle.

        Non-finite poses count as colliding and never reach fcl. fcl has no batch query, so this loops
        over the k poses (a handful of approach directions per contact pair), three boxes each, stopping
        at the first hit.
        """
        m = np.asarray(world_M_tool, dtype=np.float64).reshape(-1, 4, 4)
        fin = finite_poses(m)
        out = ~fin
        if self._scene is None:
            return out
        sizes, centres = gripper.boxes(width, sweep)
        geoms = [fcl.Box(*s) for s in sizes + 2 * self.params.inflate]
        world_c = np.einsum("kij,bj->kbi", m[:, :3, :3], centres) + m[:, None, :3, 3]  # (k, 3, 3)
        for k in np.flatnonzero(fin):
            r = m[k, :3, :3]
            for b in range(3):
                obj = fcl.CollisionObject(geoms[b], fcl.Transform(r, world_c[k, b]))
                if fcl.collide(obj, self._scene, self._request, fcl.CollisionResult()):
                    out[k] = True
                    break
        return out

    def collides(self, gripper: Gripper, world_M_tool: np.ndarray, width: float, approach: bool = True):
        """``(k,) bool``: the gripper, opened to ``width``, collides at ``world_M_tool`` (k, 4, 4) or, when
        ``approach``, anywhere on the straight approach from ``gripper.pregrasp_distance`` back.

        The plane test (vectorised) runs first; fcl only sees the poses that pass it.
        """
        m = np.asarray(world_M_tool, dtype=np.float64).reshape(-1, 4, 4)
        sweep = gripper.pregrasp_distance if approach else 0.0
        out = self.below_plane(gripper, m, width, sweep)
        rest = np.flatnonzero(~out)
        if rest.size:
            out[rest] = self.hits_scene(gripper, m[rest], width, sweep)
        return out

    def capsules_hit(self, starts: np.ndarray, ends: np.ndarray, radius: float) -> bool:
        """Whether any capsule of ``radius`` metres around the segments ``starts[i] -> ends[i]`` ((k, 3)
        each, world frame) touches a scene triangle or dips below the base plane; used for the arm's
        links. Non-finite segments count as touching."""
        a = np.asarray(starts, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(ends, dtype=np.float64).reshape(-1, 3)
        if not (np.isfinite(a).all() and np.isfinite(b).all()):
            return True
        if np.minimum(a[:, 2], b[:, 2]).min() - radius < self.base_z + self.params.plane_margin:
            return True
        if self._scene is None:
            return False
        d = b - a
        length = np.linalg.norm(d, axis=1)
        # a capsule whose bounding box lies clear of the scene triangles' touches none of them (most of an
        # arm's links lie far from the part it grasps): fcl sees the others only
        lo, hi = self._box
        reach = radius + 1e-6
        near = ((np.minimum(a, b) - reach <= hi) & (np.maximum(a, b) + reach >= lo)).all(axis=1)
        for k in np.flatnonzero((length > 1e-9) & near):
            z = d[k] / length[k]
            x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
            x /= np.linalg.norm(x)
            r = np.column_stack([x, np.cross(z, x), z])
            obj = fcl.CollisionObject(fcl.Capsule(radius, length[k]), fcl.Transform(r, 0.5 * (a[k] + b[k])))
            if fcl.collide(obj, self._scene, self._request, fcl.CollisionResult()):
                return True
        return False


def box_surface_points(sizes: np.ndarray, centres: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Points on the surfaces of axis-aligned boxes, about ``steps[b]`` metres apart.

    sizes, centres : (b, 3) float64, full extents and centres (e.g. from :meth:`Gripper.boxes`)
    steps : (b,) float64, spacing per box

    Returns ``(n, 3) float64`` in the boxes' frame (all boxes together).
    """
    out = []
    for size, centre, step in zip(sizes, centres, steps, strict=True):
        axes = [np.linspace(-0.5, 0.5, max(int(np.ceil(sz / step)), 1) + 1) * sz for sz in size]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        on_face = np.isclose(np.abs(g), 0.5 * size).any(axis=1)
        out.append(g[on_face] + centre)
    return np.concatenate(out)


@dataclass(frozen=True)
class FreeSpaceParams:
    """What counts as space the range views saw empty."""

    margin: float = 0.003  #: metres in front of the measured surface, along the ray ...
    sigmas: float = 3.0  #: ... plus this many standard deviations of the depth noise there
    finger_step: float = 0.003  #: metres between sample points on the finger boxes
    palm_step: float = 0.01  #: metres between sample points on the palm box

    def __post_init__(self) -> None:
        for name in ("margin", "sigmas", "finger_step", "palm_step"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"free_space.{name} must be a finite number >= 0, got {v!r}")
        if self.finger_step <= 0 or self.palm_step <= 0:
            raise ValueError("free_space.finger_step and free_space.palm_step must be > 0")


class FreeSpace:
    """The space the range views saw to be empty, against occlusions the scene mesh cannot show.

    A point is *known free* when some view covers it (it projects inside the image onto a pixel with a
    return) and it lies in front of that pixel's measured depth by more than ``tol = margin + sigmas *
    sigma(depth)``. It is *occluded* when views cover it, none sees it free, and in every one it lies more
    than ``tol`` behind the measured depth: inside an object or in the occluded gaps between touching
    objects, which have no triangles to collide with. A point within ``tol`` of a measured surface in
    some view is neither: there the mesh holds the surface, and the mesh check decides (counting such
    points as unseen refused the fingers of tight grasps beside thin ribs and between touching parts:
    on 180 plans of 60 heaps of settled parts, 11 more heaps got a valid grasp and none got an invalid
    one). Points no view covers are outside the sensed volume and pass.

    Parameters
    ----------
    views : :class:`graspsearch.rangeview.RangeView` objects (depth, intrinsics, pose, noise)
    params : :class:`FreeSpaceParams`
    """

    def __init__(self, views, params: FreeSpaceParams | None = None) -> None:
        self.params = params if params is not None else FreeSpaceParams()
        self.views = tuple(views)
        if not self.views:
            raise ValueError("free space needs at least one range view")

    def unknown(self, points: np.ndarray) -> np.ndarray:
        """``(n,) bool``: occluded (points (n, 3), world frame): covered by some view, and in every view
        that covers it more than the tolerance behind the measured surface (see the class)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        covered = np.zeros(len(p), dtype=bool)
        seen = np.zeros(len(p), dtype=bool)  # in front of, or within the tolerance of, a measured surface
        for view in self.views:
            m = view.world_M_sensor
            ps = (p - m[:3, 3]) @ m[:3, :3]
            z = ps[:, 2]
            zs = np.where(z > 1e-6, z, 1.0)
            u = np.rint(view.fx * ps[:, 0] / zs + view.cx).astype(np.int64)
            v = np.rint(view.fy * ps[:, 1] / zs + view.cy).astype(np.int64)
            h, w = view.depth.shape
            inside = (z > 1e-6) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
            d = np.zeros(len(p))
            d[inside] = view.depth[v[inside], u[inside]]
            cov = inside & (d > 0)
            tol = self.params.margin + self.params.sigmas * view.noise.sigma(d)
            covered |= cov
            seen |= cov & (z <= d + tol)
        return covered & ~seen

    def gripper_unknown(
        self, gripper: Gripper, world_M_tool: np.ndarray, width: float, sweep: float = 0.0
    ) -> np.ndarray:
        """``(k,) bool``: which poses (k, 4, 4) put a sample point of the (swept) gripper boxes into
        occluded space (:meth:`unknown`)."""
        m = np.asarray(world_M_tool, dtype=np.float64).reshape(-1, 4, 4)
        sizes, centres = gripper.boxes(width, sweep)
        p = self.params
        local = box_surface_points(sizes, centres, np.array([p.finger_step, p.finger_step, p.palm_step]))
        world = np.einsum("kij,nj->kni", m[:, :3, :3], local) + m[:, None, :3, 3]
        return self.unknown(world.reshape(-1, 3)).reshape(len(m), -1).any(axis=1)
