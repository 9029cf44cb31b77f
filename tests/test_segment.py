"""Segmentation: separated boxes, touching heaps against ground truth, support order, object meshes."""

import numpy as np
import pytest
import trimesh

from graspsearch.bench.scene import segmentation_scores, truth_labels, workspace
from graspsearch.heap import Heap, HeapObject, make_heap
from graspsearch.merge import MergeParams
from graspsearch.segment import SegmentParams, fit_base_plane, scene_objects, segment
from graspsearch.sensors import simulate_views


def _box(ext, centre, i):
    b = trimesh.creation.box(extents=ext)
    b.apply_translation(centre)
    return HeapObject(id=i, mesh=b, kind="box")


def _run(heap, rng, **kw):
    rendered = simulate_views(heap, rng)
    seg, merged = scene_objects(
        [v for v, _ in rendered], merge_params=MergeParams(workspace=workspace(heap, 0.2)), **kw
    )
    return seg, merged, truth_labels(merged, [lab for _, lab in rendered])


@pytest.fixture(scope="module")
def two_boxes():
    heap = Heap(
        objects=(
            _box((0.05, 0.04, 0.05), (-0.05, 0.0, 0.025), 1),
            _box((0.04, 0.06, 0.03), (0.06, 0.02, 0.015), 2),
        )
    )
    return heap, *_run(heap, np.random.default_rng(1))


@pytest.fixture(scope="module")
def stacked():
    """A small box resting on a large one, and a cylinder standing beside them."""
    cyl = trimesh.creation.cylinder(radius=0.02, height=0.05, sections=40)
    cyl.apply_translation((0.0, 0.09, 0.025))
    heap = Heap(
        objects=(
            _box((0.08, 0.07, 0.03), (0.0, 0.0, 0.015), 1),
            _box((0.04, 0.04, 0.03), (0.005, -0.005, 0.0451), 2),
            HeapObject(id=3, mesh=cyl, kind="cylinder"),
        )
    )
    return heap, *_run(heap, np.random.default_rng(2))


@pytest.mark.parametrize("known_base", [True, False])
def test_two_separated_boxes_give_two_pure_objects(two_boxes, known_base):
    heap, seg0, merged, truth = two_boxes
    seg = segment(merged.mesh, base_z=0.0) if known_base else seg0
    assert len(seg.objects) == 2
    for o in seg.objects:
        t = truth[o.vertex_ids]
        assert len(set(t.tolist())) == 1 and t[0] in (1, 2)  # purity 1
    assert {int(truth[o.vertex_ids][0]) for o in seg.objects} == {1, 2}
    sc = segmentation_scores(seg.labels, truth)
    assert sc["purity"] == 1.0 and sc["coverage"] > 0.95 and sc["phantoms"] == 0
    assert abs(seg.base_z) < 1e-3 and seg.base_plane[2] > 0.9999
    # the base plane's vertices are labelled 0: base-plane points, and the objects' lowest rims
    base = seg.labels == 0
    assert base.sum() > 1000 and (truth[base] == 0).mean() > 0.99
    assert (merged.mesh.vertices[base & (truth != 0), 2] < 0.003).all()


@pytest.mark.parametrize("seed", [3, 8])
def test_touching_heap_meets_purity_and_coverage_bounds(seed):
    rng = np.random.default_rng(seed)
    heap = make_heap(6, rng)
    seg, _, truth = _run(heap, rng)
    sc = segmentation_scores(seg.labels, truth)
    assert sc["purity"] >= 0.9 and sc["coverage"] >= 0.8 and sc["phantoms"] <= 1, sc
    assert sc["n_visible"] >= 5


def test_the_object_on_top_is_picked_first(stacked):
    heap, seg, merged, truth = stacked
    assert len(seg.objects) == 3
    major = {o.id: int(np.bincount(np.maximum(truth[o.vertex_ids], 0)).argmax()) for o in seg.objects}
    top, lower, cyl = (next(o for o in seg.objects if major[o.id] == k) for k in (2, 1, 3))
    assert seg.objects[0] is top and top.info.rank == 0
    assert top.info.supported_by == (lower.id,) and lower.info.supports == (top.id,)
    assert cyl.info.supports == () and cyl.info.supported_by == ()
    # free objects come first, highest first; the supporting box comes last
    assert seg.objects[-1] is lower and [o.info.rank for o in seg.objects] == [0, 1, 2]


