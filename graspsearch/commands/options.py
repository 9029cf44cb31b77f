"""The options commands share: of the local planning commands (``grasp``, ``plan-files``), of those that
read a directory of mesh files (``bench parts``, ``bench heaps``, ``sensors``), and the planner settings
file (``--planner``: ``grasp``, ``plan-files``, ``bench heaps``)."""

from __future__ import annotations


def add_local_plan_arguments(parser, drawn: str) -> None:
    """The options of the commands that plan locally and print a plan (``grasp``, ``plan-files``);
    ``drawn`` says what the PNG shows besides the grasps."""
    parser.add_argument("--k", type=int, default=3, help="at most this many grasps (default 3)")
    parser.add_argument("--gripper", metavar="FILE", help="gripper JSON file (default: 85 mm hand)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument("--png", metavar="FILE", help=f"draw {drawn} and the grasps to a PNG")
    parser.add_argument("--glb", metavar="FILE", help=f"write {drawn}, grippers and axes as glTF")
    parser.add_argument("--out", metavar="FILE", help="save the plan (.json or .msgpack)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the search's random start (default 0)")
    parser.add_argument("--no-arm", action="store_true", help="skip the arm reachability check")
    add_planner_file_argument(parser)


def add_planner_file_argument(parser) -> None:
    """``--planner FILE``: planner settings (:func:`graspsearch.stages.load_planner_overrides`)."""
    parser.add_argument(
        "--planner",
        metavar="FILE",
        help="planner settings: a TOML or JSON file of {stage: {field: value}}, or a service config whose "
        "[planner] table is used (default: the planner's defaults)",
    )


def planner_settings(args) -> dict:
    """The ``Planner`` keywords of ``args.planner`` (none without it); ValueError naming the file."""
    from graspsearch.stages import load_planner_overrides

    return load_planner_overrides(args.planner) if getattr(args, "planner", None) else {}


def add_mesh_dir_arguments(parser, flag: str, help: str) -> None:
    """A directory of mesh files (``flag DIR``; ``help`` says what is made of them) and their unit
    (``--units``, one of :data:`graspsearch.meshfile.UNITS` or ``auto``, default metres)."""
    from graspsearch.meshfile import UNITS

    parser.add_argument(flag, metavar="DIR", help=help)
    units_help = (
        f"the unit of the {flag} files (default m; auto: each file's own, the unit it declares, else m for a "
        "part at most 1 unit across and mm above)"
    )
    parser.add_argument("--units", choices=(*UNITS, "auto"), default="m", help=units_help)
