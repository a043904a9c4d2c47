import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from taksie_learning.checkpoint import CheckpointError

from taksie_policy.data import WindowConfig
from taksie_policy.model import PolicyConfig, build_policy, load_policy
from taksie_policy.train import Demos, TrainConfig, batch, learning_rate, train

from conftest import TINY


def demos(n, seed, wrist=0):
    rng = np.random.default_rng(seed)
    frames = [rng.integers(0, 256, (30, 16, 16, 3), dtype=np.uint8) for _ in range(n)]
    actions = [np.concatenate([rng.normal(0, 0.005, (30, 6)), np.ones((30, 1))], 1).astype(np.float32)
               for _ in range(n)]
    states = [rng.normal(0.3, 0.1, (30, 8)).astype(np.float32) for _ in range(n)]
    hand = [rng.integers(0, 256, (30, wrist, wrist, 3), dtype=np.uint8) for _ in range(n)] if wrist else None
    return Demos(frames, actions, [None] * n, states, hand)


def test_trains_keeps_ema_and_statistics_and_resumes(tmp_path):
    pcfg, window = PolicyConfig(**TINY, state_dim=8), WindowConfig(chunk=4)
    cfg = TrainConfig(steps=6, batch=8, val_every=3, val_windows=16, checkpoint_every=3)
    first = train(demos(3, 0), demos(1, 1), cfg, pcfg, window, tmp_path, progress=False)
    assert first['step'] == 6 and first['val'] is not None
    state = json.loads((tmp_path / 'train' / 'train_state.json').read_text())
    assert [h['step'] for h in state['history'] if 'val' in h] == [3, 6]
    assert (tmp_path / 'train' / 'loss.png').stat().st_size > 0
    ema, raw = load_policy(tmp_path), load_policy(tmp_path / 'train')
    assert float(ema.action_std[0]) == pytest.approx(0.005, rel=0.2)
    assert float(ema.state_mean[0]) == pytest.approx(0.3, abs=0.05)  # the robot state's statistics
    assert any(not torch.equal(a, b) for a, b in zip(ema.parameters(), raw.parameters()))
    # the published EMA is the run's float32 EMA with its parameters stored as float16
    exact = load_policy(tmp_path / 'train' / 'ema')
    assert load_file(str(tmp_path / 'model.safetensors'))['project.weight'].dtype == torch.float16
    assert all(torch.equal(a, b.half().float()) for a, b in zip(ema.parameters(), exact.parameters()))
    assert torch.equal(ema.action_std, exact.action_std)
    more = train(demos(3, 0), demos(1, 1), TrainConfig(**{**cfg.__dict__, 'steps': 9}), pcfg, window,
                 tmp_path, progress=False)
    assert more['step'] == 9
    with pytest.raises(CheckpointError, match="window field 'k_max'"):
        train(demos(3, 0), None, TrainConfig(**{**cfg.__dict__, 'steps': 12}), pcfg,
              WindowConfig(k_min=2, k_max=4), tmp_path, progress=False)


def test_a_stopped_and_resumed_run_is_the_uninterrupted_run(tmp_path):
    """The batch and noise generators' states travel in train_state.json: stopping at a checkpoint
    and resuming draws the same windows and noise as never stopping."""
    pcfg, window = PolicyConfig(**TINY, state_dim=8), WindowConfig(chunk=4)
    # stopped by a shorter --steps, so the learning rate must not depend on it: constant
    cfg = TrainConfig(steps=6, batch=8, val_every=100, val_windows=16, checkpoint_every=3, schedule='constant')
    train(demos(3, 0), None, cfg, pcfg, window, tmp_path / 'whole', progress=False)
    train(demos(3, 0), None, TrainConfig(**{**cfg.__dict__, 'steps': 3}), pcfg, window, tmp_path / 'split',
          progress=False)
    assert not (tmp_path / 'split' / 'train' / 'train_state.json.tmp').exists()
    train(demos(3, 0), None, cfg, pcfg, window, tmp_path / 'split', progress=False)
    whole, split = load_policy(tmp_path / 'whole' / 'train'), load_policy(tmp_path / 'split' / 'train')
    assert all(torch.equal(a, b) for a, b in zip(whole.parameters(), split.parameters()))


