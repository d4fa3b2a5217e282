"""Benchmark the three nodes: each clock mode and executor for a fixed duration.

Run: python bench/bench_nodes.py [--duration 10] [--config config/acrobot.yaml]
Prints step rate, tick-period percentiles, late steps, torque age, the
state-to-torque latency, the lockstep real-time factor and CPU per process.
Asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from uaman_tools.config import load_config
from uaman_tools.runner import run

ROOT = Path(__file__).resolve().parents[1]


def _p(d, key):
    v = (d or {}).get(key)
    return '-' if v is None else f'{v:.2f}'


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--duration', type=float, default=10.0)
    ap.add_argument('--config', default=str(ROOT / 'config' / 'acrobot.yaml'))
    ap.add_argument('--domain', type=int, default=88)
    args = ap.parse_args()
    cfg = load_config(args.config)
    head = (f"{'mode':9} {'layout':9} {'executor':8} {'rate Hz':>8} {'RTF':>6} {'late':>5} "
            f"{'tick p50/p99/max ms':>20} {'age p50/p99 ms':>15} {'lat p50/p99/max ms':>20}  CPU %")
    print(head)
    for mode in ('realtime', 'lockstep'):
        for composed in (False, True):
            for executor in ('events', 'single'):
                os.environ['UAMAN_EXECUTOR'] = executor
                with tempfile.TemporaryDirectory() as tmp:
                    rep = run(cfg, out=Path(tmp), mode=mode, duration=args.duration, composed=composed,
                              domain=args.domain, log=lambda *a: None)
                s = rep.stats
                if not rep.ok or not s:
                    print(f'{mode:9} {"composed" if composed else "processes":9} {executor:8} FAILED: '
                          f'{rep.messages}')
                    continue
                tick, age, lat = s['tick_period_ms'], s['torque_age_ms'], s['state_to_torque_latency_ms']
                cpu = dict(rep.cpu_percent)
                if not composed:
                    cpu['plant'] = s['cpu_percent']
                cpu_s = ', '.join(f'{k} {v:.0f}' for k, v in cpu.items())
                tick_s = f"{_p(tick, 'p50')}/{_p(tick, 'p99')}/{_p(tick, 'max')}"
                age_s = f"{_p(age, 'p50')}/{_p(age, 'p99')}"
                lat_s = f"{_p(lat, 'p50')}/{_p(lat, 'p99')}/{_p(lat, 'max')}"
                print(f"{mode:9} {'composed' if composed else 'processes':9} {executor:8} "
                      f"{s['step_rate_hz']:8.0f} {s['real_time_factor']:6.2f} {s['late_steps']:5d} "
                      f"{tick_s:>20} {age_s:>15} {lat_s:>20}  {cpu_s}", flush=True)
    os.environ.pop('UAMAN_EXECUTOR', None)


if __name__ == '__main__':
    main()
