"""`ros2 run taksie_generator quality`: how close generated subgoals come to the demos' own.

    quality --bags bags/sim --generator checkpoints/generator --baseline out/generator_fixed20

On the held-out demos (the same name-hash split as training), every (current keyframe -> next
keyframe) pair of --keyframe-rule (the operator's waypoints by default) is generated as at run
time (history of generation points, antonym negative prompt, the node's default sampling) and
compared with the ground-truth keyframe: cosine distance in M (0 = same embedding) and PSNR.
References: copying the current frame, and the fixed-interval (SuSIE-style) model asked at the
same frame with the history it would have had (a subgoal every `interval` steps). Also times one subgoal at the node's defaults
and generates left / right subgoals from the same frames to show the command matters.

Writes --out/quality.json, quality.md, grid.png (current | TaKSIE | fixed-interval | truth) and
left_right.png.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

from taksie_common import tasks as task_table
from taksie_common.report import mean_ci, table
from taksie_learning import episodes, representation, subgoals
from taksie_learning.checkpoint import CheckpointError
from taksie_learning.images import resize_frames

from .core import SamplingConfig, SubgoalPlanner, text_encoder_for
from .data import history_batch, keyframe_pairs
from .model import load_generator
from .sampling import make_scheduler, negative_prompt, sample
from .train import prepare

LEFT_RIGHT = (('move the sliding door to the left', 'move the sliding door to the right'),
              ('push the red block to the left', 'push the red block to the right'))


def cosine_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=-1, keepdims=True).clip(1e-12)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True).clip(1e-12)
    return 1.0 - (a * b).sum(-1)


def psnr(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    mse = ((a.astype(np.float64) - b.astype(np.float64)) ** 2).reshape(len(a), -1).mean(1)
    return 10 * np.log10(255.0 ** 2 / np.maximum(mse, 1e-10))


def fixed_history(current: int, interval: int) -> tuple:
    """The generation points a subgoal-every-`interval`-steps loop has passed at frame `current`."""
    return tuple(range(0, current, interval)) + (current,)


def generate(model, data, pairs, text, sampling: SamplingConfig, batch: int = 16) -> np.ndarray:
    """Subgoals for `pairs` (with their `history`) as the node makes them with ``sampling``, batched."""
    scheduler = make_scheduler(model.config)
    out = []
    for i in range(0, len(pairs), batch):
        chunk = pairs[i:i + batch]
        current = np.stack([data.frames[p.episode][p.current] for p in chunk])
        instr = [data.instructions[p.episode] for p in chunk]
        tokens, mask = text.encode(instr)
        neg_tokens, neg_mask = text.encode([negative_prompt(s) for s in instr])
        h, n = history_batch(data.features, chunk, model.config.max_history)
        out.append(sample(model, scheduler, current, tokens, mask, neg_tokens, neg_mask,
                          torch.as_tensor(h), torch.as_tensor(n), steps=sampling.steps,
                          text_scale=sampling.text_scale, image_scale=sampling.image_scale,
                          seed=sampling.seed + i).numpy())
    return np.concatenate(out)


def label(img: np.ndarray, text: str, scale: int) -> np.ndarray:
    big = Image.fromarray(img).resize((img.shape[1] * scale, img.shape[0] * scale), Image.NEAREST)
    ImageDraw.Draw(big).text((3, 2), text, fill=(255, 255, 0))
    return np.asarray(big)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    episodes.add_arguments(ap)
    ap.add_argument('--encoder', type=Path, default=Path('checkpoints/representation'))
    ap.add_argument('--generator', type=Path, default=Path('checkpoints/generator'))
    ap.add_argument('--baseline', type=Path, default=None, help='the fixed-interval model (train --interval)')
    ap.add_argument('--interval', type=int, default=20, help="the baseline's subgoal interval (steps)")
    ap.add_argument('--keyframe-rule', choices=subgoals.RULES, default=subgoals.GROUND_TRUTH_RULE,
                    help='the true subgoals compared with (as the generator was trained: train --keyframe-rule)')
    ap.add_argument('--steps', type=int, default=SamplingConfig.steps, help='DDIM steps')
    ap.add_argument('--text-scale', type=float, default=SamplingConfig.text_scale, help='text guidance scale')
    ap.add_argument('--image-scale', type=float, default=SamplingConfig.image_scale, help='image guidance scale')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--out', type=Path, default=Path('out/generator_quality'))
    args = ap.parse_args(argv)
    try:
        encoder = representation.load_encoder(args.encoder)
        model = load_generator(args.generator)
        baseline = load_generator(args.baseline) if args.baseline else None
        _, held_out = episodes.from_arguments(args, log=lambda m: print(m, file=sys.stderr))
    except (episodes.EpisodeError, CheckpointError, ValueError, OSError) as err:
        ap.exit(1, f'quality: error: {err}\n')
    if not held_out:
        ap.exit(1, 'quality: error: no held-out demos (raise --val-fraction)\n')
    text = text_encoder_for(model.config)
    data = prepare(held_out, encoder, text, model.config.image_size, rule=args.keyframe_rule)
    pairs = keyframe_pairs(data.keys)
    truth = np.stack([data.frames[p.episode][p.target] for p in pairs])
    current = np.stack([data.frames[p.episode][p.current] for p in pairs])
    sampling = SamplingConfig(steps=args.steps, text_scale=args.text_scale, image_scale=args.image_scale,
                              seed=args.seed)
    made = {'copy current frame': current,
            'TaKSIE (progress keyframes)': generate(model, data, pairs, text, sampling)}
    if baseline is not None:
        fixed_pairs = [type(p)(p.episode, p.current, p.target, fixed_history(p.current, args.interval))
                       for p in pairs]
        made[f'fixed interval {args.interval} (SuSIE-style)'] = generate(
            baseline, data, fixed_pairs, text, sampling)
    truth_emb = encoder.embed(truth)
    distances = {name: cosine_distance(encoder.embed(images), truth_emb) for name, images in made.items()}
    rows = {name: {'m_distance': mean_ci(distances[name]), 'psnr_db': mean_ci(psnr(images, truth))}
            for name, images in made.items()}
    tasks = [held_out[p.episode].metadata.get('task', held_out[p.episode].instruction) for p in pairs]
    latency = subgoal_latency(SubgoalPlanner(model, encoder, text, sampling), held_out[0])
    lr, lr_images = left_right(model, encoder, text, held_out, sampling)

    args.out.mkdir(parents=True, exist_ok=True)
    result = {'held_out_demos': len(held_out), 'pairs': len(pairs), 'steps': args.steps,
              'text_scale': args.text_scale, 'image_scale': args.image_scale,
              'generator': str(args.generator), 'baseline': str(args.baseline) if args.baseline else None,
              'methods': rows, 'by_category': by_category(distances, [category(t) for t in tasks]),
              'latency': latency, 'left_right': lr}
    (args.out / 'quality.json').write_text(json.dumps(result, indent=1) + '\n')
    lines = report_lines(result)
    (args.out / 'quality.md').write_text('\n'.join(lines) + '\n')
    Image.fromarray(grid(current, made, truth, tasks)).save(args.out / 'grid.png')
    Image.fromarray(np.concatenate([np.concatenate(r, axis=1) for r in lr_images], axis=0)).save(
        args.out / 'left_right.png')
    print('\n'.join(lines))
    return 0


def category(task: str) -> str:
    """The task table's category of ``task``, or 'other' for an instruction outside it."""
    try:
        return task_table.get(task).category
    except task_table.UnknownTaskError:
        return 'other'


