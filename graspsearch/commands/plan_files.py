"""`graspsearch plan-files --depth A --camera A.json [--depth B --camera B.json ...]`: the whole pipeline
on up to three recorded range views, locally, without a service.

Each ``--depth`` (16-bit PNG in units of the camera file's ``depth_scale``, or ``.npy`` metres) pairs with
the ``--camera`` file given in the same position. Prints the plan (text or ``--json``), and can save it
(``--out``, with the merged surface and its segment labels so ``graspsearch render`` can draw it later)
and draw it (``--png``).  Exit status (:mod:`graspsearch.commands.exit`): 0 grasps, 1 not graspable (or
no object found), 2 bad input (one line on stderr naming the file or flag).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

from graspsearch.commands.exit import BAD_INPUT, for_plan_status
from graspsearch.commands.options import add_local_plan_arguments, planner_settings


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--depth", action="append", required=True, metavar="FILE", help="depth .png/.npy")
    parser.add_argument("--camera", action="append", required=True, metavar="FILE", help="camera JSON file")
    add_local_plan_arguments(parser, "the scene")
    parser.add_argument("--target", type=int, default=None, help="selection rank of the object (default 0)")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from client.planfile import plan_json, save_plan
    from graspsearch.commands.text import format_reply
    from graspsearch.io import read_view
    from graspsearch.pipeline import Planner
    from service.convert import plan_to_reply

    def fail(msg: str) -> int:
        print(f"graspsearch plan-files: {msg}", file=sys.stderr)
        return BAD_INPUT

    if len(args.depth) != len(args.camera):
        return fail(f"give one --camera per --depth (got {len(args.depth)} depth, {len(args.camera)} camera)")
    if len(args.depth) > 3:
        return fail(f"at most three views, got {len(args.depth)}")
    if args.k < 1:
        return fail("--k must be >= 1")
    try:
        planner = Planner(args.gripper, arm=not args.no_arm, **planner_settings(args))
        views = [read_view(d, c) for d, c in zip(args.depth, args.camera, strict=True)]
        ids = [v.sensor_id for v in views]
        if len(set(ids)) != len(ids):
            # files recorded without sensor ids: tell the views apart by their position on the command line
            views = [replace(v, sensor_id=f"view{i}") for i, v in enumerate(views)]
        # the plan with the merged surface and its labels it was made on, for the picture and the file
        result = planner.plan_scene(views, k=args.k, target=args.target, rng=np.random.default_rng(args.seed))
        plan, seg = result.plan, result.segmentation
        reply = plan_to_reply(
            plan,
            "plan-files",
            segmentation=seg,
            gripper=planner.gripper,
            views=tuple((v.sensor_id, int(v.seq)) for v in views),
            meta={"source": "plan-files", "depth": list(args.depth), "camera": list(args.camera)},
        )
        if args.out:
            save_plan(args.out, reply)
        if args.png:
            from graspsearch.render import render_plan

            labels = np.asarray(seg.labels, dtype=np.int32)
            render_plan(seg.scene, labels, plan.grasps, planner.gripper, args.png, target=plan.target)
        if args.glb:
            from graspsearch.render import write_glb

            labels = np.asarray(seg.labels, dtype=np.int32)
            write_glb(args.glb, seg.scene, labels, plan.grasps, planner.gripper)
    except (ValueError, OSError) as e:
        return fail(str(e))
    if args.json:
        print(json.dumps(plan_json(reply, vertices=int(seg.scene.n_vertices))))
    else:
        print(
            f"{len(views)} views, {seg.scene.n_vertices} merged vertices, {len(plan.objects)} objects; "
            f"target object {plan.target}"
        )
        print(format_reply(reply))
    return for_plan_status(plan.status)
