from types import SimpleNamespace

import numpy as np
import pytest
import torch

from taksie_common import geometry
from taksie_policy.core import EXECUTIONS, ChunkBuffer, ChunkExecutor, PolicyRunner, PolicyStep
from taksie_policy.model import (PolicyConfig, action_loss, build_policy, images_to_input, load_policy,
                                 save_policy, training_scheduler)

from taksie_policy.data import MOTION_STATE_DIM, STATE_DIM, WindowConfig, robot_state
from taksie_policy.train import prepare_episode

from conftest import TINY

rng = np.random.default_rng(0)
FRAMES = rng.integers(0, 256, (3, 16, 16, 3), dtype=np.uint8)


def test_shapes_of_both_goal_kinds(tiny_config):
    model = build_policy(tiny_config)
    x = images_to_input(FRAMES)
    obs = model.encode(x, x)
    assert obs.shape == (3, 16)
    assert model.act(obs).shape == (3, 4, 7)
    lang = build_policy(PolicyConfig(**TINY, goal='language'))
    assert lang.config.in_channels == 5 and model.config.in_channels == 8
    assert lang.encode(x, text=torch.zeros(3, 384)).shape == (3, 16)
    with pytest.raises(ValueError, match='goal image'):
        model.encode(x)
    with pytest.raises(ValueError, match='text'):
        lang.encode(x)
    with pytest.raises(ValueError, match='frame has shape'):
        model.encode(x[:, :, :8], x[:, :, :8])


def test_loss_trains_and_statistics_normalise(tiny_config):
    model = build_policy(tiny_config)
    actions = rng.normal([0.01, 0, 0, 0, 0, 0.02, 0], [0.002, 0.002, 0.002, 0.01, 0.01, 0.01, 0], (500, 7))
    actions[:, 6] = np.sign(rng.normal(size=500))
    model.set_statistics(actions)
    assert model.action_mean[0] == pytest.approx(0.01, abs=5e-4) and model.action_std[6] == 1.0
    chunk = torch.as_tensor(actions[:12].reshape(3, 4, 7), dtype=torch.float32)
    assert torch.allclose(model.denormalise(model.normalise(chunk)), chunk, atol=1e-6)
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    sched = training_scheduler(model.config)
    obs_in = images_to_input(FRAMES)
    losses = []
    for i in range(60):
        loss = action_loss(model, sched, model.encode(obs_in, obs_in), chunk,
                              generator=torch.Generator().manual_seed(i % 4))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])


def test_regression_objective_fits_its_chunk_deterministically_and_round_trips(tmp_path):
    model = build_policy(PolicyConfig(**TINY, objective='regression'))
    actions = rng.normal([0.01, 0, 0, 0, 0, 0.02, 0], [0.002, 0.002, 0.002, 0.01, 0.01, 0.01, 0], (500, 7))
    actions[:, 6] = np.sign(rng.normal(size=500))
    model.set_statistics(actions)
    chunk = torch.as_tensor(actions[:12].reshape(3, 4, 7), dtype=torch.float32)
    obs_in = images_to_input(FRAMES)
    opt = torch.optim.Adam(model.parameters(), 3e-3)
    for _ in range(300):
        loss = action_loss(model, training_scheduler(model.config), model.encode(obs_in, obs_in), chunk)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    obs = model.encode(obs_in, obs_in)
    out = model.act(obs, generator=torch.Generator().manual_seed(1))
    assert torch.equal(out, model.act(obs, generator=torch.Generator().manual_seed(2)))  # no noise in it
    assert (out - chunk).abs().div(model.action_std).max() < 0.3  # in training-set standard deviations
    save_policy(tmp_path / 'r', model)
    back = load_policy(tmp_path / 'r')
    assert back.config.objective == 'regression'
    assert torch.equal(back.act(back.encode(obs_in, obs_in)), out)
    with pytest.raises(ValueError, match='objective'):
        PolicyConfig(**TINY, objective='flow')


