"""Every benchmark of the project, outside the runtime.

Each module measures with plain functions that return dicts (``measure`` or the like) and carries its own
command line: ``configure(parser)`` and ``run(args) -> int``, registered under ``graspsearch bench`` in
:mod:`graspsearch.cli`.  The service benchmarks (``cell``, ``service``) drive real processes on loopback
through :mod:`client` and the one process helper :mod:`graspsearch.bench.cell`.
"""
