import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from uaman_traj import TABLE1, Transfer, acrobot_orbit, plan_transfer, transfer_sequence, u_bar
from uaman_traj import transfer as transfer_module
from uaman_traj.transfer import given_plan
from uaman_traj.cache import reference_cache_dir


def _derivatives_consistent(ref, tol):
    """Assert q' and q'' agree with central differences of q and q' (O(dt^2))."""
    dt = ref.dt
    num_dq = (ref.q[2:] - ref.q[:-2]) / (2 * dt)
    num_ddq = (ref.dq[2:] - ref.dq[:-2]) / (2 * dt)
    assert np.abs(num_dq - ref.dq[1:-1]).max() < tol
    assert np.abs(num_ddq - ref.ddq[1:-1]).max() < tol


@pytest.fixture(scope='module')
def orbit(acrobot):
    """Return the Acrobot's inverted orbit for 10 s at 1 ms."""
    return acrobot_orbit(acrobot, duration=10.0, dt=1e-3)


def test_orbit_is_feasible(acrobot, orbit):
    """The Acrobot orbit is feasible (1e-8), on y = 0 (1e-10), consistent and starts at rest at q_r(0)."""
    assert np.abs(orbit.residual()).max() < 1e-8
    y = 2 * orbit.q[:, 0] + orbit.q[:, 1] - math.pi
    assert np.abs(y).max() < 1e-10
    _derivatives_consistent(orbit, 1e-3)
    np.testing.assert_allclose(orbit.q[0], [0.3, math.pi - 0.6])
    np.testing.assert_allclose(orbit.dq[0], [0.0, 0.0])


def test_orbit_is_the_stable_oscillation(acrobot, orbit):
    """Orbit is the stable oscillation."""
    # q1'' = -15.000 sin q1 (corrected zero dynamics): amplitude kept, period close to 2 pi / sqrt(15)
    k = (acrobot.a4 - acrobot.a5) / (acrobot.a1 - acrobot.a2)
    assert k == pytest.approx(-15.0, abs=1e-3)
    q1 = orbit.q[:, 0]
    assert q1.max() == pytest.approx(0.3, abs=1e-9) and q1.min() == pytest.approx(-0.3, abs=1e-6)
    energy = 0.5 * orbit.dq[:, 0] ** 2 + k * np.cos(q1)  # first integral of q1'' = k sin q1
    assert np.ptp(energy) < 1e-9


def test_zero_dynamics_and_full_model_under_u_bar_agree(acrobot, orbit):
    """Zero dynamics and full model under u bar agree."""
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


# eq. 38 by hand for T1 on [0, 5] s with Table 1's alphas: a4 = 8/5 = 1.6, a5 = 2.5,
# a6 = 18/2.5 = 7.2, a7 = 9 (0 + 2.5)/2.5 = 9, a8 = 7.2, a9 = 9 (2.5 + 5)/2.5 = 27
_A1, _A2 = -0.3189, -0.3775
_D = math.pi / 6
_HAND = [
    (0.0, -math.pi / 6 + _D * (1 + math.tanh(-4)) / 2 + _A1 / math.cosh(-9) - _A2 / math.cosh(-27),
     -0.5235018974510185),
    (1.25, -math.pi / 6 + _D * (1 + math.tanh(-2)) / 2 + _A1 - _A2 / math.cosh(-18), -0.833081206585859),
    (2.5, -math.pi / 6 + _D / 2 + _A1 / math.cosh(9) - _A2 / math.cosh(-9), -0.2617849241703307),
    (3.75, -math.pi / 6 + _D * (1 + math.tanh(2)) / 2 + _A1 / math.cosh(18) - _A2, 0.3680824327725139),
    (5.0, -math.pi / 6 + _D * (1 + math.tanh(4)) / 2 + _A1 / math.cosh(27) - _A2 / math.cosh(9),
     -8.241451824133332e-05),
]


@pytest.mark.parametrize('t,formula,value', _HAND)
def test_profile_is_eq38_with_the_printed_constants(t, formula, value):
    """Profile is eq38 with the printed constants."""
    tr = Transfer(start=(-math.pi / 6, math.pi / 6), goal=(0.0, 0.0), t0=0.0, tf=5.0, alpha=(_A1, _A2))
    assert tr.constants() == pytest.approx((1.6, 2.5, 7.2, 9.0, 7.2, 27.0), rel=1e-15)
    assert formula == pytest.approx(value, rel=1e-14)
    assert float(tr.actuated(t)[0]) == pytest.approx(value, rel=1e-13, abs=1e-17)


