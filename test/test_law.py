import math

import numpy as np
import pytest

from uaman_control import make_law
from uaman_sim import make_model

from conftest import assert_printed, random_states


def _case(model, q, dq, e, ddq_r):
    q, dq = np.asarray(q, float), np.asarray(dq, float)
    x = list(q) + list(dq)
    r = list(q - np.asarray(e)) + list(dq) + list(ddq_r) + [0.0]
    return x, r


def test_acrobot_controller_reference_values(acrobot):
    """Acrobot controller reference values."""
    law = make_law(acrobot, law='paper', gamma=30, alpha=15, eta=1)
    x, r = _case(acrobot, (0.3, math.pi - 0.6), (0.5, -0.7), (0.2, 0.4), (-4.4328, 8.8656))
    assert_printed(law.torque(0, x, r), ['-1.6058191085'])
    assert_printed(law.internals(x, r)['omega'], ['-0.84050537', '-0.54180322'])


def test_planar_controller_reference_values(planar):
    """Planar controller reference values."""
    law = make_law(planar, law='paper', gamma=7, alpha=25, eta=1)
    x, r = _case(planar, (0.2, 0.7), (1.0, -0.5), (0.1, 0.1), (1.0, -2.0))
    assert_printed(law.torque(0, x, r), ['-1.5468701759'])
    assert_printed(law.internals(x, r)['omega'], ['0.95869515', '0.28443560'])


@pytest.mark.parametrize('name', ['acrobot', 'planar'])
@pytest.mark.parametrize('eps', [0.0, 0.05])
def test_fast_and_matrix_forms_agree(name, eps):
    """Fast and matrix forms agree."""
    model = make_model(name)
    law = make_law(model, law='paper', gamma=7, alpha=25, eta=0.7, boundary_layer=eps)
    q, dq = random_states(5, 300)
    rng = np.random.default_rng(6)
    for k in range(300):
        r = list(q[k] - rng.normal(0, 0.3, 2)) + list(dq[k] - rng.normal(0, 0.5, 2)) + \
            list(rng.normal(0, 3, 2)) + [0.0]
        x = list(q[k]) + list(dq[k])
        assert law.torque(k, x, r) == pytest.approx(law.torque_matrix(k, x, r), rel=1e-12, abs=1e-14)
        m = law.internals(x, r)
        u_sw = (model.B @ model.inertia(q[k])) @ m['omega']
        assert law.switch_torque == pytest.approx(u_sw, rel=1e-10, abs=1e-14)


@pytest.mark.parametrize('name', ['acrobot', 'planar'])
def test_coupling_matrix_is_a_rank_one_projector(name):
    """Coupling matrix is a rank one projector."""
    model = make_model(name)
    law = make_law(model, law='paper', gamma=30, alpha=15, eta=1)
    q, dq = random_states(7, 100)
    for k in range(100):
        D = law.internals(list(q[k]) + list(dq[k]), [0.0] * 7)['D']
        np.testing.assert_allclose(D @ D, D, atol=1e-12)
        assert np.trace(D) == pytest.approx(1.0, abs=1e-12)
        assert np.linalg.svd(D, compute_uv=False)[-1] < 1e-12


@pytest.mark.parametrize('name', ['acrobot', 'planar'])
def test_closed_loop_error_dynamics_eqs_10_and_18(name):
    """The closed loop's e'' equals eq. 10 and eq. 18.

    e'' from the plant under the law equals D v + (D - I)(q_r'' + M^-1 h)
    (eq. 10) and phi + D omega + delta (eq. 18).
    """
    model = make_model(name)
    law = make_law(model, law='paper', gamma=30, alpha=15, eta=2)
    q, dq = random_states(8, 100)
    rng = np.random.default_rng(9)
    for k in range(100):
        x = list(q[k]) + list(dq[k])
        r = list(q[k] - rng.normal(0, 0.2, 2)) + list(dq[k] - rng.normal(0, 0.2, 2)) + \
            list(rng.normal(0, 3, 2)) + [0.0]
        m = law.internals(x, r)
        ddq = model.accel_matrix(q[k], dq[k], model.B * m['u'])
        e_dd = ddq - np.array(r[4:6])
        minv_h = np.linalg.solve(model.inertia(q[k]), model.bias(q[k], dq[k]))
        eq10 = m['D'] @ m['v'] + (m['D'] - np.eye(2)) @ (np.array(r[4:6]) + minv_h)
        eq18 = m['phi'] + m['D'] @ m['omega'] + m['delta']
        np.testing.assert_allclose(e_dd, eq10, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(e_dd, eq18, rtol=1e-9, atol=1e-9)


def test_omega_is_zero_on_the_surface(acrobot):
    """Omega is zero on the surface."""
    law = make_law(acrobot, law='paper', gamma=30, alpha=15, eta=1)
    x = [0.3, 2.5, 0.1, -0.2]
    law.torque(0, x, x + [0.0, 0.0, 0.0])
    assert law.switch_torque == 0.0


def test_torque_limit_saturates(acrobot):
    """Torque limit saturates."""
    law = make_law(acrobot, law='paper', gamma=30, alpha=15, eta=1, torque_limit=0.5)
    x, r = _case(acrobot, (0.3, math.pi - 0.6), (0.5, -0.7), (0.2, 0.4), (-4.4328, 8.8656))
    assert law.torque(0, x, r) == -0.5


@pytest.mark.parametrize('params,match', [
    ({'gamma': -1.0, 'alpha': 1.0, 'eta': 1.0}, 'gamma'),
    ({'gamma': 1.0, 'alpha': math.nan, 'eta': 1.0}, 'alpha'),
    ({'gamma': 1.0, 'alpha': 1.0, 'eta': 1.0, 'boundary_layer': -0.1}, 'boundary_layer'),
    ({'gamma': 1.0, 'alpha': 1.0, 'eta': 1.0, 'kp': 3.0}, 'no parameters'),
])
def test_invalid_law_parameters_are_refused(acrobot, params, match):
    """Invalid law parameters are refused."""
    with pytest.raises(ValueError, match=match):
        make_law(acrobot, law='paper', **params)


def test_unknown_law(acrobot):
    """An unknown law name is refused."""
    with pytest.raises(ValueError, match='unknown law'):
        make_law(acrobot, law='pid')
