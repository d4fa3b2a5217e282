"""Benchmark what the live view costs the loop: realtime runs without and with --view and a client.

Run: python bench/bench_view.py [--duration 10] [--pairs 3] [--config config/acrobot_tvlqr.yaml]

Alternates ``uaman run CONFIG --mode realtime`` without the view and with
``--view`` and the real Foxglove client connected and subscribed to every
channel (test/support/foxglove_client/client.js, node; install it with
``npm ci --prefix test/support/foxglove_client``), and prints per run: late
steps, watchdog trips, state-to-torque latency p50/p99 (ms), the view's CPU
(% of one core over the plant's loop), the messages the client received, and
the machine's load average at the start. Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

from uaman_config.config import load_config
from uaman_tools.runner import run

ROOT = Path(__file__).resolve().parents[1]
CLIENT = ROOT / 'test' / 'support' / 'foxglove_client' / 'client.js'


def _port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def one(cfg, *, duration: float, view: bool, tmp: Path) -> dict:
    """One realtime run; its row."""
    load = os.getloadavg()[0]
    out = Path(tempfile.mkdtemp(dir=tmp))
    port = _port() if view else None
    client = None
    if view:
        client = subprocess.Popen([shutil.which('node'), str(CLIENT), f'ws://127.0.0.1:{port}',
                                   str(out / 'client.json'), '--seconds', str(duration + 120)])
    rep = run(cfg, out=out / 'run', mode='realtime', duration=duration, record=True, view=port,
              log=lambda *_: None)
    received = None
    if client is not None:
        client.wait(timeout=60)
        got = json.loads((out / 'client.json').read_text())
        received = sum(got['counts'].values())
    s = rep.stats
    lat = s.get('state_to_torque_latency_ms') or {}
    return {'view': view, 'ok': rep.ok, 'late': s.get('late_steps'),
            'trips': (s.get('watchdog') or {}).get('trips'),
            'p50': lat.get('p50'), 'p99': lat.get('p99'), 'view_cpu': rep.cpu_loop_percent.get('view'),
            'plant_cpu': rep.cpu_loop_percent.get('plant'), 'received': received, 'load': load}


def main() -> None:
    """Run the pairs and print the table."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--duration', type=float, default=10.0)
    ap.add_argument('--pairs', type=int, default=3)
    ap.add_argument('--config', default=str(ROOT / 'config' / 'acrobot_tvlqr.yaml'))
    args = ap.parse_args()
    if shutil.which('node') is None or not (CLIENT.parent / 'node_modules').is_dir():
        raise SystemExit('needs node and npm ci --prefix test/support/foxglove_client')
    cfg = load_config(args.config)
    rows = []
    with tempfile.TemporaryDirectory(prefix='bench-view-') as tmp:
        for _ in range(args.pairs):
            for view in (False, True):
                rows.append(one(cfg, duration=args.duration, view=view, tmp=Path(tmp)))
                time.sleep(1.0)
    print(f'{Path(args.config).name}, realtime, {args.duration:g} s per run, recorded')
    print('| run | ok | late steps | watchdog trips | lat p50/p99 (ms) | CPU view / plant (%) '
          '| client messages | load (1 min) |')
    print('|---|---|---|---|---|---|---|---|')

    def f(v, fmt='{:.2f}'):
        return '-' if v is None else fmt.format(v)
    for r in rows:
        print(f"| {'--view + client' if r['view'] else 'no view'} | {r['ok']} | {r['late']} | {r['trips']} | "
              f"{f(r['p50'])}/{f(r['p99'])} | {f(r['view_cpu'], '{:.0f}')} / {f(r['plant_cpu'], '{:.0f}')} | "
              f"{f(r['received'], '{}')} | {r['load']:.1f} |")


if __name__ == '__main__':
    main()
