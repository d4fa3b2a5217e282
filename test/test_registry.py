"""The registries walked: every law and every imperfection has both forms, and they agree to 1e-12.

uaman_control.registry.LAWS and uaman_sim.imperfections.IMPERFECTIONS name each
law and imperfection with its single-run and its batch form; these tests build
both forms of every entry on random cases (parameters, per-run controller
models, states, torques) and compare them run by run. A new entry without a
random case here fails ``test_every_entry_has_a_random_case``.
"""

import inspect
import re
from pathlib import Path

import numpy as np
import pytest

from uaman_config.params import NODES
from uaman_control.registry import LAW_DEFAULTS, LAWS, make_law
from uaman_sim.batch import BatchModel
from uaman_sim.imperfections import IMPERFECTIONS, imperfection_from
from uaman_sim.model import make_model
from uaman_traj.reference import Reference

ROOT = Path(__file__).resolve().parents[1]
N = 12       # runs per batch
STEPS = 40   # control steps
DT = 1e-3
TOL = 1e-12


def _paper(rng):
    return {'gamma': rng.uniform(1.0, 40.0), 'alpha': rng.uniform(1.0, 30.0), 'eta': rng.uniform(0.0, 3.0),
            'torque_limit': float(rng.choice([0.0, rng.uniform(0.05, 1.0)])),
            'boundary_layer': float(rng.choice([0.0, rng.uniform(1e-3, 0.5)]))}


def _tvlqr(rng):
    return {'beta': rng.uniform(0.0, 2.0), 'r_weight': rng.uniform(1.0, 200.0), 'horizon_extension': 0.01,
            'integral_weight': float(rng.choice([0.0, rng.uniform(1.0, 50.0)])),
            'torque_limit': float(rng.choice([0.0, rng.uniform(0.05, 1.0)]))}


def _tvlqr_smc(rng):
    return _tvlqr(rng) | {'smc_eta': rng.uniform(0.0, 0.5),
                          'smc_boundary_layer': float(rng.choice([0.0, rng.uniform(1e-3, 0.1)]))}


LAW_CASES = {'paper': _paper, 'tvlqr': _tvlqr, 'tvlqr_smc': _tvlqr_smc}
"""A random parameter set of each registered law."""


def _sensor(rng, n):
    on = rng.random((2, n)) < 0.7
    return {'dt': DT, 'position_noise_std': rng.uniform(0.0, 0.02, n) * on[0],
            'velocity_filter': rng.uniform(0.0, 80.0, n) * on[1], 'seed': rng.integers(0, 2 ** 40, n)}


def _actuator(rng, n):
    return {'delay_steps': rng.integers(0, 6, n),
            'torque_limit': rng.uniform(0.0, 1.5, n) * (rng.random(n) < 0.6)}


IMPERFECTION_CASES = {'sensor': _sensor, 'actuator': _actuator}
"""Random per-run arguments (shape (N,) each, or shared floats) of each registered imperfection."""


def test_every_entry_has_a_random_case():
    """Every entry has a random case."""
    assert set(LAW_CASES) == set(LAWS)
    assert set(IMPERFECTION_CASES) == set(IMPERFECTIONS)


def _reference(model, rng, samples=STEPS + 1):
    """Return a smooth random reference near a random configuration (not feasible: the laws need none)."""
    t = np.arange(samples)[:, None] * DT
    q0, w, a = rng.uniform(-1.0, 1.0, 2), rng.uniform(1.0, 5.0, 2), rng.uniform(0.05, 0.3, 2)
    return Reference(model=model, dt=DT, q=q0 + a * np.sin(w * t), dq=a * w * np.cos(w * t),
                     ddq=-a * w * w * np.sin(w * t))


