"""The ``uaman`` command: simulate, plan, study, basin, reproduce, run, analyze, repair, animate."""

from __future__ import annotations

import argparse
import json
import sys
from functools import partial
from pathlib import Path

from uaman_config.params import BAG_STORAGES, MODES
from uaman_tools.options import columns, finite

__all__ = ['main']


_duration = finite(expect='seconds', must='a finite number of seconds > 0')
"""--duration: a finite number of seconds > 0."""


GRID_LIMIT = 1001
"""Most points per axis of ``uaman basin`` (1001 x 1001: a million runs per law; about 1.5 h per law of
6 s runs at the 190 runs/s measured on 2 cores, docs/studies.md)."""


def _grid(text: str) -> int:
    """--grid: 2..GRID_LIMIT points per axis."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a whole number of points, got {text[:40]!r}') from None
    if not 2 <= value <= GRID_LIMIT:
        raise argparse.ArgumentTypeError(f'must be 2 to {GRID_LIMIT} points per axis (a grid of N x N runs '
                                         f'per law), got {text[:40]!r}')
    return value


_span = finite(expect='radians', must='a finite half-width > 0 rad')
"""--span: a finite half-width > 0 (rad)."""


def _print_table(rows: list[dict]) -> None:
    cols = [('label', 'run', '{}'), ('max_abs_error_after_0_5s', 'max|e| t>0.5 s (rad)', None),
            ('settling_time_0_01', 'settle 0.01 (s)', '{:.3f}'),
            ('diverged', 'diverged', '{}'), ('peak_torque', 'peak |u| (N m)', '{:.3f}'),
            ('switches_per_second', 'switches/s', '{:.0f}')]

    def cell(r, key, fmt):
        v = r.get(key)
        if v is None:
            return '-'
        if isinstance(v, list):
            return ' / '.join('-' if x is None else f'{x:.4f}' for x in v)
        if key == 'diverged' and v:
            return f"yes, t = {r['divergence_time']:.3f} s"
        return fmt.format(v)
    print('\n'.join(columns([[c[1] for c in cols]] + [[cell(r, c[0], c[2]) for c in cols] for r in rows])))


def cmd_simulate(args: argparse.Namespace) -> int:
    from uaman_tools.animate_cli import animate_simulation, check_simulation_options
    from uaman_config.config import check_run_length, check_run_memory, load_config
    from uaman_config.files import writable_dir
    from uaman_bags.figures import plot_traces
    from uaman_sim.metrics import metrics
    from uaman_studies.simulate import simulate

    cfg = load_config(args.config, args.set)
    if args.integrator:
        cfg = cfg.with_overrides('plant', integrator=args.integrator)
    duration = args.duration if args.duration is not None else cfg.run['duration']
    check_run_length(cfg, duration)
    check_run_memory(cfg, duration)
    out = Path(args.out)
    check_simulation_options(args, model=cfg.plant['model'], out=out)  # before anything is written
    writable_dir(out)
    tr = simulate(cfg, duration=duration, label=Path(args.config).stem)
    m = metrics(tr)
    m['config'] = str(args.config)
    m['parameters'] = cfg.as_dict()
    m['reference'] = cfg.make_reference().info
    (out / 'metrics.json').write_text(json.dumps(m, indent=2, default=float) + '\n')
    files = plot_traces([tr], out, model=cfg.plant['model'])
    _print_table([m])
    if tr.diverged:
        print(f'diverged at t = {tr.divergence_time:.3f} s ({tr.divergence_reason}); '
              'the run ended there')
    print(f'wrote {out / "metrics.json"} and {", ".join(f.name for f in files)}')
    animate_simulation(args, tr, model=cfg.plant['model'], out=out)
    return 0


def cmd_plan(args: argparse.Namespace) -> int:
    from uaman_sim.model import make_model
    from uaman_traj.transfer import TABLE1, given_plan, plan_transfer

    model = make_model('planar', args.parameters or None)
    kw = dict(start=tuple(args.start), goal=tuple(args.goal), t0=args.t0, tf=args.tf, tm=args.tm)
    plan = given_plan(model, alpha=tuple(args.alphas), **kw) if args.alphas else plan_transfer(model, **kw)
    tr = plan.transfer
    out = {'start': list(tr.start), 'goal': list(tr.goal), 't0': tr.t0, 'tf': tr.tf,
           'tm': tr.t_m, 'alpha1': tr.alpha[0], 'alpha2': tr.alpha[1], 'root': plan.root,
           'table1': ({'case': plan.table1, 'alpha': list(TABLE1[plan.table1]['alpha'])}
                      if plan.table1 else None),
           'end_residual': {'q_u(tf) - q_uf': plan.residual[0], "q_u'(tf)": plan.residual[1]},
           'actuated_end_error': {'q_a(t0) - q_a0': plan.actuated_end_error[0],
                                  'q_a(tf) - q_af': plan.actuated_end_error[1]}}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"alpha1 = {tr.alpha[0]:.6f}, alpha2 = {tr.alpha[1]:.6f} ({plan.root}); end residual "
              f"q_u {plan.residual[0]:.2e} rad, q_u' {plan.residual[1]:.2e} rad/s")
        if plan.table1:
            a = TABLE1[plan.table1]['alpha']
            print(f'Table 1 {plan.table1}: alpha1 = {a[0]:.4f}, alpha2 = {a[1]:.4f}')
    return 0


def cmd_study(args: argparse.Namespace) -> int:
    from uaman_config.files import writable_dir
    from uaman_studies.study import load_study, run_study

    study = load_study(args.config)
    writable_dir(args.out)
    report = run_study(study, args.out, workers=args.workers, scheduler=args.scheduler)
    print((Path(args.out) / 'study.md').read_text(), end='')
    print(f"wrote {Path(args.out) / 'study.md'}, study.json and study.png "
          f"({len(report['cases'])} cases)")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from uaman_studies.reproduce import reproduce
    from uaman_tools.runner import recorded_run

    through = partial(recorded_run, domain=args.domain) if args.nodes else None
    rep = reproduce(args.out, duration=args.duration, nodes=through, etas=tuple(args.etas))
    print((Path(args.out) / 'reproduction.md').read_text(), end='')
    print(f"wrote {Path(args.out) / 'reproduction.md'}, reproduction.json and {', '.join(rep['figures'])}")
    bad = [c for c, r in rep['nodes'].items() if not r['equal_1e-12']]
    if bad:
        print(f"uaman reproduce: the nodes' samples differ from the offline run's for {', '.join(bad)}",
              file=sys.stderr)
    return 1 if bad else 0


def cmd_basin(args: argparse.Namespace) -> int:
    from uaman_config.files import writable_dir
    from uaman_studies.basin import basin_map, load_target, write

    for name, values in (('grid', args.grid), ('span', args.span)):
        if len(values) > 2:
            raise ValueError(f'--{name}: give one value for both axes or two (e1, e2), got {len(values)}')
    study = load_target(args.config)
    out = writable_dir(args.out)
    report = basin_map(study, grid=(args.grid[0], args.grid[-1]), span=(args.span[0], args.span[-1]),
                       laws=args.laws.split(',') if args.laws else None, duration=args.duration,
                       chunk=args.chunk, scheduler=args.scheduler, workers=args.workers,
                       cache_dir=out / 'gain_cache')
    files = write(report, out)
    for law, m in report['maps'].items():
        c = m['counts']
        print(f"{law}: {c['settles']} settle, {c['bounded']} bounded, {c['diverges']} diverge")
    print(f"{len(report['e1']) * len(report['e2']) * len(report['maps'])} runs of "
          f"{report['duration_s']:g} s in {report['wall_s']:.1f} s on {report['ran_on']}; "
          f"wrote {', '.join(str(f) for f in files)}")
    return 0


def _add_scheduler(p: argparse.ArgumentParser) -> None:
    p.add_argument('--workers', type=int, default=None, help='worker processes; default: all cores')
    p.add_argument('--scheduler', default='auto', metavar='auto|processes|local|ADDRESS',
                   help='where the chunks run: auto (a Dask LocalCluster for 16 chunks or more, else '
                   'a process pool here), processes, local (a Dask LocalCluster), or the address of a '
                   'running Dask scheduler, e.g. tcp://host:8786')


def cmd_run(args: argparse.Namespace) -> int:
    from uaman_config.config import load_config
    from uaman_tools.runner import run

    cfg = load_config(args.config, args.set)
    out = _run_dir(args)
    rep = run(cfg, out=out, mode=args.mode, duration=args.duration, composed=args.composed,
              domain=args.domain, discovery=args.discovery, record=not args.no_bag,
              bag=Path(args.bag) if args.bag else None, storage=args.storage,
              only=args.only.split(',') if args.only else None, priority=args.priority,
              controller=args.controller, controller_cmd=args.controller_cmd, view=args.view)
    s = rep.stats
    if s:
        print(f"plant: {s['steps']} steps, {s['sim_time_s']:.3f} s simulated in {s['wall_time_s']:.3f} s "
              f"wall (real-time factor {s['real_time_factor'] or 0:.3f}), late steps {s['late_steps']}")
        lat = s.get('state_to_torque_latency_ms')
        if lat:
            print(f"state-to-torque latency p50 {lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms")
    cpu = dict(rep.cpu_percent)
    if s.get('cpu_percent') is not None and not args.composed:
        cpu['plant'] = s['cpu_percent']
    if cpu:
        print('CPU: ' + ', '.join(f'{n} {c:.0f} %' for n, c in cpu.items()))
    if rep.cpu_loop_percent:
        print("CPU over the plant's loop: "
              + ', '.join(f'{n} {c:.0f} %' for n, c in rep.cpu_loop_percent.items()))
    for m in rep.messages:
        print(m)
    if rep.recorder:
        listed = ', '.join(f'{t} {n}' for t, n in rep.recorder.get('counts', {}).items())
        print(f"bag: {rep.bag} ({rep.recorder.get('storage')}, {rep.recorder.get('messages', 0)} messages: "
              f'{listed}); analyse it with `uaman analyze {rep.bag}`')
    verdict = 'run ok' if rep.ok else f"run FAILED: {', '.join(rep.failed)}"
    if rep.ok and rep.diverged:
        verdict = f"run ok, the arm diverged at t = {rep.diverged['t']:.3f} s"
    print(verdict + f'; logs and run.json in {out}')
    return 0 if rep.ok else 1


# -- uaman view -------------------------------------------------------------------

def cmd_view(args: argparse.Namespace) -> int:
    """``uaman view``: the view node on a domain, or a bag played to the same channels."""
    source = Path(args.source)
    if source.is_dir() or source.suffix in ('.mcap', '.db3'):
        if args.domain is not None:
            raise ValueError('--domain is for a running run (a CONFIG), not for a bag')
        from uaman_tools.view_bag import play
        return play(source, host=args.host, port=args.port, speed=args.speed, loop=args.loop,
                    config=args.bag_config, once=args.once)
    if args.domain is None:
        raise ValueError(f'{source}: give --domain N, the running run\'s ROS_DOMAIN_ID (or a bag to play)')
    import os
    import signal
    import subprocess
    from uaman_config.config import load_config
    from uaman_config.processes import die_with_parent
    from uaman_tools.domains import node_env
    from uaman_tools.external import check_name
    from uaman_tools.processes import stop_process, term_as_interrupt
    from uaman_tools.runner import check_view_port, view_parameters
    parent = os.getpid()
    cfg = load_config(source)
    check_name(args.controller)
    check_view_port(args.port, args.host, option='--port')
    if not 0 <= args.domain <= 232:
        raise ValueError(f'domain must be a ROS_DOMAIN_ID in 0..232, got {args.domain}')
    import tempfile
    with tempfile.TemporaryDirectory(prefix='uaman-view-') as tmp:
        # a name of its own: the run may have its view node (uaman run --view) on that domain too
        name = f'view_{os.getpid()}'
        params = view_parameters(cfg, Path(tmp) / 'view.yaml', port=args.port, host=args.host, name=name,
                                 diagnostics=False,  # an observer: the run's /diagnostics stay its nodes'
                                 controller=args.controller)
        env = node_env(args.domain, args.discovery)
        print(f'uaman view: ROS_DOMAIN_ID={args.domain}, ws://{args.host}:{args.port}; Ctrl-C ends it',
              file=sys.stderr)
        proc = subprocess.Popen([sys.executable, '-m', 'uaman_ros.view_node', '--ros-args', '-r',
                                 f'__node:={name}', '--params-file', str(params)], env=env,
                                preexec_fn=lambda: die_with_parent(parent, signal.SIGINT))
        term_as_interrupt()
        try:
            return proc.wait()
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the node stops cleanly on SIGINT
            return 0 if stop_process(proc) in (0, -signal.SIGINT) else 1


def cmd_analyze(args: argparse.Namespace) -> int:
    from uaman_bags.analyze import Progress, analyze, summary_table
    from uaman_config.config import load_config
    from uaman_config.files import writable_dir

    fallback = load_config(args.config) if args.config else None
    first = Path(args.bags[0])
    home = first.parent if first.is_dir() or not first.parent.name else first.parent.parent
    out = Path(args.out) if args.out else home / 'analysis'
    for bag in args.bags:  # a missing bag, or one whose file is a directory: refused first
        _check_bag_path(Path(bag))
    writable_dir(out, keep=False)  # (made when the figures are written: none for a damaged bag)
    results = analyze(args.bags, out=out, fallback=fallback, progress=Progress(enabled=not args.quiet))
    print(summary_table(results))
    for a in results:
        m = a.metrics
        if m['diverged']:
            print(f"{m['label']}: diverged at t = {m['divergence_time']:.3f} s ({m['divergence_reason']}); "
                  f"the metrics end there, the bag holds {m['bag']['samples']} samples")
        early = m['timing'].get('ended_early')
        if early:
            print(f"{m['label']}: the run ended early: its last state is at t = {early['t_s']:.3f} s "
                  f"of its {early['duration_s']:g} s")
        for ch in m['parameter_changes']:
            print(f"{m['label']}: t = {ch['t']:.3f} s: {ch['node']} {ch['name']} = {ch['value']}")
        if m.get('stray_messages'):
            print(f"{m['label']}: left out, taken while another endpoint published there: "
                  + ', '.join(f'{n} {role} messages' for role, n in m['stray_messages'].items()))
    files = results[0].metrics['files']
    print(f"wrote {out / 'metrics.json'} and {', '.join(Path(f).name for f in files)} in {out}")
    return 0


def _check_bag_path(path: Path) -> None:
    """Refuse (BagError) a bag path that does not exist or whose storage file is not a regular file."""
    from uaman_bags import BagError, bag_files

    if not path.exists():
        raise BagError(f'{path}: no such bag (the path does not exist)')
    if path.is_dir():
        bag_files(path)


def cmd_repair(args: argparse.Namespace) -> int:
    from uaman_bags import repair

    new, counts = repair(args.bag, out=args.out)
    listed = ', '.join(f'{t} {n}' for t, n in counts.items())
    print(f'wrote {new}: {sum(counts.values())} messages ({listed}); analyse it with `uaman analyze {new}`')
    return 0


def cmd_conform(args: argparse.Namespace) -> int:
    from uaman_config.config import load_config
    from uaman_tools.conform import conform, table

    if not args.argv:
        raise ValueError('give the controller\'s command after --, e.g. uaman conform CONFIG -- '
                         'python3 my_controller.py')
    cfg = load_config(args.config, args.set)
    out = _run_dir(args, 'conform-')
    modes = ('lockstep', 'realtime') if args.mode == 'both' else (args.mode,)
    results = conform(cfg, args.argv, out=out, modes=modes, duration=args.duration,
                      controller=args.controller, domain=args.domain, log=lambda *a: None)
    print(table(results))
    print(f'wrote {out / "conform.json"}; the runs (logs, bags) in {out}/{{{",".join(modes)}}}')
    return 0 if all(r.ok for r in results) else 1


def cmd_score(args: argparse.Namespace) -> int:
    from uaman_tools.score import LAWS, score, table

    laws = [x for x in args.laws.split(',') if x] if args.laws is not None else list(LAWS)
    out = _run_dir(args, 'score-')
    cases = [c.strip() for c in args.cases.split(',')] if args.cases else None
    doc = score(args.config, out=out, laws=laws, controller_cmd=args.controller_cmd,
                controller=args.controller, duration=args.duration, cases=cases,
                log=lambda text: print(text, file=sys.stderr))
    print(table(doc))
    print(f"wrote {out / 'scorecard.json'}; the runs (logs, bags) in {out}")
    return 0


def _run_dir(args: argparse.Namespace, kind: str = '') -> Path:
    """--out, else runs/<kind><config>-<time>."""
    import time
    stamp = time.strftime('%Y%m%d-%H%M%S')
    return Path(args.out) if args.out else Path('runs') / f'{kind}{Path(args.config).stem}-{stamp}'


def _add_controller(p: argparse.ArgumentParser) -> None:
    p.add_argument('--controller', metavar='NAME',
                   help="the node NAME is the run's controller instead of uaman's (any node that meets "
                   'docs/contract.md, of any client library): its torque is applied and recorded as the '
                   "run's; uaman's controller is not started")
    p.add_argument('--controller-cmd', metavar='"CMD ..."',
                   help='start this command (split as a shell would) as the controller, on the run\'s '
                   'ROS domain and environment; it is stopped with the run (SIGINT to its process group) '
                   'and its output goes to DIR/external_controller.log. Without --controller its node is '
                   'the one that publishes torque')


def _add_set(p: argparse.ArgumentParser) -> None:
    p.add_argument('--set', action='append', default=[], metavar='SECTION.KEY=VALUE',
                   help="change one of the config's parameters, validated as the file is "
                   '(repeatable), e.g. --set controller.law=tvlqr --set run.divergence_bound=10.0')


def build_parser() -> argparse.ArgumentParser:
    from uaman_tools.animate_cli import add_arguments as add_animate_arguments
    from uaman_tools.animate_cli import add_simulate_arguments

    ap = argparse.ArgumentParser(prog='uaman', description=__doc__)
    sub = ap.add_subparsers(dest='command', required=True)

    p = sub.add_parser('simulate', help='offline closed-loop run of a config file')
    p.add_argument('config', help='config YAML (a ROS 2 parameter file), e.g. config/acrobot.yaml')
    p.add_argument('--out', required=True, help='directory for metrics.json and figures')
    p.add_argument('--duration', type=_duration, help='override the run duration (s)')
    p.add_argument('--integrator', choices=('euler', 'rk4'), help="override the plant's integrator")
    _add_set(p)
    add_simulate_arguments(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser('animate', help='draw a recorded run (bag) as a GIF or MP4: the arm, a ghost of '
                       'its reference, the time and the torque')
    add_animate_arguments(p)

    p = sub.add_parser('run', help='run the plant, trajectory and controller nodes on a config')
    p.add_argument('config', help='config YAML, e.g. config/acrobot.yaml')
    p.add_argument('--mode', choices=MODES, default='lockstep')
    p.add_argument('--duration', type=_duration, help='override the run duration (s)')
    p.add_argument('--composed', action='store_true',
                   help='all three nodes in one process on one executor (still over topics)')
    p.add_argument('--out', help='directory for logs and run.json; default runs/<config>-<time>')
    p.add_argument('--domain', type=int, help="ROS_DOMAIN_ID (refused when another run's nodes are "
                   'on it); default a random one in 1..100 without participants on this host')
    p.add_argument('--discovery', default='LOCALHOST', choices=('LOCALHOST', 'SUBNET', 'OFF'),
                   help='ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST: this machine only)')
    p.add_argument('--bag', help='record the run to this rosbag2 directory (must not exist); '
                   'default DIR/bag of --out')
    p.add_argument('--no-bag', action='store_true', help='do not record the run')
    p.add_argument('--only', metavar='NODES', help='start only these nodes here, comma-separated from '
                   'plant,trajectory,controller,recorder (the others run on other hosts of the domain; '
                   'without the plant: until Ctrl-C or SIGTERM)')
    p.add_argument('--priority', type=int, metavar='N',
                   help='realtime: SCHED_FIFO priority 1..99 of every node process, memory locked '
                   "(default: the config's priority, 50); 0: the default scheduler. Where not "
                   'permitted each node warns once with the fix and runs on (docs/realtime.md)')
    p.add_argument('--storage', choices=BAG_STORAGES, default='mcap',
                   help='storage of the bag (default mcap, as ROS 2 Jazzy)')
    p.add_argument('--view', type=int, nargs='?', const=8765, metavar='PORT',
                   help='serve the run live on a Foxglove WebSocket server, ws://127.0.0.1:PORT (default '
                   "8765), the controller's run-time parameters editable (docs/seeing.md)")
    _add_controller(p)
    _add_set(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser('view', help='serve a running run (CONFIG --domain N) or a recorded one (BAG) on a '
                       'Foxglove WebSocket server (docs/seeing.md)')
    p.add_argument('source', metavar='CONFIG|BAG', help="a config file (the running run's: model, dt) "
                   'with --domain, or a bag directory (or .mcap / .db3 file) to play')
    p.add_argument('--domain', type=int, help="the running run's ROS_DOMAIN_ID (with a CONFIG)")
    p.add_argument('--discovery', default='LOCALHOST', choices=('LOCALHOST', 'SUBNET', 'OFF'),
                   help='ROS_AUTOMATIC_DISCOVERY_RANGE (with --domain; default LOCALHOST)')
    p.add_argument('--port', type=int, default=8765, help='TCP port of the server (default 8765)')
    p.add_argument('--host', default='127.0.0.1', help='address to listen on (default 127.0.0.1)')
    p.add_argument('--controller', default='controller', help='with --domain: the node whose run-time '
                   'parameters are served (an external controller\'s name; default controller)')
    p.add_argument('--speed', type=float, default=1.0, help='BAG: playback speed, 1 real time (default 1)')
    p.add_argument('--loop', action='store_true', help='BAG: start again at the end (until Ctrl-C)')
    p.add_argument('--once', action='store_true', help='BAG: end once played to the end (default: serve '
                   'until Ctrl-C, so that the timeline can go back)')
    p.add_argument('--config', dest='bag_config', help='BAG: config for a bag that holds none')
    p.set_defaults(func=cmd_view)

    p = sub.add_parser('conform', help='run your controller (the command after --) through the nodes and '
                       'report every breach of docs/contract.md with its count and first step')
    p.usage = 'uaman conform CONFIG [options] -- CMD ...'
    p.add_argument('config', help='config YAML, e.g. config/acrobot.yaml')
    p.add_argument('--mode', choices=('both', 'lockstep', 'realtime'), default='both',
                   help='lockstep checks the protocol, realtime the timing (default both)')
    p.add_argument('--duration', type=_duration, default=3.0, help='s per run (default 3)')
    p.add_argument('--controller', metavar='NAME', help='its node name (default: the node that '
                   'publishes torque)')
    p.add_argument('--out', help='directory for conform.json and the runs; default '
                   'runs/conform-<config>-<time>')
    p.add_argument('--domain', type=int, help='ROS_DOMAIN_ID; default a free one per run')
    _add_set(p)
    p.set_defaults(func=cmd_conform)

    p = sub.add_parser('score', help="a scorecard: uaman's laws and your controller over a fixed suite "
                       'of runs through the nodes (nominal, model error, noise, delay, torque limit, real '
                       'time), criteria and a weighted score (docs/scorecard.md)')
    p.add_argument('config', help='config YAML, e.g. config/acrobot_tvlqr.yaml')
    p.add_argument('--laws', help="uaman's entrants, comma-separated (default paper,tvlqr,tvlqr_smc; "
                   "'' none)")
    p.add_argument('--cases', help='the cases to run, comma-separated (default all)')
    p.add_argument('--duration', type=_duration, help="s per run (default the config's)")
    p.add_argument('--out', help='directory for scorecard.json and the runs; default '
                   'runs/score-<config>-<time>')
    _add_controller(p)
    p.set_defaults(func=cmd_score)

    p = sub.add_parser('analyze', help='metrics, loop timing and figures of recorded runs (bags)')
    p.add_argument('bags', nargs='+', metavar='BAG', help='rosbag2 directories (or .mcap / .db3 files) '
                   'written by `uaman run` or the recorder; several are overlaid and tabled together')
    p.add_argument('--out', help='directory for metrics.json and figures; default analysis/ next to '
                   'the first bag')
    p.add_argument('--config', help='config file for a bag that holds no configuration '
                   '(recorded with ros2 bag record)')
    p.add_argument('--quiet', action='store_true', help='no progress on stderr')
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser('repair', help='rewrite a bag that was not closed (recorder killed) into a '
                       'closed one')
    p.add_argument('bag', help='the bag directory')
    p.add_argument('--out', help='the new bag directory; default BAG-repaired')
    p.set_defaults(func=cmd_repair)

    p = sub.add_parser('plan', help='solve alpha1, alpha2 of a class-II transfer (eqs. 38-41)')
    p.add_argument('--start', type=float, nargs=2, required=True, metavar=('QA0', 'QU0'))
    p.add_argument('--goal', type=float, nargs=2, required=True, metavar=('QAF', 'QUF'))
    p.add_argument('--t0', type=float, required=True)
    p.add_argument('--tf', type=float, required=True)
    p.add_argument('--tm', type=float, default=None, help='step centre (s); default the midpoint')
    p.add_argument('--parameters', type=float, nargs=3, metavar=('A1', 'A2', 'A3'),
                   help='planar model parameters; default eq. 37')
    p.add_argument('--alphas', type=float, nargs=2, metavar=('ALPHA1', 'ALPHA2'),
                   help='run these alphas as they are (e.g. Table 1 as printed) and report the end '
                   'residual they leave; default: solve them')
    p.add_argument('--json', action='store_true', help='print JSON')
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser('reproduce', help="both of the paper's studies: one row per claim (reproduction.md), "
                       'figures like Figs. 3 and 4, an eta sweep, both readings of Table 1')
    p.add_argument('--out', required=True, help='directory for reproduction.md, reproduction.json, figures')
    p.add_argument('--duration', type=float, help='shorten every run (s); default the configs\' 10 s')
    p.add_argument('--etas', type=float, nargs='+', default=[0.0, 1.0, 10.0, 50.0],
                   help='switching gains of the sweep (default 0 1 10 50; 1 is always run)')
    p.add_argument('--nodes', action='store_true', help='also run the eta = 1 case of each study through '
                   'the three nodes in lockstep and compare them with the offline runs (1e-12)')
    p.add_argument('--domain', type=int, help='ROS_DOMAIN_ID for --nodes; default a random one in 1..100')
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser('study', help='offline robustness study of laws x scenarios (a study YAML)')
    p.add_argument('config', help='study YAML, e.g. config/study_acrobot.yaml')
    p.add_argument('--out', required=True, help='directory for study.md, study.json, study.png')
    _add_scheduler(p)
    p.set_defaults(func=cmd_study)

    p = sub.add_parser('basin', help='maps of the initial errors (e1, e2) from which each law settles, '
                       'stays bounded or diverges (batch simulator)')
    p.add_argument('config', help='study YAML (its laws and base config) or a config YAML (its law), '
                   'e.g. config/study_acrobot.yaml')
    p.add_argument('--out', required=True, help='directory for basin.json and basin.png')
    p.add_argument('--grid', type=_grid, nargs='+', default=[41], metavar='N',
                   help='points per axis: N, or N1 N2 for e1 and e2 (default 41)')
    p.add_argument('--span', type=_span, nargs='+', default=[0.6, 1.2], metavar='S',
                   help='half-widths of the e1 and e2 axes (rad), S or S1 S2 (default 0.6 1.2)')
    p.add_argument('--laws', help='comma-separated laws of the study (default all)')
    p.add_argument('--duration', type=_duration, help="s per run (default the study's basin duration)")
    p.add_argument('--chunk', type=int, default=256, help='runs per chunk (default 256)')
    _add_scheduler(p)
    p.set_defaults(func=cmd_basin)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run the ``uaman`` command; return the exit code (2 for a refused input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command: list[str] = []
    if argv[:1] == ['conform'] and '--' in argv:  # the controller's command, as it is
        argv, command = argv[:argv.index('--')], argv[argv.index('--') + 1:]
    args = build_parser().parse_args(argv)
    args.argv = command  # conform: the controller's command
    try:
        return args.func(args)
    except (ValueError, RuntimeError) as exc:
        print(f'uaman {args.command}: error: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:  # disk full, read-only file system, a path below a regular file ...
        from uaman_config.files import describe_os_error

        if exc.filename is None and getattr(args, 'out', None):  # a failed write names no file
            exc.filename = args.out
        print(f'uaman {args.command}: error: {describe_os_error(exc)}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
