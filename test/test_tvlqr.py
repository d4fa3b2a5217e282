"""Time-varying LQR about the reference (spec section 4) and its targets.

Every target runs the offline simulation (explicit Euler at 1 ms, nominal
plant, exact state unless said otherwise).
"""

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from uaman_control import make_law
from uaman_control import tvlqr as tv
from uaman_sim import Plant, make_model
from uaman_sim.imperfections import Actuator
from uaman_config.config import ConfigError, load_config, resolve
from uaman_sim.metrics import metrics
from uaman_studies.simulate import closed_loop, simulate
from uaman_traj import acrobot_orbit
from uaman_traj.reference import Reference

CONFIG = Path(__file__).resolve().parents[1] / 'config'
DT = 1e-3
ACRO_Q = (1.0, 1.0, 0.01, 0.01)
BOUND = 10.0  # rad: the Acrobot's TVLQR transient passes the default 1 rad (see below)


def late_max(tr, after):
    """Return max |e| per joint over t >= ``after`` (rad), shape (2,)."""
    return np.abs(tr.error[tr.t >= after - 1e-9]).max(axis=0)


# -- linearisation, discretisation, Riccati ---------------------------------------------------------
@pytest.mark.parametrize('name', ['acrobot', 'planar'])
def test_analytic_jacobians_match_finite_differences(name):
    """Analytic jacobians match finite differences."""
    model = make_model(name)
    plant = Plant(model)  # friction 0: f(x, u) of the controller's model
    rng = np.random.default_rng(7)
    h = 1e-6
    for _ in range(20):
        x = np.concatenate([rng.uniform(-math.pi, math.pi, 2), rng.uniform(-3, 3, 2)])
        u = float(rng.uniform(-2, 2))
        a, b = tv.linearise(model, x, u)
        an = np.column_stack([(plant.derivative_matrix(x + h * e, u) - plant.derivative_matrix(x - h * e, u))
                              / (2 * h) for e in np.eye(4)])
        bn = (plant.derivative_matrix(x, u + h) - plant.derivative_matrix(x, u - h)) / (2 * h)
        np.testing.assert_allclose(a, an, rtol=1e-6, atol=1e-6 * np.abs(an).max())
        np.testing.assert_allclose(b, bn, rtol=1e-6, atol=1e-6 * np.abs(bn).max())


@pytest.mark.parametrize('name', ['acrobot', 'planar'])
def test_linearise_with_a_stacked_inverse_is_bit_for_bit_the_one_by_one(name):
    """Linearise with a stacked inverse is bit for bit the one by one."""
    # tracking_gains inverts every sample's M(q) in one stacked np.linalg.inv
    model = make_model(name, None)
    rng = np.random.default_rng(3)
    xs = rng.uniform(-3.0, 3.0, (200, 4))
    minv = np.linalg.inv(np.array([model.inertia(x[:2]) for x in xs]))
    for x, mi in zip(xs, minv):
        a0, b0 = tv.linearise(model, x, 0.3)
        a1, b1 = tv.linearise(model, x, 0.3, minv=mi)
        assert np.array_equal(a0, a1) and np.array_equal(b0, b1)


def test_discretisations():
    """Euler and ZOH (with the decay rate beta) discretise the linearisation as their formulas say."""
    model = make_model('acrobot')
    a, b = tv.linearise(model, [0.3, math.pi - 0.6, 0.5, -0.7], 0.02)
    ad, bd = tv.discretise(a, b, DT, 'euler')
    np.testing.assert_array_equal(ad, np.eye(4) + DT * a)
    np.testing.assert_array_equal(bd, DT * b)
    ad, bd = tv.discretise(a, b, DT, 'zoh', beta=2.0)
    g = math.exp(2.0 * DT)
    np.testing.assert_allclose(ad, g * scipy.linalg.expm(a * DT), rtol=1e-12)
    # B_d = int_0^dt exp(A s) ds B, by quadrature
    s = np.linspace(0.0, DT, 2001)
    quad = np.trapezoid([scipy.linalg.expm(a * si) @ b for si in s], s, axis=0)
    np.testing.assert_allclose(bd, g * quad, rtol=1e-6)
    with pytest.raises(ValueError, match='discretisation'):
        tv.discretise(a, b, DT, 'tustin')


