"""Waiting for runs and nodes in tests: conditions, background runs, node processes, executors."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

__all__ = ['pid_of', 'run_in_thread', 'spin_until', 'started', 'wait_for']


def wait_for(cond: Callable[[], bool], timeout: float, *, poll: float = 0.02) -> bool:
    """Poll ``cond`` until it holds or ``timeout`` s passed; return its last value."""
    t0 = time.monotonic()
    while not cond() and time.monotonic() - t0 < timeout:
        time.sleep(poll)
    return cond()


def spin_until(ex, cond: Callable[[], bool], timeout: float = 20.0) -> bool:
    """Spin the executor ``ex`` until ``cond`` holds or ``timeout`` s passed; return its last value."""
    t0 = time.monotonic()
    while not cond() and time.monotonic() - t0 < timeout:
        ex.spin_once(timeout_sec=0.01)
    return cond()


def started(log: Path) -> bool:
    """Whether the node writing ``log`` found its peers and started its loop."""
    return log.exists() and 'found; starting' in log.read_text()


def run_in_thread(**kw) -> tuple[threading.Thread, dict]:
    """Start ``uaman_tools.runner.run(**kw)`` in a thread; its report lands in box['report']."""
    from uaman_tools.runner import run

    box: dict = {}
    th = threading.Thread(target=lambda: box.setdefault('report', run(**kw)))
    th.start()
    return th, box


def pid_of(module: str, marker: Path) -> int | None:
    """Return the process running ``python -m module`` with an argument under ``marker``."""
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / 'cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        if module.encode() in cmd and any(str(marker).encode() in c for c in cmd):
            return int(d.name)
    return None
