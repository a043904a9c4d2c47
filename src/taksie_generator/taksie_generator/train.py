"""`ros2 run taksie_generator train`: the generator's two training stages, from bags.

    train --bags bags --encoder checkpoints/representation --out checkpoints/generator_stage1 --stage 1
    train --bags bags --encoder checkpoints/representation --out checkpoints/generator --stage 2 \\
          --init checkpoints/generator_stage1

Stage 1 fine-tunes the unconditional model on every demo frame (text, image and progress all
dropped), which the paper calls key to realism. Stage 2 trains on (current keyframe -> next
keyframe) pairs with their run-time progress history, co-training the GRU, with InstructPix2Pix
conditioning dropout. Ground-truth subgoals are picked by --keyframe-rule (`select_subgoals --rule`):
the operator's waypoints by default, as the policy's ground-truth keyframes; `fixed` with
--interval gives the SuSIE-style baseline. `--closed-loop DIR` adds the requests the generator met in
closed loop (`sim_check --goals generated --record-requests`), labelled with the demos' keyframes,
to stage 2's pairs.
--out gets the published checkpoint (config.json + model.safetensors, parameters in float16);
the float32 weights, optimizer and run state live in --out/train, and rerunning resumes from them.
A sample grid (current | generated | ground truth) is written to --out/samples every
--sample-every steps.
"""

import argparse
import copy
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from tqdm import tqdm

from taksie_learning import checkpoint, closed_loop, episodes, representation, subgoals
from taksie_learning.checkpoint import CheckpointError
from taksie_learning.cli import int_tuple
from taksie_learning.images import resize_frames
from taksie_learning.text import CLIPText, MiniLMText
from taksie_learning.training import STATE_FILE, Run, ema_update, finish

from .data import Pair, all_frames, history_batch, keyframe_pairs
from .model import (PREDICTION_TYPES, GeneratorConfig, build_generator, condition_dropout, images_to_tensor,
                    load_generator, save_generator)
from .sampling import change_weights, diffusion_loss, make_scheduler, sample

@dataclass(frozen=True)
class TrainConfig:
    stage: int = 2
    steps: int = 8000
    batch: int = 32
    lr: float = 5e-4
    dropout: float = 0.05  # InstructPix2Pix: each of text / text+image / image
    checkpoint_every: int = 500
    sample_every: int = 500
    sample_steps: int = 10
    seed: int = 0
    keyframe_rule: str = subgoals.GROUND_TRUTH_RULE  # stage 2's subgoals (subgoals.select)
    interval: int = 20  # the fixed rule's steps between subgoals
    # EMA of the weights (0: none; the published checkpoint is then the raw weights, as for the
    # generators trained before 22 December). Diffusion models sample from averaged weights.
    ema: float = 0.0
    # stage 2: extra loss weight on the pixels the subgoal changes (sampling.change_weights; 0:
    # the plain mean, as every generator before 24 December)
    change_weight: float = 0.0
    # stage 2: share of each batch drawn from the early pairs (a history of at most EARLY_HISTORY
    # frames: a demo's first two subgoals, a rollout's first two requests), the subgoals that bring
    # the hand to where the manipulation begins; 0: every pair alike, as every generator before
    early_share: float = 0.0

    def __post_init__(self):
        if not 0.0 <= self.early_share <= 1.0:
            raise ValueError(f'early_share = {self.early_share!r} must lie in [0, 1]')
        if self.early_share and self.stage == 1:
            raise ValueError('early_share: stage 1 draws frames, not pairs')
        if not (self.change_weight >= 0.0 and np.isfinite(self.change_weight)):
            raise ValueError(f'change_weight = {self.change_weight!r} must be a finite number >= 0')
        if self.change_weight and self.stage == 1:
            raise ValueError('change_weight: stage 1 has no current image to compare the target with')
        if not 0.0 <= self.ema < 1.0:
            raise ValueError(f'ema = {self.ema!r} must lie in [0, 1)')
        if self.stage not in (1, 2):
            raise ValueError(f'stage = {self.stage!r} must be 1 or 2')
        if self.keyframe_rule not in subgoals.RULES:
            raise ValueError(f'keyframe_rule = {self.keyframe_rule!r} is not one of {subgoals.RULES}')
        for name in ('steps', 'batch', 'checkpoint_every', 'sample_every', 'sample_steps', 'interval'):
            if getattr(self, name) < 1:
                raise ValueError(f'{name} = {getattr(self, name)!r} must be at least 1')


