"""Benchmark the three nodes: each clock mode and executor for a fixed duration.

Run: python bench/bench_nodes.py [--duration 10] [--config config/acrobot_tvlqr.yaml]
Prints step rate, tick-period percentiles, late steps, torque age, the
state-to-torque latency, the lockstep real-time factor and CPU per process.
Asserts nothing.

--hosts (root, iproute2): the cross-host rows instead: plant, trajectory and
controller one per emulated host (network namespaces, SUBNET discovery, UDPv4)
against the same three processes on one host, with shared memory (Fast DDS's
default) and with UDPv4 only; no recorder in these rows. --slow (with --hosts):
realtime across hosts with the plant's delay_steps 0 to 20 and with a rate-limited link (tc tbf on the
plant host), tracking error from the bag.

--load N: realtime rows beside n = 0..N bounded busy loops (normal priority, each stops by itself
after the row's time), with the nodes' SCHED_FIFO priority off (0) and on (50): late steps, watchdog
trips, state-to-torque latency, divergence, and from the bag the settling time (0.01 rad) and the
max error over [2, 10] s, next to the lockstep run of the same config; every node's CPU over the
plant's loop; the machine's load with each. --pin (with --load): the same rows with the busy loops
pinned to CPU 0 and the run's processes to the other CPUs (taskset's pinning, os.sched_setaffinity).
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import yaml

from uaman_config.config import load_config
from uaman_tools.runner import run

ROOT = Path(__file__).resolve().parents[1]


def _p(d, key):
    v = (d or {}).get(key)
    return '-' if v is None else f'{v:.2f}'


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--duration', type=float, default=10.0)
    ap.add_argument('--config', default=str(ROOT / 'config' / 'acrobot_tvlqr.yaml'))
    ap.add_argument('--domain', type=int, default=88)
    ap.add_argument('--hosts', action='store_true', help='cross-host rows (emulated hosts: needs root)')
    ap.add_argument('--slow', action='store_true', help='with --hosts: slow hosts and links, realtime')
    ap.add_argument('--load', type=int, metavar='N', help='realtime rows beside 0..N busy loops, '
                    'priority off and on (see above)')
    ap.add_argument('--pin', action='store_true', help='with --load: also the rows with the busy loops on '
                    "CPU 0 and the run's processes on the others")
    args = ap.parse_args()
    cfg = load_config(args.config)
    if args.load is not None:
        under_load(args, cfg)
        return
    if args.hosts:
        cross_host(args, cfg)
        return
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
                cpu['composed' if composed else 'plant'] = s['cpu_percent']  # the process has exited
                cpu_s = ', '.join(f'{k} {v:.0f}' for k, v in cpu.items())
                tick_s = f"{_p(tick, 'p50')}/{_p(tick, 'p99')}/{_p(tick, 'max')}"
                age_s = f"{_p(age, 'p50')}/{_p(age, 'p99')}" if mode == 'realtime' else '-'
                lat_s = f"{_p(lat, 'p50')}/{_p(lat, 'p99')}/{_p(lat, 'max')}"
                print(f"{mode:9} {'composed' if composed else 'processes':9} {executor:8} "
                      f"{s['step_rate_hz']:8.0f} {s['real_time_factor']:6.2f} {s['late_steps']:5d} "
                      f"{tick_s:>20} {age_s:>15} {lat_s:>20}  {cpu_s}", flush=True)
    os.environ.pop('UAMAN_EXECUTOR', None)


BUSY = ('import sys, time\nend = time.monotonic() + float(sys.argv[1])\n'
        'while time.monotonic() < end:\n    pass')
"""A busy loop at normal priority that stops by itself after argv[1] seconds."""


def _window(bag: Path, t0: float = 2.0, t1: float = 10.0) -> tuple[str, str, float | None]:
    """(settling time 0.01 rad, max |e| over [t0, t1] s per joint, the larger max) of a run's bag."""
    import numpy as np

    from uaman_bags.analyze import config_of, trace_of
    from uaman_bags import read_bag
    from uaman_sim.metrics import metrics
    rec = read_bag(bag)
    tr, _, _ = trace_of(rec, config_of(rec))
    m = metrics(tr)
    inside = (tr.t >= t0) & (tr.t <= t1)
    if tr.diverged or not inside.any():
        return '-', '-', None
    e = np.abs(tr.error[inside]).max(axis=0)
    settle = m['settling_time_0_01']
    return ('-' if settle is None else f'{settle:.2f}'), f'{e[0]:.4f}/{e[1]:.4f}', float(e.max())


