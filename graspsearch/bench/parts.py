"""Benchmark of single parts through the path of ``graspsearch grasp FILE``, judged on the true meshes.

For each part of the object set (:mod:`graspsearch.bench.objectset`): the part is laid on its most
stable face (:func:`~graspsearch.bench.objectset.rest_stable`), its true mesh (every piece, one file) is
written to a temporary ``.obj`` in metres, and that file goes through exactly what the CLI does with its
defaults: ``load_part(path, units="m")`` then ``Planner(None, arm=True).plan_mesh(part.mesh, k=3,
rng=default_rng(0), surface=part.surface)``. Every returned grasp is judged by the independent judge
(:mod:`graspsearch.bench.judge`) against the TRUE mesh mapped into the planner's world frame
(``LoadedMesh.to_world``) and the table at ``z = 0``; the judge's oracle says whether any valid grasp
exists for the hand. On every 10th part (at least 5) the CLI itself runs as a subprocess, timed.

Frames and units: world frame z up, metres; times in milliseconds.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import trimesh

from ..commands.exit import BAD_INPUT, OK
from ._report import add_object_arguments, print_values, write_json
from .objectset import Part, builtin_parts, default_objects_dir, load_parts, rest_stable

__all__ = ["KEYS", "K", "default_parts", "cli_indices", "configure", "measure", "run"]

#: The keys of the benchmark's JSON object that come first, in order (extra keys follow them).
KEYS: tuple[str, ...] = (
    "parts",
    "planned_fraction",
    "valid_fraction",
    "valid_of_returned",
    "oracle_graspable_fraction",
    "false_not_graspable",
    "k3_valid_mean",
    "ms_plan_median",
    "ms_load_median",
    "ms_cli_median",
)

#: grasps asked for, the CLI's default
K = 3

#: metres: two grasps of a part are distinct when in neither order of their first-touch contacts both lie
#: within this of the other's (the planner keeps the grasps of a part 5 mm apart); the oracle counts up to
#: K such grasps, so ``oracle_k3_mean`` is what ``k3_valid_mean`` can reach
DISTINCT = 0.005


def default_parts(
    objects_dir: str | Path | None = None, *, builtin: bool = True, units: str = "m"
) -> tuple[Part, ...]:
    """The parts the benchmark runs on: every mesh file of ``objects_dir``, in ``units``
    (:func:`~graspsearch.bench.objectset.load_parts`; the shared set,
    :func:`~graspsearch.bench.objectset.default_objects_dir`, when None and it exists), then, unless
    ``builtin`` is False, :func:`~graspsearch.bench.objectset.builtin_parts`.

    Raises ValueError when ``objects_dir`` is given but is no object directory, or when no part is left.
    """
    d = Path(objects_dir) if objects_dir is not None else default_objects_dir()
    parts = load_parts(d, units=units, cut=False) if d is not None else ()  # no engine here: nothing to cut
    if builtin:
        parts = parts + builtin_parts()
    if not parts:
        raise ValueError("no parts: no shared object directory found and the builtin parts left out")
    return parts


def cli_indices(n: int, every: int = 10, at_least: int = 5) -> list[int]:
    """Indices of the parts on which the CLI is timed: every ``every``-th of ``n``, closer spaced so at
    least ``at_least`` are timed (all of them when ``n <= at_least``)."""
    if n < 1 or every < 1 or at_least < 0:
        raise ValueError(f"cli_indices: need n >= 1, every >= 1, at_least >= 0, got {n}, {every}, {at_least}")
    step = max(1, min(every, n // max(at_least, 1)))
    return list(range(0, n, step))


def _judge_api():
    """The judge's ``Judge`` and ``oracle`` (imported late: the judge lives in its own module)."""
    from .judge import Judge, oracle

    return Judge, oracle


def _cli_command(path: str) -> list[str]:
    """``graspsearch grasp PATH --json`` with the console script next to this interpreter, or
    ``python -m graspsearch.cli`` when there is none."""
    script = Path(sys.executable).with_name("graspsearch")
    head = [str(script)] if script.is_file() else [sys.executable, "-m", "graspsearch.cli"]
    return [*head, "grasp", path, "--units", "m", "--json"]


def _time_cli(path: str, timeout_s: float = 300.0) -> tuple[float, int, str]:
    """Wall time (ms) of the CLI on ``path``, its exit code and the last line of its stderr (exit code -1
    and the reason when it could not be started or ran longer than ``timeout_s``)."""
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    t0 = time.perf_counter()
    try:
        r = subprocess.run(_cli_command(path), capture_output=True, text=True, env=env, timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired) as e:
        return 1e3 * (time.perf_counter() - t0), -1, f"{type(e).__name__}: {e}"
    ms = 1e3 * (time.perf_counter() - t0)
    err = r.stderr.strip().splitlines()
    return ms, r.returncode, err[-1] if err else ""


