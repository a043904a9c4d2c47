"""The progress evaluator: its rules on a real encoder, and the node on a real graph."""

import json
import time

import numpy as np
import pytest
import rclpy
import torch
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import Float32, String

from taksie_evaluator.core import EvaluatorConfig, ProgressEvaluator
from taksie_evaluator.node import EvaluatorNode
from taksie_learning.representation import EncoderConfig, build_encoder
from taksie_ros import convert

RNG = np.random.default_rng(0)
GOAL = RNG.integers(0, 256, (48, 48, 3), dtype=np.uint8)
OTHER = RNG.integers(0, 256, (48, 48, 3), dtype=np.uint8)


@pytest.fixture(scope='module')
def encoder():
    return build_encoder(EncoderConfig(kind='pixels'))


def test_a_frame_like_the_subgoal_is_reached(encoder):
    ev = ProgressEvaluator(encoder)
    assert ev.observe(GOAL, 0.0) is None  # no subgoal yet
    ev.set_subgoal(GOAL)
    v = ev.observe(GOAL.copy(), 0.0)
    assert v.similarity == pytest.approx(1.0, abs=1e-5) and v.request == 'reached'
    assert ev.observe(GOAL.copy(), 0.1).request is None  # asked once


def test_a_dissimilar_frame_times_out_after_lambda_steps_and_asks_again(encoder):
    ev = ProgressEvaluator(encoder, EvaluatorConfig(lam=20, control_rate=15.0))
    ev.set_subgoal(GOAL)
    verdicts = [(k, ev.observe(OTHER, k / 30)) for k in range(0, 90)]  # 30 Hz camera
    asked = [(k, v.request) for k, v in verdicts if v and v.request]
    assert asked == [(40, 'timeout'), (80, 'timeout')]  # 20 steps at 15 Hz = 40 frames
    judged = [k for k, v in verdicts if v]
    assert judged == list(range(0, 90, 2))  # one frame per control step is embedded
    assert ev.observe(OTHER, 3.0).similarity < 0.96


def test_a_new_subgoal_restarts_the_count(encoder):
    ev = ProgressEvaluator(encoder, EvaluatorConfig(lam=3))
    ev.set_subgoal(GOAL)
    ev.observe(OTHER, 0.0)
    ev.set_subgoal(OTHER)
    v = ev.observe(OTHER, 10.0)
    assert v.request == 'reached' and v.held_steps == 0


@pytest.mark.parametrize('bad', [dict(delta=1.5), dict(lam=0), dict(control_rate=0.0)])
def test_bad_configuration_is_refused(bad):
    with pytest.raises(ValueError, match=next(iter(bad)).replace('lam', 'lambda')):
        EvaluatorConfig(**bad)


def test_node_requests_on_reached_and_timeout_and_survives_malformed_frames():
    ctx = Context()
    rclpy.init(context=ctx)
    node = EvaluatorNode(context=ctx, parameter_overrides=[
        Parameter('encoder', value=''), Parameter('kind', value='pixels'), Parameter('lambda', value=5)])
    probe = Node('probe', context=ctx)
    requests, progress = [], []
    probe.create_subscription(String, '/taksie/subgoal_request', lambda m: requests.append(json.loads(m.data)), 10)
    probe.create_subscription(Float32, '/taksie/progress', lambda m: progress.append(m.data), 10)
    camera = probe.create_publisher(Image, '/camera/color/image_raw',
                                    QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    subgoal = probe.create_publisher(Image, '/taksie/subgoal',
                                     QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    executor.add_node(probe)

    def spin_until(cond, timeout=10.0):
        end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < end
            executor.spin_once(timeout_sec=0.01)

    def send(frame, t):
        n = len(progress)
        camera.publish(convert.rgb_to_image(frame, t, 'cam'))
        spin_until(lambda: len(progress) > n)

    try:
        spin_until(lambda: camera.get_subscription_count() > 0 and subgoal.get_subscription_count() > 0)
        subgoal.publish(convert.rgb_to_image(GOAL, 0.0, 'cam'))
        spin_until(lambda: node.core.has_subgoal)
        send(GOAL, 1.0)
        spin_until(lambda: requests)
        assert requests[-1]['reason'] == 'reached' and requests[-1]['similarity'] > 0.99
        subgoal.publish(convert.rgb_to_image(GOAL, 2.0, 'cam'))  # a new subgoal, never reached
        spin_until(lambda: node.core._requested_at is None)
        bad = convert.rgb_to_image(OTHER, 2.0, 'cam')
        bad.encoding = 'yuv422'
        camera.publish(bad)
        bad2 = convert.rgb_to_image(OTHER, 2.0, 'cam')
        bad2.data = bad2.data[:-7]
        camera.publish(bad2)
        for k in range(12):  # 12 frames at 15 Hz: lambda = 5 steps passes at frame 5 and 10
            send(OTHER, 3.0 + k / 15)
        spin_until(lambda: len(requests) >= 3)
        assert [r['reason'] for r in requests] == ['reached', 'timeout', 'timeout']
        assert requests[1]['held_steps'] == pytest.approx(5.0, abs=0.01)
    finally:
        executor.shutdown()
        probe.destroy_node()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_node_without_a_checkpoint_names_the_parameter(tmp_path):
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(Exception, match='config.json'):
            EvaluatorNode(context=ctx, parameter_overrides=[Parameter('encoder', value=str(tmp_path / 'x'))])
    finally:
        rclpy.shutdown(context=ctx)


@pytest.mark.parametrize('threads', [1, 2])
def test_node_pins_torch_to_its_threads_parameter(threads):
    # torch's default of every core per process let the evaluator's second embedding thread take
    # the policy's core in the graph (README, the evaluator)
    before = torch.get_num_threads()
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        torch.set_num_threads(3)
        node = EvaluatorNode(context=ctx, parameter_overrides=[
            Parameter('encoder', value=''), Parameter('threads', value=threads)])
        assert torch.get_num_threads() == threads
        node.destroy_node()
    finally:
        torch.set_num_threads(before)
        rclpy.shutdown(context=ctx)
