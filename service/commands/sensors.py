"""`graspsearch sensors --scene NAME --seed N`: simulate the three sensors of a heap and publish their views.

The heap is made from the seed (``make_heap``), the views are ray-cast by the library's simulated range
sensors and published through the client's ``ViewPublisher`` (congestion control BLOCK).

``--record DIR`` also writes each published view in the depth-file format of ``graspsearch publish`` and
``graspsearch plan-files`` (``<sensor>_<seq>.png`` 16-bit millimetres, or ``.npy`` float32 metres with
``--record-format npy``, plus ``<sensor>_<seq>.json`` with the camera, pose, noise, seq and stamp), so
recorded and simulated views take the same path.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", required=True, help="scene name")
    parser.add_argument("--seed", type=int, default=0, help="seed of the heap and the sensor noise")
    parser.add_argument("--objects", type=int, default=5, help="objects in the heap (default 5)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint (repeatable)")
    parser.add_argument("--zenoh-config", metavar="FILE", help="zenoh config file")
    parser.add_argument("--prefix", default=None, help="key prefix of the robot cell")
    parser.add_argument("--repeat", type=int, default=1, help="publish the views this many times")
    parser.add_argument("--period", type=float, default=1.0, help="seconds between repeats")
    parser.add_argument("--record", metavar="DIR", help="also write each published view here (depth, camera)")
    parser.add_argument(
        "--record-format", choices=("png", "npy"), default="png",
        help="png: 16-bit millimetres (default); npy: float32 metres, exact",
    )


def stamped(view, seq: int, stamp: float):
    """``view`` (a library RangeView) with the ``seq`` and ``stamp`` it is published with."""
    from dataclasses import replace

    return replace(view, seq=int(seq), stamp=float(stamp))


def run(args: argparse.Namespace) -> int:
    from client import GraspSearchError, ViewPublisher
    from client.keys import DEFAULT_PREFIX
    from graspsearch.sensors import simulated_views

    try:
        if args.record:  # refused before anything is simulated or published
            Path(args.record).mkdir(parents=True, exist_ok=True)
            probe = Path(args.record) / ".graspsearch-write-test"
            probe.write_bytes(b"")
            probe.unlink()
        _, views = simulated_views(args.seed, args.objects)
    except (ValueError, OSError) as e:
        print(f"graspsearch sensors: {e}", file=sys.stderr)
        return 2
    try:
        with ViewPublisher(
            args.scene, None, args.zenoh_config, endpoints=args.connect, prefix=args.prefix or DEFAULT_PREFIX
        ) as pub:
            for i in range(max(args.repeat, 1)):
                for v in views:
                    v = stamped(v, time.time_ns() // 1000, time.time())
                    seq = pub.publish(v)
                    print(f"published scene {args.scene!r} sensor {v.sensor_id!r} seq {seq} {v.depth.shape}")
                    if args.record:
                        from graspsearch.io import record_view

                        depth, camera = record_view(v, args.record, fmt=args.record_format)
                        print(f"recorded {depth} {camera}")
                if i + 1 < args.repeat:
                    time.sleep(args.period)
            time.sleep(0.2)  # let the last puts leave before the session closes
            for err in pub.errors:
                print(f"refused by {err.instance}: [{err.code}] {err.message}", file=sys.stderr)
    except (GraspSearchError, ValueError, OSError) as e:
        print(f"graspsearch sensors: {e}", file=sys.stderr)
        return 1
    return 0
