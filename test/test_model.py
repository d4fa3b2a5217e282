import math

import numpy as np
import pytest

from uaman_sim import (ACROBOT_PRINTED, PhysicalParams, Plant, UnphysicalModelError,
                       make_model)

from conftest import assert_printed, random_states


def test_acrobot_reference_values(acrobot):
    """The Acrobot's M, h and det M equal the spec's printed values."""
    q = np.array([0.3, math.pi - 0.6])
    dq = np.array([0.5, -0.7])
    M = acrobot.inertia(q)
    assert_printed(M, ['0.0149392688', '0.0078496344', '0.0078496344', '0.00506'])
    assert_printed(acrobot.bias(q, dq), ['-0.00376971358', '0.0107230929'])
    assert_printed(np.linalg.det(M), ['1.397594e-5'])


def test_acrobot_printed_reference_values():
    """Acrobot printed reference values."""
    m = make_model('acrobot', ACROBOT_PRINTED, allow_unphysical=True)
    M = m.inertia(np.array([0.3, math.pi - 0.6]))
    assert_printed(M[0, 0], ['0.0651526876'])
    assert_printed(np.linalg.det(M), ['-7.5644800e-4'])


def test_planar_reference_values(planar):
    """The planar arm's M and h equal the spec's printed values."""
    q = np.array([0.2, 0.7])
    dq = np.array([1.0, -0.5])
    assert_printed(planar.inertia(q), ['0.0730658881', '0.0216779440', '0.0216779440', '0.01341'])
    assert_printed(planar.bias(q, dq), ['0.0052229949', '0.0069639932'])


def test_det_range_of_the_corrected_acrobot(acrobot):
    """Det range of the corrected acrobot."""
    lo, hi = acrobot.det_range()
    assert lo == pytest.approx(1.0334e-5, rel=1e-4)
    assert hi == pytest.approx(2.1758e-5, rel=1e-4)


def test_property1_refuses_the_printed_acrobot():
    """Property1 refuses the printed acrobot."""
    with pytest.raises(UnphysicalModelError) as info:
        make_model('acrobot', ACROBOT_PRINTED)
    msg = str(info.value)
    assert 'printed' in msg and 'a3 = 0.0338' in msg
    assert 'Property 1' in msg and '91 %' in msg and '-1.1207e-03' in msg
    assert 'allow_unphysical' in msg


