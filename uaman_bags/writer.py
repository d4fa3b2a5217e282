"""Writing a bag while a run goes: topics added on first use, flushed periodically."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos

from uaman_bags.layout import STORAGES, BagError, typestore
from uaman_bags.rosbags_ext import Rosbag2Writer
from uaman_config.files import os_cause

__all__ = ['BagWriter']


class BagWriter:
    """A rosbag2 bag being written: topics added on first use, flushed periodically.

    Args:
        path: the bag directory to create (must not exist).
        storage: ``mcap`` or ``sqlite3``.
        flush_period: seconds of log time between flushes to the file (a
            SIGKILL loses at most this much); 0: only at close.
        keep_going: on an OSError while writing (disk full, ENOSPC), keep its one-line cause in
            ``error`` and drop what follows (``dropped`` counts the messages) instead of raising:
            the recorder then says why it stopped. False: raise BagError with the cause.
    """

    def __init__(self, path: str | Path, *, storage: str = 'mcap', flush_period: float = 1.0,
                 keep_going: bool = False) -> None:
        if storage not in STORAGES:
            raise BagError(f'storage must be one of {list(STORAGES)}, got {storage!r}')
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path} exists already; a bag is never overwritten')
        self.storage = storage
        self._writer = Rosbag2Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        try:
            self._writer.open()
        except OSError as exc:
            raise BagError(f'{self.path}: cannot create the bag: {os_cause(exc)}') from None
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self._period_ns = int(flush_period * 1e9)
        self._last_flush = 0
        self.closed = False
        self.keep_going = keep_going
        self.error: str | None = None
        self.dropped = 0

    def _failed(self, exc: OSError, doing: str) -> None:
        """Keep (keep_going) or raise the cause of a failed write, in one line with its errno name."""
        message = f'{self.path}: cannot {doing} the bag: {os_cause(exc)}'
        if not self.keep_going:
            raise BagError(message) from None
        if self.error is None:
            self.error = message

    def add_topic(self, name: str, msgtype: str, *, offered_qos: Sequence[Qos] = (),
                  msgdef: str | None = None, rihs01: str | None = None) -> None:
        """Register a topic (absolute name); its type from the Jazzy typestore unless given."""
        if name in self._connections:
            return
        kw = {'msgdef': msgdef, 'rihs01': rihs01} if msgdef and rihs01 else {'typestore': typestore()}
        self._connections[name] = self._writer.add_connection(
            name, msgtype, offered_qos_profiles=list(offered_qos), **kw)
        self.counts[name] = 0

    def has_topic(self, name: str) -> bool:
        """Whether a connection for topic ``name`` exists."""
        return name in self._connections

    def write(self, name: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Write one serialized (CDR) message of a registered topic (dropped after a failed write)."""
        if self.error is not None:
            self.dropped += 1
            return
        try:
            self._writer.write(self._connections[name], log_time_ns, data)
        except OSError as exc:
            self._failed(exc, 'write')
            self.dropped += 1
            return
        self.counts[name] += 1
        self.maybe_flush(log_time_ns)

    def flush(self, now_ns: int = 0) -> None:
        """Put everything written so far into the file (survives a SIGKILL)."""
        if self.error is not None:
            return
        try:
            self._writer.flush()
        except OSError as exc:
            self._failed(exc, 'write')
        self._last_flush = now_ns

    def maybe_flush(self, now_ns: int) -> None:
        """Flush if the last flush is older than flush_period (call it when idle)."""
        if self._period_ns and not self.closed and now_ns - self._last_flush >= self._period_ns:
            self.flush(now_ns)

    def set_custom_data(self, key: str, value: str) -> None:
        """Store ``key: value`` in the bag (custom data, kept in its metadata)."""
        self._writer.set_custom_data(key, value)

    def close(self) -> None:
        """Write the summary, footer and metadata.yaml."""
        if not self.closed:
            self.closed = True
            try:
                self._writer.close()
            except OSError as exc:
                self._failed(exc, 'close')


# -- reading ----------------------------------------------------------------------
