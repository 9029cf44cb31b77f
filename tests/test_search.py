"""The tabu search: reaches q_min on every object, near the global maximum, reproducibly; its rules."""

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse.csgraph as csgraph
from hypothesis import given
from hypothesis import strategies as st

from graspsearch.features import PAPER_QUALITY, QualityParams, quality
from graspsearch.objects import TEST_OBJECTS, box, cylinder
from graspsearch.search import (
    Antipodes,
    CheckTally,
    Placement,
    TabuParams,
    Verdict,
    axis_bin,
    exhaustive_search,
    initial_state,
    jump_points,
    pairs_at_q_min,
    reaches_q_min,
    tabu_search,
)

MESHES = {name: f() for name, f in TEST_OBJECTS.items()}
#: the paper's search on the paper's objects: the spreads chosen on them (Table 1)
PQ = PAPER_QUALITY
Q_MAX = {name: exhaustive_search(m, PQ)[0] for name, m in MESHES.items()}
RANDOM = TabuParams(init="random")
#: the neighbourhood of the paper alone (N(p1) x N(p2) with jump points), without the antipodes and
#: without the fresh starts after refused optima
PLAIN = TabuParams(init="random", antipodal=False, restart_on=())


@pytest.mark.parametrize("name", sorted(MESHES))
def test_twenty_random_starts_reach_q_min_near_the_global_maximum(name):
    mesh = MESHES[name]
    rng = np.random.default_rng(20)
    for _ in range(20):
        res = tabu_search(mesh, PQ, params=RANDOM, rng=rng)
        assert res.status == "ok" and len(res.accepted) == 1
        g = res.accepted[0]
        assert g.q >= 0.95
        assert g.q >= Q_MAX[name] - 0.005
        # the reported q is the quality of the reported pair, and the pair fits the gripper
        assert quality(mesh, [g.i], [g.j], PQ)[0] == pytest.approx(g.q, rel=1e-12)
        assert np.linalg.norm(mesh.vertices[g.i] - mesh.vertices[g.j]) <= 0.08
        assert res.q_best == g.q and res.stats.n_optima >= 1


def test_cog_start_is_the_adjacent_pair_closest_to_the_cog_and_is_fast_on_the_aso():
    mesh = MESHES["aso"]
    a, b = initial_state(mesh, "cog")
    d = np.linalg.norm(mesh.vertices - mesh.cog, axis=1)
    assert a == int(np.argmin(d)) and b in mesh.neighbours(a)
    assert d[b] == d[mesh.neighbours(a)].min()
    res = tabu_search(mesh, PQ)
    assert res.states[0].tolist() == [a, b]
    assert res.status == "ok" and res.n_iter <= 44


def test_same_seed_same_search_and_statistics_are_consistent():
    mesh = MESHES["aso"]
    r1 = tabu_search(mesh, PQ, params=PLAIN, rng=np.random.default_rng(7))
    r2 = tabu_search(mesh, PQ, params=PLAIN, rng=np.random.default_rng(7))
    assert np.array_equal(r1.states, r2.states) and np.array_equal(r1.q, r2.q)
    assert r1.accepted == r2.accepted
    n = mesh.n_vertices
    s = r1.stats
    assert len(r1.states) == s.n_iter + 1 == len(r1.trajectory)
    assert 0 <= s.n_down <= s.n_iter
    assert s.n_down == int(np.sum(np.diff(r1.q) < 0))
    assert s.pairs_fraction == pytest.approx(s.n_pairs / (n * (n - 1) / 2))
    jp = jump_points(mesh)
    biggest = np.diff(jp.nb_indptr).max() ** 2
    assert s.n_iter < s.n_pairs <= s.n_iter * biggest + 1
    # every move goes to a state of the neighbourhood N(p1) x N(p2) of the previous one
    for (a, b), (c, d) in zip(r1.states[:-1], r1.states[1:], strict=True):
        na = jp.nb_indices[jp.nb_indptr[a] : jp.nb_indptr[a + 1]]
        nb = jp.nb_indices[jp.nb_indptr[b] : jp.nb_indptr[b + 1]]
        assert c in na and d in nb
    # q of the trajectory is q of its states
    assert np.allclose(quality(mesh, r1.states[:, 0], r1.states[:, 1], PQ), r1.q, rtol=1e-12)


