"""SubgoalGenerator: shapes, config validation, progress conditioning, dropout, bit-exact checkpoints."""
import dataclasses

import pytest
import torch

from taksie_generator.model import (GeneratorConfig, SubgoalGenerator, condition_dropout, images_to_tensor,
                                    load_generator, save_generator, tensor_to_images)
from taksie_learning.checkpoint import CheckpointError


def inputs(config, b=2, k=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    s = config.image_size
    return dict(noisy_target=torch.randn(b, 3, s, s, generator=g),
                t=torch.randint(0, 100, (b,), generator=g),
                current=torch.rand(b, 3, s, s, generator=g) * 2 - 1,
                text_tokens=torch.randn(b, 5, config.text_dim, generator=g),
                text_mask=torch.arange(5).expand(b, 5) < torch.tensor([5, 2] * b)[:b, None],
                history=torch.randn(b, k, config.feature_dim, generator=g),
                history_len=torch.tensor([k, 1] * b)[:b])


def test_default_config_is_the_recommended_one():
    model = SubgoalGenerator(GeneratorConfig())
    assert model.unet.config.in_channels == 96 and model.unet.config.out_channels == 48
    assert model.unet.config.sample_size == 16
    n = sum(p.numel() for p in model.parameters())
    assert 1.8e6 < n < 2.3e6  # a float16 checkpoint under 5 MiB
    # level 0 must be at least as wide as one folded image (48 channels), or the output conv
    # cannot represent every 4x4 patch: the eps-prediction 32-channel net failed to overfit one pair
    assert model.unet.config.block_out_channels[0] >= GeneratorConfig().channels
    assert model.config.prediction_type == 'sample'


def test_forward_shape_and_folding(tiny_config):
    model = SubgoalGenerator(tiny_config)
    x = inputs(tiny_config)
    eps = model(**x)
    assert eps.shape == (2, 3, 16, 16) and torch.isfinite(eps).all()
    eps.square().mean().backward()
    assert model.progress.gru.weight_ih_l0.grad.abs().sum() > 0  # progress reaches the output
    assert model.text_proj.weight.grad.abs().sum() > 0  # text reaches the output


def test_history_past_its_length_is_ignored_and_progress_matters(tiny_config):
    model = SubgoalGenerator(tiny_config).eval()
    x = inputs(tiny_config)
    x['history_len'] = torch.tensor([2, 1])
    base = model(**x)
    padded = dict(x, history=x['history'].clone())
    padded['history'][:, 2:] = 99.0  # beyond every length
    assert torch.equal(model(**padded), base)
    other = dict(x, history=x['history'] + 1.0)
    assert not torch.allclose(model(**other), base)


def test_bad_inputs_name_the_shapes(tiny_config):
    model = SubgoalGenerator(tiny_config)
    x = inputs(tiny_config)
    with pytest.raises(ValueError, match='text_tokens'):
        model(**dict(x, text_tokens=torch.zeros(2, 5, 7)))
    with pytest.raises(ValueError, match='history_len'):
        model(**dict(x, history_len=torch.tensor([4, 1])))


@pytest.mark.parametrize('change, field', [
    (dict(attention_levels=(True,)), 'attention_levels'),
    (dict(fold=0), 'fold'),
    (dict(image_size=18), 'image_size'),  # not divisible by fold 4
    (dict(image_size=20), 'image_size'),  # folded grid 5 cannot halve for 2 levels
    (dict(heads=3), 'block_out_channels'),
    (dict(norm_num_groups=32), 'block_out_channels'),
    (dict(beta_schedule='cosine'), 'beta_schedule'),
    (dict(gru_layers=0), 'gru_layers'),
])
def test_config_validation_names_the_field(tiny_config, change, field):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(tiny_config, **change)


@pytest.mark.parametrize('fold', [4, 2])
def test_save_load_is_bit_exact(tiny_config, tmp_path, fold):
    tiny_config = dataclasses.replace(tiny_config, fold=fold)
    torch.manual_seed(1)
    model = SubgoalGenerator(tiny_config).eval()
    with torch.no_grad():  # move weights off their init (zero-initialised conv_out etc.)
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    x = inputs(tiny_config)
    save_generator(tmp_path / 'gen', model)
    loaded = load_generator(tmp_path / 'gen')
    assert loaded.config == tiny_config and not loaded.training
    with torch.no_grad():
        assert torch.equal(loaded(**x), model(**x))
    for (k, a), (_, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), k


def test_load_rejects_another_kind(tiny_config, tmp_path):
    from taksie_learning import checkpoint

    @dataclasses.dataclass
    class Other:
        x: int = 1
    checkpoint.save(tmp_path / 'o', Other(), torch.nn.Linear(1, 1))
    with pytest.raises(CheckpointError, match='kind'):
        load_generator(tmp_path / 'o')


def test_condition_dropout_rates_and_exclusive_cases():
    b, l, d = 20000, 4, 3
    tokens, mask = torch.ones(b, l, d), torch.ones(b, l, dtype=torch.bool)
    current = torch.ones(b, 3, 2, 2)
    null_t, null_m = torch.full((l, d), -1.0), torch.tensor([True, False, False, False])
    out = condition_dropout(tokens, mask, current, null_t, null_m, p=0.05,
                            generator=torch.Generator().manual_seed(0))
    text_only = out.text_dropped & ~out.image_dropped
    both = out.text_dropped & out.image_dropped
    image_only = ~out.text_dropped & out.image_dropped
    for case in (text_only, both, image_only):
        assert abs(case.float().mean().item() - 0.05) < 0.01
    assert torch.equal(out.text_tokens[out.text_dropped], null_t.expand(int(out.text_dropped.sum()), l, d))
    assert torch.equal(out.text_mask[out.text_dropped][0], null_m)
    assert (out.current[out.image_dropped] == 0).all() and (out.current[~out.image_dropped] == 1).all()
    assert (out.text_tokens[~out.text_dropped] == 1).all()
    with pytest.raises(ValueError, match='null_tokens'):
        condition_dropout(tokens, mask, current, torch.zeros(l, d + 1), null_m)


def test_image_conversion_round_trip():
    img = torch.randint(0, 256, (2, 8, 8, 3), dtype=torch.uint8)
    x = images_to_tensor(img)
    assert x.shape == (2, 3, 8, 8) and x.min() >= -1 and x.max() <= 1
    assert torch.equal(tensor_to_images(x), img)