def test_save_load_is_exact_including_statistics(tiny_config, tmp_path):
    model = build_policy(tiny_config)
    model.set_statistics(rng.normal(size=(50, 7)))
    save_policy(tmp_path / 'p', model)
    back = load_policy(tmp_path / 'p')
    assert back.config == model.config
    for (k, a), (_, b) in zip(model.state_dict().items(), back.state_dict().items()):
        assert torch.equal(a, b), k
    x = images_to_input(FRAMES[:1])
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    assert torch.equal(model.eval().act(model.encode(x, x), generator=g1), back.act(back.encode(x, x), generator=g2))


def test_robot_state_input_is_normalised_used_and_saved(tmp_path):
    model = build_policy(PolicyConfig(**TINY, state_dim=STATE_DIM))
    states = robot_state(rng.normal(0.5, 0.2, (40, 7)), rng.uniform(0, 0.08, 40))
    assert states.shape == (40, 8)
    with pytest.raises(ValueError, match='states must be'):
        model.set_statistics(rng.normal(size=(40, 7)))
    model.set_statistics(rng.normal(size=(40, 7)), states)
    assert model.state_mean[0] == pytest.approx(states[:, 0].mean(), abs=1e-6)
    x = images_to_input(FRAMES[:2])
    with pytest.raises(ValueError, match='state must be'):
        model.encode(x, x)
    s = torch.as_tensor(states[:2])
    assert not torch.equal(model.encode(x, x, state=s), model.encode(x, x, state=s.flip(0)))
    save_policy(tmp_path / 'p', model)
    back = load_policy(tmp_path / 'p')
    assert back.config.state_dim == STATE_DIM and torch.equal(back.state_std, model.state_std)
    assert torch.equal(back.encode(x, x, state=s), model.encode(x, x, state=s))
    for bad in ((np.zeros(6), 0.0), (np.zeros(7), np.zeros(2)), (np.full(7, np.nan), 0.0)):
        with pytest.raises(ValueError, match='robot state'):
            robot_state(*bad)
    with pytest.raises(ValueError, match='state_dim'):
        PolicyConfig(state_dim=-1)


def test_chunk_averaging_means_every_prediction_for_a_step():
    buf = ChunkBuffer(4)
    assert buf.action(0) is None
    for step in range(6):
        chunk = np.zeros((4, 7))
        chunk[:, 0] = step  # prediction made at `step` says x = step for all its 4 steps
        chunk[:, 6] = 1 if step % 2 else -1
        buf.add(step, chunk)
    # step 5 is covered by the chunks made at 2, 3, 4, 5
    assert buf.action(5)[0] == pytest.approx(3.5)
    assert buf.action(5)[6] == 1.0  # votes +1, -1, +1, -1: the mean 0 does not switch the gripper
    assert buf.action(7)[0] == pytest.approx(4.5)  # chunks made at 4 and 5 reach step 7
    assert buf.action(8)[0] == pytest.approx(5.0)  # only the newest reaches step 8
    assert buf.action(9) is None
    with pytest.raises(ValueError, match=r'\(4, 7\)'):
        buf.add(6, np.zeros((3, 7)))


def test_the_gripper_switches_only_past_the_hysteresis():
    buf = ChunkBuffer(1)
    seen = []
    for g in (0.3, -0.3, -0.4, -0.6, -0.2, 0.4, 0.7, 0.1):
        chunk = np.zeros((1, 7))
        chunk[0, 6] = g
        buf.add(len(seen), chunk)
        seen.append(buf.action(len(seen))[6])
    assert seen == [1, 1, 1, -1, -1, -1, 1, 1]


def test_runner_averages_over_its_own_steps(tiny_config):
    runner = PolicyRunner(build_policy(tiny_config), execution='average')
    first = runner.act(FRAMES[0], FRAMES[1])
    assert first.shape == (7,) and runner.step == 1 and len(runner.buffer._chunks) == 1
    runner.act(np.zeros((40, 30, 3), np.uint8), FRAMES[1])  # any frame size is resized
    assert len(runner.buffer._chunks) == 2
    runner.reset()
    assert runner.buffer.action(runner.step) is None


