"""Bag replay: the ROS-free schedule, the node on a real graph (rclpy over Fast DDS) and the
installed executable as a process."""

import os
import signal
import subprocess
import time

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String

from taksie_common import contract, messages
from taksie_common.bags import BagWriter, qos_to_rosbags
from taksie_common.contract import QosSpec, Reliability
from taksie_demos import replay_core as core
from taksie_demos.replay import ReplayNode
from taksie_ros import convert
from taksie_ros.launch import executable

MS = 1_000_000
T0 = 1_700_000_000 * 10**9


# --- the schedule, without ROS ---------------------------------------------------------------

def stream(stamps):
    return lambda start: [(t, i) for i, t in enumerate(stamps) if t >= start]


@pytest.mark.parametrize('rate', [1.0, 2.0, 0.5])
def test_messages_are_due_at_their_bag_time_over_the_rate(rate):
    stamps = [T0, T0 + 40 * MS, T0 + 45 * MS, T0 + 300 * MS]
    events = list(core.play(stream(stamps), start_ns=T0, end_ns=stamps[-1],
                            wall_start_ns=5 * 10**9, rate=rate))
    assert [e.item for e in events] == [0, 1, 2, 3]
    assert [e.wall_ns - 5 * 10**9 for e in events] == [round((t - T0) / rate) for t in stamps]


def test_start_offset_drops_earlier_messages_and_starts_the_clock_there():
    stamps = [T0 + k * 100 * MS for k in range(6)]
    events = list(core.play(stream(stamps), start_ns=T0 + 250 * MS, end_ns=stamps[-1],
                            wall_start_ns=0, clock_period_ns=50 * MS))
    msgs = [e for e in events if e.item is not None]
    assert [e.item for e in msgs] == [3, 4, 5]
    assert [e.wall_ns for e in msgs] == [50 * MS, 150 * MS, 250 * MS]
    clock = [e for e in events if e.item is None]
    assert clock[0].bag_ns == T0 + 250 * MS and clock[-1].bag_ns == stamps[-1]


def test_clock_ticks_at_the_wall_period_and_carries_bag_time():
    stamps = [T0 + k * 33 * MS for k in range(31)]  # 0.99 s of bag
    events = list(core.play(stream(stamps), start_ns=T0, end_ns=stamps[-1], wall_start_ns=0,
                            rate=2.0, clock_period_ns=10 * MS))
    walls = [e.wall_ns for e in events]
    assert walls == sorted(walls)
    ticks = [e for e in events if e.item is None]
    assert [t.wall_ns for t in ticks[:-1]] == [k * 10 * MS for k in range(len(ticks) - 1)]
    assert all(t.bag_ns == T0 + 2 * t.wall_ns for t in ticks[:-1])  # rate 2: bag runs twice as fast
    assert ticks[-1].bag_ns == stamps[-1]
    assert 49 <= len(ticks) <= 51  # 0.495 s of wall time at 100 Hz