def test_profile_constants_with_absolute_time_and_a_given_tm():
    """Profile constants with absolute time and a given tm."""
    tr = Transfer(start=(0, 0), goal=(0, 1), t0=5.0, tf=10.0, tm=6.0)
    assert tr.constants() == pytest.approx((8 / 5, 7.5, 18.0, 9 * 11, 18 / 4, 9 * 16 / 4), rel=1e-15)
    # the bumps' centres: (t0 + t_m)/2 and (t_m + tf)/2
    _, a5, a6, a7, a8, a9 = tr.constants()
    assert (a7 / a6, a9 / a8) == pytest.approx((5.5, 8.0))


def test_the_tails_at_t0_and_tf(planar):
    """tanh(-4) is not -1: q_a misses its ends by 3.35e-4 of the step (alpha = 0)."""
    tr = Transfer(start=(0.0, 0.0), goal=(1.0, 0.0), t0=0.0, tf=5.0)
    qa, dqa, _ = tr.actuated(np.array([0.0, 5.0]))
    np.testing.assert_allclose(qa, [(1 + math.tanh(-4)) / 2, (1 + math.tanh(4)) / 2], rtol=1e-14)
    assert qa[0] == pytest.approx(3.3535e-4, rel=1e-4)
    np.testing.assert_allclose(dqa, 0.8 / math.cosh(4) ** 2, rtol=1e-12)


