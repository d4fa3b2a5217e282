"""``uaman run``: the three nodes as separate processes (or composed in one), recorded.

Writes one resolved parameter file for the nodes, starts the recorder (unless
told not to) and the nodes on an isolated ROS domain with discovery limited to
this machine, waits for the plant to finish the run, stops the others in order
(the recorder last, so it drains), reports which node failed and checks that
the bag holds every state the plant published. A node that dies mid-run ends
the run (the others are stopped cleanly, the bag closed); a plant that leaves
its state bounds ends it as diverged, which is a result, not a failure. A run
in which the arm was not controlled for longer than the plant's torque_timeout
(its watchdog held the safe torque: no controller, a stopped plant, a stray on
a stream) fails ("control"), whatever else it says.

With ``only`` it starts a subset (the other nodes run on other hosts of the
same ROS domain): with the plant it ends when the plant does, without it when
it is interrupted (Ctrl-C or SIGTERM).
"""

from __future__ import annotations

import json
import math
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from uaman_config.config import (Config, ConfigError, check_run_length, check_run_memory, reference_from,
                                 reference_length)
from uaman_config.files import writable_dir
from uaman_config.params import BAG_STORAGES
from uaman_tools.domains import check_domain, node_env, take_domain
from uaman_tools.processes import (CPU_HEAD, CPU_TAIL, cpu_over, cpu_seconds, die_with, last_reason,
                                   signals_hurry, stop_process, term_as_interrupt)
from uaman_tools.verdict import (RunReport, check_control, check_recording, check_steps, disk_full,
                                 read_stats, reserve_run_json, write_report)
from uaman_tools.external import check_name, find_controller, split_command, start_command

__all__ = ['NODES', 'NODE_MODULES', 'RunPlan', 'START_ORDER', 'STOP_ORDER', 'check_view_port', 'prepare',
           'recorded_run', 'run', 'view_parameters', 'write_params']

NODE_MODULES = {
    'recorder': 'uaman_ros.recorder_node',
    'trajectory': 'uaman_ros.trajectory_node',
    'controller': 'uaman_ros.controller_node',
    'plant': 'uaman_ros.plant_node',
}
START_ORDER = ('trajectory', 'controller', 'plant')
NODES = ('plant', 'trajectory', 'controller', 'recorder')
STOP_ORDER = ('plant', 'controller', 'trajectory')


def write_params(cfg: Config, path: Path, *, mode: str, duration: float,
                 stats_file: Path | None = None, recorder: dict | None = None,
                 priority: int | None = None, torque_source: str | None = None) -> Path:
    """One ROS 2 parameter file with a section per node, defaults resolved.

    With ``recorder`` (its parameters) the file has a recorder section and the
    plant waits for the recorder before it starts. ``priority``: the SCHED_FIFO
    priority of every node in realtime (None: the config's, default 50); 0 in
    lockstep, which needs none. ``torque_source``: the name of an external
    controller node, the plant's torque_source (uaman's controller section stays
    in the file, unused).
    """
    def clean(values: dict) -> dict:
        # the rcl parser cannot read empty arrays: leave them to the defaults
        return {k: v for k, v in values.items() if not (isinstance(v, list) and not v)}

    sim = mode == 'lockstep'
    # one run length for every node: the plant stops after it, the trajectory's reference and
    # the tvlqr gains cover it and 1 s more, as offline (Config.make_reference); a run cut
    # shorter than the config's keeps the config's reference and gains (uaman simulate --duration)
    plant = clean(cfg.plant) | {'mode': mode, 'duration': float(duration),
                                'stats_file': str(stats_file or ''), 'use_sim_time': False}
    length = max(float(duration), cfg.run['duration'])
    trajectory = clean(cfg.trajectory) | {'duration': length, 'use_sim_time': sim}
    controller = clean(cfg.controller) | {'duration': length, 'use_sim_time': sim}
    for values in (plant, trajectory, controller):
        values['priority'] = 0 if sim else int(values['priority'] if priority is None else priority)
    if torque_source:
        plant['torque_source'] = torque_source
    sections = [('plant', plant), ('trajectory', trajectory), ('controller', controller)]
    if recorder is not None:
        waits = [w.strip() for w in str(plant.get('wait_for', '')).split(',') if w.strip()]
        plant['wait_for'] = ','.join(waits + ['recorder'] if 'recorder' not in waits else waits)
        # the recorder one below the loop's priority: its bag flushes never hold up a step
        below = max(plant['priority'] - 1, 1) if plant['priority'] else 0
        sections.append(('recorder', dict(recorder) | {'priority': below}))
    doc = {name: {'ros__parameters': values} for name, values in sections}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@dataclass(frozen=True)
