"""Deterministic test objects: the paper's box, sphere, cylinder and arbitrarily shaped object (ASO).

Each object is a closed, outward-wound :class:`~graspsearch.mesh.Mesh` resting on the plane ``z = 0``
(its lowest vertex), sized for a parallel-jaw gripper with an 8 cm opening, with the vertex count of the
paper's Table 1 at the default ``scale``:

==========  ========  ==============================================================
object      vertices  shape
==========  ========  ==============================================================
box         602       5 x 6 x 8 cm, a 10 x 10 x 10 grid on its faces
sphere      ~713      radius 3 cm, latitude rings with one ring on the equator
cylinder    ~437      radius 2.5 cm, height 8 cm, standing on a cap
aso         744       a 12 cm bean: two unequal lobes joined by a concave waist
==========  ========  ==============================================================

``scale`` multiplies the vertex count (about ``scale`` times as many vertices, same shape and size), which
the speed benchmark uses for ~5 000 and ~50 000 vertices: ``box(scale=8.3)``, ``box(scale=83)``.

The box, sphere and cylinder are centrally symmetric point sets with a ring of vertices at the height of
their centre of gravity, so their exact best grasp (q = 1) is a vertex pair; the ASO has none.

All surfaces are triangulated as the convex hull of their vertices' directions from an interior centre
(each object is star-shaped about it), so every vertex is used and the winding is outward.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import ConvexHull

from .mesh import Mesh

__all__ = ["box", "sphere", "cylinder", "aso", "TEST_OBJECTS", "PAPER_VERTICES", "star_mesh"]

#: Vertex counts of the paper's Table 1.
PAPER_VERTICES: dict[str, int] = {"box": 605, "sphere": 713, "cylinder": 437, "aso": 744}


def star_mesh(points: np.ndarray, centre: np.ndarray | None = None) -> Mesh:
    """Triangulate points on a surface that is star-shaped about ``centre`` and rest it on ``z = 0``.

    The triangulation is the convex hull of the unit directions ``points - centre``: every point becomes a
    vertex (the directions all lie on the unit sphere) and faces are wound outward.

    Parameters
    ----------
    points : (n, 3) float64, metres; no two in the same direction from ``centre``
    centre : (3,) float64, metres; the mean of the points when omitted

    Raises
    ------
    ValueError
        when the hull drops a point (two points in nearly the same direction).
    """
    p = np.asarray(points, dtype=np.float64)
    c = p.mean(axis=0) if centre is None else np.asarray(centre, dtype=np.float64)
    d = p - c
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hull = ConvexHull(d)
    if len(hull.vertices) != len(p):
        raise ValueError(f"points: {len(p) - len(hull.vertices)} points are not on the hull of directions")
    f = hull.simplices.astype(np.int64)
    tri = d[f]
    outward = np.einsum("ij,ij->i", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), tri.mean(axis=1))
    f = np.where((outward < 0)[:, None], f[:, [0, 2, 1]], f)
    p = p - np.array([0.0, 0.0, p[:, 2].min()])
    return Mesh.from_arrays(p, f, base_z=0.0, normal_cone=False)


def _rings(n_around: np.ndarray, z: np.ndarray, radius: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Points on horizontal circles: ring k has ``n_around[k]`` points at height ``z[k]``, ``radius[k]``.

    Returns ``(sum(n_around), 3) float64``.
    """
    ring = np.repeat(np.arange(len(n_around)), n_around)
    start = np.r_[0, np.cumsum(n_around)[:-1]]
    k = np.arange(ring.size) - start[ring]
    phi = 2.0 * np.pi * k / n_around[ring] + phase[ring]
    return np.column_stack([radius[ring] * np.cos(phi), radius[ring] * np.sin(phi), z[ring]])


def _even(x: np.ndarray) -> np.ndarray:
    return np.maximum(2 * np.round(np.asarray(x) / 2.0), 2).astype(np.int64)


def box(size: tuple[float, float, float] = (0.05, 0.06, 0.08), scale: float = 1.0) -> Mesh:
    """A box ``size`` (x, y, z, metres) with a grid of about 600 * ``scale`` vertices on its faces.

    Each edge has an even number of segments (10 at ``scale=1``), so each face has a vertex at its centre.
    The default proportions matter to the search: from random starts it needs about 32 iterations on
    5 x 6 x 8 cm, 35 on 6 x 5 x 7 cm and 45 on a 6 cm cube (squatter boxes have more starts that climb
    first to a local optimum with the fingers on two perpendicular faces).
    """
    s = _even(10.0 * np.sqrt(scale))
    half = 0.5 * np.asarray(size, dtype=np.float64)
    g = np.linspace(-1.0, 1.0, s + 1)
    a, b, c = np.meshgrid(g, g, g, indexing="ij")
    cube = np.column_stack([a.ravel(), b.ravel(), c.ravel()])
    cube = cube[np.abs(cube).max(axis=1) == 1.0]
    # a tiny deterministic tilt of the directions' centre breaks the grid's co-circular ties in the hull
    return star_mesh(cube * half, centre=np.array([1e-4, 2e-4, 3e-4]) * half)


def _sphere_rings(n_lat: int, density: float) -> tuple[np.ndarray, np.ndarray]:
    """Latitudes (n_lat,) and even point counts per ring of a sphere with ``n_lat`` (odd) rings.

    ``density`` scales the points per ring against the spacing of the rings."""
    lat = (np.arange(n_lat) - (n_lat - 1) / 2) * np.pi / (n_lat + 1)
    return lat, _even(density * 2.0 * np.cos(lat) * (n_lat + 1))


