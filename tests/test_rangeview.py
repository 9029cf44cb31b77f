"""Range views: validation names the bad field; back-projection of a rendered plane recovers it."""

import numpy as np
import pytest
import trimesh

from graspsearch.heap import Heap, make_heap
from graspsearch.rangeview import NoiseModel, RangeView, apply_rigid, rotate, row_norm
from graspsearch.sensors import default_rig, render_view

POSE = np.eye(4)


def _depth(h=4, w=5, value=1.0):
    return np.full((h, w), value, dtype=np.float32)


@pytest.fixture(scope="module")
def empty_scene():
    """Only the base plane z = 0."""
    return Heap(objects=())


def test_backprojection_of_noise_free_plane_lies_on_it(empty_scene):
    # with (almost) no noise, every pixel centre back-projects onto z = 0: the half-pixel convention
    # of the ray caster and of the back-projection agree (a half-pixel slip is about 1 mm off)
    spec = default_rig(noise=NoiseModel(sigma0=1e-9, k=0.0))[0]
    view, labels = render_view(empty_scene, spec, np.random.default_rng(0))
    pts = view.points_world()[view.valid]
    assert view.valid.all() and (labels == 0).all()
    assert np.abs(pts[:, 2]).max() < 2e-5
    # the ray through pixel (u, v) is that of its centre: the image centre pixel sees the rig's centre
    h, w = view.shape
    centre = view.points_world()[(h - 1) // 2, (w - 1) // 2]
    assert np.linalg.norm(centre[:2]) < 2e-3


def test_backprojection_of_noisy_plane_recovers_it_within_the_noise(empty_scene):
    spec = default_rig()[1]
    view, _ = render_view(empty_scene, spec, np.random.default_rng(1))
    pts = view.points_world()[view.valid]
    rays = pts - spec.world_M_sensor[:3, 3]
    rays /= row_norm(rays)[:, None]
    z_depth = view.depth[view.valid].astype(np.float64)
    # noise is sigma(z) along the ray: its height component is sigma * |ray_z|
    expected = spec.noise.sigma(z_depth) * np.abs(rays[:, 2])
    ratio = np.sqrt(np.mean(pts[:, 2] ** 2)) / np.sqrt(np.mean(expected**2))
    assert 0.95 < ratio < 1.05
    n = len(pts)
    assert abs(pts[:, 2].mean()) < 4 * np.sqrt(np.mean(expected**2)) / np.sqrt(n)
    # a least-squares plane through the points is the base plane
    c = pts.mean(axis=0)
    normal = np.linalg.svd(pts - c, full_matrices=False)[2][2]
    assert abs(abs(normal[2]) - 1) < 1e-5


def test_create_accepts_float64_and_marks_nan_as_no_return():
    d = _depth().astype(np.float64)
    d[0, 0] = np.nan
    v = RangeView.create(d, 500.0, 500.0, 2.0, 1.5, POSE, "s0", seq=3, stamp=1.5)
    assert v.depth.dtype == np.float32 and v.depth[0, 0] == 0 and not v.valid[0, 0]
    assert v.valid.sum() == d.size - 1 and v.seq == 3 and v.stamp == 1.5
    assert not v.depth.flags.writeable


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"depth": np.zeros((2, 3, 4), np.float32)}, "depth must be a 2-D image"),
        ({"depth": np.zeros((4, 5), np.float32)}, "depth is empty"),
        ({"depth": np.full((4, 5), np.nan, np.float32)}, "depth is empty"),
        ({"depth": _depth().astype(np.int32)}, "dtype"),
        ({"depth": -_depth()}, "negative"),
        ({"depth": np.full((4, 5), np.inf, np.float32)}, "infinite"),
        ({"world_M_sensor": np.full((4, 4), np.nan)}, "world_M_sensor contains non-finite"),
        ({"world_M_sensor": np.eye(3)}, "world_M_sensor must have shape (4, 4)"),
        ({"world_M_sensor": np.diag([2.0, 1, 1, 1])}, "not orthonormal"),
        ({"world_M_sensor": np.diag([-1.0, 1, 1, 1])}, "reflection"),
        ({"fx": 0.0}, "fx, fy must be positive"),
        ({"fy": -3.0}, "fx, fy must be positive"),
        ({"cx": float("nan")}, "cx must be finite"),
        ({"sensor_id": ""}, "sensor_id"),
        ({"seq": -1}, "seq"),
    ],
)
def test_create_rejects_bad_fields_naming_them(kwargs, field):
    args = {
        "depth": _depth(),
        "fx": 500.0,
        "fy": 500.0,
        "cx": 2.0,
        "cy": 1.5,
        "world_M_sensor": POSE,
        "sensor_id": "s0",
        "seq": 0,
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=field.replace("(", r"\(").replace(")", r"\)")):
        RangeView.create(**args)


