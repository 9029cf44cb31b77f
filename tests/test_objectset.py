"""The benchmark's object set: convex closed pieces, the sizes each kind promises, resting poses, the shared
set split into the bodies its manifest counts."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspsearch.bench.objectset import (
    KINDS,
    Part,
    builtin_parts,
    default_objects_dir,
    load_parts,
    load_shared_parts,
    rest_stable,
    shared_manifest,
)
from graspsearch.gripper import load_gripper

MM = 1e-3


@pytest.fixture(scope="module")
def parts() -> dict[str, Part]:
    return {p.name: p for p in builtin_parts()}


@pytest.fixture(scope="module")
def rested(parts) -> dict[str, trimesh.Trimesh]:
    """Each builtin part's mesh in its most stable resting pose (rng seed 0)."""
    out = {}
    for name, p in parts.items():
        m = p.mesh
        m.apply_transform(rest_stable(m, np.random.default_rng(0)))
        out[name] = m
    return out


def _by_kind(parts, kind):
    return [p for p in parts.values() if p.kind == kind]


def test_builtin_set_names_kinds_and_count(parts):
    assert 24 <= len(parts) <= 28
    assert len({p.name for p in builtin_parts()}) == len(builtin_parts())  # names unique
    for kind in KINDS:
        n = len(_by_kind(parts, kind))
        assert (n == 0) if kind in ("blob", "mesh") else (2 <= n <= 4), (kind, n)


def test_builtin_set_is_deterministic(parts):
    again = {p.name: p for p in builtin_parts()}
    for name, p in parts.items():
        assert np.array_equal(p.mesh.vertices, again[name].mesh.vertices), name


def test_every_piece_is_convex_closed_and_the_mesh_is_their_concatenation(parts):
    for p in parts.values():
        for i, piece in enumerate(p.pieces):
            assert piece.is_watertight, (p.name, i)
            assert piece.is_convex, (p.name, i)
            assert piece.volume > 0, (p.name, i)
        m = p.mesh
        assert len(m.faces) == sum(len(x.faces) for x in p.pieces)
        assert len(m.split(only_watertight=False)) == len(p.pieces), p.name
        assert m is not p.mesh  # a fresh mesh each time: callers may transform it


def test_plates_are_5_to_15_mm_thick_lying_flat(parts, rested):
    plates = _by_kind(parts, "plate")
    thick = sorted(round(float(rested[p.name].extents[2]) / MM, 6) for p in plates)
    assert thick == [5.0, 8.0, 10.0, 15.0]
    for p in plates:
        e = rested[p.name].extents
        # lying flat: the thin axis is vertical, both sides 40-70 mm
        assert e[2] == pytest.approx(min(e), abs=1e-9)
        assert np.all((e[:2] >= 40 * MM - 1e-9) & (e[:2] <= 70 * MM + 1e-9)), (p.name, e)


def test_rods_are_long_and_rest_lying_down(parts, rested):
    for p in _by_kind(parts, "rod"):
        e = np.sort(rested[p.name].extents)
        assert 120 * MM - 1e-9 <= e[2] <= 160 * MM + 1e-9, p.name
        assert 9.5 * MM <= e[0] and e[1] <= 25 * MM, p.name  # a 24-gon: flat-to-flat 0.991 of the diameter
        assert rested[p.name].extents[2] < 26 * MM, p.name  # its length lies on the table


def test_letters_and_crosses_sizes(parts):
    for kind in ("L", "T", "cross"):
        for p in _by_kind(parts, kind):
            e = p.mesh.extents
            assert 40 * MM - 1e-9 <= e[:2].max() <= 80 * MM + 1e-9, p.name
            assert 15 * MM - 1e-9 <= e[2] <= 30 * MM + 1e-9, p.name
            assert len(p.pieces) == 2, p.name


def test_mugs_tori_bowls_sizes(parts):
    for p in _by_kind(parts, "mug"):
        e = p.mesh.extents
        assert 70 * MM - 1e-9 <= e[2] <= 90 * MM + 1e-9, p.name  # tall
        assert 70 * MM <= e[0] <= 83 * MM, p.name  # across, over the handle
    assert _by_kind(parts, "mug")[1].name == "mug-80"
    assert parts["mug-80"].mesh.extents[0] == pytest.approx(75 * MM, abs=2 * MM)
    for p in _by_kind(parts, "torus"):
        assert len(p.pieces) == 16, p.name
        e = p.mesh.extents
        assert e[0] == pytest.approx(e[1], abs=1e-9) and 45 * MM <= e[0] <= 75 * MM, p.name
    for p in _by_kind(parts, "bowl"):
        m = p.mesh
        h = m.extents[2]
        # cast a horizontal ray at mid-height from outside towards the axis: it crosses the wall twice
        ray = trimesh.ray.ray_triangle.RayMeshIntersector(m)
        locs, _, _ = ray.intersects_location([[1.0, 0.0, 0.5 * h]], [[-1.0, 0.0, 0.0]], multiple_hits=True)
        xs = np.sort(locs[locs[:, 0] > 0, 0])
        assert len(xs) >= 2, p.name
        horizontal = xs[-1] - xs[0]  # outer then inner face of the +x wall
        v = m.vertices
        top_r = 0.5 * m.extents[0]
        bottom_r = float(np.linalg.norm(v[v[:, 2] < 1e-9, :2], axis=1).max())  # the wall's foot, outside
        cos_slant = h / np.hypot(h, top_r - bottom_r)  # the wall's thickness across it / horizontally
        assert 2.9 * MM <= horizontal * cos_slant <= 4.1 * MM, (p.name, horizontal)


