"""sim_check's set-up: the start scene with the task's precondition, as the demonstrator had it."""
import numpy as np
import pytest

from types import SimpleNamespace

from taksie_bringup.methods import GENERATED, METHODS, PROGRESS
from taksie_bringup.sim_check import Setup, evaluator_settings, renew_bridge, rollout, start
from taksie_bringup.sim_report import counts
from taksie_common import tasks
from taksie_demos.skills import start_tcp
from taksie_policy.core import Command, SafetyConfig, safe_target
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


def test_a_far_demo_starts_where_its_arm_did(bridge):
    """A demo's `start` metadata ('far') rebuilds its arm away from the task; the scene stays."""
    assert start(bridge, 'turn_on_led', 5, ticks=16)
    near = bridge.scene_state()
    assert start(bridge, 'turn_on_led', 5, ticks=16, kind='far')
    far = bridge.scene_state()
    assert far.led == near.led and far.slider == near.slider
    assert np.linalg.norm(start_tcp(far) - start_tcp(near)) > 0.05


def test_a_home_start_lies_inside_the_policys_workspace(bridge):
    """A chain's first task starts at fr3.HOME: holding there must not be clamped into the box
    (the box once ended 14 cm below the home TCP, and every first command pulled the arm down)."""
    assert start(bridge, 'turn_on_led', 5, ticks=16, kind='home')
    pos, quat = bridge.tcp_pose()
    target, _, _, clamped = safe_target(np.array([0, 0, 0, 0, 0, 0, 1.0]), pos, quat, SafetyConfig(), (pos, quat))
    assert not clamped and np.allclose(target, pos)


class Recorder:
    """A stand-in control step that moves the arm 1 cm a step and keeps the frames it was shown."""

    uses_wrist = False

    def __init__(self):
        self.seen, self.goals = [], []

    def hold(self, width=None):
        self.seen.clear()

    def step(self, frame, pos, quat, goal=None, **_):
        self.seen.append(frame.copy())
        self.goals.append(goal)
        return Command(pos + np.array([0.0, 0.01, 0.0]), quat, 1.0, False)


def drawer_demo(frames: int = 2):
    """A stand-in demo of `open_drawer` (seed 3): its start scene; frame i all of value i, its
    TCP at rest at the origin."""
    return SimpleNamespace(metadata={'task': 'open_drawer', 'seed': 3}, name='d',
                           frames=np.arange(frames, dtype=np.uint8)[:, None, None, None] * np.ones((1, 96, 96, 3), np.uint8),
                           ee_pose=np.tile([0.0, 0, 0, 0, 0, 0, 1], (frames, 1)), actions=np.zeros((1, 7)))


@pytest.mark.parametrize('delay', [0, 2])
def test_the_policy_sees_frames_as_old_as_the_image_delay(bridge, delay, monkeypatch):
    step, rendered = Recorder(), []
    render = bridge.world.render
    monkeypatch.setattr(bridge.world, 'render', lambda: (rendered.append(render()), rendered[-1])[1])
    demo = drawer_demo()
    safety = SafetyConfig()
    rollout(Setup(bridge, 'final', step, None, None, 5, safety, True, image_delay=delay), demo, None)
    assert len(step.seen) == 5
    for t in range(delay, 5):
        np.testing.assert_array_equal(step.seen[t], rendered[t - delay])
    assert not np.array_equal(rendered[1], rendered[4])  # the frames differ: the arm moves


def test_a_command_takes_effect_the_command_delay_after_its_observation(bridge, monkeypatch):
    demo = drawer_demo()
    command_pose = bridge.command_pose
    lags = {}
    for delay in (0, 5):
        observed, commanded = [], []
        render = bridge.world.render
        monkeypatch.setattr(bridge.world, 'render', lambda: (observed.append(bridge.time), render())[1])
        monkeypatch.setattr(bridge, 'command_pose', lambda *a: (commanded.append(bridge.time), command_pose(*a))[1])
        rollout(Setup(bridge, 'final', Recorder(), None, None, 4, SafetyConfig(), True, command_delay=delay), demo, None)
        monkeypatch.undo()
        lags[delay] = np.array(commanded[-4:]) - np.array(observed[-4:])
    np.testing.assert_allclose(lags[0], 0.0, atol=1e-9)
    np.testing.assert_allclose(lags[5], 5 * bridge.dt, atol=1e-9)


