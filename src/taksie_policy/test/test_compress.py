from pathlib import Path

import numpy as np
import pytest
import torch

from taksie_policy.compress import compress, main
from taksie_policy.model import PolicyConfig, build_policy, load_policy, save_policy, with_low_rank_projections
from taksie_policy.train import TrainConfig, train
from taksie_policy.data import WindowConfig

from conftest import TINY
from test_train import demos

SAMPLE = Path(__file__).resolve().parents[3] / 'bags' / 'sample'  # 64 px demos without a hand camera
WRIST = PolicyConfig(**TINY, state_dim=8, wrist_size=8)  # static features 256 -> 16, hand 64 -> 16


def inputs():
    gen = torch.Generator().manual_seed(0)
    x, w = torch.rand(3, 3, 16, 16, generator=gen), torch.rand(3, 3, 8, 8, generator=gen)
    return x, w, torch.rand(3, 8, generator=gen)


def test_full_rank_factors_reproduce_the_policy_and_lower_ranks_are_the_best_truncation():
    model = build_policy(WRIST).eval()
    model.set_statistics(np.random.default_rng(0).normal(size=(40, 7)), np.random.default_rng(1).normal(size=(40, 8)))
    x, w, s = inputs()
    same = with_low_rank_projections(model, 16).eval()
    assert same.config.project_rank == 16 and torch.equal(same.action_std, model.action_std)
    assert torch.allclose(same.encode(x, x, state=s, wrist=w), model.encode(x, x, state=s, wrist=w), atol=1e-5)
    low = with_low_rank_projections(model, 4)
    for name in ('project', 'wrist_project'):
        full, factored = getattr(model, name), getattr(low, name)
        product = factored[1].weight @ factored[0].weight
        sv = torch.linalg.svdvals(full.weight.detach())
        # Eckart-Young: the truncation's error is exactly the dropped singular values
        assert torch.linalg.matrix_norm(full.weight - product).item() == pytest.approx(sv[4:].norm().item(), rel=1e-4)
        assert torch.equal(factored[1].bias, full.bias)
    with pytest.raises(ValueError, match='already of rank 4'):
        with_low_rank_projections(low, 2)
    with pytest.raises(ValueError, match='rank: must be a positive int, got 0'):
        with_low_rank_projections(model, 0)
    with pytest.raises(ValueError, match='project_rank: 17 exceeds embed_dim 16'):
        PolicyConfig(**TINY, project_rank=17)


def test_compress_writes_a_smaller_checkpoint_that_round_trips(tmp_path, capsys):
    model = build_policy(WRIST)
    save_policy(tmp_path / 'full', model, half=True)
    result = compress(tmp_path / 'full', 4, tmp_path / 'small')
    assert result['parameters'][1] < result['parameters'][0] and result['bytes'][1] < result['bytes'][0]
    assert set(result['energy_kept']) == {'project', 'wrist_project'}
    assert all(0 < share < 1 for share in result['energy_kept'].values())
    small = load_policy(tmp_path / 'small')
    x, w, s = inputs()
    again = with_low_rank_projections(load_policy(tmp_path / 'full').float(), 4).eval()
    assert torch.allclose(small.float().encode(x, x, state=s, wrist=w), again.encode(x, x, state=s, wrist=w),
                          atol=2e-2)  # float16 storage of the factors
    assert main(['--checkpoint', str(tmp_path / 'full'), '--rank', '4', '--out', str(tmp_path / 'cli')]) == 0
    assert 'model.safetensors' in capsys.readouterr().out
    for argv, message in ((['--checkpoint', str(tmp_path / 'full'), '--rank', '4', '--out', str(tmp_path / 'full')],
                           'is the checkpoint itself'),
                          (['--checkpoint', str(tmp_path / 'nope'), '--rank', '4', '--out', str(tmp_path / 'x')],
                           'nope/config.json does not exist'),
                          (['--checkpoint', str(tmp_path / 'small'), '--rank', '2', '--out', str(tmp_path / 'x')],
                           'already of rank 4')):
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        assert exit_.value.code == 1 and message in capsys.readouterr().err


def test_fine_tuning_a_full_checkpoint_at_a_rank_starts_from_its_factors(tmp_path):
    pcfg, window = PolicyConfig(**TINY, state_dim=8), WindowConfig(chunk=4)
    cfg = TrainConfig(steps=2, batch=8, val_every=100, val_windows=16, checkpoint_every=2)
    train(demos(3, 0), None, cfg, pcfg, window, tmp_path / 'base', progress=False)
    still = TrainConfig(**{**cfg.__dict__, 'lr': 1e-12})
    low = PolicyConfig(**TINY, state_dim=8, project_rank=4)
    train(demos(3, 2), None, still, low, window, tmp_path / 'tuned', progress=False, init=tmp_path / 'base')
    tuned = load_policy(tmp_path / 'tuned' / 'train' / 'ema')
    factored = with_low_rank_projections(load_policy(tmp_path / 'base').float(), 4)
    assert tuned.config.project_rank == 4
    assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(tuned.parameters(), factored.parameters()))


def test_compress_measures_both_policies_on_the_same_demo_windows(tmp_path, capsys):
    save_policy(tmp_path / 'full', build_policy(PolicyConfig(**TINY, state_dim=14, objective='regression')))
    argv = ['--checkpoint', str(tmp_path / 'full'), '--rank', '4', '--bags', str(SAMPLE), '--windows', '64']
    assert main(argv + ['--out', str(tmp_path / 'small')]) == 0
    line = next(l for l in capsys.readouterr().out.splitlines() if l.startswith('held-out loss'))
    before, after = (float(x) for x in line.split(': ')[1].split(' -> '))
    assert np.isfinite(before) and np.isfinite(after) and before != after
    save_policy(tmp_path / 'wrist', build_policy(WRIST))
    with pytest.raises(SystemExit):
        main(['--checkpoint', str(tmp_path / 'wrist'), '--rank', '4', '--bags', str(SAMPLE),
              '--out', str(tmp_path / 'w4')])
    assert 'the policy reads the hand camera, the bag has none' in capsys.readouterr().err
