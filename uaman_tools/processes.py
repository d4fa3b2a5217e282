"""The nodes as processes: started to die with the runner, their CPU, stopped in steps, signals."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

from uaman_config.processes import die_with_parent

__all__ = ['CPU_HEAD', 'CPU_TAIL', 'HURRIED_WAIT', 'cpu_over', 'cpu_seconds', 'die_with', 'last_reason',
           'signals_hurry', 'stop_process', 'term_as_interrupt', 'wait_for_exit']


CPU_HEAD, CPU_TAIL = 20_000, 200
"""Readings (every 50 ms) of each node's CPU the runner keeps: the first 1000 s, the last 10 s."""


def cpu_over(samples: list[tuple[float, dict[str, float | None]]],
             window: list[float] | None) -> dict[str, float]:
    """Each node's CPU (% of one core) over the part of ``window`` that ``samples`` cover.

    samples: (CLOCK_MONOTONIC s, CPU s per node), in time order; window: the plant's loop
    [start, end] (monotonic s). Uses the first and last samples inside the window (at least
    1 s apart), so start-up (imports, gains) and the stop are left out.
    """
    if not window:
        return {}
    inside = [s for s in samples if window[0] <= s[0] <= window[1]]
    if len(inside) < 2 or inside[-1][0] - inside[0][0] < 1.0:
        return {}
    (t0, c0), (t1, c1) = inside[0], inside[-1]
    return {n: 100.0 * (c1[n] - c0[n]) / (t1 - t0)  # type: ignore[operator]
            for n in c0 if c0[n] is not None and c1.get(n) is not None}


def cpu_seconds(pid: int) -> float | None:
    """Return the CPU seconds (user + system) process ``pid`` used so far, or None when it is gone."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return None


def die_with(parent: int):
    """Return a preexec_fn: the node gets SIGINT when the runner dies, in a process group of its own.

    SIGINT comes even when the runner dies by SIGKILL: the recorder then closes its bag itself.
    With a process group of its own, a Ctrl-C on the terminal reaches the runner only, which
    stops the nodes in order.
    """
    def preexec() -> None:
        os.setpgid(0, 0)
        die_with_parent(parent, signal.SIGINT)
    return preexec


HURRIED_WAIT = 1.0
"""Seconds a node is given per stop step once a second signal hurries the stop."""


def wait_for_exit(proc: subprocess.Popen, timeout: float, hurry: threading.Event | None) -> bool:
    """Wait up to ``timeout`` s for proc to exit, at most HURRIED_WAIT more once ``hurry`` is set.

    True if it did.
    """
    end = time.monotonic() + timeout
    hurried = False
    while proc.poll() is None:
        now = time.monotonic()
        if not hurried and hurry is not None and hurry.is_set():
            hurried, end = True, min(end, now + HURRIED_WAIT)
        if now > end:
            return False
        time.sleep(0.02)
    return True


def stop_process(proc: subprocess.Popen, timeout: float = 10.0, *,
                 hurry: threading.Event | None = None, group: bool = False) -> int | None:
    """Stop proc: SIGINT, then SIGTERM after ``timeout`` s, then SIGKILL; return its exit code.

    ``hurry`` set (a second Ctrl-C) cuts each wait to HURRIED_WAIT (None for the recorder: it
    always gets its time to close). ``group``: signal its whole process group (the user's
    controller command: a command such as ``ros2 run`` or a shell script passes a signal to its
    node only through the group), and kill whatever of the group outlived its leader.
    """
    def send(signum: int) -> None:
        if not group:
            proc.send_signal(signum)
            return
        try:
            os.killpg(proc.pid, signum)
        except (ProcessLookupError, PermissionError):
            pass
    for signum, limit in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0)):
        if proc.poll() is not None:
            break
        send(signum)
        if wait_for_exit(proc, limit, hurry):
            break
    else:
        send(signal.SIGKILL)
        proc.wait()
    if group:
        send(signal.SIGKILL)
    return proc.returncode


def last_reason(log: Path, limit: int = 300, *, errors: bool = True) -> str:
    """Return the node's own words for why it stopped: its last 'error' line (or last line) of its log.

    ``errors=False``: its last non-empty line (a user's process: its words are its own). '' for
    none; cut at ``limit`` characters.
    """
    try:
        lines = [ln.strip() for ln in log.read_text(errors='replace').splitlines() if ln.strip()]
    except OSError:
        return ''
    found = [ln for ln in lines if 'error' in ln.lower()] if errors else []
    line = (found or lines or [''])[-1]
    return line if len(line) <= limit else line[:limit] + '...'


def signals_hurry(hurry: threading.Event, log) -> dict | None:
    """SIGINT and SIGTERM set ``hurry`` (main thread only; returns the old handlers, else None)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        if not hurry.is_set():
            log('stopping faster: the nodes without waiting; the recorder still closes the bag')
        hurry.set()
    return {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}


def term_as_interrupt():
    """SIGTERM raises KeyboardInterrupt, so the run stops its nodes cleanly (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt
    return signal.signal(signal.SIGTERM, handler)
