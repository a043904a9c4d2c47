import numpy as np
import pytest

from taksie_common import geometry
from taksie_policy.core import SafetyConfig, UnsafeAction, safe_target
from taksie_policy.data import WindowConfig, augment, chunks, extend, gaussian_blur, sample_windows, swap_generated

import torch

POS = np.array([0.5, 0.0, 0.1])
QUAT = np.array([1.0, 0.0, 0.0, 0.0])
CFG = SafetyConfig()


def act(dpos=(0, 0, 0), drot=(0, 0, 0), grip=1.0):
    return np.array([*dpos, *drot, grip], float)


def test_small_actions_pass_unchanged():
    target, quat, grip, clamped = safe_target(act((0.01, 0, 0), grip=-0.3), POS, QUAT, CFG)
    assert np.allclose(target, POS + [0.01, 0, 0]) and np.allclose(quat, QUAT) and grip == -1.0 and not clamped


def test_oversized_steps_are_capped_in_translation_and_rotation():
    target, quat, _, clamped = safe_target(act((0.05, 0.05, 0), (0, 0, 0.5)), POS, QUAT, CFG)
    assert clamped and np.linalg.norm(target - POS) == pytest.approx(CFG.max_step)
    angle = 2 * np.arccos(min(1.0, abs(np.dot(quat, QUAT))))
    assert angle == pytest.approx(CFG.max_rotation, abs=1e-6)


def test_actions_applied_to_the_previous_target_keep_a_bounded_lead():
    ref = (POS + [0.01, 0, 0], QUAT)  # the arm lags 1 cm behind the last target
    target, _, _, clamped = safe_target(act((0.01, 0, 0)), POS, QUAT, CFG, ref)
    assert np.allclose(target, POS + [0.02, 0, 0]) and not clamped  # the lag does not eat the step
    blocked = (POS + [0.025, 0, 0], QUAT)  # the arm stopped against an obstacle
    target, _, _, clamped = safe_target(act((0.01, 0, 0)), POS, QUAT, CFG, blocked)
    assert np.allclose(target, POS + [CFG.max_lead, 0, 0]) and clamped
    twisted = (POS, np.array([0.0, 0.0, np.sin(0.1), np.cos(0.1)]))  # 0.2 rad about z ahead
    _, quat, _, clamped = safe_target(act(drot=(0, 0, 0.05)), POS, QUAT, CFG, twisted)
    assert np.linalg.norm(geometry.rotation_between(QUAT, quat)) == pytest.approx(CFG.max_lead_rotation) and clamped


def test_the_workspace_box_holds():
    edge = np.array([CFG.workspace_max[0] - 0.005, 0.0, 0.1])
    target, _, _, clamped = safe_target(act((0.01, 0, 0)), edge, QUAT, CFG)
    assert clamped and target[0] == pytest.approx(CFG.workspace_max[0])


@pytest.mark.parametrize('chained', [False, True])
def test_an_arm_outside_the_box_walks_back_into_it(chained):
    """Clamping into the box never sends a target farther from the arm than one step (measured)
    or the lead cap (chained): an arm above the box is led down, not pulled at once."""
    above = np.array([0.5, 0.0, CFG.workspace_max[2] + 0.1])
    target, _, _, clamped = safe_target(act(), above, QUAT, CFG, (above, QUAT) if chained else None)
    most = CFG.max_lead if chained else CFG.max_step
    assert clamped and np.linalg.norm(target - above) == pytest.approx(most)
    assert target[2] == pytest.approx(above[2] - most) and np.allclose(target[:2], above[:2])


@pytest.mark.parametrize('bad', [act((np.nan, 0, 0)), act(drot=(np.inf, 0, 0)), act((0.5, 0, 0)),
                                 np.zeros(6)])
def test_non_finite_absurd_or_malformed_actions_never_reach_the_arm(bad):
    with pytest.raises(UnsafeAction):
        safe_target(bad, POS, QUAT, CFG)


@pytest.mark.parametrize('bad', [dict(max_step=0.0), dict(max_step=0.5), dict(max_rotation=4.0),
                                 dict(workspace_min=(1.0, 0.0, 0.0))])
def test_bad_safety_settings_are_refused(bad):
    with pytest.raises(ValueError, match='max_step|max_rotation|workspace'):
        SafetyConfig(**bad)


def test_episodes_are_extended_with_holding_actions():
    frames = np.arange(5)[:, None, None, None].repeat(2, 1).repeat(2, 2).repeat(3, 3).astype(np.uint8)
    actions = np.ones((4, 7), np.float32)
    actions[-1, 6] = -1
    f, a = extend(frames, actions, 3)
    assert len(f) == 8 and len(a) == 8 and (f[4:] == 4).all()
    assert (a[4:, :6] == 0).all() and (a[4:, 6] == -1).all()
    assert np.array_equal(chunks(a, 6, 4), a[[6, 7, 7, 7]])
    with pytest.raises(ValueError, match='actions'):
        extend(frames, actions[:2], 3)


