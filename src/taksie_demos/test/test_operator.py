"""The scripted teleoperator (`operator.py`, the `skills` package), driven against the real PyBullet sim.

A driver plays the ROS node's part without ROS: every control step (16 physics ticks, 15 Hz) it
hands the operator the bridge's TCP pose and gripper width, applies the twist (only while the
dead-man is held: otherwise it sends nothing and the bridge halts on its own) and the gripper
width, sets the task when the operator's phase becomes 'demo', and judges the demonstration by
the task's detector once it is done.
"""

import math

import numpy as np
import pytest

from taksie_common import fr3, geometry
from taksie_common.tasks import TASKS, episode_seed
from taksie_demos import skills
from taksie_demos.operator import (CONTROL_RATE, MAX_SPEED, MAX_TURN, Command,
                                   Operator, Style, arrange)
from taksie_demos.operator_node import StepClock
from taksie_sim_bridge.core import Bridge, Mode

TICKS = 16  # physics ticks per control step (240 Hz / 15 Hz)
SETTLE_TICKS = 48  # 0.2 s after a reset: the arranged blocks come to rest
AFTER_TICKS = 120  # 0.5 s after the demonstration, before the detector is read
MAX_STEPS = 500
SEEDS = (100, 101, 102)  # tried in turn until one succeeds


@pytest.fixture(scope='module')
def bridge():
    b = Bridge(seed=0)
    yield b
    b.close()


def start_scene(bridge, task: str, seed: int, kind: str = 'near'):
    """(rng, style, start scene) of demonstration `seed`, as the demo generator draws them."""
    rng = np.random.default_rng(seed)
    style = Style.sample(rng)
    start = arrange(task, bridge.reset(seed=seed), rng, kind)
    assert start is not None, f'{task}: seed {seed} cannot be arranged'
    return rng, style, start


def demo(bridge, task: str, seed: int, gripper: float | None = None, kind: str = 'near') -> dict:
    """One demonstration through the bridge; `gripper` overrides the operator's gripper command,
    `kind` is where the arm starts (`arrange`)."""
    rng, style, start = start_scene(bridge, task, seed, kind)
    bridge.reset(state=start)
    for _ in range(SETTLE_TICKS):
        bridge.step()
    op = Operator(task, start, rng, style)
    commands, path = [], []
    started = False
    for _ in range(MAX_STEPS):
        if op.phase == 'demo' and not started:
            bridge.set_task(task)
            started = True
        pos, quat = bridge.tcp_pose()
        cmd = op.update(pos, quat, bridge.world.gripper_width(), bridge.time)
        commands.append(cmd)
        path.append(pos)
        if cmd.done or bridge.mode is Mode.REFLEX:
            break
        if cmd.enable:
            bridge.command_twist(cmd.linear, cmd.angular, 'base', bridge.time)
        bridge.command_gripper(cmd.gripper if gripper is None else gripper)
        for _ in range(TICKS):
            bridge.step()
    for _ in range(AFTER_TICKS):
        bridge.step()
    _, detected = bridge.task_success()
    reflex = bridge.mode is Mode.REFLEX
    return {'success': bool(started and detected and not reflex and commands[-1].done),
            'detected': detected, 'reflex': list(bridge.errors) if reflex else None,
            'steps': op.demo_steps, 'commands': commands, 'path': np.array(path), 'style': style}


# --- every task, by its detector -------------------------------------------------------------------

@pytest.mark.parametrize('task', sorted(TASKS))
def test_a_demonstration_of_every_task_succeeds(bridge, task):
    tried = []
    for seed in SEEDS:
        result = demo(bridge, task, seed)
        tried.append((seed, result['reflex'] or ('ok' if result['success'] else 'detector false')))
        if result['success']:
            break
    assert result['success'], f'{task}: no demonstration succeeded: {tried}'
    assert 5 <= result['steps'] <= 300, result['steps']
    for cmd in result['commands']:
        assert np.linalg.norm(cmd.linear) <= MAX_SPEED + 1e-9
        assert np.linalg.norm(cmd.angular) <= MAX_TURN + 1e-9
        assert 0.0 <= cmd.gripper <= 0.08
        if not cmd.enable:
            assert not cmd.linear.any() and not cmd.angular.any()


def test_arranged_scenes_meet_the_precondition_in_physics(bridge):
    """The scene `arrange` makes is one the sim accepts: at rest, the precondition holds."""
    for i, task in enumerate(sorted(TASKS)):
        rng = np.random.default_rng(7 + i)
        start = arrange(task, bridge.reset(seed=7 + i), rng)
        assert start is not None, task
        start.validate()
        bridge.reset(state=start)
        for _ in range(72):
            bridge.step()
        settled = bridge.scene_state()
        if task == 'place_in_drawer':  # the block gets into the hand in the prelude
            assert settled.drawer >= 0.12
        elif not TASKS[task].starts_holding:
            assert TASKS[task].precondition(settled), task
        for name, b in settled.blocks.items():
            assert np.linalg.norm(b.pos - start.blocks[name].pos) < 0.01, (task, name)