class RunPlan:
    """What a run starts, and with which parameters (``uaman run`` and the launch file).

    Attributes:
        names: the nodes to start here, in start order (the recorder first).
        params: the parameter file with a section per node (write_params).
        duration: simulated time the plant runs (s).
        bag: where the recorder writes, or None when nothing is recorded here.
        stats_file, recorder_file: the plant's and the recorder's statistics (JSON).
    """

    names: tuple[str, ...]
    params: Path
    duration: float
    bag: Path | None
    stats_file: Path
    recorder_file: Path


def prepare(cfg: Config, *, out: Path, mode: str = 'lockstep', duration: float | None = None,
            composed: bool = False, record: bool = True, bag: Path | None = None,
            storage: str = 'mcap', only: list[str] | None = None,
            startup_timeout: float = 60.0, priority: int | None = None,
            controller: str | None = None, external: bool = False,
            controller_cmd: Sequence[str] = (), again: bool = False) -> RunPlan:
    """Check the run's options and write out/params.yaml (see ``run`` for the options).

    ``external``: an external controller replaces uaman's (named ``controller``, or not known
    yet: found in the graph once its command runs, then prepared ``again`` with the name, in
    the run directory this run has begun).
    """
    if mode not in ('lockstep', 'realtime'):
        raise ValueError(f'mode must be lockstep or realtime, got {mode!r}')
    if external:
        if controller is not None:
            check_name(controller)
        if composed:
            raise ValueError('--composed runs uaman\'s controller in the process: not with --controller')
        if only is not None and 'controller' in only:
            raise ValueError('only: an external controller (--controller) replaces uaman\'s: '
                             'leave controller out of only')
    if only is not None:
        unknown = sorted(set(only) - set(NODES))
        if unknown or not only:
            raise ValueError(f'only: unknown nodes {unknown}; choose from {list(NODES)}' if unknown
                             else 'only: name at least one node')
        if composed:
            raise ValueError('composed runs all nodes in one process: not with only')
        record = record and ('plant' in only or 'recorder' in only)
    duration = cfg.run['duration'] if duration is None else duration
    bag = (Path(bag) if bag is not None else out / 'bag') if record else None
    if bag is not None and bag.exists():
        raise ValueError(f'{bag} exists already: a bag is never overwritten; choose another --bag')
    if storage not in BAG_STORAGES:
        raise ValueError(f'storage must be one of {list(BAG_STORAGES)}, got {storage!r}')
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f'duration must be a finite number of seconds > 0, got {duration}')
    if priority is not None and not 0 <= priority <= 99:
        raise ValueError(f'priority must be a SCHED_FIFO priority in 1..99 or 0 (off), got {priority}')
    check_run_length(cfg, duration)
    check_run_memory(cfg, duration)
    _check_nodes_accept(cfg, duration)
    held = sorted(p.name for p in out.glob('*') if p.name in RUN_FILES or p.suffix == '.log') \
        if out.is_dir() and not again else []
    if held:
        raise ValueError(f'--out {out} holds a run already ({", ".join(held[:4])}): a run directory is '
                         'never written into; choose another --out')
    writable_dir(out)
    stats_file = out / 'plant_stats.json'
    stats_file.unlink(missing_ok=True)
    recorder_file = out / 'recorder_stats.json'
    recorder_file.unlink(missing_ok=True)
    recorder = None if bag is None else {
        'bag': str(bag), 'storage': storage, 'stats_file': str(recorder_file), 'source': str(cfg.source),
        'config_timeout': float(startup_timeout),  # the nodes' parameters: they start within it
        'run': json.dumps(cfg.run | {'duration': float(duration)})}
    if recorder is not None and external:
        recorder |= {'controller': controller or '', 'external': True,
                     'controller_command': shlex.join(controller_cmd)}
    params = write_params(cfg, out / 'params.yaml', mode=mode, duration=duration,
                          stats_file=stats_file, recorder=recorder, priority=priority,
                          torque_source=controller if external else None)
    names: tuple[str, ...] = ('composed',) if composed else START_ORDER
    if external:
        names = tuple(n for n in names if n != 'controller')
    if only is not None:
        names = tuple(n for n in names if n in only)
    if bag is not None:
        names = ('recorder',) + names  # first: the plant waits for it
    return RunPlan(names=names, params=params, duration=float(duration), bag=bag,
                   stats_file=stats_file, recorder_file=recorder_file)


