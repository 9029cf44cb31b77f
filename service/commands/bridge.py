"""`graspsearch bridge --scene NAME --camera IMAGE_TOPIC INFO_TOPIC ...`: ROS 2 depth cameras in, grasps out.

Speaks rmw_zenoh's keys and liveliness tokens on the zenoh session it opens (no ROS install needed):
subscribes to each camera's depth image (16UC1 mm or 32FC1 m) and camera info, publishes the paired
views into the scene, asks the service for a plan on every new view set and publishes the grasps as
``geometry_msgs/msg/PoseArray`` (``--grasps-topic``) and ``visualization_msgs/msg/MarkerArray``
(``--markers-topic``). See :mod:`service.ros2.bridge` for when it plans and what it refuses.

Exit codes: 0 ran (with ``--once``: grasps published), 1 ``--once`` and not graspable, 2 bad input,
3 no zenoh session or no answer from the service.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time

from service.commands._net import add_connection_arguments, endpoints

_DISTRO_DEFAULT = (
    os.environ.get("ROS_DISTRO", "jazzy")
    if os.environ.get("ROS_DISTRO") in ("humble", "jazzy", "kilted")
    else "jazzy"
)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", required=True, help="scene the views go to and grasps are planned in")
    parser.add_argument(
        "--camera",
        nargs=2,
        action="append",
        required=True,
        metavar=("IMAGE", "INFO"),
        help="a depth image topic and its camera_info topic (repeat for more cameras)",
    )
    parser.add_argument(
        "--sensor",
        action="append",
        default=None,
        metavar="NAME",
        help="sensor name of each --camera in the scene, in order (default ros0, ros1, ...)",
    )
    parser.add_argument("--world-frame", default="world", help="frame of the grasps and root of /tf_static")
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--world-M-sensor",
        nargs=7,
        type=float,
        default=None,
        metavar=("X", "Y", "Z", "QX", "QY", "QZ", "QW"),
        help="the camera's pose in the world frame (metres, quaternion x y z w); default: from /tf_static",
    )
    where.add_argument(
        "--world-M-sensor-file",
        default=None,
        metavar="FILE",
        help="JSON {translation, quaternion_xyzw} or {world_M_sensor: 4x4}",
    )
    parser.add_argument(
        "--stamp-tolerance",
        type=float,
        default=0.005,
        metavar="S",
        help="image and camera_info pair when their stamps differ by at most this (default 0.005)",
    )
    parser.add_argument(
        "--view-interval",
        type=float,
        default=0.5,
        metavar="S",
        help="at most one view per camera per S seconds, the newest image (default 0.5)",
    )
    parser.add_argument(
        "--no-latch",
        action="store_true",
        help="publish the grasps volatile (default: transient local, the last plan kept for late joiners)",
    )
    parser.add_argument(
        "--restamp",
        action="store_true",
        help="stamp views with their time of reception (for cameras on simulated time or another clock)",
    )
    parser.add_argument("--grasps-topic", default="/graspsearch/grasps", help="PoseArray topic")
    parser.add_argument("--markers-topic", default="/graspsearch/grasp_markers", help="MarkerArray topic")
    parser.add_argument("--k", type=int, default=3, help="grasps to ask for (default 3)")
    parser.add_argument("--deadline", type=float, default=20.0, help="seconds per plan (default 20)")
    parser.add_argument(
        "--plan-period",
        type=float,
        default=2.0,
        metavar="S",
        help="plan this long after the first new view when a camera is silent (default 2)",
    )
    parser.add_argument(
        "--domain",
        type=int,
        default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0),
        help="ROS_DOMAIN_ID (default: the environment's, else 0)",
    )
    parser.add_argument(
        "--ros-distro",
        choices=("humble", "jazzy", "kilted"),
        default=_DISTRO_DEFAULT,
        help="message definitions and type hashes (default: $ROS_DISTRO, else jazzy)",
    )
    parser.add_argument("--node-name", default="graspsearch_bridge", help="ROS node name")
    parser.add_argument("--namespace", default="/", help="ROS namespace (relative topics resolve under it)")
    parser.add_argument(
        "--gripper", default=None, metavar="FILE", help="hand to draw if a plan does not say (JSON)"
    )
    add_connection_arguments(parser)
    parser.add_argument(
        "--duration",
        type=float,
        default=0.0,
        metavar="S",
        help="stop after this many seconds (default: run until interrupted)",
    )
    parser.add_argument("--once", action="store_true", help="stop after the first plan is published")


def _params(args: argparse.Namespace):
    import numpy as np

    from service.ros2 import messages as rm
    from service.ros2.bridge import BridgeParams, CameraSpec
    from service.ros2.rmw import resolve_topic

    sensors = args.sensor or [f"ros{i}" for i in range(len(args.camera))]
    if len(sensors) != len(args.camera):
        raise ValueError(f"--sensor given {len(sensors)} times for {len(args.camera)} --camera")
    cams = tuple(
        CameraSpec(
            resolve_topic(img, args.namespace, field="--camera IMAGE"),
            resolve_topic(info, args.namespace, field="--camera INFO"),
            s,
        )
        for (img, info), s in zip(args.camera, sensors, strict=True)
    )
    m = None
    if args.world_M_sensor is not None:
        m = rm.matrix_from_tq(args.world_M_sensor[:3], args.world_M_sensor[3:])
    elif args.world_M_sensor_file is not None:
        m = rm.read_transform_file(args.world_M_sensor_file)
    return BridgeParams(
        scene=args.scene,
        cameras=cams,
        world_frame=args.world_frame,
        world_M_sensor=None if m is None else tuple(map(tuple, np.asarray(m).tolist())),
        stamp_tolerance_s=args.stamp_tolerance,
        restamp=args.restamp,
        latch=not args.no_latch,
        view_interval_s=args.view_interval,
        grasps_topic=args.grasps_topic,
        markers_topic=args.markers_topic,
        k=args.k,
        deadline_s=args.deadline,
        plan_period_s=args.plan_period,
        domain=args.domain,
        distro=args.ros_distro,
        node=args.node_name,
        namespace=args.namespace,
    )


def run(args: argparse.Namespace) -> int:
    import logging

    import zenoh

    from client import keys
    from client.client import zenoh_config
    from graspsearch.commands.exit import BAD_INPUT, NOT_GRASPABLE, OK, SERVICE_ERROR
    from graspsearch.gripper import load_gripper
    from service.ros2.bridge import Bridge

    try:
        params = _params(args)
        gripper = load_gripper(args.gripper)
        conf = zenoh_config(
            args.zenoh_config,
            endpoints=endpoints(args),
        )
        conf.insert_json5("timestamping/enabled", "true")  # transient-local publishers need it (as rmw_zenoh)
        prefix = keys.check_prefix(args.prefix or keys.DEFAULT_PREFIX)
    except ValueError as e:
        print(f"graspsearch bridge: {e}", file=sys.stderr)
        return BAD_INPUT
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s bridge %(message)s")
    log = logging.getLogger("graspsearch.bridge")
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        print(f"graspsearch bridge: cannot open a zenoh session: {e}", file=sys.stderr)
        return SERVICE_ERROR
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():  # signals reach the main thread only
        signal.signal(signal.SIGINT, lambda *_: stop.set())
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        try:
            bridge = Bridge(session, params, gripper, prefix=prefix, log=log)
        except ValueError as e:
            print(f"graspsearch bridge: {e}", file=sys.stderr)
            return BAD_INPUT
        try:
            print(
                f"bridge up: {len(params.cameras)} camera(s) -> scene {params.scene!r}; grasps on "
                f"{bridge.grasp_pub.topic}, markers on {bridge.marker_pub.topic} (domain {params.domain}, "
                f"{params.distro})",
                flush=True,
            )
            end = time.monotonic() + args.duration if args.duration > 0 else float("inf")
            while not stop.is_set() and time.monotonic() < end:
                bridge.step()
                if args.once and bridge.published:
                    break
            for err in bridge.errors:
                log.info("refusal seen: %s", err)
        finally:
            bridge.close()
    finally:
        session.close()
    if args.once:
        if not bridge.published:
            print("graspsearch bridge: no plan was published", file=sys.stderr)
            return SERVICE_ERROR
        last = bridge.published[-1]
        if last.reply is None:
            print(f"not graspable: {last.reason}")
            return NOT_GRASPABLE
        print(f"published {len(last.reply.grasps)} grasp(s) in frame {last.frame_id!r}")
    return OK
