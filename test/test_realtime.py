"""Real-time scheduling of the nodes' processes (uaman_ros.realtime, the priority parameter)."""

import ctypes
import gc
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from uaman_config.config import load_config
from uaman_ros import realtime
from uaman_tools.domains import node_env
from uaman_tools.runner import NODE_MODULES, write_params

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'acrobot_tvlqr.yaml'
_CAP_IPC_LOCK, _CAP_SYS_NICE, _PR_CAPBSET_DROP = 14, 23, 24


def _fifo_permitted() -> str:
    """'' where a process may take SCHED_FIFO here, else the reason."""
    code = 'import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))'
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True)
    return '' if r.returncode == 0 else f'SCHED_FIFO not permitted here: {r.stderr.strip()[-200:]}'


def _unprivileged() -> None:
    """In the child before exec: no CAP_SYS_NICE, CAP_IPC_LOCK, rtprio or memlock (a plain user)."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (_CAP_SYS_NICE, _CAP_IPC_LOCK):
        libc.prctl(_PR_CAPBSET_DROP, cap, 0, 0, 0)  # root's capabilities after exec lose it
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    resource.setrlimit(resource.RLIMIT_MEMLOCK, (64 * 1024, 64 * 1024))


# -- the module -----------------------------------------------------------------------

def test_refused_scheduling_gives_one_warning_that_names_the_fix(monkeypatch):
    """Refused scheduling gives one warning that names the fix."""
    calls = []

    def refuse(tid, policy, param):
        calls.append(tid)
        raise PermissionError(1, 'Operation not permitted')
    monkeypatch.setattr(os, 'sched_setscheduler', refuse)
    monkeypatch.setattr(realtime, 'lock_memory', lambda: 'mlockall: Cannot allocate memory')
    res = realtime.enable(50)
    assert len(calls) == 1  # gives up at the first refusal, not once per thread
    assert res.threads == 0 and not res.locked
    w = res.warning
    assert 'SCHED_FIFO priority 50' in w and 'Operation not permitted' in w and 'mlockall' in w
    assert 'limits.conf' in w and 'rtprio 99' in w and 'memlock' in w  # the fix, as ros2_control's
    assert '--cap-add=sys_nice' in w and '--ulimit rtprio=99' in w
    assert 'priority 0' in w  # and how to turn it off


def test_priority_zero_does_nothing_and_out_of_range_is_refused(monkeypatch):
    """Priority zero does nothing and out of range is refused."""
    monkeypatch.setattr(os, 'sched_setscheduler', lambda *a: pytest.fail('must not be called'))
    res = realtime.enable(0)
    assert res.warning == '' and res.threads == 0
    with pytest.raises(ValueError, match='1..99'):
        realtime.set_fifo(100)


def test_gc_frozen_after_start_up():
    """Gc frozen after start up."""
    gc.unfreeze()
    old = gc.get_threshold()
    try:
        garbage = [[i] for i in range(1000)]  # noqa: F841 (start-up objects)
        realtime.keep_gc_out_of_the_loop(threshold=12345)
        assert gc.get_freeze_count() >= 1000 and gc.get_threshold()[0] == 12345
    finally:
        gc.unfreeze()
        gc.set_threshold(*old)


def test_uaman_run_gives_every_node_its_priority_in_realtime_only(tmp_path):
    """Uaman run gives every node its priority in realtime only."""
    cfg = load_config(CONFIG)
    for mode, prio, want in (('realtime', None, 50), ('realtime', 70, 70), ('realtime', 0, 0),
                             ('lockstep', 70, 0)):
        f = write_params(cfg, tmp_path / 'p.yaml', mode=mode, duration=1.0, recorder={}, priority=prio)
        doc = yaml.safe_load(f.read_text())
        got = {n: doc[n]['ros__parameters']['priority'] for n in doc}
        # the recorder one below the loop, so that its flushes never hold up a step
        assert got == {'plant': want, 'trajectory': want, 'controller': want,
                       'recorder': max(want - 1, 0)}, (mode, prio)


def test_the_launch_passes_the_priority_on(tmp_path):
    """The launch passes the priority on."""
    from uaman_tools.launch_plan import launch_plan
    specs, _ = launch_plan(config=CONFIG, mode='realtime', priority=70, out=str(tmp_path / 'a'))
    doc = yaml.safe_load(Path(specs[0].parameters[0]).read_text())
    assert {n: doc[n]['ros__parameters']['priority'] for n in doc} == {
        'plant': 70, 'trajectory': 70, 'controller': 70, 'recorder': 69}
    with pytest.raises(ValueError, match='priority'):
        launch_plan(config=CONFIG, mode='realtime', priority=100, out=str(tmp_path / 'b'))


# -- a node process ---------------------------------------------------------------------

def _plant(tmp_path: Path, domain: int, *, mode: str, priority: int, preexec=None):
    params = tmp_path / 'plant.yaml'
    params.write_text(yaml.safe_dump({'plant': {'ros__parameters': {'mode': mode, 'priority': priority}}}))
    log = tmp_path / 'plant.log'
    proc = subprocess.Popen([sys.executable, '-m', NODE_MODULES['plant'], '--ros-args', '--params-file',
                             str(params)], env=node_env(domain), stdout=open(log, 'w'),
                            stderr=subprocess.STDOUT, preexec_fn=preexec)
    t0 = time.monotonic()  # the node waits for a controller: it has applied the priority by then
    while 'waiting for a controller' not in log.read_text() and time.monotonic() - t0 < 60.0:
        assert proc.poll() is None, log.read_text()
        time.sleep(0.1)
    time.sleep(1.0)  # run_nodes applies it once the node exists
    return proc, log


def _stop(proc) -> None:
    proc.send_signal(signal.SIGINT)
    proc.wait(20.0)


@pytest.mark.nodes
def test_a_realtime_node_runs_every_thread_sched_fifo_at_its_priority(domain, tmp_path):
    """A realtime node runs every thread SCHED FIFO at its priority."""
    why = _fifo_permitted()
    if why:
        pytest.skip(why)
    proc, log = _plant(tmp_path, domain, mode='realtime', priority=37)
    try:
        policies = realtime.thread_policies(proc.pid)
        text = log.read_text()
    finally:
        _stop(proc)
    assert len(policies) > 5  # the executor's and the middleware's threads
    assert set(policies.values()) == {(os.SCHED_FIFO, 37)}, policies
    assert 'SCHED_FIFO priority 37' in text and 'memory locked' in text and 'WARN' not in text


@pytest.mark.nodes
def test_a_node_not_permitted_warns_once_and_runs_on(domain, tmp_path):
    """A node not permitted warns once and runs on."""
    proc, log = _plant(tmp_path, domain, mode='realtime', priority=50, preexec=_unprivileged)
    try:
        policies = realtime.thread_policies(proc.pid)
        alive = proc.poll() is None
    finally:
        _stop(proc)
    text = log.read_text()
    assert alive and set(p for p, _ in policies.values()) == {os.SCHED_OTHER}
    warnings = [line for line in text.splitlines() if 'WARN' in line]
    assert len(warnings) == 1, text
    assert 'SCHED_FIFO priority 50' in warnings[0] and 'limits.conf' in warnings[0]
    assert '--cap-add=sys_nice' in warnings[0]


@pytest.mark.nodes
def test_a_lockstep_node_keeps_the_default_scheduler(domain, tmp_path):
    """A lockstep node keeps the default scheduler."""
    proc, log = _plant(tmp_path, domain, mode='lockstep', priority=50)
    try:
        policies = realtime.thread_policies(proc.pid)
    finally:
        _stop(proc)
    assert set(p for p, _ in policies.values()) == {os.SCHED_OTHER}
    assert 'SCHED_FIFO' not in log.read_text()


def test_cpu_over_the_loop_leaves_start_up_and_stop_out():
    """Cpu over the loop leaves start up and stop out."""
    from uaman_tools.processes import cpu_over

    # a node busy at start-up (2 s of CPU in 1 s), then 25 % of a core, then busy at the stop
    samples, cpu = [], 0.0
    for i in range(200):
        t = i * 0.05
        cpu += 0.1 if t < 1.0 or t > 8.0 else 0.0125
        samples.append((t, {'node': cpu, 'gone': None}))
    assert cpu_over(samples, [2.0, 7.5]) == {'node': pytest.approx(25.0)}
    assert cpu_over(samples, None) == {}
    assert cpu_over(samples, [2.0, 2.5]) == {}   # under 1 s of samples: no figure
    assert cpu_over(samples, [20.0, 30.0]) == {}  # no sample inside
