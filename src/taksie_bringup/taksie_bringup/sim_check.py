"""`ros2 run taksie_bringup sim_check`: the policy against the demos' own goals, in one process.

    sim_check --demos bags/eval --goals keyframes --per-task 4 --workers 2
    sim_check --demos bags/sim --goals replay            # the demos' own action labels
    sim_check --goals generated --chains 50              # evaluate's chains, TaKSIE's subgoals (sim_chains)
    sim_check --goals operator --chains 50               # the same chains by the scripted demonstrator

A developer's check, ROS-free and about 5x faster than `evaluate` (which runs the real node graph
over DDS). Per demo: the sim bridge's core is arranged as the demo's scene; for the place tasks
the demo's operator first grasps the block, as it did before its recording started (the task's
precondition: a block in the hand). Then every control step (1/15 s of physics) it renders the
camera and runs `PolicyStep`, the policy node's own control step (model, chunk averaging, safety
filter), and commands the pose target and the gripper. Goals: the demo's keyframes advanced by
the `ProgressEvaluator` (`keyframes`, as gt_subgoals; picked by `--keyframe-rule`, the operator's
waypoints by default), its final frame (`final`, as gt_final), or TaKSIE's own subgoals (`generated`:
the generator's `SubgoalPlanner` on the demo's instruction, a new subgoal from the current frame
whenever the evaluator asks for one, as the generator node makes them; `--generator`).
`replay` sends the demo's own action labels instead: the check of the action interface (do the
labels, executed the way the policy's actions are, reproduce the demonstration?); it runs every
label, and success means the detector fired on the way.

Writes --out/results.jsonl (one line per rollout: success, steps, reflex, the detector's progress
toward its threshold and its least value (below 0: the scene moved the wrong way), closest and
final distance of the TCP to the demo's final TCP, the largest contact force; with keyframes or
generated goals also where the hand stood when the first subgoal was left, against the demo's TCP
at its first keyframe: apart in the plane and in yaw), --out/summary.json (successes, rollouts and
95 % intervals, overall and per task category, the hand's median errors), --out/summary.md and
--out/summary.png (the rates per category). A rerun of the same options and --out resumes: the rollouts in results.jsonl stay and only the others run.
"""
from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from taksie_common import contract, tasks
from taksie_demos.operator import Operator, Style, arrange
from taksie_evaluator.core import EvaluatorConfig, ProgressEvaluator
from taksie_generator.core import SamplingConfig, SubgoalPlanner, text_encoder_for
from taksie_generator.model import load_generator
from taksie_learning import closed_loop, episodes, representation, subgoals
from taksie_learning.checkpoint import CheckpointError
from taksie_policy.core import EXECUTION, EXECUTIONS, GRIPPER_SAMPLES, NOISE, NOISES, PolicyRunner, PolicyStep, SafetyConfig, UnsafeAction, gripper_state, safe_target
from taksie_policy.model import load_policy
from taksie_sim_bridge.core import POSE_CONTROLS, Bridge, BridgeConfig, Mode
from taksie_sim_bridge.impedance import ImpedanceGains
from taksie_sim_bridge.world import CameraSpec, WristCameraSpec


from .methods import GENERATED, PROGRESS
from .sim_report import earlier_rows, hand_error, record

CONTROL_RATE = contract.CONTROL_RATE
SETTLE_TICKS = 48  # 0.2 s at 240 Hz, as the operator's SETTLE_START
PRELUDE_STEPS = 450  # control steps the operator may take to grasp the block (its own MAX_STEPS)


@dataclass
class Setup:
    """What every rollout of one run shares."""

    bridge: Bridge
    goals: str
    policy: PolicyStep | None
    evaluator: ProgressEvaluator | None
    encoder: object | None
    steps: int
    safety: SafetyConfig
    integrate: bool
    keyframe_rule: str = subgoals.GROUND_TRUTH_RULE
    interval: int = 16
    image_delay: int = 0  # control steps the policy's camera frames lag the arm's state
    planner: SubgoalPlanner | None = None  # goals 'generated'
    command_delay: int = 0  # physics ticks from the observation to its command taking effect (the
    # graph's inference and delivery time); the previous command stays in force meanwhile
    subgoal_delay: int = 0  # control steps from a request to its subgoal taking effect (the graph's
    # generation and delivery time); the policy follows the previous subgoal meanwhile
    record: Path | None = None  # goals 'generated': a folder for each rollout's labelled requests
    keyframes_first: int = 0  # goals 'generated': the demo's first N keyframes before TaKSIE's subgoals


