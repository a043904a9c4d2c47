import numpy as np
import pytest

from taksie_generator.data import Pair, all_frames, history_batch, keyframe_pairs


def test_pairs_follow_the_run_time_history():
    pairs = keyframe_pairs([[14, 30, 41]])
    assert pairs == [Pair(0, 0, 14, (0,)), Pair(0, 14, 30, (0, 14)), Pair(0, 30, 41, (0, 14, 30))]


def test_a_demo_with_only_its_final_frame_gives_one_pair():
    assert keyframe_pairs([[9], [20, 33]])[0] == Pair(0, 0, 9, (0,))


@pytest.mark.parametrize('keys', [[], [10, 10], [30, 20]])
def test_bad_indices_are_refused(keys):
    with pytest.raises(ValueError, match='episode 0'):
        keyframe_pairs([keys])


def test_history_is_padded_and_keeps_the_current_frame_last():
    feats = [np.arange(50, dtype=np.float32).reshape(50, 1) * np.ones((1, 3), np.float32)]
    pairs = keyframe_pairs([[10, 20, 30, 49]])
    h, n = history_batch(feats, pairs, max_len=3)
    assert h.shape == (4, 3, 3) and n.tolist() == [1, 2, 3, 3]
    assert h[0, :, 0].tolist() == [0, 0, 0]
    assert h[3, :, 0].tolist() == [10, 20, 30]  # [0, 10, 20, 30] cut to its last 3


def test_all_frames():
    assert all_frames([2, 1]) == [(0, 0), (0, 1), (1, 0)]
