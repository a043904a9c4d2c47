"""The contract's QoS specs as rclpy profiles."""
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from taksie_common import contract as c
from taksie_ros.qos import profile


def test_profiles_follow_the_contract():
    joints = profile(c.JOINT_STATES)
    assert joints.depth == c.JOINT_STATES.qos.depth == 10 and joints.reliability is ReliabilityPolicy.RELIABLE
    pose = profile(c.CURRENT_POSE)
    assert pose.reliability is ReliabilityPolicy.BEST_EFFORT and pose.durability is DurabilityPolicy.VOLATILE


def test_latest_keeps_one_message_and_the_rest_of_the_contract():
    joints = profile(c.JOINT_STATES, latest=True)
    assert joints.depth == 1 and joints.reliability is ReliabilityPolicy.RELIABLE