def test_a_far_start_keeps_the_scene_and_starts_the_arm_anywhere_over_the_desk_or_at_home(bridge):
    """`start='far'` draws after what a near start draws: same blocks and joints, another arm
    (at home for about a quarter of the starts), except for the place tasks, which start near."""
    homes, spread = 0, []
    for i in range(24):
        task = ('turn_on_led', 'lift_red_block_table', 'open_drawer', 'push_blue_block_left')[i % 4]
        scene = bridge.reset(seed=30 + i)
        near = arrange(task, scene, np.random.default_rng(30 + i))
        far = arrange(task, scene, np.random.default_rng(30 + i), 'far')
        assert near is not None and far is not None, task
        assert far.drawer == near.drawer and far.led == near.led
        for name, b in far.blocks.items():
            np.testing.assert_array_equal(b.pos, near.blocks[name].pos)
        assert far.arm != near.arm, task
        homes += far.arm == list(fr3.HOME)
        spread.append(skills.start_tcp(far)[:2])
    assert 2 <= homes <= 12
    assert np.ptp(np.array(spread)[:, 1]) > 0.4  # across the desk, not only near each task
    place = bridge.reset(seed=3)
    assert (arrange('place_in_slider', place, np.random.default_rng(3), 'far').arm
            == arrange('place_in_slider', place, np.random.default_rng(3)).arm)
    with pytest.raises(ValueError, match="start must be one of near, far, home, chain, not 'there'"):
        arrange('turn_on_led', place, np.random.default_rng(3), 'there')


def test_a_home_start_keeps_the_scene_with_the_arm_at_home_and_the_hand_open(bridge):
    """`start='home'` is a chain's first start: the near scene, the arm at fr3.HOME, the hand
    open; the place tasks still start near."""
    for i, task in enumerate(('push_blue_block_left', 'turn_off_led', 'lift_red_block_table')):
        scene = bridge.reset(seed=50 + i)
        near = arrange(task, scene, np.random.default_rng(50 + i))
        home = arrange(task, scene, np.random.default_rng(50 + i), 'home')
        assert home.arm == [float(v) for v in fr3.HOME] and home.gripper == fr3.GRIPPER_MAX_WIDTH, task
        for name, b in home.blocks.items():
            np.testing.assert_array_equal(b.pos, near.blocks[name].pos)
    place = bridge.reset(seed=3)
    assert (arrange('place_in_drawer', place, np.random.default_rng(3), 'home').arm
            == arrange('place_in_drawer', place, np.random.default_rng(3)).arm)


def test_a_chain_start_keeps_the_drawn_scene_and_skips_tasks_that_make_no_sense_there(bridge):
    """`start='chain'` is a chain's first task: the random scene exactly as drawn (nothing moved
    out of the way), the arm at home with the hand open; a task whose precondition does not hold
    there gives None, and so does a stack with fewer than two blocks to stack (not an IndexError)."""
    kept = 0
    for i in range(12):
        scene = bridge.reset(seed=70 + i)
        task = 'turn_off_led' if scene.led else 'turn_on_led'
        start = arrange(task, scene, np.random.default_rng(70 + i), 'chain')
        if start is None:  # drawn, but no plan reaches the button from this scene
            continue
        kept += 1
        assert start.arm == [float(v) for v in fr3.HOME] and start.gripper == fr3.GRIPPER_MAX_WIDTH
        assert (start.drawer, start.slider, start.led) == (scene.drawer, scene.slider, scene.led)
        for name, b in start.blocks.items():
            np.testing.assert_array_equal(b.pos, scene.blocks[name].pos)
        wrong = 'turn_on_led' if scene.led else 'turn_off_led'
        assert arrange(wrong, scene, np.random.default_rng(70 + i), 'chain') is None
    assert kept >= 6
    for i in (1, 4, 6):  # scenes where the planner found one block to take and none to put it on
        scene = bridge.reset(seed=episode_seed(0, 'stack_block', i))
        assert arrange('stack_block', scene, np.random.default_rng(3), 'chain') is None


@pytest.mark.parametrize('task, kind', [('turn_on_led', 'far'), ('lift_red_block_table', 'far'),
                                        ('push_pink_block_right', 'home')])
def test_the_operator_completes_a_task_from_afar_or_from_home(bridge, task, kind):
    """The approach from across the desk or from home is part of the demonstration."""
    for seed in SEEDS:
        result = demo(bridge, task, seed, kind=kind)
        if result['success']:
            break
    assert result['success'], (task, result['reflex'])
    assert np.linalg.norm(result['path'][0] - result['path'][-1]) > 0.05


