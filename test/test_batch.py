"""The batch closed loop equals the single-run simulator run by run (uaman_studies.batch)."""

import random
from pathlib import Path

import numpy as np
import pytest

from uaman_config.config import load_config
from uaman_sim.imperfections import Actuator, BatchActuator, BatchSensor, Sensor
from uaman_sim.model import UnphysicalModelError
from uaman_studies.batch import Runs, simulate_batch
from uaman_sim.metrics import metrics
from uaman_studies.simulate import simulate

CONFIG = Path(__file__).resolve().parents[1] / 'config'

LAWS = {
    'paper': ['controller.law=paper', 'controller.gamma=30.0', 'controller.alpha=15.0',
              'controller.eta=1.0'],
    'paper_layer': ['controller.law=paper', 'controller.gamma=30.0', 'controller.alpha=15.0',
                    'controller.eta=1.0', 'controller.boundary_layer=0.05',
                    'controller.torque_limit=3.0'],
    'tvlqr': ['controller.law=tvlqr'],
    'tvlqr_integral': ['controller.law=tvlqr', 'controller.integral_weight=1.0'],
    'tvlqr_smc': ['controller.law=tvlqr_smc', 'controller.smc_eta=0.05',
                  'controller.smc_boundary_layer=0.01'],
    'tvlqr_smc_sign': ['controller.law=tvlqr_smc', 'controller.smc_eta=0.05'],
}
# imperfections on: angle noise, filtered velocities, and per run a seed, a drift,
# a controller model error, an actuator delay and an actuator torque limit
IMPERFECT = ['plant.position_noise_std=0.001', 'plant.velocity_filter=50.0', '/**.duration=1.5',
             'controller.horizon_extension=1.0', 'run.divergence_bound=5.0']
DRIFTS = [(0.02, 0.04, 0.0, 0.1), (0.05, 0.1, 0.0, 0.0), (0.2, 0.4, -0.3, 0.0), (0.6, 1.2, 0.0, 0.0)]
SEEDS = [1, 2, 3, 12345]
MODEL_ERRORS = [[0.0] * 5, [0.02, 0.0, 0.0, 0.0, 0.0], [0.0, -0.02, 0.0, 0.0, 0.0], [0.0] * 5]
DELAYS = [0, 1, 3, 0]
LIMITS = [0.0, 2.0, 0.0, 1.0]


def _single(cfg, i, start):
    one = cfg.with_overrides('plant', initial_position=list(start[:2]),
                             initial_velocity=list(start[2:]), noise_seed=SEEDS[i],
                             delay_steps=DELAYS[i], actuator_torque_limit=LIMITS[i])
    return simulate(one.with_overrides('controller', model_error=MODEL_ERRORS[i]), duration=1.5)


def _assert_same(single, batch, metrics_batch):
    assert len(single.t) == len(batch.t)
    assert (single.diverged, single.divergence_time, single.divergence_reason) == (
        batch.diverged, batch.divergence_time, batch.divergence_reason)
    for name in ('t', 'x', 'r', 'u', 'switch'):
        a, b = getattr(single, name), getattr(batch, name)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=name)
        assert np.nanmax(np.abs(a - b), initial=0.0) <= 1e-12, name
    m = metrics(single)
    for key, value in m.items():
        if key == 'label':
            continue
        if isinstance(value, list):
            assert [v is None for v in metrics_batch[key]] == [v is None for v in value], key
            value, got = [v for v in value if v is not None], [v for v in metrics_batch[key] if v is not None]
        else:
            got = metrics_batch[key]
        if value is None or isinstance(value, (bool, str)):
            assert got == value, key
        else:
            assert got == pytest.approx(value, rel=1e-12, abs=1e-15), key


@pytest.mark.parametrize('integrator', ['euler', 'rk4'])
@pytest.mark.parametrize('law', sorted(LAWS))
def test_each_run_of_a_batch_is_the_single_run(law, integrator):
    """Each run of a batch is the single run."""
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml',
                      LAWS[law] + IMPERFECT + [f'/**.integrator={integrator}'])
    q0 = cfg.make_reference().sample(0)
    starts = [[q0[0] + d[0], q0[1] + d[1], q0[2] + d[2], q0[3] + d[3]] for d in DRIFTS]
    runs = Runs(initial_state=starts, noise_seed=np.array(SEEDS), model_error=MODEL_ERRORS,
                delay_steps=np.array(DELAYS), torque_limit=np.array(LIMITS))
    res = simulate_batch(cfg, runs, duration=1.5, record=True, chunk=97)
    outcomes = set()
    for i, start in enumerate(starts):
        single = _single(cfg, i, start)
        _assert_same(single, res.traces[i], res.metrics[i])
        outcomes.add(single.diverged)
    assert res.diverged.tolist() == [t.diverged for t in res.traces]
    if law.startswith('tvlqr'):  # the small drifts track, the largest leaves 5 rad
        assert outcomes == {False, True}


