"""Benchmark: what computing new TVLQR gains does to a 1 kHz loop in the same process.

Run: python bench/bench_gain_change.py [--config config/acrobot_tvlqr.yaml] [--seconds 4]

A Python loop on an absolute 1 ms grid (as the plant's timer; the work per
slot is nothing) runs for ``--seconds`` while the gains of the config's law,
with beta changed, are computed (1) nowhere (baseline), (2) in a thread of
this process, (3) in a spawned worker process at nice 10 (what the controller
does in real time, uaman_config.gain_worker.WORKER_NICE). Prints per case: slots missed, wake-up
lateness p50 / p99 / max (ms), and the seconds the gains took. Asserts nothing.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uaman_config.config import gain_reference_from, law_from, load_config  # noqa: E402


def _gains(p: dict) -> float:
    t0 = time.monotonic()
    law_from(p, gain_reference_from(p), plant_integrator=p['integrator'])
    return time.monotonic() - t0


def _nice() -> None:
    os.nice(10)


def _loop(seconds: float, busy) -> dict:
    """Wake every 1 ms on an absolute grid while ``busy()`` runs; lateness statistics."""
    late = []
    t0 = time.monotonic()
    k = 0
    done = busy()
    while time.monotonic() - t0 < seconds:
        k += 1
        deadline = t0 + k * 1e-3
        pause = deadline - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        late.append(time.monotonic() - deadline)
    a = np.asarray(late) * 1e3
    return {'missed': int((a > 1.0).sum()), 'p50': float(np.percentile(a, 50)),
            'p99': float(np.percentile(a, 99)), 'max': float(a.max()), 'gains_s': done()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--config', default=str(ROOT / 'config' / 'acrobot_tvlqr.yaml'))
    ap.add_argument('--seconds', type=float, default=4.0)
    args = ap.parse_args()
    p = dict(load_config(args.config).controller)
    p['beta'] = p['beta'] + 1.0
    os.environ.setdefault('UAMAN_GAIN_CACHE', '')  # no disk cache: every case computes

    def nothing():
        return lambda: 0.0

    def in_thread():
        box = {}
        th = threading.Thread(target=lambda: box.setdefault('s', _gains(p)))
        th.start()
        return lambda: (th.join(), box['s'])[1]

    pool = ProcessPoolExecutor(max_workers=1, initializer=_nice,
                               mp_context=multiprocessing.get_context('spawn'))
    pool.submit(int).result()  # started: the case measures the gains, not the spawn

    def in_process():
        fut = pool.submit(_gains, p)
        return fut.result

    print(f'{args.config}, beta {p["beta"]}: a 1 ms loop for {args.seconds:g} s')
    print(f'{"gains computed":<22} {"missed":>7} {"p50 ms":>7} {"p99 ms":>7} {"max ms":>7} {"gains s":>8}')
    for name, busy in (('nowhere', nothing), ('in a thread', in_thread),
                       ('in a process, nice 10', in_process)):
        r = _loop(args.seconds, busy)
        print(f"{name:<22} {r['missed']:>7} {r['p50']:>7.3f} {r['p99']:>7.3f} {r['max']:>7.1f} "
              f"{r['gains_s']:>8.2f}")
    pool.shutdown()


if __name__ == '__main__':
    main()