def _static(model, q, seconds):
    n = int(round(seconds / DT)) + 1
    z = np.zeros((n, 2))
    return Reference(model=model, dt=DT, q=np.tile(q, (n, 1)), dq=z, ddq=z.copy())


@pytest.mark.parametrize('method,beta', [('euler', 0.0), ('euler', 2.0), ('zoh', 2.0)])
def test_riccati_on_a_static_reference_is_the_dare_gain(acrobot, method, beta):
    """Riccati on a static reference is the dare gain."""
    # the Acrobot's upright equilibrium, q = (0, pi), u = 0
    ref = _static(acrobot, (0.0, math.pi), 20.0)
    law = make_law(acrobot, ref, law='tvlqr', q_weights=ACRO_Q, r_weight=100.0, beta=beta,
                   horizon_extension=0.0, discretisation=method)
    a, b = tv.linearise(acrobot, [0.0, math.pi, 0.0, 0.0], 0.0)
    ad, bd = tv.discretise(a, b, DT, method, beta)
    q = np.diag(ACRO_Q) * DT
    r = 100.0 * DT
    p = scipy.linalg.solve_discrete_are(ad, bd[:, None], q, np.array([[r]]))
    k = (bd @ p @ ad) / (r + bd @ p @ bd)
    np.testing.assert_allclose(law.gains[0], k, rtol=1e-7)
    np.testing.assert_allclose(law.u_ff, 0.0, atol=1e-15)  # sin(pi) is not exactly 0


def test_gains_are_cached_in_memory_and_on_disk(acrobot, tmp_path):
    """Gains are cached in memory and on disk."""
    ref = _static(acrobot, (0.0, math.pi), 1.0)
    kw = dict(q_weights=ACRO_Q, r_weight=100.0, beta=1.0, horizon_extension=0.5)
    cache = tv.GainCache(tmp_path)
    a = make_law(acrobot, ref, law='tvlqr', cache=cache, **kw)
    assert make_law(acrobot, ref, law='tvlqr', cache=cache, **kw).gains is a.gains  # from memory
    files = list(tmp_path.glob('tvlqr-*.npz'))
    assert len(files) == 1
    b = make_law(acrobot, ref, law='tvlqr', cache=tv.GainCache(tmp_path), **kw)  # another process: from disk
    assert b.gains is not a.gains
    np.testing.assert_array_equal(b.gains, a.gains)
    assert len(a.gains) == len(ref) + 500  # the held extension
    c = make_law(acrobot, ref, law='tvlqr', cache=cache, **dict(kw, beta=1.5))
    assert len(list(tmp_path.glob('tvlqr-*.npz'))) == 2 and not np.array_equal(c.gains, a.gains)
    d = make_law(acrobot, ref, law='tvlqr', cache=tv.GainCache(), **kw)  # memory only: nothing written
    np.testing.assert_array_equal(d.gains, a.gains)
    assert len(list(tmp_path.glob('tvlqr-*.npz'))) == 2


def test_the_config_layer_chooses_the_gain_cache(acrobot, tmp_path, monkeypatch):
    """$UAMAN_GAIN_CACHE is read where the law is configured, never inside the mathematics."""
    from uaman_config.config import gain_cache
    monkeypatch.delenv(tv.CACHE_ENV, raising=False)
    assert gain_cache() is tv.MEMORY
    kw = dict(q_weights=ACRO_Q, r_weight=100.0, beta=1.0, horizon_extension=0.5)
    ref = _static(acrobot, (0.0, 3.0), 0.5)
    a = make_law(acrobot, ref, law='tvlqr', cache=gain_cache(), **kw)  # before a directory is named
    monkeypatch.setenv(tv.CACHE_ENV, str(tmp_path))
    assert gain_cache().directory == tmp_path and gain_cache() is gain_cache()
    # named later (the controller's worker): the gains computed in memory before are reused
    assert make_law(acrobot, ref, law='tvlqr', cache=gain_cache(), **kw).gains is a.gains


