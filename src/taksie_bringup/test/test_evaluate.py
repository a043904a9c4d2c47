"""The evaluation's bookkeeping: methods, graphs, intervals, the report."""
import argparse
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from taksie_bringup.evaluate import parse_shard, row_key
from taksie_bringup.evaluation_report import comparison, plot_chains, report
from taksie_bringup.experimenter import Chain, demo_goals
from taksie_common.chains import chain_seeds
from taksie_bringup.methods import GENERATED, METHODS, method_graph


def test_every_method_builds_its_graph():
    for name, method in METHODS.items():
        nodes = {n.name: n for n in method_graph(method, 96, 1.0)}
        assert 'sim_bridge' in nodes and 'policy' in nodes, name
        assert ('generator' in nodes) == (method.goals == 'generated'), name
        if name in ('fixed20', 'no_evaluator'):
            assert nodes['evaluator'].parameters['delta'] == 1.0 and nodes['evaluator'].parameters['lambda'] == 20
    assert method_graph(METHODS['lcbc'], 96, 1.0)[-1].parameters['checkpoint'] == 'checkpoints/policy_lcbc'
    g = method_graph(METHODS['taksie'], 64, 2.0, {'policy.command_mode': 'twist'})
    assert g[0].parameters['camera_width'] == 64 and g[-1].parameters['command_mode'] == 'twist'


def test_the_shipped_graph_runs_the_evaluator_as_evaluates_taksie():
    graph = yaml.safe_load((Path(__file__).parents[1] / 'config' / 'sim.yaml').read_text())
    evaluator = next(n for n in graph['nodes'] if n['name'] == 'evaluator')['parameters']
    assert {k: evaluator[k] for k in GENERATED} == GENERATED == METHODS['taksie'].evaluator


def test_report_counts_successes_per_method_and_task():
    class Args:
        steps, demos = 360, 'bags/eval'
    rows = {'taksie': [{'task': 'open_drawer', 'seed': 1, 'success': True},
                       {'task': 'open_drawer', 'seed': 2, 'success': False, 'reflex': 'cartesian_reflex'},
                       {'task': 'turn_on_led', 'seed': 3, 'success': True}],
            'gt_final': [{'task': 'open_drawer', 'seed': 1, 'success': False},
                         {'task': 'turn_on_led', 'seed': 3, 'success': False}]}
    text = report(rows, Args)
    assert '| taksie (' in text and '66.7 %' in text and '| 3 | 1 |' in text and '| 2 | 0 |' in text
    assert '| open_drawer | 1/2 | 0/1 |' in text and '| turn_on_led | 1/1 | 0/1 |' in text


def test_chain_report_counts_tasks_in_a_row_and_average_length(tmp_path):
    class Args:
        steps, demos = 360, 'bags/eval'
    chains = {'taksie': [{'chain': 1, 'completed': 0}, {'chain': 2, 'completed': 2}, {'chain': 3, 'completed': 5},
                         {'chain': 4, 'completed': 1}],
              'gt_final': []}
    text = report({'taksie': [], 'gt_final': []}, Args, chains)
    assert 'Single tasks' not in text and 'gt_final' not in text
    # 1 in a row: 3 of 4; 2: 2 of 4; 3..5: 1 of 4; average (0 + 2 + 5 + 1) / 4
    assert '| taksie | 4 | 75 % [' in text and '| 50 % [' in text and text.count('| 25 % [') == 3
    assert '| 2.00 |' in text
    assert plot_chains(chains, tmp_path / 'chains.png').stat().st_size > 1000
    assert plot_chains({'taksie': []}, tmp_path / 'none.png') is None


def test_report_has_a_row_per_task_category_and_the_papers_figures_beside():
    class Args:
        steps, demos = 360, 'bags/eval'
    rows = {'taksie': [{'task': 'lift_red_block_table', 'seed': 1, 'success': True},
                       {'task': 'lift_blue_block_slider', 'seed': 2, 'success': False},
                       {'task': 'turn_on_led', 'seed': 3, 'success': True}],
            'lcbc': [{'task': 'lift_red_block_table', 'seed': 1, 'success': False}],
            'no_progress': [{'task': 'turn_on_led', 'seed': 3, 'success': True}]}
    chains = {'fixed20': [{'chain': 1, 'completed': 2}]}
    text = report(rows, Args, chains)
    # both lifts in one category row; lcbc ran no led task
    assert '| lift | 1 / 2 (50.0 %, 9.5-90.5 %) | 0 / 1 (0.0 %, ' in text
    assert '| led | 1 / 1 (100.0 %, 20.7-100.0 %) | - |' in text
    assert '| 86.8 % |' in text and '| 0 | 70.2 % |' in text  # the paper's TaKSIE and D-LCBC
    ablation = next(line for line in text.splitlines() if line.startswith('| no_progress ('))
    assert ablation.endswith('| 0 | - |')  # the paper gives the ablation no single-task figure
    assert '| fixed20 | SuSIE (fixed interval) | 87.7 % |' in text