def test_a_tall_box_beside_a_plate_does_not_rest_on_it():
    # the tall box's lowest rim lies within the contact radius of the plate's upward top edge
    heap = Heap(
        objects=(
            _box((0.04, 0.04, 0.05), (-0.0205, 0.0, 0.025), 1),
            _box((0.06, 0.06, 0.01), (0.0305, 0.0, 0.005), 2),
        )
    )
    rng = np.random.default_rng(4)
    rendered = simulate_views(heap, rng)
    views = [v for v, _ in rendered]
    mp = MergeParams(workspace=workspace(heap, 0.2))
    seg, _ = scene_objects(views, merge_params=mp)
    assert len(seg.objects) == 2
    assert all(o.info.supports == () and o.info.supported_by == () for o in seg.objects)
    # without the rule that what rests on another lies above its lowest point, each "rests" on the other
    old, _ = scene_objects(views, merge_params=mp, segment_params=SegmentParams(support_lift=-1.0))
    assert [len(o.info.supported_by) for o in old.objects] == [1, 1]


def test_object_meshes_are_scene_submeshes_with_cog_and_base(stacked):
    heap, seg, merged, truth = stacked
    scene = seg.scene
    assert scene is merged.mesh
    for o in seg.objects:
        m = o.mesh
        assert np.array_equal(m.vertices, scene.vertices[o.vertex_ids])
        assert np.allclose(m.normals, scene.normals[o.vertex_ids], atol=1e-12)
        assert (seg.labels[o.vertex_ids] == o.id).all()
        assert m.base_z == pytest.approx(seg.base_z)
        lo, hi = m.vertices.min(axis=0), m.vertices.max(axis=0)
        assert (m.cog[:2] >= lo[:2]).all() and (m.cog[:2] <= hi[:2]).all()
        assert seg.base_z < m.cog[2] < hi[2]
        assert o.info.n_vertices == m.n_vertices and o.info.top_z == pytest.approx(hi[2])
        assert len(m.adj_indices) > 0 and m.faces.max() < m.n_vertices
    # labels: every id in use is an object, the rest is base (0) or unassigned (-1)
    ids = {o.id for o in seg.objects}
    assert set(np.unique(seg.labels).tolist()) <= ids | {0, -1}
    assert seg.by_id(seg.objects[1].id) is seg.objects[1]
    assert set(seg.timings_ms) >= {"triangulate", "merge", "segment", "total"}


def test_ransac_base_plane_is_seeded_and_recovers_a_tilted_plane():
    rng = np.random.default_rng(4)
    xy = rng.uniform(-0.2, 0.2, (20000, 2))
    n = np.array([0.05, -0.03, 1.0])
    n /= np.linalg.norm(n)
    z = -(n[0] * xy[:, 0] + n[1] * xy[:, 1]) / n[2] + 0.01 + rng.normal(0, 0.0005, len(xy))
    pts = np.column_stack([xy, z])
    clutter = rng.uniform([-0.1, -0.1, 0.02], [0.1, 0.1, 0.1], (8000, 3))
    v = np.vstack([pts, clutter])
    nrm = np.tile(n, (len(v), 1))
    a = fit_base_plane(v, nrm)
    b = fit_base_plane(v, nrm)
    assert np.array_equal(a, b)
    assert np.degrees(np.arccos(min(1.0, a[:3] @ n))) < 0.2
    assert abs(a[3] + 0.01 * n[2]) < 5e-4


def test_bad_input_raises():
    with pytest.raises(ValueError, match="Mesh"):
        segment(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="angle_deg"):
        SegmentParams(angle_deg=0)
    with pytest.raises(ValueError, match="base_z"):
        segment(make_mesh(), base_z=float("nan"))
    with pytest.raises(ValueError, match=r"views\[1\] must be a RangeView"):
        segment(make_mesh(), views=[_view_of(np.full((8, 8), 0.5))[0], np.zeros((8, 8))])


