"""The policy node over real rclpy / Fast DDS: rate, e-stop, stale input, clamping, bad messages."""
import time

import numpy as np
import pytest
import rclpy
import torch
from geometry_msgs.msg import PoseStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Bool, Float64

from taksie_common import messages
from taksie_policy.model import PolicyConfig, build_policy, save_policy
from taksie_policy.node import PolicyNode
from taksie_ros import convert

from conftest import TINY

FRAME = np.random.default_rng(0).integers(0, 256, (32, 32, 3), dtype=np.uint8)
POS, QUAT = np.array([0.45, 0.0, 0.1]), np.array([1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope='module')
def checkpoint(tmp_path_factory):
    """A policy whose every action moves +5 cm in x (std ~0): far beyond the 1.5 cm cap."""
    model = build_policy(PolicyConfig(**TINY))
    with torch.no_grad():
        model.action_mean.copy_(torch.tensor([0.05, 0, 0, 0, 0, 0, 1.0]))
        model.action_std.copy_(torch.tensor([1e-7] * 7))
    path = tmp_path_factory.mktemp('policy') / 'p'
    save_policy(path, model)
    return path


class Rig:
    def __init__(self, checkpoint, **params):
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = PolicyNode(context=self.ctx, parameter_overrides=[
            Parameter('checkpoint', value=str(checkpoint)),
            *[Parameter(k, value=v) for k, v in params.items()]])
        self.probe = Node('probe', context=self.ctx)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        best = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.targets, self.widths = [], []
        self.probe.create_subscription(PoseStamped, '/target_pose',
                                       lambda m: self.targets.append((time.monotonic(), m)), 10)
        self.probe.create_subscription(Float64, '/franka_gripper/width_command', lambda m: self.widths.append(m.data), 10)
        self.camera = self.probe.create_publisher(Image, '/camera/color/image_raw', best)
        self.joints = self.probe.create_publisher(JointState, '/joint_states', 10)
        self.pose = self.probe.create_publisher(PoseStamped, '/franka_robot_state_broadcaster/current_pose', best)
        self.subgoal = self.probe.create_publisher(Image, '/taksie/subgoal', latched)
        self.estop = self.probe.create_publisher(Bool, '/taksie/estop', latched)
        self.feeding = True
        self.probe.create_timer(1 / 30, self._feed)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)

    def _feed(self):
        if not self.feeding:
            return
        t = time.time()
        self.camera.publish(convert.rgb_to_image(FRAME, t, 'cam'))
        self.joints.publish(convert.joint_state([f'fr3_joint{i}' for i in range(1, 8)], np.zeros(7), np.zeros(7), np.zeros(7), t))
        self.pose.publish(convert.pose_stamped(POS, QUAT, t, 'base'))

    def spin(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)

    def spin_until(self, cond, timeout=10.0):
        end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < end, 'timed out'
            self.executor.spin_once(timeout_sec=0.005)

    def close(self):
        self.executor.shutdown()
        self.probe.destroy_node()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def test_streams_clamped_targets_at_the_rate_and_halts_on_estop_and_stale_input(checkpoint):
    rig = Rig(checkpoint, control_rate=15.0, input_timeout=0.3)
    try:
        rig.spin(1.0)
        assert not rig.targets, 'no subgoal yet: the arm must not be commanded'
        rig.subgoal.publish(convert.rgb_to_image(FRAME, 0.0, 'cam'))
        rig.spin_until(lambda: len(rig.targets) >= 2)
        n0, t0 = len(rig.targets), time.monotonic()
        rig.spin(2.0)
        rate = (len(rig.targets) - n0) / (time.monotonic() - t0)
        assert 12.0 < rate < 18.0, rate
        steps = [messages.pose_to_arrays(m)[0] - POS for _, m in rig.targets]
        # each 5 cm action is capped to 1.5 cm and moves the previous target; the arm (a fake that
        # never moves) lets the target lead it by at most max_lead, 3 cm
        assert np.linalg.norm(steps[0]) == pytest.approx(0.015, abs=1e-6)
        assert np.linalg.norm(steps[1]) == pytest.approx(0.03, abs=1e-6)
        assert all(np.linalg.norm(s) == pytest.approx(0.03, abs=1e-6) for s in steps[2:])
        assert rig.widths == [0.08]  # open, once
        assert rig.node.stats['clamped'] >= len(steps)

        t_stop = time.monotonic()
        rig.estop.publish(Bool(data=True))
        rig.spin(1.0)
        after = [(t, m) for t, m in rig.targets if t > t_stop]
        assert len(after) <= 2  # at most one step in flight, then the hold target
        assert np.allclose(messages.pose_to_arrays(after[-1][1])[0], POS)  # held where it is
        assert after[-1][0] - t_stop < 1 / 15 + 0.05

        rig.estop.publish(Bool(data=False))
        rig.spin_until(lambda: rig.targets[-1][0] > t_stop + 1.0)
        rig.feeding = False  # camera, joints and pose stop
        t_stale = time.monotonic()
        rig.spin(1.5)
        last = rig.targets[-1]
        assert np.allclose(messages.pose_to_arrays(last[1])[0], POS)  # one hold command, then silence
        assert last[0] - t_stale < 0.3 + 1 / 15 + 0.1
        assert rig.node.stats['holds'] == 2
    finally:
        rig.close()