def operator_step(bridge: Bridge, operator: Operator, ticks: int) -> bool:
    """One control step of the scripted operator, with Servo twists as its teleop sends them;
    False once it is done. A reflex makes the bridge refuse the command (CommandRejected)."""
    pos, quat = bridge.tcp_pose()
    cmd = operator.update(pos, quat, bridge.world.gripper_width(), bridge.time)
    if cmd.done:
        return False
    bridge.command_gripper(cmd.gripper)
    if cmd.enable:
        bridge.command_twist(cmd.linear, cmd.angular, 'base', bridge.time)
    for _ in range(ticks):
        bridge.step()
    return True


def run_prelude(bridge: Bridge, operator: Operator, ticks: int) -> bool:
    """The operator's unrecorded set-up (the place tasks' grasp); True once its demonstration
    proper begins."""
    for _ in range(PRELUDE_STEPS):
        if operator.phase != 'prelude' or not operator_step(bridge, operator, ticks):
            break
    return operator.phase != 'prelude'


def start(bridge: Bridge, task: str, seed: int, ticks: int, kind: str = 'near') -> bool:
    """The demo's start scene (the arm near the task or, ``kind`` 'far' or 'home', where the
    demo's arm started), its precondition set up as the demonstrator did; False when the scene cannot be
    arranged or the grasp of a place task failed."""
    rng = np.random.default_rng(seed)
    style = Style.sample(rng)  # the operator drew its style first; the scene's draws follow
    scene = arrange(task, bridge.reset(seed=seed), rng, kind)
    if scene is None:
        return False
    bridge.reset(state=scene)
    for _ in range(SETTLE_TICKS):
        bridge.step()
    if tasks.get(task).starts_holding and not run_prelude(bridge, Operator(task, scene, rng, style), ticks):
        return False
    pos, quat = bridge.tcp_pose()
    bridge.command_pose(pos, quat, 'base')  # the demonstration starts from rest
    for _ in range(ticks):
        bridge.step()
    return True


