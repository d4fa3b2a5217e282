"""Memory that grows per step in the plant: the three nodes composed in one process.

Run: python bench/bench_alloc.py [--duration 20] [--mode lockstep] [--config config/acrobot_tvlqr.yaml]
[--domain 88]
Traces the allocations (tracemalloc, from the process's start) and compares a
snapshot taken when the plant starts its loop with one taken when it finishes:
the memory still held at the end that was allocated during the loop, in
uaman's own files (per file and line, top 5) and in the plant's, in bytes per step, and the
process's resident set (VmRSS) at both points. tracemalloc slows every
allocation, so the run may be late on a loaded machine; the figures are
counts of bytes, not of time. Lockstep by default: in real time the traced loop falls behind
and the tracking config diverges within 0.1 s (a run of 99 steps); lockstep records the
torque ages and latencies every step, the tick periods only in real time. Prints figures,
asserts nothing.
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
import atexit, json, sys, tracemalloc
tracemalloc.start(1)
from uaman_ros import plant_node
out, marks = sys.argv[1], {}
def rss():
    for line in open('/proc/self/status'):
        if line.startswith('VmRSS'):
            return int(line.split()[1]) * 1024
def mark(name, node):
    marks[name] = (tracemalloc.take_snapshot(), node.k, rss())
start, finish = plant_node.PlantNode._start, plant_node.PlantNode.finish
def started(self):
    start(self)
    mark('start', self)
def finished(self):
    if not self.finished:
        mark('end', self)
    finish(self)
plant_node.PlantNode._start, plant_node.PlantNode.finish = started, finished
def report():
    (s0, k0, r0), (s1, k1, r1) = marks['start'], marks['end']
    keep = [tracemalloc.Filter(True, '*/uaman_*/*.py')]
    diff = s1.filter_traces(keep).compare_to(s0.filter_traces(keep), 'lineno')
    top = [(str(d.traceback[0]), d.size_diff, d.count_diff) for d in diff[:5]]
    own = ('plant_node.py', 'loop.py', 'timing.py')
    plant = sum(d.size_diff for d in diff if d.traceback[0].filename.endswith(own))
    json.dump({'steps': k1 - k0, 'grown': sum(d.size_diff for d in diff), 'top': top, 'plant': plant,
               'rss': [r0, r1]}, open(out, 'w'))
atexit.register(report)
from uaman_tools.composed import main
sys.exit(main(sys.argv[2:]))
'''


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--duration', type=float, default=20.0)
    ap.add_argument('--config', default=str(ROOT / 'config' / 'acrobot_tvlqr.yaml'))
    ap.add_argument('--domain', type=int, default=88)
    ap.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep')
    args = ap.parse_args()
    cfg = load_config(args.config)
    with tempfile.TemporaryDirectory() as tmp:
        params = write_params(cfg, Path(tmp) / 'p.yaml', mode=args.mode, duration=args.duration)
        out = Path(tmp) / 'alloc.json'
        subprocess.run([sys.executable, '-c', CHILD, str(out), '--ros-args', '--params-file', str(params)],
                       env=node_env(args.domain), check=True, capture_output=True)
        r = json.loads(out.read_text())
    steps = max(r['steps'], 1)
    rss = ' -> '.join(f'{v / 2**20:.1f}' for v in r['rss'])
    print(f"{args.mode}, {r['steps']} steps: {r['grown']} B allocated during the loop and still held in "
          f"uaman's files ({r['grown'] / steps:.1f} B/step); VmRSS {rss} MiB")
    print(f"  of it in the plant's own files (plant_node.py, loop.py, timing.py): {r['plant']} B "
          f"({r['plant'] / steps:.1f} B/step)")
    for where, size, count in r['top']:
        print(f'  {size:+10d} B {count:+7d} blocks  {where}')


if __name__ == '__main__':
    main()
