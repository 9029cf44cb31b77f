"""Tabu search for good vertex pairs (paper section 6), and the exhaustive search it is measured against.

A state is an unordered pair of contact vertices. Each iteration scores the whole neighbourhood of the
state in one call of :func:`graspsearch.features.pair_energy`: all combinations of ``N(p1) x N(p2)``,
where ``N(p)`` is p, its 1-ring and its jump points (:func:`jump_points`).

Steps, as in the paper:

(A) jump points (once per mesh, cached; by default they join the neighbourhood only while q of the
    current state is below q_min, see ``TabuParams.jumps_until_q_min``); the initial state is the
    adjacent pair closest to the centre of gravity (``init="cog"``) or a random adjacent pair
    (``init="random"``); ``q_best = q(S)``.
(B) q and the move attributes of every state in the neighbourhood.
(C) a state with ``q > q_best`` is a new optimum: move there.
(D) otherwise drop the tabu moves and move to the state of highest
    ``q_next = q - n_state * r_state - (n_p1 + n_p2) * r_vertex`` (visit counts of the state and of its
    vertices as members of a current state). When every move is tabu, the tabu status is ignored
    (aspiration). After ``l`` iterations without a new optimum, S_best is a prominent optimum: (E).
(E) S_best must reach ``q_min``, lie within the opening range and pass the caller's ``check``; if not, it
    is tabu for the rest of the search, ``q_best = 0``, and the search goes on.
(F) accepted: stop, or with ``k > 1`` keep searching (the accepted grasp's surroundings tabu) until ``k``
    distinct grasps are found or the budget of ``max_iter`` iterations is spent.

Departures from the paper, for parts that are not the paper's smooth objects (each can be turned off in
:class:`TabuParams`):

- antipodal moves: once the search stalls below q_min, the neighbourhood also holds each contact's
  antipode (:class:`Antipodes`: the surface point the line along its inward normal leaves the part at),
  which reaches other pieces and components that no edge joins;
- a refused optimum's basin: when the hand cannot take an optimum (collision, reach), up to
  ``basin_checks`` other pairs the search visited in its basin at q_min, a few millimetres away, are
  checked first (the hand often clears the scene a little higher or to the side); then the pairs within
  ``refused_radius`` of the refused contacts are tabu too, since they collide alike;
- fresh starts: after a refused optimum the search goes on from a random vertex and its antipode (the
  reasons in ``restart_on``), and when no move is left (a search around accepted grasps) it starts afresh
  elsewhere rather than stopping short of ``k``;
- the screen: before step (A) an exact bound (:func:`reaches_q_min`) says whether any vertex pair reaches
  q_min at all; when none does, the search ends "not graspable" at once instead of spending its budget
  (``screen``). Where some pair does, the search runs exactly as without it.

Move attributes. A move from state S to S' has two attributes: the axis of the translation of the pair's
centre ``C' - C`` and the axis of the contact line of S'. Each axis is quantised, sign-folded so a
direction and its opposite share the bin, on a cube map: the dominant component picks one of 3 faces and
the other two components, divided by it, fall in ``bins`` x ``bins`` cells over [-1, 1] (``bins = 3``
gives 27 cells, about 30 deg wide; a translation of zero has its own bin). A move is tabu when both its
bins equal those of one of the last ``t`` moves: the same or the opposite direction with an unchanged
contact-line orientation; changing the orientation lifts the ban.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from .features import QualityParams, pair_energy, prepare
from .mesh import Mesh
from .meshfile import connected_labels
from .result import REJECT_REASONS, SearchStats

_QUALITY = QualityParams()

__all__ = [
    "TabuParams",
    "Verdict",
    "Check",
    "Accepted",
    "CheckTally",
    "Placement",
    "SearchResult",
    "JumpPoints",
    "jump_points",
    "tabu_search",
    "pair_region",
    "in_region",
    "exhaustive_search",
    "initial_state",
]


@dataclass(frozen=True)
class TabuParams:
    """Parameters of the tabu search; defaults are the paper's (section 7) where it gives them."""

    q_min: float = 0.95  #: a prominent optimum below this is refused ("below_q_min")
    r_state: float = 0.5  #: penalty per earlier visit of a state in q_next
    r_vertex: float = 0.05  #: penalty per earlier use of each vertex in q_next
    t: int = 7  #: tabu tenure: moves repeating an attribute of the last t moves are tabu
    l: int = 20  #: iterations without a new optimum after which S_best is a prominent optimum
    max_iter: int = 1000  #: iteration budget; after it the object is "not graspable"
    k: int = 1  #: grasps wanted
    #: "cog" (adjacent pair closest to the centre of gravity), "random", or "antipodal" (the vertex
    #: closest to the centre of gravity and its antipode)
    init: str = "cog"
    bins: int = 3  #: cells per side of a cube-map face when quantising move directions
    distinct: float = 0.01  #: metres: with k > 1, later grasps keep each contact this far from earlier ones
    #: jump points join the neighbourhood only while q of the current state is below q_min: they serve to
    #: move fast towards a maximum and lose their use near one (False: always, as the paper's text reads)
    jumps_until_q_min: bool = True
    #: the neighbourhood also holds the antipode of each contact (the vertex the line from it along its
    #: inward normal leaves the surface at, see :class:`Antipodes`), so the search can move straight to
    #: an opposed pair across the part, onto another piece or component included (like the jump points,
    #: only while q is below q_min when ``jumps_until_q_min``)
    antipodal: bool = True
    #: the antipodes join only after this many iterations without a new optimum (a stalled search)
    antipodal_after: int = 2
    #: after a prominent optimum refused for one of these reasons, go on from a fresh opposed pair (a
    #: random vertex and its antipode) instead of from the refused optimum's basin (() for never)
    restart_on: tuple[str, ...] = ("below_q_min", "collision", "unreachable")
    #: metres: pairs with both contacts this close to those of an optimum refused for collision or reach
    #: are tabu for the rest of the search (0: only the optimum itself, as the paper)
    refused_radius: float = 0.004
    #: with k > 1, stop once this many iterations have passed since the last accepted grasp without
    #: another (0: search on to ``max_iter``); on 50 development parts 500 cut the median plan time by
    #: about 15 % and kept 1.34 of 1.36 valid grasps per part (300: 1.20)
    patience: int = 500
    #: fresh starts (after a refused optimum, or with no move left) take the best untried of the opposed
    #: pairs of this many vertices drawn at random (each with its antipode, ranked by q), instead of a
    #: random vertex and its antipode (0); the antipodes of the sample are found in one batch
    seeds: int = 600
    #: with k > 1, go on from a fresh start after each accepted grasp too (the next grasp is sought in
    #: another region of the part instead of beside the accepted one)
    restart_after_accept: bool = True
    #: after a prominent optimum at or above q_min is refused for collision or reach, check up to this many
    #: other pairs the search visited in its basin at or above q_min (best first, each contact at least
    #: ``basin_separation`` from the optimum's and from the others'), before its surroundings turn tabu:
    #: the hand's boxes often clear the scene a few millimetres higher or to the side (0: the paper's
    #: single check per optimum)
    basin_checks: int = 2
    basin_separation: float = 0.002  #: metres
    #: before the first iteration, check exactly whether any vertex pair reaches q_min
    #: (:func:`reaches_q_min`, about 1 ms; on a mesh too large to decide within its budget the search
    #: runs); when none does, end at once "not graspable" with that reason,
    #: instead of spending the budget to find no optimum at q_min (about a quarter of the searches on the
    #: development parts, a third of those on scanned heaps; False: the paper's search, budget and all)
    screen: bool = True

    def __post_init__(self) -> None:
        for name in ("q_min", "r_state", "r_vertex", "distinct", "basin_separation"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"tabu.{name} must be a finite number >= 0, got {v!r}")
        if self.q_min > 1:
            raise ValueError(f"tabu.q_min must be in [0, 1], got {self.q_min!r}")
        for name, low in (
            ("t", 0),
            ("l", 1),
            ("max_iter", 1),
            ("k", 1),
            ("bins", 1),
            ("seeds", 0),
            ("basin_checks", 0),
        ):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= low):
                raise ValueError(f"tabu.{name} must be an integer >= {low}, got {v!r}")
        if self.init not in ("cog", "random", "antipodal"):
            raise ValueError(f"tabu.init must be 'cog', 'random' or 'antipodal', got {self.init!r}")
        bad = [r for r in self.restart_on if r not in REJECT_REASONS]
        if bad:
            raise ValueError(f"tabu.restart_on must hold reasons of {REJECT_REASONS}, got {bad}")


