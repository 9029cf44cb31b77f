"""`graspsearch plan --scene NAME [--json]`: ask the service for grasps and print them.

The table shows, per grasp: rank, quality, finger opening, the two contacts and the approach direction
(tool z), world frame, metres.  ``--json`` prints the whole plan reply (without the scene mesh).
``--out FILE`` (``.json`` or ``.msgpack``) asks the service for the segmented scene too and saves the plan
with it (also a not-graspable one, with its reasons) and the service's fields (scene, revision, views,
instance), so ``graspsearch render FILE --png PIC`` draws it later; a service too old to send the scene
(protocol 1.0) gives a file with the plan alone, and the command says so.
Exit status: 0 with grasps, 3 when not graspable (the reason and the rejection counts are printed),
1 on any other error, 2 when the plan file cannot be written.
"""

from __future__ import annotations

import argparse
import json
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", required=True, help="scene name")
    parser.add_argument("--k", type=int, default=3, help="grasps to ask for (default 3)")
    parser.add_argument(
        "--target", default=None, help="object: a selection rank, or x,y,z of a point near it"
    )
    parser.add_argument("--deadline", type=float, default=30.0, help="seconds (default 30)")
    parser.add_argument("--json", action="store_true", help="print the plan reply as JSON")
    parser.add_argument("--out", metavar="FILE", help="also save the plan (.json or .msgpack)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint (repeatable)")
    parser.add_argument("--zenoh-config", metavar="FILE", help="zenoh config file")
    parser.add_argument("--prefix", default=None, help="key prefix of the robot cell")


def parse_target(text: str | None):
    if text is None:
        return None
    parts = text.split(",")
    if len(parts) == 1:
        return int(parts[0])
    if len(parts) == 3:
        return [float(p) for p in parts]
    raise ValueError(f"--target must be a rank or x,y,z, got {text!r}")


def format_table(reply) -> str:
    """The grasps of a plan reply as a text table."""
    lines = [
        f"scene {reply.scene!r} revision {reply.revision}, object {reply.target}, {len(reply.grasps)} grasps"
        f" ({'cached' if reply.cached else 'computed'} by {reply.instance} in {reply.service_ms:.0f} ms)",
        f"{'#':>2} {'quality':>7} {'width_mm':>8}  {'contact 1 (m)':<26}{'contact 2 (m)':<26}approach",
    ]
    for i, g in enumerate(reply.grasps):
        c1, c2 = (", ".join(f"{x:+.3f}" for x in c) for c in g.contacts)
        a = ", ".join(f"{x:+.2f}" for x in g.pose[:3, 2])
        lines.append(f"{i:>2} {g.quality:7.3f} {g.width * 1e3:8.1f}  ({c1}) ({c2}) ({a})")
    t = reply.timings_ms
    lines.append("library ms: " + ", ".join(f"{k} {v:.0f}" for k, v in t.items()))
    return "\n".join(lines)


def _save(args, reply) -> bool:
    """Save the reply's plan to ``args.out`` when asked; False (and one line on stderr) on failure."""
    if not args.out or reply is None:
        return True
    from dataclasses import replace

    from client.planfile import save_plan

    if reply.scene_mesh is None:
        print(
            f"graspsearch plan: {reply.instance or 'the service'} sent no scene (protocol 1.0):"
            f" {args.out} holds the plan alone, render cannot draw it",
            file=sys.stderr,
        )
    try:
        save_plan(args.out, replace(reply, meta={**reply.meta, "source": "plan"}))
    except (ValueError, OSError) as e:
        print(f"graspsearch plan: {e}", file=sys.stderr)
        return False
    return True


def reply_json(reply) -> str:
    """The plan reply as indented JSON, without its scene mesh (megabytes of numbers)."""
    from dataclasses import replace

    from client.protocol import as_json

    return json.dumps(as_json(replace(reply, scene_mesh=None)), indent=1)


def run(args: argparse.Namespace) -> int:
    from client import GraspClient, GraspSearchError, NotGraspableError
    from client.keys import DEFAULT_PREFIX

    if args.out:
        from pathlib import Path

        from client.planfile import SUFFIXES

        if Path(args.out).suffix.lower() not in SUFFIXES:
            print(f"graspsearch plan: --out must end in .json or .msgpack, got {args.out!r}", file=sys.stderr)
            return 2
    try:
        target = parse_target(args.target)
        with GraspClient(
            args.zenoh_config, endpoints=args.connect, prefix=args.prefix or DEFAULT_PREFIX
        ) as c:
            reply = c.plan(
                args.scene, k=args.k, target=target, deadline_s=args.deadline, with_scene=bool(args.out)
            )
    except NotGraspableError as e:
        if args.json and e.reply is not None:
            print(reply_json(e.reply))
        else:
            print(f"not graspable: {e.reason}", file=sys.stderr)
            for k, v in e.rejected.items():
                print(f"  rejected {k}: {v}", file=sys.stderr)
        return 3 if _save(args, e.reply) else 2
    except (GraspSearchError, ValueError) as e:
        print(f"graspsearch plan: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    print(reply_json(reply) if args.json else format_table(reply))
    return 0 if _save(args, reply) else 2
