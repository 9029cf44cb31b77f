"""Depth files and camera files: round trips to the same points, and errors that name the problem."""

from __future__ import annotations

import json
import struct
import zlib

import numpy as np
import pytest

from graspsearch import io
from graspsearch.rangeview import NoiseModel, RangeView


def _pose(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    m = np.eye(4)
    m[:3, :3] = q
    m[:3, 3] = rng.uniform(-1, 1, 3)
    return m


def _view(rng: np.random.Generator, h: int = 48, w: int = 64) -> RangeView:
    depth = rng.uniform(0.4, 1.6, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) < 0.1] = 0.0  # no return
    return RangeView.create(
        depth, 60.0, 61.0, 31.7, 23.2, _pose(rng), "left", seq=7, stamp=1.5, noise=NoiseModel(0.001, 0.002)
    )


def _camera_dict(**over) -> dict:
    d = {
        "width": 64,
        "height": 48,
        "fx": 60.0,
        "fy": 60.0,
        "cx": 31.5,
        "cy": 23.5,
        "depth_scale": 0.001,
        "world_M_sensor": np.eye(4).tolist(),
    }
    d.update(over)
    return d


@pytest.mark.parametrize("fmt", ["png", "npy"])
def test_view_round_trip_gives_the_same_points(tmp_path, fmt):
    rng = np.random.default_rng(1)
    view = _view(rng)
    dpath, cpath = io.write_view(view, tmp_path / f"d.{fmt}", tmp_path / "c.json")
    back = io.read_view(dpath, cpath)
    assert back.sensor_id == "left" and back.seq == 7 and back.stamp == 1.5
    assert back.noise == view.noise
    np.testing.assert_array_equal(back.world_M_sensor, view.world_M_sensor)
    assert (back.fx, back.fy, back.cx, back.cy) == (view.fx, view.fy, view.cx, view.cy)
    np.testing.assert_array_equal(back.valid, view.valid)
    p0, p1 = view.points_world(), back.points_world()
    ok = view.valid
    err = np.linalg.norm(p0[ok] - p1[ok], axis=1)
    if fmt == "npy":
        assert err.max() < 1e-6
    else:
        # half a millimetre of quantisation along the ray, stretched by the ray's length per unit z
        ray = np.linalg.norm(p0[ok] - view.origin, axis=1) / view.depth[ok]
        assert (err <= 0.0005 * ray + 1e-6).all()
        assert err.max() > 0  # it really went through millimetres


def test_png_of_adaptive_filters_reads_like_ours(tmp_path):
    import open3d as o3d

    a = np.random.default_rng(2).integers(0, 65535, (30, 41)).astype(np.uint16)
    o3d.io.write_image(str(tmp_path / "o.png"), o3d.geometry.Image(a))
    raw = io.png_header((tmp_path / "o.png").read_bytes())["raw"]
    assert np.frombuffer(raw, np.uint8).reshape(30, -1)[:, 0].any()  # filtered rows: the libpng path
    np.testing.assert_array_equal(io.read_png(tmp_path / "o.png"), a)
    io.write_png(tmp_path / "m.png", a)
    np.testing.assert_array_equal(np.asarray(o3d.io.read_image(str(tmp_path / "m.png"))), a)


def test_depth_scale_is_honoured(tmp_path):
    d = np.full((4, 5), 2.0, np.float32)
    io.write_depth(tmp_path / "d.png", d, depth_scale=0.0001)  # 0.1 mm units: 20000
    assert io.read_png(tmp_path / "d.png").max() == 20000
    np.testing.assert_allclose(io.read_depth(tmp_path / "d.png", depth_scale=0.0001), 2.0)
    with pytest.raises(ValueError, match="does not fit a 16-bit PNG"):
        io.write_depth(tmp_path / "e.png", np.full((4, 5), 7.0), depth_scale=0.0001)


def test_png_of_wrong_bit_depth_names_it(tmp_path):
    io.write_png(tmp_path / "rgb.png", np.zeros((48, 64, 3), np.uint8))
    io.write_png(tmp_path / "g8.png", np.ones((48, 64), np.uint8))
    (tmp_path / "c.json").write_text(json.dumps(_camera_dict()))
    with pytest.raises(ValueError, match=r"rgb\.png.*16-bit greyscale.*8-bit RGB"):
        io.read_view(tmp_path / "rgb.png", tmp_path / "c.json")
    with pytest.raises(ValueError, match=r"g8\.png.*16-bit greyscale.*8-bit greyscale"):
        io.read_view(tmp_path / "g8.png", tmp_path / "c.json")


