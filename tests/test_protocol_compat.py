"""Protocol 1.0 and 1.1 messages still decode: their bytes as the 1.1 encoder wrote them, kept here.

The fixtures below were written by the 1.1 module (``client/protocol.py`` at commit 4bb539b, before
each message was declared once) and are never regenerated: the current encoder must not be their source.
The 1.0 forms are the same maps without the fields 1.1 appended.
"""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from client.protocol import (
    PROTOCOL_VERSION,
    ErrorReply,
    PlanReply,
    PlanRequest,
    StatusReply,
    ViewMsg,
    decode,
    encode,
)

FIXTURES_1_1 = {
    "view": (
        "8da176920101a174a476696577a973656e736f725f6964a563616d2d31a5646570746883a56474797065a33c6634a573"
        "68617065920203a464617461c4180000003f000000000000403f0000203f0000503f0000803fa26678cb408068000000"
        "0000a26679cb4080700000000000a26378cb3ff0000000000000a26379cb3fe0000000000000ae776f726c645f4d5f73"
        "656e736f7283a56474797065a33c6638a57368617065920404a464617461c480000000000000f03f0000000000000000"
        "00000000000000009a9999999999b93f0000000000000000000000000000f03f00000000000000009a9999999999c9bf"
        "00000000000000000000000000000000000000000000f03fcdccccccccccec3f00000000000000000000000000000000"
        "0000000000000000000000000000f03fa373657103a57374616d70cb41d65a0bc0000000ac6e6f6973655f7369676d61"
        "30cb3f40624dd2f1a9fca76e6f6973655f6bcb3f60624dd2f1a9fc"
    ),
    "plan_request": (
        "8ba176920101a174ac706c616e5f72657175657374a57363656e65a6686561702d31a16b02a674617267657483a56474"
        "797065a33c6638a573686170659103a464617461c4189a9999999999b93f9a9999999999c93f333333333333d33faa64"
        "6561646c696e655f73cb4014000000000000aa726571756573745f6964a27231a76772697070657281ab6d61785f6f70"
        "656e696e67cb3fb1eb851eb851ecab636f6e73747261696e747381a56e5f66616ecb4020000000000000a47365656407"
        "aa776974685f7363656e65c3"
    ),
    "plan_reply": (
        "de0012a176920101a174aa706c616e5f7265706c79a57363656e65a6686561702d31a6737461747573a26f6ba6677261"
        "737073918ca96f626a6563745f696402a8766572746963657383a56474797065a33c6938a573686170659102a4646174"
        "61c41004000000000000000900000000000000a8636f6e746163747383a56474797065a33c6638a57368617065920203"
        "a464617461c43000000000000000007b14ae47e17ab43f9a9999999999a93f0000000000000000b81e85eb51b8be3f9a"
        "9999999999a93fa76e6f726d616c7383a56474797065a33c6638a57368617065920203a464617461c430000000000000"
        "0000000000000000f0bf00000000000000000000000000000000000000000000f03f0000000000000000a77175616c69"
        "7479cb3fed1eb851eb851fa8666561747572657381a86f70706f73697465cb3fefae147ae147aea77072696d61727981"
        "a86f70706f73697465cb3f847ae147ae147ba4706f736583a56474797065a33c6638a57368617065920404a464617461"
        "c480ba092fd41d92ee3f33baba95cde9d2bf00000000000000007b14ae47e17a843f33baba95cde9d23fba092fd41d92"
        "ee3f0000000000000000b81e85eb51b8be3f00000000000000000000000000000000000000000000f03f9a9999999999"
        "a93f000000000000000000000000000000000000000000000000000000000000f03fa8707265677261737083a5647479"
        "7065a33c6638a57368617065920404a464617461c480ba092fd41d92ee3f33baba95cde9d2bf00000000000000007b14"
        "ae47e17a843f33baba95cde9d23fba092fd41d92ee3f0000000000000000b81e85eb51b8be3f00000000000000000000"
        "000000000000000000000000f03f9a9999999999a93f0000000000000000000000000000000000000000000000000000"
        "00000000f03fa57769647468cb3fa999999999999aa66a6f696e747383a56474797065a33c6638a573686170659106a4"
        "64617461c43000000000000000009a9999999999b93f9a9999999999c93f333333333333d33f9a9999999999d93f0000"
        "00000000e03faf70726567726173705f6a6f696e747383a56474797065a33c6638a573686170659106a464617461c430"
        "00000000000000009a9999999999a93f9a9999999999b93f333333333333c33f9a9999999999c93f000000000000d03f"
        "a76f626a65637473918aa2696402a472616e6b00aa6e5f7665727469636573cd01f4a863656e74726f696483a5647479"
        "7065a33c6638a573686170659103a464617461c418000000000000f03f000000000000f03f000000000000f03fa3636f"
        "6783a56474797065a33c6638a573686170659103a464617461c418000000000000f03f000000000000f03f0000000000"
        "00f03fa862626f785f6d696e83a56474797065a33c6638a573686170659103a464617461c41800000000000000000000"
        "0000000000000000000000000000a862626f785f6d617883a56474797065a33c6638a573686170659103a464617461c4"
        "18000000000000004000000000000000400000000000000040a5746f705f7acb3fb999999999999aac737570706f7274"
        "65645f62799101a8737570706f72747390a674617267657402a872656a656374656481a9636f6c6c6973696f6e03a672"
        "6561736f6ea0a673656172636887a66e5f6974657264a66e5f646f776e00a76e5f7061697273cd0384ae70616972735f"
        "6672616374696f6ecb3f847ae147ae147ba86e5f6f7074696d6100a6715f62657374cb3fed1eb851eb851fa26d73cb40"
        "28000000000000aa74696d696e67735f6d7381a5746f74616ccb4049000000000000a87265766973696f6e03a5766965"
        "77739192a16101a6636163686564c2a8696e7374616e6365a57376632d31aa726571756573745f6964a27231aa736572"
        "766963655f6d73cb404b800000000000aa7363656e655f6d65736883a8766572746963657383a56474797065a33c6634"
        "a57368617065920303a464617461c424000000000000000000000000cdcccc3d000000000000000000000000cdcccc3d"
        "00000000a5666163657383a56474797065a33c6934a57368617065920103a464617461c40c0000000001000000020000"
        "00a66c6162656c7383a56474797065a33c6934a573686170659103a464617461c40c0200000002000000ffffffff"
    ),
    "status_reply": (
        "89a176920101a174ac7374617475735f7265706c79a57363656e65a6686561702d31a87265766973696f6e04a5766965"
        "77739185a673656e736f72a161a373657103a57374616d70cb3ff0000000000000a56167655f73cb3fe0000000000000"
        "a5736861706592cd01e0cd0280a6636163686564c3a8696e7374616e6365a57376632d31a46a6f627302a7776f726b65"
        "727301"
    ),
    "error": (
        "89a176920101a174a56572726f72a4636f6465ad756e6b6e6f776e5f7363656e65a76d657373616765b47363656e6520"
        "27782720697320756e6b6e6f776ea56669656c64a57363656e65a57363656e65a178a673656e736f72a0aa7265717565"
        "73745f6964a172a8696e7374616e6365a57376632d31"
    ),
}
#: what 1.1 appended to each message: absent from a 1.0 writer's map
ADDED_IN_1_1 = {"plan_request": ("with_scene",), "plan_reply": ("scene_mesh",)}


