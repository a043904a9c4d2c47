"""The large configuration's loading code, on a tiny Stable-Diffusion-layout directory made here."""
import json

import numpy as np
import pytest
import torch
from diffusers import AutoencoderKL, UNet2DConditionModel
from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

from taksie_generator.core import SamplingConfig, SubgoalPlanner, text_encoder_for
from taksie_generator.model import GeneratorConfig, load_generator, save_generator, SubgoalGenerator
from taksie_generator.sampling import diffusion_loss, make_scheduler
from taksie_learning.representation import EncoderConfig, build_encoder


def tiny_sd(root, in_channels=4):
    torch.manual_seed(0)
    UNet2DConditionModel(sample_size=4, in_channels=in_channels, out_channels=4, layers_per_block=1,
                         block_out_channels=(32, 32), down_block_types=('CrossAttnDownBlock2D', 'DownBlock2D'),
                         up_block_types=('UpBlock2D', 'CrossAttnUpBlock2D'), cross_attention_dim=16,
                         attention_head_dim=2, norm_num_groups=8).save_pretrained(root / 'unet')
    AutoencoderKL(in_channels=3, out_channels=3, latent_channels=4, block_out_channels=(8, 16),
                  down_block_types=('DownEncoderBlock2D',) * 2, up_block_types=('UpDecoderBlock2D',) * 2,
                  norm_num_groups=8, sample_size=16).save_pretrained(root / 'vae')
    (root / 'tokenizer').mkdir()
    letters = [chr(c) for c in range(ord('a'), ord('z') + 1)]
    vocab = {t: i for i, t in enumerate(letters + [c + '</w>' for c in letters] + ['<|startoftext|>', '<|endoftext|>'])}
    (root / 'tokenizer' / 'vocab.json').write_text(json.dumps(vocab))
    (root / 'tokenizer' / 'merges.txt').write_text('#version: 0.2\n')
    CLIPTokenizer(str(root / 'tokenizer' / 'vocab.json'), str(root / 'tokenizer' / 'merges.txt'),
                  model_max_length=8).save_pretrained(str(root / 'tokenizer'))
    CLIPTextModel(CLIPTextConfig(vocab_size=len(vocab), hidden_size=16, intermediate_size=32, num_hidden_layers=1,
                                 num_attention_heads=2, max_position_embeddings=8,
                                 bos_token_id=vocab['<|startoftext|>'], eos_token_id=vocab['<|endoftext|>'])
                  ).save_pretrained(str(root / 'text_encoder'))
    return root


def config(root):
    return GeneratorConfig(pretrained=str(root), image_size=16, text_dim=16, feature_dim=6, progress_dim=8,
                           gru_layers=1, num_train_timesteps=50)


def test_text_to_image_unet_becomes_image_and_progress_conditioned(tmp_path):
    root = tiny_sd(tmp_path)
    base = UNet2DConditionModel.from_pretrained(str(root / 'unet'))
    model = SubgoalGenerator(config(root))
    w = model.unet.conv_in.weight
    assert w.shape[1] == 8 and torch.equal(w[:, :4], base.conv_in.weight) and not w[:, 4:].any()
    assert torch.equal(model.unet.down_blocks[0].attentions[0].proj_in.weight,
                       base.down_blocks[0].attentions[0].proj_in.weight)
    assert model.space_shape == (4, 8, 8)
    # zero-initialised extra channels and progress: at first the model is the pretrained one
    z, t = torch.randn(2, 4, 8, 8), torch.tensor([3, 30])
    tokens = torch.randn(2, 5, 16)
    mask = torch.ones(2, 5, dtype=torch.bool)
    ours = model(z, t, torch.randn(2, 4, 8, 8), tokens, mask, torch.randn(2, 2, 6), torch.tensor([1, 2]))
    theirs = base(z, t, encoder_hidden_states=tokens, encoder_attention_mask=mask.float()).sample
    assert torch.allclose(ours, theirs, atol=1e-5)


def test_instructpix2pix_unet_loads_as_is_and_trains_samples_and_reloads(tmp_path):
    root = tiny_sd(tmp_path, in_channels=8)
    cfg = config(root)
    model = SubgoalGenerator(cfg)
    base = UNet2DConditionModel.from_pretrained(str(root / 'unet'))
    assert torch.equal(model.unet.conv_in.weight, base.conv_in.weight)
    text = text_encoder_for(cfg)
    assert text.dim == 16
    images = torch.rand(2, 3, 16, 16) * 2 - 1
    tokens, mask = text.encode(['open', 'close'])
    loss = diffusion_loss(model, make_scheduler(cfg), model.encode(images), model.encode(images), tokens, mask,
                          torch.zeros(2, 1, 6), torch.ones(2, dtype=torch.long))
    loss.backward()
    assert model.unet.conv_in.weight.grad is not None
    assert all(p.grad is None for p in model.vae.parameters())  # the VAE stays frozen
    save_generator(tmp_path / 'ckpt', model)
    back = load_generator(tmp_path / 'ckpt')
    for (k, a), (_, b) in zip(model.state_dict().items(), back.state_dict().items()):
        assert torch.equal(a, b), k
    encoder = build_encoder(EncoderConfig(kind='tcn', dim=6, width=8, input_size=32), random_init=True)
    planner = SubgoalPlanner(back, encoder, text, SamplingConfig(steps=2))
    planner.begin('open')
    frame = np.random.default_rng(0).integers(0, 256, (20, 20, 3), dtype=np.uint8)
    first = planner.next(frame).image
    assert first.shape == (16, 16, 3) and first.dtype == np.uint8


def test_a_directory_without_a_unet_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match='unet/config.json'):
        SubgoalGenerator(config(tmp_path))
    with pytest.raises(ValueError, match='divisible by 8'):
        GeneratorConfig(pretrained=str(tmp_path), image_size=20)
