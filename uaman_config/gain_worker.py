"""The controller's gain worker: its law, and new gains computed off the caller's loop (no ROS).

As ros2_control keeps a controller's work out of the manager that owns the loop, the controller
node only wires this class to its parameters and a timer:

- ``check_law(values)`` validates a change (its on-set callback): it refuses values no law can be
  built from, with the reason, and builds neither a law nor a reference;
- ``change(values)`` takes an accepted change (its post-set callback): a law without gains, or
  whose gains serve the new values, is built at once (milliseconds); new gains are queued;
- ``poll()`` (from the node's timer) starts the job of the queued changes, hands its law over
  once ready or reports its failure (the old law stays); a job computes the gains in a worker
  process (off the interpreter lock, at ``nice``) while the old law keeps running, then a
  builder thread builds the law from the gain cache the worker filled;
- ``stop()`` kills the worker process whatever it does, so the node stops on the first signal.

Each step returns a LawChange for the node to log. The reference along which the gains are
computed is built only after a change is accepted: in the job, or at start.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import tempfile
import time
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, NamedTuple

from uaman_config.config import GAIN_REFERENCE_KEYS, gain_reference_from, law_from, model_from
from uaman_config.params import check_combinations
from uaman_config.processes import die_with_parent, yield_cpu
from uaman_control.law import Law
from uaman_control.registry import GAIN_LAWS, gains_reusable
from uaman_control.tvlqr import CACHE_ENV, state_weights
from uaman_traj.reference import Reference

__all__ = ['WORKER_NICE', 'GainWorker', 'LawChange', 'check_law']

WORKER_NICE = 10
"""Niceness of the gains' worker in real time (about a tenth of the CPU share of a normal
process beside it; nice 19 starved it for tens of seconds on a loaded machine). In lockstep
it runs at normal priority: the run waits for it."""


_ALONG = tuple(k for k in GAIN_REFERENCE_KEYS if k != 'law') + ('integrator', 'model_error')
"""The keys besides a law's gain keys that its gains depend on: the reference's and the model's."""


def check_law(p: dict[str, Any]) -> None:
    """Refuse (ValueError, with the reason) values no law can be built from; builds no law and no reference.

    The ranges and choices are ParameterSet's; here the combinations, the controller's model
    (``model_error``: one per parameter) and what the gains need besides the reference.
    """
    check_combinations('controller', p)
    model_from(p)
    if p['law'] in GAIN_LAWS:
        state_weights(p['q_weights'])


def _worker_init(nice: int, parent: int) -> None:
    """Make the gains' worker yield the CPU to the loop (again, from inside) and die with the node."""
    yield_cpu(0, nice)
    die_with_parent(parent, signal.SIGTERM)  # also when the controller dies by SIGKILL


def _compute_gains(p: dict[str, Any]) -> float:
    """Worker process: build the law of ``p`` (its gains land in the gain cache); seconds taken."""
    t0 = time.monotonic()
    law_from(p, gain_reference_from(p), plant_integrator=p['integrator'])
    return time.monotonic() - t0


@dataclass
class LawChange:
    """What became of accepted changes ``changed`` (``name=value`` items), for the node to log.

    ``state``: 'started' (new gains computed off the loop, the old law runs), 'ready' (the
    worker's law is the new one; ``gains`` says what they were computed along, ``note`` how long
    the job took) or 'failed' (``error``; the old law runs on).
    """

    changed: list[str]
    state: str
    gains: str = ''
    note: str = ''
    error: str = ''


class _Job(NamedTuple):
    future: Future
    values: dict[str, Any]
    changed: list[str]
    started: float