RUN_FILES = ('run.json', 'params.yaml', 'plant_stats.json', 'recorder_stats.json')
"""Files of a run's directory (with the nodes' .log files): a directory holding one is not reused."""


def _started(only: list[str] | None, external: bool) -> tuple[str, ...]:
    """Return the uaman nodes a run starts here: ``only``'s or all, less an external controller."""
    names = tuple(only) if only is not None else NODES
    return tuple(n for n in names if n != 'controller') if external else names


def _check_nodes_accept(cfg: Config, duration: float) -> None:
    """Build the reference the trajectory node builds at start.

    So a config it would refuse fails here, before any node starts (ConfigError with the
    node's reason).
    """
    length = reference_length(max(float(duration), cfg.run['duration']))  # as the trajectory node
    try:
        reference_from(cfg.trajectory, duration=length)
    except (ValueError, RuntimeError) as exc:
        raise ConfigError(f'{cfg.source}: the trajectory node would refuse it at start: {exc}') from None


def run(cfg: Config, *, out: Path, mode: str = 'lockstep', duration: float | None = None,
        composed: bool = False, domain: int | None = None, discovery: str = 'LOCALHOST',
        startup_timeout: float = 60.0, record: bool = True, bag: Path | None = None,
        storage: str = 'mcap', only: list[str] | None = None, priority: int | None = None,
        controller: str | None = None, controller_cmd: str | Sequence[str] | None = None,
        view: int | None = None, log=print) -> RunReport:
    """Run the three nodes on a config and return what happened.

    With ``record`` (the default) a recorder process writes every message to
    the rosbag2 bag ``bag`` (default ``out/bag``; it must not exist) in
    ``storage`` (mcap or sqlite3). ``only``: the subset of plant, trajectory,
    controller and recorder to start here (record then only when it holds the
    plant or the recorder). ``priority``: SCHED_FIFO priority of the nodes in
    realtime (None: the config's ``priority``, default 50; 0: off).
    ``controller``: the node name of an external controller that replaces
    uaman's (docs/contract.md); ``controller_cmd``: the command that starts it,
    run here (log ``out/external_controller.log``) and stopped with the run
    (without ``controller`` its node is found in the graph: uaman_tools.external).
    ``view``: also serve the run on a Foxglove WebSocket server on this port (the view
    node on ``view_parameters``). ``domain`` (None: a free one in 1..100) is this run's on this host
    for its whole length (``take_domain``): a second run on it here is refused at once.
    """
    if domain is not None and not 0 <= domain <= 232:
        raise ValueError(f'domain must be a ROS_DOMAIN_ID in 0..232 (0..101 on Linux to be safe), '
                         f'got {domain}')
    if view is not None:  # --view: refused before anything starts when the port is taken
        check_view_port(view)
    external = controller is not None or controller_cmd is not None
    command = split_command(controller_cmd) if controller_cmd is not None else []
    started = _started(only, external)
    given = domain is not None
    domain, locks = take_domain(domain, started)
    try:
        # another run's nodes there: refused; nodes of other names (observers): said
        others = check_domain(domain, started, discovery=discovery) if given else []
        kw: dict[str, Any] = dict(out=out, mode=mode, duration=duration, composed=composed, record=record,
                                  bag=bag, storage=storage, only=only, startup_timeout=startup_timeout,
                                  priority=priority, external=external, controller_cmd=command)
        plan = prepare(cfg, controller=controller, **kw)
        reserve_run_json(out / 'run.json')  # so that the run's verdict fits on a disk the run fills
        env = node_env(domain, discovery)
        procs: dict[str, subprocess.Popen] = {}
        logs = {}
        if command:  # the user's process first: its node is the one the others wait for
            ext_log = out / 'external_controller.log'
            fifo = 0 if mode == 'lockstep' else int(cfg.plant['priority'] if priority is None else priority)
            procs['controller'] = start_command(command, env=env, log=ext_log, priority=fifo)
            log(f'uaman run: started the controller command {shlex.join(command)} '
                f'(pid {procs["controller"].pid}, log {ext_log}'
                + (f', SCHED_FIFO priority {fifo} as the nodes' if fifo else '') + ')')
            try:
                if controller is None:
                    controller = find_controller(domain, discovery=discovery, proc=procs['controller'],
                                                 log=ext_log)
                    log(f'uaman run: the controller command\'s node is {controller!r}')
                    plan = prepare(cfg, controller=controller, again=True, **kw)
            except (RuntimeError, ValueError) as exc:
                code = stop_process(procs['controller'], group=True)
                report = RunReport(ok=False, out=out, mode=mode, failed=['controller'], messages=[str(exc)],
                                   exit_codes={'controller': code})
                write_report(report, domain=domain, duration=plan.duration, only=only, command=command)
                return report
        names, params, duration, bag = plan.names, plan.params, plan.duration, plan.bag
        stats_file, recorder_file = plan.stats_file, plan.recorder_file
        report = RunReport(ok=False, out=out, mode=mode, bag=bag, controller=controller if external else None)
        here = ', '.join(n for n in names if n != 'recorder')
        layout = 'one process' if composed else (f'{here} here' if only or external else 'three processes')
        ext = (f', controller: external {controller or "(to be found)"}' if external else '')
        log(f'uaman run: {cfg.source}, {mode}, {duration} s, ROS_DOMAIN_ID={domain}, '
            f'discovery {discovery}, {layout}{ext}'
            f'{f", recorded to {bag} ({storage})" if bag else ""}; logs in {out}')
        if others:
            log(f'other nodes on ROS_DOMAIN_ID={domain}: {", ".join(others)}')
        if view is not None:  # --view: one more process, started first (subscribed before the plant
            # starts), stopped after the others
            path = view_parameters(cfg, out / 'view.yaml', port=view, controller=controller or 'controller')
            procs['view'], logs['view'] = _start_node('uaman_ros.view_node', path, out / 'view.log', env)
            log(f'view: ws://127.0.0.1:{view} (Foxglove WebSocket; log {out / "view.log"})')
        for name in names:
            module = 'uaman_tools.composed' if name == 'composed' else NODE_MODULES[name]
            procs[name], logs[name] = _start_node(module, params, out / f'{name}.log', env)
        main = 'composed' if composed else ('plant' if 'plant' in procs else None)
        # (the plant gives up itself after its own startup_timeout, naming who is missing)
        limit = (max(startup_timeout, cfg.plant['startup_timeout'])
                 + duration * (30.0 if mode == 'lockstep' else 3.0))
        if main is None:
            limit = math.inf  # the plant runs elsewhere: until interrupted
            log('no plant here: running until Ctrl-C or SIGTERM')
        t0 = time.monotonic()
        cpu0 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
        # (monotonic s, CPU s per node) every 50 ms: all of the first CPU_HEAD (the loop starts in
        # there) and the last CPU_TAIL (it ends in there), so that a run of hours keeps a bounded list
        cpu_head: list[tuple[float, dict[str, float | None]]] = []
        cpu_tail: deque[tuple[float, dict[str, float | None]]] = deque(maxlen=CPU_TAIL)
        old_term = term_as_interrupt()
        try:
            while True:
                time.sleep(0.05)
                sample = (time.monotonic(), {n: cpu_seconds(p.pid) for n, p in procs.items()})
                (cpu_head if len(cpu_head) < CPU_HEAD else cpu_tail).append(sample)
                if 'view' in procs and procs['view'].poll() is not None:  # the run goes on without it
                    _view_ended(procs, logs, report, out, log)
                dead = [n for n, p in procs.items() if p.poll() is not None]
                if main in dead:
                    if procs[main].returncode != 0:
                        why = last_reason(out / f'{main}.log')  # such as a controller that never came
                        report.fail(main, f'{main} exited with code {procs[main].returncode}'
                                    + (f': {why}' if why else ''))
                    break
                if dead:
                    for n in dead:
                        if n == 'controller' and command:
                            why = last_reason(out / 'external_controller.log', errors=False)
                            who = f'the external controller {controller!r} (its command)'
                        else:
                            why, who = last_reason(out / f'{n}.log'), n
                        report.fail(n, f'{who} died during the run (exit code {procs[n].returncode})'
                                    + (f': {why}' if why else ''))
                    break
                if time.monotonic() - t0 > limit:
                    assert main is not None  # without a plant here the limit is infinite
                    report.fail(main, f'the run did not finish within {limit:.0f} s')
                    break
        except KeyboardInterrupt:
            if main is not None:
                report.messages.append('interrupted')
        finally:
            # from here a signal (a second Ctrl-C, SIGTERM) hurries the ordered stop, never skips it
            hurry = threading.Event()
            old = signals_hurry(hurry, log)
            wall = time.monotonic() - t0
        try:
            cpu1 = _stop_all(procs, logs, report, composed=composed, hurry=hurry,
                             group={'controller'} if command else set())
        finally:
            if old is not None:
                signal.signal(signal.SIGINT, old[signal.SIGINT])
                signal.signal(signal.SIGTERM, old_term if old_term is not None else old[signal.SIGTERM])
        for n, c1 in cpu1.items():
            c0 = cpu0.get(n)
            if c1 is not None and c0 is not None and wall > 0:
                report.cpu_percent[n] = 100.0 * (c1 - c0) / wall
        for n, code in report.exit_codes.items():
            if n == 'controller' and command:  # the user's process: how it ends on SIGINT is its own
                if code not in (0, None, -signal.SIGINT) and n not in report.failed:
                    report.messages.append(f'the controller command exited with code {code} when stopped')
            elif code not in (0, None, -signal.SIGINT) and n not in report.failed:
                report.fail(n, f'{n} exited with code {code} when stopped')
        if stats_file.exists() and (stats := read_stats(stats_file, 'plant', report, out)) is not None:
            report.stats = stats
            report.cpu_loop_percent = cpu_over(cpu_head + list(cpu_tail), stats.get('loop_monotonic_s'))
            check_steps(report, expected=int(round(duration / cfg.plant['dt'])))
            check_control(report, cfg.plant['dt'])
        elif main is not None and 'plant' not in report.failed and main not in report.failed:
            report.fail(main, 'the plant wrote no statistics' + disk_full(out))
        if bag is not None:
            check_recording(report, recorder_file, lockstep=mode == 'lockstep', out=out)
        report.ok = not report.failed
        write_report(report, domain=domain, duration=duration, only=only, command=command)
        return report
    finally:
        for fd in locks:
            os.close(fd)


