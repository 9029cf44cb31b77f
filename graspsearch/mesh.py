"""The triangulated surface every stage works on.

A :class:`Mesh` is a thin, immutable facade over numpy arrays: vertices are data points (metres, world
frame: z up), faces index them, and everything the grasp search needs per vertex (outward unit normals,
1-ring adjacency) is computed once, vectorised, when the mesh is built; the local concavity, which only the
surfaces the search runs on need, when first asked for.

Frames and units: world frame, z up, metres, right-handed.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
import scipy.sparse as sp

from .rangeview import row_norm

T = TypeVar("T")

__all__ = [
    "Memo",
    "Mesh",
    "vertex_adjacency",
    "vertex_normals",
    "vertex_concavity",
    "normal_cones",
    "estimate_cog",
    "edge_counts",
    "cluster_vertices",
    "simplify_clustered",
]


def _check_arrays(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (n, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (m, 3), got {f.shape}")
    if len(v) < 3:
        raise ValueError(f"mesh is empty: {len(v)} vertices (need at least 3)")
    if len(f) == 0:
        raise ValueError("mesh is empty: 0 faces")
    if not np.issubdtype(v.dtype, np.number):
        raise ValueError(f"vertices must be numeric, got dtype {v.dtype}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be integer indices, got dtype {f.dtype}")
    v = np.ascontiguousarray(v, dtype=np.float64)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise ValueError(
            f"vertices contain non-finite values (NaN or inf) at {int(bad.sum())} vertices, "
            f"first at index {int(np.flatnonzero(bad)[0])}"
        )
    f = np.ascontiguousarray(f, dtype=np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"faces index vertices out of range [0, {len(v)}): min {f.min()}, max {f.max()}")
    return v, f


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unnormalised face normals and face areas.

    Returns
    -------
    cross : (m, 3) float64, twice the area times the unit normal (right-hand rule on the face winding)
    area : (m,) float64, square metres
    """
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return cross, 0.5 * row_norm(cross)


