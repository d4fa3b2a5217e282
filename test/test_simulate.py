import json
import math
from pathlib import Path

import numpy as np
import pytest

from uaman_control import make_law
from uaman_sim import Plant
from uaman_tools.cli import main
from uaman_config.config import load_config
from uaman_sim.metrics import metrics
from uaman_studies.simulate import closed_loop, simulate
from uaman_sim.trace import Trace

CONFIG = Path(__file__).resolve().parents[1] / 'config'


def test_closed_loop_is_the_plant_stepped_with_the_law(acrobot):
    """Closed loop is the plant stepped with the law."""
    cfg = load_config(CONFIG / 'acrobot.yaml')
    ref = cfg.make_reference()
    tr = closed_loop(cfg.make_plant(), ref, cfg.make_law(ref), steps=30)
    # replay by hand with the matrix forms
    plant = Plant(acrobot, dt=1e-3, state=tr.x[0])
    law = make_law(acrobot, law='paper', gamma=30, alpha=15, eta=1)
    for k in range(30):
        u = law.torque_matrix(k, tr.x[k], ref.sample(k))
        assert u == pytest.approx(tr.u[k], rel=1e-11)
        x = np.array(tr.x[k]) + 1e-3 * plant.derivative_matrix(np.array(tr.x[k]), u)
        np.testing.assert_allclose(tr.x[k + 1], x, rtol=1e-12, atol=1e-14)


def test_paper_acrobot_study_diverges_within_a_quarter_second():
    """Paper acrobot study diverges within a quarter second."""
    tr = simulate(load_config(CONFIG / 'acrobot.yaml'))
    assert tr.diverged and tr.divergence_time < 0.25
    assert np.abs(tr.error[-1]).max() > 1.0
    m = metrics(tr)
    assert m['diverged'] and m['settling_time_0_01'] is None


@pytest.mark.parametrize('eta', [0.0, 0.5, 5.0])
def test_paper_acrobot_diverges_for_every_eta(eta):
    """Paper acrobot diverges for every eta."""
    cfg = load_config(CONFIG / 'acrobot.yaml').with_overrides('controller', eta=eta)
    tr = simulate(cfg, duration=1.0)
    assert tr.diverged and tr.divergence_time < 0.25


def test_paper_planar_study_keeps_errors_of_tenths():
    """Paper planar study keeps errors of tenths."""
    tr = simulate(load_config(CONFIG / 'planar.yaml'), duration=4.0)
    m = metrics(tr)
    assert not tr.diverged
    late = np.abs(tr.error[tr.t > 2.0]).max(axis=0)
    assert late.max() > 0.1  # does not track
    assert m['settling_time_0_05'] is None


def test_metrics_on_a_constructed_trace():
    """Metrics on a constructed trace."""
    t = np.arange(1001) * 1e-3
    e1 = 0.2 * np.exp(-5 * t)
    x = np.zeros((1001, 4))
    x[:, 0] = e1
    tr = Trace(t=t, x=x, r=np.zeros((1001, 6)), u=np.sign(np.sin(40 * np.pi * t)),
               switch=np.sign(np.sin(40 * np.pi * t)))
    m = metrics(tr)
    assert m['max_abs_error'] == [pytest.approx(0.2), 0.0]
    assert m['settling_time_0_01'] == pytest.approx(np.log(20) / 5, abs=1e-3)
    assert m['rms_error'][0] == pytest.approx(np.sqrt(np.mean(e1 ** 2)))
    assert m['switches_per_second'] == pytest.approx(40.0, rel=0.03)
    assert m['peak_torque'] == 1.0 and not m['diverged']


def test_settling_never():
    """Settling never."""
    t = np.arange(2.0, 12.0)

    def settling(x):
        return metrics(Trace(t=t, x=x, r=np.zeros((10, 6)), u=np.zeros(10)))['settling_time_0_01']
    assert settling(np.ones((10, 4))) is None
    assert settling(np.zeros((10, 4))) == 2.0   # the first sample's time
    x = np.zeros((10, 4))
    x[6, 1] = 0.01                              # at the threshold counts as over
    assert settling(x) == 9.0


@pytest.mark.parametrize('name', ['acrobot', 'planar'])
def test_simulate_command_writes_metrics_and_figures(tmp_path, name, capsys):
    """Simulate command writes metrics and figures."""
    assert main(['simulate', str(CONFIG / f'{name}.yaml'), '--out', str(tmp_path)]) == 0
    m = json.loads((tmp_path / 'metrics.json').read_text())
    for key in ('max_abs_error', 'max_abs_error_after_0_5s', 'rms_error', 'settling_time_0_01',
                'settling_time_0_05', 'diverged', 'divergence_time', 'peak_torque', 'rms_torque',
                'switches_per_second'):
        assert key in m
    assert m['diverged'] is True  # the paper's law does not track either study
    for f in ('positions.png', 'errors.png', 'torque.png'):
        assert (tmp_path / f).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 'diverged at t =' in capsys.readouterr().out


def test_plan_command_prints_solved_alphas(capsys):
    """Plan command prints solved alphas."""
    assert main(['plan', '--start', str(-math.pi / 6), str(math.pi / 6), '--goal', '0', '0',
                 '--t0', '0', '--tf', '5', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert abs(out['end_residual']['q_u(tf) - q_uf']) < 1e-10
    assert abs(out['end_residual']["q_u'(tf)"]) < 1e-10
    assert out['root'] == 'from Table 1 T1' and out['table1']['alpha'] == [-0.3189, -0.3775]
    assert abs(out['alpha1'] - -0.3189) < 0.02 and abs(out['alpha2'] - -0.3775) < 0.02


def test_plan_command_runs_given_alphas(capsys, planar):
    """Plan command runs given alphas."""
    from uaman_traj.transfer import Transfer
    assert main(['plan', '--start', '0', '0', '--goal', '0', str(math.pi / 2), '--t0', '5', '--tf', '10',
                 '--alphas', '-0.6204', '0.9552', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['root'] == 'given' and (out['alpha1'], out['alpha2']) == (-0.6204, 0.9552)
    tr = Transfer(start=(0, 0), goal=(0, math.pi / 2), t0=5, tf=10, alpha=(-0.6204, 0.9552))
    end = tr.end_error(planar)
    assert [out['end_residual']['q_u(tf) - q_uf'], out['end_residual']["q_u'(tf)"]] == list(end)
    assert abs(end[0]) > 1e-3


def test_metrics_json_reports_the_printed_alphas_end_residual(tmp_path, planar, capsys):
    """Metrics JSON reports the printed alphas end residual."""
    from uaman_traj.transfer import TABLE1, Transfer
    args = ['simulate', str(CONFIG / 'planar_table1.yaml'), '--out', str(tmp_path), '--duration', '0.2']
    assert main(args) == 0
    ref = json.loads((tmp_path / 'metrics.json').read_text())['reference']
    assert ref['alphas_source'] == 'given' and ref['roots'] == ['given', 'given']
    for case, got in zip(('T1', 'T2'), ref['end_residuals']):
        c = TABLE1[case]
        tr = Transfer(start=c['start'], goal=c['goal'], t0=c['t0'], tf=c['tf'], alpha=c['alpha'])
        end = tr.end_error(planar)
        assert got == pytest.approx(list(end), rel=1e-12) and abs(end[0]) > 3e-3