def fixture(name: str) -> bytes:
    return bytes.fromhex(FIXTURES_1_1[name])


def as_1_0(name: str) -> bytes:
    d = msgpack.unpackb(fixture(name), raw=False)
    for key in ADDED_IN_1_1.get(name, ()):
        del d[key]
    d["v"] = [1, 0]
    return msgpack.packb(d, use_bin_type=True)


def test_the_fixtures_are_1_1_messages():
    for name in FIXTURES_1_1:
        d = msgpack.unpackb(fixture(name), raw=False)
        assert d["v"] == [1, 1] and d["t"] == name


def test_a_1_1_view_decodes_to_its_values_with_no_session():
    v = decode(fixture("view"), expect=ViewMsg)
    assert v.sensor_id == "cam-1" and (v.fx, v.fy, v.cx, v.cy) == (525.0, 526.0, 1.0, 0.5)
    assert v.depth.dtype == np.float32 and v.depth.tolist() == [[0.5, 0.0, 0.75], [0.625, 0.8125, 1.0]]
    pose = np.eye(4)
    pose[:3, 3] = (0.1, -0.2, 0.9)
    assert np.array_equal(v.world_M_sensor, pose)
    assert (v.seq, v.stamp, v.noise_sigma0, v.noise_k) == (3, 1.5e9, 0.0005, 0.002)
    assert v.session == ""  # 1.2's field, unknown to a 1.1 publisher


