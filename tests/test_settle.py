"""Settling by physics: objects of convex pieces come to rest on the plane, stacked, without overlapping."""

import time
import warnings

import numpy as np
import pytest
import trimesh

from graspsearch.bench.objectset import default_objects_dir
from graspsearch.settle import SettleParams, net_motion_at_rest, penetration_depths, settle


def _box(extents, centre) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


def letters() -> list[list[trimesh.Trimesh]]:
    """A cross, a T, an L (two overlapping boxes each), a 4 mm plate, a cylinder and a block."""
    return [
        [_box((0.07, 0.022, 0.02), (0, 0, 0)), _box((0.022, 0.07, 0.02), (0, 0, 0))],
        [_box((0.065, 0.022, 0.025), (0, 0.0215, 0)), _box((0.022, 0.045, 0.025), (0, -0.012, 0))],
        [_box((0.06, 0.02, 0.03), (0.02, 0, 0)), _box((0.02, 0.05, 0.03), (0, 0.015, 0))],
        [_box((0.06, 0.05, 0.004), (0, 0, 0))],
        [trimesh.creation.cylinder(radius=0.02, height=0.05, sections=24)],
        [_box((0.05, 0.04, 0.03), (0.1, 0.1, 0.1))],
    ]


@pytest.fixture(scope="module")
def settled():
    objs = letters() + letters()[:2]  # 8 objects
    t0 = time.perf_counter()
    res = settle(objs, np.random.default_rng(6))
    return objs, res, time.perf_counter() - t0


def _signed_inside(points: np.ndarray, piece: trimesh.Trimesh) -> np.ndarray:
    """Depth inside a closed piece (positive inside), by trimesh's own signed distance."""
    return trimesh.proximity.signed_distance(piece, points)


def test_every_object_at_rest_above_the_table_without_interpenetration(settled):
    objs, res, seconds = settled
    assert res.at_rest and res.sim_time < SettleParams().max_time
    assert (res.max_speed < SettleParams().rest_linear).all()
    assert res.poses.shape == (8, 4, 4) and len(res.meshes) == len(res.pieces) == 8
    low = np.array([m.vertices[:, 2].min() for m in res.meshes])
    assert low.min() > -0.001 and res.min_height > -0.001
    assert seconds < 5.0  # a heap of 8 in a second or two on a quiet core
    # independent of the engine and of penetration_depths: trimesh's signed distance of sampled points
    rng = np.random.default_rng(0)
    worst = 0.0
    for i, mi in enumerate(res.meshes):
        pts, _ = trimesh.sample.sample_surface(mi, 1500, seed=int(rng.integers(1000)))
        for j, pieces in enumerate(res.pieces):
            if i != j:
                worst = max(worst, max(float(_signed_inside(pts, q).max()) for q in pieces))
    assert worst < 0.001
    assert res.max_penetration < 0.001
    # a heap, not a scatter: something rests on something else and all lie within 15 cm of the centre
    centres = np.array([m.bounds.mean(axis=0) for m in res.meshes])
    assert np.linalg.norm(centres[:, :2], axis=1).max() < 0.15
    assert (low > 0.003).sum() >= 2  # objects stacked on others


def test_pieces_keep_their_shape_and_the_poses_map_them(settled):
    objs, res, _ = settled
    for obj, pieces, pose in zip(objs, res.pieces, res.poses, strict=True):
        c = np.vstack([q.vertices for q in obj]).mean(axis=0)
        for q0, q in zip(obj, pieces, strict=True):
            moved = (np.asarray(q0.vertices) - c) @ pose[:3, :3].T + pose[:3, 3]
            np.testing.assert_allclose(q.vertices, moved, atol=1e-9)
            assert abs(q.volume - q0.volume) < 1e-12
        np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-9)


def test_same_rng_same_heap_other_rng_other_heap(settled):
    objs, res, _ = settled
    again = settle(objs, np.random.default_rng(6))
    np.testing.assert_array_equal(again.poses, res.poses)
    other = settle(objs, np.random.default_rng(7))
    assert not np.allclose(other.poses, res.poses)