def by_category(distances: dict, categories: list) -> dict:
    """{category: {method: M distance mean_ci}} over the pairs of each category."""
    cats = np.asarray(categories)
    return {c: {name: mean_ci(d[cats == c]) for name, d in distances.items()} for c in sorted(set(categories))}


def subgoal_latency(planner: SubgoalPlanner, ep, runs: int = 5) -> dict:
    """Seconds for one subgoal from the planner the node runs (the first, warm-up call not counted)."""
    planner.begin(ep.instruction)
    times = []
    for k in range(runs + 1):
        start = time.perf_counter()
        planner.next(ep.frames[min(k, len(ep) - 1)])
        times.append(time.perf_counter() - start)
    return {'median_s': statistics.median(times[1:]), 'max_s': max(times[1:]), 'runs': runs,
            'threads': torch.get_num_threads()}


def left_right(model, encoder, text, held_out: list, sampling: SamplingConfig) -> tuple[dict, list]:
    """Left and right subgoals from the same frames: M distance between the two commands'
    subgoals against that between two seeds of one command; and up to 4 rows of labelled images."""
    rows, images = [], []
    for ep in held_out[:4]:
        frame = ep.frames[0]
        for left, right in LEFT_RIGHT:
            outs = []
            for command, seed in ((left, 0), (right, 0), (left, 1)):
                planner = SubgoalPlanner(model, encoder, text, replace(sampling, seed=seed))
                planner.begin(command)
                outs.append(planner.next(frame).image)
            emb = encoder.embed(np.stack(outs))
            rows.append({'left_vs_right': float(cosine_distance(emb[0], emb[1])),
                         'left_seed0_vs_seed1': float(cosine_distance(emb[0], emb[2]))})
            if len(images) < 4:
                small = resize_frames(frame[None], model.config.image_size)[0]
                images.append([label(small, 'current', 3), label(outs[0], left.split()[-1], 3),
                               label(outs[1], right.split()[-1], 3)])
    summary = {'pairs': len(rows), 'left_vs_right': mean_ci([r['left_vs_right'] for r in rows]),
               'same_command_other_seed': mean_ci([r['left_seed0_vs_seed1'] for r in rows]),
               'commands': [list(c) for c in LEFT_RIGHT]}
    return summary, images


