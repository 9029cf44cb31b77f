"""`graspsearch sensors --scene NAME --seed N`: simulate the three sensors of a heap and publish their views.

The heap is made from the seed (``make_heap``; with ``--parts DIR``, the mesh files in DIR dropped and
settled by the physics engine, ``make_heap_of``), the views are ray-cast by the library's simulated range
sensors and published through the client's ``ViewPublisher`` (congestion control BLOCK).

``--record DIR`` also writes each published view in the depth-file format of ``graspsearch publish`` and
``graspsearch plan-files`` (``<sensor>_<seq>.png`` 16-bit millimetres, or ``.npy`` float32 metres with
``--record-format npy``, plus ``<sensor>_<seq>.json`` with the camera, pose, noise, seq and stamp), so
recorded and simulated views take the same path.

It connects where ``--connect`` (repeatable) or ``--zenoh-config`` says, else to the default endpoint
``tcp/127.0.0.1:7447``.  Exit status (:mod:`graspsearch.commands.exit`): 0 published; 2 a bad flag or a
record directory that cannot be written (before anything is published); 3 no service or router reachable,
or no service instance subscribed to the views when they went out (they are lost).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from graspsearch.commands.exit import BAD_INPUT, OK, SERVICE_ERROR
from graspsearch.commands.options import add_mesh_dir_arguments
from service.commands._net import add_connection_arguments, endpoints, exit_code, no_subscriber


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", required=True, help="scene name")
    parser.add_argument("--seed", type=int, default=0, help="seed of the heap and the sensor noise")
    parser.add_argument("--objects", type=int, default=5, help="objects in the heap (default 5)")
    add_mesh_dir_arguments(
        parser,
        "--parts",
        "a heap of the mesh files in DIR and its subfolders (any type `grasp` reads), dropped and settled by "
        "the physics engine (the bench extra), instead of random convex objects",
    )
    add_connection_arguments(parser)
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
        parts = None
        if args.parts:
            from graspsearch.partset import load_parts
            from graspsearch.settle import default_cache_dir

            parts = load_parts(args.parts, units=args.units, cache_dir=default_cache_dir())
        _, views = simulated_views(args.seed, args.objects, parts)
    except (ValueError, OSError) as e:
        print(f"graspsearch sensors: {e}", file=sys.stderr)
        return BAD_INPUT
    except ImportError as e:  # the physics engine of --parts is the bench extra
        need = "--parts needs the bench extra (pip install 'graspsearch[bench]')"
        print(f"graspsearch sensors: {need}: {e}", file=sys.stderr)
        return BAD_INPUT
    try:
        where = {"endpoints": endpoints(args), "prefix": args.prefix or DEFAULT_PREFIX}
        with ViewPublisher(args.scene, None, args.zenoh_config, **where) as pub:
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
    except (GraspSearchError, ValueError) as e:
        print(f"graspsearch sensors: {e}", file=sys.stderr)
        return exit_code(e)
    except OSError as e:  # --record: the disk filled up or the directory went away mid-run
        print(f"graspsearch sensors: {e}", file=sys.stderr)
        return BAD_INPUT
    if pub.unmatched:
        print(f"graspsearch sensors: {no_subscriber(pub)}", file=sys.stderr)
        return SERVICE_ERROR
    return OK
