import numpy as np
import pytest
from PIL import Image

from taksie_learning import plots, subgoals


def test_figure_4_png_is_written(tmp_path, moving_square):
    frames = moving_square(81, seed=0)
    t = np.arange(81)
    emb = (1.0 - np.cos(2 * np.pi * t / 40))[:, None]
    keys = subgoals.select_released(emb)
    out = plots.plot_selection(frames, emb, keys, tmp_path / 'fig' / 'demo.png', title='demo 0')
    data = out.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 5000
    with Image.open(out) as img:
        assert img.size[0] > 400 and img.size[1] > 300


def test_many_keys_and_start_reference(tmp_path, moving_square):
    frames = moving_square(60, seed=1)
    emb = np.random.default_rng(0).normal(size=(60, 4))
    out = plots.plot_selection(frames, emb, subgoals.select_fixed(60, 4), tmp_path / 'many.png',
                               reference='start')
    assert out.stat().st_size > 5000


def test_bad_inputs_raise(tmp_path, moving_square):
    frames = moving_square(10, seed=0)
    with pytest.raises(ValueError, match='keys'):
        plots.plot_selection(frames, np.zeros((10, 2)), [3, 10], tmp_path / 'x.png')
    with pytest.raises(ValueError, match='embeddings'):
        plots.plot_selection(frames, np.zeros((9, 2)), [8], tmp_path / 'x.png')
