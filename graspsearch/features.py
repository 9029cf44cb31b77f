"""The grasp quality q(p1, p2) of a vertex pair: six local features combined by the product T-norm.

Paper section 5. For a pair of contact vertices p1, p2 with outward unit normals n1, n2, let
``L = |p2 - p1|`` and ``u = (p2 - p1) / L``. The fingers squeeze along u, so finger 1 pushes on p1 along
+u and the ideal outward normal there is -u (and +u at p2). ``alpha_k`` is the angle between n_k and its
ideal direction, in [0, pi].

Primary values f_i (the deviation from the optimum; 0 is ideal), in the order of
:data:`graspsearch.result.FEATURE_NAMES`:

``opposite`` (radians)
    ``sqrt(alpha_1**2 + alpha_2**2)``: the normals are anti-parallel and each points away from the other
    contact along the line joining them.
``opening`` (metres)
    how far L lies outside the gripper's range ``[min_opening, max_opening]`` (0 inside it).
``friction`` (unitless, at most ``friction_cap``)
    ``max_k tan(alpha_k) / mu``: the tangential-to-normal force ratio a squeeze along u needs at the
    worse contact, over the friction coefficient; below 1 the contacts are inside their friction cones.
    A contact whose normal faces the other finger (alpha >= 90 deg) needs unbounded friction: the value is
    capped at ``friction_cap`` so q keeps a slope (other features still rank such pairs).
``torque`` (metres)
    the distance of the centre of gravity from the grasp axis: the lever arm of gravity about the axis
    between two point contacts, i.e. the torque per unit weight the fingers must resist when the object
    turns about the axis.
``concavity`` (1/metre)
    ``sqrt(c_1**2 + c_2**2)`` with ``c_k = max(mesh.concavity[p_k], 0)``: only concave curvature costs.
``height`` (metres)
    ``max(0, h_need - h_low)``: how far the lower contact (``h_low`` above the base plane ``mesh.base_z``)
    lies below the height a finger needs there, ``h_need = max(height_ref * H, clear_tip * cos(phi) +
    clear_side * sin(phi) + clear_margin)`` with H the object's height and phi the closing axis's tilt
    from the horizontal: a finger closing from above reaches ``clear_tip`` below its contact, and on a
    tilted axis the lower finger's own thickness ``clear_side`` hangs below it too. The planner takes the
    ``clear_*`` values from its hand (tip beyond the pad, finger thickness, the collision margins), so the
    search does not spend its optima on contacts from which every approach would meet the table.

The contacts' normal cones (``mesh.normal_cone``: a flat pad on a vertex near a crease may rest on the
faces around it) widen both angles: ``alpha_k`` is the angle to the ideal direction plus the cone of p_k.

Normalised values ``exp(-f_i**2 / sigma_i**2)`` in [0, 1]; ``q = prod_i exp(-f_i**2 / sigma_i**2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from .mesh import Mesh
from .result import FEATURE_NAMES

__all__ = ["QualityParams", "PAPER_QUALITY", "quality", "prepare", "Prepared", "pair_energy"]


@dataclass(frozen=True)
class QualityParams:
    """Parameters of the quality measure (spreads of the Gauss normalisation, gripper, friction).

    The paper gives no values for these. They are calibrated against an independent judge on real parts
    (``graspsearch bench calibrate``, README "Measured"): about 19 600 candidate pairs of 50 parts of the
    development set, each labelled by the judge's verdict at its true first-touch contacts (force closure
    at friction 0.4 with the true face normals), scored by q. The friction feature at ``mu = 0.4`` with
    the contacts' normal cones separates the classes, and ``sigma_friction`` puts the cone's boundary just
    below ``q_min = 0.95``; the other spreads are wide enough not to refuse pairs that hold. Without the
    height feature (it stands for the table, which the label leaves to step (E)), the area under the ROC
    curve is 0.93 and at q >= 0.95 98 % of the pairs hold (precision) while 61 % of the pairs that hold
    reach it (recall); the spreads chosen on the paper's four objects (:data:`PAPER_QUALITY`) let almost
    no pair of these parts reach q_min. Table 1's predicates hold with the calibrated values as they did
    with the first ones (``bench table1``, ``bench table1 --spreads paper``).
    """

    sigma_opposite: float = 4.0  #: radians of combined normal misalignment (a tie-breaker inside the cone)
    sigma_opening: float = 0.005  #: metres outside the opening range
    sigma_friction: float = 5.0  #: needed over available friction: the cone boundary gives exp(-1/25)
    sigma_torque: float = 0.3  #: metres of lever arm of gravity about the grasp axis
    sigma_concavity: float = 120.0  #: 1/metre: a hollow of radius 8 mm under one finger gives exp(-1)
    sigma_height: float = 0.003  #: metres of finger clearance missing above the base plane
    mu: float = 0.4  #: Coulomb friction coefficient of the finger pads on the object
    min_opening: float = 0.0  #: metres, the smallest distance the fingers can hold
    max_opening: float = 0.08  #: metres, the widest the gripper opens
    height_ref: float = 0.0  #: object heights above the base plane from which a contact is clear of it
    clear_tip: float = 0.0  #: metres a finger reaches beyond its contact along the approach
    clear_side: float = 0.0  #: metres a finger reaches beyond its contact along the closing axis
    clear_margin: float = 0.0  #: metres every part of the hand keeps above the base plane
    friction_cap: float = 10.0  #: largest friction primary value (see the module doc)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"quality.{f.name} must be a finite number, got {v!r}")
            if f.name.startswith("sigma_") and v <= 0:
                raise ValueError(f"quality.{f.name} must be > 0, got {v!r}")
            if (f.name.startswith("clear_") or f.name == "height_ref") and v < 0:
                raise ValueError(f"quality.{f.name} must be >= 0, got {v!r}")
        if self.mu <= 0:
            raise ValueError(f"quality.mu must be > 0, got {self.mu!r}")
        if not 0 <= self.min_opening < self.max_opening:
            raise ValueError(
                f"quality.min_opening/max_opening must satisfy 0 <= min < max, got "
                f"{self.min_opening!r}, {self.max_opening!r}"
            )
        if self.friction_cap <= 0:
            raise ValueError(f"quality.friction_cap must be > 0, got {self.friction_cap!r}")


#: The spreads first chosen on the paper's four test objects (friction 0.5, narrow spreads, the height
#: feature in object heights): Table 1 holds with them as with the defaults (``bench table1 --spreads
#: paper``), but on real parts almost no pair reaches ``q_min`` (see :class:`QualityParams`).
PAPER_QUALITY = QualityParams(
    sigma_opposite=0.5,
    sigma_opening=0.005,
    sigma_friction=2.0,
    sigma_torque=0.05,
    sigma_concavity=60.0,
    sigma_height=0.025,
    mu=0.5,
    height_ref=0.5,
)


@dataclass(frozen=True, eq=False)
class Prepared:
    """Per-vertex arrays of one mesh under one :class:`QualityParams`, computed once (see :func:`prepare`).

    Attributes
    ----------
    v : (n, 3) float64, vertices, metres
    nrm : (n, 3) float64, outward unit normals
    r : (n, 3) float64, ``cog - v``, metres
    r2 : (n,) float64, ``|cog - v|**2``
    e_conc : (n,) float64, ``max(concavity, 0)**2 / sigma_concavity**2`` (the concavity energy per vertex)
    h : (n,) float64, metres above the base plane
    h_ref : float, metres: ``height_ref`` times the object's height
    table_i, table_j : (17, n) float64, what a pair needs of its first and of its second contact, one
        quantity per row (component-major, so that the pairs lie along the fast axes), so that one gather
        per contact and one sum ``table_i[:, i] + table_j[:, j]`` fetch it all: ``table_i`` holds the
        rows ``-v, r, -nrm, 0, 0, 0, r2, e_conc, h, cone, 0`` and ``table_j`` the rows
        ``v, 0, 0, 0, 0, 0, 0, nrm, 0, e_conc, h, 0, cone``. The sum's first 12 rows are the vectors
        ``d = v_j - v_i, r_i, -n_i, n_j`` of a (4, 3) block, exactly (IEEE ``x + (-y)`` is ``x - y``, and
        adding 0 changes at most the sign of a zero); row 12 is ``r2_i``, row 13 ``e_conc_i + e_conc_j``,
        rows 15 and 16 the two contacts' cones (row 14 is read from the tables: the lower contact's height)
    """

    params: QualityParams
    v: np.ndarray
    nrm: np.ndarray
    r: np.ndarray
    r2: np.ndarray
    e_conc: np.ndarray
    h: np.ndarray
    h_ref: float
    table_i: np.ndarray
    table_j: np.ndarray


def prepare(mesh: Mesh, params: QualityParams = QualityParams()) -> Prepared:
    """Precompute the per-vertex arrays :func:`pair_energy` needs (kept with the mesh per params)."""
    return mesh.memo(("features", "prepared", params), lambda: _prepare(mesh, params))


def _prepare(mesh: Mesh, params: QualityParams) -> Prepared:
    v = mesh.vertices
    r = mesh.cog[None, :] - v
    h = v[:, 2] - mesh.base_z
    h_ref = params.height_ref * max(float(h.max()), 0.0)
    conc = np.maximum(mesh.concavity, 0.0)
    r2 = np.einsum("ij,ij->i", r, r)
    e_conc = conc**2 / params.sigma_concavity**2
    nrm = mesh.normals
    cone = np.asarray(mesh.normal_cone, dtype=np.float64)
    zero3, zero = np.zeros_like(v), np.zeros_like(r2)
    table_i = np.ascontiguousarray(np.column_stack([-v, r, -nrm, zero3, r2, e_conc, h, cone, zero]).T)
    table_j = np.ascontiguousarray(np.column_stack([v, zero3, zero3, nrm, zero, e_conc, h, zero, cone]).T)
    out = Prepared(
        params=params,
        v=v,
        nrm=nrm,
        r=r,
        r2=r2,
        e_conc=e_conc,
        h=h,
        h_ref=h_ref,
        table_i=table_i,
        table_j=table_j,
    )
    return out


def _cosines(p: Prepared, i: np.ndarray, j: np.ndarray):
    """Shared geometry of pairs: (u (k,3), L (k,), cos alpha_1 (k,), cos alpha_2 (k,))."""
    d = p.v[j] - p.v[i]
    length = np.sqrt(np.einsum("...j,...j->...", d, d))
    u = d / np.maximum(length, 1e-12)[..., None]
    c1 = -np.einsum("...j,...j->...", p.nrm[i], u)
    c2 = np.einsum("...j,...j->...", p.nrm[j], u)
    return u, length, c1, c2


def _friction_sq(c: np.ndarray, mu: float, cap: float) -> np.ndarray:
    """Squared friction primary value of a contact from cos alpha: ``min(tan(alpha) / mu, cap) ** 2``.

    ``tan(alpha)**2 = 1 / cos(alpha)**2 - 1``; clamping cos alpha from below at the angle where
    ``tan(alpha) / mu = cap`` applies the cap (and covers alpha >= 90 deg) in one call.
    """
    c = np.minimum(np.maximum(c, 1.0 / math.sqrt(1.0 + (cap * mu) ** 2)), 1.0)
    return (1.0 / (c * c) - 1.0) * (1.0 / (mu * mu))


def pair_energy(p: Prepared, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """``-log q`` of pairs ``(i, j)`` (index arrays of equal or broadcastable shape, trusted), float64 >= 0.

    The search's inner loop: one gather per contact from ``p.table_i`` and ``p.table_j``, one sum that
    lays out the geometry of every pair as a (4, 3) block of vectors, one product and one sum for their
    four dot products with ``d = v_j - v_i`` (``d.d, r_i.d, -n_i.d, n_j.d``), then about 25 numpy calls
    over the pairs, no validation. Small axes (components, contacts, terms) lead and the pairs trail, so
    every call runs over long contiguous rows. The six energy terms are written into six consecutive rows
    of the sum (rows 9-14; the concavity term is row 13 already) and added by one reduction, in the order
    opposite, opening, friction, torque, concavity, height. The friction term uses the worse contact,
    ``min(cos alpha_1, cos alpha_2)``.
    """
    q = p.params
    ti = p.table_i.take(i, axis=1)  # (15,) + i.shape, C-contiguous (unlike table_i[:, i])
    tj = p.table_j.take(j, axis=1)
    s = ti + tj  # (15,) + pairs: the vectors d, r_i, -n_i, n_j, then r2_i, e_conc_i + e_conc_j (Prepared)
    g = s[0:12].reshape((4, 3) + s.shape[1:])
    dots = np.add.reduce(g * g[0:1], axis=1)  # (4,) + pairs: d.d, r_i.d, -n_i.d, n_j.d
    terms = s[9:15]  # (6,) + pairs: rows 9-11 (n_j) are free now; row 12 (r2_i) is read before written
    l2 = np.maximum(dots[0], 1e-24)
    inv_len = 1.0 / np.sqrt(l2)
    # cos alpha of both contacts stacked on a leading axis, so each following call serves both; alpha
    # widened by each contact's normal cone (rows 15 and 16: the worst face a flat pad may rest on)
    cos_a = dots[2:4] * inv_len
    np.minimum(cos_a, 1.0, out=cos_a)
    np.maximum(cos_a, -1.0, out=cos_a)
    alpha = np.arccos(cos_a)
    alpha += s[15:17]
    np.minimum(alpha, math.pi, out=alpha)
    alpha_worse = np.maximum(alpha[0], alpha[1])
    alpha *= alpha
    np.multiply(alpha[0] + alpha[1], 1.0 / q.sigma_opposite**2, out=terms[0, ...])
    length = l2 * inv_len
    excess = np.maximum(length - q.max_opening, 0.0)
    if q.min_opening > 0:
        excess = np.maximum(excess, q.min_opening - length)
    np.multiply(excess * excess, 1.0 / q.sigma_opening**2, out=terms[1, ...])
    # friction of the worse contact, as _friction_sq
    cos_worse = np.maximum(
        np.cos(np.minimum(alpha_worse, 0.5 * math.pi)), 1.0 / math.sqrt(1.0 + (q.friction_cap * q.mu) ** 2)
    )
    cos_worse *= cos_worse
    np.multiply(1.0 / cos_worse - 1.0, 1.0 / (q.mu * q.sigma_friction) ** 2, out=terms[2, ...])
    r_dot_d = dots[1]
    np.multiply(np.maximum(s[12] - r_dot_d * r_dot_d / l2, 0.0), 1.0 / q.sigma_torque**2, out=terms[3, ...])
    # height: the lower contact against what a finger needs there (d_z / L is sin of the axis's tilt)
    short = height_shortfall(p, np.minimum(ti[14], tj[14]), np.abs(s[2]) * inv_len)
    np.multiply(short * short, 1.0 / q.sigma_height**2, out=terms[5, ...])  # terms[4]: e_conc_i + e_conc_j
    return np.add.reduce(terms, axis=0)


def _check_pairs(mesh: Mesh, i, j) -> tuple[np.ndarray, np.ndarray]:
    ii = np.asarray(i)
    jj = np.asarray(j)
    for name, a in (("i", ii), ("j", jj)):
        if a.size and not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"{name} must be integer vertex indices, got dtype {a.dtype}")
        if a.size and (a.min() < 0 or a.max() >= mesh.n_vertices):
            raise ValueError(f"{name} holds vertex indices outside [0, {mesh.n_vertices})")
    if ii.shape != jj.shape:
        raise ValueError(f"i and j must have the same shape, got {ii.shape} and {jj.shape}")
    ii = ii.astype(np.int64, copy=False).reshape(-1)
    jj = jj.astype(np.int64, copy=False).reshape(-1)
    if np.any(ii == jj):
        raise ValueError("i and j must name two different vertices in every pair")
    return ii, jj


def primary_features(mesh: Mesh, i: np.ndarray, j: np.ndarray, params: QualityParams = QualityParams()):
    """The six primary values f_i of pairs ``(i, j)`` (trusted index arrays (k,)), keyed by FEATURE_NAMES.

    Units: see the module doc. Returns ``dict[str, (k,) float64]``.
    """
    p = prepare(mesh, params)
    u, length, c1, c2 = _cosines(p, i, j)
    cone = mesh.normal_cone
    a1 = np.minimum(np.arccos(np.clip(c1, -1.0, 1.0)) + cone[i], math.pi)
    a2 = np.minimum(np.arccos(np.clip(c2, -1.0, 1.0)) + cone[j], math.pi)
    fr = np.sqrt(
        _friction_sq(np.cos(np.minimum(np.maximum(a1, a2), 0.5 * math.pi)), params.mu, params.friction_cap)
    )
    rd = np.einsum("ij,ij->i", p.r[i], u)
    conc = np.maximum(mesh.concavity, 0.0)
    return {
        "opposite": np.sqrt(a1**2 + a2**2),
        "opening": np.maximum(np.maximum(length - params.max_opening, params.min_opening - length), 0.0),
        "friction": fr,
        "torque": np.sqrt(np.maximum(p.r2[i] - rd**2, 0.0)),
        "concavity": np.hypot(conc[i], conc[j]),
        "height": height_shortfall(p, np.minimum(p.h[i], p.h[j]), np.abs(u[:, 2])),
    }


def height_shortfall(p: Prepared, h_low: np.ndarray, sin_tilt: np.ndarray) -> np.ndarray:
    """The height primary value (metres, see the module doc) of pairs whose lower contact lies ``h_low``
    metres above the base plane and whose closing axis has ``sin_tilt`` = sin(tilt from the horizontal)."""
    q = p.params
    need = (
        q.clear_tip * np.sqrt(np.maximum(1.0 - sin_tilt**2, 0.0)) + q.clear_side * sin_tilt + q.clear_margin
    )
    return np.maximum(np.maximum(need, p.h_ref) - h_low, 0.0)


def quality(mesh: Mesh, i, j, params: QualityParams = QualityParams(), *, explain: bool = False):
    """Grasp quality q of vertex pairs, vectorised.

    Parameters
    ----------
    mesh : the object's surface
    i, j : (k,) int arrays of vertex ids, the two contacts of each pair (``i[m] != j[m]``)
    params : spreads, friction coefficient and opening range
    explain : also return the primary and the normalised value of each feature

    Returns
    -------
    q : (k,) float64 in [0, 1]
    primary : only with ``explain``: ``dict[name, (k,) float64]``, f_i in the units of the module doc
    normalised : only with ``explain``: ``dict[name, (k,) float64]``, ``exp(-f_i**2 / sigma_i**2)``

    Raises
    ------
    ValueError
        naming ``i`` or ``j`` when they are not integer ids of distinct vertices of the mesh, or differ in
        shape.
    """
    ii, jj = _check_pairs(mesh, i, j)
    q = np.exp(-pair_energy(prepare(mesh, params), ii, jj))
    if not explain:
        return q
    primary = primary_features(mesh, ii, jj, params)
    sig = {
        "opposite": params.sigma_opposite,
        "opening": params.sigma_opening,
        "friction": params.sigma_friction,
        "torque": params.sigma_torque,
        "concavity": params.sigma_concavity,
        "height": params.sigma_height,
    }
    normalised = {name: np.exp(-(primary[name] ** 2) / sig[name] ** 2) for name in FEATURE_NAMES}
    return q, primary, normalised