@dataclass(frozen=True, eq=False)
class Placement:
    """How the hand takes an accepted contact pair, as the check at step (E) computed it.

    pose, pregrasp : (4, 4) float64, ``world_M_tool`` at the grasp and at the pre-grasp pose (metres)
    width : float, metres: the opening the hand closes from (contact distance plus clearance)
    joints, pregrasp_joints : (n,) float64, radians: the arm at each pose (empty without an arm)
    approach : (3,) float64 unit vector, world frame: the direction the hand moves along to the grasp
    ik_pos_err : float, metres: position error of the arm's solution at the grasp (0 without an arm)
    """

    pose: np.ndarray
    pregrasp: np.ndarray
    width: float
    joints: np.ndarray
    pregrasp_joints: np.ndarray
    approach: np.ndarray
    ik_pos_err: float = 0.0


@dataclass(frozen=True)
class CheckTally:
    """What a check at step (E) tried on one pair, to explain a refusal.

    approaches : approach directions tried; collision_free : of those, free of the scene;
    unseen : free ones refused for entering space no sensor saw; ik_tried : free ones given to the arm;
    distance : metres between the contacts (NaN when not measured); width : metres, the opening needed;
    error : what made the pair unusable before any check (e.g. non-finite contacts), else "".
    """

    approaches: int = 0
    collision_free: int = 0
    unseen: int = 0
    ik_tried: int = 0
    distance: float = float("nan")
    width: float = float("nan")
    error: str = ""


@dataclass(frozen=True)
class Verdict:
    """Answer of a global-constraint check at step (E).

    ``reason`` is one of :data:`graspsearch.result.REJECT_REASONS` when ``ok`` is false.  ``placement``
    (the gripper poses and arm joints the check computed) is kept with an accepted grasp; ``tally`` says
    what the check tried.
    """

    ok: bool
    reason: str = ""
    placement: Placement | None = None
    tally: CheckTally | None = None


#: A global-constraint check: ``check(mesh, i, j) -> Verdict`` for the contact vertices i, j.
Check = Callable[[Mesh, int, int], Verdict]


class Accepted(NamedTuple):
    """An accepted grasp: contact vertex ids i, j, quality q and how the hand takes it (None when the
    search ran without a check)."""

    i: int
    j: int
    q: float
    placement: Placement | None


@dataclass(frozen=True, eq=False)
class SearchResult:
    """Outcome of one tabu search.

    Attributes
    ----------
    status : "ok" (at least one accepted grasp) or "not_graspable"
    reason : why, in words (empty when ok with k grasps)
    accepted : accepted grasps ranked by q, best first
    rejected : prominent optima refused, per reason of :data:`REJECT_REASONS`
    stats : the Table-1 numbers (n_iter, n_down, n_pairs, pairs_fraction, n_optima, q_best, ms)
    states : (T, 2) int64, the current state after each iteration (row 0: the initial state)
    q : (T,) float64, q of those states
    screened : True when no vertex pair reaches q_min (:attr:`TabuParams.screen`): no iteration was run
    """

    status: str
    reason: str
    accepted: tuple[Accepted, ...]
    rejected: dict[str, int]
    stats: SearchStats
    states: np.ndarray = field(repr=False)
    q: np.ndarray = field(repr=False)
    screened: bool = False

    @property
    def trajectory(self) -> list[tuple[int, int, float]]:
        """Per iteration ``(i, j, q)`` of the current state (first: the initial state)."""
        return [(int(a), int(b), float(c)) for (a, b), c in zip(self.states, self.q, strict=True)]

    @property
    def n_iter(self) -> int:
        return self.stats.n_iter

    @property
    def n_down(self) -> int:
        return self.stats.n_down

    @property
    def n_pairs(self) -> int:
        return self.stats.n_pairs

    @property
    def q_best(self) -> float:
        return self.stats.q_best


# -- jump points and neighbourhoods -------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class JumpPoints:
    """A resampling of the surface: every vertex has at least ``min_count`` jump points within ``hops``.

    Attributes
    ----------
    is_jump : (n,) bool, the jump points
    indptr, indices : CSR arrays, the jump points of each vertex: the ``min_count`` farthest (Euclidean)
        of those within ``hops`` edges (itself excluded)
    nb_indptr, nb_indices : CSR arrays, the search neighbourhood N(p) of each vertex: p itself, its 1-ring
        and its jump points, sorted, without repeats
    ring_indptr, ring_indices : CSR arrays, p itself and its 1-ring (the neighbourhood without jumps)
    """

    is_jump: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    nb_indptr: np.ndarray
    nb_indices: np.ndarray
    ring_indptr: np.ndarray
    ring_indices: np.ndarray
    hops: int = 3
    min_count: int = 4


def jump_points(mesh: Mesh, *, hops: int = 3, min_count: int = 4, rng: np.random.Generator | None = None):
    """Choose jump points so every vertex has at least ``min_count`` of them within ``hops`` edges.

    Rounds of a parallel greedy choice, vectorised over vertices: vertices whose random priority is the
    highest in their 1-ring start as jump points (about one in seven); then, while some vertex has too
    few, the short vertices that have the highest priority among the short ones within ``hops`` edges
    become jump points too. A vertex whose whole ``hops``-ring holds fewer than ``min_count`` vertices
    gets all of them. Deterministic for a given ``rng`` (default: seed 0). Cached on the mesh for the
    default arguments.

    Returns :class:`JumpPoints`.
    """
    if hops == 3 and min_count == 4 and rng is None:
        return mesh.memo(("search", "jump"), lambda: _jump_points(mesh, hops, min_count, None))
    return _jump_points(mesh, hops, min_count, rng)


def _kd_tree(mesh: Mesh):
    """A ``cKDTree`` of the mesh's vertices, kept with the mesh (the antipodes and the tabu regions)."""

    def make():
        from scipy.spatial import cKDTree

        return cKDTree(mesh.vertices)

    return mesh.memo(("search", "kd_tree"), make)


def _rings(mesh: Mesh) -> tuple[sp.csr_array, sp.csr_array]:
    """The 1-ring and the 2-ring of every vertex, itself included, as int32 CSR arrays of ones: ``A + I``
    (indices sorted) and ``(A + I) @ (A + I)`` of the mesh's adjacency ``A``, kept with the mesh (the jump
    points and the antipodes' batches both use them)."""

    def make():
        a1 = (mesh.adjacency() + sp.eye_array(mesh.n_vertices, dtype=bool, format="csr")).astype(np.int32)
        a1 = a1.tocsr()
        a1.sort_indices()
        a2 = (a1 @ a1).tocsr()
        a2.data[:] = 1
        return a1, a2

    return mesh.memo(("search", "rings"), make)


