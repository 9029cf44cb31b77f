"""The benchmark's object set: parts of kinds a real bin holds, each built from convex closed pieces.

The shared set (``../shared/objects/blobNNN.obj``, read by :func:`load_shared_parts`; :class:`Part` and
the file loaders live in :mod:`graspsearch.partset` and are named here too) holds irregular unions of
convex pieces; :func:`builtin_parts` adds the kinds it lacks: mugs with a handle, tori, L, T
and cross shapes, flat plates, thin-walled bowls, long rods and parts of several overlapping bodies,
each in 2-4 sizes (27 parts, deterministic).

Every piece is a closed convex ``trimesh.Trimesh`` (a physics engine collides convex pieces only, so
these parts can be dropped into simulated heaps as they are); :attr:`Part.mesh` concatenates them into
one multi-body mesh, as the shared files store them (their faces cross inside the part, only the outer
surface is real). Curved walls are polygonal: a ring of convex segments whose neighbours share a face.
:func:`load_parts` reads any directory of mesh files (``--objects DIR``): convex bodies are pieces as
they are, the others are cut into convex pieces and kept as the part's true :attr:`Part.surface`.

Frames and units: metres; each part in its own frame (z up as built: a mug stands on its bottom, a
rod's axis is along x); :func:`rest_stable` gives the ``world_M_part`` (4, 4) that lays it on ``z = 0``.
"""

from __future__ import annotations

import numpy as np
import trimesh

from graspsearch.partset import (
    KINDS,
    Part,
    default_objects_dir,
    load_parts,
    load_shared_parts,
    shared_manifest,
)

__all__ = [
    "KINDS",
    "Part",
    "builtin_parts",
    "load_shared_parts",
    "load_parts",
    "shared_manifest",
    "default_objects_dir",
    "rest_stable",
]


# -- convex pieces -------------------------------------------------------------------------------------


def _hull(points: np.ndarray) -> trimesh.Trimesh:
    """The convex hull of (n, 3) points, metres: a closed convex piece."""
    return trimesh.convex.convex_hull(np.asarray(points, dtype=np.float64))


def _box(extents, centre) -> trimesh.Trimesh:
    """An axis-aligned box of ``extents`` (3,) m centred at ``centre`` (3,) m."""
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(centre))


def _cylinder(radius: float, p0, p1, sections: int = 24) -> trimesh.Trimesh:
    """A cylinder of ``radius`` m (a ``sections``-gon prism) from point ``p0`` to ``p1`` (3,) m."""
    return trimesh.creation.cylinder(radius=radius, segment=np.array([p0, p1], float), sections=sections)