def test_a_rollout_starts_from_the_same_sim_whatever_ran_before_it():
    """The scene of a seed, settled, is the same after another rollout as in a fresh worker."""
    def scene(s):
        start(s.bridge, 'move_slider_left', 1351723418, 16)
        return s.bridge.world.state().to_json(), s.bridge.world.render()
    s = Setup(Bridge(BridgeConfig(wrist_camera_enabled=False)), 'final', Recorder(), None, None, 120, SafetyConfig(),
              True)
    fresh = scene(s)
    rollout(s, SimpleNamespace(**{**vars(drawer_demo()), 'metadata': {'task': 'push_into_drawer', 'seed': 7}}), None)
    renew_bridge(s)
    after = scene(s)
    s.bridge.close()
    assert after[0] == fresh[0] and np.array_equal(after[1], fresh[1])


class Requester:
    """A stand-in evaluator that asks for the next subgoal at every frame."""

    def set_subgoal(self, image):
        pass

    def observe(self, frame, stamp):
        return SimpleNamespace(request='reached')


@pytest.mark.parametrize('delay, expected', [(0, [0, 1, 2, 3, 4, 5, 6, 7]), (3, [0, 0, 0, 0, 1, 1, 1, 1])])
def test_a_requested_subgoal_takes_effect_the_subgoal_delay_later(bridge, delay, expected):
    """Asked for at step 1, the next keyframe reaches the policy at step 1 + delay, and no second
    request is made while one is on its way."""
    step = Recorder()
    rollout(Setup(bridge, 'keyframes', step, Requester(), None, 8, SafetyConfig(), True, subgoal_delay=delay),
            drawer_demo(10), list(range(10)))
    assert [int(g[0, 0, 0]) for g in step.goals] == expected


class Holder(Requester):
    """A stand-in evaluator that never asks."""

    def observe(self, frame, stamp):
        return SimpleNamespace(request=None)


@pytest.mark.parametrize('evaluator, delay, expected', [(Requester(), 0, (8, 7)), (Requester(), 3, (2, 2)),
                                                        (Holder(), 0, (1, 0))])
def test_a_rollout_counts_the_subgoals_reached_on_their_first_frame(bridge, evaluator, delay, expected):
    row = rollout(Setup(bridge, 'keyframes', Recorder(), evaluator, None, 8, SafetyConfig(), True,
                        subgoal_delay=delay), drawer_demo(10), list(range(10)))
    assert (row['subgoals'], row['reached_at_once']) == expected
    # where the hand stood when the first subgoal was left: only once one was left
    assert ('first_left_xy_m' in row) == (expected[0] > 1)


def test_a_rollout_measures_the_hand_against_the_first_keyframe_when_its_first_subgoal_is_left(bridge):
    """The TCP at the first request, against the demo's TCP at its first keyframe (here the start
    TCP itself, so the error is the Recorder's one step of 1 cm along y)."""
    assert start(bridge, 'open_drawer', 3, ticks=16)
    pos, quat = bridge.tcp_pose()
    demo = drawer_demo(10)
    demo.ee_pose[:] = np.concatenate([pos, quat])
    row = rollout(Setup(bridge, 'keyframes', Recorder(), Requester(), None, 3, SafetyConfig(), True), demo, [4, 9])
    assert 0.002 < row['first_left_xy_m'] < 0.012 and row['first_left_yaw_rad'] < 0.02


def test_hand_error_is_planar_distance_and_yaw_modulo_a_half_turn():
    from taksie_bringup.sim_report import hand_error
    from taksie_demos.skills.desk import tcp_quat
    err = hand_error((np.array([0.53, 0.04, 0.2]), tcp_quat(np.pi + 0.1)), np.array([0.5, 0, 0.1, *tcp_quat(0.0)]))
    assert err['first_left_xy_m'] == pytest.approx(0.05) and err['first_left_yaw_rad'] == pytest.approx(0.1, abs=1e-3)
    assert hand_error((np.zeros(3), tcp_quat(-0.7)), np.array([0, 0, 0, *tcp_quat(0.2)]))['first_left_yaw_rad'] \
        == pytest.approx(0.9, abs=1e-3)