@pytest.mark.parametrize('tm', [None, 1.2])
def test_profile_derivatives_are_exact(tm):
    """Profile derivatives are exact."""
    tr = Transfer(start=(0.3, -0.2), goal=(-0.4, 0.5), t0=0.5, tf=3.5, alpha=(0.7, -1.1), tm=tm)
    t = np.linspace(0.5, 3.5, 61)
    h = 1e-6  # truncation h^2 q'''' / 6 below 1e-7 with bumps 18 / 0.7 s^-1 wide
    q_p, dq_p, _ = tr.actuated(t + h)
    q_m, dq_m, _ = tr.actuated(t - h)
    _, dq, ddq = tr.actuated(t)
    np.testing.assert_allclose((q_p - q_m) / (2 * h), dq, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose((dq_p - dq_m) / (2 * h), ddq, rtol=1e-7, atol=1e-7)
    assert np.abs(ddq).max() > 10.0  # not a trivial comparison


@pytest.mark.parametrize('name', ['T1', 'T2'])
def test_shooting_from_table1_finds_table1s_root(planar, name):
    """Shooting from table1 finds table1s root."""
    case = TABLE1[name]
    plan = plan_transfer(planar, start=case['start'], goal=case['goal'], t0=case['t0'], tf=case['tf'])
    assert plan.table1 == name and 'Table 1' in plan.root
    assert np.abs(plan.residual).max() < 1e-10
    for got, printed in zip(plan.transfer.alpha, case['alpha']):
        assert abs(got - printed) < 0.02 and math.copysign(1, got) == math.copysign(1, printed)
    qu, dqu = plan.transfer.integrate(planar).y[:, -1]
    assert qu == pytest.approx(case['goal'][1], abs=1e-9)
    assert dqu == pytest.approx(0.0, abs=1e-9)
    # the printed alphas leave a residual: q_u does not end at rest on target
    printed = given_plan(planar, start=case['start'], goal=case['goal'], t0=case['t0'], tf=case['tf'],
                         alpha=case['alpha'])
    assert printed.root == 'given' and np.abs(printed.residual).max() > 1e-3


def _rk4_end(alpha, start, goal, t0, tf, a2, a3, h=1e-4):
    """Eq. 41 from (q_u0, 0) by classical RK4, with eqs. 38-40 written out here."""
    qa0, qaf = start[0], goal[0]
    tm = 0.5 * (t0 + tf)
    a4, a5 = 8 / (tf - t0), (t0 + tf) / 2
    a6, a7 = 18 / (tm - t0), 9 * (t0 + tm) / (tm - t0)
    a8, a9 = 18 / (tf - tm), 9 * (tm + tf) / (tf - tm)

    def qa_d(t):
        x0, x1, x2 = a4 * t - a4 * a5, a6 * t - a7, a8 * t - a9
        c0, c1, c2 = math.cosh(x0), math.cosh(x1), math.cosh(x2)
        s0, s1, s2 = math.sinh(x0), math.sinh(x1), math.sinh(x2)
        d1 = (0.5 * a4 * (qaf - qa0) / c0 ** 2 - a6 * alpha[0] * s1 / c1 ** 2
              + a8 * alpha[1] * s2 / c2 ** 2)                                                  # eq. 39
        d2 = (-a4 ** 2 * (qaf - qa0) * s0 / c0 ** 3
              - a6 ** 2 * alpha[0] / c1 ** 3 + a6 ** 2 * alpha[0] * s1 ** 2 / c1 ** 3
              + a8 ** 2 * alpha[1] / c2 ** 3 - a8 ** 2 * alpha[1] * s2 ** 2 / c2 ** 3)
        return d1, d2                                                                          # eq. 40

    def f(t, q, dq):
        d1, d2 = qa_d(t)
        return dq, -((a3 + a2 * math.cos(q)) * d2 + a2 * d1 * d1 * math.sin(q)) / a3          # eq. 41

    q, dq = start[1], 0.0
    n = int(round((tf - t0) / h))
    for i in range(n):
        t = t0 + i * h
        k1 = f(t, q, dq)
        k2 = f(t + h / 2, q + h / 2 * k1[0], dq + h / 2 * k1[1])
        k3 = f(t + h / 2, q + h / 2 * k2[0], dq + h / 2 * k2[1])
        k4 = f(t + h, q + h * k3[0], dq + h * k3[1])
        q += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        dq += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return q, dq


def test_a_transfer_outside_table1_checked_by_an_independent_rk4(planar):
    """A transfer outside table1 checked by an independent RK4."""
    start, goal, t0, tf = (0.2, 0.1), (-0.3, -0.4), 0.0, 3.0
    plan = plan_transfer(planar, start=start, goal=goal, t0=t0, tf=tf)
    assert plan.table1 == '' and plan.root.startswith('smallest |alpha|')
    assert np.abs(plan.residual).max() < 1e-10
    # the smaller of the two known roots, (0.69, 0.76) and (1.94, -2.03)
    assert plan.transfer.alpha == pytest.approx((0.6917, 0.7635), abs=1e-3)
    qu, dqu = _rk4_end(plan.transfer.alpha, start, goal, t0, tf, planar.a2, planar.a3)
    assert abs(qu - goal[1]) < 1e-6 and abs(dqu) < 1e-5


@pytest.mark.parametrize('start,goal,t0,tf', [
    ((0.3, -0.2), (1.0, 0.4), 0.0, 4.0),
    ((0.0, 0.0), (0.5, -0.3), 2.0, 5.0),
])
def test_shooting_other_transfers(planar, start, goal, t0, tf):
    """Shooting reaches the goal of transfers other than T1 and T2 at rest (1e-9)."""
    plan = plan_transfer(planar, start=start, goal=goal, t0=t0, tf=tf)
    qu, dqu = plan.transfer.integrate(planar).y[:, -1]
    assert qu == pytest.approx(goal[1], abs=1e-9) and dqu == pytest.approx(0.0, abs=1e-9)
    qa, dqa, _ = plan.transfer.actuated(np.array([t0, tf]))
    # the tails of eq. 38: 3.35e-4 of the step plus 2.5e-4 of each alpha at most
    miss = 3.36e-4 * abs(goal[0] - start[0]) + 2.5e-4 * np.abs(plan.transfer.alpha).sum()
    np.testing.assert_allclose(qa, [start[0], goal[0]], atol=miss)
    assert np.abs(qa - [start[0], goal[0]]).max() > 1e-5  # and they are there


_SHORT = {'start': (0.0, 0.0), 'goal': (0.5, -0.3), 't0': 2.0, 'tf': 5.0}


def _no_shooting(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError('the shooting ran although a kept plan solves the transfer')
    monkeypatch.setattr(transfer_module, 'root', refuse)


def test_a_kept_plan_is_reused_from_disk(planar, tmp_path, monkeypatch):
    """A kept plan is reused from disk."""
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
    """A damaged plan is solved again."""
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
    """Reference cache dir from the environment."""
    monkeypatch.setenv('UAMAN_REFERENCE_CACHE', str(tmp_path))
    assert reference_cache_dir() == tmp_path
    monkeypatch.setenv('UAMAN_REFERENCE_CACHE', 'off')
    assert reference_cache_dir() is None
    monkeypatch.delenv('UAMAN_REFERENCE_CACHE')
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path))
    assert reference_cache_dir() == tmp_path / 'uaman' / 'transfers'


