"""Saved plan files are plan reply messages: one writer, one reader, the library records converted by name.

A ``.msgpack`` file holds exactly the message's wire bytes and a ``.json`` file its JSON form; files of the
earlier document format (``graspsearch-plan`` version 1, as the previous ``service/planfile.py`` wrote
them: the fixtures below) still load, into the same message.
"""

from __future__ import annotations

import json
import math
from dataclasses import fields, replace

import numpy as np
import pytest

from client.planfile import load_plan, plan_json, save_plan, scene_name
from client.protocol import PlanReply, as_json, decode, encode
from client.rotations import matrix_from_quaternion
from graspsearch.gripper import Gripper
from graspsearch.result import Grasp, ObjectInfo, Plan, SearchStats
from service import convert

#: a saved plan of the earlier format, JSON, written by the previous writer (never regenerated)
LEGACY_JSON = (
    '{"format":"graspsearch-plan","version":1,"plan":{"status":"ok","grasps":[{"object_id":1,"vertices":['
    '0,2],"contacts":[[0.0,0.0,0.0],[0.1,0.0,0.0]],"normals":[[-1.0,0.0,0.0],[1.0,0.0,0.0]],"quality":0.9'
    '7,"features":{"opposite":0.99},"primary":{"opposite":0.01},"pose":[[0.955336489125606,-0.29552020666'
    "133955,0.0,0.01],[0.29552020666133955,0.955336489125606,0.0,0.12],[0.0,0.0,1.0,0.05],[0.0,0.0,0.0,1."
    '0]],"pregrasp":[[0.955336489125606,-0.29552020666133955,0.0,0.01],[0.29552020666133955,0.95533648912'
    '5606,0.0,0.12],[0.0,0.0,1.0,0.05],[0.0,0.0,0.0,1.0]],"width":0.06,"joints":[],"pregrasp_joints":[]}]'
    ',"objects":[{"id":1,"rank":0,"n_vertices":3,"centroid":[0.05,0.0,0.0],"cog":[0.05,0.0,0.0],"bbox_min'
    '":[0.0,0.0,0.0],"bbox_max":[0.1,0.1,0.0],"top_z":0.0,"supported_by":[],"supports":[]}],"target":1,"r'
    'ejected":{"collision":2},"reason":"","search":{"n_iter":40,"n_down":0,"n_pairs":0,"pairs_fraction":0'
    '.0,"n_optima":0,"q_best":0.0,"ms":2.5},"timings_ms":{"total":9.0}},"scene":{"vertices":[[0.0,0.0,0.0'
    '],[0.1,0.0,0.0],[0.1,0.1,0.0],[0.0,0.1,0.0]],"faces":[[0,1,2],[0,2,3]],"labels":[1,1,1,0]},"gripper"'
    ':{"name":"parallel-85","min_opening":0.0,"max_opening":0.085,"clearance":0.01,"finger_length":0.06,"'
    'finger_width":0.022,"finger_thickness":0.012,"pad_from_tip":0.012,"palm_size":[0.065,0.135,0.1],"pre'
    'grasp_distance":0.06},"meta":{"source":"grasp","part":"box.stl","units":"mm","notes":["resampled"],"'
    'views":[["a",1]],"scene":"heap-1","revision":3}}'
)
#: the same plan in the earlier msgpack form (arrays as {"__nd__", dtype, shape, data}), hex
LEGACY_MSGPACK = (
    "86a6666f726d6174b067726173707365617263682d706c616ea776657273696f6e01a4706c616e88a6737461747573a2"
    "6f6ba6677261737073918ca96f626a6563745f696401a8766572746963657384a65f5f6e645f5fc3a56474797065a33c"
    "6934a573686170659102a464617461c4080000000002000000a8636f6e746163747384a65f5f6e645f5fc3a564747970"
    "65a33c6638a57368617065920203a464617461c4300000000000000000000000000000000000000000000000009a9999"
    "999999b93f00000000000000000000000000000000a76e6f726d616c7384a65f5f6e645f5fc3a56474797065a33c6638"
    "a57368617065920203a464617461c430000000000000f0bf00000000000000000000000000000000000000000000f03f"
    "00000000000000000000000000000000a77175616c697479cb3fef0a3d70a3d70aa8666561747572657381a86f70706f"
    "73697465cb3fefae147ae147aea77072696d61727981a86f70706f73697465cb3f847ae147ae147ba4706f736584a65f"
    "5f6e645f5fc3a56474797065a33c6638a57368617065920404a464617461c480ba092fd41d92ee3f33baba95cde9d2bf"
    "00000000000000007b14ae47e17a843f33baba95cde9d23fba092fd41d92ee3f0000000000000000b81e85eb51b8be3f"
    "00000000000000000000000000000000000000000000f03f9a9999999999a93f00000000000000000000000000000000"
    "0000000000000000000000000000f03fa8707265677261737084a65f5f6e645f5fc3a56474797065a33c6638a5736861"
    "7065920404a464617461c480ba092fd41d92ee3f33baba95cde9d2bf00000000000000007b14ae47e17a843f33baba95"
    "cde9d23fba092fd41d92ee3f0000000000000000b81e85eb51b8be3f0000000000000000000000000000000000000000"
    "0000f03f9a9999999999a93f000000000000000000000000000000000000000000000000000000000000f03fa5776964"
    "7468cb3faeb851eb851eb8a66a6f696e747384a65f5f6e645f5fc3a56474797065a33c6638a573686170659100a46461"
    "7461c400af70726567726173705f6a6f696e747384a65f5f6e645f5fc3a56474797065a33c6638a573686170659100a4"
    "64617461c400a76f626a65637473918aa2696401a472616e6b00aa6e5f766572746963657303a863656e74726f696484"
    "a65f5f6e645f5fc3a56474797065a33c6638a573686170659103a464617461c4189a9999999999a93f00000000000000"
    "000000000000000000a3636f6784a65f5f6e645f5fc3a56474797065a33c6638a573686170659103a464617461c4189a"
    "9999999999a93f00000000000000000000000000000000a862626f785f6d696e84a65f5f6e645f5fc3a56474797065a3"
    "3c6638a573686170659103a464617461c418000000000000000000000000000000000000000000000000a862626f785f"
    "6d617884a65f5f6e645f5fc3a56474797065a33c6638a573686170659103a464617461c4189a9999999999b93f9a9999"
    "999999b93f0000000000000000a5746f705f7acb0000000000000000ac737570706f727465645f627990a8737570706f"
    "72747390a674617267657401a872656a656374656481a9636f6c6c6973696f6e02a6726561736f6ea0a6736561726368"
    "87a66e5f6974657228a66e5f646f776e00a76e5f706169727300ae70616972735f6672616374696f6ecb000000000000"
    "0000a86e5f6f7074696d6100a6715f62657374cb0000000000000000a26d73cb4004000000000000aa74696d696e6773"
    "5f6d7381a5746f74616ccb4022000000000000a57363656e6583a8766572746963657384a65f5f6e645f5fc3a5647479"
    "7065a33c6638a57368617065920403a464617461c4600000000000000000000000000000000000000000000000009a99"
    "99999999b93f000000000000000000000000000000009a9999999999b93f9a9999999999b93f00000000000000000000"
    "0000000000009a9999999999b93f0000000000000000a5666163657384a65f5f6e645f5fc3a56474797065a33c6934a5"
    "7368617065920203a464617461c418000000000100000002000000000000000200000003000000a66c6162656c7384a6"
    "5f5f6e645f5fc3a56474797065a33c6934a573686170659104a464617461c41001000000010000000100000000000000"
    "a7677269707065728aa46e616d65ab706172616c6c656c2d3835ab6d696e5f6f70656e696e67cb0000000000000000ab"
    "6d61785f6f70656e696e67cb3fb5c28f5c28f5c3a9636c656172616e6365cb3f847ae147ae147bad66696e6765725f6c"
    "656e677468cb3faeb851eb851eb8ac66696e6765725f7769647468cb3f96872b020c49bab066696e6765725f74686963"
    "6b6e657373cb3f889374bc6a7efaac7061645f66726f6d5f746970cb3f889374bc6a7efaa970616c6d5f73697a6593cb"
    "3fb0a3d70a3d70a4cb3fc147ae147ae148cb3fb999999999999ab170726567726173705f64697374616e6365cb3faeb8"
    "51eb851eb8a46d65746187a6736f75726365a56772617370a470617274a7626f782e73746ca5756e697473a26d6da56e"
    "6f74657391a9726573616d706c6564a576696577739192a16101a57363656e65a6686561702d31a87265766973696f6e"
    "03"
)


