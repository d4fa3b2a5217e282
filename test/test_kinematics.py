"""Forward kinematics of the two links: hand-computed positions and agreement with the models."""

import math

import numpy as np
import pytest

from uaman_sim.kinematics import (DEFAULT_LENGTHS, chain, forward_kinematics, lengths_from, link_lengths,
                                  to_world)
from uaman_sim.model import PhysicalParams, make_model

PI = math.pi
S3 = math.sqrt(3.0) / 2.0  # sin 60 deg


@pytest.mark.parametrize('q, lengths, elbow, tip', [
    ((0.0, PI), (1.0, 1.0), (0.0, 1.0), (0.0, 2.0)),            # straight up
    ((PI / 2, PI), (1.0, 1.0), (1.0, 0.0), (2.0, 0.0)),         # straight, horizontal towards +x
    ((0.0, PI / 2), (1.0, 1.0), (0.0, 1.0), (-1.0, 1.0)),       # second link points to -x
    ((0.0, 0.0), (1.0, 0.5), (0.0, 1.0), (0.0, 0.5)),           # folded back
    ((PI, PI), (1.0, 1.0), (0.0, -1.0), (0.0, -2.0)),           # hanging down
    ((PI / 6, 2 * PI / 3), (0.5, 0.3), (0.25, 0.5 * S3), (0.25 - 0.15, 0.5 * S3 + 0.3 * S3)),
])
def test_acrobot_positions_by_hand(q, lengths, elbow, tip):
    """Acrobot positions by hand."""
    e, t = forward_kinematics(q, model='acrobot', lengths=lengths)
    assert e == pytest.approx(elbow, abs=1e-12)
    assert t == pytest.approx(tip, abs=1e-12)


@pytest.mark.parametrize('q, lengths, elbow, tip', [
    ((0.0, 0.0), (1.0, 1.0), (1.0, 0.0), (2.0, 0.0)),           # straight along +x
    ((PI / 2, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 2.0)),        # straight along +y
    ((0.0, PI / 2), (1.0, 0.5), (1.0, 0.0), (1.0, 0.5)),        # elbow bent left
    ((0.0, PI), (1.0, 0.4), (1.0, 0.0), (0.6, 0.0)),            # folded back
    ((-PI / 6, PI / 2), (0.6, 0.2), (0.6 * S3, -0.3), (0.6 * S3 + 0.1, -0.3 + 0.2 * S3)),
])
def test_planar_positions_by_hand(q, lengths, elbow, tip):
    """Planar positions by hand."""
    e, t = forward_kinematics(q, model='planar', lengths=lengths)
    assert e == pytest.approx(elbow, abs=1e-12)
    assert t == pytest.approx(tip, abs=1e-12)


@pytest.mark.parametrize('model', ['acrobot', 'planar'])
def test_vectorised_over_samples_and_link_lengths_kept(model):
    """Vectorised over samples and link lengths kept."""
    rng = np.random.default_rng(3)
    q = rng.uniform(-PI, PI, (50, 2))
    elbow, tip = forward_kinematics(q, model=model, lengths=(0.7, 0.4))
    assert elbow.shape == (50, 2) and tip.shape == (50, 2)
    for k in (0, 17, 49):
        e1, t1 = forward_kinematics(q[k], model=model, lengths=(0.7, 0.4))
        assert np.array_equal(e1, elbow[k]) and np.array_equal(t1, tip[k])
    assert np.linalg.norm(elbow, axis=1) == pytest.approx(0.7, abs=1e-12)
    assert np.linalg.norm(tip - elbow, axis=1) == pytest.approx(0.4, abs=1e-12)
    pts = chain(q, model=model, lengths=(0.7, 0.4))
    assert pts.shape == (50, 3, 2)
    assert np.all(pts[:, 0] == 0.0) and np.array_equal(pts[:, 1], elbow) and np.array_equal(pts[:, 2], tip)


def test_world_embedding():
    """The Acrobot moves in the x-z plane (z up), the planar arm in the x-y plane."""
    p = np.array([[0.3, 0.5]])
    assert to_world(p, model='acrobot').tolist() == [[0.3, 0.0, 0.5]]   # x-z plane, z up
    assert to_world(p, model='planar').tolist() == [[0.3, 0.5, 0.0]]    # x-y plane
    assert to_world(np.zeros((4, 3, 2)), model='planar').shape == (4, 3, 3)