def control(s: Setup, task: str, goal_for, n: int, final_tcp: np.ndarray | None = None,
            actions: np.ndarray | None = None) -> dict:
    """``task`` from the scene as it stands, for at most ``n`` control steps: each step renders the
    camera, lets the evaluator judge the frame and runs the policy's step (or, with ``actions``,
    executes the next label). ``goal_for(i, frame)`` gives subgoal ``i`` for the camera's ``frame``
    (None at the start: the current view) or None to keep the current one; a rollout with
    ``actions`` runs every label, the others end at success or a reflex."""
    bridge, world = s.bridge, s.bridge.world
    ticks = round(bridge.config.physics_rate / CONTROL_RATE)
    bridge.set_task(task)
    task_def, scene0 = tasks.get(task), bridge.scene_state()
    goal, goal_index, pending = goal_for(0, None), 0, None  # pending: (step it takes effect, subgoal)
    if s.evaluator is not None:
        s.evaluator.set_subgoal(goal)
    if s.policy is not None:
        s.policy.hold(world.gripper_width())  # every rollout starts from the gripper the scene gives
    reference = bridge.tcp_pose() if s.integrate else None
    success, closest, refused, force, progress, least = False, np.inf, 0, 0.0, 0.0, 0.0
    fresh, at_once = True, 0  # subgoals the evaluator found reached on their first frame
    frames, wrists = deque(maxlen=s.image_delay + 1), deque(maxlen=s.image_delay + 1)
    for t in range(n):
        frame = world.render()
        frames.append(frame)
        if s.evaluator is not None and t:  # the evaluator judges the frame the policy is about to see
            verdict = s.evaluator.observe(frame, t / CONTROL_RATE)
            if fresh and verdict is not None:  # the first judgement of a subgoal: reached already?
                at_once, fresh = at_once + (verdict.request == 'reached'), False
            nxt = goal_for(goal_index + 1, frame) if verdict and verdict.request and pending is None else None
            pending = (t + s.subgoal_delay, nxt) if nxt is not None else pending
            if pending is not None and t >= pending[0]:
                goal, goal_index, pending, fresh = pending[1], goal_index + 1, None, True
                s.evaluator.set_subgoal(goal)
        pos, quat = bridge.tcp_pose()
        try:
            if actions is not None:
                target, tquat, grip, _ = safe_target(actions[t], pos, quat, s.safety, reference)
                reference = (target, tquat) if s.integrate else None
            else:
                wrist = world.render_wrist() if s.policy.uses_wrist else None
                wrists.append(wrist)
                cmd = s.policy.step(frames[0], pos, quat, goal=goal, arm_q=world.arm_q(), width=world.gripper_width(),
                                    wrist=wrists[0], stamp=bridge.time)
                target, tquat, grip = cmd.position, cmd.orientation, cmd.gripper
        except UnsafeAction:  # as the node: hold where the arm is and start over
            refused += 1
            target, tquat, grip = pos, quat, gripper_state(world.gripper_width())
            if s.policy is not None:
                s.policy.hold(world.gripper_width())
            reference = bridge.tcp_pose() if s.integrate else None
        for tick in range(ticks):
            if tick == min(s.command_delay, ticks - 1):
                bridge.command_pose(target, tquat, 'base')
                bridge.command_gripper(0.08 if grip > 0 else 0.0)
            bridge.step()
            force = max(force, world.external_force())
            if bridge.mode is Mode.REFLEX:
                break
        if final_tcp is not None:
            closest = min(closest, float(np.linalg.norm(bridge.tcp_pose()[0] - final_tcp)))
        if bridge.mode is Mode.REFLEX:
            break
        now = task_def.progress(scene0, bridge.scene_state())
        progress, least = max(progress, now), min(least, now)
        if progress >= 1.0:
            success = True
            if actions is None:  # a replay runs to its end: its final TCP is the check
                break
    row = {'task': task, 'category': task_def.category, 'success': success, 'steps': t + 1,
           'progress': round(progress, 3), 'least_progress': round(least, 3),
           'reflex': bridge.errors[0] if bridge.errors else None,
           'reflex_detail': getattr(bridge, 'reflex_detail', None) if bridge.errors else None,
           'max_force_n': round(force, 1), 'subgoals': goal_index + 1, 'refused': refused}
    if s.evaluator is not None:
        row['reached_at_once'] = at_once
    if final_tcp is not None:
        row.update(closest_m=round(closest, 4), final_m=round(float(np.linalg.norm(bridge.tcp_pose()[0] - final_tcp)), 4))
    return row


def generated_goals(s: Setup, instruction: str):
    """``control``'s goal_for with TaKSIE's subgoals for ``instruction``: a new one from the frame
    whenever the evaluator asks, as the generator node makes them."""
    s.planner.begin(instruction)
    return lambda i, frame: s.planner.next(s.bridge.world.render() if frame is None else frame).image


def demo_goals(s: Setup, demo: episodes.Episode, keyframes: np.ndarray | None):
    """``control``'s goal_for for a demo's rollout: TaKSIE's subgoals on its instruction (after the
    demo's first ``s.keyframes_first`` keyframes), its keyframes one after the other, or its final frame."""
    if s.goals == 'generated':
        made = generated_goals(s, demo.instruction)
        if not s.keyframes_first:
            return made
        return lambda i, frame: keyframes[i] if i < min(s.keyframes_first, len(keyframes)) else made(i, frame)
    if s.goals == 'keyframes':
        return lambda i, frame: keyframes[i] if i < len(keyframes) else None
    return lambda i, frame: demo.frames[-1] if i == 0 else None


