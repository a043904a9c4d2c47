"""The generator's run-time planner (ROS-free) and its node over real rclpy / Fast DDS."""
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import String

from taksie_common import messages
from taksie_generator import core
from taksie_generator.core import SamplingConfig, SubgoalPlanner, medoid
from taksie_generator.model import GeneratorConfig, SubgoalGenerator, save_generator
from taksie_generator.node import GeneratorNode
from taksie_generator.sampling import Interrupted
from taksie_learning.representation import EncoderConfig, build_encoder, save_encoder
from taksie_learning.text import MiniLMText
from taksie_ros import convert

from conftest import TINY

ROOT = Path(__file__).resolve().parents[3]
FRAME = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)


@pytest.fixture(scope='module')
def text():
    return MiniLMText()


@pytest.fixture(scope='module')
def parts(text):
    encoder = build_encoder(EncoderConfig(kind='tcn', dim=6, width=8, input_size=32), random_init=True)
    model = SubgoalGenerator(GeneratorConfig(**{**TINY, 'text_dim': text.dim}))
    return model, encoder


@pytest.fixture(scope='module')
def checkpoints(parts, tmp_path_factory):
    model, encoder = parts
    root = tmp_path_factory.mktemp('ckpt')
    save_generator(root / 'generator', model)
    save_encoder(root / 'encoder', encoder)
    return root


def test_planner_grows_the_history_and_is_seeded(parts, text):
    model, encoder = parts
    planner = SubgoalPlanner(model, encoder, text, SamplingConfig(steps=2))
    planner.begin('push the red block to the left')
    a = planner.next(FRAME)
    b = planner.next(FRAME)
    assert a.image.shape == (16, 16, 3) and a.image.dtype == np.uint8
    assert (a.index, a.history_len, b.index, b.history_len) == (0, 1, 1, 2)
    assert a.negative_prompt == 'push the red block to the right'
    planner.begin('push the red block to the left')  # a new episode replays the same images
    assert np.array_equal(planner.next(FRAME).image, a.image)
    assert np.array_equal(planner.next(FRAME).image, b.image)


def test_each_episode_draws_its_noise_from_its_first_frame(parts, text, monkeypatch):
    model, encoder = parts
    other = np.random.default_rng(5).integers(0, 256, FRAME.shape, dtype=np.uint8)
    seeds = []
    real = core.sample
    monkeypatch.setattr(core, 'sample', lambda *a, **kw: seeds.append(kw['seed']) or real(*a, **kw))
    planner = SubgoalPlanner(model, encoder, text, SamplingConfig(steps=1, seed=3))
    for first, second in ((FRAME, other), (other, FRAME), (FRAME, FRAME)):
        planner.begin('open the drawer')
        planner.next(first), planner.next(second)
    start_a, start_b, again = seeds[0:2], seeds[2:4], seeds[4:6]
    assert start_a == again  # the same first frame replays the same noise, later frames do not matter
    assert len(set(start_a + start_b)) == 4  # another start, another index: another seed
    assert start_a == [core.subgoal_seed(3, core.episode_key(FRAME), i) for i in (0, 1)]
    assert core.subgoal_seed(4, core.episode_key(FRAME), 0) != start_a[0]


def test_the_planner_samples_with_eta_from_its_seed(parts, text):
    model, encoder = parts
    made = []
    for eta in (0.0, 1.0, 1.0):
        planner = SubgoalPlanner(model, encoder, text, SamplingConfig(steps=2, eta=eta))
        planner.begin('open the drawer')
        made.append(planner.next(FRAME).image)
    assert not np.array_equal(made[0], made[1]) and np.array_equal(made[1], made[2])
    for bad in (-0.5, 2.0, float('nan')):
        with pytest.raises(ValueError, match='eta'):
            SamplingConfig(eta=bad)


def test_the_medoid_is_the_image_most_like_the_others(parts):
    _, encoder = parts
    rng = np.random.default_rng(1)
    scene = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    near = [np.clip(scene.astype(int) + rng.integers(-3, 4, scene.shape), 0, 255).astype(np.uint8)
            for _ in range(3)]
    outlier = rng.integers(0, 256, scene.shape, dtype=np.uint8)
    assert medoid(encoder, np.stack([outlier, *near])) in (1, 2, 3)
    assert medoid(encoder, outlier[None]) == 0


