"""Time the generator on this machine: ``python -m taksie_generator.bench [--repeats N]``.

Reports the parameter count, one fp32 training step at batch 32 (conditioning dropout, forward,
backward, Adam) and one image at 10 and 50 DDIM steps with the three-way guidance batch.
Untrained weights: only the timings mean anything. Prints one JSON object.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from taksie_learning.cli import int_tuple

from taksie_generator.model import GeneratorConfig, SubgoalGenerator, condition_dropout, images_to_tensor
from taksie_generator.sampling import diffusion_loss, make_scheduler, sample


def _median_time(fn, repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--batch', type=int, default=32)
    parser.add_argument('--tokens', type=int, default=16, help='text tokens L (MiniLM max_length)')
    parser.add_argument('--history', type=int, default=4, help='history frames K')
    parser.add_argument('--fold', type=int, default=GeneratorConfig.fold, help='pixel-unshuffle factor')
    parser.add_argument('--channels', type=int_tuple, default=GeneratorConfig.block_out_channels,
                        help='UNet channels per level, comma-separated (default %(default)s)')
    args = parser.parse_args(argv)

    torch.manual_seed(0)
    config = GeneratorConfig(fold=args.fold, block_out_channels=args.channels)
    model = SubgoalGenerator(config)
    sched = make_scheduler(config)
    b, s, L, k = args.batch, config.image_size, args.tokens, args.history
    rng = np.random.default_rng(0)
    imgs = rng.integers(0, 256, (b, s, s, 3), dtype=np.uint8)
    current, target = images_to_tensor(imgs), images_to_tensor(imgs[::-1].copy())
    tokens, mask = torch.randn(b, L, config.text_dim), torch.ones(b, L, dtype=torch.bool)
    null_t, null_m = torch.randn(L, config.text_dim), torch.zeros(L, dtype=torch.bool)
    null_m[:2] = True
    history, history_len = torch.randn(b, k, config.feature_dim), torch.randint(1, k + 1, (b,))
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    g = torch.Generator().manual_seed(0)

    def train_step() -> None:
        d = condition_dropout(tokens, mask, current, null_t, null_m, generator=g)
        loss = diffusion_loss(model, sched, target, d.current, d.text_tokens, d.text_mask, history,
                              history_len, generator=g)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    model.train()
    train_s = _median_time(train_step, args.repeats, warmup=2)
    model.eval()

    def generate(steps: int):
        return lambda: sample(model, sched, imgs[:1], tokens[:1], mask[:1], null_t, null_m, history[:1],
                              history_len[:1], steps=steps, seed=0)

    gen10 = _median_time(generate(10), args.repeats)
    gen50 = _median_time(generate(50), max(1, args.repeats // 2))
    print(json.dumps({
        'params': sum(p.numel() for p in model.parameters()),
        'unet_params': sum(p.numel() for p in model.unet.parameters()),
        'fold': config.fold, 'channels': list(config.block_out_channels), 'threads': torch.get_num_threads(),
        'train_step_s': round(train_s, 3), 'batch': b,
        'generate_10_ddim_s': round(gen10, 3), 'generate_50_ddim_s': round(gen50, 3),
    }))


if __name__ == '__main__':
    main()