def sphere(radius: float = 0.03, scale: float = 1.0) -> Mesh:
    """A sphere of about 713 * ``scale`` vertices on latitude rings; one ring lies on the equator.

    The number of rings (odd) is the one whose vertex count comes closest to ``713 * scale``. Ring counts
    are even and rings at +/- latitude share their phase, so every vertex has its exact antipode.
    """
    target = PAPER_VERTICES["sphere"] * scale
    rings = 2 * np.arange(1, int(np.sqrt(target)) + 2) + 1
    cands = [(n, g) for n in rings for g in np.linspace(0.9, 1.1, 21)]
    counts = np.array([_sphere_rings(int(n), g)[1].sum() + 2 for n, g in cands])
    n, g = cands[int(np.argmin(np.abs(counts - target) + 1e-3 * np.abs(np.array(cands)[:, 1] - 1.0)))]
    lat, n_around = _sphere_rings(int(n), g)
    idx = np.arange(len(lat))
    phase = np.where(np.minimum(idx, idx[::-1]) % 2 == 0, 0.0, np.pi / n_around)
    pts = _rings(n_around, radius * np.sin(lat), radius * np.cos(lat), phase)
    pts = np.vstack([pts, [[0.0, 0.0, radius], [0.0, 0.0, -radius]]])
    return star_mesh(pts, centre=np.zeros(3))


def _cylinder_points(radius: float, height: float, n_around: int, density: float) -> np.ndarray:
    """Points of the cylinder; ``density`` scales the number of side rings against the points around."""
    step = 2.0 * np.pi * radius / n_around
    n_side = int(2 * np.round(0.5 * density * height / step) + 1)
    z_side = np.linspace(-0.5 * height, 0.5 * height, n_side)
    n_cap = max(int(np.round(radius / step)), 1)
    r_cap = radius * np.arange(n_cap - 1, 0, -1) / n_cap  # inner rings, outermost first
    cnt_cap = _even(2.0 * np.pi * r_cap / step)
    z = np.r_[z_side, np.full(len(r_cap), 0.5 * height), np.full(len(r_cap), -0.5 * height)]
    r = np.r_[np.full(n_side, radius), r_cap, r_cap]
    cnt = np.r_[np.full(n_side, n_around), cnt_cap, cnt_cap]
    mirror = np.r_[np.arange(n_side), np.arange(len(r_cap)), np.arange(len(r_cap))]
    phase = np.where(np.minimum(mirror, np.r_[np.arange(n_side)[::-1], mirror[n_side:]]) % 2 == 0, 0.0,
                     np.pi / cnt)
    pts = _rings(cnt, z, r, phase)
    return np.vstack([pts, [[0.0, 0.0, 0.5 * height], [0.0, 0.0, -0.5 * height]]])


def cylinder(radius: float = 0.025, height: float = 0.08, scale: float = 1.0) -> Mesh:
    """An upright cylinder of about 437 * ``scale`` vertices: side rings and concentric rings on the caps.

    The side has an odd number of rings (one at mid-height) of an even number of points, the number
    around chosen so the vertex count comes closest to ``437 * scale``; every vertex has its antipode.
    """
    target = PAPER_VERTICES["cylinder"] * scale
    cands = [(n, g) for n in 2 * np.arange(2, int(np.sqrt(target)) + 2) for g in np.linspace(0.8, 1.25, 10)]
    counts = np.array([len(_cylinder_points(radius, height, int(n), g)) for n, g in cands])
    n, g = cands[int(np.argmin(np.abs(counts - target) + 1e-3 * np.abs(np.array(cands)[:, 1] - 1.0)))]
    pts = _cylinder_points(radius, height, int(n), g)
    return star_mesh(pts, centre=np.zeros(3))


def aso(scale: float = 1.0) -> Mesh:
    """The arbitrarily shaped object: a bean 12 cm long lying on its side, about 744 * ``scale`` vertices.

    Two lobes of unequal size (the larger at +x) are joined by a waist that is concave along x; the sides
    facing +/- y are flattened (a superellipse of exponent 3) and the top carries a bump. Not convex, not
    a primitive, no symmetry. Vertices follow a Fibonacci spiral of directions.
    """
    n = int(np.round(744 * scale))
    k = np.arange(n) + 0.5
    zz = 1.0 - 2.0 * k / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    rr = np.sqrt(1.0 - zz**2)
    d = np.column_stack([rr * np.cos(phi), rr * np.sin(phi), zz])
    # superellipsoid radius along each direction: semi-axes a (x), b (y), c (z), exponent p
    a, b, c, p = 0.06, 0.032, 0.028, 3.0
    rho = 1.0 / ((np.abs(d[:, 0] / a) ** p + np.abs(d[:, 1] / b) ** p + np.abs(d[:, 2] / c) ** p) ** (1 / p))
    x = rho * d[:, 0]
    lobe = 1.0 + 0.15 * np.exp(-(((x - 0.01) / 0.06) ** 2))  # a broad lobe at +x, the -x end smaller
    waist = 1.0 - 0.25 * np.exp(-(((x + 0.025) / 0.012) ** 2))  # concave waist left of centre
    bump = 1.0 + 0.12 * np.exp(-(((x - 0.03) / 0.015) ** 2 + (d[:, 1] / 0.4) ** 2)) * (d[:, 2] > 0)
    scale_yz = lobe * waist
    pts = np.column_stack([x, rho * d[:, 1] * scale_yz, rho * d[:, 2] * scale_yz * bump])
    return star_mesh(pts, centre=np.zeros(3))


#: name -> factory of the paper's four test objects (default sizes and vertex counts).
TEST_OBJECTS: dict[str, Callable[..., Mesh]] = {
    "box": box,
    "sphere": sphere,
    "cylinder": cylinder,
    "aso": aso,
}
