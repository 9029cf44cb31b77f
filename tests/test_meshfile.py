"""Mesh files as parts: units, base plane, resampling, orientation, and clear errors for bad files."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from graspsearch.mesh import edge_counts
from graspsearch.meshfile import MESH_SUFFIXES, MeshFileParams, load_part, split_long_edges
from graspsearch.pipeline import Planner


def _box(extents=(0.06, 0.05, 0.07)) -> trimesh.Trimesh:
    b = trimesh.creation.box(extents)
    b.apply_translation([0.01, -0.02, 0.5])  # lifted: the loader must rest it on z = 0
    return b


def test_mm_and_m_files_give_the_same_part_and_the_same_grasps(tmp_path):
    b = _box()
    b.export(tmp_path / "m.obj")
    mm = b.copy()
    mm.apply_scale(1000.0)
    mm.export(tmp_path / "mm.obj")
    a = load_part(tmp_path / "m.obj", units="m")
    c = load_part(tmp_path / "mm.obj", units="mm")
    np.testing.assert_array_equal(a.mesh.vertices, c.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.faces, c.mesh.faces)
    planner = Planner(arm=False)
    pa = planner.plan_mesh(a.mesh, k=2, rng=np.random.default_rng(5))
    pc = planner.plan_mesh(c.mesh, k=2, rng=np.random.default_rng(5))
    assert pa.status == "ok" and len(pa.grasps) == len(pc.grasps)
    for ga, gc in zip(pa.grasps, pc.grasps, strict=True):
        np.testing.assert_array_equal(ga.contacts, gc.contacts)
        np.testing.assert_array_equal(ga.pose, gc.pose)
        assert ga.quality == gc.quality and ga.width == gc.width


def test_part_rests_on_base_plane_in_loaded_orientation(tmp_path):
    b = _box()
    b.export(tmp_path / "b.stl")
    part = load_part(tmp_path / "b.stl")
    v = part.mesh.vertices
    assert v[:, 2].min() == 0.0 and part.mesh.base_z == 0.0
    np.testing.assert_allclose(v.max(axis=0) - v.min(axis=0), [0.06, 0.05, 0.07], atol=1e-9)
    np.testing.assert_allclose(v[:, :2].min(axis=0), [0.01 - 0.03, -0.02 - 0.025], atol=1e-9)  # x, y kept
    np.testing.assert_allclose(part.to_world(b.vertices), b.vertices - [0, 0, 0.5 - 0.035], atol=1e-9)


def test_coarse_cad_box_is_resampled_evenly_on_the_same_surface(tmp_path):
    b = _box()
    b.export(tmp_path / "b.ply")
    prm = MeshFileParams()
    part = load_part(tmp_path / "b.ply", params=prm)
    m = part.mesh
    assert part.resampled and any("coarser than the search needs" in n for n in part.notes)
    # edges split only (exact): more vertices than the target spacing alone would give, within the bound
    assert 0.8 * prm.target_vertices <= m.n_vertices <= prm.max_exact_vertices
    assert any("every vertex on the file's surface" in n for n in part.notes)
    # every new vertex lies on the box's surface: on one of its faces, inside the others' bounds
    c = m.vertices - (m.vertices.min(axis=0) + m.vertices.max(axis=0)) / 2
    d = np.abs(np.abs(c) - np.array([0.03, 0.025, 0.035]))
    assert (d.min(axis=1) < 1e-9).all() and (np.abs(c) <= [0.03 + 1e-9, 0.025 + 1e-9, 0.035 + 1e-9]).all()
    assert (edge_counts(m.faces, m.n_vertices) == 2).all()  # closed, no T-junctions
    assert m.to_trimesh().volume == pytest.approx(0.06 * 0.05 * 0.07, rel=1e-9)
    # each face of the box has vertices inside it (a contact there is possible), not only its corners
    for axis in range(3):
        on = d[:, axis] < 1e-9
        inner = on & (np.abs(c[:, (axis + 1) % 3]) < 0.02) & (np.abs(c[:, (axis + 2) % 3]) < 0.02)
        assert inner.sum() >= 10


def test_dense_mesh_is_decimated_and_says_so(tmp_path):
    s = trimesh.creation.icosphere(subdivisions=5, radius=0.03)  # 10242 vertices
    s.export(tmp_path / "s.off")
    part = load_part(tmp_path / "s.off")
    assert part.n_vertices_file == 10242
    assert part.mesh.n_vertices < MeshFileParams().max_vertices
    assert any("denser than the search needs" in n for n in part.notes)
    r = np.linalg.norm(part.mesh.vertices - [0, 0, 0.03], axis=1)
    assert r.max() < 0.0303 and r.min() > 0.029  # the sphere: decimation moves vertices, splits lie on chords


def test_a_very_dense_thin_walled_mesh_is_decimated_with_both_walls_kept(tmp_path):
    # a tube of 2 mm walls in 120 000 faces (a scan's density): clustered on a 1 mm grid, then decimated
    tube = trimesh.creation.annulus(r_min=0.018, r_max=0.020, height=0.05, sections=200)
    tube = tube.subdivide().subdivide().subdivide()
    assert len(tube.faces) > 100_000
    tube.export(tmp_path / "tube.ply")
    part = load_part(tmp_path / "tube.ply")
    assert part.mesh.n_vertices < MeshFileParams().max_vertices
    assert any("denser than the search needs" in n for n in part.notes)
    v = (part.mesh.vertices - part.offset) / part.scale  # in the file's frame: the tube's axis is z
    _, dist, _ = trimesh.proximity.closest_point(tube, v)
    assert dist.max() < 0.0004  # every vertex on the file's surface, to 0.4 mm
    r = np.linalg.norm(v[:, :2], axis=1)
    side = np.abs(v[:, 2]) < 0.023  # off the rims
    assert (np.abs(r[side] - 0.018) < 0.0004).sum() > 50  # the inner wall is there ...
    assert (np.abs(r[side] - 0.020) < 0.0004).sum() > 50  # ... and the outer: not one sheet between


def test_dense_overlapping_bodies_are_united_then_decimated(tmp_path):
    # the union's vertices come back read-only, which Open3D refused: "array is not writeable"
    a = trimesh.creation.icosphere(subdivisions=6, radius=0.02)  # 81 920 faces each
    b = a.copy().apply_translation([0.025, 0.0, 0.0])
    trimesh.util.concatenate([a, b]).export(tmp_path / "two.stl")
    part = load_part(tmp_path / "two.stl")
    assert any("united into their outer surface" in n for n in part.notes)
    assert any("denser than the search needs" in n for n in part.notes)
    assert part.mesh.n_vertices < MeshFileParams().max_vertices
    assert np.allclose(np.ptp(part.mesh.vertices, axis=0), (0.065, 0.04, 0.04), atol=0.0005)


def test_split_long_edges_is_conforming_and_bounded():
    b = trimesh.creation.box((0.1, 0.02, 0.03))
    v, f = split_long_edges(b.vertices, b.faces, 0.004)
    e = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    assert np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1).max() <= 0.004
    assert (edge_counts(f, len(v)) == 2).all()
    assert trimesh.Trimesh(v, f, process=False).volume == pytest.approx(0.1 * 0.02 * 0.03, rel=1e-9)


def test_inward_winding_is_flipped(tmp_path):
    b = _box()
    b.invert()
    b.export(tmp_path / "inv.obj")
    part = load_part(tmp_path / "inv.obj")
    m = part.mesh
    assert any("wound inwards" in n for n in part.notes)
    assert (np.einsum("ij,ij->i", m.normals, m.vertices - m.vertices.mean(axis=0)) > 0).all()


def test_open_and_non_manifold_surfaces_warn(tmp_path):
    b = trimesh.creation.box((0.05, 0.05, 0.05))
    top = b.face_normals[:, 2] > 0.9
    trimesh.Trimesh(b.vertices, b.faces[~top]).export(tmp_path / "open.obj")
    part = load_part(tmp_path / "open.obj")
    assert any("surface is open" in n for n in part.notes)
    # a fin: a triangle on an edge of the box makes that edge shared by three faces
    v = np.vstack([b.vertices, [[0.0, 0.0, 0.1]]])
    i, j = b.faces[0][:2]
    f = np.vstack([b.faces, [[i, j, len(v) - 1]]])
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "fin.ply")
    part = load_part(tmp_path / "fin.ply")
    assert any("non-manifold" in n for n in part.notes)
    two = trimesh.util.concatenate([b, b.copy().apply_translation([0.2, 0, 0])])
    two.export(tmp_path / "two.stl")
    assert any("2 separate bodies" in n for n in load_part(tmp_path / "two.stl").notes)


def test_wrong_unit_is_suspected(tmp_path):
    b = trimesh.creation.box((60.0, 50.0, 70.0))  # millimetres, loaded as metres
    b.export(tmp_path / "b.stl")
    assert any("--units mm" in n for n in load_part(tmp_path / "b.stl").notes)


@pytest.mark.parametrize(
    ("name", "content", "what"),
    [
        ("missing.stl", None, "mesh file not found"),
        ("empty.stl", b"", "file is empty"),
        ("junk.ply", b"\x00\x01garbage", "cannot read the mesh file"),
        ("nofaces.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "empty"),
        ("part.xyz", b"1 2 3", "unknown mesh file type"),
        ("cut.stl", b"solid x\nfacet normal 0 0 1\n outer loop\nvertex 0 0", "empty"),
    ],
)
def test_broken_files_give_an_error_naming_the_problem(tmp_path, name, content, what):
    if content is not None:
        (tmp_path / name).write_bytes(content)
    with pytest.raises(ValueError, match=what) as info:
        load_part(tmp_path / name)
    assert name in str(info.value)


def test_enormous_files_are_refused(tmp_path):
    _box().export(tmp_path / "b.stl")
    with pytest.raises(ValueError, match=r"b\.stl: the mesh is enormous \(12 triangles > 10\)"):
        load_part(tmp_path / "b.stl", params=MeshFileParams(max_faces=10))
    with pytest.raises(ValueError, match=r"b\.stl: file is enormous"):
        load_part(tmp_path / "b.stl", params=MeshFileParams(max_file_mb=1e-4))
    with pytest.raises(ValueError, match="units must be one of"):
        load_part(tmp_path / "b.stl", units="furlong")


def test_cad_cylinder_fans_are_evened_out(tmp_path):
    # a CAD-style cylinder: 80 mm slivers on the side, fans of thin triangles on the caps; splitting alone
    # would need more than max_exact_vertices, so short edges are collapsed too
    c = trimesh.creation.cylinder(radius=0.025, height=0.08, sections=64)
    c.export(tmp_path / "c.stl")
    part = load_part(tmp_path / "c.stl")
    m = part.mesh
    prm = MeshFileParams()
    assert 0.8 * prm.target_vertices <= m.n_vertices <= 1.25 * prm.target_vertices
    e = np.sort(m.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    length = np.linalg.norm(m.vertices[e[:, 0]] - m.vertices[e[:, 1]], axis=1)
    assert length.max() < 3 * np.median(length)  # no slivers left spanning the part
    assert (edge_counts(m.faces, m.n_vertices) == 2).all()
    assert m.to_trimesh().volume == pytest.approx(c.volume, rel=0.01)
    # the side has rings of vertices all the way up, not only at the two rims
    side = np.abs(np.hypot(m.vertices[:, 0], m.vertices[:, 1]) - 0.025) < 1e-3
    assert np.histogram(m.vertices[side, 2], bins=8, range=(0, 0.08))[0].min() >= 20


def test_overlapping_bodies_are_united_into_their_outer_surface(tmp_path):
    # an L of two closed boxes that overlap (as CAD exports and convex decompositions store parts): the
    # faces of each box inside the other are not the part's surface and no vertex may stay there
    a = trimesh.creation.box((0.06, 0.02, 0.02))
    b = trimesh.creation.box((0.02, 0.02, 0.05))
    b.apply_translation([0.02, 0.0, 0.015])
    trimesh.util.concatenate([a, b]).export(tmp_path / "l.obj")
    part = load_part(tmp_path / "l.obj")
    assert any("2 closed ones were united" in n and "1 separate body left" in n for n in part.notes)
    m = part.mesh
    union = trimesh.boolean.union([a, b], engine="manifold")
    union.apply_translation(part.offset)
    # every vertex on the union's surface (within the 0.2 mm the bodies grow before their union)
    _, dist, _ = trimesh.proximity.closest_point(union, m.vertices)
    assert dist.max() <= MeshFileParams().unite_grow + 1e-6
    assert (edge_counts(m.faces, m.n_vertices) == 2).all()  # one closed surface
    assert m.to_trimesh().volume == pytest.approx(union.volume, rel=0.03)
    # and the inner corner of the L is a crease: its contacts carry a normal cone there
    inner = np.linalg.norm(m.vertices - (np.array([0.01, 0.0, 0.01]) + part.offset), axis=1) < 0.002
    assert inner.any() and (m.normal_cone[inner] > np.radians(40)).all()


def test_contact_cones_cover_creases_within_the_contact_radius(tmp_path):
    _box((0.04, 0.04, 0.04)).export(tmp_path / "cube.stl")
    part = load_part(tmp_path / "cube.stl")
    m = part.mesh
    c = m.vertices - (m.vertices.min(axis=0) + m.vertices.max(axis=0)) / 2
    # distance of each vertex from the nearest edge of the face it lies on
    dist_edge = np.sort(0.02 - np.abs(c), axis=1)[:, 1]
    r = MeshFileParams().contact_radius
    assert (m.normal_cone[dist_edge > r + 1e-6] < 1e-6).all()  # flat around: no cone
    assert (m.normal_cone[dist_edge < 0.5 * r] > np.radians(40)).all()  # a crease within reach


def test_a_failing_union_is_our_failure_and_the_part_still_loads(tmp_path, monkeypatch):
    import graspsearch.meshfile as meshfile

    a = trimesh.creation.box((0.04, 0.02, 0.02))
    b = a.copy().apply_translation([0.0, 0.015, 0.0])
    trimesh.util.concatenate([a, b]).export(tmp_path / "two.obj")

    def broken(*args, **kwargs):
        raise RuntimeError("no solid")

    monkeypatch.setattr(meshfile, "unite_bodies", broken)
    part = load_part(tmp_path / "two.obj")
    note = next(n for n in part.notes if "could not unite" in n)
    assert "graspsearch" in note and "RuntimeError: no solid" in note and "2 bodies" in note
    assert part.mesh.n_vertices > 0


def test_a_failing_resampling_is_said_to_be_our_failure_not_the_files(tmp_path, monkeypatch):
    import graspsearch.meshfile as meshfile

    def broken(*args, **kwargs):
        raise ValueError("array is not writeable")  # what Open3D said of a read-only array

    monkeypatch.setattr(meshfile, "_decimate", broken)
    trimesh.creation.icosphere(subdivisions=5, radius=0.03).export(tmp_path / "s.off")  # dense: decimated
    with pytest.raises(
        ValueError,
        match=r"s\.off: graspsearch could not resample .*ValueError: array is not "
        r"writeable.*graspsearch's own processing, not necessarily of the file",
    ):
        load_part(tmp_path / "s.off")


def test_units_auto_reads_the_unit_the_file_declares(tmp_path):
    from graspsearch.meshfile import file_units

    b = _box()
    mm = b.copy()
    mm.apply_scale(1000.0)
    mm.units = "mm"
    mm.export(tmp_path / "part.glb")  # glTF carries its unit
    ascii_stl = mm.export(file_type="stl_ascii").replace("solid", "solid bracket units millimetres", 1)
    (tmp_path / "hdr.stl").write_text(ascii_stl)
    want = load_part(_write(b, tmp_path / "m.obj"), units="m")
    for name, how in (("part.glb", "unit metadata (mm)"), ("hdr.stl", "solid name says 'millimetres'")):
        part = load_part(tmp_path / name, units="auto")
        assert part.units == "mm" and part.scale == 0.001
        assert part.notes[0].startswith("units: mm (the file's") and how in part.notes[0]
        np.testing.assert_allclose(np.ptp(part.mesh.vertices, axis=0), np.ptp(want.mesh.vertices, axis=0))
    # the file's name on disk is no metadata: a binary STL named *_mm in metres stays metres by its size
    b.export(tmp_path / "plate_mm.stl")
    assert file_units(trimesh.load(tmp_path / "plate_mm.stl", force="mesh", process=False)) is None
    assert load_part(tmp_path / "plate_mm.stl", units="auto").units == "m"


def _textured_obj(path, mesh: trimesh.Trimesh, library: bool) -> None:
    """``mesh`` as a scanned object's OBJ: texture coordinates and a material library with its image
    (``library``), or only the OBJ, copied without them."""
    lines = ["mtllib model.mtl", "usemtl skin"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines += [f"vt {u:.3f} {w:.3f}" for u, w in np.random.default_rng(0).random((len(mesh.vertices), 2))]
    lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in mesh.faces]
    path.write_text("\n".join(lines) + "\n")
    if library:
        (path.parent / "model.mtl").write_text("newmtl skin\nKd 1 1 1\nmap_Kd texture.png\n")
        (path.parent / "texture.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))  # never opened


@pytest.mark.parametrize("library", [True, False])
def test_a_textured_obj_loads_as_its_geometry_without_reading_its_materials(tmp_path, library):
    # without its material library beside it, trimesh gave the part a default texture that needs an image
    # library to copy: ModuleNotFoundError: No module named 'PIL'
    from graspsearch.partset import load_parts

    b = _box()
    (tmp_path / "mug").mkdir()
    _textured_obj(tmp_path / "mug" / "model.obj", b, library)
    want = load_part(_write(b, tmp_path / "plain.stl"))
    got = load_part(tmp_path / "mug" / "model.obj")
    np.testing.assert_allclose(got.mesh.vertices, want.mesh.vertices, atol=1e-6)
    np.testing.assert_array_equal(got.mesh.faces, want.mesh.faces)
    (part,) = [p for p in load_parts(tmp_path) if p.name == "mug/model"]  # the benchmarks' loader too
    assert np.allclose(part.mesh.extents, b.extents)


def _write(mesh: trimesh.Trimesh, path):
    mesh.export(path)
    return path


@pytest.mark.parametrize(("extent", "unit"), [(0.06, "m"), (1.0, "m"), (1.5, "mm"), (70.0, "mm")])
def test_units_auto_without_metadata_guesses_by_size_and_says_so(tmp_path, extent, unit):
    from graspsearch.meshfile import AUTO_UNIT_LIMIT, guess_units

    b = trimesh.creation.box((extent, 0.8 * extent, 0.6 * extent))
    part = load_part(_write(b, tmp_path / "p.stl"), units="auto")
    assert part.units == unit == guess_units(extent)[0] and (extent <= AUTO_UNIT_LIMIT) == (unit == "m")
    assert part.notes[0] == f"units: {unit} ({guess_units(extent)[1]}; give the unit to override)"
    assert np.isclose(np.ptp(part.mesh.vertices[:, 0]), extent * part.scale, rtol=1e-6)
    with pytest.raises(ValueError, match="units must be one of auto, m, cm, mm, in"):
        load_part(tmp_path / "p.stl", units="feet")


@pytest.mark.parametrize("suffix", [s.lstrip(".") for s in MESH_SUFFIXES])
def test_every_listed_mesh_format_loads(tmp_path, suffix):
    """Every suffix the loader lists is readable with the installed dependencies (.3mf needs lxml, .dae
    pycollada): a 50 x 40 x 30 mm box written by trimesh in that format loads as a part of that size."""
    f = tmp_path / f"box.{suffix}"
    trimesh.creation.box((0.05, 0.04, 0.03)).export(f)
    part = load_part(f, units="m")
    ext = np.ptp(part.mesh.vertices, axis=0)
    np.testing.assert_allclose(np.sort(ext), [0.03, 0.04, 0.05], atol=1e-6)
    assert part.mesh.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)


def _load_via_trimesh(path, monkeypatch, **kw):
    import graspsearch.meshfile as mf

    with monkeypatch.context() as m:
        m.setattr(mf, "_read_mesh", mf._read_trimesh)
        return mf.load_part(path, **kw)


def _multibody_with_quads_elsewhere() -> trimesh.Trimesh:
    a = trimesh.creation.box((0.04, 0.03, 0.05))
    b = trimesh.creation.icosphere(subdivisions=2, radius=0.018)
    b.apply_translation([0.0, 0.0, 0.03])  # overlaps the box: the loader unites the two bodies
    return trimesh.util.concatenate([a, b])


@pytest.mark.parametrize("suffix", [".obj", ".stl"])
def test_plain_readers_give_exactly_what_trimesh_gives(tmp_path, monkeypatch, suffix):
    import graspsearch.meshfile as mf

    path = tmp_path / f"part{suffix}"
    part = _multibody_with_quads_elsewhere()
    if suffix == ".obj":
        # two objects, an unused vertex and comments: the plain reader keeps trimesh's vertex set
        body = part.export(file_type="obj").replace("\nv ", "\nv 0.5 0.5 0.5\nv ", 1)
        path.write_text("# comment\nmtllib none.mtl\n" + body)
    else:
        part.apply_scale(1000.0)  # millimetres, as the header says
        part.export(path)
        raw = bytearray(path.read_bytes())
        raw[:80] = b"solid part in millimetres".ljust(80, b" ")
        path.write_bytes(bytes(raw))
    assert mf._read_mesh(path).__class__ is mf._Read  # the plain reader took it, not trimesh
    for units in ("auto", "mm") if suffix == ".stl" else ("m",):
        a = mf.load_part(path, units=units)
        b = _load_via_trimesh(path, monkeypatch, units=units)
        np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
        np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
        np.testing.assert_array_equal(a.mesh.normal_cone, b.mesh.normal_cone)
        assert a.notes == b.notes and a.units == b.units and a.n_vertices_file == b.n_vertices_file
        if units == "auto":
            assert a.units == "mm" and "millimetres" in a.notes[0]


@pytest.mark.parametrize(
    "text",
    [
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n",  # a quad
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1/1 2/2 3/3\nvt 0 0\n",  # texture references
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nf -3 -2 -1\n",  # relative indices
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\nl 1 2\n",  # a line element
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 1\no a\nf 1 2 3\no b\nf 1 3 4\n",  # a vertex of two objects
    ],
)
def test_plain_obj_reader_leaves_everything_else_to_trimesh(tmp_path, text):
    import graspsearch.meshfile as mf

    path = tmp_path / "x.obj"
    path.write_text(text)
    assert mf._read_plain_obj(path) is None


def test_ascii_and_short_stl_are_left_to_trimesh(tmp_path):
    import graspsearch.meshfile as mf

    box = trimesh.creation.box((0.03, 0.03, 0.03))
    path = tmp_path / "a.stl"
    path.write_bytes(trimesh.exchange.stl.export_stl_ascii(box).encode())
    assert mf._read_binary_stl(path) is None
    assert len(load_part(path, units="m").mesh.vertices) > 8  # trimesh read it
    binary = tmp_path / "b.stl"
    box.export(binary)
    binary.write_bytes(binary.read_bytes()[:-10])  # the length no longer matches the count
    assert mf._read_binary_stl(binary) is None


def test_plan_mesh_searches_a_part_with_the_part_tabu(tmp_path, monkeypatch):
    import graspsearch.pipeline as pipeline
    from graspsearch.search import TabuParams

    _box().export(tmp_path / "b.obj")
    part = load_part(tmp_path / "b.obj")
    default = Planner(arm=False)
    assert default.part_tabu == replace(default.tabu, **pipeline.PART_TABU)
    assert (default.part_tabu.l, default.part_tabu.distinct) == (10, 0.005) and default.tabu.l == 20
    seen = []
    real = pipeline.tabu_search

    def spy(mesh, quality, params, **kw):
        seen.append(params)
        return real(mesh, quality, params, **kw)

    monkeypatch.setattr(pipeline, "tabu_search", spy)
    own = TabuParams(l=7, seeds=50, distinct=0.002)
    plan = Planner(arm=False, part_tabu=own).plan_mesh(part.mesh, k=2, rng=np.random.default_rng(0))
    assert plan.status == "ok" and len(plan.grasps) == 2
    assert seen == [replace(own, k=2)]


def test_a_split_part_keeps_its_file_triangles_to_collide_with(tmp_path):
    b = _box()
    b.export(tmp_path / "b.obj")
    part = load_part(tmp_path / "b.obj")
    s, m = part.surface, part.mesh
    assert part.resampled and len(s.faces) == 12 and len(m.faces) > 20 * len(s.faces)
    # the file's own triangles, in the part's frame: the same box the search's mesh covers
    np.testing.assert_allclose(s.vertices, part.to_world(b.vertices), atol=1e-9)
    np.testing.assert_array_equal(s.vertices.min(axis=0), m.vertices.min(axis=0))
    np.testing.assert_array_equal(s.vertices.max(axis=0), m.vertices.max(axis=0))
    planner = Planner(arm=False)
    walls = [
        trimesh.creation.box((0.01, 0.2, 0.1), transform=trimesh.transformations.translation_matrix(x))
        for x in ([0.072, -0.02, 0.05], [-0.052, -0.02, 0.05])
    ]
    for obstacles in ([], walls):
        one = planner.plan_mesh(m, k=2, rng=np.random.default_rng(1), obstacles=obstacles)
        other = planner.plan_mesh(m, k=2, rng=np.random.default_rng(1), obstacles=obstacles, surface=s)
        assert one.status == "ok" and one.rejected == other.rejected
        assert one.rejected["collision"] >= len(obstacles) // 2  # the walls refuse a grasp
        assert [g.pose.tolist() for g in one.grasps] == [g.pose.tolist() for g in other.grasps]
    # a part whose surface is not split (a dense one is decimated) has none
    dense = trimesh.creation.icosphere(subdivisions=5, radius=0.03)
    dense.export(tmp_path / "d.obj")
    assert load_part(tmp_path / "d.obj").surface is None


def test_plan_mesh_checks_the_best_pairs_at_q_min_the_search_left(tmp_path):
    from graspsearch.features import quality
    from graspsearch.pipeline import ResampleParams
    from graspsearch.search import TabuParams, pairs_at_q_min

    _box().export(tmp_path / "b.obj")
    m = load_part(tmp_path / "b.obj").mesh
    planner = Planner(arm=False)
    i, j, q = pairs_at_q_min(m, planner.quality, 0.95)
    assert len(q) > 100 and (q >= 0.95).all() and (np.diff(q) <= 0).all() and (i < j).all()
    assert len(np.unique(i * m.n_vertices + j)) == len(q)
    assert np.array_equal(q, quality(m, i, j, planner.quality))
    # a search stopped after one iteration finds nothing; the pairs at q_min give both grasps
    kw = {"part_tabu": TabuParams(max_iter=1), "resample": ResampleParams(part_retry_edge=0.0)}
    rng = np.random.default_rng(0)
    assert Planner(arm=False, part_sweep=0, **kw).plan_mesh(m, k=2, rng=rng).status == "not_graspable"
    plan = Planner(arm=False, **kw).plan_mesh(m, k=2, rng=np.random.default_rng(0))
    assert plan.status == "ok" and len(plan.grasps) == 2 and plan.reason == "" and plan.search.n_iter == 1
    for g in plan.grasps:
        assert g.quality >= 0.95 and np.dot(g.normals[0], g.normals[1]) < -0.99
    # the second keeps a contact at least 5 mm from the first's, in either order of the contacts
    a, b = plan.grasps
    apart = [np.linalg.norm(a.contacts - c, axis=1).max() for c in (b.contacts, b.contacts[::-1])]
    assert min(apart) > 0.005
    with pytest.raises(ValueError, match="part_sweep"):
        Planner(arm=False, part_sweep=-1)


def test_connected_labels_are_scipys_components_numbered_alike():
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    from graspsearch.meshfile import connected_labels

    rng = np.random.default_rng(7)
    for trial in range(60):
        n = int(rng.integers(1, 400))
        if trial % 3 == 0:  # a long path cut in a few places: many rounds of hooking
            order = rng.permutation(n)
            a, b = order[:-1], order[1:]
            keep = rng.random(len(a)) > 0.02
            a, b = a[keep], b[keep]
        else:
            m = int(rng.integers(0, 2 * n))
            a, b = rng.integers(0, n, m), rng.integers(0, n, m)
        k, label = connected_components(sp.coo_array((np.ones(len(a)), (a, b)), shape=(n, n)), directed=False)
        got_k, got = connected_labels(n, a, b)
        assert got_k == k
        np.testing.assert_array_equal(got, label)
    assert connected_labels(3, np.zeros(0, np.int64), np.zeros(0, np.int64))[0] == 3
