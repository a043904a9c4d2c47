"""`ros2 run taksie_learning select_subgoals`: ground-truth subgoals of every demonstration.

    select_subgoals --bags bags --encoder checkpoints/representation --out out/subgoals
        [--rule waypoints|released|paper|fixed] [--interval 20] [--no-plots]

For each episode (15 Hz): the subgoal frame indices by the chosen rule (the operator's waypoints
by default, as the harnesses' ground-truth keyframes and the generator's training pairs; TaKSIE's
released rule, the paper-text variant, or SuSIE's fixed interval), written to `subgoals.json`, and a
PNG in the paper's Figure 4 layout (distance curve, LOWESS curve, selected frames and their
thumbnails). Prints the mean number of subgoals per demo and the mean interval, beside the
paper's (CALVIN 2.74 and 16.4, real robot 1.6 and 23).
"""

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from tqdm import tqdm

from . import episodes, representation, subgoals
from .checkpoint import CheckpointError
from .plots import plot_selection

PAPER = {'CALVIN': (2.74, 16.4), 'real robot': (1.6, 23.0)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    episodes.add_arguments(ap, split=False)
    representation.add_arguments(ap)
    ap.add_argument('--out', type=Path, default=Path('out/subgoals'))
    ap.add_argument('--rule', choices=subgoals.RULES, default=subgoals.GROUND_TRUTH_RULE)
    ap.add_argument('--interval', type=int, default=20, help='fixed rule: frames between subgoals')
    ap.add_argument('--no-plots', action='store_true')
    args = ap.parse_args(argv)
    try:
        encoder = representation.from_arguments(args)
        eps, _ = episodes.from_arguments(args, log=lambda m: print(m, file=sys.stderr))
    except (episodes.EpisodeError, CheckpointError, ValueError, OSError) as err:
        ap.exit(1, f'select_subgoals: error: {err}\n')
    args.out.mkdir(parents=True, exist_ok=True)
    result = {}
    for ep in tqdm(eps, desc='episodes', unit='demo'):
        emb = encoder.embed(ep.frames)
        keys = [int(k) for k in subgoals.select(args.rule, lambda _: emb, ep.frames, args.interval, ep)]
        result[ep.name] = {'indices': keys, 'length': len(ep), 'task': ep.metadata.get('task'),
                           'instruction': ep.instruction}
        if not args.no_plots:
            plot_selection(ep.frames, emb, keys, args.out / f'{ep.name}.png',
                           title=f'{ep.name}: {ep.instruction}')
    st = subgoals.stats([r['indices'] for r in result.values()])
    summary = {'rule': args.rule, 'encoder': str(args.encoder or args.kind), 'stats': asdict(st),
               'episodes': result}
    (args.out / 'subgoals.json').write_text(json.dumps(summary, indent=1) + '\n')
    print(f'{st.demos} demos, rule {args.rule}: {st.mean_subgoals:.2f} subgoals per demo '
          f'(final included), mean interval {st.mean_interval:.1f} steps')
    for where, (n, gap) in PAPER.items():
        print(f'  paper, {where}: {n} subgoals, interval {gap}')
    print(f'wrote {args.out}/subgoals.json' + ('' if args.no_plots else ' and a PNG per episode'))
    return 0


if __name__ == '__main__':
    sys.exit(main())