def _mm(points: np.ndarray | None) -> list | None:
    return None if points is None else np.round(np.asarray(points) * 1e3, 2).tolist()


def _mu(x: float) -> float | None:
    """mu for JSON: None when no friction of the grid closes the grasp (math.inf)."""
    return None if not math.isfinite(x) else float(x)


def _judgement(j) -> dict:
    return {
        "valid": bool(j.valid),
        "mu": _mu(j.mu),
        "collision_free": bool(j.collision_free),
        "reason": j.reason,
        "contacts_mm": _mm(j.contacts),
    }


def _median(xs: Sequence[float]) -> float | None:
    return float(statistics.median(xs)) if xs else None


def _error(stage: str, e: BaseException) -> dict:
    return {"stage": stage, "type": type(e).__name__, "message": str(e), "where": _where(e)}


def _one_part(part: Part, path: Path, planner, judge_api) -> dict:
    """Rest, write, load, plan, judge and run the oracle on one part: its record (see :func:`run`).

    The oracle runs on the true mesh whatever the planner did (when loading or planning failed, on the
    rested mesh as written, which the loader would only have moved by its 1 um snap)."""
    from ..meshfile import load_part

    Judge, oracle = judge_api
    rec: dict = {
        "name": part.name,
        "kind": part.kind,
        "pieces": len(part.pieces),
        "status": "error",
        "n_grasps": 0,
        "judged": [],
        "oracle": None,
        "errors": [],
    }
    loaded = plan = None
    stage = "rest"
    try:
        true = part.mesh
        true.apply_transform(rest_stable(true, np.random.default_rng(0)))
        true.export(path)
        stage = "load"
        t0 = time.perf_counter()
        loaded = load_part(path, units="m")
        rec["ms_load"] = 1e3 * (time.perf_counter() - t0)
        rec["vertices"] = int(loaded.mesh.n_vertices)
        rec["notes"] = list(loaded.notes)
        stage = "plan"
        t0 = time.perf_counter()
        plan = planner.plan_mesh(loaded.mesh, k=K, rng=np.random.default_rng(0), surface=loaded.surface)
        rec["ms_plan"] = 1e3 * (time.perf_counter() - t0)
        rec.update(
            status=plan.status,
            reason=plan.reason,
            rejected=dict(plan.rejected),
            n_grasps=len(plan.grasps),
            qualities=[round(float(g.quality), 4) for g in plan.grasps],
        )
    except Exception as e:  # one part's failure is recorded, never aborts the run
        rec["errors"].append(_error(stage, e))
    if stage == "rest":  # nothing was written to judge on
        return rec
    stage = "judge"
    try:
        v = loaded.to_world(true.vertices) if loaded is not None else np.asarray(true.vertices)
        judge = Judge([trimesh.Trimesh(v, true.faces, process=False)], planner.gripper, base_z=0.0)
        if plan is not None and plan.grasps:
            rec["judged"] = [
                {
                    **_judgement(judge.judge(g.pose, g.width)),
                    "quality": round(float(g.quality), 4),
                    "width_mm": round(1e3 * float(g.width), 2),
                    "planner_contacts_mm": _mm(g.contacts),
                }
                for g in plan.grasps
            ]
        stage = "oracle"
        orc = oracle(judge, 0, rng=np.random.default_rng(0), max_valid=K, distinct=DISTINCT)
        rec["oracle"] = {
            "graspable": bool(orc.graspable),
            "n_candidates": int(orc.n_candidates),
            "n_force_closure": int(orc.n_force_closure),
            "n_valid": int(orc.n_valid),
            "best_mu": None if orc.best is None else _mu(orc.best.mu),
            "contacts_mm": None if orc.best is None else _mm(orc.best.contacts),
            "width_mm": None if orc.width is None else round(1e3 * float(orc.width), 2),
        }
    except Exception as e:
        rec["errors"].append(_error(stage, e))
    return rec


def _where(e: BaseException) -> str:
    """``module.py:line in function`` of the innermost frame of ``e``'s traceback."""
    tb = traceback.extract_tb(e.__traceback__)
    if not tb:
        return ""
    f = tb[-1]
    return f"{Path(f.filename).name}:{f.lineno} in {f.name}"


