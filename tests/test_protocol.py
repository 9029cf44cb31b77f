"""The wire protocol: exact round trips, and a decoder that refuses every malformed message by name."""

from __future__ import annotations

import json
from dataclasses import replace

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from client import keys
from client.errors import ERROR_CODES, ProtocolError
from client.protocol import (
    MAX_K,
    PROTOCOL_VERSION,
    ErrorReply,
    GraspMsg,
    ObjectMsg,
    PlanReply,
    PlanRequest,
    SceneMeshMsg,
    SearchStatsMsg,
    SensorStatus,
    StatusReply,
    StatusRequest,
    ViewMsg,
    as_json,
    decode,
    encode,
)


def view(h=6, w=8, seq=3) -> ViewMsg:
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 1.0, (h, w)).astype(np.float32)
    depth[0, 0] = 0
    pose = np.eye(4)
    pose[:3, 3] = (0.1, -0.2, 0.9)
    return ViewMsg("cam-1", depth, 525.0, 526.0, 319.5, 239.5, pose, seq=seq, stamp=1.5e9, noise_k=0.002)


def grasp() -> GraspMsg:
    pose = np.eye(4)
    pose[:3, 3] = (0.0, 0.1, 0.05)
    return GraspMsg(
        object_id=2,
        vertices=np.array([4, 9]),
        contacts=np.array([[0.0, 0.08, 0.05], [0.0, 0.12, 0.05]]),
        normals=np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0]]),
        quality=0.91,
        features={"opposite": 0.99, "height": 0.5},
        primary={"opposite": 0.01, "height": 0.02},
        pose=pose,
        pregrasp=pose,
        width=0.05,
        joints=np.arange(6.0) / 10,
        pregrasp_joints=np.arange(6.0) / 20,
    )


def plan_reply() -> PlanReply:
    obj = ObjectMsg(2, 0, 500, np.ones(3), np.ones(3), np.zeros(3), np.ones(3) * 2, 0.1, (1,), ())
    return PlanReply(
        scene="heap-1",
        status="ok",
        grasps=(grasp(),),
        objects=(obj,),
        target=2,
        rejected={"collision": 3, "unreachable": 1},
        search=SearchStatsMsg(n_iter=100, n_pairs=900, pairs_fraction=0.01, q_best=0.91, ms=12.0),
        timings_ms={"merge": 10.0, "total": 50.0},
        revision=3,
        views=(("a", 1), ("b", 2)),
        instance="svc-1",
        request_id="r1",
        service_ms=55.0,
    )


