"""`ros2 run taksie_demos recorder`: one rosbag2 bag per demonstration episode.

    ros2 run taksie_demos recorder --ros-args -p out_dir:=bags/real -p storage:=sqlite3
    ros2 service call /recorder/start std_srvs/srv/Trigger            # episode begins
    ros2 service call /recorder/stop std_srvs/srv/SetBool "{data: true}"  # ends; data = success

Records the session's topics (`taksie_common.contract.RECORDED`: camera, CameraInfo, joint states,
TCP pose, gripper, the commands sent, `/instruction`, `/episode/metadata`) as the serialized bytes
that arrived, stamped with the receive time (sim time under `use_sim_time`), like
`ros2 bag record`. The latest `/instruction` and `/episode/metadata` (both latched) open each bag;
at stop a final `/episode/metadata` message adds `success`, the message counts and the duration.
A failed episode is deleted and logged unless `keep_failed` is true. Ctrl-C closes an open bag
cleanly; a recorder killed outright leaves a bag that `ros2 run taksie_demos reindex` restores.
"""

import json
import re
import shutil
import time
from pathlib import Path

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

from taksie_common import contract as c
from taksie_common.bags import BagError, BagWriter
from taksie_ros.runtime import message_class, spin


STORAGES = ('sqlite3', 'mcap')
DEPTH = 200  # per-topic queue of a reliable stream: a burst this long waits for the writer
# A best-effort stream (the TCP pose at 120 Hz, the cameras) keeps its publisher's depth: a queue
# of 200 poses that the writer drains at the rate they come in stays 200 behind, 1.7 s, and the
# last 1.7 s of every episode were never written (the pose froze at the end of every recorded demo).


def _topic_list(entries: list) -> list:
    """[(topic, msg type, QosSpec or None)] from 'topic' (contract topics) or 'topic:pkg/msg/Type'."""
    known = {s.topic: s for s in c.RECORDED + c.ROBOT_PUBLISHES + c.ROBOT_SUBSCRIBES + c.SIM_PUBLISHES}
    out = []
    for entry in entries:
        if ':' in entry:
            topic, msgtype = entry.split(':', 1)
            out.append((topic, msgtype, known[topic].qos if topic in known else None))
        elif entry in known:
            out.append((entry, known[entry].msg_type, known[entry].qos))
        else:
            raise ValueError(f'topic {entry!r} is not in the contract: give it as '
                             f"'{entry}:pkg/msg/Type'")
    return out


