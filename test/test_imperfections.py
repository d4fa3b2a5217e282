"""Measurement and actuator imperfections (uaman_sim.imperfections), off by default."""

import math
from pathlib import Path

import numpy as np
import pytest

from uaman_sim.imperfections import Actuator, Sensor
from uaman_config.config import ConfigError, load_config, resolve
from uaman_studies.simulate import simulate

CONFIG = Path(__file__).resolve().parents[1] / 'config'


def test_sensor_off_is_exact():
    """Sensor off is exact."""
    s = Sensor(1e-3)
    assert not s.active
    x = (0.1, 0.2, 0.3, 0.4)
    assert s.measure(x) == x


def test_position_noise_is_seeded_gaussian():
    """Position noise is seeded gaussian."""
    a = Sensor(1e-3, position_noise_std=0.01, seed=5)
    b = Sensor(1e-3, position_noise_std=0.01, seed=5)
    x = (0.1, 0.2, 0.3, 0.4)
    ma = np.array([a.measure(x) for _ in range(20000)])
    mb = np.array([b.measure(x) for _ in range(20000)])
    np.testing.assert_array_equal(ma, mb)
    n = ma[:, :2] - np.array(x[:2])
    assert np.std(n, axis=0) == pytest.approx([0.01, 0.01], rel=0.03)
    assert np.abs(np.mean(n, axis=0)).max() < 3e-4
    assert (ma[:, 2:] == np.array(x[2:])).all()  # exact velocities
    a.reset()
    assert a.measure(x) == tuple(ma[0])


def test_velocity_from_filtered_differences():
    """Velocity from filtered differences."""
    dt, f = 1e-3, 50.0
    s = Sensor(dt, velocity_filter=f)
    # a ramp q = 2 t: the estimate starts at the exact velocity and stays there
    est = [s.measure((2.0 * k * dt, -k * dt, 2.0, -1.0)) for k in range(200)]
    assert est[-1][2] == pytest.approx(2.0, rel=1e-9) and est[-1][3] == pytest.approx(-1.0, rel=1e-9)
    # a velocity step seen through the first-order low-pass: 63 % after one time constant
    s = Sensor(dt, velocity_filter=f)
    tau = 1.0 / (2 * math.pi * f)
    n = int(round(tau / dt))
    out = [s.measure((0.0 if k == 0 else (k * dt), 0.0, 0.0, 0.0)) for k in range(n + 1)]
    assert 0.55 < out[n][2] < 0.7


def test_actuator_delay_and_saturation():
    """Actuator delay and saturation."""
    a = Actuator(delay_steps=2, torque_limit=1.5)
    assert a.active
    assert [a.apply(u) for u in (1.0, 2.0, -3.0, 0.5)] == [0.0, 0.0, 1.0, 1.5]
    a.reset()
    assert a.apply(9.0) == 0.0
    assert not Actuator().active and Actuator().apply(7.0) == 7.0
    with pytest.raises(ValueError, match='delay_steps'):
        Actuator(delay_steps=-1)


def test_config_sets_the_imperfections():
    """Config sets the imperfections."""
    cfg = resolve({'plant': {'ros__parameters': {
        'position_noise_std': 0.001, 'noise_seed': 3, 'velocity_filter': 100.0, 'delay_steps': 2,
        'actuator_torque_limit': 0.5}}})
    s, a = cfg.make_sensor(), cfg.make_actuator()
    assert (s.position_noise_std, s.seed, s.velocity_filter) == (0.001, 3, 100.0)
    assert (a.delay_steps, a.torque_limit) == (2, 0.5)
    with pytest.raises(ConfigError, match='delay_steps must be an integer'):
        resolve({'plant': {'ros__parameters': {'delay_steps': 1.5}}})
    with pytest.raises(ConfigError, match='position_noise_std = -0.1 is outside'):
        resolve({'plant': {'ros__parameters': {'position_noise_std': -0.1}}})


def test_imperfections_reach_the_offline_run():
    """Imperfections reach the offline run."""
    base = load_config(CONFIG / 'acrobot.yaml')
    exact = simulate(base, duration=0.05)
    sat = simulate(base.with_overrides('plant', actuator_torque_limit=0.01), duration=0.05)
    assert np.nanmax(np.abs(sat.u)) <= 0.01 and np.nanmax(np.abs(exact.u)) > 0.01
    noisy = simulate(base.with_overrides('plant', position_noise_std=1e-3), duration=0.05)
    again = simulate(base.with_overrides('plant', position_noise_std=1e-3), duration=0.05)
    np.testing.assert_array_equal(noisy.x, again.x)  # seeded
    assert not np.array_equal(noisy.x, exact.x)


def test_controller_model_error_leaves_the_plant_nominal():
    """Controller model error leaves the plant nominal."""
    cfg = resolve({'controller': {'ros__parameters': {'model_error': [0.1, 0.0, 0.0, -0.05, 0.0]}}})
    assert cfg.model('controller').params == pytest.approx((0.0043 * 1.1, 0.00506, 0.00338,
                                                            0.0493 * 0.95, 0.0379))
    assert cfg.model('plant').params == (0.0043, 0.00506, 0.00338, 0.0493, 0.0379)
    assert cfg.make_law().model.params == cfg.model('controller').params
