"""The shared main loop: how a node's process ends."""
import pytest
import rclpy
from rclpy.node import Node
from std_msgs.msg import String

from taksie_ros.runtime import spin


class ShutsDownThenPublishes(Node):
    """A timer callback that runs as Ctrl-C shuts the context down: its publish then fails."""

    def __init__(self):
        super().__init__('shuts_down_then_publishes')
        self.pub = self.create_publisher(String, '/runtime_test', 1)
        self.create_timer(0.01, self._tick)

    def _tick(self):
        rclpy.shutdown()
        self.pub.publish(String(data='late'))


class Fails(Node):
    def __init__(self):
        super().__init__('fails')
        self.create_timer(0.01, self._tick)

    def _tick(self):
        raise RuntimeError('a real bug')


def test_a_publish_after_shutdown_is_a_clean_stop():
    assert spin(ShutsDownThenPublishes) == 0
    assert not rclpy.ok()


def test_an_error_while_the_context_is_up_still_raises():
    with pytest.raises(RuntimeError, match='a real bug'):
        spin(Fails)
    assert not rclpy.ok()
