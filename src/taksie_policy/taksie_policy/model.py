"""The goal-conditioned diffusion policy (D-GCBC) and its language-conditioned twin (D-LCBC).

Shapes: ``B`` batch, ``S`` image size, ``C = chunk`` actions of ``A = 7`` numbers each
(TCP position change 3 m, rotation change 3 rad as a rotation vector, gripper +1 open / -1 close;
`taksie_learning.episodes`).

- Observation: the current frame, the goal image (``goal='image'``) stacked on channels, and two
  coordinate channels (as the release) -> a conv encoder (stride-2 conv + GroupNorm + SiLU per
  level) -> flatten -> Linear -> ``embed_dim`` (with ``project_rank`` R > 0 through an R-wide
  linear bottleneck: :func:`with_low_rank_projections` makes one from a trained full
  projection by a truncated SVD, for a checkpoint about 40 % smaller). With ``wrist_size`` > 0 the hand camera's frame
  (``wrist_size`` px, no goal: goals stay images of the static camera) goes through a conv encoder
  of its own and is projected and added. With ``goal='language'`` the encoder sees only the
  frame and the instruction's pooled sentence embedding (``text_dim``) is projected and added.
  With ``state_dim`` > 0 the robot state (:func:`taksie_policy.data.robot_state`: the 7 arm joint
  positions and the gripper width, with 14 also the TCP's motion over the last control step), normalised, is projected and added too.
- Diffusion head: 3 residual MLP blocks of ``hidden`` units over (sinusoidal time embedding,
  observation embedding, noisy normalised action chunk) -> the noise of the chunk (DDPM training,
  DDIM sampling with diffusers' schedulers).
- Objective (``objective``): ``'diffusion'`` as above, or ``'regression'``: the same network with a
  zero chunk and time 0 as its input, trained by an L1 loss to output the normalised chunk itself
  (ACT's deterministic chunk regression) and run in one forward pass.
- Normalisation: motion dimensions and the robot state by the training set's mean / std, stored
  as buffers inside the checkpoint; the gripper command stays in {-1, +1}.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from diffusers import DDIMScheduler, DDPMScheduler
from torch import nn
from torch.nn import functional as F

from taksie_common import contract
from taksie_learning import checkpoint

from .data import STATE_DIMS

GOALS = ('image', 'language')
OBJECTIVES = ('diffusion', 'regression')
ACTION_DIM = 7


@dataclass(frozen=True)
class PolicyConfig:
    """Everything :class:`DiffusionPolicy` is built from (saved as the checkpoint's config.json)."""

    KIND: ClassVar[str] = 'taksie_policy.diffusion_policy'
    VERSION: ClassVar[int] = 1

    goal: str = 'image'  # 'image': D-GCBC (TaKSIE's policy); 'language': D-LCBC baseline
    image_size: int = 64
    channels: tuple[int, ...] = (32, 64, 128, 256)  # one stride-2 conv level each
    groups: int = 8  # GroupNorm groups
    embed_dim: int = 256
    text_dim: int = 384  # pooled sentence embedding (MiniLM-L6), language goals only
    state_dim: int = 0  # robot state input: 0 none, 8 = 7 arm joints + gripper width, 14 = and the TCP's last motion
    wrist_size: int = 0  # hand camera input: 0 none, else its image size (px)
    project_rank: int = 0  # 0: camera features -> embed_dim by one Linear; R: through R numbers
    control_rate: float = contract.CONTROL_RATE  # Hz the actions were labelled at; the node must run at it
    chunk: int = 4  # actions predicted per step
    hidden: int = 256
    blocks: int = 3
    film: bool = False  # condition every head block on the observation (FiLM), not only its input
    time_dim: int = 64
    num_train_timesteps: int = 100
    inference_steps: int = 10
    objective: str = 'diffusion'  # 'diffusion': DDPM noise loss, DDIM sampling; 'regression': L1 on the chunk

    def __post_init__(self) -> None:
        if self.goal not in GOALS:
            raise ValueError(f'goal: {self.goal!r} is not one of {GOALS}')
        if self.objective not in OBJECTIVES:
            raise ValueError(f'objective: {self.objective!r} is not one of {OBJECTIVES}')
        for name in ('image_size', 'groups', 'embed_dim', 'text_dim', 'chunk', 'hidden', 'blocks',
                     'time_dim', 'num_train_timesteps', 'inference_steps'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f'{name}: must be a positive int, got {value!r}')
        for name in ('state_dim', 'wrist_size', 'project_rank'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f'{name}: must be an int >= 0, got {value!r}')
        if self.state_dim not in STATE_DIMS:
            raise ValueError(f'state_dim: must be one of {STATE_DIMS}, got {self.state_dim!r}')
        if self.project_rank > self.embed_dim:
            raise ValueError(f'project_rank: {self.project_rank} exceeds embed_dim {self.embed_dim}')
        if self.wrist_size % 2 ** len(self.channels):
            raise ValueError(f'wrist_size: {self.wrist_size} is not divisible by 2^{len(self.channels)}')
        if not (isinstance(self.control_rate, (int, float)) and 0 < self.control_rate <= 1000):
            raise ValueError(f'control_rate: must lie in (0, 1000] Hz, got {self.control_rate!r}')
        if not self.channels or any(ch < 1 or ch % self.groups for ch in self.channels):
            raise ValueError(f'channels: {self.channels} must be positive multiples of groups {self.groups}')
        if self.image_size % 2 ** len(self.channels):
            raise ValueError(f'image_size: {self.image_size} is not divisible by 2^{len(self.channels)}')
        if self.inference_steps > self.num_train_timesteps:
            raise ValueError(f'inference_steps: {self.inference_steps} exceeds num_train_timesteps '
                             f'{self.num_train_timesteps}')
        if self.time_dim % 2:
            raise ValueError(f'time_dim: must be even, got {self.time_dim}')

    @property
    def in_channels(self) -> int:
        return (6 if self.goal == 'image' else 3) + 2


def sinusoidal(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / half)
    angles = t.float()[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class ResidualBlock(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, width), nn.SiLU(),
                                 nn.Linear(width, width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.net(x)


class FiLMBlock(nn.Module):
    """A residual MLP block whose normalised input is scaled and shifted by the condition (the
    observation and the diffusion time), as Diffusion Policy's conditional blocks are."""

    def __init__(self, width: int, cond: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.film = nn.Linear(cond, 2 * width)
        self.net = nn.Sequential(nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, shift = self.film(cond).chunk(2, dim=-1)
        return x + self.net(self.norm(x) * (1 + scale) + shift)


def conv_encoder(c: PolicyConfig, in_channels: int, size: int) -> tuple[nn.Module, nn.Module]:
    """(stride-2 conv levels of ``c.channels`` -> flatten, the projection to ``c.embed_dim``)
    for ``size`` px inputs; the projection is one Linear, or with ``c.project_rank`` R two: to R
    numbers without a bias, then to ``c.embed_dim``."""
    layers, cin = [], in_channels
    for ch in c.channels:
        layers += [nn.Conv2d(cin, ch, 3, stride=2, padding=1), nn.GroupNorm(c.groups, ch), nn.SiLU()]
        cin = ch
    features = cin * (size // 2 ** len(c.channels)) ** 2
    if c.project_rank:
        project = nn.Sequential(nn.Linear(features, c.project_rank, bias=False),
                                nn.Linear(c.project_rank, c.embed_dim))
    else:
        project = nn.Linear(features, c.embed_dim)
    return nn.Sequential(*layers, nn.Flatten()), project


class DiffusionPolicy(nn.Module):
    """``forward(noisy_chunk (B, C*A), t (B,), obs_embedding (B, E)) -> noise (B, C*A)`` (with the
    regression objective: the normalised chunk, from a zero chunk at t = 0); :meth:`encode` makes
    the observation embedding, :meth:`act` samples whole chunks."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = c = config
        self.encoder, self.project = conv_encoder(c, c.in_channels, c.image_size)
        self.wrist = None
        if c.wrist_size:
            self.wrist, self.wrist_project = conv_encoder(c, 3 + 2, c.wrist_size)
            ys, xs = torch.meshgrid(torch.linspace(-1, 1, c.wrist_size), torch.linspace(-1, 1, c.wrist_size),
                                    indexing='ij')
            self.register_buffer('wrist_coords', torch.stack([xs, ys])[None], persistent=False)
        self.text = nn.Linear(c.text_dim, c.embed_dim) if c.goal == 'language' else None
        self.state = None
        if c.state_dim:
            self.state = nn.Linear(c.state_dim, c.embed_dim)
            self.register_buffer('state_mean', torch.zeros(c.state_dim))
            self.register_buffer('state_std', torch.ones(c.state_dim))
        width = c.chunk * ACTION_DIM
        self.time = nn.Sequential(nn.Linear(c.time_dim, c.hidden), nn.SiLU())
        self.inp = nn.Linear(width + c.embed_dim + c.hidden, c.hidden)
        if c.film:
            self.blocks = nn.ModuleList([FiLMBlock(c.hidden, c.embed_dim + c.hidden) for _ in range(c.blocks)])
        else:
            self.blocks = nn.Sequential(*[ResidualBlock(c.hidden) for _ in range(c.blocks)])
        self.out = nn.Sequential(nn.LayerNorm(c.hidden), nn.Linear(c.hidden, width))
        self.register_buffer('action_mean', torch.zeros(ACTION_DIM))
        self.register_buffer('action_std', torch.ones(ACTION_DIM))
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, c.image_size), torch.linspace(-1, 1, c.image_size),
                                indexing='ij')
        self.register_buffer('coords', torch.stack([xs, ys])[None], persistent=False)

    # --- normalisation -------------------------------------------------------------------------
    def set_statistics(self, actions: np.ndarray, states: np.ndarray | None = None) -> None:
        """Mean / std of the motion dimensions of ``actions (N, 7)`` (the gripper is left as is)
        and, for a model with a state input, of ``states (N, state_dim)``."""
        a = torch.as_tensor(np.asarray(actions, np.float32))
        mean, std = a.mean(0), a.std(0).clamp_min(1e-6)
        mean[-1], std[-1] = 0.0, 1.0
        self.action_mean.copy_(mean)
        self.action_std.copy_(std)
        if self.state is not None:
            if states is None or np.shape(states)[1:] != (self.config.state_dim,):
                raise ValueError(f'states must be (N, {self.config.state_dim}), '
                                 f'got {None if states is None else np.shape(states)}')
            s = torch.as_tensor(np.asarray(states, np.float32))
            self.state_mean.copy_(s.mean(0))
            self.state_std.copy_(s.std(0).clamp_min(1e-3))

    def normalise(self, actions: torch.Tensor) -> torch.Tensor:
        return (actions - self.action_mean) / self.action_std

    def denormalise(self, actions: torch.Tensor) -> torch.Tensor:
        return actions * self.action_std + self.action_mean

    # --- networks -------------------------------------------------------------------------------
    def encode(self, frame: torch.Tensor, goal: torch.Tensor | None = None,
               text: torch.Tensor | None = None, state: torch.Tensor | None = None,
               wrist: torch.Tensor | None = None) -> torch.Tensor:
        """Images float ``(B, 3, S, S)`` in [0, 1] (goal for image goals, text ``(B, text_dim)``
        for language goals, state ``(B, state_dim)`` when the model has a state input, the hand
        camera's frame ``(B, 3, W, W)`` when it has a wrist input) -> ``(B, embed_dim)``."""
        c = self.config
        expect = (3, c.image_size, c.image_size)
        if frame.dim() != 4 or tuple(frame.shape[1:]) != expect:
            raise ValueError(f'frame has shape {tuple(frame.shape)}, expected (B, *{expect})')
        parts = [frame]
        if c.goal == 'image':
            if goal is None or tuple(goal.shape) != tuple(frame.shape):
                raise ValueError(f'goal image must have the shape of the frame {tuple(frame.shape)}, '
                                 f'got {None if goal is None else tuple(goal.shape)}')
            parts.append(goal)
        parts.append(self.coords.expand(frame.shape[0], -1, -1, -1))
        z = self.project(self.encoder(torch.cat(parts, dim=1) * 2 - 1))
        if c.goal == 'language':
            if text is None or tuple(text.shape) != (frame.shape[0], c.text_dim):
                raise ValueError(f'text must be ({frame.shape[0]}, {c.text_dim}), '
                                 f'got {None if text is None else tuple(text.shape)}')
            z = z + self.text(text)
        if self.state is not None:
            if state is None or tuple(state.shape) != (frame.shape[0], c.state_dim):
                raise ValueError(f'state must be ({frame.shape[0]}, {c.state_dim}), '
                                 f'got {None if state is None else tuple(state.shape)}')
            z = z + self.state((state - self.state_mean) / self.state_std)
        if self.wrist is not None:
            expect = (frame.shape[0], 3, c.wrist_size, c.wrist_size)
            if wrist is None or tuple(wrist.shape) != expect:
                raise ValueError(f'wrist image must be {expect}, got {None if wrist is None else tuple(wrist.shape)}')
            x = torch.cat([wrist, self.wrist_coords.expand(frame.shape[0], -1, -1, -1)], dim=1)
            z = z + self.wrist_project(self.wrist(x * 2 - 1))
        return z

    def forward(self, noisy: torch.Tensor, t: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        time = self.time(sinusoidal(t, self.config.time_dim))
        h = self.inp(torch.cat([noisy, obs, time], dim=-1))
        if not self.config.film:
            return self.out(self.blocks(h))
        cond = torch.cat([obs, time], dim=-1)
        for block in self.blocks:
            h = block(h, cond)
        return self.out(h)

    def regress(self, obs: torch.Tensor) -> torch.Tensor:
        """The regression objective's output: the normalised chunk ``(B, C*A)``."""
        b = obs.shape[0]
        return self(obs.new_zeros(b, self.config.chunk * ACTION_DIM), obs.new_zeros(b), obs)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, *, generator: torch.Generator | None = None,
            scheduler: DDIMScheduler | None = None, noise: torch.Tensor | None = None) -> torch.Tensor:
        """Sample chunks ``(B, C, 7)`` in real units from observation embeddings ``(B, E)``;
        ``noise`` ``(B, C * 7)`` is the starting noise (default: drawn from ``generator``). DDIM
        with eta 0 is deterministic given it. A regression model returns its one chunk for every
        row, whatever the noise."""
        c = self.config
        if c.objective == 'regression':
            return self.denormalise(self.regress(obs).view(-1, c.chunk, ACTION_DIM))
        scheduler = scheduler or inference_scheduler(c)
        scheduler.set_timesteps(c.inference_steps)
        if noise is None:
            noise = torch.randn((obs.shape[0], c.chunk * ACTION_DIM), generator=generator)
        elif tuple(noise.shape) != (obs.shape[0], c.chunk * ACTION_DIM):
            raise ValueError(f'noise must be {(obs.shape[0], c.chunk * ACTION_DIM)}, got {tuple(noise.shape)}')
        x = noise.to(obs)
        for t in scheduler.timesteps:
            eps = self(x, t.expand(obs.shape[0]).to(obs.device), obs)
            x = scheduler.step(eps, t, x, eta=0.0, return_dict=False)[0]
        return self.denormalise(x.view(-1, c.chunk, ACTION_DIM))


def training_scheduler(config: PolicyConfig) -> DDPMScheduler:
    """DDPM with a cosine schedule (docs/algorithm.md), eps prediction."""
    return DDPMScheduler(num_train_timesteps=config.num_train_timesteps, beta_schedule='squaredcos_cap_v2',
                         clip_sample=False, prediction_type='epsilon')


CLIP_STD = 4.0  # sampled chunks are clipped to +-4 standard deviations of the training actions


def inference_scheduler(config: PolicyConfig) -> DDIMScheduler:
    """DDIM over the training schedule: ``config.inference_steps`` deterministic steps.

    The clean-chunk estimate is clipped at every step (to ``CLIP_STD`` in normalised units): at the
    first step of the cosine schedule alpha_bar is about 0, so the estimate divides the noise
    prediction's error by about 0 (measured: 0.3-2.4 m "steps" from a half-trained model unclipped).
    """
    return DDIMScheduler(num_train_timesteps=config.num_train_timesteps, beta_schedule='squaredcos_cap_v2',
                         clip_sample=True, clip_sample_range=CLIP_STD, prediction_type='epsilon',
                         set_alpha_to_one=True, timestep_spacing='trailing')


def action_loss(model: DiffusionPolicy, scheduler: DDPMScheduler, obs: torch.Tensor,
                actions: torch.Tensor, *, generator: torch.Generator | None = None) -> torch.Tensor:
    """The training loss on action chunks ``(B, C, 7)`` in real units (normalised inside): the
    noise MSE for the diffusion objective, the chunk's L1 error for the regression one."""
    x0 = model.normalise(actions).flatten(1)
    if model.config.objective == 'regression':
        return F.l1_loss(model.regress(obs), x0)
    noise = torch.randn(x0.shape, generator=generator).to(x0)
    t = torch.randint(0, scheduler.config.num_train_timesteps, (x0.shape[0],), generator=generator).to(x0.device)
    return F.mse_loss(model(scheduler.add_noise(x0, noise, t), t, obs), noise)


def images_to_input(images) -> torch.Tensor:
    """uint8 ``(B, S, S, 3)`` -> float ``(B, 3, S, S)`` in [0, 1]."""
    x = torch.as_tensor(images)
    if x.dtype != torch.uint8 or x.dim() != 4 or x.shape[-1] != 3:
        raise ValueError(f'images must be uint8 (B, H, W, 3), got {x.dtype} {tuple(x.shape)}')
    return x.permute(0, 3, 1, 2).float().div(255.0).contiguous()


def build_policy(config: PolicyConfig) -> DiffusionPolicy:
    return DiffusionPolicy(config)


def camera_projections(model: DiffusionPolicy) -> tuple[str, ...]:
    """Names of ``model``'s camera projections: the static camera's, and the hand camera's if it reads one."""
    return ('project', 'wrist_project') if model.wrist is not None else ('project',)


def with_low_rank_projections(model: DiffusionPolicy, rank: int) -> DiffusionPolicy:
    """A copy of ``model`` (full projections) whose camera projections are their best rank-``rank``
    approximations: W = U S V^T truncated to ``rank`` and split as (U sqrt(S)) (sqrt(S) V^T), the
    bias as it was; every other weight and statistic is copied unchanged."""
    if model.config.project_rank:
        raise ValueError(f'the projections are already of rank {model.config.project_rank}')
    if isinstance(rank, bool) or not isinstance(rank, int) or rank < 1:
        raise ValueError(f'rank: must be a positive int, got {rank!r}')
    small = build_policy(replace(model.config, project_rank=rank))
    state = dict(model.state_dict())
    for name in camera_projections(model):
        weight = state.pop(f'{name}.weight').float()
        u, s, vh = torch.linalg.svd(weight, full_matrices=False)
        root = s[:rank].sqrt()
        state[f'{name}.0.weight'] = root[:, None] * vh[:rank]
        state[f'{name}.1.weight'] = u[:, :rank] * root[None]
        state[f'{name}.1.bias'] = state.pop(f'{name}.bias')
    small.load_state_dict(state)
    return small.train(model.training)


def save_policy(directory: str | os.PathLike[str], model: DiffusionPolicy, *, half: bool = False) -> Path:
    """Write ``model`` as a checkpoint directory (config.json + model.safetensors); ``half``
    stores the parameters as float16 (the published checkpoint; resumable runs keep float32)."""
    return checkpoint.save(directory, model.config, model, half=half)


def load_policy(directory: str | os.PathLike[str]) -> DiffusionPolicy:
    """Read a directory written by :func:`save_policy`; the model is in eval mode."""
    _, model = checkpoint.load(directory, PolicyConfig, build_policy)
    return model
