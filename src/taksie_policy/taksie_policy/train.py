"""`ros2 run taksie_policy train`: goal-conditioned behaviour cloning from bags.

    train --bags bags/sim --out checkpoints/policy              # D-GCBC, TaKSIE's policy
    train --bags bags/sim --out checkpoints/policy_lcbc --goal language   # D-LCBC baseline

Windows of k in [k_min, k_max] steps with the goal at the window's end (the final state repeated
k_delta times), the same crop and colour jitter on observation and goal, DDPM noise loss on
action chunks, EMA weights (what --out holds: config.json + model.safetensors, parameters in
float16, the action statistics inside), and the loss on held-out demos (name-hash split) every --val-every
steps, AdamW with a warm-up and a cosine decay to 0 at --steps. The float32 raw and EMA weights,
optimizer and run state live in --out/train; rerunning resumes (exactly, with the same --steps: the
decay ends there). --init DIR starts from a checkpoint's weights and statistics instead of from
scratch (fine-tuning: a sim-trained policy on real demos, or a policy on a grown data set); the
run's architecture flags must describe that checkpoint. --generated-goals FILE (taksie_generator
cache_goals) with --generated-share S swaps a share S of the windows for ones whose goal is the
generator's subgoal for the stretch of the demo they start in, so the policy also learns to follow
what the generator draws.
Writes --out/train/loss.png.
"""
from __future__ import annotations

import argparse
import copy
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from taksie_learning import checkpoint, episodes, generated_goals
from taksie_learning.checkpoint import CheckpointError
from taksie_learning.cli import DEVICES, int_tuple, resolve_device
from taksie_learning.images import resize_frames
from taksie_learning.training import STATE_FILE, Run, ema_update, finish

from .data import (MOTION_STATE_DIM, STATE_DIM, WindowConfig, augment, chunks, extend, robot_state, sample_windows,
                   swap_generated, tcp_motions)
from .model import (OBJECTIVES, DiffusionPolicy, PolicyConfig, action_loss, build_policy, images_to_input, load_policy,
                    save_policy, training_scheduler, with_low_rank_projections)

SCHEDULES = ('cosine', 'constant')


def learning_rate(cfg: 'TrainConfig', step: int) -> float:
    """The learning rate of step ``step`` (0-based) under ``cfg.schedule``."""
    if cfg.schedule == 'constant':
        return cfg.lr
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    done = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, done)))


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 4000
    batch: int = 64
    lr: float = 3e-4
    ema: float = 0.999
    val_every: int = 250
    val_windows: int = 256
    checkpoint_every: int = 500
    seed: int = 0
    # 'cosine': linear warm-up over `warmup` steps, then a cosine decay to 0 at `steps` (Diffusion
    # Policy's and lerobot's recipe); 'constant': lr throughout (every run before the committed policy of round four)
    schedule: str = 'cosine'
    warmup: int = 500

    def __post_init__(self) -> None:
        for name in ('steps', 'batch', 'val_every', 'val_windows', 'checkpoint_every'):
            if getattr(self, name) < 1:
                raise ValueError(f'{name} = {getattr(self, name)!r} must be at least 1')
        if self.schedule not in SCHEDULES:
            raise ValueError(f'schedule = {self.schedule!r} must be one of {SCHEDULES}')
        if self.warmup < 0:
            raise ValueError(f'warmup = {self.warmup!r} must be >= 0')
        if not 0.0 <= self.ema < 1.0:
            raise ValueError(f'ema = {self.ema!r} must lie in [0, 1)')
        if not self.lr > 0:
            raise ValueError(f'lr = {self.lr!r} must be positive')


@dataclass
class Demos:
    frames: list  # per episode uint8 (T', S, S, 3), extended
    actions: list  # per episode float32 (T', 7), extended
    text: list  # per episode (text_dim,) pooled instruction embedding, or None
    states: list  # per episode float32 (T', STATE_DIM) robot state, extended
    wrist: list | None = None  # per episode uint8 (T', W, W, 3) hand camera frames, extended
    generated: list | None = None  # per episode uint8 (J, S, S, 3) generated subgoals, or None
    segments: list | None = None  # per episode (J, 2) [start, end) frames each subgoal covers, or None

    @property
    def lengths(self) -> list:
        return [len(f) for f in self.frames]


