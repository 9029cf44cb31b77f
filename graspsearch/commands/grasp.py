"""`graspsearch grasp PART`: grasps on a part from a mesh file, resting on a base plane.

Loads the file (any mesh trimesh reads, scaled by ``--units``: by default ``auto``, the unit the file
declares, else a guess by its size, printed first), rests it on ``z = 0`` in its loaded orientation,
resamples it when it is far denser or coarser than the search needs (and says so), refuses a convex part
wider than the hand opens before any search, runs the tabu search with the gripper's collision check
against the part and the plane, and prints the ranked grasps (metres), or "not graspable" with the
reasons.  Exit status (:mod:`graspsearch.commands.exit`): 0 grasps, 1 not graspable, 2 bad input (one
line on stderr naming it).
"""

from __future__ import annotations

import argparse
import json
import sys

from graspsearch.commands.exit import BAD_INPUT, INTERNAL_ERROR, for_plan_status
from graspsearch.commands.options import add_local_plan_arguments, planner_settings


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("part", metavar="PART", help="mesh file: .obj .stl .ply .off .glb .gltf .3mf .dae")
    parser.add_argument(
        "--units",
        default="auto",
        choices=["auto", "m", "cm", "mm", "in"],
        help="unit of the file (default auto: the unit the file declares (glTF, 3MF, COLLADA, a unit word in "
        "an STL or PLY header), else metres for a part at most 1 unit across and millimetres above)",
    )
    add_local_plan_arguments(parser, "the part")


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    import numpy as np

    from client.planfile import plan_json, save_plan, scene_name
    from graspsearch.commands.text import format_reply
    from graspsearch.meshfile import ProcessingError, load_part
    from graspsearch.pipeline import Planner
    from service.convert import plan_to_reply, surface_to_msg

    if args.k < 1:
        print("graspsearch grasp: --k must be >= 1", file=sys.stderr)
        return BAD_INPUT
    try:  # the input: the file, the gripper, the planner settings
        t0 = time.perf_counter()
        part = load_part(args.part, units=args.units)
        load_ms = 1e3 * (time.perf_counter() - t0)
        planner = Planner(args.gripper, arm=not args.no_arm, **planner_settings(args))
    except ProcessingError as e:  # the file was read; preparing its surface failed: ours
        print(f"graspsearch grasp: {e}", file=sys.stderr)
        return INTERNAL_ERROR
    except ValueError as e:
        print(f"graspsearch grasp: {e}", file=sys.stderr)
        return BAD_INPUT
    # the input is accepted: a failure of the search is graspsearch's own (exit 4, graspsearch.cli.main)
    plan = planner.plan_mesh(part.mesh, k=args.k, rng=np.random.default_rng(args.seed), surface=part.surface)
    plan.timings_ms["load"] = load_ms
    mesh = part.mesh
    labels = np.ones(mesh.n_vertices, np.int32)
    reply = plan_to_reply(
        plan,
        scene_name(Path(args.part).stem),
        surface=surface_to_msg(mesh.vertices, mesh.faces, labels),
        gripper=planner.gripper,
        meta={"source": "grasp", "part": str(args.part), "units": part.units, "notes": list(part.notes)},
    )
    try:
        if args.out:
            save_plan(args.out, reply)
        if args.png:
            from graspsearch.render import render_plan

            render_plan(mesh, labels, plan.grasps, planner.gripper, args.png)
        if args.glb:
            from graspsearch.render import write_glb

            write_glb(args.glb, mesh, labels, plan.grasps, planner.gripper)
    except (ValueError, OSError) as e:
        print(f"graspsearch grasp: {e}", file=sys.stderr)
        return BAD_INPUT
    if args.json:
        out = plan_json(
            reply,
            vertices=mesh.n_vertices,
            faces=mesh.n_faces,
            part=str(args.part),
            units=part.units,
            offset=part.offset.tolist(),
            resampled=part.resampled,
            notes=list(part.notes),
        )
        print(json.dumps(out))
    else:
        for n in part.notes:
            print(f"note: {n}")
        print(f"part: {args.part}: {mesh.n_vertices} vertices, {mesh.n_faces} triangles (metres, base z = 0)")
        print(format_reply(reply))
    return for_plan_status(plan.status)
