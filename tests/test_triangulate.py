"""Grid triangulation: data points as vertices, no triangle across a silhouette, outward winding."""

import numpy as np
import pytest
import trimesh

from graspsearch.heap import Heap, HeapObject
from graspsearch.rangeview import RangeView
from graspsearch.sensors import default_rig, render_view
from graspsearch.triangulate import TriangulateParams, triangulate


def _floating_box() -> Heap:
    box = trimesh.creation.box(extents=(0.06, 0.05, 0.04))
    box.apply_translation((0.0, 0.0, 0.07))  # 5 cm above the plane: its whole outline is a depth jump
    return Heap(objects=(HeapObject(id=1, mesh=box, kind="box"),))


@pytest.fixture(scope="module")
def rendered():
    spec = default_rig()[0]
    return render_view(_floating_box(), spec, np.random.default_rng(3))


@pytest.mark.parametrize("stride", [1, 2])
def test_no_triangle_spans_the_silhouette_of_a_box(rendered, stride):
    view, labels = rendered
    s = triangulate(view, TriangulateParams(stride=stride))
    lab = labels.reshape(-1)[s.pixel][s.faces]  # (m, 3) label of each face's corners
    box_faces = (lab == 1).all(axis=1)
    plane_faces = (lab == 0).all(axis=1)
    assert (box_faces | plane_faces).all(), "a triangle joins the box and the plane behind it"
    # and the box itself is triangulated (its visible faces), as is the plane
    assert box_faces.sum() > 500 // stride**2 and plane_faces.sum() > 10000 // stride**2


@pytest.mark.parametrize("stride", [1, 2])
def test_vertices_are_the_data_points_and_faces_face_the_sensor(rendered, stride):
    view, _ = rendered
    s = triangulate(view, TriangulateParams(stride=stride))
    h, w = view.shape
    u, v = s.pixel % w, s.pixel // w
    assert (u % stride == 0).all() and (v % stride == 0).all()
    assert np.allclose(s.vertices, view.points_world().reshape(-1, 3)[s.pixel], atol=1e-9)
    assert np.array_equal(s.pixel_map()[s.grid], np.arange(s.n_vertices))
    tri = s.vertices[s.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    to_sensor = view.origin - tri.mean(axis=1)
    assert (np.einsum("ij,ij->i", n, to_sensor) > 0).all()
    assert (np.einsum("ij,ij->i", s.normals, s.rays()) < 0).all()
    assert np.allclose(np.linalg.norm(s.normals, axis=1), 1.0)
    z = view.depth.reshape(-1)[s.pixel]
    assert np.allclose(s.sigma, view.noise.sigma(z.astype(np.float64)))
    # every vertex is used by a face
    assert np.array_equal(np.unique(s.faces), np.arange(s.n_vertices))


def test_edge_on_triangles_are_dropped():
    # a plane seen at 85 degrees from its normal: all its triangles are nearly edge-on
    view = RangeView.create(
        np.tile(np.linspace(0.5, 0.5 + 0.9 * 0.0115 * 47, 48, dtype=np.float32)[:, None], (1, 64)),
        500.0,
        500.0,
        31.5,
        23.5,
        np.eye(4),
        "s",
    )
    with pytest.raises(ValueError, match="no triangle survives"):
        triangulate(view, TriangulateParams(max_view_angle_deg=70.0, max_jump=0.1, stride=1))
    assert (
        len(triangulate(view, TriangulateParams(max_view_angle_deg=89.0, max_jump=0.1, stride=1)).faces) > 0
    )


def test_workspace_keeps_only_points_inside(rendered):
    view, labels = rendered
    ws = (-0.05, 0.05, -0.05, 0.05, 0.01, 0.5)
    s = triangulate(view, TriangulateParams(stride=1), workspace=ws)
    x, y, z = s.vertices.T
    assert ((x >= -0.05) & (x <= 0.05) & (y >= -0.05) & (y <= 0.05) & (z >= 0.01)).all()
    assert (labels.reshape(-1)[s.pixel] == 1).all()


def test_bad_parameters_and_input_raise():
    with pytest.raises(ValueError, match="stride"):
        TriangulateParams(stride=0)
    with pytest.raises(ValueError, match="max_view_angle_deg"):
        TriangulateParams(max_view_angle_deg=95)
    with pytest.raises(ValueError, match="RangeView"):
        triangulate(np.zeros((4, 4)))