def _segment(ref, i: int) -> Transfer:
    """Return the i-th transfer of a sequence, rebuilt from what the reference says of itself."""
    w, times = ref.info['waypoints'], ref.info['times']
    return Transfer(start=tuple(w[i]), goal=tuple(w[i + 1]), t0=times[i], tf=times[i + 1],
                    alpha=tuple(ref.info['alphas'][i]))


def _assert_waypoints_hold_their_computed_tails(ref) -> None:
    """At each waypoint: q_a, q_a' are eq. 38's own values (its tails), q_u the waypoint at rest.

    Segment i owns [t_i, t_i+1) (the last one its end too) and starts from its
    waypoint: q_u, q_u' exact there; at the end q_u meets the goal within the
    plan's residual. q_a misses its waypoint by eq. 38's tails, no more than
    3.36e-4 of the step plus 2.5e-4 of each alpha (test_shooting_other_transfers).
    """
    w, times = ref.info['waypoints'], ref.info['times']
    for i, (t, wp) in enumerate(zip(times, w)):
        k = int(round(t / ref.dt))
        seg = _segment(ref, min(i, len(w) - 2))
        qa, dqa, _ = seg.actuated(np.array([t]))
        assert (ref.q[k][0], ref.dq[k][0]) == (qa[0], dqa[0])
        step = abs(seg.goal[0] - seg.start[0])
        assert abs(ref.q[k][0] - wp[0]) <= 3.36e-4 * step + 2.5e-4 * np.abs(seg.alpha).sum()
        if i < len(w) - 1:
            assert (ref.q[k][1], ref.dq[k][1]) == (wp[1], 0.0)
        else:
            residual = ref.info['end_residuals'][-1]
            assert abs(ref.q[k][1] - wp[1]) <= abs(residual[0]) + 1e-12 < 1e-9
            assert abs(ref.dq[k][1]) <= abs(residual[1]) + 1e-12 < 1e-9


def test_sequence_is_feasible_and_static_at_the_waypoints(planar):
    """Sequence is feasible and static at the waypoints."""
    ref = transfer_sequence(planar, waypoints=[(-math.pi / 6, math.pi / 6), (0, 0), (0, math.pi / 2)],
                            times=[0, 5, 10], dt=1e-3, duration=11.0)
    assert len(ref) == 11001
    assert np.abs(ref.residual()).max() < 1e-8
    _assert_waypoints_hold_their_computed_tails(ref)
    np.testing.assert_allclose(ref.q[-1], (0, math.pi / 2))
    assert len(ref.info['alphas']) == 2
    # held after the end
    assert ref.sample(10 ** 6) == ref.sample(len(ref) - 1)


def test_transfer_refuses_bad_times():
    """Transfer refuses bad times."""
    with pytest.raises(ValueError, match='tf > t0'):
        Transfer(start=(0, 0), goal=(1, 0), t0=2.0, tf=1.0)
    with pytest.raises(ValueError, match='t_m'):
        Transfer(start=(0, 0), goal=(1, 0), t0=0.0, tf=1.0, tm=3.0)


def test_printed_alphas_run_as_given_and_report_their_residual(planar):
    """Printed alphas run as given and report their residual."""
    from uaman_traj.build import make_reference
    printed = [TABLE1['T1']['alpha'], TABLE1['T2']['alpha']]
    ref = make_reference(planar, kind='transfers', dt=1e-3, duration=10.0,
                         alphas=[a for pair in printed for a in pair])
    assert ref.info['alphas_source'] == 'given' and ref.info['alphas'] == [list(a) for a in printed]
    for case, got in zip(('T1', 'T2'), ref.info['end_residuals']):
        c = TABLE1[case]
        qu, dqu = _rk4_end(c['alpha'], c['start'], c['goal'], c['t0'], c['tf'], planar.a2, planar.a3)
        assert got == pytest.approx([qu - c['goal'][1], dqu], abs=1e-8)
        assert max(abs(got[0]), abs(got[1])) > 3e-3  # the printed alphas miss the goal at rest
    # each segment from its own start: T2 starts at (0, 0) at rest, whatever T1 left
    t2 = _segment(ref, 1)
    assert ref.q[5000][0] == t2.actuated(5.0)[0] and ref.q[5000][1] == 0.0 and ref.dq[5000][1] == 0.0
    assert np.abs(ref.residual()).max() < 1e-8  # still feasible within each segment
    with pytest.raises(ValueError, match='one .alpha1, alpha2. pair per transfer'):
        make_reference(planar, kind='transfers', dt=1e-3, duration=10.0, alphas=[0.1, 0.2])
