import json

import numpy as np
import pytest
from conftest import write_demo_bag
import torch
from safetensors.torch import load_file

from taksie_learning import quality
from taksie_learning import train_representation as tr
from taksie_learning.checkpoint import CheckpointError
from taksie_learning.representation import EncoderConfig, build_encoder, load_encoder

TINY = EncoderConfig(kind='tcn', input_size=32, width=8, dim=16)


def test_sample_triplets_are_ordered_and_cover_every_episode():
    rng = np.random.default_rng(0)
    lengths = [3, 10, 50]
    ep, idx = tr.sample_triplets(rng, lengths, 3000)
    assert set(ep.tolist()) == {0, 1, 2}
    assert (idx[:, 0] < idx[:, 1]).all() and (idx[:, 1] < idx[:, 2]).all()
    assert (idx[:, 2] < np.asarray(lengths)[ep]).all() and (idx[:, 0] >= 0).all()
    assert (idx[ep == 0] == [0, 1, 2]).all()     # the only triplet of a 3-frame episode
    with pytest.raises(ValueError, match='lengths'):
        tr.sample_triplets(rng, [2, 10], 4)


def test_augment_identity_and_range():
    x = torch.randint(0, 256, (4, 3, 16, 16), dtype=torch.uint8)
    rng = np.random.default_rng(0)
    same = tr.augment(x, rng, crop_scale=(1.0, 1.0), jitter=0.0)
    torch.testing.assert_close(same, x.float() / 255.0, atol=1e-5, rtol=0)
    out = tr.augment(x, rng, crop_scale=(0.5, 0.9), jitter=0.3)
    assert out.shape == (4, 3, 16, 16) and out.is_contiguous()
    assert 0.0 <= float(out.min()) and float(out.max()) <= 1.0
    assert not torch.allclose(out, same)


def test_tcn_loss_prefers_time_ordered_embeddings_and_masks_same_episode_negatives():
    # three frames on a line per sample, episodes far apart: perfectly aligned
    pos = torch.tensor([[0.0], [1.0], [2.0]])
    e = torch.stack([torch.cat([pos, torch.full((3, 1), 10.0 * b)], 1) for b in range(4)])  # (4, 3, 2)
    episode = torch.arange(4)
    perms = [np.roll(np.arange(4), 1)]
    loss, logged = tr.tcn_loss(e, episode, perms, l1_weight=0.0, l2_weight=0.0)
    shuffled = e[:, [1, 0, 2]]                   # the middle frame is no longer in the middle
    worse, logged_worse = tr.tcn_loss(shuffled, episode, perms, l1_weight=0.0, l2_weight=0.0)
    assert logged['aligned'] == 1.0 and logged_worse['aligned'] == 0.0
    assert float(worse) > float(loss)
    # negatives from the same episode are masked: same loss as with no negatives at all
    one_episode = torch.zeros(4, dtype=torch.long)
    masked, _ = tr.tcn_loss(e, one_episode, perms, l1_weight=0.0, l2_weight=0.0)
    none, _ = tr.tcn_loss(e, one_episode, [], l1_weight=0.0, l2_weight=0.0)
    assert float(masked) == pytest.approx(float(none))
    penalised, _ = tr.tcn_loss(e, episode, perms, l1_weight=1.0, l2_weight=0.0)
    assert float(penalised) > float(loss)


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match='^encoder.kind:'):
        tr.TCNTrainConfig(encoder=EncoderConfig(kind='pixels'))
    with pytest.raises(ValueError, match='^crop_scale:'):
        tr.TCNTrainConfig(crop_scale=(0.9, 0.5))
    with pytest.raises(ValueError, match='^lr:'):
        tr.TCNTrainConfig(lr=0.0)


