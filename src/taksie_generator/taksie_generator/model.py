"""The subgoal generator network: an InstructPix2Pix-style conditional UNet in folded pixel space.

Shapes: ``B`` batch, ``H = W = image_size``, ``f = fold``, ``L`` text tokens, ``D`` text dim,
``K`` history frames, ``F`` feature dim of the progress representation ``M``.

- Images are RGB in [-1, 1], ``(B, 3, H, W)``. ``pixel_unshuffle(x, f)`` folds them exactly and
  invertibly into ``(B, 3 f^2, H/f, W/f)`` (48 x 16 x 16 at 64 px, fold 4): pixel-space diffusion at
  the cost of a 16 x 16 UNet, with no VAE to train (on this CPU a batch-32 training step of such a
  UNet took 0.29 s, against 5.3 s for the same UNet on the 64 x 64 pixels).
- UNet input = concat(folded noisy target, folded current image) on channels (InstructPix2Pix),
  output = the folded noise prediction, unfolded back with ``pixel_shuffle``.
- Language: token sequence ``(B, L, D)`` -> Linear -> ``(B, L, cross_attention_dim)`` cross-attention
  context, with its padding mask.
- Progress: a GRU over the ``M`` features of the history frames ``(B, K, F)``; ``h[-1]`` -> Linear ->
  ReLU is the UNet's class embedding (``class_embed_type='projection'``), which the UNet passes
  through a timestep-style MLP and adds to the timestep embedding (docs/algorithm.md).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import torch
from diffusers import UNet2DConditionModel
from torch import nn
from torch.nn import functional as F

from taksie_learning import checkpoint

BETA_SCHEDULES = ('linear', 'scaled_linear', 'squaredcos_cap_v2')
PREDICTION_TYPES = ('epsilon', 'v_prediction', 'sample')


@dataclass(frozen=True)
class GeneratorConfig:
    """Everything :class:`SubgoalGenerator` is built from (saved as the checkpoint's config.json).

    Defaults are the CPU configuration (16 x 16 folded grid, attention at the lowest
    level) with level 0 widened to 48 channels (the 48 folded image channels), 64 below, and image
    (x0) prediction: 2.0 M parameters, a 3.9 MiB float16 checkpoint.
    """

    KIND: ClassVar[str] = 'taksie_generator.subgoal_generator'
    VERSION: ClassVar[int] = 1

    image_size: int = 64  # H = W of input and output images
    fold: int = 4  # pixel_unshuffle factor: the UNet runs at image_size / fold
    block_out_channels: tuple[int, ...] = (48, 64, 64)  # level 0 at least 3 fold^2 (see README)
    layers_per_block: int = 1
    attention_levels: tuple[bool, ...] = (False, False, True)  # cross-attention per level (mid block always)
    heads: int = 4  # attention heads in every cross-attention block
    norm_num_groups: int = 16  # GroupNorm groups; must divide every block's channels
    text_dim: int = 384  # D of the text encoder's tokens (MiniLM-L6: 384)
    cross_attention_dim: int = 128  # text tokens are projected to this width
    feature_dim: int = 128  # F: embedding size of the progress representation M
    progress_dim: int = 128  # GRU hidden size (= the progress embedding fed to the UNet)
    gru_layers: int = 2
    max_history: int = 8  # the GRU reads at most the last this-many generation points
    num_train_timesteps: int = 1000  # diffusion schedule the model is trained under
    beta_schedule: str = 'squaredcos_cap_v2'
    prediction_type: str = 'sample'  # what the UNet predicts: 'epsilon', 'v_prediction' or the image
    # The large configuration: a local diffusers Stable Diffusion 1.5 or InstructPix2Pix directory
    # (unet/, vae/; the text encoder is read from it with taksie_learning.text.CLIPText). The UNet's
    # architecture then comes from unet/config.json: fold, block_out_channels, layers_per_block,
    # attention_levels, heads, norm_num_groups and cross_attention_dim are not used.
    pretrained: str = ''

    def __post_init__(self) -> None:
        for name in ('image_size', 'fold', 'layers_per_block', 'heads', 'norm_num_groups', 'text_dim',
                     'cross_attention_dim', 'feature_dim', 'progress_dim', 'gru_layers', 'max_history',
                     'num_train_timesteps'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f'{name}: must be a positive int, got {value!r}')
        if not self.block_out_channels:
            raise ValueError('block_out_channels: must name at least one level')
        if len(self.attention_levels) != len(self.block_out_channels):
            raise ValueError(f'attention_levels: {len(self.attention_levels)} entries but '
                             f'block_out_channels has {len(self.block_out_channels)} levels')
        for ch in self.block_out_channels:
            if isinstance(ch, bool) or not isinstance(ch, int) or ch < 1:
                raise ValueError(f'block_out_channels: {ch!r} is not a positive int')
            if ch % self.norm_num_groups:
                raise ValueError(f'block_out_channels: {ch} is not divisible by '
                                 f'norm_num_groups {self.norm_num_groups}')
            if ch % self.heads:
                raise ValueError(f'block_out_channels: {ch} is not divisible by heads {self.heads}')
        if self.beta_schedule not in BETA_SCHEDULES:
            raise ValueError(f'beta_schedule: {self.beta_schedule!r} is not one of {BETA_SCHEDULES}')
        if self.prediction_type not in PREDICTION_TYPES:
            raise ValueError(f'prediction_type: {self.prediction_type!r} is not one of {PREDICTION_TYPES}')
        if self.pretrained:
            if self.image_size % 8:
                raise ValueError(f'image_size: {self.image_size} is not divisible by 8, the VAE\'s factor')
            return
        if self.fold < 1:
            raise ValueError(f'fold: {self.fold} must be at least 1')
        if self.image_size % self.fold:
            raise ValueError(f'image_size: {self.image_size} is not divisible by fold {self.fold}')
        grid, down = self.image_size // self.fold, 2 ** (len(self.block_out_channels) - 1)
        if grid % down:
            raise ValueError(f'image_size: the folded grid {grid} is not divisible by {down}, '
                             f'the downsampling of {len(self.block_out_channels)} levels')

    @property
    def channels(self) -> int:
        """Channels of one folded RGB image: ``3 * fold**2``."""
        return 3 * self.fold ** 2


class ProgressEncoder(nn.Module):
    """GRU over history features ``(B, K, F)`` with lengths ``(B,)`` -> ``(B, progress_dim)``.

    Frames past ``history_len`` are ignored (packed sequence); a history of length 0 gives the
    embedding of a zero hidden state.
    """

    def __init__(self, feature_dim: int, hidden: int, layers: int) -> None:
        super().__init__()
        self.gru = nn.GRU(feature_dim, hidden, num_layers=layers, batch_first=True)
        self.out = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU())

    def forward(self, history: torch.Tensor, history_len: torch.Tensor) -> torch.Tensor:
        lengths = history_len.to('cpu', torch.long)
        packed = nn.utils.rnn.pack_padded_sequence(history, lengths.clamp(min=1), batch_first=True,
                                                   enforce_sorted=False)
        _, h = self.gru(packed)
        last = h[-1] * (lengths > 0).to(h.device, h.dtype).unsqueeze(-1)
        return self.out(last)


class SubgoalGenerator(nn.Module):
    """Denoising network ``forward(noisy_target, t, current, text_tokens, text_mask, history,
    history_len)`` in its diffusion space (:meth:`encode` / :meth:`decode` map images there and
    back): the images themselves for the folded-pixel model, the VAE's scaled latents for the
    pretrained (Stable Diffusion / InstructPix2Pix) one."""

    def __init__(self, config: GeneratorConfig) -> None:
        super().__init__()
        self.config = c = config
        self.vae = None
        if c.pretrained:
            self.unet, self.vae = pretrained_unet(c.pretrained, c.progress_dim), pretrained_vae(c.pretrained)
            width = self.unet.config.cross_attention_dim
            if c.text_dim != width:
                raise ValueError(f'text_dim: {c.text_dim}, but the pretrained UNet attends to {width}-d '
                                 f'tokens (its CLIP text encoder\'s width)')
            self.text_proj = nn.Identity()  # CLIP tokens go to cross-attention as in Stable Diffusion
        else:
            down = tuple('CrossAttnDownBlock2D' if a else 'DownBlock2D' for a in c.attention_levels)
            up = tuple('CrossAttnUpBlock2D' if a else 'UpBlock2D' for a in reversed(c.attention_levels))
            self.unet = UNet2DConditionModel(
                sample_size=c.image_size // c.fold,
                in_channels=2 * c.channels,
                out_channels=c.channels,
                down_block_types=down,
                up_block_types=up,
                mid_block_type='UNetMidBlock2DCrossAttn',
                block_out_channels=tuple(c.block_out_channels),
                layers_per_block=c.layers_per_block,
                norm_num_groups=c.norm_num_groups,
                cross_attention_dim=c.cross_attention_dim,
                attention_head_dim=c.heads,  # diffusers' (mis)name for the number of heads
                class_embed_type='projection',
                projection_class_embeddings_input_dim=c.progress_dim,
            )
            self.text_proj = nn.Linear(c.text_dim, c.cross_attention_dim)
        self.progress = ProgressEncoder(c.feature_dim, c.progress_dim, c.gru_layers)

    @property
    def space_shape(self) -> tuple[int, int, int]:
        """(C, h, w) of one sample in the diffusion space."""
        s = self.config.image_size
        if self.vae is None:
            return (3, s, s)
        f = 2 ** (len(self.vae.config.block_out_channels) - 1)
        return (self.vae.config.latent_channels, s // f, s // f)

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """Images ``(B, 3, S, S)`` in [-1, 1] -> the diffusion space."""
        if self.vae is None:
            return images
        with torch.no_grad():
            return self.vae.encode(images).latent_dist.mode() * self.vae.config.scaling_factor

    def decode(self, x: torch.Tensor) -> torch.Tensor:
        """The diffusion space -> images ``(B, 3, S, S)`` (about [-1, 1])."""
        if self.vae is None:
            return x
        with torch.no_grad():
            return self.vae.decode(x / self.vae.config.scaling_factor).sample

    def check_inputs(self, noisy_target: torch.Tensor, current: torch.Tensor, text_tokens: torch.Tensor,
                     text_mask: torch.Tensor, history: torch.Tensor, history_len: torch.Tensor) -> None:
        c = self.config
        space = self.space_shape
        b = noisy_target.shape[0]
        if noisy_target.dim() != 4 or tuple(noisy_target.shape[1:]) != space:
            raise ValueError(f'noisy_target has shape {tuple(noisy_target.shape)}, expected (B, *{space})')
        if tuple(current.shape) != tuple(noisy_target.shape):
            raise ValueError(f'current has shape {tuple(current.shape)}, '
                             f'noisy_target {tuple(noisy_target.shape)}')
        if text_tokens.dim() != 3 or text_tokens.shape[0] != b or text_tokens.shape[2] != c.text_dim:
            raise ValueError(f'text_tokens has shape {tuple(text_tokens.shape)}, '
                             f'expected ({b}, L, {c.text_dim})')
        if tuple(text_mask.shape) != tuple(text_tokens.shape[:2]):
            raise ValueError(f'text_mask has shape {tuple(text_mask.shape)}, '
                             f'text_tokens {tuple(text_tokens.shape)}')
        if history.dim() != 3 or history.shape[0] != b or history.shape[2] != c.feature_dim:
            raise ValueError(f'history has shape {tuple(history.shape)}, expected ({b}, K, {c.feature_dim})')
        if tuple(history_len.shape) != (b,):
            raise ValueError(f'history_len has shape {tuple(history_len.shape)}, expected ({b},)')
        if history_len.numel() and (int(history_len.min()) < 0 or int(history_len.max()) > history.shape[1]):
            raise ValueError(f'history_len must lie in [0, {history.shape[1]}], got {history_len.tolist()}')

    def forward(self, noisy_target: torch.Tensor, t: torch.Tensor | int, current: torch.Tensor,
                text_tokens: torch.Tensor, text_mask: torch.Tensor, history: torch.Tensor,
                history_len: torch.Tensor) -> torch.Tensor:
        self.check_inputs(noisy_target, current, text_tokens, text_mask, history, history_len)
        folded = self.vae is None
        f = self.config.fold
        if folded:
            x = torch.cat([F.pixel_unshuffle(noisy_target, f), F.pixel_unshuffle(current, f)], dim=1)
        else:
            x = torch.cat([noisy_target, current], dim=1)
        t = torch.as_tensor(t, device=x.device)
        if t.dim() == 0:
            t = t.expand(x.shape[0])
        context = self.text_proj(text_tokens)
        progress = self.progress(history, history_len)
        out = self.unet(x, t, encoder_hidden_states=context, class_labels=progress,
                        encoder_attention_mask=text_mask.to(context.dtype), return_dict=False)[0]
        return F.pixel_shuffle(out, f) if folded else out


def _pretrained_dir(root: str | os.PathLike[str], sub: str) -> Path:
    path = Path(root) / sub
    if not (path / 'config.json').is_file():
        raise FileNotFoundError(f'pretrained: no {sub}/config.json in {root} '
                                f'(expected a diffusers Stable Diffusion / InstructPix2Pix directory)')
    return path


def pretrained_unet(root: str | os.PathLike[str], progress_dim: int) -> UNet2DConditionModel:
    """The UNet of a local Stable Diffusion 1.5 or InstructPix2Pix directory, made image-conditioned
    and progress-conditioned.

    A 4-channel (text-to-image) UNet gets 4 more input channels for the current image's latent,
    their weights zero (InstructPix2Pix's initialisation, so it starts as the pretrained model);
    an 8-channel InstructPix2Pix UNet is kept as is. The progress embedding enters as a new
    ``class_embed_type='projection'`` class embedding (added to the timestep embedding), initialised
    to zero output so that it, too, starts without effect.
    """
    base = UNet2DConditionModel.from_pretrained(str(_pretrained_dir(root, 'unet')), local_files_only=True)
    latent = base.config.out_channels
    if base.config.in_channels not in (latent, 2 * latent):
        raise ValueError(f'pretrained: a UNet with {base.config.in_channels} input channels is neither '
                         f'text-to-image ({latent}) nor InstructPix2Pix ({2 * latent})')
    config = dict(base.config)
    config.update(in_channels=2 * latent, class_embed_type='projection',
                  projection_class_embeddings_input_dim=progress_dim)
    unet = UNet2DConditionModel.from_config(config)
    state = base.state_dict()
    if base.config.in_channels == latent:
        w = state['conv_in.weight']
        state['conv_in.weight'] = torch.cat([w, torch.zeros_like(w)], dim=1)
    missing, unexpected = unet.load_state_dict(state, strict=False)
    if unexpected or any(not k.startswith('class_embedding.') for k in missing):
        raise ValueError(f'pretrained: the UNet does not match its config (missing {missing}, '
                         f'unexpected {unexpected})')
    nn.init.zeros_(unet.class_embedding.linear_2.weight)
    nn.init.zeros_(unet.class_embedding.linear_2.bias)
    return unet


def pretrained_vae(root: str | os.PathLike[str]):
    """The frozen VAE of a local Stable Diffusion directory."""
    from diffusers import AutoencoderKL

    vae = AutoencoderKL.from_pretrained(str(_pretrained_dir(root, 'vae')), local_files_only=True)
    vae.requires_grad_(False)
    return vae.eval()


def build_generator(config: GeneratorConfig) -> SubgoalGenerator:
    return SubgoalGenerator(config)


def save_generator(directory: str | os.PathLike[str], model: SubgoalGenerator, *, half: bool = False) -> Path:
    """Write ``model`` as a checkpoint directory (config.json + model.safetensors); ``half``
    stores the parameters as float16 (the published checkpoint; resumable runs keep float32)."""
    return checkpoint.save(directory, model.config, model, half=half)


def load_generator(directory: str | os.PathLike[str]) -> SubgoalGenerator:
    """Read a directory written by :func:`save_generator`; the model is in eval mode."""
    _, model = checkpoint.load(directory, GeneratorConfig, build_generator)
    return model


# --- training helpers ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Dropped:
    """Conditioning after :func:`condition_dropout`, plus which samples lost what (bool ``(B,)``)."""

    text_tokens: torch.Tensor
    text_mask: torch.Tensor
    current: torch.Tensor
    text_dropped: torch.Tensor
    image_dropped: torch.Tensor


def condition_dropout(text_tokens: torch.Tensor, text_mask: torch.Tensor, current: torch.Tensor,
                      null_tokens: torch.Tensor, null_mask: torch.Tensor, *, p: float = 0.05,
                      generator: torch.Generator | None = None) -> Dropped:
    """InstructPix2Pix conditioning dropout: with probability ``p`` each a sample drops its text,
    its text and image, or its image (the three cases are exclusive).

    A dropped text becomes the empty prompt's tokens ``null_tokens (L, D)`` / ``null_mask (L,)``
    (encode ``['']``); a dropped image becomes zeros (the zero image of the three-way guidance).
    """
    if not 0.0 <= p <= 1.0 / 3.0:
        raise ValueError(f'p: must lie in [0, 1/3], got {p}')
    if tuple(null_tokens.shape) != tuple(text_tokens.shape[1:]):
        raise ValueError(f'null_tokens has shape {tuple(null_tokens.shape)}, '
                         f'text tokens per sample {tuple(text_tokens.shape[1:])}')
    if tuple(null_mask.shape) != tuple(text_mask.shape[1:]):
        raise ValueError(f'null_mask has shape {tuple(null_mask.shape)}, '
                         f'text mask per sample {tuple(text_mask.shape[1:])}')
    b = text_tokens.shape[0]
    u = torch.rand(b, generator=generator).to(text_tokens.device)
    drop_text = u < 2 * p  # [0, p): text only; [p, 2p): text and image
    drop_image = (u >= p) & (u < 3 * p)  # [p, 2p): both; [2p, 3p): image only
    tokens = torch.where(drop_text[:, None, None], null_tokens.to(text_tokens), text_tokens)
    mask = torch.where(drop_text[:, None], null_mask.to(text_mask), text_mask)
    image = torch.where(drop_image[:, None, None, None], torch.zeros_like(current), current)
    return Dropped(tokens, mask, image, drop_text, drop_image)


def images_to_tensor(images) -> torch.Tensor:
    """uint8 ``(B, H, W, 3)`` (numpy or torch) -> float32 ``(B, 3, H, W)`` in [-1, 1]."""
    x = torch.as_tensor(images)
    if x.dtype != torch.uint8 or x.dim() != 4 or x.shape[-1] != 3:
        raise ValueError(f'images must be uint8 (B, H, W, 3), got {x.dtype} {tuple(x.shape)}')
    return x.permute(0, 3, 1, 2).float().div(127.5).sub(1.0).contiguous()


def tensor_to_images(x: torch.Tensor) -> torch.Tensor:
    """float ``(B, 3, H, W)`` in [-1, 1] (clipped) -> uint8 ``(B, H, W, 3)``."""
    return ((x.clamp(-1, 1) + 1) * 127.5).round().to(torch.uint8).permute(0, 2, 3, 1).contiguous()