def prepare_episode(ep, size: int, window: WindowConfig, wrist_size: int = 0, motion: bool = False,
                    goals: generated_goals.DemoGoals | None = None) -> dict:
    """What training keeps of one episode: frames at the model's sizes, extended by k_delta;
    with ``motion`` the robot state holds the TCP's motion over the last step (none while the
    final state is held); with ``goals`` its generated subgoals at the model's size."""
    frames, actions = extend(resize_frames(ep.frames, size), ep.actions, window.k_delta)
    state = robot_state(ep.joints[:, :7], ep.gripper, tcp_motions(ep.ee_pose) if motion else None)
    held = state[-1:].copy()
    if motion:
        held[:, STATE_DIM:] = 0.0
    wrist = None
    if wrist_size:
        if ep.wrist is None:
            raise episodes.EpisodeError(f'{ep.name}: the policy reads the hand camera, the bag has none')
        wrist = extend(resize_frames(ep.wrist, wrist_size), ep.actions, window.k_delta)[0]
    if goals is not None and goals.segments[-1, 1] >= len(ep.frames):
        raise episodes.EpisodeError(f'{ep.name}: its generated subgoals reach frame {goals.segments[-1, 1]}, '
                                    f'the demo has {len(ep.frames)} (made from another recording?)')
    return {'frames': frames, 'actions': actions, 'wrist': wrist, 'instruction': ep.instruction,
            'states': np.concatenate([state, np.repeat(held, window.k_delta, axis=0)]),
            'generated': None if goals is None else resize_frames(goals.images, size),
            'segments': None if goals is None else goals.segments}


def collect(items: list, text=None) -> Demos:
    """:class:`Demos` from :func:`prepare_episode` outputs; ``text`` pools the instructions."""
    pooled = text.pooled([it['instruction'] for it in items]).numpy() if text is not None and items else None
    wrist, segments = [it['wrist'] for it in items], [it.get('segments') for it in items]
    have_goals = any(s is not None for s in segments)
    return Demos([it['frames'] for it in items], [it['actions'] for it in items],
                 [pooled[i] if pooled is not None else None for i in range(len(items))],
                 [it['states'] for it in items], None if all(w is None for w in wrist) else wrist,
                 [it.get('generated') for it in items] if have_goals else None, segments if have_goals else None)


def batch(model, demos: Demos, rows: np.ndarray, window: WindowConfig, gen: torch.Generator | None,
          generated: np.ndarray | None = None):
    """(observation embedding, action chunks) for (episode, start, goal) rows on the model's
    device; augmented (on the CPU) if gen. Where ``generated`` is set, goal indexes the episode's
    generated subgoals instead of its frames."""
    device = model.action_mean.device
    obs = images_to_input(np.stack([demos.frames[e][s] for e, s, _ in rows]))
    goal = None
    if model.config.goal == 'image':
        flags = np.zeros(len(rows), bool) if generated is None else generated
        goal = images_to_input(np.stack([demos.generated[e][g] if f else demos.frames[e][g]
                                         for (e, _, g), f in zip(rows, flags)]))
    if gen is not None:
        obs, goal = augment(obs, goal, gen, goal_blur=window.goal_blur)
    text = None
    if model.config.goal == 'language':
        text = torch.as_tensor(np.stack([demos.text[e] for e, _, _ in rows])).to(device)
    state = None
    if model.config.state_dim:
        state = torch.as_tensor(np.stack([demos.states[e][s] for e, s, _ in rows])).to(device)
    wrist = None
    if model.config.wrist_size:
        wrist = images_to_input(np.stack([demos.wrist[e][s] for e, s, _ in rows]))
        if gen is not None:
            wrist = augment(wrist, None, gen)[0]
        wrist = wrist.to(device)
    acts = torch.as_tensor(np.stack([chunks(demos.actions[e], s, window.chunk) for e, s, _ in rows])).to(device)
    return model.encode(obs.to(device), None if goal is None else goal.to(device), text, state, wrist), acts