def test_a_reset_starts_the_gripper_from_the_state_it_is_given():
    buf = ChunkBuffer(1)
    buf.add(0, np.array([[0, 0, 0, 0, 0, 0, -1.0]]))
    assert buf.action(0)[6] == -1.0  # closed, left over from the last rollout
    buf.clear(gripper=1.0)
    buf.add(1, np.array([[0, 0, 0, 0, 0, 0, -0.3]]))
    assert buf.action(1)[6] == 1.0  # open again: -0.3 is inside the hysteresis
    buf.clear(gripper=-1.0)
    buf.add(2, np.array([[0, 0, 0, 0, 0, 0, 0.3]]))
    assert buf.action(2)[6] == -1.0  # a block in the hand: closed from the start


@pytest.mark.parametrize('execution', EXECUTIONS)
def test_every_execution_runs_and_open_loop_predicts_once_per_chunk(tiny_config, execution):
    runner = PolicyRunner(build_policy(tiny_config), execution=execution, samples=3)
    calls = []
    predict = runner.predict
    runner.predict = lambda *a: calls.append(1) or predict(*a)
    for _ in range(2 * tiny_config.chunk):
        assert runner.act(FRAMES[0], FRAMES[1]).shape == (7,)
    assert len(calls) == (2 if execution == 'open_loop' else 2 * tiny_config.chunk)
    with pytest.raises(ValueError, match='execution'):
        PolicyRunner(build_policy(tiny_config), execution='sometimes')


def test_the_gripper_follows_the_mean_of_its_samples_and_the_motion_one_sample(tiny_config):
    runner = PolicyRunner(build_policy(tiny_config), gripper_samples=4)
    drawn = torch.zeros(4, tiny_config.chunk, 7)
    drawn[:, :, 0] = torch.arange(4.0)[:, None]  # the motion of sample i is i
    drawn[:, :, 6] = torch.tensor([-1.0, 1.0, 1.0, 1.0])[:, None]  # one sample of four says close
    runner.model.act = lambda obs, **kw: drawn[:obs.shape[0]]
    chunk = runner.predict(FRAMES[0], FRAMES[1])
    assert np.allclose(chunk[:, 0], 0.0) and np.allclose(chunk[:, 6], 0.5)
    assert runner.act(FRAMES[0], FRAMES[1])[6] == 1.0  # the hand stays open: most samples say so
    with pytest.raises(ValueError, match='gripper_samples'):
        PolicyRunner(build_policy(tiny_config), gripper_samples=0)


def test_fixed_noise_gives_one_chunk_per_observation_until_a_reset(tiny_config):
    runner = PolicyRunner(small_steps(tiny_config), noise='fixed', gripper_samples=1)
    first, again = runner.predict(FRAMES[0], FRAMES[1]), runner.predict(FRAMES[0], FRAMES[1])
    assert np.array_equal(first, again)
    runner.reset()
    assert not np.array_equal(first, runner.predict(FRAMES[0], FRAMES[1]))
    fresh = PolicyRunner(small_steps(tiny_config), gripper_samples=1)
    assert not np.array_equal(fresh.predict(FRAMES[0], FRAMES[1]), fresh.predict(FRAMES[0], FRAMES[1]))
    with pytest.raises(ValueError, match='noise'):
        PolicyRunner(build_policy(tiny_config), noise='sometimes')


def small_steps(config):
    """A model whose sampled actions are millimetres, as trained ones are."""
    model = build_policy(config)
    model.set_statistics(np.random.default_rng(1).normal(0, 0.001, (100, 7)))
    return model