def recorded_run(cfg: Config, out: Path, *, domain: int | None = None, log=print) -> Path:
    """Run ``cfg`` through the three nodes in lockstep, recorded into ``out``; return its bag.

    RuntimeError with the run's messages when it fails (the logs stay in ``out``).
    """
    rep = run(cfg, out=out, mode='lockstep', domain=domain, record=True, log=log)
    if not rep.ok or rep.bag is None:
        raise RuntimeError(f'{cfg.source or "the run"} through the nodes failed: {"; ".join(rep.messages)} '
                           f'(logs in {out})')
    return rep.bag


# -- the view (uaman run --view) ----------------------------------------------------

def check_view_port(port: int, host: str = '127.0.0.1', *, option: str = '--view') -> None:
    """Refuse (ValueError, one line) a view port outside 1..65535 or one that something listens on.

    ``option``: the command-line option that gave the port (named in the message).
    """
    import socket
    if not 1 <= port <= 65535:
        raise ValueError(f'{option}: the port must be in 1..65535, got {port}')
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind((host, port))
        except OSError as exc:
            raise ValueError(f'{option}: {host}:{port} is in use ({exc.strerror}); nothing was started: '
                             f'give another port ({option} PORT) or stop what listens there') from None


def view_parameters(cfg: Config, path: Path, *, port: int, host: str = '127.0.0.1',
                    name: str = 'view', diagnostics: bool = True, controller: str = 'controller') -> Path:
    """Write the view node's parameter file: the config's shared keys (model, dt, ...), host, port.

    ``name``: the node's name (its section of the file); ``diagnostics``: whether it publishes
    its status on /diagnostics (not when it joins another run's domain); ``controller``: the
    node whose run-time parameters it serves (an external controller's name).
    """
    from uaman_config.params import SHARED
    values = {p.name: cfg.controller[p.name] for p in SHARED if p.name in cfg.controller}
    values = {k: v for k, v in values.items() if not (isinstance(v, list) and not v)}
    values |= {'port': int(port), 'host': host, 'diagnostics': bool(diagnostics),
               'controller_name': controller}
    path.write_text(yaml.safe_dump({name: {'ros__parameters': values}}, sort_keys=False))
    return path