def test_n_pairs_counts_the_distinct_unordered_pairs_the_search_scored():
    mesh = MESHES["aso"]
    jp = jump_points(mesh)
    res = tabu_search(mesh, PQ, params=PLAIN, rng=np.random.default_rng(3))
    # independently: every state but the last scored N(p1) x N(p2), with jumps while q < q_min
    pairs = set()
    for (a, b), q in zip(res.states[:-1], res.q[:-1], strict=True):
        ptr, idx = (jp.nb_indptr, jp.nb_indices) if q < PLAIN.q_min else (jp.ring_indptr, jp.ring_indices)
        for x in idx[ptr[a] : ptr[a + 1]].tolist():
            pairs.update((min(x, y), max(x, y)) for y in idx[ptr[b] : ptr[b + 1]].tolist() if x != y)
    assert res.n_pairs == len(pairs)
    # and no move went to the state it left or to a pair of one vertex
    assert all(a != b for a, b in res.states.tolist())
    steps = zip(res.states[:-1].tolist(), res.states[1:].tolist(), strict=True)
    assert all(sorted(s) != sorted(t) for s, t in steps)


def test_a_mesh_without_a_valid_pair_is_not_graspable_with_a_reason():
    huge = box(size=(0.2, 0.2, 0.2))  # every opposite pair is wider than the 8 cm opening
    res = tabu_search(huge, params=TabuParams(max_iter=300, screen=False))  # the paper's search
    assert res.status == "not_graspable" and res.accepted == () and not res.screened
    assert res.n_iter == 300 and res.q_best == 0.0
    assert res.rejected["below_q_min"] >= 1 and res.rejected["below_q_min"] == res.stats.n_optima
    assert "q_min=0.95" in res.reason and "300 iterations" in res.reason
    assert f"{res.rejected['below_q_min']} below q min" in res.reason


def test_refused_optima_are_tabu_counted_by_reason_and_the_placement_is_kept():
    mesh = MESHES["box"]
    calls = []
    placements = []

    def check(m, i, j):
        calls.append((i, j))
        if len(calls) <= 2:
            return Verdict(False, "collision", tally=CheckTally(approaches=len(calls)))
        pose = np.eye(4)
        pose[:3, 3] = (m.vertices[i] + m.vertices[j]) / 2
        placements.append(Placement(pose, pose.copy(), 0.05, np.zeros(6), np.zeros(6), -pose[:3, 2]))
        return Verdict(True, placement=placements[-1])

    res = tabu_search(mesh, params=TabuParams(basin_checks=0), check=check)  # one check per optimum
    assert res.status == "ok" and len(calls) == 3
    assert res.rejected["collision"] == 2 and res.rejected["unreachable"] == 0
    assert sum(res.rejected.values()) == res.stats.n_optima - 1
    assert len({frozenset(c) for c in calls}) == 3  # a refused optimum is never offered again
    g = res.accepted[0]
    assert (g.i, g.j) == calls[-1] and len(placements) == 1 and g.placement is placements[0]


def test_a_check_refusing_everything_ends_not_graspable_with_its_reasons():
    never = lambda m, i, j: Verdict(False, "unreachable")  # noqa: E731
    res = tabu_search(MESHES["cylinder"], params=TabuParams(max_iter=200), check=never)
    assert res.status == "not_graspable"
    assert res.rejected["unreachable"] >= 1 and "unreachable" in res.reason


def test_a_check_with_an_unknown_reason_is_refused():
    with pytest.raises(ValueError, match="reason"):
        tabu_search(MESHES["box"], check=lambda m, i, j: Verdict(False, "because"))


