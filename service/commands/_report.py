"""What the commands share: benchmark values printed and written as JSON, and the common options."""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from typing import Any


def print_values(values: Mapping[str, Any], keys: Iterable[str]) -> None:
    """Print ``key value`` lines in ``keys`` order, floats with four significant digits."""
    keys = list(keys)
    width = max(len(k) for k in keys) + 1
    for k in keys:
        v = values[k]
        print(f"{k:{width}s} {v:.4g}" if isinstance(v, float) else f"{k:{width}s} {v}")


def write_json(path: str | None, obj: Any) -> None:
    """Write ``obj`` to ``path`` as indented JSON with a final newline (nothing when ``path`` is None)."""
    if not path:
        return
    with open(path, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")


def add_heap_arguments(parser) -> None:
    """The options of the benchmarks over simulated heaps: how many, which seed, how many objects each."""
    parser.add_argument("--heaps", type=int, default=20, help="number of random heaps (default 20)")
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as one JSON object")
    parser.add_argument("--seed", type=int, default=0, help="seed of the heaps (default 0)")
    parser.add_argument("--min-objects", type=int, default=4, help="fewest objects per heap (default 4)")
    parser.add_argument("--max-objects", type=int, default=8, help="most objects per heap (default 8)")


def add_local_plan_arguments(parser, drawn: str) -> None:
    """The options of the commands that plan locally and print a plan (``grasp``, ``plan-files``);
    ``drawn`` says what the PNG shows besides the grasps."""
    parser.add_argument("--k", type=int, default=3, help="at most this many grasps (default 3)")
    parser.add_argument("--gripper", metavar="FILE", help="gripper JSON file (default: 85 mm hand)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument("--png", metavar="FILE", help=f"draw {drawn} and the grasps to a PNG")
    parser.add_argument("--out", metavar="FILE", help="save the plan (.json or .msgpack)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the search's random start (default 0)")
    parser.add_argument("--no-arm", action="store_true", help="skip the arm reachability check")
