"""The sim bridge node on a real ROS graph (rclpy over Fast DDS, in-process, fast mode)."""

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped
from rcl_interfaces.msg import Log
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from taksie_common import messages
from taksie_ros import convert
from taksie_sim_bridge.node import MAX_CATCH_UP, PARAMETERS, SimBridgeNode, steps_due

R, B = ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT
V, T = DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL

# Transcribed from docs/robot_interface.md (and the wrist camera and the sim-only /sim interfaces the
# README documents), independently of taksie_common.contract, so that a wrong contract fails here.
PUBLISHED = {
    '/franka/joint_states': ('sensor_msgs/msg/JointState', R, V),
    '/joint_states': ('sensor_msgs/msg/JointState', R, V),
    '/franka_robot_state_broadcaster/current_pose': ('geometry_msgs/msg/PoseStamped', B, V),
    '/franka_robot_state_broadcaster/desired_end_effector_twist':
        ('geometry_msgs/msg/TwistStamped', B, V),
    '/franka_gripper/joint_states': ('sensor_msgs/msg/JointState', R, V),
    '/camera/color/image_raw': ('sensor_msgs/msg/Image', B, V),
    '/camera/color/camera_info': ('sensor_msgs/msg/CameraInfo', B, V),
    '/wrist_camera/color/image_raw': ('sensor_msgs/msg/Image', B, V),
    '/wrist_camera/color/camera_info': ('sensor_msgs/msg/CameraInfo', B, V),
    '/diagnostics': ('diagnostic_msgs/msg/DiagnosticArray', R, V),
    '/clock': ('rosgraph_msgs/msg/Clock', R, V),
    '/sim/scene_state': ('std_msgs/msg/String', R, T),
    '/sim/task_success': ('std_msgs/msg/String', R, T),
}
SUBSCRIBED = {
    '/target_pose': 'geometry_msgs/msg/PoseStamped',
    '/servo_node/delta_twist_cmds': 'geometry_msgs/msg/TwistStamped',
    '/franka_gripper/width_command': 'std_msgs/msg/Float64',
    '/sim/reset': 'std_msgs/msg/String',
    '/sim/task': 'std_msgs/msg/String',
}
SERVICES = {'/franka_gripper/stop': 'std_srvs/srv/Trigger',
            '/franka/error_recovery': 'std_srvs/srv/Trigger'}
WRIST_SIZE = (48, 40)  # width, height: not square, so that K's two centres differ
WRIST_FOV = 58.0  # deg, vertical: a D405's colour camera


class Graph:
    """A bridge node and a probe node on their own context and executor."""

    def __init__(self, **params):
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        overrides = [Parameter('real_time_factor', value=0.0), Parameter('camera_width', value=64),
                     Parameter('camera_height', value=64), Parameter('seed', value=1),
                     Parameter('wrist_camera_width', value=WRIST_SIZE[0]),
                     Parameter('wrist_camera_height', value=WRIST_SIZE[1])]
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        self.bridge = SimBridgeNode(context=self.ctx, parameter_overrides=overrides)
        self.probe = Node('probe', context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.bridge)
        self.executor.add_node(self.probe)
        self.latest = {}
        self.log = []
        self._sub(PoseStamped, '/franka_robot_state_broadcaster/current_pose', QoSProfile(depth=1, reliability=B))
        self._sub(JointState, '/joint_states', QoSProfile(depth=50))
        self._sub(Image, '/camera/color/image_raw', QoSProfile(depth=5, reliability=B))
        self._sub(DiagnosticArray, '/diagnostics', QoSProfile(depth=10))
        self._sub(String, '/sim/scene_state', QoSProfile(depth=1, durability=T))
        self.probe.create_subscription(Log, '/rosout', self.log.append, QoSProfile(depth=100))
        p = self.probe.create_publisher
        self.pose = p(PoseStamped, '/target_pose', 10)
        self.twist = p(TwistStamped, '/servo_node/delta_twist_cmds', 10)
        self.gripper = p(Float64, '/franka_gripper/width_command', 10)
        self.reset = p(String, '/sim/reset', 10)
        self.spin_until(lambda: {'/franka_robot_state_broadcaster/current_pose', '/sim/scene_state',
                                 '/diagnostics'}
                        <= set(self.latest) and self.pose.get_subscription_count() > 0
                        and self.reset.get_subscription_count() > 0, 'discovery')

    def _sub(self, cls, topic, qos):
        self.probe.create_subscription(cls, topic, lambda m: self.latest.__setitem__(topic, m), qos)

    def spin_until(self, condition, what: str, timeout: float = 20.0) -> None:
        end = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < end, f'timed out waiting for {what}'
            self.executor.spin_once(timeout_sec=0.01)

    def spin_sim(self, seconds: float) -> None:
        end = self.sim_time() + seconds
        self.spin_until(lambda: self.sim_time() >= end, f'{seconds} s of sim time')

    def sim_time(self) -> float:
        return self.bridge.bridge.time

    def tcp(self) -> np.ndarray:
        return messages.pose_to_arrays(self.latest['/franka_robot_state_broadcaster/current_pose'])

    def diagnostic(self) -> DiagnosticStatus:
        return self.latest['/diagnostics'].status[0]

    def close(self) -> None:
        self.executor.shutdown()
        self.bridge.destroy_node()
        self.probe.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def graph():
    g = Graph()
    yield g
    g.close()