def _jump_points(mesh: Mesh, hops: int, min_count: int, rng: np.random.Generator | None) -> JumpPoints:
    if hops < 1 or min_count < 1:
        raise ValueError(f"hops and min_count must be >= 1, got {hops}, {min_count}")
    rng = np.random.default_rng(0) if rng is None else rng
    n = mesh.n_vertices
    a1, a2 = _rings(mesh)
    ak = a1
    for h in range(hops - 1):
        ak = a2 if h == 0 else (ak @ a1).tocsr()
        ak.data[:] = 1
    prio = rng.permutation(n).astype(np.float64)
    rows1 = np.repeat(np.arange(n), np.diff(a1.indptr))
    best1 = np.full(n, -1.0)
    np.maximum.at(best1, rows1, prio[a1.indices])
    is_jump = prio >= best1
    rowsk = np.repeat(np.arange(n), np.diff(ak.indptr))
    cols = ak.indices
    other = cols != rowsk
    need = np.minimum(min_count, np.diff(ak.indptr) - 1)
    # the short vertices (fewer than `need` jump points within hops): only their rings are looked at in
    # the rounds below, since jump points are only ever added and a vertex once not short stays so
    short_ids = np.flatnonzero(np.bincount(rowsk, weights=is_jump[cols] & other, minlength=n) < need)
    short = np.zeros(n, dtype=bool)
    for _ in range(64):
        if short_ids.size == 0:
            break
        # the entries of the short vertices' rows of ak: row r (local, into short_ids) holds c
        lens = ak.indptr[short_ids + 1] - ak.indptr[short_ids]  # >= 1: each row holds its vertex
        offsets = np.cumsum(lens) - lens
        r = np.repeat(np.arange(short_ids.size), lens)
        c = cols[np.arange(int(lens.sum())) + np.repeat(ak.indptr[short_ids] - offsets, lens)]
        mine = c != short_ids[r]
        # among short vertices, those with the highest priority in their hops-ring add their own
        # non-jump ring vertex of highest priority (one per short vertex per round)
        short[:] = False
        short[short_ids] = True
        lead = prio[short_ids] >= np.maximum.reduceat(np.where(short[c], prio[c], -1.0), offsets)
        cand = lead[r] & ~is_jump[c] & mine
        pick_p = np.maximum.reduceat(np.where(cand, prio[c], -1.0), offsets)
        is_jump[c[cand & (prio[c] == pick_p[r])]] = True
        count = np.bincount(r, weights=is_jump[c] & mine, minlength=short_ids.size)
        short_ids = short_ids[count < need[short_ids]]
    else:  # pragma: no cover - the rounds above always terminate well before
        raise RuntimeError("jump point selection did not converge")
    # each vertex keeps its min_count farthest jump points (Euclidean), the ones that move fastest
    keep = is_jump[cols] & other
    rows, cols = rowsk[keep], cols[keep]
    dist = np.linalg.norm(mesh.vertices[cols] - mesh.vertices[rows], axis=1)
    order = np.lexsort((-dist, rows))
    rows, cols = rows[order], cols[order]
    start = np.searchsorted(rows, np.arange(n))
    rank = np.arange(len(rows)) - start[rows]
    sel = rank < min_count
    rows, cols = rows[sel], cols[sel]
    # bridges: a surface of several components (the pieces of a part that no edge joins) gives each vertex
    # the nearest jump point of another component within the same Euclidean reach as well
    n_comp, comp = connected_labels(n, rows1, a1.indices)
    if n_comp > 1:
        from scipy.spatial import cKDTree

        jidx = np.flatnonzero(is_jump)
        reach = hops * max(float(mesh.mean_edge), 1e-9)
        dist_b, near = cKDTree(mesh.vertices[jidx]).query(mesh.vertices, k=8, distance_upper_bound=reach)
        ok = np.isfinite(dist_b)
        cand = jidx[np.where(ok, near, 0)]
        other = ok & (comp[cand] != comp[:, None])
        has = other.any(axis=1)
        first = np.argmax(other, axis=1)
        br_rows = np.flatnonzero(has)
        rows = np.r_[rows, br_rows]
        cols = np.r_[cols, cand[br_rows, first[br_rows]]]
    jp = sp.csr_array((np.ones(len(rows), dtype=np.int32), (rows, cols)), shape=(n, n))
    jp.sum_duplicates()
    jp.data[:] = 1
    jp.sort_indices()
    nb = (a1 + jp).tocsr()
    nb.sum_duplicates()
    nb.sort_indices()
    out = JumpPoints(
        is_jump=is_jump,
        indptr=jp.indptr.astype(np.int64),
        indices=jp.indices.astype(np.int64),
        nb_indptr=nb.indptr.astype(np.int64),
        nb_indices=nb.indices.astype(np.int64),
        ring_indptr=a1.indptr.astype(np.int64),
        ring_indices=a1.indices.astype(np.int64),
        hops=hops,
        min_count=min_count,
    )
    return out


#: the most cells of the grid :class:`Antipodes` keeps to skip samples far from every vertex
_MAX_GRID_CELLS = 8_000_000