def test_training_learns_progress(tmp_path, square_episodes, moving_square):
    config = tr.TCNTrainConfig(encoder=TINY, log_every=10, checkpoint_every=1000)
    metrics = tr.train(square_episodes, config, tmp_path, steps=60, batch=16, seed=0, progress=False)
    assert metrics.step == 60 and metrics.steps_per_s > 0
    assert metrics.history[-1]['loss'] < 0.7 * metrics.history[0]['loss']
    held_out = [moving_square(40, seed=100 + i) for i in range(3)]
    trained = quality.summarise(quality.episode_scores(load_encoder(tmp_path), held_out))
    torch.manual_seed(0)
    untrained = quality.summarise(quality.episode_scores(build_encoder(TINY, random_init=True), held_out))
    assert trained.mean > 0.9 and trained.mean > untrained.mean + 0.2


def test_resume_continues_exactly(tmp_path, square_episodes):
    config = tr.TCNTrainConfig(encoder=TINY, checkpoint_every=2, log_every=2)
    tr.train(square_episodes, config, tmp_path / 'straight', steps=4, batch=8, seed=3, progress=False)
    tr.train(square_episodes, config, tmp_path / 'resumed', steps=2, batch=8, seed=3, progress=False)
    state = json.loads((tmp_path / 'resumed' / tr.STATE_FILE).read_text())
    assert state['step'] == 2
    metrics = tr.train(square_episodes, config, tmp_path / 'resumed', steps=4, batch=8, seed=3,
                       progress=False)
    assert metrics.step == 4 and [h['step'] for h in metrics.history] == [2, 4]
    for name in ('model.safetensors', 'optimizer.safetensors'):
        a = load_file(str(tmp_path / 'straight' / name))
        b = load_file(str(tmp_path / 'resumed' / name))
        assert a.keys() == b.keys()
        for key in a:
            assert torch.equal(a[key], b[key]), (name, key)

    other = tr.TCNTrainConfig(encoder=TINY, checkpoint_every=2, log_every=2, lr=1e-3)
    with pytest.raises(CheckpointError, match="field 'lr'"):
        tr.train(square_episodes, other, tmp_path / 'resumed', steps=6, batch=8, seed=3, progress=False)
    with pytest.raises(CheckpointError, match='batch was 8'):
        tr.train(square_episodes, config, tmp_path / 'resumed', steps=6, batch=4, seed=3, progress=False)


def test_bad_episodes_are_rejected(tmp_path, moving_square):
    config = tr.TCNTrainConfig(encoder=TINY)
    with pytest.raises(ValueError, match='episodes'):
        tr.train([moving_square(10, 0)], config, tmp_path, steps=1, batch=4, seed=0, progress=False)
    with pytest.raises(ValueError, match='episodes'):
        tr.train([moving_square(10, 0), moving_square(2, 1)], config, tmp_path, steps=1, batch=4,
                 seed=0, progress=False)
    with pytest.raises(ValueError, match=r'episodes\[1\]'):
        tr.train([moving_square(10, 0), np.zeros((5, 8, 8), np.uint8)], config, tmp_path, steps=1,
                 batch=4, seed=0, progress=False)


def test_cli_trains_from_bags(tmp_path, moving_square, capsys):
    for i in range(4):
        write_demo_bag(tmp_path / 'bags' / f'demo_{i}', moving_square(24, i, size=40))
    out = tmp_path / 'ckpt'
    assert tr.main(['--bags', str(tmp_path / 'bags'), '--out', str(out), '--steps', '2',
                    '--batch', '4', '--input-size', '32', '--width', '8', '--dim', '16',
                    '--no-progress', '--no-cache', '--val-fraction', '0.25']) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary['step'] == 2
    enc = load_encoder(out)
    assert enc.dim == 16 and enc.embed(moving_square(3, 0, size=40)).shape == (3, 16)


def test_cli_without_bags_fails_with_a_message(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        tr.main(['--bags', str(tmp_path / 'nothing'), '--out', str(tmp_path / 'o'), '--no-progress'])
    assert exit_info.value.code == 1
    assert 'nothing' in capsys.readouterr().err
