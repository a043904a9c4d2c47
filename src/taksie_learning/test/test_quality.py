import math

import numpy as np
import pytest

from taksie_learning import quality
from taksie_learning.representation import Encoder, EncoderConfig, build_encoder


class Fixed(Encoder):
    """Returns the rows of a preset (T, D) array whatever the frames."""

    def __init__(self, table: np.ndarray) -> None:
        self.table = table.astype(np.float32)

    @property
    def dim(self) -> int:
        return self.table.shape[1]

    @property
    def input_size(self) -> int:
        return 1

    def embed(self, frames: np.ndarray) -> np.ndarray:
        return self.table[:len(frames)]


def test_monotone_progress_scores_one_and_regress_scores_minus_one():
    toward = np.linspace(0, 1, 20)[:, None] * [1.0, 2.0]
    assert quality.progress_score(toward) == pytest.approx(1.0)
    # distance to the final frame grows with time until the last frame: moving away from the goal.
    # Ranks of d are 2..20 then 1, so rho = 1 - 6 * (19 * 1 + 19^2) / (20 * (20^2 - 1)).
    away = np.r_[np.linspace(1, 2, 19), [0.0]][:, None]
    assert quality.progress_score(away) == pytest.approx(-(1 - 6 * 380 / (20 * 399)))
    np.testing.assert_allclose(quality.distance_to_final(toward), np.linalg.norm(toward - toward[-1], axis=1))


def test_undefined_scores_are_nan_and_skipped():
    assert math.isnan(quality.progress_score(np.zeros((2, 3))))
    assert math.isnan(quality.progress_score(np.ones((5, 3))))
    s = quality.summarise([1.0, float('nan'), 0.5])
    assert (s.mean, s.std, s.n, s.skipped) == (0.75, 0.25, 2, 1)
    assert math.isnan(quality.summarise([float('nan')]).mean)


def test_compare_encoders_on_the_same_episodes(moving_square):
    episodes = [moving_square(15, seed=i) for i in range(3)]
    ramp = Fixed(np.linspace(1, 0, 15)[:, None])
    flat_then_jump = Fixed(np.r_[np.ones(14), [0.0]][:, None])
    result = quality.compare_encoders({'ramp': ramp, 'constant': flat_then_jump,
                                       'pixels': build_encoder(EncoderConfig(kind='pixels'))}, episodes)
    assert result['ramp'].mean == pytest.approx(1.0) and result['ramp'].n == 3
    assert 0.0 < result['constant'].mean < 1.0
    assert result['pixels'].mean > 0.5    # a sliding square: pixels track it roughly