def _pose(rng: np.random.Generator) -> np.ndarray:
    """A random rigid (4, 4) pose: a rotation of a random quaternion, a translation within 1 m."""
    m = np.eye(4)
    m[:3, :3] = matrix_from_quaternion(rng.normal(size=4))
    m[:3, 3] = rng.uniform(-1, 1, 3)
    return m


def _plan() -> Plan:
    rng = np.random.default_rng(4)
    g = Grasp(
        object_id=2,
        vertices=np.array([3, 9]),
        contacts=rng.normal(size=(2, 3)),
        normals=rng.normal(size=(2, 3)),
        quality=0.97,
        features={"opposite": 0.99, "height": 0.98},
        primary={"opposite": 0.01, "height": 0.2},
        pose=_pose(rng),
        pregrasp=_pose(rng),
        width=0.051,
        joints=rng.normal(size=6),
    )
    o = ObjectInfo(2, 0, 120, np.zeros(3), np.ones(3), -np.ones(3), np.ones(3), 0.1, supported_by=(1,))
    return Plan("ok", (g,), (o,), 2, {"collision": 3}, "", SearchStats(n_iter=40, ms=2.5), {"total": 9.0})


def _reply() -> PlanReply:
    rng = np.random.default_rng(5)
    v = rng.normal(size=(50, 3))
    faces, labels = rng.integers(0, 50, (80, 3)), rng.integers(-1, 4, 50)
    return convert.plan_to_reply(
        _plan(),
        "part-1",
        surface=convert.surface_to_msg(v, faces, labels),
        gripper=Gripper(max_opening=0.07),
        frame_id="base_link",
        stamp=1.7e9,
        meta={"units": "mm", "notes": ["resampled"]},
    )


