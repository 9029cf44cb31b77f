"""`graspsearch publish --scene NAME --depth FILE --camera FILE [--sensor ID]`: send one recorded range view
to a running service, through the client library's ``ViewPublisher`` (congestion control BLOCK).

The files are read and validated first (:func:`graspsearch.io.read_view`), so a bad file is refused here
with a message naming it, before anything goes on the network.  It connects where ``--connect`` (repeatable)
or ``--zenoh-config`` (e.g. the secure cell's sensor config of ``deploy/zenoh``) says, else to the default
endpoint ``tcp/127.0.0.1:7447``.

Exit status (:mod:`graspsearch.commands.exit`): 0 published; 2 a bad file or flag, or a view the service
refused (its code and message are printed); 3 no service or router reachable, or no service instance
subscribed to the view when it went out (it is lost).
"""

from __future__ import annotations

import argparse
import sys
import time

from graspsearch.commands.exit import BAD_INPUT, OK, SERVICE_ERROR
from service.commands._net import add_connection_arguments, endpoints, exit_code, no_subscriber


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", required=True, help="scene name the view belongs to")
    parser.add_argument("--depth", required=True, metavar="FILE", help="depth image (.png 16-bit or .npy)")
    parser.add_argument("--camera", required=True, metavar="FILE", help="camera JSON file")
    parser.add_argument("--sensor", default=None, help="sensor id (default: the camera file's sensor_id)")
    parser.add_argument("--seq", type=int, default=None, help="sequence number (default: the camera file's)")
    add_connection_arguments(parser)
    parser.add_argument(
        "--stamp",
        choices=("now", "file"),
        default="now",
        help="capture stamp sent: the time of publishing (default; a recording older than the service's"
        " view age would be refused as expired) or the camera file's own stamp",
    )
    parser.add_argument("--wait", type=float, default=0.3, help="seconds to wait for a refusal (default 0.3)")


def run(args: argparse.Namespace) -> int:
    from graspsearch.io import read_view

    try:
        view = read_view(args.depth, args.camera, sensor_id=args.sensor, seq=args.seq)
    except (ValueError, OSError) as e:
        print(f"graspsearch publish: {e}", file=sys.stderr)
        return BAD_INPUT
    from client import ViewPublisher
    from client.errors import GraspSearchError

    kw = {"prefix": args.prefix} if args.prefix is not None else {}
    try:
        with ViewPublisher(args.scene, None, args.zenoh_config, endpoints=endpoints(args), **kw) as pub:
            seq = pub.publish(view, stamp=time.time() if args.stamp == "now" else None)
            # a service that refuses the view publishes why; give it a moment to say so
            deadline = time.monotonic() + max(args.wait, 0.0)
            while not pub.errors and time.monotonic() < deadline:
                time.sleep(0.02)
            refusals = list(pub.errors)
    except (GraspSearchError, ValueError) as e:
        print(f"graspsearch publish: {e}", file=sys.stderr)
        return exit_code(e)
    for err in refusals:
        print(f"graspsearch publish: refused by the service: {err.code}: {err.message}", file=sys.stderr)
    if refusals:
        return BAD_INPUT
    if pub.unmatched:
        print(f"graspsearch publish: {no_subscriber(pub)}", file=sys.stderr)
        return SERVICE_ERROR
    print(f"published {args.depth} as scene {args.scene!r}, sensor {view.sensor_id!r}, seq {seq}")
    return OK
