"""Ground-truth subgoal selection from a demonstration's progress embeddings (numpy + LOWESS).

A demo has ``T`` frames, indices ``0 .. last = T - 1``; its embeddings are ``(T, D)``. Every
selector returns the sorted subgoal frame indices, the final frame ``last`` always included as the
last entry (``[0]`` for a one-frame demo).

- :func:`select_released`: the TaKSIE release's rule (the default). From an anchor (first frame,
  then each selected frame) take the L2 distance of every later frame to the anchor, smooth it
  with LOWESS, min-max normalise it, and select the frame *after* the first local maximum
  (``I[i-1] >= rise`` and ``I[i] <= fall`` with ``I[i] = d[i+1] - d[i]``, selected frame
  ``anchor + i + 1``) that lies at least ``min_interval`` frames from the anchor and from the end.
- :func:`select_paper`: the paper text's variant (an ablation): one pass over the distance of each
  frame to the final frame, smoothed and normalised the same way; the frames at its local maxima
  (``I[i-1] >= rise`` and ``I[i] <= fall``: frame ``i`` itself), greedily spaced ``min_interval``
  apart and ``min_interval`` before the end.
- :func:`select_fixed`: SuSIE's fixed interval ``k``.
- :func:`select_waypoints`: from the demo's motion, not its images, as keyframe-based manipulation
  policies (ARM, PerAct) pick them: the frames where the gripper command changes, where the closing
  or opening gripper has settled, and the corners of the TCP's path (Douglas-Peucker on position
  and orientation) -- the operator's waypoints.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from statsmodels.nonparametric.smoothers_lowess import lowess

from taksie_common import geometry

#: ``distances_fn(anchor)`` -> float (last - anchor + 1,): distance of frames anchor..last to anchor.
DistancesFn = Callable[[int], np.ndarray]


@dataclass(frozen=True)
class SelectionParams:
    """The rule's knobs; defaults are the release's (paper appendix pair: rise 0.02, fall -0.02)."""

    frac: float = 1 / 6
    rise: float = 0.001
    fall: float = -0.001
    min_interval: int = 7

    def __post_init__(self) -> None:
        if not 0.0 < self.frac <= 1.0:
            raise ValueError(f'frac: must be in (0, 1], got {self.frac}')
        if self.min_interval < 1:
            raise ValueError(f'min_interval: must be >= 1, got {self.min_interval}')
        for name in ('rise', 'fall'):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f'{name}: must be finite, got {getattr(self, name)}')


def smooth(d: np.ndarray, frac: float) -> np.ndarray:
    """LOWESS of d (n,) over its index (statsmodels defaults it=3, delta=0) -> (n,)."""
    d = np.asarray(d, np.float64)
    if len(d) < 3:
        return d.copy()
    return lowess(d, np.arange(len(d), dtype=np.float64), frac=frac, it=3, delta=0.0,
                  return_sorted=False)


def minmax(d: np.ndarray) -> np.ndarray:
    """(d - min) / (max - min); a constant curve maps to NaN, as the release's division by zero
    does, so that no comparison on it selects anything."""
    lo, hi = float(np.min(d)), float(np.max(d))
    if hi - lo <= 0.0:
        return np.full_like(d, np.nan, dtype=np.float64)
    return (d - lo) / (hi - lo)


def normalised_slopes(d: np.ndarray, frac: float) -> np.ndarray:
    """I (n - 1,): forward differences of the smoothed, min-max normalised curve d (n,)."""
    return np.diff(minmax(smooth(d, frac)))


def first_turn(slopes: np.ndarray, *, rise: float, fall: float, lo: int, hi: int) -> int | None:
    """First i in [max(lo, 1), hi] with slopes[i-1] >= rise and slopes[i] <= fall, else None."""
    for i in range(max(lo, 1), min(hi, len(slopes) - 1) + 1):
        if slopes[i - 1] >= rise and slopes[i] <= fall:
            return i
    return None


def _distances_fn(source: np.ndarray | DistancesFn, total: int | None) -> tuple[DistancesFn, int]:
    if callable(source):
        if total is None:
            raise ValueError('T: pass the demo length when giving a distances function')
        return source, int(total)
    emb = np.asarray(source, np.float64)
    if emb.ndim != 2:
        raise ValueError(f'embeddings must be (T, D), got shape {emb.shape}')
    if total is not None and total != len(emb):
        raise ValueError(f'T={total} disagrees with {len(emb)} embeddings')
    return (lambda anchor: np.linalg.norm(emb[anchor:] - emb[anchor], axis=1)), len(emb)


def select_released(source: np.ndarray | DistancesFn, *, T: int | None = None,
                    frac: float = 1 / 6, rise: float = 0.001, fall: float = -0.001,
                    min_interval: int = 7) -> list[int]:
    """The release's rule (see the module doc). ``source``: embeddings (T, D), or
    ``distances_fn(anchor) -> (T - anchor,)`` with ``T`` given.

    Terminates for every T >= 1: each selected frame is at least ``min_interval`` past its
    anchor and ``min_interval`` before the end, and demos too short for that window (fewer than
    ``2 * min_interval + 1`` frames after the anchor) go straight to the final frame.
    """
    params = SelectionParams(frac, rise, fall, min_interval)
    dist, total = _distances_fn(source, T)
    if total < 1:
        raise ValueError(f'T: a demo needs at least one frame, got {total}')
    last, anchor, keys = total - 1, 0, []
    while True:
        span = last - anchor
        # window on i: min_interval <= i + 1 <= span - min_interval
        lo, hi = params.min_interval - 1, span - params.min_interval - 1
        i = None
        if span > 0 and hi >= max(lo, 1):
            d = np.asarray(dist(anchor), np.float64)
            if d.shape != (span + 1,):
                raise ValueError(f'distances_fn({anchor}) gave shape {d.shape}, expected ({span + 1},)')
            i = first_turn(normalised_slopes(d, params.frac), rise=params.rise, fall=params.fall,
                           lo=lo, hi=hi)
        if i is None:
            keys.append(last)
            return keys
        anchor += i + 1
        keys.append(anchor)


def select_paper(embeddings: np.ndarray, *, frac: float = 1 / 6, rise: float = 0.001,
                 fall: float = -0.001, min_interval: int = 7) -> list[int]:
    """The paper text's variant (see the module doc). embeddings: (T, D)."""
    params = SelectionParams(frac, rise, fall, min_interval)
    emb = np.asarray(embeddings, np.float64)
    if emb.ndim != 2 or len(emb) < 1:
        raise ValueError(f'embeddings must be (T, D) with T >= 1, got shape {emb.shape}')
    last = len(emb) - 1
    keys: list[int] = []
    if last >= 2:
        slopes = normalised_slopes(np.linalg.norm(emb - emb[-1], axis=1), params.frac)
        prev = 0
        for i in range(1, last):
            if (i - prev >= params.min_interval and last - i >= params.min_interval
                    and slopes[i - 1] >= params.rise and slopes[i] <= params.fall):
                keys.append(i)
                prev = i
    return keys + [last]