def test_library_records_and_wire_messages_share_every_field_name():
    """The conversion copies by name: a library field without its wire field would be dropped."""
    for lib, msg in (*convert.RECORD_PAIRS, (Plan, PlanReply)):
        missing = {f.name for f in fields(lib)} - {f.name for f in fields(msg)}
        assert not missing, (lib.__name__, missing)


@pytest.mark.parametrize("suffix", [".json", ".msgpack"])
def test_a_saved_plan_is_the_plan_reply_and_reads_back_exactly(tmp_path, suffix):
    r = _reply()
    p = save_plan(tmp_path / f"p{suffix}", r)
    if suffix == ".msgpack":
        assert p.read_bytes() == encode(r)
    else:
        assert json.loads(p.read_text()) == json.loads(json.dumps(as_json(r)))
    back = load_plan(p)
    assert as_json(back) == as_json(decode(encode(r)))
    plan, lib = convert.plan_from_reply(back), _plan()
    g0, g1 = lib.grasps[0], plan.grasps[0]
    for name in ("vertices", "contacts", "normals", "pose", "pregrasp", "joints", "pregrasp_joints"):
        np.testing.assert_array_equal(getattr(g0, name), getattr(g1, name))
    assert (g1.quality, g1.width, g1.features, g1.primary, g1.object_id) == (
        g0.quality, g0.width, g0.features, g0.primary, g0.object_id)  # fmt: skip
    assert plan.objects[0].supported_by == (1,) and plan.search.n_iter == 40 and plan.search.ms == 2.5
    assert plan.rejected == {"collision": 3} and plan.target == 2 and plan.timings_ms == {"total": 9.0}
    v, f, lab = convert.surface_from_reply(back)
    mesh = r.scene_mesh
    assert v.dtype == np.float64 and np.array_equal(v, mesh.vertices) and np.array_equal(f, mesh.faces)
    assert lab.dtype == np.int32 and np.array_equal(lab, mesh.labels)
    assert convert.gripper_from_msg(back.gripper) == Gripper(max_opening=0.07)
    assert (back.meta, back.frame_id, back.stamp) == (
        {"units": "mm", "notes": ["resampled"]},
        "base_link",
        1.7e9,
    )


