"""Heap generator: deterministic, graspable sizes, objects rest and touch without interpenetrating."""

import numpy as np
import pytest
import trimesh

from graspsearch.heap import KINDS, Heap, HeapParams, make_heap, sample_surface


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
