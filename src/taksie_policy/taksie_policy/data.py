"""Goal-conditioned behaviour-cloning samples from episodes, ROS-free.

Each episode is extended by `k_delta` copies of its final frame whose actions hold still with the
final gripper command (docs/algorithm.md: "the final state repeated k_delta times"), so the policy learns
to stop at its goal. A sample is a start frame `i`, a window `k` in [k_min, k_max], the goal frame
`min(i + k, T' - 1)` of the extended episode (length T') or, for a share `final_share` of the
samples, its final frame, and the action chunk `a[i : i + chunk]`, padded past the end with the
holding action. A share `first_share` of the samples starts at the demo's first frame: every
rollout starts there, from rest, and its first chunk runs open-loop, while uniform starts give a
demo's first frame one draw in its length.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F

from taksie_common import geometry
from taksie_learning import episodes


@dataclass(frozen=True)
class WindowConfig:
    k_min: int = 8  # CALVIN 8..20 (docs/algorithm.md)
    # 64 for the released rule's keyframes, a median 56 steps apart (p75 94): trained on 8..20, the
    # policy stalled short of farther goals. The waypoint keyframes are 25 apart (p90 39), and the
    # recipe's last fine-tune uses 40 with no final share (docs/policy_rounds.md, twenty-first
    # round); the defaults stay, so that earlier recipes draw the windows they drew.
    k_max: int = 64
    k_delta: int = 4
    chunk: int = 4
    # Share of windows whose goal is the demo's final frame, however far: the final-goal case
    # (gt_final, and a subgoal far ahead) is then in the training distribution.
    final_share: float = 0.25
    # Share of windows that start at the demo's first frame, where every rollout starts (from rest,
    # its first chunk open-loop); uniform starts draw it once in a demo's length. 0.1 in the recipe:
    # keyframe goals 102 of 135 against 94 for the same fine-tune without (docs/policy_rounds.md,
    # twentieth round). 0 by default, so that earlier recipes draw the windows they drew.
    first_share: float = 0.0
    # Share of windows whose goal image is Gaussian-blurred (sigma uniform in GOAL_BLUR_SIGMA px at
    # the policy's size), for soft generated subgoals. Measured and not in the recipe: fine-tuned
    # with 0.5, generated subgoals 82 of 135 against 81, keyframes 98 against 102 (README, the
    # generator's "Does the policy follow them?"). 0 by default: earlier recipes draw what they drew.
    goal_blur: float = 0.0
    # Share of windows whose goal is the generator's subgoal for the stretch of the demo the window
    # starts in (taksie_generator cache_goals), not a frame of the demo: the policy then learns the
    # generator's errors as well as its subgoals. 0 by default: earlier recipes draw what they drew.
    generated_share: float = 0.0

    def __post_init__(self) -> None:
        for name in ('final_share', 'first_share', 'goal_blur', 'generated_share'):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f'{name}: must lie in [0, 1], got {getattr(self, name)}')
        if not 1 <= self.k_min <= self.k_max:
            raise ValueError(f'k_min, k_max: need 1 <= k_min <= k_max, got {self.k_min}, {self.k_max}')
        if self.k_delta < 0:
            raise ValueError(f'k_delta: must be >= 0, got {self.k_delta}')
        if self.chunk < 1:
            raise ValueError(f'chunk: must be >= 1, got {self.chunk}')


GOAL_BLUR_SIGMA = (0.5, 1.5)

STATE_DIM = 8  # robot state: the 7 arm joint positions (rad) and the gripper width (m)
# ... and the TCP's measured motion over the last control step (position change m, rotation vector
# rad, base frame: the action's units). A single frame does not show how fast the arm moves, and
# the operator's command depends on it (it speeds up and slows down smoothly): on privileged state,
# held-out R^2 of the actions 0.36 without it, 0.61 with it (README, "why it failed").
MOTION_STATE_DIM = STATE_DIM + 6
STATE_DIMS = (0, STATE_DIM, MOTION_STATE_DIM)


def robot_state(arm_q, width, motion=None) -> np.ndarray:
    """The policy's state input ``(..., 8)`` from arm joint positions ``(..., 7)`` (FR3 order)
    and gripper widths ``(...)``, or ``(..., 14)`` with ``motion (..., 6)``, the TCP's motion over
    the last control step (:func:`tcp_motion`); raises ValueError on wrong shapes or non-finite
    values."""
    q = np.asarray(arm_q, np.float32)
    w = np.asarray(width, np.float32)
    if q.shape[-1:] != (7,) or w.shape != q.shape[:-1]:
        raise ValueError(f'robot state needs 7 arm joints and one width, got {q.shape} and {w.shape}')
    parts = [q, w[..., None]]
    if motion is not None:
        m = np.asarray(motion, np.float32)
        if m.shape != q.shape[:-1] + (6,):
            raise ValueError(f'robot state needs a 6-number TCP motion per joint vector, got {m.shape}')
        parts.append(m)
    state = np.concatenate(parts, axis=-1)
    if not np.all(np.isfinite(state)):
        raise ValueError(f'robot state is not finite: {state}')
    return state


def tcp_motion(previous, pos, quat) -> np.ndarray:
    """(6,) position change and rotation vector from the ``previous`` TCP pose ``(pos, quat)`` to
    ``(pos, quat)``; zeros without a previous pose (the arm starts from rest)."""
    if previous is None:
        return np.zeros(6)
    return np.concatenate([np.asarray(pos, np.float64) - previous[0], geometry.rotation_between(previous[1], quat)])


def tcp_motions(ee_pose: np.ndarray) -> np.ndarray:
    """(T, 6) :func:`tcp_motion` at every frame of an episode's poses ``(T, 7)`` (zeros at the first)."""
    return np.concatenate([np.zeros((1, 6)), episodes.pose_changes(ee_pose)])


