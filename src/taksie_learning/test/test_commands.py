"""The README's commands, end to end on bags: train M, select subgoals with plots, measure M."""

import json

import pytest
from conftest import write_demo_bag

from taksie_learning import representation_quality, select_subgoals, train_representation


@pytest.fixture
def bags(tmp_path, moving_square):
    for i in range(5):
        write_demo_bag(tmp_path / 'bags' / f'demo_{i}', moving_square(60 + 4 * i, i, size=40))
    return tmp_path / 'bags'


def test_bags_to_subgoals_and_quality(tmp_path, bags, capsys):
    enc = tmp_path / 'enc'
    assert train_representation.main(['--bags', str(bags), '--out', str(enc), '--steps', '3',
                                      '--batch', '4', '--input-size', '32', '--width', '8',
                                      '--dim', '16', '--no-progress', '--no-cache']) == 0
    out = tmp_path / 'subgoals'
    assert select_subgoals.main(['--bags', str(bags), '--encoder', str(enc), '--out', str(out),
                                 '--no-cache']) == 0
    result = json.loads((out / 'subgoals.json').read_text())
    assert sorted(result['episodes']) == [f'demo_{i}' for i in range(5)]
    for name, ep in result['episodes'].items():
        assert ep['indices'][-1] == ep['length'] - 1  # the final frame is always the last subgoal
        assert (out / f'{name}.png').stat().st_size > 1000
    assert 'subgoals per demo' in capsys.readouterr().out
    q = tmp_path / 'quality'
    assert representation_quality.main(['--bags', str(bags), '--encoder', str(enc), '--out', str(q),
                                        '--no-cache', '--val-fraction', '0.4']) == 0
    scores = json.loads((q / 'quality.json').read_text())['scores']
    assert set(scores) == {'in-domain (trained)', 'untrained, same shape', 'raw pixels'}
    assert (q / 'quality.md').read_text().count('|') > 10


def test_fixed_rule_needs_no_encoder_weights_beyond_pixels(tmp_path, bags):
    out = tmp_path / 'fixed'
    assert select_subgoals.main(['--bags', str(bags), '--kind', 'pixels', '--rule', 'fixed',
                                 '--interval', '20', '--out', str(out), '--no-plots', '--no-cache']) == 0
    eps = json.loads((out / 'subgoals.json').read_text())['episodes']
    assert eps['demo_0']['indices'] == [20, eps['demo_0']['length'] - 1]


def test_missing_encoder_is_a_clear_error(tmp_path, bags, capsys):
    with pytest.raises(SystemExit) as exit_info:
        select_subgoals.main(['--bags', str(bags), '--encoder', str(tmp_path / 'none'), '--no-cache'])
    assert exit_info.value.code == 1 and 'none' in capsys.readouterr().err