def validation_loss(model, demos: Demos, window: WindowConfig, cfg: TrainConfig) -> float:
    rng = np.random.default_rng(12345)
    rows = sample_windows(demos.lengths, cfg.val_windows, window, rng)
    gen = torch.Generator().manual_seed(12345)
    sched = training_scheduler(model.config)
    model.eval()
    with torch.no_grad():
        losses = []
        for i in range(0, len(rows), 128):
            obs, acts = batch(model, demos, rows[i:i + 128], window, None)
            losses.append(float(action_loss(model, sched, obs, acts, generator=gen)) * len(obs))
    return sum(losses) / len(rows)


def plot_losses(history: list, path: Path, ylabel: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.5))
    plotted = False
    for key, label in (('loss', 'train (batch)'), ('val', 'held-out (EMA)')):
        pts = [(h['step'], h[key]) for h in history if key in h]
        if pts:
            ax.plot(*zip(*pts), label=label)
            plotted = True
    ax.set_xlabel('step')
    ax.set_ylabel(ylabel)
    ax.set_yscale('log')
    if plotted:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def config_difference(a: PolicyConfig, b: PolicyConfig) -> str:
    """'field: a against b' for every field where the two configs differ."""
    da, db = asdict(a), asdict(b)
    return ', '.join(f'{k}: {da[k]!r} against {db[k]!r}' for k in da if da[k] != db[k])


def initial_policy(directory: Path, pcfg: PolicyConfig) -> DiffusionPolicy:
    """The float32 policy of checkpoint ``directory``, which must have ``pcfg``'s architecture, or
    full projections where ``pcfg`` asks for low-rank ones (then they are factored by SVD)."""
    model = load_policy(directory).float()
    if pcfg.project_rank and not model.config.project_rank:
        model = with_low_rank_projections(model, pcfg.project_rank)
    if model.config != pcfg:
        raise CheckpointError(f'{directory}: --init is another architecture than this run asks for '
                              f'({config_difference(model.config, pcfg)}; first the checkpoint, then the run)')
    return model


