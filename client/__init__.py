"""Client of the grasp service: wire protocol, key expressions, GraspClient, ViewPublisher, plan files.

Needs only eclipse-zenoh, msgpack and numpy; it never imports the planning library or the service.
"""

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
    "GraspMsg",
    "GripperMsg",
    "load_plan",
    "save_plan",
    "ObjectMsg",
    "PlanReply",
    "PlanRequest",
    "SceneMeshMsg",
    "StatusReply",
    "ViewMsg",
]