def test_windows_respect_k_range_and_episode_ends():
    cfg = WindowConfig(k_min=8, k_max=20, final_share=0.0)
    rows = sample_windows([30, 100], 2000, cfg, np.random.default_rng(0))
    lengths = np.array([30, 100])[rows[:, 0]]
    k = rows[:, 2] - rows[:, 1]
    assert (rows[:, 2] < lengths).all() and (k <= 20).all()
    assert (k[rows[:, 2] < lengths - 1] >= 8).all()
    with pytest.raises(ValueError, match='k_min'):
        WindowConfig(k_min=9, k_max=8)
    with pytest.raises(ValueError, match='final_share'):
        WindowConfig(final_share=1.5)


def test_a_share_of_windows_aims_at_the_final_frame_however_far():
    cfg = WindowConfig(k_min=8, k_max=20, final_share=0.25)
    rows = sample_windows([200], 4000, cfg, np.random.default_rng(0))
    final = rows[:, 2] == 199
    assert 0.2 < final.mean() < 0.35
    assert (rows[final, 2] - rows[final, 1]).max() > 100  # far beyond k_max


def test_a_share_of_windows_starts_where_every_rollout_starts():
    plain = WindowConfig(k_min=8, k_max=20, final_share=0.25)
    cfg = WindowConfig(k_min=8, k_max=20, final_share=0.25, first_share=0.2)
    rows = sample_windows([200, 300], 4000, cfg, np.random.default_rng(0))
    first = rows[:, 1] == 0
    assert 0.17 < first.mean() < 0.25  # uniform starts alone: 1 in 200-300
    k = rows[first, 2] - rows[first, 1]
    assert ((8 <= k) & (k <= 20) | (rows[first, 2] == np.array([199, 299])[rows[first, 0]])).all()
    # drawn after everything else: the other windows are those a run without the share draws
    before = sample_windows([200, 300], 4000, plain, np.random.default_rng(0))
    assert np.array_equal(rows[~first], before[~first])
    with pytest.raises(ValueError, match='first_share'):
        WindowConfig(first_share=-0.1)


def test_generated_windows_start_inside_the_stretch_their_subgoal_was_made_for():
    segments = [np.array([[0, 10], [10, 40], [40, 55]]), None, np.array([[0, 30]])]
    rows = sample_windows([60, 80, 35], 4000, WindowConfig(), np.random.default_rng(0))
    swapped, generated = swap_generated(rows, segments, 0.3, np.random.default_rng(1))
    assert 0.25 < generated.mean() < 0.35
    assert np.array_equal(swapped[~generated], rows[~generated])
    assert not np.any(swapped[generated, 0] == 1)  # episode 1 has no generated subgoals
    for e, start, j in swapped[generated]:
        lo, hi = segments[e][j]
        assert lo <= start < hi
    # a start's chance follows the stretch's length: the 30-frame stretch is drawn most
    first = swapped[generated & (swapped[:, 0] == 0)]
    assert np.bincount(first[:, 2], minlength=3).argmax() == 1
    with pytest.raises(ValueError, match='no episode'):
        swap_generated(rows, [None, None, None], 0.3, np.random.default_rng(1))
    with pytest.raises(ValueError, match='generated_share'):
        WindowConfig(generated_share=1.5)


def test_observation_and_goal_get_the_same_augmentation():
    x = torch.rand(4, 3, 16, 16)
    a, b = augment(x, x.clone(), torch.Generator().manual_seed(0))
    assert torch.equal(a, b) and not torch.equal(a, x) and a.is_contiguous()


def test_a_share_of_goals_is_blurred_and_the_observations_are_not():
    x = torch.rand(64, 3, 16, 16)
    plain_obs, plain_goal = augment(x, x.clone(), torch.Generator().manual_seed(0))
    obs, goal = augment(x, x.clone(), torch.Generator().manual_seed(0), goal_blur=0.5)
    assert torch.equal(obs, plain_obs)  # the blur is drawn after the crop and jitter
    blurred = (goal - plain_goal).abs().flatten(1).amax(dim=1) > 1e-6
    assert 16 < int(blurred.sum()) < 48  # about half
    # a blurred goal is smoother: less energy between neighbouring pixels
    step = lambda g: (g[..., 1:] - g[..., :-1]).abs().mean()
    assert step(goal[blurred]) < 0.7 * step(plain_goal[blurred])
    with pytest.raises(ValueError, match='goal_blur'):
        WindowConfig(goal_blur=1.5)


def test_the_gaussian_blur_keeps_flat_images_and_spreads_a_point():
    flat = torch.full((2, 3, 9, 9), 0.4)
    assert torch.allclose(gaussian_blur(flat, torch.tensor([0.0, 1.0])), flat)
    point = torch.zeros(2, 1, 9, 9)
    point[:, :, 4, 4] = 1.0
    out = gaussian_blur(point, torch.tensor([0.0, 1.0]))
    assert torch.equal(out[0], point[0])  # sigma 0: unchanged
    assert abs(float(out[1].sum()) - 1.0) < 1e-5 and float(out[1, 0, 4, 4]) < 0.2
    assert torch.allclose(out[1, 0, 4, 3], out[1, 0, 3, 4]) and float(out[1, 0, 4, 3]) > 0.05
