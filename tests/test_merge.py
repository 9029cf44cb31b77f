"""Merging: lower error in the overlaps, more coverage, data points on their rays, bad views rejected."""

import dataclasses

import numpy as np
import pytest

from graspsearch.bench.scene import SceneBenchParams, score_scene, truth_labels, workspace
from graspsearch.heap import make_heap
from graspsearch.merge import MergeParams, merge_views
from graspsearch.rangeview import RangeView
from graspsearch.segment import scene_objects
from graspsearch.sensors import simulate_views
from graspsearch.triangulate import triangulate


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(5)
    heap = make_heap(4, rng)
    rendered = simulate_views(heap, rng)
    return heap, [v for v, _ in rendered], [lab for _, lab in rendered]


@pytest.fixture(scope="module")
def merged(scene):
    heap, views, _ = scene
    return merge_views(views, MergeParams(workspace=workspace(heap, 0.2)))


def _scores(scene, params, views=None):
    heap, scene_views, labels = scene
    views = scene_views if views is None else views
    mp = dataclasses.replace(params, workspace=workspace(heap, 0.2))
    seg, m = scene_objects(views, merge_params=mp)
    return score_scene(heap, np.random.default_rng(0), SceneBenchParams(), m, seg, labels)


def test_merging_three_noisy_views_lowers_the_error_in_overlaps_and_covers_more(scene):
    r = _scores(scene, MergeParams())
    assert r["merged_rms_mm"] <= 0.75 * r["view_rms_mm"], r
    assert r["merged_coverage"] > r["view_coverage"], r


def test_without_fusion_the_overlaps_keep_the_single_view_error(scene):
    fused = _scores(scene, MergeParams())
    raw = _scores(scene, MergeParams(fuse=False))
    assert raw["merged_rms_mm"] > 1.3 * fused["merged_rms_mm"]
    assert raw["merged_rms_mm"] > 0.8 * raw["view_rms_mm"]