def under_load(args, cfg) -> None:
    """Realtime runs beside busy loops, priority off and on, against the lockstep run (item 4 of issue 14)."""
    import subprocess
    import sys
    print(f"{'run':30} {'late':>6} {'late %':>6} {'wdog':>4} {'lat p50/p99/max ms':>20} {'diverged':>9} "
          f"{'settle s':>8} {'max|e| [2,10] s':>16} {'vs lockstep':>11} {'CPU % p/c/t/r':>14}  load (1 min)")
    with tempfile.TemporaryDirectory() as tmp:
        rep = run(cfg, out=Path(tmp) / 'r', mode='lockstep', duration=args.duration, domain=args.domain,
                  log=lambda *a: None)
        settle, err, ref = _window(rep.bag) if rep.ok else ('-', '-', None)
    print(f"{'lockstep':30} {'':>6} {'':>6} {'':>4} {'':>20} {str(bool(rep.diverged)):>9} {settle:>8} "
          f"{err:>16} {'1.00':>11} {'':>14}  {os.getloadavg()[0]:.1f}", flush=True)
    cpus = sorted(os.sched_getaffinity(0))
    rows = [(n, priority, False) for n in range(args.load + 1) for priority in (0, 50)]
    if args.pin and len(cpus) > 1:
        rows += [(n, 50, True) for n in range(1, args.load + 1)]
    for n, priority, pinned in rows:
        label = f'realtime, {n} busy, prio {priority}' + (', pinned' if pinned else '')
        # each loop stops by itself: start-up (gains) plus the run, with room
        pin_loop = (lambda: os.sched_setaffinity(0, {cpus[0]})) if pinned else None
        loops = [subprocess.Popen([sys.executable, '-c', BUSY, str(args.duration + 90.0)],
                                  preexec_fn=pin_loop) for _ in range(n)]
        if pinned:
            os.sched_setaffinity(0, set(cpus[1:]))  # the nodes inherit it
        try:
            with tempfile.TemporaryDirectory() as tmp:
                rep = run(cfg, out=Path(tmp) / 'r', mode='realtime', duration=args.duration,
                          domain=args.domain, priority=priority, log=lambda *a: None)
                load = os.getloadavg()[0]
                try:  # a run that failed its control check still has its bag
                    window = _window(rep.bag) if rep.bag else ('-', '-', None)
                except Exception:  # noqa: BLE001 (no bag, or no sample to analyse)
                    window = ('-', '-', None)
        finally:
            os.sched_setaffinity(0, set(cpus))
            for p in loops:
                p.kill()
                p.wait()
        s = rep.stats
        if not s:
            print(f'{label:30} FAILED: {rep.messages}', flush=True)
            continue
        lat = s['state_to_torque_latency_ms']
        d = s.get('diverged')
        ratio = f'{window[2] / ref:.2f}' if window[2] is not None and ref else '-'
        diverged = f"{d['t']:.2f} s" if d else 'no'
        c = rep.cpu_loop_percent
        cpu = '/'.join(f'{c[k]:.0f}' if k in c else '-'
                       for k in ('plant', 'controller', 'trajectory', 'recorder'))
        print(f"{label:30} {s['late_steps']:6d} {100 * s['late_steps'] / max(s['steps'], 1):6.1f} "
              f"{s['watchdog']['trips']:4d} "
              f"{_p(lat, 'p50') + '/' + _p(lat, 'p99') + '/' + _p(lat, 'max'):>20} "
              f"{diverged:>9} {window[0]:>8} {window[1]:>16} {ratio:>11} {cpu:>14}"
              f"  {load:.1f}", flush=True)


LAYOUT = {'sim': 'plant', 'ref': 'trajectory', 'target': 'controller'}


def _row(label: str, s: dict, cpu: dict, extra: str = '') -> None:
    age, lat = s['torque_age_ms'], s['state_to_torque_latency_ms']
    cpu_s = ', '.join(f'{k} {v:.0f}' for k, v in cpu.items() if v is not None)
    got = s['torques_received'] / max(s['steps'], 1)
    print(f"{label:30} {s['step_rate_hz']:8.0f} {s['real_time_factor']:6.2f} {s['late_steps']:5d} "
          f"{got:6.1%} {s['watchdog']['trips']:4d} {s.get('late_torques', 0):6d} "
          f"{_p(age, 'p50') + '/' + _p(age, 'p99'):>13} "
          f"{_p(lat, 'p50') + '/' + _p(lat, 'p99') + '/' + _p(lat, 'max'):>18}{extra}  {cpu_s}", flush=True)


def _header(extra: str = '') -> None:
    print(f"{'run':30} {'rate Hz':>8} {'RTF':>6} {'late':>5} {'torque':>6} {'wdog':>4} {'late u':>6} "
          f"{'age p50/p99':>13} {'lat p50/p99/max ms':>18}{extra}  CPU %")


