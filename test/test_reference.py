import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from uaman_traj import TABLE1, Transfer, acrobot_orbit, plan_transfer, transfer_sequence, u_bar
from uaman_traj import transfer as transfer_module
from uaman_traj.cache import reference_cache_dir


def _derivatives_consistent(ref, tol):
    """q' and q'' agree with central differences of q and q' (O(dt^2))."""
    dt = ref.dt
    num_dq = (ref.q[2:] - ref.q[:-2]) / (2 * dt)
    num_ddq = (ref.dq[2:] - ref.dq[:-2]) / (2 * dt)
    assert np.abs(num_dq - ref.dq[1:-1]).max() < tol
    assert np.abs(num_ddq - ref.ddq[1:-1]).max() < tol


@pytest.fixture(scope='module')
def orbit(acrobot):
    return acrobot_orbit(acrobot, duration=10.0, dt=1e-3)


def test_orbit_is_feasible(acrobot, orbit):
    assert np.abs(orbit.residual()).max() < 1e-8
    y = 2 * orbit.q[:, 0] + orbit.q[:, 1] - math.pi
    assert np.abs(y).max() < 1e-10
    _derivatives_consistent(orbit, 1e-3)
    np.testing.assert_allclose(orbit.q[0], [0.3, math.pi - 0.6])
    np.testing.assert_allclose(orbit.dq[0], [0.0, 0.0])


def test_orbit_is_the_stable_oscillation(acrobot, orbit):
    # q1'' = -15.000 sin q1 (corrected zero dynamics): amplitude kept, period close to 2 pi / sqrt(15)
    k = (acrobot.a4 - acrobot.a5) / (acrobot.a1 - acrobot.a2)
    assert k == pytest.approx(-15.0, abs=1e-3)
    q1 = orbit.q[:, 0]
    assert q1.max() == pytest.approx(0.3, abs=1e-9) and q1.min() == pytest.approx(-0.3, abs=1e-6)
    energy = 0.5 * orbit.dq[:, 0] ** 2 + k * np.cos(q1)  # first integral of q1'' = k sin q1
    assert np.ptp(energy) < 1e-9


def test_zero_dynamics_and_full_model_under_u_bar_agree(acrobot, orbit):
    def f(_t, x):
        q, dq = x[:2], x[2:]
        u = u_bar(acrobot, q, dq)
        return np.concatenate([dq, acrobot.accel_matrix(q, dq, acrobot.B * u)])

    t = orbit.t[:3001]
    sol = solve_ivp(f, (0, t[-1]), orbit.state(0), t_eval=t, method='DOP853', rtol=1e-12, atol=1e-13)
    assert np.abs(sol.y[:2].T - orbit.q[:3001]).max() < 1e-7
    assert np.abs(sol.y[2:].T - orbit.dq[:3001]).max() < 1e-6
    # and u_bar is the feedforward of the reference
    for k in (0, 700, 2500):
        assert u_bar(acrobot, orbit.q[k], orbit.dq[k]) == pytest.approx(orbit.u_ff[k], rel=1e-8)


@pytest.mark.parametrize('name', ['T1', 'T2'])
def test_shooting_reaches_table1_goals_at_rest(planar, name):
    case = TABLE1[name]
    plan = plan_transfer(planar, start=case['start'], goal=case['goal'], t0=case['t0'], tf=case['tf'])
    assert np.abs(plan.residual).max() < 1e-10
    qu, dqu = plan.transfer.integrate(planar).y[:, -1]
    assert qu == pytest.approx(case['goal'][1], abs=1e-9)
    assert dqu == pytest.approx(0.0, abs=1e-9)
    # the printed alphas do not end at rest on target in this profile
    printed = Transfer(start=case['start'], goal=case['goal'], t0=case['t0'], tf=case['tf'],
                       alpha=case['alpha'])
    assert np.abs(printed.end_error(planar)).max() > 1e-3


@pytest.mark.parametrize('start,goal,t0,tf', [
    ((0.3, -0.2), (1.0, 0.4), 0.0, 4.0),
    ((0.0, 0.0), (0.5, -0.3), 2.0, 5.0),
    ((0.0, 0.5), (0.0, 0.0), 0.0, 6.0),
])
def test_shooting_other_transfers(planar, start, goal, t0, tf):
    plan = plan_transfer(planar, start=start, goal=goal, t0=t0, tf=tf)
    qu, dqu = plan.transfer.integrate(planar).y[:, -1]
    assert qu == pytest.approx(goal[1], abs=1e-9) and dqu == pytest.approx(0.0, abs=1e-9)
    qa, dqa, _ = plan.transfer.actuated(np.array([t0, tf]))
    np.testing.assert_allclose(qa, [start[0], goal[0]], atol=5e-4)


