"""`ros2 run taksie_policy node`: the goal-conditioned policy streaming arm commands.

Subscribes the camera (`image_topic`, newest frame), `/joint_states` (the arm joints, by name),
`/franka_gripper/joint_states` (the width, for checkpoints with a state input), the broadcaster's
`current_pose` (best-effort, as the real broadcaster publishes it), the subgoal in force
(`/taksie/subgoal`, latched), the command (`/taksie/command`, for language-conditioned
checkpoints) and the e-stop (`/taksie/estop`, latched Bool). At `control_rate`, on the camera's
frames (`trigger` camera: the frame and the pose measured at its stamp, as in training) or on a
timer (`trigger` timer: the newest of each), it predicts an action chunk (or takes the next action of the chunk in force: `execution`), passes it through the safety
filter (per-step caps, workspace box, non-finite or absurd actions refused) and publishes a pose
target on `/target_pose` (`command_mode` pose, CRISP) or a twist on
`/servo_node/delta_twist_cmds` (twist, MoveIt Servo), and a width on
`/franka_gripper/width_command` when the gripper command changes (and with the first command
after every hold). Actions are commanded motion
(`taksie_learning.episodes`), so a pose target is the previous target moved by the action, its
lead over the measured pose capped (`SafetyConfig.max_lead`): as Servo integrates twists.

It holds the arm at rest, sending one hold command (the measured pose as target, or a zero twist)
and then nothing, whenever: there is no subgoal yet; the camera, joint states or pose are older
than `input_timeout`; the e-stop is engaged (at once, from the e-stop callback); or the model
produced an unsafe action.
"""
from __future__ import annotations

from collections import deque

import numpy as np
import torch
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Bool, Float64, String

from taksie_common import contract as c
from taksie_common import fr3, geometry, messages
from taksie_ros import convert
from taksie_ros.qos import profile
from taksie_ros.runtime import declare_parameters, float_param, int_param, spin, text_param

from .core import EXECUTION, EXECUTIONS, GRIPPER_SAMPLES, NOISE, PolicyRunner, PolicyStep, SafetyConfig, UnsafeAction
from .model import load_policy

TRIGGERS = ('camera', 'timer')
TRIGGER = 'camera'
POSE_HISTORY = 64  # poses kept to find the one measured at a frame's stamp (0.5 s at 120 Hz)
_SAFE = SafetyConfig()
PARAMETERS = {
    'checkpoint': ('checkpoints/policy', text_param('policy checkpoint directory')),
    'control_rate': (c.CONTROL_RATE, float_param(1.0, 1000.0, 'commands per second (Hz); the checkpoint says what it was trained at')),
    'command_mode': ('pose', text_param('pose: /target_pose targets (CRISP); twist: Servo twists')),
    'input_timeout': (0.5, float_param(0.01, 10.0, 'camera / joint state / pose older than this holds the arm (s)')),
    'max_step': (_SAFE.max_step, float_param(0.0001, 0.1, 'translation cap per control step (m)')),
    'max_rotation': (_SAFE.max_rotation, float_param(0.0001, 1.0, 'rotation cap per control step (rad)')),
    'workspace_min': (list(_SAFE.workspace_min), text_param('workspace box minimum x y z (m, base frame)')),
    'workspace_max': (list(_SAFE.workspace_max), text_param('workspace box maximum x y z (m, base frame)')),
    'text_encoder': ('', text_param('language checkpoints: CLIP text encoder dir; empty for MiniLM')),
    'image_topic': (c.CAMERA_IMAGE.topic, text_param('camera image topic')),
    'wrist_image_topic': (c.WRIST_IMAGE.topic, text_param('hand camera image topic (checkpoints that read it)')),
    'frame_id': ('base', text_param('frame of the commands')),
    'execution': (EXECUTION, text_param('how chunks become commands: ' + ', '.join(EXECUTIONS))),
    'horizon': (0, int_param(0, 1000, 'open_loop: actions executed per chunk; 0: the whole chunk')),
    'seed': (0, int_param(0, 2 ** 31 - 1, 'seed of the sampling noise')),
    'noise': (NOISE, text_param('fresh: new starting noise for every chunk; fixed: one from each hold (the start of a run) on')),
    'gripper_samples': (GRIPPER_SAMPLES, int_param(1, 64, 'chunks sampled per prediction whose mean gripper value decides the gripper')),
    'trigger': (TRIGGER, text_param('camera: step on the camera frames, with the pose measured at the frame '
                                     '(every other frame of a 30 Hz camera for 15 Hz); timer: step on a '
                                     'control_rate timer with the newest inputs')),
    'threads': (1, int_param(0, 256, 'torch CPU threads; 0 keeps torch\'s default. More threads than '
                                     'free cores stall the 15 Hz stream when the generator is busy')),
}


