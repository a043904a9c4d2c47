"""Shared test setup: one torch thread (the CI machine's cores are shared), small synthetic demos."""
import io

import numpy as np
import pytest
import torch
from PIL import Image as PILImage
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CompressedImage
from std_msgs.msg import Float64, String

from taksie_common.bags import BagWriter
from taksie_learning.episodes import EpisodeTopics
from taksie_ros import convert

from taksie_common.testing import own_domain

own_domain('taksie_learning')

torch.set_num_threads(1)


def _moving_square(T: int, seed: int, size: int = 64) -> np.ndarray:
    """uint8 (T, size, size, 3): a red square sliding left to right over a random flat background,
    its position the task progress."""
    rng = np.random.default_rng(seed)
    frames = np.empty((T, size, size, 3), np.uint8)
    frames[:] = rng.integers(0, 200, 3, dtype=np.uint8)
    side = size // 4
    for t in range(T):
        x = round((size - side) * t / max(T - 1, 1))
        frames[t, size // 2 - side // 2:size // 2 + side // 2, x:x + side] = (255, 0, 0)
    return frames


@pytest.fixture
def moving_square():
    """The demo factory ``moving_square(T, seed, size=64)``."""
    return _moving_square


@pytest.fixture
def square_episodes() -> list[np.ndarray]:
    """Six demos of 24..39 frames."""
    return [_moving_square(24 + 3 * i, seed=i) for i in range(6)]


def write_demo_bag(path, frames: np.ndarray, *, topics=EpisodeTopics(), encoding='rgb8',
                   instruction='open the drawer', skip=(), storage='sqlite3', commands=None,
                   wrist=None, pose_lag=0.0):
    """A demonstration bag as the recorder writes it: frames at 30 Hz (stamped from t = 1 s,
    received 2 ms later), poses at 60 Hz moving 0.01 m a frame along x, gripper closing at frame
    20 (commanded at frame 18), joint states, the instruction. ``commands='twist'``: the teleop's
    Servo twists at 30 Hz, 0.45 m/s along x (the arm lags them), none sent for frames 10..19;
    ``'pose'``: pose targets 2 cm ahead of the arm, from frame 4 on. ``wrist`` (N, h, w, 3): the
    wrist camera's frames, each stamped 10 ms after the camera frame of its index. ``pose_lag`` (s):
    each pose reaches the recorder this late, and those due after the last frame never do (a
    recorder that fell behind the stream)."""
    streams = {'image': 'sensor_msgs/msg/CompressedImage' if encoding == 'png'
               else 'sensor_msgs/msg/Image', 'pose': 'geometry_msgs/msg/PoseStamped',
               'gripper': 'sensor_msgs/msg/JointState', 'joints': 'sensor_msgs/msg/JointState',
               'gripper_command': 'std_msgs/msg/Float64', 'instruction': 'std_msgs/msg/String'}
    with BagWriter(path, storage=storage) as bag:
        for key, msgtype in streams.items():
            if key not in skip and (key != 'instruction' or instruction):
                bag.add_topic(getattr(topics, key), msgtype)
        if wrist is not None:
            bag.add_topic(topics.wrist, 'sensor_msgs/msg/Image')
        if commands == 'twist':
            bag.add_topic(topics.twist_command, 'geometry_msgs/msg/TwistStamped')
        elif commands == 'pose':
            bag.add_topic(topics.pose_command, 'geometry_msgs/msg/PoseStamped')
        if instruction:
            bag.write(topics.instruction, 0, serialize_message(String(data=instruction)))
        for i, f in enumerate(frames):
            t = 1.0 + i / 30
            ns = int(t * 1e9) + 2_000_000
            img = convert.rgb_to_image(f, t, 'cam')
            if encoding == 'png':  # a compressed stream, as image_transport publishes it
                buf = io.BytesIO()
                PILImage.fromarray(f).save(buf, format='PNG')
                img = CompressedImage(header=img.header, format='rgb8; png compressed', data=buf.getvalue())
            if encoding == 'bgr8':
                img.encoding = 'bgr8'
                img.data = f[:, :, ::-1].tobytes()
            if 'image' not in skip:
                bag.write(topics.image, ns, serialize_message(img))
            if wrist is not None:
                bag.write(topics.wrist, ns + 10_000_000,
                          serialize_message(convert.rgb_to_image(wrist[i], t + 0.01, 'wrist')))
            for k in range(2 * ('pose' not in skip)):
                tp = t + k / 60
                if tp + pose_lag > 1.0 + (len(frames) - 1) / 30:
                    continue
                bag.write(topics.pose, int((tp + pose_lag) * 1e9), serialize_message(
                    convert.pose_stamped([0.3 + 0.3 * (tp - 1.0), 0, 0.4], [1, 0, 0, 0], tp, 'base')))
            width = 0.08 if i < 20 else 0.02
            bag.write(topics.gripper, ns, serialize_message(convert.joint_state(
                ['f1', 'f2'], [width / 2] * 2, [0, 0], [0, 0], t)))
            if 'joints' not in skip:
                bag.write(topics.joints, ns, serialize_message(convert.joint_state(
                    [f'fr3_joint{j}' for j in range(1, 8)], [0.1 * i] * 7, [0] * 7, [0] * 7, t)))
            if commands == 'twist' and not 10 <= i < 20:
                bag.write(topics.twist_command, ns, serialize_message(
                    convert.twist_stamped([0.45, 0, 0], [0, 0, 0], t, 'base')))
            if commands == 'pose' and i >= 4:
                bag.write(topics.pose_command, ns, serialize_message(
                    convert.pose_stamped([0.32 + 0.3 * (t - 1.0), 0, 0.4], [1, 0, 0, 0], t, 'base')))
            if i in (0, 18):
                bag.write(topics.gripper_command, ns,
                          serialize_message(Float64(data=0.08 if i == 0 else 0.0)))
    return path
