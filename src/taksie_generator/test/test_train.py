import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from taksie_learning.checkpoint import CheckpointError

from taksie_generator.train import Data, TrainConfig, train

from conftest import TINY


@pytest.mark.parametrize('bad', [dict(stage=3), dict(steps=0), dict(batch=0), dict(sample_steps=0),
                                 dict(keyframe_rule='random'), dict(interval=0), dict(ema=1.0),
                                 dict(change_weight=-1.0), dict(change_weight=float('nan')),
                                 dict(change_weight=2.0, stage=1)])
def test_bad_training_options_name_the_field(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        TrainConfig(**bad)


def tiny_data(episodes=3, length=12) -> Data:
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (length, 16, 16, 3), dtype=np.uint8) for _ in range(episodes)]
    features = [rng.standard_normal((length, TINY['feature_dim'])).astype(np.float32) for _ in range(episodes)]
    tokens = [torch.randn(4, TINY['text_dim'], generator=torch.Generator().manual_seed(e)) for e in range(episodes)]
    masks = [torch.ones(4, dtype=torch.bool) for _ in range(episodes)]
    return Data(frames, features, tokens, masks, [[4, 8, length - 1]] * episodes, ['push it'] * episodes)


NULL = (torch.zeros(4, TINY['text_dim']), torch.zeros(4, dtype=torch.bool))


def test_stage_two_trains_writes_samples_and_resumes_as_the_uninterrupted_run(tmp_path, tiny_config):
    cfg = TrainConfig(stage=2, steps=4, batch=4, checkpoint_every=2, sample_every=2, sample_steps=2)
    straight = train(tiny_data(), cfg, tiny_config, tmp_path / 'straight', null=NULL, progress=False)
    assert straight['step'] == 4 and straight['pairs'] == 9
    assert sorted(p.name for p in (tmp_path / 'straight' / 'samples').iterdir()) == ['step_000002.png',
                                                                                     'step_000004.png']
    half = TrainConfig(**{**cfg.__dict__, 'steps': 2})
    train(tiny_data(), half, tiny_config, tmp_path / 'resumed', null=NULL, progress=False)
    resumed = train(tiny_data(), cfg, tiny_config, tmp_path / 'resumed', null=NULL, progress=False)
    assert resumed['step'] == 4 and resumed['loss'] == straight['loss']
    a = load_file(str(tmp_path / 'straight' / 'train' / 'model.safetensors'))
    b = load_file(str(tmp_path / 'resumed' / 'train' / 'model.safetensors'))
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(CheckpointError, match="stage was 2"):
        train(tiny_data(), TrainConfig(stage=1, steps=6, batch=4), tiny_config, tmp_path / 'resumed',
              null=NULL, progress=False)


def test_with_an_ema_the_published_weights_are_the_average_and_resume_exactly(tmp_path, tiny_config):
    cfg = TrainConfig(stage=2, steps=4, batch=4, checkpoint_every=2, sample_every=2, sample_steps=2, ema=0.9)
    train(tiny_data(), cfg, tiny_config, tmp_path / 'straight', null=NULL, progress=False)
    raw = load_file(str(tmp_path / 'straight' / 'train' / 'model.safetensors'))
    avg = load_file(str(tmp_path / 'straight' / 'train' / 'ema' / 'model.safetensors'))
    published = load_file(str(tmp_path / 'straight' / 'model.safetensors'))
    assert any(not torch.equal(raw[k], avg[k]) for k in raw)
    assert all(torch.equal(published[k], avg[k].half()) for k in avg)  # published as float16
    train(tiny_data(), TrainConfig(**{**cfg.__dict__, 'steps': 2}), tiny_config, tmp_path / 'resumed',
          null=NULL, progress=False)
    train(tiny_data(), cfg, tiny_config, tmp_path / 'resumed', null=NULL, progress=False)
    again = load_file(str(tmp_path / 'resumed' / 'train' / 'ema' / 'model.safetensors'))
    assert all(torch.equal(avg[k], again[k]) for k in avg)


def test_a_change_weight_changes_what_is_learned(tmp_path, tiny_config):
    """The same run with the changed pixels weighted ends at other weights (and a finite loss)."""
    cfg = TrainConfig(stage=2, steps=3, batch=4, checkpoint_every=3, sample_every=3, sample_steps=2)
    plain = train(tiny_data(), cfg, tiny_config, tmp_path / 'plain', null=NULL, progress=False)
    weighted = train(tiny_data(), TrainConfig(**{**cfg.__dict__, 'change_weight': 3.0}), tiny_config,
                     tmp_path / 'weighted', null=NULL, progress=False)
    assert np.isfinite(weighted['loss']) and weighted['loss'] != plain['loss']
    a = load_file(str(tmp_path / 'plain' / 'train' / 'model.safetensors'))
    b = load_file(str(tmp_path / 'weighted' / 'train' / 'model.safetensors'))
    assert any(not torch.equal(a[k], b[k]) for k in a)
