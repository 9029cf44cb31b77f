"""The service config in deploy/ sets a 3 s lease: a hung instance (stopped, not dead) leaves the cell fast.

A killed instance's liveliness token vanishes at once (its link closes); a stopped one keeps its link open
and is only dropped when the router sees no keep-alive for a lease. With zenoh's default lease of 10 s a
controller with a shorter deadline would lose the query to it; the shipped service configs set 3 s.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from graspsearch.bench.cell import Cell

DEPLOY = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"
PREFIX = "test/lease"


def test_a_hung_instance_from_the_deploy_config_leaves_the_cell_within_its_lease(tmp_path):
    text = (DEPLOY / "service.json5").read_text()
    assert "tcp/graspsearch-router:7447" in text
    with Cell(PREFIX, workers=1) as cell:
        conf = tmp_path / "service.json5"
        conf.write_text(text.replace("tcp/graspsearch-router:7447", cell.endpoint))
        hung, live = cell.start("hung", zenoh_file=str(conf)), cell.start("live")
        hung.wait_serving(180)
        live.wait_serving(180)
        controller = cell.client()
        try:
            end = time.monotonic() + 10
            while controller.instances() != ["hung", "live"] and time.monotonic() < end:
                time.sleep(0.02)
            assert controller.instances() == ["hung", "live"]
            t0 = time.monotonic()
            os.kill(hung.proc.pid, signal.SIGSTOP)
            try:
                while "hung" in controller.instances() and time.monotonic() - t0 < 15:
                    time.sleep(0.02)
                gone_after = time.monotonic() - t0
                assert controller.instances() == ["live"]
                # 3 s lease (the default 10 s would take about 9 s): keep-alives are sent 4 times a lease
                assert 1.5 < gone_after < 4.5, gone_after
            finally:
                os.kill(hung.proc.pid, signal.SIGCONT)
        finally:
            controller.close()
