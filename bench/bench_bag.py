"""Benchmark recording and analysis: recorder throughput, writer speed, analysis of a 60 s run.

Run: python bench/bench_bag.py [--messages 40000] [--duration 60] [--config config/acrobot_tvlqr.yaml]

1. Writer alone (no ROS): messages per second uaman_bags.BagWriter
   writes pre-serialized JointState messages, MCAP and sqlite3.
2. Recorder: a recorder process and 1 or 2 publisher processes that send it
   JointState + Float64 messages (as state and torque, QOS_STREAM), paced at
   10 k and 20 k msg/s for 10 s, then as fast as they can; the rate the
   recorder received them at (first to last receive time in the bag), the
   messages lost, how long the publishers waited at the end for the recorder
   to acknowledge the rest, recorder CPU.
3. A lockstep run of ``--duration`` s recorded by ``uaman run`` (default
   60 s of config/acrobot_tvlqr.yaml, a law that tracks), then ``uaman
   analyze`` of its bag, timed by part.
Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def bench_writer(n: int) -> None:
    from uaman_bags import BagWriter, qos, typestore
    ts = typestore()
    js, header, stamp = (ts.types[t] for t in ('sensor_msgs/msg/JointState', 'std_msgs/msg/Header',
                                               'builtin_interfaces/msg/Time'))
    import numpy as np
    raw = ts.serialize_cdr(js(header=header(stamp=stamp(sec=1, nanosec=0), frame_id=''), name=['q1', 'q2'],
                              position=np.zeros(2), velocity=np.zeros(2), effort=np.zeros(2)),
                           'sensor_msgs/msg/JointState')
    for storage in ('mcap', 'sqlite3'):
        with tempfile.TemporaryDirectory() as tmp:
            w = BagWriter(Path(tmp) / 'b', storage=storage)
            w.add_topic('/state', 'sensor_msgs/msg/JointState', offered_qos=[qos(keep_all=True)])
            t0 = time.perf_counter()
            for i in range(n):
                w.write('/state', 1_700_000_000_000_000_000 + i * 1000, raw)
            w.close()
            dt = time.perf_counter() - t0
        print(f'writer {storage:8} {n / dt:10.0f} msg/s ({n} JointState, {len(raw)} B each, with close)')


_PUBLISHER = r'''
import sys, time, rclpy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from uaman_ros.ros_common import QOS_STREAM, deliver, joint_state
rclpy.init()
node = rclpy.create_node(sys.argv[2])
state = node.create_publisher(JointState, 'state', QOS_STREAM)
torque = node.create_publisher(Float64, 'torque', QOS_STREAM)
while not (state.get_subscription_count() and torque.get_subscription_count()):
    time.sleep(0.02)
time.sleep(1.0)
n = int(sys.argv[1])
period = 2.0 / float(sys.argv[3]) if float(sys.argv[3]) > 0 else 0.0  # s per pair
t0 = time.perf_counter()
for k in range(n):
    if period:
        while time.perf_counter() < t0 + k * period:
            pass
    state.publish(joint_state(('q1', 'q2'), k * 1000000, [k, 0.0], [0.0, 0.0], [0.0, 0.0]))
    torque.publish(Float64(data=float(k)))
t1 = time.perf_counter()
ok = deliver([node], timeout=60.0)
print(f'{2 * n / (t1 - t0):.0f} {time.perf_counter() - t1:.3f} {ok}', flush=True)
rclpy.shutdown()
'''


def bench_recorder(n: int, publishers: int, storage: str, domain: int, rate: float = 0.0) -> None:
    """n pairs per publisher, as fast as possible or paced at ``rate`` msg/s per publisher."""
    from uaman_bags import read_bag
    from uaman_tools.domains import node_env
    from uaman_tools.processes import cpu_seconds
    env = node_env(domain)
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'bag'
        rec = subprocess.Popen([sys.executable, '-m', 'uaman_ros.recorder_node', '--ros-args', '-p',
                                f'bag:={bag}', '-p', f'storage:={storage}', '-p', "nodes:=''", '-p',
                                f'stats_file:={tmp}/stats.json'], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        pubs = [subprocess.Popen([sys.executable, '-c', _PUBLISHER, str(n), f'flood{i}', str(rate)], env=env,
                                 stdout=subprocess.PIPE, text=True) for i in range(publishers)]
        cpu0 = None
        while cpu0 is None:
            cpu0 = cpu_seconds(rec.pid)
        t0 = time.monotonic()
        outs = [p.communicate(timeout=600)[0].split() for p in pubs]
        cpu = cpu_seconds(rec.pid)
        wall = time.monotonic() - t0
        rec.send_signal(2)
        rec.wait(60)
        r = read_bag(bag)
        got = sum(len(r.streams[k]) for k in ('state', 'torque'))
        logs = sorted(t for k in ('state', 'torque') for t in r.streams[k].log_ns)
        span = (logs[-1] - logs[0]) / 1e9
        sent = 2 * n * publishers
        pub_rate = sum(float(o[0]) for o in outs)
        waited = max(float(o[1]) for o in outs)
        how = f'paced at {rate:.0f} msg/s' if rate else 'as fast as they can'
        print(f'recorder {storage:8} {publishers} publisher(s) {how}: sent {sent} at {pub_rate:7.0f} msg/s, '
              f'received {got} ({sent - got} lost) at {got / span:7.0f} msg/s, publishers waited '
              f'{waited:.2f} s at the end for acknowledgements, recorder CPU '
              f'{100 * (cpu - cpu0) / wall:.0f} % over {wall:.1f} s')


def bench_run(config: str, duration: float, domain: int) -> None:
    from uaman_bags.analyze import analyze_bag, trace_of
    from uaman_bags import read_bag
    from uaman_config.config import load_config
    from uaman_bags.figures import plot_traces
    from uaman_tools.runner import run
    cfg = load_config(config)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        rep = run(cfg, out=Path(tmp) / 'run', mode='lockstep', duration=duration, domain=domain,
                  log=lambda *a: None)
        rate = rep.stats.get('step_rate_hz') or 0
        r = rep.recorder
        print(f'run      {Path(config).name}, lockstep {duration} s: ok {rep.ok} {rep.messages} in '
              f'{time.perf_counter() - t0:.1f} s wall; plant {rate:.0f} steps/s; recorder '
              f"{r.get('messages')} messages, CPU {r.get('cpu_percent') or 0:.0f} %, expected "
              f"{r.get('expected')}, got {json.dumps(r.get('counts'))}")
        bag = Path(tmp) / 'run' / 'bag'
        size = sum(f.stat().st_size for f in bag.iterdir())
        t = time.perf_counter()
        rec = read_bag(bag)
        t_read = time.perf_counter() - t
        from uaman_bags.analyze import config_of
        t = time.perf_counter()
        tr, _, _ = trace_of(rec, config_of(rec))
        from uaman_sim.metrics import metrics
        metrics(tr)
        t_metrics = time.perf_counter() - t
        t = time.perf_counter()
        plot_traces([tr], Path(tmp) / 'fig', model=cfg.plant['model'])
        t_fig = time.perf_counter() - t
        t = time.perf_counter()
        env = dict(os.environ, AMENT_PREFIX_PATH=os.environ.get('AMENT_PREFIX_PATH', sys.prefix))
        subprocess.run([sys.executable, '-m', 'uaman_tools.cli', 'analyze', str(bag), '--out',
                        str(Path(tmp) / 'an'), '--quiet'], check=True, stdout=subprocess.DEVNULL, env=env)
        t_cli = time.perf_counter() - t
        t = time.perf_counter()
        analyze_bag(bag)
        t_bag = time.perf_counter() - t
        print(f'analyze  {sum(rec.counts.values())} messages, {size / 1e6:.1f} MB ({rec.storage}): '
              f'read {t_read:.2f} s, trace + metrics {t_metrics:.2f} s, figures {t_fig:.2f} s; '
              f'`uaman analyze` in all {t_cli:.2f} s (with the start of Python and the reference info); '
              f'analyze_bag again in-process {t_bag:.2f} s')


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--messages', type=int, default=40000, help='messages of each type per publisher')
    ap.add_argument('--duration', type=float, default=60.0, help='simulated seconds of the recorded run')
    ap.add_argument('--config', default=str(ROOT / 'config' / 'acrobot_tvlqr.yaml'))
    ap.add_argument('--domain', type=int, default=87)
    ap.add_argument('--skip-run', action='store_true', help='only the writer and the recorder')
    args = ap.parse_args()
    bench_writer(200_000)
    for storage in ('mcap', 'sqlite3'):
        for rate in (10_000.0, 20_000.0):  # 10 s each: a lockstep run makes about 5 messages per step
            bench_recorder(int(rate * 5), 1, storage, args.domain, rate=rate)
        for publishers in (1, 2):
            bench_recorder(args.messages, publishers, storage, args.domain)
    if not args.skip_run:
        bench_run(args.config, args.duration, args.domain)


if __name__ == '__main__':
    main()