def test_candidates_keep_their_medoid_and_grow_the_history_as_one_sample(parts, text, monkeypatch):
    model, encoder = parts
    seen = []
    monkeypatch.setattr(core, 'medoid', lambda enc, images: seen.append(images) or medoid(enc, images))
    planner = SubgoalPlanner(model, encoder, text, SamplingConfig(steps=2, candidates=4))
    planner.begin('open the drawer')
    a = planner.next(FRAME)
    (images,) = seen
    assert images.shape == (4, 16, 16, 3) and len({im.tobytes() for im in images}) == 4
    assert np.array_equal(a.image, images[medoid(encoder, images)])
    assert (a.index, a.history_len, planner.count) == (0, 1, 1)
    planner.begin('open the drawer')  # seeded: the same candidates, the same choice
    assert np.array_equal(planner.next(FRAME).image, a.image)
    with pytest.raises(ValueError, match='candidates'):
        SamplingConfig(candidates=0)


def test_a_frame_like_the_last_history_point_replaces_it_when_merging(parts, text):
    model, encoder = parts
    other = np.random.default_rng(5).integers(0, 256, FRAME.shape, dtype=np.uint8)
    planner = SubgoalPlanner(model, encoder, text, SamplingConfig(steps=2, history_merge=0.9999))
    planner.begin('open the drawer')
    made = [planner.next(frame) for frame in (FRAME, FRAME, other, other)]
    assert [g.history_len for g in made] == [1, 1, 2, 2]  # a robot standing still adds no progress
    assert [g.index for g in made] == [0, 1, 2, 3] and planner.count == 4
    assert not np.array_equal(made[0].image, made[1].image)  # subgoal i still samples with its own seed
    plain = SubgoalPlanner(model, encoder, text, SamplingConfig(steps=2))
    plain.begin('open the drawer')
    assert [plain.next(frame).history_len for frame in (FRAME, FRAME, other, other)] == [1, 2, 3, 4]
    for bad in (1.5, -1.0, float('nan')):
        with pytest.raises(ValueError, match='history_merge'):
            SamplingConfig(history_merge=bad)


def test_an_interrupted_subgoal_leaves_the_history_alone(parts, text):
    model, encoder = parts
    planner = SubgoalPlanner(model, encoder, text, SamplingConfig(steps=3))
    planner.begin('open the drawer')
    calls = []
    with pytest.raises(Interrupted):
        planner.next(FRAME, interrupt=lambda: calls.append(1) or len(calls) > 1)
    assert len(calls) == 2 and planner.count == 0
    assert planner.next(FRAME).index == 0


def test_planner_rejects_bad_input_by_name(parts, text):
    model, encoder = parts
    planner = SubgoalPlanner(model, encoder, text, SamplingConfig(steps=1))
    with pytest.raises(ValueError, match='begin'):
        planner.next(FRAME)
    with pytest.raises(ValueError, match='instruction: empty'):
        planner.begin('   ')
    planner.begin('open the drawer')
    with pytest.raises(ValueError, match='uint8'):
        planner.next(FRAME.astype(np.float32))
    with pytest.raises(ValueError, match=r'\(H, W, 3\)'):
        planner.next(FRAME[..., :2])
    assert planner.count == 0  # nothing was added by the rejected frames
    wrong = build_encoder(EncoderConfig(kind='tcn', dim=5, width=8, input_size=32), random_init=True)
    with pytest.raises(ValueError, match='6-d'):
        SubgoalPlanner(model, wrong, text)
    with pytest.raises(ValueError, match='steps'):
        SamplingConfig(steps=0)


