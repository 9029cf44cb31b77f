"""The paper's four test objects: vertex counts, closed outward surfaces, size, determinism, shape."""

import numpy as np
import pytest
import trimesh

from graspsearch.mesh import edge_counts
from graspsearch.objects import PAPER_VERTICES, TEST_OBJECTS, star_mesh


@pytest.mark.parametrize("name", sorted(TEST_OBJECTS))
def test_vertex_count_within_two_percent_of_the_paper(name):
    m = TEST_OBJECTS[name]()
    assert abs(m.n_vertices - PAPER_VERTICES[name]) <= 0.02 * PAPER_VERTICES[name]


@pytest.mark.parametrize("name", sorted(TEST_OBJECTS))
def test_closed_outward_resting_on_the_base_and_deterministic(name):
    m = TEST_OBJECTS[name]()
    assert np.all(edge_counts(m.faces, m.n_vertices) == 2)
    t = m.to_trimesh()
    assert t.is_watertight and t.is_winding_consistent and t.volume > 0
    assert m.base_z == 0.0 and m.vertices[:, 2].min() == 0.0
    # outward normals: every vertex normal points away from the cog (the objects are star-shaped)
    assert np.einsum("ij,ij->i", m.normals, m.vertices - m.cog).min() > 0
    again = TEST_OBJECTS[name]()
    assert np.array_equal(m.vertices, again.vertices) and np.array_equal(m.faces, again.faces)


@pytest.mark.parametrize("name", sorted(TEST_OBJECTS))
def test_sized_for_an_8cm_gripper(name):
    m = TEST_OBJECTS[name]()
    ext = m.vertices.max(0) - m.vertices.min(0)
    # at least one horizontal extent fits the opening, and the object is a few centimetres large
    assert min(ext[0], ext[1]) < 0.08
    assert ext.max() > 0.04


def test_aso_is_not_convex_and_not_symmetric():
    m = TEST_OBJECTS["aso"]()
    t = m.to_trimesh()
    assert t.volume < 0.97 * t.convex_hull.volume
    assert np.any(m.concavity > 5.0)  # a concave waist, in 1/m
    assert abs(m.cog[0]) > 0.002  # the lobes differ: the cog is off-centre along x


def test_primitives_have_exact_antipodes():
    for name in ("box", "sphere", "cylinder"):
        m = TEST_OBJECTS[name]()
        mirrored = 2 * m.cog - m.vertices
        d = np.linalg.norm(mirrored[:, None, :] - m.vertices[None, :, :], axis=2).min(axis=1)
        assert d.max() < 1e-9, name


@pytest.mark.parametrize(("name", "target"), [("box", 5000), ("sphere", 5000), ("aso", 5000)])
def test_scale_gives_about_the_requested_vertex_count_of_the_same_shape(name, target):
    small = TEST_OBJECTS[name]()
    big = TEST_OBJECTS[name](scale=target / PAPER_VERTICES[name])
    assert 0.85 * target < big.n_vertices < 1.15 * target
    ext_big = big.vertices.max(0) - big.vertices.min(0)
    assert np.allclose(ext_big, small.vertices.max(0) - small.vertices.min(0), atol=0.004)


def test_star_mesh_refuses_points_off_the_hull_of_directions():
    s = trimesh.creation.icosphere(subdivisions=1)
    pts = np.vstack([s.vertices, 0.5 * s.vertices[:1]])  # a point in the same direction as another
    with pytest.raises(ValueError, match="points"):
        star_mesh(pts, centre=np.zeros(3))