def _subscription_qos(spec) -> QoSProfile:
    best_effort = spec is not None and spec.reliability is c.Reliability.BEST_EFFORT
    latched = spec is not None and spec.durability is c.Durability.TRANSIENT_LOCAL
    depth = 1 if latched else (spec.depth if best_effort else DEPTH)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__('recorder', **kwargs)
        self.declare_parameter('out_dir', 'bags', ParameterDescriptor(description='folder for the bags'))
        self.declare_parameter('storage', 'sqlite3', ParameterDescriptor(description='sqlite3 or mcap'))
        self.declare_parameter('topics', [s.topic for s in c.RECORDED], ParameterDescriptor(
            description="topics to record: contract names, or 'topic:pkg/msg/Type'"))
        self.declare_parameter('keep_failed', False, ParameterDescriptor(
            description='keep the bag of an episode stopped with success = false'))
        self.out_dir = Path(self.get_parameter('out_dir').value)
        self.storage = self.get_parameter('storage').value
        if self.storage not in STORAGES:
            raise ValueError(f'storage {self.storage!r} must be one of {STORAGES}')
        self.keep_failed = self.get_parameter('keep_failed').value
        self.topics = _topic_list(list(self.get_parameter('topics').value))
        self.writer = None
        self.path = None
        self.counts = {}
        self.latest = {}  # latched topics: the last raw message, written at each episode's start
        self.metadata = {}
        self.started_ns = 0
        for topic, msgtype, spec in self.topics:
            cls = message_class(msgtype)
            self.create_subscription(cls, topic, lambda raw, t=topic: self._on_message(t, raw),
                                     _subscription_qos(spec), raw=True)
        self.create_subscription(String, c.EPISODE_METADATA.topic, self._on_metadata,
                                 _subscription_qos(c.EPISODE_METADATA.qos))
        self.create_service(Trigger, '/recorder/start', self._on_start)
        self.create_service(SetBool, '/recorder/stop', self._on_stop)
        self.get_logger().info(f'recording {len(self.topics)} topics into {self.out_dir} ({self.storage})')

    def now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_metadata(self, msg: String) -> None:
        try:
            data = json.loads(msg.data)
        except json.JSONDecodeError as err:
            self.get_logger().error(f'/episode/metadata is not JSON: {err}')
            return
        if isinstance(data, dict):
            self.metadata = data

    def _on_message(self, topic: str, raw: bytes) -> None:
        if topic in (c.INSTRUCTION.topic, c.EPISODE_METADATA.topic):
            self.latest[topic] = raw
        if self.writer is None:
            return
        self.writer.write(topic, self.now_ns(), raw)
        self.counts[topic] += 1

    def _bag_name(self) -> str:
        task = re.sub(r'[^A-Za-z0-9_]+', '_', str(self.metadata.get('task', 'episode')))
        return f'{time.strftime("%Y%m%d_%H%M%S")}_{task}_{self.metadata.get("seed", "x")}'

    def _on_start(self, _request, response):
        if self.writer is not None:
            response.success, response.message = False, f'already recording {self.path}'
            return response
        path = self.out_dir / self._bag_name()
        n = 1
        while path.exists():
            n += 1
            path = self.out_dir / f'{self._bag_name()}_{n}'
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            writer = BagWriter(path, storage=self.storage, custom_data={
                'taksie_metadata': json.dumps(self.metadata)})
            for topic, msgtype, spec in self.topics:
                writer.add_topic(topic, msgtype, spec)
        except (BagError, OSError) as err:
            response.success, response.message = False, f'cannot open a bag: {err}'
            self.get_logger().error(response.message)
            return response
        self.writer, self.path = writer, path
        self.counts = {topic: 0 for topic, _, _ in self.topics}
        self.started_ns = self.now_ns()
        for topic, raw in self.latest.items():
            if topic in self.counts:
                self.writer.write(topic, self.started_ns, raw)
                self.counts[topic] += 1
        response.success, response.message = True, str(path)
        self.get_logger().info(f'recording {path}')
        return response

    def _on_stop(self, request, response):
        if self.writer is None:
            response.success, response.message = False, 'not recording'
            return response
        path, success = self.path, bool(request.data)
        summary = self.finish(success)
        if success or self.keep_failed:
            response.message = str(path)
            self.get_logger().info(f'saved {path}: {summary["messages"]} messages')
        else:
            shutil.rmtree(path, ignore_errors=True)
            response.message = f'discarded {path}: the episode failed'
            self.get_logger().warning(f'{response.message} ({self.metadata.get("task", "?")})')
        response.success = True
        return response

    def finish(self, success: bool | None) -> dict:
        """Writes the closing metadata message and closes the bag."""
        end_ns = self.now_ns()
        summary = dict(self.metadata, success=success, counts=dict(self.counts),
                       messages=sum(self.counts.values()),
                       duration_s=(end_ns - self.started_ns) * 1e-9, storage=self.storage)
        if c.EPISODE_METADATA.topic in self.counts:
            self.writer.write(c.EPISODE_METADATA.topic, end_ns,
                              serialize_message(String(data=json.dumps(summary))))
        self.writer.set_custom_data('taksie_metadata', json.dumps(summary))
        self.writer.close()
        self.writer, self.path = None, None
        return summary

    def destroy_node(self) -> None:
        if self.writer is not None:  # Ctrl-C mid-episode: keep what was recorded, success unknown
            path = self.path
            self.finish(None)
            self.get_logger().warning(f'stopped mid-episode; {path} holds everything until now')
        super().destroy_node()


def main(args=None) -> None:
    spin(RecorderNode, args)
