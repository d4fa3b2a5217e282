"""Directories of derived results kept between runs (solved transfer plans, TVLQR gains).

Each entry is one file named by a hash of everything it depends on, written
atomically: the trajectory and controller nodes may compute the same entry at
once. No ROS.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ['CACHE_ENV', 'key', 'read_json', 'reference_cache_dir', 'write_atomically']

CACHE_ENV = 'UAMAN_REFERENCE_CACHE'
"""Environment variable: directory of solved transfer plans, or 'off'."""


def reference_cache_dir() -> Path | None:
    """Return where solved plans are kept (None: nowhere).

    $UAMAN_REFERENCE_CACHE ('off' or empty: nowhere), else $XDG_CACHE_HOME/uaman/transfers
    (default ~/.cache/uaman/transfers).
    """
    v = os.environ.get(CACHE_ENV)
    if v is not None:
        return None if v.strip().lower() in ('', 'off', 'none', '0') else Path(v)
    return Path(os.environ.get('XDG_CACHE_HOME') or Path.home() / '.cache') / 'uaman' / 'transfers'


def key(*inputs: str | float) -> str:
    """Hash of strings and numbers (floats exactly, as hex)."""
    text = ','.join(v if isinstance(v, str) else float(v).hex() for v in inputs)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def read_json(path: Path) -> Any:
    """Return the JSON document at path, or None when it is missing or unreadable."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def write_atomically(path: Path, write: Callable[[Path], object]) -> None:
    """``write(tmp)`` to a temporary file beside ``path``, then rename it to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'.{path.stem}.{os.getpid()}.tmp{path.suffix}')
    write(tmp)
    os.replace(tmp, path)
