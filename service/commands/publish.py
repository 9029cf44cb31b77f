"""`graspsearch publish --scene NAME --depth FILE --camera FILE [--sensor ID]`: send one recorded range view
to a running service, through the client library's ``ViewPublisher`` (congestion control BLOCK).

The files are read and validated first (:func:`graspsearch.io.read_view`), so a bad file is refused here
with a message naming it, before anything goes on the network.
"""

from __future__ import annotations

import argparse
import sys
import time


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", required=True, help="scene name the view belongs to")
    parser.add_argument("--depth", required=True, metavar="FILE", help="depth image (.png 16-bit or .npy)")
    parser.add_argument("--camera", required=True, metavar="FILE", help="camera JSON file")
    parser.add_argument("--sensor", default=None, help="sensor id (default: the camera file's sensor_id)")
    parser.add_argument("--seq", type=int, default=None, help="sequence number (default: the camera file's)")
    parser.add_argument("--connect", default=None, metavar="ENDPOINT", help="zenoh endpoint (tcp/HOST:PORT)")
    parser.add_argument("--prefix", default=None, help="key prefix of the robot cell (default: the client's)")
    parser.add_argument("--wait", type=float, default=0.3, help="seconds to wait for a refusal (default 0.3)")


def run(args: argparse.Namespace) -> int:
    from graspsearch.io import read_view

    try:
        view = read_view(args.depth, args.camera, sensor_id=args.sensor, seq=args.seq)
    except ValueError as e:
        print(f"graspsearch publish: {e}", file=sys.stderr)
        return 2
    try:
        from client import ViewPublisher
        from client.errors import GraspSearchError
    except ImportError as e:
        print(f"graspsearch publish: the client library is not available ({e})", file=sys.stderr)
        return 2
    kw = {k: v for k, v in (("connect", args.connect), ("prefix", args.prefix)) if v is not None}
    try:
        with ViewPublisher(args.scene, **kw) as pub:
            seq = pub.publish(view)
            # a service that refuses the view publishes why; give it a moment to say so
            deadline = time.monotonic() + max(args.wait, 0.0)
            while not pub.errors and time.monotonic() < deadline:
                time.sleep(0.02)
            refusals = list(pub.errors)
    except (GraspSearchError, ValueError, OSError, RuntimeError) as e:
        print(f"graspsearch publish: {e}", file=sys.stderr)
        return 2
    for err in refusals:
        print(f"graspsearch publish: refused by the service: {err.code}: {err.message}", file=sys.stderr)
    if refusals:
        return 1
    print(f"published {args.depth} as scene {args.scene!r}, sensor {view.sensor_id!r}, seq {seq}")
    return 0
