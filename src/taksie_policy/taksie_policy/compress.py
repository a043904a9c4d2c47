"""`ros2 run taksie_policy compress`: a trained policy with low-rank camera projections.

    compress --checkpoint out/policy_short --rank 64 --out checkpoints/policy

Each camera's flattened conv features (4096 numbers for the 64 px static camera, 2304 for the
48 px hand camera) are projected to the observation embedding by one Linear, most of the
checkpoint's parameters. This replaces each by its best rank-R approximation (truncated SVD,
:func:`taksie_policy.model.with_low_rank_projections`) and writes the result as a float16
checkpoint: no training and no data; `train --init DIR --project-rank R` fine-tunes from the same
factorisation instead. Prints, per projection, the share of the weight's squared singular values
kept, and the parameters and file sizes before and after; with `--bags DIR`, the training's
held-out loss (chunk L1 for a regressor) of both on the same windows of those demos.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from taksie_learning import episodes
from taksie_learning.checkpoint import CheckpointError

from .data import MOTION_STATE_DIM, WindowConfig
from .model import DiffusionPolicy, camera_projections, load_policy, save_policy, with_low_rank_projections
from .train import TrainConfig, collect, prepare_episode, validation_loss


def energy_kept(weight: torch.Tensor, rank: int) -> float:
    """The share of ``weight``'s squared singular values its rank-``rank`` truncation keeps."""
    s2 = torch.linalg.svdvals(weight.detach().float()) ** 2
    return float(s2[:rank].sum() / s2.sum())


def held_out_loss(models: list[DiffusionPolicy], bags: Path, windows: int, *, log=print) -> list[float]:
    """The training's validation loss of each of ``models`` (one architecture but for the
    projections) on the same ``windows`` windows (the training's defaults) of the demos under ``bags``."""
    c = models[0].config
    window = WindowConfig(chunk=c.chunk)
    items = [prepare_episode(ep, c.image_size, window, c.wrist_size, c.state_dim == MOTION_STATE_DIM)
             for ep in episodes.iter_all(bags, log=log, workers=2)]
    if not items:
        raise episodes.EpisodeError(f'no readable demonstration bags under {bags}')
    text = None
    if c.goal == 'language':
        from taksie_learning.text import MiniLMText
        text = MiniLMText()
    demos, cfg = collect(items, text), TrainConfig(val_windows=windows)
    return [validation_loss(m, demos, window, cfg) for m in models]


def compress(checkpoint: Path, rank: int, out: Path, bags: Path | None = None, windows: int = 1024) -> dict:
    """Writes the rank-``rank`` policy of ``checkpoint`` to ``out``; returns what it measured,
    with ``bags`` also both policies' held-out loss (the compressed one as published, float16)."""
    if Path(out).resolve() == Path(checkpoint).resolve():
        raise ValueError(f'--out {out} is the checkpoint itself; write the compressed policy elsewhere')
    full = load_policy(checkpoint).float()
    small = with_low_rank_projections(full, rank)
    kept = {name: energy_kept(getattr(full, name).weight, rank) for name in camera_projections(full)}
    save_policy(out, small, half=True)
    result = {'rank': rank, 'energy_kept': kept,
              'parameters': [sum(p.numel() for p in m.parameters()) for m in (full, small)],
              'bytes': [(Path(d) / 'model.safetensors').stat().st_size for d in (checkpoint, out)]}
    if bags is not None:
        result['loss'] = held_out_loss([full, load_policy(out).float()], bags, windows,
                                       log=lambda m: print(m, file=sys.stderr))
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='compress', description=__doc__.split('\n\n')[0])
    ap.add_argument('--checkpoint', type=Path, required=True, help='a policy with full projections')
    ap.add_argument('--rank', type=int, required=True, help='rank R of each camera projection')
    ap.add_argument('--out', type=Path, required=True, help='where the compressed checkpoint goes')
    ap.add_argument('--bags', type=Path, help='demos to measure both policies\' held-out loss on (optional)')
    ap.add_argument('--windows', type=int, default=1024, help='windows of --bags measured (default %(default)s)')
    args = ap.parse_args(argv)
    if args.windows < 1:
        ap.error(f'--windows must be at least 1, got {args.windows}')
    try:
        result = compress(args.checkpoint, args.rank, args.out, args.bags, args.windows)
    except (CheckpointError, episodes.EpisodeError, ValueError, OSError) as err:
        ap.exit(1, f'compress: error: {err}\n')
    for name, share in result['energy_kept'].items():
        print(f'{name}: rank {args.rank} keeps {100 * share:.1f} % of the squared singular values')
    (p0, p1), (b0, b1) = result['parameters'], result['bytes']
    print(f'parameters {p0:,} -> {p1:,}; model.safetensors {b0 / 2**20:.2f} MiB -> {b1 / 2**20:.2f} MiB '
          f'({args.out})')
    if 'loss' in result:
        before, after = result['loss']
        print(f'held-out loss on {args.windows} windows of {args.bags}: {before:.4f} -> {after:.4f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