def train(demos: Demos, held_out: Demos | None, cfg: TrainConfig, pcfg: PolicyConfig, window: WindowConfig,
          out: Path, *, progress: bool = True, device: torch.device = torch.device('cpu'),
          init: Path | None = None, generated_goals_file: Path | None = None) -> dict:
    """Trains (or resumes) a run in ``out``; ``init``: a checkpoint directory of ``pcfg``'s
    architecture whose weights and statistics a fresh run starts from; ``generated_goals_file``:
    where ``demos.generated`` came from (window.generated_share > 0 needs them)."""
    if window.generated_share and demos.segments is None:
        raise ValueError('generated_share > 0 needs demos with generated subgoals (--generated-goals)')
    out = Path(out)
    run_dir = out / 'train'
    torch.manual_seed(cfg.seed)
    run = Run(run_dir / STATE_FILE, {'train': asdict(cfg)}, seed=cfg.seed)
    run.require('window', asdict(window))
    run.require('init', None if init is None else str(init))
    run.require('generated_goals', None if generated_goals_file is None else str(generated_goals_file))
    if run.resumed:
        model, ema = load_policy(run_dir), load_policy(run_dir / 'ema')
        if model.config != pcfg:
            raise CheckpointError(f'{out}: the run was started with another policy config '
                                  f'({config_difference(model.config, pcfg)})')
    else:
        if init is None:
            model = build_policy(pcfg)
            model.set_statistics(np.concatenate(demos.actions), np.concatenate(demos.states))
        else:
            model = initial_policy(init, pcfg)
        ema = copy.deepcopy(model)
    model, ema = model.to(device), ema.to(device)
    model.train()
    ema.eval()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=1e-6)
    if run.step:
        checkpoint.load_optimizer(run_dir, opt)  # torch moves the state to the parameters' device
    sched = training_scheduler(pcfg)

    def save() -> None:
        save_policy(out, ema, half=True)
        save_policy(run_dir, model)
        save_policy(run_dir / 'ema', ema)
        checkpoint.save_optimizer(run_dir, opt)
        plot_losses(run.history, run_dir / 'loss.png',
                    'noise MSE' if pcfg.objective == 'diffusion' else 'chunk L1')

    for step in run.steps(cfg.steps, save, every=cfg.checkpoint_every, desc='policy', progress=progress):
        rows, generated = sample_windows(demos.lengths, cfg.batch, window, run.rng), None
        if window.generated_share:
            rows, generated = swap_generated(rows, demos.segments, window.generated_share, run.rng)
        obs, acts = batch(model, demos, rows, window, run.gen, generated)
        loss = action_loss(model, sched, obs, acts, generator=run.gen)
        for group in opt.param_groups:
            group['lr'] = learning_rate(cfg, step)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        ema_update(ema, model, step, cfg.ema)
        n = step + 1
        if held_out is not None and (n % cfg.val_every == 0 or n == cfg.steps):
            val = validation_loss(ema, held_out, window, cfg)
            run.log({'step': n, 'loss': loss.item(), 'val': val}, loss=f'{loss.item():.4f}', val=f'{val:.4f}')
        elif n % 50 == 0 or n == cfg.steps:
            run.log({'step': n, 'loss': loss.item()}, loss=f'{loss.item():.4f}')
        elif n % 10 == 0:
            run.show(loss=f'{loss.item():.4f}')
    vals = [h['val'] for h in run.history if 'val' in h]
    return {'step': run.step, 'loss': run.history[-1]['loss'] if run.history else None,
            'val': vals[-1] if vals else None, 'steps_per_s': round(run.steps_per_s, 2),
            'demos': len(demos.frames), 'held_out': len(held_out.frames) if held_out else 0}


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    episodes.add_arguments(ap)
    ap.add_argument('--out', type=Path, required=True)
    ap.add_argument('--goal', choices=('image', 'language'), default='image',
                    help='image: goal-conditioned (D-GCBC); language: instruction-conditioned (D-LCBC)')
    ap.add_argument('--size', type=int, default=64, help='image size (px)')
    ap.add_argument('--channels', type=int_tuple, default=PolicyConfig.channels,
                    help='encoder channels, one stride-2 level each, comma-separated (default %(default)s)')
    ap.add_argument('--chunk', type=int, default=PolicyConfig.chunk, help='actions predicted per step')
    ap.add_argument('--objective', choices=OBJECTIVES, default=PolicyConfig.objective,
                    help='diffusion: DDPM on the chunk (default); regression: one deterministic chunk, L1 loss')
    ap.add_argument('--wrist', type=int, default=0, metavar='PX',
                    help='also read the hand camera at this size (px); 0: the static camera only')
    ap.add_argument('--no-state', action='store_true',
                    help='images (and language) only: no joint positions and gripper width input')
    ap.add_argument('--no-motion', action='store_true',
                    help='a state without the TCP\'s motion over the last control step')
    ap.add_argument('--steps', type=int, default=TrainConfig.steps)
    ap.add_argument('--batch', type=int, default=TrainConfig.batch)
    ap.add_argument('--lr', type=float, default=TrainConfig.lr)
    ap.add_argument('--lr-schedule', choices=SCHEDULES, default=TrainConfig.schedule,
                    help='cosine: warm-up, then a cosine decay to 0 at --steps (default); constant: --lr throughout')
    ap.add_argument('--warmup', type=int, default=TrainConfig.warmup, help='cosine: warm-up steps')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--k-min', type=int, default=WindowConfig.k_min)
    ap.add_argument('--k-max', type=int, default=WindowConfig.k_max)
    ap.add_argument('--k-delta', type=int, default=WindowConfig.k_delta)
    ap.add_argument('--final-share', type=float, default=WindowConfig.final_share,
                    help='share of windows whose goal is the demo\'s final frame (default %(default)s)')
    ap.add_argument('--first-share', type=float, default=WindowConfig.first_share,
                    help='share of windows that start at the demo\'s first frame, where every rollout starts '
                         '(default %(default)s)')
    ap.add_argument('--goal-blur', type=float, default=WindowConfig.goal_blur,
                    help='share of goal images blurred (a Gaussian of 0.5-1.5 px), as generated subgoals are soft '
                         '(default %(default)s)')
    ap.add_argument('--generated-goals', type=Path, metavar='FILE',
                    help='the generator\'s subgoals for these demos (taksie_generator cache_goals)')
    ap.add_argument('--generated-share', type=float, default=WindowConfig.generated_share,
                    help='share of windows whose goal is the generated subgoal of the stretch they start in '
                         '(needs --generated-goals; default %(default)s)')
    ap.add_argument('--val-every', type=int, default=TrainConfig.val_every)
    ap.add_argument('--checkpoint-every', type=int, default=TrainConfig.checkpoint_every)
    ap.add_argument('--device', choices=DEVICES, default='auto', help='where to train (auto: CUDA if present)')
    ap.add_argument('--threads', type=int, default=0,
                    help='torch CPU threads; 0 keeps torch\'s default (every core). Give each of two trainings '
                         'side by side 1: more threads than cores stall both (measured: 4-6x slower)')
    ap.add_argument('--init', type=Path, metavar='DIR',
                    help='start from this checkpoint (config.json + model.safetensors) instead of from scratch: '
                         'its weights and action statistics; the architecture flags must match it')
    ap.add_argument('--project-rank', type=int, default=PolicyConfig.project_rank, metavar='R',
                    help='project each camera\'s features through R numbers (0: one full Linear); with --init '
                         'of a full checkpoint its projections start as their rank-R SVD')
    ap.add_argument('--no-progress', action='store_true')
    return ap


