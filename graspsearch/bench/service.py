"""`graspsearch bench service [--json FILE]`: the service's latency over loopback against the library's.

A service (``graspsearch serve``, its own process, ``--workers`` worker processes, warm) listens on a free
loopback port.  On the views of one simulated heap:

- library_ms_median: ``Planner.plan`` on the views in this process (threads capped as in a worker);
- plan_ms_median, plan_ms_p95: an uncached ``GraspClient.plan`` (a view re-published before each, so the
  revision is new and the same computation runs again);
- overhead_ms_median: plan_ms_median - library_ms_median;
- cached_plan_ms_median: the same request again (answered from the cache);
- plans_per_s: uncached plans per second with one client thread per scene on ``--clients`` distinct scenes;
- view_put_ms_median: ``ViewPublisher.publish`` of one 640 x 480 view (encode + put, congestion BLOCK).

Goal: overhead under 10 ms, a cached plan under 5 ms.  Timings are noisy on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import threading
import time

from ..commands.exit import BAD_INPUT, OK
from ._report import against_service, write_json
from .cell import free_port, percentile, start_service, wait_revision

KEYS = (
    "plan_ms_median",
    "plan_ms_p95",
    "library_ms_median",
    "overhead_ms_median",
    "cached_plan_ms_median",
    "plans_per_s",
    "view_put_ms_median",
)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as one JSON object")
    parser.add_argument("--repeats", type=int, default=15, help="uncached plans, library runs (default 15)")
    parser.add_argument("--cached", type=int, default=50, help="cached plans timed (default 50)")
    parser.add_argument("--workers", type=int, default=2, help="service worker processes (default 2)")
    parser.add_argument(
        "--clients", type=int, default=2, help="concurrent clients, one scene each (default 2)"
    )
    parser.add_argument(
        "--plans-per-client", type=int, default=2, help="uncached plans per client (default 2)"
    )
    parser.add_argument("--seed", type=int, default=1, help="heap seed (default 1)")


def _connect(endpoint: str, prefix: str, inst, timeout_s: float = 120.0):
    from client import GraspClient, NoServiceError

    end = time.monotonic() + timeout_s
    while True:
        try:
            c = GraspClient(endpoints=[endpoint], prefix=prefix)
            if c.instances(wait_s=5.0):
                return c
            c.close()
        except NoServiceError:
            pass
        if inst.proc.poll() is not None or time.monotonic() > end:
            tail = "".join(inst.raw[-20:])
            raise RuntimeError(f"the service did not start (exit {inst.proc.poll()}):\n{tail}")
        time.sleep(0.2)


def run(args: argparse.Namespace) -> int:
    return against_service("service", _run, args)


def _run(args: argparse.Namespace) -> int:
    for name in ("repeats", "cached", "workers", "clients", "plans_per_client"):
        if getattr(args, name) < 1:
            print(f"graspsearch bench service: --{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return BAD_INPUT
    from service.worker import THREAD_ENV

    os.environ.update(THREAD_ENV)  # the library below runs as in a worker: one thread
    import numpy as np

    from client import ViewPublisher
    from graspsearch.pipeline import Planner
    from graspsearch.sensors import simulated_views

    _, views = simulated_views(args.seed)
    prefix = "bench/cell"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    inst = start_service(endpoint, prefix, workers=args.workers, extra=["--log-level", "info"])
    out: dict[str, float] = {}
    try:
        c = _connect(endpoint, prefix, inst)
        pub = ViewPublisher("bench-0", endpoints=[endpoint], prefix=prefix)
        put_ms, plan_ms, worker_ms, lib_ms = [], [], [], []
        planner = Planner()
        planner.plan(views, k=3, rng=np.random.default_rng(0))  # warm this process as the workers are
        rev = 0
        # the library and the service alternate, so both see the same load of a shared machine
        for _ in range(args.repeats):
            for v in views:
                t0 = time.perf_counter()
                pub.publish(v, seq=time.time_ns() // 1000)
                put_ms.append((time.perf_counter() - t0) * 1e3)
            rev += len(views)
            wait_revision(c, "bench-0", rev)
            t0 = time.perf_counter()
            r = c.plan("bench-0", k=3, deadline_s=120)
            plan_ms.append((time.perf_counter() - t0) * 1e3)
            worker_ms.append(r.timings_ms.get("total", 0.0))
            t0 = time.perf_counter()
            planner.plan(views, k=3, rng=np.random.default_rng(0))
            lib_ms.append((time.perf_counter() - t0) * 1e3)
            print(
                f"  service plan {plan_ms[-1]:7.1f} ms (library inside the worker {worker_ms[-1]:6.1f} ms)"
                f"  library here {lib_ms[-1]:7.1f} ms"
            )
        cached = []
        for _ in range(args.cached):
            t0 = time.perf_counter()
            r = c.plan("bench-0", k=3, deadline_s=10)
            cached.append((time.perf_counter() - t0) * 1e3)
            if not r.cached:
                raise RuntimeError("a repeated plan was not answered from the cache")
        # throughput: one client thread per scene, distinct scenes, uncached plans (a new seed each)
        scenes = [f"bench-t{i}" for i in range(args.clients)]
        for s in scenes:
            with ViewPublisher(s, endpoints=[endpoint], prefix=prefix) as p2:
                for v in views:
                    p2.publish(v, seq=time.time_ns() // 1000)
                time.sleep(0.05)
            wait_revision(c, s, len(views))
        errors: list[BaseException] = []

        def client_loop(scene: str) -> None:
            try:
                for j in range(args.plans_per_client):
                    c.plan(scene, k=3, deadline_s=300, seed=1000 + j)
            except BaseException as e:  # reported below
                errors.append(e)

        threads = [threading.Thread(target=client_loop, args=(s,)) for s in scenes]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=600)  # each plan is bounded by its deadline; this only guards the benchmark
        wall = time.perf_counter() - t0
        if any(t.is_alive() for t in threads):
            raise RuntimeError("throughput run did not finish within 600 s")
        if errors:
            raise RuntimeError(f"throughput run failed: {errors[0]!r}")
        out = {
            "plan_ms_median": statistics.median(plan_ms),
            "plan_ms_p95": percentile(plan_ms, 0.95),
            "library_ms_median": statistics.median(lib_ms),
            "overhead_ms_median": statistics.median(plan_ms) - statistics.median(lib_ms),
            "cached_plan_ms_median": statistics.median(cached),
            "plans_per_s": args.clients * args.plans_per_client / wall,
            "view_put_ms_median": statistics.median(put_ms),
            # context, beyond the required keys
            "library_in_worker_ms_median": statistics.median(worker_ms),
            # paired: each service plan minus the library time measured inside the worker for that plan
            "overhead_paired_ms_median": statistics.median(
                p - w for p, w in zip(plan_ms, worker_ms, strict=True)
            ),
            "workers": args.workers,
            "clients": args.clients,
            "repeats": args.repeats,
            "cpus": os.cpu_count(),
        }
        pub.close()
        c.close()
    finally:
        inst.stop()
    # where the time between the service's submit and done goes (from the service's own log)
    rounds = inst.events("plan")
    if rounds:
        trip = statistics.median(r["round_trip_ms"] - r["job_ms"] for r in rounds)
        dec = statistics.median(r["job_ms"] - r["library_ms"] for r in rounds)
        out["pool_transfer_ms_median"] = trip
        out["worker_decode_ms_median"] = dec
        print(f"  pool transfer {trip:.1f} ms, decoding in the worker {dec:.1f} ms (medians of the log)")
    for k in (*KEYS, "overhead_paired_ms_median"):
        print(f"{k:>26}: {out[k]:10.2f}")
    print(
        f"{'goal':>26}: overhead < 10 ms ({out['overhead_ms_median']:.1f}), cached < 5 ms "
        f"({out['cached_plan_ms_median']:.2f}); timings are noisy on a shared machine"
    )
    write_json(args.json, out)
    return OK
