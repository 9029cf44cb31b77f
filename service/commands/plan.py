"""`graspsearch plan --scene NAME [--json]`: ask the service for grasps and print them.

The table shows, per grasp: rank, quality, finger opening, the two contacts and the approach direction
(tool z), world frame, metres (:func:`graspsearch.commands.text.format_reply`).  ``--json`` prints the
whole plan reply (without the scene mesh).  Without ``--connect`` or ``--zenoh-config`` it asks the service
at the default endpoint (``tcp/127.0.0.1:7447``, where ``graspsearch serve`` listens by default).
``--out FILE`` (``.json`` or ``.msgpack``) asks the service for the segmented scene too and saves the plan
with it (also a not-graspable one, with its reasons) and the service's fields (scene, revision, views,
instance), so ``graspsearch render FILE --png PIC`` draws it later; a service too old to send the scene
(protocol 1.0) gives a file with the plan alone, and the command says so.
Exit status (:mod:`graspsearch.commands.exit`): 0 with grasps; 1 when not graspable (the reason and the
rejection counts are printed); 2 for bad input (``--target``, ``--k``, ``--out``, a request the service
refuses, a plan file that cannot be written); 3 when no service answers or the service fails.
"""

from __future__ import annotations

import argparse
import json
import sys

from graspsearch.commands.exit import BAD_INPUT, NOT_GRASPABLE, OK
from graspsearch.commands.text import format_reply
from service.commands._net import add_connection_arguments, endpoints, exit_code


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", required=True, help="scene name")
    parser.add_argument("--k", type=int, default=3, help="grasps to ask for (default 3)")
    parser.add_argument(
        "--target", default=None, help="object: a selection rank, or x,y,z of a point near it"
    )
    parser.add_argument("--deadline", type=float, default=30.0, help="seconds (default 30)")
    parser.add_argument("--json", action="store_true", help="print the plan reply as JSON")
    parser.add_argument("--out", metavar="FILE", help="also save the plan (.json or .msgpack)")
    parser.add_argument("--glb", metavar="FILE", help="also write the scene, grippers and axes as glTF")
    add_connection_arguments(parser)


def parse_target(text: str | None):
    if text is None:
        return None
    parts = text.split(",")
    try:
        if len(parts) == 1:
            return int(parts[0])
        if len(parts) == 3:
            return [float(p) for p in parts]
    except ValueError:
        pass
    raise ValueError(f"--target must be a rank (an integer) or x,y,z in metres, got {text!r}")


def format_table(reply) -> str:
    """The grasps of a plan reply as a text table (one format for every command: metres)."""
    return format_reply(reply)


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


def _glb(args, reply) -> bool:
    """Write the reply's scene and grasps as glTF binary when asked (``--glb``); False (and one line on
    stderr) on failure."""
    if not args.glb or reply is None:
        return True
    from graspsearch.gripper import load_gripper
    from graspsearch.render import write_glb
    from service.convert import gripper_from_msg, surface_from_reply

    try:
        if reply.scene_mesh is None:
            raise ValueError(f"{reply.instance or 'the service'} sent no scene (protocol 1.0): no {args.glb}")
        vertices, faces, labels = surface_from_reply(reply)
        gripper = gripper_from_msg(reply.gripper) if reply.gripper is not None else load_gripper(None)
        write_glb(args.glb, (vertices, faces), labels, reply.grasps, gripper)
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
            return BAD_INPUT
    try:
        target = parse_target(args.target)
        prefix = args.prefix or DEFAULT_PREFIX
        with GraspClient(args.zenoh_config, endpoints=endpoints(args), prefix=prefix) as c:
            reply = c.plan(
                args.scene,
                k=args.k,
                target=target,
                deadline_s=args.deadline,
                with_scene=bool(args.out or args.glb),
            )
    except NotGraspableError as e:
        if args.json and e.reply is not None:
            print(reply_json(e.reply))
        else:
            print(f"not graspable: {e.reason}", file=sys.stderr)
            for k, v in e.rejected.items():
                print(f"  rejected {k}: {v}", file=sys.stderr)
        return NOT_GRASPABLE if _save(args, e.reply) and _glb(args, e.reply) else BAD_INPUT
    except (GraspSearchError, ValueError) as e:
        print(f"graspsearch plan: {type(e).__name__}: {e}", file=sys.stderr)
        return exit_code(e)
    print(reply_json(reply) if args.json else format_table(reply))
    return OK if _save(args, reply) and _glb(args, reply) else BAD_INPUT