def make_mesh():
    from graspsearch.mesh import Mesh

    return Mesh.from_trimesh(trimesh.creation.box(extents=(0.05, 0.05, 0.05)))


def test_an_empty_base_plane_has_no_objects():
    heap = Heap(objects=())
    seg, merged, truth = _run(heap, np.random.default_rng(9))
    assert seg.objects == () and (truth == 0).all()
    assert (seg.labels == 0).mean() > 0.999 and abs(seg.base_z) < 1e-3


def _cog_errors_mm(seed, own_base):
    """Per segmented object: distance (mm) of its estimated centre of gravity from the true centroid of
    the ground-truth object most of its vertices belong to."""
    rng = np.random.default_rng([0, seed])
    heap = make_heap(int(rng.integers(4, 9)), rng)
    seg, _, truth = _run(heap, rng, segment_params=SegmentParams(cog_own_base=own_base))
    centre = {o.id: np.asarray(o.mesh.center_mass) for o in heap.objects}
    err = []
    for o in seg.objects:
        t = truth[o.vertex_ids]
        t = t[t > 0]
        assert len(t) > 0.9 * len(o.vertex_ids)
        err.append(1e3 * np.linalg.norm(o.mesh.cog - centre[int(np.bincount(t).argmax())]))
    return np.array(err), seg


def test_cog_of_heap_objects_is_estimated_down_to_their_own_lowest_point():
    # heaps 0-4 hold objects resting on others (stacked up to 0.1 m above the floor)
    own = [_cog_errors_mm(s, True) for s in range(5)]
    floor = np.concatenate([_cog_errors_mm(s, False)[0] for s in range(5)])
    err = np.concatenate([e for e, _ in own])
    assert len(err) >= 25
    assert np.percentile(err, 90) < 8.0, np.percentile(err, 90)  # measured 5.6 mm
    assert np.percentile(floor, 90) > 4 * np.percentile(err, 90)  # down to the floor: measured 43 mm
    for _, seg in own:
        for o in seg.objects:
            lo = o.mesh.vertices[:, 2].min()
            assert lo < o.mesh.cog[2] < o.mesh.vertices[:, 2].max()
            assert o.info.cog == pytest.approx(o.mesh.cog) and o.mesh.base_z == seg.base_z


def _box_piece(extents, centre) -> trimesh.Trimesh:
    b = trimesh.creation.box(extents=extents)
    b.apply_translation(centre)
    return b


def test_a_settled_heap_of_a_cross_a_t_an_l_and_a_4mm_plate_gives_one_segment_each():
    """Non-convex objects stay whole and a 4 mm plate lying flat is found (ground truth: the renderer)."""
    from graspsearch.heap import make_heap_of

    parts = [
        [_box_piece((0.07, 0.022, 0.02), (0, 0, 0)), _box_piece((0.022, 0.07, 0.02), (0, 0, 0))],
        [
            _box_piece((0.065, 0.022, 0.025), (0, 0.0215, 0)),
            _box_piece((0.022, 0.045, 0.025), (0, -0.012, 0)),
        ],
        [_box_piece((0.06, 0.02, 0.03), (0.02, 0, 0)), _box_piece((0.02, 0.05, 0.03), (0, 0.015, 0))],
        [_box_piece((0.06, 0.05, 0.004), (0, 0, 0))],
    ]
    rng = np.random.default_rng(0)
    heap, res = make_heap_of(parts, 4, rng)
    assert res.at_rest
    plate = next(o for o in heap.objects if len(o.pieces) == 1)
    assert np.ptp(plate.mesh.vertices[:, 2]) < 0.0045  # lying flat
    seg, merged, truth = _run(heap, rng)
    assert len(seg.objects) == 4
    sc = segmentation_scores(seg.labels, truth)
    assert sc["n_visible"] == 4 and sc["phantoms"] == 0
    assert sc["purity"] >= 0.95 and sc["coverage"] >= 0.9
    for o in heap.objects:  # each object is the majority of exactly one segment, which holds most of it
        mine = seg.labels[truth == o.id]
        best = np.bincount(mine[mine > 0]).argmax()
        assert (mine == best).mean() > 0.85, o.kind
        assert (truth[seg.labels == best] == o.id).mean() > 0.95, o.kind


