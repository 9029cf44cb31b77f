"""Random heaps of graspable objects on a base plane, with their ground truth.

A heap is built one object at a time: each new object (box, cylinder, sphere, ellipsoid, capsule or a
random convex polyhedron, 3-7 cm across at least one axis so an 8 cm parallel-jaw gripper can close on it)
starts outside the heap, slides horizontally towards a target near the centre until it touches what is
already there, then drops straight down until it touches an object or the base plane. Contacts are found
by casting rays from points sampled on both surfaces (Open3D ``RaycastingScene``), so objects touch and
stack but do not interpenetrate (up to the sampling density, well under a millimetre). Everything is
deterministic for a given ``rng``.

:func:`make_heap_of` builds a heap of any objects made of convex pieces (the object set's parts, your own
meshes): ``n`` of them drawn from the given parts, dropped onto the base plane and settled by a physics
engine (:func:`graspsearch.settle.settle`, MuJoCo), so they rest on each other as real parts do. Each
object's true mesh is its settled pieces concatenated (a multi-body mesh, as the object set's files are).

Frames and units: world frame, z up, metres; the base plane is ``z = base_z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from .mesh import Memo

__all__ = [
    "HeapParams",
    "HeapObject",
    "Heap",
    "make_heap",
    "make_heap_of",
    "settle_report",
    "support_pairs",
    "sample_surface",
    "KINDS",
]

#: The object kinds the generator draws from.
KINDS: tuple[str, ...] = ("box", "cylinder", "sphere", "ellipsoid", "capsule", "hull")


@dataclass(frozen=True)
class HeapParams:
    """Parameters of the heap generator (metres)."""

    kinds: tuple[str, ...] = KINDS  #: kinds drawn uniformly
    size_min: float = 0.03  #: smallest extent of the graspable axis
    size_max: float = 0.07  #: largest extent of the graspable axis (below the 8 cm gripper opening)
    long_max: float = 0.10  #: largest extent along the object's long axis
    spread: float = 0.05  #: radius of the disc around the centre where sliding objects aim
    start_radius: float = 0.30  #: distance from the centre where each object starts sliding
    p_stack: float = 0.35  #: probability that an object slides in above the heap and drops onto it
    clearance: float = 0.0002  #: gap left at each contact, metres
    n_samples: int = 3000  #: surface samples per object for contact ray casting
    base_z: float = 0.0  #: height of the base plane
    center: tuple[float, float] = (0.0, 0.0)  #: heap centre on the base plane (x, y)

    def __post_init__(self) -> None:
        bad = [k for k in self.kinds if k not in KINDS]
        if not self.kinds or bad:
            raise ValueError(f"kinds must be a non-empty subset of {KINDS}, got {self.kinds!r}")
        if not (0 < self.size_min <= self.size_max <= self.long_max):
            raise ValueError(
                f"sizes must satisfy 0 < size_min <= size_max <= long_max, got "
                f"{self.size_min}, {self.size_max}, {self.long_max}"
            )
        if not (0 <= self.p_stack <= 1):
            raise ValueError(f"p_stack must be in [0, 1], got {self.p_stack}")
        if self.n_samples < 100:
            raise ValueError(f"n_samples must be >= 100, got {self.n_samples}")


@dataclass(frozen=True, eq=False)
class HeapObject:
    """One object of the heap: ``id`` >= 1, its ground-truth mesh in the world frame and its kind.

    ``pieces`` are its convex pieces in the world frame when it was built of pieces (``mesh`` is then
    their concatenation, or the true surface they approximate when a body was not convex), else empty;
    ``name`` names the part it was made from ("" for primitives).
    """

    id: int
    mesh: trimesh.Trimesh
    kind: str
    pieces: tuple[trimesh.Trimesh, ...] = ()
    name: str = ""


@dataclass(frozen=True, eq=False)
class Heap(Memo):
    """Objects resting on the base plane ``z = base_z`` around ``center`` (x, y)."""

    objects: tuple[HeapObject, ...]
    base_z: float = 0.0
    center: tuple[float, float] = (0.0, 0.0)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def scene_mesh(self) -> trimesh.Trimesh:
        """All objects as one ``trimesh.Trimesh`` (world frame; the base plane is not included)."""
        if "scene" not in self._cache:
            self._cache["scene"] = trimesh.util.concatenate([o.mesh for o in self.objects])
        return self._cache["scene"]

    def object_ids(self) -> np.ndarray:
        """(k,) int32 ids of the objects, in order."""
        return np.array([o.id for o in self.objects], dtype=np.int32)

    def face_labels(self) -> np.ndarray:
        """(m,) int32: the object id of every face of :meth:`scene_mesh`."""
        return np.repeat(self.object_ids(), [len(o.mesh.faces) for o in self.objects])


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points drawn uniformly by area on a triangle mesh; (n, 3) float64, same frame as ``vertices``."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    fi = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    a, b, c = 1 - s, s * (1 - r2), s * r2
    t = tri[fi]
    return a[:, None] * t[:, 0] + b[:, None] * t[:, 1] + c[:, None] * t[:, 2]


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    m = np.eye(4)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def _primitive(kind: str, rng: np.random.Generator, p: HeapParams) -> trimesh.Trimesh:
    """One object of ``kind`` centred at the origin in a resting orientation."""
    g = lambda: rng.uniform(p.size_min, p.size_max)  # noqa: E731  graspable extent
    if kind == "box":
        m = trimesh.creation.box(extents=(rng.uniform(p.size_min, p.long_max), g(), g()))
    elif kind == "cylinder":
        m = trimesh.creation.cylinder(
            radius=0.5 * g(), height=rng.uniform(p.size_min, p.long_max), sections=40
        )
        if rng.random() < 0.5:
            m.apply_transform(_rot("x", math.pi / 2))  # lying on its side
    elif kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=3, radius=0.5 * g())
    elif kind == "ellipsoid":
        m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        radii = 0.5 * np.array([rng.uniform(p.size_min, p.long_max), g(), g()])
        radii[2] = min(radii[2], radii[1])  # rests on its flattest side
        m.apply_scale(radii)
    elif kind == "capsule":
        r = 0.5 * g()
        m = trimesh.creation.capsule(height=rng.uniform(0.0, p.long_max - 2 * r), radius=r, count=[24, 24])
        m.apply_transform(_rot("y", math.pi / 2))  # lying
    elif kind == "hull":
        ext = np.array([rng.uniform(p.size_min, p.long_max), g(), g()])
        pts = (rng.random((24, 3)) - 0.5) * ext
        m = trimesh.convex.convex_hull(pts)
    else:  # pragma: no cover - HeapParams validates kinds
        raise ValueError(f"unknown kind {kind!r}")
    m.apply_transform(_rot("z", rng.uniform(0, 2 * math.pi)))
    m.apply_translation(-m.bounds.mean(axis=0))
    m.fix_normals()
    return m


def _travel(scene_v, scene_f, scene_pts, obj_v, obj_f, obj_pts, direction) -> float:
    """How far the object can move along ``direction`` (unit (3,)) before touching the scene; inf if never."""
    import open3d as o3d

    best = math.inf
    for v, f, pts, d in ((scene_v, scene_f, obj_pts, direction), (obj_v, obj_f, scene_pts, -direction)):
        if len(f) == 0 or len(pts) == 0:
            continue
        rc = o3d.t.geometry.RaycastingScene()
        rc.add_triangles(
            o3d.core.Tensor(np.asarray(v, np.float32)), o3d.core.Tensor(np.asarray(f, np.uint32))
        )
        rays = np.hstack([pts, np.broadcast_to(d, pts.shape)]).astype(np.float32)
        t = rc.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        best = min(best, float(t.min()))
    return best


def make_heap(n_objects: int, rng: np.random.Generator, *, params: HeapParams | None = None) -> Heap:
    """Build a heap of ``n_objects`` objects (ids 1..n) resting on the base plane.

    Parameters
    ----------
    n_objects : number of objects, >= 1
    rng : the source of randomness; the same generator state gives the same heap
    params : generator parameters

    Returns
    -------
    Heap with ``objects`` (ground-truth meshes in the world frame) and ``base_z``.
    """
    p = params or HeapParams()
    if isinstance(n_objects, bool) or not isinstance(n_objects, int | np.integer) or n_objects < 1:
        raise ValueError(f"n_objects must be an integer >= 1, got {n_objects!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    centre = np.array([p.center[0], p.center[1], 0.0])
    objects: list[HeapObject] = []
    sv = np.zeros((0, 3))
    sf = np.zeros((0, 3), dtype=np.int64)
    spts = np.zeros((0, 3))
    top = p.base_z
    for i in range(int(n_objects)):  # one iteration per object, not per vertex
        kind = p.kinds[int(rng.integers(len(p.kinds)))]
        m = _primitive(kind, rng, p)
        half_h = 0.5 * (m.bounds[1, 2] - m.bounds[0, 2])
        phi = rng.uniform(0, 2 * math.pi)
        start = centre + p.start_radius * np.array([math.cos(phi), math.sin(phi), 0.0])
        rr, ang = p.spread * math.sqrt(rng.random()), rng.uniform(0, 2 * math.pi)
        target = centre + rr * np.array([math.cos(ang), math.sin(ang), 0.0])
        stacked = bool(objects) and rng.random() < p.p_stack
        z0 = (top + 0.005 if stacked else p.base_z + p.clearance) + half_h
        v = np.asarray(m.vertices) + np.array([start[0], start[1], z0])
        pts = np.vstack([v, sample_surface(v, np.asarray(m.faces), p.n_samples, rng)])
        d = target - start
        dist = float(np.linalg.norm(d))
        d = d / dist
        t = min(dist, _travel(sv, sf, spts, v, m.faces, pts, d) - p.clearance)
        shift = d * max(t, 0.0)
        v, pts = v + shift, pts + shift
        down = np.array([0.0, 0.0, -1.0])
        t = min(float(v[:, 2].min()) - p.base_z, _travel(sv, sf, spts, v, m.faces, pts, down)) - p.clearance
        v, pts = v + down * max(t, 0.0), pts + down * max(t, 0.0)
        mesh = trimesh.Trimesh(v, np.asarray(m.faces), process=False)
        objects.append(HeapObject(id=i + 1, mesh=mesh, kind=kind))
        sf = np.vstack([sf, np.asarray(m.faces) + len(sv)])
        sv = np.vstack([sv, v])
        spts = np.vstack([spts, pts])
        top = max(top, float(v[:, 2].max()))
    return Heap(
        objects=tuple(objects), base_z=float(p.base_z), center=(float(p.center[0]), float(p.center[1]))
    )


def _part_pieces(part, i: int) -> tuple[tuple[trimesh.Trimesh, ...], str, str, trimesh.Trimesh | None]:
    """(pieces, kind, name, surface) of one part: an object with ``pieces`` (and ``kind``, ``name`` and
    ``surface`` when it has them), a sequence of meshes, or one mesh. A mesh or a sequence is split into
    convex pieces where it is not convex (:func:`graspsearch.settle.physical_pieces`); ``surface`` is then
    the true surface, else None."""
    from graspsearch.settle import physical_pieces

    if isinstance(part, trimesh.Trimesh):
        pieces, surface = physical_pieces(part)
        return pieces, "mesh", f"mesh{i}", surface
    if hasattr(part, "pieces"):
        kind, name = str(getattr(part, "kind", "part")), str(getattr(part, "name", f"part{i}"))
        return tuple(part.pieces), kind, name, getattr(part, "surface", None)
    meshes = tuple(part)
    if not meshes or not all(isinstance(q, trimesh.Trimesh) for q in meshes):
        raise ValueError(f"parts[{i}] must be a mesh, a sequence of meshes or a part with pieces")
    pieces, surface = physical_pieces(meshes)
    return pieces, "pieces", f"part{i}", surface


def make_heap_of(
    parts,
    n_objects: int,
    rng: np.random.Generator,
    *,
    params=None,
    replace: bool = False,
) -> tuple[Heap, object]:
    """A heap of ``n_objects`` objects drawn from ``parts`` and settled by physics (ids 1..n).

    Parameters
    ----------
    parts : the parts to draw from: objects with ``pieces`` (convex closed ``trimesh.Trimesh``, metres;
        ``kind``, ``name`` and the true ``surface`` the pieces approximate are kept when present, as
        :class:`graspsearch.partset.Part` has them), or meshes, or sequences of meshes (the bodies
        of one part): bodies that are not convex are cut into convex pieces for the engine
        (:func:`graspsearch.settle.physical_pieces`, which needs the ``coacd`` package for them)
    n_objects : number of objects, >= 1 (at most ``len(parts)`` unless ``replace``)
    rng : the source of randomness (which parts, their start poses); the same state gives the same heap
    params : :class:`graspsearch.settle.SettleParams` (its ``base_z`` and ``center`` are the heap's)
    replace : draw parts with replacement

    Returns
    -------
    (heap, settle_result): the :class:`Heap` (objects' meshes are their settled pieces concatenated, or
    their true surfaces where the pieces only approximate them, in the world frame) and the
    :class:`graspsearch.settle.SettleResult` (rest, interpenetration, heights).

    Raises
    ------
    ValueError
        bad ``n_objects``, ``rng`` or parts, or more objects than parts without ``replace``.
    """
    from graspsearch.settle import SettleParams, settle

    p = params or SettleParams()
    if isinstance(n_objects, bool) or not isinstance(n_objects, int | np.integer) or n_objects < 1:
        raise ValueError(f"n_objects must be an integer >= 1, got {n_objects!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    parts = list(parts)
    if not parts:
        raise ValueError("parts must hold at least one part")
    if not replace and n_objects > len(parts):
        raise ValueError(f"n_objects {n_objects} is more than the {len(parts)} parts (use replace=True)")
    chosen = rng.choice(len(parts), size=int(n_objects), replace=replace)
    # a part drawn twice (replace=True) is described, and cut, once
    described_of = {c: _part_pieces(parts[c], c) for c in dict.fromkeys(map(int, chosen))}
    described = [described_of[int(c)] for c in chosen]
    res = settle([d[0] for d in described], rng, p)
    objects = tuple(
        HeapObject(
            id=i + 1,
            mesh=_settled_surface(res, i, pieces, surface),
            kind=kind,
            pieces=res.pieces[i],
            name=name,
        )
        for i, (pieces, kind, name, surface) in enumerate(described)
    )
    heap = Heap(objects=objects, base_z=float(p.base_z), center=(float(p.center[0]), float(p.center[1])))
    return heap, res


def _settled_surface(res, i: int, pieces, surface: trimesh.Trimesh | None) -> trimesh.Trimesh:
    """Object ``i``'s true mesh where it settled: its pieces (``res.meshes[i]``), or its ``surface`` when
    the pieces only approximate it, moved as :func:`graspsearch.settle.settle` moved the pieces (about
    their mean vertex, then by ``res.poses[i]``)."""
    if surface is None:
        return res.meshes[i]
    centre = np.vstack([np.asarray(q.vertices) for q in pieces]).mean(axis=0)
    pose = res.poses[i]
    v = (np.asarray(surface.vertices, dtype=np.float64) - centre) @ pose[:3, :3].T + pose[:3, 3]
    return trimesh.Trimesh(v, np.asarray(surface.faces), process=False)


def settle_report(res) -> dict[str, float | bool]:
    """The settling checks of a :class:`graspsearch.settle.SettleResult` as plain values: ``at_rest``,
    ``max_penetration_mm``, ``min_height_mm`` (lowest point above the plane), ``sim_time_s`` and
    ``max_speed_mm_s`` and ``max_spin_rad_s`` (the fastest body's final linear and angular speeds: why a
    heap is not at rest)."""
    return {
        "at_rest": bool(res.at_rest),
        "max_penetration_mm": 1e3 * float(res.max_penetration),
        "min_height_mm": 1e3 * float(res.min_height),
        "sim_time_s": float(res.sim_time),
        "max_speed_mm_s": 1e3 * float(np.max(res.max_speed, initial=0.0)),
        "max_spin_rad_s": float(np.max(res.max_spin, initial=0.0)),
    }


def support_pairs(heap: Heap, *, tol: float = 0.002, n_samples: int = 3000, seed: int = 0) -> set:
    """Set of (a, b) object ids: object a rests on object b (ground truth).

    a rests on b when points of a's surface lie within ``tol`` metres of b's surface and above b there
    (the contact's outward normal on b points up, cosine > 0.3), and a is not lower than b overall.
    Two objects never rest on each other: where each touches the other's upward faces so (two parts
    side by side on the table, their sloping faces touching), neither rests on the other. Counting both
    left heaps of parts that all lie on the table with no free object at all (2 of 30 settled heaps).
    ``n_samples`` points are sampled on each object (``seed`` makes it deterministic).
    """
    rng = np.random.default_rng(seed)
    out: set = set()
    objs = heap.objects
    samples = [
        np.vstack([_some_vertices(o.mesh, rng), sample_surface(*_vf(o.mesh), n_samples, rng)]) for o in objs
    ]
    for b in objs:  # one step per pair of objects, all points at once
        q = trimesh.proximity.ProximityQuery(b.mesh)
        lo, hi = b.mesh.bounds
        corners = cKDTree(np.asarray(b.mesh.vertices))
        # a point within tol of b's surface is within tol plus b's longest edge of one of its corners
        reach = tol + float(np.asarray(b.mesh.edges_unique_length).max())
        for a, pts in zip(objs, samples, strict=True):
            if a is b:
                continue
            near = pts[((pts >= lo - tol) & (pts <= hi + tol)).all(axis=1)]
            if len(near):
                near = near[np.isfinite(corners.query(near, distance_upper_bound=reach)[0])]
            if len(near) == 0:
                continue
            # in chunks: trimesh refuses a query whose candidate faces are too many at once (a dense scan)
            found = [q.on_surface(near[i : i + _QUERY_CHUNK]) for i in range(0, len(near), _QUERY_CHUNK)]
            closest, dist, tri = (np.concatenate(x) for x in zip(*found, strict=True))
            ok = dist < tol
            if not ok.any():
                continue
            up = np.asarray(b.mesh.face_normals)[tri[ok], 2]
            above = near[ok, 2] >= closest[ok, 2] - tol
            if ((up > 0.3) & above).sum() >= 3 and a.mesh.bounds[0, 2] >= b.mesh.bounds[0, 2] - tol:
                out.add((a.id, b.id))
    return {(a, b) for a, b in out if (b, a) not in out}


#: points of one proximity query in :func:`support_pairs`, and the most vertices of a mesh it samples
_QUERY_CHUNK = 4000
_MAX_VERTICES = 20000


def _some_vertices(m: trimesh.Trimesh, rng: np.random.Generator) -> np.ndarray:
    """The mesh's vertices, or :data:`_MAX_VERTICES` of them drawn at random from a denser mesh."""
    v = np.asarray(m.vertices)
    return v if len(v) <= _MAX_VERTICES else v[np.sort(rng.choice(len(v), _MAX_VERTICES, replace=False))]


def _vf(m: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(m.vertices), np.asarray(m.faces)