def test_policy_step_chains_targets_and_a_hold_starts_over(tiny_config):
    step = PolicyStep(PolicyRunner(small_steps(tiny_config)))
    pos, quat = np.array([0.4, 0.0, 0.2]), np.array([1.0, 0.0, 0.0, 0.0])
    first = step.step(FRAMES[0], pos, quat, goal=FRAMES[1])
    assert step.reference is not None and np.allclose(step.reference[0], first.position)
    assert len(step.runner.buffer._chunks) == 1
    step.hold(width=0.045)  # a block in the hand reads closed
    assert step.reference is None and len(step.runner.buffer._chunks) == 0
    assert step.runner.buffer._gripper == -1.0
    twist = PolicyStep(PolicyRunner(small_steps(tiny_config)), chain=False)
    twist.step(FRAMES[0], pos, quat, goal=FRAMES[1])
    assert twist.reference is None  # twists move the measured pose, Servo integrates


def motion_step() -> tuple[PolicyStep, list]:
    """A PolicyStep over a tiny motion-state model, and the list of the raw states it encodes."""
    model = build_policy(PolicyConfig(**TINY, state_dim=MOTION_STATE_DIM))
    model.set_statistics(np.random.default_rng(1).normal(0, 0.001, (100, 7)), np.ones((100, MOTION_STATE_DIM)))
    seen = []
    encode = model.encode
    model.encode = lambda *a: (seen.append(a[3][0].numpy().copy()), encode(*a))[1]
    step = PolicyStep(PolicyRunner(model, execution='latest'))
    return step, seen


def test_the_motion_state_is_the_last_measured_step_and_zero_after_a_hold():
    step, seen = motion_step()
    quat = np.array([0.0, 0.0, 0.0, 1.0])
    turned = geometry.mul(geometry.from_rotvec(np.array([0.0, 0.0, 0.05])), quat)
    q = np.zeros(7)
    step.step(FRAMES[0], np.array([0.4, 0.0, 0.2]), quat, goal=FRAMES[1], arm_q=q, width=0.08)
    step.step(FRAMES[0], np.array([0.41, 0.0, 0.19]), turned, goal=FRAMES[1], arm_q=q, width=0.08)
    step.hold(0.08)
    step.step(FRAMES[0], np.array([0.5, 0.0, 0.2]), quat, goal=FRAMES[1], arm_q=q, width=0.08)
    np.testing.assert_allclose(seen[0][STATE_DIM:], 0.0)
    np.testing.assert_allclose(seen[1][STATE_DIM:], [0.01, 0.0, -0.01, 0.0, 0.0, 0.05], atol=1e-6)
    np.testing.assert_allclose(seen[2][STATE_DIM:], 0.0)  # a hold starts from rest
    with pytest.raises(ValueError, match='state_dim'):
        PolicyConfig(state_dim=9)