class Antipodes:
    """The antipode of each vertex: along the line from vertex ``a`` into the part (``-normal``), the
    vertex farthest from ``a`` within ``max_opening`` that lies within ``spacing`` of the line and whose
    normal faces along it (the outermost surface point the other finger meets first), or -1 when there is
    none.

    The line is sampled every ``spacing`` metres (the mesh's mean edge) and each sample takes its nearest
    vertex from a k-d tree. Antipodes are found on demand and remembered: the first vertex asked for in a
    region brings those of its whole 2-ring in one batched query (a search asks for the vertices around
    the ones it asked for before). Vertices of other pieces and components are found like any other; a
    vertex whose normal cone is wider than ``max_cone`` (on a crease) has none. :meth:`of` keeps one per
    mesh and opening.
    """

    def __init__(
        self, mesh: Mesh, max_opening: float, *, min_cos: float = 0.7, max_cone: float = math.radians(20.0)
    ) -> None:
        self.v = mesh.vertices
        self.nrm = mesh.normals
        self.spacing = max(float(mesh.mean_edge), 1e-6)
        self.max_opening = float(max_opening)
        self.min_cos = float(min_cos)
        self._tree = _kd_tree(mesh)
        self._lo = self.v.min(axis=0) - self.spacing
        self._hi = self.v.max(axis=0) + self.spacing
        self._steps = np.arange(1, int(math.ceil(self.max_opening / self.spacing)) + 1) * self.spacing
        # the cells (of a grid slightly coarser than the spacing) within one cell of a vertex's: only a
        # sample in one of them can have a vertex within the spacing, about a third of the samples in
        # the box on the development parts; None when the grid would be too large
        self._cell = 1.001 * self.spacing
        dims = np.floor((self._hi - self._lo) / self._cell).astype(np.int64) + 1
        self._near_cells = None
        if int(np.prod(dims + 2)) <= _MAX_GRID_CELLS:
            occ = np.zeros(tuple(dims + 2), dtype=bool)  # one cell of padding on each side
            vc = np.floor((self.v - self._lo) / self._cell).astype(np.int64) + 1
            occ[vc[:, 0], vc[:, 1], vc[:, 2]] = True
            for axis in range(3):  # dilate by one cell along each axis in turn: the 3 x 3 x 3 block
                grown = occ.copy()
                lo, hi = [slice(None)] * 3, [slice(None)] * 3
                lo[axis], hi[axis] = slice(0, -1), slice(1, None)
                grown[tuple(lo)] |= occ[tuple(hi)]
                grown[tuple(hi)] |= occ[tuple(lo)]
                occ = grown
            self._near_cells = occ
            self._cells_max = dims + 1
        self._known = np.full(mesh.n_vertices, -2, dtype=np.int64)  # -2: not looked for yet
        # a vertex on a crease (its normal cone wider than max_cone) is no contact to start a squeeze from
        self._known[mesh.normal_cone > max_cone] = -1
        self._ring2 = _rings(mesh)[1]  # the vertices within two edges, itself included

    @classmethod
    def of(cls, mesh: Mesh, max_opening: float) -> Antipodes:
        """The antipodes of ``mesh`` for ``max_opening``, made once and kept with the mesh."""
        return mesh.memo(("search", "antipodes", float(max_opening)), lambda: cls(mesh, max_opening))

    def _find(self, a: np.ndarray) -> np.ndarray:
        """Antipodes of the vertices ``a`` (k,), as (k,) int64 (-1: none)."""
        d = -self.nrm[a]  # (k, 3)
        pts = self.v[a][:, None, :] + self._steps[None, :, None] * d[:, None, :]  # (k, s, 3)
        # only samples within the part's box grown by the spacing can have a vertex that near (about 40 %
        # of them on the development parts), and of those only the ones in a cell next to a vertex's
        # (about 60 % of those); the query is most of the time
        if self._near_cells is not None:
            # a sample outside the grid goes to the cell of the border beside it: kept only when that is
            # next to a vertex's, and then found to have no vertex that near
            cell = np.floor((pts - self._lo) / self._cell).astype(np.int64) + 1
            np.clip(cell, 0, self._cells_max, out=cell)
            near = self._near_cells[cell[..., 0], cell[..., 1], cell[..., 2]]
        else:
            near = ((pts >= self._lo) & (pts <= self._hi)).all(axis=2)
        dist = np.full(pts.shape[:2], np.inf)
        idx = np.zeros(pts.shape[:2], dtype=np.int64)
        dist[near], idx[near] = self._tree.query(pts[near], k=1, distance_upper_bound=self.spacing)
        # the samples that found a vertex, flat: sample row k, vertex found c
        k, c = np.nonzero(np.isfinite(dist))
        c = idx[k, c]
        rel = self.v[c] - self.v[a[k]]
        t = np.einsum("ij,ij->i", rel, d[k])
        r2 = np.einsum("ij,ij->i", rel, rel)
        good = (
            (t > 0)
            & (r2 <= self.max_opening**2)
            & (r2 - t * t <= self.spacing**2)
            & (np.einsum("ij,ij->i", self.nrm[c], d[k]) >= self.min_cos)
            & (c != a[k])
        )
        k, c, t = k[good], c[good], t[good]
        # per row the vertex farthest along the line (the first of equals, as argmax over the samples)
        order = np.lexsort((-t, k))
        ko = k[order]
        first = np.concatenate(([True], ko[1:] != ko[:-1]))[: len(k)]
        out = np.full(len(a), -1, dtype=np.int64)
        out[ko[first]] = c[order][first]
        return out

    def many(self, a: np.ndarray) -> np.ndarray:
        """Antipodes of the vertices ``a`` (k,) int64, as (k,) int64 (-1: none), found in one batch for
        those not looked for yet (and remembered)."""
        a = np.asarray(a, dtype=np.int64)
        todo = a[self._known[a] == -2]
        if todo.size:
            self._known[todo] = self._find(todo)
        return self._known[a].copy()

    def __getitem__(self, a: int) -> int:
        hit = int(self._known[a])
        if hit == -2:  # look for the whole 2-ring at once: the search moves there next
            r = self._ring2
            self.many(np.union1d(r.indices[r.indptr[a] : r.indptr[a + 1]], [a]))
            hit = int(self._known[a])
        return hit


def _basin_alternatives(
    v: np.ndarray,
    states: list[tuple[int, int]],
    qs: list[float],
    optimum: tuple[int, int],
    params: TabuParams,
    forbidden: list[int],
    regions: list[tuple[np.ndarray, np.ndarray]],
    lo_open: float,
    hi_open: float,
    tree=None,
) -> list[tuple[int, int, float]]:
    """Up to ``params.basin_checks`` pairs ``(i, j, q)`` of a basin's visited ``states`` (with their ``qs``)
    at or above ``q_min``, best first, within the opening range, neither ``forbidden`` nor in a tabu
    region (the masks of :func:`pair_region`), each contact at least ``params.basin_separation``
    (metres) from those of ``optimum`` and of the pairs already taken (vertex positions ``v`` (n, 3)); in
    either order of the contacts."""
    n = len(v)
    taken = [pair_region(v, *optimum, params.basin_separation, tree)]
    out: list[tuple[int, int, float]] = []
    seen = set(forbidden)
    for k in np.argsort(-np.asarray(qs, dtype=np.float64), kind="stable").tolist():
        if len(out) >= params.basin_checks or qs[k] < params.q_min:
            break
        i, j = states[k]
        key = min(i, j) * n + max(i, j)
        if key in seen:
            continue
        seen.add(key)
        if not lo_open <= float(np.linalg.norm(v[j] - v[i])) <= hi_open:
            continue
        if any(in_region(r, i, j) for r in regions) or any(in_region(r, i, j) for r in taken):
            continue
        taken.append(pair_region(v, i, j, params.basin_separation, tree))
        out.append((i, j, float(qs[k])))
    return out


def pair_region(v: np.ndarray, i: int, j: int, radius: float, tree=None) -> tuple[np.ndarray, np.ndarray]:
    """The pairs near the pair (i, j) of vertices ``v`` (n, 3): two (n,) bool masks, the vertices within
    ``radius`` metres of ``v[i]`` and of ``v[j]`` (each contact itself always in). A pair (x, y) lies in
    the region when its contacts lie in the two masks, in either order (:func:`in_region`). ``tree``, a
    ``cKDTree`` of ``v``, finds the few vertices to measure (the same masks, sooner)."""
    if tree is None:
        ra = np.linalg.norm(v - v[i], axis=1) < radius
        rb = np.linalg.norm(v - v[j], axis=1) < radius
    else:
        ra, rb = np.zeros(len(v), dtype=bool), np.zeros(len(v), dtype=bool)
        for mask, c in ((ra, i), (rb, j)):
            # a ball a little larger than the radius, then the same distance test as above on it alone
            near = np.asarray(tree.query_ball_point(v[c], radius * (1.0 + 1e-6)), dtype=np.int64)
            mask[near] = np.linalg.norm(v[near] - v[c], axis=1) < radius
    ra[i] = rb[j] = True
    return ra, rb


def in_region(region: tuple[np.ndarray, np.ndarray], x, y):
    """Whether the pair(s) (x, y) lie in a :func:`pair_region`: a bool, or an array for index arrays."""
    ra, rb = region
    return (ra[x] & rb[y]) | (rb[x] & ra[y])


# -- move attributes -----------------------------------------------------------------------------------