def test_the_first_command_after_a_hold_sends_the_gripper_again(checkpoint):
    """While the arm was held the gripper may have been moved (a scene reset opens it): a command
    unchanged since before the hold still goes out once streaming resumes, and only once."""
    rig = Rig(checkpoint, control_rate=15.0)
    try:
        rig.subgoal.publish(convert.rgb_to_image(FRAME, 0.0, 'cam'))
        rig.spin_until(lambda: len(rig.targets) >= 3)
        assert rig.widths == [0.08]
        rig.estop.publish(Bool(data=True))
        rig.spin(0.5)
        held = len(rig.targets)
        rig.estop.publish(Bool(data=False))
        rig.spin_until(lambda: len(rig.targets) >= held + 5)
        assert rig.widths == [0.08, 0.08]
    finally:
        rig.close()


@pytest.mark.parametrize('trigger, first_x', [('camera', 0.40), ('timer', 0.50)])
def test_steps_on_every_other_camera_frame_with_the_pose_measured_at_the_frame(checkpoint, trigger, first_x):
    """Camera trigger: the frame and the pose at its stamp (as training pairs them), every other
    frame of a 30 Hz camera; timer trigger: the newest pose. The first target after a hold is the
    pose it stepped on moved by one capped 1.5 cm step."""
    rig = Rig(checkpoint, control_rate=15.0, trigger=trigger)
    rig.feeding = False
    try:
        rig.subgoal.publish(convert.rgb_to_image(FRAME, 0.0, 'cam'))
        t0 = time.time()
        rig.joints.publish(convert.joint_state([f'fr3_joint{i}' for i in range(1, 8)], np.zeros(7), np.zeros(7),
                                               np.zeros(7), t0))
        for k, x in enumerate((0.40, 0.50)):  # measured 20 ms apart
            rig.pose.publish(convert.pose_stamped(np.array([x, 0.0, 0.1]), QUAT, t0 + 0.02 * k, 'base'))
            rig.spin_until(lambda: len(rig.node.poses) == k + 1)
        for k in range(6):  # 30 Hz frames, the first taken between the two poses
            seen = rig.node.seen['camera']
            rig.camera.publish(convert.rgb_to_image(FRAME, t0 + 0.01 + k / 30, 'cam'))
            rig.spin_until(lambda: rig.node.seen['camera'] != seen)
            if k == 0:
                rig.spin_until(lambda: rig.targets)
                assert messages.pose_to_arrays(rig.targets[0][1])[0][0] == pytest.approx(first_x + 0.015)
        if trigger == 'camera':
            rig.spin_until(lambda: len(rig.targets) >= 3, timeout=0.3)  # the last step's target in flight
            assert len(rig.targets) == 3  # frames 0, 2 and 4
    finally:
        rig.close()