@pytest.mark.parametrize("thick", [0.003, 0.004])
def test_a_thin_plate_lying_flat_is_one_object_not_base_plane(thick):
    """The plate's noisy top dips into the base plane's band; it is grown back out of it, level."""
    plate = _box((0.06, 0.05, thick), (0.02, -0.03, thick / 2), 1)
    block = _box((0.04, 0.05, 0.03), (-0.05, 0.04, 0.015), 2)
    heap = Heap(objects=(plate, block))
    rng = np.random.default_rng(3)
    rendered = simulate_views(heap, rng)
    views = [v for v, _ in rendered]
    seg, merged = scene_objects(views)
    truth = truth_labels(merged, [lab for _, lab in rendered])
    mine = seg.labels[truth == 1]
    assert len(mine) > 300 and len(seg.objects) == 2
    best = np.bincount(mine[mine > 0]).argmax()
    assert (mine == best).mean() > 0.85 and (mine == 0).mean() < 0.1
    assert (truth[seg.labels == best] == 1).mean() > 0.95
    # without growing the plate's level top back out of the band, the band swallows more of it (all of a
    # 3 mm plate's segment)
    seg0, _ = scene_objects(views, segment_params=SegmentParams(thin_grow=0))
    assert (seg0.labels[truth == 1] == 0).mean() > (mine == 0).mean() + 0.02


@pytest.fixture(scope="module")
def settled_heaps():
    """Eight heaps of 4-6 parts of the benchmark's object set (mostly irregular unions of convex pieces),
    settled by physics and seen by the default rig; seeds (11, i) are not among the benchmark's (0, i)."""
    from graspsearch.bench.heaps import object_set
    from graspsearch.bench.objectset import default_objects_dir
    from graspsearch.heap import make_heap_of
    from graspsearch.merge import merge_views

    if default_objects_dir() is None:  # the rates below were measured on heaps of the shared parts
        pytest.skip("the shared object set ../shared/objects is not beside the repo")
    parts = object_set()
    out = []
    for i in range(8):  # one heap per step
        rng = np.random.default_rng([11, i])
        heap, res = make_heap_of(parts, int(rng.integers(4, 7)), rng)
        assert res.at_rest
        rendered = simulate_views(heap, rng)
        merged = merge_views([v for v, _ in rendered])
        out.append((heap, merged, truth_labels(merged, [lab for _, lab in rendered])))
    return out


def test_settled_heaps_of_real_parts_are_segmented_pure_and_whole(settled_heaps):
    """Against the renderer's labels: most objects are found whole and pure, few segments are phantoms.
    Segmented as the planner does, with the views. Measured on these heaps: purity 0.952, coverage 0.874,
    27 of 38 objects found, 3 phantoms (without the views' continuous borders: 0.960, 0.891, 28 of 38;
    on 90 other settled heaps, seeds (3, 4, 11) of bench heaps, they raised the fraction with the exact
    count from 0.42 to 0.47, coverage from 0.828 to 0.831, purity 0.948 to 0.947; joining across long convex
    borders instead of shallow seams: 0.940, 0.869, 25 of 38, 2 phantoms; before the fragments grew
    strongest border first: 0.920, 0.836, 19 of 38)."""
    pur, cov, found, visible, phantoms = [], [], 0, 0, 0
    for heap, merged, truth in settled_heaps:
        seg = segment(merged.mesh, views=merged.surfaces)
        sc = segmentation_scores(seg.labels, truth)
        pur.append(sc["purity"])
        cov.append(sc["coverage"])
        phantoms += sc["phantoms"]
        assert sc["phantoms"] <= 1 and len(seg.objects) >= sc["n_visible"] - 1
        for o in heap.objects:  # found: one segment holds >= 80 % of it and is >= 90 % it
            mine = seg.labels[truth == o.id]
            if len(mine) < 50:
                continue
            visible += 1
            if (mine > 0).any():
                best = np.bincount(mine[mine > 0]).argmax()
                found += (mine == best).mean() >= 0.8 and (truth[seg.labels == best] == o.id).mean() >= 0.9
    assert visible >= 35
    assert np.mean(pur) >= 0.93 and np.mean(cov) >= 0.85, (np.mean(pur), np.mean(cov))
    assert found >= 0.6 * visible and phantoms <= 3, (found, visible, phantoms)