def axis_bin(x: float, y: float, z: float, bins: int) -> int:
    """Sign-folded cube-map bin of the axis (x, y, z): ``x`` and ``-x`` share a bin; 0 has ``3 * bins**2``.

    The dominant component picks the face (0, 1, 2); the other two, divided by it (so in [-1, 1]), pick
    one of ``bins`` x ``bins`` cells. Plain Python floats: the search bins one move at a time.
    """
    ax, ay, az = abs(x), abs(y), abs(z)
    if ax >= ay and ax >= az:
        face, big, u, w = 0, x, y, z
    elif ay >= az:
        face, big, u, w = 1, y, z, x
    else:
        face, big, u, w = 2, z, x, y
    if big == 0.0:
        return 3 * bins * bins
    half = 0.5 * bins
    cu = int((u / big + 1.0) * half)  # in [0, bins]: |u| <= |big|
    cw = int((w / big + 1.0) * half)
    if cu >= bins:
        cu = bins - 1
    if cw >= bins:
        cw = bins - 1
    return (face * bins + cu) * bins + cw


def _move_key(vl: list, a: int, b: int, na: int, nb: int, bins: int) -> int:
    """Move attributes of the move (a, b) -> (na, nb) as one int: (centre-translation bin, line bin).

    ``vl`` is the vertex list (Python floats); the bins are :func:`axis_bin`'s.
    """
    pa, pb, qa, qb = vl[a], vl[b], vl[na], vl[nb]
    sx, sy, sz = qa[0] + qb[0] - pa[0] - pb[0], qa[1] + qb[1] - pa[1] - pb[1], qa[2] + qb[2] - pa[2] - pb[2]
    t = axis_bin(sx, sy, sz, bins)
    line = axis_bin(qb[0] - qa[0], qb[1] - qa[1], qb[2] - qa[2], bins)
    return t * (3 * bins * bins + 1) + line


# -- the search ------------------------------------------------------------------------------------------


def initial_state(mesh: Mesh, how: str = "cog", rng: np.random.Generator | None = None) -> tuple[int, int]:
    """The start of a search: two adjacent vertices.

    ``"cog"``: the vertex closest to the centre of gravity and its neighbour closest to it (the paper's
    heuristic); ``"random"``: a uniformly random vertex and a uniformly random neighbour of it, drawn
    from ``rng`` (required).
    """
    if how == "cog":
        d = np.linalg.norm(mesh.vertices - mesh.cog, axis=1)
        a = int(np.argmin(d))
        nb = mesh.neighbours(a)
        return a, int(nb[np.argmin(d[nb])])
    if how == "random":
        if rng is None:
            raise ValueError("rng: a random initial state needs a numpy.random.Generator")
        a = int(rng.integers(mesh.n_vertices))
        nb = mesh.neighbours(a)
        return a, int(nb[rng.integers(len(nb))])
    raise ValueError(f"init must be 'cog' or 'random', got {how!r}")


class _Seeds:
    """Opposed pairs to start afresh from, best first: ``n`` vertices drawn from ``rng`` and their
    antipodes, ranked by q (one batch of antipodes, one call of :func:`pair_energy`)."""

    def __init__(self, mesh: Mesh, anti: Antipodes, prep, n: int, rng: np.random.Generator) -> None:
        idx = np.sort(rng.choice(mesh.n_vertices, size=min(n, mesh.n_vertices), replace=False))
        b = anti.many(idx)
        ok = (b >= 0) & (b != idx)
        a, b = idx[ok], b[ok]
        order = np.argsort(pair_energy(prep, a, b), kind="stable") if a.size else np.zeros(0, np.int64)
        self.a, self.b = a[order].tolist(), b[order].tolist()
        self.pos = 0

    def next(self, free: np.ndarray, tried: set) -> tuple[int, int] | None:
        """The best pair not taken yet with both vertices ``free`` and not in ``tried`` (unordered
        keys ``min * n + max``), or None when none is left."""
        n = len(free)
        while self.pos < len(self.a):
            a, b = self.a[self.pos], self.b[self.pos]
            self.pos += 1
            if free[a] and free[b] and min(a, b) * n + max(a, b) not in tried:
                return a, b
        return None


def _fresh_start(
    mesh: Mesh,
    regions: list,
    anti: Antipodes | None,
    rng: np.random.Generator,
    seeds: _Seeds | None = None,
    tried: set | None = None,
):
    """A new state away from the accepted grasps and refused surroundings: the best untried opposed pair
    of ``seeds`` outside them, else a random vertex outside them and its antipode (or a neighbour when it
    has none); None when no vertex is left."""
    free = np.ones(mesh.n_vertices, dtype=bool)
    for ra, rb in regions:
        free &= ~(ra | rb)
    if seeds is not None:
        pair = seeds.next(free, tried if tried is not None else set())
        if pair is not None:
            return pair
    idx = np.flatnonzero(free)
    if idx.size < 2:
        return None
    a = int(idx[rng.integers(idx.size)])
    b = anti[a] if anti is not None else -1
    if b < 0 or not free[b]:
        nb = mesh.neighbours(a)
        nb = nb[free[nb]]
        if nb.size == 0:
            return None
        b = int(nb[rng.integers(nb.size)])
    return a, b


def _reason_text(params: TabuParams, rejected: dict[str, int], n_found: int) -> str:
    parts = [f"{c} {r.replace('_', ' ')}" for r, c in rejected.items() if c]
    detail = f" ({', '.join(parts)})" if parts else " (no prominent optimum at all)"
    if n_found:
        return f"found {n_found} of k={params.k} grasps within {params.max_iter} iterations{detail}"
    return f"no prominent optimum reached q_min={params.q_min} within {params.max_iter} iterations{detail}"


