"""The planner's stages as tables of parameter overrides: ``{stage: {field: value}}``, as a service config's
``[planner]`` table and ``graspsearch bench heaps --planner FILE`` give them.

Each stage is a keyword of :class:`graspsearch.pipeline.Planner` and a frozen parameter class
(:data:`PLANNER_STAGES`). :func:`planner_overrides` checks a whole table and builds each stage's
parameters, refusing a bad one by its dotted name (``planner.segment.min_object_vertices``). This module
imports only the standard library at import time (the service's main process imports it); each stage's
class is imported when it is first needed.
"""

from __future__ import annotations

import importlib
import json
import tomllib
from dataclasses import fields
from pathlib import Path
from typing import Any

__all__ = [
    "PLANNER_STAGES",
    "DERIVED",
    "stage_class",
    "stage_params",
    "planner_overrides",
    "load_planner_overrides",
]

#: Stage name (a table of ``[planner]`` and a keyword of ``Planner``) -> "module:class".
PLANNER_STAGES: dict[str, str] = {
    "quality": "graspsearch.features:QualityParams",
    "tabu": "graspsearch.search:TabuParams",
    "constraints": "graspsearch.constraints:ConstraintParams",
    "collision": "graspsearch.collision:CollisionParams",
    "ik": "graspsearch.kinematics:IKParams",
    "resample": "graspsearch.pipeline:ResampleParams",
    "merge": "graspsearch.merge:MergeParams",
    "segment": "graspsearch.segment:SegmentParams",
}


#: fields of a stage the planner sets from elsewhere, and from where: an override of them would be ignored
DERIVED: dict[str, dict[str, str]] = {
    "quality": {
        "min_opening": "the gripper's min_opening",
        "max_opening": "the gripper's max_contact_distance",
        "clear_tip": "the gripper's pad_from_tip",
        "clear_side": "the gripper's finger_thickness and clearance",
        "clear_margin": "collision.plane_margin + collision.inflate",
    },
}


def stage_class(stage: str) -> type:
    """The parameter class of ``stage`` (a key of :data:`PLANNER_STAGES`)."""
    module, name = PLANNER_STAGES[stage].split(":")
    return getattr(importlib.import_module(module), name)


def stage_params(stage: str, values: object) -> Any:
    """The frozen parameters of one stage from a table of overrides; ``ValueError`` naming the field."""
    if not isinstance(values, dict):
        raise ValueError(f"planner.{stage} must be a table of parameters, got {values!r}")
    cls = stage_class(stage)
    known = {f.name for f in fields(cls)}
    kw = {}
    for name, v in values.items():
        if name not in known:
            raise ValueError(f"planner.{stage}.{name} is not a parameter of {stage} (known: {sorted(known)})")
        if name in DERIVED.get(stage, {}):
            raise ValueError(
                f"planner.{stage}.{name} is set by the planner from {DERIVED[stage][name]}: set that instead"
            )
        default = getattr(cls(), name)
        if isinstance(default, int) and not isinstance(default, bool) and isinstance(v, float):
            if not v.is_integer():
                raise ValueError(f"planner.{stage}.{name} must be an integer, got {v!r}")
            v = int(v)
        if isinstance(default, tuple) and isinstance(v, list):
            v = tuple(v)
        kw[name] = v
    try:
        return cls(**kw)
    except (TypeError, ValueError) as e:
        text = str(e)  # the library names the field as "stage.field" or "field"
        named = text if text.startswith(f"{stage}.") else f"{stage}: {text}"
        raise ValueError(f"planner.{named}") from None


def planner_overrides(table: object) -> dict[str, Any]:
    """``{stage: parameters}`` of a table ``{stage: {field: value}}``, ready as ``Planner(**result)``;
    ``ValueError`` naming the first unknown stage or bad field."""
    if not isinstance(table, dict):
        raise ValueError("planner must map stage names to tables of parameter overrides")
    unknown = sorted(set(table) - set(PLANNER_STAGES))
    if unknown:
        raise ValueError(f"planner.{unknown[0]} is not a stage (known: {list(PLANNER_STAGES)})")
    return {stage: stage_params(stage, v) for stage, v in sorted(table.items())}


def load_planner_overrides(path: str | Path) -> dict[str, Any]:
    """:func:`planner_overrides` of a TOML or JSON file: its ``planner`` table when it has one (a service
    config file), else the whole file (``segment = { min_object_vertices = 60 }``). ``ValueError``
    naming the file when it cannot be read or parsed, or naming the setting."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            data = json.load(f) if p.suffix.lower() == ".json" else tomllib.load(f)
    except (OSError, ValueError) as e:  # tomllib.TOMLDecodeError and json.JSONDecodeError are ValueErrors
        raise ValueError(f"{p}: cannot be read as planner settings ({type(e).__name__}: {e})") from None
    if isinstance(data, dict) and isinstance(data.get("planner"), dict):
        data = data["planner"]
    try:
        return planner_overrides(data)
    except ValueError as e:
        raise ValueError(f"{p}: {e}") from None