def test_trains_on_generated_subgoals_and_records_their_file(tmp_path):
    pcfg, window = PolicyConfig(**TINY, state_dim=8), WindowConfig(chunk=4, generated_share=0.5)
    cfg = TrainConfig(steps=4, batch=8, val_every=2, val_windows=16, checkpoint_every=2)
    d = demos(3, 0)
    with pytest.raises(ValueError, match='generated'):
        train(d, None, cfg, pcfg, window, tmp_path / 'none', progress=False)
    rng = np.random.default_rng(2)
    d.generated = [rng.integers(0, 256, (2, 16, 16, 3), dtype=np.uint8), None, None]
    d.segments = [np.array([[0, 12], [12, 29]]), None, None]
    rows, flags = np.array([[0, 3, 1], [0, 3, 1]]), np.array([True, False])
    with torch.no_grad():
        obs = batch(build_policy(pcfg).eval(), d, rows, window, None, flags)[0]
    assert not torch.allclose(obs[0], obs[1])  # the generated subgoal 1, then frame 1 of the demo
    result = train(d, demos(1, 1), cfg, pcfg, window, tmp_path / 'run', progress=False,
                   generated_goals_file=Path('goals.safetensors'))
    assert result['step'] == 4 and np.isfinite(result['val'])
    with pytest.raises(CheckpointError, match='generated_goals'):
        train(d, None, TrainConfig(**{**cfg.__dict__, 'steps': 6}), pcfg, window, tmp_path / 'run',
              progress=False, generated_goals_file=Path('other.safetensors'))


def test_cosine_schedule_warms_up_peaks_and_decays_to_zero():
    cfg = TrainConfig(steps=1000, lr=1e-3, warmup=100)
    lrs = [learning_rate(cfg, s) for s in range(1000)]
    assert lrs[0] == pytest.approx(1e-5) and lrs[99] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(lrs[99:], lrs[100:])) and lrs[-1] < 1e-7
    assert lrs[550] == pytest.approx(0.5e-3)  # half way through the decay
    assert learning_rate(TrainConfig(lr=1e-3, schedule='constant'), 999) == 1e-3


@pytest.mark.parametrize('bad', [dict(steps=0), dict(ema=1.0), dict(lr=0.0), dict(schedule='step'),
                                 dict(warmup=-1)])
def test_bad_training_options_are_named(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        TrainConfig(**bad)


def test_trains_with_the_hand_camera(tmp_path):
    pcfg, window = PolicyConfig(**TINY, state_dim=8, wrist_size=8), WindowConfig(chunk=4)
    cfg = TrainConfig(steps=4, batch=8, val_every=2, val_windows=16, checkpoint_every=2)
    out = train(demos(3, 0, wrist=8), demos(1, 1, wrist=8), cfg, pcfg, window, tmp_path, progress=False)
    assert out['step'] == 4 and np.isfinite(out['val'])
    assert load_policy(tmp_path).config.wrist_size == 8


def test_fine_tuning_starts_from_the_checkpoint_and_keeps_its_statistics(tmp_path):
    pcfg, window = PolicyConfig(**TINY, state_dim=8), WindowConfig(chunk=4)
    cfg = TrainConfig(steps=4, batch=8, val_every=100, val_windows=16, checkpoint_every=2)
    train(demos(3, 0), None, cfg, pcfg, window, tmp_path / 'base', progress=False)
    base = load_policy(tmp_path / 'base')
    faster = demos(3, 2)
    faster.actions = [a * np.array([10] * 6 + [1], np.float32) for a in faster.actions]
    # at a vanishing learning rate the fine-tuned run is still the checkpoint it started from
    still = TrainConfig(**{**cfg.__dict__, 'lr': 1e-12})
    train(faster, None, still, pcfg, window, tmp_path / 'tuned', progress=False, init=tmp_path / 'base')
    tuned = load_policy(tmp_path / 'tuned' / 'train' / 'ema')
    assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(tuned.parameters(), base.parameters()))
    assert torch.equal(tuned.action_std, base.action_std)  # not the new demos' 10x larger motion
    scratch = train(faster, None, still, pcfg, window, tmp_path / 'scratch', progress=False)
    assert scratch['step'] == 4
    assert float(load_policy(tmp_path / 'scratch').action_std[0]) == pytest.approx(0.05, rel=0.2)
    with pytest.raises(CheckpointError, match="init was None"):
        train(faster, None, TrainConfig(**{**cfg.__dict__, 'steps': 6}), pcfg, window, tmp_path / 'scratch',
              progress=False, init=tmp_path / 'base')
    with pytest.raises(CheckpointError, match='chunk: 4 against 8'):
        train(faster, None, cfg, PolicyConfig(**TINY, state_dim=8, chunk=8), WindowConfig(chunk=8),
              tmp_path / 'other', progress=False, init=tmp_path / 'base')


def test_the_command_names_a_missing_init_checkpoint_before_it_reads_the_bags(tmp_path, capsys):
    from taksie_policy.train import main
    with pytest.raises(SystemExit) as exit_:
        main(['--bags', str(tmp_path / 'bags'), '--out', str(tmp_path / 'out'),
              '--init', str(tmp_path / 'nope'), '--no-progress'])
    assert exit_.value.code == 1
    assert 'nope/config.json does not exist' in capsys.readouterr().err  # not a missing bags dir
