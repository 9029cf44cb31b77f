"""The client against the real service: the status of every instance with one wildcard query."""

from __future__ import annotations

import time

import numpy as np

from client import GraspClient, ViewPublisher
from client.protocol import StatusReply

PREFIX = "test/cell"


def test_status_of_every_instance_names_the_views_each_holds(service):
    depth = np.full((48, 64), 0.8, np.float32)
    with ViewPublisher("status-all", "cam", endpoints=[service.endpoint], prefix=PREFIX) as pub:
        sent = [pub.publish(depth, 60.0, 60.0, 31.5, 23.5, np.eye(4)) for _ in range(2)]
        time.sleep(0.1)
    with GraspClient(endpoints=[service.endpoint], prefix=PREFIX) as c:
        end = time.monotonic() + 10
        while time.monotonic() < end:
            got = c.status("status-all", timeout_s=5)
            if got and got[0].revision >= 2:
                break
            time.sleep(0.05)
        assert [type(s) for s in got] == [StatusReply] and got[0].instance == service.instance
        assert [(v.sensor, v.seq, v.shape) for v in got[0].views] == [("cam", sent[-1], (48, 64))]
        # an instance that holds no view of a scene answers too: revision 0, nothing held
        (none,) = c.status("never-published", timeout_s=5)
        assert (none.instance, none.revision, none.views) == (service.instance, 0, ())
