"""`graspsearch render PLAN --png FILE`: draw a saved plan (``.json`` or ``.msgpack``) to a PNG.

The plan file must carry its surface (the merged scene or the part), which every command that writes a
plan (``--out``) stores; the picture shows it coloured by segment, the selected object highlighted and
the grasps as gripper outlines.
"""

from __future__ import annotations

import argparse
import os
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plan", metavar="PLAN", help="a plan file written with --out (.json or .msgpack)")
    parser.add_argument("--png", metavar="FILE", required=True, help="the picture to write")
    parser.add_argument("--width", type=int, default=960, help="picture width in pixels (default 960)")
    parser.add_argument("--height", type=int, default=720, help="picture height in pixels (default 720)")


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from graspsearch.gripper import load_gripper
    from graspsearch.render import render_plan
    from service.planfile import load_plan

    try:
        saved = load_plan(args.plan)
        if saved.vertices is None or saved.faces is None:
            raise ValueError(f"{args.plan}: the plan carries no surface to draw (scene is null)")
        gripper = saved.gripper if saved.gripper is not None else load_gripper(None)
        render_plan(
            (saved.vertices, saved.faces),
            saved.labels,
            saved.plan.grasps,
            gripper,
            args.png,
            target=saved.plan.target,
            width=args.width,
            height=args.height,
        )
    except (ValueError, OSError) as e:
        print(f"graspsearch render: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.png}: {len(saved.plan.grasps)} grasps on {len(saved.vertices)} vertices")
    return 0
