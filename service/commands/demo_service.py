"""`graspsearch demo`: the whole networked job in one command, on an embedded default (no external router).

1. starts a grasp service (its worker processes first, then a zenoh peer listening on a free loopback
   port, scouting off);
2. simulates the three range sensors of a heap (``--seed``) and publishes their views through the
   client's ``ViewPublisher`` (congestion control BLOCK);
3. a ``GraspClient`` asks for ``--k`` grasps and prints them with the per-stage timings;
4. writes a PNG (``--png``, headless, CPU only) of the merged scene coloured by segment with the chosen
   grasps drawn, and with ``--out FILE`` (``.json`` or ``.msgpack``) saves the plan with that scene so
   ``graspsearch render FILE`` draws it again. Both the plan and the scene come from the service (the
   request asks for the segmented scene the plan was made on, ``with_scene``): nothing is merged or
   segmented in this process.

``--json`` prints the plan reply as JSON instead (without the scene mesh): ``status, scene, grasps``
(each with ``quality, contacts, pose, width, joints``), ``objects``, ``timings_ms`` and the rest.

Exit status (:mod:`graspsearch.commands.exit`): 0 with grasps; 1 not graspable; 2 a bad option or a
picture/plan file that cannot be written; 3 the service failed (it could not start, or no reply came).
"""

from __future__ import annotations

import argparse
import sys
import time

from graspsearch.commands.exit import BAD_INPUT, SERVICE_ERROR, for_plan_status


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=1, help="seed of the simulated heap (default 1)")
    parser.add_argument("--objects", type=int, default=5, help="objects in the heap (default 5)")
    parser.add_argument("--k", type=int, default=3, help="grasps wanted (default 3)")
    parser.add_argument("--workers", type=int, default=1, help="service worker processes (default 1)")
    parser.add_argument("--scene", default="demo-heap", help="scene name (default demo-heap)")
    parser.add_argument("--png", default="demo-plan.png", help="picture to write (default demo-plan.png)")
    parser.add_argument("--no-png", action="store_true", help="do not draw the picture")
    parser.add_argument("--glb", metavar="FILE", help="also write the scene, grippers and axes as glTF")
    parser.add_argument("--json", action="store_true", help="print the plan reply as JSON")
    parser.add_argument("--out", metavar="FILE", help="also save the plan and its scene (.json or .msgpack)")


def _say(args, text: str) -> None:
    print(text, file=sys.stderr if args.json else sys.stdout, flush=True)


def run(args: argparse.Namespace) -> int:
    import logging
    import os

    from service.worker import THREAD_ENV

    os.environ.update(THREAD_ENV)
    from client import GraspClient, GraspSearchError, NotGraspableError, UnknownSceneError, ViewPublisher
    from client.planfile import SUFFIXES
    from graspsearch.bench.cell import free_port
    from graspsearch.sensors import simulated_views
    from service.commands.plan import format_table, reply_json
    from service.config import ServiceConfig
    from service.server import Service, json_logger

    if args.out and os.path.splitext(args.out)[1].lower() not in SUFFIXES:
        print(f"graspsearch demo: --out must end in .json or .msgpack, got {args.out!r}", file=sys.stderr)
        return BAD_INPUT

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    prefix = "graspsearch/demo"
    t0 = time.perf_counter()
    log = json_logger("graspsearch.demo", "warning")
    log.setLevel(logging.WARNING)
    svc = Service(
        ServiceConfig(prefix=prefix, instance="demo", listen=(endpoint,), workers=args.workers), log=log
    )
    try:
        svc.start()
        up = time.perf_counter() - t0
        _say(args, f"service 'demo' up on {endpoint} with {args.workers} worker(s) in {up:.1f} s")
        heap, views = simulated_views(args.seed, args.objects)
        want_scene = bool(args.out) or not args.no_png or bool(args.glb)
        with ViewPublisher(args.scene, endpoints=[endpoint], prefix=prefix) as pub:
            for v in views:
                seq = pub.publish(v)
                _say(
                    args,
                    f"sensor {v.sensor_id} published {v.depth.shape[1]}x{v.depth.shape[0]} view, seq {seq}",
                )
            with GraspClient(endpoints=[endpoint], prefix=prefix) as c:
                end = time.monotonic() + 10
                while time.monotonic() < end:
                    try:
                        if c.scene_status(args.scene).revision >= len(views):
                            break
                    except UnknownSceneError:
                        pass
                    time.sleep(0.02)
                t1 = time.perf_counter()
                try:
                    reply = c.plan(args.scene, k=args.k, deadline_s=120, with_scene=want_scene)
                except NotGraspableError as e:
                    reply = e.reply
                    _say(args, f"not graspable: {e.reason}")
                rtt = (time.perf_counter() - t1) * 1e3
                for err in pub.errors:
                    _say(args, f"view refused: [{err.code}] {err.message}")
    except (GraspSearchError, RuntimeError, ValueError) as e:
        print(f"graspsearch demo: {type(e).__name__}: {e}", file=sys.stderr)
        return SERVICE_ERROR
    finally:
        svc.stop()
    if args.json:
        print(reply_json(reply))
    else:
        print(format_table(reply))
        print(f"plan round trip {rtt:.0f} ms ({reply.service_ms:.0f} ms inside the service)")
    if reply is not None and want_scene:
        try:
            _draw_and_save(args, reply)
        except (ValueError, OSError) as e:
            print(f"graspsearch demo: {e}", file=sys.stderr)
            return BAD_INPUT
    return for_plan_status(reply.status)


def _draw_and_save(args, reply) -> None:
    """The scene the service planned on, coloured by segment with the grasps (``--png``), and the saved
    plan (``--out``), both from the reply's scene mesh."""
    from dataclasses import replace

    from client.planfile import save_plan
    from graspsearch.gripper import load_gripper
    from graspsearch.render import render_plan
    from service.convert import gripper_to_msg, plan_from_reply, surface_from_reply

    if reply.scene_mesh is None:
        raise ValueError("the service sent no scene with the plan: nothing to draw or save")
    gripper = load_gripper(None)  # the demo's service plans with the default gripper
    meta = {**reply.meta, "source": "demo", "seed": args.seed, "objects": args.objects}
    vertices, faces, labels = surface_from_reply(reply)
    if args.out:
        save_plan(args.out, replace(reply, gripper=gripper_to_msg(gripper), meta=meta))
        _say(args, f"wrote {args.out}: the plan and its merged scene ({len(vertices)} vertices)")
    if not args.no_png:
        render_plan(
            (vertices, faces),
            labels,
            plan_from_reply(reply).grasps,
            gripper,
            args.png,
            target=reply.target,
        )
        _say(args, f"wrote {args.png}: merged scene coloured by segment, {len(reply.grasps)} grasps drawn")
    if args.glb:
        from graspsearch.render import write_glb

        write_glb(args.glb, (vertices, faces), labels, plan_from_reply(reply).grasps, gripper)
        _say(args, f"wrote {args.glb}: the scene, the gripper at each grasp and the world axes (glTF)")
