"""`ros2 run taksie_bringup evaluate`: closed-loop rollouts of TaKSIE and its baselines over ROS.

    evaluate --demos bags/eval --methods taksie,gt_subgoals,gt_final --out out/eval
    evaluate --methods taksie,lcbc --per-task 1 --chains 20 --workers 2

Every rollout starts from the scene of one evaluation demo (its task and seed, arranged exactly as
the scripted operator arranged it) and runs up to --steps control steps (15 Hz, sim time); success
is the bridge's task detector. Each method runs its own graph of separate processes (the runner's
`Graph`): the sim bridge and the method's nodes. This process is the experimenter: it resets the
scene, starts the task, sends the command, releases the e-stop for the rollout and engages it after.
For ground-truth goal methods it also answers the evaluator's requests with the demo's own keyframes
(the released rule on M) or shows the demo's final frame.

A chain (`--chains N`, CALVIN's LH-MTLC) starts from the random scene of its seed, samples 5 tasks
from it (`taksie_common.chains`: preconditions hold in sequence, categories distinct), and runs
them one after the other without a reset; the first failure ends it. Chains need no demo, so the
ground-truth goal methods skip them.

Results go to --out/<method>/results.jsonl (single tasks) and chains.jsonl, one line per rollout or
chain; a rerun skips what is already there. `--workers N` runs N graphs at once, each on its own ROS
domain and with every N-th rollout. --out/report.md holds the tables, chains.png the success
against chain position. `--record` also writes each rollout as a bag (camera, subgoals, commands,
progress) and a filmstrip.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image
from std_msgs.msg import Bool, Float32, Float64, String
from std_srvs.srv import Trigger

from taksie_common import bags, chains, tasks
from taksie_common import contract as c
from taksie_common.contract import CONTROL_RATE
from taksie_demos.operator_node import SETTLE_START, DemoClient, Driver, episode_seed, start_scene
from taksie_learning import episodes, representation, subgoals
from taksie_ros import convert
from taksie_ros.qos import profile

from .filmstrip import filmstrip
from taksie_common.report import table, wilson
from .runner import Graph, GraphError, NodeSpec, apply_overrides, parse_set

CHAIN_LENGTH = 5
CHAIN_GOALS = ('generated', 'language')  # chains need no demo: its scene is random


@dataclass(frozen=True)
class Method:
    name: str
    description: str
    goals: str  # 'generated', 'keyframes' (demo), 'final' (demo), 'language'
    generator: dict | None = None  # generator node parameters; None: no generator
    evaluator: dict | None = None  # evaluator node parameters; None: no evaluator
    policy: dict = field(default_factory=dict)


FIXED = {'delta': 1.0, 'lambda': 20}  # never "reached": a new subgoal every 20 steps (SuSIE)
# The paper's lambda = 20 fits its 16-step keyframe intervals; the released rule gives ours a median
# interval of 56 steps (p75 94) on these demos, so a subgoal may be held 60 steps before a new one.
PROGRESS = {'lambda': 60}
METHODS = {m.name: m for m in (
    Method('taksie', 'TaKSIE: progress keyframes, evaluator, progress encoder, negative prompts',
           'generated', {}, PROGRESS),
    Method('fixed20', 'SuSIE-style: fixed-interval generator, a subgoal every 20 steps', 'generated',
           {'checkpoint': 'checkpoints/generator_fixed20'}, FIXED),
    Method('gt_subgoals', "ground-truth subgoals: the demo's keyframes, advanced by the evaluator",
           'keyframes', None, PROGRESS),
    Method('gt_final', "ground-truth final goal only: the demo's last frame", 'final'),
    Method('lcbc', 'language-conditioned policy (D-LCBC), no subgoals', 'language',
           policy={'checkpoint': 'checkpoints/policy_lcbc'}),
    Method('no_evaluator', 'TaKSIE without the progress evaluator: a new subgoal every 20 steps',
           'generated', {}, FIXED),
    Method('no_progress', 'TaKSIE without the progress encoder (empty history)', 'generated',
           {'progress': False}, PROGRESS),
    Method('no_negative', 'TaKSIE without negative prompts', 'generated', {'negative_prompts': False},
           PROGRESS),
)}


@dataclass(frozen=True)
class Rollout:
    task: str
    seed: int
    demo: str  # the demo bag whose scene (and goals) it uses

    @property
    def key(self) -> str:
        return f'{self.task}/{self.seed}'


@dataclass(frozen=True)
class Chain:
    seed: int  # of the random scene, and of the chain sampled from it
    length: int = 5

    @property
    def key(self) -> str:
        return f'chain/{self.seed}'


def chain_seeds(n: int, seed: int) -> list[int]:
    """``n`` scene seeds for chains, stable per (seed, index) and apart from the demos' seeds."""
    return [episode_seed(seed, 'chain', i) for i in range(n)]


