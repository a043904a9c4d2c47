"""The experimenter of `evaluate`: a node that sets each rollout's scene up, starts the task,
serves ground-truth goals, releases the e-stop for the rollout and judges it, and the runners of
single-task rollouts and LH-MTLC chains on top of it."""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from sensor_msgs.msg import Image
from std_msgs.msg import Bool, Float32, Float64, String
from std_srvs.srv import Trigger

from taksie_common import bags, chains, tasks
from taksie_common import contract as c
from taksie_common.contract import CONTROL_RATE
from taksie_demos.operator_node import SETTLE_START, start_scene
from taksie_learning import episodes, subgoals
from taksie_ros import convert
from taksie_ros.qos import profile
from taksie_sim_bridge.client import Driver, SimClient

from .methods import Method
from .validity import StreamMeter, attempt_stats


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


class Experimenter(SimClient):
    """The sim's client side plus the TaKSIE topics an experimenter drives: the command, the
    e-stop, ground-truth subgoals, error recovery, and the set-up of a task's precondition."""

    def __init__(self, **kwargs):
        super().__init__('experimenter', robot=False, **kwargs)  # the robot state only for set-ups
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
        self.latencies = []  # sim seconds from a subgoal's frame to its arrival
        self.requests = 0
        self.commands = StreamMeter()  # the policy's commands (pose targets or twists), sim time
        for stream, cls in ((c.TARGET_POSE, PoseStamped), (c.SERVO_TWIST, TwistStamped)):
            self.create_subscription(cls, stream.topic, lambda _raw: self.commands.tick(self.now()),
                                     profile(stream), raw=True)
        self.goals = None  # ground-truth goal images being served, and the index in force
        self.goal_index = 0
        self.recorder = None

    def _on_info(self, msg):
        info = json.loads(msg.data)
        if info.get('source') != 'experimenter':
            self.info = info
            self.infos.append(info)
            if isinstance(info.get('stamp'), (int, float)):
                self.latencies.append(self.now() - info['stamp'])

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


def demo_goals(demo: episodes.Episode, encoder, rule: str = subgoals.GROUND_TRUTH_RULE,
               interval: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """(keyframes, final frame) of a demo: by default the operator's waypoints
    (:data:`taksie_learning.subgoals.GROUND_TRUTH_RULE`); ``rule`` and ``interval`` as
    :func:`taksie_learning.subgoals.select` takes them."""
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
    again after it. The result carries the attempt's validity fields (:mod:`.validity`)."""
    task = tasks.get(task_name)
    ex.success = None
    ex.pub_task.publish(String(data=task_name))
    driver.until(lambda: ex.success is not None and ex.success['task'] == task_name, 'the task to start')
    ex.requests, ex.infos, ex.latencies = 0, [], []
    episode = ex.info['episode'] if ex.info else 0
    if goals is not None:
        ex.goals, ex.goal_index = goals, 0
        ex.show_goal()
    ex.pub_command.publish(String(data=task.instruction))
    if method.goals == 'generated':
        driver.until(lambda: ex.info is not None and ex.info['episode'] > episode
                     and ex.info['instruction'] == task.instruction, 'the first subgoal', timeout=120.0)
    ex.commands.reset()
    ex.estop(False)
    t0, wall0 = ex.now(), time.monotonic()
    end = t0 + steps / CONTROL_RATE
    try:
        driver.until(lambda: ex.now() >= end or ex.reflex is not None
                     or (ex.success and ex.success['task'] == task_name and ex.success['success']),
                     'the rollout', timeout=steps / CONTROL_RATE * 20 + 60)
    finally:
        ex.estop(True)
    t1 = ex.now()
    success = bool(ex.success and ex.success['task'] == task_name and ex.success['success'])
    return {'task': task_name, 'success': success, 'steps': round((t1 - t0) * CONTROL_RATE),
            'reflex': None if success else ex.reflex, 'requests': ex.requests,
            'subgoals': len(ex.infos) if method.goals == 'generated' else ex.goal_index + 1,
            **attempt_stats(ex.commands, t0, t1, time.monotonic() - wall0,
                            ex.latencies if method.goals == 'generated' else [])}


def run_rollout(driver: Driver, ex: Experimenter, method: Method, rollout: Rollout, demo, encoder,
                steps: int, record: Path | None = None, keyframe_rule: tuple = (subgoals.GROUND_TRUTH_RULE, 16)) -> dict:
    """A single task from the scene of its demo."""
    _quiet(driver, ex)
    if start_scene(driver, rollout.task, rollout.seed, setup=ex.set_up,
                   start=demo.metadata.get('start', 'near')) is None:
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