def test_some_runs_diverge_and_the_others_go_on():
    """Some runs diverge and the others go on."""
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml', LAWS['tvlqr'] + IMPERFECT)
    q0 = cfg.make_reference().sample(0)
    starts = [[q0[0] + d[0], q0[1] + d[1], q0[2] + d[2], q0[3] + d[3]] for d in DRIFTS]
    res = simulate_batch(cfg, Runs(initial_state=starts), duration=1.5)
    assert res.diverged.any() and not res.diverged.all()
    assert (res.end[~res.diverged] == 1500).all()
    assert (res.end[res.diverged] < 1500).all()


def test_planar_paper_law_with_friction_batch_equals_single():
    """Planar paper law with friction batch equals single."""
    cfg = load_config(CONFIG / 'planar.yaml', ['/**.duration=1.0', 'plant.delay_steps=2'])
    q0 = cfg.make_reference().sample(0)
    starts = [[q0[0] + a, q0[1] + b, 0.0, 0.0] for a, b in ((0.1, 0.1), (-0.05, 0.2), (0.3, -0.3))]
    err = [[0.0, 0.0, 0.0], [0.05, -0.05, 0.0], [0.0, 0.0, 0.03]]
    res = simulate_batch(cfg, Runs(initial_state=starts, model_error=err), record=True)
    for i, s in enumerate(starts):
        one = cfg.with_overrides('plant', initial_position=s[:2], initial_velocity=s[2:])
        single = simulate(one.with_overrides('controller', model_error=err[i]))
        _assert_same(single, res.traces[i], res.metrics[i])


@pytest.mark.parametrize('seed', [0, 1, 2 ** 40 + 3])
def test_batch_sensor_draws_the_single_sensors_noise(seed):
    """Batch sensor draws the single sensors noise."""
    x = (0.3, -0.2, 0.1, 0.4)
    single = Sensor(1e-3, position_noise_std=0.01, velocity_filter=20.0, seed=seed)
    batch = BatchSensor(1e-3, n=2, position_noise_std=np.array([0.01, 0.0]),
                        velocity_filter=np.array([20.0, 0.0]), seed=np.array([seed, 7]))
    batch.draw(50)
    xs = tuple(np.full(2, v) for v in x)
    for _ in range(50):
        a = single.measure(x)
        b = batch.measure(xs)
        assert [v[0] for v in b] == list(a)
        assert [v[1] for v in b] == list(x)  # no noise, exact velocities
    # and the stream is random.Random(seed).gauss's
    rng = random.Random(seed)
    s = Sensor(1e-3, position_noise_std=1.0, seed=seed)
    assert s.measure((0.0, 0.0, 0.0, 0.0))[:2] == (0.0 + rng.gauss(0.0, 1.0), 0.0 + rng.gauss(0.0, 1.0))


def test_batch_actuator_delays_and_saturates_per_run():
    """Batch actuator delays and saturates per run."""
    singles = [Actuator(delay_steps=d, torque_limit=lim) for d, lim in ((0, 0.0), (2, 0.5), (5, 0.0))]
    batch = BatchActuator(n=3, delay_steps=np.array([0, 2, 5]), torque_limit=np.array([0.0, 0.5, 0.0]))
    u = np.sin(np.arange(40) * 0.7) * 2.0
    for k, v in enumerate(u):
        got = batch.apply(k, np.full(3, v))
        assert got.tolist() == [a.apply(float(v)) for a in singles]
    assert batch.saturated_steps.tolist() == [a.saturated_steps for a in singles]


def test_unphysical_model_errors_are_refused_naming_the_run():
    """Unphysical model errors are refused naming the run."""
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml', ['controller.law=paper'])
    err = np.zeros((3, 5))
    err[2, 2] = 9.0   # a3 ten times: the printed eq. 32, unphysical
    with pytest.raises(UnphysicalModelError, match='run 2: .*Property 1'):
        simulate_batch(cfg, Runs(initial_state=np.zeros((3, 4)), model_error=err), duration=0.01)
    with pytest.raises(ValueError, match='model_error must hold one relative error per parameter'):
        simulate_batch(cfg, Runs(initial_state=np.zeros((3, 4)), model_error=np.zeros((3, 2))), duration=0.01)