def test_the_motion_state_is_scaled_to_one_control_step_by_the_poses_stamps():
    step, seen = motion_step()
    quat, q, period = np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(7), 1.0 / step.runner.model.config.control_rate
    for pos, stamp in (([0.40, 0.0, 0.2], 1.0), ([0.42, 0.0, 0.2], 1.0 + 2 * period),  # a late wake-up
                       ([0.42, 0.0, 0.2], 1.0 + 2 * period),  # no new pose since: the same motion
                       ([0.43, 0.0, 0.2], 1.0 + 2.5 * period)):  # a pose newer than the tick
        step.step(FRAMES[0], np.array(pos), quat, goal=FRAMES[1], arm_q=q, width=0.08, stamp=stamp)
    np.testing.assert_allclose(seen[1][STATE_DIM:STATE_DIM + 3], [0.01, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(seen[2][STATE_DIM:STATE_DIM + 3], [0.01, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(seen[3][STATE_DIM:STATE_DIM + 3], [0.02, 0.0, 0.0], atol=1e-9)


def test_training_episodes_hold_the_final_state_at_rest():
    t = 6
    pose = np.tile([0.4, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0], (t, 1))
    pose[:, 0] += 0.01 * np.arange(t)
    ep = SimpleNamespace(frames=np.zeros((t, 16, 16, 3), np.uint8), actions=np.zeros((t - 1, 7), np.float32),
                         joints=np.zeros((t, 7), np.float32), gripper=np.full(t, 0.08, np.float32), ee_pose=pose,
                         instruction='go', wrist=None)
    states = prepare_episode(ep, 16, WindowConfig(k_delta=3), motion=True)['states']
    assert states.shape == (t + 3, MOTION_STATE_DIM)
    np.testing.assert_allclose(states[1:t, STATE_DIM], 0.01, atol=1e-6)  # x moves 1 cm a step
    np.testing.assert_allclose(states[t:, STATE_DIM:], 0.0)  # the held final frames are at rest
    assert prepare_episode(ep, 16, WindowConfig(k_delta=3))['states'].shape == (t + 3, STATE_DIM)


def test_training_and_run_time_resize_a_camera_frame_alike():
    """What the model reads at run time is what it was trained on: the same 96 px frames (static
    and hand camera) become the same model inputs in training and in the runner."""
    t = 3
    frames = rng.integers(0, 256, (t, 96, 96, 3), dtype=np.uint8)
    wrist = rng.integers(0, 256, (t, 96, 96, 3), dtype=np.uint8)
    ep = SimpleNamespace(frames=frames, actions=np.zeros((t - 1, 7), np.float32), joints=np.zeros((t, 7), np.float32),
                         gripper=np.full(t, 0.08, np.float32), ee_pose=np.tile([0.4, 0, 0.2, 0, 0, 0, 1.0], (t, 1)),
                         instruction='go', wrist=wrist)
    kept = prepare_episode(ep, 64, WindowConfig(k_delta=1), wrist_size=48)
    runner = PolicyRunner(build_policy(PolicyConfig(**{**TINY, 'image_size': 64, 'wrist_size': 48})))
    for i in range(t):
        assert torch.equal(runner.prepare(frames[i]), images_to_input(kept['frames'][i][None]))
        assert torch.equal(runner.prepare(wrist[i], 48), images_to_input(kept['wrist'][i][None]))


def test_the_wrist_input_is_its_own_encoder_and_round_trips(tiny_config, tmp_path):
    config = PolicyConfig(**{**TINY, 'wrist_size': 8, 'state_dim': 0})
    model = build_policy(config)
    x, w = torch.rand(2, 3, 16, 16), torch.rand(2, 3, 8, 8)
    with pytest.raises(ValueError, match='wrist image'):
        model.encode(x, x)
    assert not torch.equal(model.encode(x, x, wrist=w), model.encode(x, x, wrist=torch.zeros_like(w)))
    save_policy(tmp_path, model)
    back = load_policy(tmp_path)
    assert back.config.wrist_size == 8 and torch.equal(back.encode(x, x, wrist=w), model.encode(x, x, wrist=w))
    runner = PolicyRunner(back)
    assert runner.act(FRAMES[0], FRAMES[1], wrist=np.zeros((96, 96, 3), np.uint8)).shape == (7,)


def test_open_loop_executes_the_first_horizon_actions_of_each_chunk():
    executor = ChunkExecutor(4, 'open_loop', horizon=2)
    made = []

    def predict():
        made.append(len(made))
        chunk = np.zeros((4, 7))
        chunk[:, 0] = 10 * made[-1] + np.arange(4)  # chunk k says x = 10 k + i for its step i
        chunk[:, 6] = 1.0
        return chunk
    xs = [executor.next(predict)[0] for _ in range(5)]
    assert xs == [0, 1, 10, 11, 20] and len(made) == 3
    executor.reset()
    assert executor.next(predict)[0] == 30  # a reset drops the rest of the plan
    with pytest.raises(ValueError, match='horizon'):
        ChunkExecutor(4, 'open_loop', horizon=5)
