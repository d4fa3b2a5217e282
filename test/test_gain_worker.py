"""The controller's gain worker without ROS: the check, the jobs, the hand-over and the stop.

uaman_config.gain_worker holds what the controller node did around its gains; these tests
drive it as the node does (change from the post-set callback, poll from a timer), on a short
tvlqr run (0.5 s, horizon extension 0.5 s: gains along 2001 samples in about a second).
"""

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from uaman_config import config, gain_worker
from uaman_config.config import gain_reference_from, load_config
from uaman_config.gain_worker import GainWorker, LawChange, check_law
from uaman_control import registry
from uaman_control.registry import LAW_KEYS, make_law
from uaman_control.tvlqr import CACHE_ENV, GainCache
from uaman_sim.model import make_model

CONFIG = Path(__file__).resolve().parents[1] / 'config'
JOB_TIMEOUT = 120.0  # s: a job takes about 1 s; a loaded 2-core machine is given a wide margin


def _values(**changes):
    """Return the controller values of acrobot_tvlqr on a short run, with ``changes``."""
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml', ['/**.duration=0.5', 'controller.horizon_extension=0.5'])
    return dict(cfg.controller) | changes


@pytest.fixture
def worker(tmp_path, monkeypatch):
    """Yield a gain worker of the short tvlqr run, its gain cache in tmp_path; stopped after the test."""
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / 'gains'))
    w = GainWorker(_values(), nice=0)
    yield w
    w.stop()


def _pids(w: GainWorker) -> list[int]:
    """Return the pids of the worker's process (one, once started)."""
    assert w.pool is not None
    return list(w.pool._processes or {})


def _finish(w: GainWorker) -> list[LawChange]:
    """Poll ``w`` as the node's timer does until no job runs; what the polls returned."""
    out = []
    t0 = time.monotonic()
    while w.busy and time.monotonic() - t0 < JOB_TIMEOUT:
        got = w.poll()
        if got is not None:
            out.append(got)
        time.sleep(0.005)
    assert not w.busy, f'the job did not end within {JOB_TIMEOUT} s'
    return out


@pytest.mark.parametrize('law,change', [
    ('tvlqr', {'beta': 1.0}),
    ('tvlqr_smc', {'beta': 0.5, 'smc_eta': 0.2, 'r_weight': 50.0}),
])
def test_a_jobs_gains_equal_those_computed_directly(worker, *, law, change, tmp_path):
    """A job's gains equal those computed directly."""
    p = _values(law=law, **change)
    before = set((tmp_path / 'gains').glob('tvlqr-*.npz'))  # the start-up law's, computed in this process
    assert worker.change(p) is None  # queued: the node's next poll starts the job
    started, ready = _finish(worker)
    expected = [f'{k}={v}' for k, v in ({'law': law} | change).items() if v != _values()[k]]
    assert started.state == 'started' and sorted(started.changed) == sorted(expected)
    assert ready.state == 'ready' and ready.changed == started.changed
    assert 'gains computed off the loop in' in ready.note and 'gains along' in ready.gains
    assert set((tmp_path / 'gains').glob('tvlqr-*.npz')) - before  # the worker process computed them
    direct = make_law(make_model('acrobot'), gain_reference_from(p), law=law,
                      plant_integrator=p['integrator'], **{k: p[k] for k in LAW_KEYS[law]}, cache=GainCache())
    assert worker.law.name == law and worker.law.beta == change['beta']
    assert worker.law.gains.shape == direct.gains.shape
    assert np.max(np.abs(worker.law.gains - direct.gains)) <= 1e-12
    assert np.max(np.abs(worker.law.u_ff - direct.u_ff)) <= 1e-12


def test_the_old_law_runs_while_a_job_computes_and_a_later_change_waits_for_it(worker):
    """The old law runs while a job computes and a later change waits for it."""
    old = worker.law
    worker.start()
    (pid,) = _pids(worker)
    os.kill(pid, signal.SIGSTOP)  # the job cannot end before the checks below
    try:
        assert worker.change(_values(beta=1.0)) is None and worker.busy
        assert worker.poll().state == 'started' and worker.law is old
        assert worker.busy and worker.poll() is None and worker.law is old
        assert worker.change(_values(beta=1.5)) is None  # queued behind the job in hand
        assert worker.busy and worker.poll() is None and worker.law is old
    finally:
        os.kill(pid, signal.SIGCONT)
    restarted, ready = _finish(worker)
    # the first job's gains are outdated: the latest values are computed, naming both changes
    assert restarted.state == 'started' and restarted.changed == ['beta=1.0', 'beta=1.5']
    assert ready.state == 'ready' and ready.changed == ['beta=1.0', 'beta=1.5']
    assert worker.law is not old and worker.law.beta == 1.5 and old.beta == 2.0


def test_a_failed_job_keeps_the_old_law_and_says_why(worker):
    """A failed job keeps the old law and says why."""
    # a reference that cannot be built (the check builds none): the job fails, the old law stays
    old = worker.law
    assert worker.change(_values(kind='transfers', times=[0.0], waypoints=[])) is None
    started, failed = _finish(worker)
    assert started.state == 'started'
    assert failed.state == 'failed' and failed.changed == started.changed
    assert 'waypoints must hold one (q_a, q_u) pair per entry of times' in failed.error
    assert worker.law is old
    # the next change is measured against the law in use, not the failed values: one that keeps the
    # gains in use (the reference back, a key they do not depend on) takes over at once
    got = worker.change(_values(torque_limit=1.0))
    assert got is not None and got.state == 'ready' and worker.law.gains is old.gains
    # and one that needs new gains computes them from the law in use
    assert worker.change(_values(beta=1.0)) is None
    started, ready = _finish(worker)
    assert ready.state == 'ready' and worker.law.beta == 1.0


@pytest.mark.parametrize('change,same_gains', [({'eta': 2.0}, True), ({'law': 'paper'}, False)])
def test_a_change_without_new_gains_takes_over_at_once(worker, *, change, same_gains):
    """A change without new gains takes over at once."""
    old = worker.law
    got = worker.change(_values(**change))
    assert got.state == 'ready' and not worker.busy and worker.law is not old
    assert got.changed == [f'{k}={v}' for k, v in change.items()]
    assert worker.pool is None  # nothing computed off the loop: no worker process started
    if same_gains:
        assert worker.law.gains is old.gains and 'gains along' in got.gains
    else:
        assert worker.law.name == 'paper' and got.gains == ''
    assert worker.change(_values(**change)) is None  # the same values again: nothing changed


def test_stop_kills_a_stopped_worker_process(worker):
    """Stop kills a stopped worker process."""
    worker.start()
    procs = list(worker.pool._processes.values())
    (proc,) = procs
    os.kill(proc.pid, signal.SIGSTOP)  # the worker at its limit: starved, it never reads a sentinel
    assert worker.change(_values(beta=1.0)) is None and worker.poll().state == 'started'  # a job in hand
    t0 = time.monotonic()
    worker.stop()
    took = time.monotonic() - t0
    print(f'stop() took {took:.3f} s for a SIGSTOPped worker')
    assert not proc.is_alive() and proc.exitcode == -signal.SIGKILL
    assert took < 10.0  # measured above; the bound only says it did not wait for the worker
    assert worker.pool is None and not worker.busy


@pytest.mark.parametrize('change,reason', [
    ({'q_weights': [0.0, 0.0, 0.0, 0.0]}, 'positive entry'),
    ({'boundary_layer': 0.1}, 'boundary_layer = 0.1 applies only to paper,'),
    ({'law': 'paper', 'integral_weight': 1.0}, 'applies only to tvlqr or tvlqr_smc,'),
    ({'model_error': [0.1]}, 'model_error must hold one relative error per parameter'),
    ({}, None),
    ({'law': 'tvlqr_smc', 'beta': 3.0}, None),
])
def test_the_check_refuses_without_building(monkeypatch, *, change, reason):
    """The check refuses without building."""
    def built(*args, **kwargs):
        raise AssertionError('the check built a reference or a law')
    for module, name in ((config, 'make_reference'), (config, 'gain_reference_from'), (config, 'law_from'),
                         (gain_worker, 'gain_reference_from'), (gain_worker, 'law_from'),
                         (registry, 'make_law'), (config, 'make_law')):
        monkeypatch.setattr(module, name, built)
    if reason is None:
        check_law(_values(**change))
    else:
        with pytest.raises(ValueError, match=reason):
            check_law(_values(**change))