def test_k_grasps_are_distinct_and_ranked():
    mesh = MESHES["box"]
    params = TabuParams(k=3)
    res = tabu_search(mesh, params=params)
    assert res.status == "ok" and len(res.accepted) == 3
    qs = [g.q for g in res.accepted]
    assert qs == sorted(qs, reverse=True) and min(qs) >= 0.95
    v = mesh.vertices
    for x in range(3):
        for y in range(x + 1, 3):
            a, b = res.accepted[x], res.accepted[y]
            same = min(
                max(np.linalg.norm(v[a.i] - v[b.i]), np.linalg.norm(v[a.j] - v[b.j])),
                max(np.linalg.norm(v[a.i] - v[b.j]), np.linalg.norm(v[a.j] - v[b.i])),
            )
            assert same >= params.distinct


def test_jump_points_cover_every_vertex_within_three_edges():
    mesh = MESHES["cylinder"]
    jp = jump_points(mesh)
    hops = csgraph.shortest_path(mesh.adjacency().astype(float), unweighted=True)
    for v in range(mesh.n_vertices):
        mine = jp.indices[jp.indptr[v] : jp.indptr[v + 1]]
        assert len(mine) >= 4 and jp.is_jump[mine].all() and v not in mine
        assert hops[v, mine].max() <= 3
        # the neighbourhood is v, its 1-ring and its jump points
        nb = jp.nb_indices[jp.nb_indptr[v] : jp.nb_indptr[v + 1]]
        assert set(nb.tolist()) == {v, *mesh.neighbours(v).tolist(), *mine.tolist()}
    assert jump_points(mesh) is jp  # cached
    assert 0.1 < jp.is_jump.mean() < 0.5  # a resampling, not every vertex


@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.integers(1, 6))
def test_axis_bins_fold_opposite_directions(x, y, z, bins):
    assert axis_bin(x, y, z, bins) == axis_bin(-x, -y, -z, bins)
    assert 0 <= axis_bin(x, y, z, bins) <= 3 * bins * bins


def test_axis_bins_separate_the_coordinate_axes():
    keys = {axis_bin(*e, 3) for e in np.eye(3)}
    assert len(keys) == 3 and axis_bin(0.0, 0.0, 0.0, 3) == 27


def test_exhaustive_search_is_the_maximum_over_all_pairs_whatever_the_chunk():
    mesh = cylinder(scale=0.5)
    i, j = np.triu_indices(mesh.n_vertices, 1)
    q = quality(mesh, i, j)
    k = int(np.argmax(q))
    for chunk in (1, 5000, 1 << 22):
        assert exhaustive_search(mesh, QualityParams(), chunk=chunk) == (q[k], i[k], j[k])


def test_invalid_search_inputs_raise_value_errors_naming_the_field():
    mesh = MESHES["box"]
    with pytest.raises(ValueError, match="init"):
        tabu_search(mesh, init=(3, 3))
    with pytest.raises(ValueError, match="init"):
        tabu_search(mesh, init=(0, mesh.n_vertices))
    with pytest.raises(ValueError, match="rng"):
        tabu_search(mesh, params=RANDOM)
    with pytest.raises(ValueError, match="jump"):
        tabu_search(mesh, jump=jump_points(MESHES["cylinder"]))
    bad = (("q_min", 1.5), ("t", -1), ("l", 0), ("k", 0), ("init", "middle"), ("r_state", -0.1))
    for field, value in bad:
        with pytest.raises(ValueError, match=field):
            replace(TabuParams(), **{field: value})