def _capsule(radius: float, p0, p1, count: tuple[int, int] = (12, 12)) -> trimesh.Trimesh:
    """A capsule (a cylinder with hemispherical ends, convex) of ``radius`` m from ``p0`` to ``p1``."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    cap = trimesh.creation.capsule(height=length, radius=radius, count=list(count))
    # trimesh's capsule runs along z from 0 to height in recent versions and is centred in older ones
    cap.apply_translation([0.0, 0.0, -0.5 * (cap.bounds[0, 2] + cap.bounds[1, 2])])
    m = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], axis / length)
    m[:3, 3] = 0.5 * (p0 + p1)
    cap.apply_transform(m)
    return cap


def _ring(
    n: int, r_in: tuple[float, float], r_out: tuple[float, float], z: tuple[float, float]
) -> list[trimesh.Trimesh]:
    """A wall of revolution about z as ``n`` convex segments whose neighbours share a face.

    The wall's section is the quadrilateral with inner radii ``r_in = (at z0, at z1)``, outer radii
    ``r_out`` (metres) between heights ``z = (z0, z1)``; segment i spans the angles 2 pi i / n ..
    2 pi (i + 1) / n with straight chords, so each is the hull of 8 points (convex)."""
    a = 2.0 * np.pi * np.arange(n + 1) / n
    c, s = np.cos(a), np.sin(a)
    # (n + 1, 4, 3): per angle, the section's corners inner-bottom, outer-bottom, outer-top, inner-top
    rad = np.array([r_in[0], r_out[0], r_out[1], r_in[1]])
    zz = np.array([z[0], z[0], z[1], z[1]])
    sec = np.stack([c[:, None] * rad, s[:, None] * rad, np.broadcast_to(zz, (n + 1, 4))], axis=-1)
    return [_hull(np.concatenate([sec[i], sec[i + 1]])) for i in range(n)]


def _disc(radius: float, z0: float, z1: float, n: int) -> trimesh.Trimesh:
    """A flat ``n``-gon prism of circumradius ``radius`` m between heights z0 and z1 (the vertices at the
    same angles as a :func:`_ring` of ``n`` segments, so a bottom meets its wall face to face)."""
    a = 2.0 * np.pi * np.arange(n) / n
    ring = np.column_stack([radius * np.cos(a), radius * np.sin(a)])
    return _hull(np.concatenate([np.column_stack([ring, np.full(n, z)]) for z in (z0, z1)]))


# -- the kinds -------------------------------------------------------------------------------------------


def _mug(height: float, radius: float, wall: float, handle_reach: float) -> list[trimesh.Trimesh]:
    """A mug standing on its bottom: a 24-segment wall, a 6 mm bottom, and a handle in the x-z plane on
    the +x side, reaching ``handle_reach`` m beyond the wall (five capsules along a half-ellipse whose
    ends sink into the wall), leaving an opening through which a line along y passes."""
    n = 24
    bottom = 0.006
    pieces = _ring(n, (radius - wall, radius - wall), (radius, radius), (0.0, height))
    pieces.append(_disc(radius - 0.5 * wall, 0.0, bottom, n))
    rod = 0.0045
    z_mid, half = 0.5 * height, 0.3 * height
    t = np.linspace(-0.5 * np.pi, 0.5 * np.pi, 6)
    # the ends sink into the wall (their caps flush with its inside), the middle's outside at the reach
    x0 = radius - wall + rod
    x = x0 + (radius + handle_reach - rod - x0) * np.cos(t)
    zs = z_mid + half * np.sin(t)
    pts = np.column_stack([x, np.zeros_like(x), zs])
    pieces += [_capsule(rod, pts[i], pts[i + 1]) for i in range(len(pts) - 1)]
    return pieces


def _torus(major: float, minor: float, n: int = 16, m: int = 12) -> list[trimesh.Trimesh]:
    """A torus lying flat (axis z, resting at z = 0): ``n`` segments, each the hull of the tube's
    ``m``-gon sections at two neighbouring angles (neighbours share a section face)."""
    a = 2.0 * np.pi * np.arange(n + 1) / n
    b = 2.0 * np.pi * np.arange(m) / m
    rr = major + minor * np.cos(b)  # (m,)
    zz = minor + minor * np.sin(b)
    sec = np.stack(
        [np.cos(a)[:, None] * rr, np.sin(a)[:, None] * rr, np.broadcast_to(zz, (n + 1, m))], axis=-1
    )
    return [_hull(np.concatenate([sec[i], sec[i + 1]])) for i in range(n)]


def _letter(kind: str, a: float, b: float, width: float, thick: float) -> list[trimesh.Trimesh]:
    """L, T or cross of two bars ``width`` m wide and ``thick`` m thick (z), overlapping where they meet:
    L: arms ``a`` (x) and ``b`` (y) from a shared corner; T: a bar ``a`` along x and a stem ``b`` long
    below its middle; cross: bars ``a`` (x) and ``b`` (y) crossing at their middles."""
    h = 0.5 * thick
    if kind == "L":
        return [
            _box([a, width, thick], [0.5 * a, 0.5 * width, h]),
            _box([width, b, thick], [0.5 * width, 0.5 * b, h]),
        ]
    if kind == "T":
        return [
            _box([a, width, thick], [0.0, 0.0, h]),
            _box([width, b, thick], [0.0, 0.5 * width - 0.5 * b, h]),
        ]
    return [_box([a, width, thick], [0.0, 0.0, h]), _box([width, b, thick], [0.0, 0.0, h])]


def _bowl(top_radius: float, bottom_radius: float, height: float, wall: float) -> list[trimesh.Trimesh]:
    """A thin-walled bowl: a flaring 24-segment wall ``wall`` m thick (normal to the slanted wall, about)
    from ``bottom_radius`` at z = 0 to ``top_radius`` at ``height``, and a bottom disc ``wall`` thick."""
    n = 24
    slant = np.hypot(top_radius - bottom_radius, height)
    dr = wall * slant / height  # horizontal thickness that gives ``wall`` across the slanted wall
    pieces = _ring(n, (bottom_radius - dr, top_radius - dr), (bottom_radius, top_radius), (0.0, height))
    pieces.append(_disc(bottom_radius - 0.5 * dr, 0.0, wall, n))
    return pieces


def _multibody(variant: int) -> list[trimesh.Trimesh]:
    """Parts of a few overlapping boxes and cylinders, like a machined bracket, a knob and a clamp."""
    if variant == 0:  # bracket: base plate, an upright, a boss through the base
        return [
            _box([0.060, 0.035, 0.012], [0.0, 0.0, 0.006]),
            _box([0.012, 0.035, 0.040], [0.024, 0.0, 0.020]),
            _cylinder(0.009, [-0.015, 0.0, 0.0], [-0.015, 0.0, 0.022]),
        ]
    if variant == 1:  # knob: a disc, a shaft, a cross-pin
        return [
            _cylinder(0.022, [0.0, 0.0, 0.0], [0.0, 0.0, 0.014], sections=32),
            _cylinder(0.008, [0.0, 0.0, 0.010], [0.0, 0.0, 0.050]),
            _box([0.036, 0.008, 0.008], [0.0, 0.0, 0.040]),
            _box([0.010, 0.046, 0.010], [0.0, 0.0, 0.007]),
        ]
    # clamp: two jaws on a bar and a screw
    return [
        _box([0.070, 0.018, 0.018], [0.0, 0.0, 0.009]),
        _box([0.016, 0.018, 0.045], [-0.027, 0.0, 0.0225]),
        _box([0.016, 0.018, 0.035], [0.018, 0.0, 0.0175]),
        _cylinder(0.005, [-0.040, 0.0, 0.036], [0.030, 0.0, 0.036], sections=16),
    ]


def builtin_parts() -> tuple[Part, ...]:
    """The object set of our own kinds (27 parts, deterministic), sizes in metres:

    - ``mug-70/80/90``: 70-90 mm tall, 54-62 mm across the body, 71-82 mm over the handle, 4 mm wall;
    - ``torus-50/60/70/70-thick``: outer diameter 50-70 mm, tube 10-16 mm (26 mm thick), 16 segments;
    - ``L-60/80``, ``T-60/75``, ``cross-50/70``: bars 40-80 mm long, 18-25 mm wide, 15-30 mm thick;
    - ``plate-5mm/8mm/10mm/15mm``: 40-70 mm sides;
    - ``bowl-70/100/120``: top diameter 70-120 mm, 32-50 mm tall, wall 3-4 mm;
    - ``rod-120/140/160``: 10-25 mm across (24-gon), axis along x (they rest lying down);
    - ``multibody-bracket/knob/clamp``: three to four overlapping boxes and cylinders.
    """
    spec: list[tuple[str, str, list[trimesh.Trimesh]]] = [
        ("mug-70", "mug", _mug(0.070, 0.027, 0.004, 0.017)),
        ("mug-80", "mug", _mug(0.080, 0.029, 0.004, 0.018)),
        ("mug-90", "mug", _mug(0.090, 0.031, 0.004, 0.020)),
        ("torus-50", "torus", _torus(0.020, 0.005)),
        ("torus-60", "torus", _torus(0.024, 0.006)),
        ("torus-70", "torus", _torus(0.027, 0.008)),
        ("torus-70-thick", "torus", _torus(0.022, 0.013)),
        ("L-60", "L", _letter("L", 0.060, 0.045, 0.020, 0.015)),
        ("L-80", "L", _letter("L", 0.080, 0.060, 0.025, 0.022)),
        ("L-50-thick", "L", _letter("L", 0.050, 0.040, 0.020, 0.030)),
        ("T-60", "T", _letter("T", 0.060, 0.050, 0.018, 0.018)),
        ("T-75", "T", _letter("T", 0.075, 0.060, 0.022, 0.025)),
        ("cross-50", "cross", _letter("cross", 0.050, 0.050, 0.018, 0.016)),
        ("cross-70", "cross", _letter("cross", 0.070, 0.060, 0.022, 0.028)),
        ("plate-5mm", "plate", [_box([0.050, 0.040, 0.005], [0.0, 0.0, 0.0025])]),
        ("plate-8mm", "plate", [_box([0.055, 0.045, 0.008], [0.0, 0.0, 0.004])]),
        ("plate-10mm", "plate", [_box([0.070, 0.050, 0.010], [0.0, 0.0, 0.005])]),
        ("plate-15mm", "plate", [_box([0.060, 0.060, 0.015], [0.0, 0.0, 0.0075])]),
        ("bowl-70", "bowl", _bowl(0.035, 0.022, 0.032, 0.003)),
        ("bowl-100", "bowl", _bowl(0.050, 0.030, 0.042, 0.0035)),
        ("bowl-120", "bowl", _bowl(0.060, 0.035, 0.050, 0.004)),
        ("rod-120", "rod", [_cylinder(0.005, [-0.060, 0.0, 0.0], [0.060, 0.0, 0.0])]),
        ("rod-140", "rod", [_cylinder(0.008, [-0.070, 0.0, 0.0], [0.070, 0.0, 0.0])]),
        ("rod-160", "rod", [_cylinder(0.0125, [-0.080, 0.0, 0.0], [0.080, 0.0, 0.0])]),
        ("multibody-bracket", "multibody", _multibody(0)),
        ("multibody-knob", "multibody", _multibody(1)),
        ("multibody-clamp", "multibody", _multibody(2)),
    ]
    return tuple(Part(name, kind, tuple(pieces)) for name, kind, pieces in spec)


# -- resting pose ----------------------------------------------------------------------------------------


def rest_stable(mesh: trimesh.Trimesh, rng: np.random.Generator) -> np.ndarray:
    """The most stable resting pose of ``mesh`` on the plane ``z = 0``.

    Stable poses and their probabilities are those of the convex hull dropped at random
    (``trimesh.poses.compute_stable_poses``) about the centre of mass of the mesh (uniform density, each
    piece counted whole; the hull's own centre when that point is not inside the hull, as for an open
    surface). Among the poses of the highest probability (within 1e-6: a cube has six), ``rng`` picks
    one. The pose is then translated so the lowest point lies at ``z = 0`` and the surface centroid at
    ``x = y = 0``.

    Parameters
    ----------
    mesh : the part in its own frame, metres
    rng : picks among equally probable poses

    Returns
    -------
    (4, 4) float64 ``world_M_part``
    """
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError("rest_stable: mesh must be a non-empty trimesh.Trimesh")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rest_stable: rng must be a numpy.random.Generator, got {type(rng).__name__}")
    hull = mesh.convex_hull
    com = np.asarray(mesh.center_mass, dtype=np.float64)
    inside = np.isfinite(com).all() and bool(
        np.all(np.einsum("ij,ij->i", com - hull.triangles_center, hull.face_normals) < -1e-9)
    )
    if not inside:
        com = np.asarray(hull.center_mass, dtype=np.float64)
    transforms, probs = trimesh.poses.compute_stable_poses(hull, center_mass=com)
    best = np.flatnonzero(probs >= probs[0] - 1e-6)
    pose = np.array(transforms[best[int(rng.integers(len(best)))]], dtype=np.float64)
    moved = trimesh.transform_points(mesh.vertices, pose)
    centroid = trimesh.transform_points(np.asarray(mesh.centroid)[None], pose)[0]
    pose[:3, 3] -= np.array([centroid[0], centroid[1], moved[:, 2].min()])
    return pose
