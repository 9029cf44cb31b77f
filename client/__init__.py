"""Client of the grasp service: wire protocol, key expressions, GraspClient, ViewPublisher.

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
from .protocol import GraspMsg, ObjectMsg, PlanReply, PlanRequest, SceneMeshMsg, StatusReply, ViewMsg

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
    "ObjectMsg",
    "PlanReply",
    "PlanRequest",
    "SceneMeshMsg",
    "StatusReply",
    "ViewMsg",
]