def test_looping_restarts_without_drift():
    stamps = [T0, T0 + 100 * MS, T0 + 400 * MS]
    events = list(core.play(stream(stamps), start_ns=T0, end_ns=stamps[-1], wall_start_ns=0,
                            loop=True, max_loops=3))
    assert [e.item for e in events] == [0, 1, 2] * 3
    assert [e.wall_ns // MS for e in events] == [0, 100, 400, 400, 500, 800, 800, 900, 1200]
    assert [e.loop for e in events] == [0] * 3 + [1] * 3 + [2] * 3


def test_schedule_rejects_bad_options():
    with pytest.raises(ValueError, match='rate'):
        list(core.play(stream([T0]), start_ns=T0, end_ns=T0, wall_start_ns=0, rate=0.0))
    with pytest.raises(ValueError, match='before start_ns'):
        list(core.play(stream([T0]), start_ns=T0, end_ns=T0 - 1, wall_start_ns=0))


def test_topic_plan_remaps_and_chooses_qos():
    bag = {'/rs/color/image_raw/compressed': 'sensor_msgs/msg/CompressedImage',
           '/joint_states': 'sensor_msgs/msg/JointState', '/sim/scene_state': 'std_msgs/msg/String',
           '/mixed': 'std_msgs/msg/String'}
    offered = {'/sim/scene_state': [contract.LATCHED],
               '/joint_states': [QosSpec(Reliability.BEST_EFFORT, 0)],
               '/mixed': [contract.RELIABLE_10, contract.BEST_EFFORT_1]}
    remap = '/rs/color/image_raw/compressed:=/camera/color/image_raw/compressed'
    plans = {p.bag_topic: p for p in core.plan_topics(bag, offered, remaps=[remap])}
    assert plans['/rs/color/image_raw/compressed'].topic == '/camera/color/image_raw/compressed'
    assert plans['/rs/color/image_raw/compressed'].qos == contract.SENSOR_DATA
    assert plans['/sim/scene_state'].qos == contract.LATCHED
    assert plans['/joint_states'].qos == QosSpec(Reliability.BEST_EFFORT, 10)  # depth 0 unknown
    assert (plans['/mixed'].qos, plans['/mixed'].qos_source) == (contract.RELIABLE_10, 'default')
    only = core.plan_topics(bag, offered, topics=['/joint_states'])
    assert [p.bag_topic for p in only] == ['/joint_states']
    with pytest.raises(ValueError, match='no topic'):
        core.plan_topics(bag, offered, topics=['/nope'])
    with pytest.raises(ValueError, match='not FROM:=TO'):
        core.plan_topics(bag, offered, remaps=['/joint_states=/x'])
    with pytest.raises(ValueError, match='not among the played topics'):
        core.plan_topics(bag, offered, topics=['/joint_states'], remaps=['/mixed:=/x'])
    with pytest.raises(ValueError, match='several bag topics'):
        core.plan_topics(bag, offered, remaps=['/mixed:=/joint_states'])


# --- the node on a real graph ----------------------------------------------------------------

GAPS_MS = [0, 30, 70, 15, 120, 40, 40, 200, 25, 60, 90, 35, 50, 110, 20]


def write_bag(path, storage='sqlite3'):
    """Strings at irregular gaps (reliable), images every third one (sensor data)."""
    stamps = list(np.cumsum(GAPS_MS) * MS + T0)
    with BagWriter(path, storage=storage) as bag:
        bag.add_topic('/text', 'std_msgs/msg/String', contract.RELIABLE_10)
        bag.add_topic('/camera/color/image_raw', 'sensor_msgs/msg/Image', contract.SENSOR_DATA)
        bag.add_topic('/tf', 'tf2_msgs/msg/TFMessage')  # tf2_msgs is not installed here
        for i, t in enumerate(stamps):
            t = int(t)
            bag.write('/text', t, serialize_message(String(data=str(i))))
            if i == 1:
                bag.write('/tf', t + 2 * MS, b'\x00\x01\x00\x00\x00\x00\x00\x00')
            if i % 3 == 0:
                rgb = np.full((32, 32, 3), i, np.uint8)
                bag.write('/camera/color/image_raw', t + MS,
                          serialize_message(convert.rgb_to_image(rgb, t * 1e-9, 'cam')))
    return [int(t) for t in stamps]


class Graph:
    """A probe node and, once started, a replay node on their own context and executor."""

    def __init__(self):
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.probe = Node('probe', context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.probe)
        self.got = {'/text': [], '/camera/color/image_raw': [], '/clock': []}
        self._sub(String, '/text', QoSProfile(depth=100))
        self._sub(Image, '/camera/color/image_raw',
                  QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
        self._sub(Clock, '/clock', QoSProfile(depth=100))
        self.replay = None

    def _sub(self, cls, topic, qos):
        self.probe.create_subscription(
            cls, topic, lambda m: self.got[topic].append((time.monotonic_ns(), m)), qos)

    def start(self, **params):
        self.replay = ReplayNode(context=self.ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()])
        self.executor.add_node(self.replay)

    def spin_until(self, condition, what, timeout=20.0):
        end = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < end, f'timed out waiting for {what}'
            self.executor.spin_once(timeout_sec=0.005)

    def close(self):
        self.executor.shutdown()
        if self.replay is not None:
            self.replay.destroy_node()
        self.probe.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def graph():
    g = Graph()
    yield g
    g.close()


@pytest.mark.parametrize('rate', [1.0, 2.0])
def test_replay_reproduces_order_timing_and_clock(graph, tmp_path, rate):
    stamps = write_bag(tmp_path / 'bag')
    graph.start(bag=str(tmp_path / 'bag'), rate=rate, clock=True, delay=0.5)
    graph.spin_until(lambda: graph.replay.done.is_set(), 'the end of the replay')
    graph.spin_until(lambda: len(graph.got['/text']) == len(stamps), 'every /text message',
                     timeout=2.0)
    assert graph.replay.error is None

    texts = graph.got['/text']
    assert [m.data for _, m in texts] == [str(i) for i in range(len(stamps))]
    # Each message is sent at its own time on one schedule (bag offset / rate from the start),
    # so a late one is not carried into the next: the spread of lateness is bounded, with no
    # drift. A loaded machine delays single callbacks by tens of milliseconds (measured 19 ms).
    received = np.array([t for t, _ in texts], dtype=np.int64)
    want = (np.asarray(stamps) - stamps[0]) / rate
    lateness = (received - received[0]) - want
    assert np.ptp(lateness) < 50 * MS, lateness / MS
    assert abs(np.median(lateness - lateness.min())) < 15 * MS, lateness / MS

    images = graph.got['/camera/color/image_raw']
    assert [messages.image_to_rgb(m)[0, 0, 0] for _, m in images] == list(range(0, 15, 3))

    clock = [(t, m.clock.sec * 10**9 + m.clock.nanosec) for t, m in graph.got['/clock']]
    values = [v for _, v in clock]
    assert values == sorted(values) and values[0] == stamps[0] and values[-1] == stamps[-1]
    assert len(clock) >= 0.8 * 100 * (stamps[-1] - stamps[0]) / 1e9 / rate  # ~100 Hz wall
    # /clock says the bag time: each message arrives when the clock is near its stamp (within a
    # few of its 10 ms ticks: the two topics' callbacks take turns in the probe's executor).
    for (t_rx, msg), stamp in zip(texts, stamps):
        latest = max((v for t, v in clock if t <= t_rx), default=stamps[0])
        assert abs(latest - stamp) < (50 * MS) * rate, (msg.data, (latest - stamp) / MS)


def test_topics_select_and_remap(graph, tmp_path):
    write_bag(tmp_path / 'bag', storage='mcap')
    graph.start(bag=str(tmp_path / 'bag'), rate=4.0, topics=['/text'], delay=0.3,
                remap=['/text:=/renamed'])
    got = []
    graph.probe.create_subscription(String, '/renamed', got.append, QoSProfile(depth=100))
    graph.spin_until(lambda: graph.replay.done.is_set() and len(got) == 15, '/renamed')
    assert [m.data for m in got] == [str(i) for i in range(15)]
    assert graph.got['/text'] == [] and graph.got['/camera/color/image_raw'] == []
    assert set(graph.replay._pubs) == {'/text'}


def test_unimportable_types_are_skipped(graph, tmp_path):
    write_bag(tmp_path / 'bag')
    graph.start(bag=str(tmp_path / 'bag'), rate=8.0, delay=0.3)
    assert set(graph.replay._pubs) == {'/text', '/camera/color/image_raw'}  # /tf skipped
    graph.spin_until(lambda: graph.replay.done.is_set() and len(graph.got['/text']) == 15, 'end')
    assert graph.replay.published == 15 + 5


# --- the executable as a process -------------------------------------------------------------

def jpeg_bag(path, frames):
    """A camera driver's bag: JPEG frames on its own topic, offered reliable as a driver with
    default QoS does (best effort would let a loaded CI machine drop a frame)."""
    from io import BytesIO

    from PIL import Image as PILImage
    ts = get_typestore(Stores.ROS2_JAZZY)
    Compressed = ts.types['sensor_msgs/msg/CompressedImage']
    Header, Stamp = ts.types['std_msgs/msg/Header'], ts.types['builtin_interfaces/msg/Time']
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/rs/color/image_raw/compressed',
                                'sensor_msgs/msg/CompressedImage', typestore=ts,
                                offered_qos_profiles=[qos_to_rosbags(contract.RELIABLE_10)])
        for i, rgb in enumerate(frames):
            t = T0 + i * 50 * MS
            out = BytesIO()
            PILImage.fromarray(rgb).save(out, format='JPEG', quality=95)
            msg = Compressed(header=Header(stamp=Stamp(sec=t // 10**9, nanosec=t % 10**9),
                                           frame_id='rs'),
                             format='jpeg', data=np.frombuffer(out.getvalue(), np.uint8))
            w.write(conn, t, ts.serialize_cdr(msg, 'sensor_msgs/msg/CompressedImage'))


def test_replay_executable_plays_a_foreign_bag_after_remap(tmp_path):
    frames = [np.tile(np.linspace(0, 255, 48, dtype=np.uint8)[None, :, None], (32, 1, 3)) // (i + 1)
              for i in range(8)]
    jpeg_bag(tmp_path / 'rs', frames)
    ctx = Context()
    rclpy.init(context=ctx)
    node = Node('probe', context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    got = []
    node.create_subscription(CompressedImage, '/camera/color/image_raw/compressed', got.append,
                             QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
    proc = subprocess.Popen(
        [str(executable('taksie_demos', 'replay')), str(tmp_path / 'rs'), '--delay', '5',
         '--remap', '/rs/color/image_raw/compressed:=/camera/color/image_raw/compressed'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        end = time.monotonic() + 20
        while proc.poll() is None and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        for _ in range(50):
            executor.spin_once(timeout_sec=0.01)
        out = proc.communicate(timeout=5)[0] if proc.poll() is not None else ''
        assert proc.returncode == 0, out
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert 'reliable' in out.splitlines()[0], out  # the QoS the bag recorded, not the default
    assert len(got) == len(frames), out
    for msg, rgb in zip(got, frames):
        assert np.abs(messages.compressed_to_rgb(msg).astype(int) - rgb).mean() < 4


def test_replay_executable_exits_1_on_a_corrupt_bag(tmp_path):
    write_bag(tmp_path / 'bad')
    db = tmp_path / 'bad' / 'bad.db3'
    with db.open('r+b') as f:
        f.truncate(1000)
    proc = subprocess.run([str(executable('taksie_demos', 'replay')), str(tmp_path / 'bad')],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 1
    assert str(db) in proc.stderr and 'malformed' in proc.stderr
    assert 'Traceback' not in proc.stderr + proc.stdout
