import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from taksie_learning.checkpoint import CheckpointError
from taksie_learning.closed_loop import Requests

from taksie_generator.model import load_generator
from taksie_generator.train import Data, TrainConfig, add_requests, early_pairs, own_requests, pick_pairs, train

from conftest import TINY


@pytest.mark.parametrize('bad', [dict(stage=3), dict(steps=0), dict(batch=0), dict(sample_steps=0),
                                 dict(keyframe_rule='random'), dict(interval=0), dict(ema=1.0),
                                 dict(change_weight=-1.0), dict(change_weight=float('nan')),
                                 dict(change_weight=2.0, stage=1), dict(early_share=1.5),
                                 dict(early_share=float('nan')), dict(early_share=0.5, stage=1)])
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


def test_stage_two_from_an_init_of_another_architecture_resumes_with_it(tmp_path, tiny_config):
    folded_by_2 = dataclasses.replace(tiny_config, fold=2)
    train(tiny_data(), TrainConfig(stage=1, steps=2, batch=4), folded_by_2, tmp_path / 's1', null=NULL,
          progress=False)
    cfg = TrainConfig(stage=2, steps=4, batch=4, checkpoint_every=2, sample_every=2, sample_steps=2)
    half = TrainConfig(**{**cfg.__dict__, 'steps': 2})
    for run in (half, cfg):  # the second call resumes; the defaults passed are not the init's
        result = train(tiny_data(), run, tiny_config, tmp_path / 's2', null=NULL, init=tmp_path / 's1',
                       progress=False)
    assert result['step'] == 4 and load_generator(tmp_path / 's2').config == folded_by_2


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


class Embed:
    """M's stand-in for one unit: a frame's features are its first pixels' values."""

    def embed(self, frames):
        return frames.reshape(len(frames), -1)[:, :TINY['feature_dim']].astype(np.float32)


class Tokens:
    def encode(self, texts):
        return torch.ones(len(texts), 4, TINY['text_dim']), torch.ones(len(texts), 4, dtype=torch.bool)


def test_closed_loop_requests_become_pairs_with_their_run_time_history(tmp_path, tiny_config):
    rng = np.random.default_rng(1)
    rollouts = [Requests(rng.integers(0, 256, (j, 24, 24, 3), dtype=np.uint8),
                         rng.integers(0, 256, (j, 20, 20, 3), dtype=np.uint8), 'open the drawer') for j in (3, 40)]
    data = tiny_data()
    add_requests(data, rollouts, Embed(), Tokens(), 16, per_rollout=16)
    assert len(data.frames) == 5 and data.frames[4].shape == (80, 16, 16, 3)  # requests, then labels
    short, stalled = data.requests[:3], data.requests[3:]
    assert [(p.episode, p.current, p.target, p.history) for p in short] == [
        (3, 0, 3, (0,)), (3, 1, 4, (0, 1)), (3, 2, 5, (0, 1, 2))]
    assert len(stalled) == 16 and stalled[0].current == 0 and stalled[-1].current == 39
    assert all(p.target == 40 + p.current and p.history == tuple(range(p.current + 1)) for p in stalled)
    cfg = TrainConfig(stage=2, steps=2, batch=4, sample_every=2, sample_steps=2)
    assert train(data, cfg, tiny_config, tmp_path / 'g', null=NULL, progress=False)['closed_loop_pairs'] == 19
    with pytest.raises(CheckpointError, match='closed_loop_pairs was 19'):
        train(tiny_data(), TrainConfig(**{**cfg.__dict__, 'steps': 4}), tiny_config, tmp_path / 'g',
              null=NULL, progress=False)


def test_requests_of_demos_the_training_does_not_read_are_left_out():
    demos = [SimpleNamespace(name='a'), SimpleNamespace(name='b')]
    recorded = [('a', 'round 1 of a'), ('held', 'of a held-out demo'), ('a', 'round 2 of a'), ('b', 'of b')]
    said = []
    assert own_requests(recorded, demos, log=said.append) == ['round 1 of a', 'round 2 of a', 'of b']
    assert said == ['closed loop: 1 of 4 rollouts left out, their demos held out or not under --bags']
    with pytest.raises(ValueError, match='none of the 1 recorded rollouts'):
        own_requests([('held', 'x')], demos)


def test_an_early_share_draws_that_share_of_each_batch_from_the_first_two_pairs():
    from taksie_generator.data import keyframe_pairs
    pairs = keyframe_pairs(tiny_data().keys)  # 3 pairs a demo: histories of 1, 2 and 3 frames
    early = early_pairs(pairs)
    assert [len(pairs[i].history) for i in early] == [1, 2] * 3
    rng = np.random.default_rng(0)
    assert set(pick_pairs(rng, len(pairs), 64, 1.0, early)) <= set(early)
    drawn = np.concatenate([pick_pairs(rng, len(pairs), 64, 0.5, early) for _ in range(50)])
    late = 1 - np.isin(drawn, early).mean()  # half uniform (a third of it late), half early
    assert late == pytest.approx(0.5 / 3, abs=0.03)
    plain = pick_pairs(np.random.default_rng(1), len(pairs), 64, 0.0, early)
    assert np.array_equal(plain, np.random.default_rng(1).integers(len(pairs), size=64))  # as before the option
