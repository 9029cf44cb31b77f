"""ROS 2 through rmw_zenoh's keys, without a ROS install: keys, tokens, attachments, conversions, and the
bridge end to end on loopback (camera messages in, views into a real service, grasps out as ROS 2
messages decoded with rosbags).

The ROS side of the end-to-end test writes its keys and attachments by hand, from rmw_zenoh's rules, not
with the module under test.
"""

from __future__ import annotations

import struct
import threading
import time

import numpy as np
import pytest
import zenoh
from conftest import start_service
from rosbags.typesys import Stores, get_typestore

from client import GraspClient
from client.client import zenoh_config
from client.protocol import ViewMsg, decode
from graspsearch.gripper import Gripper
from service.ros2 import messages as rm
from service.ros2.bridge import Bridge, BridgeParams, CameraSpec
from service.ros2.rmw import Qos, attachment, liveliness_key, parse_attachment, resolve_topic, topic_key

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
IMAGE_HASH = "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
PREFIX = "test/ros2"


# -- names -------------------------------------------------------------------------------------------
def test_data_keys_and_tokens_are_rmw_zenohs():
    assert TS.hash_rihs01("sensor_msgs/msg/Image") == IMAGE_HASH
    assert (
        topic_key(0, "/camera/depth/image_rect", "sensor_msgs/msg/Image", IMAGE_HASH)
        == f"0/camera/depth/image_rect/sensor_msgs::msg::dds_::Image_/{IMAGE_HASH}"
    )
    # reliability, durability, history, depth written out (rmw_zenoh's defaults moved between releases)
    assert Qos(reliability="reliable", durability="transient_local", depth=42).token() == "1:1:1,42:,:,:,,"
    assert Qos().token() == "1:2:1,10:,:,:,,"
    assert Qos(reliability="best_effort", history="keep_all", depth=5).token() == "2:2:2,5:,:,:,,"
    tok = liveliness_key(
        3,
        "a1b2",
        0,
        7,
        "MP",
        "bridge",
        topic="/graspsearch/grasps",
        msgtype="geometry_msgs/msg/PoseArray",
        type_hash="RIHS01_x",
        qos=Qos(),
    )
    assert tok == (
        "@ros2_lv/3/a1b2/0/7/MP/%/%/bridge/%graspsearch%grasps/geometry_msgs::msg::dds_::PoseArray_/RIHS01_x/"
        "1:2:1,10:,:,:,,"
    )
    assert liveliness_key(0, "z", 4, 4, "NN", "n", namespace="/robot") == "@ros2_lv/0/z/4/4/NN/%/%robot/n"
    assert resolve_topic("grasps", "/robot") == "/robot/grasps"
    for bad in ("", "/a//b", "/1abc", "/a b", "/a/"):
        with pytest.raises(ValueError, match="topic"):
            resolve_topic(bad)


def test_attachment_layout():
    gid = bytes(range(16))
    a = attachment(5, 1_700_000_000_123_456_789, gid)
    assert a == struct.pack("<qq", 5, 1_700_000_000_123_456_789) + b"\x10" + gid  # LEB128 length 16
    assert parse_attachment(a) == (5, 1_700_000_000_123_456_789, gid)
    with pytest.raises(ValueError, match="too short"):
        parse_attachment(a[:10])
    with pytest.raises(ValueError, match="does not match"):
        parse_attachment(a[:-1])


def test_humble_names_and_messages():
    """Humble: the placeholder type hash in keys and tokens, 24-byte gids, its typestore."""
    from types import SimpleNamespace

    from service.ros2.rmw import Ros2Node

    session = zenoh.open(zenoh_config())  # no endpoints, no scouting: this process only
    got = []
    key = "0/grasps/visualization_msgs::msg::dds_::MarkerArray_/TypeHashNotSupported"
    sub = session.declare_subscriber(
        key, lambda s: got.append((s.payload.to_bytes(), s.attachment.to_bytes()))
    )
    try:
        with Ros2Node(session, "old", distro="humble") as node:
            pub = node.publisher("grasps", "visualization_msgs/msg/MarkerArray")
            assert pub.key == key and pub.token_key.endswith(
                "/%grasps/visualization_msgs::msg::dds_::MarkerArray_/TypeHashNotSupported/1:2:1,10:,:,:,,"
            )
            pose = np.eye(4)
            pose[:3, 3] = [0.1, 0.2, 0.3]
            grasp = SimpleNamespace(pose=pose, width=0.04)
            msg = rm.grasp_markers(node.typestore, [grasp], Gripper(), "world", 12.5)
            pub.publish(msg)
            assert _wait(lambda: got, 5.0)
        payload, att = got[0]
        seq, _, gid = parse_attachment(att)
        assert seq == 1 and len(gid) == 24 and gid[16:] == bytes(8)
        humble = get_typestore(Stores.ROS2_HUMBLE)
        back = humble.deserialize_cdr(payload, "visualization_msgs/msg/MarkerArray")
        assert [m.action for m in back.markers] == [3, 0] and len(back.markers[1].points) == 72
        assert rm.stamp_seconds(back.markers[1].header.stamp) == 12.5
    finally:
        sub.undeclare()
        session.close()


