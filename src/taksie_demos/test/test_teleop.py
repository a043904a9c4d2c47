"""Teleop: the dead-man, scaling and staleness rules, and the node driving the real sim arm."""

import math
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool, Float64

from taksie_common import messages
from taksie_common.testing import SpinInThread
from taksie_demos.teleop import TeleopNode
from taksie_demos.teleop_core import Teleop, TeleopConfig, TeleopError
from taksie_ros import convert
from taksie_sim_bridge.node import SimBridgeNode


def test_no_motion_without_the_dead_man():
    t = Teleop()
    t.on_twist([1, 0, 0], [0, 0, 0], 'base', 0.0)
    assert t.command(0.01) is None
    t.on_enable(True, 0.02)
    lin, ang = t.command(0.03)
    assert np.allclose(lin, [0.1, 0, 0]) and np.allclose(ang, 0)


def test_release_or_stale_input_sends_one_stop_then_silence():
    t = Teleop()
    t.on_enable(True, 0.0)
    t.on_twist([0.5, 0, 0], [0, 0, 0], 'base', 0.0)
    assert t.command(0.05) is not None
    lin, ang = t.command(0.2)  # device stream 0.2 s old > input_timeout
    assert np.allclose(lin, 0) and np.allclose(ang, 0)
    assert t.command(0.25) is None
    t.on_twist([0.5, 0, 0], [0, 0, 0], 'base', 0.3)
    assert t.command(0.31) is not None
    t.on_enable(False, 0.32)
    assert np.allclose(t.command(0.33)[0], 0)
    assert t.command(0.4) is None


def test_enable_must_be_refreshed():
    t = Teleop(TeleopConfig(enable_timeout=0.5))
    t.on_enable(True, 0.0)
    t.on_twist([1, 0, 0], [0, 0, 0], 'base', 0.55)
    assert t.command(0.56) is None  # the button was last seen 0.56 s ago


def test_scaling_speed_knob_cap_and_deadband():
    t = Teleop(TeleopConfig(linear_scale=0.5, angular_scale=2.0, speed_scale=0.5,
                            max_linear_speed=0.2, max_angular_speed=0.3, deadband=0.05))
    t.on_enable(True, 0.0)
    t.on_twist([0.4, 0.01, 0.0], [0.0, 0.0, 1.0], 'base', 0.0)
    lin, ang = t.command(0.01)
    assert np.allclose(lin, [0.1, 0.0, 0.0])  # 0.4 * 0.5 * 0.5; 0.01 is inside the deadband
    assert np.allclose(ang, [0, 0, 0.3])  # 1 * 2 * 0.5 = 1.0, capped at 0.3
    t.on_twist([1.0, 1.0, 0.0], [0, 0, 0], 'base', 0.02)
    assert np.linalg.norm(t.command(0.03)[0]) == pytest.approx(0.2)


def test_gripper_passes_only_with_the_dead_man_and_is_clamped():
    t = Teleop()
    assert t.on_gripper(0.05) is None
    t.on_enable(True, 0.0)
    assert t.on_gripper(0.2) == pytest.approx(0.08)
    with pytest.raises(TeleopError, match='not a number'):
        t.on_gripper(math.nan)


@pytest.mark.parametrize('lin, frame, match', [([math.nan, 0, 0], 'base', 'not finite'),
                                               ([0.1, 0, 0], 'world', 'frame')])
def test_bad_device_messages_are_refused(lin, frame, match):
    with pytest.raises(TeleopError, match=match):
        Teleop().on_twist(lin, [0, 0, 0], frame, 0.0)


def test_bad_configuration_names_the_parameter():
    with pytest.raises(ValueError, match='speed_scale'):
        TeleopConfig(speed_scale=2.0)


def test_node_drives_the_sim_arm_and_stops_when_the_dead_man_is_released():
    ctx = Context()
    rclpy.init(context=ctx)
    sim_time = Parameter('use_sim_time', value=True)
    # Half real time: Servo's 0.1 s timeout is then 0.2 s of wall time for the hops device ->
    # teleop -> bridge on a loaded machine (at 2x real time it was 50 ms, and CI missed it).
    bridge = SimBridgeNode(context=ctx, parameter_overrides=[
        Parameter('real_time_factor', value=0.5), Parameter('camera_width', value=32),
        Parameter('camera_height', value=32)])
    teleop = TeleopNode(context=ctx, parameter_overrides=[sim_time])
    device = Node('device', context=ctx, parameter_overrides=[sim_time])
    poses = []
    device.create_subscription(PoseStamped, '/franka_robot_state_broadcaster/current_pose',
                               lambda m: poses.append(messages.pose_to_arrays(m)[0]),
                               QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    twist = device.create_publisher(TwistStamped, '/teleop/twist', 10)
    enable = device.create_publisher(Bool, '/teleop/enable', 10)
    gripper = device.create_publisher(Float64, '/teleop/gripper', 10)
    bridge_spin = SpinInThread(ctx, bridge)
    executor = SingleThreadedExecutor(context=ctx)
    for n in (teleop, device):
        executor.add_node(n)

    def sim_now() -> float:
        return device.get_clock().now().nanoseconds * 1e-9

    def spin(sim_seconds: float, each):  # sim time: the bridge may run slower than asked
        end, wall_end = sim_now() + sim_seconds, time.monotonic() + 60
        while sim_now() < end:
            assert time.monotonic() < wall_end, 'the sim clock stopped'
            each()
            executor.spin_once(timeout_sec=0.005)

    def hold(pressed: bool):
        def send():
            now = sim_now()
            enable.publish(Bool(data=pressed))
            twist.publish(convert.twist_stamped([0.0, 0.0, -1.0], [0, 0, 0], now, 'base'))
            gripper.publish(Float64(data=0.03))
        return send

    try:
        end = time.monotonic() + 20
        while not poses or twist.get_subscription_count() == 0 or device.get_clock().now().nanoseconds == 0:
            assert time.monotonic() < end, 'no pose or clock from the bridge'
            executor.spin_once(timeout_sec=0.01)
        spin(1.0, hold(False))  # the device moves, the dead-man is not held
        start = poses[-1]
        assert np.linalg.norm(poses[-1] - start) < 1e-3
        spin(2.0, hold(True))
        moved = start[2] - poses[-1][2]
        assert moved > 0.05  # 0.1 m/s down for 2 sim seconds
        assert bridge.bridge.world.gripper_width() < 0.05
        spin(1.0, hold(False))
        released = poses[-1]
        spin(1.0, hold(False))
        assert np.linalg.norm(poses[-1] - released) < 1e-3
    finally:
        bridge_spin.stop()
        executor.shutdown()
        for n in (device, teleop):
            n.destroy_node()
        rclpy.shutdown(context=ctx)