def test_runs_refuse_bad_shapes():
    """Runs refuse bad shapes."""
    with pytest.raises(ValueError, match='shape'):
        Runs(initial_state=np.zeros((3, 3)))
    with pytest.raises(ValueError, match='noise_seed'):
        Runs(initial_state=np.zeros((3, 4)), noise_seed=np.zeros(2, dtype=int))


# the compiled paper-law steps (uaman_studies.kernel): no sensor or actuator model, so the
# batch takes them; per run a drift and a controller model error
COMPILED = ['/**.duration=1.5', 'run.divergence_bound=5.0']


@pytest.mark.parametrize('integrator', ['euler', 'rk4'])
@pytest.mark.parametrize('law', ['paper', 'paper_layer'])
def test_the_compiled_kernel_runs_each_run_as_the_single_run(law, integrator):
    """The compiled kernel runs each run as the single run."""
    pytest.importorskip('numba')
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml',
                      LAWS[law] + COMPILED + [f'/**.integrator={integrator}'])
    q0 = cfg.make_reference().sample(0)
    starts = [[q0[0] + d[0], q0[1] + d[1], q0[2] + d[2], q0[3] + d[3]] for d in DRIFTS]
    runs = Runs(initial_state=starts, model_error=MODEL_ERRORS)
    res = simulate_batch(cfg, runs, duration=1.5, record=True, chunk=97, kernel='numba')
    assert res.extra['kernel'] == 'numba'
    for i, start in enumerate(starts):
        one = cfg.with_overrides('plant', initial_position=start[:2], initial_velocity=start[2:])
        single = simulate(one.with_overrides('controller', model_error=MODEL_ERRORS[i]), duration=1.5)
        _assert_same(single, res.traces[i], res.metrics[i])
    # the paper's law switches: the sign of sigma changes in every run (the kernel's branches)
    assert all(m['switches_per_second'] > 0 for m in res.metrics)


def test_the_compiled_kernel_runs_the_planar_arm_with_friction_as_the_single_run():
    """The compiled kernel runs the planar arm with friction as the single run."""
    pytest.importorskip('numba')
    cfg = load_config(CONFIG / 'planar.yaml',
                      ['/**.duration=1.0', 'plant.friction=[0.02, 0.01]', '/**.integrator=rk4'])
    q0 = cfg.make_reference().sample(0)
    starts = [[q0[0] + a, q0[1] + b, 0.0, 0.0] for a, b in ((0.1, 0.1), (-0.05, 0.2), (0.3, -0.3))]
    err = [[0.0, 0.0, 0.0], [0.05, -0.05, 0.0], [0.0, 0.0, 0.03]]
    res = simulate_batch(cfg, Runs(initial_state=starts, model_error=err), record=True, kernel='numba')
    assert res.extra['kernel'] == 'numba'
    for i, s in enumerate(starts):
        one = cfg.with_overrides('plant', initial_position=s[:2], initial_velocity=s[2:])
        single = simulate(one.with_overrides('controller', model_error=err[i]))
        _assert_same(single, res.traces[i], res.metrics[i])


@pytest.mark.parametrize(('overrides', 'why'), [
    (LAWS['tvlqr'], 'paper law only'),
    (LAWS['paper'] + ['plant.delay_steps=1'], 'no sensor or actuator'),
    (LAWS['paper'] + ['plant.position_noise_std=0.001'], 'no sensor or actuator'),
])
def test_the_compiled_kernel_says_why_it_cannot_run_a_batch(overrides, why):
    """The compiled kernel says why it cannot run a batch."""
    pytest.importorskip('numba')
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml', overrides + ['/**.duration=0.1'])
    with pytest.raises(ValueError, match=why):
        simulate_batch(cfg, kernel='numba')
    assert simulate_batch(cfg).extra['kernel'] == 'numpy'  # auto falls back


def test_an_unknown_kernel_is_refused():
    """An unknown kernel is refused."""
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml', LAWS['paper'] + ['/**.duration=0.1'])
    with pytest.raises(ValueError, match='unknown kernel'):
        simulate_batch(cfg, kernel='c')


def test_the_compiled_kernel_refuses_svml_trig(monkeypatch):
    """The compiled kernel refuses SVML trig."""
    pytest.importorskip('numba')
    import uaman_studies.kernel as kernel
    monkeypatch.setattr(kernel, 'using_svml', lambda: True)
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml', LAWS['paper'] + ['/**.duration=0.1'])
    with pytest.raises(ValueError, match='SVML'):
        simulate_batch(cfg, kernel='numba')
    assert simulate_batch(cfg).extra['kernel'] == 'numpy'
