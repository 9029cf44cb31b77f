"""Shared fixtures: a free loopback port, the simulated views of two heaps, a running grasp service.

The service runs in the test process (its worker pool is spawned, so the pipeline runs in other
processes) and listens on 127.0.0.1 on a free port with multicast and gossip scouting off.
"""

from __future__ import annotations

import io
import logging
import os

import pytest

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


from graspsearch.bench.cell import free_port  # noqa: E402  (the one definition, for the tests too)


@pytest.fixture(scope="session")
def heap_views():
    """{seed: (heap, [RangeView x 3])} for the heaps of seeds 1 and 2 (5 objects each)."""
    from graspsearch.sensors import simulated_views

    return {seed: simulated_views(seed) for seed in (1, 2)}


@pytest.fixture(scope="session")
def library_plans(heap_views):
    """What the library computes on the same views, in this process: {seed: Plan} (k=3, rng seed 0)."""
    import numpy as np

    from graspsearch.pipeline import Planner

    planner = Planner()
    return {
        seed: planner.plan(views, k=3, rng=np.random.default_rng(0))
        for seed, (_, views) in heap_views.items()
    }


class RunningService:
    """A started :class:`service.server.Service` with its endpoint and its captured JSON log lines."""

    def __init__(self, svc, endpoint: str, log_stream: io.StringIO) -> None:
        self.svc = svc
        self.endpoint = endpoint
        self._log = log_stream

    @property
    def instance(self) -> str:
        return self.svc.instance

    def log_lines(self) -> list[dict]:
        import json

        return [json.loads(line) for line in self._log.getvalue().splitlines() if line.strip()]


def start_service(prefix: str = "test/cell", **overrides) -> RunningService:
    """Start an in-process service on a free loopback port (stop it with ``.svc.stop()``)."""
    from service.config import ServiceConfig
    from service.server import Service, json_logger

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = ServiceConfig(
        prefix=prefix, listen=(endpoint,), **{"workers": 1, "instance": f"t{port}", **overrides}
    )
    stream = io.StringIO()
    log = json_logger(f"graspsearch.test.{port}", "info", stream)
    svc = Service(cfg, log=log).start()
    return RunningService(svc, endpoint, stream)


@pytest.fixture(scope="session")
def service():
    """One grasp service for the whole session (1 worker, prefix ``test/cell``, 4 MB message limit; views
    expire after an hour, not the default minute, as the session's tests plan on views published early)."""
    rs = start_service(max_message_bytes=4 * 1024 * 1024, view_max_age_s=3600.0)
    yield rs
    rs.svc.stop()
    logging.getLogger(f"graspsearch.test.{rs.endpoint.rsplit(':', 1)[1]}").handlers.clear()