class GainWorker:
    """The law in use (``law``) and the jobs that compute a new one; see the module docstring.

    ``p``: the start-up values; their law is built here (for a gain law, along its reference).
    ``nice``: the worker process's niceness.
    """

    def __init__(self, p: dict[str, Any], *, nice: int = WORKER_NICE) -> None:
        self.nice = nice
        self.pool: ProcessPoolExecutor | None = None  # the worker process, once started
        self._builder: ThreadPoolExecutor | None = None
        self._job: _Job | None = None
        self._queued: list[str] = []  # changes whose job the next poll starts (once a running one ends)
        self._references: dict[tuple[str, ...], Reference] = {}
        self.values = dict(p)  # the latest accepted values
        self._in_use = dict(p)  # the values of ``law``
        self.law, self.along = self._build(p)  # along: what its gains are along ('' without gains)

    @property
    def busy(self) -> bool:
        """Tell whether an accepted change waits for its gains (the old law runs meanwhile)."""
        return self._job is not None or bool(self._queued)

    def start(self) -> None:
        """Start the worker process (once; a job starts it too).

        Spawning it takes the caller's thread for about 100 ms (a process with
        locked memory and a dozen threads): the node does it before its loop runs,
        so that a change of gains during the run only hands it a job.
        """
        if self.pool is not None:
            return
        if not os.environ.get(CACHE_ENV):  # the worker hands the gains over through this cache
            os.environ[CACHE_ENV] = tempfile.mkdtemp(prefix='uaman-gains-')
        self.pool = ProcessPoolExecutor(max_workers=1, initializer=_worker_init,
                                        initargs=(self.nice, os.getpid()),
                                        mp_context=multiprocessing.get_context('spawn'))
        self._builder = ThreadPoolExecutor(max_workers=1)
        self.pool.submit(os.getpid)  # starts the worker process now: yield its CPU from the
        for pid in list(self.pool._processes or {}):  # start, before its imports
            yield_cpu(pid, self.nice)

    def stop(self) -> None:
        """End the worker process now, whatever it does: the node stops on the first signal.

        A shutdown alone leaves the exit waiting for the worker to read its sentinel, which a
        worker at WORKER_NICE beside busy processes (or stopped) did not do for tens of seconds:
        the runner then killed the controller (-9), its semaphores leaked and a good run failed.
        The gains it may be computing are not needed any more (the cache is written atomically).
        """
        if self.pool is None or self._builder is None:
            return
        procs = list((self.pool._processes or {}).values())
        self.pool.shutdown(wait=False, cancel_futures=True)
        self._builder.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            proc.kill()  # SIGKILL: also a stopped or starved worker
        for proc in procs:
            proc.join(timeout=2.0)
        self.pool = self._builder = None
        self._job, self._queued = None, []

    def change(self, p: dict[str, Any]) -> LawChange | None:
        """Take the accepted values ``p``: their law now, or a job for new gains (None: nothing changed)."""
        changed = [f'{k}={v}' for k, v in p.items() if v != self.values.get(k)]
        if not changed:
            return None
        self.values = dict(p)
        if p['law'] in GAIN_LAWS and (self.busy or not self._reusable(p)):
            self._queued += changed  # the next poll starts the job, once the whole request is in
            return None
        self._job, self._queued = None, []  # a computation still running is outdated
        try:
            law, gains = self._build(p)
        except Exception as exc:  # said; the old law stays
            return LawChange(changed, 'failed', error=str(exc) or type(exc).__name__)
        return self._hand_over(law, p, LawChange(changed, 'ready', gains=gains))

    def poll(self) -> LawChange | None:
        """Start the job of the changes made, hand its law over or say why it failed (None: no news)."""
        if self._job is not None:
            if not self._job.future.done():
                return None
            job, self._job = self._job, None
            if not self._queued:
                return self._result(job)
            self._queued = job.changed + self._queued  # changed again meanwhile: compute the latest
        if not self._queued:
            return None
        changed, self._queued = self._queued, []
        return self._start_job(changed)

    def _result(self, job: _Job) -> LawChange:
        """Hand the ended job's law over, or say why it failed (the old law stays)."""
        try:
            law, gains, seconds = job.future.result()
        except Exception as exc:  # said; the old law stays
            return LawChange(job.changed, 'failed', error=str(exc) or type(exc).__name__)
        return self._hand_over(law, job.values, LawChange(
            job.changed, 'ready', gains=gains, note=f'; gains computed off the loop in {seconds:.2f} s '
            f'({time.monotonic() - job.started:.2f} s after the change)'))

    def _start_job(self, changed: list[str]) -> LawChange:
        """Compute the gains of the latest values in the worker process; the old law runs meanwhile."""
        self.start()
        assert self.pool is not None and self._builder is not None
        p = dict(self.values)
        self._job = _Job(self._builder.submit(self._build_from_worker, self.pool, p), p, changed,
                         time.monotonic())
        return LawChange(changed, 'started')

    def _build_from_worker(self, pool: ProcessPoolExecutor, p: dict[str, Any]) -> tuple[Law, str, float]:
        """Builder thread: (law, gains, s) of the gains from the worker process, the law from its cache.

        Building the law from the cache the worker filled takes tens of ms of
        Python, interleaved with the caller's thread instead of blocking it.
        """
        seconds = pool.submit(_compute_gains, p).result()
        return *self._build(p), seconds

    def _build(self, p: dict[str, Any]) -> tuple[Law, str]:
        """Return the law of ``p`` and, for a gain law, what its gains are along (with the seconds taken)."""
        t0 = time.monotonic()
        reference = self._reference(p) if p['law'] in GAIN_LAWS else None
        law = law_from(p, reference, plant_integrator=p['integrator'])
        if reference is None:
            return law, ''
        return law, (f"{p['law']}: gains along {reference.description} ({len(reference)} samples) "
                     f'in {time.monotonic() - t0:.2f} s')

    def _reference(self, p: dict[str, Any]) -> Reference:
        """Return the gains' reference of ``p``, kept while its keys stay the same."""
        key = tuple(repr(p[k]) for k in GAIN_REFERENCE_KEYS)
        if key not in self._references:
            reference = gain_reference_from(p)
            assert reference is not None  # a gain law's
            self._references = {key: reference}
        return self._references[key]

    def _reusable(self, p: dict[str, Any]) -> bool:
        """Tell whether the gains of the law in use serve the law of ``p`` (no job needed)."""
        return gains_reusable(self._in_use, p) and all(self._in_use[k] == p[k] for k in _ALONG)

    def _hand_over(self, law: Law, p: dict[str, Any], change: LawChange) -> LawChange:
        self.law, self._in_use = law, dict(p)
        return change
