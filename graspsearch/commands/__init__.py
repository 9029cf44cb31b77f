"""The local commands of ``graspsearch``: the library alone, no service (``grasp``, ``plan-files``,
``render``, ``objects``).  Each module defines ``configure(parser)`` and ``run(args) -> int``; the exit
codes of every command are in :mod:`graspsearch.commands.exit`.  Networked commands are in
``service/commands/``, benchmarks in ``graspsearch/bench/``."""