@dataclass
class Data:
    frames: list  # per episode uint8 (T, S, S, 3)
    features: list  # per episode float32 (T, F): M's embedding of each frame
    tokens: list  # per episode (L, D) text tokens of the instruction
    masks: list  # per episode (L,)
    keys: list  # per demo subgoal indices (the keyframe rule's)
    instructions: list  # per episode
    # closed-loop pairs (add_requests), over episodes appended after the demos: each holds one
    # rollout's request frames, then their labels
    requests: list = field(default_factory=list)


def prepare(eps: list, encoder, text, size: int, *, rule: str = subgoals.GROUND_TRUTH_RULE,
            interval: int = 20) -> Data:
    """Frames at the generator's size, M's features, tokens, and the subgoal frames picked by
    ``rule`` (:func:`taksie_learning.subgoals.select`; ``interval`` is the fixed rule's)."""
    frames, features, tokens, masks, keys = [], [], [], [], []
    for ep in tqdm(eps, desc='embedding', unit='demo'):
        frames.append(resize_frames(ep.frames, size))
        emb = encoder.embed(ep.frames)
        features.append(emb.astype(np.float32))
        keys.append(subgoals.select(rule, lambda _frames, emb=emb: emb, ep.frames, interval, ep))
        tok, mask = text.encode([ep.instruction])
        tokens.append(tok[0])
        masks.append(mask[0])
    return Data(frames, features, tokens, masks, keys, [ep.instruction for ep in eps])


def add_requests(data: Data, rollouts: list, encoder, text, size: int, per_rollout: int) -> None:
    """Appends closed-loop requests (:class:`taksie_learning.closed_loop.Requests`, one per rollout)
    to stage 2's pairs: request j's frame -> its label, its history the rollout's requests up to j
    (as the planner's at run time). A stalled rollout asks hundreds of times from near one frame:
    at most ``per_rollout`` requests of each, evenly spread, become pairs."""
    for r in tqdm(rollouts, desc='closed-loop requests', unit='rollout'):
        e, j = len(data.frames), len(r.frames)
        data.frames.append(np.concatenate([resize_frames(r.frames, size), resize_frames(r.targets, size)]))
        data.features.append(np.concatenate([encoder.embed(r.frames), encoder.embed(r.targets)]).astype(np.float32))
        tok, mask = text.encode([r.instruction])
        data.tokens.append(tok[0])
        data.masks.append(mask[0])
        data.instructions.append(r.instruction)
        kept = np.unique(np.linspace(0, j - 1, min(j, per_rollout)).round().astype(int))
        data.requests.extend(Pair(e, int(i), j + int(i), tuple(range(int(i) + 1))) for i in kept)


def own_requests(recorded: list, eps: list, log=print) -> list:
    """The requests of the recorded ``(demo name, requests)`` whose demo is one of ``eps``, this
    training's side of the split: a held-out demo's requests would teach its keyframes to the
    generator that `quality` then judges on them. Raises ValueError when none is left."""
    names = {e.name for e in eps}
    kept = [r for name, r in recorded if name in names]
    if recorded and not kept:
        raise ValueError(f'--closed-loop: none of the {len(recorded)} recorded rollouts is of a demo this training '
                         'reads (held out, or not under --bags)')
    if len(kept) < len(recorded):
        log(f'closed loop: {len(recorded) - len(kept)} of {len(recorded)} rollouts left out, their demos held out '
            'or not under --bags')
    return kept


EARLY_HISTORY = 2  # an early pair's history holds at most this many generation points


def early_pairs(pairs: list) -> np.ndarray:
    """Indices of the ``pairs`` whose history holds at most EARLY_HISTORY frames."""
    return np.array([i for i, p in enumerate(pairs) if len(p.history) <= EARLY_HISTORY], dtype=np.int64)


