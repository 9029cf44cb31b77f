"""Calibration of the quality measure against the independent judge: the ROC of q over judged validity.

For each part of the object set (laid on its most stable face, loaded as ``graspsearch grasp`` loads it)
candidate vertex pairs are drawn: random pairs whose contacts lie within the gripper's opening and whose
friction primary value is at most ``max_friction`` (pairs worse than that are never near ``q_min``). Each
pair is judged at the closing line through its two contacts (:class:`graspsearch.bench.judge.Judge`: the
true first-touch contacts and face normals, force closure at friction ``mu_valid``); collision is left
out, since step (E) checks it. The judged verdict is the label, q the score.

Printed: the area under the ROC curve, and the precision (pairs at or above a threshold that hold) and
the recall (pairs that hold and reach the threshold) at several thresholds, for q and for q without its
height feature (which stands for the table: the label leaves the table out, as step (E) checks it).

Frames and units: world frame z up, metres.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..commands.exit import BAD_INPUT, OK
from ..features import QualityParams, primary_features
from ..meshfile import load_part
from ..pipeline import Planner
from ..result import FEATURE_NAMES
from ._report import add_spreads_argument, write_json
from .judge import Judge
from .objectset import Part, rest_stable

__all__ = ["KEYS", "THRESHOLDS", "pairs_of_part", "roc", "configure", "measure", "run"]

#: The keys of the benchmark's JSON object, in order: the ROC of q, then of q without its height feature
#: (the contact features alone: the height feature stands for the table, which step (E) checks and the
#: label leaves out)
KEYS: tuple[str, ...] = (
    "parts",
    "pairs",
    "valid_fraction",
    "auc",
    "thresholds",
    "contact_auc",
    "contact_thresholds",
)

#: The q thresholds at which precision and recall are reported.
THRESHOLDS: tuple[float, ...] = (0.8, 0.9, 0.93, 0.95, 0.97, 0.99)


def pairs_of_part(
    part: Part,
    planner: Planner,
    rng: np.random.Generator,
    *,
    n_pairs: int = 400,
    max_friction: float = 3.0,
    draws: int = 200_000,
) -> dict[str, np.ndarray]:
    """Judged candidate pairs of one part.

    Returns ``{feature name: (k,) primary values, "mu": (k,) the judge's friction (inf: none on the
    grid), "valid": (k,) bool}`` for up to ``n_pairs`` pairs; the primary values use the planner's
    quality parameters for a part (``planner.quality`` with the part collision margins).
    """
    mesh = part.mesh.copy()
    mesh.apply_transform(rest_stable(mesh, rng))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "part.obj"  # part names may hold folders ("mug/model")
        mesh.export(path)
        loaded = load_part(path, units="m")
    m = loaded.mesh
    true = mesh.copy()
    true.apply_translation(loaded.offset)
    c = planner.part_collision_params
    qp = replace(planner.quality, clear_margin=c.plane_margin + c.inflate)
    a = rng.integers(m.n_vertices, size=draws)
    b = rng.integers(m.n_vertices, size=draws)
    a, b = a[a != b], b[a != b]
    length = np.linalg.norm(m.vertices[b] - m.vertices[a], axis=1)
    pr = primary_features(m, a, b, qp)
    keep = np.flatnonzero((length <= qp.max_opening) & (length > 0.005) & (pr["friction"] <= max_friction))
    keep = rng.permutation(keep)[:n_pairs]
    a, b, length = a[keep], b[keep], length[keep]
    out = {name: pr[name][keep] for name in FEATURE_NAMES}
    # the closing line through the contacts, an arbitrary approach (collision is not judged here)
    y = (m.vertices[b] - m.vertices[a]) / length[:, None]
    helper = np.where(np.abs(y[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    z = np.cross(y, helper)
    z /= np.linalg.norm(z, axis=1)[:, None]
    poses = np.zeros((len(a), 4, 4))
    poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2] = np.cross(y, z), y, z
    poses[:, :3, 3] = 0.5 * (m.vertices[a] + m.vertices[b])
    poses[:, 3, 3] = 1.0
    g = planner.gripper
    widths = np.minimum(length + g.clearance, g.max_opening)
    judge = Judge([true], g)
    js = judge.judge_many(poses, widths) if len(a) else []
    out["mu"] = np.array([j.mu for j in js], dtype=np.float64)
    out["valid"] = out["mu"] <= judge.mu_valid + 1e-9
    return out


def roc(q: np.ndarray, valid: np.ndarray, thresholds: Sequence[float] = THRESHOLDS) -> dict:
    """Area under the ROC curve of score ``q`` (k,) for labels ``valid`` (k,) bool, and precision and
    recall at each threshold (``{"auc": float, "thresholds": [{"q": t, "precision": p, "recall": r,
    "pairs": n}]}``; precision is None where no pair reaches the threshold)."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(valid, dtype=bool)
    if v.all() or not v.any():
        auc = math.nan
    else:
        o = np.argsort(-q, kind="stable")
        tpr = np.r_[0.0, np.cumsum(v[o]) / v.sum()]
        fpr = np.r_[0.0, np.cumsum(~v[o]) / (~v).sum()]
        auc = float(np.trapezoid(tpr, fpr))
    rows = []
    for t in thresholds:
        sel = q >= t
        prec = float(v[sel].mean()) if sel.any() else None
        rec = float((sel & v).sum() / max(v.sum(), 1))
        rows.append({"q": float(t), "precision": prec, "recall": rec, "pairs": int(sel.sum())})
    return {"auc": auc, "thresholds": rows}