def test_merged_vertices_are_data_points_on_their_viewing_rays(scene, merged):
    _, views, _ = scene
    v = merged.mesh.vertices
    for j, view in enumerate(views):
        sel = merged.source_view == j
        h, w = view.shape
        pix = merged.source_pixel[sel]
        d = np.stack([(pix % w - view.cx) / view.fx, (pix // w - view.cy) / view.fy, np.ones(len(pix))], 1)
        d = d @ view.world_M_sensor[:3, :3].T
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        rel = v[sel] - view.origin
        off_ray = np.linalg.norm(np.cross(rel, d), axis=1)
        assert off_ray.max() < 1e-9
        # ... moved along the ray by at most a few sigma of the sensor
        z = view.depth.reshape(-1)[pix].astype(np.float64)
        orig = view.points_world().reshape(-1, 3)[pix]
        assert (np.linalg.norm(v[sel] - orig, axis=1) <= 5 * view.noise.sigma(z) + 1e-9).all()


def test_overlapping_points_are_merged_once_and_normals_point_outwards(scene, merged):
    _, views, _ = scene
    surfaces = merged.surfaces
    total = sum(s.n_vertices for s in surfaces)
    later_overlap = sum(int((merged.surface_seen[j] > 1).sum()) for j in range(1, len(surfaces)))
    assert merged.mesh.n_vertices <= total - 0.8 * later_overlap
    assert merged.n_seen.max() == 3 and (merged.n_seen >= 1).all()
    origins = np.stack([views[j].origin for j in merged.source_view])
    facing = np.einsum("ij,ij->i", merged.mesh.normals, origins - merged.mesh.vertices)
    assert (facing > 0).mean() > 0.995
    assert np.allclose(merged.corrections, np.eye(4))
    assert set(merged.timings_ms) >= {"fuse", "retriangulate", "mesh", "total"}


def test_icp_recovers_a_perturbed_pose(scene):
    heap, views, _ = scene
    c, s = np.cos(np.radians(0.6)), np.sin(np.radians(0.6))
    err = np.eye(4)
    err[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    err[:3, 3] = [0.003, -0.002, 0.001]
    v1 = views[1]
    bad = RangeView.create(
        v1.depth,
        v1.fx,
        v1.fy,
        v1.cx,
        v1.cy,
        err @ v1.world_M_sensor,
        v1.sensor_id,
        v1.seq,
        v1.stamp,
        v1.noise,
    )
    res = merge_views(
        [views[0], bad, views[2]], MergeParams(workspace=workspace(heap, 0.2), icp=True, base_z=0.0)
    )
    fixed = res.corrections[1] @ err  # should be the identity
    assert np.linalg.norm(fixed[:3, 3]) < 0.0005
    ang = np.degrees(np.arccos(np.clip((np.trace(fixed[:3, :3]) - 1) / 2, -1, 1)))
    assert ang < 0.15
    # the merged surface then covers the true surfaces as with the true poses; without ICP it does not
    true = _scores(scene, MergeParams())["merged_coverage"]
    fixed_cov = _scores(scene, MergeParams(icp=True, base_z=0.0), [views[0], bad, views[2]])[
        "merged_coverage"
    ]
    off_cov = _scores(scene, MergeParams(), [views[0], bad, views[2]])["merged_coverage"]
    assert fixed_cov >= 0.98 * true and off_cov < 0.95 * true
    assert np.allclose(res.corrections[0], np.eye(4))


def test_bad_view_sets_raise_naming_the_problem(scene):
    _, views, _ = scene
    with pytest.raises(ValueError, match="no views"):
        merge_views([])
    with pytest.raises(ValueError, match="at most 3"):
        merge_views(views + [views[0]])
    with pytest.raises(ValueError, match="same sensor_id 'sensor0' and seq 0"):
        merge_views([views[0], views[0]])
    with pytest.raises(ValueError, match="views\\[1\\] must be a RangeView"):
        merge_views([views[0], np.zeros((4, 4))])
    with pytest.raises(ValueError, match="no surface inside the workspace"):
        merge_views([triangulate(views[0])], MergeParams(workspace=(5, 6, 5, 6, 5, 6)))
    with pytest.raises(ValueError, match="max_views"):
        MergeParams(max_views=0)


def test_a_single_view_merges_to_its_own_surface(scene):
    heap, views, labels = scene
    one = merge_views([views[2]], MergeParams(workspace=workspace(heap, 0.2)))
    s = triangulate(views[2], workspace=workspace(heap, 0.2))
    assert one.mesh.n_vertices == s.n_vertices and (one.n_seen == 1).all()
    assert np.allclose(one.mesh.vertices, s.vertices)
    assert (truth_labels(one, [labels[2]]) == labels[2].reshape(-1)[s.pixel]).all()


def test_dense_points_are_the_pixels_behind_each_vertex_on_the_true_surface(scene, merged):
    from graspsearch.merge import dense_points

    heap, views, labels = scene
    truth = truth_labels(merged, labels)
    obj = heap.objects[0]
    ids = np.flatnonzero(truth == obj.id)
    pts, owner = dense_points(merged, ids)
    # at stride 2 each vertex stands for a 2 x 2 block of pixels: up to 4 points, its own pixel included,
    # fewer only where the block leaves the image, has no return or crosses a depth jump
    counts = np.bincount(owner, minlength=len(ids))
    assert counts.max() == 4 and counts.min() >= 1 and counts.mean() > 3.5
    # every point lies on the object's true surface within the sensor noise (about 1 mm at 0.6 m), next
    # to the vertex it belongs to
    d = np.abs(obj.mesh.nearest.signed_distance(pts))
    assert np.percentile(d, 99) < 0.004 and np.median(d) < 0.0012
    assert np.linalg.norm(pts - merged.mesh.vertices[ids[owner]], axis=1).max() < 0.01
    empty, none = dense_points(merged, np.zeros(0, dtype=np.int64))
    assert empty.shape == (0, 3) and none.shape == (0,)