def pick_pairs(rng: np.random.Generator, n_pairs: int, batch: int, share: float,
               early: np.ndarray | None) -> np.ndarray:
    """``batch`` pair indices: uniform, or with ``share`` of them (binomially) from ``early``."""
    if not share:
        return rng.integers(n_pairs, size=batch)
    n = rng.binomial(batch, share)
    return np.concatenate([early[rng.integers(len(early), size=n)], rng.integers(n_pairs, size=batch - n)])


def batch_tensors(data: Data, cfg: TrainConfig, gcfg: GeneratorConfig, rng: np.random.Generator,
                  null: tuple, pairs: list, frames_index: list, early: np.ndarray | None = None) -> tuple:
    """(target, current or None in stage 1, tokens, mask, history, history_len) for one batch;
    ``early``: :func:`early_pairs` of ``pairs`` (needed when ``cfg.early_share`` is set)."""
    if cfg.stage == 1:
        picks = [frames_index[i] for i in rng.integers(len(frames_index), size=cfg.batch)]
        target = images_to_tensor(np.stack([data.frames[e][t] for e, t in picks]))
        current = None  # stage 1 drops the image: zeros in the model's space (see train)
        tokens = null[0].expand(cfg.batch, *null[0].shape).clone()
        mask = null[1].expand(cfg.batch, *null[1].shape).clone()
        history = torch.zeros(cfg.batch, 1, gcfg.feature_dim)
        history_len = torch.zeros(cfg.batch, dtype=torch.long)
        return target, current, tokens, mask, history, history_len
    chosen = [pairs[i] for i in pick_pairs(rng, len(pairs), cfg.batch, cfg.early_share, early)]
    target = images_to_tensor(np.stack([data.frames[p.episode][p.target] for p in chosen]))
    current = images_to_tensor(np.stack([data.frames[p.episode][p.current] for p in chosen]))
    tokens = torch.stack([data.tokens[p.episode] for p in chosen])
    mask = torch.stack([data.masks[p.episode] for p in chosen])
    h, n = history_batch(data.features, chosen, gcfg.max_history)
    return target, current, tokens, mask, torch.as_tensor(h), torch.as_tensor(n)