def measure(
    parts: Sequence[Part],
    *,
    quality: QualityParams | None = None,
    seed: int = 0,
    n_pairs: int = 400,
    progress: Callable | None = None,
) -> dict:
    """Judge candidate pairs of ``parts`` and return the ROC of q (keys :data:`KEYS`) under ``quality``
    (default: the calibrated :class:`QualityParams`; the gripper's opening and clearances are the
    default planner's)."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    planner = Planner(None, arm=False, quality=quality)
    rng = np.random.default_rng(seed)
    cols: dict[str, list] = {}
    it = progress(parts) if progress else parts
    for part in it:
        for k, v in pairs_of_part(part, planner, rng, n_pairs=n_pairs).items():
            cols.setdefault(k, []).append(v)
    data = {k: np.concatenate(v) for k, v in cols.items()}
    qp = planner.quality
    sig = {n: getattr(qp, f"sigma_{n}") for n in FEATURE_NAMES}
    contact = [n for n in FEATURE_NAMES if n != "height"]
    q = np.exp(-sum((data[n] / sig[n]) ** 2 for n in FEATURE_NAMES))
    q_contact = np.exp(-sum((data[n] / sig[n]) ** 2 for n in contact))
    res, res_c = roc(q, data["valid"]), roc(q_contact, data["valid"])
    return {
        "parts": len(parts),
        "pairs": int(len(q)),
        "valid_fraction": float(data["valid"].mean()) if len(q) else math.nan,
        "auc": res["auc"],
        "thresholds": res["thresholds"],
        "contact_auc": res_c["auc"],
        "contact_thresholds": res_c["thresholds"],
    }


# ---- the command line: `graspsearch bench calibrate` ----


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as one JSON object")
    parser.add_argument("--objects", metavar="DIR", help="directory of mesh files, metres (default: shared)")
    parser.add_argument("--every", type=int, default=2, help="every N-th part of the set (default 2)")
    parser.add_argument("--pairs", type=int, default=400, help="judged pairs per part (default 400)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pairs and poses (default 0)")
    add_spreads_argument(parser)


def run(args: argparse.Namespace) -> int:
    from graspsearch.bench.objectset import default_objects_dir, load_parts
    from graspsearch.features import PAPER_QUALITY, QualityParams

    from ._report import progress as tqdm

    if args.every < 1 or args.pairs < 1:
        print("bench calibrate: need --every >= 1 and --pairs >= 1")
        return BAD_INPUT
    d = args.objects or default_objects_dir()
    if d is None:
        print("bench calibrate: no object directory (give --objects DIR)")
        return BAD_INPUT
    try:
        parts = load_parts(d)[:: args.every]
    except ValueError as e:
        print(f"bench calibrate: {e}")
        return BAD_INPUT
    quality = PAPER_QUALITY if args.spreads == "paper" else QualityParams()
    res = measure(
        parts, quality=quality, seed=args.seed, n_pairs=args.pairs, progress=lambda it: tqdm(it, unit="part")
    )
    print(f"parts {res['parts']}, pairs {res['pairs']}, of which hold {res['valid_fraction']:.3f}")
    for title, auc, rows in (
        ("q (six features)", res["auc"], res["thresholds"]),
        ("q without its height feature (the contact alone)", res["contact_auc"], res["contact_thresholds"]),
    ):
        print(f"{title}: AUC {auc:.3f}")
        print(f"  {'q >=':>6s} {'pairs':>7s} {'precision':>10s} {'recall':>7s}")
        for t in rows:
            p = "-" if t["precision"] is None else f"{t['precision']:.3f}"
            print(f"  {t['q']:6.2f} {t['pairs']:7d} {p:>10s} {t['recall']:7.3f}")
    write_json(args.json, {k: res[k] for k in KEYS})
    return OK