def test_bench_table1_writes_rows_with_exactly_the_issue_keys(tmp_path, capsys):
    import json

    from graspsearch.cli import main

    out = tmp_path / "t1.json"
    rc = main(["bench", "table1", "--samples", "3", "--spreads", "paper", "--json", str(out)])
    rows = json.loads(out.read_text())
    keys = (
        "object, init, vertices, samples, q_max, q_best_mean, q_best_std, n_iter_mean, n_iter_std, "
        "n_down_mean, n_pairs_pct, ms_median"
    ).split(", ")
    assert [list(r) for r in rows] == [keys] * 8
    assert [(r["object"], r["init"]) for r in rows] == [
        (o, i) for o in ("box", "sphere", "cylinder", "aso") for i in ("random", "cog")
    ]
    assert [r["samples"] for r in rows] == [3, 1] * 4
    for r in rows:
        assert r["q_max"] == pytest.approx(Q_MAX[r["object"]])
        assert r["q_best_mean"] <= r["q_max"] + 1e-12
    printed = capsys.readouterr().out
    assert "paper" in printed and rc == (1 if "FAIL" in printed else 0)


def test_antipodes_are_the_opposite_surface_along_the_inward_normal():
    mesh = MESHES["box"]  # 5 x 6 x 8 cm
    anti = Antipodes(mesh, 0.08)
    v, n = mesh.vertices, mesh.normals
    centre = (v.min(axis=0) + v.max(axis=0)) / 2
    # a vertex in the middle of each side face: its antipode is on the opposite face, straight across
    for axis in (0, 1):
        p = centre.copy()
        p[axis] = v[:, axis].min()
        a = int(np.argmin(np.linalg.norm(v - p, axis=1)))
        b = anti[a]
        assert b >= 0 and anti[a] == b  # remembered
        assert v[b, axis] == pytest.approx(v[:, axis].max())
        assert np.linalg.norm((v[b] - v[a]) - ((v[b] - v[a]) @ n[a]) * n[a]) <= mesh.mean_edge
        assert n[b] @ n[a] < -0.9
    # across the 8 cm height from the bottom: not within the opening
    bottom = int(np.argmin(np.linalg.norm(v - [centre[0], centre[1], 0.0], axis=1)))
    assert Antipodes(mesh, 0.07)[bottom] == -1


def test_with_antipodes_every_move_stays_in_the_neighbourhood_or_goes_to_an_antipode():
    mesh = MESHES["aso"]
    jp = jump_points(mesh)
    anti = Antipodes(mesh, PQ.max_opening)
    res = tabu_search(mesh, PQ, replace(RANDOM, restart_on=()), rng=np.random.default_rng(11))
    for (a, b), (c, d) in zip(res.states[:-1], res.states[1:], strict=True):
        na = set(jp.nb_indices[jp.nb_indptr[a] : jp.nb_indptr[a + 1]].tolist()) | {anti[b]}
        nb = set(jp.nb_indices[jp.nb_indptr[b] : jp.nb_indptr[b + 1]].tolist()) | {anti[a]}
        assert c in na and d in nb


def test_antipodes_reach_across_separate_components():
    # two 3 cm cubes 1 cm apart along y, joined by no edge: the 1-ring never leaves a cube, and the jump
    # points bridge only the 1 cm gap (inner face to inner face, a pair no search moves to); the antipode of
    # a vertex on a cube's outer face is the other cube's outer face 7 cm away
    from graspsearch.mesh import Mesh

    a = box(size=(0.03, 0.03, 0.03))
    v = np.vstack([a.vertices, a.vertices + [0.0, 0.04, 0.0]])
    f = np.vstack([a.faces, a.faces + a.n_vertices])
    two = Mesh.from_arrays(v, f, base_z=0.0, normal_cone=False)
    which = np.arange(two.n_vertices) >= a.n_vertices

    def crossings(params):
        n = 0
        for seed in range(10):
            res = tabu_search(two, PQ, params, rng=np.random.default_rng(seed))
            n += int(np.sum(which[res.states[:, 0]] != which[res.states[:, 1]]))
        return n

    assert crossings(replace(RANDOM, antipodal=False)) == 0
    assert crossings(replace(RANDOM, antipodal_after=0)) > 0
    # the bridges: vertices near the gap have a jump point on the other cube, those far from it none
    jp = jump_points(two)
    rows = np.repeat(np.arange(two.n_vertices), np.diff(jp.indptr))
    across = which[rows] != which[jp.indices]
    assert across.any()
    gap_side = np.abs(two.vertices[:, 1] - 0.02) <= 0.006  # within 1 cm of the gap's middle plane
    assert set(rows[across].tolist()) <= set(np.flatnonzero(gap_side).tolist())


