"""`graspsearch render PLAN --png FILE [--glb FILE]`: draw a saved plan (``.json`` or ``.msgpack``) to a PNG
and/or write it as glTF binary (``--glb``: the segments, the grippers at the grasps, the world axes).

The plan file must carry its surface (the merged scene or the part), which every command that writes a
plan (``--out``) stores; the picture shows it coloured by segment, the selected object highlighted and
the grasps as gripper outlines.  Exit status (:mod:`graspsearch.commands.exit`): 0 written, 2 a plan file
that cannot be read or drawn, or a picture that cannot be written.
"""

from __future__ import annotations

import argparse
import sys

from graspsearch.commands.exit import BAD_INPUT, OK


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plan", metavar="PLAN", help="a plan file written with --out (.json or .msgpack)")
    parser.add_argument("--png", metavar="FILE", help="the picture to write")
    parser.add_argument("--glb", metavar="FILE", help="the glTF binary file to write")
    parser.add_argument("--width", type=int, default=960, help="picture width in pixels (default 960)")
    parser.add_argument("--height", type=int, default=720, help="picture height in pixels (default 720)")


def run(args: argparse.Namespace) -> int:
    from client.planfile import load_plan
    from graspsearch.gripper import load_gripper
    from graspsearch.render import render_plan, write_glb
    from service.convert import gripper_from_msg, plan_from_reply, surface_from_reply

    if not (args.png or args.glb):
        print("graspsearch render: give --png FILE, --glb FILE or both", file=sys.stderr)
        return 2
    try:
        reply = load_plan(args.plan)
        surface = surface_from_reply(reply)
        if surface is None:
            raise ValueError(f"{args.plan}: the plan carries no surface to draw (scene_mesh is null)")
        vertices, faces, labels = surface
        gripper = gripper_from_msg(reply.gripper) if reply.gripper is not None else load_gripper(None)
        plan = plan_from_reply(reply)
        if args.glb:
            write_glb(args.glb, (vertices, faces), labels, plan.grasps, gripper)
        if args.png:
            render_plan(
                (vertices, faces),
                labels,
                plan.grasps,
                gripper,
                args.png,
                target=plan.target,
                width=args.width,
                height=args.height,
            )
    except (ValueError, OSError) as e:
        print(f"graspsearch render: {e}", file=sys.stderr)
        return BAD_INPUT
    written = " and ".join(f for f in (args.png, args.glb) if f)
    print(f"wrote {written}: {len(plan.grasps)} grasps on {len(vertices)} vertices")
    return OK