def test_noise_model_rejects_bad_values():
    with pytest.raises(ValueError, match="noise.k"):
        NoiseModel(k=-1.0)
    with pytest.raises(ValueError, match="sigma0 > 0 or k > 0"):
        NoiseModel(sigma0=0.0, k=0.0)
    nm = NoiseModel(sigma0=0.001, k=0.002)
    assert np.allclose(nm.sigma(np.array([0.0, 1.0, 2.0])), [0.001, 0.003, 0.009])


def test_rotation_helpers_match_matrix_products():
    rng = np.random.default_rng(2)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = q, rng.standard_normal(3)
    p = rng.standard_normal((50, 3))
    assert np.allclose(rotate(q, p), p @ q.T)
    assert np.allclose(apply_rigid(m, p), p @ q.T + m[:3, 3])
    assert np.allclose(row_norm(p), np.linalg.norm(p, axis=1))


def test_rotate_keeps_the_shape_the_dtype_and_the_exact_sum_order_of_each_column():
    """Each output column is ``x r[i, 0] + y r[i, 1] + z r[i, 2]`` summed in that order (the bits the
    fusion and the search saw before it was written column by column), for any leading shape."""
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    for shape in [(3,), (0, 3), (7, 3), (4, 5, 3)]:
        for dt in (np.float64, np.float32):
            p = rng.standard_normal(shape).astype(dt)
            want = p[..., 0:1] * q[:, 0] + p[..., 1:2] * q[:, 1] + p[..., 2:3] * q[:, 2]
            got = rotate(q, p)
            assert got.shape == shape and got.dtype == np.float64
            assert np.array_equal(got, want)
    p32, q32 = rng.standard_normal((6, 3)).astype(np.float32), q.astype(np.float32)
    assert rotate(q32, p32).dtype == np.float32
    f = np.asfortranarray(rng.standard_normal((9, 3)))  # a non-contiguous input
    assert np.array_equal(rotate(q, f), f[:, 0:1] * q[:, 0] + f[:, 1:2] * q[:, 1] + f[:, 2:3] * q[:, 2])


def test_default_rig_is_three_sensors_120_degrees_apart_looking_at_the_centre():
    rig = default_rig(center=(0.1, -0.05, 0.0))
    assert [s.name for s in rig] == ["sensor0", "sensor1", "sensor2"]
    c = np.array([0.1, -0.05, 0.0])
    az = []
    for s in rig:
        assert (s.width, s.height) == (640, 480)
        m = s.world_M_sensor
        assert np.allclose(m[:3, :3].T @ m[:3, :3], np.eye(3)) and np.linalg.det(m[:3, :3]) > 0
        eye = m[:3, 3]
        axis = m[:3, 2]
        # the optical axis passes through the centre, from above
        assert np.linalg.norm(np.cross(axis, c - eye)) < 1e-9 and axis @ (c - eye) > 0 and eye[2] > 0.3
        assert m[2, 0] == pytest.approx(0.0, abs=1e-12)  # image rows horizontal
        az.append(np.degrees(np.arctan2(eye[1] - c[1], eye[0] - c[0])))
    a = np.sort(az)
    gaps = np.diff(np.r_[a, a[0] + 360])
    assert np.allclose(gaps, 120.0)


def test_label_image_names_the_object_each_pixel_sees():
    heap = make_heap(4, np.random.default_rng(6))
    spec = default_rig(noise=NoiseModel(sigma0=1e-9, k=0.0))[2]
    view, labels = render_view(heap, spec, np.random.default_rng(0))
    pts = view.points_world()
    assert set(np.unique(labels).tolist()) <= {0, 1, 2, 3, 4} and (labels == 0).any()
    for o in heap.objects:
        sel = labels == o.id
        if not sel.any():
            continue
        _, dist, _ = trimesh.proximity.closest_point(o.mesh, pts[sel])
        assert dist.max() < 1e-4
    assert np.abs(pts[labels == 0][:, 2]).max() < 2e-5
