"""`ros2 run taksie_bringup oracle`: the policy's diffusion head on privileged state, trained and
rolled out in one process, to tell a vision problem from a data or control problem.

    oracle --bags bags/sim --demos bags/eval --steps 4000 --out out/oracle

The observation is what a camera has to recover: the TCP pose, the gripper width, the 7 arm
joints, the start scene (block poses, drawer, slider, switch, rebuilt from each demo's seed) and
the task (one-hot; the start scene fixes where its goal is). The encoder is an MLP instead of the
conv net; the head, the action chunks, the loss (`--objective`), the sampler, the chunk averaging and the
safety filter are the policy's own. If this reaches the goals where the image policy does not,
the image encoder is the bottleneck; if it does not either, the data or the execution is.
Writes --out/train_log.json and the rollouts as `sim_check` does (results.jsonl, summary.*).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from taksie_common import tasks
from taksie_common.scene_state import BLOCKS, SceneState
from taksie_demos.operator import Style, arrange
from taksie_learning import episodes
from taksie_policy.core import EXECUTIONS, ChunkExecutor, Command, SafetyConfig, draw_chunk, gripper_state, safe_target
from taksie_policy.data import chunks, extend
from taksie_policy.model import (OBJECTIVES, PolicyConfig, action_loss, build_policy, inference_scheduler,
                                 training_scheduler)
from taksie_sim_bridge.core import Bridge, BridgeConfig
from taksie_sim_bridge.world import CameraSpec

from . import sim_check, sim_report

TASK_NAMES = sorted(tasks.TASKS)
FEATURES = 3 + 4 + 1 + 7 + 18 + len(TASK_NAMES)


def scene_features(state: SceneState) -> np.ndarray:
    """(15,) block positions and yaws (as cos, sin) and the drawer, slider and switch."""
    parts = []
    for name in BLOCKS:
        block = state.blocks[name]
        parts += [*block.pos, np.cos(block.yaw), np.sin(block.yaw)]
    return np.array(parts[:15] + [state.drawer, state.slider, state.switch], np.float64)


def start_scenes(eps: list) -> dict:
    """Episode name -> start scene, rebuilt as the demonstrator drew it from the seed."""
    bridge, scenes = Bridge(), {}
    try:
        for ep in eps:
            task, seed = ep.metadata.get('task'), ep.metadata.get('seed')
            if task is None or seed is None:
                continue
            rng = np.random.default_rng(int(seed))
            Style.sample(rng)
            start = arrange(task, bridge.reset(seed=int(seed)), rng)
            if start is not None:
                scenes[ep.name] = scene_features(start)
    finally:
        bridge.close()
    return scenes


def features(pos, quat, width, arm_q, scene: np.ndarray, task: str) -> np.ndarray:
    """(..., FEATURES) privileged observation."""
    pos, quat = np.asarray(pos, np.float32), np.asarray(quat, np.float32)
    quat = quat * np.where(quat[..., 3:4] < 0, -1.0, 1.0)
    lead = pos.shape[:-1]
    onehot = np.zeros(len(TASK_NAMES), np.float32)
    onehot[TASK_NAMES.index(task)] = 1.0
    return np.concatenate([pos, quat.astype(np.float32), np.asarray(width, np.float32)[..., None], np.asarray(arm_q, np.float32),
                           np.broadcast_to(scene.astype(np.float32), lead + scene.shape),
                           np.broadcast_to(onehot, lead + onehot.shape)], axis=-1)


class Oracle(nn.Module):
    """MLP encoder of the privileged observation + the policy's diffusion head."""

    def __init__(self, chunk: int = 4, film: bool = False, blocks: int = 3, objective: str = 'diffusion') -> None:
        super().__init__()
        self.head = build_policy(PolicyConfig(image_size=16, channels=(8,), chunk=chunk, film=film, blocks=blocks,
                                              objective=objective))
        e = self.head.config.embed_dim
        self.encoder = nn.Sequential(nn.Linear(FEATURES, e), nn.SiLU(), nn.Linear(e, e), nn.SiLU(), nn.Linear(e, e))
        self.register_buffer('mean', torch.zeros(FEATURES))
        self.register_buffer('std', torch.ones(FEATURES))

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return self.encoder((x - self.mean) / self.std)