def test_topics_types_and_qos_match_the_robot_interface(graph):
    p = graph.probe
    graph.spin_until(lambda: all(any(i.node_name == 'sim_bridge' for i in p.get_publishers_info_by_topic(t))
                                 for t in PUBLISHED), 'every publisher')
    # Discovery carries reliability and durability; history depth stays local to each endpoint.
    for topic, (msg_type, reliability, durability) in PUBLISHED.items():
        info = [i for i in p.get_publishers_info_by_topic(topic) if i.node_name == 'sim_bridge']
        assert len(info) == 1, topic
        assert info[0].topic_type == msg_type, topic
        assert info[0].qos_profile.reliability == reliability, topic
        assert info[0].qos_profile.durability == durability, topic
    for topic, msg_type in SUBSCRIBED.items():
        info = [i for i in p.get_subscriptions_info_by_topic(topic) if i.node_name == 'sim_bridge']
        assert [i.topic_type for i in info] == [msg_type], topic
    services = dict(p.get_service_names_and_types_by_node('sim_bridge', '/'))
    for name, srv_type in SERVICES.items():
        assert services.get(name) == [srv_type], name


def test_state_topics_carry_fr3_names_and_rates(graph):
    got = []
    graph.probe.create_subscription(JointState, '/joint_states', got.append, QoSProfile(depth=100))
    graph.spin_sim(1.05)
    names = got[-1].name
    assert names == [f'fr3_joint{i}' for i in range(1, 8)] + ['fr3_finger_joint1', 'fr3_finger_joint2']
    assert len(got[-1].effort) == 9  # never empty: rosbags rejects Fast DDS bytes of an empty one
    stamps = np.array([messages.from_time(m.header.stamp) for m in got])
    assert np.median(np.diff(stamps)) == pytest.approx(1 / 30, abs=0.003)
    img = graph.latest['/camera/color/image_raw']
    assert (img.width, img.height, img.encoding) == (64, 64, 'rgb8')
    assert graph.latest['/franka_robot_state_broadcaster/current_pose'].header.frame_id == 'base'


def test_wrist_camera_streams_at_its_rate_with_the_intrinsics_of_its_frames(graph):
    best = QoSProfile(depth=100, reliability=B)
    images, infos, static = [], [], []
    graph.probe.create_subscription(Image, '/wrist_camera/color/image_raw', images.append, best)
    graph.probe.create_subscription(CameraInfo, '/wrist_camera/color/camera_info', infos.append, best)
    graph.probe.create_subscription(Image, '/camera/color/image_raw', static.append, best)
    graph.spin_until(lambda: images and infos, 'the first wrist frame')
    graph.spin_sim(1.05)
    img, info = images[-1], infos[-1]
    assert (img.width, img.height, img.encoding) == (*WRIST_SIZE, 'rgb8')
    assert img.header.frame_id == info.header.frame_id == 'wrist_camera_color_optical_frame'
    stamps = np.array([messages.from_time(m.header.stamp) for m in images])
    assert np.median(np.diff(stamps)) == pytest.approx(1 / 30, abs=0.003)
    info_stamps = {messages.from_time(m.header.stamp) for m in infos}
    assert set(stamps[-10:]) <= info_stamps  # each frame has its CameraInfo, stamped alike
    # stamped the same way as the static camera: both at 30 Hz on the same sim ticks
    assert set(stamps[-10:]) <= {messages.from_time(m.header.stamp) for m in static}
    width, height = WRIST_SIZE
    f = (height / 2) / math.tan(math.radians(WRIST_FOV) / 2)  # square pixels, vertical FOV
    assert (info.width, info.height) == WRIST_SIZE
    assert np.allclose(info.k, [f, 0, width / 2, 0, f, height / 2, 0, 0, 1])
    assert np.allclose(np.reshape(info.p, (3, 4))[:, :3], np.reshape(info.k, (3, 3)))
    frame = messages.image_to_rgb(img)
    assert frame.std() > 10  # a view, not a blank