def test_survives_malformed_messages_and_holds_on_nan_state(checkpoint):
    rig = Rig(checkpoint, input_timeout=0.3)
    try:
        rig.subgoal.publish(convert.rgb_to_image(FRAME, 0.0, 'cam'))
        rig.spin_until(lambda: len(rig.targets) >= 2)
        bad = convert.rgb_to_image(FRAME, 0.0, 'cam')
        bad.encoding = 'mono16'
        rig.subgoal.publish(bad)  # rejected: the previous subgoal stays
        short = convert.rgb_to_image(FRAME, 0.0, 'cam')
        short.data = short.data[:-3]
        rig.camera.publish(short)
        rig.pose.publish(convert.pose_stamped(np.array([np.nan, 0, 0]), QUAT, 0.0, 'base'))
        n = len(rig.targets)
        rig.spin(0.5)
        assert len(rig.targets) > n and rig.node.goal is not None
        # joint states turn NaN: they are rejected, go stale, and the arm is held
        rig.feeding = False
        nan = convert.joint_state(['fr3_joint1'], [np.nan], [0.0], [0.0], 0.0)
        for _ in range(20):
            rig.joints.publish(nan)
            rig.camera.publish(convert.rgb_to_image(FRAME, 0.0, 'cam'))
            rig.pose.publish(convert.pose_stamped(POS, QUAT, 0.0, 'base'))
            rig.spin(0.05)
        assert rig.node.hold_reason.startswith('joint_states stale')
        assert np.allclose(messages.pose_to_arrays(rig.targets[-1][1])[0], POS)
    finally:
        rig.close()


def test_bad_parameters_are_named(checkpoint, tmp_path):
    for params, match in (({'command_mode': 'torque'}, 'command_mode'),
                          ({'trigger': 'joints'}, 'trigger'),
                          ({'workspace_min': [1.0, 1.0, 1.0]}, 'workspace'),
                          ({'checkpoint': str(tmp_path / 'none')}, 'config.json')):
        ctx = Context()
        rclpy.init(context=ctx)
        try:
            with pytest.raises(Exception, match=match):
                PolicyNode(context=ctx, parameter_overrides=[
                    Parameter('checkpoint', value=str(checkpoint)),
                    *[Parameter(k, value=v) for k, v in params.items()]])
        finally:
            rclpy.shutdown(context=ctx)


def test_a_state_checkpoint_needs_the_gripper_state_and_named_arm_joints(tmp_path):
    model = build_policy(PolicyConfig(**TINY, state_dim=8))
    with torch.no_grad():
        model.action_mean.copy_(torch.tensor([0.005, 0, 0, 0, 0, 0, 1.0]))
        model.action_std.copy_(torch.tensor([1e-7] * 7))
    save_policy(tmp_path / 'p', model)
    rig = Rig(tmp_path / 'p', control_rate=15.0, input_timeout=0.3)
    gripper = rig.probe.create_publisher(JointState, '/franka_gripper/joint_states', 10)
    try:
        rig.subgoal.publish(convert.rgb_to_image(FRAME, 0.0, 'cam'))
        rig.spin(1.0)
        assert not rig.targets and rig.node.hold_reason == 'no gripper_state yet'
        fingers = ['fr3_finger_joint1', 'fr3_finger_joint2']
        rig.probe.create_timer(1 / 30, lambda: gripper.publish(
            convert.joint_state(fingers, [0.02, 0.02], [0.0, 0.0], [0.0, 0.0], time.time())))
        rig.spin_until(lambda: len(rig.targets) >= 3)
        assert rig.node.width == pytest.approx(0.04) and rig.node.arm_q.shape == (7,)
        # joint states without the arm's names are rejected and go stale: the arm is held
        rig.feeding = False
        for _ in range(20):
            rig.joints.publish(convert.joint_state(['j1'] * 7, np.zeros(7), np.zeros(7), np.zeros(7), 0.0))
            rig.camera.publish(convert.rgb_to_image(FRAME, 0.0, 'cam'))
            rig.pose.publish(convert.pose_stamped(POS, QUAT, 0.0, 'base'))
            rig.spin(0.05)
        assert rig.node.hold_reason.startswith('joint_states stale')
    finally:
        rig.close()