def _scatter_add(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sum rows of ``values`` (k, d) into ``n`` bins by ``index`` (k,), with bincount (fast, no add.at)."""
    cols = [np.bincount(index, weights=values[:, d], minlength=n) for d in range(values.shape[1])]
    return np.stack(cols, axis=1)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, oriented by the face winding.

    Returns ``(n, 3) float64``; a vertex that no face with non-zero area touches gets a zero row (callers
    treat that as a degenerate normal).
    """
    cross, _ = face_normals(vertices, faces)
    n = len(vertices)
    acc = _scatter_add(faces.ravel(), np.repeat(cross, 3, axis=0), n)
    norm = row_norm(acc)
    out = np.zeros_like(acc)
    ok = norm > 0
    out[ok] = acc[ok] / norm[ok, None]
    return out


def vertex_adjacency(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """1-ring adjacency of the triangulation as CSR arrays.

    Returns
    -------
    indptr : (n + 1,) int64
    indices : (nnz,) int64, the neighbours of vertex i are ``indices[indptr[i]:indptr[i + 1]]``,
        sorted ascending, without i itself and without repeats.
    """
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    rows = np.concatenate([e[:, 0], e[:, 1]])
    cols = np.concatenate([e[:, 1], e[:, 0]])
    a = sp.csr_array((np.ones(len(rows), dtype=np.int32), (rows, cols)), shape=(n_vertices, n_vertices))
    a.sum_duplicates()
    a.sort_indices()
    return a.indptr.astype(np.int64), a.indices.astype(np.int64)


def edge_counts(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """How many faces share each undirected edge; ``(k,) int`` over the distinct edges."""
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = np.sort(e[:, 0] * np.int64(n_vertices) + e[:, 1])
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    return np.diff(np.r_[starts, len(key)])


def vertex_concavity(
    vertices: np.ndarray, normals: np.ndarray, indptr: np.ndarray, indices: np.ndarray
) -> np.ndarray:
    """Local concavity per vertex: a discrete mean-curvature estimate, positive where concave.

    For each vertex i with unit outward normal n_i and 1-ring neighbours j, the curvature of the normal
    section through j is ``2 n_i . (v_j - v_i) / |v_j - v_i|^2``; it is negative on convex surfaces
    (neighbours fall below the tangent plane) and positive in hollows. The value is its mean over the
    ring.

    Returns ``(n,) float64``, 1/metre (a sphere of radius r gives -1/r, a plane 0, a hollow +1/r).
    """
    n = len(vertices)
    counts = np.diff(indptr)
    rows = np.repeat(np.arange(n), counts)
    d = vertices[indices] - vertices[rows]
    d2 = np.einsum("ij,ij->i", d, d)
    h = np.einsum("ij,ij->i", d, normals[rows])
    kappa = np.where(d2 > 0, 2.0 * h / np.where(d2 > 0, d2, 1.0), 0.0)
    s = np.bincount(rows, weights=kappa, minlength=n)
    return s / np.maximum(counts, 1)


def normal_cones(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Half-angle of each vertex's normal cone: the largest angle between its normal and the normals of
    the faces around it.

    A flat finger pad pressed on a vertex may rest on any face around it, so the contact normal is only
    known to lie within this cone of the vertex normal: 0 inside a flat region, half the dihedral angle
    on a crease (45 deg on the edge of a box), more at a corner. Faces of zero area are ignored.

    Returns ``(n,) float64``, radians in [0, pi].
    """
    cross, area = face_normals(vertices, faces)
    ok = area > 0
    fn = cross[ok] / (2.0 * area[ok, None])
    f = faces[ok]
    c = np.einsum("kij,kj->ki", normals[f], fn)  # (m, 3): cos between each corner's normal and its face's
    worst = np.ones(len(vertices))
    np.minimum.at(worst, f.ravel(), np.clip(c.ravel(), -1.0, 1.0))  # per vertex its widest face
    return np.arccos(worst)


def estimate_cog(vertices: np.ndarray, faces: np.ndarray, base_z: float) -> np.ndarray:
    """Centre of gravity of the solid the surface bounds, assuming uniform density.

    A closed surface (every edge shared by two faces) gives the exact centroid of its volume. An open
    surface, as range data gives, is taken to bound the solid between it and the base plane ``z = base_z``:
    each face seen from above contributes the prism below it, which is the paper's estimate from the
    visible surface. Falls back to the area-weighted surface centroid when neither has volume.

    Returns ``(3,) float64``, metres, world frame.
    """
    tri = vertices[faces]
    counts = edge_counts(faces, len(vertices))
    if counts.size and np.all(counts == 2):
        # signed tetrahedra against the origin (shifted to the mesh's mean for precision)
        o = vertices.mean(axis=0)
        a, b, c = tri[:, 0] - o, tri[:, 1] - o, tri[:, 2] - o
        vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
        total = vol.sum()
        if abs(total) > 1e-15:
            return o + (vol[:, None] * (a + b + c) / 4.0).sum(axis=0) / total
    cross, area = face_normals(vertices, faces)
    up = cross[:, 2] > 0
    if up.any():
        # prism under an up-facing triangle: projected area * mean height above the base
        proj = 0.5 * cross[up, 2]
        zc = tri[up, :, 2].mean(axis=1)
        h = np.maximum(zc - base_z, 0.0)
        vol = proj * h
        if vol.sum() > 1e-15:
            xy = tri[up, :, :2].mean(axis=1)
            z = base_z + 0.5 * h
            c = np.column_stack([xy, z])
            return (vol[:, None] * c).sum(axis=0) / vol.sum()
    if area.sum() > 0:
        return (area[:, None] * tri.mean(axis=1)).sum(axis=0) / area.sum()
    return vertices.mean(axis=0)


class Memo:
    """What an immutable geometry (:class:`Mesh`, :class:`graspsearch.heap.Heap`) offers the modules that
    derive data from it: ``memo(key, make)``.  The class provides a ``_cache`` dict field."""

    _cache: dict

    def memo(self, key: Hashable, make: Callable[[], T]) -> T:
        """``make()``, computed the first time ``key`` is asked for and kept with this object after that.

        For data other modules derive from it and reuse (quality tables, jump points, ray-casting
        scenes): the object is immutable, so what is derived from it stays valid.  ``key`` starts with the
        owning module's name, e.g. ``("search", "jump")``, so modules cannot collide.
        """
        try:
            return self._cache[key]
        except KeyError:
            value = self._cache[key] = make()
            return value


@dataclass(frozen=True, eq=False)
class Mesh(Memo):
    """A triangulated surface with what the grasp search needs per vertex.

    Attributes
    ----------
    vertices : (n, 3) float64, metres, world frame
    faces : (m, 3) int64, counter-clockwise seen from outside
    normals : (n, 3) float64, outward unit vertex normals
    adj_indptr, adj_indices : CSR arrays of the 1-ring adjacency (see :func:`vertex_adjacency`)
    concavity : (n,) float64, 1/metre, positive where concave (see :func:`vertex_concavity`); computed
        when first asked for (only the surfaces the search runs on need it, not the scene's or a segment's)
    cog : (3,) float64, estimated centre of gravity, metres, world frame
    base_z : float, height of the base plane the object rests on, metres
    mean_edge : float, mean edge length, metres
    normal_cone : (n,) float64, radians: half-angle of each vertex's normal cone (see :func:`normal_cones`);
        zeros where the normals come from data rather than from the faces

    Build it with :meth:`from_arrays` or :meth:`from_trimesh`; the constructor trusts its inputs.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    adj_indptr: np.ndarray
    adj_indices: np.ndarray
    cog: np.ndarray
    base_z: float
    mean_edge: float
    normal_cone: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.normal_cone is None:
            object.__setattr__(self, "normal_cone", np.zeros(len(self.vertices)))
        names = (
            "vertices",
            "faces",
            "normals",
            "adj_indptr",
            "adj_indices",
            "cog",
            "normal_cone",
        )
        for name in names:
            getattr(self, name).flags.writeable = False

    # -- construction -------------------------------------------------------------------------------
    @classmethod
    def from_arrays(
        cls,
        vertices: np.ndarray,
        faces: np.ndarray,
        normals: np.ndarray | None = None,
        *,
        base_z: float | None = None,
        cog: np.ndarray | None = None,
        normal_cone: np.ndarray | bool | None = None,
    ) -> Mesh:
        """Validate arrays and build the mesh.

        Parameters
        ----------
        vertices : (n, 3) float, metres
        faces : (m, 3) int, consistently wound (outward normals by the right-hand rule)
        normals : (n, 3) float, optional outward vertex normals; computed from the faces when omitted
        base_z : height of the base plane; the lowest vertex when omitted
        cog : (3,) centre of gravity; estimated from the surface (:func:`estimate_cog`) when omitted
        normal_cone : (n,) radians, or True to compute it from the faces (:func:`normal_cones`), False for
            zeros; when omitted, computed from the faces when ``normals`` are, else zeros (normals given
            from data, e.g. fitted to range points, where the faces are no better than the fit)

        Raises
        ------
        ValueError
            naming the problem: wrong shapes, an empty mesh, non-finite vertices, face indices out of
            range, degenerate (zero or non-finite) normals.
        """
        v, f = _check_arrays(vertices, faces)
        if normals is None:
            nrm = vertex_normals(v, f)
        else:
            nrm = np.asarray(normals, dtype=np.float64)
            if nrm.shape != v.shape:
                raise ValueError(f"normals must have shape {v.shape}, got {nrm.shape}")
            if not np.isfinite(nrm).all():
                raise ValueError("normals contain non-finite values")
            length = row_norm(nrm)
            nrm = nrm / np.where(length > 0, length, 1.0)[:, None]
        bad = row_norm(nrm) < 0.5
        if bad.any():
            raise ValueError(
                f"degenerate normals at {int(bad.sum())} vertices (first {int(np.flatnonzero(bad)[0])}): "
                "each vertex needs a face of non-zero area, or a non-zero normal"
            )
        indptr, indices = vertex_adjacency(f, len(v))
        bz = float(v[:, 2].min()) if base_z is None else float(base_z)
        if not np.isfinite(bz):
            raise ValueError(f"base_z must be finite, got {base_z}")
        if cog is None:
            c = estimate_cog(v, f, bz)
        else:
            c = np.asarray(cog, dtype=np.float64).reshape(-1)
            if c.shape != (3,) or not np.isfinite(c).all():
                raise ValueError(f"cog must be 3 finite numbers, got {cog!r}")
        rows = np.repeat(np.arange(len(v)), np.diff(indptr))
        edge = row_norm(np.take(v, indices, axis=0) - np.take(v, rows, axis=0))
        if normal_cone is None:
            normal_cone = normals is None
        if normal_cone is True:
            cone = normal_cones(v, f, nrm)
        elif normal_cone is False:
            cone = np.zeros(len(v))
        else:
            cone = np.asarray(normal_cone, dtype=np.float64)
            if cone.shape != (len(v),) or not np.isfinite(cone).all() or (cone < 0).any():
                raise ValueError(
                    f"normal_cone must be ({len(v)},) finite angles >= 0, got shape {cone.shape}"
                )
        return cls(
            vertices=v,
            faces=f,
            normals=nrm,
            adj_indptr=indptr,
            adj_indices=indices,
            cog=c,
            base_z=bz,
            mean_edge=float(edge.mean()) if edge.size else 0.0,
            normal_cone=cone,
        )

    @classmethod
    def from_trimesh(cls, mesh, *, base_z: float | None = None, cog: np.ndarray | None = None) -> Mesh:
        """Build from a ``trimesh.Trimesh`` (its vertices, faces and winding; normals are recomputed)."""
        return cls.from_arrays(np.asarray(mesh.vertices), np.asarray(mesh.faces), base_z=base_z, cog=cog)

    # -- facade -------------------------------------------------------------------------------------
    @property
    def concavity(self) -> np.ndarray:
        """(n,) float64, 1/metre, read-only: :func:`vertex_concavity` of the mesh, computed once."""

        def make() -> np.ndarray:
            c = vertex_concavity(self.vertices, self.normals, self.adj_indptr, self.adj_indices)
            c.flags.writeable = False
            return c

        return self.memo(("mesh", "concavity"), make)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def neighbours(self, i: int) -> np.ndarray:
        """The 1-ring neighbours of vertex ``i``, ``(k,) int64``."""
        return self.adj_indices[self.adj_indptr[i] : self.adj_indptr[i + 1]]

    def degree(self) -> np.ndarray:
        """Number of 1-ring neighbours per vertex, ``(n,) int64``."""
        return np.diff(self.adj_indptr)

    def adjacency(self) -> sp.csr_array:
        """The 1-ring adjacency as a boolean ``scipy.sparse.csr_array`` (n, n), cached."""
        if "adj" not in self._cache:
            n = self.n_vertices
            self._cache["adj"] = sp.csr_array(
                (np.ones(len(self.adj_indices), dtype=bool), self.adj_indices, self.adj_indptr), shape=(n, n)
            )
        return self._cache["adj"]

    def submesh(self, face_index: np.ndarray, *, cog: np.ndarray | None = None) -> Mesh:
        """The mesh made of the faces ``face_index`` (bool mask or indices), vertices re-indexed.

        The base plane is kept; the centre of gravity is re-estimated unless given. The mapping back to
        this mesh's vertex ids is ``result.source_vertices``.
        """
        fi = np.asarray(face_index)
        f = self.faces[fi]
        used = np.zeros(self.n_vertices, dtype=bool)
        used[f.ravel()] = True
        keep = np.flatnonzero(used)
        remap = np.full(self.n_vertices, -1, dtype=np.int64)
        remap[keep] = np.arange(len(keep))
        sub = Mesh.from_arrays(
            self.vertices[keep],
            remap[f],
            self.normals[keep],
            base_z=self.base_z,
            cog=cog,
            normal_cone=self.normal_cone[keep],
        )
        sub._cache["source_vertices"] = keep
        return sub

    @property
    def source_vertices(self) -> np.ndarray:
        """For a :meth:`submesh`, the vertex ids in the mesh it was cut from; else ``arange(n)``."""
        return self._cache.get("source_vertices", np.arange(self.n_vertices))

    def to_trimesh(self):
        """A ``trimesh.Trimesh`` of the same vertices and faces (imports trimesh)."""
        import trimesh

        return trimesh.Trimesh(self.vertices.copy(), self.faces.copy(), process=False)


def _cluster_ids(vertices: np.ndarray, cell: float) -> tuple[np.ndarray, int]:
    """Grid cell of every vertex as a dense id: ``(n,) int64`` in ``[0, k)`` and k (sort-based, no unique)."""
    ijk = np.floor((vertices - vertices.min(axis=0)) / cell).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.r_[True, ks[1:] != ks[:-1]]
    gid = np.empty(len(vertices), dtype=np.int64)
    gid[order] = np.cumsum(start) - 1
    return gid, int(start.sum())


def _cluster(vertices: np.ndarray, faces: np.ndarray, cell: float):
    gid, n = _cluster_ids(vertices, cell)
    counts = np.bincount(gid, minlength=n).astype(np.float64)
    out_v = _scatter_add(gid, vertices, n) / counts[:, None]
    f = gid[np.asarray(faces, dtype=np.int64)]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    return out_v, f[keep], gid, counts


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Simplify a triangle soup by vertex clustering: one vertex (the mean) per occupied grid cell.

    Faces whose corners fall in fewer than three cells are dropped.

    Parameters
    ----------
    vertices : (n, 3) float64, metres
    faces : (m, 3) int64
    cell : grid spacing, metres (> 0)

    Returns
    -------
    vertices : (n', 3) float64, the cell means
    faces : (m', 3) int64, re-indexed, without degenerate faces
    """
    v = np.asarray(vertices, dtype=np.float64)
    if len(v) == 0:
        return v.reshape(0, 3), np.zeros((0, 3), dtype=np.int64)
    out_v, f, _, _ = _cluster(v, faces, cell)
    return out_v, f


def simplify_clustered(mesh: Mesh, cell: float, *, cog: np.ndarray | None = None) -> Mesh:
    """A coarser :class:`Mesh` by vertex clustering on a grid of ``cell`` metres.

    Each occupied cell becomes one vertex at the mean of its vertices, with the normalised mean of their
    outward normals (so dense, noisy range data gives smoother normals); duplicate faces, faces collapsed
    to an edge and faces wound against their corners' normals are dropped, as are vertices left without a
    face or whose normals cancel. The base plane and the centre of gravity (unless ``cog`` is given) are
    kept. Contacts found on it are cell means, not data points.

    Raises ``ValueError`` (from :meth:`Mesh.from_arrays`) when nothing is left.
    """
    v, f, gid, counts = _cluster(mesh.vertices, mesh.faces, cell)
    nrm = _scatter_add(gid, mesh.normals, len(v))
    length = row_norm(nrm)
    good = length > 0.3 * counts  # the mean normal is at least 0.3 long
    nrm = nrm / np.where(length > 0, length, 1.0)[:, None]
    cross, _ = face_normals(v, f)
    agree = np.einsum("ij,ij->i", cross, nrm[f].sum(axis=1)) > 0
    f = f[agree & good[f].all(axis=1)]
    fs = np.sort(f, axis=1)
    n = np.int64(len(v))
    fkey = (fs[:, 0] * n + fs[:, 1]) * n + fs[:, 2]
    o = np.argsort(fkey, kind="stable")
    first = np.r_[True, fkey[o][1:] != fkey[o][:-1]]
    f = f[np.sort(o[first])]
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    remap = np.cumsum(used) - 1
    c = mesh.cog if cog is None else cog
    return Mesh.from_arrays(v[used], remap[f], nrm[used], base_z=mesh.base_z, cog=c)
