"""Client of the grasp service: wire protocol, key expressions, GraspClient, ViewPublisher, plan files.

Needs only eclipse-zenoh, msgpack and numpy; it never imports the planning library or the service.

The names below are imported from their modules when first used (``from client import GraspClient``
works as usual), so a program that only reads saved plans (``client.planfile``) or the protocol does not
load zenoh.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

#: public name -> the submodule that defines it
_WHERE: dict[str, str] = {
    "GraspClient": "client",
    "ViewPublisher": "client",
    "PlanResult": "client",
    "SceneStatus": "client",
    "zenoh_config": "client",
    "GraspSearchError": "errors",
    "NoServiceError": "errors",
    "PlanTimeoutError": "errors",
    "ProtocolError": "errors",
    "InvalidRequestError": "errors",
    "UnknownSceneError": "errors",
    "NotGraspableError": "errors",
    "ServiceError": "errors",
    "load_plan": "planfile",
    "save_plan": "planfile",
    "GraspMsg": "protocol",
    "GripperMsg": "protocol",
    "ObjectMsg": "protocol",
    "PlanReply": "protocol",
    "PlanRequest": "protocol",
    "SceneMeshMsg": "protocol",
    "StatusReply": "protocol",
    "ViewMsg": "protocol",
}

__all__ = [
    "GraspClient",
    "ViewPublisher",
    "PlanResult",
    "SceneStatus",
    "zenoh_config",
    "GraspSearchError",
    "NoServiceError",
    "PlanTimeoutError",
    "ProtocolError",
    "InvalidRequestError",
    "UnknownSceneError",
    "NotGraspableError",
    "ServiceError",
    "load_plan",
    "save_plan",
    "GraspMsg",
    "GripperMsg",
    "ObjectMsg",
    "PlanReply",
    "PlanRequest",
    "SceneMeshMsg",
    "StatusReply",
    "ViewMsg",
]


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'client' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))


if TYPE_CHECKING:  # for type checkers and editors: the same names, imported eagerly
    from .client import GraspClient, PlanResult, SceneStatus, ViewPublisher, zenoh_config
    from .errors import (
        GraspSearchError,
        InvalidRequestError,
        NoServiceError,
        NotGraspableError,
        PlanTimeoutError,
        ProtocolError,
        ServiceError,
        UnknownSceneError,
    )
    from .planfile import load_plan, save_plan
    from .protocol import (
        GraspMsg,
        GripperMsg,
        ObjectMsg,
        PlanReply,
        PlanRequest,
        SceneMeshMsg,
        StatusReply,
        ViewMsg,
    )
