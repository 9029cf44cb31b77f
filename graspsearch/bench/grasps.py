"""Benchmark of the whole pipeline on simulated heaps, with an independent collision check.

For each heap (4-8 random objects, the default three-sensor rig, the default gripper and arm) the planner
runs from the range views to grasps for the selected object. Every returned grasp is then checked again,
independently of :mod:`graspsearch.collision`: against the GROUND-TRUTH meshes (not the reconstruction)
with trimesh's collision manager, the gripper at the grasp pose and at poses every ``step`` metres along
the approach from the pre-grasp pose, and every box corner above the base plane. The arm's forward
kinematics at the returned joints is compared with the grasp and pre-grasp poses.
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Callable

import numpy as np
import trimesh

from ..commands.exit import BAD_INPUT, OK
from ..gripper import Gripper
from ..heap import Heap, make_heap
from ..pipeline import Planner
from ..result import REJECT_REASONS, Grasp
from ..sensors import simulate_views
from ._report import add_heap_arguments, print_values, write_json

__all__ = ["independent_collision_free", "configure", "measure", "run", "KEYS"]

#: The keys of the benchmark's JSON object, in order.
KEYS: tuple[str, ...] = (
    "heaps",
    "objects_tried",
    "graspable_fraction",
    "graspable_fraction_rank0",
    "independent_collision_free",
    "ik_pose_error_mm",
    "ms_search",
    "ms_constraints",
    "ms_total",
    "rejected_by_reason",
)


def independent_collision_free(heap: Heap, gripper: Gripper, grasp: Grasp, step: float = 0.002) -> bool:
    """Whether the opened gripper stays clear of the ground-truth heap and the base plane, at the grasp
    pose and at poses ``step`` metres apart along the straight approach from the pre-grasp pose."""
    manager = trimesh.collision.CollisionManager()
    for o in heap.objects:
        manager.add_object(f"object{o.id}", o.mesh)
    sizes, centres = gripper.boxes(grasp.width)
    n = max(int(np.ceil(gripper.pregrasp_distance / step)), 1)
    back = np.linspace(0.0, gripper.pregrasp_distance, n + 1)
    poses = np.repeat(grasp.pose[None], len(back), axis=0)
    poses[:, :3, 3] -= back[:, None] * grasp.pose[:3, 2]
    corners = gripper.box_corners(poses, grasp.width)
    if corners[..., 2].min() < heap.base_z:
        return False
    boxes = [trimesh.creation.box(extents=s) for s in sizes]
    for pose in poses:
        for b, c in zip(boxes, centres, strict=True):
            local = np.eye(4)
            local[:3, 3] = c
            if manager.in_collision_single(b, transform=pose @ local):
                return False
    return True


def measure(
    heaps: int = 20,
    *,
    seed: int = 0,
    n_min: int = 4,
    n_max: int = 8,
    planner: Planner | None = None,
    progress: Callable | None = None,
) -> dict:
    """Plan on ``heaps`` random heaps and return the benchmark's numbers (keys :data:`KEYS`).

    ``progress`` wraps the heap iterator (e.g. ``tqdm``). ``graspable_fraction`` counts heaps with grasps
    for any object the planner tried (the selected one, then up to ``planner.fallback`` next free ones),
    ``graspable_fraction_rank0`` those with grasps for the selected object itself (what the fallback
    adds is the difference). Times are medians per heap, milliseconds;
    ``ik_pose_error_mm`` is the largest tool-position error of the forward kinematics at the returned
    joints (grasp and pre-grasp) over all grasps; ``rejected_by_reason`` sums over all heaps.
    """
    if heaps < 1:
        raise ValueError(f"heaps must be >= 1, got {heaps}")
    planner = planner if planner is not None else Planner()
    it = range(heaps) if progress is None else progress(range(heaps))
    tried = graspable = rank0 = n_grasps = free = 0
    ik_err = 0.0
    ms = {"search": [], "constraints": [], "total": []}
    rejected = dict.fromkeys(REJECT_REASONS, 0)
    for h in it:
        rng = np.random.default_rng([seed, h])
        heap = make_heap(int(rng.integers(n_min, n_max + 1)), rng)
        views = [v for v, _ in simulate_views(heap, rng)]
        plan = planner.plan(views, k=1, rng=rng)
        for key in ms:
            ms[key].append(plan.timings_ms.get(key, 0.0))
        for r in REJECT_REASONS:
            rejected[r] += int(plan.rejected.get(r, 0))
        if plan.status == "no_objects":
            continue
        tried += 1
        graspable += plan.status == "ok"
        # the planner tries the selected object (rank 0) first: grasps for it mean no fallback was needed
        rank0 += plan.status == "ok" and plan.target == plan.objects[0].id
        for g in plan.grasps:
            n_grasps += 1
            free += independent_collision_free(heap, planner.gripper, g)
            if planner.arm is not None:
                for q, pose in ((g.joints, g.pose), (g.pregrasp_joints, g.pregrasp)):
                    err = np.linalg.norm(planner.arm.fk(q)[:3, 3] - pose[:3, 3])
                    ik_err = max(ik_err, 1e3 * float(err))
    return {
        "heaps": heaps,
        "objects_tried": tried,
        "graspable_fraction": graspable / tried if tried else 0.0,
        "graspable_fraction_rank0": rank0 / tried if tried else 0.0,
        "independent_collision_free": free / n_grasps if n_grasps else 0.0,
        "ik_pose_error_mm": ik_err,
        "ms_search": statistics.median(ms["search"]),
        "ms_constraints": statistics.median(ms["constraints"]),
        "ms_total": statistics.median(ms["total"]),
        "rejected_by_reason": rejected,
    }


# ---- the command line: `graspsearch bench grasps` ----


def configure(parser: argparse.ArgumentParser) -> None:
    add_heap_arguments(parser)
    parser.add_argument("--q-min", type=float, default=None, help="accept optima from this q (default 0.95)")
    parser.add_argument(
        "--fallback",
        type=int,
        default=2,
        help="next free objects tried when the selected one fails (default 2)",
    )


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from graspsearch.pipeline import Planner
    from graspsearch.search import TabuParams

    from ._report import progress as tqdm

    if args.heaps < 1 or args.fallback < 0 or not 1 <= args.min_objects <= args.max_objects:
        print("bench grasps: need --heaps >= 1, --fallback >= 0, 1 <= --min-objects <= --max-objects")
        return BAD_INPUT
    tabu = TabuParams() if args.q_min is None else replace(TabuParams(), q_min=args.q_min)
    res = measure(
        args.heaps,
        planner=Planner(tabu=tabu, fallback=args.fallback),
        seed=args.seed,
        n_min=args.min_objects,
        n_max=args.max_objects,
        progress=lambda it: tqdm(it, desc="heaps", unit="heap"),
    )
    print_values(res, KEYS)
    write_json(args.json, {k: res[k] for k in KEYS})
    return OK