def test_a_settled_plate_lies_flat():
    plate = letters()[3]
    for seed in range(3):
        res = settle([plate], np.random.default_rng(seed))
        z = res.meshes[0].vertices[:, 2]
        assert res.at_rest
        assert -0.0005 < z.min() < 0.0005 and 0.0035 < z.max() < 0.0045  # 4 mm thick, flat on z = 0
        assert abs(res.poses[0, 2, 2]) > np.cos(np.radians(2.0))  # its thin axis vertical


def test_penetration_depths_measures_overlap():
    a = [_box((0.04, 0.04, 0.04), (0, 0, 0))]
    b = [_box((0.04, 0.04, 0.04), (0.037, 0, 0))]  # 3 mm overlap along x
    d = penetration_depths([a, b], np.random.default_rng(0))
    assert d.shape == (2, 2) and d[0, 0] == d[1, 1] == 0.0
    assert 0.0014 < d[0, 1] <= 0.003 + 1e-9 and 0.0014 < d[1, 0] <= 0.003 + 1e-9
    apart = penetration_depths([a, [_box((0.04, 0.04, 0.04), (0.05, 0, 0))]], np.random.default_rng(0))
    assert apart.max() == 0.0


def _turned(poses: np.ndarray, axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    r = np.eye(3)
    i, j = [a for a in range(3) if a != axis]
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    out = poses.copy()
    out[:, :3, :3] = poses[:, :3, :3] @ r
    return out


def test_net_motion_over_the_window_is_judged_by_the_rest_speeds():
    p = SettleParams()  # 5 mm/s and 0.05 rad/s
    rng = np.random.default_rng(1)
    first = np.repeat(np.eye(4)[None], 3, axis=0)
    first[:, :3, 3] = rng.uniform(-0.05, 0.05, (3, 3))
    dt = 0.2  # 1 mm and 0.01 rad allowed

    def shifted(dx: float) -> np.ndarray:
        out = first.copy()
        out[1, 0, 3] += dx
        return out

    jitter = [shifted(1e-5 * (-1) ** i) for i in range(11)]  # vibrating in place
    assert net_motion_at_rest([first, *jitter], dt, p)
    assert net_motion_at_rest([first, shifted(0.0009)], dt, p)
    assert not net_motion_at_rest([first, shifted(0.0011)], dt, p)  # 5.5 mm/s on average
    # rocking out 2 mm and back: where it ends is where it began, yet it is not at rest
    rock = [shifted(0.002 * np.sin(np.pi * i / 10)) for i in range(11)]
    assert abs(rock[-1][1, 0, 3] - first[1, 0, 3]) < 1e-9 and not net_motion_at_rest(rock, dt, p)
    assert net_motion_at_rest([first, _turned(first, 2, 0.009)], dt, p)
    assert not net_motion_at_rest([first, _turned(first, 0, 0.012), first], dt, p)


def test_a_heap_still_moving_at_max_time_runs_on_until_it_is_at_rest():
    """Past ``max_time`` a heap that still moves is simulated on (to ``max_time_moving``), not cut off in
    motion; one at rest by then ends there, as before."""
    objs = letters()[:3]
    free = settle(objs, np.random.default_rng(6))  # at rest after about 1.3 s
    assert free.at_rest and 1.0 < free.sim_time < SettleParams().max_time
    late = settle(objs, np.random.default_rng(6), SettleParams(max_time=0.4))
    assert late.at_rest and 1.0 < late.sim_time < 1.5
    assert np.abs(late.poses - free.poses).max() < 1e-6  # the same rest, not a heap stopped in flight
    cut = settle(objs, np.random.default_rng(6), SettleParams(max_time=0.4, max_time_moving=0.4))
    assert not cut.at_rest and cut.sim_time == pytest.approx(0.4)
    assert cut.max_speed.max() > 10 * SettleParams().rest_linear


SHARED = default_objects_dir()


@pytest.mark.skipif(SHARED is None, reason="the shared object set ../shared/objects is not beside the repo")
def test_a_heap_whose_body_vibrates_in_place_is_at_rest():
    """Seed 0's heap 1 of the benchmark: after 8 s one blob still moves at 2.5 mm/s or turns faster than
    0.05 rad/s at each instant, yet it is where it was to 0.01 mm (the engine's contacts chatter)."""
    from graspsearch.bench.heaps import object_set
    from graspsearch.heap import make_heap_of

    rng = np.random.default_rng([0, 1])
    _, res = make_heap_of(object_set(None), int(rng.integers(4, 9)), rng)
    assert res.sim_time == pytest.approx(SettleParams().max_time)  # the speeds never all fell below
    assert res.max_speed.max() > 1e-3 and res.at_rest


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="at least one object"):
        settle([], np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"objects\[0\]\[0\] must be a trimesh"):
        settle([["box"]], np.random.default_rng(0))
    flat = trimesh.Trimesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]]), [[0, 1, 2], [1, 3, 2]])
    with pytest.raises(ValueError, match="flat"):
        settle([[flat]], np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"objects\[0\] must be a mesh or a sequence"):
        settle([3], np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"objects\[1\]\[0\] is not convex.*physical_pieces"):
        settle([letters()[0], [_bowl()]], np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng"):
        settle(letters()[:1], 3)
    with pytest.raises(ValueError, match="settle.timestep"):
        SettleParams(timestep=0.0)
    with pytest.raises(ValueError, match="max_time_moving must be a finite number >= max_time, got 5.0"):
        SettleParams(max_time_moving=5.0)


def _bowl() -> trimesh.Trimesh:
    """One closed, non-convex body: a bowl 100 mm wide and 40 mm tall, walls and floor 6 mm thick."""
    outer = trimesh.creation.cylinder(radius=0.05, height=0.04, sections=48)
    inner = trimesh.creation.cylinder(radius=0.044, height=0.04, sections=48)
    inner.apply_translation([0, 0, 0.006])
    return outer.difference(inner)


@pytest.fixture(scope="module")
def bowl_cut():
    from graspsearch.settle import physical_pieces

    bowl = _bowl()
    return bowl, physical_pieces(bowl)


def test_a_body_that_is_not_convex_is_cut_into_convex_pieces_that_cover_it_closely(bowl_cut):
    from graspsearch.settle import convex_pieces, physical_pieces

    bowl, (pieces, surface) = bowl_cut
    assert not bowl.is_convex and len(pieces) >= 8
    assert all(p.is_convex and p.is_watertight for p in pieces)
    assert surface is not None and len(surface.faces) == len(bowl.faces)
    assert np.allclose(surface.vertices, bowl.vertices)
    # the pieces reach at most a millimetre outside the bowl ...
    on_pieces = np.vstack([p.sample(400, seed=1) for p in pieces])
    assert trimesh.proximity.signed_distance(bowl, on_pieces).min() > -1.0e-3
    # ... and every point of the bowl lies in one of them (they cover it: no hollow in the engine's bowl)
    on_bowl = bowl.sample(3000, seed=2)
    depth_in_any = np.max([trimesh.proximity.signed_distance(p, on_bowl) for p in pieces], axis=0)
    assert depth_in_any.min() > -1e-4
    # the cavity stays open: the middle of the bowl, 10 mm above its floor, is in no piece
    assert not any(p.contains([[0.0, 0.0, -0.004]])[0] for p in pieces)
    # convex bodies are kept as they are, and an object of only such bodies needs no surface of its own
    box = trimesh.creation.box(extents=(0.02, 0.03, 0.04))
    assert convex_pieces(box)[0] is box
    assert physical_pieces([box, box.copy()])[1] is None
    # ... turned outwards when wound inside out
    inside_out = box.copy()
    inside_out.invert()
    (piece,), surface = physical_pieces(inside_out)
    assert surface is None and piece.volume == pytest.approx(box.volume)
    assert convex_pieces(inside_out)[0].volume == pytest.approx(box.volume)


def test_a_decomposition_that_takes_too_long_is_stopped_and_the_body_is_its_hull(tmp_path, monkeypatch):
    import subprocess
    import time
    import warnings

    import graspsearch.settle as settle

    bowl = _bowl()
    started = []

    def slow(*args, **kwargs):  # a CoACD that never ends: the child is stopped at the time limit
        started.append(time.perf_counter())
        raise subprocess.TimeoutExpired(args[0], kwargs["timeout"])

    monkeypatch.setattr(subprocess, "run", slow)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        (piece,) = settle.convex_pieces(bowl, timeout=0.5, cache_dir=tmp_path)
    assert len(started) == 1
    assert piece.is_convex and piece.volume == pytest.approx(bowl.convex_hull.volume)
    assert any("took more than 0.5 s and was stopped" in str(w.message) for w in caught)
    # kept under that time limit: the next load asks CoACD nothing
    (again,) = settle.convex_pieces(bowl, timeout=0.5, cache_dir=tmp_path)
    assert len(started) == 1 and again.volume == pytest.approx(piece.volume)
    for bad in ({"timeout": 0}, {"max_pieces": 0}):
        with pytest.raises(ValueError, match="need timeout > 0 and max_pieces -1 or >= 1"):
            settle.convex_pieces(bowl, **bad)


def test_a_real_decomposition_runs_in_a_process_of_its_own_and_is_stopped_in_time(bowl_cut):
    import time
    import warnings

    from graspsearch.settle import convex_pieces

    bowl, (pieces, _) = bowl_cut  # cut by the child process, within the default time limit
    assert len(pieces) >= 8 and all(p.is_convex for p in pieces)
    t = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        (hull,) = convex_pieces(bowl, timeout=0.05)  # far less than the 2 s it needs: killed
    assert time.perf_counter() - t < 2.0
    assert hull.volume == pytest.approx(bowl.convex_hull.volume)
    assert any("was stopped" in str(w.message) for w in caught)


def test_an_open_body_is_closed_or_taken_as_its_hull():
    from graspsearch.settle import convex_pieces, physical_pieces

    # a bowl's outer wall and floor without its rim and inside: a hemisphere, open at the top
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    shell = sphere.submesh([np.flatnonzero(sphere.triangles_center[:, 2] < 0.005)], append=True)
    assert not shell.is_watertight
    (piece,) = convex_pieces(shell)  # bounds no solid: its hull, at once
    assert piece.is_convex and piece.volume == pytest.approx(shell.convex_hull.volume)
    pieces, surface = physical_pieces(shell)
    assert len(surface.faces) == len(shell.faces)  # the open surface is what the heap shows and judges
    # a closed box with one face missing is closed again: a convex piece of the box's own volume
    box = trimesh.creation.box(extents=(0.02, 0.03, 0.04))
    holed = box.submesh([np.arange(1, len(box.faces))], append=True)
    assert not holed.is_watertight
    (piece,) = convex_pieces(holed)
    assert piece.is_watertight and piece.volume == pytest.approx(box.volume)


def test_bodies_without_volume_are_shown_but_not_collided_and_a_sheet_is_refused():
    from graspsearch.settle import physical_pieces

    box = trimesh.creation.box(extents=(0.02, 0.03, 0.04))
    sliver = trimesh.Trimesh([[0.03, 0, 0], [0.031, 0, 0], [0.03, 0.001, 0]], [[0, 1, 2]])  # a scan's debris
    sheet = trimesh.Trimesh(box.vertices * [1, 1, 0], box.faces)  # the box pressed flat: one plane
    (piece,), surface = physical_pieces([box, sliver])
    assert piece is box  # the engine collides the box alone
    assert surface is not None and len(surface.faces) == len(box.faces) + 1  # the heap shows both
    with pytest.raises(ValueError, match="no body of the 2 has volume.*sheet"):
        physical_pieces([sliver, sheet])
    # a closed speck (a triangle and its back: watertight, no volume) passes without numpy's 0 / 0 warning
    speck = trimesh.Trimesh(sliver.vertices, [[0, 1, 2], [0, 2, 1]], process=False)
    assert speck.is_watertight
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (piece,), surface = physical_pieces([box, speck])
    assert piece is box and len(surface.faces) == len(box.faces) + 2


def test_a_ball_dropped_into_a_bowl_comes_to_rest_on_its_floor(bowl_cut):
    """With the bowl's hull as its shape the ball would stop at the rim's height (or roll off to the table),
    40 mm up; with its convex pieces it falls inside, onto the 6 mm floor."""
    from graspsearch.bench.objectset import Part
    from graspsearch.heap import make_heap_of

    bowl, (pieces, surface) = bowl_cut
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.01)
    parts = [Part("bowl", "mesh", pieces, surface), Part("ball", "mesh", (ball,))]
    heap, res = make_heap_of(parts, 2, np.random.default_rng(5))
    assert [o.name for o in heap.objects] == ["bowl", "ball"]  # the bowl fell first ...
    assert res.poses[0][2, 2] > 0.99  # ... and upright: what makes this seed the case to test
    assert res.at_rest and res.max_penetration < 5e-4
    b, s = heap.objects
    # the heap's bowl is its true surface, moved rigidly (not the pieces)
    assert len(b.mesh.faces) == len(bowl.faces) and len(b.pieces) == len(pieces)
    assert b.mesh.volume == pytest.approx(bowl.volume, rel=1e-9)
    floor_top = float(b.mesh.vertices[:, 2].min()) + 0.006
    assert float(s.mesh.vertices[:, 2].min()) == pytest.approx(floor_top, abs=1e-3)
    axis_xy = np.asarray(b.mesh.bounds).mean(axis=0)[:2]
    assert np.linalg.norm(np.asarray(s.mesh.centroid)[:2] - axis_xy) < 0.044 - 0.01