# -- conversions -------------------------------------------------------------------------------------
def _rot(rng):
    q = rng.standard_normal(4)
    return rm.matrix_from_tq(rng.standard_normal(3), q), q / np.linalg.norm(q)


def test_quaternions_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        m, q = _rot(rng)
        got = rm.quaternion_xyzw(m)
        assert got[3] >= 0 and np.isclose(np.linalg.norm(got), 1, atol=1e-12)
        assert np.allclose(got, q if q[3] >= 0 else -q, atol=1e-12)
        np.testing.assert_allclose(rm.matrix_from_tq(m[:3, 3], got), m, atol=1e-12)
    # half turns (w = 0) about each axis, where the trace method alone fails
    for axis in np.eye(3):
        m = rm.matrix_from_tq([0, 0, 0], [*axis, 0.0])
        assert np.allclose(np.abs(rm.quaternion_xyzw(m)), [*axis, 0.0], atol=1e-12)


def _image(depth, encoding, *, stamp=(100, 5), frame="cam_optical", pad=0, big=False):
    h, w = depth.shape
    if encoding == "16UC1":
        raw = depth.astype(">u2" if big else "<u2")
    elif encoding == "32FC1":
        raw = depth.astype(">f4" if big else "<f4")
    else:
        raw = np.repeat(depth.astype(np.uint8)[..., None], 3, -1)
    rows = raw.reshape(h, -1).view(np.uint8)
    if pad:
        rows = np.concatenate([rows, np.full((h, pad), 0xAB, np.uint8)], axis=1)
    return T["sensor_msgs/msg/Image"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=stamp[0], nanosec=stamp[1]), frame_id=frame
        ),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=int(big),
        step=rows.shape[1],
        data=np.ascontiguousarray(rows).reshape(-1),
    )


def _info(
    w,
    h,
    fx=500.0,
    fy=501.0,
    cx=None,
    cy=None,
    d=(0, 0, 0, 0, 0),
    model="plumb_bob",
    stamp=(100, 5),
    frame="cam_optical",
):
    cx = (w - 1) / 2 if cx is None else cx
    cy = (h - 1) / 2 if cy is None else cy
    return rm.default_message(
        TS,
        "sensor_msgs/msg/CameraInfo",
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=stamp[0], nanosec=stamp[1]), frame_id=frame
        ),
        height=h,
        width=w,
        distortion_model=model,
        d=np.asarray(d, dtype=np.float64),
        k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0]),
        r=np.eye(3).reshape(-1),
        p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1.0, 0]),
    )


def test_depth_images_in_metres():
    mm = np.array([[0, 1234, 65535], [500, 7, 1000]], np.uint16)
    for big in (False, True):
        for pad in (0, 6):
            got = rm.depth_from_image(_image(mm, "16UC1", pad=pad, big=big))
            assert got.dtype == np.float32 and got.shape == (2, 3)
            np.testing.assert_allclose(got, mm / 1000.0, rtol=1e-6)
    m = np.array([[0.5, np.nan, np.inf], [-1.0, 1.25, 0.0]], np.float32)
    got = rm.depth_from_image(_image(m, "32FC1", pad=4))
    np.testing.assert_array_equal(got, [[0.5, 0, 0], [0, 1.25, 0]])
    with pytest.raises(ValueError, match="image.encoding 'rgb8' is not a depth encoding.*16UC1.*32FC1"):
        rm.depth_from_image(_image(mm, "rgb8"))
    img = _image(mm, "16UC1")
    img.step = 4
    with pytest.raises(ValueError, match="image.step 4"):
        rm.depth_from_image(img)