def scene_mesh() -> SceneMeshMsg:
    """A square on the base plane (label 0) and a triangle above it (object 2, one vertex unassigned)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]], np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6]], np.int32)
    return SceneMeshMsg(vertices=v * 0.1, faces=f, labels=np.array([0, 0, 0, 0, 2, 2, -1], np.int32))


def same(a, b) -> bool:
    """Structural equality of two messages (arrays compared exactly)."""
    ja, jb = as_json(a), as_json(b)
    return ja == jb


def raw(msg) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def pack(d: dict) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def refused(data, code: str, field: str | None = None, **kw) -> ProtocolError:
    with pytest.raises(ProtocolError) as ei:
        decode(data, **kw)
    assert ei.value.code == code, (ei.value.code, str(ei.value))
    assert ei.value.code in ERROR_CODES
    if field is not None:
        assert ei.value.field == field, (ei.value.field, str(ei.value))
        assert field in str(ei.value)
    return ei.value


# -- round trips ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "msg",
    [
        view(),
        PlanRequest("heap-1"),
        PlanRequest("heap-1", k=5, target=2, deadline_s=0.5, request_id="x", gripper={"max_opening": 0.07}),
        PlanRequest("heap-1", target=np.array([0.1, 0.2, 0.3]), constraints={"n_fan": 8.0}, seed=7),
        PlanRequest("heap-1", with_scene=True),
        plan_reply(),
        replace(plan_reply(), scene_mesh=scene_mesh()),
        PlanReply(scene="s", status="not_graspable", rejected={"collision": 4}, reason="all refused"),
        StatusRequest("s"),
        StatusReply("s", 4, (SensorStatus("a", 3, 1.0, 0.5, (480, 640)),), True, "i"),
        ErrorReply("unknown_scene", "scene 'x' is unknown", "scene", "x", "", "r", "i"),
    ],
    ids=lambda m: type(m).__name__,
)
def test_every_message_round_trips_exactly(msg):
    back = decode(encode(msg))
    assert type(back) is type(msg)
    assert same(back, msg)


def test_view_arrays_keep_dtype_shape_and_bits():
    v = view(480, 640)
    back = decode(encode(v))
    assert back.depth.dtype == np.float32 and back.depth.shape == (480, 640)
    assert np.array_equal(back.depth, v.depth)
    assert back.world_M_sensor.dtype == np.float64 and np.array_equal(back.world_M_sensor, v.world_M_sensor)


def test_scene_mesh_keeps_dtype_shape_and_bits():
    m = scene_mesh()
    back = decode(encode(replace(plan_reply(), scene_mesh=m))).scene_mesh
    for name, dtype in (("vertices", np.float32), ("faces", np.int32), ("labels", np.int32)):
        a, b = getattr(back, name), getattr(m, name)
        assert a.dtype == dtype and a.shape == b.shape and np.array_equal(a, b), name
    # the library's float64 vertices and int64 faces travel as float32 and int32
    wide = SceneMeshMsg(m.vertices.astype(np.float64), m.faces.astype(np.int64), m.labels.astype(np.int64))
    back = decode(encode(replace(plan_reply(), scene_mesh=wide))).scene_mesh
    assert back.vertices.dtype == np.float32 and back.faces.dtype == np.int32
    assert np.array_equal(back.faces, m.faces) and np.array_equal(back.labels, m.labels)


# -- versions and envelope ------------------------------------------------------------------------------
def test_newer_minor_version_and_unknown_fields_are_accepted():
    d = raw(view())
    d["v"] = [1, 7]
    d["colour"] = {"dtype": "<f4", "shape": [1], "data": b"\0\0\0\0"}
    back = decode(pack(d))
    assert same(back, view())
    # in nested messages too: a grasp, an object and the search statistics of a newer peer
    d = raw(plan_reply())
    d["v"] = [1, 9]
    for nested in (d["grasps"][0], d["objects"][0], d["search"]):
        nested["colour"] = [1, 2, 3]
    assert same(decode(pack(d)), plan_reply())


def test_a_version_1_0_request_and_reply_without_the_scene_fields_still_decode():
    req = raw(PlanRequest("heap-1", k=2))
    rep = raw(plan_reply())
    for d, new in ((req, "with_scene"), (rep, "scene_mesh")):
        assert new in d  # written by this side (1.1) ...
        del d[new]  # ... and absent from what a 1.0 peer writes
        d["v"] = [1, 0]
    back = decode(pack(req))
    assert back.with_scene is False and back.k == 2
    back = decode(pack(rep))
    assert back.scene_mesh is None and same(back, plan_reply())
    # the fields were appended: a 1.1 message holds every 1.0 field under its old name
    assert set(raw(plan_reply())) - set(rep) == {"scene_mesh"}


def test_view_session_round_trips_and_a_1_1_view_without_it_reads_as_no_session():
    v = replace(view(), session="0123456789abcdef")
    assert decode(encode(v)).session == "0123456789abcdef"
    d = raw(v)
    del d["session"]
    d["v"] = [1, 1]
    assert decode(pack(d)).session == ""
    d["session"] = 7
    refused(pack(d), "invalid_field", "view.session")


def test_unknown_major_version_is_refused():
    d = raw(view())
    d["v"] = [2, 0]
    err = refused(pack(d), "unsupported_version", "v")
    assert "2" in str(err)


@pytest.mark.parametrize(
    "data, code, field",
    [
        (b"", "bad_message", ""),
        (b"\xc1\xff\x00", "bad_message", ""),
        (pack([1, 2, 3]), "bad_message", ""),
        (pack({"t": "view"}), "bad_message", "v"),
        (pack({"v": "1.0", "t": "view"}), "bad_message", "v"),
        (pack({"v": [1, 0], "t": "teapot"}), "bad_message", "t"),
        (pack({"v": [1, 0]}), "bad_message", "t"),
        (pack({"v": [1, 0], "t": "view"}), "invalid_field", "view.sensor_id"),  # the first field
    ],
)
def test_bad_envelopes_are_refused(data, code, field):
    refused(data, code, field)


def test_payload_must_be_bytes_and_bounded():
    refused("text", "bad_message")
    refused(encode(view(64, 64)), "too_large", max_bytes=1000)


def test_expected_type_is_enforced():
    refused(encode(view()), "wrong_type", "t", expect=PlanRequest)
    assert isinstance(decode(encode(view()), expect=(ViewMsg, PlanRequest)), ViewMsg)


# -- field validation ------------------------------------------------------------------------------------
def mutate_view(**changes) -> bytes:
    d = raw(view())
    for k, v in changes.items():
        if v is KeyError:
            del d[k]
        else:
            d[k] = v
    return pack(d)


def arr(a: np.ndarray, dtype: str | None = None, shape=None) -> dict:
    dt = dtype or a.dtype.str
    return {"dtype": dt, "shape": list(a.shape if shape is None else shape), "data": a.tobytes()}


@pytest.mark.parametrize(
    "changes, code, field",
    [
        ({"depth": arr(np.ones((6, 8)))}, "invalid_field", "view.depth.dtype"),  # float64
        ({"depth": arr(np.ones(48, np.float32))}, "invalid_field", "view.depth.shape"),  # 1-D
        ({"depth": arr(np.ones((1, 8), np.float32))}, "invalid_field", "view.depth"),  # too small
        ({"depth": arr(np.ones((6, 8), np.float32), shape=[6, 9])}, "invalid_field", "view.depth.data"),
        (
            {"depth": arr(np.ones((6, 8), np.float32), shape=[100000, 100000])},
            "too_large",
            "view.depth.shape",
        ),
        ({"depth": arr(np.ones((6, 8), np.float32), shape=[-6, -8])}, "invalid_field", "view.depth.shape"),
        ({"depth": arr(np.full((6, 8), np.nan, np.float32))}, "invalid_field", "view.depth"),
        ({"depth": arr(np.full((6, 8), -1.0, np.float32))}, "invalid_field", "view.depth"),
        ({"depth": arr(np.zeros((6, 8), np.float32))}, "invalid_field", "view.depth"),
        ({"depth": "pixels"}, "bad_message", "view.depth"),
        ({"world_M_sensor": arr(np.full((4, 4), np.nan))}, "invalid_field", "view.world_M_sensor"),
        ({"world_M_sensor": arr(np.eye(3))}, "invalid_field", "view.world_M_sensor.shape"),
        ({"world_M_sensor": arr(np.eye(4) * 2)}, "invalid_field", "view.world_M_sensor"),
        ({"world_M_sensor": arr(np.diag([1.0, 1.0, -1.0, 1.0]))}, "invalid_field", "view.world_M_sensor"),
        ({"fx": 0.0}, "invalid_field", "view.fx"),
        ({"fy": float("inf")}, "invalid_field", "view.fy"),
        ({"cx": "a"}, "invalid_field", "view.cx"),
        ({"cy": KeyError}, "invalid_field", "view.cy"),
        ({"seq": -1}, "invalid_field", "view.seq"),
        ({"seq": 1.5}, "invalid_field", "view.seq"),
        ({"sensor_id": "a/b"}, "invalid_field", "view.sensor_id"),
        ({"sensor_id": 7}, "invalid_field", "view.sensor_id"),
        ({"stamp": float("nan")}, "invalid_field", "view.stamp"),
        ({"noise_sigma0": 0.0, "noise_k": 0.0}, "invalid_field", "view.noise_sigma0"),
        ({"noise_k": -0.1}, "invalid_field", "view.noise_k"),
    ],
)
def test_bad_view_fields_are_refused_by_name(changes, code, field):
    refused(mutate_view(**changes), code, field)


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"k": 10**9}, "plan_request.k"),
        ({"k": 0}, "plan_request.k"),
        ({"k": True}, "plan_request.k"),
        ({"deadline_s": -1.0}, "plan_request.deadline_s"),
        ({"deadline_s": 0.0}, "plan_request.deadline_s"),
        ({"deadline_s": 1e9}, "plan_request.deadline_s"),
        ({"scene": "../etc"}, "plan_request.scene"),
        ({"target": -1}, "plan_request.target"),
        ({"target": "top"}, "plan_request.target"),
        ({"target": arr(np.array([1.0, np.nan, 0.0]))}, "plan_request.target"),
        ({"target": arr(np.zeros(4))}, "plan_request.target.shape"),
        ({"gripper": {"max_opening": "wide"}}, "plan_request.gripper.max_opening"),
        ({"constraints": [1, 2]}, "plan_request.constraints"),
        ({"seed": -3}, "plan_request.seed"),
    ],
)
def test_absurd_plan_requests_are_refused_by_name(changes, field):
    d = raw(PlanRequest("heap-1"))
    d.update(changes)
    err = refused(pack(d), _code_for(changes), field)
    assert field in str(err)


def _code_for(changes) -> str:
    v = next(iter(changes.values()))
    return "bad_message" if isinstance(v, list) else "invalid_field"


def test_k_bound_is_the_documented_one():
    assert decode(encode(PlanRequest("s", k=MAX_K))).k == MAX_K
    d = raw(PlanRequest("s"))
    d["k"] = MAX_K + 1
    refused(pack(d), "invalid_field", "plan_request.k")


def test_plan_reply_validates_nested_grasps():
    d = raw(plan_reply())
    d["grasps"][0]["pose"] = arr(np.full((4, 4), np.inf))
    refused(pack(d), "invalid_field", "plan_reply.grasps[0].pose")
    d = raw(plan_reply())
    d["grasps"][0]["quality"] = 1.5
    refused(pack(d), "invalid_field", "plan_reply.grasps[0].quality")
    d = raw(plan_reply())
    d["status"] = "maybe"
    refused(pack(d), "invalid_field", "plan_reply.status")


def mutate_scene(**changes) -> bytes:
    d = raw(replace(plan_reply(), scene_mesh=scene_mesh()))
    for k, v in changes.items():
        if v is KeyError:
            del d["scene_mesh"][k]
        else:
            d["scene_mesh"][k] = v
    return pack(d)


M = scene_mesh()
F = "plan_reply.scene_mesh"


@pytest.mark.parametrize(
    "changes, code, field",
    [
        ({"vertices": arr(M.vertices.astype(np.float64))}, "invalid_field", f"{F}.vertices.dtype"),
        ({"vertices": arr(M.vertices[:, :2].copy())}, "invalid_field", f"{F}.vertices.shape"),
        ({"vertices": arr(np.full((7, 3), np.nan, np.float32))}, "invalid_field", f"{F}.vertices"),
        ({"vertices": arr(np.full((7, 3), np.inf, np.float32))}, "invalid_field", f"{F}.vertices"),
        ({"vertices": arr(M.vertices, shape=[8, 3])}, "invalid_field", f"{F}.vertices.data"),
        ({"vertices": arr(M.vertices, shape=[10**7, 3])}, "too_large", f"{F}.vertices.shape"),
        ({"vertices": KeyError}, "invalid_field", f"{F}.vertices"),
        ({"faces": arr(M.faces.astype(np.int64))}, "invalid_field", f"{F}.faces.dtype"),
        ({"faces": arr(M.faces.astype(np.float32))}, "invalid_field", f"{F}.faces.dtype"),
        ({"faces": arr(M.faces.reshape(-1).copy())}, "invalid_field", f"{F}.faces.shape"),
        ({"faces": arr(M.faces + 5)}, "invalid_field", f"{F}.faces"),  # index 7..11 of 7 vertices
        ({"faces": arr(M.faces - 1)}, "invalid_field", f"{F}.faces"),  # index -1
        ({"labels": arr(M.labels[:-1].copy())}, "invalid_field", f"{F}.labels.shape"),  # one short
        ({"labels": arr(np.full(7, -2, np.int32))}, "invalid_field", f"{F}.labels"),
        ({"labels": arr(M.labels.astype(np.float32))}, "invalid_field", f"{F}.labels.dtype"),
    ],
)
def test_bad_scene_mesh_arrays_are_refused_by_name(changes, code, field):
    refused(mutate_scene(**changes), code, field)


def test_scene_mesh_must_be_a_map_and_with_scene_a_boolean():
    d = raw(plan_reply())
    d["scene_mesh"] = [1, 2]
    refused(pack(d), "bad_message", F)
    d = raw(PlanRequest("s"))
    d["with_scene"] = "yes"
    refused(pack(d), "invalid_field", "plan_request.with_scene")


def test_unknown_error_code_from_a_newer_peer_reads_as_internal():
    d = raw(ErrorReply("internal", "x"))
    d["code"] = "solar_flare"
    assert decode(pack(d)).code == "internal"


# -- fuzz -----------------------------------------------------------------------------------------------
VALID = [
    encode(view()),
    encode(PlanRequest("s", target=np.zeros(3))),
    encode(plan_reply()),
    encode(replace(plan_reply(), scene_mesh=scene_mesh())),
    encode(StatusRequest("s")),
]


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=2048))
def test_random_bytes_never_escape_as_another_exception(data):
    try:
        decode(data)
    except ProtocolError as e:
        assert e.code in ERROR_CODES and str(e)


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(range(len(VALID))),
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=8),
)
def test_mutated_messages_decode_or_are_refused_with_a_code(i, flips):
    data = bytearray(VALID[i])
    for pos, val in flips:
        data[pos % len(data)] = val
    try:
        msg = decode(bytes(data))
    except ProtocolError as e:
        assert e.code in ERROR_CODES and str(e)
    else:  # whatever survives is a fully valid message: it re-encodes and decodes to itself
        assert same(decode(encode(msg)), msg)


def test_key_expressions_follow_the_contract():
    p = keys.DEFAULT_PREFIX
    assert keys.view_key(p, "heap-1", "cam.0") == "graspsearch/cell/scenes/heap-1/views/cam.0"
    assert keys.plan_key(p, "svc_a", "heap-1") == "graspsearch/cell/svc/svc_a/plan/heap-1"
    assert keys.status_key(p, "svc_a", "heap-1") == "graspsearch/cell/svc/svc_a/status/heap-1"
    assert keys.alive_key(p, "svc_a") == "graspsearch/cell/alive/svc_a"
    assert keys.errors_key(p, "svc_a") == "graspsearch/cell/errors/svc_a"
    assert keys.views_all(p) == "graspsearch/cell/scenes/*/views/*"
    assert keys.parse_view_key(p, keys.view_key(p, "a", "b")) == ("a", "b")
    assert keys.parse_scene_key(p, keys.status_key(p, "i", "s")) == ("i", "status", "s")
    assert keys.parse_alive_key(p, keys.alive_key(p, "i")) == "i"
    assert keys.parse_view_key(p, "graspsearch/cell/scenes/a/views/b/c") is None
    assert keys.parse_view_key(p, "other/cell/scenes/a/views/b") is None
    for bad in ("", "a/b", "a*", "a b", "x" * 129, None):
        with pytest.raises(ValueError, match="scene"):
            keys.view_key(p, bad, "s")
    with pytest.raises(ValueError, match="prefix"):
        keys.view_key("a//b", "s", "t")


# -- 1.2: grasps in ROS terms, JSON, the declarations ----------------------------------------------------
def test_quaternions_of_random_rotations_round_trip_to_the_matrix():
    from client.rotations import matrix_from_quaternion, quaternion_xyzw

    rng = np.random.default_rng(5)
    q = rng.normal(size=(2000, 4))
    rot = matrix_from_quaternion(q)
    np.testing.assert_allclose(
        rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12
    )
    back = quaternion_xyzw(rot)
    assert (back[:, 3] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(matrix_from_quaternion(back), rot, rtol=0, atol=1e-12)
    # the same rotation as the quaternion drawn, up to its sign
    np.testing.assert_allclose(np.abs((back * q).sum(1)), np.linalg.norm(q, axis=1), rtol=1e-12)
    # half-turns (w = 0) and the identity
    for axis in np.eye(3):
        half = 2 * np.outer(axis, axis) - np.eye(3)
        np.testing.assert_allclose(quaternion_xyzw(half), [*axis, 0.0], atol=1e-15)
    assert quaternion_xyzw(np.eye(3)).tolist() == [0.0, 0.0, 0.0, 1.0]


def test_a_grasp_carries_its_pose_as_position_and_quaternion():
    from client.rotations import matrix_from_quaternion

    rng = np.random.default_rng(6)
    pose = np.eye(4)
    pose[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0] * [1, 1, -1]
    pose[:3, :3] *= np.sign(np.linalg.det(pose[:3, :3]))
    pose[:3, 3] = (0.1, -0.05, 0.2)
    g = replace(grasp(), pose=pose, position=None, quaternion_xyzw=None)
    back = decode(encode(replace(plan_reply(), grasps=(g,)))).grasps[0]
    assert back.position.tolist() == [0.1, -0.05, 0.2] and back.quaternion_xyzw[3] >= 0
    np.testing.assert_allclose(matrix_from_quaternion(back.quaternion_xyzw), pose[:3, :3], atol=1e-12)
    # a peer's position or quaternion that says another pose is refused by name
    for name, value in (("position", [0.1, -0.05, 0.3]), ("quaternion_xyzw", [0.0, 0.0, 0.0, 1.0])):
        d = raw(replace(plan_reply(), grasps=(g,)))
        d["grasps"][0][name] = arr(np.array(value))
        refused(pack(d), "invalid_field", f"plan_reply.grasps[0].{name}")
    d = raw(replace(plan_reply(), grasps=(g,)))
    d["grasps"][0]["quaternion_xyzw"] = arr(2 * back.quaternion_xyzw)
    refused(pack(d), "invalid_field", "plan_reply.grasps[0].quaternion_xyzw")


def test_a_grasp_says_whether_its_contacts_are_flat():
    for flat in (True, False, None):  # None: a grasp from a peer older than 1.3
        g = replace(grasp(), flat_contacts=flat)
        assert decode(encode(replace(plan_reply(), grasps=(g,)))).grasps[0].flat_contacts is flat
    d = raw(replace(plan_reply(), grasps=(grasp(),)))
    d["grasps"][0]["flat_contacts"] = 1
    refused(pack(d), "invalid_field", "plan_reply.grasps[0].flat_contacts")


def test_plan_reply_frame_stamp_gripper_and_meta_round_trip():
    from client.protocol import GripperMsg

    hand = GripperMsg("parallel-85", 0.0, 0.085, 0.01, 0.06, 0.022, 0.012, 0.012, (0.065, 0.135, 0.1), 0.06)
    msg = replace(
        plan_reply(),
        frame_id="base_link",
        stamp=1.7e9,
        gripper=hand,
        meta={"source": "grasp", "notes": ["a"]},
    )
    back = decode(encode(msg))
    assert (back.frame_id, back.stamp, back.meta) == ("base_link", 1.7e9, {"source": "grasp", "notes": ["a"]})
    numpy_meta = decode(encode(replace(msg, meta={"seed": np.int64(3), "xs": (np.float32(0.5), 1)}))).meta
    assert numpy_meta == {"seed": 3, "xs": [0.5, 1]} and type(numpy_meta["seed"]) is int
    assert as_json(back.gripper) == as_json(hand) and back.gripper.palm_size == (0.065, 0.135, 0.1)
    for change, field in (
        ({"frame_id": "a b"}, "plan_reply.frame_id"),
        ({"stamp": -1.0}, "plan_reply.stamp"),
        ({"meta": {"source": {"nested": 1}}}, "plan_reply.meta.source"),
        ({"meta": {"x": [1, [2]]}}, "plan_reply.meta.x[1]"),
    ):
        d = raw(msg)
        d.update(change)
        refused(pack(d), "invalid_field", field)
    d = raw(msg)
    d["gripper"]["palm_size"] = [0.1, 0.1]
    refused(pack(d), "invalid_field", "plan_reply.gripper.palm_size")


@pytest.mark.parametrize(
    "msg",
    [
        view(),
        PlanRequest("s", target=np.array([0.1, 0.2, 0.3])),
        PlanRequest("s", target=3),
        replace(plan_reply(), scene_mesh=scene_mesh()),
        StatusReply("s", 4, (SensorStatus("a", 3, 1.0, 0.5, (4, 6)),)),
        ErrorReply("internal", "x"),
    ],  # fmt: skip
    ids=lambda m: type(m).__name__,
)
def test_the_json_form_reads_back_to_the_same_message(msg):
    from client.protocol import from_json

    text = json.dumps(as_json(msg))
    back = from_json(json.loads(text))
    assert type(back) is type(msg) and same(back, msg)
    assert json.loads(text)["v"] == list(PROTOCOL_VERSION) and json.loads(text)["t"] == msg.TYPE


def test_the_json_reader_validates_as_the_wire_reader_does():
    from client.protocol import from_json

    d = json.loads(json.dumps(as_json(replace(plan_reply(), scene_mesh=scene_mesh()))))
    for change, code, field in (
        (
            lambda x: x["grasps"][0].update(pose=[[1, 0], [0, 1]]),
            "invalid_field",
            "plan_reply.grasps[0].pose",
        ),
        (lambda x: x["grasps"][0].pop("quality"), "invalid_field", "plan_reply.grasps[0].quality"),
        (
            lambda x: x["scene_mesh"].update(faces=[[0, 1, 99]]),
            "invalid_field",
            "plan_reply.scene_mesh.faces",
        ),
        (
            lambda x: x["scene_mesh"].update(faces=[[0, 1.5, 2]]),
            "invalid_field",
            "plan_reply.scene_mesh.faces",
        ),
        (
            lambda x: x["scene_mesh"].update(vertices=[[0, 1], [2]]),
            "invalid_field",
            "plan_reply.scene_mesh.vertices",
        ),
        (lambda x: x["grasps"][0].update(contacts="near"), "bad_message", "plan_reply.grasps[0].contacts"),
        (lambda x: x.update(status="maybe"), "invalid_field", "plan_reply.status"),
        (
            lambda x: x["scene_mesh"].update(faces=[[0, 1, 2**40]]),
            "invalid_field",
            "plan_reply.scene_mesh.faces",
        ),
        (lambda x: x.update(v=[2, 0]), "unsupported_version", "v"),
    ):
        bad = json.loads(json.dumps(d))
        change(bad)
        with pytest.raises(ProtocolError) as ei:
            from_json(bad)
        assert (ei.value.code, ei.value.field) == (code, field), str(ei.value)
    empty = json.loads(json.dumps(d))
    empty["scene_mesh"].update(vertices=[], faces=[], labels=[])
    assert from_json(empty).scene_mesh.faces.shape == (0, 3)


def test_declarations_refuse_a_field_appended_without_a_default_or_out_of_order():
    from client.protocol import Int, _Message, _message, wire

    with pytest.raises(TypeError, match="needs a default"):

        @_message()
        class NoDefault(_Message):
            a: int = wire(Int())
            b: int = wire(Int(), since=(1, 2))

    with pytest.raises(TypeError, match="appended order"):

        @_message()
        class OutOfOrder(_Message):
            a: int = wire(Int(), 0, since=(1, 2))
            b: int = wire(Int(), 0, since=(1, 1))

    with pytest.raises(TypeError, match="no wire spec"):

        @_message()
        class Undeclared(_Message):
            a: int = 0


def _leaves(tree, path=()):
    """Every (path, value) of a JSON tree, containers included."""
    yield path, tree
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, list) else ()
    for k, v in items:
        yield from _leaves(v, (*path, k))


JSON_VALUE = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


REPLY_JSON = json.dumps(as_json(replace(plan_reply(), scene_mesh=scene_mesh())))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_json_decodes_or_is_refused_with_a_code(data):
    from client.protocol import from_json

    tree = json.loads(REPLY_JSON)
    places = [p for p, _ in _leaves(tree) if p]
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(places))
        node = tree
        try:
            for k in path[:-1]:
                node = node[k]
            node[path[-1]] = data.draw(JSON_VALUE)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation replaced a container on this path
    try:
        msg = from_json(tree)
    except ProtocolError as e:
        assert e.code in ERROR_CODES and str(e)
    else:  # whatever survives is a fully valid message: it encodes and decodes to itself
        assert same(decode(encode(msg)), msg)


def test_the_plan_table_says_whether_each_grasp_has_flat_contacts():
    from graspsearch.commands.text import format_reply

    kinds = (True, False, None)  # None: from a service older than protocol 1.3
    reply = replace(plan_reply(), grasps=tuple(replace(grasp(), flat_contacts=f) for f in kinds))
    lines = format_reply(reply).splitlines()
    head = next(i for i, line in enumerate(lines) if "contacts" in line and "width_m" in line)
    rows = lines[head + 1 : head + 4]
    assert [row.split()[3] for row in rows] == ["flat", "curved", "?"]
    assert "check such a pick" in lines[head + 4]
    flat_only = replace(plan_reply(), grasps=(replace(grasp(), flat_contacts=True),))
    assert "check such a pick" not in format_reply(flat_only)
