"""The renderer: gripper outlines where the gripper projects, the target in its colour, the PNG reads back."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from graspsearch import io
from graspsearch.gripper import Gripper
from graspsearch.render import (
    AXIS_COLOURS,
    GLTF_M_WORLD,
    RenderParams,
    _gizmo_geometry,
    _project,
    label_colours,
    look_at,
    read_glb,
    render_arrays,
    render_plan,
    scale_bar_length,
    write_glb,
)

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


def _camera(mesh, grasps, grip, prm):
    """The camera the renderer frames (every object and the grippers), recomputed."""
    corners = [grip.box_corners(g.pose, g.width).reshape(-1, 3) for g in grasps]
    pts = np.concatenate([mesh[0], *corners])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (lo + hi) / 2
    k, world_M_camera = look_at(centre, 0.5 * np.linalg.norm(hi - lo), prm)
    return k, np.linalg.inv(world_M_camera), centre


def test_axes_are_drawn_bottom_left_along_the_projected_world_axes():
    mesh, labels = _scene()
    prm = RenderParams(width=320, height=240, legend=False, scale_bar=False)
    img = render_plan(mesh, labels, [], None, params=prm).astype(int)
    bare = render_plan(mesh, labels, [], None, params=replace(prm, axes=False)).astype(int)
    _, camera_M_world, _ = _camera(mesh, [], Gripper(), prm)
    centre, dirs, length = _gizmo_geometry(img.shape, camera_M_world)
    for a in range(3):
        ys, xs = np.nonzero(np.all(img == AXIS_COLOURS[a], axis=2))
        assert len(xs) > length, f"axis {'xyz'[a]} is not drawn"
        assert not np.all(bare == AXIS_COLOURS[a], axis=2).any()  # the colour is the axis's alone
        rel = np.column_stack([xs, ys]) - centre
        d = dirs[a] / np.linalg.norm(dirs[a])
        along, across = rel @ d, np.abs(rel @ np.array([-d[1], d[0]]))
        # every pixel of the colour lies on the axis (its line, or the letter at its tip) ...
        assert across.max() <= 8 and along.min() >= -3
        # ... which reaches as far as the world axis projects
        assert along.max() >= 0.95 * length * np.linalg.norm(dirs[a])
    # the camera looks down on the heap from above: world z points up the picture
    assert dirs[2][1] < -0.5
    assert np.nonzero(np.all(img == AXIS_COLOURS[2], axis=2))[0].mean() < centre[1]


def test_scale_bar_is_as_long_as_its_length_at_the_framed_depth():
    assert scale_bar_length(1000.0, 192.0) == pytest.approx(0.1)
    assert scale_bar_length(1000.0, 250.0) == pytest.approx(0.2)
    assert scale_bar_length(100.0, 60.0) == pytest.approx(0.5)
    assert scale_bar_length(3000.0, 20.0) == pytest.approx(0.005)
    mesh, labels = _scene()
    prm = RenderParams(width=320, height=240, legend=False, axes=False)
    img = render_plan(mesh, labels, [], None, params=prm)
    bare = render_plan(mesh, labels, [], None, params=replace(prm, scale_bar=False))
    k, camera_M_world, centre = _camera(mesh, [], Gripper(), prm)
    depth = (camera_M_world[:3, :3] @ centre + camera_M_world[:3, 3])[2]
    ppm = k[0, 0] / depth
    metres = scale_bar_length(ppm, 0.2 * prm.width)
    changed = np.any(img != bare, axis=2)
    ys, xs = np.nonzero(changed)
    assert xs.min() > prm.width / 2 and ys.min() > prm.height / 2  # bottom right only
    bar_row = np.all(img[ys.max()] == (30, 30, 30), axis=1)
    assert abs(int(bar_row.sum()) - (round(metres * ppm) + 1)) <= 1


def test_glb_holds_the_scene_the_grippers_and_the_axes(tmp_path):
    import trimesh

    mesh, labels = _scene()
    grip = Gripper()
    g0, g1 = _grasp(), _grasp()
    g1.pose = g1.pose.copy()
    g1.pose[:3, 3] = [0.08, 0.0, 0.03]
    g1.width, g1.contacts = 0.03, g1.contacts + [0.08, 0, 0]
    path = write_glb(tmp_path / "plan.glb", mesh, labels, [g0, g1], grip, axes_length=0.05)
    loaded = trimesh.load(str(path), force="scene")
    graph = loaded.graph
    named = {n for n in graph.nodes if n.startswith(("scene/", "grasp_", "axes/"))}
    per_grasp = {"finger_1", "finger_2", "palm", "contact_1", "contact_2"}
    assert named == (
        {"scene/segment_1", "scene/segment_2", "grasp_0", "grasp_1", "axes/x", "axes/y", "axes/z"}
        | {f"grasp_{r}/{b}" for r in (0, 1) for b in per_grasp}
    )
    assert len(graph.nodes_geometry) == 2 + 2 * 5 + 3
    np.testing.assert_allclose(graph.get("world_z_up")[0], GLTF_M_WORLD, atol=1e-12)  # y up for viewers

    def world_M(node):
        return graph.get(frame_to=node, frame_from="world_z_up")[0]

    for r, g in enumerate((g0, g1)):
        np.testing.assert_allclose(world_M(f"grasp_{r}"), g.pose, atol=1e-6)
        sizes, centres = grip.boxes(g.width)
        for b, (size, c) in enumerate(zip(sizes, centres, strict=True)):
            node = f"grasp_{r}/{('finger_1', 'finger_2', 'palm')[b]}"
            m = world_M(node)
            np.testing.assert_allclose(m[:3, 3], g.pose[:3, :3] @ c + g.pose[:3, 3], atol=1e-6)
            geom = loaded.geometry[graph[node][1]]
            np.testing.assert_allclose(geom.extents, size, atol=1e-6)
        for i in (0, 1):
            np.testing.assert_allclose(world_M(f"grasp_{r}/contact_{i + 1}")[:3, 3], g.contacts[i], atol=1e-6)
    for a, axis in enumerate("xyz"):
        centre = np.zeros(3)
        centre[a] = 0.025
        np.testing.assert_allclose(world_M(f"axes/{axis}")[:3, 3], centre, atol=1e-9)
        geom = loaded.geometry[graph[f"axes/{axis}"][1]]
        assert geom.extents[a] == pytest.approx(0.05) and tuple(geom.visual.vertex_colors[0][:3]) == tuple(
            AXIS_COLOURS[a]
        )
    for label in (1, 2):
        geom = loaded.geometry[graph[f"scene/segment_{label}"][1]]
        want = np.round(label_colours(np.array([label]))[0] * 255)
        np.testing.assert_array_equal(
            geom.visual.vertex_colors[:, :3], np.tile(want, (len(geom.vertices), 1))
        )
        np.testing.assert_allclose(
            np.sort(np.asarray(geom.vertices), axis=0), np.sort(mesh[0][labels == label], axis=0), atol=1e-7
        )

    # read back and drawn headless: the same picture as the plan itself
    back = read_glb(path, grip)
    np.testing.assert_allclose(back.poses, [g0.pose, g1.pose], atol=1e-6)
    np.testing.assert_allclose(back.widths, [g0.width, g1.width], atol=1e-6)
    prm = RenderParams(width=320, height=240, legend=False)
    want = render_plan(mesh, labels, [g0, g1], grip, params=prm, target=1)
    got = render_arrays(back.vertices, back.faces, back.labels, back.poses, back.widths, grip, target=1,
                        contacts=np.stack([g0.contacts, g1.contacts]), params=prm)  # fmt: skip
    differ = np.any(np.abs(got.astype(int) - want.astype(int)) > 2, axis=2)
    assert differ.mean() < 0.002
    assert np.all(np.abs(got.astype(int) - RED) <= 2, axis=2).sum() > 100  # the best grasp, drawn


def test_glb_refuses_bad_input(tmp_path):
    mesh, labels = _scene()
    with pytest.raises(ValueError, match="labels must have one entry per vertex"):
        write_glb(tmp_path / "a.glb", mesh, labels[:-1], [], None)
    with pytest.raises(ValueError, match="a gripper is needed"):
        write_glb(tmp_path / "a.glb", mesh, labels, [_grasp()], None)
    with pytest.raises(ValueError, match="axes_length"):
        write_glb(tmp_path / "a.glb", mesh, labels, [], None, axes_length=0.0)


def test_grasp_and_render_commands_write_the_same_glb(tmp_path, capsys):
    import json

    import trimesh

    from graspsearch.cli import main

    part = trimesh.creation.box((0.04, 0.05, 0.06))
    stl = tmp_path / "box.stl"
    part.export(stl)
    g1, plan, g2 = tmp_path / "a.glb", tmp_path / "plan.json", tmp_path / "b.glb"
    assert (
        main(["grasp", str(stl), "--units", "m", "--no-arm", "--json", "--glb", str(g1), "--out", str(plan)])
        == 0
    )
    grasps = json.loads(capsys.readouterr().out)["grasps"]
    assert main(["render", str(plan), "--glb", str(g2)]) == 0
    assert f"wrote {g2}: {len(grasps)} grasps" in capsys.readouterr().out
    assert main(["render", str(plan)]) == 2
    assert "give --png FILE, --glb FILE or both" in capsys.readouterr().err
    grip = Gripper()
    a, b = read_glb(g1, grip), read_glb(g2, grip)
    assert len(a.poses) == len(grasps) >= 1
    np.testing.assert_allclose(a.poses, [g["pose"] for g in grasps], atol=1e-6)
    np.testing.assert_allclose(a.widths, [g["width"] for g in grasps], atol=1e-6)
    np.testing.assert_allclose(b.poses, a.poses, atol=1e-9)
    np.testing.assert_allclose(b.vertices, a.vertices, atol=1e-9)
    assert set(a.nodes) == set(b.nodes) and "scene/segment_1" in a.nodes and "axes/z" in a.nodes
    # the part rests on z = 0: its surface spans the box's height above the plane
    assert a.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-6)
    assert a.vertices[:, 2].max() == pytest.approx(0.06, abs=1e-4)


def test_plan_files_writes_the_scene_it_planned_on_as_glb(heap_views, tmp_path, capsys):
    import json

    from client.planfile import load_plan
    from graspsearch.cli import main

    glb = tmp_path / "scene.glb"
    argv = ["plan-files", "--json", "--no-arm", "--glb", str(glb), "--out", str(tmp_path / "plan.msgpack")]
    for view in heap_views[1][1]:
        d, c = io.record_view(view, tmp_path, fmt="npy")
        argv += ["--depth", str(d), "--camera", str(c)]
    code = main(argv)
    out = json.loads(capsys.readouterr().out)
    assert code == (0 if out["status"] == "ok" else 1)
    back = read_glb(glb, Gripper())
    # every face of the merged scene once, on the same vertices, each labelled by its first vertex
    mesh = load_plan(tmp_path / "plan.msgpack").scene_mesh
    v, f, lab = (np.asarray(a) for a in (mesh.vertices, mesh.faces, mesh.labels))
    assert len(back.faces) == len(f) and len(v) == out["vertices"]
    np.testing.assert_allclose(
        np.unique(back.vertices, axis=0), np.unique(v[np.unique(f)], axis=0), atol=1e-6
    )
    for label in np.unique(lab[f[:, 0]]):
        assert np.sum(back.labels[back.faces[:, 0]] == label) == np.sum(lab[f[:, 0]] == label)
    np.testing.assert_allclose(
        back.poses, np.array([g["pose"] for g in out["grasps"]]).reshape(-1, 4, 4), atol=1e-6
    )
    # one node per object the segmentation found (the base plane apart)
    assert {f"scene/segment_{o['id']}" for o in out["objects"]} <= set(back.nodes)
    assert "scene/base" in back.nodes