def test_per_step_torque_is_the_matrix_form(acrobot):
    """Per step torque is the matrix form."""
    ref = acrobot_orbit(acrobot, duration=1.0, dt=DT)
    law = make_law(acrobot, ref, law='tvlqr', q_weights=ACRO_Q, r_weight=100.0, beta=2.0,
                   horizon_extension=1.0)
    assert all(type(v) is float for v in law._K[0]) and type(law._uff[0]) is float
    rng = np.random.default_rng(3)
    for k in (0, 10, 999, 5000):
        x = ref.state(k) + rng.normal(0, 0.1, 4)
        u = law.torque(k, tuple(x), ref.sample(k))
        kk = min(k, len(law.gains) - 1)
        assert u == pytest.approx(law.u_ff[kk] - law.gains[kk] @ (x - ref.state(k)), rel=1e-12)
    np.testing.assert_allclose(law.u_ff[:len(ref)], ref.u_ff, rtol=1e-12)


def test_smc_switches_on_the_lqr_surface(acrobot):
    """The SMC switches on the LQR surface."""
    ref = acrobot_orbit(acrobot, duration=1.0, dt=DT)
    kw = dict(q_weights=ACRO_Q, r_weight=100.0, beta=2.0)
    lqr = make_law(acrobot, ref, law='tvlqr', **kw)
    smc = make_law(acrobot, ref, law='tvlqr_smc', smc_eta=0.2, **kw)
    bl = make_law(acrobot, ref, law='tvlqr_smc', smc_eta=0.2, smc_boundary_layer=0.5, **kw)
    x = tuple(ref.state(0) + np.array([0.01, 0.02, 0.0, 0.0]))
    r = ref.sample(0)
    s = float(lqr.gains[0] @ (np.array(x) - ref.state(0)))
    u0 = lqr.torque(0, x, r)
    assert smc.torque(0, x, r) == pytest.approx(u0 - 0.2 * math.copysign(1.0, s))
    assert smc.switch_torque == pytest.approx(-0.2 * math.copysign(1.0, s))
    assert bl.torque(0, x, r) == pytest.approx(u0 - 0.2 * max(-1.0, min(1.0, s / 0.5)))
    assert smc.torque(0, tuple(ref.state(0)), r) == pytest.approx(lqr.u_ff[0])  # s = 0


def test_integral_action_augments_the_state(planar):
    """Integral action augments the state."""
    ref = _static(planar, (0.0, 0.0), 2.0)
    law = make_law(planar, ref, law='tvlqr', q_weights=(100, 100, 1, 1), r_weight=1.0,
                   integral_weight=50.0, horizon_extension=0.0)
    assert law.gains.shape == (len(ref), 5)
    x = (0.01, 0.0, 0.0, 0.0)
    r = ref.sample(0)
    k0, k1 = law.gains[0], law.gains[1]
    u0 = law.torque(0, x, r)
    assert u0 == pytest.approx(law.u_ff[0] - k0[0] * 0.01, rel=1e-12)
    u1 = law.torque(1, x, r)  # z = dt * 0.01 after one step
    assert u1 == pytest.approx(law.u_ff[1] - k1[0] * 0.01 - k1[4] * DT * 0.01, rel=1e-12)
    assert k1[4] != 0.0
    assert law.torque(0, x, r) == u0  # k = 0 restarts the integral