def test_the_surroundings_of_an_optimum_the_hand_cannot_take_are_tabu():
    mesh = MESHES["box"]
    v = mesh.vertices
    offered = []

    def refuse(m, i, j):
        offered.append((i, j))
        return Verdict(False, "collision")

    p = TabuParams(max_iter=400, basin_checks=0)  # one check per optimum
    res = tabu_search(mesh, PQ, p, check=refuse, rng=np.random.default_rng(0))
    assert res.status == "not_graspable" and len(offered) >= 5
    for x, (i, j) in enumerate(offered):
        for a, b in offered[:x]:
            near = max(np.linalg.norm(v[i] - v[a]), np.linalg.norm(v[j] - v[b]))
            swap = max(np.linalg.norm(v[i] - v[b]), np.linalg.norm(v[j] - v[a]))
            assert min(near, swap) >= p.refused_radius
    # with a basin's alternatives checked too (each optimum counted once), still no pair is offered twice
    offered.clear()
    res = tabu_search(mesh, PQ, replace(p, basin_checks=2), check=refuse, rng=np.random.default_rng(0))
    assert res.status == "not_graspable" and len(offered) > res.rejected["collision"]
    assert len({frozenset(c) for c in offered}) == len(offered)


def test_the_antipodal_start_is_the_vertex_nearest_the_cog_and_its_antipode():
    mesh = MESHES["box"]
    res = tabu_search(mesh, PQ, TabuParams(init="antipodal", max_iter=1))
    a, b = res.states[0]
    assert (a, b)[0] == initial_state(mesh, "cog")[0]
    assert b == Antipodes(mesh, PQ.max_opening)[a]
    with pytest.raises(ValueError, match="restart_on"):
        TabuParams(restart_on=("because",))


def test_patience_ends_a_search_for_more_grasps_that_finds_none():
    mesh = MESHES["box"]
    calls = []

    def only_first(m, i, j):
        calls.append((i, j))
        return Verdict(len(calls) == 1, "" if len(calls) == 1 else "collision")

    p = TabuParams(k=3, max_iter=1000, patience=120)
    res = tabu_search(mesh, PQ, p, check=only_first, rng=np.random.default_rng(0))
    assert len(res.accepted) == 1 and res.status == "ok"
    assert res.n_iter < 1000
    calls.clear()  # the same: one grasp, then refusals; without patience the budget is spent
    long = tabu_search(mesh, PQ, replace(p, patience=0), check=only_first, rng=np.random.default_rng(0))
    assert len(long.accepted) == 1 and long.n_iter == 1000


def test_a_refused_optimum_s_basin_offers_its_next_best_visited_pairs_before_turning_tabu():
    mesh = MESHES["box"]
    v = mesh.vertices
    calls = []

    def all_but_first(m, i, j):  # the hand cannot take the first optimum, but anything else
        calls.append((i, j))
        return Verdict(len(calls) > 1, "" if len(calls) > 1 else "collision")

    p = TabuParams(k=1, init="cog", restart_on=())
    res = tabu_search(mesh, PQ, p, check=all_but_first, rng=np.random.default_rng(0))
    assert res.status == "ok" and res.stats.n_optima == 1 and res.rejected["collision"] == 1
    (i0, j0), (i1, j1) = calls[0], calls[1]
    g = res.accepted[0]
    assert (g.i, g.j) == (i1, j1) and g.q >= p.q_min
    # a pair the search visited in that basin, each contact at least basin_separation from the optimum's
    visited = {tuple(sorted(s)) for s in res.states.tolist()}
    assert tuple(sorted((i1, j1))) in visited
    sep = min(
        max(np.linalg.norm(v[i1] - v[i0]), np.linalg.norm(v[j1] - v[j0])),
        max(np.linalg.norm(v[i1] - v[j0]), np.linalg.norm(v[j1] - v[i0])),
    )
    assert sep >= p.basin_separation
    # the paper's single check per optimum: the grasp comes from a later optimum
    calls.clear()
    once = tabu_search(
        mesh, PQ, replace(p, basin_checks=0), check=all_but_first, rng=np.random.default_rng(0)
    )
    assert once.status == "ok" and once.stats.n_optima == 2
    with pytest.raises(ValueError, match="basin_checks"):
        TabuParams(basin_checks=-1)