_SHORT = {'start': (0.0, 0.0), 'goal': (0.5, -0.3), 't0': 2.0, 'tf': 5.0}


def _no_shooting(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError('the shooting ran although a kept plan solves the transfer')
    monkeypatch.setattr(transfer_module, 'root', refuse)


def test_a_kept_plan_is_reused_from_disk(planar, tmp_path, monkeypatch):
    solved = plan_transfer(planar, **_SHORT, cache_dir=tmp_path)
    files = list(tmp_path.glob('transfer-*.json'))
    assert len(files) == 1
    monkeypatch.setattr(transfer_module, '_MEMORY', {})  # as in a new process
    _no_shooting(monkeypatch)
    kept = plan_transfer(planar, **_SHORT, cache_dir=tmp_path)
    assert kept.transfer == solved.transfer and kept.residual == solved.residual
    assert np.abs(kept.residual).max() < 1e-10
    # other inputs are another plan
    monkeypatch.undo()
    other = plan_transfer(planar, **{**_SHORT, 'goal': (0.5, -0.2)}, cache_dir=tmp_path)
    assert other.transfer.alpha != solved.transfer.alpha
    assert len(list(tmp_path.glob('transfer-*.json'))) == 2


@pytest.mark.parametrize('damage', ['alpha', 'nan', 'garbage', 'huge'])
def test_a_damaged_plan_is_solved_again(planar, tmp_path, monkeypatch, damage):
    solved = plan_transfer(planar, **_SHORT, cache_dir=tmp_path)
    (path,) = tmp_path.glob('transfer-*.json')
    doc = json.loads(path.read_text())
    a1, a2 = doc['alpha']
    doc['alpha'] = {'alpha': [a1 + 1e-3, a2], 'nan': [float('nan'), a2], 'huge': [1e300, a2]}.get(damage)
    path.write_text('{not json' if damage == 'garbage' else json.dumps(doc))
    monkeypatch.setattr(transfer_module, '_MEMORY', {})
    again = plan_transfer(planar, **_SHORT, cache_dir=tmp_path)
    assert again.transfer == solved.transfer
    assert np.abs(again.residual).max() < 1e-10
    assert json.loads(path.read_text())['alpha'] == list(solved.transfer.alpha)


def test_reference_cache_dir_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv('UAMAN_REFERENCE_CACHE', str(tmp_path))
    assert reference_cache_dir() == tmp_path
    monkeypatch.setenv('UAMAN_REFERENCE_CACHE', 'off')
    assert reference_cache_dir() is None
    monkeypatch.delenv('UAMAN_REFERENCE_CACHE')
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path))
    assert reference_cache_dir() == tmp_path / 'uaman' / 'transfers'


def test_sequence_is_feasible_and_static_at_the_waypoints(planar):
    ref = transfer_sequence(planar, waypoints=[(-math.pi / 6, math.pi / 6), (0, 0), (0, math.pi / 2)],
                            times=[0, 5, 10], dt=1e-3, duration=11.0)
    assert len(ref) == 11001
    assert np.abs(ref.residual()).max() < 1e-8
    for k, (qa, qu) in ((0, (-math.pi / 6, math.pi / 6)), (5000, (0, 0)), (10000, (0, math.pi / 2))):
        np.testing.assert_allclose(ref.q[k], (qa, qu), atol=1e-4)
        np.testing.assert_allclose(ref.dq[k], (0, 0), atol=1e-3)
    np.testing.assert_allclose(ref.q[-1], (0, math.pi / 2))
    assert len(ref.info['alphas']) == 2
    # held after the end
    assert ref.sample(10 ** 6) == ref.sample(len(ref) - 1)


def test_transfer_refuses_bad_times():
    with pytest.raises(ValueError, match='tf > t0'):
        Transfer(start=(0, 0), goal=(1, 0), t0=2.0, tf=1.0)
    with pytest.raises(ValueError, match='t_m'):
        Transfer(start=(0, 0), goal=(1, 0), t0=0.0, tf=1.0, tm=3.0)