def test_each_method_is_paired_with_taksie_on_the_starts_both_ran():
    class Args:
        steps, demos = 360, 'bags/eval'
    single = {'taksie': [{'task': 'open_drawer', 'seed': s, 'success': s < 9} for s in range(10)],
              'gt_final': [{'task': 'open_drawer', 'seed': s, 'success': s == 9} for s in range(10)]
              + [{'task': 'open_drawer', 'seed': 99, 'success': True}],  # taksie did not run it
              'lcbc': [{'task': 'turn_on_led', 'seed': 1, 'success': True}]}  # no start in common
    chains = {'taksie': [{'chain': c, 'completed': 2 * (c % 2)} for c in range(6)],
              'fixed20': [{'chain': c, 'completed': 1} for c in range(6)]}
    text = report(single, Args, chains)
    # 9 starts only taksie completes, 1 only gt_final: two-sided exact p = 2 * 11 / 2**10
    assert '| gt_final | single tasks | 10 | 0 | 9 | 1 | 0.021 |' in text
    assert '| fixed20 | chains, first task | 6 | 3 | 0 | 3 | 0.250 |' in text
    assert '| lcbc |' not in text.split('against TaKSIE')[1].split('How the rollouts ran')[0]


def test_the_comparison_summary_counts_single_tasks_and_chains_per_method():
    rows = {'taksie': [{'task': 'open_drawer', 'success': True}, {'task': 'turn_on_led', 'success': False}],
            'gt_final': [], 'lcbc': []}
    chains = {'taksie': [{'chain': 1, 'completed': 0}, {'chain': 2, 'completed': 3}, {'chain': 3, 'completed': 5}],
              'lcbc': [{'chain': 1, 'completed': 1}]}
    summary = comparison(rows, chains, 'evaluate --chains 3')
    assert summary == {
        'taksie': {'successes': 1, 'rollouts': 2, 'chains': 3, 'chain_success': [2, 2, 2, 1, 1],
                   'command': 'evaluate --chains 3'},
        'lcbc': {'successes': 0, 'rollouts': 0, 'chains': 1, 'chain_success': [1, 0, 0, 0, 0],
                 'command': 'evaluate --chains 3'}}


def test_chain_seeds_are_stable_and_distinct_and_rows_keyed():
    assert chain_seeds(3, 0) == chain_seeds(3, 0) and chain_seeds(3, 0) != chain_seeds(3, 1)
    assert len(set(chain_seeds(50, 0))) == 50 and chain_seeds(2, 0) == chain_seeds(5, 0)[:2]
    assert row_key({'chain': 7, 'tasks': []}) == Chain(7).key
    assert row_key({'task': 'open_drawer', 'seed': 3}) == 'open_drawer/3'


def test_shard_argument():
    assert parse_shard('1/2') == (1, 2)
    for bad in ('2/2', 'a/b', '1', '-1/2'):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_shard(bad)


def test_ground_truth_goals_follow_the_chosen_keyframe_rule():
    frames = np.arange(40, dtype=np.uint8)[:, None, None, None].repeat(2, 1).repeat(2, 2).repeat(3, 3)
    demo = SimpleNamespace(frames=frames)
    encoder = SimpleNamespace(embed=lambda f: np.cumsum(np.ones((len(f), 2)), axis=0))
    keys, final = demo_goals(demo, encoder, 'fixed', 16)
    assert [int(k[0, 0, 0]) for k in keys] == [16, 32, 39] and int(final[0, 0, 0, 0]) == 39
    assert int(demo_goals(demo, encoder, 'released')[0][-1, 0, 0, 0]) == 39  # every rule ends on the final frame
