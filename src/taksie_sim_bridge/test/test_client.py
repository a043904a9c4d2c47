"""The sim client's robot state: subscribed only while watched, forgotten when dropped."""
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from taksie_common import contract as c
from taksie_ros import convert
from taksie_sim_bridge.client import SimClient


def test_the_robot_state_is_subscribed_only_while_watched():
    ctx = Context()
    rclpy.init(context=ctx)
    client = SimClient('client', robot=False, context=ctx)
    probe = Node('probe', context=ctx)
    pose = probe.create_publisher(PoseStamped, c.CURRENT_POSE.topic,
                                  QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(client)
    executor.add_node(probe)

    def spin(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            pose.publish(convert.pose_stamped(np.array([0.4, 0.0, 0.2]), np.array([1.0, 0, 0, 0]), 0.0, 'base'))
            executor.spin_once(timeout_sec=0.01)
    try:
        spin(0.5)
        assert not client.watching_robot and client.tcp is None
        assert probe.count_subscribers(c.CURRENT_POSE.topic) == 0
        client.watch_robot(True)
        spin(0.5)
        assert client.watching_robot and np.allclose(client.tcp[0], [0.4, 0.0, 0.2])
        client.watch_robot(False)
        assert client.tcp is None and client.gripper_width is None
        spin(0.5)
        assert client.tcp is None
    finally:
        executor.shutdown()
        probe.destroy_node()
        client.destroy_node()
        rclpy.shutdown(context=ctx)
