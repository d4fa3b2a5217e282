"""Run the chunks of a study: in processes here, or on Dask (a LocalCluster or a user's cluster).

A chunk is a call ``fn(*args)`` of a pure function of plain, picklable data;
``run_chunks`` returns the results in the order of the calls, whatever ran
them, so that a study's results do not depend on where it ran.

scheduler:
    'auto'       a LocalCluster for jobs of at least AUTO_DASK_CHUNKS chunks,
                 this machine's process pool for smaller ones (starting a
                 cluster costs seconds that a small study does not win back);
    'processes'  a concurrent.futures process pool on this machine;
    'local'      a dask.distributed LocalCluster on this machine;
    'ADDRESS'    an existing Dask scheduler, e.g. tcp://host:8786.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from uaman_control.tvlqr import CACHE_ENV

__all__ = ['AUTO_DASK_CHUNKS', 'Progress', 'apply', 'run_chunks', 'shared_gains']

AUTO_DASK_CHUNKS = 16
"""From this many chunks on, scheduler 'auto' starts a LocalCluster."""


def apply(fn: Callable, *args: Any) -> Any:
    """fn(*args): lets one run_chunks mix calls of several functions."""
    return fn(*args)


class Progress:
    """A one-line progress bar over chunks on a stream (stderr); None: silent."""

    def __init__(self, total: int, *, label: str, stream: Any = None, width: int = 30) -> None:
        self.total, self.label, self.stream, self.width = total, label, stream, width
        self.done = 0
        self.t0 = time.perf_counter()

    def step(self) -> None:
        """Count one finished chunk and redraw the bar."""
        self.done += 1
        if self.stream is None:
            return
        n = int(self.width * self.done / max(self.total, 1))
        bar = '#' * n + '.' * (self.width - n)
        self.stream.write(f'\r{self.label}: {self.done}/{self.total} done [{bar}] '
                          f'{time.perf_counter() - self.t0:.0f} s')
        if self.done == self.total:
            self.stream.write('\n')
        self.stream.flush()


@contextmanager
def shared_gains(directory: str | Path | None) -> Iterator[None]:
    """Share the workers' TVLQR gains in ``directory`` during the block, unless $UAMAN_GAIN_CACHE is set."""
    setting = directory is not None and CACHE_ENV not in os.environ
    if setting:
        os.environ[CACHE_ENV] = str(directory)
    try:
        yield
    finally:
        if setting:
            os.environ.pop(CACHE_ENV, None)


def run_chunks(fn: Callable, calls: Sequence[tuple], *, scheduler: str = 'auto',
               workers: int | None = None, progress: Any = True,
               label: str = 'uaman') -> tuple[list, str]:
    """Results of fn(*call) for every call, in order; and a description of what ran them.

    workers: processes of the pool or of the LocalCluster (default: the cores).
    progress: True (stderr), a stream, or False.
    """
    bar = Progress(len(calls), label=label, stream=sys.stderr if progress is True else progress or None)
    workers = workers or os.cpu_count() or 1
    if scheduler == 'auto':
        scheduler = 'local' if len(calls) >= AUTO_DASK_CHUNKS and _has_dask() else 'processes'
    if scheduler == 'processes':
        return _processes(fn, calls, workers, bar), f"{workers} process{'es' if workers > 1 else ''}"
    if scheduler == 'local' or '://' in scheduler or ':' in scheduler:
        return _dask(fn, calls, scheduler, workers, bar)
    raise ValueError(f"scheduler must be 'auto', 'processes', 'local' or a Dask scheduler address "
                     f'such as tcp://host:8786, got {scheduler!r}')


def _has_dask() -> bool:
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        return False
    return True


def _processes(fn, calls, workers: int, bar: Progress) -> list:
    from concurrent.futures import ProcessPoolExecutor, as_completed

    out: list = [None] * len(calls)
    if workers == 1 or len(calls) == 1:
        for i, c in enumerate(calls):
            out[i] = fn(*c)
            bar.step()
        return out
    with ProcessPoolExecutor(max_workers=min(workers, len(calls))) as pool:
        futures = {pool.submit(fn, *c): i for i, c in enumerate(calls)}
        for fut in as_completed(futures):
            out[futures[fut]] = fut.result()
            bar.step()
    return out


def _dask(fn, calls, scheduler: str, workers: int, bar: Progress) -> tuple[list, str]:
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise RuntimeError('scheduler needs dask.distributed: pip install "dask[distributed]"') from None
    cluster = None
    if scheduler == 'local':
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
        where = f'Dask LocalCluster of {workers} workers'
    else:
        try:
            client = Client(scheduler, timeout='10s')
        except OSError as exc:
            raise RuntimeError(f'cannot reach the Dask scheduler {scheduler}: {exc}') from None
        where = f'Dask cluster {scheduler} ({len(client.scheduler_info()["workers"])} workers)'
    try:
        futures = [client.submit(fn, *c, pure=False) for c in calls]
        index = {f.key: i for i, f in enumerate(futures)}
        out: list = [None] * len(calls)
        for fut in as_completed(futures):
            out[index[fut.key]] = fut.result()
            bar.step()
        return out, where
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
