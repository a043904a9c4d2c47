"""Episodes from real rosbag2 files written here (rclpy serialization, rosbags storage)."""

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64, String

from taksie_common import contract as c
from taksie_common import convert
from taksie_common.bags import BagWriter
from taksie_learning import episodes
from taksie_learning.episodes import EpisodeError, EpisodeTopics

N = 40  # camera frames at 30 Hz


def frame(i: int) -> np.ndarray:
    f = np.zeros((8, 8, 3), np.uint8)
    f[:, :, 0] = i
    f[:, :, 2] = 255 - i
    return f


def write_bag(path, *, topics=EpisodeTopics(), encoding='rgb8', instruction=True, skip=(),
              storage='sqlite3'):
    with BagWriter(path, storage=storage) as bag:
        streams = {'image': 'sensor_msgs/msg/Image', 'pose': 'geometry_msgs/msg/PoseStamped',
                   'gripper': 'sensor_msgs/msg/JointState', 'joints': 'sensor_msgs/msg/JointState',
                   'gripper_command': 'std_msgs/msg/Float64', 'instruction': 'std_msgs/msg/String'}
        for key, msgtype in streams.items():
            if key not in skip and (key != 'instruction' or instruction):
                bag.add_topic(getattr(topics, key), msgtype)
        if instruction:
            bag.write(topics.instruction, 0, serialize_message(String(data='open the drawer')))
        for i in range(N):
            t = 1.0 + i / 30
            ns = int(t * 1e9) + 2_000_000  # received 2 ms after the stamp
            img = convert.rgb_to_image(frame(i), t, 'cam')
            if encoding == 'bgr8':
                img.encoding = 'bgr8'
                img.data = frame(i)[:, :, ::-1].tobytes()
            if 'image' not in skip:
                bag.write(topics.image, ns, serialize_message(img))
            for k in range(2 * ('pose' not in skip)):  # poses at 60 Hz, 0.01 m per frame along x
                tp = t + k / 60
                bag.write(topics.pose, int(tp * 1e9), serialize_message(
                    convert.pose_stamped([0.3 + 0.3 * (tp - 1.0), 0, 0.4], [1, 0, 0, 0], tp, 'base')))
            width = 0.08 if i < 20 else 0.02
            bag.write(topics.gripper, ns, serialize_message(convert.joint_state(
                ['f1', 'f2'], [width / 2] * 2, [0, 0], [0, 0], t)))
            if 'joints' not in skip:
                bag.write(topics.joints, ns, serialize_message(convert.joint_state(
                    [f'fr3_joint{j}' for j in range(1, 8)], [0.1 * i] * 7, [0] * 7, [0] * 7, t)))
            if i in (0, 18):
                bag.write(topics.gripper_command, ns, serialize_message(Float64(data=0.08 if i == 0 else 0.0)))
    return path


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_bag_becomes_a_15_hz_episode_aligned_to_the_camera(tmp_path, storage):
    ep = episodes.decode(write_bag(tmp_path / 'demo', storage=storage))
    assert len(ep) == N // 2
    assert np.allclose(np.diff(ep.stamps), 1 / 15, atol=1e-6)
    assert [int(f[0, 0, 0]) for f in ep.frames] == list(range(0, N, 2))
    assert ep.instruction == 'open the drawer'
    assert np.allclose(ep.ee_pose[:, 0], 0.3 + 0.3 * (ep.stamps - 1.0), atol=1e-6)
    assert ep.actions.shape == (N // 2 - 1, 7)
    assert np.allclose(ep.actions[:, 0], 0.3 / 15, atol=1e-6) and np.allclose(ep.actions[:, 3:6], 0)
    gripper = ep.actions[:, 6]
    assert set(gripper[:9]) == {1.0} and set(gripper[9:]) == {-1.0}  # close commanded at frame 18
    assert ep.joints.shape == (N // 2, 7) and np.allclose(ep.joints[3], 0.6)
    assert ep.gripper[0] == pytest.approx(0.08) and ep.gripper[-1] == pytest.approx(0.02)


def test_foreign_topic_names_and_bgr8_read_after_remapping(tmp_path):
    topics = EpisodeTopics.parse(['image=/rs/color/image_raw', 'pose=/ee', 'gripper=/hand/js',
                                  'joints=/arm/js', 'instruction=/lang'])
    bag = write_bag(tmp_path / 'foreign', topics=topics, encoding='bgr8')
    with pytest.raises(EpisodeError, match='lacks image'):
        episodes.decode(bag)
    ep = episodes.decode(bag, topics)
    assert np.array_equal(ep.frames[1], frame(2))


@pytest.mark.parametrize('skip, match', [(('pose',), r'pose \(/franka_robot_state_broadcaster'),
                                         (('image', 'joints'), 'image .* joints')])
def test_a_missing_topic_is_named(tmp_path, skip, match):
    with pytest.raises(EpisodeError, match=match):
        episodes.decode(write_bag(tmp_path / 'b', skip=skip))


def test_no_instruction_is_an_error(tmp_path):
    with pytest.raises(EpisodeError, match='no instruction'):
        episodes.decode(write_bag(tmp_path / 'b', instruction=False))


def test_bad_remap_is_refused():
    with pytest.raises(ValueError, match='KEY=/topic'):
        EpisodeTopics.parse(['camera=/x'])


def test_each_bag_is_decoded_once_into_the_cache(tmp_path, monkeypatch):
    bag = write_bag(tmp_path / 'demo')
    first = episodes.load(bag, cache=tmp_path / 'cache')
    assert len(list((tmp_path / 'cache').glob('*.npz'))) == 1

    def fail(*a, **k):
        raise AssertionError('decoded twice')
    monkeypatch.setattr(episodes, 'decode', fail)
    second = episodes.load(bag, cache=tmp_path / 'cache')
    assert np.array_equal(first.frames, second.frames) and first.instruction == second.instruction
    assert np.array_equal(first.actions, second.actions)


def test_load_all_skips_and_reports_unreadable_bags(tmp_path):
    write_bag(tmp_path / 'bags' / 'good')
    write_bag(tmp_path / 'bags' / 'bad', instruction=False)
    messages = []
    eps = episodes.load_all(tmp_path / 'bags', cache=None, log=messages.append)
    assert [e.name for e in eps] == ['good']
    assert len(messages) == 1 and 'bad' in messages[0]