def test_antipodes_in_one_batch_are_those_found_one_by_one():
    mesh = MESHES["aso"]
    idx = np.random.default_rng(3).choice(mesh.n_vertices, 200, replace=False)
    batch = Antipodes(mesh, PQ.max_opening).many(idx)
    one = Antipodes(mesh, PQ.max_opening)
    np.testing.assert_array_equal(batch, [one[int(a)] for a in idx])
    assert (batch >= 0).sum() > 100


def test_fresh_starts_are_the_best_untried_opposed_pairs_outside_the_refused_surroundings():
    from graspsearch.features import pair_energy, prepare
    from graspsearch.search import _Seeds

    mesh = MESHES["aso"]
    anti = Antipodes(mesh, PQ.max_opening)
    seeds = _Seeds(mesh, anti, prepare(mesh, PQ), 300, np.random.default_rng(0))
    a, b = np.array(seeds.a), np.array(seeds.b)
    assert len(a) > 100 and len(set(a.tolist())) == len(a)
    np.testing.assert_array_equal(b, [anti[int(x)] for x in a])
    e = pair_energy(prepare(mesh, PQ), a, b)
    assert (np.diff(e) >= 0).all()  # best first
    free = np.ones(mesh.n_vertices, dtype=bool)
    free[a[0]] = False  # the best pair's first vertex lies in a refused surrounding
    n = mesh.n_vertices
    tried = {min(a[1], b[1]) * n + max(a[1], b[1])}  # the second best was refused itself
    assert seeds.next(free, tried) == (a[2], b[2])
    assert seeds.next(free, tried) == (a[3], b[3])
    assert seeds.next(np.zeros(n, dtype=bool), set()) is None  # nothing free: none left


def test_a_search_that_is_refused_goes_on_from_the_best_opposed_pairs():
    mesh = MESHES["aso"]
    offered = []

    def refuse(m, i, j):
        offered.append((i, j))
        return Verdict(False, "collision")

    p = TabuParams(max_iter=300, seeds=mesh.n_vertices, basin_checks=0)  # one check per optimum
    res = tabu_search(mesh, PQ, p, check=refuse, rng=np.random.default_rng(0))
    # every basin entered from a seed (an opposed pair of the ASO) reaches q_min: no optimum is refused
    # for want of quality, each is offered to the check, and each lies outside the earlier surroundings
    assert res.status == "not_graspable" and len(offered) >= 4
    assert res.rejected["below_q_min"] == 0 and res.rejected["collision"] == len(offered)
    assert len(set(offered)) == len(offered)
    with pytest.raises(ValueError, match="tabu.seeds"):
        TabuParams(seeds=-1)


@pytest.mark.parametrize("name", sorted(MESHES))
def test_antipodes_skip_only_samples_with_no_vertex_within_the_spacing(name, monkeypatch):
    import graspsearch.search as search

    mesh = MESHES[name]
    for opening in (PQ.max_opening, 0.03):
        grid = Antipodes(mesh, opening)
        assert grid._near_cells is not None and not grid._near_cells.all()
        monkeypatch.setattr(search, "_MAX_GRID_CELLS", 0)
        plain = Antipodes(mesh, opening)
        monkeypatch.undo()
        assert plain._near_cells is None
        idx = np.arange(mesh.n_vertices)
        np.testing.assert_array_equal(grid.many(idx), plain.many(idx))


