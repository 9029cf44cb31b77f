"""`graspsearch serve`: run one service instance until SIGINT or SIGTERM.

The worker pool is started (and every worker has built its planner) before the zenoh session opens;
logs are JSON lines on stderr.
"""

from __future__ import annotations

import argparse
import signal
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    from service.config import add_arguments

    add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from service.config import from_args
    from service.server import Service

    try:
        cfg = from_args(args)
    except ValueError as e:
        print(f"graspsearch serve: {e}", file=sys.stderr)
        return 2
    svc = Service(cfg)

    def on_signal(signum, _frame):
        svc.request_stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        svc.start()
    except (RuntimeError, ValueError, OSError) as e:
        print(f"graspsearch serve: {e}", file=sys.stderr)
        svc.stop()
        return 1
    except Exception as e:  # zenoh.ZError (e.g. the listen port is taken) and the like
        print(f"graspsearch serve: cannot start: {type(e).__name__}: {e}", file=sys.stderr)
        svc.stop()
        return 1
    svc.serve_forever()
    return 0
