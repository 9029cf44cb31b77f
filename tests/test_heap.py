"""Heap generator: deterministic, graspable sizes, objects rest and touch without interpenetrating."""

import numpy as np
import pytest
import trimesh
from standin_parts import Part, piece

from graspsearch.heap import (
    KINDS,
    Heap,
    HeapObject,
    HeapParams,
    make_heap,
    make_heap_of,
    sample_surface,
    settle_report,
    support_pairs,
)


@pytest.fixture(scope="module")
def heap() -> Heap:
    return make_heap(7, np.random.default_rng(11))


def test_same_seed_same_heap_other_seed_other_heap(heap):
    again = make_heap(7, np.random.default_rng(11))
    other = make_heap(7, np.random.default_rng(12))
    assert [o.kind for o in again.objects] == [o.kind for o in heap.objects]
    for a, b in zip(heap.objects, again.objects, strict=True):
        assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and np.array_equal(a.mesh.faces, b.mesh.faces)
    assert not all(
        a.mesh.vertices.shape == b.mesh.vertices.shape and np.allclose(a.mesh.vertices, b.mesh.vertices)
        for a, b in zip(heap.objects, other.objects, strict=True)
    )


def test_ids_kinds_and_graspable_sizes(heap):
    assert [o.id for o in heap.objects] == list(range(1, 8))
    assert heap.base_z == 0.0
    for o in heap.objects:
        assert o.kind in KINDS
        assert o.mesh.is_watertight and o.mesh.volume > 0
        # widths between parallel planes over many directions: an 8 cm gripper closes on the narrowest
        d = np.random.default_rng(0).standard_normal((4000, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        proj = np.asarray(o.mesh.vertices) @ d.T
        width = proj.max(axis=0) - proj.min(axis=0)
        assert 0.005 < width.min() <= 0.07 + 1e-3, (o.kind, width.min())
        assert width.max() <= 0.10 * np.sqrt(3) + 1e-6


def test_objects_rest_on_the_plane_or_on_each_other_and_do_not_interpenetrate(heap):
    rng = np.random.default_rng(0)
    pts = {
        o.id: sample_surface(np.asarray(o.mesh.vertices), np.asarray(o.mesh.faces), 1500, rng)
        for o in heap.objects
    }
    for o in heap.objects:
        zmin = o.mesh.vertices[:, 2].min()
        assert zmin >= heap.base_z - 1e-9
        on_plane = zmin - heap.base_z < 1e-3
        gaps = []
        for p in heap.objects:
            if p.id == o.id:
                continue
            sd = trimesh.proximity.signed_distance(p.mesh, pts[o.id])  # > 0 inside p
            assert sd.max() < 1e-3, f"object {o.id} enters object {p.id} by {sd.max() * 1e3:.2f} mm"
            gaps.append(-sd.max())
        assert on_plane or min(gaps) < 2e-3, f"object {o.id} floats {zmin:.4f} m above the plane"


def test_heaps_stack_and_touch():
    stacked = touching = 0
    for seed in range(3):
        h = make_heap(6, np.random.default_rng(seed))
        stacked += sum(o.mesh.vertices[:, 2].min() > 0.005 for o in h.objects)
        for i, a in enumerate(h.objects):
            va, fa = np.asarray(a.mesh.vertices), np.asarray(a.mesh.faces)
            pa = sample_surface(va, fa, 400, np.random.default_rng(i))
            for b in h.objects[i + 1 :]:
                d = np.abs(trimesh.proximity.signed_distance(b.mesh, pa)).min()
                touching += d < 2e-3
    assert stacked >= 1 and touching >= 3


def test_scene_mesh_and_face_labels(heap):
    sm = heap.scene_mesh()
    assert len(sm.faces) == sum(len(o.mesh.faces) for o in heap.objects)
    lab = heap.face_labels()
    assert len(lab) == len(sm.faces) and set(lab.tolist()) == set(range(1, 8))
    assert heap.scene_mesh() is sm  # cached


def test_bad_arguments_name_the_field():
    with pytest.raises(ValueError, match="n_objects"):
        make_heap(0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng"):
        make_heap(2, 0)
    with pytest.raises(ValueError, match="kinds"):
        HeapParams(kinds=("teapot",))
    with pytest.raises(ValueError, match="sizes"):
        HeapParams(size_min=0.08, size_max=0.07)
    h = make_heap(2, np.random.default_rng(0), params=HeapParams(kinds=("box",)))
    assert [o.kind for o in h.objects] == ["box", "box"]


# -- heaps of any parts, settled by physics --------------------------------------------------------------


def _parts():
    return [
        Part(
            "cross", "cross", [piece((0.07, 0.022, 0.02), (0, 0, 0)), piece((0.022, 0.07, 0.02), (0, 0, 0))]
        ),
        Part(
            "L", "L", [piece((0.06, 0.02, 0.03), (0.02, 0, 0)), piece((0.02, 0.05, 0.03), (0, 0.015, 0.0))]
        ),
        Part("plate", "plate", [piece((0.06, 0.05, 0.004), (0, 0, 0))]),
        [trimesh.creation.cylinder(radius=0.02, height=0.05, sections=24)],  # a plain sequence of pieces
        trimesh.creation.icosphere(subdivisions=2, radius=0.02),  # a single convex mesh
    ]


@pytest.fixture(scope="module")
def settled_heap():
    return make_heap_of(_parts(), 5, np.random.default_rng(2))


def test_make_heap_of_settles_the_parts_into_a_heap(settled_heap):
    heap, res = settled_heap
    assert isinstance(heap, Heap) and [o.id for o in heap.objects] == [1, 2, 3, 4, 5]
    assert sorted(o.name for o in heap.objects) == ["L", "cross", "mesh4", "part3", "plate"]
    assert res.at_rest and res.max_penetration < 1e-3 and res.min_height > -1e-3
    for o in heap.objects:
        # the true mesh is the settled pieces concatenated (a multi-body mesh, as the judge expects)
        assert len(o.mesh.faces) == sum(len(q.faces) for q in o.pieces)
        np.testing.assert_array_equal(o.mesh.vertices, np.vstack([q.vertices for q in o.pieces]))
        assert o.mesh.vertices[:, 2].min() > heap.base_z - 1e-3
    rep = settle_report(res)
    assert rep["at_rest"] is True and rep["max_penetration_mm"] < 1.0
    assert rep["max_speed_mm_s"] == pytest.approx(1e3 * res.max_speed.max(), rel=1e-12)
    assert rep["max_spin_rad_s"] == pytest.approx(res.max_spin.max(), rel=1e-12)
    assert res.max_spin.shape == (5,) and np.isfinite(res.max_spin).all() and (res.max_spin >= 0).all()
    # the sensors render it as any heap: every object is seen, with its own id
    from graspsearch.sensors import simulate_views

    labels = np.concatenate([lab.ravel() for _, lab in simulate_views(heap, np.random.default_rng(0))])
    counts = np.bincount(labels[labels > 0], minlength=6)
    assert (counts[1:] > 200).all()


def test_make_heap_of_is_deterministic_and_checks_its_input(settled_heap):
    heap, _ = settled_heap
    again, _ = make_heap_of(_parts(), 5, np.random.default_rng(2))
    for a, b in zip(heap.objects, again.objects, strict=True):
        assert a.name == b.name and np.array_equal(a.mesh.vertices, b.mesh.vertices)
    with pytest.raises(ValueError, match="more than the 5 parts"):
        make_heap_of(_parts(), 6, np.random.default_rng(0))
    with pytest.raises(ValueError, match="n_objects"):
        make_heap_of(_parts(), 0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng"):
        make_heap_of(_parts(), 2, 7)
    with pytest.raises(ValueError, match=r"parts\[0\]"):
        make_heap_of([["not a mesh"]], 1, np.random.default_rng(0))


def test_support_pairs_are_the_true_rests_on_relations():
    base = HeapObject(1, piece((0.08, 0.08, 0.02), (0, 0, 0.01)), "box")
    top = HeapObject(2, piece((0.04, 0.04, 0.02), (0.01, 0, 0.03)), "box")  # on 1
    beside = HeapObject(3, piece((0.03, 0.03, 0.03), (0.08, 0, 0.015)), "box")  # touches 1's side
    far = HeapObject(4, piece((0.03, 0.03, 0.03), (-0.2, 0, 0.015)), "box")
    heap = Heap(objects=(base, top, beside, far))
    assert support_pairs(heap) == {(2, 1)}


def _wedge(xz) -> trimesh.Trimesh:
    """A 30 mm deep prism over the triangle ``xz`` (3 (x, z) corners, metres)."""
    return trimesh.convex.convex_hull(np.array([(x, y, z) for x, z in xz for y in (-0.015, 0.015)]))


def test_two_parts_side_by_side_on_the_table_do_not_rest_on_each_other():
    # two wedges on the table, their slopes facing each other and touching at the foot: each one's points
    # lie on the other's upward-facing slope, yet the table carries both, so both are free
    left = HeapObject(1, _wedge([(-0.02, 0), (0.02, 0), (-0.02, 0.03)]), "wedge")
    right = HeapObject(2, _wedge([(0.0205, 0), (0.06, 0), (0.06, 0.03)]), "wedge")
    assert support_pairs(Heap(objects=(left, right))) == set()
    # a box lying across the valley of the slopes rests on each of them
    top = HeapObject(3, piece((0.07, 0.02, 0.01), (0.02025, 0, 0.0315)), "box")  # its ends 0.1-0.4 mm up
    assert support_pairs(Heap(objects=(left, right, top))) == {(3, 1), (3, 2)}