def row_key(row: dict) -> str:
    return f'chain/{row["chain"]}' if 'chain' in row else f'{row["task"]}/{row["seed"]}'


def method_graph(method: Method, camera: int, real_time_factor: float, overrides: dict | None = None) -> list[NodeSpec]:
    sim = {'use_sim_time': True}
    nodes = [NodeSpec('sim_bridge', 'taksie_sim_bridge', 'node',
                      {'camera_width': camera, 'camera_height': camera, 'real_time_factor': real_time_factor})]
    if method.generator is not None:
        nodes.append(NodeSpec('generator', 'taksie_generator', 'node', {**sim, **method.generator}))
    if method.evaluator is not None:
        nodes.append(NodeSpec('evaluator', 'taksie_evaluator', 'node', {**sim, **method.evaluator}))
    nodes.append(NodeSpec('policy', 'taksie_policy', 'node', {**sim, **method.policy}))
    apply_overrides(nodes, overrides or {}, strict=False)  # a method may lack the node named
    return nodes


class Experimenter(DemoClient):
    """The operator's view of the sim plus the TaKSIE topics an experimenter drives."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.pub_command = self.create_publisher(String, c.COMMAND.topic, profile(c.COMMAND))
        self.recover = self.create_client(Trigger, c.ERROR_RECOVERY[0])
        self.reflex = None  # the robot's current errors while it is in a reflex (the real FR3's too)
        self.create_subscription(DiagnosticArray, c.DIAGNOSTICS.topic, self._on_diagnostics,
                                 profile(c.DIAGNOSTICS))
        self.pub_estop = self.create_publisher(Bool, c.ESTOP.topic, profile(c.ESTOP))
        self.pub_servo = self.create_publisher(TwistStamped, c.SERVO_TWIST.topic, profile(c.SERVO_TWIST))
        self.pub_width = self.create_publisher(Float64, c.GRIPPER_WIDTH.topic, profile(c.GRIPPER_WIDTH))
        self.pub_subgoal = self.create_publisher(Image, c.SUBGOAL.topic, profile(c.SUBGOAL))
        self.pub_info = self.create_publisher(String, c.SUBGOAL_INFO.topic, profile(c.SUBGOAL_INFO))
        self.create_subscription(String, c.SUBGOAL_INFO.topic, self._on_info, profile(c.SUBGOAL_INFO))
        self.create_subscription(String, c.SUBGOAL_REQUEST.topic, self._on_request, profile(c.SUBGOAL_REQUEST))
        self.info = None
        self.infos = []
        self.requests = 0
        self.goals = None  # ground-truth goal images being served, and the index in force
        self.goal_index = 0
        self.recorder = None

    def _on_info(self, msg):
        info = json.loads(msg.data)
        if info.get('source') != 'experimenter':
            self.info = info
            self.infos.append(info)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if 'robot_mode' in values:
                reflex = values['robot_mode'] == 'reflex'
                self.reflex = (values.get('current_errors') or 'reflex') if reflex else None

    def _on_request(self, msg):
        self.requests += 1
        if self.goals is not None and self.goal_index < len(self.goals) - 1:
            self.goal_index += 1
            self.show_goal()

    def show_goal(self) -> None:
        frame = self.goals[self.goal_index]
        self.pub_subgoal.publish(convert.rgb_to_image(frame, self.now(), 'camera_color_optical_frame'))
        self.pub_info.publish(String(data=json.dumps({'source': 'experimenter', 'index': self.goal_index})))

    def estop(self, engaged: bool) -> None:
        self.pub_estop.publish(Bool(data=engaged))

    def set_up(self, command, now: float) -> None:
        """A scripted operator's command straight to the arm (Servo twist, gripper width): the
        set-up of a task's precondition, as the demonstrator made it before recording."""
        self.pub_width.publish(Float64(data=float(command.gripper)))
        if command.enable:
            self.pub_servo.publish(convert.twist_stamped(command.linear, command.angular, now, 'base'))