def _start_node(module: str, params: Path, log: Path, env: dict[str, str]):
    """Start a node (``python -m module``) on a parameter file, its output to ``log``; (process, open log)."""
    out = open(log, 'w')
    proc = subprocess.Popen([sys.executable, '-m', module, '--ros-args', '--params-file', str(params)],
                            env=env, stdout=out, stderr=subprocess.STDOUT, preexec_fn=die_with(os.getpid()))
    return proc, out


def _view_ended(procs: dict, logs: dict, report: RunReport, out: Path, log) -> None:
    """Say once why the view process ended during the run; the run goes on without it."""
    proc = procs.pop('view')
    logs.pop('view').close()
    why = last_reason(out / 'view.log')
    text = (f'the view ended during the run (exit code {proc.returncode}); the run goes on without it'
            + (f': {why}' if why else ''))
    report.messages.append(text)
    log(text)


def _stop_all(procs: dict[str, subprocess.Popen], logs: dict, report: RunReport, *,
              composed: bool, hurry: threading.Event, group: set[str] = set()) -> dict[str, float | None]:
    """Stop the nodes in STOP_ORDER, the recorder last.

    The recorder takes what is still in flight, then closes the bag. ``group``: the processes
    stopped as a whole process group (the user's controller command). Returns each node's CPU
    seconds before the stop.
    """
    cpu = {n: cpu_seconds(p.pid) for n, p in procs.items()}
    for n in (STOP_ORDER if not composed else ('composed',)) + ('recorder',):
        if n in procs:
            recorder = n == 'recorder'
            report.exit_codes[n] = stop_process(procs[n], timeout=30.0 if recorder else 10.0,
                                                hurry=None if recorder else hurry, group=n in group)
            if n in logs:  # (the user's command writes its own)
                logs[n].close()
    for n in procs:  # (a subset of STOP_ORDER was not started)
        if procs[n].poll() is None:
            report.exit_codes[n] = stop_process(procs[n], hurry=hurry)
    return cpu