def save_requests(s: Setup, demo: episodes.Episode, keys: list, frames: list, success: bool) -> None:
    """The rollout's requests (``frames``, the start first), each labelled with the demo's next
    keyframe (of ``keys``) not reached yet (:func:`taksie_learning.closed_loop.label`), to ``s.record``."""
    emb = s.encoder.embed(demo.frames)
    at = s.encoder.embed(np.stack(frames))
    targets = demo.frames[[closed_loop.label(f, emb, keys, s.evaluator.config.delta) for f in at]]
    closed_loop.save(s.record / f'{demo.name}.safetensors',
                     closed_loop.Requests(np.stack(frames), targets, demo.instruction),
                     {'demo': demo.name, 'task': demo.metadata['task'], 'success': success})


def rollout(s: Setup, demo: episodes.Episode, key_index: list | None) -> dict:
    """One rollout from ``demo``'s start; ``key_index``, the demo's keyframes (goals 'keyframes'
    and 'generated'), also measures where the hand stands when the first subgoal is left against
    the demo's TCP at its first keyframe (:func:`hand_error`)."""
    task, seed = demo.metadata['task'], int(demo.metadata['seed'])
    ticks = round(s.bridge.config.physics_rate / CONTROL_RATE)
    if not start(s.bridge, task, seed, ticks, demo.metadata.get('start', 'near')):
        return {'task': task, 'seed': seed, 'demo': demo.name, 'success': False, 'progress': 0.0,
                'reason': 'cannot set up the start scene'}
    keyframes = demo.frames[key_index] if key_index is not None else None
    replay, goal_for, requested = s.goals == 'replay', demo_goals(s, demo, keyframes), []
    if s.record is not None:  # every request's frame (None: the start's view), kept for its label
        def goal_for(i, frame, ask=goal_for):
            requested.append(s.bridge.world.render() if frame is None else frame)
            return ask(i, requested[-1])
    left = []  # the TCP when the evaluator first asks for the next subgoal
    if key_index is not None and len(key_index):
        def goal_for(i, frame, ask=goal_for):
            if i == 1 and not left:
                left.append(s.bridge.tcp_pose())
            return ask(i, frame)
    row = control(s, task, goal_for, len(demo.actions) if replay else s.steps,
                  demo.ee_pose[-1, :3], demo.actions if replay else None)
    if left:
        row.update(hand_error(left[0], demo.ee_pose[key_index[0]]))
    if s.record is not None:
        save_requests(s, demo, key_index, requested, row['success'])
    return {'task': task, 'category': row.pop('category'), 'seed': seed, 'demo': demo.name, **row}


_WORKER: dict = {}


def make_planner(args, encoder) -> SubgoalPlanner:
    """The generator's planner for ``--goals generated``, as the generator node builds it."""
    model = load_generator(args.generator)
    return SubgoalPlanner(model, encoder, text_encoder_for(model.config), SamplingConfig(
        steps=args.generator_steps, text_scale=args.text_scale, image_scale=args.image_scale,
        seed=args.generator_seed, candidates=args.generator_candidates, history_merge=args.history_merge,
        eta=args.generator_eta))


def _init_worker(args) -> None:
    torch.set_num_threads(1)
    encoder = representation.load_encoder(args.encoder) if args.goals in ('keyframes', 'generated') else None
    planner = make_planner(args, encoder) if args.goals == 'generated' else None
    safety = SafetyConfig(max_step=args.max_step)
    policy = None
    if args.goals not in ('replay', 'operator'):
        runner = PolicyRunner(load_policy(args.policy), execution=args.execution, horizon=args.horizon,
                              samples=args.samples, gripper_samples=args.gripper_samples, noise=args.noise)
        policy = PolicyStep(runner, safety, chain=args.integrate)
    wrist = policy.runner.model.config.wrist_size if policy is not None else 0
    bridge = Bridge(BridgeConfig(camera=CameraSpec(width=args.camera, height=args.camera),
                                 wrist_camera=WristCameraSpec(width=args.wrist_camera, height=args.wrist_camera),
                                 wrist_camera_enabled=bool(wrist),
                                 pose_control=args.pose_control, gains=ImpedanceGains(stiffness=args.stiffness)))
    evaluator = (ProgressEvaluator(encoder, EvaluatorConfig(delta=args.delta, lam=args.lam, control_rate=CONTROL_RATE))
                 if encoder is not None else None)
    _WORKER['setup'] = Setup(bridge, args.goals, policy, evaluator, encoder, args.steps, safety, args.integrate,
                             args.keyframe_rule, args.interval, args.image_delay, planner, args.command_delay,
                             args.subgoal_delay, args.out / 'requests' if args.record_requests else None,
                             args.keyframes_first)


