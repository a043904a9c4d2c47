"""The evaluation's bookkeeping: methods, graphs, intervals, the report."""
import pytest

from taksie_bringup.evaluate import METHODS, method_graph, report, wilson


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


def test_wilson_interval():
    lo, hi = wilson(8, 10)
    assert lo == pytest.approx(0.490, abs=1e-3) and hi == pytest.approx(0.943, abs=1e-3)
    assert wilson(0, 5)[0] == 0.0 and wilson(5, 5)[1] == 1.0 and wilson(0, 0) == (0.0, 1.0)


def test_report_counts_successes_per_method_and_task():
    class Args:
        steps, demos = 360, 'bags/eval'
    rows = {'taksie': [{'task': 'open_drawer', 'success': True},
                       {'task': 'open_drawer', 'success': False, 'reflex': 'cartesian_reflex'},
                       {'task': 'turn_on_led', 'success': True}],
            'gt_final': [{'task': 'open_drawer', 'success': False}, {'task': 'turn_on_led', 'success': False}]}
    text = report(rows, Args)
    assert '| taksie (' in text and '66.7 %' in text and '| 3 | 1 |' in text and '| 2 | 0 |' in text
    assert '| open_drawer | 1/2 | 0/1 |' in text and '| turn_on_led | 1/1 | 0/1 |' in text
