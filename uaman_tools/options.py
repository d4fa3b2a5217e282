"""The ``uaman`` command's value types (argparse ``type=``, each a refusal in one line) and its tables."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = ['columns', 'finite']


def finite(*, expect: str, must: str, low: float = 0.0, high: float = math.inf,
           closed: bool = False) -> Callable[[str], float]:
    """Return an argparse type: a finite number above ``low`` (or at it, ``closed``) and at most ``high``.

    ``expect`` names what a non-number should have been ('seconds'), ``must`` what the number
    must be ('a finite number of seconds > 0'); both appear in the refusal with the text given.
    """
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'expected {expect}, got {text[:40]!r}') from None
        if not (math.isfinite(value) and (value >= low if closed else value > low) and value <= high):
            raise argparse.ArgumentTypeError(f'must be {must}, got {text[:40]!r}')
        return value
    return parse


def columns(rows: list[list[str]]) -> list[str]:
    """Return the lines of a text table: ``rows[0]`` the head, underlined; columns as wide as their widest."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ['  '.join(v.ljust(w) for v, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, '  '.join('-' * w for w in widths))
    return lines