# --- variety, determinism, failure ---------------------------------------------------------------

def test_style_speeds_span_half_to_double():
    rng = np.random.default_rng(0)
    speeds = np.array([Style.sample(rng).speed for _ in range(2000)])
    assert speeds.min() >= 0.5 and speeds.max() <= 2.0
    assert speeds.min() < 0.55 and speeds.max() > 1.9
    assert 0.9 < math.exp(np.log(speeds).mean()) < 1.1  # log-uniform about 1
    style = Style.sample(np.random.default_rng(1))
    paces = [style.pace(t) / style.speed for t in np.linspace(0, 10, 200)]
    assert max(paces) / min(paces) > 1.1  # the pace varies within a demonstration too


def test_the_scripted_style_plans_one_way_per_scene_and_the_steady_style_varies(bridge):
    rng = np.random.default_rng(5)
    start = arrange('lift_red_block_table', bridge.reset(seed=5), rng)
    assert start is not None

    def waypoints(kind: str, seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        return np.array([wp.pos for wp in Operator('lift_red_block_table', start, rng, Style.sample(rng, kind)).waypoints])

    np.testing.assert_array_equal(waypoints('scripted', 1), waypoints('scripted', 2))
    a, b = waypoints('steady', 1), waypoints('steady', 2)
    assert a.shape != b.shape or np.abs(a - b).max() > 0.005
    assert Style.sample(np.random.default_rng(1), 'scripted').speed == 1.0


def test_same_seed_same_commands_and_other_seeds_differ(bridge):
    first = demo(bridge, 'turn_on_led', 3)
    demo(bridge, 'lift_red_block_table', 3)  # whatever ran in between
    again = demo(bridge, 'turn_on_led', 3)
    other = demo(bridge, 'turn_on_led', 4)
    assert first['success'] and again['success'] and other['success']
    assert first['commands'] == again['commands']
    np.testing.assert_array_equal(first['path'], again['path'])
    assert first['style'] != other['style']
    n = min(len(first['path']), len(other['path']))
    assert np.abs(first['path'][:n] - other['path'][:n]).max() > 0.02


def test_a_failed_demonstration_is_reported_as_failed(bridge):
    """The operator plays on, but the detector says no: the hand never closes on the block."""
    result = demo(bridge, 'lift_blue_block_table', 100, gripper=0.08)
    assert result['commands'][-1].done and result['reflex'] is None
    assert not result['detected'] and not result['success']


# --- the operator alone, on an ideal arm ---------------------------------------------------------

def ideal_run(task: str, start, rng, style, max_steps: int = MAX_STEPS) -> tuple:
    """Drives the operator with an arm that does exactly what it is told; (commands, operator)."""
    op = Operator(task, start, rng, style)
    pos = skills.start_tcp(start)
    quat = skills.tcp_quat(0.0)
    width = start.gripper or 0.08
    dt = 1.0 / CONTROL_RATE
    commands = []
    for k in range(max_steps):
        cmd = op.update(pos, quat, width, 100.0 + k * dt)
        commands.append(cmd)
        if cmd.done:
            break
        if cmd.enable:
            pos = pos + cmd.linear * dt
            quat = geometry.normalize(geometry.mul(geometry.from_rotvec(cmd.angular * dt), quat))
        width += float(np.clip(cmd.gripper - width, -0.1 * dt, 0.1 * dt))
    return commands, op


def test_slower_operators_take_longer(bridge):
    rng = np.random.default_rng(5)
    start = arrange('stack_block', bridge.reset(seed=5), rng)
    base = Style.sample(np.random.default_rng(5))
    lengths = {}
    for speed in (0.5, 2.0):
        style = Style(**{**base.__dict__, 'speed': speed, 'pause_rate': 0.0, 'overshoot': 0.0})
        commands, op = ideal_run('stack_block', start, np.random.default_rng(9), style)
        assert commands[-1].done
        lengths[speed] = op.demo_steps
        assert max(np.linalg.norm(c.linear) for c in commands) <= MAX_SPEED + 1e-9
    assert lengths[0.5] > 1.5 * lengths[2.0], lengths


def test_pauses_and_letting_go_of_the_dead_man(bridge):
    rng = np.random.default_rng(2)
    start = arrange('push_pink_block_left', bridge.reset(seed=2), rng)
    base = Style.sample(rng)
    style = Style(**{**base.__dict__, 'pause_rate': 5.0, 'let_go': 1.0, 'speed': 0.5})
    commands, op = ideal_run('push_pink_block_left', start, np.random.default_rng(3), style)
    assert commands[-1].done
    off = [c for c in commands[:-1] if not c.enable]
    assert off and all(not c.linear.any() for c in off)
    assert op.pause_count >= 1


def test_only_the_place_tasks_have_a_prelude(bridge):
    assert {t for t in TASKS if TASKS[t].starts_holding} == {'place_in_slider', 'place_in_drawer'}
    for task in sorted(TASKS):
        rng = np.random.default_rng(11)
        start = arrange(task, bridge.reset(seed=11), rng)
        op = Operator(task, start, rng, Style.sample(rng))
        assert op.phase == ('prelude' if TASKS[task].starts_holding else 'demo'), task
        assert isinstance(op.update(skills.start_tcp(start), skills.tcp_quat(0.0), 0.08, 0.0),
                          Command)


def test_a_place_task_whose_block_is_held_already_skips_its_prelude(bridge):
    rng = np.random.default_rng(11)
    start = arrange('place_in_slider', bridge.reset(seed=11), rng)
    op = Operator('place_in_slider', start, rng, Style.sample(rng, 'steady'))
    grasp = sum(wp.prelude for wp in op.waypoints)
    op.skip_prelude()
    assert grasp > 0 and op.index == grasp and op.phase == 'demo' and not op.waypoint.prelude
    op.skip_prelude()  # nothing left to skip
    assert op.index == grasp


def test_a_place_with_no_free_block_on_the_desk_is_infeasible_not_an_index_error(bridge):
    scene = bridge.reset(seed=11)
    for b in scene.blocks.values():
        b.contacts = frozenset({'robot'})  # each one in the hand: none lies free on the desk top
    with pytest.raises(ValueError, match='no graspable block'):
        skills.plan('place_in_slider', scene, np.random.default_rng(0))


def test_generate_resumes_a_stopped_run_without_remaking_its_demos(tmp_path):
    """A stopped run's records are kept; rerun, nothing is made twice and the unfinished episode goes."""
    import json

    from taksie_demos import generate
    out, work = tmp_path / 'bags', tmp_path / 'bags' / '.work'
    work.mkdir(parents=True)
    jobs = generate.jobs_for(['turn_on_led'], 2, 0)
    (out / 'done_bag').mkdir()
    (out / 'unfinished_bag').mkdir()
    records = [dict(job, success=True, bag='done_bag', length=50, operator_speed=1.0) for job in jobs]
    (work / 'results0.jsonl').write_text(json.dumps(records[0]) + '\n')
    (work / 'results1.jsonl').write_text(json.dumps(dict(records[1], success=False, bag=None,
                                                         reason='detector')) + '\n')
    generate.main(['--out', str(out), '--per-task', '2', '--tasks', 'turn_on_led'])
    manifest = json.loads((out / 'manifest.json').read_text())
    assert [d['index'] for d in manifest['demos']] == [0] and [d['index'] for d in manifest['discarded']] == [1]
    assert (out / 'done_bag').exists() and not (out / 'unfinished_bag').exists() and not work.exists()
    # the finished set, asked for again, is not made again (its manifest lists it); nor is it lost
    generate.main(['--out', str(out), '--per-task', '2', '--tasks', 'turn_on_led'])
    again = json.loads((out / 'manifest.json').read_text())
    assert again['demos'] == manifest['demos'] and again['discarded'] == manifest['discarded']


def test_concurrent_generate_runs_get_different_ros_domains(tmp_path):
    """Two runs on one domain hear each other's operators and recorders: a run reserves free ones."""
    from taksie_demos import generate
    first = generate.reserve_domains(2, tmp_path)
    second = generate.reserve_domains(2, tmp_path)
    try:
        assert [d for d, _ in first] == [generate.DOMAIN_BASE, generate.DOMAIN_BASE + 1]
        assert [d for d, _ in second] == [generate.DOMAIN_BASE + 2, generate.DOMAIN_BASE + 3]
    finally:
        for _, f in first + second:
            f.close()
    again = generate.reserve_domains(1, tmp_path)  # released when their files close
    assert [d for d, _ in again] == [generate.DOMAIN_BASE]
    again[0][1].close()


def test_the_operator_steps_on_a_fixed_grid_of_a_quantised_clock():
    # The bridge's clock moves in 1/60 s steps accumulated in floats; the operator's 15 Hz steps
    # must come every 4 clock steps, never 5 (a 83 ms gap made the teleop's device stream stale).
    clock, now, taken = StepClock(0.0), 0.0, []
    for _ in range(600):
        if clock.due(now):
            taken.append(clock.advance(now))
        now += 1 / 60
    gaps = np.diff(taken)
    assert np.allclose(gaps, 1 / 15, atol=1e-6) and len(taken) == 150


def test_a_step_noticed_late_is_taken_once_and_the_grid_kept():
    clock = StepClock(0.0)
    assert clock.due(0.0) and clock.advance(0.0) == 0.0
    assert not clock.due(0.05)
    clock.advance(0.2)  # noticed 0.133 s late: one step, the next one back on the grid
    assert not clock.due(0.2) and clock.due(4 / 15)