def test_multibody_parts_have_overlapping_bodies(parts):
    for p in _by_kind(parts, "multibody"):
        assert 3 <= len(p.pieces) <= 4
        # overlapping: every piece has part of its volume inside another piece
        for i, piece in enumerate(p.pieces):
            pts = trimesh.sample.volume_mesh(piece, 600)
            others = [o for j, o in enumerate(p.pieces) if j != i]
            assert any(o.contains(pts).any() for o in others), (p.name, i)


def _min_horizontal_width(mesh: trimesh.Trimesh) -> float:
    """The narrowest width of the mesh's footprint over 360 horizontal directions, metres."""
    a = np.linspace(0.0, np.pi, 360, endpoint=False)
    d = np.column_stack([np.cos(a), np.sin(a)])  # (360, 2)
    proj = mesh.convex_hull.vertices[:, :2] @ d.T  # (n, 360)
    return float((proj.max(axis=0) - proj.min(axis=0)).min())


def test_the_hand_closes_across_most_parts_as_they_rest(rested):
    reach = load_gripper(None).max_contact_distance
    too_wide = {name for name, m in rested.items() if _min_horizontal_width(m) > reach}
    # only the two large bowls are wider than the hand (as they rest, upside down, nothing else is held)
    assert too_wide == {"bowl-100", "bowl-120"}


def test_the_mug_handle_leaves_a_hole(parts):
    for p in _by_kind(parts, "mug"):
        m = p.mesh
        ray = trimesh.ray.ray_triangle.RayMeshIntersector(m)
        body_r = -m.bounds[0, 0]  # the -x side has no handle
        handle_out = m.bounds[1, 0]
        reach = handle_out - body_r
        z = 0.5 * m.extents[2]

        def hits(x, z=z, ray=ray):
            return bool(ray.intersects_any([[x, -1.0, z]], [[0.0, 1.0, 0.0]])[0])

        assert not hits(body_r + 0.25 * reach), p.name  # through the opening of the handle: a hole
        assert hits(handle_out - 0.2 * reach), p.name  # through the handle's bar
        assert hits(0.0), p.name  # through the body
        assert not hits(handle_out + 1 * MM), p.name


def test_rest_stable_lowest_point_on_the_table_centred_and_rigid(parts, rested):
    for name, m in rested.items():
        assert m.bounds[0, 2] == pytest.approx(0.0, abs=1e-12), name
        assert np.allclose(m.centroid[:2], 0.0, atol=1e-12), name
    pose = rest_stable(parts["mug-80"].mesh, np.random.default_rng(0))
    assert pose.shape == (4, 4) and pose.dtype == np.float64
    assert np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)
    assert np.array_equal(pose[3], [0.0, 0.0, 0.0, 1.0])


def test_rest_stable_picks_a_most_probable_face_and_rejects_bad_input():
    # a brick 60 x 40 x 10 mm tipped on its end lies down on a broad face
    brick = trimesh.creation.box(extents=[0.010, 0.040, 0.060])
    m = brick.copy()
    m.apply_transform(rest_stable(brick, np.random.default_rng(3)))
    assert m.extents[2] == pytest.approx(0.010, abs=1e-12)
    # a cube: six faces equally probable, each seed gives a face down, all poses rigid and on the table
    cube = trimesh.creation.box(extents=[0.04, 0.04, 0.04])
    normals = set()
    for s in range(12):
        pose = rest_stable(cube, np.random.default_rng(s))
        down = pose[:3, :3].T @ np.array([0.0, 0.0, -1.0])  # the part-frame direction facing the table
        assert np.isclose(np.abs(down).max(), 1.0)
        normals.add(tuple(np.round(down).astype(int)))
    assert len(normals) >= 3  # the rng chooses among the equal faces
    with pytest.raises(ValueError, match="rng"):
        rest_stable(cube, 0)
    with pytest.raises(ValueError, match="mesh"):
        rest_stable(np.zeros((3, 3)), np.random.default_rng(0))


