"""The gripper model: its file, its validation and its boxes in the tool frame."""

import json
from dataclasses import replace

import numpy as np
import pytest

from graspsearch.gripper import DEFAULT_GRIPPER_PATH, Gripper, load_gripper


def test_default_file_is_the_default_gripper():
    assert load_gripper() == Gripper()
    assert load_gripper(DEFAULT_GRIPPER_PATH) == Gripper()
    assert 0.08 <= Gripper().max_opening <= 0.086


def test_json_round_trip(tmp_path):
    g = replace(Gripper(), max_opening=0.11, palm_size=(0.07, 0.15, 0.09), name="wide")
    p = tmp_path / "g.json"
    p.write_text(json.dumps(g.to_dict()))
    assert Gripper.from_json(p) == g


def test_partial_file_keeps_defaults(tmp_path):
    p = tmp_path / "g.json"
    p.write_text('{"clearance": 0.02}')
    g = Gripper.from_json(p)
    assert g.clearance == 0.02 and g.max_opening == Gripper().max_opening


@pytest.mark.parametrize(
    "text, field",
    [
        ('{"fingre_length": 0.05}', "fingre_length"),
        ('{"max_opening": -1}', "max_opening"),
        ('{"min_opening": 0.09}', "min_opening"),
        ('{"palm_size": [0.1, 0.05, 0.1]}', "palm_size"),
        ('{"pad_from_tip": 0.06}', "pad_from_tip"),
        ("[1, 2]", "JSON object"),
        ("{not json", "not valid JSON"),
    ],
)
def test_bad_file_names_the_field(tmp_path, text, field):
    p = tmp_path / "g.json"
    p.write_text(text)
    with pytest.raises(ValueError, match=field):
        Gripper.from_json(p)


def test_missing_file():
    with pytest.raises(ValueError, match="not found"):
        Gripper.from_json("/nonexistent/gripper.json")


def test_boxes_put_the_pads_at_the_opening():
    g = Gripper()
    w = 0.05
    sizes, centres = g.boxes(w)
    lo, hi = centres - sizes / 2, centres + sizes / 2
    # finger 1 at -y, finger 2 at +y, inner faces exactly at +-w/2
    assert hi[0, 1] == pytest.approx(-w / 2) and lo[1, 1] == pytest.approx(w / 2)
    # the contacts (tool origin) lie on the finger, pad_from_tip back from the tip
    assert hi[0, 2] == pytest.approx(g.pad_from_tip) and lo[0, 2] < 0 < hi[0, 2]
    # the palm sits right behind the fingers and spans them; the flange is at its back
    assert hi[2, 2] == pytest.approx(lo[0, 2])
    assert lo[2, 1] <= lo[0, 1] and hi[2, 1] >= hi[1, 1]
    assert lo[2, 2] == pytest.approx(-g.flange_offset)
    assert g.tool_M_flange()[2, 3] == pytest.approx(-g.flange_offset)


def test_sweep_extends_boxes_backwards_only():
    g = Gripper()
    s0, c0 = g.boxes(0.04)
    s1, c1 = g.boxes(0.04, sweep=0.05)
    hi0, hi1 = c0 + s0 / 2, c1 + s1 / 2
    lo0, lo1 = c0 - s0 / 2, c1 - s1 / 2
    np.testing.assert_allclose(hi1, hi0)
    np.testing.assert_allclose(lo1[:, 2], lo0[:, 2] - 0.05)
    np.testing.assert_allclose(lo1[:, :2], lo0[:, :2])


def test_box_corners_follow_the_pose():
    g = Gripper()
    m = np.eye(4)
    m[:3, :3] = np.diag([1.0, -1.0, -1.0])  # approach straight down
    m[:3, 3] = (0.1, 0.2, 0.3)
    c = g.box_corners(np.stack([np.eye(4), m]), 0.04)
    assert c.shape == (2, 3, 8, 3)
    np.testing.assert_allclose(c[1, ..., 0], c[0, ..., 0] + 0.1)
    np.testing.assert_allclose(c[1, ..., 2], 0.3 - c[0, ..., 2])
    # fingertips (tool +z) are the lowest points when approaching downwards
    assert c[1, :2, :, 2].min() == pytest.approx(0.3 - g.pad_from_tip)


def test_opening_for_adds_clearance_and_clips():
    g = Gripper()
    np.testing.assert_allclose(g.opening_for([0.02, 0.2]), [0.02 + g.clearance, g.max_opening])
    with pytest.raises(ValueError, match="width"):
        g.boxes(g.max_opening + 0.01)