def test_plan_file_errors_name_the_file_and_the_field(tmp_path):
    d = as_json(_reply())
    for change, what in (
        (lambda x: x.update(v=[2, 0]), "major version 2 is not supported"),
        (lambda x: x.update(t="view"), "expected a message of type"),
        (
            lambda x: x["grasps"][0].update(pose=[[1, 0], [0, 1]]),
            r"plan_reply.grasps\[0\].pose must be \(4, 4\)",
        ),
        (lambda x: x["grasps"][0].pop("quality"), r"plan_reply.grasps\[0\].quality is missing"),
        (lambda x: x["scene_mesh"].update(faces=[[0, 1, 99]]), "faces must index vertices in"),
        (lambda x: x.update(status="maybe"), "status must be one of"),
    ):
        bad = json.loads(json.dumps(d))
        change(bad)
        (tmp_path / "p.json").write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=what) as ei:
            load_plan(tmp_path / "p.json")
        assert str(tmp_path / "p.json") in str(ei.value)
    (tmp_path / "p.json").write_text("{not json")
    with pytest.raises(ValueError, match="not a JSON plan file"):
        load_plan(tmp_path / "p.json")
    (tmp_path / "p.msgpack").write_bytes(b"\xc1garbage")
    with pytest.raises(ValueError, match="not valid msgpack"):
        load_plan(tmp_path / "p.msgpack")
    with pytest.raises(ValueError, match="must end in .json or .msgpack"):
        save_plan(tmp_path / "p.txt", _reply())
    with pytest.raises(ValueError, match="plan file not found"):
        load_plan(tmp_path / "none.json")


@pytest.mark.parametrize("form", ["json", "msgpack"])
def test_a_plan_file_of_the_earlier_format_loads_as_the_same_message(tmp_path, form):
    p = tmp_path / f"old.{form}"
    if form == "json":
        p.write_text("".join(LEGACY_JSON))
    else:
        p.write_bytes(bytes.fromhex("".join(LEGACY_MSGPACK)))
    r = load_plan(p)
    assert (r.scene, r.revision, r.views, r.status, r.target) == ("heap-1", 3, (("a", 1),), "ok", 1)
    assert r.meta == {"source": "grasp", "part": "box.stl", "units": "mm", "notes": ["resampled"]}
    (g,) = r.grasps
    assert g.vertices.tolist() == [0, 2] and g.quality == 0.97 and g.width == 0.06 and g.joints.shape == (0,)
    assert g.position.tolist() == [0.01, 0.12, 0.05]
    np.testing.assert_allclose(g.quaternion_xyzw, [0, 0, math.sin(0.15), math.cos(0.15)], atol=1e-15)
    assert r.objects[0].bbox_max.tolist() == [0.1, 0.1, 0.0] and r.search.n_iter == 40
    assert r.rejected == {"collision": 2} and r.timings_ms == {"total": 9.0}
    m = r.scene_mesh
    assert m.vertices.dtype == np.float32 and m.vertices.shape == (4, 3)
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3]] and m.labels.tolist() == [1, 1, 1, 0]
    assert convert.gripper_from_msg(r.gripper) == Gripper(pad_from_tip=0.012)  # that file's hand


def test_plan_json_is_the_reply_without_its_mesh_and_scene_names_are_names():
    d = plan_json(_reply(), vertices=50)
    assert d["scene_mesh"] is None and d["vertices"] == 50 and d["t"] == "plan_reply"
    assert d["grasps"][0]["position"] == [row[3] for row in d["grasps"][0]["pose"][:3]]
    assert scene_name("my part (v2)") == "my_part__v2_" and scene_name("") == "part"
    assert len(scene_name("x" * 300)) == 128
    assert replace(_reply(), scene=scene_name("a b")).scene == "a_b"


def test_plan_to_reply_gives_every_grasp_its_position_and_quaternion():
    from client.rotations import quaternion_xyzw

    rng = np.random.default_rng(9)
    g = _plan().grasps[0]
    grasps = tuple(replace(g, pose=_pose(rng)) for _ in range(20))
    reply = convert.plan_to_reply(replace(_plan(), grasps=grasps), "s", stamp=5.0)
    back = decode(encode(reply))  # the decoder checks each against its pose
    for lib, msg in zip(grasps, back.grasps, strict=True):
        assert msg.position.tolist() == lib.pose[:3, 3].tolist()
        np.testing.assert_array_equal(msg.quaternion_xyzw, quaternion_xyzw(lib.pose[:3, :3]))
    assert convert.plan_to_reply(replace(_plan(), grasps=()), "s").grasps == ()
