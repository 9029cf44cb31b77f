"""The Mesh type: validation at the edge, normals, adjacency, concavity, centre of gravity, submesh."""

import numpy as np
import pytest
import trimesh

from graspsearch.mesh import Mesh, edge_counts, vertex_concavity


def _sphere(r=0.03, subdivisions=3):
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=r)
    return Mesh.from_trimesh(s)


def _grid(n=8, size=0.1):
    """A flat square (n x n cells) in the plane z = 0, normals +z."""
    g = np.linspace(0, size, n + 1)
    x, y = np.meshgrid(g, g, indexing="ij")
    v = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    f = np.vstack([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    return v, f


def test_sphere_normals_point_outward_and_are_unit():
    m = _sphere()
    d = m.vertices - m.vertices.mean(0)
    radial = d / np.linalg.norm(d, axis=1)[:, None]
    assert np.allclose(np.linalg.norm(m.normals, axis=1), 1.0)
    assert np.einsum("ij,ij->i", m.normals, radial).min() > 0.999


def test_adjacency_is_symmetric_sorted_and_matches_the_edges():
    m = _sphere(subdivisions=2)
    a = m.adjacency()
    assert (a != a.T).nnz == 0
    assert not a.diagonal().any()
    e = np.sort(m.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    n_edges = len(np.unique(e[:, 0] * m.n_vertices + e[:, 1]))
    assert a.nnz == 2 * n_edges
    for i in (0, 5, 17):
        nb = m.neighbours(i)
        assert np.all(np.diff(nb) > 0) and i not in nb
    assert np.array_equal(m.degree(), np.diff(m.adj_indptr))


def test_concavity_of_sphere_plane_and_hollow():
    r = 0.03
    m = _sphere(r)
    assert np.allclose(m.concavity, -1.0 / r, rtol=0.02)
    v, f = _grid()
    plane = Mesh.from_arrays(v, f)
    assert np.allclose(plane.concavity, 0.0, atol=1e-9)
    # the inside of a sphere (faces flipped): a hollow of radius r
    s = trimesh.creation.icosphere(subdivisions=3, radius=r)
    hollow = Mesh.from_arrays(s.vertices, s.faces[:, ::-1])
    assert np.allclose(hollow.concavity, 1.0 / r, rtol=0.02)


def test_cog_of_closed_box_is_its_centre_and_open_surface_uses_prisms():
    b = trimesh.creation.box((0.04, 0.06, 0.08))
    b.apply_translation((0.1, -0.2, 0.04))
    m = Mesh.from_trimesh(trimesh.Trimesh(*trimesh.remesh.subdivide(b.vertices, b.faces)))
    assert np.allclose(m.cog, (0.1, -0.2, 0.04), atol=1e-9)
    assert np.all(edge_counts(m.faces, m.n_vertices) == 2)
    # a flat square at height 0.02 above the base z = 0: the prism under it has its centroid at z = 0.01
    v, f = _grid(size=0.1)
    v[:, 2] = 0.02
    top = Mesh.from_arrays(v, f, base_z=0.0)
    assert np.allclose(top.cog, (0.05, 0.05, 0.01), atol=1e-9)


def test_submesh_keeps_geometry_and_maps_back():
    m = _sphere(subdivisions=2)
    keep = m.vertices[m.faces].mean(axis=1)[:, 2] > 0
    sub = m.submesh(keep)
    src = sub.source_vertices
    assert np.allclose(sub.vertices, m.vertices[src])
    assert np.allclose(sub.normals, m.normals[src])
    assert sub.base_z == m.base_z
    assert sub.n_faces == int(keep.sum())


def test_arrays_are_read_only():
    m = _sphere(subdivisions=1)
    with pytest.raises(ValueError):
        m.vertices[0, 0] = 1.0
    with pytest.raises(ValueError):
        m.concavity[0] = 1.0


def test_concavity_is_computed_once_when_first_asked_for():
    m = _sphere(subdivisions=1)
    assert ("mesh", "concavity") not in m._cache  # building a mesh does not pay for it
    c = m.concavity
    assert m.concavity is c
    assert np.array_equal(c, vertex_concavity(m.vertices, m.normals, m.adj_indptr, m.adj_indices))


@pytest.mark.parametrize(
    ("vertices", "faces", "normals", "words"),
    [
        (np.zeros((0, 3)), np.zeros((0, 3), dtype=int), None, "empty"),
        (np.eye(3), np.zeros((0, 3), dtype=int), None, "empty"),
        (np.array([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]), np.array([[0, 1, 2]]), None, "non-finite"),
        (np.eye(3), np.array([[0, 1, 3]]), None, "out of range"),
        (np.eye(3), np.array([[0.0, 1.0, 2.0]]), None, "integer"),
        (np.zeros((3, 2)), np.array([[0, 1, 2]]), None, "shape"),
        # all three vertices on one line: zero-area face, no normal
        (np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]]), np.array([[0, 1, 2]]), None, "degenerate normals"),
        (np.eye(3), np.array([[0, 1, 2]]), np.zeros((3, 3)), "degenerate normals"),
        (np.eye(3), np.array([[0, 1, 2]]), np.full((3, 3), np.nan), "normals contain non-finite"),
    ],
)
def test_invalid_inputs_raise_value_errors_naming_the_problem(vertices, faces, normals, words):
    with pytest.raises(ValueError, match=words):
        Mesh.from_arrays(vertices, faces, normals)


def test_invalid_cog_and_base_are_named():
    v, f = _grid()
    with pytest.raises(ValueError, match="cog"):
        Mesh.from_arrays(v, f, cog=(0.0, np.nan, 0.0))
    with pytest.raises(ValueError, match="base_z"):
        Mesh.from_arrays(v, f, base_z=float("inf"))