def test_fragments_join_strongest_border_first():
    """Two fragments of 80 vertices sharing 20 edges join each other (20 / sqrt(80) per vertex of the
    smaller) before the 10-edge contact with a 400-vertex segment; joined (160 >= 150), they stay apart
    from it. A lone fragment with only a weak border still joins its one neighbour."""
    from graspsearch.segment import _grow_fragments

    pairs, p = np.array([[0, 1], [1, 2]]), SegmentParams()
    g = _grow_fragments(np.array([400, 80, 80]), pairs, np.array([10, 20]), p)
    assert g[1] == g[2] and g[0] != g[1] and g[0] == 0
    g = _grow_fragments(np.array([400, 60, 500]), pairs, np.array([2, 1]), p)
    assert g.tolist() == [0, 0, 2]


def _sphere_points(centre, radius, n=800):
    """(n, 3) points evenly spread over the upper two thirds of a sphere (what views above see)."""
    i = np.arange(n) + 0.5
    z = 1 - 1.6 * i / n
    r = np.sqrt(1 - z**2)
    phi = np.pi * (1 + 5**0.5) * i
    return np.asarray(centre) + radius * np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _border_edges(pts, seg, radius):
    from scipy.spatial import cKDTree

    pr = cKDTree(pts).query_pairs(radius, output_type="ndarray")
    pr = pr[seg[pr[:, 0]] != seg[pr[:, 1]]]
    return np.r_[pr[:, 0], pr[:, 1]], np.r_[pr[:, 1], pr[:, 0]]  # both directions, as face edges


def test_segments_join_across_a_shallow_seam_but_not_in_the_notch_of_two_touching_objects():
    """One sphere cut into two segments by a plane: the cut lies on the hull of the two (depth 0), they
    join. Two spheres touching side by side: their border lies a radius deep inside the hull of the
    two, they stay two, though their border has as many short edges."""
    from graspsearch.segment import _join_segments

    p = SegmentParams()
    one = _sphere_points((0, 0, 0.02), 0.03)
    seg = (one[:, 0] > 0.01).astype(np.int64)
    ea, eb = _border_edges(one, seg, 0.004)
    elen = np.linalg.norm(one[ea] - one[eb], axis=1)
    assert min((seg == 0).sum(), (seg == 1).sum()) >= p.min_object_vertices and len(ea) >= 20
    out = _join_segments(seg, ea, eb, elen, one, p)
    assert len(np.unique(out)) == 1
    two = np.r_[_sphere_points((-0.0298, 0, 0.03), 0.03), _sphere_points((0.0298, 0, 0.03), 0.03)]
    seg = np.repeat([0, 1], 800)
    ea, eb = _border_edges(two, seg, 0.004)
    elen = np.linalg.norm(two[ea] - two[eb], axis=1)
    assert len(ea) >= 2 * 2 * p.min_crease_edges
    out = _join_segments(seg, ea, eb, elen, two, p)
    assert np.array_equal(out, seg)


@pytest.mark.parametrize(
    ("names", "seed"),
    [(("mug-80", "mug-70"), 0), (("mug-80", "mug-70"), 2), (("mug-80", "T-60"), 0), (("mug-80", "T-60"), 2)],
)
def test_a_settled_mug_keeps_its_handle_and_a_t_its_arm(names, seed):
    """Settled heaps of two built-in parts (seeds (7, i), not the benchmark's): each part is one segment
    that is nearly all of it and nothing else; without the seam join the handle or the arm is a segment
    of its own (measured: 3-4 segments, coverage 0.86-0.94; joining across long convex borders instead
    kept 3 of the 4 heaps split)."""
    from graspsearch.bench.objectset import builtin_parts
    from graspsearch.heap import make_heap_of
    from graspsearch.merge import merge_views

    parts = {p.name: p for p in builtin_parts()}
    rng = np.random.default_rng([7, seed])
    heap, res = make_heap_of([parts[n] for n in names], 2, rng)
    assert res.at_rest
    rendered = simulate_views(heap, rng)
    merged = merge_views([v for v, _ in rendered])
    truth = truth_labels(merged, [lab for _, lab in rendered])
    seg = segment(merged.mesh)
    assert len(seg.objects) == 2
    for o in heap.objects:
        mine = seg.labels[truth == o.id]
        best = np.bincount(mine[mine > 0]).argmax()
        assert (mine == best).mean() > 0.97, o.name
        assert (truth[seg.labels == best] == o.id).mean() > 0.99, o.name
    assert len(segment(merged.mesh, SegmentParams(join_hull_rel=0.0)).objects) > 2


