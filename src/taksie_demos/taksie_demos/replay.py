"""`ros2 run taksie_demos replay BAG [options]`: play a rosbag2 bag back onto the graph.

Like `ros2 bag play`: every message goes out as its recorded bytes, at its recorded time scaled
by --rate, under its (remapped) topic name, with the QoS its publishers offered when it was
recorded (or sensor-data for images and camera info, reliable depth 10 otherwise); --clock also
publishes /clock with the bag's time. Topics whose message types are not importable here are
skipped with a warning. A bag that cannot be read ends the program with exit code 1 and one line
naming the file and the reason.

    tools/ros2run taksie_demos replay bags/episode_0001 --rate 2 --clock \\
        --remap /rs/color/image_raw/compressed:=/camera/color/image_raw/compressed

Thin glue: timing and topic decisions live in `replay_core`, bag access in `taksie_common.bags`.
The node plays from its own thread (sleeping until each message's time); `main` spins the
executor until the replay is over.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

from builtin_interfaces.msg import Time
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from taksie_common import contract
from taksie_common.bags import BagError, open_bag
from taksie_common.contract import Reliability
from taksie_ros.qos import profile
from taksie_ros.runtime import UnknownMessageType, declare_parameters, float_param, message_class, spin, text_param

from .replay_core import TopicPlan, play, plan_topics


class ReplayError(Exception):
    """Options that do not fit the bag (unknown topic, bad remap)."""


def _float(lo: float, hi: float, text: str) -> ParameterDescriptor:
    return float_param(lo, hi, text, read_only=True)


_read_only = text_param
_STRINGS = ParameterType.PARAMETER_STRING_ARRAY
PARAMETERS = {
    'bag': ('', _read_only('rosbag2 directory (or .db3/.mcap file) to play')),
    'rate': (1.0, _float(0.01, 100.0, 'bag seconds per wall second')),
    'loop': (False, _read_only('start over at the end, until stopped')),
    'topics': (Parameter.Type.STRING_ARRAY,
               _read_only('bag topics to play (unset: all)', type=_STRINGS)),
    'remap': (Parameter.Type.STRING_ARRAY,
              _read_only('FROM:=TO rules for bag topic names', type=_STRINGS)),
    'clock': (False, _read_only('publish /clock with the bag time')),
    'clock_hz': (100.0, _float(1.0, 1000.0, '/clock ticks per wall second')),
    'start_offset': (0.0, _float(0.0, 1e9, 'skip this many bag seconds from the start (s)')),
    'delay': (0.0, _float(0.0, 3600.0, 'wall seconds to wait before the first message (s)')),
}


class ReplayNode(Node):
    def __init__(self, **kwargs):
        super().__init__('replay', **kwargs)
        self.done = threading.Event()  # set when the replay is over (or failed)
        self.error: BaseException | None = None
        self.published = 0
        self._stop = threading.Event()
        self.bag = None
        try:
            p = declare_parameters(self, PARAMETERS)
            self.rate = p['rate']
            self.loop = p['loop']
            if not p['bag']:
                raise ReplayError('no bag given (parameter bag)')
            self.bag = open_bag(p['bag'])
            try:
                plans = plan_topics({t: i.msgtype for t, i in self.bag.topics.items()},
                                    {t: self.bag.offered_qos(t) for t in self.bag.topics},
                                    topics=p['topics'] or None, remaps=p['remap'] or ())
            except ValueError as err:
                raise ReplayError(f'{self.bag.path}: {err}') from err
        except BaseException:
            self.destroy_node()  # closes the bag, too
            raise
        self._pubs = {}
        for plan in plans:
            try:
                cls = message_class(plan.msgtype)
            except UnknownMessageType:
                self.get_logger().warning(f'skipping {plan.bag_topic}: message type '
                                          f'{plan.msgtype} is not importable here')
                continue
            self._pubs[plan.bag_topic] = (plan, self.create_publisher(cls, plan.topic,
                                                                      profile(plan.qos)))
            self.get_logger().info(_describe(plan))
        self._clock = self.create_publisher(Clock, contract.CLOCK.topic,
                                            profile(contract.CLOCK)) if p['clock'] else None
        self._clock_period = round(1e9 / p['clock_hz'])
        self.start_ns = self.bag.start_ns + round(p['start_offset'] * 1e9)
        self._delay_ns = round(p['delay'] * 1e9)
        played = sum(self.bag.topics[t].count for t in self._pubs)
        self.get_logger().info(f'replaying {played} messages of {self.bag.path} '
                               f'({self.bag.duration_ns / 1e9:.2f} s) at rate {self.rate}'
                               + (', looping' if self.loop else ''))
        self._thread = threading.Thread(target=self._run, name='replay', daemon=True)
        self._thread.start()

    def _messages(self, start_ns: int):
        return ((m.timestamp_ns, m)
                for m in self.bag.messages(list(self._pubs), start_ns=start_ns))

    def _run(self) -> None:
        try:
            if not self._pubs or self.start_ns > self.bag.end_ns:
                self.get_logger().warning('nothing to play' + (
                    '' if self._pubs else ': no topic has an importable message type'))
                return
            wall0 = time.monotonic_ns() + self._delay_ns
            events = play(self._messages, start_ns=self.start_ns, end_ns=self.bag.end_ns,
                          wall_start_ns=wall0, rate=self.rate, loop=self.loop,
                          clock_period_ns=self._clock_period if self._clock else None)
            for ev in events:
                wait = ev.wall_ns - time.monotonic_ns()
                if self._stop.wait(wait / 1e9 if wait > 0 else 0):
                    return
                if ev.item is None:
                    if -wait <= self._clock_period:  # a tick that is late is dropped
                        self._clock.publish(Clock(clock=Time(sec=ev.bag_ns // 10**9,
                                                             nanosec=ev.bag_ns % 10**9)))
                else:
                    self._pubs[ev.item.topic][1].publish(ev.item.raw)
                    self.published += 1
            self._drain()
        except BagError as err:
            self.error = err
            self.get_logger().error(str(err))
        except Exception as err:  # e.g. publishing after a Ctrl-C shut the context down
            if not self._stop.is_set() and self.context.ok():
                self.error = err
                raise
        finally:
            self.done.set()

    def _drain(self, timeout_s: float = 1.0) -> None:
        """Give reliable subscribers the time to acknowledge the last messages."""
        for plan, pub in self._pubs.values():
            if plan.qos.reliability is Reliability.RELIABLE:
                pub.wait_for_all_acked(Duration(seconds=timeout_s))

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)

    def destroy_node(self) -> None:
        if hasattr(self, '_thread'):
            self.stop()
        if self.bag is not None:
            self.bag.close()
            self.bag = None
        super().destroy_node()


def _describe(plan: TopicPlan) -> str:
    where = plan.topic if plan.topic == plan.bag_topic else f'{plan.bag_topic} -> {plan.topic}'
    q = plan.qos
    return (f'{where} [{plan.msgtype}] {q.reliability.value}/{q.durability.value} depth {q.depth}'
            f' ({"recorded" if plan.qos_source == "bag" else "default"} QoS)')


def positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f'{text} is not > 0')
    return value


def non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f'{text} is not >= 0')
    return value


def parse_args(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog='replay', description='Play a rosbag2 bag (like ros2 bag '
                                 'play). ROS arguments go after --ros-args.')
    ap.add_argument('bag', help='rosbag2 directory (or .db3/.mcap file)')
    ap.add_argument('--rate', type=positive, help='bag seconds per wall second (default 1)')
    ap.add_argument('--loop', action='store_true', default=None, help='start over at the end')
    ap.add_argument('--remap', nargs='+', default=None, metavar='FROM:=TO',
                    help='rename bag topics')
    ap.add_argument('--topics', nargs='+', default=None, metavar='T', help='play only these')
    ap.add_argument('--clock', action=argparse.BooleanOptionalAction, default=None,
                    help='publish /clock with the bag time (default: no)')
    ap.add_argument('--clock-hz', type=positive, help='/clock ticks per wall second (default 100)')
    ap.add_argument('--start-offset', type=non_negative, metavar='S', help='skip S bag seconds')
    ap.add_argument('--delay', type=non_negative, metavar='S',
                    help='wait S s before the first message')
    return ap.parse_args(argv)


def overrides(ns: argparse.Namespace) -> list[Parameter]:
    """Parameter overrides for the options given on the command line (the rest keep their
    parameter-file or default values)."""
    given = {'bag': ns.bag, 'rate': ns.rate, 'loop': ns.loop, 'remap': ns.remap,
             'topics': ns.topics, 'clock': ns.clock, 'clock_hz': ns.clock_hz,
             'start_offset': ns.start_offset, 'delay': ns.delay}
    return [Parameter(k, value=v) for k, v in given.items() if v is not None]


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(our arguments, the `--ros-args ... [--]` blocks). rcl's own splitting would take our
    `--remap FROM:=TO` rules for (deprecated) global remaps, so the split happens here."""
    ours, ros, inside = [], [], False
    for arg in argv:
        if arg == '--ros-args':
            inside = True
            ros.append(arg)
        elif inside and arg == '--':
            inside = False
            ros.append(arg)
        else:
            (ros if inside else ours).append(arg)
    return ours, ros


def main(args=None) -> int:
    argv = sys.argv if args is None else args
    ours, ros = split_ros_args(argv[1:])
    ns = parse_args(ours)
    return spin(lambda: ReplayNode(parameter_overrides=overrides(ns)), argv[:1] + ros,
                done=lambda node: node.done.is_set(), name='replay',
                errors=(BagError, ReplayError, InvalidParameterValueException, InvalidParameterTypeException))


if __name__ == '__main__':
    sys.exit(main())