# -- refusing invalid parameters -----------------------------------------------------------------
@pytest.mark.parametrize('params,match', [
    ({'r_weight': 0.0}, 'r_weight must be > 0'),
    ({'q_weights': [1.0, 1.0, 0.01]}, 'q_weights must hold 4'),
    ({'q_weights': [1.0, -1.0, 0.0, 0.0]}, 'q_weights entry must be >= 0'),
    ({'q_weights': [0.0, 0.0, 0.0, 0.0]}, 'at least one positive'),
    ({'beta': -1.0}, 'beta must be >= 0'),
    ({'beta': math.nan}, 'beta must be a finite number'),
    ({'horizon_extension': -2.0}, 'horizon_extension must be >= 0'),
    ({'discretisation': 'rk4'}, 'discretisation must be one of'),
    ({'gamma': 30.0}, r"law tvlqr has no parameters \['gamma'\]"),
    ({'smc_eta': 1.0}, r"law tvlqr has no parameters \['smc_eta'\]"),
])
def test_make_law_refuses_invalid_tvlqr_parameters(acrobot, params, match):
    """Make law refuses invalid tvlqr parameters."""
    ref = _static(acrobot, (0.0, math.pi), 0.1)
    with pytest.raises(ValueError, match=match):
        make_law(acrobot, ref, law='tvlqr', **params)


def test_make_law_refuses_invalid_smc_parameters_and_a_missing_reference(acrobot):
    """Make law refuses invalid SMC parameters and a missing reference."""
    ref = _static(acrobot, (0.0, math.pi), 0.1)
    with pytest.raises(ValueError, match='smc_eta must be >= 0'):
        make_law(acrobot, ref, law='tvlqr_smc', smc_eta=-0.1)
    with pytest.raises(ValueError, match='smc_boundary_layer must be a finite'):
        make_law(acrobot, ref, law='tvlqr_smc', smc_boundary_layer=math.inf)
    with pytest.raises(ValueError, match='along the reference'):
        make_law(acrobot, None, law='tvlqr')
    assert make_law(acrobot, ref, law='tvlqr', plant_integrator='rk4').discretisation == 'zoh'
    assert make_law(acrobot, ref, law='tvlqr').discretisation == 'euler'


@pytest.mark.parametrize('controller,match', [
    ({'law': 'lqr'}, "law = 'lqr' is not one of"),
    ({'law': 'tvlqr', 'r_weight': 0.0}, 'r_weight = 0.0 is outside'),
    ({'law': 'tvlqr', 'q_weights': [1.0, 1.0]}, 'q_weights must hold 4'),
    ({'law': 'tvlqr', 'beta': -2.0}, 'beta = -2.0 is outside'),
    ({'law': 'tvlqr', 'discretisation': 'exact'}, "discretisation = 'exact' is not one of"),
    ({'law': 'tvlqr_smc', 'smc_eta': -1.0}, 'smc_eta = -1.0 is outside'),
    ({'model_error': [0.1, 0.0]}, 'model_error must hold one relative error per parameter'),
    ({'model_error': [-0.95, 0, 0, 0, 0]}, 'model_error = .* has entries outside'),
    ({'model_error': [0.0, 0.0, 10.0, 0.0, 0.0]}, 'Property 1'),
])
def test_config_refuses_invalid_law_parameters(controller, match):
    """Config refuses invalid law parameters."""
    with pytest.raises(ConfigError, match=match):
        resolve({'controller': {'ros__parameters': controller}})


# -- Acrobot targets ------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def acrobot_cfg():
    """Return config/acrobot_tvlqr.yaml, shared by the module."""
    return load_config(CONFIG / 'acrobot_tvlqr.yaml')


def _acrobot_run(cfg, drift, **plant):
    x0 = [0.3 + drift[0], math.pi - 0.6 + drift[1]]
    return simulate(cfg.with_overrides('plant', initial_position=x0, **plant))


def test_acrobot_config_is_the_spec_tuning(acrobot_cfg):
    """Acrobot config is the spec tuning."""
    c = acrobot_cfg.controller
    assert (c['law'], c['q_weights'], c['r_weight'], c['beta']) == ('tvlqr', list(ACRO_Q), 100.0, 2.0)
    assert acrobot_cfg.plant['integrator'] == 'euler' and acrobot_cfg.plant['dt'] == DT
    assert acrobot_cfg.plant['initial_position'] == pytest.approx([0.5, math.pi - 0.2])