def write_grid(model, scheduler, data: Data, pairs: list, cfg: TrainConfig, null: tuple,
               path: Path) -> None:
    """Rows of current | generated | ground truth for a few fixed pairs."""
    chosen = pairs[:: max(1, len(pairs) // 4)][:4]
    current = np.stack([data.frames[p.episode][p.current] for p in chosen])
    truth = np.stack([data.frames[p.episode][p.target] for p in chosen])
    tokens = torch.stack([data.tokens[p.episode] for p in chosen])
    mask = torch.stack([data.masks[p.episode] for p in chosen])
    h, n = history_batch(data.features, chosen, model.config.max_history)
    model.eval()
    with torch.no_grad():
        made = sample(model, scheduler, current, tokens, mask, null[0], null[1], torch.as_tensor(h),
                      torch.as_tensor(n), steps=cfg.sample_steps, seed=0).numpy()
    model.train()
    rows = [np.concatenate([c, g, t], axis=1) for c, g, t in zip(current, made, truth)]
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(rows, axis=0)).save(path)


def train(data: Data, cfg: TrainConfig, gcfg: GeneratorConfig, out: Path, *, null: tuple,
          init: Path | None = None, progress: bool = True) -> dict:
    torch.manual_seed(cfg.seed)
    out = Path(out)
    run_dir = out / 'train'
    run = Run(run_dir / STATE_FILE, {'train': asdict(cfg)}, seed=cfg.seed)
    run.require('stage', cfg.stage)
    if cfg.stage == 2:
        run.require('keyframes', {'rule': cfg.keyframe_rule, 'interval': cfg.interval})
        run.require('closed_loop_pairs', len(data.requests) or None)  # None: as runs before the option
    if init is not None:  # the architecture is the init checkpoint's, also when resuming
        gcfg = checkpoint.read_config(init, GeneratorConfig)
    if run.resumed:
        model = load_generator(run_dir)
        if model.config != gcfg:
            raise CheckpointError(f'{out}: the checkpoint was built with another generator config')
    else:
        model = build_generator(gcfg) if init is None else load_generator(init)
    model.train()
    ema = None
    if cfg.ema:
        ema = load_generator(run_dir / 'ema') if run.resumed else copy.deepcopy(model)
    published = model if ema is None else ema
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr)
    if run.step:
        checkpoint.load_optimizer(run_dir, opt)
    scheduler = make_scheduler(gcfg)
    pairs = keyframe_pairs(data.keys) + data.requests
    early = early_pairs(pairs) if cfg.early_share else None
    if early is not None and not len(early):
        raise ValueError(f'early_share: no pair has a history of at most {EARLY_HISTORY} frames')
    frames_index = all_frames([len(f) for f in data.frames])

    def save() -> None:
        save_generator(out, published, half=True)
        save_generator(run_dir, model)
        if ema is not None:
            save_generator(run_dir / 'ema', ema)
        checkpoint.save_optimizer(run_dir, opt)

    for step in run.steps(cfg.steps, save, every=cfg.checkpoint_every, desc=f'stage {cfg.stage}',
                          progress=progress):
        target, current, tokens, mask, history, history_len = batch_tensors(
            data, cfg, gcfg, run.rng, null, pairs, frames_index, early)
        weights = None
        if cfg.change_weight:  # stage 2 only (TrainConfig refuses it at stage 1)
            weights = change_weights(target, current, cfg.change_weight, model.space_shape[-1])
        target = model.encode(target)
        current = model.encode(current) if cfg.stage == 2 else torch.zeros_like(target)
        if cfg.stage == 2:
            d = condition_dropout(tokens, mask, current, null[0], null[1], p=cfg.dropout, generator=run.gen)
            tokens, mask, current = d.text_tokens, d.text_mask, d.current
        loss = diffusion_loss(model, scheduler, target, current, tokens, mask, history, history_len,
                              generator=run.gen, weights=weights)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if ema is not None:
            ema_update(ema, model, step, cfg.ema)
        n = step + 1
        if n % 50 == 0 or n == cfg.steps:
            run.log({'step': n, 'loss': float(loss.item())}, loss=f'{loss.item():.4f}')
        elif n % 10 == 0:
            run.show(loss=f'{loss.item():.4f}')
        if cfg.stage == 2 and (n % cfg.sample_every == 0 or n == cfg.steps):
            write_grid(published, scheduler, data, pairs, cfg, null, out / 'samples' / f'step_{n:06d}.png')
    return {'step': run.step, 'loss': run.history[-1]['loss'] if run.history else None,
            'steps_per_s': run.steps_per_s, 'pairs': len(pairs), 'closed_loop_pairs': len(data.requests),
            'frames': len(frames_index)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    episodes.add_arguments(ap)
    ap.add_argument('--encoder', type=Path, default=Path('checkpoints/representation'),
                    help='M: its features feed the progress GRU and pick the subgoals')
    ap.add_argument('--out', type=Path, required=True)
    ap.add_argument('--stage', type=int, choices=(1, 2), default=2)
    ap.add_argument('--init', type=Path, default=None, help='start from this checkpoint (stage 1 for 2)')
    ap.add_argument('--steps', type=int, default=8000)
    ap.add_argument('--batch', type=int, default=32)
    ap.add_argument('--lr', type=float, default=5e-4)
    ap.add_argument('--ema', type=float, default=TrainConfig.ema,
                    help='decay of an exponential moving average of the weights, published instead of the raw '
                         'weights (e.g. 0.999; default %(default)s: none)')
    ap.add_argument('--change-weight', type=float, default=TrainConfig.change_weight,
                    help='stage 2: extra loss weight on the pixels the subgoal changes from the current image '
                         '(the arm, the hand, what they move); default %(default)s: the plain mean')
    ap.add_argument('--early-share', type=float, default=TrainConfig.early_share,
                    help='stage 2: share of each batch from the first two pairs of a demo or rollout (default 0)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--sample-every', type=int, default=500)
    ap.add_argument('--checkpoint-every', type=int, default=500)
    ap.add_argument('--size', type=int, default=64, help='image size (px)')
    ap.add_argument('--prediction', choices=PREDICTION_TYPES, default=None,
                    help=f'what the UNet predicts (default {GeneratorConfig.prediction_type}; with --init, the '
                         'init checkpoint\'s, which this must match)')
    ap.add_argument('--channels', type=int_tuple, default=GeneratorConfig.block_out_channels,
                    help='UNet channels per level, comma-separated (default %(default)s)')
    ap.add_argument('--fold', type=int, default=GeneratorConfig.fold,
                    help='pixel-unshuffle factor: the UNet runs on a (size / fold)^2 grid of 3 fold^2 channels '
                         '(default %(default)s; with --init, as --channels, the init checkpoint\'s)')
    ap.add_argument('--keyframe-rule', choices=subgoals.RULES, default=subgoals.GROUND_TRUTH_RULE,
                    help="stage 2's subgoals: the operator's waypoints (default), the released or "
                         "paper rule on M, or every --interval steps (fixed: the SuSIE-style baseline)")
    ap.add_argument('--interval', type=int, default=20, help='fixed rule: steps between subgoals')
    ap.add_argument('--closed-loop', type=Path, action='append', default=[], metavar='DIR',
                    help='stage 2: also train on the closed-loop requests in DIR (sim_check --record-requests: the '
                         'frames the policy reached with TaKSIE\'s subgoals, labelled with the demo\'s next '
                         'keyframe); repeatable')
    ap.add_argument('--per-rollout', type=int, default=16,
                    help='closed loop: requests of one rollout kept as pairs at most (default %(default)s)')
    ap.add_argument('--pretrained', type=Path, default=None,
                    help='the large configuration: a local diffusers Stable Diffusion 1.5 / '
                         'InstructPix2Pix directory (UNet, VAE and CLIP text encoder from it)')
    ap.add_argument('--no-progress', action='store_true')
    args = ap.parse_args(argv)
    try:
        cfg = TrainConfig(stage=args.stage, steps=args.steps, batch=args.batch, lr=args.lr,
                          seed=args.seed, sample_every=args.sample_every,
                          checkpoint_every=args.checkpoint_every, keyframe_rule=args.keyframe_rule,
                          interval=args.interval, ema=args.ema,
                          change_weight=args.change_weight, early_share=args.early_share)
        encoder = representation.load_encoder(args.encoder)
        prediction = {} if args.prediction is None else {'prediction_type': args.prediction}
        if args.init is not None and args.prediction is not None:
            started = checkpoint.read_config(args.init, GeneratorConfig).prediction_type
            if started != args.prediction:
                raise ValueError(f'--prediction {args.prediction}: {args.init} predicts {started!r}')
        if args.closed_loop and args.stage == 1:
            raise ValueError('--closed-loop: stage 1 trains on demo frames only')
        if args.per_rollout < 1:
            raise ValueError(f'--per-rollout {args.per_rollout}: must be at least 1')
        recorded = [r for d in args.closed_loop for r in closed_loop.load_dir(d)]
        train_eps, _ = episodes.from_arguments(args, log=lambda m: print(m, file=sys.stderr))
        rollouts = own_requests(recorded, train_eps, log=lambda m: print(m, file=sys.stderr))
        if args.pretrained is not None:
            text = CLIPText(args.pretrained)
            gcfg = GeneratorConfig(image_size=args.size, feature_dim=encoder.dim, text_dim=text.dim,
                                   pretrained=str(args.pretrained.resolve()), **prediction)
        else:
            text = MiniLMText()
            gcfg = GeneratorConfig(image_size=args.size, feature_dim=encoder.dim,
                                   block_out_channels=args.channels, fold=args.fold, **prediction)
    except (episodes.EpisodeError, CheckpointError, closed_loop.RequestsError, ValueError, OSError) as err:
        ap.exit(1, f'train: error: {err}\n')
    null = tuple(v[0] for v in text.encode(['']))
    data = prepare(train_eps, encoder, text, args.size, rule=cfg.keyframe_rule, interval=cfg.interval)
    add_requests(data, rollouts, encoder, text, args.size, args.per_rollout)
    return finish(ap, lambda: train(data, cfg, gcfg, args.out, null=null, init=args.init,
                                    progress=not args.no_progress))


if __name__ == '__main__':
    sys.exit(main())
