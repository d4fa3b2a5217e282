"""An external controller in the loop: any ROS 2 node that meets docs/contract.md.

``uaman run --controller NAME`` makes the node named NAME the run's controller
(the plant applies its torque only, the recorder records it as the run's);
``--controller-cmd "CMD ..."`` starts the user's process too, on the run's
domain with the run's environment, in a process group of its own (its log in
the run directory), and stops the whole group with the run. Without NAME the
node is found in the graph: the first node, not one of uaman's, that
publishes ``torque``.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path

from uaman_tools.processes import die_with, last_reason

__all__ = ['FIND_TIMEOUT', 'UAMAN_NODES', 'check_name', 'find_controller', 'split_command',
           'start_command']

UAMAN_NODES = ('plant', 'trajectory', 'recorder', 'markers', 'view')
"""Names an external controller may not take: uaman's own nodes of a run (``controller`` is free:
uaman's controller does not run beside an external one)."""

FIND_TIMEOUT = 30.0
"""Seconds the runner waits for the node of a ``--controller-cmd`` without NAME to publish torque."""

_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_]*\Z')


def check_name(name: str) -> str:
    """Return ``name`` if it can name the external controller node; else raise ValueError."""
    if not _NAME.match(name or ''):
        raise ValueError(f'--controller {name!r} is not a ROS 2 node name (a letter, then letters, '
                         'digits or _)')
    if name in UAMAN_NODES:
        raise ValueError(f'--controller {name!r} is the name of one of uaman\'s nodes in the run; '
                         'give your controller another name (--ros-args -r __node:=NAME)')
    return name


def split_command(command: str | Sequence[str]) -> list[str]:
    """Return the command as an argument list (a string is split as a shell would, no shell run)."""
    argv = shlex.split(command) if isinstance(command, str) else list(command)
    if not argv:
        raise ValueError('--controller-cmd: the command is empty')
    return argv


def start_command(command: Sequence[str], *, env: dict[str, str], log: Path,
                  priority: int = 0) -> subprocess.Popen:
    """Start the user's controller process in a group of its own; stdout and stderr go to ``log``.

    It gets SIGINT should the runner die (as uaman's nodes do). ``priority`` > 0: it starts
    under SCHED_FIFO at that priority, as uaman's nodes run in real time (every thread it makes
    inherits it; where not permitted it starts on the default scheduler). Raises ValueError
    when the command cannot be started (not found, not executable).
    """
    in_group = die_with(os.getpid())

    def preexec() -> None:
        in_group()
        if priority:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            except OSError:
                pass  # not permitted: the nodes warn how to permit it (docs/realtime.md)
    with open(log, 'w') as out:
        try:
            return subprocess.Popen(list(command), env=env, stdout=out, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, preexec_fn=preexec)
        except OSError as exc:
            raise ValueError(f'--controller-cmd: cannot start {command[0]!r}: {exc.strerror}') from None


def find_controller(domain: int, *, discovery: str, proc: subprocess.Popen, log: Path,
                    timeout: float = FIND_TIMEOUT, topic: str = '/torque') -> str:
    """Return the name of the node that publishes ``topic`` on ``domain``, not one of uaman's.

    Waits at most ``timeout`` s; RuntimeError (with the command's last log line) when ``proc``
    exits first or no such node appears in time.
    """
    from uaman_ros.ros_common import graph_probe

    with graph_probe(domain, discovery=discovery, name='uaman_find_controller') as node:
        end = time.monotonic() + timeout
        while True:
            names = sorted({i.node_name for i in node.get_publishers_info_by_topic(topic)
                            if 'UNKNOWN' not in i.node_name and i.node_name not in UAMAN_NODES})
            if names:
                return names[0]
            if proc.poll() is not None:
                why = last_reason(log, errors=False)
                raise RuntimeError(f'the controller command exited with code {proc.returncode} before '
                                   f'any node of it published {topic}' + (f': {why}' if why else ''))
            if time.monotonic() > end:
                raise RuntimeError(f'no node of the controller command published {topic} within '
                                   f'{timeout:.0f} s (docs/contract.md: create the torque publisher at '
                                   f'start); its log: {log}')
            time.sleep(0.05)
