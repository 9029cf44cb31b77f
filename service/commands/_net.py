"""What the networked commands share: where they connect, and the exit code of a failure.

Without ``--connect`` or ``--zenoh-config``, ``plan``, ``sensors`` and ``publish`` connect to
:data:`DEFAULT_ENDPOINT`, where ``graspsearch serve`` listens by default: a local cell needs no flags.
"""

from __future__ import annotations

import argparse

from graspsearch.commands.exit import BAD_INPUT, NOT_GRASPABLE, SERVICE_ERROR

__all__ = ["DEFAULT_ENDPOINT", "add_connection_arguments", "endpoints", "exit_code", "no_subscriber"]

#: the endpoint ``graspsearch serve`` listens on when given none (``ServiceConfig.listen``)
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def add_connection_arguments(parser: argparse.ArgumentParser) -> None:
    """``--connect`` (repeatable), ``--zenoh-config``, ``--prefix``."""
    parser.add_argument(
        "--connect", action="append", metavar="ENDPOINT",
        help=f"zenoh endpoint of a service or router (repeatable; default {DEFAULT_ENDPOINT} unless "
        "--zenoh-config is given)",
    )
    parser.add_argument("--zenoh-config", metavar="FILE", help="zenoh config file (its mode and endpoints)")
    parser.add_argument("--prefix", default=None, help="key prefix of the robot cell (default: the client's)")


def endpoints(args: argparse.Namespace) -> list[str] | None:
    """The endpoints to connect to: ``--connect``, else none beyond the ``--zenoh-config`` file's, else
    :data:`DEFAULT_ENDPOINT`."""
    if args.connect:
        return list(args.connect)
    return None if args.zenoh_config else [DEFAULT_ENDPOINT]


def exit_code(e: BaseException) -> int:
    """The exit code of a networked command that failed with ``e`` (:mod:`graspsearch.commands.exit`):
    no grasp 1; a request or value refused (by the client or the service) 2; the service or the network
    (no service reachable, no reply in time, an error reply, a message that does not decode) 3."""
    from client.errors import GraspSearchError, InvalidRequestError, NotGraspableError

    if isinstance(e, NotGraspableError):
        return NOT_GRASPABLE
    if isinstance(e, InvalidRequestError):
        return BAD_INPUT
    if isinstance(e, GraspSearchError):
        return SERVICE_ERROR
    if isinstance(e, ValueError):
        return BAD_INPUT
    return SERVICE_ERROR


def no_subscriber(pub) -> str:
    """The message of the views a ``client.ViewPublisher`` sent while no service instance subscribed to them
    (its ``unmatched`` sensors; none holds them): what was lost, and what to check."""
    return (
        f"no service instance subscribed to the views of scene {pub.scene!r} (sensors "
        f"{', '.join(sorted(pub.unmatched))}) when they were published, so none holds them: is `graspsearch "
        f"serve` running under prefix {pub.prefix!r}, connected to the same router?"
    )
