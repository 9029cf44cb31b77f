"""`graspsearch serve`: run one service instance until SIGINT or SIGTERM.

The worker pool is started (and every worker has built its planner) before the zenoh session opens;
logs are JSON lines on stderr.

Exit status (:mod:`graspsearch.commands.exit`): 0 after a clean stop (SIGINT, SIGTERM); 2 a bad option or
config (the message names it); 3 the service could not start (the workers, or zenoh: e.g. the port is taken).
"""

from __future__ import annotations

import argparse
import signal
import sys

from graspsearch.commands.exit import BAD_INPUT, OK, SERVICE_ERROR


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
        return BAD_INPUT
    svc = Service(cfg)

    def on_signal(signum, _frame):
        svc.request_stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        svc.start()
    except ValueError as e:
        print(f"graspsearch serve: {e}", file=sys.stderr)
        svc.stop()
        return BAD_INPUT
    except (RuntimeError, OSError) as e:
        print(f"graspsearch serve: {e}", file=sys.stderr)
        svc.stop()
        return SERVICE_ERROR
    except Exception as e:  # zenoh.ZError (e.g. the listen port is taken) and the like
        print(f"graspsearch serve: cannot start: {type(e).__name__}: {e}", file=sys.stderr)
        svc.stop()
        return SERVICE_ERROR
    svc.serve_forever()
    return OK
