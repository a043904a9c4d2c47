"""`ros2 run taksie_bringup say "open the drawer"`: publish one command to the graph (latched).

The same as `ros2 topic pub --once --qos-durability transient_local /taksie/command
std_msgs/msg/String "data: open the drawer"`, for machines without ros2cli. Waits until a
subscriber (the generator) has the message, at most --timeout seconds.
"""
import argparse
import sys
import time

import rclpy
from std_msgs.msg import String

from taksie_common import contract as c
from taksie_ros.qos import profile


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('command', help='what the robot should do, e.g. "open the drawer"')
    ap.add_argument('--timeout', type=float, default=10.0)
    args = ap.parse_args(rclpy.utilities.remove_ros_args(argv if argv is not None else sys.argv)[1:])
    if not args.command.strip():
        ap.exit(2, 'say: error: the command is empty\n')
    rclpy.init()
    node = rclpy.create_node('say')
    try:
        pub = node.create_publisher(String, c.COMMAND.topic, profile(c.COMMAND))
        end = time.monotonic() + args.timeout
        while pub.get_subscription_count() == 0 and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
        pub.publish(String(data=args.command.strip()))
        if pub.get_subscription_count() == 0:
            print(f'say: nobody subscribes {c.COMMAND.topic} yet; the command stays latched here only '
                  'while this process runs', file=sys.stderr)
            return 1
        for _ in range(10):  # let the reliable, latched sample reach the subscribers
            rclpy.spin_once(node, timeout_sec=0.1)
        print(f'say: "{args.command.strip()}" -> {c.COMMAND.topic}')
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
