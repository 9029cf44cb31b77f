"""Configuration of the grasp service: a JSON or TOML file, then command-line flags over it.

Example file (TOML)::

    prefix = "graspsearch/cell"
    instance = "svc-a"
    listen = ["tcp/127.0.0.1:7447"]
    connect = []
    workers = 2
    gripper = "/etc/graspsearch/gripper.json"
    urdf = "/etc/graspsearch/arm.urdf"
    tool_frame = "tool0"
    frame_id = "world"       # the frame plan replies name for their poses
    view_max_age_s = 60.0    # a view expires this long after its capture stamp
    max_views = 768          # views held across all scenes (also bounded by the open-file limit)
    max_view_bytes = 1073741824
    [planner]            # per-stage parameter overrides: stage -> {field: value}
    tabu = { max_iter = 3000 }

The planner's settings are checked (and refused by name) before any worker starts: see
:func:`service.worker.build_config`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import tomllib
from dataclasses import dataclass, field, fields
from typing import Any

from client import keys

__all__ = ["ServiceConfig", "load_config", "add_arguments", "from_args"]


@dataclass(frozen=True)
class ServiceConfig:
    """Everything ``graspsearch serve`` needs; plain values only (sent to the worker processes)."""

    prefix: str = keys.DEFAULT_PREFIX  #: key prefix of the robot cell
    instance: str = ""  #: this instance's name (default: host name and process id)
    mode: str | None = None  #: zenoh mode "peer" or "client" (to a router); None: the zenoh file's, else peer
    listen: tuple[str, ...] = (
        "tcp/127.0.0.1:7447",
    )  #: zenoh listen endpoints (explicit: never all interfaces)
    connect: tuple[str, ...] = ()  #: zenoh endpoints to connect to (a router)
    zenoh_config: str | None = None  #: a zenoh config file; listen/connect/mode given here override it
    workers: int = 2  #: worker processes running the pipeline
    gripper: str | None = None  #: gripper JSON file (None: the shipped default)
    urdf: str | None = None  #: arm URDF text or path (None: the shipped default arm)
    tool_frame: str = "tool0"  #: URDF frame the gripper is mounted on
    world_M_base: tuple | None = None  #: (4, 4) nested lists, the arm base pose; None for the default
    reachability: bool = True  #: False skips the arm (collision only)
    planner: dict[str, dict[str, Any]] = field(default_factory=dict)  #: stage -> parameter overrides
    max_message_bytes: int = 72 * 1024 * 1024  #: largest view message accepted, bytes
    max_scenes: int = 256  #: scenes held at most (a view of a further scene is refused: over_budget)
    #: sensors held per scene (a view of a further one: too_many_sensors); None: the views the planner merges
    max_sensors_per_scene: int | None = None
    max_views: int = 768  #: views held across all scenes (each costs 2 file descriptors and a block)
    max_view_bytes: int = 1 << 30  #: bytes held across all scenes (wire payload + shared-memory block)
    fd_reserve: int = 256  #: file descriptors kept free for zenoh's links, the store and the logs
    view_max_age_s: float = 60.0  #: a view expires this long after its capture stamp, seconds
    stamp_skew_s: float = 5.0  #: a stamp this far in the future is still taken as the capture time, seconds
    job_grace_s: float = 2.0  #: a worker still on a job this long after its last deadline is killed, s
    frame_id: str = "world"  #: the frame the plan replies' poses are in (reply field ``frame_id``)
    cache_per_scene: int = 8  #: distinct plan requests cached per scene revision
    store: str | None = None  #: directory of the durable view store (None: views are kept in memory only)
    store_max_age_s: float = 24 * 3600.0  #: views older than this are not reloaded
    store_max_per_scene: int = 16  #: views kept per scene in the store
    retry_crashed: int = 1  #: re-runs of a job whose worker died, before refusing it
    log_level: str = "info"  #: debug, info, warning, error

    def __post_init__(self) -> None:
        keys.check_prefix(self.prefix)
        if self.instance:
            keys.check_name("instance", self.instance)
        else:
            host = "".join(c if c.isalnum() or c in "_.-" else "-" for c in socket.gethostname())[:64]
            object.__setattr__(self, "instance", f"{host or 'svc'}-{os.getpid()}")
        if self.mode not in (None, "peer", "client"):
            raise ValueError(f"mode must be 'peer' or 'client', got {self.mode!r}")
        for name in ("listen", "connect"):
            v = getattr(self, name)
            if isinstance(v, str) or not all(isinstance(e, str) and "/" in e for e in v):
                raise ValueError(
                    f"{name} must be a list of zenoh endpoints like 'tcp/127.0.0.1:7447', got {v!r}"
                )
            object.__setattr__(self, name, tuple(v))
        for name, lo in (
            ("workers", 1),
            ("max_message_bytes", 1024),
            ("max_scenes", 1),
            ("max_views", 1),
            ("max_view_bytes", 1024),
            ("fd_reserve", 0),
            ("cache_per_scene", 1),
            ("store_max_per_scene", 1),
            ("retry_crashed", 0),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        v = self.max_sensors_per_scene
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise ValueError(f"max_sensors_per_scene must be None or an integer >= 1, got {v!r}")
        for name, lo in (("store_max_age_s", 0.0), ("view_max_age_s", 0.0), ("job_grace_s", 0.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v) and v > lo):
                raise ValueError(f"{name} must be a number of seconds > {lo:g}, got {v!r}")
        v = self.stamp_skew_s
        if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ValueError(f"stamp_skew_s must be a number of seconds >= 0, got {v!r}")
        if not isinstance(self.frame_id, str) or not self.frame_id or len(self.frame_id) > 256:
            raise ValueError(
                f"frame_id must be a non-empty string of at most 256 characters, got {self.frame_id!r}"
            )
        if self.log_level not in ("debug", "info", "warning", "error"):
            raise ValueError(f"log_level must be debug, info, warning or error, got {self.log_level!r}")
        if not isinstance(self.planner, dict) or not all(isinstance(v, dict) for v in self.planner.values()):
            raise ValueError("planner must map stage names to tables of parameter overrides")


def load_config(path: str) -> dict[str, Any]:
    """The settings of a JSON (``.json``) or TOML file, checked against :class:`ServiceConfig`'s fields."""
    try:
        with open(path, "rb") as f:
            data = json.load(f) if path.endswith(".json") else tomllib.load(f)
    except (OSError, ValueError) as e:  # tomllib.TOMLDecodeError and json.JSONDecodeError are ValueErrors
        raise ValueError(f"config file {path!r} cannot be read: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"config file {path!r} must hold a table of settings")
    known = {f.name for f in fields(ServiceConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"config file {path!r}: unknown settings {unknown} (known: {sorted(known)})")
    return data


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``graspsearch serve`` (each overrides the config file)."""
    a = parser.add_argument
    a("--config", metavar="FILE", help="service config file (.toml or .json)")
    a("--prefix", help=f"key prefix of the robot cell (default {keys.DEFAULT_PREFIX})")
    a("--instance", help="this instance's name (default: host name and process id)")
    a("--mode", choices=("peer", "client"), help="zenoh mode (default: the zenoh file's, else peer)")
    a("--listen", action="append", metavar="ENDPOINT", help="zenoh listen endpoint (repeatable)")
    a("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to (repeatable)")
    a("--zenoh-config", metavar="FILE", help="zenoh config file (TLS, ACL, router); flags override it")
    a("--workers", type=int, help="worker processes (default 2)")
    a("--gripper", metavar="FILE", help="gripper JSON file")
    a("--urdf", metavar="FILE", help="arm URDF file")
    a("--tool-frame", help="URDF frame the gripper is mounted on")
    a("--no-reachability", action="store_true", default=None, help="skip the arm (collision only)")
    a("--store", metavar="DIR", help="persist accepted views here and reload them at start-up")
    a("--frame-id", help='the frame plan replies name for their poses (default "world")')
    a("--view-max-age", type=float, metavar="S", help="seconds after its capture a view expires (default 60)")
    a("--log-level", choices=("debug", "info", "warning", "error"))


def from_args(args: argparse.Namespace) -> ServiceConfig:
    """A :class:`ServiceConfig` from the config file named by ``--config`` with the flags over it."""
    data: dict[str, Any] = load_config(args.config) if getattr(args, "config", None) else {}
    flags = {
        "prefix": args.prefix,
        "instance": args.instance,
        "mode": args.mode,
        "listen": args.listen,
        "connect": args.connect,
        "zenoh_config": args.zenoh_config,
        "workers": args.workers,
        "gripper": args.gripper,
        "urdf": args.urdf,
        "tool_frame": args.tool_frame,
        "reachability": False if args.no_reachability else None,
        "store": args.store,
        "frame_id": getattr(args, "frame_id", None),
        "view_max_age_s": getattr(args, "view_max_age", None),
        "log_level": args.log_level,
    }
    data.update({k: v for k, v in flags.items() if v is not None})
    if args.listen is None and "listen" not in data:
        if data.get("zenoh_config"):
            data["listen"] = ()  # the zenoh file says where to listen
        elif data.get("mode") == "client":
            data["listen"] = ()  # a client connects to a router; two on one host must not both take 7447
    try:
        return ServiceConfig(**data)
    except TypeError as e:
        raise ValueError(f"bad configuration: {e}") from None
