"""`ros2 run taksie_learning representation_quality`: does M track task progress?

    representation_quality --bags bags --encoder checkpoints/representation --out out/quality

On the held-out episodes (the same hash split as training), the progress score of the trained
encoder, of an untrained encoder of the same shape and of raw pixels: Spearman's rank
correlation between time and the distance to the final frame, negated, so that 1 is perfectly
monotone progress (`quality.progress_score`). Also the subgoal statistics of the released rule
with the trained encoder over every episode, beside the paper's. Writes quality.json and
quality.md.
"""

import argparse
import json
import sys
from dataclasses import asdict, replace
from pathlib import Path

import torch

from taksie_common.report import table

from . import episodes, quality, representation, subgoals
from .checkpoint import CheckpointError
from .select_subgoals import PAPER


def markdown(rows: dict, held: int, st) -> str:
    scores = table(['encoder', f'progress score on {held} held-out demos (mean +- std)'],
                   [[name, f'{s.mean:.3f} +- {s.std:.3f}'] for name, s in rows.items()])
    keyframes = table(['subgoals (released rule, trained encoder)', 'per demo', 'mean interval (steps)'],
                      [[f'this project, {st.demos} demos', f'{st.mean_subgoals:.2f}', f'{st.mean_interval:.1f}']]
                      + [[f'paper, {where}', n, gap] for where, (n, gap) in PAPER.items()])
    return scores + '\n' + keyframes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    episodes.add_arguments(ap)
    ap.add_argument('--encoder', type=Path, default=Path('checkpoints/representation'),
                    help='the trained encoder checkpoint')
    ap.add_argument('--out', type=Path, default=Path('out/quality'))
    ap.add_argument('--seed', type=int, default=0, help='seed of the untrained encoder')
    args = ap.parse_args(argv)
    try:
        trained = representation.load_encoder(args.encoder)
        train_eps, held = episodes.from_arguments(args, log=lambda m: print(m, file=sys.stderr))
    except (episodes.EpisodeError, CheckpointError, ValueError, OSError) as err:
        ap.exit(1, f'representation_quality: error: {err}\n')
    if not held:
        ap.exit(1, 'representation_quality: error: no held-out episodes (raise --val-fraction)\n')
    torch.manual_seed(args.seed)
    untrained = representation.build_encoder(replace(trained.config, weights=None), random_init=True)
    pixels = representation.build_encoder(representation.EncoderConfig(kind='pixels'))
    rows = quality.compare_encoders({'in-domain (trained)': trained, 'untrained, same shape': untrained,
                                     'raw pixels': pixels}, [e.frames for e in held])
    st = subgoals.stats([subgoals.select_released(trained.embed(e.frames)) for e in train_eps + held])
    args.out.mkdir(parents=True, exist_ok=True)
    table = markdown(rows, len(held), st)
    (args.out / 'quality.json').write_text(json.dumps(
        {'held_out': [e.name for e in held], 'scores': {k: asdict(v) for k, v in rows.items()},
         'subgoals': asdict(st)}, indent=1) + '\n')
    (args.out / 'quality.md').write_text(table)
    print(table)
    return 0


if __name__ == '__main__':
    sys.exit(main())