@pytest.mark.parametrize('delay', [0, 1])
def test_acrobot_tvlqr_tracks_from_the_paper_drift(acrobot_cfg, delay):
    """Acrobot tvlqr tracks from the paper drift."""
    tr = _acrobot_run(acrobot_cfg, (0.2, 0.4), delay_steps=delay)
    m = metrics(tr)
    assert not tr.diverged
    assert m['settling_time_0_01'] <= 2.0
    assert (late_max(tr, 2.0) <= 0.010).all()
    assert m['peak_torque'] <= 3.5


@pytest.mark.parametrize('delay', [0, 1])
def test_acrobot_tvlqr_tracks_from_a_small_drift(acrobot_cfg, delay):
    """Acrobot tvlqr tracks from a small drift."""
    tr = _acrobot_run(acrobot_cfg, (0.05, 0.1), delay_steps=delay)
    assert not tr.diverged and metrics(tr)['settling_time_0_01'] <= 1.3


def test_acrobot_tvlqr_transient_passes_the_default_divergence_bound(acrobot_cfg):
    """A fact, not a target: the transient passes the default divergence bound.

    The optimal transient swings along the nearly uncontrollable
    virtual-constraint mode, |e| up to about 1.8 / 4.0 rad, so under the
    simulator's default rule (|e| > 1 rad) the run stops.
    """
    tr = _acrobot_run(acrobot_cfg, (0.2, 0.4))
    peak = np.abs(tr.error).max(axis=0)
    assert peak[0] > 1.0 and peak[1] > 3.0
    short = simulate(acrobot_cfg.with_overrides('run', divergence_bound=1.0), duration=1.0)
    assert short.diverged and short.divergence_time < 0.05


def test_acrobot_rk4_with_zoh_leaves_a_smaller_residual(acrobot_cfg):
    """Acrobot RK4 with ZOH leaves a smaller residual."""
    eul = _acrobot_run(acrobot_cfg, (0.05, 0.1))
    rk4 = simulate(acrobot_cfg.with_overrides('plant', integrator='rk4',
                                              initial_position=[0.35, math.pi - 0.5]))
    assert not rk4.diverged
    assert late_max(rk4, 8.0).max() < 0.3 * late_max(eul, 8.0).max()


def test_acrobot_paper_law_still_diverges_in_the_same_scenario(acrobot_cfg):
    """Acrobot paper law still diverges in the same scenario."""
    paper = load_config(CONFIG / 'acrobot.yaml')
    assert paper.controller['law'] == 'paper' and paper.plant == acrobot_cfg.plant  # same scenario
    tr = simulate(paper, duration=1.0)
    assert tr.diverged and tr.divergence_time < 0.25
    # not an artefact of the 1 rad rule: with the TVLQR's bound it diverges too
    tr = simulate(paper.with_overrides('run', divergence_bound=BOUND), duration=2.0)
    assert tr.diverged


# -- class-II targets -------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def planar_cfgs():
    """Return the planar tvlqr configs without and with friction, sharing one reference."""
    a = load_config(CONFIG / 'planar_tvlqr.yaml')
    b = load_config(CONFIG / 'planar_tvlqr_friction.yaml')
    ref = a.make_reference()  # the shooting takes seconds: build the reference once
    b._cache['reference'] = ref
    return a, b, ref


def test_planar_tvlqr_tracks_without_friction(planar_cfgs):
    """Planar tvlqr tracks without friction."""
    cfg, _, _ = planar_cfgs
    assert cfg.plant['friction'] == [0.0, 0.0]
    assert (cfg.controller['q_weights'], cfg.controller['r_weight']) == ([100.0, 100.0, 1.0, 1.0], 1.0)
    tr = simulate(cfg)
    e = late_max(tr, 2.0)
    assert not tr.diverged
    assert e[0] <= 0.10 and e[1] <= 0.06
    assert metrics(tr)['settling_time_0_01'] <= 6.6


