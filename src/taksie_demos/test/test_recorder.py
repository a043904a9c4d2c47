"""The recorder on a real graph: every message at the recorded rates lands in the bag."""

import json
import time

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile
from std_msgs.msg import String, UInt32
from std_srvs.srv import SetBool, Trigger

from taksie_common import contract, messages
from taksie_common.bags import open_bag
from taksie_common.testing import SpinInThread
from taksie_demos.recorder import DEPTH, RecorderNode, _subscription_qos
from taksie_sim_bridge.node import SimBridgeNode

LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
TOPICS = ['/camera/color/image_raw', '/camera/color/camera_info', '/joint_states',
          '/franka_robot_state_broadcaster/current_pose', '/franka_gripper/joint_states',
          '/instruction', '/episode/metadata', '/probe/seq:std_msgs/msg/UInt32']
BURST = DEPTH * 3 // 4  # published without spinning: the recorder's queue must hold them until written


class Session:
    def __init__(self, out, storage='sqlite3'):
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        sim = Parameter('use_sim_time', value=True)
        self.bridge = SimBridgeNode(context=self.ctx, parameter_overrides=[
            Parameter('real_time_factor', value=1.0), Parameter('camera_width', value=64),
            Parameter('camera_height', value=64)])
        self.recorder = RecorderNode(context=self.ctx, parameter_overrides=[
            sim, Parameter('out_dir', value=str(out)), Parameter('storage', value=storage),
            Parameter('topics', value=TOPICS)])
        self.probe = Node('probe', context=self.ctx, parameter_overrides=[sim])
        self.bridge_spin = SpinInThread(self.ctx, self.bridge)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        for n in (self.recorder, self.probe):
            self.executor.add_node(n)
        self.seq = self.probe.create_publisher(UInt32, '/probe/seq', DEPTH)
        self.instruction = self.probe.create_publisher(String, '/instruction', LATCHED)
        self.metadata = self.probe.create_publisher(String, '/episode/metadata', LATCHED)
        self.start = self.probe.create_client(Trigger, '/recorder/start')
        self.stop = self.probe.create_client(SetBool, '/recorder/stop')
        self.sent = 0
        self.spin_until(lambda: self.start.service_is_ready() and self.seq.get_subscription_count() > 0)
        self.instruction.publish(String(data='open the drawer'))
        self.metadata.publish(String(data=json.dumps({'task': 'open_drawer', 'seed': 4})))
        self.spin(0.3)

    def spin_until(self, cond, timeout=20.0):
        end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < end
            self.executor.spin_once(timeout_sec=0.005)

    def spin(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.001)

    def burst(self, n):
        """Publish n probe messages back to back, then spin until the recorder took them all and
        the bridge streamed 2 s of sim time: the assertions hold however slow the machine is."""
        for _ in range(n):
            self.seq.publish(UInt32(data=self.sent))
            self.sent += 1
        counts = self.recorder.counts
        self.spin_until(lambda: counts.get('/probe/seq', 0) >= self.sent
                        and counts.get('/camera/color/image_raw', 0) >= 60, timeout=120.0)

    def call(self, cli, req):
        f = cli.call_async(req)
        self.spin_until(f.done)
        return f.result()

    def close(self):
        self.bridge_spin.stop()
        self.executor.shutdown()
        for n in (self.probe, self.recorder):
            n.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_recorded_episode_reads_back_with_every_message(tmp_path, storage):
    s = Session(tmp_path, storage)
    try:
        started = s.call(s.start, Trigger.Request())
        assert started.success
        s.burst(BURST)
        stopped = s.call(s.stop, SetBool.Request(data=True))
        counts = dict(s.recorder.counts)
    finally:
        s.close()
    bag = started.message
    assert stopped.message == bag
    with open_bag(bag) as reader:
        assert {t: i.count for t, i in reader.topics.items()} == {
            t.split(':')[0]: counts[t.split(':')[0]] + (t == '/episode/metadata') for t in TOPICS}
        seqs = [reader.deserialize(m.raw, m.msgtype).data for m in reader.messages(['/probe/seq'])]
        stamps = [messages.from_time(reader.deserialize(m.raw, m.msgtype).header.stamp)
                  for m in reader.messages(['/camera/color/image_raw'])]
        meta = [json.loads(reader.deserialize(m.raw, m.msgtype).data)
                for m in reader.messages(['/episode/metadata'])]
        instruction = [reader.deserialize(m.raw, m.msgtype).data for m in reader.messages(['/instruction'])]
        pose_delay = [m.timestamp_ns * 1e-9 - messages.from_time(reader.deserialize(m.raw, m.msgtype).header.stamp)
                      for m in reader.messages(['/franka_robot_state_broadcaster/current_pose'])]
    # Every probe message of a burst that fills most of the queue, in order and none missing.
    assert seqs == list(range(BURST))
    # Every camera frame (30 Hz of sim time) between the first and the last.
    gaps = np.diff(stamps)
    assert len(stamps) > 45 and np.all(gaps < 1.5 / 30)
    assert instruction == ['open the drawer']
    assert len(pose_delay) > 45 and max(pose_delay) < 0.1  # written as they come, not from a backlog
    assert meta[0] == {'task': 'open_drawer', 'seed': 4}
    assert meta[-1]['success'] is True and meta[-1]['counts']['/probe/seq'] == len(seqs)


def test_best_effort_streams_keep_only_the_newest_and_reliable_ones_queue():
    """A reader draining a deep queue of a faster best-effort stream at the rate it comes stays
    the queue's length behind: 200 poses at 120 Hz were 1.7 s, and the end of every episode was
    never written."""
    assert _subscription_qos(contract.CURRENT_POSE.qos).depth == contract.CURRENT_POSE.qos.depth == 1
    assert _subscription_qos(contract.CAMERA_IMAGE.qos).depth == contract.CAMERA_IMAGE.qos.depth
    assert _subscription_qos(contract.JOINT_STATES.qos).depth == DEPTH


def test_failed_episode_is_discarded(tmp_path):
    s = Session(tmp_path)
    try:
        bag = s.call(s.start, Trigger.Request()).message
        s.spin(0.3)
        stopped = s.call(s.stop, SetBool.Request(data=False))
    finally:
        s.close()
    assert stopped.message.startswith('discarded')
    assert not (tmp_path / bag).exists() and list(tmp_path.iterdir()) == []


def test_recorder_stopped_mid_episode_keeps_everything(tmp_path):
    s = Session(tmp_path)
    bag = s.call(s.start, Trigger.Request()).message
    s.burst(BURST)
    counts = None
    try:
        s.recorder.destroy_node()  # what Ctrl-C does: the bag is closed, success unknown
        counts = dict(s.recorder.counts)
    finally:
        s.bridge_spin.stop()
        s.executor.shutdown()
        s.probe.destroy_node()
        rclpy.shutdown(context=s.ctx)
    with open_bag(bag) as reader:
        seqs = [reader.deserialize(m.raw, m.msgtype).data for m in reader.messages(['/probe/seq'])]
        meta = [json.loads(reader.deserialize(m.raw, m.msgtype).data)
                for m in reader.messages(['/episode/metadata'])]
    assert seqs == list(range(BURST)) and counts['/probe/seq'] == BURST
    assert meta[-1]['success'] is None