def _failure(rec: dict) -> dict | None:
    """What a part whose best grasp is invalid, or that was called not graspable while the oracle found a
    grasp, needs for a diagnosis; None for the others (errors are listed apart)."""
    orc = rec["oracle"]
    base = {
        "name": rec["name"],
        "kind": rec["kind"],
        "pieces": rec["pieces"],
        "vertices": rec.get("vertices"),
        "notes": rec.get("notes", []),
    }
    if rec["judged"] and not rec["judged"][0]["valid"]:
        best = rec["judged"][0]
        return {
            **base,
            "what": "invalid best grasp",
            "reason": best["reason"],
            "mu": best["mu"],
            "quality": rec["qualities"][0],
            "contacts_mm": best["contacts_mm"],
            "planner_contacts_mm": best["planner_contacts_mm"],
            "width_mm": best["width_mm"],
            "valid_of_k": sum(j["valid"] for j in rec["judged"]),
            "oracle_graspable": None if orc is None else orc["graspable"],
        }
    if rec["status"] not in ("ok", "error") and orc is not None and orc["graspable"]:
        return {
            **base,
            "what": f"planner said {rec['status']}, the oracle found a grasp",
            "reason": rec["reason"],
            "rejected": rec["rejected"],
            "mu": orc["best_mu"],
            "oracle_contacts_mm": orc["contacts_mm"],
            "oracle_width_mm": orc["width_mm"],
            "oracle_n_valid": orc["n_valid"],
        }
    return None


def _reason_key(f: dict) -> str:
    """A failure's kind and reason, its numbers replaced by N and parentheses dropped, to count alike."""
    reason = re.sub(r"\s*\([^)]*\)", "", f["reason"] or "no reason given")
    reason = re.sub(r"\d+(\.\d+)?", "N", reason)
    return f"{f['what'].split(',')[0]}: {reason}"


def _summary(recs: Sequence[dict]) -> dict:
    """The fractions of :data:`KEYS` (all but the timings) over the records ``recs``."""
    n = len(recs)
    planned = [r for r in recs if r["n_grasps"] > 0]
    best_valid = sum(bool(r["judged"]) and r["judged"][0]["valid"] for r in planned)
    oracle_yes = [r for r in recs if r["oracle"] is not None and r["oracle"]["graspable"]]
    false_ng = sum(r["status"] not in ("ok", "error") for r in oracle_yes)
    return {
        "parts": n,
        "planned_fraction": len(planned) / n,
        "valid_fraction": best_valid / n,
        "valid_of_returned": best_valid / len(planned) if planned else None,
        "oracle_graspable_fraction": len(oracle_yes) / n,
        "false_not_graspable": false_ng / n,
        "k3_valid_mean": sum(sum(j["valid"] for j in r["judged"][:K]) for r in planned) / n,
        "oracle_k3_mean": sum(min(K, r["oracle"]["n_valid"]) for r in recs if r["oracle"] is not None) / n,
    }