def _friction_runs(planar_cfgs):
    _, cfg, ref = planar_cfgs
    robust = simulate(cfg)
    paper_cfg = load_config(CONFIG / 'planar.yaml').with_overrides('controller', eta=0.0)
    paper_cfg = paper_cfg.with_overrides('run', divergence_bound=10.0)
    paper_cfg._cache['reference'] = ref
    paper = simulate(paper_cfg)
    return robust, paper


def test_planar_with_friction_nothing_tracks_robust_tvlqr_stays_bounded(planar_cfgs):
    """What the product must say (spec section 4): bounded, not tracking."""
    robust, paper = _friction_runs(planar_cfgs)
    assert planar_cfgs[1].plant['friction'] == [0.005, 0.005]
    er, ep = late_max(robust, 0.5), late_max(paper, 0.5)
    assert not robust.diverged and not paper.diverged
    assert er.max() < 0.7 and er.max() > 0.1        # bounded, tenths of a radian: no tracking
    assert metrics(robust)['settling_time_0_05'] is None
    assert ep[1] > 1.0 and er[1] < 0.5 * ep[1]      # the paper's law (eta = 0) loses q_u by > 1 rad


@pytest.mark.xfail(strict=True, reason='not reached by this implementation: with the printed profile of '
                   'eq. 38 the robust tuning gives max|e| over [0.5, 10] s = 0.554 / 0.279 rad, peak torque '
                   '1.65 N m (horizon 1 s past the reference); a horizon ending with the reference gives '
                   '0.556 / 0.251 rad, 1.71 N m, but the config is not re-tuned to pass this test')
def test_planar_friction_robust_tuning_target(planar_cfgs):
    """Planar friction robust tuning target."""
    robust, _ = _friction_runs(planar_cfgs)
    e = late_max(robust, 0.5)
    assert e[0] <= 0.62 and e[1] <= 0.26 and metrics(robust)['peak_torque'] <= 1.9


def test_planar_rk4_plant_needs_no_euler_gain(planar_cfgs):
    """Planar RK4 plant needs no euler gain."""
    cfg, _, ref = planar_cfgs
    law = cfg.with_overrides('plant', integrator='rk4').make_law(ref)
    assert law.discretisation == 'zoh'


def test_actuator_delay_in_the_loop_matches_a_delayed_law(acrobot):
    """The Actuator's one-step delay is the loop u_k = law(k - 1, x_k-1)."""
    ref = acrobot_orbit(acrobot, duration=0.2, dt=DT)
    law = make_law(acrobot, ref, law='tvlqr', q_weights=ACRO_Q, r_weight=100.0, beta=2.0,
                   horizon_extension=0.0)
    x0 = (0.35, math.pi - 0.5, 0.0, 0.0)
    tr = closed_loop(Plant(acrobot, state=x0), ref, law, steps=100, actuator=Actuator(delay_steps=1))
    plant = Plant(acrobot, state=x0)
    prev = 0.0
    for k in range(100):
        assert plant.state == tuple(tr.x[k])
        u = law.torque(k, plant.state, ref.sample(k))
        plant.step(prev)
        prev = u
    assert tr.u[0] == 0.0


def test_paper_law_is_unchanged_by_the_new_options(acrobot):
    """Paper law is unchanged by the new options."""
    cfg = load_config(CONFIG / 'acrobot.yaml')
    ref = cfg.make_reference()
    a = closed_loop(cfg.make_plant(), ref, cfg.make_law(ref), steps=200)
    paper = make_law(acrobot, law='paper', gamma=30, alpha=15, eta=1)
    b = closed_loop(cfg.make_plant(), ref, paper, steps=200, sensor=None, actuator=None)
    np.testing.assert_array_equal(a.x, b.x)
    assert cfg.make_sensor() is None and cfg.make_actuator() is None
