"""Benchmark: microseconds per law evaluation and per plant step, fast vs matrix form.

Run: python bench/bench_step.py [--n 20000]
Prints figures; asserts nothing (the machines are shared and noisy).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from uaman_control import make_law
from uaman_sim import Plant, make_model


def _best_of(fn, n: int, repeats: int = 5) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(n)
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--n', type=int, default=20000)
    args = ap.parse_args()
    print(f"{'model':8} {'what':18} {'fast (us)':>10} {'matrix (us)':>12} {'ratio':>6}")
    for name, gains in (('acrobot', (30.0, 15.0)), ('planar', (7.0, 25.0))):
        model = make_model(name)
        law = make_law(model, law='paper', gamma=gains[0], alpha=gains[1], eta=1.0)
        x = [0.5, 2.9, 0.1, -0.2]
        r = [0.3, 2.5, 0.0, 0.0, -4.4, 8.8, 0.0]

        def law_fast(n):
            for k in range(n):
                law.torque(k, x, r)

        def law_matrix(n):
            for k in range(n):
                law.torque_matrix(k, x, r)

        for integ in ('euler', 'rk4'):
            plant = Plant(model, integrator=integ, dt=1e-3, state=x)

            def step_fast(n):
                plant.state = tuple(x)
                for _ in range(n):
                    plant.step(0.01)

            def step_matrix(n, integ=integ):
                s = np.array(x)
                f = plant.derivative_matrix
                dt = 1e-3
                for _ in range(n):
                    if integ == 'euler':
                        s = s + dt * f(s, 0.01)
                    else:
                        k1 = f(s, 0.01)
                        k2 = f(s + dt / 2 * k1, 0.01)
                        k3 = f(s + dt / 2 * k2, 0.01)
                        k4 = f(s + dt * k3, 0.01)
                        s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

            f_us, m_us = _best_of(step_fast, args.n), _best_of(step_matrix, args.n // 4)
            print(f'{name:8} {"plant step " + integ:18} {f_us:10.2f} {m_us:12.2f} {m_us / f_us:6.1f}')
        f_us, m_us = _best_of(law_fast, args.n), _best_of(law_matrix, args.n // 4)
        print(f'{name:8} {"paper law":18} {f_us:10.2f} {m_us:12.2f} {m_us / f_us:6.1f}')


if __name__ == '__main__':
    main()
