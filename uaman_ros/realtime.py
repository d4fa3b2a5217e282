"""Real-time scheduling of a node's process, as ros2_control's controller manager does it.

ROS-free (os, ctypes). ``enable(priority)`` puts every thread of the calling
process (``/proc/self/task``: the executor's and the middleware's, started
or not yet: threads created later inherit the policy of their creator)
under SCHED_FIFO at ``priority`` and locks its memory (``mlockall``) where
the process is permitted to, and otherwise returns one warning that names
the fix; the process keeps running with the default scheduler then.
``keep_gc_out_of_the_loop`` keeps Python's collector out of the 1 kHz step.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from dataclasses import dataclass, field

__all__ = ['FIX', 'GC_THRESHOLD', 'Result', 'enable', 'keep_gc_out_of_the_loop', 'lock_memory', 'set_fifo',
           'thread_policies']

FIX = ('to permit it, give the user real-time limits (e.g. a `realtime` group: /etc/security/limits.conf '
       'lines "@realtime - rtprio 99" and "@realtime - memlock unlimited", then log in again) or, in '
       'docker, run with --cap-add=sys_nice --ulimit rtprio=99 --ulimit memlock=-1; parameter '
       'priority 0 (uaman run --priority 0) turns this off')
"""How to get the permission (ros2_control's recipe); part of the warning."""

_MCL_CURRENT, _MCL_FUTURE = 1, 2

GC_THRESHOLD = 50_000
"""Allocations between young-generation collections once the loop runs (Python's default: 700)."""


@dataclass
class Result:
    """What ``enable`` did: threads set, memory locked, and the warning ('' when all went through)."""

    priority: int
    threads: int = 0
    locked: bool = False
    errors: list[str] = field(default_factory=list)

    @property
    def warning(self) -> str:
        """The one warning naming what was not applied and how to permit it ('' if all was)."""
        if not self.errors:
            return ''
        what = ('the loop runs with the default scheduler and can fall behind on a busy machine'
                if not self.threads else 'memory not locked: a page fault can delay a step')
        return (f"real-time scheduling SCHED_FIFO priority {self.priority} not fully applied "
                f"({'; '.join(self.errors)}): {what}; {FIX}")


def set_fifo(priority: int) -> tuple[int, str]:
    """SCHED_FIFO at ``priority`` (1..99) for every thread of this process: (threads set, error or '')."""
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= priority <= hi:
        raise ValueError(f'priority must be in {lo}..{hi} for SCHED_FIFO (0: off), got {priority}')
    try:
        tids = sorted(int(t) for t in os.listdir('/proc/self/task'))
    except OSError:
        tids = [0]  # no /proc: the calling thread
    done, error = 0, ''
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            done += 1
        except ProcessLookupError:
            continue  # a thread that ended meanwhile
        except OSError as exc:
            error = f'sched_setscheduler: {exc.strerror or exc}'
            break
    return done, error


def lock_memory() -> str:
    """mlockall(MCL_CURRENT | MCL_FUTURE): no page fault in the loop. '' or the error."""
    libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        return f'mlockall: {os.strerror(ctypes.get_errno())}'
    return ''


def enable(priority: int) -> Result:
    """SCHED_FIFO at ``priority`` for all threads of the process, then its memory locked.

    ``priority`` 0 does nothing. Never raises for a missing permission: the
    Result's ``warning`` says what failed and how to permit it.
    """
    res = Result(priority=priority)
    if priority <= 0:
        return res
    res.threads, fifo_error = set_fifo(priority)
    lock_error = lock_memory()
    res.locked = not lock_error
    res.errors = [e for e in (fifo_error, lock_error) if e]
    return res


def thread_policies(pid: int | str = 'self') -> dict[int, tuple[int, int]]:
    """(policy, priority) of every thread of a process (os.SCHED_* and its rt priority)."""
    out = {}
    for t in os.listdir(f'/proc/{pid}/task'):
        try:
            fields = open(f'/proc/{pid}/task/{t}/stat').read().rsplit(')', 1)[1].split()
        except OSError:
            continue
        out[int(t)] = (int(fields[38]), int(fields[37]))  # stat fields 41 (policy), 40 (rt_priority)
    return out


def keep_gc_out_of_the_loop(*, threshold: int = GC_THRESHOLD) -> None:
    """Move the start-up objects out of the collector's reach (gc.freeze) and collect rarely.

    The loop's messages hold no reference cycles, so what it allocates is freed
    by reference counting; the collector then only walks the young objects,
    ``threshold`` allocations apart instead of Python's 700 (bench: pauses per
    10 s run and their length).
    """
    gc.collect()
    gc.freeze()
    _, g1, g2 = gc.get_threshold()
    gc.set_threshold(threshold, g1, g2)