def _close(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    same_nan = np.array_equal(np.isnan(a), np.isnan(b))
    a, b = np.nan_to_num(a), np.nan_to_num(b)
    return same_nan and bool((np.abs(a - b) <= TOL * np.maximum(1.0, np.abs(b))).all())


@pytest.mark.parametrize('seed', [0, 1])
@pytest.mark.parametrize('arm', ['acrobot', 'planar'])
@pytest.mark.parametrize('name', list(LAWS))
def test_the_batch_form_of_every_law_is_its_single_form(name, arm, seed):
    """N runs, each with one of 3 controller models: batch torques = single torques, step by step."""
    rng = np.random.default_rng([seed, list(LAWS).index(name), arm == 'planar'])
    plant = make_model(arm)
    errors = rng.uniform(-0.1, 0.1, (2, 5))
    models = [plant] + [make_model(arm, [a * (1.0 + e) for a, e in zip(plant.params, err)]) for err in errors]
    ref = _reference(plant, rng)
    params = LAW_CASES[name](rng)
    laws = [make_law(m, ref, law=name, **params) for m in models]
    group = rng.integers(0, len(models), N)
    group[:len(models)] = np.arange(len(models))   # every model in use
    batch = LAWS[name].batch.of(laws, n=N, group=group, plant_model=BatchModel.of(plant))
    singles = [make_law(models[g], ref, law=name, **params) for g in group]  # a state (integral) each
    assert batch.name == singles[0].name == name   # the name is the registry's
    u, sw = np.empty(N), np.empty(N)
    for k in range(STEPS):
        r = ref.sample(k)
        x = np.array(r[:4])[:, None] + rng.normal(0.0, 0.2, (4, N))
        batch.torque(k, x, np.array(r)[:, None], u, sw)
        want = [law.torque(k, x[:, i].tolist(), r) for i, law in enumerate(singles)]
        assert _close(u, want), (k, u, want)
        assert _close(sw, [law.switch_torque for law in singles]), k


def _single_args(args, i):
    """Run i's arguments, as plain Python numbers."""
    return {k: (v[i].item() if isinstance(v, np.ndarray) else v) for k, v in args.items()}


@pytest.mark.parametrize('seed', [0, 1, 2])
@pytest.mark.parametrize('name', list(IMPERFECTIONS))
def test_the_batch_form_of_every_imperfection_is_its_single_form(name, seed):
    """N runs of random arguments: what the batch form measures or applies = the single forms', to 1e-12."""
    rng = np.random.default_rng([seed, list(IMPERFECTIONS).index(name)])
    spec = IMPERFECTIONS[name]
    args = IMPERFECTION_CASES[name](rng, N)
    batch = spec.batch(n=N, **args)
    singles = [spec.single(**_single_args(args, i)) for i in range(N)]
    if name == 'sensor':
        x = np.cumsum(rng.normal(0.0, 0.01, (STEPS, 4, N)), axis=0)
        batch.draw(STEPS)
        for k in range(STEPS):
            got = batch.measure(x[k])
            want = np.array([s.measure(x[k][:, i].tolist()) for i, s in enumerate(singles)]).T
            assert _close(got, want), k
    else:
        u = rng.normal(0.0, 1.0, (STEPS, N))
        for k in range(STEPS):
            got = batch.apply(k, u[k])
            assert _close(got, [a.apply(float(u[k][i])) for i, a in enumerate(singles)]), k
        assert batch.saturated_steps.tolist() == [a.saturated_steps for a in singles]


@pytest.mark.parametrize('name', list(IMPERFECTIONS))
def test_every_imperfection_is_built_from_plant_parameters(name):
    """Its config keys are plant parameters; at their defaults it is off (None) in both forms."""
    plant = {p.name: p.default for p in NODES['plant']}
    assert set(IMPERFECTIONS[name].keys.values()) <= set(plant)
    assert imperfection_from(name, plant) is None
    assert imperfection_from(name, plant, n=3) is None


def test_the_actuator_takes_per_run_values_over_the_plant_section():
    """The actuator takes per run values over the plant section."""
    plant = {p.name: p.default for p in NODES['plant']}
    batch = imperfection_from('actuator', plant, n=3, per_run={'delay_steps': np.array([0, 2, 1]),
                                                               'actuator_torque_limit': None})
    assert batch.delay.tolist() == [0, 2, 1] and batch.limit.tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize('name', list(LAWS))
def test_a_law_class_holds_no_defaults_of_its_keys(name):
    """The registry is the only source of the defaults: the classes require every key."""
    spec = LAWS[name]
    for cls in spec.cls.__mro__[:-1]:
        for p in inspect.signature(cls.__init__).parameters.values():
            if p.name in spec.keys:
                assert p.default is inspect.Parameter.empty, f'{cls.__name__}({p.name}=...)'
    params = {p.name: p.default for p in NODES['controller']}
    assert all(params[k] == LAW_DEFAULTS[k] for k in spec.keys)


def test_no_module_but_the_registry_compares_law_names():
    """No ``law == 'paper'`` (or !=) outside uaman_control/registry.py."""
    pattern = re.compile(r"""law['"]?\]?\s*[!=]=\s*['"]|['"]\s*[!=]=\s*\S*law\b""")
    hits = [f'{path.relative_to(ROOT)}:{i}' for path in ROOT.glob('uaman_*/*.py')
            if path.name != 'registry.py'
            for i, line in enumerate(path.read_text().splitlines(), 1) if pattern.search(line)]
    assert not hits
