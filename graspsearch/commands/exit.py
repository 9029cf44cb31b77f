"""The exit codes of every ``graspsearch`` command, in one place.

======  ===================  =========================================================================
code    name                 meaning
======  ===================  =========================================================================
0       ``OK``               done: a plan with grasps, a file written, a benchmark whose checks hold
1       ``NOT_GRASPABLE``    the command ran and the answer is "no grasp" (a plan with status
                             ``not_graspable`` or ``no_objects``); for a benchmark: a check it prints failed
2       ``BAD_INPUT``        the input was refused before any work: a flag, a file, a value (the message
                             names it), or a command not installed in this build
3       ``SERVICE_ERROR``    the service or the network failed: no service reachable, no reply within the
                             deadline, a zenoh session that could not open, an error reply of the service
4       ``INTERNAL_ERROR``   graspsearch's own processing failed on input it had accepted (a bug: the
                             message names the failure, the traceback above it where; report both)
130     ``INTERRUPTED``      stopped with Ctrl-C, or by the reader of its output going away (``| head``)
======  ===================  =========================================================================
"""

from __future__ import annotations

__all__ = [
    "OK",
    "NOT_GRASPABLE",
    "CHECK_FAILED",
    "BAD_INPUT",
    "SERVICE_ERROR",
    "INTERNAL_ERROR",
    "INTERRUPTED",
    "for_plan_status",
]

OK = 0
NOT_GRASPABLE = 1
CHECK_FAILED = NOT_GRASPABLE  #: a benchmark whose printed checks do not all hold (or that lost plans)
BAD_INPUT = 2
SERVICE_ERROR = 3
#: not 1: a script reading 1 as "no grasp" must not take a crash for an answer
INTERNAL_ERROR = 4
INTERRUPTED = 130


def for_plan_status(status: str) -> int:
    """The exit code of a command that printed a plan of ``status`` ("ok", "not_graspable", "no_objects")."""
    return OK if status == "ok" else NOT_GRASPABLE