def renew_bridge(s: Setup) -> None:
    """A new sim for the next rollout (65 ms): a reset one still carries PyBullet's state from the
    rollouts before (the same seed's scene settled 6 mm apart after another rollout), so that a
    rollout's outcome would depend on which worker ran it after which."""
    config = s.bridge.config
    s.bridge.close()
    s.bridge = Bridge(config)


def _run_one(demo: episodes.Episode) -> dict:
    s: Setup = _WORKER['setup']
    renew_bridge(s)
    started = time.monotonic()
    key_index = (subgoals.select(s.keyframe_rule, s.encoder.embed, demo.frames, s.interval, demo)
                 if s.goals in ('keyframes', 'generated') else None)
    row = rollout(s, demo, key_index)
    row['wall_s'] = round(time.monotonic() - started, 1)
    return row


def evaluator_settings(goals: str, lam: int | None = None, delta: float | None = None) -> tuple[int, float]:
    """(lambda, delta) for ``goals``: those given, else those of `evaluate`'s method with these goals
    (generated: taksie's; keyframes: gt_subgoals')."""
    method = GENERATED if goals == 'generated' else PROGRESS
    return (method['lambda'] if lam is None else lam,
            method.get('delta', EvaluatorConfig.delta) if delta is None else delta)


def run_options(args) -> dict:
    """The options that decide a run's outcomes (all but ``--workers``), for resuming it."""
    return {k: str(v) if isinstance(v, Path) else v for k, v in sorted(vars(args).items()) if k != 'workers'}