def tabu_search(
    mesh: Mesh,
    quality_params: QualityParams = _QUALITY,
    params: TabuParams = TabuParams(),
    *,
    check: Check | None = None,
    rng: np.random.Generator | None = None,
    init: tuple[int, int] | None = None,
    jump: JumpPoints | None = None,
) -> SearchResult:
    """Search the mesh for ``params.k`` grasps (contact vertex pairs) of high quality.

    Parameters
    ----------
    mesh : the object's surface
    quality_params : the quality measure q
    params : the tabu search's parameters
    check : the global constraints at step (E); ``None`` accepts every optimum that reaches ``q_min``
        within the opening range
    rng : source of the random initial state (``params.init == "random"``)
    init : an explicit initial pair ``(i, j)`` of distinct vertices, overriding ``params.init``
    jump : jump points from :func:`jump_points` (computed and cached on the mesh when omitted)

    Returns :class:`SearchResult`.
    """
    t0 = time.perf_counter()
    n = mesh.n_vertices
    if jump is not None and len(jump.is_jump) != n:
        raise ValueError(f"jump points are for a mesh of {len(jump.is_jump)} vertices, this one has {n}")
    prep = prepare(mesh, quality_params)
    # the screen first: a mesh with no pair at q_min needs none of the search's own structures (its jump
    # points and antipodes; the antipodes only for an antipodal start)
    screened = params.screen and not reaches_q_min(mesh, quality_params, params.q_min)
    antipodal_start = init is None and params.init == "antipodal"
    with_anti = params.antipodal and (not screened or antipodal_start)
    anti = Antipodes.of(mesh, quality_params.max_opening) if with_anti else None
    if antipodal_start:
        # the vertex closest to the centre of gravity and its antipode (the cog start when it has none)
        a, b = initial_state(mesh, "cog")
        if anti is not None and anti[a] >= 0:
            b = anti[a]
    elif init is None:
        a, b = initial_state(mesh, params.init, rng)
    else:
        a, b = (int(x) for x in init)
        if not (0 <= a < n and 0 <= b < n and a != b):
            raise ValueError(f"init must be two distinct vertex ids in [0, {n}), got {init!r}")
    if screened:
        n_cand = len(contact_candidates(mesh, quality_params, params.q_min))
        reason = (
            f"no vertex pair reaches q_min={params.q_min} ({n_cand} of the {n} vertices could be a contact "
            "by their own features, and none of their pairs reaches it; checked before the search)"
        )
        q0 = float(np.exp(-pair_energy(prep, np.array([a]), np.array([b])))[0])
        stats = SearchStats(ms=1000.0 * (time.perf_counter() - t0))
        return SearchResult(
            status="not_graspable",
            reason=reason,
            accepted=(),
            rejected=dict.fromkeys(REJECT_REASONS, 0),
            stats=stats,
            states=np.array([(a, b)], dtype=np.int64),
            q=np.array([q0]),
            screened=True,
        )
    jp = jump_points(mesh) if jump is None else jump
    v = mesh.vertices
    tree = _kd_tree(mesh)  # for the tabu regions' vertices
    vl = mesh.memo(("search", "vertex_list"), v.tolist)
    nb_ptr, nb_idx = jp.nb_indptr, jp.nb_indices
    ring_ptr, ring_idx = jp.ring_indptr, jp.ring_indices
    q_jump = params.q_min if params.jumps_until_q_min else np.inf
    bins = params.bins
    lo_open, hi_open = quality_params.min_opening, quality_params.max_opening
    r_state, r_vertex = params.r_state, params.r_vertex

    restart_rng = rng if rng is not None else np.random.default_rng(0)
    seeds: _Seeds | None = None

    def fresh() -> tuple[int, int] | None:
        nonlocal seeds
        if seeds is None and anti is not None and params.seeds:
            seeds = _Seeds(mesh, anti, prep, params.seeds, restart_rng)
        return _fresh_start(mesh, regions, anti, restart_rng, seeds, set(forbidden))

    vertex_visits = np.zeros(n, dtype=np.float64)
    state_visits: dict[int, int] = {}
    forbidden: list[int] = []  # keys of refused (and accepted) optima
    forbidden_arr = np.zeros(0, dtype=np.int64)
    forbidden_v = np.zeros(n, dtype=bool)  # the vertices of forbidden pairs
    regions: list[tuple[np.ndarray, np.ndarray]] = []  # surroundings of accepted grasps (k > 1)
    region_a = region_b = None  # the regions stacked (R, n), made again when one is added
    region_v = None  # (n,) bool: the vertices in either half of some region
    recent: deque[int] = deque(maxlen=max(params.t, 1))
    seen: list[np.ndarray] = []
    rejected = dict.fromkeys(REJECT_REASONS, 0)
    accepted: list[Accepted] = []

    def q_pair(x: int, y: int) -> float:
        return float(np.exp(-pair_energy(prep, np.array([x]), np.array([y])))[0])

    def visit(x: int, y: int) -> None:
        key = x * n + y if x < y else y * n + x
        state_visits[key] = state_visits.get(key, 0) + 1
        vertex_visits[x] += 1.0
        vertex_visits[y] += 1.0

    q_cur = q_pair(a, b)
    q_best, best = q_cur, (a, b)
    since = 0
    n_iter = n_down = n_optima = 0
    states = [(a, b)]
    qs = [q_cur]
    basin_from = 0  # index into states of the current basin's first state
    visit(a, b)
    seen.append(np.array([min(a, b) * n + max(a, b)], dtype=np.int64))

    last_accept = 0
    for it in range(params.max_iter):
        if accepted and params.patience and it - last_accept > params.patience:
            break  # k > 1: no further grasp for `patience` iterations after the last one
        n_iter = it + 1
        # (B) the neighbourhood N(a) x N(b) (around_a, around_b: vertex ids) and its q
        if q_cur < q_jump:
            around_a = nb_idx[nb_ptr[a] : nb_ptr[a + 1]]
            around_b = nb_idx[nb_ptr[b] : nb_ptr[b + 1]]
        else:
            around_a = ring_idx[ring_ptr[a] : ring_ptr[a + 1]]
            around_b = ring_idx[ring_ptr[b] : ring_ptr[b + 1]]
        if anti is not None and q_cur < q_jump and since >= params.antipodal_after:
            # the antipodes, like jump points while q is below q_min: (anti(b), b) and (a, anti(a)) join
            # the grid as one more row and column
            xa, xb = anti[b], anti[a]
            if xa >= 0 and xa not in around_a:
                around_a = np.append(around_a, xa)
            if xb >= 0 and xb not in around_b:
                around_b = np.append(around_b, xb)
        n_cols = len(around_b)
        # the pairs N(a) x N(b) as a broadcast (rows, n_cols) grid; pair m is (around_a[m // n_cols],
        # around_b[m % n_cols])
        ii, jj = around_a[:, None], around_b[None, :]
        q = np.exp(-pair_energy(prep, ii, jj)).ravel()
        seen.append((ii * n + jj).ravel())  # ordered keys; made unordered once, after the search
        around_a_list, around_b_list = around_a.tolist(), around_b.tolist()
        valid = (ii != jj).ravel()
        for x, y in ((a, b), (b, a)):  # the current state, in either order (N(p) holds no repeats)
            if x in around_a_list and y in around_b_list:
                valid[around_a_list.index(x) * n_cols + around_b_list.index(y)] = False
        # a forbidden pair, or one in a tabu surrounding, has a contact of it on either side of the grid:
        # looked for only when both sides hold a vertex of one (most iterations lie away from them all)
        if forbidden and forbidden_v[around_a].any() and forbidden_v[around_b].any():
            keys = (np.minimum(ii, jj) * n + np.maximum(ii, jj)).ravel()
            valid &= ~(keys[:, None] == forbidden_arr[None, :]).any(axis=1)
        if regions:
            # every tabu surrounding at once: a pair is in one when its contacts are in that region's two
            # halves, in either order; (ka, R) @ (R, n_cols) counts the regions holding each pair
            if region_a is None:
                region_a = np.array([r[0] for r in regions], dtype=np.float64)
                region_b = np.array([r[1] for r in regions], dtype=np.float64)
                region_v = (region_a + region_b).any(axis=0)  # the vertices in some region's half
            if region_v[around_a].any() and region_v[around_b].any():
                ra_a, rb_b = region_a[:, around_a], region_b[:, around_b]
                rb_a, ra_b = region_b[:, around_a], region_a[:, around_b]
                valid &= ((ra_a.T @ rb_b) + (rb_a.T @ ra_b) == 0).ravel()
        qv = np.where(valid, q, -1.0)
        m = int(qv.argmax())
        if qv[m] > q_best:
            # (C) a new optimum
            q_best = float(qv[m])
            since = 0
            next_a, next_b = around_a_list[m // n_cols], around_b_list[m % n_cols]
            move = _move_key(vl, a, b, next_a, next_b, bins)
        else:
            # (D) tabu filter and frequency diversification, best-first: the state-visit penalty only
            # lowers q_next, so candidates are taken in order of q - vertex penalty until none can win
            pen = (vertex_visits[around_a][:, None] + vertex_visits[around_b][None, :]).ravel()
            q_penalised = np.where(valid, q - r_vertex * pen, -np.inf)
            order = (-q_penalised).argsort()
            q_penalised_list = q_penalised.tolist()
            best_val, m, m_tabu, best_tabu = -np.inf, -1, -1, -np.inf
            for c in order.tolist():
                bound = q_penalised_list[c]
                if bound == -np.inf or bound <= best_val:
                    break
                x, y = around_a_list[c // n_cols], around_b_list[c % n_cols]
                val = bound - r_state * state_visits.get(x * n + y if x < y else y * n + x, 0)
                if val <= best_val:
                    continue
                cand_move = _move_key(vl, a, b, x, y, bins)
                if params.t and cand_move in recent:
                    if val > best_tabu:
                        m_tabu, best_tabu, tabu_move = c, val, cand_move
                    continue
                best_val, m, move = val, c, cand_move
            if m < 0:
                if m_tabu < 0:
                    # no move left: every neighbour lies around an accepted grasp (the 1-ring of an
                    # accepted optimum) or the mesh has a handful of vertices; start afresh elsewhere
                    start = fresh()
                    if start is None:
                        break
                    a, b = start
                    q_cur = q_pair(a, b)
                    visit(a, b)
                    states.append((a, b))
                    qs.append(q_cur)
                    since += 1
                    continue
                m, move = m_tabu, tabu_move  # aspiration: every move is tabu
            next_a, next_b = around_a_list[m // n_cols], around_b_list[m % n_cols]
            since += 1
        if params.t:
            recent.append(move)
        if since == 0:
            best = (next_a, next_b)
        q_new = float(q[m])
        if q_new < q_cur:
            n_down += 1
        a, b, q_cur = next_a, next_b, q_new
        visit(a, b)
        states.append((a, b))
        qs.append(q_cur)
        if since < params.l:
            continue
        # (E) a prominent optimum: global constraints
        n_optima += 1
        since = 0
        i_b, j_b = best
        length = float(np.linalg.norm(v[j_b] - v[i_b]))
        if q_best < params.q_min:
            verdict = Verdict(False, "below_q_min")
        elif not lo_open <= length <= hi_open:
            verdict = Verdict(False, "outside_opening")
        elif check is not None:
            verdict = check(mesh, i_b, j_b)
        else:
            verdict = Verdict(True)
        if (
            not verdict.ok
            and params.basin_checks
            and check is not None
            and verdict.reason in ("collision", "unreachable")
        ):
            for x, y, qx in _basin_alternatives(
                v,
                states[basin_from:],
                qs[basin_from:],
                (i_b, j_b),
                params,
                forbidden,
                regions,
                lo_open,
                hi_open,
                tree,
            ):
                alt = check(mesh, x, y)
                if alt.ok:
                    rejected[verdict.reason] += 1  # the optimum itself stays refused
                    forbidden.append(min(i_b, j_b) * n + max(i_b, j_b))
                    if params.refused_radius > 0:
                        regions.append(pair_region(v, i_b, j_b, params.refused_radius, tree))
                    i_b, j_b, q_best, verdict = x, y, qx, alt
                    break
                # a refused alternative is never offered again, and its surroundings turn tabu with the
                # optimum's below
                forbidden.append(min(x, y) * n + max(x, y))
                if params.refused_radius > 0 and alt.reason in ("collision", "unreachable"):
                    regions.append(pair_region(v, x, y, params.refused_radius, tree))
            region_a = region_b = None
        if verdict.ok:
            accepted.append(Accepted(i_b, j_b, q_best, verdict.placement))
            last_accept = it
            if len(accepted) >= params.k:
                break
            if params.distinct > 0:
                regions.append(pair_region(v, i_b, j_b, params.distinct, tree))
                region_a = region_b = None
        else:
            if verdict.reason not in rejected:
                raise ValueError(f"check returned reason {verdict.reason!r}, not one of {REJECT_REASONS}")
            rejected[verdict.reason] += 1
            if params.refused_radius > 0 and verdict.reason in ("collision", "unreachable"):
                # the pairs around an optimum the hand cannot take collide alike: tabu too
                regions.append(pair_region(v, i_b, j_b, params.refused_radius, tree))
                region_a = region_b = None
        forbidden.append(min(i_b, j_b) * n + max(i_b, j_b))
        forbidden_arr = np.array(forbidden, dtype=np.int64)
        forbidden_v[forbidden_arr // n] = forbidden_v[forbidden_arr % n] = True
        q_best = 0.0
        basin_from = len(states)
        if (verdict.reason in params.restart_on and not verdict.ok) or (
            verdict.ok and params.restart_after_accept
        ):
            start = fresh()
            if start is not None:
                # diversification: a refused optimum's basin has been searched (or an accepted grasp's
                # taken); go on from an opposed pair elsewhere on the part
                a, b = start
                q_cur = q_pair(a, b)
                q_best, best = q_cur, (a, b)  # the fresh pair is the new basin's first optimum
                visit(a, b)
                states[-1] = (a, b)
                qs[-1] = q_cur

    ordered = np.concatenate(seen)
    lo, hi = np.divmod(ordered, n)
    allkeys = np.sort(np.minimum(lo, hi) * n + np.maximum(lo, hi))
    allkeys = allkeys[allkeys % (n + 1) != 0]  # drop (i, i): key i * n + i is the only multiple of n + 1
    n_pairs = int(np.count_nonzero(np.r_[True, allkeys[1:] != allkeys[:-1]])) if allkeys.size else 0
    accepted.sort(key=lambda g: -g.q)
    if accepted and len(accepted) >= params.k:
        status, reason = "ok", ""
    elif accepted:
        status, reason = "ok", _reason_text(params, rejected, len(accepted))
    else:
        status, reason = "not_graspable", _reason_text(params, rejected, 0)
    stats = SearchStats(
        n_iter=n_iter,
        n_down=n_down,
        n_pairs=n_pairs,
        pairs_fraction=n_pairs / (n * (n - 1) / 2),
        n_optima=n_optima,
        q_best=accepted[0].q if accepted else 0.0,
        ms=1000.0 * (time.perf_counter() - t0),
    )
    return SearchResult(
        status=status,
        reason=reason,
        accepted=tuple(accepted),
        rejected=rejected,
        stats=stats,
        states=np.array(states, dtype=np.int64),
        q=np.array(qs, dtype=np.float64),
    )


def exhaustive_search(
    mesh: Mesh, quality_params: QualityParams = _QUALITY, *, chunk: int = 1 << 18
) -> tuple[float, int, int]:
    """The global maximum of q over all unordered vertex pairs, in blocks of about ``chunk`` pairs.

    Returns ``(q_max, i, j)`` with ``i < j``. Memory stays bounded by ``chunk`` pairs at a time (about
    320 bytes a pair in :func:`pair_energy`); the result does not depend on ``chunk`` (the first pair of
    least energy in row-major order wins).
    """
    n = mesh.n_vertices
    prep = prepare(mesh, quality_params)
    rows = max(1, chunk // max(n, 1))
    best_e, bi, bj = np.inf, 0, 1
    for s in range(0, n - 1, rows):
        e_ = min(s + rows, n - 1)
        i = np.arange(s, e_)[:, None]
        j = np.arange(s + 1, n)[None, :]
        en = pair_energy(prep, i, j)
        en = np.where(j > i, en, np.inf)
        k = int(np.argmin(en))
        if en.flat[k] < best_e:
            best_e = float(en.flat[k])
            bi, bj = int(i[k // en.shape[1], 0]), int(j[0, k % en.shape[1]])
    return float(np.exp(-best_e)), bi, bj


def contact_candidates(
    mesh: Mesh, quality_params: QualityParams = _QUALITY, q_min: float = 0.95
) -> np.ndarray:
    """The vertices (sorted ids) that can be a contact of a pair reaching ``q_min``, by their own features.

    Each energy term of :func:`graspsearch.features.pair_energy` is >= 0, and for every pair holding vertex
    ``a`` the sum is at least ``a``'s share alone: its normal cone in the opposite term (``alpha >=
    cone``), in the friction term (the worse contact's ``alpha`` is at least ``a``'s) and its concavity,
    and the height term of a contact ``a``'s height (the lower contact is no higher; the finger's need is
    at least ``min(clear_tip, clear_side) + clear_margin`` whatever the axis's tilt). A vertex whose share
    alone exceeds ``-log q_min`` is in no such pair.
    """
    p = prepare(mesh, quality_params)
    qp = quality_params
    e_max = -math.log(q_min) if q_min > 0 else math.inf
    cone = p.table_i[15]
    floor = 1.0 / math.sqrt(1.0 + (qp.friction_cap * qp.mu) ** 2)  # the friction cap (see pair_energy)
    c = np.maximum(np.cos(np.minimum(cone, 0.5 * math.pi)), floor)
    friction = (1.0 / (c * c) - 1.0) / (qp.mu * qp.sigma_friction) ** 2
    need = min(qp.clear_tip, qp.clear_side) + qp.clear_margin
    short = np.maximum(max(need, p.h_ref) - p.h, 0.0)
    share = cone * cone / qp.sigma_opposite**2 + friction + p.e_conc + short * short / qp.sigma_height**2
    return np.flatnonzero(share <= e_max * (1.0 + 1e-9) + 1e-12)


def _bounded_pairs(mesh: Mesh, qp: QualityParams, q_min: float, chunk: int):
    """Blocks ``(i, j, tested)`` of the vertex pairs the bounds of :func:`reaches_q_min` leave (each
    unordered pair once, in no particular order of its contacts): the only pairs that can reach
    ``q_min > 0``; ``tested`` counts the candidate pairs tested against the bounds so far."""
    p = prepare(mesh, qp)
    cand = contact_candidates(mesh, qp, q_min)
    if cand.size < 2:
        return
    e_max = -math.log(q_min)
    slack = 1e-9
    a_max = qp.sigma_opposite * math.sqrt(e_max)
    if e_max < (qp.friction_cap / qp.sigma_friction) ** 2:  # else the capped friction term allows any angle
        a_max = min(a_max, math.atan(qp.mu * qp.sigma_friction * math.sqrt(e_max)))
    cone = p.table_i[15]
    # best first (the smallest share of the energy), so a mesh with such a pair answers in the first block
    cand = cand[np.argsort(cone[cand] + 1e-3 * p.e_conc[cand], kind="stable")]
    v, nrm = p.v[cand], p.nrm[cand]
    cos_beta = np.cos(np.clip(a_max + slack - cone[cand], 0.0, math.pi))
    reach = qp.max_opening + qp.sigma_opening * math.sqrt(e_max) + slack
    low = qp.min_opening - qp.sigma_opening * math.sqrt(e_max) - slack if qp.min_opening > 0 else 0.0
    v2 = np.einsum("ij,ij->i", v, v)
    nv = np.einsum("ij,ij->i", nrm, v)
    m = cand.size
    start, rows, tested = 0, 32, 0
    while start < m:
        stop = min(start + rows, m)
        vi, ni = v[start:stop], nrm[start:stop]
        # d = v_j - v_i for the block's rows i against the candidates j after them (the pairs with an
        # earlier j were taken with that j's block)
        vj, nj = v[start:], nrm[start:]
        l2 = v2[start:stop, None] + v2[None, start:] - 2.0 * (vi @ vj.T)
        length = np.sqrt(np.maximum(l2, 0.0))
        ci = np.einsum("ij,ij->i", ni, vi)[:, None] - ni @ vj.T  # -n_i . d
        cj = nv[None, start:] - vi @ nj.T  # n_j . d
        tol = 1e-9 * (1.0 + length)
        ok = (length <= reach) & (length >= low)
        ok &= ci >= cos_beta[start:stop, None] * length - tol
        ok &= cj >= cos_beta[None, start:] * length - tol
        ok[:, : stop - start] &= np.triu(np.ones((stop - start, stop - start), dtype=bool), 1)
        tested += ok.size
        ia, jb = np.nonzero(ok)
        yield cand[start + ia], cand[start + jb], tested
        start, rows = stop, min(2 * rows, max(32, chunk // m))


def reaches_q_min(
    mesh: Mesh,
    quality_params: QualityParams = _QUALITY,
    q_min: float = 0.95,
    *,
    chunk: int = 1 << 16,
    max_tests: int = 1 << 22,
) -> bool:
    """Whether some vertex pair of ``mesh`` may have ``q >= q_min``: False only when none has (exact,
    without evaluating every pair); True when one has, or when deciding would take more than
    ``max_tests`` candidate pairs tested against the bounds (about 80 ms; never on the development
    parts and scan objects, whose candidates are a few hundred to a few thousand).

    Only the :func:`contact_candidates` can be contacts, and of their pairs only those whose axis lies
    within ``beta = alpha_max - cone`` of each contact's inward normal, where ``alpha_max`` is the largest
    contact angle the friction and opposite terms allow on their own, and whose length the opening term
    allows. :func:`graspsearch.features.pair_energy` then decides on those few pairs, in both orders,
    as the search evaluates them. The candidates are taken best first in blocks of rows (growing from
    32), so on a mesh that has such a pair the answer comes from the first block: about 1 ms on the
    development parts and scan objects, against the 1 000 iterations (~100 ms) a search spends to learn
    that none exists.
    """
    if q_min <= 0:
        return mesh.n_vertices >= 2
    p = prepare(mesh, quality_params)
    for i, j, tested in _bounded_pairs(mesh, quality_params, q_min, chunk):
        if i.size:
            e = np.minimum(pair_energy(p, i, j), pair_energy(p, j, i))
            if bool((np.exp(-e) >= q_min).any()):
                return True
        if tested > max_tests:
            return True  # not ruled out within the budget: let the search look
    return False


def pairs_at_q_min(
    mesh: Mesh, quality_params: QualityParams = _QUALITY, q_min: float = 0.95, *, chunk: int = 1 << 16
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every vertex pair of ``mesh`` with ``q >= q_min > 0``, best first: ``(i, j, q)``, (m,) arrays with
    ``i < j`` and ``q`` of that order, ties in the order of the pairs' keys ``i * n + j``.

    Exact, as :func:`reaches_q_min`, whose bounds leave few pairs to score: on the development parts
    about as fast as finding every vertex's antipode."""
    if not q_min > 0:
        raise ValueError(f"q_min must be > 0 (every pair reaches 0), got {q_min!r}")
    n = mesh.n_vertices
    p = prepare(mesh, quality_params)
    keep_i, keep_j, keep_q = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)], [np.zeros(0)]
    for a, b, _ in _bounded_pairs(mesh, quality_params, q_min, chunk):
        if not a.size:
            continue
        i, j = np.minimum(a, b), np.maximum(a, b)
        q = np.exp(-pair_energy(p, i, j))
        ok = q >= q_min
        keep_i.append(i[ok])
        keep_j.append(j[ok])
        keep_q.append(q[ok])
    i, j, q = np.concatenate(keep_i), np.concatenate(keep_j), np.concatenate(keep_q)
    order = np.lexsort((i * n + j, -q))
    return i[order], j[order], q[order]
