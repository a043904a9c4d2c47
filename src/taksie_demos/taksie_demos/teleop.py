"""`ros2 run taksie_demos teleop`: a teleop device into the FR3 command contract.

Subscribes the device (`/teleop/twist` TwistStamped, `/teleop/enable` Bool dead-man,
`/teleop/gripper` Float64 width) and streams MoveIt Servo twists on
`/servo_node/delta_twist_cmds` and widths on `/franka_gripper/width_command` while the dead-man is
held. Remap the inputs to your driver's topics (e.g. `/teleop/twist:=/spacenav/twist_stamped`).
"""

from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from std_msgs.msg import Bool, Float64

from taksie_common import contract as c
from taksie_common import messages
from taksie_ros import convert
from taksie_ros.qos import profile
from taksie_ros.runtime import declare_parameters, float_param, spin

from .teleop_core import Teleop, TeleopConfig, TeleopError

TELEOP_TWIST = '/teleop/twist'
TELEOP_ENABLE = '/teleop/enable'
TELEOP_GRIPPER = '/teleop/gripper'


_float = float_param


PARAMETERS = {
    'rate': (30.0, _float(1.0, 1000.0, 'command stream rate (Hz)')),
    'linear_scale': (0.1, _float(0.0, 10.0, 'm/s per device unit')),
    'angular_scale': (0.5, _float(0.0, 10.0, 'rad/s per device unit')),
    'speed_scale': (1.0, _float(0.0, 1.0, "the operator's speed knob")),
    'max_linear_speed': (0.25, _float(0.0, 3.0, 'never exceeded (m/s)')),
    'max_angular_speed': (1.0, _float(0.0, 2.5, 'never exceeded (rad/s)')),
    'deadband': (0.02, _float(0.0, 1.0, 'device units read as zero')),
    'input_timeout': (0.1, _float(0.01, 10.0, 'a device stream older than this stops the arm (s)')),
    'enable_timeout': (0.5, _float(0.01, 10.0, 'the dead-man must be re-sent this often (s)')),
}


class TeleopNode(Node):
    def __init__(self, **kwargs):
        super().__init__('teleop', **kwargs)
        p = declare_parameters(self, PARAMETERS)
        self.core = Teleop(TeleopConfig(**{k: v for k, v in p.items() if k != 'rate'}))
        self.pub_twist = self.create_publisher(TwistStamped, c.SERVO_TWIST.topic, profile(c.SERVO_TWIST))
        self.pub_gripper = self.create_publisher(Float64, c.GRIPPER_WIDTH.topic, profile(c.GRIPPER_WIDTH))
        self.create_subscription(TwistStamped, TELEOP_TWIST, self._on_twist, 10)
        self.create_subscription(Bool, TELEOP_ENABLE, self._on_enable, 10)
        self.create_subscription(Float64, TELEOP_GRIPPER, self._on_gripper, 10)
        self.create_timer(1.0 / p['rate'], self._on_timer)

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_twist(self, msg: TwistStamped) -> None:
        lin, ang = messages.twist_to_arrays(msg)
        try:
            self.core.on_twist(lin, ang, msg.header.frame_id, self.now())
        except TeleopError as err:
            self.get_logger().error(f'device twist rejected: {err}', throttle_duration_sec=1.0)

    def _on_enable(self, msg: Bool) -> None:
        self.core.on_enable(msg.data, self.now())

    def _on_gripper(self, msg: Float64) -> None:
        try:
            width = self.core.on_gripper(msg.data)
        except TeleopError as err:
            self.get_logger().error(f'gripper command rejected: {err}', throttle_duration_sec=1.0)
            return
        if width is not None:
            self.pub_gripper.publish(Float64(data=width))

    def _on_timer(self) -> None:
        now = self.now()
        out = self.core.command(now)
        if out is not None:
            self.pub_twist.publish(convert.twist_stamped(out[0], out[1], now, 'base'))


def main(args=None) -> None:
    spin(TeleopNode, args)
