"""Key expressions: the fixed contract between the service, the client, the deploy configs and their ACLs.

Under one configurable ``prefix`` (a robot cell, default ``graspsearch/cell``):

- ``{prefix}/scenes/{scene}/views/{sensor}``: sensors PUT range-view messages (congestion control BLOCK);
  every service instance subscribes to ``{prefix}/scenes/*/views/*``.
- ``{prefix}/svc/{instance}/plan/{scene}``: queryable of ONE service instance answering plan requests.
- ``{prefix}/svc/{instance}/status/{scene}``: queryable of one instance answering scene-status requests.
- ``{prefix}/alive/{instance}``: liveliness token of each live service instance.
- ``{prefix}/errors/{instance}``: each instance PUTs an error message here when it refuses a published view.

Scene, sensor and instance names match ``[A-Za-z0-9_.-]+``; the prefix is one or more such chunks joined
by ``/``.
"""

from __future__ import annotations

import re

__all__ = [
    "DEFAULT_PREFIX",
    "NAME_RE",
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
    "parse_view_key",
    "parse_alive_key",
    "parse_scene_key",
]

DEFAULT_PREFIX = "graspsearch/cell"
NAME_RE = re.compile(r"[A-Za-z0-9_.-]+")
_PREFIX_RE = re.compile(r"[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*")


def check_name(kind: str, value: object) -> str:
    """Return ``value`` if it is a valid scene/sensor/instance name, else raise ``ValueError``."""
    if not isinstance(value, str) or not NAME_RE.fullmatch(value) or len(value) > 128:
        raise ValueError(f"{kind} must match [A-Za-z0-9_.-]+ (at most 128 characters), got {value!r}")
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
    if not (NAME_RE.fullmatch(parts[1]) and NAME_RE.fullmatch(parts[3])):
        return None
    return parts[1], parts[3]


def parse_alive_key(prefix: str, key: str) -> str | None:
    """Instance name of a liveliness key, or None."""
    parts = _tail(prefix, key)
    if parts is None or len(parts) != 2 or parts[0] != "alive" or not NAME_RE.fullmatch(parts[1]):
        return None
    return parts[1]


def parse_scene_key(prefix: str, key: str) -> tuple[str, str, str] | None:
    """``(instance, kind, scene)`` of a plan or status key (kind "plan" or "status"), or None."""
    parts = _tail(prefix, key)
    if parts is None or len(parts) != 4 or parts[0] != "svc" or parts[2] not in ("plan", "status"):
        return None
    if not (NAME_RE.fullmatch(parts[1]) and NAME_RE.fullmatch(parts[3])):
        return None
    return parts[1], parts[2], parts[3]
