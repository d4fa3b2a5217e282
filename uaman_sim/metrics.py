"""Numbers of a run, the same whether the trace came from a simulation or a bag."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from uaman_sim.trace import Trace

__all__ = ['DIVERGENCE_ERROR', 'SETTLE_THRESHOLDS', 'DivergenceRule', 'RunningMetrics', 'metrics',
           'percentiles']

DIVERGENCE_ERROR = 1.0
"""A run has diverged once any joint's |error| exceeds this (rad), unless configured."""


class DivergenceRule:
    """When a run has diverged: the one rule of simulate, batch and analyze.

    At sample k, in this order: the state is not finite; a joint's
    |q - q_r| exceeds ``bound`` (rad; a missing, NaN reference never counts);
    the torque computed at k is not finite. The run ends at the first such
    sample, which has no applied torque. ``sample``/``torque`` are the rule
    for one sample (plain floats, the single-run loop), ``first`` the same
    rule over arrays of samples (a bag, a batch); a test holds them equal.
    """

    def __init__(self, bound: float = DIVERGENCE_ERROR) -> None:
        self.bound = float(bound)
        self.error_reason = f'|error| > {self.bound} rad'

    def sample(self, x: Sequence[float], r: Sequence[float]) -> str:
        """Return why state x (4,) against reference r (>= 2,) has diverged, '' if not."""
        isfinite = math.isfinite
        if not (isfinite(x[0]) and isfinite(x[1]) and isfinite(x[2]) and isfinite(x[3])):
            return 'non-finite state'
        if abs(x[0] - r[0]) > self.bound or abs(x[1] - r[1]) > self.bound:
            return self.error_reason
        return ''

    @staticmethod
    def torque(u: float) -> str:
        """Return why the torque u (N m) computed at a sample ends the run, '' if it does not."""
        return '' if math.isfinite(u) else 'non-finite torque'

    def first(self, x: np.ndarray, r: np.ndarray, u: np.ndarray | None = None) -> tuple[int | None, str]:
        """Return the first diverged sample and why, or (None, '').

        Args:
            x: states, shape (n, 4) (rad, rad/s).
            r: references, shape (n, >= 2) (rad); NaN where none.
            u: torques computed at samples 0..len(u) - 1, len(u) <= n (N m),
                or None; samples past len(u) have none.
        """
        bad_state = ~np.isfinite(x).all(axis=1)
        with np.errstate(invalid='ignore'):
            bad_error = (np.abs(x[:, :2] - r[:, :2]) > self.bound).any(axis=1)
        bad = bad_state | bad_error
        if u is not None:
            bad[:len(u)] |= ~np.isfinite(u)
        hits = np.flatnonzero(bad)
        if not hits.size:
            return None, ''
        k = int(hits[0])
        return k, ('non-finite state' if bad_state[k] else self.error_reason if bad_error[k]
                   else 'non-finite torque')


def percentiles(values: Sequence[float] | np.ndarray, *, scale: float = 1.0) -> dict[str, float] | None:
    """Return p50, p99, max and mean of the finite values times ``scale``, or None if none."""
    a = np.asarray(values, dtype=float) * scale
    a = a[np.isfinite(a)]
    if a.size == 0:
        return None
    return {'p50': float(np.percentile(a, 50)), 'p99': float(np.percentile(a, 99)),
            'max': float(a.max()), 'mean': float(a.mean())}


SETTLE_THRESHOLDS = (0.01, 0.05)
"""rad: the settling times of the metrics (settling_time_0_01, settling_time_0_05)."""


