"""DDIM sampling with three-way guidance, on a tiny model and on stub eps functions."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from taksie_generator.model import PREDICTION_TYPES, SubgoalGenerator, load_generator, save_generator
from taksie_generator.sampling import (CHANGE_THRESHOLD, change_weights, combine_guidance, diffusion_loss,
                                       make_scheduler, negative_prompt, sample)


def conditioning(config, b=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    s = config.image_size
    return dict(current=torch.randint(0, 256, (b, s, s, 3), dtype=torch.uint8, generator=g).numpy(),
                text_tokens=torch.randn(b, 4, config.text_dim, generator=g),
                text_mask=torch.ones(b, 4, dtype=torch.bool),
                negative_tokens=torch.zeros(4, config.text_dim),
                negative_mask=torch.tensor([True, True, False, False]),
                history=torch.randn(b, 2, config.feature_dim, generator=g),
                history_len=torch.tensor([2, 1])[:b])


def test_combine_guidance_formula():
    e0, ei, ec = torch.tensor([1.0]), torch.tensor([3.0]), torch.tensor([10.0])
    out = combine_guidance(e0, ei, ec, text_scale=2.5, image_scale=1.5)
    assert out.item() == pytest.approx(1 + 1.5 * (3 - 1) + 2.5 * (10 - 3))
    assert torch.equal(combine_guidance(e0, ei, ec, text_scale=1.0, image_scale=1.0), ec)


class Stub:
    """eps from the conditioning alone: records the three-way batch it is given."""

    def __init__(self):
        self.calls = []

    def __call__(self, x, t, current, tokens, mask, history, history_len):
        self.calls.append((current.clone(), tokens.clone()))
        image_term = current.mean(dim=(1, 2, 3), keepdim=True)
        return 0.1 * x + image_term + tokens.mean(dim=(1, 2))[:, None, None, None]


def test_scales_one_reduce_to_the_conditional_prediction(tiny_config):
    """With s_img = s_txt = 1 the guided sampler equals sampling e(c, I) alone."""
    cond = conditioning(tiny_config)
    sched = make_scheduler(tiny_config)
    stub = Stub()
    guided = sample(stub, sched, **cond, steps=4, text_scale=1.0, image_scale=1.0, seed=3)

    def conditional_only(x, t, current, tokens, mask, history, history_len):
        b = x.shape[0] // 3
        c = slice(2 * b, 3 * b)  # the e(c, I) third of the batch
        e = stub(x[:b], t[:b], current[c], tokens[c], mask[c], history[c], history_len[c])
        return e.repeat(3, 1, 1, 1)
    plain = sample(conditional_only, sched, **cond, steps=4, text_scale=5.0, image_scale=7.0, seed=3)
    assert torch.equal(guided, plain)
    current, tokens = stub.calls[0]  # the batch is [e(n, 0), e(n, I), e(c, I)]
    assert (current[:2] == 0).all() and not (current[2:] == 0).all()
    assert torch.equal(current[2:4], current[4:6])
    assert (tokens[:4] == 0).all() and torch.equal(tokens[4:], cond['text_tokens'])


def test_guidance_changes_the_output(tiny_config):
    cond = conditioning(tiny_config)
    sched = make_scheduler(tiny_config)
    a = sample(Stub(), sched, **cond, steps=3, text_scale=1.0, image_scale=1.0)
    b = sample(Stub(), sched, **cond, steps=3, text_scale=2.5, image_scale=2.5)
    assert not torch.equal(a, b)


@pytest.fixture
def tiny_model(tiny_config):
    """An untrained generator (seeded weights), its conditioning and its scheduler."""
    torch.manual_seed(0)
    return SubgoalGenerator(tiny_config).eval(), conditioning(tiny_config), make_scheduler(tiny_config)


def test_model_sampling_shapes_range_and_determinism(tiny_model):
    model, cond, sched = tiny_model
    a = sample(model, sched, **cond, steps=3, seed=7)
    b = sample(model, sched, **cond, steps=3, seed=torch.Generator().manual_seed(7))
    c = sample(model, sched, **cond, steps=3, seed=8)
    assert a.shape == (2, 16, 16, 3) and a.dtype == torch.uint8
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert int(a.min()) >= 0 and int(a.max()) <= 255 and a.float().std() > 0


def test_eta_adds_seeded_noise_to_every_step(tiny_model):
    model, cond, sched = tiny_model
    plain = sample(model, sched, **cond, steps=3, seed=7)
    noisy = sample(model, sched, **cond, steps=3, seed=7, eta=1.0)
    assert torch.equal(plain, sample(model, sched, **cond, steps=3, seed=7, eta=0.0))
    assert not torch.equal(plain, noisy)  # same initial noise, the steps' noise differs
    assert torch.equal(noisy, sample(model, sched, **cond, steps=3, seed=7, eta=1.0))  # drawn from the seed
    assert not torch.equal(noisy, sample(model, sched, **cond, steps=3, seed=8, eta=1.0))
    for bad in (-0.1, 1.5, float('nan')):
        with pytest.raises(ValueError, match='eta'):
            sample(model, sched, **cond, steps=2, eta=bad)


def test_sample_rejects_mismatched_negative(tiny_config):
    cond = conditioning(tiny_config)
    cond['negative_tokens'] = torch.zeros(3, tiny_config.text_dim)
    with pytest.raises(ValueError, match='negative_tokens'):
        sample(Stub(), make_scheduler(tiny_config), **cond, steps=2)


@pytest.mark.parametrize('kind', PREDICTION_TYPES)
def test_diffusion_loss_trains(tiny_config, kind):
    tiny_config = replace(tiny_config, prediction_type=kind)
    torch.manual_seed(0)
    model = SubgoalGenerator(tiny_config)
    sched = make_scheduler(tiny_config)
    cond = conditioning(tiny_config)
    from taksie_generator.model import images_to_tensor
    current = images_to_tensor(cond['current'])
    target = current.flip(-1)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(30):
        loss = diffusion_loss(model, sched, target, current, cond['text_tokens'], cond['text_mask'],
                              cond['history'], cond['history_len'], generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.isfinite(losses).all()
    assert np.mean(losses[-10:]) < np.mean(losses[:10])


def test_change_weights_mark_the_pixels_the_subgoal_changes():
    current = torch.zeros(2, 3, 8, 8)
    target = current.clone()
    target[0, 1, 2:4, 5:7] = 2 * CHANGE_THRESHOLD  # one channel is enough
    target[1, :, 0, 0] = CHANGE_THRESHOLD / 2  # below the threshold: unchanged
    w = change_weights(target, current, 3.0, 8)
    assert w.shape == (2, 1, 8, 8)
    assert torch.equal(w[0, 0, 2:4, 5:7], torch.full((2, 2), 4.0)) and w[0].sum() == 64 + 3 * 4
    assert torch.equal(w[1], torch.ones(1, 8, 8))
    small = change_weights(target, current, 3.0, 4)  # a latent space at a quarter of the pixels
    assert small.shape == (2, 1, 4, 4) and torch.isclose(small[0].mean(), w[0].mean())


def test_the_weighted_loss_is_the_plain_mean_under_uniform_weights_and_follows_the_weights(tiny_config):
    model = SubgoalGenerator(tiny_config)
    sched = make_scheduler(tiny_config)
    cond = conditioning(tiny_config)
    from taksie_generator.model import images_to_tensor
    current = images_to_tensor(cond['current'])
    args = (model, sched, current.flip(-1), current, cond['text_tokens'], cond['text_mask'], cond['history'],
            cond['history_len'])

    def loss(weights=None):
        with torch.no_grad():
            return diffusion_loss(*args, generator=torch.Generator().manual_seed(0), weights=weights)

    s = tiny_config.image_size
    assert torch.isclose(loss(torch.full((2, 1, s, s), 5.0)), loss())
    left = torch.zeros(2, 1, s, s)
    left[..., : s // 2] = 1.0
    assert not torch.isclose(loss(left), loss())


@pytest.mark.parametrize('kind', ['v_prediction', 'epsilon'])
def test_an_objective_round_trips_through_its_checkpoint(tiny_config, kind, tmp_path):
    """A model trained to predict velocity (or noise) is loaded as one: its scheduler reads the
    network's output as that, and samples are the saved model's."""
    torch.manual_seed(2)
    model = SubgoalGenerator(replace(tiny_config, prediction_type=kind)).eval()
    with torch.no_grad():  # off the zero-initialised output layer
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    save_generator(tmp_path / 'gen', model)
    loaded = load_generator(tmp_path / 'gen')
    assert loaded.config.prediction_type == kind
    assert make_scheduler(loaded.config).config.prediction_type == kind
    c = conditioning(tiny_config)
    made = [sample(m, make_scheduler(m.config), c['current'], c['text_tokens'], c['text_mask'], c['negative_tokens'],
                   c['negative_mask'], c['history'], c['history_len'], steps=3, seed=4) for m in (model, loaded)]
    assert torch.equal(made[0], made[1])
    read_as_image = sample(loaded, make_scheduler(replace(loaded.config, prediction_type='sample')), c['current'],
                           c['text_tokens'], c['text_mask'], c['negative_tokens'], c['negative_mask'], c['history'],
                           c['history_len'], steps=3, seed=4)
    assert not torch.equal(made[0], read_as_image)


@pytest.mark.parametrize('command, negative', [
    ('push the red block to the left', 'push the red block to the right'),
    ('open the drawer', 'close the drawer'),
    ('turn on the lightbulb', 'turn off the lightbulb'),
    ('unstack the blocks', 'stack the blocks'),
    ('lift the red block', ''),
    ('place the block on the table', ''),
    ('push the block into the drawer', ''),
    ('rotate the blue block', ''),
])
def test_negative_prompt(command, negative):
    assert negative_prompt(command) == negative
