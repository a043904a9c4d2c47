"""sim_check's set-up: the start scene with the task's precondition, as the demonstrator had it."""
import numpy as np
import pytest

from taksie_bringup.sim_check import counts, start
from taksie_common import tasks
from taksie_sim_bridge.core import Bridge, BridgeConfig


@pytest.fixture(scope='module')
def bridge():
    b = Bridge(BridgeConfig(wrist_camera_enabled=False))
    yield b
    b.close()


@pytest.mark.parametrize('task', ['place_in_slider', 'place_in_drawer'])
def test_place_tasks_start_with_a_block_in_the_hand(bridge, task):
    started = [seed for seed in range(12) if start(bridge, task, seed, ticks=16)]
    assert started, 'no scene of seeds 0..11 could be set up'
    start(bridge, task, started[0], ticks=16)
    scene = bridge.scene_state()
    assert tasks.get(task).precondition(scene), f'{task}: nothing held after the set-up'
    assert any(scene.blocks[b].contacts == frozenset({'robot'}) for b in scene.blocks)


def test_other_tasks_start_from_the_arranged_scene_with_an_open_hand(bridge):
    assert start(bridge, 'open_drawer', 3, ticks=16)
    scene = bridge.scene_state()
    assert tasks.get('open_drawer').precondition(scene)
    assert bridge.world.gripper_width() > 0.06
    assert not any('robot' in b.contacts for b in scene.blocks.values())


def test_counts_carry_wilson_intervals():
    rows = [{'success': s} for s in [True] * 8 + [False] * 2]
    c = counts(rows)
    assert (c['successes'], c['rollouts'], c['rate']) == (8, 10, 0.8)
    assert c['ci95'] == [pytest.approx(0.49, abs=1e-3), pytest.approx(0.943, abs=1e-3)]
    assert np.isclose(counts([])['rate'], 0.0)