def measure(
    parts: Sequence[Part],
    *,
    planner=None,
    cli_every: int = 10,
    cli_at_least: int = 5,
    progress: Callable | None = None,
    judge_api: tuple | None = None,
) -> dict:
    """Run the benchmark on ``parts`` and return its JSON object: :data:`KEYS` first, then

    - ``seconds``: wall time of the whole run;
    - ``by_kind``: {kind: {parts, planned_fraction, valid_fraction, oracle_graspable_fraction, ...}};
    - ``errors``: [{name, stage, type, message, where, oracle_graspable}] for each part and stage (rest,
      load, plan, judge, oracle, cli) that raised or failed; a part whose load or plan raised counts as
      not planned (and not as a "not graspable" answer), its oracle still runs on the true mesh;
    - ``failures``: [{name, kind, what, reason, mu, ...}] for parts whose best grasp the judge refuses
      (the judge's reason and mu) or that were called not graspable while the oracle found a grasp (the
      planner's reason and rejections, the oracle's mu, contacts and width);
    - ``failure_counts``: {"what: reason with numbers as N": count}, most frequent first;
    - ``per_part``: each part's record (status, reason, rejections, the loader's notes, each grasp's
      quality, width and contacts beside its judgement, the oracle, timings).

    Parameters
    ----------
    parts : the parts, in their own frames
    planner : a ``graspsearch.pipeline.Planner``; default ``Planner(None, arm=True)`` (the CLI's)
    cli_every, cli_at_least : which parts the CLI is timed on (:func:`cli_indices`); ``cli_every=0``
        skips the CLI (``ms_cli_median`` is then None)
    progress : wraps the iterator over the parts (e.g. ``tqdm``)
    judge_api : ``(Judge, oracle)``; default those of :mod:`graspsearch.bench.judge`

    Fractions are over all parts; ``valid_of_returned`` is None when no part got a grasp, a median None
    when it has no sample. Times in milliseconds.
    """
    if not parts:
        raise ValueError("bench parts: no parts to run on")
    if len({p.name for p in parts}) != len(parts):
        raise ValueError("bench parts: part names must be unique")
    if planner is None:
        from ..pipeline import Planner

        planner = Planner(None, arm=True)
    judge_api = judge_api if judge_api is not None else _judge_api()
    cli = set(cli_indices(len(parts), cli_every, cli_at_least)) if cli_every > 0 else set()
    t_start = time.perf_counter()
    recs: list[dict] = []
    cli_ms: list[float] = []
    with tempfile.TemporaryDirectory(prefix="bench-parts-") as tmp:
        items = enumerate(parts)
        for i, part in progress(items) if progress is not None else items:
            path = Path(tmp) / f"{i:04d}.obj"  # part names may hold folders ("mug/model")
            rec = _one_part(part, path, planner, judge_api)
            if i in cli:
                ms, code, last = _time_cli(str(path))
                cli_ms.append(ms)
                rec["cli"] = {"ms": ms, "exit": code}
                if code not in (0, 1):
                    rec["errors"].append(
                        {"stage": "cli", "type": f"exit {code}", "message": last, "where": ""}
                    )
            recs.append(rec)
    out = _summary(recs)
    oracle_k3 = out.pop("oracle_k3_mean")
    out["ms_plan_median"] = _median([r["ms_plan"] for r in recs if "ms_plan" in r])
    out["ms_load_median"] = _median([r["ms_load"] for r in recs if "ms_load" in r])
    out["ms_cli_median"] = _median(cli_ms)
    out["oracle_k3_mean"] = oracle_k3
    out["seconds"] = time.perf_counter() - t_start
    kinds = sorted({r["kind"] for r in recs})
    out["by_kind"] = {}
    for kind in kinds:
        s = _summary([r for r in recs if r["kind"] == kind])
        out["by_kind"][kind] = {
            k: s[k]
            for k in (
                "parts",
                "planned_fraction",
                "valid_fraction",
                "oracle_graspable_fraction",
                "false_not_graspable",
                "k3_valid_mean",
                "oracle_k3_mean",
            )
        }
    out["errors"] = [
        {"name": r["name"], **e, "oracle_graspable": (r["oracle"] or {}).get("graspable")}
        for r in recs
        for e in r["errors"]
    ]
    out["failures"] = [f for f in (_failure(r) for r in recs) if f is not None]
    out["failure_counts"] = dict(Counter(_reason_key(f) for f in out["failures"]).most_common())
    out["per_part"] = recs
    return out


# ---- the command line: `graspsearch bench parts` ----


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as one JSON object")
    add_object_arguments(parser, "leave out the built-in parts of our own kinds")
    parser.add_argument("--limit", type=int, default=None, metavar="N", help="only the first N parts")


def _print_extras(res: dict) -> None:
    print(f"oracle_k3_mean {res['oracle_k3_mean']:.4g} (distinct valid grasps the oracle finds, up to {K})")
    print("by kind (parts, planned, valid, oracle graspable, false not graspable, k3 valid mean, oracle k3):")
    for kind, v in res["by_kind"].items():
        print(
            f"  {kind:10s} {v['parts']:4d} {v['planned_fraction']:6.2f} {v['valid_fraction']:6.2f} "
            f"{v['oracle_graspable_fraction']:6.2f} {v['false_not_graspable']:6.2f} "
            f"{v['k3_valid_mean']:6.2f} {v['oracle_k3_mean']:6.2f}"
        )
    print(f"errors: {len(res['errors'])}")
    for e in res["errors"]:
        where = f" ({e['where']})" if e["where"] else ""
        orc = {True: "graspable", False: "not graspable", None: "not run"}[e["oracle_graspable"]]
        print(f"  {e['name']}: {e['stage']}: {e['type']}: {e['message']}{where}; oracle: {orc}")
    print(f"failures: {len(res['failures'])}")
    for f in res["failures"]:
        mu = "-" if f["mu"] is None else f"{f['mu']:.1f}"
        print(f"  {f['name']}: {f['what']}: {f['reason']} (mu {mu})")
    print("failures by reason:")
    for reason, n in res["failure_counts"].items():
        print(f"  {n:4d}  {reason}")
    print(f"seconds {res['seconds']:.1f}")


def run(args: argparse.Namespace) -> int:
    from ._report import progress as tqdm

    if args.limit is not None and args.limit < 1:
        print("bench parts: --limit must be >= 1")
        return BAD_INPUT
    try:
        parts = default_parts(args.objects, builtin=not args.no_builtin, units=args.units)
    except ValueError as e:
        print(f"bench parts: {e}")
        return BAD_INPUT
    if args.limit is not None:
        parts = parts[: args.limit]
    res = measure(parts, progress=lambda it: tqdm(it, total=len(parts), desc="parts", unit="part"))
    print_values(res, KEYS)
    _print_extras(res)
    write_json(args.json, res)
    return OK