def test_camera_info_refusals_say_which():
    assert rm.camera_intrinsics(_info(4, 3, cx=1.5, cy=1.0), 4, 3) == (500.0, 501.0, 1.5, 1.0)
    assert rm.camera_intrinsics(_info(4, 3, model="equidistant", d=(0, 0, 0, 0)), 4, 3)[0] == 500.0
    with pytest.raises(ValueError, match="not rectified: camera_info.d has non-zero plumb_bob"):
        rm.camera_intrinsics(_info(4, 3, d=(0.1, 0, 0, 0, 0)), 4, 3)
    with pytest.raises(ValueError, match="distortion_model 'equidistant' with non-zero coefficients cannot"):
        rm.camera_intrinsics(_info(4, 3, model="equidistant", d=(0.1, 0, 0, 0)), 4, 3)
    with pytest.raises(ValueError, match="camera_info.width x height 4 x 3 differs from the image's 5 x 3"):
        rm.camera_intrinsics(_info(4, 3), 5, 3)


def _stamped(parent, child, m):
    """``parent_M_child`` (4, 4) as a ``geometry_msgs/msg/TransformStamped``."""
    q = rm.quaternion_xyzw(m)
    return rm.default_message(
        TS,
        "geometry_msgs/msg/TransformStamped",
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=parent
        ),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=m[0, 3], y=m[1, 3], z=m[2, 3]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        ),
    )


def test_static_transforms_chain_to_the_world():
    rng = np.random.default_rng(1)
    w_b, _ = _rot(rng)
    b_c, _ = _rot(rng)

    buf = rm.TfBuffer()
    # the camera is published as the parent of nothing and the child of base; base the child of world
    buf.add(
        T["tf2_msgs/msg/TFMessage"](transforms=[_stamped("base", "cam", b_c), _stamped("world", "base", w_b)])
    )
    np.testing.assert_allclose(buf.lookup("world", "cam"), w_b @ b_c, atol=1e-12)
    np.testing.assert_allclose(buf.lookup("cam", "world"), np.linalg.inv(w_b @ b_c), atol=1e-12)
    with pytest.raises(ValueError, match="no transform from frame 'world' to frame 'other'"):
        buf.lookup("world", "other")


def test_transform_files(tmp_path):
    import json

    rng = np.random.default_rng(2)
    m, q = _rot(rng)
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({"translation": m[:3, 3].tolist(), "quaternion_xyzw": (3 * q).tolist()}))
    b.write_text(json.dumps({"world_M_sensor": m.tolist()}))
    np.testing.assert_allclose(rm.read_transform_file(a), m, atol=1e-12)  # the quaternion is normalised
    np.testing.assert_allclose(rm.read_transform_file(b), m, atol=0)
    bad = m.copy()
    bad[0, 0] += 0.1
    b.write_text(json.dumps({"world_M_sensor": bad.tolist()}))
    with pytest.raises(ValueError, match="world_M_sensor is not a rigid transform"):
        rm.read_transform_file(b)
    b.write_text(json.dumps({"translation": [0, 0, 0]}))
    with pytest.raises(ValueError, match="expected keys translation . quaternion_xyzw, or world_M_sensor"):
        rm.read_transform_file(b)
    b.write_text("{")
    with pytest.raises(ValueError, match="is not readable JSON"):
        rm.read_transform_file(b)
    with pytest.raises(ValueError, match="transform file not found"):
        rm.read_transform_file(tmp_path / "missing.json")


# -- end to end --------------------------------------------------------------------------------------
DEPTH_TOPIC, INFO_TOPIC = "camera{i}/depth/image_rect", "camera{i}/depth/camera_info"
GRASPS_KEY = "0/graspsearch/grasps/geometry_msgs::msg::dds_::PoseArray_/" + TS.hash_rihs01(
    "geometry_msgs/msg/PoseArray"
)
MARKERS_KEY = "0/graspsearch/grasp_markers/visualization_msgs::msg::dds_::MarkerArray_/" + TS.hash_rihs01(
    "visualization_msgs/msg/MarkerArray"
)


def _ros_key(topic, msgtype):
    pkg, _, name = msgtype.split("/")
    return f"0/{topic}/{pkg}::msg::dds_::{name}_/{TS.hash_rihs01(msgtype)}"


def _bridge_session(endpoint: str) -> zenoh.Session:
    """A session for a bridge: timestamping on, which its transient-local publishers need."""
    conf = zenoh_config(endpoints=[endpoint])
    conf.insert_json5("timestamping/enabled", "true")
    return zenoh.open(conf)