def choose(eps: list, wanted: set, per_task: int) -> list:
    """The demos to roll out from: each task's first ``per_task`` by name (0: all)."""
    counts_, demos = {}, []
    for ep in sorted(eps, key=lambda e: e.name):
        task = ep.metadata.get('task')
        if task is None or 'seed' not in ep.metadata or (wanted and task not in wanted):
            continue
        if per_task and counts_.get(task, 0) >= per_task:
            continue
        counts_[task] = counts_.get(task, 0) + 1
        demos.append(ep)
    return demos


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--demos', type=Path, default=Path('bags/eval'))
    ap.add_argument('--goals', choices=('keyframes', 'final', 'replay', 'generated', 'operator'), default='final',
                    help='operator: the scripted demonstrator instead of the policy (chains only)')
    ap.add_argument('--policy', type=Path, default=Path('checkpoints/policy'))
    ap.add_argument('--encoder', type=Path, default=Path('checkpoints/representation'))
    ap.add_argument('--generator', type=Path, default=Path('checkpoints/generator'),
                    help='generated goals: the subgoal generator checkpoint (trained with --encoder)')
    ap.add_argument('--generator-steps', type=int, default=SamplingConfig.steps,
                    help='generated goals: DDIM steps per subgoal, as the generator node\'s steps')
    ap.add_argument('--generator-seed', type=int, default=SamplingConfig.seed,
                    help='generated goals: sampling seed (with the first frame and i, subgoal i\'s), as '
                         'the generator node\'s seed')
    ap.add_argument('--generator-candidates', type=int, default=SamplingConfig.candidates,
                    help='generated goals: samples per subgoal, the medoid in M kept, as the generator '
                         'node\'s candidates')
    ap.add_argument('--generator-eta', type=float, default=SamplingConfig.eta,
                    help='generated goals: noise of each DDIM step, as the generator node\'s eta')
    ap.add_argument('--history-merge', type=float, default=SamplingConfig.history_merge,
                    help='generated goals: similarity in M at which a frame replaces the history\'s last point '
                         'instead of extending it, as the generator node\'s history_merge (default: never)')
    ap.add_argument('--text-scale', type=float, default=SamplingConfig.text_scale,
                    help='generated goals: text guidance scale, as the generator node\'s text_scale')
    ap.add_argument('--image-scale', type=float, default=SamplingConfig.image_scale,
                    help='generated goals: image guidance scale, as the generator node\'s image_scale')
    ap.add_argument('--lambda', dest='lam', type=int,
                    help=f'steps a subgoal may be held (default: as evaluate\'s gt_subgoals, {PROGRESS["lambda"]}; '
                         f'generated: as its taksie, {GENERATED["lambda"]})')
    ap.add_argument('--delta', type=float,
                    help=f'similarity in M at which a subgoal counts as reached (1: never, only --lambda advances; '
                         f'default {EvaluatorConfig.delta}, generated: {GENERATED["delta"]})')
    ap.add_argument('--keyframe-rule', choices=subgoals.RULES, default=subgoals.GROUND_TRUTH_RULE,
                    help='keyframes: how a demo\'s keyframes are picked (select_subgoals --rule)')
    ap.add_argument('--interval', type=int, default=16, help='fixed keyframe rule: frames between keyframes')
    ap.add_argument('--image-delay', type=int, default=0, metavar='STEPS',
                    help='the policy sees camera frames this many control steps old (the latency of a graph)')
    ap.add_argument('--command-delay', type=int, default=0, metavar='TICKS',
                    help='physics ticks (240 Hz) from the observation to its command taking effect, at most one '
                         'control step (the graph\'s inference and delivery time)')
    ap.add_argument('--subgoal-delay', type=int, default=0, metavar='STEPS',
                    help='keyframes, generated: control steps from a request to its subgoal taking effect '
                         '(the graph\'s generation and delivery time)')
    ap.add_argument('--tasks', default='', help='comma-separated task names (default: all)')
    ap.add_argument('--per-task', type=int, default=4, help='demos per task (0: all)')
    ap.add_argument('--steps', type=int, default=360)
    ap.add_argument('--camera', type=int, default=96, help='static camera size (px), as the demos were recorded')
    ap.add_argument('--wrist-camera', type=int, default=WristCameraSpec.width,
                    help='hand camera size (px), as the demos were recorded (rendered for policies that read it)')
    ap.add_argument('--workers', type=int, default=1, help='processes, one core each')
    ap.add_argument('--max-step', type=float, default=SafetyConfig.max_step,
                    help='translation cap per control step (m), as the policy node\'s max_step')
    ap.add_argument('--execution', choices=EXECUTIONS, default=EXECUTION,
                    help='whole chunks open-loop (the node\'s default), the mean of the buffered chunks, or the '
                         'latest chunk\'s first action')
    ap.add_argument('--horizon', type=int, help='open_loop: actions executed per chunk (default: the chunk)')
    ap.add_argument('--samples', type=int, default=1, help='chunks sampled and averaged per prediction')
    ap.add_argument('--noise', choices=NOISES, default=NOISE,
                    help='fresh: new starting noise for every chunk; fixed: one per rollout (the node\'s noise)')
    ap.add_argument('--gripper-samples', type=int, default=GRIPPER_SAMPLES,
                    help='chunks whose mean gripper value decides the gripper (the node\'s gripper_samples)')
    ap.add_argument('--measured', dest='integrate', action='store_false',
                    help='apply each action to the measured pose, not to the previous target')
    ap.add_argument('--pose-control', choices=POSE_CONTROLS, default=BridgeConfig.pose_control,
                    help="how the bridge tracks pose targets")
    ap.add_argument('--stiffness', type=float, default=ImpedanceGains.stiffness,
                    help='impedance stiffness (N/m)')
    ap.add_argument('--record-requests', action='store_true',
                    help='generated goals: write each rollout\'s requests, labelled with the demo\'s next keyframe, '
                         'to --out/requests (taksie_learning.closed_loop; taksie_generator train --closed-loop)')
    ap.add_argument('--keyframes-first', type=int, default=0, metavar='N',
                    help='generated goals: the demo\'s first N keyframes as the first N subgoals, then TaKSIE\'s '
                         '(which of a rollout\'s subgoals cost it)')
    ap.add_argument('--chains', type=int, default=0,
                    help='generated goals: run evaluate\'s first N chains instead of the demos (sim_chains)')
    ap.add_argument('--chain-seed', type=int, default=0, help='chains: seed of their scenes and tasks, as evaluate\'s')
    ap.add_argument('--out', type=Path, default=Path('out/sim_check'))
    return ap


