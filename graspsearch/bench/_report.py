"""What the benchmarks share: values printed and written as JSON, and the options of the heap benchmarks."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Mapping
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


def add_spreads_argument(parser) -> None:
    """``--spreads calibrated|paper``: the quality's spreads, the library's defaults (calibrated on real
    parts) or those first chosen on the paper's four objects (``features.PAPER_QUALITY``)."""
    parser.add_argument(
        "--spreads",
        choices=["calibrated", "paper"],
        default="calibrated",
        help="the quality's spreads: the defaults (calibrated on real parts) or those first chosen on the "
        "paper's objects",
    )


def add_heap_arguments(parser) -> None:
    """The options of the benchmarks over simulated heaps: how many, which seed, how many objects each."""
    parser.add_argument("--heaps", type=int, default=20, help="number of random heaps (default 20)")
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as one JSON object")
    parser.add_argument("--seed", type=int, default=0, help="seed of the heaps (default 0)")
    parser.add_argument("--min-objects", type=int, default=4, help="fewest objects per heap (default 4)")
    parser.add_argument("--max-objects", type=int, default=8, help="most objects per heap (default 8)")


def add_object_arguments(parser, no_builtin_help: str) -> None:
    """The options that name the object set of the benchmarks over real parts: a directory of mesh files,
    their unit, and whether our own kinds join them (``no_builtin_help`` says what leaving them out does)."""
    from ..commands.options import add_mesh_dir_arguments

    add_mesh_dir_arguments(
        parser,
        "--objects",
        "directory of mesh files, any type `grasp` reads; bodies that are not convex are cut into convex "
        "pieces for the physics engine (default: ../shared/objects beside the repo, when present)",
    )
    parser.add_argument("--no-builtin", action="store_true", help=no_builtin_help)


class _NoBar:
    """Stands in for a tqdm bar when tqdm (the ``bench`` extra) is not installed: no output."""

    def __init__(self, iterable=None, *args, **kwargs) -> None:
        self.iterable = iterable

    def __iter__(self):
        return iter(self.iterable)

    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc) -> None:
        pass


def progress(*args: Any, **kwargs: Any):
    """A tqdm progress bar (same arguments) when the ``bench`` extra is installed, else one that prints
    nothing: tqdm is imported here, when a benchmark runs, and nowhere else."""
    try:
        from tqdm import tqdm
    except ImportError:
        return _NoBar(*args, **kwargs)
    return tqdm(*args, **kwargs)


def against_service(name: str, body: Callable[[Any], int], args: Any) -> int:
    """``body(args)`` of a benchmark that runs a service: a failure of the service or of starting it (no
    reply, an instance that did not come up) is one line on stderr and exit code 3, not a traceback."""
    import sys

    from client.errors import GraspSearchError

    from ..commands.exit import SERVICE_ERROR

    try:
        return body(args)
    except (GraspSearchError, RuntimeError, TimeoutError) as e:
        print(f"graspsearch bench {name}: {type(e).__name__}: {e}", file=sys.stderr)
        return SERVICE_ERROR