def _jump_rounds_over_every_vertex(mesh, hops, min_count):
    """The jump points' is_jump by the rounds over every vertex (the rounds' plain form)."""
    import scipy.sparse as sp

    n = mesh.n_vertices
    a1 = (mesh.adjacency() + sp.eye_array(n, dtype=bool, format="csr")).astype(np.int32).tocsr()
    ak = a1
    for _ in range(hops - 1):
        ak = (ak @ a1).tocsr()
    prio = np.random.default_rng(0).permutation(n).astype(np.float64)
    best1 = np.full(n, -1.0)
    np.maximum.at(best1, np.repeat(np.arange(n), np.diff(a1.indptr)), prio[a1.indices])
    is_jump = prio >= best1
    rows, cols = np.repeat(np.arange(n), np.diff(ak.indptr)), ak.indices
    need = np.minimum(min_count, np.diff(ak.indptr) - 1)
    while True:
        short = np.bincount(rows, weights=is_jump[cols] & (cols != rows), minlength=n) < need
        if not short.any():
            return is_jump
        p_short = np.where(short, prio, -1.0)
        bestk = np.full(n, -1.0)
        np.maximum.at(bestk, rows, p_short[cols])
        cand = (short & (p_short >= bestk))[rows] & ~is_jump[cols] & (cols != rows)
        pick = np.full(n, -1.0)
        np.maximum.at(pick, rows[cand], prio[cols[cand]])
        is_jump[cols[cand & (prio[cols] == pick[rows])]] = True


@pytest.mark.parametrize("name", sorted(MESHES))
def test_jump_point_rounds_over_the_short_vertices_alone_choose_as_rounds_over_all(name):
    mesh = MESHES[name]
    for hops, min_count in ((3, 4), (2, 3), (3, 8)):
        jp = jump_points(mesh, hops=hops, min_count=min_count, rng=np.random.default_rng(0))
        np.testing.assert_array_equal(jp.is_jump, _jump_rounds_over_every_vertex(mesh, hops, min_count))


def test_pair_regions_found_through_the_tree_are_the_measured_ones():
    from scipy.spatial import cKDTree

    from graspsearch.search import pair_region

    mesh = MESHES["aso"]
    v = mesh.vertices
    tree = cKDTree(v)
    rng = np.random.default_rng(4)
    for _ in range(50):
        i, j = (int(x) for x in rng.integers(mesh.n_vertices, size=2))
        exact = float(np.linalg.norm(v[mesh.neighbours(i)[0]] - v[i]))  # a vertex at the radius: left out
        for radius in (0.002, 0.004, 0.01, exact):
            plain, fast = pair_region(v, i, j, radius), pair_region(v, i, j, radius, tree)
            np.testing.assert_array_equal(plain[0], fast[0])
            np.testing.assert_array_equal(plain[1], fast[1])
            assert plain[0][i] and plain[1][j] and plain[0].sum() < mesh.n_vertices


def _screen_meshes():
    """Meshes with and without pairs at q_min: the paper's objects; a box too wide for the hand; the
    cylinder with its normals turned at random (up to about 35 degrees) and with normal cones, so that
    only a few pairs or none reach q_min."""
    rng = np.random.default_rng(3)
    out = dict(MESHES)
    out["huge box"] = box(size=(0.2, 0.2, 0.2))
    base = cylinder(scale=0.6)
    for amount, cone in ((0.15, 0.0), (0.35, 0.0), (0.15, 0.2), (0.6, 0.1)):
        n = base.normals + amount * rng.normal(size=base.normals.shape)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        cones = np.full(base.n_vertices, cone) * rng.random(base.n_vertices)
        out[f"cylinder {amount} {cone}"] = type(base).from_arrays(
            base.vertices, base.faces, n, base_z=base.base_z, normal_cone=cones
        )
    return out


