"""The generated-goals file between the generator's cache_goals and the policy's training."""
import numpy as np
import pytest

from taksie_learning.generated_goals import DemoGoals, GoalCacheError, load, save


def goals(j, s=8):
    rng = np.random.default_rng(j)
    ends = np.cumsum(rng.integers(3, 9, j))
    return DemoGoals(rng.integers(0, 256, (j, s, s, 3), dtype=np.uint8),
                     np.stack([np.concatenate([[0], ends[:-1]]), ends], 1))


def test_round_trip_keeps_images_segments_and_how_they_were_made(tmp_path):
    made = {'generator': 'checkpoints/generator', 'steps': 10}
    save(tmp_path / 'g.safetensors', {'demo_a': goals(3), 'demo_b': goals(1)}, made)
    back, how = load(tmp_path / 'g.safetensors')
    assert how == made and sorted(back) == ['demo_a', 'demo_b']
    assert np.array_equal(back['demo_a'].images, goals(3).images)
    assert back['demo_a'].segments.tolist() == goals(3).segments.tolist()


def test_bad_files_and_bad_goals_are_named(tmp_path):
    with pytest.raises(GoalCacheError, match='no such generated-goals file'):
        load(tmp_path / 'missing.safetensors')
    (tmp_path / 'junk.safetensors').write_bytes(b'\x00' * 40)
    with pytest.raises(GoalCacheError, match='not a readable'):
        load(tmp_path / 'junk.safetensors')
    with pytest.raises(ValueError, match='segments'):
        DemoGoals(np.zeros((2, 4, 4, 3), np.uint8), np.array([[0, 5], [5, 5]]))
    with pytest.raises(ValueError, match='images'):
        DemoGoals(np.zeros((2, 4, 4), np.uint8), np.array([[0, 5], [5, 9]]))
    with pytest.raises(ValueError, match='contains'):
        save(tmp_path / 'g.safetensors', {'a/b': goals(1)}, {})