def extend(frames: np.ndarray, actions: np.ndarray, k_delta: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames ``(T, ...)`` and actions ``(T-1, 7)`` -> ``(T + k_delta, ...)`` frames and
    ``(T + k_delta, 7)`` actions: the last frame repeated, and one holding action (zero motion,
    the final gripper command) for every frame from the last on."""
    if len(actions) != len(frames) - 1:
        raise ValueError(f'{len(frames)} frames need {len(frames) - 1} actions, got {len(actions)}')
    grip = actions[-1, 6] if len(actions) else 1.0
    hold = np.zeros((k_delta + 1, 7), np.float32)
    hold[:, 6] = grip
    frames = np.concatenate([frames, np.repeat(frames[-1:], k_delta, axis=0)])
    return frames, np.concatenate([actions.astype(np.float32), hold])


def sample_windows(lengths: list[int], n: int, cfg: WindowConfig, rng: np.random.Generator) -> np.ndarray:
    """``(n, 3)`` int rows (episode, start, goal) over extended episodes of ``lengths`` (T')."""
    lengths = np.asarray(lengths)
    ep = rng.integers(len(lengths), size=n)
    start = (rng.random(n) * lengths[ep]).astype(np.int64)
    k = rng.integers(cfg.k_min, cfg.k_max + 1, size=n)
    goal = np.minimum(start + k, lengths[ep] - 1)
    final = rng.random(n) < cfg.final_share
    if cfg.first_share:  # drawn last, so that a share of 0 leaves earlier runs' windows as they were
        first = rng.random(n) < cfg.first_share
        start[first] = 0
        goal[first] = np.minimum(k[first], lengths[ep][first] - 1)
    goal[final] = lengths[ep][final] - 1
    return np.stack([ep, start, goal], axis=1)


def swap_generated(rows: np.ndarray, segments: list, share: float, rng: np.random.Generator) -> tuple:
    """``(rows, generated)``: for a share ``share`` of the ``(episode, start, goal)`` rows, a window
    on a demo with generated subgoals instead, its start uniform over the frames those subgoals
    cover and its goal the index of the subgoal generated for that stretch; ``generated`` (n,) bool
    marks them. ``segments[e]`` is episode e's ``(J, 2)`` [start, end) frames per subgoal, or None."""
    rows, n = rows.copy(), len(rows)
    have = np.array([e for e, s in enumerate(segments) if s is not None and len(s)])
    if not len(have):
        raise ValueError('generated goals: no episode has any')
    generated = rng.random(n) < share
    for i in np.flatnonzero(generated):
        e = int(have[rng.integers(len(have))])
        seg = segments[e]
        start = int(rng.integers(seg[0, 0], seg[-1, 1]))
        j = min(int(np.searchsorted(seg[:, 1], start, side='right')), len(seg) - 1)
        rows[i] = (e, max(start, int(seg[j, 0])), j)
    return rows, generated


def chunks(actions: np.ndarray, start: int, size: int) -> np.ndarray:
    """``actions[start : start + size]`` of an extended episode, padded with its last (holding) row."""
    idx = np.minimum(np.arange(start, start + size), len(actions) - 1)
    return actions[idx]


def gaussian_blur(x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Each image of ``x`` ``(B, C, S, S)`` blurred by a Gaussian of its own ``sigma`` (B,) px;
    a sigma of 0 leaves the image as it is. Borders are replicated."""
    b, c, h, w = x.shape
    radius = max(1, math.ceil(3 * float(sigma.max())))
    t = torch.arange(-radius, radius + 1, dtype=x.dtype)
    kernel = torch.exp(-0.5 * (t[None] / sigma.to(x.dtype).clamp(min=1e-3)[:, None]) ** 2)
    kernel = (kernel / kernel.sum(dim=1, keepdim=True)).repeat_interleave(c, dim=0)  # (B * C, K)
    y = F.pad(x.reshape(1, b * c, h, w), (radius,) * 4, mode='replicate')
    y = F.conv2d(y, kernel[:, None, :, None], groups=b * c)
    y = F.conv2d(y, kernel[:, None, None, :], groups=b * c)
    return y.reshape(b, c, h, w)


def augment(frames: torch.Tensor, goals: torch.Tensor | None, generator: torch.Generator,
            *, scale: tuple[float, float] = (0.8, 1.0), jitter: float = 0.2, goal_blur: float = 0.0) -> tuple:
    """The same random resized crop and colour jitter on each observation and its goal, and for a
    share ``goal_blur`` of the goals a Gaussian blur (sigma uniform in GOAL_BLUR_SIGMA).

    ``frames``/``goals`` float ``(B, 3, S, S)`` in [0, 1]; crops keep the aspect ratio.
    """
    b, _, s, _ = frames.shape
    area = torch.empty(b).uniform_(*scale, generator=generator)
    side = area.sqrt()
    cx = (torch.rand(b, generator=generator) * 2 - 1) * (1 - side)
    cy = (torch.rand(b, generator=generator) * 2 - 1) * (1 - side)
    theta = torch.zeros(b, 2, 3)
    theta[:, 0, 0], theta[:, 1, 1], theta[:, 0, 2], theta[:, 1, 2] = side, side, cx, cy
    grid = F.affine_grid(theta, [b, 3, s, s], align_corners=False)
    bright = 1 + (torch.rand(b, 1, 1, 1, generator=generator) * 2 - 1) * jitter
    contrast = 1 + (torch.rand(b, 1, 1, 1, generator=generator) * 2 - 1) * jitter

    def apply(x: torch.Tensor) -> torch.Tensor:
        x = F.grid_sample(x, grid, mode='bilinear', padding_mode='border', align_corners=False)
        mean = x.mean(dim=(1, 2, 3), keepdim=True)
        return ((x - mean) * contrast + mean * bright).clamp(0, 1).contiguous()

    if goals is None:
        return apply(frames), None
    goals = apply(goals)
    if goal_blur > 0:  # drawn last, so a share of 0 keeps the draws of the recipes before it
        sigma = torch.empty(b).uniform_(*GOAL_BLUR_SIGMA, generator=generator)
        sigma = torch.where(torch.rand(b, generator=generator) < goal_blur, sigma, torch.zeros(b))
        goals = gaussian_blur(goals, sigma).clamp(0, 1)
    return apply(frames), goals