def test_the_screen_says_whether_some_pair_reaches_q_min_exactly_as_the_exhaustive_maximum():
    seen = set()
    for name, mesh in _screen_meshes().items():
        for qp in (QualityParams(), PQ, QualityParams(clear_tip=0.01, clear_side=0.004, clear_margin=0.002)):
            q_max = exhaustive_search(mesh, qp)[0]
            # at the maximum itself and just above it (1e-9: the two orders of a pair may differ in their
            # last bit, and the search scores both)
            for q_min in (0.5, 0.9, 0.95, 0.99, 0.999, q_max, q_max + 1e-9):
                if q_min > 1:
                    continue
                got = reaches_q_min(mesh, qp, q_min)
                assert got == (q_max >= q_min), (name, qp, q_min, q_max)
                seen.add(got)
    assert seen == {True, False}  # both answers were put to the test


def test_the_screen_leaves_to_the_search_what_it_cannot_decide_within_its_budget():
    huge = box(size=(0.2, 0.2, 0.2))  # no pair fits the opening, but every vertex is a candidate
    assert not reaches_q_min(huge, QualityParams(), 0.95)
    assert reaches_q_min(huge, QualityParams(), 0.95, max_tests=1000)  # not ruled out: search
    res = tabu_search(huge, params=TabuParams(max_iter=50))
    assert res.screened and res.n_iter == 0


def test_a_mesh_with_no_pair_at_q_min_is_screened_before_the_search_with_the_same_answer():
    huge = box(size=(0.2, 0.2, 0.2))
    res = tabu_search(huge, params=TabuParams(max_iter=300))
    assert res.screened and res.status == "not_graspable" and res.accepted == ()
    assert res.n_iter == 0 and res.stats.n_optima == 0 and sum(res.rejected.values()) == 0
    assert "no vertex pair reaches q_min=0.95" in res.reason and "before the search" in res.reason
    paper = tabu_search(huge, params=TabuParams(max_iter=300, screen=False))
    assert paper.status == "not_graspable" and paper.rejected["below_q_min"] == paper.stats.n_optima >= 1


@pytest.mark.parametrize("name", sorted(MESHES))
def test_where_some_pair_reaches_q_min_the_screen_changes_nothing(name):
    mesh = MESHES[name]
    a = tabu_search(mesh, PQ, params=replace(RANDOM, k=3), rng=np.random.default_rng(5))
    b = tabu_search(mesh, PQ, params=replace(RANDOM, k=3, screen=False), rng=np.random.default_rng(5))
    assert not a.screened and a.n_iter > 0
    assert a.states.tolist() == b.states.tolist() and a.q.tolist() == b.q.tolist()
    assert [(g.i, g.j, g.q) for g in a.accepted] == [(g.i, g.j, g.q) for g in b.accepted]


def test_the_pairs_at_q_min_are_every_pair_the_exhaustive_scores_give_best_first():
    for name, mesh in _screen_meshes().items():
        i_all, j_all = np.triu_indices(mesh.n_vertices, 1)
        for qp in (QualityParams(), PQ):
            q_all = quality(mesh, i_all, j_all, qp)
            for q_min in (0.5, 0.95, 0.99):
                i, j, q = pairs_at_q_min(mesh, qp, q_min)
                want = np.flatnonzero(q_all >= q_min)
                order = want[np.lexsort((want, -q_all[want]))]  # best first, ties by the pairs' keys
                assert np.array_equal(i, i_all[order]) and np.array_equal(j, j_all[order]), (name, q_min)
                assert np.array_equal(q, q_all[order])
    with pytest.raises(ValueError, match="q_min must be > 0"):
        pairs_at_q_min(MESHES["box"], QualityParams(), 0.0)