@pytest.mark.parametrize('name', ['acrobot', 'planar'])
def test_fast_and_matrix_forms_agree(name):
    """Fast and matrix forms agree."""
    m = make_model(name)
    q, dq = random_states(1, 200)
    tau = np.random.default_rng(2).uniform(-1, 1, (200, 2))
    plant = Plant(m, friction=(0.01, 0.02))
    for k in range(200):
        m11, m12, m22, h1, h2 = m.terms(*q[k], *dq[k])
        np.testing.assert_allclose([[m11, m12], [m12, m22]], m.inertia(q[k]), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose((h1, h2), m.bias(q[k], dq[k]), rtol=1e-12, atol=1e-15)
        x = np.concatenate([q[k], dq[k]])
        np.testing.assert_allclose(plant.derivative(*x, tau[k, 0]), plant.derivative_matrix(x, tau[k, 0]),
                                   rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize('name', ['acrobot', 'planar'])
def test_gravity_is_the_gradient_of_the_potential(name):
    """Gravity is the gradient of the potential."""
    m = make_model(name)
    q, _ = random_states(3, 20)
    h = 1e-6
    for qk in q:
        g = m.bias(qk, np.zeros(2))
        num = [(m.potential(*(qk + h * e)) - m.potential(*(qk - h * e))) / (2 * h) for e in np.eye(2)]
        np.testing.assert_allclose(g, num, atol=1e-9)


@pytest.mark.parametrize('name,state', [
    ('acrobot', (0.5, math.pi - 0.2, 1.0, -2.0)),
    ('planar', (0.2, 0.7, 2.0, -1.0)),
])
def test_free_motion_conserves_energy(name, state):
    """Free motion conserves energy."""
    m = make_model(name)
    plant = Plant(m, integrator='rk4', dt=1e-4, state=state)
    e0 = plant.energy()
    scale = abs(e0) + 0.5 * np.abs(state[2:]).max() ** 2 * np.abs(m.inertia(np.array(state[:2]))).max()
    drift = 0.0
    for _ in range(20000):  # 2 s
        plant.step(0.0)
        drift = max(drift, abs(plant.energy() - e0))
    assert drift / scale < 1e-9


def test_friction_dissipates_energy(planar):
    """With friction and no torque, the energy falls at every RK4 step."""
    plant = Plant(planar, integrator='rk4', dt=1e-3, friction=(0.005, 0.005), state=(0, 0.7, 2, -1))
    energies = [plant.energy()]
    for _ in range(2000):
        plant.step(0.0)
        energies.append(plant.energy())
    assert np.all(np.diff(energies) < 0)


def test_euler_step_is_explicit_euler(acrobot):
    """Euler step is explicit euler."""
    x = (0.5, 2.9, 0.3, -0.1)
    plant = Plant(acrobot, integrator='euler', dt=1e-3, state=x)
    d = plant.derivative_matrix(np.array(x), 0.2)
    np.testing.assert_allclose(plant.step(0.2), np.array(x) + 1e-3 * d, rtol=1e-13)


def test_rk4_is_fourth_order(acrobot):
    """RK4 converges at fourth order in dt."""
    x0 = (0.5, 2.9, 0.3, -0.1)

    def final(dt):
        p = Plant(acrobot, integrator='rk4', dt=dt, state=x0)
        for _ in range(int(round(0.5 / dt))):
            p.step(0.05)
        return np.array(p.state)

    exact = final(1e-4)
    e1 = np.abs(final(1e-2) - exact).max()
    e2 = np.abs(final(5e-3) - exact).max()
    assert 12 < e1 / e2 < 20  # 2^4 = 16


def test_physical_parameters_map_to_the_lumped_forms():
    """Physical parameters map to the lumped forms."""
    phys = PhysicalParams(m1=1.0, m2=0.5, l1=0.3, lc1=0.15, lc2=0.2, i1=0.01, i2=0.005, g=9.81)
    a = make_model('acrobot', physical=phys)
    p = make_model('planar', physical=phys)
    # Acrobot, q2 = pi is the straight arm: M11 = (m1 lc1^2 + I1) + (m2 (l1 + lc2)^2 + I2)
    straight = a.inertia(np.array([0.0, math.pi]))[0, 0]
    assert straight == pytest.approx(1.0 * 0.15 ** 2 + 0.01 + 0.5 * 0.5 ** 2 + 0.005, rel=1e-12)
    # potential of the upright straight arm: (m1 lc1 + m2 (l1 + lc2)) g
    assert a.potential(0.0, math.pi) == pytest.approx((0.15 + 0.5 * 0.5) * 9.81, rel=1e-12)
    # planar arm straight (q_u = 0) gives the same inertia about joint 1
    assert p.inertia(np.array([0.0, 0.0]))[0, 0] == pytest.approx(straight, rel=1e-12)


@pytest.mark.parametrize('kwargs,match', [
    ({'integrator': 'midpoint'}, 'integrator'),
    ({'dt': 0.0}, 'dt'),
    ({'friction': (-1.0, 0.0)}, 'friction'),
    ({'state': (0.0, math.nan, 0.0, 0.0)}, 'state'),
])
def test_plant_refuses_bad_options(acrobot, kwargs, match):
    """Plant refuses bad options."""
    with pytest.raises(ValueError, match=match):
        Plant(acrobot, **kwargs)


def test_unknown_model_and_wrong_parameter_count():
    """Unknown model and wrong parameter count."""
    with pytest.raises(ValueError, match='unknown model'):
        make_model('cartpole')
    with pytest.raises(ValueError, match='5 parameters'):
        make_model('acrobot', (1.0, 2.0))
