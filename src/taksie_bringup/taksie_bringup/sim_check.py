"""`ros2 run taksie_bringup sim_check`: the policy against the demos' own goals, in one process.

    sim_check --demos bags/eval --goals final --per-task 1
    sim_check --demos bags/sim --goals replay            # the demos' own action labels

A developer's check, ROS-free and about 5x faster than `evaluate` (which runs the real node graph
over DDS and is what the README's numbers come from). Per demo: the sim bridge's core is arranged
as the demo's scene, then every control step (1/15 s of physics) it renders the camera, asks
`PolicyRunner` for an action, passes it through `safe_target` as the policy node does, and
commands the pose target and the gripper. Goals: the demo's keyframes advanced by the
`ProgressEvaluator` (`keyframes`, as gt_subgoals) or its final frame (`final`, as gt_final).
`replay` sends the demo's own action labels instead: the check of the action interface (do the
labels, executed the way the policy's actions are, reproduce the demonstration?); it runs every
label, and success means the detector fired on the way.

Writes --out/results.jsonl (one line per rollout: success, steps, reflex, closest and final
distance of the TCP to the demo's final TCP, the largest contact force) and --out/summary.md.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from taksie_demos.operator import Style, arrange
from taksie_evaluator.core import EvaluatorConfig, ProgressEvaluator
from taksie_learning import episodes, representation, subgoals
from taksie_policy.core import PolicyRunner, SafetyConfig, UnsafeAction, safe_target
from taksie_policy.data import robot_state
from taksie_policy.model import load_policy
from taksie_sim_bridge.core import POSE_CONTROLS, Bridge, BridgeConfig, Mode
from taksie_sim_bridge.impedance import ImpedanceGains
from taksie_sim_bridge.world import CameraSpec

CONTROL_RATE = 15.0
SETTLE_TICKS = 48  # 0.2 s at 240 Hz, as the operator's SETTLE_START


def rollout(bridge: Bridge, demo: episodes.Episode, goals: str, runner: PolicyRunner | None,
            evaluator: ProgressEvaluator | None, keyframes: np.ndarray | None, steps: int,
            safety: SafetyConfig, integrate: bool) -> dict:
    task, seed = demo.metadata['task'], int(demo.metadata['seed'])
    rng = np.random.default_rng(seed)
    Style.sample(rng)  # the operator drew its style first; the scene's draws follow
    start = arrange(task, bridge.reset(seed=seed), rng)
    if start is None:
        return {'task': task, 'seed': seed, 'success': False, 'reason': 'cannot arrange'}
    bridge.reset(state=start)
    ticks = round(bridge.config.physics_rate / CONTROL_RATE)
    for _ in range(SETTLE_TICKS):
        bridge.step()
    bridge.set_task(task)
    goal_index, goal = 0, (keyframes[0] if goals == 'keyframes' else demo.frames[-1])
    if evaluator is not None:
        evaluator.set_subgoal(goal)
    if runner is not None:
        runner.reset()
    world, final_tcp = bridge.world, demo.ee_pose[-1, :3]
    reference = bridge.tcp_pose() if integrate else None
    success, closest, refused, force = False, np.inf, 0, 0.0
    n = len(demo.actions) if goals == 'replay' else steps
    for t in range(n):
        frame = world.render()
        if evaluator is not None and t:  # the evaluator judges the frame the policy is about to see
            verdict = evaluator.observe(frame, t / CONTROL_RATE)
            if verdict and verdict.request and goal_index < len(keyframes) - 1:
                goal_index += 1
                goal = keyframes[goal_index]
                evaluator.set_subgoal(goal)
        pos, quat = bridge.tcp_pose()
        if goals == 'replay':
            action = demo.actions[t]
        else:
            state = robot_state(world.arm_q(), world.gripper_width()) if runner.model.config.state_dim else None
            action = runner.act(frame, goal, state=state)
        try:
            target, tquat, grip, _ = safe_target(action, pos, quat, safety, reference)
        except UnsafeAction:
            refused += 1
            target, tquat, grip = pos, quat, 1.0 if action[6] >= 0 else -1.0
        if integrate:
            reference = (target, tquat)
        bridge.command_pose(target, tquat, 'base')
        bridge.command_gripper(0.08 if grip > 0 else 0.0)
        for _ in range(ticks):
            bridge.step()
            force = max(force, world.external_force())
            if bridge.mode is Mode.REFLEX:
                break
        closest = min(closest, float(np.linalg.norm(bridge.tcp_pose()[0] - final_tcp)))
        if bridge.mode is Mode.REFLEX:
            break
        if bridge.task_success()[1]:
            success = True
            if goals != 'replay':  # a replay runs to its end: its final TCP is the check
                break
    return {'task': task, 'seed': seed, 'demo': demo.name, 'success': success, 'steps': t + 1,
            'reflex': bridge.errors[0] if bridge.errors else None,
            'reflex_detail': getattr(bridge, 'reflex_detail', None) if bridge.errors else None,
            'closest_m': round(closest, 4),
            'final_m': round(float(np.linalg.norm(bridge.tcp_pose()[0] - final_tcp)), 4),
            'max_force_n': round(force, 1), 'subgoals': goal_index + 1, 'refused': refused}


def summary(rows: list[dict], args) -> str:
    k, n = sum(r['success'] for r in rows), len(rows)
    reflex = sum(bool(r.get('reflex')) for r in rows)
    closest = np.median([r['closest_m'] for r in rows if 'closest_m' in r]) if rows else float('nan')
    lines = [f'sim_check --goals {args.goals} on {args.demos} ({args.policy if args.goals != "replay" else "labels"},'
             f' targets {"integrated" if args.integrate else "from the measured pose"})', '',
             '| rollouts | success | ended by a reflex | median closest TCP distance to the demo\'s final TCP |',
             '|---|---|---|---|', f'| {n} | {k} ({100 * k / max(n, 1):.1f} %) | {reflex} | {100 * closest:.1f} cm |',
             '', '| task | seed | success | steps | reflex | closest (cm) |', '|---|---|---|---|---|---|']
    for r in rows:
        lines.append(f'| {r["task"]} | {r["seed"]} | {"yes" if r["success"] else "no"} | {r.get("steps", "")} | '
                     f'{r.get("reflex") or ""} | {100 * r.get("closest_m", float("nan")):.1f} |')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--demos', type=Path, default=Path('bags/eval'))
    ap.add_argument('--goals', choices=('keyframes', 'final', 'replay'), default='final')
    ap.add_argument('--policy', type=Path, default=Path('checkpoints/policy'))
    ap.add_argument('--encoder', type=Path, default=Path('checkpoints/representation'))
    ap.add_argument('--lambda', dest='lam', type=int, default=60, help='steps a keyframe may be held')
    ap.add_argument('--tasks', default='', help='comma-separated task names (default: all)')
    ap.add_argument('--per-task', type=int, default=1, help='demos per task (0: all)')
    ap.add_argument('--steps', type=int, default=360)
    ap.add_argument('--camera', type=int, default=96)
    ap.add_argument('--max-step', type=float, default=SafetyConfig.max_step,
                    help='translation cap per control step (m), as the policy node\'s max_step')
    ap.add_argument('--measured', dest='integrate', action='store_false',
                    help='apply each action to the measured pose, not to the previous target')
    ap.add_argument('--pose-control', choices=POSE_CONTROLS, default=BridgeConfig.pose_control,
                    help="how the bridge tracks pose targets")
    ap.add_argument('--stiffness', type=float, default=ImpedanceGains.stiffness,
                    help='impedance stiffness (N/m)')
    ap.add_argument('--out', type=Path, default=Path('out/sim_check'))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        eps = episodes.load_all(args.demos, log=lambda m: print(m, file=sys.stderr))
        runner = None if args.goals == 'replay' else PolicyRunner(load_policy(args.policy))
        encoder = representation.load_encoder(args.encoder) if args.goals == 'keyframes' else None
    except (episodes.EpisodeError, ValueError, OSError) as err:
        ap.exit(1, f'sim_check: error: {err}\n')
    if runner is not None and runner.model.config.goal != 'image':
        ap.exit(2, f'sim_check: error: {args.policy} is not goal-image conditioned\n')
    wanted, per_task, demos = set(args.tasks.split(',')) - {''}, {}, []
    for ep in sorted(eps, key=lambda e: e.name):
        task = ep.metadata.get('task')
        if task is None or 'seed' not in ep.metadata or (wanted and task not in wanted):
            continue
        if args.per_task and per_task.get(task, 0) >= args.per_task:
            continue
        per_task[task] = per_task.get(task, 0) + 1
        demos.append(ep)
    if not demos:
        ap.exit(1, f'sim_check: error: no demo with task and seed metadata under {args.demos}\n')
    args.out.mkdir(parents=True, exist_ok=True)
    bridge = Bridge(BridgeConfig(camera=CameraSpec(width=args.camera, height=args.camera),
                                 pose_control=args.pose_control,
                                 gains=ImpedanceGains(stiffness=args.stiffness)))
    evaluator = (ProgressEvaluator(encoder, EvaluatorConfig(lam=args.lam, control_rate=CONTROL_RATE))
                 if encoder is not None else None)
    rows = []
    with (args.out / 'results.jsonl').open('w') as f:
        for i, demo in enumerate(demos):
            started = time.monotonic()
            keyframes = demo.frames[subgoals.select_released(encoder.embed(demo.frames))] if encoder else None
            row = rollout(bridge, demo, args.goals, runner, evaluator, keyframes, args.steps,
                          SafetyConfig(max_step=args.max_step), args.integrate)
            row['wall_s'] = round(time.monotonic() - started, 1)
            rows.append(row)
            f.write(json.dumps(row) + '\n')
            f.flush()
            print(f'{i + 1}/{len(demos)} {row["task"]}: {"success" if row["success"] else "failure"} '
                  f'in {row.get("steps")} steps{" (" + row["reflex"] + ")" if row.get("reflex") else ""}, '
                  f'closest {row.get("closest_m", float("nan")):.3f} m', flush=True)
    bridge.close()
    text = summary(rows, args)
    (args.out / 'summary.md').write_text(text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
