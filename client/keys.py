"""Key expressions: the fixed contract between the service, the client, the deploy configs and their ACLs.

Under one configurable ``prefix`` (a robot cell, default ``graspsearch/cell``):

- ``{prefix}/scenes/{scene}/views/{sensor}``: sensors PUT range-view messages (congestion control BLOCK);
  every service instance subscribes to ``{prefix}/scenes/*/views/*``.
- ``{prefix}/svc/{instance}/plan/{scene}``: queryable of ONE service instance answering plan requests.
- ``{prefix}/svc/{instance}/status/{scene}``: queryable of one instance answering scene-status requests.
- ``{prefix}/alive/{instance}``: liveliness token of each live service instance.
- ``{prefix}/errors/{instance}``: each instance PUTs an error message here when it refuses a published view.
- ``{prefix}/svc/{instance}/delete/{scene}`` (the whole scene) and
  ``{prefix}/svc/{instance}/delete/{scene}/{sensor}`` (one sensor's view): queryable of each instance that
  forgets held views (and their stored copies); ``{instance}`` may be ``*`` to reach every instance.  An ACL
  restricts who may query ``{prefix}/svc/*/delete/**``.

Status queries may use wildcards (``svc/*/status/{scene}``, ``svc/**``): every instance answers for each
scene it holds that the key matches.  Plan and delete queries name one scene (plan: one instance too).

Scene, sensor and instance names match ``[A-Za-z0-9_.-]+`` and have at most :data:`MAX_NAME_LEN`
characters (the wire protocol's limit), checked here for every key that is built or parsed; the prefix is
one or more such chunks joined by ``/``.
"""

from __future__ import annotations

import re

__all__ = [
    "DEFAULT_PREFIX",
    "MAX_NAME_LEN",
    "NAME_RE",
    "is_name",
    "check_name",
    "check_prefix",
    "view_key",
    "views_all",
    "plan_key",
    "plan_all",
    "status_key",
    "status_all",
    "alive_key",
    "alive_all",
    "errors_key",
    "errors_all",
    "delete_key",
    "delete_all",
    "parse_view_key",
    "parse_delete_key",
    "parse_alive_key",
    "parse_scene_key",
]

DEFAULT_PREFIX = "graspsearch/cell"
#: Longest scene, sensor or instance name, characters (the wire protocol's limit).
MAX_NAME_LEN = 128
NAME_RE = re.compile(r"[A-Za-z0-9_.-]+")
_PREFIX_RE = re.compile(r"[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*")


def is_name(value: object) -> bool:
    """True if ``value`` is a valid scene/sensor/instance name (the one rule, used by every key)."""
    return isinstance(value, str) and len(value) <= MAX_NAME_LEN and NAME_RE.fullmatch(value) is not None


def check_name(kind: str, value: object) -> str:
    """Return ``value`` if it is a valid scene/sensor/instance name, else raise ``ValueError``."""
    if not is_name(value):
        shown = value
        if isinstance(value, str) and len(value) > 160:
            shown = f"{value[:160]}... ({len(value)} characters)"
        raise ValueError(
            f"{kind} must match [A-Za-z0-9_.-]+ (at most {MAX_NAME_LEN} characters), got {shown!r}"
        )
    return value


def check_prefix(prefix: object) -> str:
    """Return ``prefix`` if it is a valid key prefix, else raise ``ValueError``."""
    if not isinstance(prefix, str) or not _PREFIX_RE.fullmatch(prefix):
        raise ValueError(f"prefix must be chunks of [A-Za-z0-9_.-]+ joined by '/', got {prefix!r}")
    return prefix


def view_key(prefix: str, scene: str, sensor: str) -> str:
    return f"{check_prefix(prefix)}/scenes/{check_name('scene', scene)}/views/{check_name('sensor', sensor)}"


def views_all(prefix: str) -> str:
    return f"{check_prefix(prefix)}/scenes/*/views/*"


def plan_key(prefix: str, instance: str, scene: str) -> str:
    return f"{check_prefix(prefix)}/svc/{check_name('instance', instance)}/plan/{check_name('scene', scene)}"


def plan_all(prefix: str, instance: str) -> str:
    return f"{check_prefix(prefix)}/svc/{check_name('instance', instance)}/plan/*"


def status_key(prefix: str, instance: str, scene: str) -> str:
    return (
        f"{check_prefix(prefix)}/svc/{check_name('instance', instance)}/status/{check_name('scene', scene)}"
    )


def status_all(prefix: str, instance: str) -> str:
    return f"{check_prefix(prefix)}/svc/{check_name('instance', instance)}/status/*"


def alive_key(prefix: str, instance: str) -> str:
    return f"{check_prefix(prefix)}/alive/{check_name('instance', instance)}"


def alive_all(prefix: str) -> str:
    return f"{check_prefix(prefix)}/alive/*"


def errors_key(prefix: str, instance: str) -> str:
    return f"{check_prefix(prefix)}/errors/{check_name('instance', instance)}"


def errors_all(prefix: str) -> str:
    return f"{check_prefix(prefix)}/errors/*"


def delete_key(prefix: str, instance: str, scene: str, sensor: str | None = None) -> str:
    """The delete query of a scene (``sensor`` None) or of one sensor's view; ``instance`` may be ``*``."""
    inst = instance if instance == "*" else check_name("instance", instance)
    key = f"{check_prefix(prefix)}/svc/{inst}/delete/{check_name('scene', scene)}"
    return key if sensor is None else f"{key}/{check_name('sensor', sensor)}"


def delete_all(prefix: str, instance: str) -> str:
    return f"{check_prefix(prefix)}/svc/{check_name('instance', instance)}/delete/**"


def _tail(prefix: str, key: str) -> list[str] | None:
    head = check_prefix(prefix) + "/"
    if not key.startswith(head):
        return None
    return key[len(head) :].split("/")


def parse_view_key(prefix: str, key: str) -> tuple[str, str] | None:
    """``(scene, sensor)`` of a view key, or None if ``key`` is not one (or a name is invalid)."""
    parts = _tail(prefix, key)
    if parts is None or len(parts) != 4 or parts[0] != "scenes" or parts[2] != "views":
        return None
    if not (is_name(parts[1]) and is_name(parts[3])):
        return None
    return parts[1], parts[3]


def parse_alive_key(prefix: str, key: str) -> str | None:
    """Instance name of a liveliness key, or None."""
    parts = _tail(prefix, key)
    if parts is None or len(parts) != 2 or parts[0] != "alive" or not is_name(parts[1]):
        return None
    return parts[1]


def parse_scene_key(prefix: str, key: str) -> tuple[str, str, str] | None:
    """``(instance, kind, scene)`` of a plan or status key (kind "plan" or "status"), or None."""
    parts = _tail(prefix, key)
    if parts is None or len(parts) != 4 or parts[0] != "svc" or parts[2] not in ("plan", "status"):
        return None
    if not (is_name(parts[1]) and is_name(parts[3])):
        return None
    return parts[1], parts[2], parts[3]


def parse_delete_key(prefix: str, key: str) -> tuple[str, str, str | None] | None:
    """``(instance, scene, sensor or None)`` of a delete key (the instance may be ``*``), or None."""
    parts = _tail(prefix, key)
    if parts is None or len(parts) not in (4, 5) or parts[0] != "svc" or parts[2] != "delete":
        return None
    if not ((parts[1] == "*" or is_name(parts[1])) and all(is_name(p) for p in parts[3:])):
        return None
    return parts[1], parts[3], parts[4] if len(parts) == 5 else None