def dataset(eps: list, scenes: dict, chunk: int, k_delta: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Per step of every (extended) demo: the privileged observation and the action chunk."""
    xs, ys = [], []
    for ep in eps:
        if ep.name not in scenes:
            continue
        idx = np.arange(len(ep.frames))
        x = features(ep.ee_pose[:, :3], ep.ee_pose[:, 3:], ep.gripper, ep.joints[:, :7], scenes[ep.name],
                     ep.metadata['task'])
        x = np.concatenate([x, np.repeat(x[-1:], k_delta, axis=0)])
        _, acts = extend(np.zeros((len(idx), 1), np.float32), ep.actions, k_delta)
        xs.append(x)
        ys.append(np.stack([chunks(acts, i, chunk) for i in range(len(x))]))
    return np.concatenate(xs), np.concatenate(ys)


def train(model: Oracle, x: np.ndarray, y: np.ndarray, steps: int, batch: int, seed: int) -> list:
    torch.manual_seed(seed)
    model.mean.copy_(torch.as_tensor(x.mean(0)))
    model.std.copy_(torch.as_tensor(x.std(0) + 1e-3))
    model.head.set_statistics(y.reshape(-1, 7))
    opt = torch.optim.AdamW(model.parameters(), lr=3e-4, weight_decay=1e-6)
    sched = training_scheduler(model.head.config)
    rng = np.random.default_rng(seed)
    xt, yt = torch.as_tensor(x), torch.as_tensor(y)
    log = []
    for step in (bar := tqdm(range(steps), desc='oracle')):
        i = torch.as_tensor(rng.integers(len(x), size=batch))
        loss = action_loss(model.head, sched, model.encode(xt[i]), yt[i])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if (step + 1) % 100 == 0:
            log.append({'step': step + 1, 'loss': loss.item()})
            bar.set_postfix(loss=f'{loss.item():.4f}')
    return log


class OracleStep:
    """`PolicyStep`'s interface over the oracle; the start scene and the task come from the bridge
    when a rollout starts (:meth:`hold`)."""

    uses_wrist = False

    def __init__(self, model: Oracle, bridge: Bridge, safety: SafetyConfig, executor: ChunkExecutor,
                 seed: int = 0) -> None:
        self.model, self.bridge, self.safety, self.executor = model.eval(), bridge, safety, executor
        self.scheduler = inference_scheduler(model.head.config)
        self.generator = torch.Generator().manual_seed(seed)
        self.reference = None
        self.scene = self.task = None

    def hold(self, width: float | None = None) -> None:
        self.executor.reset(None if width is None else gripper_state(width))
        self.reference = None
        self.scene, self.task = scene_features(self.bridge.scene_state()), self.bridge.task_success()[0]

    def _predict(self, x: torch.Tensor) -> np.ndarray:
        with torch.no_grad():
            obs = self.model.encode(x)
        return draw_chunk(self.model.head, obs, self.generator, self.scheduler)

    def step(self, frame, pos, quat, *, goal=None, text=None, arm_q=None, width=None, wrist=None) -> Command:
        x = torch.as_tensor(features(pos, quat, width, arm_q, self.scene, self.task))[None]
        action = self.executor.next(lambda: self._predict(x))
        target, tquat, grip, clamped = safe_target(action, pos, quat, self.safety, self.reference)
        self.reference = (target, tquat)
        return Command(target, tquat, grip, clamped)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    episodes.add_arguments(ap, split=False)
    ap.add_argument('--demos', type=Path, default=Path('bags/eval'), help='the demos whose scenes are rolled out')
    ap.add_argument('--per-task', type=int, default=2)
    ap.add_argument('--steps', type=int, default=4000)
    ap.add_argument('--batch', type=int, default=256)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--rollout-steps', type=int, default=360)
    ap.add_argument('--film', action='store_true', help='the FiLM-conditioned head')
    ap.add_argument('--blocks', type=int, default=3, help='residual blocks of the head')
    ap.add_argument('--chunk', type=int, default=4, help='actions predicted per step')
    ap.add_argument('--objective', choices=OBJECTIVES, default='diffusion', help='as train --objective')
    ap.add_argument('--execution', choices=EXECUTIONS, default='average', help='as sim_check --execution')
    ap.add_argument('--horizon', type=int, help='actions executed open-loop per chunk (default: all)')
    ap.add_argument('--out', type=Path, default=Path('out/oracle'))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        train_eps = episodes.load_all(args.bags, log=lambda m: print(m, file=sys.stderr))
        test_eps = sim_check.choose(episodes.load_all(args.demos, log=lambda m: print(m, file=sys.stderr)),
                                    set(), args.per_task)
    except (episodes.EpisodeError, ValueError, OSError) as err:
        ap.exit(1, f'oracle: error: {err}\n')
    if not train_eps or not test_eps:
        ap.exit(1, f'oracle: error: no demonstrations under {args.bags} or {args.demos}\n')
    model = Oracle(chunk=args.chunk, film=args.film, blocks=args.blocks, objective=args.objective)
    x, y = dataset(train_eps, start_scenes(train_eps), model.head.config.chunk)
    log = train(model, x, y, args.steps, args.batch, args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / 'train_log.json').write_text(json.dumps(log) + '\n')
    bridge = Bridge(BridgeConfig(camera=CameraSpec(width=96, height=96)))
    safety = SafetyConfig()
    setup = sim_check.Setup(bridge, 'final', OracleStep(model, bridge, safety,
                                                           ChunkExecutor(args.chunk, args.execution, args.horizon)), None, None,
                            args.rollout_steps, safety, True)
    sim_report.record((sim_check.rollout(setup, demo, None) for demo in test_eps), len(test_eps), args.out,
                     'oracle ' + ' '.join(sys.argv[1:] if argv is None else argv))
    return 0


if __name__ == '__main__':
    sys.exit(main())
