import numpy as np
import pytest

from uaman_bags.analyze import _differing
from uaman_bags.figures import _distinct_references, plot_traces
from uaman_sim.trace import Trace


def _trace(n: int, *, phase: float = 0.0, label: str = 'run') -> Trace:
    t = np.arange(n) * 1e-3
    r = np.zeros((n, 6))
    r[:, 0] = np.sin(2 * np.pi * t + phase)
    r[:, 1] = np.pi + np.cos(2 * np.pi * t + phase)
    x = np.zeros((n, 4))
    x[:, :2] = r[:, :2] + 0.01
    return Trace(t=t, x=x, r=r, u=np.zeros(n), label=label)


def test_a_short_run_does_not_hide_a_longer_runs_reference():
    """A short run does not hide a longer runs reference."""
    short, long_ = _trace(66), _trace(10_000)
    assert _distinct_references([short, long_]) == [1]
    assert _distinct_references([long_, short]) == [0]


def test_different_references_are_each_drawn():
    """Different references are each drawn."""
    a, b, c = _trace(500), _trace(800, phase=0.3), _trace(300)
    assert _distinct_references([a, b, c]) == [0, 1]


def test_plot_traces_writes_the_figures(tmp_path):
    """Plot traces writes the figures."""
    files = plot_traces([_trace(66, label='a'), _trace(2000, phase=0.3, label='b')], tmp_path)
    assert [f.name for f in files] == ['positions.png', 'errors.png', 'torque.png']
    assert all(f.stat().st_size > 1000 for f in files)


@pytest.mark.parametrize(('controller', 'differ', 'expected'), [
    ({'law': 'paper', 'eta': 1.0, 'beta': 0.0}, ['beta', 'law'], ' (law=paper)'),
    ({'law': 'tvlqr', 'eta': 1.0, 'beta': 2.0}, ['beta', 'law'], ' (law=tvlqr, beta=2.0)'),
    ({'law': 'paper', 'eta': 50.0}, ['eta'], ' (eta=50.0)'),
    ({'law': 'paper', 'eta': 50.0}, [], ''),
    # keys every law takes stay: runs that differ in the controller's model error
    ({'law': 'tvlqr', 'model_error': [0.05]}, ['model_error'], ' (model_error=[0.05])'),
])
def test_labels_name_only_the_keys_the_law_takes(controller, differ, expected):
    """Labels name only the keys the law takes."""
    assert _differing(controller, differ) == expected