def report_lines(result: dict) -> list:
    """quality.md's lines from quality.json's content."""
    rows, latency, lr = result['methods'], result['latency'], result['left_right']
    lines = [f'Held-out demos: {result["held_out_demos"]}, keyframe pairs: {result["pairs"]}, '
             f'{result["steps"]} DDIM steps, guidance text {result["text_scale"]} / image {result["image_scale"]}.', '',
             table(['subgoal', 'M cosine distance to truth (lower is better)', 'PSNR to truth (dB)'],
                   [[name, f'{r["m_distance"]["mean"]:.3f} ± {r["m_distance"]["ci95"]:.3f}',
                     f'{r["psnr_db"]["mean"]:.2f} ± {r["psnr_db"]["ci95"]:.2f}'] for name, r in rows.items()])]
    lines += [f'One subgoal at the defaults: median {latency["median_s"]:.2f} s, max {latency["max_s"]:.2f} s '
              f'({latency["runs"]} runs, {latency["threads"]} threads).', '',
              f'Left vs right from the same frame ({lr["pairs"]} frame/command pairs): M distance '
              f'{lr["left_vs_right"]["mean"]:.3f} ± {lr["left_vs_right"]["ci95"]:.3f}; same command, '
              f'another seed: {lr["same_command_other_seed"]["mean"]:.3f} ± '
              f'{lr["same_command_other_seed"]["ci95"]:.3f}.']
    cats = result.get('by_category', {})
    if cats:
        names = list(rows)
        lines += ['', 'M cosine distance to truth per task category (pairs):', '',
                  table(['category', 'pairs'] + names,
                        [[c, str(next(iter(m.values()))['n'])] + [f'{m[n]["mean"]:.3f} ± {m[n]["ci95"]:.3f}' for n in names]
                         for c, m in cats.items()])]
    return lines


def grid(current: np.ndarray, made: dict, truth: np.ndarray, tasks: list, rows: int = 8) -> np.ndarray:
    """One row per task (its first pair), up to ``rows``: current | each method but the copy | truth."""
    seen, out = set(), []
    names = list(made)
    for i, task in enumerate(tasks):
        if task in seen or len(out) >= rows:
            continue
        seen.add(task)
        cells = [label(current[i], task[:18], 3)]
        cells += [label(made[n][i], n.split()[0], 3) for n in names[1:]]
        cells.append(label(truth[i], 'truth', 3))
        out.append(np.concatenate(cells, axis=1))
    return np.concatenate(out, axis=0)


if __name__ == '__main__':
    sys.exit(main())
