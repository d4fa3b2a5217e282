"""uaman reproduce: both studies, a row per claim, figures, and the same numbers through the nodes."""

import json

import pytest

from uaman_tools.cli import main
from uaman_studies.reproduce import ETAS

pytest.importorskip('rclpy')

_ROWS = ('Property 1', 'eq. 36', 'Table 1, T1', 'Table 1, T2', 'eq. 17/18', 'the proof of Theorem 1',
         'Acrobot (Fig. 3)', 'class II with friction (Fig. 4, alphas solved)',
         "class II with friction (Fig. 4, Table 1's alphas as printed)")


@pytest.mark.nodes
def test_reproduce_writes_every_claim_and_the_nodes_agree(tmp_path, domain, capsys):
    """Reproduce writes every claim and the nodes agree."""
    out = tmp_path / 'repro'
    args = ['reproduce', '--out', str(out), '--duration', '0.3', '--nodes', '--domain', str(domain)]
    assert main(args) == 0
    md = (out / 'reproduction.md').read_text()
    rep = json.loads((out / 'reproduction.json').read_text())
    claims = [c['claim'] for c in rep['claims']]
    for row in _ROWS:
        assert sum(c.startswith(row) for c in claims) == 1, row
        assert row in md
    for f in ('fig3_acrobot.png', 'fig4_planar.png', 'fig4_planar_table1.png'):
        assert (out / f).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    # the eta sweep of both studies and both readings of Table 1
    for case in ('acrobot', 'planar', 'planar_table1'):
        assert sorted(float(e) for e in rep['sweep'][case]) == sorted(ETAS)
    assert rep['references']['planar']['alphas_source'] == 'solved'
    assert rep['references']['planar_table1']['alphas'] == [[-0.3189, -0.3775], [-0.6204, 0.9552]]
    table1 = {c['claim'][:11]: c for c in rep['claims'] if c['claim'].startswith('Table 1')}
    assert all(c['holds'] for c in table1.values())  # the solved alphas are Table 1's root
    assert not next(c for c in rep['claims'] if c['claim'].startswith('Acrobot'))['holds']
    # one case of each study through the three nodes, equal to the offline run per sample
    assert set(rep['nodes']) == {'acrobot', 'planar', 'planar_table1'}
    for case, r in rep['nodes'].items():
        assert r['max_state_difference'] <= 1e-12 and r['max_torque_difference'] <= 1e-12, case
        assert r['samples'] >= 60, case  # the Acrobot's error passes 1 rad at 0.066 s
    # the printed alphas' end residual in the trajectory node's log
    log = (out / 'nodes' / 'planar_table1' / 'trajectory.log').read_text()
    assert 'alpha = (-0.620400, 0.955200) (given); end residual q_u(tf) - q_uf = 1.460e-02 rad' in log
