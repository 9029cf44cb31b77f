"""What the pipeline returns: ranked grasps per object, or why there are none.

These are plain frozen dataclasses of numpy arrays and Python scalars. The wire messages of
``client/protocol.py`` carry the same field names (``Grasp`` and ``GraspMsg``, ...), and
``service/convert.py`` copies between them by name: a field appended here (with a default; none is renamed
or removed) needs its wire field of the same name there (``tests/test_planfile.py`` checks it).

Frames and units: world frame, z up, metres; poses are ``world_M_tool`` (4, 4) float64.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["FEATURE_NAMES", "REJECT_REASONS", "Grasp", "ObjectInfo", "SearchStats", "Plan"]

#: The paper's six local features, in order (section 5.1).
FEATURE_NAMES: tuple[str, ...] = ("opposite", "opening", "friction", "torque", "concavity", "height")

#: Why a prominent optimum was not accepted (counts per reason are returned with every plan); "too_wide":
#: the part was refused before any search, wider in every direction than the hand opens (count 1).
REJECT_REASONS: tuple[str, ...] = ("below_q_min", "outside_opening", "collision", "unreachable", "too_wide")


@dataclass(frozen=True, eq=False)
class SearchStats:
    """Statistics of one tabu search (the columns of the paper's Table 1)."""

    n_iter: int = 0  #: iterations (steps B-D) done
    n_down: int = 0  #: moves that decreased q
    n_pairs: int = 0  #: distinct unordered vertex pairs whose q was evaluated
    pairs_fraction: float = 0.0  #: n_pairs / (n (n - 1) / 2)
    n_optima: int = 0  #: prominent optima checked at step (E)
    q_best: float = 0.0  #: best q of an accepted grasp (0 when none)
    ms: float = 0.0  #: wall time of the search, milliseconds


@dataclass(frozen=True, eq=False)
class Grasp:
    """One executable two-finger grasp.

    Attributes
    ----------
    object_id : id of the object (segment) it grasps
    vertices : (2,) int64, the contact vertices' ids in the object's mesh
    contacts : (2, 3) float64, contact points, metres, world frame
    normals : (2, 3) float64, outward unit surface normals at the contacts
    quality : q(p1, p2) in [0, 1] (paper section 5.2)
    features : normalised feature values in [0, 1], keyed by :data:`FEATURE_NAMES`
    primary : primary feature values f_i (deviation from the optimum, units in ``graspsearch.features``)
    pose : (4, 4) float64, ``world_M_tool`` at the grasp: tool z is the approach direction, tool y the
        closing axis (finger 1 at -y, finger 2 at +y), origin midway between the finger pads
    pregrasp : (4, 4) float64, ``world_M_tool`` a few centimetres back along the approach
    width : float, opening of the fingers before closing, metres (contact distance plus clearance)
    joints : (dof,) float64 arm joint configuration at the grasp pose, radians; empty when no arm model
    pregrasp_joints : (dof,) float64 at the pre-grasp pose; empty when no arm model
    flat_contacts : True when the search that found it widened each contact's normal by its normal cone
        (the spread of the surface's normals around it: flat contacts; a part planned on its own mesh has
        exact cones from its faces), False when it took curved contacts (the later rounds over a scene's
        objects, when no object has a grasp on flat contacts); None when not known. On 300 settled heaps
        of irregular parts (``graspsearch bench heaps``, README Measured) best grasps on flat contacts
        held in 266 of 274 heaps, those on curved contacts in 21 of 26: check such a pick.
    """

    object_id: int
    vertices: np.ndarray
    contacts: np.ndarray
    normals: np.ndarray
    quality: float
    features: dict[str, float]
    primary: dict[str, float]
    pose: np.ndarray
    pregrasp: np.ndarray
    width: float
    joints: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pregrasp_joints: np.ndarray = field(default_factory=lambda: np.zeros(0))
    flat_contacts: bool | None = None


@dataclass(frozen=True, eq=False)
class ObjectInfo:
    """One object hypothesis found by segmentation, in selection order (rank 0 is picked first)."""

    id: int  #: segment id, stable within one plan
    rank: int  #: selection rank: 0 = nothing rests on it and it is the highest such
    n_vertices: int
    centroid: np.ndarray  #: (3,) float64, mean of its vertices, metres
    cog: np.ndarray  #: (3,) float64, estimated centre of gravity, metres
    bbox_min: np.ndarray  #: (3,) float64
    bbox_max: np.ndarray  #: (3,) float64
    top_z: float  #: highest point, metres
    supported_by: tuple[int, ...] = ()  #: ids of objects it rests on
    supports: tuple[int, ...] = ()  #: ids of objects resting on it (empty = free to pick)


@dataclass(frozen=True, eq=False)
class Plan:
    """The answer to "how do I grasp the chosen object in this scene?".

    ``status`` is one of:
    - ``"ok"``: ``grasps`` holds 1..k grasps ranked by quality, best first;
    - ``"not_graspable"``: the search ended without an accepted grasp; ``rejected`` counts the prominent
      optima refused per reason (:data:`REJECT_REASONS`), ``reason`` says it in words;
    - ``"no_objects"``: segmentation found nothing to grasp on the base plane.
    """

    status: str
    grasps: tuple[Grasp, ...]
    objects: tuple[ObjectInfo, ...]
    target: int | None  #: id of the object the grasps are for
    rejected: dict[str, int]
    reason: str
    search: SearchStats
    timings_ms: dict[str, float]  #: per stage: triangulate, merge, segment, search, constraints, total