class PolicyNode(Node):
    def __init__(self, **kwargs):
        super().__init__('policy', **kwargs)
        p = declare_parameters(self, PARAMETERS)
        if p['threads']:
            torch.set_num_threads(p['threads'])
        if p['command_mode'] not in ('pose', 'twist'):
            raise ValueError(f"command_mode: 'pose' or 'twist', got {p['command_mode']!r}")
        self.safety = SafetyConfig(max_step=p['max_step'], max_rotation=p['max_rotation'],
                                   workspace_min=tuple(p['workspace_min']), workspace_max=tuple(p['workspace_max']))
        if p['trigger'] not in TRIGGERS:
            raise ValueError(f"trigger: one of {TRIGGERS}, got {p['trigger']!r}")
        if p['execution'] not in EXECUTIONS:
            raise ValueError(f"execution: one of {EXECUTIONS}, got {p['execution']!r}")
        self.runner = PolicyRunner(load_policy(p['checkpoint']), seed=p['seed'], execution=p['execution'],
                                   horizon=p['horizon'] or None, gripper_samples=p['gripper_samples'],
                                   noise=p['noise'])
        self.language = self.runner.model.config.goal == 'language'
        self.text = None
        if self.language:
            from taksie_learning.text import CLIPText, MiniLMText
            self.text = CLIPText(p['text_encoder']) if p['text_encoder'] else MiniLMText()
        self.mode, self.rate, self.timeout, self.frame_id = (p['command_mode'], p['control_rate'],
                                                             p['input_timeout'], p['frame_id'])
        self.policy = PolicyStep(self.runner, self.safety, chain=self.mode == 'pose')
        trained_at = self.runner.model.config.control_rate
        if abs(self.rate - trained_at) > 1e-6:
            raise ValueError(f'control_rate: {self.rate} Hz, but {p["checkpoint"]} was trained on actions '
                             f'labelled at {trained_at} Hz (each action is one step\'s motion)')
        self.frame = self.goal = self.instruction = self.instruction_embedding = None
        self.trigger = p['trigger']
        self.poses = deque(maxlen=POSE_HISTORY)  # measured (stamp, position, quaternion), oldest first
        self.stepped_at = None  # stamp of the frame of the last step (camera trigger)
        self.arm_q = self.width = self.wrist = None
        self.uses_state = bool(self.runner.model.config.state_dim)
        self.seen = {'camera': None, 'joint_states': None, 'pose': None}  # receive times (s)
        if self.uses_state:
            self.seen['gripper_state'] = None
        if self.policy.uses_wrist:
            self.seen['wrist_camera'] = None
        self.estop = False
        self.streaming = False
        self.gripper = None  # last gripper command sent (+1 / -1)
        self.hold_reason = 'starting'
        self.stats = {'commands': 0, 'holds': 0, 'clamped': 0, 'refused': 0}
        if self.mode == 'pose':
            self.pub_cmd = self.create_publisher(PoseStamped, c.TARGET_POSE.topic, profile(c.TARGET_POSE))
        else:
            self.pub_cmd = self.create_publisher(TwistStamped, c.SERVO_TWIST.topic, profile(c.SERVO_TWIST))
        self.pub_gripper = self.create_publisher(Float64, c.GRIPPER_WIDTH.topic, profile(c.GRIPPER_WIDTH))
        self.create_subscription(Image, p['image_topic'], self._on_frame,
                                 profile(c.CAMERA_IMAGE, latest=True))
        if self.policy.uses_wrist:
            self.create_subscription(Image, p['wrist_image_topic'], self._on_wrist,
                                     profile(c.WRIST_IMAGE, latest=True))
        self.create_subscription(JointState, c.JOINT_STATES.topic, self._on_joints,
                                 profile(c.JOINT_STATES, latest=True))
        self.create_subscription(PoseStamped, c.CURRENT_POSE.topic, self._on_pose, profile(c.CURRENT_POSE, latest=True))
        self.create_subscription(JointState, c.GRIPPER_JOINT_STATES.topic, self._on_gripper,
                                 profile(c.GRIPPER_JOINT_STATES, latest=True))
        self.create_subscription(Image, c.SUBGOAL.topic, self._on_subgoal, profile(c.SUBGOAL))
        self.create_subscription(String, c.COMMAND.topic, self._on_command, profile(c.COMMAND))
        self.create_subscription(Bool, c.ESTOP.topic, self._on_estop, profile(c.ESTOP))
        self.timer = self.create_timer(1.0 / self.rate, self._tick)
        cfg = self.runner.model.config
        self.get_logger().info(f'policy up: {cfg.goal}-conditioned, {cfg.image_size} px, {self.mode} commands '
                               f'at {self.rate} Hz, caps {self.safety.max_step} m / {self.safety.max_rotation} rad')

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # --- inputs ---

    def _camera(self, msg: Image, stream: str, what: str) -> np.ndarray | None:
        """The frame as RGB, its arrival noted under ``stream``; None (logged) when malformed."""
        try:
            frame = messages.image_to_rgb(msg)
        except messages.ImageError as err:
            self.get_logger().error(f'{what} frame rejected: {err}', throttle_duration_sec=1.0)
            return None
        self.seen[stream] = self.now()
        return frame

    def _on_frame(self, msg: Image) -> None:
        frame = self._camera(msg, 'camera', 'camera')
        if frame is None:
            return
        self.frame = frame
        if self.trigger != 'camera':
            return
        stamp = messages.from_time(msg.header.stamp)
        # every frame at least 3/4 of a control period after the last step's (a 30 Hz camera: every other)
        if self.stepped_at is None or not 0 <= stamp - self.stepped_at < 0.75 / self.rate:
            self.stepped_at = stamp
            self._control(stamp)

    def _on_wrist(self, msg: Image) -> None:
        frame = self._camera(msg, 'wrist_camera', 'hand camera')
        if frame is not None:
            self.wrist = frame

    def _positions(self, msg: JointState, what: str) -> np.ndarray | None:
        """The message's positions, or None (logged) when empty or not finite."""
        q = np.asarray(msg.position, np.float64)
        if not q.size or not np.all(np.isfinite(q)):
            self.get_logger().error(f'{what} rejected: positions {list(msg.position)}', throttle_duration_sec=1.0)
            return None
        return q

    def _on_joints(self, msg: JointState) -> None:
        q = self._positions(msg, 'joint state')
        if q is None:
            return
        if self.uses_state:
            index = {name: i for i, name in enumerate(msg.name)}
            missing = [j for j in fr3.ARM_JOINTS if j not in index]
            if missing or len(msg.name) != q.size:
                self.get_logger().error(f'joint state rejected: names {list(msg.name)} lack {missing} or do not '
                                        f'match {q.size} positions', throttle_duration_sec=1.0)
                return
            self.arm_q = q[[index[j] for j in fr3.ARM_JOINTS]]
        self.seen['joint_states'] = self.now()

    def _on_gripper(self, msg: JointState) -> None:
        q = self._positions(msg, 'gripper state')
        if q is None:
            return
        self.width = float(q.sum())  # the fingers' two positions add up to the width
        if 'gripper_state' in self.seen:
            self.seen['gripper_state'] = self.now()

    def _on_pose(self, msg: PoseStamped) -> None:
        pos, quat = messages.pose_to_arrays(msg)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))) or abs(np.linalg.norm(quat) - 1) > 1e-3:
            self.get_logger().error(f'pose rejected: {pos} {quat}', throttle_duration_sec=1.0)
            return
        self.poses.append((messages.from_time(msg.header.stamp), pos, quat))
        self.seen['pose'] = self.now()

    def _on_subgoal(self, msg: Image) -> None:
        try:
            self.goal = messages.image_to_rgb(msg)
        except messages.ImageError as err:
            self.get_logger().error(f'subgoal rejected, keeping the previous one: {err}')

    def _on_command(self, msg: String) -> None:
        text = msg.data.strip()
        if not text:
            self.get_logger().error('empty command rejected')
            return
        self.instruction = text
        if self.text is not None:
            self.instruction_embedding = self.text.pooled([text])[0].numpy()

    def _on_estop(self, msg: Bool) -> None:
        engaged = bool(msg.data)
        if engaged and not self.estop:
            self.get_logger().warning('e-stop engaged: holding the arm')
        elif self.estop and not engaged:
            self.get_logger().info('e-stop released')
        self.estop = engaged
        if engaged:
            self._hold('e-stop')

    # --- the control step ---

    def _why_hold(self) -> str | None:
        if self.estop:
            return 'e-stop'
        if self.language and self.instruction is None:
            return 'no command'
        if not self.language and self.goal is None:
            return 'no subgoal'
        now = self.now()
        for name, t in self.seen.items():
            if t is None:
                return f'no {name} yet'
            if now - t > self.timeout:
                return f'{name} stale ({now - t:.2f} s old)'
        return None

    def _hold(self, reason: str) -> None:
        """Bring the arm to rest once, then stay silent."""
        if reason != self.hold_reason:
            self.get_logger().info(f'holding: {reason}')
            self.hold_reason = reason
        self.policy.hold(self.width)
        # the gripper may move while the arm is held (a scene reset, an operator, a set-up that
        # closes the hand): the first command after a hold is sent whatever was sent before it
        self.gripper = None
        if not self.streaming:
            return
        self.streaming = False
        self.stats['holds'] += 1
        stamp = self.now()
        if self.mode == 'twist':
            self.pub_cmd.publish(convert.twist_stamped(np.zeros(3), np.zeros(3), stamp, self.frame_id))
        elif self.poses:
            _, pos, quat = self.poses[-1]
            self.pub_cmd.publish(convert.pose_stamped(pos, quat, stamp, self.frame_id))

    def _tick(self) -> None:
        """The control timer: a step (timer trigger) or only the hold checks (camera trigger: a camera
        that stops must still bring the arm to rest)."""
        if self.trigger == 'timer':
            self._control(None)
            return
        reason = self._why_hold()
        if reason is not None:
            self._hold(reason)

    def _pose_at(self, stamp: float | None) -> tuple:
        """The newest pose measured at or before ``stamp`` (None: the newest) and its stamp."""
        newest = self.poses[-1]
        if stamp is None or stamp >= newest[0]:
            return newest
        if stamp < self.poses[0][0]:
            self.get_logger().warning(f'camera stamp {stamp:.3f} s older than every pose kept (from '
                                      f'{self.poses[0][0]:.3f} s): stepping on the newest pose; are the '
                                      'clocks of camera and robot the same?', throttle_duration_sec=5.0)
            return newest
        return next(p for p in reversed(self.poses) if p[0] <= stamp)

    def _control(self, stamp: float | None) -> None:
        """One control step on the newest frame and the pose measured at ``stamp`` (None: the newest)."""
        reason = self._why_hold()
        if reason is not None:
            self._hold(reason)
            return
        goal = None if self.language else self.goal
        text = self.instruction_embedding if self.language else None
        pose_stamp, pos, quat = self._pose_at(stamp)
        try:
            cmd = self.policy.step(self.frame, pos, quat, goal=goal, text=text, arm_q=self.arm_q, width=self.width,
                                   wrist=self.wrist, stamp=pose_stamp)
        except UnsafeAction as err:
            self.stats['refused'] += 1
            self.get_logger().error(f'unsafe model output refused: {err}', throttle_duration_sec=1.0)
            self._hold('unsafe model output')
            return
        if self.hold_reason is not None:
            self.get_logger().info(f'streaming ({self.hold_reason} cleared)')
            self.hold_reason = None
        self.stats['clamped'] += cmd.clamped
        stamp = self.now()
        if self.mode == 'pose':
            self.pub_cmd.publish(convert.pose_stamped(cmd.position, cmd.orientation, stamp, self.frame_id))
        else:
            drot = geometry.rotation_between(quat, cmd.orientation)
            self.pub_cmd.publish(convert.twist_stamped((cmd.position - pos) * self.rate, drot * self.rate, stamp,
                                                       self.frame_id))
        if cmd.gripper != self.gripper:
            self.pub_gripper.publish(Float64(data=fr3.GRIPPER_MAX_WIDTH if cmd.gripper > 0 else 0.0))
            self.gripper = cmd.gripper
        self.streaming = True
        self.stats['commands'] += 1


def main(args=None) -> None:
    spin(PolicyNode, args)