def test_a_disabled_wrist_camera_is_neither_rendered_nor_published():
    g = Graph(wrist_camera=False)
    try:
        got = []
        g.probe.create_subscription(Image, '/wrist_camera/color/image_raw', got.append,
                                    QoSProfile(depth=10, reliability=B))
        g.spin_until(lambda: g.probe.get_publishers_info_by_topic('/camera/color/camera_info')
                     and '/camera/color/image_raw' in g.latest, 'the static camera')
        g.spin_sim(0.5)
        for topic in ('/wrist_camera/color/image_raw', '/wrist_camera/color/camera_info'):
            assert g.probe.get_publishers_info_by_topic(topic) == [], topic
        assert got == [] and g.bridge.bridge.world.wrist_camera is None  # nothing to render
    finally:
        g.close()


def test_the_parameter_file_lists_every_parameter_with_its_default_and_description():
    path = Path(__file__).resolve().parents[1] / 'config' / 'sim_bridge.yaml'
    text = path.read_text()
    listed = yaml.safe_load(text)['sim_bridge']['ros__parameters']
    assert list(listed) == list(PARAMETERS)
    for name, (default, descriptor) in PARAMETERS.items():
        assert listed[name] == default and type(listed[name]) is type(default), name
        line = next(line for line in text.splitlines() if line.strip().startswith(f'{name}:'))
        assert line.split('  # ', 1)[1] == descriptor.description, name


def test_pose_target_moves_the_end_effector_there(graph):
    pos, quat = graph.tcp()
    target = pos + np.array([0.05, 0.04, -0.06])
    graph.pose.publish(convert.pose_stamped(target, quat, graph.sim_time(), 'base'))
    graph.spin_until(lambda: np.linalg.norm(graph.tcp()[0] - target) < 0.003, 'the TCP at the target')
    graph.spin_sim(0.3)
    assert np.linalg.norm(graph.tcp()[0] - target) < 0.003  # and it stays there


def test_a_late_sim_steps_what_is_due_but_slows_down_rather_than_leap():
    dt, batch = 0.001, 17
    assert steps_due(-0.01, dt, batch) == (0, 0.0)  # early: nothing to do
    assert steps_due(0.0165, dt, batch) == (16, 0.0)
    n, forget = steps_due(0.5, dt, batch)  # a stall of 0.5 s is not caught up in one leap
    assert n == MAX_CATCH_UP * batch and forget == pytest.approx(0.5 - n * dt)


def test_stale_twist_stream_halts_the_arm(graph):
    start = graph.tcp()[0]
    for _ in range(10):
        graph.twist.publish(convert.twist_stamped([0.0, -0.1, 0.0], [0.0, 0.0, 0.0], graph.sim_time(), 'base'))
        graph.spin_sim(1 / 15)
    assert graph.tcp()[0][1] < start[1] - 0.03  # it moved
    graph.spin_sim(0.4)  # the stream stopped: 0.1 s timeout, then rest
    halted = graph.tcp()[0]
    graph.spin_sim(1.0)
    assert np.linalg.norm(graph.tcp()[0] - halted) < 1e-3
    assert graph.diagnostic().values[0].value == 'idle'


