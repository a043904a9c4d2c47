"""`ros2 run taksie_generator cache_goals`: the generator's subgoals for recorded demos, for the policy.

    cache_goals --bags bags/mix_full --out out/generated_goals.safetensors

For every demo, subgoal j is generated as the graph generates it: by a SubgoalPlanner at the
node's default sampling, from the frame where the demo reaches its ground-truth keyframe j-1
(the first from frame 0), with the progress history of those frames. Each is stored with the
frames over which the demo moves towards its keyframe j (taksie_learning.generated_goals), so
that `taksie_policy train --generated-goals` can pair the demo's actions with the subgoal the
generator would have shown. Resumable: demos already in --out are kept (saved every
--save-every demos), so a stopped run continues where it was.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from taksie_learning import episodes, generated_goals, representation, subgoals
from taksie_learning.checkpoint import CheckpointError

from .core import SamplingConfig, SubgoalPlanner, text_encoder_for
from .data import keyframe_pairs
from .model import load_generator


def demo_goals(planner: SubgoalPlanner, demo, rule: str = subgoals.GROUND_TRUTH_RULE) -> generated_goals.DemoGoals:
    """The planner's subgoals for ``demo`` at its keyframes by ``rule``, as the graph asks for them."""
    keys = subgoals.select(rule, planner.encoder.embed, demo.frames, demo=demo)
    pairs = keyframe_pairs([keys])
    planner.begin(demo.instruction)
    images = np.stack([planner.next(demo.frames[p.current]).image for p in pairs])
    return generated_goals.DemoGoals(images, np.array([[p.current, p.target] for p in pairs], np.int64))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    episodes.add_arguments(ap, split=False)
    ap.add_argument('--out', type=Path, required=True, help='the .safetensors file to write (or resume)')
    ap.add_argument('--encoder', type=Path, default=Path('checkpoints/representation'))
    ap.add_argument('--generator', type=Path, default=Path('checkpoints/generator'))
    ap.add_argument('--steps', type=int, default=SamplingConfig.steps, help='DDIM steps (the node\'s default)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--save-every', type=int, default=100, help='demos between saves')
    ap.add_argument('--threads', type=int, default=0, help='torch CPU threads; 0 keeps torch\'s default')
    ap.add_argument('--no-progress', action='store_true')
    args = ap.parse_args(argv)
    if args.threads < 0 or args.save_every < 1:
        ap.error('--threads must be >= 0 and --save-every >= 1')
    if args.threads:
        torch.set_num_threads(args.threads)
    made = {'generator': str(args.generator), 'encoder': str(args.encoder), 'steps': args.steps,
            'seed': args.seed, 'rule': subgoals.GROUND_TRUTH_RULE}
    try:
        encoder = representation.load_encoder(args.encoder)
        model = load_generator(args.generator)
        planner = SubgoalPlanner(model, encoder, text_encoder_for(model.config),
                                 SamplingConfig(steps=args.steps, seed=args.seed))
        done = {}
        if args.out.exists():
            done, before = generated_goals.load(args.out)
            if before != made:
                raise ValueError(f'{args.out} was made with {before}, this run asks for {made}; '
                                 'use another --out')
        bags = episodes.find_bags(args.bags)
        demos = episodes.iter_arguments(args, log=lambda m: print(m, file=sys.stderr), skip=set(done))
    except (generated_goals.GoalCacheError, CheckpointError, episodes.EpisodeError, ValueError, OSError) as err:
        ap.exit(1, f'cache_goals: error: {err}\n')
    todo = [b for b in bags if b.name not in done]
    print(f'cache_goals: {len(bags)} bags, {len(done)} already in {args.out}', file=sys.stderr)
    with tqdm(total=len(todo), desc='subgoals', disable=args.no_progress) as bar:
        for demo in demos:
            done[demo.name] = demo_goals(planner, demo)
            bar.update()
            if bar.n % args.save_every == 0:
                generated_goals.save(args.out, done, made)
    generated_goals.save(args.out, done, made)
    print(f'cache_goals: {sum(len(g.images) for g in done.values())} subgoals of {len(done)} demos in {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