def test_part_validation():
    box = trimesh.creation.box(extents=[0.01, 0.01, 0.01])
    with pytest.raises(ValueError, match="kind"):
        Part("x", "sphere", (box,))
    with pytest.raises(ValueError, match="pieces"):
        Part("x", "plate", ())
    with pytest.raises(ValueError, match="name"):
        Part("", "plate", (box,))


def test_load_shared_parts_bad_directory(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        load_shared_parts(tmp_path / "missing")
    with pytest.raises(ValueError, match="no blob"):
        load_shared_parts(tmp_path)


SHARED = default_objects_dir()


@pytest.mark.skipif(SHARED is None, reason="the shared object set ../shared/objects is not beside the repo")
def test_load_shared_parts_matches_the_manifest():
    parts = load_shared_parts(SHARED)
    manifest = shared_manifest(SHARED)
    assert len(parts) == 100 == len(manifest)
    assert [p.name for p in parts] == sorted(manifest)
    for p in parts:
        assert p.kind == "blob"
        assert len(p.pieces) == manifest[p.name]["components"], p.name
        assert np.allclose(np.sort(p.mesh.extents) / MM, np.sort(manifest[p.name]["extents_mm"]), atol=0.06)
        assert all(x.is_watertight and x.is_convex for x in p.pieces), p.name


def _two_boxes_stl(path) -> None:
    """Two separate boxes (convex bodies) as one STL: a triangle soup, every triangle with corners of its
    own, in millimetres."""
    a = trimesh.creation.box(extents=(20, 30, 10))
    b = trimesh.creation.box(extents=(10, 10, 40))
    b.apply_translation((40, 0, 0))
    trimesh.util.concatenate([a, b]).export(path)


def _bowl_mm() -> trimesh.Trimesh:
    outer = trimesh.creation.cylinder(radius=50, height=40, sections=48)
    inner = trimesh.creation.cylinder(radius=44, height=40, sections=48)
    inner.apply_translation([0, 0, 6])
    return outer.difference(inner)


def test_load_parts_reads_any_mesh_file_in_its_unit_and_cuts_bodies_that_are_not_convex(tmp_path):
    _two_boxes_stl(tmp_path / "boxes.stl")
    bowl = _bowl_mm()
    bowl.export(tmp_path / "bowl.ply")
    (tmp_path / "notes.txt").write_text("not a mesh")  # other files are not parts
    parts = load_parts(tmp_path, units="mm")
    assert [p.name for p in parts] == ["bowl", "boxes"]
    cut, boxes = parts
    # the STL's triangles are joined at their corners again: two convex bodies, the pieces as they are
    # (an OBJ that stores each triangle's corners apart, as texture seams make it, the same)
    assert boxes.kind == "mesh" and boxes.surface is None and len(boxes.pieces) == 2
    sizes = sorted(tuple(np.round(np.sort(p.extents) / MM, 6)) for p in boxes.pieces)
    assert sizes == [(10, 10, 40), (10, 20, 30)]
    box = trimesh.creation.box(extents=(20, 30, 40))
    soup = trimesh.Trimesh(
        box.triangles.reshape(-1, 3), np.arange(3 * len(box.faces)).reshape(-1, 3), process=False
    )
    other = tmp_path / "other"
    other.mkdir()
    soup.export(other / "seams.obj")
    (seams,) = load_parts(other, units="mm")
    assert len(seams.pieces) == 1 and seams.pieces[0].is_convex and seams.surface is None
    # the bowl is one body and not convex: convex pieces for the engine, the bowl itself as its surface
    assert cut.kind == "mesh" and len(cut.pieces) >= 8 and all(p.is_convex for p in cut.pieces)
    assert cut.surface is not None and len(cut.surface.faces) == len(bowl.faces)
    assert np.allclose(cut.mesh.vertices, bowl.vertices * MM)  # the part's mesh is its true surface
    assert np.allclose(cut.mesh.extents, (0.1, 0.1, 0.04))
    # uncut (for what needs no engine): the bodies are the pieces, and the same surface
    whole = load_parts(tmp_path, units="mm", cut=False)[0]
    assert len(whole.pieces) == 1 and whole.surface is None
    assert np.allclose(whole.mesh.vertices, cut.mesh.vertices)


def test_a_part_whose_cut_was_stopped_is_named_in_the_warning(tmp_path, monkeypatch):
    import graspsearch.settle as settle

    monkeypatch.setattr(settle, "_cut_in_time", lambda *args: None)  # CoACD out of time
    _bowl_mm().export(tmp_path / "bowl.ply")
    with pytest.warns(UserWarning, match=r"bowl\.ply: convex_pieces: the decomposition .* was stopped"):
        (part,) = load_parts(tmp_path, units="mm")
    assert len(part.pieces) == 1 and part.pieces[0].is_convex  # its hull
    assert part.surface is not None  # the bowl itself is still what the heap shows and judges


def test_load_parts_reads_a_directory_of_mixed_units_with_units_auto(tmp_path):
    box = trimesh.creation.box(extents=(0.04, 0.03, 0.02))
    box.export(tmp_path / "metres.obj")  # no unit said, 0.04 across: metres
    mm = box.copy().apply_scale(1000.0)
    mm.export(tmp_path / "millimetres.stl")  # no unit said, 40 across: millimetres
    declared = mm.copy()
    declared.units = "mm"
    declared.export(tmp_path / "declared.glb")  # glTF says its unit
    parts = load_parts(tmp_path, units="auto")
    assert [p.name for p in parts] == ["declared", "metres", "millimetres"]
    for p in parts:
        assert np.allclose(np.sort(p.mesh.extents), (0.02, 0.03, 0.04)), p.name
    with pytest.raises(ValueError, match=r"declared\.glb: 40 m across.*--units m\|cm\|mm\|in\|auto"):
        load_parts(tmp_path)  # every file in metres, as the default says, whatever a file declares
    mm.export(tmp_path / "wrong.glb")  # millimetre numbers in a glTF, whose unit is the metre
    with pytest.raises(ValueError, match=r"wrong\.glb: 40 m across \(read in m: the file's unit metadata"):
        load_parts(tmp_path, units="auto")


def test_load_parts_reads_a_tree_of_mesh_files_named_by_their_paths(tmp_path):
    # a scanned-object set stores each object in a folder of its own, all with the same file name
    for name, size in (("mug", 20), ("can", 30)):
        (tmp_path / name / "meshes").mkdir(parents=True)
        trimesh.creation.box(extents=(size, 10, 10)).export(tmp_path / name / "meshes" / "model.obj")
    trimesh.creation.box(extents=(40, 10, 10)).export(tmp_path / "top.stl")
    (tmp_path / ".cache").mkdir()  # hidden folders are not searched
    trimesh.creation.box(extents=(50, 10, 10)).export(tmp_path / ".cache" / "old.obj")
    wrapped = []
    parts = load_parts(tmp_path, units="mm", progress=lambda files: wrapped.append(len(files)) or files)
    assert wrapped == [3]  # one progress over the three files
    assert [p.name for p in parts] == ["can/meshes/model", "mug/meshes/model", "top"]
    assert [round(float(p.mesh.extents[0]) / MM) for p in parts] == [30, 20, 40]
    assert all(p.kind == "mesh" and len(p.pieces) == 1 for p in parts)
    # a stem repeated in different folders is two parts; a path repeated with another suffix is refused
    trimesh.creation.box(extents=(20, 10, 10)).export(tmp_path / "mug" / "meshes" / "model.ply")
    with pytest.raises(ValueError, match="two files each for the parts mug/meshes/model"):
        load_parts(tmp_path, units="mm")


@pytest.mark.skipif(SHARED is None, reason="the shared object set ../shared/objects is not beside the repo")
def test_load_parts_loads_a_shared_part_exactly_as_load_shared_parts(tmp_path):
    import shutil

    for name in ("blob500.obj", "blob995.obj"):
        shutil.copy(SHARED / name, tmp_path / name)
    got = load_parts(tmp_path)
    want = [p for p in load_shared_parts(SHARED) if p.name in ("blob500", "blob995")]
    assert [p.name for p in got] == [p.name for p in want] == ["blob500", "blob995"]
    for g, w in zip(got, want, strict=True):
        assert g.kind == w.kind == "blob" and g.surface is None
        assert len(g.pieces) == len(w.pieces)
        for a, b in zip(g.pieces, w.pieces, strict=True):
            assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)


def test_load_parts_names_what_is_wrong(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        load_parts(tmp_path / "missing")
    with pytest.raises(ValueError, match="no mesh files"):
        load_parts(tmp_path)
    _two_boxes_stl(tmp_path / "a.stl")
    with pytest.raises(ValueError, match="units must be one of"):
        load_parts(tmp_path, units="furlong")
    with pytest.raises(ValueError, match=r"a\.stl: 55 m across.*--units"):  # millimetres read as metres
        load_parts(tmp_path)
    trimesh.creation.box(extents=(0.01, 0.01, 0.01)).export(tmp_path / "a.obj")
    with pytest.raises(ValueError, match="two files each for the parts a"):
        load_parts(tmp_path, units="mm")
    (tmp_path / "a.obj").unlink()
    (tmp_path / "b.off").write_text("OFF\nthis is not a mesh\n")
    with pytest.raises(ValueError, match=r"b\.off"):
        load_parts(tmp_path, units="mm")
