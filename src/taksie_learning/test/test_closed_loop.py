"""Closed-loop requests: their labels and their files."""
import numpy as np
import pytest

from taksie_learning.closed_loop import Requests, RequestsError, label, load, load_dir, save


def curve(n=20):
    """Embeddings of a demo that turns at a constant rate: frame t at angle t * 0.1 rad, so that
    the similarity of frames a and b is cos(0.1 (a - b))."""
    a = np.arange(n) * 0.1
    return np.stack([np.cos(a), np.sin(a)], 1)


def test_a_request_is_labelled_with_the_next_keyframe_it_has_not_reached():
    demo, keys = curve(), [5, 10, 19]
    assert label(demo[0], demo, keys, delta=0.99) == 5
    assert label(demo[6], demo, keys, delta=0.99) == 10  # past keyframe 5: the next one
    # one step before keyframe 10 its similarity is cos(0.1) = 0.995: reached at delta 0.99,
    # so the label is the one after it; at delta 0.999 keyframe 10 is still ahead
    assert label(demo[9], demo, keys, delta=0.99) == 19
    assert label(demo[9], demo, keys, delta=0.999) == 10
    assert label(demo[19], demo, keys, delta=0.99) == 19  # at the end: the final frame
    off = np.array([np.cos(0.62), np.sin(0.62)]) * 3.0  # between frames, scaled: cosine, not distance
    assert label(off, demo, keys, delta=0.99) == 10


def requests(j, s=8, instruction='push the red block left'):
    rng = np.random.default_rng(j)
    return Requests(rng.integers(0, 256, (j, s, s, 3), dtype=np.uint8),
                    rng.integers(0, 256, (j, s, s, 3), dtype=np.uint8), instruction)


def test_round_trip_and_a_folder_of_rollouts(tmp_path):
    save(tmp_path / 'b.safetensors', requests(3), {'demo': 'b', 'success': True})
    save(tmp_path / 'a.safetensors', requests(1, instruction='open the drawer'), {'demo': 'a'})
    back = load(tmp_path / 'b.safetensors')
    assert np.array_equal(back.frames, requests(3).frames) and np.array_equal(back.targets, requests(3).targets)
    assert back.instruction == 'push the red block left'
    assert [(n, r.instruction) for n, r in load_dir(tmp_path)] == [('a', 'open the drawer'), ('b', 'push the red block left')]


def test_bad_files_folders_and_requests_are_named(tmp_path):
    with pytest.raises(RequestsError, match='no closed-loop requests files'):
        load_dir(tmp_path)
    with pytest.raises(RequestsError, match='no closed-loop requests files'):
        load_dir(tmp_path / 'nowhere')
    (tmp_path / 'junk.safetensors').write_bytes(b'\x00' * 40)
    with pytest.raises(RequestsError, match='not a readable closed-loop requests file'):
        load_dir(tmp_path)
    with pytest.raises(ValueError, match='2 frames but 3 targets'):
        Requests(requests(2).frames, requests(3).targets, 'x')
    with pytest.raises(ValueError, match='frames: need uint8'):
        Requests(requests(2).frames.astype(np.float32), requests(2).targets, 'x')
    with pytest.raises(ValueError, match='no instruction'):
        Requests(requests(2).frames, requests(2).targets, '')
