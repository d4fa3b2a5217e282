"""Bounded timing samples for the loop's statistics (no ROS).

The plant records, per step, its tick period, the age of the torque applied
and the state-to-torque latency. A growing array costs memory every step (8
bytes a sample, three samples a step) and, when it grows, a reallocation
inside the step. ``Samples`` holds them in a buffer allocated once, for the
run's planned length: its percentiles are numpy's of every sample, exactly
as before. Only a run that outlasts the buffer (a run until stopped, or
more samples than planned) goes on in a fixed log-spaced histogram (allocated
once, when the buffer is full, with every sample so far moved into it): its
counts stay exact, its max and mean too, and p50/p99 are then the centre of
the bin that holds them (``BINS_PER_DECADE``: within 1.2 % of the exact value),
marked ``binned`` in the report.
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Iterator
from typing import Any

import numpy as np

from uaman_sim.metrics import percentiles

__all__ = ['BINS_PER_DECADE', 'HISTOGRAM_RANGE', 'Samples', 'Throttle', 'capacity_for']

BINS_PER_DECADE = 100
"""Histogram bins per factor of 10 (bin width 2.3 %, centre within 1.2 % of any value in it)."""

HISTOGRAM_RANGE = (1e-7, 1e3)
"""Values (s) the histogram resolves; below: the first bin, above: the last (max stays exact)."""

UNTIL_STOPPED = 600.0
"""Seconds of samples kept exactly by a run without a planned duration (a run until stopped)."""


def capacity_for(*, duration: float, dt: float) -> int:
    """Return the buffer length for a run of ``duration`` s (0: until stopped) at step ``dt`` s.

    The planned steps and 10 % more (the real-time timer may fire a little
    more often than it steps).
    """
    steps = (duration if duration > 0 else UNTIL_STOPPED) / dt
    return int(math.ceil(steps * 1.1)) + 1000


class Samples:
    """Up to ``capacity`` float samples, exact; more of them in a fixed histogram.

    ``add(v)`` allocates nothing (the buffer is preallocated); ``summary(scale)``
    gives p50, p99, max and mean (of every sample, times ``scale``) or None without
    samples.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self._buf = array('d', bytes(8 * self.capacity))
        self.n = 0  # samples added
        self._hist: array | None = None
        self._lo = math.log10(HISTOGRAM_RANGE[0])
        self._bins = int(round((math.log10(HISTOGRAM_RANGE[1]) - self._lo) * BINS_PER_DECADE))
        self._max = -math.inf
        self._sum = 0.0

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, index: Any) -> Any:
        """Return the exact samples, indexed as a numpy array (only while not binned)."""
        return self.values()[index]

    def __iter__(self) -> Iterator[float]:
        return iter(self.values().tolist())

    def add(self, v: float) -> None:
        """One sample (s)."""
        n = self.n
        if n < self.capacity:
            self._buf[n] = v
            self.n = n + 1
        else:
            self._overflow(v)

    @property
    def binned(self) -> bool:
        """More samples than the buffer holds: the percentiles come from the histogram."""
        return self._hist is not None

    def values(self) -> np.ndarray:
        """Return the exact samples, shape (n,) (only while not binned)."""
        if self._hist is not None:
            raise ValueError('more samples than the buffer holds: only the histogram is kept')
        return np.frombuffer(self._buf, dtype=float, count=self.n)

    def _bin(self, v: float) -> int:
        if not v > HISTOGRAM_RANGE[0]:  # also NaN
            return 0
        return min(int((math.log10(v) - self._lo) * BINS_PER_DECADE), self._bins - 1)

    def _overflow(self, v: float) -> None:
        if self._hist is None:  # once: every sample so far into the histogram
            kept = self.values()
            self._hist = array('q', bytes(8 * self._bins))
            self._max = float(kept.max()) if kept.size else -math.inf
            self._sum = float(kept.sum())
            for x in kept.tolist():
                self._hist[self._bin(x)] += 1
        self._hist[self._bin(v)] += 1
        self._sum += v
        if v > self._max:
            self._max = v
        self.n += 1

    def summary(self, scale: float = 1.0) -> dict | None:
        """Return {'p50', 'p99', 'max', 'mean'} of the samples times ``scale``, or None without samples.

        From the histogram, with 'binned': True.
        """
        if self.n == 0:
            return None
        if self._hist is None:
            return percentiles(self.values(), scale=scale)
        counts = np.frombuffer(self._hist, dtype=np.int64)
        cum = np.cumsum(counts)

        def centre(q: float) -> float:
            i = int(np.searchsorted(cum, q / 100.0 * (self.n - 1) + 1))  # the rank's bin
            return 10 ** (self._lo + (i + 0.5) / BINS_PER_DECADE) * scale

        return {'p50': centre(50), 'p99': centre(99), 'max': self._max * scale,
                'mean': self._sum / self.n * scale, 'binned': True}


class Throttle:
    """Log throttling: ``due(key)`` says whether to log now.

    At most once per ``period`` s per key, decided before the message is
    built. rclpy's own ``throttle_duration_sec`` costs about 0.2 ms a call
    here, a fifth of a 1 kHz step, on every call it suppresses.
    """

    def __init__(self, period: float = 1.0) -> None:
        self.period = period
        self._next: dict[str, float] = {}

    def due(self, key: str, now: float | None = None) -> bool:
        """Whether ``key`` may be logged at ``now`` (s; None: monotonic time); if so, start its period."""
        if now is None:
            now = time.monotonic()
        if now < self._next.get(key, -math.inf):
            return False
        self._next[key] = now + self.period
        return True
