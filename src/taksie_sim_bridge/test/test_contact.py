import pytest

from taksie_sim_bridge.contact import markdown, press
from taksie_sim_bridge.core import BridgeConfig


@pytest.fixture(scope='module')
def results():
    return {mode: press([0, 2, 10], pose_control=mode) for mode in ('impedance', 'position')}


def test_impedance_presses_with_its_stiffness(results):
    stiffness = BridgeConfig().gains.stiffness  # N/m
    shallow, _, deep = results['impedance']['rows']
    assert deep['force_mean_n'] == pytest.approx(stiffness * 0.010, rel=0.3)
    assert shallow['force_mean_n'] < 1.0
    assert all(r['reflex'] is None for r in results['impedance']['rows'])


def test_position_control_is_far_stiffer_than_impedance(results):
    _, impedance, _ = results['impedance']['rows']
    _, position, _ = results['position']['rows']
    assert position['force_mean_n'] > 10 * impedance['force_mean_n']


def test_markdown_has_a_row_per_depth_and_control(results):
    assert markdown(list(results.values())).count('\n') == 2 + 6