def main(argv=None) -> int:
    ap = parser()
    args = ap.parse_args(argv)
    command = 'sim_check ' + ' '.join(sys.argv[1:] if argv is None else argv)
    wanted = set(args.tasks.split(',')) - {''}
    for name in wanted:
        try:
            tasks.get(name)
        except tasks.UnknownTaskError as err:
            ap.exit(2, f'sim_check: error: {err}\n')
    if args.workers < 1:
        ap.exit(2, 'sim_check: error: --workers must be at least 1\n')
    if args.image_delay < 0 or args.subgoal_delay < 0:
        ap.exit(2, 'sim_check: error: --image-delay and --subgoal-delay must be >= 0\n')
    if not 0 <= args.command_delay < round(BridgeConfig.physics_rate / CONTROL_RATE):
        ap.exit(2, 'sim_check: error: --command-delay must lie in [0, one control step of physics ticks)\n')
    if args.interval < 1:
        ap.exit(2, 'sim_check: error: --interval must be at least 1\n')
    if args.keyframes_first < 0 or (args.keyframes_first and (args.goals != 'generated' or args.chains)):
        ap.exit(2, 'sim_check: error: --keyframes-first needs --goals generated on demos and must be >= 0\n')
    if args.chains < 0 or (args.chains and args.goals not in ('generated', 'operator')):
        ap.exit(2, 'sim_check: error: --chains needs --goals generated or operator and must be >= 0\n')
    if args.record_requests and (args.goals != 'generated' or args.chains):
        ap.exit(2, 'sim_check: error: --record-requests needs --goals generated on demos (no --chains)\n')
    if args.goals == 'operator' and not args.chains:
        ap.exit(2, 'sim_check: error: --goals operator runs chains: give --chains N\n')
    args.lam, args.delta = evaluator_settings(args.goals, args.lam, args.delta)
    try:
        EvaluatorConfig(delta=args.delta, lam=args.lam)
    except ValueError as err:
        ap.exit(2, f'sim_check: error: {err}\n')
    try:
        eps = [] if args.chains else episodes.load_all(args.demos, log=lambda m: print(m, file=sys.stderr))
        if args.goals not in ('replay', 'operator') and load_policy(args.policy).config.goal != 'image':
            ap.exit(2, f'sim_check: error: {args.policy} is not goal-image conditioned\n')
        if args.goals in ('keyframes', 'generated'):
            encoder = representation.load_encoder(args.encoder)
        if args.goals == 'generated':
            make_planner(args, encoder)  # a missing checkpoint, a mismatched encoder, bad steps: named here
    except (episodes.EpisodeError, CheckpointError, ValueError, OSError) as err:
        ap.exit(1, f'sim_check: error: {err}\n')
    demos = [] if args.chains else choose(eps, wanted, args.per_task)
    if not (demos or args.chains):
        ap.exit(1, f'sim_check: error: no demo with task and seed metadata under {args.demos}\n')
    try:
        before = earlier_rows(args.out, 'chains.jsonl' if args.chains else 'results.jsonl', run_options(args),
                              'seed' if args.chains else 'demo')
    except ValueError as err:
        ap.exit(1, f'sim_check: error: {err}\n')
    if args.chains:
        from .sim_chains import run  # it builds on this module
        run(args, command, before)
        return 0
    todo = [d for d in demos if d.name not in before]
    if before:
        print(f'sim_check: {len(demos) - len(todo)} of {len(demos)} rollouts already in {args.out}', file=sys.stderr)
    with multiprocessing.get_context('spawn').Pool(args.workers, initializer=_init_worker, initargs=(args,)) as pool:
        record(pool.imap(_run_one, todo), len(demos), args.out, command,
               [before[d.name] for d in demos if d.name in before])
    return 0


if __name__ == '__main__':
    sys.exit(main())