def test_reflex_blocks_commands_until_recovery(graph):
    pos, quat = graph.tcp()
    graph.pose.publish(convert.pose_stamped(pos + [0.0, 0.0, -0.45], quat, 0.0, 'base'))  # a jump
    graph.spin_until(lambda: graph.diagnostic().level == DiagnosticStatus.ERROR, 'the reflex')
    assert 'reflex' in graph.diagnostic().message
    graph.pose.publish(convert.pose_stamped(pos + [0.05, 0.0, 0.0], quat, 0.0, 'base'))
    graph.spin_sim(1.0)
    assert np.linalg.norm(graph.tcp()[0] - pos) < 0.002  # ignored while in reflex
    client = graph.probe.create_client(Trigger, '/franka/error_recovery')
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    graph.spin_until(future.done, 'the recovery service')
    assert future.result().success
    graph.spin_until(lambda: graph.diagnostic().level == DiagnosticStatus.OK, 'the OK state')
    graph.pose.publish(convert.pose_stamped(pos + [0.05, 0.0, 0.0], quat, 0.0, 'base'))
    graph.spin_until(lambda: np.linalg.norm(graph.tcp()[0] - (pos + [0.05, 0, 0])) < 0.003, 'the move')


def test_malformed_commands_are_logged_and_the_node_keeps_running(graph):
    pos, quat = graph.tcp()
    errors_before = sum(1 for m in graph.log if m.name == 'sim_bridge' and m.level >= Log.ERROR)
    graph.pose.publish(convert.pose_stamped([math.nan, 0.0, 0.3], quat, 0.0, 'base'))
    graph.twist.publish(convert.twist_stamped([50.0, 0.0, 0.0], [0.0, 0.0, 0.0], graph.sim_time(), 'base'))
    graph.gripper.publish(Float64(data=-3.0))
    graph.reset.publish(String(data='{"seed": "seven"'))
    graph.spin_until(lambda: sum(1 for m in graph.log if m.name == 'sim_bridge'
                                 and m.level >= Log.ERROR) >= errors_before + 4, 'four error logs')
    graph.pose.publish(convert.pose_stamped(pos, quat, 0.0, 'world'))  # wrong frame
    graph.spin_sim(0.5)
    assert np.linalg.norm(graph.tcp()[0] - pos) < 1e-3
    assert graph.diagnostic().level == DiagnosticStatus.OK
    target = pos + np.array([0.0, 0.0, -0.04])
    graph.pose.publish(convert.pose_stamped(target, quat, 0.0, 'base'))  # still serving
    graph.spin_until(lambda: np.linalg.norm(graph.tcp()[0] - target) < 0.003, 'a good command')


def test_reset_by_seed_and_by_state(graph):
    graph.reset.publish(String(data=json.dumps({'seed': 11, 'id': 'a'})))
    graph.spin_until(lambda: json.loads(graph.latest['/sim/scene_state'].data)['request_id'] == 'a', 'reset a')
    first = json.loads(graph.latest['/sim/scene_state'].data)
    state = dict(first, drawer=0.2, led=1 - first['led'])
    graph.reset.publish(String(data=json.dumps({'state': state, 'id': 'b'})))
    graph.spin_until(lambda: json.loads(graph.latest['/sim/scene_state'].data)['request_id'] == 'b', 'reset b')
    second = json.loads(graph.latest['/sim/scene_state'].data)
    assert second['episode'] == first['episode'] + 1
    assert second['drawer'] == pytest.approx(0.2, abs=1e-3) and second['led'] == state['led']
    graph.reset.publish(String(data=json.dumps({'seed': 11, 'id': 'c'})))
    graph.spin_until(lambda: json.loads(graph.latest['/sim/scene_state'].data)['request_id'] == 'c', 'reset c')
    third = json.loads(graph.latest['/sim/scene_state'].data)
    assert third['blocks']['red']['pos'] == pytest.approx(first['blocks']['red']['pos'], abs=1e-6)


def test_task_success_is_published_for_the_named_task(graph):
    got = []
    graph.probe.create_subscription(String, '/sim/task_success', lambda m: got.append(json.loads(m.data)),
                                    QoSProfile(depth=10, durability=T))
    task = graph.probe.create_publisher(String, '/sim/task', 10)
    graph.spin_until(lambda: task.get_subscription_count() > 0, 'the task subscriber')
    task.publish(String(data='turn_on_led'))
    graph.spin_until(lambda: got, 'a success report')
    assert got[-1]['task'] == 'turn_on_led' and got[-1]['success'] is False
