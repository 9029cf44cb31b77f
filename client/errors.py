"""The exceptions of the client library, and the stable error codes of the wire protocol.

::

    GraspSearchError                      anything this package raises on purpose
    ├── NoServiceError                    no live service instance, or none could be reached
    ├── PlanTimeoutError (TimeoutError)   the caller's deadline passed before an answer came
    ├── ProtocolError (ValueError)        a message failed to decode: .code, .field
    ├── NotGraspableError                 the service answered, but no grasp: .status, .rejected, .reason
    └── ServiceError                      the service answered with an error reply: .code, .field
        ├── InvalidRequestError (ValueError)   the request (or its arguments) is invalid
        └── UnknownSceneError             the service holds no view of that scene

Each error reply on the wire carries one of :data:`ERROR_CODES`; :func:`error_from_reply` maps a code to the
class above.  Codes are stable: new ones may be added, none is renamed.
"""

from __future__ import annotations

__all__ = [
    "ERROR_CODES",
    "RETRYABLE_CODES",
    "GraspSearchError",
    "NoServiceError",
    "PlanTimeoutError",
    "ProtocolError",
    "NotGraspableError",
    "ServiceError",
    "InvalidRequestError",
    "UnknownSceneError",
    "error_from_reply",
]

#: code -> meaning.  These strings travel on the wire.
ERROR_CODES: dict[str, str] = {
    "bad_message": "the payload is not a well-formed message (msgpack, envelope or field types)",
    "unsupported_version": "the message's major protocol version is not understood",
    "too_large": "the message or one of its arrays exceeds the size limit",
    "invalid_field": "a field has a wrong type, shape, dtype, range or a non-finite value",
    "wrong_type": "a message of another type was expected here",
    "stale_view": "a view with a sequence number not newer than the one held for that sensor",
    "invalid_view": "the view decoded but the library refused it",
    "unknown_scene": "the service holds no view of this scene",
    "deadline_exceeded": "the request's deadline passed before the plan was ready",
    "worker_crashed": "the worker process died twice on this job",
    "shutting_down": "the service instance is stopping",
    "too_many_sensors": "the scene already holds views of as many sensors as the service plans on",
    "over_budget": "a limit on what the service holds (scenes, views, bytes, file descriptors) is reached",
    "expired_view": "the view's capture stamp is older than the service keeps views",
    "internal": "an unexpected failure inside the service",
}

#: Codes after which the client tries another instance (the failure belongs to the instance, not the request).
RETRYABLE_CODES: frozenset[str] = frozenset({"worker_crashed", "shutting_down", "internal"})


class GraspSearchError(Exception):
    """Base class of every error this package raises on purpose."""


class NoServiceError(GraspSearchError):
    """No live service instance was found, or none could be reached."""


class PlanTimeoutError(GraspSearchError, TimeoutError):
    """The caller's deadline passed before an answer came."""


class ProtocolError(GraspSearchError, ValueError):
    """A message failed to decode.

    ``code`` is one of :data:`ERROR_CODES`, ``field`` the dotted path of the bad field ("" for the whole
    message), ``str(err)`` says what is wrong in words.
    """

    def __init__(self, code: str, message: str, field: str = "") -> None:
        super().__init__(message)
        self.code = code
        self.field = field


class NotGraspableError(GraspSearchError):
    """The service answered but found no grasp.

    ``status`` is ``"not_graspable"`` or ``"no_objects"``, ``rejected`` counts refused optima per reason,
    ``reason`` says why in words, ``reply`` is the whole :class:`client.protocol.PlanReply`.
    """

    def __init__(self, status: str, reason: str, rejected: dict[str, int], reply: object = None) -> None:
        counts = ", ".join(f"{k}={v}" for k, v in rejected.items() if v)
        super().__init__(f"{status}: {reason}" + (f" (rejected: {counts})" if counts else ""))
        self.status = status
        self.reason = reason
        self.rejected = dict(rejected)
        self.reply = reply


class ServiceError(GraspSearchError):
    """The service answered with an error reply: ``code`` (stable), ``field`` (dotted path or "")."""

    def __init__(self, code: str, message: str, field: str = "", instance: str = "") -> None:
        super().__init__(f"[{code}] {message}" + (f" (instance {instance})" if instance else ""))
        self.code = code
        self.field = field
        self.instance = instance


class InvalidRequestError(ServiceError, ValueError):
    """The request is invalid: refused by the service, or by the client before sending."""


class UnknownSceneError(ServiceError):
    """The service holds no view of the scene asked for."""


def error_from_reply(code: str, message: str, field: str = "", instance: str = "") -> GraspSearchError:
    """The exception for an error reply (``deadline_exceeded`` becomes :class:`PlanTimeoutError`)."""
    if code == "deadline_exceeded":
        return PlanTimeoutError(f"[{code}] {message}" + (f" (instance {instance})" if instance else ""))
    if code == "unknown_scene":
        return UnknownSceneError(code, message, field, instance)
    if code in {"bad_message", "unsupported_version", "too_large", "invalid_field", "wrong_type"}:
        return InvalidRequestError(code, message, field, instance)
    return ServiceError(code, message, field, instance)