def select_fixed(T: int, k: int = 20) -> list[int]:
    """SuSIE's fixed interval as subgoal frames: k, 2k, ... below the last frame, then the last.

    (For training pairs SuSIE's goal of frame i is :func:`fixed_goal` ``(i, T, k)``.)
    """
    if T < 1:
        raise ValueError(f'T: a demo needs at least one frame, got {T}')
    if k < 1:
        raise ValueError(f'k: must be >= 1, got {k}')
    return list(range(k, T - 1, k)) + [T - 1]


def path_corners(path: np.ndarray, tol: float) -> list[int]:
    """Indices of the corners of a polyline (N, D) that Douglas-Peucker keeps at tolerance
    ``tol`` (the distance of a dropped point to its chord), the end points included."""
    path = np.asarray(path, np.float64)
    keep, stack = {0, len(path) - 1}, [(0, len(path) - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        chord, pts = path[b] - path[a], path[a + 1:b] - path[a]
        n = float(np.linalg.norm(chord))
        if n > 0:
            off = pts - np.outer(pts @ chord / n ** 2, chord)
        else:
            off = pts
        d = np.linalg.norm(off, axis=1)
        i = int(np.argmax(d))
        if d[i] > tol:
            keep.add(a + 1 + i)
            stack += [(a, a + 1 + i), (a + 1 + i, b)]
    return sorted(keep)


# Frames a waypoint keyframe must lie from the next one. At 16 the held-out demos have 3.1 keyframes
# (intervals median 25 steps), and a new goal lies at least twice the policy's shortest training
# window (k_min 8) ahead; at 4 they have 5.3 (median 14). The policy completes as many tasks with
# either (92 and 93 of 135, README "Ninth round"); fewer subgoals are fewer for a generator to make.
WAYPOINT_MIN_INTERVAL = 16


def select_waypoints(ee_pose: np.ndarray, gripper_cmd: np.ndarray, widths: np.ndarray, *,
                     tol: float = 0.01, rotation_scale: float = 0.05,
                     min_interval: int = WAYPOINT_MIN_INTERVAL) -> list[int]:
    """The operator's waypoints (see the module doc). ``ee_pose`` (T, 7) position + quaternion,
    ``gripper_cmd`` (T-1,) +1 open / -1 close per step, ``widths`` (T,) m. A rotation counts
    ``rotation_scale`` m per rad on the path; keyframes closer than ``min_interval`` frames to
    the next one (or to the start) are dropped."""
    ee_pose, widths = np.asarray(ee_pose, np.float64), np.asarray(widths, np.float64)
    cmd = np.sign(np.asarray(gripper_cmd, np.float64))
    T = len(ee_pose)
    if T < 1 or cmd.shape != (T - 1,) or widths.shape != (T,):
        raise ValueError(f'need (T, 7) poses, (T-1,) gripper commands, (T,) widths; got {ee_pose.shape}, '
                         f'{cmd.shape}, {widths.shape}')
    if T == 1:
        return [0]
    q0 = geometry.conj(ee_pose[0, 3:])
    rotvecs = np.stack([geometry.to_rotvec(geometry.mul(q, q0)) for q in ee_pose[:, 3:]])
    path = np.concatenate([ee_pose[:, :3], rotation_scale * rotvecs], axis=1)
    keys = set(path_corners(path, tol))
    for i in np.nonzero(cmd[1:] != cmd[:-1])[0] + 1:  # the command changes at frame i
        keys.add(int(i))
        moved = np.nonzero(np.abs(widths[i:] - widths[i]) > 0.002)[0]
        if len(moved):  # the fingers have moved, then stopped: the block is held, or let go
            settle = np.nonzero(np.abs(np.diff(widths[i + moved[0]:])) < 4e-4)[0]
            if len(settle):
                keys.add(int(i + moved[0] + settle[0]))
    last, out = T - 1, []
    for k in sorted(keys - {0}, reverse=True):  # from the end: a keyframe too close to the next goes
        if k == last or (out[-1] - k >= min_interval and k >= min_interval):
            out.append(k)
    return sorted(out) or [last]


RULES = ('released', 'paper', 'fixed', 'waypoints')
# The rule by which the harnesses (`sim_check`, `evaluate`'s gt_subgoals) pick a demo's ground-truth
# keyframes. The released rule finds 1-2 in most of our demos (often only the final frame), and a
# cube turned by a quarter turn looks as it did before: from the final frame alone the policy turns
# the hand to where the goal shows it, the wrong way for the grasp, and completes 2 of 24
# rotations; with the operator's waypoints 16 of 24 (README "Ninth round").
GROUND_TRUTH_RULE = 'waypoints'


def select(rule: str, embed: Callable[[np.ndarray], np.ndarray], frames: np.ndarray, interval: int = 20,
           demo=None) -> list[int]:
    """Subgoal frame indices of a demo's ``frames`` by ``rule`` (:data:`RULES`); ``embed`` maps
    frames to progress embeddings (unused by the fixed and waypoint rules), ``interval`` is the
    fixed rule's k; the waypoint rule reads ``demo``'s ``ee_pose``, ``actions`` and ``gripper``
    (an :class:`taksie_learning.episodes.Episode`)."""
    if rule == 'waypoints':
        if demo is None:
            raise ValueError('rule waypoints: needs the demo\'s poses, actions and gripper widths')
        return select_waypoints(demo.ee_pose, demo.actions[:, 6], demo.gripper)
    if rule == 'released':
        return select_released(embed(frames))
    if rule == 'paper':
        return select_paper(embed(frames))
    if rule == 'fixed':
        return select_fixed(len(frames), interval)
    raise ValueError(f'rule: {rule!r} is not one of {RULES}')


def fixed_goal(i: int, T: int, k: int = 20) -> int:
    """SuSIE's goal frame for frame i: min(i + k, T - 1)."""
    if not 0 <= i < T:
        raise ValueError(f'i: {i} is outside a demo of {T} frames')
    return min(i + k, T - 1)


@dataclass(frozen=True)
class SelectionStats:
    """Over demos: subgoals per demo (final included) and the intervals between consecutive
    subgoals, the first measured from frame 0 (zero-length intervals of one-frame demos skipped)."""

    demos: int
    mean_subgoals: float
    mean_interval: float
    min_interval: int
    max_interval: int


def stats(selections: Sequence[Sequence[int]]) -> SelectionStats:
    """Summary of per-demo subgoal index lists (e.g. CALVIN paper: 2.74 subgoals, interval 16.4)."""
    if not selections:
        raise ValueError('selections: need at least one demo')
    intervals = np.concatenate([np.diff(np.concatenate([[0], np.asarray(s, int)])) for s in selections])
    intervals = intervals[intervals > 0]
    if not len(intervals):
        return SelectionStats(len(selections), float(np.mean([len(s) for s in selections])), 0.0, 0, 0)
    return SelectionStats(len(selections), float(np.mean([len(s) for s in selections])),
                          float(intervals.mean()), int(intervals.min()), int(intervals.max()))
