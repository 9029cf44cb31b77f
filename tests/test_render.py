"""The renderer: gripper outlines where the gripper projects, the target in its colour, the PNG reads back."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from graspsearch import io
from graspsearch.gripper import Gripper
from graspsearch.render import RenderParams, _project, label_colours, look_at, render_plan

RED = np.array([215, 25, 40])


def _scene():
    b = trimesh.creation.box((0.05, 0.03, 0.04))
    b.apply_translation([0, 0, 0.02])
    b = b.subdivide().subdivide()
    s = trimesh.creation.icosphere(3, 0.02)
    s.apply_translation([0.08, 0.0, 0.02])
    m = trimesh.util.concatenate([b, s])
    labels = np.r_[np.full(len(b.vertices), 1), np.full(len(s.vertices), 2)]
    return (np.asarray(m.vertices), np.asarray(m.faces)), labels


def _grasp():
    pose = np.eye(4)
    z, y = np.array([0, 0, -1.0]), np.array([0, 1.0, 0])
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = np.cross(y, z), y, z, [0, 0, 0.03]
    contacts = np.array([[0, -0.015, 0.03], [0, 0.015, 0.03]])
    return SimpleNamespace(pose=pose, width=0.04, contacts=contacts, object_id=1)


def test_outline_pixels_lie_where_the_gripper_projects(tmp_path):
    mesh, labels = _scene()
    g, grip = _grasp(), Gripper()
    prm = RenderParams(width=320, height=240, legend=False)
    img = render_plan(mesh, labels, [g], grip, tmp_path / "a.png", params=prm)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(io.read_png(tmp_path / "a.png"), img)
    red = np.all(np.abs(img.astype(int) - RED) <= 2, axis=2)
    assert red.sum() > 200
    # recompute the camera the renderer framed and project the gripper's corners
    corners = grip.box_corners(g.pose, g.width).reshape(-1, 3)
    pts = np.concatenate([mesh[0], corners])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    k, world_M_camera = look_at((lo + hi) / 2, 0.5 * np.linalg.norm(hi - lo), prm)
    uv, _ = _project(corners, k, np.linalg.inv(world_M_camera))
    ys, xs = np.nonzero(red)
    pad = prm.line_px + 1
    assert xs.min() >= uv[:, 0].min() - pad and xs.max() <= uv[:, 0].max() + pad
    assert ys.min() >= uv[:, 1].min() - pad and ys.max() <= uv[:, 1].max() + pad


def test_target_keeps_its_colour_and_others_are_muted():
    mesh, labels = _scene()
    prm = RenderParams(width=320, height=240)
    img = render_plan(mesh, labels, [], None, target=1, params=prm).astype(float)
    unmuted = render_plan(mesh, labels, [], None, target=1, params=replace(prm, muted=0.0)).astype(float)

    def saturation(a):
        return a.max(axis=2) - a.min(axis=2)

    c1, c2 = label_colours(np.array([1, 2]))
    # pixels of hue close to label 1's colour exist, and the muted sphere is greyer than unmuted
    hue1 = c1 / c1.max()
    close = np.linalg.norm(img / np.maximum(img.max(axis=2, keepdims=True), 1) - hue1, axis=2) < 0.05
    assert close.sum() > 100
    assert (img[..., 0] < 30).sum() > 20  # the target's dark outline
    assert saturation(img).sum() < saturation(unmuted).sum()
    assert np.array_equal(img[close], unmuted[close])  # the target itself is not muted
    assert not np.all(np.abs(img.astype(int) - RED) <= 2, axis=2).any()  # no grasp, no outline


def test_bad_parameters_name_the_field():
    with pytest.raises(ValueError, match="render.width"):
        RenderParams(width=3)
    with pytest.raises(ValueError, match="render.fov_deg"):
        RenderParams(fov_deg=0.0)
    mesh, labels = _scene()
    with pytest.raises(ValueError, match="labels must have one entry per vertex"):
        render_plan(mesh, labels[:-1], [], None)
    with pytest.raises(ValueError, match="a gripper is needed"):
        render_plan(mesh, labels, [_grasp()], None)


def test_legend_prints_each_grasp_in_its_colour():
    mesh, labels = _scene()
    g = _grasp()
    g.quality = 0.987
    img = render_plan(mesh, labels, [g], Gripper(), params=RenderParams(width=320, height=240))
    swatch = img[4:14, 4:8]  # scale 2: the first line's swatch
    assert np.all(np.abs(swatch.astype(int) - RED) <= 2)
    text = img[4:14, 10:90]
    assert (text.max(axis=2) < 40).sum() > 40  # dark glyph pixels next to it


def test_a_part_without_labels_is_drawn_in_full_colour():
    mesh, _ = _scene()
    g = _grasp()
    g.object_id = 0  # what plan_mesh answers for a part
    prm = RenderParams(width=160, height=120, legend=False)
    img = render_plan(mesh, None, [g], Gripper(), params=prm).astype(float)
    ref = render_plan(mesh, None, [g], Gripper(), params=replace(prm, muted=0.0)).astype(float)
    np.testing.assert_array_equal(img, ref)  # nothing muted
    c1 = label_colours(np.array([1]))[0]
    hue = img / np.maximum(img.max(axis=2, keepdims=True), 1)
    assert (np.linalg.norm(hue - c1 / c1.max(), axis=2) < 0.05).sum() > 100
