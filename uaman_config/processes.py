"""Child processes that die with their parent and yield the CPU to it (no ROS: os, ctypes)."""

from __future__ import annotations

import ctypes
import os

__all__ = ['die_with_parent', 'yield_cpu']

_PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int, signum: int) -> None:
    """Have this process get ``signum`` when ``parent`` dies, even by SIGKILL (prctl PDEATHSIG).

    Exits at once if ``parent`` has died already (before the call). Called in a child: a
    node started by the runner, the controller's gains worker.
    """
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signum), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the child outlives its parent
        pass
    if os.getppid() != parent:
        os._exit(1)


def yield_cpu(pid: int, nice: int) -> None:
    """Give process ``pid`` (0: this one) the normal policy (not SCHED_FIFO) and niceness ``nice``."""
    try:
        os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, pid, nice)
    except OSError:
        pass
