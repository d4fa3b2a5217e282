"""Garbage-collector pauses in the loop: the three nodes composed in one process, realtime.

Run: python bench/bench_gc.py [--duration 10] [--config config/acrobot_tvlqr.yaml] [--domain 88]
Counts the collections per generation (gc.callbacks) and their length during
the run, with Python's default collector and with the start-up objects frozen
and the young threshold raised (uaman_ros.realtime.keep_gc_out_of_the_loop,
what the nodes do). Prints figures, asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from uaman_config.config import load_config
from uaman_tools.domains import node_env
from uaman_tools.runner import write_params

ROOT = Path(__file__).resolve().parents[1]

CHILD = r'''
import atexit, gc, json, sys, time
from uaman_ros import realtime, ros_common
out, frozen = sys.argv[1], sys.argv[2] == 'frozen'
if not frozen:
    ros_common.realtime.keep_gc_out_of_the_loop = lambda **kw: None
pauses, t0, loop = [], {}, {}
go = ros_common.go_realtime
def started(*a, **kw):
    res = go(*a, **kw)
    loop['t'] = time.perf_counter()  # the nodes spin from here
    return res
ros_common.go_realtime = started
def cb(phase, info):
    if phase == 'start':
        t0['t'] = time.perf_counter()
    elif loop:
        pauses.append((info['generation'], time.perf_counter() - t0['t']))
gc.callbacks.append(cb)
atexit.register(lambda: open(out, 'w').write(json.dumps(pauses)))
from uaman_tools.composed import main
sys.exit(main(sys.argv[3:]))
'''


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--duration', type=float, default=10.0)
    ap.add_argument('--config', default=str(ROOT / 'config' / 'acrobot_tvlqr.yaml'))
    ap.add_argument('--domain', type=int, default=88)
    args = ap.parse_args()
    cfg = load_config(args.config)
    print(f"{'collector':10} {'gen0':>6} {'gen1':>6} {'gen2':>6} {'pause p50/max ms':>18} {'total ms':>9}")
    for variant in ('default', 'frozen'):
        with tempfile.TemporaryDirectory() as tmp:
            params = write_params(cfg, Path(tmp) / 'p.yaml', mode='realtime', duration=args.duration)
            out = Path(tmp) / 'gc.json'
            subprocess.run([sys.executable, '-c', CHILD, str(out), variant, '--ros-args', '--params-file',
                            str(params)], env=node_env(args.domain), check=True, capture_output=True)
            pauses = json.loads(out.read_text())
        # only while the nodes spin (start-up, imports and gains, collects in both alike)
        n = [sum(1 for g, _ in pauses if g == k) for k in range(3)]
        ms = sorted(d * 1e3 for _, d in pauses)
        p50 = ms[len(ms) // 2] if ms else 0.0
        print(f"{variant:10} {n[0]:6d} {n[1]:6d} {n[2]:6d} {p50:8.3f}/{max(ms, default=0.0):.3f}"
              f" {sum(ms):9.1f}", flush=True)


if __name__ == '__main__':
    main()