class RolloutRecorder:
    """Subscribes what a rollout is judged by and writes it to a bag."""

    TOPICS = ((c.CAMERA_IMAGE, Image), (c.SUBGOAL, Image), (c.TARGET_POSE, PoseStamped),
              (c.GRIPPER_WIDTH, Float64), (c.PROGRESS, Float32), (c.SUBGOAL_REQUEST, String),
              (c.SUBGOAL_INFO, String), (c.COMMAND, String))

    def __init__(self, node: Experimenter) -> None:
        self.node, self.writer = node, None
        for stream, cls in self.TOPICS:
            node.create_subscription(cls, stream.topic, self._writer_for(stream), profile(stream), raw=True)

    def _writer_for(self, stream):
        def write(raw: bytes) -> None:
            if self.writer is not None:
                self.writer.write(stream.topic, self.node.get_clock().now().nanoseconds, raw)
        return write

    def start(self, path: Path) -> None:
        self.writer = bags.BagWriter(path, storage='mcap')
        for stream, _ in self.TOPICS:
            self.writer.add_topic(stream.topic, stream.msg_type, stream.qos)

    def stop(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def demo_goals(demo: episodes.Episode, encoder, rule: str = 'released',
               interval: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """(keyframes, final frame) of a demo: by default the released rule on M, as the generator was
    trained; ``rule`` and ``interval`` as :func:`taksie_learning.subgoals.select` takes them."""
    keys = subgoals.select(rule, encoder.embed, demo.frames, interval, demo)
    return demo.frames[keys], demo.frames[-1:]


def _quiet(driver: Driver, ex: Experimenter) -> None:
    """E-stop engaged and no goals served: the policy's hold lands before the scene changes."""
    ex.estop(True)
    ex.goals = None
    driver.sim_sleep(0.3)


def _recover(driver: Driver, ex: Experimenter) -> None:
    driver.call(ex.recover, Trigger.Request(), 'error recovery')  # a reflex must not outlive its rollout
    ex.reflex = None


def attempt(driver: Driver, ex: Experimenter, method: Method, task_name: str, steps: int,
            goals: np.ndarray | None = None) -> dict:
    """One task from the scene as it stands: the bridge starts judging it, the command goes out
    (and the demo's goals are served, for ground-truth methods), the e-stop is released, and the
    attempt ends at success, after ``steps`` control steps, or at a reflex; the e-stop is engaged
    again after it."""
    task = tasks.get(task_name)
    ex.success = None
    ex.pub_task.publish(String(data=task_name))
    driver.until(lambda: ex.success is not None and ex.success['task'] == task_name, 'the task to start')
    ex.requests, ex.infos = 0, []
    episode = ex.info['episode'] if ex.info else 0
    if goals is not None:
        ex.goals, ex.goal_index = goals, 0
        ex.show_goal()
    ex.pub_command.publish(String(data=task.instruction))
    if method.goals == 'generated':
        driver.until(lambda: ex.info is not None and ex.info['episode'] > episode
                     and ex.info['instruction'] == task.instruction, 'the first subgoal', timeout=120.0)
    ex.estop(False)
    t0 = ex.now()
    end = t0 + steps / CONTROL_RATE
    try:
        driver.until(lambda: ex.now() >= end or ex.reflex is not None
                     or (ex.success and ex.success['task'] == task_name and ex.success['success']),
                     'the rollout', timeout=steps / CONTROL_RATE * 20 + 60)
    finally:
        ex.estop(True)
    success = bool(ex.success and ex.success['task'] == task_name and ex.success['success'])
    return {'task': task_name, 'success': success, 'steps': round((ex.now() - t0) * CONTROL_RATE),
            'reflex': None if success else ex.reflex, 'requests': ex.requests,
            'subgoals': len(ex.infos) if method.goals == 'generated' else ex.goal_index + 1}


def run_rollout(driver: Driver, ex: Experimenter, method: Method, rollout: Rollout, demo, encoder,
                steps: int, record: Path | None = None, keyframe_rule: tuple = ('released', 16)) -> dict:
    """A single task from the scene of its demo."""
    _quiet(driver, ex)
    if start_scene(driver, rollout.task, rollout.seed, setup=ex.set_up) is None:
        return {'task': rollout.task, 'seed': rollout.seed, 'success': False, 'reason': 'cannot set up the scene'}
    _recover(driver, ex)
    goals = None
    if method.goals in ('keyframes', 'final'):
        keyframes, final = demo_goals(demo, encoder, *keyframe_rule)
        goals = keyframes if method.goals == 'keyframes' else final
    if record is not None:
        ex.recorder.start(record)
    try:
        result = attempt(driver, ex, method, rollout.task, steps, goals)
    finally:
        if record is not None:
            ex.recorder.stop()
    return {'seed': rollout.seed, 'demo': rollout.demo, **result}


def run_chain(driver: Driver, ex: Experimenter, method: Method, seed: int, length: int, steps: int,
              record: Path | None = None) -> dict:
    """An LH-MTLC chain: the random scene of ``seed``, the chain sampled from it (deterministic in
    the seed), its tasks one after the other without a reset; the first failure ends the chain."""
    _quiet(driver, ex)
    scene = driver.reset({'seed': int(seed)})
    driver.sim_sleep(SETTLE_START)
    chain = chains.sample_chain(chains.from_scene(scene), seed, length)
    if chain is None:
        return {'chain': seed, 'seed': seed, 'tasks': [], 'completed': 0, 'reason': 'no chain from this scene'}
    _recover(driver, ex)
    if record is not None:
        ex.recorder.start(record)
    subtasks = []
    try:
        for name in chain:
            subtasks.append(attempt(driver, ex, method, name, steps))
            if not subtasks[-1]['success']:
                break
    finally:
        if record is not None:
            ex.recorder.stop()
    completed = sum(r['success'] for r in subtasks)
    return {'chain': seed, 'seed': seed, 'tasks': chain, 'completed': completed,
            'success': completed == len(chain), 'subtasks': subtasks,
            'reflex': next((r['reflex'] for r in subtasks if r.get('reflex')), None)}


def read_results(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def evaluate_method(method: Method, units: list, demos: dict, encoder, args) -> None:
    """Runs the rollouts and chains of ``units`` not yet in ``--out/<method>``'s results."""
    out = args.out / method.name
    out.mkdir(parents=True, exist_ok=True)
    paths = {Rollout: out / 'results.jsonl', Chain: out / 'chains.jsonl'}
    done = {row_key(r) for path in paths.values() for r in read_results(path)}
    todo = [u for u in units if u.key not in done]
    if not todo:
        return
    log = open(out / f'graph{args.shard[0] if args.shard else ""}.log', 'a')
    graph = Graph(method_graph(method, args.camera, args.real_time_factor, args.overrides), domain=args.domain,
                  out=log)
    graph.start()
    ex = Experimenter(parameter_overrides=[Parameter('use_sim_time', value=True)])
    if args.record:
        ex.recorder = RolloutRecorder(ex)
    executor = SingleThreadedExecutor()
    executor.add_node(ex)
    driver = Driver(executor, ex)
    try:
        driver.until(lambda: ex.scene is not None and ex.tcp is not None and ex.gripper_width is not None,
                     'the sim bridge to come up', timeout=180.0)
        driver.until(lambda: ex.pub_estop.get_subscription_count() > 0
                     and (method.generator is None or ex.count_publishers(c.SUBGOAL_INFO.topic) > 1)
                     and (method.evaluator is None or ex.count_publishers(c.SUBGOAL_REQUEST.topic) > 0),
                     f'the {method.name} nodes to come up', timeout=180.0)
        for i, unit in enumerate(todo):
            died = graph.exited()
            if died:
                raise RuntimeError(f'node {died[0]} died (code {died[1]}); see {log.name}')
            chain = isinstance(unit, Chain)
            name = f'chain_{unit.seed}' if chain else f'{unit.task}_{unit.seed}'
            record = out / 'rollouts' / name if args.record else None
            started = time.monotonic()
            if chain:
                result = run_chain(driver, ex, method, unit.seed, unit.length, args.steps, record)
                title = f'{method.name}: chain {" > ".join(result["tasks"])}, {result["completed"]} done'
                verdict = f'{result["completed"]}/{len(result["tasks"])} of the chain'
            else:
                result = run_rollout(driver, ex, method, unit, demos[unit.demo], encoder, args.steps, record,
                                     (args.keyframe_rule, args.interval))
                title = (f'{method.name}: "{tasks.get(unit.task).instruction}" seed {unit.seed}, '
                         f'{"success" if result["success"] else "failure"}')
                verdict = f'{"success" if result["success"] else "failure"} in {result.get("steps")} steps'
            result.update(method=method.name, wall_s=round(time.monotonic() - started, 1))
            if record is not None and record.exists():
                result['filmstrip'] = str(filmstrip(record, out / 'filmstrips' / f'{name}.png',
                                                    title=f'{title} (top: camera, bottom: subgoal in force)'))
            with paths[type(unit)].open('a') as f:
                f.write(json.dumps(result) + '\n')
            print(f'{method.name} {i + 1}/{len(todo)} {name}: {verdict}'
                  f'{" (reflex: " + result["reflex"] + ")" if result.get("reflex") else ""} '
                  f'({result["wall_s"]} s)', flush=True)
    finally:
        try:
            if ex.context.ok():  # rclpy's own SIGINT / SIGTERM handler may have shut it down first
                ex.estop(True)
            executor.shutdown()
            ex.destroy_node()
        finally:
            graph.stop()
            log.close()


def report(results: dict, args, chain_results: dict | None = None) -> str:
    """The markdown report: single tasks per method and per task, then chains (the paper's layout:
    success of 1..5 tasks in a row and the average length), each with 95 % Wilson intervals."""
    lines = []
    if any(results.values()):
        shown = {name: rows for name, rows in results.items() if rows}
        method_rows = []
        for name, rows in shown.items():
            k, n = sum(r['success'] for r in rows), len(rows)
            lo, hi = wilson(k, n)
            method_rows.append([f'{name} ({METHODS[name].description})', f'{100 * k / max(n, 1):.1f} %',
                                f'{100 * lo:.1f}-{100 * hi:.1f} %', n, sum(bool(r.get('reflex')) for r in rows)])
        task_rows = []
        for t in sorted({r['task'] for rows in shown.values() for r in rows}):
            mine = [[r for r in rows if r['task'] == t] for rows in shown.values()]
            task_rows.append([t] + [f'{sum(r["success"] for r in m)}/{len(m)}' for m in mine])
        lines += [f'Single tasks: {args.steps} steps max, demos from {args.demos}.', '',
                  table(['method', 'success', '95 % CI', 'rollouts', 'ended by a reflex'], method_rows),
                  table(['task'] + list(shown), task_rows).rstrip('\n')]
    chain_results = {k: v for k, v in (chain_results or {}).items() if v}
    if chain_results:
        if lines:
            lines.append('')
        chain_rows = []
        for name, rows in chain_results.items():
            n = len(rows)
            cells = []
            for i in range(1, CHAIN_LENGTH + 1):
                k = sum(r['completed'] >= i for r in rows)
                lo, hi = wilson(k, n)
                cells.append(f'{100 * k / n:.0f} % [{100 * lo:.0f}-{100 * hi:.0f}]')
            chain_rows.append([name, n] + cells + [f'{sum(r["completed"] for r in rows) / n:.2f}'])
        lines += [f'Chains of {CHAIN_LENGTH} tasks (LH-MTLC: no reset between tasks, the first failure ends '
                  f'the chain), {args.steps} steps max per task; % of chains completing 1..{CHAIN_LENGTH} '
                  'tasks in a row [95 % CI].', '',
                  table(['method', 'chains'] + [str(i) for i in range(1, CHAIN_LENGTH + 1)] + ['avg. len.'],
                        chain_rows).rstrip('\n')]
    return '\n'.join(lines) + '\n'


def plot_chains(chain_results: dict, path: Path) -> Path | None:
    """Success against chain position per method (with 95 % intervals) as a PNG."""
    chain_results = {k: v for k, v in chain_results.items() if v}
    if not chain_results:
        return None
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.5))
    xs = np.arange(1, CHAIN_LENGTH + 1)
    for name, rows in chain_results.items():
        n = len(rows)
        ks = [sum(r['completed'] >= i for r in rows) for i in xs]
        ci = np.array([wilson(k, n) for k in ks]).T * 100
        ys = np.array(ks) / n * 100
        ax.errorbar(xs, ys, yerr=[ys - ci[0], ci[1] - ys], marker='o', capsize=3, label=f'{name} (n={n})')
    ax.set_xlabel('tasks completed in a row')
    ax.set_ylabel('chains (%)')
    ax.set_xticks(xs)
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def parse_shard(text: str) -> tuple[int, int]:
    try:
        k, n = (int(v) for v in text.split('/'))
    except ValueError:
        raise argparse.ArgumentTypeError(f'--shard {text!r}: expected K/N, e.g. 0/2') from None
    if not 0 <= k < n:
        raise argparse.ArgumentTypeError(f'--shard {text!r}: need 0 <= K < N')
    return k, n


def run_workers(argv: list[str], workers: int, domain: int) -> int:
    """This command again as ``workers`` processes, each a shard of the work on its own domain."""
    procs = [subprocess.Popen([sys.executable, '-m', 'taksie_bringup.evaluate', *argv, '--workers', '1',
                               '--shard', f'{k}/{workers}', '--domain', str(domain + k), '--no-report'])
             for k in range(workers)]
    try:
        codes = [proc.wait() for proc in procs]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
                proc.wait()
    return max(codes)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--demos', type=Path, default=Path('bags/eval'),
                    help='evaluation demos (not trained on): each gives one rollout its scene and goals')
    ap.add_argument('--methods', default='taksie,gt_subgoals,gt_final',
                    help=f'comma-separated, from: {", ".join(METHODS)}; or all')
    ap.add_argument('--tasks', default='', help='comma-separated task names (default: every task in --demos)')
    ap.add_argument('--per-task', type=int, default=0, help='rollouts per task (0: every demo)')
    ap.add_argument('--no-single', action='store_true', help='chains only: no single-task rollouts')
    ap.add_argument('--chains', type=int, default=0,
                    help=f'chains of {CHAIN_LENGTH} tasks per method (methods with generated or language goals)')
    ap.add_argument('--chain-seed', type=int, default=0, help='seed of the chains\' scenes and tasks')
    ap.add_argument('--steps', type=int, default=360, help='control steps per task')
    ap.add_argument('--encoder', type=Path, default=Path('checkpoints/representation'))
    ap.add_argument('--keyframe-rule', choices=subgoals.RULES, default='released',
                    help='how gt_subgoals picks a demo\'s keyframes (select_subgoals --rule)')
    ap.add_argument('--interval', type=int, default=16, help='fixed keyframe rule: frames between keyframes')
    ap.add_argument('--camera', type=int, default=96, help='camera size (px), as the demos')
    ap.add_argument('--real-time-factor', type=float, default=1.0)
    ap.add_argument('--domain', type=int, default=None)
    ap.add_argument('--workers', type=int, default=1,
                    help='parallel graphs, each on its own ROS domain (from --domain, default 40)')
    ap.add_argument('--shard', type=parse_shard, default=None, metavar='K/N',
                    help='run only every N-th rollout and chain, from the K-th (what --workers uses)')
    ap.add_argument('--no-report', action='store_true', help=argparse.SUPPRESS)
    ap.add_argument('--record', action='store_true', help='write each rollout as a bag')
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                    help='override a node parameter in every method graph, e.g. policy.command_mode=twist')
    ap.add_argument('--out', type=Path, default=Path('out/eval'))
    args = ap.parse_args(argv)
    try:
        args.overrides = parse_set(args.set)
    except GraphError as err:
        ap.exit(2, f'evaluate: error: {err}\n')
    if args.interval < 1:
        ap.exit(2, 'evaluate: error: --interval must be at least 1\n')
    names = list(METHODS) if args.methods == 'all' else [m for m in args.methods.split(',') if m]
    bad = [m for m in names if m not in METHODS]
    if bad:
        ap.exit(2, f'evaluate: error: unknown methods {bad} (known: {", ".join(METHODS)})\n')
    if args.workers < 1 or args.chains < 0 or args.per_task < 0:
        ap.exit(2, 'evaluate: error: --workers must be >= 1, --chains and --per-task >= 0\n')
    try:
        encoder = representation.load_encoder(args.encoder)
        eps = [] if args.no_single else episodes.load_all(args.demos, log=lambda m: print(m, file=sys.stderr))
    except (episodes.EpisodeError, ValueError, OSError) as err:
        ap.exit(1, f'evaluate: error: {err}\n')
    wanted = set(args.tasks.split(',')) - {''}
    unknown = sorted(wanted - set(tasks.TASKS))
    if unknown:
        ap.exit(2, f'evaluate: error: unknown tasks {unknown}\n')
    rollouts, demos, per_task = [], {}, {}
    for ep in [] if args.no_single else sorted(eps, key=lambda e: e.name):
        task, seed = ep.metadata.get('task'), ep.metadata.get('seed')
        if task is None or seed is None or (wanted and task not in wanted):
            continue
        if args.per_task and per_task.get(task, 0) >= args.per_task:
            continue
        per_task[task] = per_task.get(task, 0) + 1
        rollouts.append(Rollout(task, int(seed), ep.name))
        demos[ep.name] = ep
    chains_todo = [Chain(seed, CHAIN_LENGTH) for seed in chain_seeds(args.chains, args.chain_seed)]
    if not rollouts and not chains_todo:
        ap.exit(1, f'evaluate: error: no demo under {args.demos} with task and seed metadata matches, '
                   'and no --chains\n')
    print(f'evaluate: {len(rollouts)} rollouts over {len(per_task)} tasks and {len(chains_todo)} chains, '
          f'methods {", ".join(names)}', flush=True)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # stop the graphs (or workers) on the way out
    if args.workers > 1:
        code = run_workers(argv, args.workers, 40 if args.domain is None else args.domain)
        if code:
            return code
    else:
        if args.domain is not None:  # this process joins the graphs' domain
            os.environ['ROS_DOMAIN_ID'] = str(args.domain)
        rclpy.init()
        try:
            for name in names:
                method = METHODS[name]
                units = rollouts + (chains_todo if method.goals in CHAIN_GOALS else [])
                if args.shard:
                    units = units[args.shard[0]::args.shard[1]]
                evaluate_method(method, units, demos, encoder, args)
        finally:
            rclpy.try_shutdown()
    if args.no_report:
        return 0
    results = {n: read_results(args.out / n / 'results.jsonl') for n in names}
    chain_results = {n: read_results(args.out / n / 'chains.jsonl') for n in names}
    text = report(results, args, chain_results)
    figure = plot_chains(chain_results, args.out / 'chains.png')
    if figure is not None:
        text += f'\n![success against chain position]({figure.name})\n'
    text += f'\nMade by: `evaluate {" ".join(argv)}`\n'
    (args.out / 'report.md').write_text(text)
    (args.out / 'report.json').write_text(json.dumps({'single': results, 'chains': chain_results}, indent=1) + '\n')
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
