"""The planner's stages as tables of overrides (graspsearch.stages), shared by the service's config and
``bench heaps --planner FILE``."""

from __future__ import annotations

import json

import pytest

from graspsearch.search import TabuParams
from graspsearch.segment import SegmentParams
from graspsearch.stages import PLANNER_STAGES, load_planner_overrides, planner_overrides, stage_class


def test_every_stage_is_a_frozen_parameter_class_and_a_keyword_of_the_planner():
    import inspect

    from graspsearch.pipeline import Planner

    keywords = set(inspect.signature(Planner).parameters)
    for stage in PLANNER_STAGES:
        cls = stage_class(stage)
        assert stage in keywords, stage
        with pytest.raises(AttributeError):  # frozen
            cls().__setattr__(next(iter(cls.__dataclass_fields__)), None)


def test_a_table_becomes_each_stages_parameters_with_integers_and_tuples_as_declared():
    got = planner_overrides({"segment": {"min_object_vertices": 60.0}, "tabu": {"max_iter": 500}})
    assert got == {"segment": SegmentParams(min_object_vertices=60), "tabu": TabuParams(max_iter=500)}
    assert type(got["segment"].min_object_vertices) is int
    assert planner_overrides({}) == {}


@pytest.mark.parametrize(
    "table, message",
    [
        ([], "planner must map stage names"),
        ({"wings": {}}, r"planner\.wings is not a stage"),
        ({"segment": 3}, r"planner\.segment must be a table"),
        ({"segment": {"colour": 1}}, r"planner\.segment\.colour is not a parameter of segment"),
        ({"segment": {"min_object_vertices": 6.5}}, r"segment\.min_object_vertices must be an integer"),
        ({"segment": {"angle_deg": 200.0}}, r"planner\.segment: angle_deg must be in \(0, 180\)"),
        # the planner sets these from the gripper: an override would be ignored, silently
        ({"quality": {"max_opening": 0.02}}, r"quality\.max_opening is set by the planner from the gripper"),
    ],
)
def test_a_bad_table_is_refused_naming_the_setting(table, message):
    with pytest.raises(ValueError, match=message):
        planner_overrides(table)


def test_a_file_is_its_planner_table_or_the_whole_file(tmp_path):
    alone = tmp_path / "small.toml"
    alone.write_text("segment = { min_object_vertices = 60 }\n")
    service = tmp_path / "service.json"
    service.write_text(json.dumps({"workers": 2, "planner": {"segment": {"min_object_vertices": 60}}}))
    want = {"segment": SegmentParams(min_object_vertices=60)}
    assert load_planner_overrides(alone) == load_planner_overrides(service) == want
    broken = tmp_path / "broken.toml"
    broken.write_text("segment = {\n")
    with pytest.raises(ValueError, match=r"broken\.toml: cannot be read as planner settings"):
        load_planner_overrides(broken)
    with pytest.raises(ValueError, match=r"missing\.json: cannot be read"):
        load_planner_overrides(tmp_path / "missing.json")
    bad = tmp_path / "bad.toml"
    bad.write_text("segment = { min_object_vertices = 0 }\n")
    with pytest.raises(ValueError, match=r"bad\.toml: planner\.segment"):
        load_planner_overrides(bad)


def test_bench_heaps_refuses_bad_planner_settings_before_building_a_heap(tmp_path, capsys):
    from graspsearch.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text("segment = { min_object_vertices = 6.5 }\n")
    assert main(["bench", "heaps", "--heaps", "1", "--planner", str(bad)]) == 2
    assert "planner.segment.min_object_vertices must be an integer, got 6.5" in capsys.readouterr().out
