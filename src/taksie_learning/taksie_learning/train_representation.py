"""Train the in-domain ``tcn`` encoder with R3M's time-contrastive objective.

Objective (R3M's TCN term, read from R3M's trainer; ``B`` samples, ``D``-d embeddings):

- each sample is one episode (uniform over episodes) and three frames ``s0 < s1 < s2`` (``s1``
  uniform in ``1 .. T-2``, ``s0`` uniform before it, ``s2`` uniform after it);
- similarity ``S(a, b) = -||a - b||_2``;
- two InfoNCE terms, averaged: anchor ``s2`` with positive ``s1`` (nearer in time) against
  ``s0`` and ``num_negatives`` ``s2`` frames of *other* episodes; anchor ``s0`` with positive
  ``s1`` against ``s2`` and ``num_negatives`` other-episode ``s0`` frames. Other-episode frames
  come from shuffles of the batch, as in R3M, but here a shuffle that lands on the same episode
  is masked out (R3M's Ego4D has so many videos that it does not bother);
- R3M's L1 and L2 penalties on every embedding (weights 1e-5 each).

Not used: R3M's language-reward term (``langweight``; R3M's own config sets it to 0 for the TCN
ablation) and the L0 term (logged, never weighted, in R3M).

Augmentation, independently per frame: a random square crop covering ``crop_scale`` of the
area (resized back to S), brightness / contrast / saturation jitter by up to ``jitter``.

Output directory: ``config.json`` + ``model.safetensors`` (the encoder, readable by
:func:`taksie_learning.representation.load_encoder`), plus ``optimizer.safetensors`` /
``optimizer.json`` and ``train_state.json`` (step, numpy RNG state, loss history) so that a run
resumes exactly where it stopped: ``train(..., steps=N)`` in a directory holding step ``k < N``
continues from ``k``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
import torch.nn.functional as F

from taksie_learning import checkpoint, episodes
from taksie_learning.representation import EncoderConfig, build_net, frames_to_input
from taksie_learning.training import STATE_FILE, Run

@dataclass(frozen=True)
class TCNTrainConfig:
    """Encoder architecture plus the objective's and optimiser's settings."""

    KIND: ClassVar[str] = 'taksie_learning.tcn_train'
    VERSION: ClassVar[int] = 1

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    lr: float = 3e-4
    weight_decay: float = 0.0
    num_negatives: int = 3
    l1_weight: float = 1e-5
    l2_weight: float = 1e-5
    crop_scale: tuple[float, float] = (0.8, 1.0)
    jitter: float = 0.2
    checkpoint_every: int = 500
    log_every: int = 50

    def __post_init__(self) -> None:
        if self.encoder.kind != 'tcn':
            raise ValueError(f'encoder.kind: only tcn encoders are trained here, got {self.encoder.kind!r}')
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f'lr: must be positive, got {self.lr}')
        for name in ('weight_decay', 'l1_weight', 'l2_weight'):
            if getattr(self, name) < 0:
                raise ValueError(f'{name}: must be >= 0, got {getattr(self, name)}')
        if self.num_negatives < 0:
            raise ValueError(f'num_negatives: must be >= 0, got {self.num_negatives}')
        lo, hi = self.crop_scale
        if not 0.0 < lo <= hi <= 1.0:
            raise ValueError(f'crop_scale: need 0 < lo <= hi <= 1, got {self.crop_scale}')
        if not 0.0 <= self.jitter < 1.0:
            raise ValueError(f'jitter: must be in [0, 1), got {self.jitter}')
        for name in ('checkpoint_every', 'log_every'):
            if getattr(self, name) < 1:
                raise ValueError(f'{name}: must be >= 1, got {getattr(self, name)}')


@dataclass(frozen=True)
class TrainMetrics:
    """Result of :func:`train`. ``loss`` / ``tcn_loss`` / ``aligned`` are means over the last log
    window; ``aligned`` is R3M's: fraction of samples with S(s2,s1) > S(s2,s0) and S(s0,s1) > S(s0,s2).
    ``steps_per_s`` counts only the steps run by this call."""

    step: int
    loss: float
    tcn_loss: float
    aligned: float
    steps_per_s: float
    history: list[dict[str, float]]


# --- pure sampling / augmentation -----------------------------------------------------------------

def sample_triplets(rng: np.random.Generator, lengths: Sequence[int],
                    batch: int) -> tuple[np.ndarray, np.ndarray]:
    """Episode ids (B,) uniform over episodes and frame indices (B, 3) with s0 < s1 < s2 < T.

    Every length must be >= 3.
    """
    lens = np.asarray(lengths, np.int64)
    if len(lens) == 0 or lens.min() < 3:
        raise ValueError(f'lengths: need episodes of >= 3 frames, got {lens.tolist()}')
    ep = rng.integers(0, len(lens), batch)
    t = lens[ep]
    s1 = rng.integers(1, t - 1)            # 1 .. T-2
    s0 = rng.integers(0, s1)               # 0 .. s1-1
    s2 = rng.integers(s1 + 1, t)           # s1+1 .. T-1
    return ep, np.stack([s0, s1, s2], 1)


def augment(x: torch.Tensor, rng: np.random.Generator, *, crop_scale: tuple[float, float],
            jitter: float) -> torch.Tensor:
    """x: uint8 or float (N, 3, S, S) -> float (N, 3, S, S) in [0, 1], augmented per frame."""
    n = x.shape[0]
    x = x.float() / 255.0 if x.dtype == torch.uint8 else x.float()
    side = np.sqrt(rng.uniform(crop_scale[0], crop_scale[1], n))
    shift = rng.uniform(-1.0, 1.0, (n, 2)) * (1.0 - side)[:, None]
    theta = np.zeros((n, 2, 3), np.float32)
    theta[:, 0, 0] = theta[:, 1, 1] = side
    theta[:, :, 2] = shift
    grid = F.affine_grid(torch.from_numpy(theta), list(x.shape), align_corners=False)
    x = F.grid_sample(x, grid, mode='bilinear', padding_mode='border', align_corners=False)
    if jitter > 0:
        b, c, s = (torch.from_numpy(rng.uniform(1 - jitter, 1 + jitter, n).astype(np.float32))
                   .view(n, 1, 1, 1) for _ in range(3))
        x = (x * b).clamp(0, 1)
        gray = (0.299 * x[:, 0:1] + 0.587 * x[:, 1:2] + 0.114 * x[:, 2:3])
        x = ((x - gray.mean((2, 3), keepdim=True)) * c + gray.mean((2, 3), keepdim=True)).clamp(0, 1)
        gray = (0.299 * x[:, 0:1] + 0.587 * x[:, 1:2] + 0.114 * x[:, 2:3])
        x = (gray + (x - gray) * s).clamp(0, 1)
    return x.contiguous()


def tcn_loss(e: torch.Tensor, episode: torch.Tensor, perms: Sequence[np.ndarray], *,
             l1_weight: float, l2_weight: float) -> tuple[torch.Tensor, dict[str, float]]:
    """R3M's TCN loss. e: (B, 3, D) embeddings of (s0, s1, s2); episode: (B,) ids; perms: shuffles
    of range(B) supplying other-episode negatives. Returns (loss, logged values)."""
    e0, e1, e2 = e[:, 0], e[:, 1], e[:, 2]
    sim = lambda a, b: -torch.linalg.vector_norm(a - b, dim=-1)
    s02, s12, s01 = sim(e2, e0), sim(e2, e1), sim(e1, e0)
    neg2, neg0 = [], []
    for perm in perms:
        p = torch.from_numpy(perm)
        same = episode[p] == episode
        neg2.append(sim(e2, e2[p]).masked_fill(same, -math.inf))
        neg0.append(sim(e0, e0[p]).masked_fill(same, -math.inf))
    logits2 = torch.stack([s12, s02, *neg2], 1)   # anchor s2: positive s1, then negatives
    logits0 = torch.stack([s01, s02, *neg0], 1)   # anchor s0: positive s1, then negatives
    zero = torch.zeros(len(e), dtype=torch.long)
    tcn = 0.5 * (F.cross_entropy(logits2, zero) + F.cross_entropy(logits0, zero))
    flat = e.reshape(-1, e.shape[-1])
    l1 = torch.linalg.vector_norm(flat, ord=1, dim=-1).mean()
    l2 = torch.linalg.vector_norm(flat, ord=2, dim=-1).mean()
    loss = tcn + l1_weight * l1 + l2_weight * l2
    aligned = ((s12 > s02) & (s01 > s02)).float().mean()
    return loss, {'loss': loss.item(), 'tcn': tcn.item(), 'aligned': aligned.item(), 'l2': l2.item()}


# --- training -------------------------------------------------------------------------------------

def _prepare(episodes: Sequence[np.ndarray], size: int) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
    """uint8 (Ntot, 3, S, S) of all frames, resized once; start offset and length per episode."""
    chunks, lengths = [], []
    for i, frames in enumerate(episodes):
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(f'episodes[{i}]: need uint8 (T, H, W, 3), got {frames.dtype} {frames.shape}')
        x = torch.cat([frames_to_input(frames[j:j + 256], size) for j in range(0, len(frames), 256)])
        chunks.append(x.mul(255.0).round_().to(torch.uint8))
        lengths.append(len(frames))
    lens = np.asarray(lengths, np.int64)
    return torch.cat(chunks), np.concatenate([[0], np.cumsum(lens)[:-1]]), lens


def train(episodes: Sequence[np.ndarray], config: TCNTrainConfig, out_dir: str | os.PathLike[str], *,
          steps: int, batch: int, seed: int, progress: bool = True) -> TrainMetrics:
    """Train (or resume) a tcn encoder on ``episodes`` (each uint8 (T, H, W, 3), T >= 3) until
    ``steps`` optimiser steps in all; checkpoint to ``out_dir`` every ``checkpoint_every`` steps
    and at the end."""
    if steps < 1 or batch < 2:
        raise ValueError(f'steps >= 1 and batch >= 2 needed, got steps={steps}, batch={batch}')
    frames, offsets, lengths = _prepare(episodes, config.encoder.input_size)
    if len(lengths) < (2 if config.num_negatives else 1) or lengths.min() < 3:
        raise ValueError(f'episodes: need >= 2 episodes (1 without negatives) of >= 3 frames, '
                         f'got lengths {lengths.tolist()}')
    out = Path(out_dir)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = build_net(config.encoder)
    net.train()
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    run = Run(out / STATE_FILE, {}, seed=seed)
    for key, value in {'config': checkpoint.config_to_dict(config), 'seed': seed, 'batch': batch,
                       'episode_lengths': lengths.tolist()}.items():
        run.require(key, value)
    if run.resumed:
        _, loaded = checkpoint.load(out, EncoderConfig, build_net)
        net.load_state_dict(loaded.state_dict())
        checkpoint.load_optimizer(out, opt)

    def save() -> None:
        checkpoint.save(out, config.encoder, net)
        checkpoint.save_optimizer(out, opt)

    window: list[dict[str, float]] = []
    for step in run.steps(steps, save, every=config.checkpoint_every, desc='tcn', progress=progress):
        ep, idx = sample_triplets(run.rng, lengths, batch)
        perms = [run.rng.permutation(batch) for _ in range(config.num_negatives)]
        flat = torch.from_numpy((offsets[ep][:, None] + idx).reshape(-1))
        x = augment(frames[flat], run.rng, crop_scale=config.crop_scale, jitter=config.jitter)
        e = net(x).view(batch, 3, -1)
        loss, logged = tcn_loss(e, torch.from_numpy(ep), perms, l1_weight=config.l1_weight,
                                l2_weight=config.l2_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        window.append(logged)
        done = step + 1
        if done % config.log_every == 0 or done == steps:
            mean = {k: float(np.mean([w[k] for w in window])) for k in window[0]}
            run.log({'step': done, **mean}, loss=f'{mean["loss"]:.3f}', aligned=f'{mean["aligned"]:.2f}')
            window = []
    nan = {'loss': math.nan, 'tcn': math.nan, 'aligned': math.nan}
    last = run.history[-1] if run.history else nan
    return TrainMetrics(step=max(run.step, steps), loss=last['loss'], tcn_loss=last['tcn'],
                        aligned=last['aligned'], steps_per_s=run.steps_per_s, history=list(run.history))


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: ``train_representation --bags bags --out DIR [--steps N --batch B ...]``."""
    ap = argparse.ArgumentParser(description='Train the in-domain time-contrastive encoder (tcn) '
                                             'on the demonstrations; resumes when --out holds a run.')
    episodes.add_arguments(ap)
    ap.add_argument('--out', type=Path, default=Path('checkpoints/representation'),
                    help='checkpoint directory (resumed when it holds one)')
    ap.add_argument('--steps', type=int, default=3000)
    ap.add_argument('--batch', type=int, default=32)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--input-size', type=int, default=64)
    ap.add_argument('--dim', type=int, default=128)
    ap.add_argument('--width', type=int, default=32)
    ap.add_argument('--lr', type=float, default=3e-4)
    ap.add_argument('--no-progress', action='store_true')
    args = ap.parse_args(argv)
    try:
        train_eps, held = episodes.from_arguments(args, log=lambda m: print(m, file=sys.stderr))
    except (episodes.EpisodeError, ValueError) as err:
        ap.exit(1, f'train_representation: error: {err}\n')
    print(f'{len(train_eps)} training episodes, {len(held)} held out', file=sys.stderr)
    config = TCNTrainConfig(encoder=EncoderConfig(kind='tcn', input_size=args.input_size,
                                                  dim=args.dim, width=args.width), lr=args.lr)
    metrics = train([e.frames for e in train_eps], config, args.out, steps=args.steps,
                    batch=args.batch, seed=args.seed, progress=not args.no_progress)
    summary = {k: v for k, v in dataclasses.asdict(metrics).items() if k != 'history'}
    print(json.dumps(summary), file=sys.stdout)
    return 0


if __name__ == '__main__':
    sys.exit(main())