def test_node_publishes_on_a_command_and_on_each_request_and_rejects_bad_input(checkpoints):
    started_at = os.getpriority(os.PRIO_PROCESS, 0)
    ctx = Context()
    rclpy.init(context=ctx)
    node = GeneratorNode(context=ctx, parameter_overrides=[
        Parameter('checkpoint', value=str(checkpoints / 'generator')),
        Parameter('encoder', value=str(checkpoints / 'encoder')), Parameter('steps', value=2),
        Parameter('sampler_nice', value=7)])
    probe = Node('probe', context=ctx)
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    subgoals, infos = [], []
    probe.create_subscription(Image, '/taksie/subgoal', subgoals.append, latched)
    probe.create_subscription(String, '/taksie/subgoal_info', lambda m: infos.append(json.loads(m.data)), latched)
    camera = probe.create_publisher(Image, '/camera/color/image_raw',
                                    QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    command = probe.create_publisher(String, '/taksie/command', latched)
    request = probe.create_publisher(String, '/taksie/subgoal_request', 10)
    executor = MultiThreadedExecutor(num_threads=2, context=ctx)
    executor.add_node(node)
    executor.add_node(probe)

    def spin_until(cond, timeout=20.0):
        end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < end, 'timed out'
            executor.spin_once(timeout_sec=0.02)

    try:
        spin_until(lambda: camera.get_subscription_count() > 0 and request.get_subscription_count() > 0)
        command.publish(String(data='  '))  # rejected: no episode starts
        bad = convert.rgb_to_image(FRAME, 1.0, 'cam')
        bad.encoding = 'yuv422'
        camera.publish(bad)
        short = convert.rgb_to_image(FRAME, 1.0, 'cam')
        short.data = short.data[:-5]
        camera.publish(short)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        assert node._instruction is None and node._frame is None and not subgoals

        command.publish(String(data='open the drawer'))  # waits for a good frame
        spin_until(lambda: node._instruction == 'open the drawer')
        camera.publish(convert.rgb_to_image(FRAME, 2.0, 'cam'))
        spin_until(lambda: len(infos) == 1 and len(subgoals) == 1)
        assert infos[0]['index'] == 0 and infos[0]['reason'] == 'instruction'
        assert infos[0]['instruction'] == 'open the drawer' and infos[0]['negative_prompt'] == 'close the drawer'
        assert (subgoals[0].width, subgoals[0].height, subgoals[0].encoding) == (16, 16, 'rgb8')
        assert messages.from_time(subgoals[0].header.stamp) == pytest.approx(2.0)
        # only the sampling thread yields the cores: this thread, which ran the constructor, keeps its priority
        assert os.getpriority(os.PRIO_PROCESS, node._worker.native_id) == max(7, started_at)
        assert os.getpriority(os.PRIO_PROCESS, 0) == started_at

        camera.publish(convert.rgb_to_image(FRAME[::-1].copy(), 3.0, 'cam'))
        spin_until(lambda: node._frame is not None and node._frame[1] == pytest.approx(3.0))
        request.publish(String(data=json.dumps({'reason': 'reached'})))
        spin_until(lambda: len(infos) == 2)
        assert infos[1]['index'] == 1 and infos[1]['reason'] == 'reached' and infos[1]['history_len'] == 2

        command.publish(String(data='push the red block to the left'))  # a new episode starts at 0
        spin_until(lambda: len(infos) == 3)
        assert infos[2]['episode'] == infos[1]['episode'] + 1 and infos[2]['index'] == 0
    finally:
        executor.shutdown()
        probe.destroy_node()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_node_with_a_missing_checkpoint_names_it(tmp_path):
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(Exception, match='config.json'):
            GeneratorNode(context=ctx, parameter_overrides=[Parameter('checkpoint', value=str(tmp_path / 'x'))])
    finally:
        rclpy.shutdown(context=ctx)


def test_node_stops_on_sigint_within_five_seconds_after_a_command(checkpoints):
    """Ctrl-C reaches a node that took a command and frames: it exits 0 within half the 10 s the
    graph runner waits before SIGKILL (a bare rclpy + torch process takes about 1 s of it to exit
    on a loaded 2-core machine)."""
    proc = subprocess.Popen([str(ROOT / 'tools' / 'ros2run'), 'taksie_generator', 'node', '--ros-args',
                             '-p', f'checkpoint:={checkpoints / "generator"}',
                             '-p', f'encoder:={checkpoints / "encoder"}', '-p', 'steps:=50'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ctx = Context()
    rclpy.init(context=ctx)
    probe = Node('probe', context=ctx)
    try:
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        camera = probe.create_publisher(Image, '/camera/color/image_raw',
                                        QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
        probe.create_publisher(String, '/taksie/command', latched).publish(String(data='open the drawer'))
        lines = []
        for line in proc.stdout:  # up, then the command taken: from then on it samples
            lines.append(line)
            if 'open the drawer' in line:
                break
            camera.publish(convert.rgb_to_image(FRAME, time.time(), 'camera'))
        camera.publish(convert.rgb_to_image(FRAME, time.time(), 'camera'))
        time.sleep(0.5)
        start = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        took = time.monotonic() - start
    finally:
        proc.kill()
        probe.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, ''.join(lines)[-2000:]
    assert took < 5.0, f'{took:.2f} s from SIGINT to exit'