def test_make_heap_of_cuts_a_mesh_that_is_not_convex_and_keeps_its_surface():
    from graspsearch.heap import make_heap_of

    ell = trimesh.boolean.union(
        [_box((0.06, 0.02, 0.015), (0, 0, 0)), _box((0.02, 0.05, 0.015), (0.02, 0.015, 0))]
    )
    assert ell.is_watertight and not ell.is_convex
    block = _box((0.03, 0.03, 0.03), (0, 0, 0))
    heap, res = make_heap_of([ell, block], 2, np.random.default_rng(1))
    by_name = {o.name: o for o in heap.objects}
    cut = by_name["mesh0"]
    assert len(cut.pieces) >= 2 and all(p.is_convex for p in cut.pieces)
    assert len(cut.mesh.faces) == len(ell.faces) and cut.mesh.volume == pytest.approx(ell.volume, rel=1e-9)
    assert len(by_name["mesh1"].pieces) == 1  # the block is convex: its own piece, and its own mesh
    assert res.at_rest and res.max_penetration < 5e-4


def test_simulated_views_of_a_heap_of_parts_are_of_a_settled_heap_of_them():
    """What ``graspsearch sensors --parts DIR`` publishes: a settled heap of the parts, seen by the rig."""
    from graspsearch.bench.objectset import Part
    from graspsearch.sensors import simulated_views

    parts = [
        Part("brick", "mesh", (_box((0.05, 0.03, 0.02), (0, 0, 0)),)),
        Part("cube", "mesh", (_box((0.03,) * 3, (0, 0, 0)),)),
    ]
    heap, views = simulated_views(4, 3, parts)  # more objects than parts: drawn again
    assert len(heap.objects) == 3 and {o.name for o in heap.objects} <= {"brick", "cube"}
    assert len(views) == 3 and all(v.depth.shape == (480, 640) for v in views)
    assert min(float(np.asarray(o.mesh.vertices)[:, 2].min()) for o in heap.objects) == pytest.approx(
        0.0, abs=5e-4
    )
    again, _ = simulated_views(4, 3, parts)
    pairs = zip(heap.objects, again.objects, strict=True)
    assert all(np.array_equal(a.mesh.vertices, b.mesh.vertices) for a, b in pairs)  # deterministic


def test_a_decomposition_is_kept_in_the_cache_and_read_back(tmp_path, monkeypatch):
    import graspsearch.settle as settle
    from graspsearch.settle import convex_pieces

    ell = trimesh.boolean.union(
        [_box((0.06, 0.02, 0.015), (0, 0, 0)), _box((0.02, 0.05, 0.015), (0.02, 0.015, 0))]
    )
    first = convex_pieces(ell, cache_dir=tmp_path / "pieces")
    assert len(list((tmp_path / "pieces").glob("*.npz"))) == 1

    def no_run(*args, **kwargs):
        raise AssertionError("the cached decomposition was not used")

    monkeypatch.setattr(settle, "_cut_in_time", no_run)  # the decomposition's own process
    again = convex_pieces(ell, cache_dir=tmp_path / "pieces")
    assert len(again) == len(first)
    assert all(np.array_equal(a.vertices, b.vertices) for a, b in zip(first, again, strict=True))
    with pytest.raises(AssertionError, match="not used"):  # other parameters: another entry
        convex_pieces(ell, cache_dir=tmp_path / "pieces", threshold=0.03)
