"""Training data for the subgoal generator, ROS-free: keyframe pairs and their progress history.

For an episode with ground-truth subgoals `keys = [k_1, ..., k_n]` (final frame included), the
generator is asked for subgoal j at the frame where subgoal j-1 was reached, exactly as at run
time: the generation points are g = [0, k_1, ..., k_{n-1}], pair j is
(current frame g_j -> target frame k_j), and its progress history is the frames at which subgoals
were generated so far, g_0 .. g_j (run time: [first frame, ..., current frame]). The GRU reads
M's features of those frames.
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Pair:
    episode: int  # index into the episode list
    current: int  # frame the subgoal is generated from
    target: int  # the ground-truth subgoal frame
    history: tuple  # frames at which subgoals were generated so far, current last


def keyframe_pairs(keys_per_episode: list) -> list:
    """Every (current -> next keyframe) pair of every episode, with its history."""
    pairs = []
    for e, keys in enumerate(keys_per_episode):
        keys = [int(k) for k in keys]
        rising = all(b > a for a, b in zip([0] + keys, keys))
        if not keys or not (rising or keys == [0]):  # [0]: a one-frame demo
            raise ValueError(f'episode {e}: subgoal indices {keys} must rise from frame 0')
        generated = [0] + keys[:-1]
        for j, target in enumerate(keys):
            pairs.append(Pair(e, generated[j], target, tuple(generated[:j + 1])))
    return pairs


def history_batch(features: list, pairs: list, max_len: int) -> tuple:
    """(B, max_len, F) float32 history features, left-aligned and zero-padded, and lengths (B,).

    `features[e]` is (T, F), M's embedding of every frame of episode e. A history longer than
    max_len keeps its last max_len entries (the current frame is always last).
    """
    dim = features[0].shape[1]
    out = np.zeros((len(pairs), max_len, dim), np.float32)
    lengths = np.zeros(len(pairs), np.int64)
    for b, p in enumerate(pairs):
        h = list(p.history)[-max_len:]
        out[b, :len(h)] = features[p.episode][h]
        lengths[b] = len(h)
    return out, lengths


def all_frames(lengths: list) -> list:
    """(episode, frame) of every frame: stage 1 fine-tunes the unconditional model on all of them."""
    return [(e, t) for e, n in enumerate(lengths) for t in range(n)]