@pytest.mark.parametrize("form", ["1.1", "1.0"])
def test_an_old_plan_request_decodes_to_its_values(form):
    r = decode(fixture("plan_request") if form == "1.1" else as_1_0("plan_request"), expect=PlanRequest)
    assert (r.scene, r.k, r.deadline_s, r.request_id, r.seed) == ("heap-1", 2, 5.0, "r1", 7)
    assert r.target.tolist() == [0.1, 0.2, 0.3]
    assert r.gripper == {"max_opening": 0.07} and r.constraints == {"n_fan": 8.0}
    assert r.with_scene is (form == "1.1")


@pytest.mark.parametrize("form", ["1.1", "1.0"])
def test_an_old_plan_reply_decodes_with_the_new_fields_derived_or_defaulted(form):
    r = decode(fixture("plan_reply") if form == "1.1" else as_1_0("plan_reply"), expect=PlanReply)
    assert (r.scene, r.status, r.target, r.revision, r.instance, r.request_id) == (
        "heap-1", "ok", 2, 3, "svc-1", "r1")  # fmt: skip
    assert r.rejected == {"collision": 3} and r.timings_ms == {"total": 50.0} and r.views == (("a", 1),)
    assert (r.search.n_iter, r.search.n_pairs, r.search.q_best, r.service_ms) == (100, 900, 0.91, 55.0)
    (g,) = r.grasps
    assert g.vertices.dtype == np.int64 and g.vertices.tolist() == [4, 9]
    assert g.contacts.tolist() == [[0.0, 0.08, 0.05], [0.0, 0.12, 0.05]] and g.quality == 0.91
    assert g.joints.tolist() == (np.arange(6.0) / 10).tolist() and g.width == 0.05
    # 1.2's grasp fields come from the pose: a rotation of 0.3 rad about z at (0.01, 0.12, 0.05)
    assert g.position.tolist() == [0.01, 0.12, 0.05]
    np.testing.assert_allclose(g.quaternion_xyzw, [0, 0, math.sin(0.15), math.cos(0.15)], atol=1e-15)
    assert g.flat_contacts is None  # 1.3's field: not known from an older peer
    (o,) = r.objects
    assert (o.id, o.rank, o.n_vertices, o.supported_by, o.supports) == (2, 0, 500, (1,), ())
    # 1.2's reply fields take their defaults
    assert (r.frame_id, r.stamp, r.gripper, r.meta) == ("world", 0.0, None, {})
    if form == "1.0":
        assert r.scene_mesh is None
    else:
        m = r.scene_mesh
        assert m.vertices.dtype == np.float32 and m.vertices.shape == (3, 3)
        assert m.faces.tolist() == [[0, 1, 2]] and m.labels.tolist() == [2, 2, -1]


def test_old_status_and_error_replies_decode_to_their_values():
    s = decode(fixture("status_reply"), expect=StatusReply)
    assert (s.scene, s.revision, s.cached, s.instance) == ("heap-1", 4, True, "svc-1")
    assert (s.jobs, s.workers) == (2, 1)
    assert [(v.sensor, v.seq, v.stamp, v.age_s, v.shape) for v in s.views] == [("a", 3, 1.0, 0.5, (480, 640))]
    e = decode(fixture("error"), expect=ErrorReply)
    assert (e.code, e.message, e.field, e.scene, e.request_id, e.instance) == (
        "unknown_scene", "scene 'x' is unknown", "scene", "x", "r", "svc-1")  # fmt: skip


@pytest.mark.parametrize("name", sorted(FIXTURES_1_1))
def test_a_new_message_holds_every_old_field_with_the_same_bytes(name):
    """What this side writes reads the same on a 1.1 peer: every 1.1 entry of the map is there with the
    same msgpack bytes, and only fields a 1.1 reader ignores are added."""
    old = msgpack.unpackb(fixture(name), raw=False)
    new = msgpack.unpackb(encode(decode(fixture(name))), raw=False)
    assert new["v"] == list(PROTOCOL_VERSION) and new.pop("v") and old.pop("v") == [1, 1]
    for key, value in old.items():
        if key == "grasps":  # each grasp has new fields of its own
            for g_old, g_new in zip(value, new[key], strict=True):
                assert {k: g_new[k] for k in g_old} == g_old
                assert set(g_new) - set(g_old) == {"position", "quaternion_xyzw", "flat_contacts"}
            continue
        assert msgpack.packb(new[key], use_bin_type=True) == msgpack.packb(value, use_bin_type=True), key
    added = {"view": {"session"}, "plan_reply": {"frame_id", "stamp", "gripper", "meta"}}
    assert set(new) - set(old) == added.get(name, set())
