"""``graspsearch bench hostile`` in small: the attacks of issue 13 against a real service on loopback, and
proof that the harness measures what it says (it sees lost views, an unplannable scene, a callback that an
oversized put reaches and the memory that costs, where the protection is missing)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import textwrap
import time

import pytest

from graspsearch import cli
from graspsearch.bench import hostile
from graspsearch.bench.cell import CHILD_ENV, free_port


def bench_args(*argv: str) -> argparse.Namespace:
    """The benchmark's own parse of ``argv`` (as ``graspsearch bench hostile ARGV`` would give it)."""
    return cli.build_parser(["bench", "hostile", *argv]).parse_args(["bench", "hostile", *argv])


SMALL = ("--sensors", "60", "--scenes", "300", "--burst", "20", "--big-puts", "4", "--big-mb", "150",
         "--ordinary", "1")


def test_the_attacks_in_small_leave_a_service_that_survives_and_plans():
    only = ["one_more_sensor", "seq_lockout", "many_sensors", "many_scenes", "abandoned_burst",
            "override_bounds", "oversize_put", "long_names"]
    args = bench_args(*SMALL, *(a for name in only for a in ("--only", name)))
    out = hostile.run_attacks(args)
    json.dumps(out)  # one JSON object
    assert set(hostile.KEYS) <= set(out)
    assert out["attacks"] == len(only) == out["survived"]
    assert out["plannable_after_each"] == dict.fromkeys(only, True)
    assert out["passed"] == dict.fromkeys(only, True), {k: v for k, v in out["detail"].items()
                                                         if not v["passed"]}
    assert out["lost_valid_views"] == 0 and out["valid_views_published"] >= 3 * (len(only) + 2)
    d = out["detail"]
    assert d["one_more_sensor"]["refused"] == {"too_many_sensors": 1}
    assert d["many_sensors"]["sensors_held"] <= 3 and d["many_sensors"]["status_decodes"]
    assert 0 < d["many_scenes"]["store_files"] <= d["many_scenes"]["max_views"]
    oversize = d["oversize_put"]
    assert oversize["reached_service"] == {} and oversize["errors_published"] == 0
    assert oversize["rss_peak_mb"] - oversize["rss_before_mb"] < 2 * oversize["limit_mb"] + 64
    assert all(a["outcome"].startswith("refused invalid_field plan_request.")
               for a in d["override_bounds"]["answers"])
    assert d["long_names"]["errors_published"] == 2 and d["long_names"]["undecodable"] == 0
    assert out["max_rss_mb"] > 0 and out["max_fds"] > 0
    assert out["ms_plan_after_burst"] is not None
    assert out["goals"]["survived == attacks"] and out["goals"]["lost_valid_views == 0"]


def test_the_harness_sees_lost_views_and_an_unplannable_scene_on_a_broken_config(tmp_path):
    """A service whose views expire at once (a deliberately broken config): the harness must count every
    real view as lost and the ordinary plan as failed."""
    config = tmp_path / "broken.json"
    config.write_text(json.dumps({"view_max_age_s": 0.001}))
    h = hostile.Harness(bench_args("--config", str(config)), str(tmp_path))
    try:
        assert h.publish_real(timeout_s=3.0) is False
        assert h.lost == 3 and h.published == 3
        assert {v["sensor"] for v in h.lost_views} == {v.sensor_id for v in h.views}
        ok, _, outcome = h.ordinary_plan(deadline_s=5.0, republish=False)
        assert not ok and "UnknownSceneError" in outcome
        assert h.alive()  # the service itself is fine: only the scene is not plannable
    finally:
        h.close()


def test_the_harness_sees_an_oversized_put_reach_an_unprotected_session_and_its_memory_grow(tmp_path):
    """The same puts as ``oversize_put`` against a session with zenoh's default limit (1 GiB): each reaches
    the callback, and the sampler sees the memory it costs; against the service's limit, neither."""
    port = free_port()
    script = textwrap.dedent(f"""
        import json, sys, time, zenoh
        c = zenoh.Config()
        c.insert_json5("mode", '"peer"')
        c.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:{port}"]))
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("scouting/gossip/enabled", "false")
        if sys.argv[1] != "default":
            c.insert_json5("transport/link/rx/max_message_size", sys.argv[1])
        s = zenoh.open(c)
        sub = s.declare_subscriber("t/**", lambda smp: print(len(smp.payload.to_bytes()), flush=True))
        print("ready", flush=True)
        time.sleep(120)
    """)
    import zenoh

    from client.client import zenoh_config

    reached: dict[str, list[int]] = {}
    growth: dict[str, float] = {}
    for limit in ("default", str(hostile.message_limit())):
        proc = subprocess.Popen([sys.executable, "-c", script, limit], stdout=subprocess.PIPE, text=True,
                                env=dict(os.environ, **CHILD_ENV))
        try:
            assert proc.stdout.readline().strip() == "ready"
            sampler = hostile.Sampler(proc.pid)
            session = zenoh.open(zenoh_config(endpoints=[f"tcp/127.0.0.1:{port}"]))
            time.sleep(0.3)
            base, _ = sampler.window()
            big = bytes(100_000_000)
            for _ in range(2):
                session.put("t/x", big, congestion_control=zenoh.CongestionControl.BLOCK)
            session.put("t/x", b"small", congestion_control=zenoh.CongestionControl.BLOCK)
            got = []
            while not got or got[-1] != 5:  # the small put comes last: everything before it has arrived
                got.append(int(proc.stdout.readline()))
            time.sleep(0.3)
            peak, _ = sampler.window()
            sampler.stop()
            session.close()
            reached[limit], growth[limit] = got, peak - base
        finally:
            proc.kill()
            proc.wait(10)
    unprotected, protected = reached["default"], reached[str(hostile.message_limit())]
    assert unprotected == [100_000_000, 100_000_000, 5] and protected == [5]
    assert growth["default"] > 100  # MB: at least one whole message was reassembled and handed over
    assert growth[str(hostile.message_limit())] < 2 * hostile.message_limit() / 2**20 + 64


def test_goals_say_which_is_missed():
    base = {"attacks": 3, "survived": 3, "plannable_after_each": {"a": True, "b": True, "c": True},
            "lost_valid_views": 0, "ms_plan_after_burst": 500.0, "ms_plan_ordinary": 300.0}
    assert all(hostile.goals(base).values())
    assert hostile.goals(base | {"ms_plan_after_burst": 601.0}) == {
        "survived == attacks": True, "plannable after each": True, "lost_valid_views == 0": True,
        "ms_plan_after_burst <= 2 x ms_plan_ordinary": False}
    assert not hostile.goals(base | {"survived": 2})["survived == attacks"]
    assert not hostile.goals(base | {"plannable_after_each": {"a": True, "b": False}})["plannable after each"]
    assert not hostile.goals(base | {"lost_valid_views": 1})["lost_valid_views == 0"]


def test_an_unknown_attack_is_named():
    with pytest.raises(ValueError, match="no_such_attack"):
        hostile.run_attacks(bench_args("--only", "no_such_attack"))