_ARM = PhysicalParams(m1=1.2, m2=0.8, l1=0.6, lc1=0.25, lc2=0.3, i1=0.03, i2=0.02, g=9.81)


def _com(q, model):
    """Centres of mass of the two links (m), from the drawing geometry."""
    c1, _ = forward_kinematics(q, model=model, lengths=(_ARM.lc1, 1.0))
    _, c2 = forward_kinematics(q, model=model, lengths=(_ARM.l1, _ARM.lc2))
    return c1, c2


@pytest.mark.parametrize('q', [(0.3, PI - 0.6), (-1.2, 0.4), (2.5, -2.0), (0.0, PI)])
def test_acrobot_geometry_is_the_models(q):
    """Eq. 31's energies from physical parameters equal those of masses placed by this geometry.

    The potential and kinetic energy equal those of point masses and inertias
    placed by the geometry, so the angle conventions are the model's, not a
    mirror or a shift of them.
    """
    model = make_model('acrobot', physical=_ARM)
    c1, c2 = _com(q, 'acrobot')
    assert model.potential(*q) == pytest.approx(_ARM.g * (_ARM.m1 * c1[1] + _ARM.m2 * c2[1]), rel=1e-12)
    _kinetic_matches(model, q, 'acrobot')


@pytest.mark.parametrize('q', [(0.2, 0.7), (-2.0, 2.9), (1.0, -1.5)])
def test_planar_geometry_is_the_models(q):
    """Planar geometry is the models."""
    _kinetic_matches(make_model('planar', physical=_ARM), q, 'planar')


def _kinetic_matches(model, q, name):
    q = np.asarray(q)
    dq = np.array([0.7, -1.3])
    h = 1e-6
    cp, cm = _com(q + h * dq, name), _com(q - h * dq, name)
    v1, v2 = (cp[0] - cm[0]) / (2 * h), (cp[1] - cm[1]) / (2 * h)
    # link 2's absolute angular rate is q1' + q2' in both conventions
    kinetic = 0.5 * (_ARM.m1 * v1 @ v1 + _ARM.m2 * v2 @ v2 + _ARM.i1 * dq[0] ** 2
                     + _ARM.i2 * (dq[0] + dq[1]) ** 2)
    assert 0.5 * dq @ model.inertia(q) @ dq == pytest.approx(kinetic, rel=1e-8)


def test_lengths_default_physical_and_given():
    """Lengths default physical and given."""
    assert link_lengths('acrobot') == DEFAULT_LENGTHS['acrobot'] == (1.0, 1.0)
    assert link_lengths('planar', physical=_ARM) == (0.6, 0.6)  # l2 = 2 lc2 when not given
    assert lengths_from(PhysicalParams(1, 1, 0.5, 0.2, 0.1, 0.01, 0.01, l2=0.35)) == (0.5, 0.35)
    assert link_lengths('planar', lengths=[0.2, 0.3], physical=_ARM) == (0.2, 0.3)
    assert link_lengths('acrobot', lengths=[]) == (1.0, 1.0)


@pytest.mark.parametrize('kwargs, match', [
    ({'model': 'acrobot', 'lengths': [1.0]}, 'two positive'),
    ({'model': 'acrobot', 'lengths': [1.0, -0.1]}, 'two positive'),
    ({'model': 'acrobot', 'lengths': [1.0, math.nan]}, 'two positive'),
    ({'model': 'pendubot'}, 'unknown model'),
])
def test_lengths_refused(kwargs, match):
    """Link lengths that are not two positive numbers are refused."""
    with pytest.raises(ValueError, match=match):
        link_lengths(**kwargs)


def test_bad_shapes_refused():
    """A configuration array of the wrong shape, or an unknown model, is refused."""
    with pytest.raises(ValueError, match='shape'):
        forward_kinematics(np.zeros((3, 3)), model='acrobot', lengths=(1.0, 1.0))
    with pytest.raises(ValueError, match='unknown model'):
        forward_kinematics((0.0, 0.0), model='x', lengths=(1.0, 1.0))