def main(argv=None) -> int:
    ap = parser()
    args = ap.parse_args(argv)
    if args.threads < 0:
        ap.error('--threads must be >= 0')
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        cfg = TrainConfig(steps=args.steps, batch=args.batch, lr=args.lr, seed=args.seed,
                          schedule=args.lr_schedule, warmup=args.warmup,
                          val_every=args.val_every, checkpoint_every=args.checkpoint_every)
        pcfg = PolicyConfig(goal=args.goal, image_size=args.size, channels=args.channels,
                            state_dim=0 if args.no_state else STATE_DIM if args.no_motion else MOTION_STATE_DIM,
                            wrist_size=args.wrist, chunk=args.chunk, objective=args.objective,
                            control_rate=args.rate, project_rank=args.project_rank)
        window = WindowConfig(k_min=args.k_min, k_max=args.k_max, k_delta=args.k_delta, chunk=pcfg.chunk,
                              final_share=args.final_share, first_share=args.first_share,
                              goal_blur=args.goal_blur, generated_share=args.generated_share)
        if bool(args.generated_goals) != bool(args.generated_share):
            raise ValueError('--generated-goals and --generated-share > 0 go together')
        cache = generated_goals.load(args.generated_goals)[0] if args.generated_goals else {}
        device = resolve_device(args.device)
        if args.init is not None:
            initial_policy(args.init, pcfg)  # before the minutes of loading the bags
        train_items, val_items = episodes.from_arguments(
            args, log=lambda m: print(m, file=sys.stderr),
            transform=lambda ep: prepare_episode(ep, args.size, window, args.wrist,
                                                 pcfg.state_dim == MOTION_STATE_DIM, cache.get(ep.name)))
        if cache and not any(it['segments'] is not None for it in train_items):
            raise ValueError(f'{args.generated_goals}: none of the training demos under {args.bags} is in it')
    except (episodes.EpisodeError, CheckpointError, generated_goals.GoalCacheError, ValueError, OSError) as err:
        ap.exit(1, f'train: error: {err}\n')
    text = None
    if args.goal == 'language':
        from taksie_learning.text import MiniLMText
        text = MiniLMText()
    demos = collect(train_items, text)
    held_out = collect(val_items, text) if val_items else None
    return finish(ap, lambda: train(demos, held_out, cfg, pcfg, window, args.out,
                                    progress=not args.no_progress, device=device, init=args.init,
                                    generated_goals_file=args.generated_goals))


if __name__ == '__main__':
    sys.exit(main())
