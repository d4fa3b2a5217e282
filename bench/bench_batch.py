"""Benchmark: run-steps per second of the batch closed loop against the single-run loop.

Run: python bench/bench_batch.py [--sizes 1 100 1000 10000] [--duration 1.0] [--integrator euler]
                                 [--kernels numba numpy]

For each law (paper, tvlqr, tvlqr_smc on the Acrobot study's base config,
config/acrobot_tvlqr.yaml, divergence bound 10 rad) and each batch size N:
N runs from initial errors spread around the paper's drift, stepped
together for ``duration`` s; run-steps/s counts the steps every run made
(a diverged run's up to its divergence). The paper's law runs on each
kernel (``batch_loop(kernel=...)``): numba, the compiled per-run steps of
uaman_studies.kernel (compiled once before the timing; the compile time is
printed), and numpy, the whole-row steps; tvlqr and tvlqr_smc have the
numpy steps only. The single-run figure is
``closed_loop`` in the same process on the same config (the TVLQR gains
computed before either is timed, shared by both). One process, one core;
prints figures and ``uptime`` (the machine is shared), asserts nothing.
The first line is the ceiling that the trig of one Euler step sets
(``trig_ceiling``): the paper law's target of 10 M run-steps per CPU second
is above it on a machine whose libm sin takes more than 25 ns.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import time
from pathlib import Path

import numpy as np

from uaman_config.config import load_config
from uaman_sim.batch import BatchModel
from uaman_sim.compiled import AVAILABLE as kernel_available
from uaman_studies.batch import Runs, simulate_batch
from uaman_studies.simulate import closed_loop

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'acrobot_tvlqr.yaml'
LAWS = {
    'paper': ['controller.law=paper', 'controller.gamma=30.0', 'controller.alpha=15.0',
              'controller.eta=1.0'],
    'tvlqr': ['controller.law=tvlqr'],
    'tvlqr_smc': ['controller.law=tvlqr_smc', 'controller.smc_eta=0.05',
                  'controller.smc_boundary_layer=0.01'],
}


def _runs(cfg, n: int) -> Runs:
    q0 = cfg.make_reference().sample(0)
    c = np.linspace(0.0, 0.3, n)  # initial error c (1, 2) rad, the study's drift direction
    return Runs(initial_state=np.column_stack([q0[0] + c, q0[1] + 2.0 * c,
                                               np.full(n, q0[2]), np.full(n, q0[3])]))


def single_rate(cfg, duration: float) -> tuple[float, float]:
    """Steps per wall and per CPU second of the single-run loop (best of 3)."""
    steps = int(round(duration / cfg.plant['dt']))
    reference = cfg.make_reference()
    law = cfg.make_law(reference)  # gains computed (and cached) here, outside the timing
    wall = cpu = 0.0
    for _ in range(3):
        plant = cfg.make_plant()
        t0, c0 = time.perf_counter(), time.process_time()
        tr = closed_loop(plant, reference, law, steps=steps, bound=cfg.run['divergence_bound'])
        wall = max(wall, (len(tr.t) - 1) / (time.perf_counter() - t0))
        cpu = max(cpu, (len(tr.t) - 1) / max(time.process_time() - c0, 1e-9))
    return wall, cpu


def batch_rate(cfg, n: int, duration: float, kernel: str) -> tuple[float, float]:
    runs = _runs(cfg, n)
    simulate_batch(cfg, Runs(initial_state=runs.initial_state[:1]), duration=0.01,
                   kernel=kernel)  # warm caches
    wall = cpu = 0.0
    for _ in range(2 if n >= 10000 else 3):
        res = simulate_batch(cfg, runs, duration=duration, kernel=kernel)
        wall = max(wall, res.run_steps / res.wall_s)
        cpu = max(cpu, res.run_steps / max(res.cpu_s, 1e-9))
    return wall, cpu


def trig_ceiling(n: int = 1000) -> float:
    """Run-steps per CPU second that the Acrobot's trig alone allows (BatchModel.trig, Euler).

    One Euler step needs sin q1, sin q2, sin(q1 + q2) and cos q2 of each run
    (the law shares the plant's); numpy's float64 sin and cos are libm's
    here (bit for bit, which the 1e-12 equality with the single run needs),
    so no arrangement of the rest of the step can go above this figure.
    """
    x = np.random.default_rng(0).uniform(-4.0, 4.0, (4, n))
    model = BatchModel('acrobot', (1.0, 1.0, 0.5, 1.0, 0.5))
    trig = model.workspaces(n)[0]
    best = math.inf
    for _ in range(5):
        c0 = time.process_time()
        for _ in range(2000):
            model.trig(x, trig)
        best = min(best, (time.process_time() - c0) / 2000)
    return n / best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--sizes', type=int, nargs='+', default=[1, 100, 1000, 10000])
    ap.add_argument('--duration', type=float, default=1.0, help='simulated s per run')
    ap.add_argument('--integrator', choices=('euler', 'rk4'), default='euler')
    ap.add_argument('--laws', nargs='+', default=list(LAWS), choices=list(LAWS))
    ap.add_argument('--kernels', nargs='+', default=['numba', 'numpy'], choices=['numba', 'numpy'],
                    help="the paper law's kernels (numba needs numba installed)")
    args = ap.parse_args()
    print(f'uptime: {subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()}')
    print(f'cores: {os.cpu_count()}; numpy {np.__version__}; integrator {args.integrator}; '
          f'{args.duration:g} s per run at 1 ms')
    print(f'trig alone (sin q1, sin q2, sin(q1 + q2), cos q2; libm through numpy): at most '
          f'{trig_ceiling() / 1e6:.2f} M run-steps per CPU second at N = 1000')
    kernels = list(args.kernels)
    if 'numba' in kernels and not kernel_available:
        print('numba is not installed: the numba rows are left out')
        kernels.remove('numba')
    if 'numba' in kernels:
        cfg = load_config(CONFIG, LAWS['paper'] + [f'/**.integrator={args.integrator}'])
        t0 = time.perf_counter()
        simulate_batch(cfg, Runs(initial_state=_runs(cfg, 1).initial_state), duration=0.01,
                       kernel='numba')
        print(f'numba kernel ready in {time.perf_counter() - t0:.2f} s (compiled, or loaded '
              f'from its cache)')
    print('M run-steps per second of wall time and, in brackets, per CPU second of this process')
    print(f"{'law':10} {'kernel':6} {'N':>6} {'batch':>16} {'single loop':>16} {'speed-up (CPU)':>15}")
    for law in args.laws:
        cfg = load_config(CONFIG, LAWS[law] + [f'/**.integrator={args.integrator}'])
        single, single_cpu = single_rate(cfg, args.duration)
        for kernel in (kernels if law == 'paper' else ['numpy']):
            for n in args.sizes:
                rate, cpu = batch_rate(cfg, n, args.duration, kernel)
                print(f'{law:10} {kernel:6} {n:6d} {rate / 1e6:7.2f} ({cpu / 1e6:6.2f}) '
                      f'{single / 1e6:7.3f} ({single_cpu / 1e6:6.3f}) {cpu / single_cpu:14.1f}x',
                      flush=True)


if __name__ == '__main__':
    main()