def test_the_evaluator_defaults_are_those_of_evaluates_methods():
    assert METHODS['taksie'].evaluator is GENERATED and METHODS['gt_subgoals'].evaluator is PROGRESS
    assert evaluator_settings('generated') == (GENERATED['lambda'], GENERATED['delta'])
    assert evaluator_settings('keyframes') == (PROGRESS['lambda'], 0.96)
    assert evaluator_settings('generated', lam=45, delta=0.9) == (45, 0.9)


def test_counts_carry_wilson_intervals():
    rows = [{'success': s} for s in [True] * 8 + [False] * 2]
    c = counts(rows)
    assert (c['successes'], c['rollouts'], c['rate']) == (8, 10, 0.8)
    assert c['ci95'] == [pytest.approx(0.49, abs=1e-3), pytest.approx(0.943, abs=1e-3)]
    assert np.isclose(counts([])['rate'], 0.0)


def test_the_generated_goals_planner_samples_with_the_options_settings(tmp_path):
    from taksie_bringup.sim_check import make_planner
    from taksie_generator.model import GeneratorConfig, build_generator, save_generator
    save_generator(tmp_path, build_generator(GeneratorConfig(
        image_size=16, block_out_channels=(16, 32), attention_levels=(False, True), heads=2, norm_num_groups=8,
        text_dim=384, cross_attention_dim=16, feature_dim=6, progress_dim=8, gru_layers=1, num_train_timesteps=100)))
    args = SimpleNamespace(generator=tmp_path, generator_steps=3, text_scale=1.2, image_scale=1.1, generator_seed=1000,
                           generator_candidates=4, history_merge=0.98, generator_eta=0.5)
    s = make_planner(args, SimpleNamespace(dim=6)).sampling
    assert ((s.steps, s.text_scale, s.image_scale, s.seed, s.candidates, s.history_merge, s.eta)
            == (3, 1.2, 1.1, 1000, 4, 0.98, 0.5))


def test_keyframes_first_hands_over_the_demos_keyframes_then_taksies_subgoals():
    from taksie_bringup.sim_check import demo_goals

    class Planner:  # stands in for the generator: records the frames it is asked from
        def begin(self, instruction):
            self.asked = []

        def next(self, frame):
            self.asked.append(frame)
            return SimpleNamespace(image=-frame)

    keyframes = np.arange(3)[:, None] + np.zeros((3, 4))
    for first, expected in ((0, [-10, -11, -12, -13]), (2, [0, 1, -12, -13]), (5, [0, 1, 2, -13])):
        s = SimpleNamespace(goals='generated', planner=Planner(), keyframes_first=first)
        goal_for = demo_goals(s, SimpleNamespace(instruction='open the drawer'), keyframes)
        got = [goal_for(i, np.full(4, 10.0 + i))[0] for i in range(4)]
        assert got == expected and len(s.planner.asked) == sum(e < 0 for e in expected)


def test_keyframes_first_needs_generated_goals(capsys):
    from taksie_bringup.sim_check import main
    for argv in (['--goals', 'keyframes', '--keyframes-first', '1'], ['--goals', 'generated', '--keyframes-first', '-1']):
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        assert exit_.value.code == 2 and '--keyframes-first needs --goals generated' in capsys.readouterr().err


def test_the_summary_gives_the_hands_median_errors_per_category_where_rows_measured_them():
    from taksie_bringup.sim_report import summary
    rows = [{'task': 'rotate_red_block_left', 'seed': i, 'success': i == 0, 'first_left_xy_m': 0.01 * (i + 1),
             'first_left_yaw_rad': 0.1 * (i + 1)} for i in range(3)] + [{'task': 'open_drawer', 'seed': 9, 'success': True}]
    data, text = summary(rows, 'sim_check')
    assert data['first_left'] == {'rollouts': 3, 'median_xy_m': 0.02, 'median_yaw_rad': 0.2}
    assert '(median of 3): 2.0 cm in the plane, 0.20 rad in yaw' in text
    assert data['categories']['rotate']['first_left']['rollouts'] == 3
    assert 'first_left' not in data['categories'][tasks.get('open_drawer').category]