def _view_of(depth):
    """A range view of ``depth`` (H, W) looking straight down from 0.6 m, and its points (stride 2)."""
    from graspsearch.rangeview import RangeView
    from graspsearch.sensors import look_at

    pose = look_at((0.0, 0.0, 0.6), (0.0, 0.0, 0.0), up=(0, 1, 0))
    h, w = depth.shape
    view = RangeView.create(depth.astype(np.float32), 100.0, 100.0, (w - 1) / 2, (h - 1) / 2, pose, "cam")
    pts = view.points_world()[::2, ::2].reshape(-1, 3)
    return view, pts


def test_segments_join_where_the_views_see_their_border_without_a_depth_jump():
    """Two segments of 720 points, the left and right halves of a long grid (border 120 pixel pairs). On
    a surface the view sees continuous (a ramp) every pixel pair across their border is continuous and
    they join; where the right half stands 2 cm proud of the left (one occludes the other) every pair is
    a jump and they stay two."""
    from graspsearch.segment import _border_continuity, _join_seen_continuous

    p = SegmentParams()
    u = np.arange(24)[None, :].repeat(240, axis=0)
    seg = (u[::2, ::2] >= 12).astype(np.int64).ravel()
    for step, joined in ((0.0, True), (0.02, False)):
        view, pts = _view_of(0.5 - 0.0005 * u - step * (u >= 12))
        pairs, cont, jump = _border_continuity(seg, pts, [view], p)
        assert pairs.tolist() == [[0, 1]]
        assert (cont[0], jump[0]) == ((120.0, 0.0) if joined else (0.0, 120.0))
        out = _join_seen_continuous(seg, pts, [view], p)
        assert (len(np.unique(out)) == 1) == joined


def test_a_scene_of_small_parts_keeps_them_and_a_large_part_beside_them_does_not():
    """The smallest object follows the scene (``min_object_fraction``): three 14 mm cubes show about 130
    vertices each, fewer than the 150 a heap of hand-sized parts needs; alone they are three objects (none
    with the fixed floor), beside a 60 mm box the floor is 150 again and only the box is one."""
    e = 0.014
    cubes = [
        _box((e, e, e), (x, y, e / 2), i + 1)
        for i, (x, y) in enumerate(((-0.04, 0), (0, 0.03), (0.04, -0.01)))
    ]
    heap = Heap(objects=tuple(cubes))
    _, merged, truth = _run(heap, np.random.default_rng(4))
    assert (np.bincount(truth[truth > 0])[1:] < SegmentParams().min_object_vertices).all()
    seg = segment(merged.mesh, base_z=0.0, views=merged.surfaces)
    assert len(seg.objects) == 3
    assert sorted(int(np.bincount(truth[o.vertex_ids]).argmax()) for o in seg.objects) == [1, 2, 3]
    sc = segmentation_scores(seg.labels, truth)
    assert sc["purity"] > 0.98 and sc["coverage"] > 0.9
    fixed = segment(merged.mesh, SegmentParams(min_object_fraction=0.0), base_z=0.0, views=merged.surfaces)
    assert len(fixed.objects) == 0
    heap = Heap(objects=(*cubes, _box((0.06, 0.05, 0.04), (0.0, -0.06, 0.02), 4)))
    _, merged, truth = _run(heap, np.random.default_rng(4))
    seg = segment(merged.mesh, base_z=0.0, views=merged.surfaces)
    assert len(seg.objects) == 1 and np.bincount(truth[seg.objects[0].vertex_ids]).argmax() == 4
    with pytest.raises(ValueError, match="min_object_fraction"):
        SegmentParams(min_object_fraction=1.5)