class RunningMetrics:
    """Tracking, torque and chattering figures of N runs, taken chunk by chunk (rad, N m, s).

    The one implementation of the metrics: ``metrics`` hands it a whole trace as one
    chunk of one run, the batch (uaman_studies.batch) chunks of N runs as they step. Per
    run: max and RMS |e| per joint, max |e| per joint over each window t >= t_from,
    the last sample at or above each settling threshold, peak and RMS of the finite
    torques, and the sign changes of the finite non-zero switch torques.

    Args:
        n: number of runs. windows: name -> t_from (s) (``window_max``).
    """

    def __init__(self, n: int, *, windows: dict[str, float]) -> None:
        self.n = n
        self.windows = dict(windows)
        self.emax = np.full((2, n), -np.inf)
        self.wmax = {k: np.full((2, n), -np.inf) for k in self.windows}
        self.wcount = {k: np.zeros(n, dtype=np.int64) for k in self.windows}
        self.esq = np.zeros((2, n))
        self.last_over = {t: np.full(n, -1, dtype=np.int64) for t in SETTLE_THRESHOLDS}
        self.upeak = np.full(n, -np.inf)
        self.usq = np.zeros(n)
        self.ucount = np.zeros(n, dtype=np.int64)
        self.sign = np.zeros(n)
        self.changes = np.zeros(n, dtype=np.int64)

    def add(self, idx: np.ndarray | slice, ks: np.ndarray, t: np.ndarray, e: np.ndarray, u: np.ndarray,
            sw: np.ndarray | None, nvalid: np.ndarray | None = None) -> None:
        """Take the samples ks (m,) at times t (m,) (s) of the runs idx.

        e: errors (m, 2, n) (rad); u, sw: torques and switch torques (mu, n), mu <= m
        (N m; sw None: none). All m samples count (nvalid None) or the first nvalid[i]
        of run i, and then its first nvalid[i] - 1 torques.
        """
        m, mu = len(ks), len(u)
        a = np.abs(e)
        amax = np.maximum(a[:, 0], a[:, 1])               # (m, n), NaN where either is
        nv: int | np.ndarray = m
        if nvalid is None:
            valid = None
            uu = u[:mu]
            ss = None if sw is None else sw[:mu]
        else:
            rows = np.arange(m)[:, None]
            valid = rows < nvalid[None, :]
            uvalid = rows[:mu] < (nvalid - 1)[None, :]
            nv = nvalid
            a = np.where(valid[:, None], a, -np.inf)
            e = np.where(valid[:, None], e, 0.0)
            uu = np.where(uvalid, u[:mu], np.nan)
            ss = None if sw is None else np.where(uvalid, sw[:mu], np.nan)
        self.emax[:, idx] = np.maximum(self.emax[:, idx], a.max(axis=0))
        self.esq[:, idx] += np.einsum('ijk,ijk->jk', e, e)
        for name, t_from in self.windows.items():
            j0 = int(np.searchsorted(t >= t_from, True))  # t increases: the late rows are j0..
            if j0 >= m:
                continue
            self.wmax[name][:, idx] = np.maximum(self.wmax[name][:, idx], a[j0:].max(axis=0))
            self.wcount[name][idx] += np.maximum(nv - j0, 0)
        self._settling(idx, ks, amax, valid)
        if len(uu):
            if math.isfinite(uu.sum()):
                peak = np.maximum(uu.max(axis=0), -uu.min(axis=0))
                nu: int | np.ndarray = len(uu)
            else:
                fin = np.isfinite(uu)
                peak = np.where(fin, np.abs(uu), -np.inf).max(axis=0)
                uu = np.where(fin, uu, 0.0)
                nu = fin.sum(axis=0)
            self.upeak[idx] = np.maximum(self.upeak[idx], peak)
            self.usq[idx] += np.einsum('ij,ij->j', uu, uu)
            self.ucount[idx] += nu
            if ss is not None and ss.any():
                self._switches(idx, ss)

    def _settling(self, idx: np.ndarray | slice, ks: np.ndarray, amax: np.ndarray,
                  valid: np.ndarray | None) -> None:
        """Move each threshold's last sample with max |e| >= thr to the chunk's last such."""
        for thr in SETTLE_THRESHOLDS:
            if valid is None:
                # the chunk's last sample where it is over there, else looked for only in
                # the runs over somewhere in the chunk
                top, last_row = amax.max(axis=0), amax[-1]
                last = np.where(last_row < thr, -1, ks[-1])
                some = np.flatnonzero(~(top < thr) & (last_row < thr))
                if len(some):
                    rev = ~(amax[::-1, some] < thr)
                    last[some] = ks[-1] - rev.argmax(axis=0)
            else:
                rev = (~(amax < thr) & valid)[::-1]
                last = np.where(rev.any(axis=0), ks[-1] - rev.argmax(axis=0), -1)
            self.last_over[thr][idx] = np.maximum(self.last_over[thr][idx], last)

    def _switches(self, idx: np.ndarray | slice, ss: np.ndarray) -> None:
        """Count the sign changes of the switch torques ss (mu, n).

        Between consecutive non-zero finite signs, carried over chunks.
        """
        carry = self.sign[idx]
        if np.count_nonzero(ss) == ss.size and math.isfinite(ss.sum()):  # every sign is +-1
            neg = np.signbit(ss)
            first = np.where(neg[0], -1.0, 1.0)
            n = np.count_nonzero(neg[1:] != neg[:-1], axis=0) + ((carry != 0.0) & (carry != first))
            self.changes[idx] += n
            self.sign[idx] = np.where(neg[-1], -1.0, 1.0)
            return
        sg = np.sign(ss)
        sg = np.where(np.isfinite(sg), sg, 0.0)
        if not sg.any():
            return
        ext = np.vstack([carry[None, :], sg])
        rows = np.arange(len(ext))[:, None]
        ff = np.maximum.accumulate(np.where(ext != 0.0, rows, 0), axis=0)
        c = np.arange(ext.shape[1])
        prev = ext[ff[:-1], c]
        cur = ext[1:]
        self.changes[idx] += ((cur != 0.0) & (prev != 0.0) & (cur != prev)).sum(axis=0)
        self.sign[idx] = ext[ff[-1], c]

    def settle(self, end: np.ndarray, time_of: Callable[[np.ndarray], np.ndarray],
               diverged: np.ndarray) -> dict[float, np.ndarray]:
        """Threshold -> settling time (s) per run, NaN where none (or diverged).

        end: each run's last sample, shape (N,); time_of: sample indices -> times (s).
        """
        out = {}
        for thr, lo in self.last_over.items():
            after = np.minimum(lo + 1, end)
            st = np.where(lo < 0, time_of(np.zeros_like(lo)), time_of(after))
            out[thr] = np.where(diverged | (lo + 1 > end), np.nan, st)
        return out

    def window_max(self) -> dict[str, np.ndarray]:
        """Name -> max |e| per joint over t >= t_from per run, shape (N, 2); NaN where no sample."""
        return {name: np.where(self.wcount[name][None, :] > 0, v, np.nan).T for name, v in self.wmax.items()}

    def result(self, labels: list[str], end: np.ndarray, time_of: Callable[[np.ndarray], np.ndarray],
               diverged: np.ndarray, reasons: list[str], switch: bool = True) -> list[dict[str, Any]]:
        """One dict per run with the keys of ``metrics`` (plain floats, None where not finite).

        end, time_of, diverged: as ``settle``; reasons: why each run diverged ('' if not);
        switch: False: no switch torques were given (switches_per_second None).
        """
        samples = end + 1
        with np.errstate(invalid='ignore', divide='ignore'):
            rms = np.sqrt(self.esq / samples)
            urms = np.sqrt(self.usq / self.ucount)
        settle = self.settle(end, time_of, diverged)
        t0, t_end = time_of(np.zeros_like(end)), time_of(end)
        duration = (t_end - t0).tolist()
        emax, rmsl = _plain(self.emax.T), _plain(rms.T)
        late, late_n = _plain(self.wmax['after_0_5s'].T), self.wcount['after_0_5s'].tolist()
        s01, s05 = _plain(settle[0.01]), _plain(settle[0.05])
        peak, urmsl, ucount = _plain(self.upeak), _plain(urms), self.ucount.tolist()
        ends, changes, div, t_div = samples.tolist(), self.changes.tolist(), diverged.tolist(), t_end.tolist()
        return [{
            'label': labels[i],
            'samples': ends[i],
            'duration_s': duration[i],
            'max_abs_error': emax[i],
            'max_abs_error_after_0_5s': late[i] if late_n[i] else [None, None],
            'rms_error': rmsl[i],
            'settling_time_0_01': s01[i],
            'settling_time_0_05': s05[i],
            'diverged': div[i],
            'divergence_time': t_div[i] if div[i] else None,
            'divergence_reason': reasons[i] or None,
            'peak_torque': peak[i] if ucount[i] else None,
            'rms_torque': urmsl[i] if ucount[i] else None,
            'switches_per_second': (None if not switch else _plain(changes[i] / duration[i])
                                    if duration[i] > 0 else 0.0),
        } for i in range(self.n)]


def _plain(v: Any) -> Any:
    """Return a float, or an array of floats as lists (shape (N,) or (N, 2)), with None where not finite."""
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, list):
        return [_plain(x) for x in v]
    return v if math.isfinite(v) else None


def metrics(tr: Trace, *, after: float = 0.5) -> dict[str, Any]:
    """Tracking, torque and chattering figures of a trace (rad, N m, s), by RunningMetrics."""
    n = len(tr.t)
    acc = RunningMetrics(1, windows={'after_0_5s': after})
    sw = None if tr.switch is None else tr.switch[:, None]
    acc.add(slice(None), np.arange(n), tr.t, tr.error[:, :, None], tr.u[:, None], sw)
    out = acc.result([tr.label], np.array([n - 1]), lambda k: tr.t[k], np.array([bool(tr.diverged)]),
                     [tr.divergence_reason], switch=tr.switch is not None)[0]
    out['divergence_time'] = tr.divergence_time
    return out