def _across(cfg_file: Path, tmp: Path, mode: str, duration: float, domain: int, qdisc=None,
            record=True):
    from support.hosts import run_on_hosts
    res = run_on_hosts(LAYOUT, cfg_file, tmp, mode=mode, duration=duration, domain=domain, qdisc=qdisc,
                       record=record)
    bad = {h: r for h, r in res.items() if r.code != 0 or not r.run or not r.run['ok']}
    if bad:
        return None, '; '.join(f"{h}: {(r.run or {}).get('messages') or r.output[-300:]}"
                               for h, r in bad.items())
    cpu = {'plant': res['sim'].run['plant']['cpu_percent']}
    for h, r in res.items():
        cpu |= {k: v for k, v in r.run['cpu_percent'].items() if k != 'plant'}
    return (res['sim'].run['plant'], cpu), ''


def _tracking(bag: Path) -> str:
    from uaman_bags.analyze import config_of, trace_of
    from uaman_bags import read_bag
    from uaman_sim.metrics import metrics
    rec = read_bag(bag)
    tr, _, _ = trace_of(rec, config_of(rec))
    m = metrics(tr)
    if tr.diverged:
        return f'  diverged at {tr.divergence_time:.2f} s ({tr.divergence_reason})'
    e, rms = m['max_abs_error_after_0_5s'], m['rms_error']
    if None in e:
        return f"  {m['samples']} samples, to {m['duration_s']:.2f} s"
    return f"  max|e| {e[0]:.3f}/{e[1]:.3f} rms {rms[0]:.3f}/{rms[1]:.3f} rad"


def cross_host(args, cfg) -> None:
    from support.hosts import hosts_unavailable
    why = hosts_unavailable()
    if why:
        print(f'no cross-host rows: {why}')
        return
    os.environ['UAMAN_EXECUTOR'] = 'events'
    cfg_file = Path(args.config)
    if args.slow:
        _slow(args, cfg_file)
        return
    _header()
    for mode in ('lockstep', 'realtime'):
        for label, transports in ((f'{mode} one host, shm', None), (f'{mode} one host, UDPv4', 'UDPv4')):
            if transports:
                os.environ['FASTDDS_BUILTIN_TRANSPORTS'] = transports
            with tempfile.TemporaryDirectory() as tmp:
                rep = run(cfg, out=Path(tmp), mode=mode, duration=args.duration, domain=args.domain,
                          record=False, log=lambda *a: None)
            os.environ.pop('FASTDDS_BUILTIN_TRANSPORTS', None)
            if not rep.ok or not rep.stats:
                print(f'{label:30} FAILED: {rep.messages}')
                continue
            _row(label, rep.stats, {'plant': rep.stats['cpu_percent']} | rep.cpu_percent)
        with tempfile.TemporaryDirectory() as tmp:
            got, why = _across(cfg_file, Path(tmp), mode, args.duration, args.domain + 100, record=False)
        if got is None:
            print(f'{mode + " three hosts, UDPv4":30} FAILED: {why}')
        else:
            _row(f'{mode} three hosts, UDPv4', *got)


def _slow(args, cfg_file: Path) -> None:
    """Realtime across hosts, slower and slower: the plant's delay_steps, then a rate-limited link."""
    raw = yaml.safe_load(cfg_file.read_text())
    _header('  tracking q1/q2 (t > 0.5 s)')
    cases = [(f'delay_steps {n}', {'delay_steps': n}, None) for n in (0, 1, 5, 10, 15, 20)]
    cases += [(f'plant link {rate}', {}, {'sim': f'tbf rate {rate} burst 16kb latency 100ms'})
              for rate in ('10mbit', '5mbit', '3mbit', '2mbit')]
    for label, plant, qdisc in cases:
        with tempfile.TemporaryDirectory() as tmp:
            doc = yaml.safe_load(yaml.safe_dump(raw))
            doc.setdefault('plant', {}).setdefault('ros__parameters', {}).update(plant)
            f = Path(tmp) / cfg_file.name
            f.write_text(yaml.safe_dump(doc, sort_keys=False))
            got, why = _across(f, Path(tmp), 'realtime', args.duration, args.domain + 100, qdisc=qdisc)
            if got is None:
                print(f'{label:30} FAILED: {why}')
                continue
            d = got[0].get('diverged')
            extra = (f"  plant diverged at {d['t']:.2f} s ({d['reason']})" if d
                     else _tracking(Path(tmp) / 'sim' / 'bag'))
            _row(label, *got, extra=extra)


if __name__ == '__main__':
    main()