class RosSide:
    """What a ROS 2 camera driver and rviz would do through rmw_zenoh, written out by hand."""

    def __init__(self, endpoint: str) -> None:
        conf = zenoh_config(endpoints=[endpoint])
        conf.insert_json5(
            "timestamping/enabled", "true"
        )  # as rmw_zenoh's config: its advanced publishers need it
        self.session = zenoh.open(conf)
        self._latched = []
        self.gid = bytes(range(100, 116))
        self.seq = 0
        self.got: dict[str, list] = {GRASPS_KEY: [], MARKERS_KEY: []}
        self.attachments: list[bytes] = []
        self._subs = [self.session.declare_subscriber(k, self._on) for k in self.got]

    def _on(self, sample):
        self.got[str(sample.key_expr)].append(sample.payload.to_bytes())
        self.attachments.append(sample.attachment.to_bytes() if sample.attachment is not None else b"")

    def put(self, topic, msgtype, msg):
        self.seq += 1
        att = struct.pack("<qqB", self.seq, time.time_ns(), 16) + self.gid
        # BLOCK: under load a put with DROP may lose images (a camera driver may; a test must not)
        self.session.put(
            _ros_key(topic, msgtype),
            bytes(TS.serialize_cdr(msg, msgtype)),
            attachment=att,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    def latch(self, topic, msgtype, msg):
        """Publish as a transient-local rmw_zenoh publisher does (/tf_static): cached for late joiners."""
        import zenoh.ext

        pub = zenoh.ext.declare_advanced_publisher(
            self.session, _ros_key(topic, msgtype), cache=zenoh.ext.CacheConfig(max_samples=1),
            publisher_detection=True,
        )  # fmt: skip
        self.seq += 1
        att = struct.pack("<qqB", self.seq, time.time_ns(), 16) + self.gid
        pub.put(bytes(TS.serialize_cdr(msg, msgtype)), attachment=att)
        self._latched.append(pub)

    def close(self):
        for p in self._latched:
            p.undeclare()
        for s in self._subs:
            s.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def cell(heap_views):
    svc = start_service(prefix=PREFIX)
    ros = RosSide(svc.endpoint)
    session = _bridge_session(svc.endpoint)
    views = heap_views[1][1]
    ros.latch("tf_static", "tf2_msgs/msg/TFMessage", _tf(views))  # before the bridge: it joins late
    params = BridgeParams(
        scene="ros-heap",
        cameras=tuple(
            CameraSpec("/" + DEPTH_TOPIC.format(i=i), "/" + INFO_TOPIC.format(i=i), f"cam{i}")
            for i in range(len(views))
        ),
        deadline_s=60.0,
        plan_period_s=30.0,
        pending_s=1.0,
    )
    # a hand unlike the service's: the markers must draw the one each reply names
    bridge = Bridge(session, params, Gripper(finger_length=0.1, palm_size=(0.07, 0.14, 0.05)), prefix=PREFIX)
    stop = threading.Event()
    thread = threading.Thread(target=bridge.run, args=(stop,), daemon=True)
    thread.start()
    yield svc, ros, bridge, views
    stop.set()
    thread.join(10)
    bridge.close()
    ros.close()
    session.close()
    svc.svc.stop()


def _tf(views):
    """/tf_static as a camera rig publishes it: world -> rig, rig -> cam{i}_optical."""
    rig = rm.matrix_from_tq([0.1, -0.2, 0.3], [0.0, 0.0, np.sin(0.35), np.cos(0.35)])
    edges = [("world", "rig", rig)] + [
        ("rig", f"cam{i}_optical", np.linalg.inv(rig) @ v.world_M_sensor) for i, v in enumerate(views)
    ]
    tfs = [_stamped(parent, child, m) for parent, child, m in edges]
    return T["tf2_msgs/msg/TFMessage"](transforms=tfs)


def _wait(pred, timeout_s=60.0, bridge=None):
    """Wait for ``pred``; give up at once when the bridge refuses something new."""
    end = time.monotonic() + timeout_s
    errors0 = len(bridge.errors) if bridge is not None else 0
    while time.monotonic() < end:
        if pred():
            return True
        if bridge is not None and len(bridge.errors) > errors0:
            return False
        time.sleep(0.02)
    return False


def _tap_views(ros, sensor: str) -> tuple[list[ViewMsg], object]:
    """The views the service receives for ``sensor`` (a name or ``*``) of scene ros-heap, as they come."""
    got: list[ViewMsg] = []
    sub = ros.session.declare_subscriber(
        f"{PREFIX}/scenes/ros-heap/views/{sensor}",
        lambda s: got.append(decode(s.payload.to_bytes(), expect=ViewMsg)),
    )
    return got, sub


def test_bridge_views_in_grasps_out(cell):
    svc, ros, bridge, views = cell
    got_views, tap = _tap_views(ros, "*")
    # the ROS graph sees the bridge's node, publishers and subscriptions
    tokens = [str(r.ok.key_expr) for r in ros.session.liveliness().get("@ros2_lv/0/**", timeout=5.0) if r.ok]
    zid = str(bridge.node.session.info.zid())
    assert any(t.startswith(f"@ros2_lv/0/{zid}/") and "/NN/%/%/graspsearch_bridge" in t for t in tokens)
    assert any(
        t.endswith(
            "/MP/%/%/graspsearch_bridge/%graspsearch%grasps/geometry_msgs::msg::dds_::PoseArray_/"
            + TS.hash_rihs01("geometry_msgs/msg/PoseArray")
            + "/1:1:1,1:,:,:,,"
        )
        for t in tokens
    )
    assert any(
        "/MS/%/%/graspsearch_bridge/%camera0%depth%image_rect/sensor_msgs::msg::dds_::Image_/" + IMAGE_HASH
        in t
        for t in tokens
    )
    stamp = (int(time.time()), 250_000_000)
    for i, v in enumerate(views):  # 16UC1 millimetres, as depth cameras publish
        mm = np.round(v.depth * 1000).astype(np.uint16)
        h, w = mm.shape
        ros.put(
            INFO_TOPIC.format(i=i),
            "sensor_msgs/msg/CameraInfo",
            _info(w, h, v.fx, v.fy, v.cx, v.cy, stamp=stamp, frame=f"cam{i}_optical"),
        )
        ros.put(
            DEPTH_TOPIC.format(i=i),
            "sensor_msgs/msg/Image",
            _image(mm, "16UC1", stamp=(stamp[0], stamp[1] + 1000), frame=f"cam{i}_optical"),
        )
    assert _wait(lambda: ros.got[GRASPS_KEY] and ros.got[MARKERS_KEY], bridge=bridge), (
        f"nothing published: {list(bridge.errors)}"
    )
    tap.undeclare()
    assert not bridge.errors

    # the views: millimetres became metres, the pose is the chain of /tf_static, intrinsics from camera_info
    assert sorted(m.sensor_id for m in got_views) == ["cam0", "cam1", "cam2"]
    for m in got_views:
        v = views[int(m.sensor_id[3:])]
        mm = np.round(v.depth * 1000).astype(np.uint16)
        r, c = np.unravel_index(np.argmax(mm), mm.shape)
        assert m.depth[r, c] == pytest.approx(mm[r, c] / 1000.0, abs=1e-7) and mm[r, c] > 100
        np.testing.assert_allclose(m.depth, mm / 1000.0, atol=1e-6)
        np.testing.assert_allclose(m.world_M_sensor, v.world_M_sensor, atol=1e-9)
        assert (m.fx, m.fy, m.cx, m.cy) == (v.fx, v.fy, v.cx, v.cy)
        assert m.stamp == pytest.approx(stamp[0] + stamp[1] * 1e-9 + 1e-6, abs=1e-6)

    # the grasps: the same as the service's own answer on that revision
    pub = bridge.published[-1]
    with GraspClient(endpoints=[svc.endpoint], prefix=PREFIX) as c:
        mine = c.plan("ros-heap", k=3, deadline_s=60)
    assert mine.revision == pub.reply.revision and len(mine.grasps) >= 1
    poses = TS.deserialize_cdr(ros.got[GRASPS_KEY][-1], "geometry_msgs/msg/PoseArray")
    assert poses.header.frame_id == pub.frame_id == getattr(mine, "frame_id", "world")
    assert rm.stamp_seconds(poses.header.stamp) == pytest.approx(pub.stamp, abs=1e-9)
    if hasattr(mine, "stamp"):
        assert pub.stamp == pub.reply.stamp
    assert len(poses.poses) == len(mine.grasps)
    for p, g in zip(poses.poses, mine.grasps, strict=True):
        m = rm.matrix_from_tq(
            [p.position.x, p.position.y, p.position.z],
            [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w],
        )
        np.testing.assert_allclose(m, g.pose, atol=1e-12)
    markers = TS.deserialize_cdr(ros.got[MARKERS_KEY][-1], "visualization_msgs/msg/MarkerArray").markers
    assert markers[0].action == 3 and [mk.id for mk in markers[1:]] == list(range(len(mine.grasps)))
    from service.convert import gripper_from_msg

    assert mine.gripper is not None  # the hand the service planned for: the markers draw it
    grip = gripper_from_msg(mine.gripper)
    for mk, g in zip(markers[1:], mine.grasps, strict=True):
        assert mk.type == 5 and mk.header.frame_id == pub.frame_id and len(mk.points) == 72
        pts = np.array([[q.x, q.y, q.z] for q in mk.points]).reshape(-1, 2, 3)  # LINE_LIST: point pairs
        corners = grip.box_corners(g.pose, g.width)  # (3 boxes, 8 corners, 3)
        # every edge of each box once: corners whose indices differ in one bit (one of x, y, z flipped)
        edges = {
            tuple(np.round(np.concatenate(sorted([corners[b, i], corners[b, j]], key=tuple)), 9))
            for b in range(3) for i in range(8) for j in range(i + 1, 8) if (i ^ j) in (1, 2, 4)
        }  # fmt: skip
        drawn = {tuple(np.round(np.concatenate(sorted(list(p), key=tuple)), 9)) for p in pts}
        assert drawn == edges and len(edges) == 36
        red_best = mk.color.r > 0.8 and mk.color.b < 0.2 if mk.id == 0 else mk.color.b > mk.color.r
        assert red_best and mk.color.a == 1.0 and mk.scale.x > 0
    # every sample carries rmw_zenoh's attachment, numbered from 1 per publisher
    seqs = [parse_attachment(a)[0] for a in ros.attachments]
    assert len(seqs) >= 2 and all(s >= 1 for s in seqs)
    # transient local, as a latched topic: a subscriber that joins now (rviz started later) gets the last
    # MarkerArray from the publisher's cache, as rmw_zenoh's transient-local subscriptions ask for it
    import zenoh.ext

    late: list[bytes] = []
    sub = zenoh.ext.declare_advanced_subscriber(
        ros.session, MARKERS_KEY, lambda s: late.append(s.payload.to_bytes()),
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
    )  # fmt: skip
    assert _wait(lambda: late, 10.0)
    sub.undeclare()
    assert late[-1] == ros.got[MARKERS_KEY][-1]


def test_bridge_refuses_what_it_cannot_use_and_keeps_running(cell):
    svc, ros, bridge, views = cell
    before = bridge.views_published
    h, w = 6, 8
    cases = (
        ("rgb8", _info(w, h, frame="cam0_optical"),
         "/camera0/depth/image_rect: image.encoding 'rgb8' is not a depth encoding: the bridge takes 16UC1"),
        ("16UC1", _info(w, h, d=(0.2, 0, 0, 0, 0), frame="cam0_optical"),
         "/camera0/depth/image_rect: the image is not rectified: camera_info.d has non-zero plumb_bob"),
        ("32FC1", _info(w, h, d=(0.1, 0, 0, 0), model="equidistant", frame="cam0_optical"),
         "camera_info.distortion_model 'equidistant' with non-zero coefficients cannot be handled"),
    )  # fmt: skip
    for n, (enc, info, said) in enumerate(cases):  # one at a time: a newer image would supersede an older
        info.header.stamp = T["builtin_interfaces/msg/Time"](sec=10 + n, nanosec=0)  # seconds apart
        ros.put(INFO_TOPIC.format(i=0), "sensor_msgs/msg/CameraInfo", info)
        img = _image(np.full((h, w), 700, np.uint16), enc, stamp=(10 + n, 0), frame="cam0_optical")
        ros.put(DEPTH_TOPIC.format(i=0), "sensor_msgs/msg/Image", img)
        assert _wait(lambda said=said: any(said in e for e in bridge.errors), 20.0), list(bridge.errors)
    # an image whose camera_info never comes is refused once it has waited pending_s
    img = _image(np.full((h, w), 700, np.uint16), "16UC1", stamp=(20, 0), frame="cam0_optical")
    ros.put(DEPTH_TOPIC.format(i=0), "sensor_msgs/msg/Image", img)
    said = (
        "/camera0/depth/image_rect: no camera_info on /camera0/depth/camera_info within 5.0 ms of the image "
        "stamp 20."
    )
    assert _wait(lambda: any(said in e for e in bridge.errors), 20.0), list(bridge.errors)
    assert bridge.views_published == before


def test_a_burst_of_images_becomes_the_newest_view(cell):
    _, ros, bridge, views = cell
    got, tap = _tap_views(ros, "cam0")
    v = views[0]
    h, w = v.depth.shape
    base = int(time.time())
    for n in range(6):  # a camera streaming faster than the bridge's view interval
        stamp = (base, 100_000_000 * (n + 1))
        ros.put(INFO_TOPIC.format(i=0), "sensor_msgs/msg/CameraInfo",
                _info(w, h, v.fx, v.fy, v.cx, v.cy, stamp=stamp, frame="cam0_optical"))  # fmt: skip
        depth = np.full((h, w), 600 + n, np.uint16)
        ros.put(DEPTH_TOPIC.format(i=0), "sensor_msgs/msg/Image",
                _image(depth, "16UC1", stamp=stamp, frame="cam0_optical"))  # fmt: skip
    assert _wait(lambda: got and got[-1].depth[0, 0] == np.float32(0.605), 10.0, bridge=bridge), [
        float(m.depth[0, 0]) for m in got
    ]
    time.sleep(2 * bridge.params.view_interval_s)
    tap.undeclare()
    assert 1 <= len(got) <= 2 and got[-1].depth[0, 0] == np.float32(0.605)  # the newest, nothing after it
    assert np.all(np.diff([m.stamp for m in got]) > 0)


def test_a_static_transform_from_the_command_line_places_a_restamped_camera(cell):
    svc, ros, _, views = cell
    v = views[1]
    world_M_sensor = rm.matrix_from_tq(v.world_M_sensor[:3, 3], rm.quaternion_xyzw(v.world_M_sensor))
    session = _bridge_session(svc.endpoint)
    params = BridgeParams(
        scene="ros-static", cameras=(CameraSpec("/static/depth", "/static/info", "fixed"),),
        world_M_sensor=tuple(map(tuple, world_M_sensor.tolist())), node="static_bridge", restamp=True,
    )  # fmt: skip
    bridge = Bridge(session, params, Gripper(), prefix=PREFIX)
    got: list[ViewMsg] = []
    tap = ros.session.declare_subscriber(
        f"{PREFIX}/scenes/ros-static/views/fixed",
        lambda s: got.append(decode(s.payload.to_bytes(), expect=ViewMsg)),
    )
    try:
        assert bridge.tf_sub is None  # no /tf_static subscription when the pose is given
        tokens = []
        assert _wait(lambda: tokens.extend(
            str(r.ok.key_expr) for r in ros.session.liveliness().get("@ros2_lv/0/**", timeout=2.0) if r.ok
        ) or any("/MP/%/%/static_bridge/%graspsearch%grasp_markers/" in t for t in tokens), 30.0)  # fmt: skip
        metres = np.where(v.depth > 0, v.depth, np.nan).astype(np.float32)  # 32FC1, NaN = no return
        h, w = metres.shape
        stamp = (100, 0)  # a camera on simulated time: restamped on reception, or the service refuses it
        ros.put("static/info", "sensor_msgs/msg/CameraInfo",
                _info(w, h, v.fx, v.fy, v.cx, v.cy, stamp=stamp, frame="anything"))  # fmt: skip
        ros.put(
            "static/depth", "sensor_msgs/msg/Image", _image(metres, "32FC1", stamp=stamp, frame="anything")
        )
        end = time.monotonic() + 30
        while not bridge.views_published and time.monotonic() < end:
            bridge.step()
        assert _wait(lambda: got, 10.0), list(bridge.errors)
        np.testing.assert_allclose(got[0].world_M_sensor, world_M_sensor, atol=1e-12)
        assert abs(got[0].stamp - time.time()) < 30.0
        assert not bridge.errors and len(bridge.published) == 1  # the service held the view and planned on it
        np.testing.assert_array_equal(got[0].depth, np.nan_to_num(metres, nan=0.0))
    finally:
        tap.undeclare()
        bridge.close()
        session.close()


def test_views_no_service_holds_are_logged_once_and_again_when_one_subscribes(cell, caplog):
    """A bridge under a prefix no service serves: its views go out unheard. It says so once (not at every
    image), names the key, and says so again when a subscriber (a service instance) appears."""
    svc, ros, _, views = cell
    v = views[0]
    world_M_sensor = rm.matrix_from_tq(v.world_M_sensor[:3, 3], rm.quaternion_xyzw(v.world_M_sensor))
    session = _bridge_session(svc.endpoint)
    params = BridgeParams(
        scene="ros-unheard", world_M_sensor=tuple(map(tuple, world_M_sensor.tolist())), restamp=True,
        cameras=(CameraSpec("/unheard/depth", "/unheard/info", "lone"), CameraSpec("/q/d", "/q/i", "quiet")),
        node="unheard_bridge", view_interval_s=0.0, plan_period_s=600.0,  # a silent camera: no plan asked
    )  # fmt: skip
    bridge = Bridge(session, params, Gripper(), prefix="test/nobody")
    metres = np.where(v.depth > 0, v.depth, np.nan).astype(np.float32)
    h, w = metres.shape
    sub = None

    def send(n: int) -> None:
        start = bridge.views_published
        for i in range(n):
            stamp = (200 + i, 0)
            ros.put("unheard/info", "sensor_msgs/msg/CameraInfo",
                    _info(w, h, v.fx, v.fy, v.cx, v.cy, stamp=stamp, frame="anything"))  # fmt: skip
            ros.put(
                "unheard/depth", "sensor_msgs/msg/Image", _image(metres, "32FC1", stamp=stamp, frame="x")
            )
            end = time.monotonic() + 30
            while bridge.views_published < start + i + 1 and time.monotonic() < end:
                bridge.step()
        assert bridge.views_published == start + n, list(bridge.errors)

    try:
        with caplog.at_level("INFO", logger="graspsearch.bridge"):
            send(3)
            warned = [r for r in caplog.records if "no service instance subscribed" in r.getMessage()]
            assert len(warned) == 1 and warned[0].levelname == "WARNING"
            assert "test/nobody/scenes/ros-unheard/views/lone" in warned[0].getMessage()
            assert bridge.unheard == {"lone"} and bridge.views.unmatched == {"lone"}
            got: list = []
            sub = ros.session.declare_subscriber("test/nobody/scenes/ros-unheard/views/*", got.append)
            assert bridge.views.wait_matched("lone", 10.0)
            send(1)
            again = [r for r in caplog.records if "reach a service instance again" in r.getMessage()]
            assert len(again) == 1 and bridge.unheard == set() and _wait(lambda: got, 10.0)
            assert not bridge.errors
    finally:
        if sub is not None:
            sub.undeclare()
        bridge.close()
        session.close()


def test_bridge_command_refuses_bad_flags_and_a_missing_router(capsys):
    from graspsearch.bench.cell import free_port
    from graspsearch.cli import main

    base = ["bridge", "--scene", "s", "--camera", "/cam/depth", "/cam/info"]
    assert main([*base[:4], "/cam/depth", "/cam//info"]) == 2
    assert "--camera INFO '/cam//info' is not a valid ROS name" in capsys.readouterr().err
    assert main([*base, "--world-M-sensor", "0", "0", "0", "0", "0", "0", "0"]) == 2
    assert "quaternion must be 4 finite numbers" in capsys.readouterr().err
    assert main([*base, "--sensor", "a b"]) == 2
    assert "sensor must match" in capsys.readouterr().err
    assert main([*base, "--connect", f"tcp/127.0.0.1:{free_port()}"]) == 3
    assert "cannot open a zenoh session" in capsys.readouterr().err


def test_bridge_command_once_publishes_and_exits(cell, capsys, caplog):
    from graspsearch.cli import main

    svc, ros, _, views = cell
    argv = ["bridge", "--scene", "ros-cli", "--connect", svc.endpoint, "--prefix", PREFIX, "--once",
            "--duration", "60", "--plan-period", "30", "--node-name", "cli_bridge",
            "--grasps-topic", "/cli/grasps"]  # fmt: skip
    for i in range(len(views)):
        argv += ["--camera", "/" + DEPTH_TOPIC.format(i=i), "/" + INFO_TOPIC.format(i=i), "--sensor", f"c{i}"]
    rc = []
    thread = threading.Thread(target=lambda: rc.append(main(argv)))
    thread.start()
    cli_key = _ros_key("cli/grasps", "geometry_msgs/msg/PoseArray")
    got = []
    sub = ros.session.declare_subscriber(cli_key, lambda s: got.append(s.payload.to_bytes()))
    tokens = []  # the markers' publisher is declared last, after every subscription: then the bridge listens
    assert _wait(lambda: tokens.extend(
        str(r.ok.key_expr) for r in ros.session.liveliness().get("@ros2_lv/0/**", timeout=2.0) if r.ok
    ) or any("/MP/%/%/cli_bridge/%graspsearch%grasp_markers/" in t for t in tokens), 30.0)  # fmt: skip
    stamp = (int(time.time()), 500_000_000)
    for i, v in enumerate(views):
        mm = np.round(v.depth * 1000).astype(np.uint16)
        h, w = mm.shape
        ros.put(INFO_TOPIC.format(i=i), "sensor_msgs/msg/CameraInfo",
                _info(w, h, v.fx, v.fy, v.cx, v.cy, stamp=stamp, frame=f"cam{i}_optical"))  # fmt: skip
        ros.put(DEPTH_TOPIC.format(i=i), "sensor_msgs/msg/Image",
                _image(mm, "16UC1", stamp=stamp, frame=f"cam{i}_optical"))  # fmt: skip
    thread.join(90)
    sub.undeclare()
    assert not thread.is_alive() and rc == [0], (capsys.readouterr(), caplog.text)
    out = capsys.readouterr().out
    poses = TS.deserialize_cdr(got[-1], "geometry_msgs/msg/PoseArray")
    assert f"published {len(poses.poses)} grasp(s) in frame 'world'" in out and len(poses.poses) >= 1