def test_broken_png_files_name_the_problem(tmp_path):
    io.write_png(tmp_path / "ok.png", np.full((48, 64), 800, np.uint16))
    data = (tmp_path / "ok.png").read_bytes()
    (tmp_path / "trunc.png").write_bytes(data[: len(data) // 2])
    flipped = bytearray(data)
    flipped[40] ^= 0xFF  # inside the IDAT payload
    (tmp_path / "crc.png").write_bytes(bytes(flipped))
    (tmp_path / "text.png").write_bytes(b"not an image")
    for name, what in (("trunc", "truncated"), ("crc", "CRC mismatch"), ("text", "not a PNG")):
        with pytest.raises(ValueError, match=rf"{name}\.png.*{what}"):
            io.read_depth(tmp_path / f"{name}.png")
    # a well-formed chunk stream whose image data is too short for its header
    ihdr = struct.pack(">IIBBBBB", 64, 48, 16, 0, 0, 0, 0)
    short = io._PNG_SIGNATURE + io._chunk(b"IHDR", ihdr)
    short += io._chunk(b"IDAT", zlib.compress(b"\x00" * 100)) + io._chunk(b"IEND", b"")
    (tmp_path / "short.png").write_bytes(short)
    with pytest.raises(ValueError, match=r"short\.png.*100 bytes.*announces 6192"):
        io.read_depth(tmp_path / "short.png")
    with pytest.raises(ValueError, match="depth file not found"):
        io.read_depth(tmp_path / "missing.png")


@pytest.mark.parametrize("key", io.CAMERA_KEYS)
def test_camera_file_with_missing_key_names_it(tmp_path, key):
    d = _camera_dict()
    del d[key]
    (tmp_path / "c.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match=rf"c\.json: missing key {key} "):
        io.read_camera(tmp_path / "c.json")


@pytest.mark.parametrize(
    ("pose", "what"),
    [
        (np.diag([1.0, 1.0, 2.0, 1.0]), "not orthonormal"),
        (np.diag([1.0, -1.0, 1.0, 1.0]), "reflection"),
        (np.vstack([np.eye(4)[:3], [0.1, 0, 0, 1]]), "last row"),
        (np.eye(3), r"shape \(4, 4\)"),
    ],
)
def test_camera_pose_that_is_not_rigid_names_it(tmp_path, pose, what):
    (tmp_path / "c.json").write_text(json.dumps(_camera_dict(world_M_sensor=pose.tolist())))
    with pytest.raises(ValueError, match=rf"c\.json: world_M_sensor .*{what}"):
        io.read_camera(tmp_path / "c.json")


@pytest.mark.parametrize(
    ("over", "what"),
    [
        ({"fx": -1.0}, "fx must be > 0"),
        ({"fy": "600"}, "fy must be a number"),
        ({"width": 64.5}, "width must be a whole number"),
        ({"depth_scale": 1000}, "depth_scale is metres per unit.*0.001"),
        ({"noise": {"sigma0": -1, "k": 0}}, "noise.sigma0"),
        ({"sensor_id": ""}, "sensor_id must be a non-empty string"),
        ({"world_M_sensor": [[1, 0], "x"]}, "world_M_sensor must be a 4x4"),
    ],
)
def test_camera_bad_values_name_the_field(tmp_path, over, what):
    (tmp_path / "c.json").write_text(json.dumps(_camera_dict(**over)))
    with pytest.raises(ValueError, match=what):
        io.read_camera(tmp_path / "c.json")


def test_camera_file_not_json(tmp_path):
    (tmp_path / "c.json").write_text("{width: 3")
    with pytest.raises(ValueError, match=r"c\.json: camera file is not valid JSON"):
        io.read_camera(tmp_path / "c.json")


def test_size_mismatch_between_image_and_camera(tmp_path):
    io.write_depth(tmp_path / "d.png", np.full((40, 64), 0.8))
    (tmp_path / "c.json").write_text(json.dumps(_camera_dict()))
    with pytest.raises(ValueError, match=r"d\.png: image is 64x40 pixels but the camera file says width 64, "
                       r"height 48"):
        io.read_view(tmp_path / "d.png", tmp_path / "c.json")


def test_npy_variants(tmp_path):
    d = np.full((48, 64), 0.9, np.float32)
    d[0, 0] = np.nan
    np.save(tmp_path / "f.npy", d)
    got = io.read_depth(tmp_path / "f.npy")
    assert got.dtype == np.float32 and got[0, 0] == 0 and got[1, 1] == np.float32(0.9)
    np.save(tmp_path / "u.npy", np.full((48, 64), 900, np.uint16))
    np.testing.assert_allclose(io.read_depth(tmp_path / "u.npy"), 0.9, rtol=1e-6)
    np.save(tmp_path / "neg.npy", -d)
    with pytest.raises(ValueError, match=r"neg\.npy: depth contains negative"):
        io.read_depth(tmp_path / "neg.npy")
    np.save(tmp_path / "3d.npy", np.zeros((2, 3, 4), np.float32))
    with pytest.raises(ValueError, match=r"3d\.npy: depth array must be 2-D"):
        io.read_depth(tmp_path / "3d.npy")
    (tmp_path / "bad.npy").write_bytes(b"garbage")
    with pytest.raises(ValueError, match=r"bad\.npy: not a readable \.npy"):
        io.read_depth(tmp_path / "bad.npy")
    with pytest.raises(ValueError, match="unknown depth file type '.tif'"):
        (tmp_path / "x.tif").write_bytes(b"")
        io.read_depth(tmp_path / "x.tif")


def test_record_view_names_files_by_sensor_and_seq(tmp_path):
    view = _view(np.random.default_rng(3))
    d, c = io.record_view(view, tmp_path / "rec")
    assert d.name == "left_000007.png" and c.name == "left_000007.json"
    assert io.read_view(d, c).seq == 7
