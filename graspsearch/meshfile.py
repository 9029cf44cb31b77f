"""A part from a mesh file: any format trimesh reads, scaled to metres, resting on ``z = 0``, resampled to
the density the grasp search needs.

What :func:`load_part` does, in order, and what it says about it in ``LoadedMesh.notes``:

1. refuses files that are missing, of an unknown type, larger than ``max_file_mb``, unparsable, empty
   (no triangles) or enormous (more than ``max_faces`` triangles), with a ``ValueError`` naming the file
   and the problem (never a traceback of the parser);
2. scales by the unit (``m``, ``cm``, ``mm``, ``in``) and snaps coordinates to a ``snap`` grid (1 um), so
   the same part written in millimetres and in metres loads to identical vertices; warns when the part's
   size suggests the wrong unit;
3. parses the file (an OBJ of plain triangles and a binary STL with the loader's own readers, which
   give exactly what trimesh gives without importing it and all it loads, about 0.3 s; everything else
   with trimesh) and reads the file's bodies as it stores them (faces joined by its own vertex ids;
   for a triangle soup, faces joined across edges that exactly two faces share), merges duplicate
   vertices, drops degenerate faces; unites several closed bodies into their outer surface
   (:func:`unite_bodies`: each grown by ``unite_grow`` so touching bodies fuse, then their exact boolean
   union), so no face inside the part is left for a finger; then makes the winding consistent and
   outward (warns when it cannot), and warns about open boundaries and non-manifold edges;
4. rests the part on the base plane: translated along z so its lowest vertex is at ``z = 0``, in its
   loaded orientation (x and y are kept);
5. resamples when the surface is far denser (more than ``max_vertices``) or coarser (fewer than
   ``min_vertices``, or edges longer than ``max_edge_factor`` times the target spacing, e.g. the few big
   triangles of a CAD export) than the search needs: a surface of at most ``max_vertices`` vertices has
   its long edges split only (every vertex stays on the file's surface, every face in the plane of one
   of the file's faces), at 4/3 or twice the target spacing, when that gives at most
   ``max_exact_vertices``; otherwise dense meshes are first decimated (quadric error, Open3D) and, as
   isotropic remeshing does, edges longer than 4/3 of a target length are bisected and edges shorter
   than 4/5 of it collapsed (safe collapses only, creases kept), the length tuned until about
   ``target_vertices`` vertices cover the surface evenly;
6. gives each vertex the normal cone of the faces within ``contact_radius`` (:func:`contact_cones`): a
   flat finger pad on or next to a crease may rest on any of them.

A failure of this processing (a union that fails, vertices whose faces cancel) is said to be
graspsearch's, not blamed on the file.

Frames and units: world frame z up, metres; ``world = file * scale + offset``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from .mesh import Mesh, edge_counts, face_normals, normal_cones, vertex_adjacency, vertex_normals

__all__ = [
    "MeshFileParams",
    "ProcessingError",
    "LoadedMesh",
    "Surface",
    "UNITS",
    "AUTO_UNIT_LIMIT",
    "MESH_SUFFIXES",
    "file_units",
    "guess_units",
    "load_part",
    "resample",
    "split_long_edges",
    "refine_part",
    "collapse_short_edges",
    "connected_labels",
]

#: metres per file unit
UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
#: file types this loader accepts (what trimesh reads for triangle meshes)
MESH_SUFFIXES: tuple[str, ...] = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf", ".3mf", ".dae")
_PER_METRE: dict[str, float] = {"m": 1.0, "cm": 100.0, "mm": 1000.0, "in": 1.0 / 0.0254}
#: ``units="auto"`` on a file without unit metadata: a part at most this many file units across is in
#: metres, a larger one in millimetres (the usual unit of STL files).  A part for a two-finger hand is
#: 5-500 mm: 0.005-0.5 in metres, 5-500 in millimetres; centimetres are not guessed (give the unit).
AUTO_UNIT_LIMIT = 1.0
#: words naming a unit in a file's header or comments (an STL header, PLY comments), ours on the right
_UNIT_WORDS = (
    (re.compile(r"\b(millimet(?:er|re)s?|mm)\b", re.I), "mm"),
    (re.compile(r"\b(centimet(?:er|re)s?|cm)\b", re.I), "cm"),
    (re.compile(r"\b(inch(?:es)?)\b", re.I), "in"),
    (re.compile(r"\b(met(?:er|re)s?)\b", re.I), "m"),
)


@dataclass(frozen=True)
class MeshFileParams:
    """Limits and the density the search wants (the paper's objects have 437-744 vertices)."""

    target_vertices: int = 800  #: vertices after resampling, about (the spacing of the edges aimed at)
    min_vertices: int = 250  #: fewer is too coarse: resample
    max_vertices: int = 4000  #: more is too dense: resample
    #: resampling of a file of at most ``max_vertices`` vertices only splits edges (every vertex stays
    #: exactly on the file's surface, every face in the plane of a face of the file), with edges of 4/3
    #: of the target spacing, or longer until the count is at most this; denser files are decimated and
    #: evened out by collapsing short edges too (which may round creases a little)
    max_exact_vertices: int = 5000
    #: metres: the bodies of a part stored as several overlapping closed bodies are each grown by this
    #: before their union (so bodies that merely touch, a few micrometres apart, become one solid)
    unite_grow: float = 0.0002
    #: metres: a contact's normal cone covers the surface within this distance (a flat pad pressed near
    #: a crease may rest on the other side of it; see :func:`contact_cones`)
    contact_radius: float = 0.0003
    max_edge_factor: float = 4.0  #: an edge longer than this times the target spacing: resample
    max_faces: int = 5_000_000  #: more triangles than this is refused as enormous
    max_file_mb: float = 512.0  #: larger files are refused before parsing
    snap: float = 1e-6  #: metres, coordinates are rounded to this grid after scaling
    min_size: float = 0.005  #: metres: a smaller part gets a "wrong unit?" warning
    max_size: float = 2.0  #: metres: a larger part gets a "wrong unit?" warning

    def __post_init__(self) -> None:
        for name in ("target_vertices", "min_vertices", "max_vertices", "max_faces", "max_exact_vertices"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 4:
                raise ValueError(f"meshfile.{name} must be an integer >= 4, got {v!r}")
        if not self.min_vertices <= self.target_vertices <= self.max_vertices:
            raise ValueError(
                "meshfile.target_vertices must lie in [min_vertices, max_vertices], got "
                f"{self.target_vertices} not in [{self.min_vertices}, {self.max_vertices}]"
            )
        if not 0 <= self.contact_radius < 0.01 or not math.isfinite(self.contact_radius):
            raise ValueError(
                f"meshfile.contact_radius must be in [0, 0.01) metres, got {self.contact_radius!r}"
            )
        if not 0 <= self.unite_grow < 0.01 or not math.isfinite(self.unite_grow):
            raise ValueError(f"meshfile.unite_grow must be in [0, 0.01) metres, got {self.unite_grow!r}")
        for name in ("max_edge_factor", "max_file_mb", "snap", "min_size", "max_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"meshfile.{name} must be a finite number > 0, got {v!r}")


class Surface(NamedTuple):
    """Triangles: vertices (n, 3) float64 metres and faces (m, 3) int64."""

    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True, eq=False)
class LoadedMesh:
    """A part loaded from a file, ready for the search.

    Attributes
    ----------
    mesh : the part, metres, resting on ``z = 0`` (``mesh.base_z == 0``)
    path : the file it came from
    units : the unit the file was read in
    scale : metres per file unit
    offset : (3,) float64, metres: ``world = file * scale + offset``
    n_vertices_file, n_faces_file : counts in the file (after merging duplicate vertices)
    resampled : whether the surface was resampled
    notes : what was done and every warning, one sentence each
    surface : the same surface as ``mesh`` in fewer triangles, in the same frame: the file's own (united)
        triangles when resampling only split their edges, for the collision check
        (:meth:`graspsearch.pipeline.Planner.plan_mesh` ``surface``: a tenth of the triangles builds its
        bounding-volume tree in a tenth of the time); None when ``mesh`` is no larger or not the same surface
    """

    mesh: Mesh
    path: str
    units: str
    scale: float
    offset: np.ndarray
    n_vertices_file: int
    n_faces_file: int
    resampled: bool
    notes: tuple[str, ...]
    surface: Surface | None = None

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) points in file units -> (..., 3) metres in the part's world frame."""
        return np.asarray(points, dtype=np.float64) * self.scale + self.offset


# -- topology helpers (vectorised) ---------------------------------------------------------------------


def _unique_edges(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Distinct undirected edges of ``faces`` (m, 3) and, per face corner edge, its index.

    Edge k of a face joins corners k and k + 1 (mod 3). Returns ``edges (e, 2) int64`` (sorted pairs) and
    ``inverse (m, 3) int64``. Sorting keys instead of ``np.unique``, which is slow on large int arrays.
    """
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = e[:, 0] * np.int64(n_vertices) + e[:, 1]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    first = np.r_[True, ks[1:] != ks[:-1]]
    group = np.cumsum(first) - 1
    inverse = np.empty(len(key), np.int64)
    inverse[order] = group
    return e[order[first]], inverse.reshape(-1, 3)


def split_long_edges(
    vertices: np.ndarray, faces: np.ndarray, max_len: float, *, max_rounds: int = 24
) -> tuple[np.ndarray, np.ndarray]:
    """Split every edge longer than ``max_len`` at its midpoint until none is (or ``max_rounds`` passed).

    Each round splits all long edges at once; a face with 1, 2 or 3 split edges becomes 2, 3 or 4 faces
    (the quad of a 2-split face is cut along its shorter diagonal). Every split edge is split in every
    face that has it, so the result has no T-junctions; winding is kept. New vertices lie on the old
    surface, so the shape does not change.

    Parameters
    ----------
    vertices : (n, 3) float64, metres
    faces : (m, 3) int64
    max_len : metres

    Returns
    -------
    vertices : (n', 3) float64, the old vertices first
    faces : (m', 3) int64
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    for _ in range(max_rounds):
        edges, inv = _unique_edges(f, len(v))
        length = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
        face_len = length[inv]
        longest = np.argmax(face_len, axis=1)
        # split an edge only when it is the longest edge of a face that has it (longest-edge bisection
        # keeps needles from multiplying); a face with a split edge then always has its longest split
        is_longest = np.zeros(len(edges), bool)
        is_longest[inv[np.arange(len(f)), longest]] = True
        long = (length > max_len) & is_longest
        if not long.any():
            break
        new_id = np.full(len(edges), -1, np.int64)
        new_id[long] = len(v) + np.arange(int(long.sum()))
        v = np.concatenate([v, 0.5 * (v[edges[long, 0]] + v[edges[long, 1]])])
        split = long[inv]  # (m, 3): edge k (corner k -> k+1) is split
        mid = new_id[inv]
        count = split.sum(axis=1)
        out = [f[count == 0]]
        # one split edge k: rotate it to edge 0 (c0 -> c1)
        s1 = np.flatnonzero(count == 1)
        if s1.size:
            k = np.argmax(split[s1], axis=1)
            rot = (k[:, None] + np.arange(3)) % 3
            c = np.take_along_axis(f[s1], rot, 1)
            m01 = mid[s1, k]
            out += [np.column_stack([c[:, 0], m01, c[:, 2]]), np.column_stack([m01, c[:, 1], c[:, 2]])]
        # two split edges: rotate the unsplit one to edge 2 (c2 -> c0)
        s2 = np.flatnonzero(count == 2)
        if s2.size:
            k = np.argmin(split[s2], axis=1)
            r = (k + 1) % 3
            rot = (r[:, None] + np.arange(3)) % 3
            c = np.take_along_axis(f[s2], rot, 1)
            mm = np.take_along_axis(mid[s2], rot, 1)
            m01, m12 = mm[:, 0], mm[:, 1]
            # cut the quad from the longest edge's midpoint to the opposite corner: c0 - m12 when the
            # longest is edge 1 (c1 -> c2), m01 - c2 when it is edge 0
            a = np.take_along_axis(face_len[s2], rot, 1)
            a = a[:, 1] >= a[:, 0]
            out.append(np.column_stack([m01, c[:, 1], m12]))
            c0, c2 = c[:, 0], c[:, 2]
            out.append(np.where(a[:, None], np.column_stack([c0, m01, m12]), np.column_stack([c0, m01, c2])))
            out.append(np.where(a[:, None], np.column_stack([c0, m12, c2]), np.column_stack([m01, m12, c2])))
        s3 = np.flatnonzero(count == 3)
        if s3.size:
            c, mm = f[s3], mid[s3]
            m01, m12, m20 = mm[:, 0], mm[:, 1], mm[:, 2]
            out += [
                np.column_stack([c[:, 0], m01, m20]),
                np.column_stack([m01, c[:, 1], m12]),
                np.column_stack([m20, m12, c[:, 2]]),
                np.column_stack([m01, m12, m20]),
            ]
        f = np.concatenate(out)
    return v, f


def _ring_max(values: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Max of ``values`` (n,) over each vertex and its 1-ring given by the edge list ``a``-``b``."""
    out = values.copy()
    np.maximum.at(out, a, values[b])
    np.maximum.at(out, b, values[a])
    return out


def collapse_short_edges(
    vertices: np.ndarray,
    faces: np.ndarray,
    min_len: float,
    max_len: float,
    *,
    max_rounds: int = 200,
    min_cos: float = 0.95,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Collapse edges shorter than ``min_len`` to their midpoints, in rounds of independent collapses.

    A round picks, by random priority, the short edges that beat every other short edge touching their
    end points' closed 1-rings (so no face sees two collapses), and keeps a collapse only when it is
    topologically safe (the two end points share exactly two neighbours: the link condition), touches no
    open boundary, makes no edge longer than ``max_len`` and turns no surviving face's normal by more
    than ``arccos(min_cos)`` (which keeps creases and corners). Removes the fans of many thin triangles
    that CAD exports put on round faces.

    Returns the new vertices (n', 3) float64 and faces (m', 3) int64 (vertices no face uses are dropped).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    v = np.asarray(vertices, dtype=np.float64).copy()
    f = np.asarray(faces, dtype=np.int64).copy()
    for _ in range(max_rounds):
        n = len(v)
        edges, inv = _unique_edges(f, n)
        a, b = edges[:, 0], edges[:, 1]
        length = np.linalg.norm(v[a] - v[b], axis=1)
        counts = np.bincount(inv.ravel(), minlength=len(edges))
        boundary_v = np.zeros(n, bool)
        boundary_v[edges[counts != 2].ravel()] = True
        cand = (length < min_len) & (counts == 2) & ~boundary_v[a] & ~boundary_v[b]
        if not cand.any():
            break
        # link condition: exactly two common neighbours
        adj = sp.csr_array((np.ones(2 * len(edges)), (np.r_[a, b], np.r_[b, a])), shape=(n, n))
        ci = np.flatnonzero(cand)
        common = np.asarray((adj[a[ci]].multiply(adj[b[ci]])).sum(axis=1)).ravel()
        cand[ci[common != 2]] = False
        if not cand.any():
            break
        prio = np.where(cand, rng.random(len(edges)) + 1.0, 0.0)
        m = np.zeros(n)
        np.maximum.at(m, a, prio)
        np.maximum.at(m, b, prio)
        m = _ring_max(m, a, b)  # a winner is the best candidate touching its end points' closed 1-rings
        win = np.flatnonzero(cand & (prio >= np.maximum(m[a], m[b])))
        if win.size == 0:
            break
        owner = np.full(n, -1, np.int64)
        owner[a[win]] = np.arange(win.size)
        owner[b[win]] = np.arange(win.size)
        mid = 0.5 * (v[a[win]] + v[b[win]])
        ok = np.ones(win.size, bool)
        # no new edge longer than max_len: distances from the midpoint to the end points' neighbours
        eo = np.r_[owner[a], owner[b]]
        other = np.r_[b, a]
        sel = eo >= 0
        d = np.linalg.norm(v[other[sel]] - mid[eo[sel]], axis=1)
        too_long = np.zeros(win.size, bool)
        too_long[eo[sel][d > max_len]] = True
        ok &= ~too_long
        # no surviving face turns more than allowed
        fo = owner[f]  # (m, 3)
        touched = (fo >= 0).any(axis=1)
        w_of_face = fo.max(axis=1)
        both = ((fo >= 0).sum(axis=1) >= 2) & touched  # the two faces of the collapsed edge vanish
        tri_old = v[f]
        tri_new = tri_old.copy()
        hit = fo >= 0
        tri_new[hit] = mid[fo[hit]]
        n_old = np.cross(tri_old[:, 1] - tri_old[:, 0], tri_old[:, 2] - tri_old[:, 0])
        n_new = np.cross(tri_new[:, 1] - tri_new[:, 0], tri_new[:, 2] - tri_new[:, 0])
        no, nn = np.linalg.norm(n_old, axis=1), np.linalg.norm(n_new, axis=1)
        cosang = np.einsum("ij,ij->i", n_old, n_new) / np.maximum(no * nn, 1e-300)
        bad_face = touched & ~both & ((cosang < min_cos) | (nn <= 1e-300))
        flipped = np.zeros(win.size, bool)
        flipped[w_of_face[bad_face]] = True
        ok &= ~flipped
        if not ok.any():
            break
        keep_w = win[ok]
        new_index = np.arange(n)
        new_index[b[keep_w]] = a[keep_w]
        v[a[keep_w]] = mid[ok]
        f = new_index[f]
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    remap = np.cumsum(used) - 1
    return v[used], remap[f]


def _target_spacing(vertices: np.ndarray, faces: np.ndarray, n_target: int) -> float:
    """Edge length of an even triangulation of the surface with ``n_target`` vertices (about 2 n faces)."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    return math.sqrt(2.0 * area / (math.sqrt(3.0) * max(n_target, 1)))


#: faces above which :func:`_decimate` clusters vertices first, and the coarsest cell it clusters on (m)
_CLUSTER_ABOVE = 50_000
_CLUSTER_CELL = 0.001


def _decimate(vertices: np.ndarray, faces: np.ndarray, n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """The surface decimated to about ``n_faces`` faces by quadric error (vertices in metres).

    A surface of more than :data:`_CLUSTER_ABOVE` faces is first clustered on a grid a third of the final
    spacing fine, but never coarser than :data:`_CLUSTER_CELL` (walls thinner than that may close):
    quadric decimation alone takes 3.9 s from 300 000 faces to 800, clustering first 0.45 s, and the
    result lies 0.18 mm from the surface at most, against 0.15 mm."""
    import open3d as o3d

    # Open3D takes only writeable arrays: a binary STL's vertices are a read-only view of the file
    v = np.require(vertices, dtype=np.float64, requirements=["C", "W"])
    m = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(faces.astype(np.int32))
    )
    if len(faces) > max(_CLUSTER_ABOVE, 8 * n_faces):
        cell = min(_target_spacing(vertices, faces, max(n_faces // 2, 1)) / 3.0, _CLUSTER_CELL)
        m = m.simplify_vertex_clustering(cell, o3d.geometry.SimplificationContraction.Quadric)
    m = m.simplify_quadric_decimation(int(n_faces))
    m.remove_degenerate_triangles()
    m.remove_unreferenced_vertices()
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles, dtype=np.int64)


def resample(
    vertices: np.ndarray, faces: np.ndarray, params: MeshFileParams = MeshFileParams()
) -> tuple[np.ndarray, np.ndarray, str | None]:
    """Bring a surface to about ``params.target_vertices`` evenly spread vertices, when it needs it.

    Returns the (possibly unchanged) vertices (n, 3) float64 and faces (m, 3) int64, and a sentence
    saying what was done and why (``None`` when nothing was).
    """
    v, f, msg, _ = _resample(vertices, faces, params)
    return v, f, msg


def _resample(
    vertices: np.ndarray, faces: np.ndarray, params: MeshFileParams
) -> tuple[np.ndarray, np.ndarray, str | None, bool]:
    """:func:`resample`, and whether the result is the same surface (nothing done, or edges split only)."""
    n = len(vertices)
    spacing = _target_spacing(vertices, faces, params.target_vertices)
    edges, _ = _unique_edges(faces, n)
    longest = float(np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1).max())
    if n > params.max_vertices:
        why = f"denser than the search needs ({n} vertices > {params.max_vertices})"
    elif n < params.min_vertices:
        why = f"coarser than the search needs ({n} vertices < {params.min_vertices})"
    elif longest > params.max_edge_factor * spacing:
        why = (
            f"unevenly sampled for the search (an edge of {longest:.4f} m, more than "
            f"{params.max_edge_factor:g} x the target spacing {spacing:.4f} m)"
        )
    else:
        return vertices, faces, None, True
    v, f = vertices, faces
    if n > params.max_vertices:
        # keep the shape with about half the target's vertices, then even it out by splitting
        v, f = _decimate(v, f, params.target_vertices)
    else:
        # exact when it is enough: split the long edges only, so every vertex lies on the file's surface
        # and every face in the plane of one of the file's faces (a contact's normal is the true one)
        # (a surface of many small faces, such as the union of many bodies, may take edges up to twice
        # the spacing to stay within max_exact_vertices)
        for factor in (4.0 / 3.0, 2.0):
            vs, fs = split_long_edges(v, f, factor * spacing)
            if len(vs) <= params.max_exact_vertices:
                msg = (
                    f"resampled from {n} to {len(vs)} vertices (edges split to at most "
                    f"{factor * spacing:.4f} m, every vertex on the file's surface): "
                    f"the file was {why}"
                )
                return vs, fs, msg, True
    # even out, as isotropic remeshing does: split edges longer than 4/3 l, collapse those shorter than
    # 4/5 l; then correct l by the square root of the count's ratio to the target (keep the closest try)
    ell, best = spacing, None
    for _ in range(4):
        vs, fs = split_long_edges(v, f, 4.0 / 3.0 * ell)
        vs, fs = collapse_short_edges(vs, fs, 0.8 * ell, 4.0 / 3.0 * ell)
        if best is None or abs(math.log(len(vs) / params.target_vertices)) < abs(
            math.log(len(best[0]) / params.target_vertices)
        ):
            best = (vs, fs, ell)
        ratio = len(vs) / params.target_vertices
        if 0.8 <= ratio <= 1.25:
            break
        ell *= math.sqrt(ratio)
    vs, fs, ell = best
    msg = f"resampled from {n} to {len(vs)} vertices (edges of about {ell:.4f} m): the file was {why}"
    return vs, fs, msg, False


# -- contact normals -----------------------------------------------------------------------------------


def _point_triangle_distance(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Distances (k,) from points ``p`` (k, 3) to triangles ``tri`` (k, 3, 3): to the plane when the
    point projects inside the triangle, else to the nearest of its three edges."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    nn = np.maximum(np.einsum("ij,ij->i", n, n), 1e-300)
    w = p - a
    # barycentric coordinates of the projection
    u = np.einsum("ij,ij->i", np.cross(b - a, w), n) / nn  # weight of c
    v = np.einsum("ij,ij->i", np.cross(w, c - a), n) / nn  # weight of b
    inside = (u >= 0) & (v >= 0) & (u + v <= 1)
    plane = np.abs(np.einsum("ij,ij->i", w, n)) / np.sqrt(nn)
    best = np.full(len(p), np.inf)
    for s0, s1 in ((a, b), (b, c), (c, a)):
        e = s1 - s0
        t = np.clip(np.einsum("ij,ij->i", p - s0, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-300), 0, 1)
        best = np.minimum(best, np.linalg.norm(p - (s0 + t[:, None] * e), axis=1))
    return np.where(inside, plane, best)


def refine_part(mesh: Mesh, max_edge: float, contact_radius: float = MeshFileParams().contact_radius) -> Mesh:
    """The same surface with more candidate contacts: every edge of ``mesh`` longer than ``max_edge``
    metres split (:func:`split_long_edges`: every new vertex lies on the surface), normals and normal
    cones as :func:`load_part` gives them (:func:`contact_cones` within ``contact_radius``), the same base
    plane and centre of gravity.  For a second search on a part whose first found no grasp: a finer grid of
    contacts has pairs the coarse one lacks (a band a millimetre high at the top of a flat part, say).
    """
    v, f = split_long_edges(mesh.vertices, mesh.faces, float(max_edge))
    nrm = vertex_normals(v, f)
    cone = contact_cones(v, f, nrm, contact_radius)
    return Mesh.from_arrays(v, f, nrm, base_z=mesh.base_z, cog=mesh.cog, normal_cone=cone)


def contact_cones(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, radius: float) -> np.ndarray:
    """Half-angle of the normal cone a flat finger pad may meet at each vertex: the largest angle between
    the vertex normal and the normals of the faces within ``radius`` of the vertex (its own faces, and a
    crease or corner a little farther off), ignoring faces that face away (more than 120 deg: the other
    side of a thin part).

    The faces looked at are those of the vertex's 2-ring (edges are longer than ``radius`` wherever it
    matters: a vertex farther than two edges from a face is farther than the radius), each at its exact
    point-to-triangle distance.

    Returns ``(n,) float64``, radians.
    """
    own = normal_cones(vertices, faces, normals)
    if radius <= 0:
        return own
    n, m = len(vertices), len(faces)
    cross, area = face_normals(vertices, faces)
    fn = cross / np.maximum(2.0 * area, 1e-300)[:, None]
    vf = sp.csr_array((np.ones(3 * m), (faces.ravel(), np.repeat(np.arange(m), 3))), shape=(n, m))
    indptr, indices = vertex_adjacency(faces, n)
    a1 = (sp.csr_array((np.ones(len(indices)), indices, indptr), shape=(n, n)) + sp.eye_array(n)).tocsr()
    cand = ((a1 @ vf).astype(bool)).tocoo()  # faces of the 1-ring's vertices: the 2-ring's faces
    rows, cols = cand.row.astype(np.int64), cand.col.astype(np.int64)
    cos = np.einsum("ij,ij->i", normals[rows], fn[cols])
    # only faces that would widen the cone beyond the vertex's own faces need their distance
    look = (area[cols] > 0) & (cos > -0.5) & (cos < np.cos(own[rows]) - 1e-9)
    rows, cols, cos = rows[look], cols[look], cos[look]
    near = _point_triangle_distance(vertices[rows], vertices[faces[cols]]) <= radius
    worst = np.ones(n)
    np.minimum.at(worst, rows[near], np.clip(cos[near], -1.0, 1.0))
    return np.maximum(own, np.arccos(worst))


# -- several bodies ------------------------------------------------------------------------------------


def connected_labels(n: int, a: np.ndarray, b: np.ndarray) -> tuple[int, np.ndarray]:
    """The connected components of the undirected graph of ``n`` nodes with the edges ``(a[i], b[i])``:
    their count and each node's component, (n,) int64, numbered in the order of their lowest node (as
    ``scipy.sparse.csgraph.connected_components`` numbers them, whose import takes about 30 ms of every
    command that loads a part).

    Min-label propagation in numpy: each round hooks the larger label of every edge's ends onto the
    smaller, then follows the labels to their fixed point; a component ends labelled with its lowest node.
    A few rounds on a part's surface (at most 7 on the 127 parts of ``bench parts``)."""
    a = np.asarray(a, dtype=np.int64).ravel()
    b = np.asarray(b, dtype=np.int64).ravel()
    label = np.arange(n, dtype=np.int64)
    while True:
        la, lb = label[a], label[b]
        low = np.minimum(la, lb)
        new = label.copy()
        np.minimum.at(new, la, low)
        np.minimum.at(new, lb, low)
        while True:  # every label a root: each node's label's label, until nothing moves
            nxt = new[new]
            if np.array_equal(nxt, new):
                break
            new = nxt
        if np.array_equal(new, label):
            break
        label = new
    roots, comp = np.unique(label, return_inverse=True)
    return len(roots), comp.astype(np.int64).ravel()


def _body_labels(faces: np.ndarray, n_vertices: int) -> tuple[int, np.ndarray]:
    """The bodies of a triangle mesh: faces joined across edges that exactly two faces share.

    Two closed bodies stored in one file may share a vertex or an edge (an edge of four faces); they are
    still two bodies. Returns their count and each face's body, ``(m,) int64``.
    """
    m = len(faces)
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = e[:, 0] * np.int64(n_vertices) + e[:, 1]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    face = order // 3
    start = np.r_[True, ks[1:] != ks[:-1]]
    group = np.cumsum(start) - 1
    size = np.bincount(group)
    pair = size[group] == 2
    first = start & pair  # the first of the two faces of a manifold edge; the next entry is the second
    a, b = face[first], face[np.flatnonzero(first) + 1]
    k, label = connected_labels(m, a, b)
    return k, label


def unite_bodies(
    vertices: np.ndarray, faces: np.ndarray, grow: float = 0.0002, *, bodies: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, int]:
    """The outer surface of a part stored as several overlapping closed bodies (as CAD exports and
    convex decompositions store them): their exact boolean union (manifold3d), so no face of one body
    inside another is left for a finger to touch.

    Each closed body is first grown by ``grow`` metres along its vertex normals, so bodies that only
    touch (their faces a few micrometres apart) fuse into one solid instead of leaving two faces facing
    each other inside the part. Open bodies (not closed, or not a valid solid) are kept as they are.

    Parameters
    ----------
    vertices : (n, 3) float64, metres
    faces : (m, 3) int64, each closed body wound outwards or inwards consistently (inward ones are flipped)
    grow : metres, >= 0
    bodies : (m,) int, each face's body (as the file stores them); by default faces joined across edges
        that exactly two faces share

    Returns
    -------
    vertices : (n', 3) float64; faces : (m', 3) int64, wound outwards; and the number of closed bodies
    united (0 when there was nothing to unite and the arrays are returned unchanged).
    """
    import manifold3d

    if bodies is None:
        n_bodies, flab = _body_labels(faces, len(vertices))
    else:
        flab = np.asarray(bodies, dtype=np.int64)
        n_bodies = int(flab.max()) + 1 if len(flab) else 0
    if n_bodies < 2:
        return vertices, faces, 0
    order = np.argsort(flab, kind="stable")
    bounds = np.searchsorted(flab[order], np.arange(n_bodies + 1))
    solids, open_faces = [], []
    for b in range(n_bodies):  # a loop over bodies (a few to a hundred), each vectorised
        bf = faces[order[bounds[b] : bounds[b + 1]]]
        used = np.unique(bf)
        local = np.searchsorted(used, bf)
        vb = vertices[used]
        closed = bool(np.all(edge_counts(local, len(vb)) == 2))
        if closed:
            tri = vb[local]
            if np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() < 0:
                local = local[:, [0, 2, 1]]
            if grow > 0:
                vb = vb + grow * vertex_normals(vb, local)
            solid = manifold3d.Manifold(
                manifold3d.Mesh64(vert_properties=vb, tri_verts=local.astype(np.uint64))
            )
            if solid.status() == manifold3d.Error.NoError and not solid.is_empty():
                solids.append(solid)
                continue
        open_faces.append(bf)
    if len(solids) < 2:
        return vertices, faces, 0
    out = manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add).to_mesh64()
    v = np.asarray(out.vert_properties, dtype=np.float64)[:, :3]
    f = np.asarray(out.tri_verts, dtype=np.int64)
    # the union's slivers of no area have no normal: drop them (the surface does not change)
    tri = v[f]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = f[area2 > 1e-14]
    if open_faces:
        of = np.concatenate(open_faces)
        used = np.unique(of)
        f = np.concatenate([f, len(v) + np.searchsorted(used, of)])
        v = np.concatenate([v, vertices[used]])
    return v, f, len(solids)


# -- loading -------------------------------------------------------------------------------------------


# -- reading -------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Read:
    """What :func:`load_part` needs of a parsed file (the attributes it reads of a ``trimesh.Trimesh``).

    vertices : (n, 3) float64, file units; faces : (m, 3) int64; units : the unit the format declares
    (None); metadata : the header text of a binary STL (``{"header": ...}``), else empty."""

    vertices: np.ndarray
    faces: np.ndarray
    units: str | None = None
    metadata: dict | None = None


#: OBJ statements the plain reader skips (they carry no geometry the part needs)
_OBJ_SKIP = frozenset({"#", "o", "g", "s", "vn", "vt", "mtllib", "usemtl"})


def _read_plain_obj(p: Path) -> _Read | None:
    """A Wavefront OBJ of plain triangles (``v x y z``, ``f i j k`` with 1-based positive indices), read
    without trimesh; None for anything else (polygons, ``i/j/k`` references, negative indices, lines,
    several materials, a vertex shared by two objects or groups), which trimesh reads instead.  Vertices
    no face uses are dropped, the others keep their order: trimesh's reading of the same file."""
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    verts: list[list[str]] = []
    faces: list[list[str]] = []
    group: list[int] = []  # each face's object or group (o/g statement count)
    n_group = 0
    materials = set()
    for line in text.splitlines():
        tok = line.split()
        if not tok:
            continue
        head = tok[0]
        if head == "v":
            if len(tok) < 4:
                return None
            verts.append(tok[1:4])
        elif head == "f":
            if len(tok) != 4 or "/" in line or "-" in line:
                return None
            faces.append(tok[1:])
            group.append(n_group)
        elif head in ("o", "g"):
            n_group += 1
        elif head == "usemtl":
            materials.add(line.strip())
        elif head[0] != "#" and head not in _OBJ_SKIP:
            return None
    if not verts or not faces or len(materials) > 1:
        return None
    try:
        v = np.array(verts, dtype=np.float64)
        f = np.array(faces, dtype=np.int64) - 1
    except ValueError:
        return None
    if f.min() < 0 or f.max() >= len(v):
        return None
    g = np.repeat(np.asarray(group, dtype=np.int64), 3)
    lo = np.full(len(v), np.iinfo(np.int64).max)
    hi = np.full(len(v), -1)
    np.minimum.at(lo, f.ravel(), g)
    np.maximum.at(hi, f.ravel(), g)
    used = hi >= 0
    if (lo[used] != hi[used]).any():  # a vertex of two objects: trimesh would split it
        return None
    if not used.all():
        remap = np.cumsum(used) - 1
        v, f = v[used], remap[f]
    return _Read(v, f, None, {})


def _read_binary_stl(p: Path) -> _Read | None:
    """A binary STL whose length matches its triangle count, read without trimesh (vertices in file
    order, three per triangle, as trimesh reads them); None for anything else (an ASCII STL, a header
    that is not UTF-8 text, no triangles), which trimesh reads instead."""
    try:
        data = p.read_bytes()
    except OSError:
        return None
    if len(data) < 84:
        return None
    count = int(np.frombuffer(data, dtype="<u4", count=1, offset=80)[0])
    if count == 0 or len(data) - 84 != 50 * count:
        return None
    try:
        header = data[:80].decode("utf-8").strip()
    except UnicodeDecodeError:
        return None
    rec = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])
    blob = np.frombuffer(data, dtype=rec, count=count, offset=84)
    v = blob["vertices"].reshape(-1, 3).astype(np.float64)
    return _Read(v, np.arange(3 * count, dtype=np.int64).reshape(-1, 3), None, {"header": header})


def _read_mesh(p: Path):
    """The file's triangles: the plain readers for the common OBJ and binary STL (a few milliseconds, and
    no import of trimesh with all it loads, about 0.3 s), else trimesh."""
    suffix = p.suffix.lower()
    read = _read_plain_obj(p) if suffix == ".obj" else _read_binary_stl(p) if suffix == ".stl" else None
    return read if read is not None else _read_trimesh(p)


def load_geometry(path: str | Path):
    """The triangles of a mesh file of any type trimesh reads, geometry only, unprocessed (each body keeps
    its own vertices): a ``trimesh.Trimesh`` of vertices and faces, or what else the file held (a point
    cloud, an empty scene) for the caller to refuse. Materials and textures are not read (a textured OBJ,
    as scanned-object sets store them, needs no image library); a scene's meshes are placed by their
    transforms and joined. A parser's own error propagates."""
    import trimesh

    loaded = trimesh.load(str(path), process=False, skip_materials=True)
    if isinstance(loaded, list):
        loaded = [g for g in loaded if isinstance(g, trimesh.Trimesh)]
        loaded = trimesh.Scene(loaded) if loaded else trimesh.Scene()
    if isinstance(loaded, trimesh.Scene):
        vs, fs, n = [], [], 0
        for node in loaded.graph.nodes_geometry:  # one step per placed mesh
            transform, name = loaded.graph[node]
            g = loaded.geometry.get(name)
            if isinstance(g, trimesh.Trimesh) and len(g.faces):
                vs.append(trimesh.transform_points(np.asarray(g.vertices, dtype=np.float64), transform))
                fs.append(np.asarray(g.faces, dtype=np.int64) + n)
                n += len(g.vertices)
        if not fs:
            return loaded
        out = trimesh.Trimesh(np.vstack(vs), np.vstack(fs), process=False)
    elif isinstance(loaded, trimesh.Trimesh):
        out = trimesh.Trimesh(np.asarray(loaded.vertices), np.asarray(loaded.faces), process=False)
    else:
        return loaded
    if loaded.units is not None:  # what the file says of its unit (see file_units)
        out.units = loaded.units
    out.metadata.update(loaded.metadata)
    return out


def _read_trimesh(p: Path):
    import trimesh

    try:
        loaded = load_geometry(p)
    except Exception as e:  # noqa: BLE001 - any parser failure on user data becomes one clear error
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"{p}: cannot read the mesh file ({type(e).__name__}: {reason[:200]})") from None
    if not isinstance(loaded, trimesh.Trimesh):
        kind = type(loaded).__name__
        raise ValueError(f"{p}: the file holds no triangle mesh (got {kind}: a point cloud or empty scene?)")
    return loaded


def _merge_vertices(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices at identical coordinates (sort-based; ``v`` already snapped to a grid):
    the distinct vertices (n', 3) and the faces re-indexed (m, 3)."""
    order = np.lexsort((v[:, 2], v[:, 1], v[:, 0]))
    vs = v[order]
    first = np.r_[True, (vs[1:] != vs[:-1]).any(axis=1)]
    group = np.cumsum(first) - 1
    inverse = np.empty(len(v), np.int64)
    inverse[order] = group
    return vs[first], inverse[f]


def _file_bodies(f_raw: np.ndarray, n_raw: int) -> np.ndarray | None:
    """The bodies as the file stores them: faces joined by shared vertex ids before any merging, (m,)
    int64, when that gives several bodies of more than a few faces each (an OBJ or PLY of separate
    bodies); None for a triangle soup (STL: every face its own vertices) or a single body."""
    e = f_raw[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    k, label = connected_labels(n_raw, e[:, 0], e[:, 1])
    if k < 2 or k > len(f_raw) / 4:
        return None
    return label[f_raw[:, 0]].astype(np.int64)


def _orient_outward(v: np.ndarray, f: np.ndarray, notes: list[str]) -> np.ndarray:
    """Make the winding consistent (Open3D) and outward (signed volume, or normals away from the centroid)."""
    counts_ok = True
    e = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    # a consistently wound manifold uses each directed edge once
    key = e[:, 0] * np.int64(len(v)) + e[:, 1]
    ks = np.sort(key)
    if (ks[1:] == ks[:-1]).any():
        import open3d as o3d

        m = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32))
        )
        if m.orient_triangles():
            f = np.asarray(m.triangles, dtype=np.int64)
            notes.append("the faces' winding was inconsistent and has been made consistent")
        else:
            counts_ok = False
            notes.append(
                "warning: the faces' winding is inconsistent and the surface is not orientable; "
                "some normals may point inwards"
            )
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    closed = bool(np.all(edge_counts(f, len(v)) == 2))
    if closed and counts_ok:
        inward = np.einsum("ij,ij->i", tri[:, 0] - v.mean(axis=0), cross).sum() < 0  # 6 x signed volume
    else:
        inward = np.einsum("ij,ij->i", tri.mean(axis=1) - v.mean(axis=0), cross).sum() < 0
    if inward:
        f = f[:, [0, 2, 1]]
        notes.append("the faces were wound inwards and have been flipped")
    return f


def file_units(tm, *, name_is_content: bool = False) -> tuple[str, str] | None:
    """The unit a loaded file declares, as ``(unit, where)`` with ``unit`` a key of :data:`UNITS`, or
    None when it declares none we know.

    ``tm.units`` when the format carries one (glTF's metres or its stated unit, 3MF, COLLADA), else a unit
    word in the file's header or comments (a binary STL's header, PLY comments) or, with
    ``name_is_content`` (an ASCII STL: trimesh's ``name`` is its ``solid NAME`` line), in its name.
    The file's name on disk is never read.
    """
    name = getattr(tm, "units", None)
    if name:
        import trimesh.units

        try:
            per_unit = float(trimesh.units.unit_conversion(str(name), "meters"))
        except (ValueError, KeyError, TypeError):
            return None
        for ours, scale in UNITS.items():
            if math.isclose(per_unit, scale, rel_tol=1e-6):
                return ours, f"the file's unit metadata ({name})"
        return None
    meta = getattr(tm, "metadata", {}) or {}
    for key in ("units", "unit", "header", "comment", "comments", *(("name",) if name_is_content else ())):
        text = meta.get(key)
        if isinstance(text, list | tuple):
            text = " ".join(str(x) for x in text)
        if isinstance(text, bytes):
            text = text.decode("ascii", "replace")
        if not isinstance(text, str):
            continue
        for pattern, ours in _UNIT_WORDS:
            m = pattern.search(text)
            if m:
                return ours, f"the file's {'solid name' if key == 'name' else key} says {m.group(1)!r}"
    return None


def auto_units(tm, path: Path, extent: float) -> tuple[str, str]:
    """``(unit, why)`` of ``units="auto"`` for the parsed file ``tm`` of ``path``: the unit it declares
    (:func:`file_units`; an ASCII STL's solid name counts), else the one its ``extent`` (file units across)
    suggests (:func:`guess_units`)."""
    ascii_stl = path.suffix.lower() == ".stl" and "header" not in (tm.metadata or {})
    return file_units(tm, name_is_content=ascii_stl) or guess_units(extent)


def guess_units(extent: float) -> tuple[str, str]:
    """``(unit, why)`` for a file without unit metadata whose part is ``extent`` file units across (its
    largest bounding-box side): metres up to :data:`AUTO_UNIT_LIMIT`, millimetres above."""
    size = f"guessed from the size: {extent:.4g} units across"
    if extent <= AUTO_UNIT_LIMIT:
        return "m", f"{size}, at most {AUTO_UNIT_LIMIT:g}, so metres"
    return "mm", f"{size}, over {AUTO_UNIT_LIMIT:g}, so millimetres"


class ProcessingError(ValueError):
    """graspsearch's own processing failed on a file it had read (a ValueError, as every refusal of a
    file is, so that callers that skip unreadable files skip it too; the command line tells it apart:
    exit code 4, not 2)."""


def _our_failure(p: Path, what: str, err: Exception) -> ProcessingError:
    """The error of a failure of the project's own processing of a file that was read."""
    return ProcessingError(
        f"{p}: graspsearch could not {what} ({type(err).__name__}: {err}); this is a failure of "
        "graspsearch's own processing, not necessarily of the file"
    )


def load_part(path: str | Path, *, units: str = "m", params: MeshFileParams = MeshFileParams()) -> LoadedMesh:
    """Load a mesh file as a part for the grasp search (see the module doc for every step).

    Parameters
    ----------
    path : a mesh file (``.obj .stl .ply .off .glb .gltf .3mf .dae``)
    units : the file's length unit, one of :data:`UNITS`, or "auto": the unit the file declares
        (:func:`file_units`), else a guess by its size (:func:`guess_units`); the unit used and why is the
        first of ``notes`` (``LoadedMesh.units`` is the unit used)
    params : limits and target density

    Raises
    ------
    ValueError
        naming the file and the problem: not found, unknown type, too large, unreadable, empty, enormous,
        non-finite coordinates, unknown unit.
    """
    p = Path(path)
    if units not in UNITS and units != "auto":
        raise ValueError(f"units must be one of auto, {', '.join(UNITS)}, got {units!r}")
    if not p.is_file():
        raise ValueError(f"mesh file not found: {str(p)!r}")
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"{p}: unknown mesh file type {p.suffix!r} (use one of {', '.join(MESH_SUFFIXES)})")
    size_mb = p.stat().st_size / 1e6
    if size_mb > params.max_file_mb:
        raise ValueError(
            f"{p}: file is enormous ({size_mb:.0f} MB > {params.max_file_mb:g} MB); decimate it first"
        )
    if size_mb == 0:
        raise ValueError(f"{p}: file is empty (0 bytes)")
    tm = _read_mesh(p)
    notes: list[str] = []
    v = np.asarray(tm.vertices, dtype=np.float64)
    f = np.asarray(tm.faces, dtype=np.int64)
    if len(f) == 0 or len(v) < 3:
        raise ValueError(f"{p}: the mesh is empty ({len(v)} vertices, {len(f)} triangles)")
    if len(f) > params.max_faces:
        raise ValueError(
            f"{p}: the mesh is enormous ({len(f)} triangles > {params.max_faces}); decimate it first "
            "or raise max_faces"
        )
    if not np.isfinite(v).all():
        bad = int((~np.isfinite(v).all(axis=1)).sum())
        raise ValueError(f"{p}: {bad} vertices have non-finite coordinates (NaN or inf)")
    if units == "auto":
        units, why = auto_units(tm, p, float((v.max(axis=0) - v.min(axis=0)).max()))
        notes.append(f"units: {units} ({why}; give the unit to override)")
    scale = UNITS[units]
    v = np.round(v / _PER_METRE[units] / params.snap) * params.snap  # division: exact for decimal files
    bodies = _file_bodies(f, len(v))
    v, f = _merge_vertices(v, f)
    n_v_file, n_f_file = len(v), len(f)
    # drop faces that became degenerate and vertices no face uses
    tri = v[f]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    distinct = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    good = distinct & (area2 > (params.snap**2))
    if not good.all():
        notes.append(f"dropped {int((~good).sum())} degenerate (zero-area) triangles")
        f = f[good]
        bodies = None if bodies is None else bodies[good]
    if len(f) == 0:
        raise ValueError(f"{p}: the mesh is empty (every triangle has zero area)")
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    if not used.all():
        remap = np.cumsum(used) - 1
        v, f = v[used], remap[f]
    extent = float((v.max(axis=0) - v.min(axis=0)).max())
    if extent < params.min_size:
        notes.append(
            f"warning: the part is only {extent:.5f} m across in {units}; is the unit right (--units)?"
        )
    elif extent > params.max_size:
        notes.append(
            f"warning: the part is {extent:.1f} m across in {units}; is the file in millimetres (--units mm)?"
        )
    if bodies is None:
        n_bodies, bodies = _body_labels(f, len(v))
    else:
        n_bodies = int(bodies.max()) + 1
    if n_bodies > 1:
        # before anything looks at winding or manifoldness: bodies that overlap or share an edge are one
        # solid, and their union is a closed manifold surface even where the file's pieces are not
        union_failed = False
        try:
            v, f, n_united = unite_bodies(v, f, params.unite_grow, bodies=bodies)
        except Exception as e:  # noqa: BLE001 - our own processing failed: say so, keep the file's bodies
            n_united, union_failed = 0, True
            notes.append(
                f"warning: graspsearch could not unite the file's {n_bodies} bodies (its boolean union "
                f"failed: {type(e).__name__}: {str(e)[:120]}); their inner faces stay and may take contacts"
            )
        if n_united:
            left, _ = _body_labels(f, len(v))
            notes.append(
                f"the file holds {n_bodies} bodies; {n_united} closed ones were united into their outer "
                f"surface (faces inside the part removed), {left} separate bod{'y' if left == 1 else 'ies'} "
                "left, treated as one part"
            )
        elif not union_failed:
            notes.append(f"warning: the file holds {n_bodies} separate bodies; they are treated as one part")
    f = _orient_outward(v, f, notes)
    counts = edge_counts(f, len(v))
    if (counts > 2).any():
        n_nm = int((counts > 2).sum())
        notes.append(f"warning: non-manifold: {n_nm} edges are shared by more than two faces")
    if (counts == 1).any():
        notes.append(
            f"warning: the surface is open ({int((counts == 1).sum())} boundary edges); its centre of "
            "gravity is estimated from the surface and the base plane"
        )
    try:
        v2, f2, msg, same = _resample(v, f, params)
    except (ValueError, RuntimeError) as err:  # Open3D's and numpy's own errors: ours, not the file's
        raise _our_failure(p, "resample the part's surface", err) from None
    if msg:
        notes.append(msg)
    offset_z = -float(v2[:, 2].min())
    v2 = v2 + np.array([0.0, 0.0, offset_z])
    # the file's triangles, when the search's surface only split them: the same surface to collide with
    surface = Surface(v + np.array([0.0, 0.0, offset_z]), f) if same and len(f) < len(f2) else None
    try:
        nrm = vertex_normals(v2, f2)
        dropped = 0
        for _ in range(8):
            # vertices whose faces cancel (a fold of the processed surface, not of the file): without them
            bad = np.linalg.norm(nrm, axis=1) < 0.5
            if not bad.any():
                break
            dropped += int(bad.sum())
            f2 = f2[~bad[f2].any(axis=1)]
            used = np.zeros(len(v2), bool)
            used[f2.ravel()] = True
            remap = np.cumsum(used) - 1
            v2, f2 = v2[used], remap[f2]
            nrm = vertex_normals(v2, f2)
        if dropped:
            notes.append(f"dropped {dropped} vertices of the processed surface whose faces cancel")
        cone = contact_cones(v2, f2, nrm, params.contact_radius)
        mesh = Mesh.from_arrays(v2, f2, nrm, base_z=0.0, normal_cone=cone)
    except ValueError as err:
        raise _our_failure(p, "prepare the part's surface for the search", err) from None
    return LoadedMesh(
        mesh=mesh,
        path=str(p),
        units=units,
        scale=scale,
        offset=np.array([0.0, 0.0, offset_z]),
        n_vertices_file=n_v_file,
        n_faces_file=n_f_file,
        resampled=msg is not None,
        notes=tuple(notes),
        surface=surface,
    )
