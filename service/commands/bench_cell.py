"""`graspsearch bench cell [--json FILE]`: a cell on loopback, plans/s with 1 and 2 instances, and a kill.

A ``graspsearch router`` on a free 127.0.0.1 port, service instances (``graspsearch serve --mode client``,
``--workers`` worker processes each) connected to it, and ``--clients`` concurrent controllers (one
``GraspClient`` and zenoh session each, in threads of this process), each on its own simulated heap and
with a new seed per plan, so no plan cache answers.  Three runs of ``--plans`` plans per client:

1. one instance;
2. two instances;
3. two instances, one killed with SIGKILL once half of the run's plans are done.

Printed as a table, and written with ``--json FILE`` as one object: the kill run's numbers at the top level
(``instances, clients, plans, plans_per_s, p50_ms, p99_ms, lost, failover_ms``), every run under ``runs``,
the cores this process may use under ``cores`` and ``speedup_2_vs_1`` (plans_per_s of run 2 over run 1).
The goal of 1.6 times the throughput with two instances needs cores for both: on a machine with fewer
cores than instances x workers the instances share them and the speed-up is capped by the cores.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from service.commands._report import write_json

KEYS = ("instances", "clients", "plans", "plans_per_s", "p50_ms", "p99_ms", "lost", "failover_ms")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as one JSON object")
    parser.add_argument(
        "--clients", type=int, default=4, help="concurrent controllers, one scene each (default 4)"
    )
    parser.add_argument("--plans", type=int, default=6, help="plans per client and run (default 6)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes per instance (default 1)")
    parser.add_argument("--objects", type=int, default=5, help="objects per simulated heap (default 5)")
    parser.add_argument("--deadline", type=float, default=60.0, help="deadline of each plan, s (default 60)")


def cores() -> dict:
    """The cores of this machine and those this process may run on, and the load when measured."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = os.cpu_count() or 1
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {"cpu_count": os.cpu_count(), "usable": usable, "loadavg_1m": round(load[0], 2)}


def _row(label: str, r: dict) -> str:
    return (
        f"{label:<22} {r['instances']:>9} {r['clients']:>7} {r['plans']:>5} {r['plans_per_s']:>11.2f} "
        f"{r['p50_ms']:>8.0f} {r['p99_ms']:>8.0f} {r['lost']:>4} {r['failover_ms']:>11.1f}"
    )


def run(args: argparse.Namespace) -> int:
    for name in ("clients", "plans", "workers", "objects"):
        if getattr(args, name) < 1:
            print(f"graspsearch bench cell: --{name} must be >= 1", file=sys.stderr)
            return 2
    if not args.deadline > 0:
        print("graspsearch bench cell: --deadline must be > 0", file=sys.stderr)
        return 2
    from tqdm import tqdm

    from service.cellbench import Cell, run_clients, summarise, wait_views
    from service.commands.sensors import simulated_views

    info = cores()
    print(
        f"cores: {info['cpu_count']} on the machine, {info['usable']} usable by this process "
        f"(load {info['loadavg_1m']}); {args.workers} worker(s) per instance; timings are noisy when "
        "other work shares the cores",
        flush=True,
    )
    scenes = [f"bench-{i}" for i in range(args.clients)]
    heaps = [simulated_views(100 + i, args.objects)[1] for i in range(args.clients)]
    runs: list[tuple[str, dict]] = []
    with Cell("bench/cell", workers=args.workers) as cell, tqdm(
        total=3 * args.clients * args.plans, desc="plans", unit="plan", file=sys.stderr
    ) as bar:

        def publish_all(names: list[str]) -> None:
            with cell.client() as c:
                for scene, views in zip(scenes, heaps, strict=True):
                    wait_views(c, scene, names, cell.publish(scene, views))

        def one(label: str, n: int, seed0: int, kill: str | None = None) -> None:
            res = run_clients(
                cell,
                scenes,
                args.plans,
                deadline_s=args.deadline,
                seed0=seed0,
                kill=kill,
                kill_after=args.clients * args.plans // 2,
                on_plan=lambda _rec: bar.update(1),
            )
            runs.append((label, summarise(res, n, args.clients)))

        cell.add("bench-a")
        publish_all(["bench-a"])
        one("1 instance", 1, 0)
        cell.add("bench-b")
        publish_all(["bench-a", "bench-b"])  # new revisions on both: nothing cached
        one("2 instances", 2, 100_000)
        one("2 instances, 1 killed", 2, 200_000, kill="bench-a")
    print(
        f"{'run':<22} {'instances':>9} {'clients':>7} {'plans':>5} {'plans_per_s':>11} "
        f"{'p50_ms':>8} {'p99_ms':>8} {'lost':>4} {'failover_ms':>11}"
    )
    for label, r in runs:
        print(_row(label, r))
    one_, two, killed = (r for _, r in runs)
    speedup = two["plans_per_s"] / one_["plans_per_s"] if one_["plans_per_s"] > 0 else float("nan")
    print(
        f"2 instances / 1: {speedup:.2f}x plans per second (goal 1.6x with cores for both: "
        f"{info['usable']} usable core(s) for 2 x {args.workers} worker(s))"
    )
    print(
        f"kill run: {killed['failed_over']} plan(s) failed over from {killed['killed']}, "
        f"lost {killed['lost']}, kill -> last re-send {killed['failover_ms']:.1f} ms, "
        f"kill -> its answer {killed['failover_answer_ms']:.1f} ms"
    )
    out = {k: killed[k] for k in KEYS}
    out.update(
        cores=info,
        workers_per_instance=args.workers,
        plans_per_client=args.plans,
        speedup_2_vs_1=round(speedup, 3),
        measured_at=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        runs=[{"run": label, **r} for label, r in runs],
    )
    write_json(args.json, out)
    if args.json:
        print(f"wrote {args.json}")
    return 0 if all(r["lost"] == 0 for _, r in runs) else 1
