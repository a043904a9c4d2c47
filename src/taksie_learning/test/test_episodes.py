"""Episodes from real rosbag2 files written here (rclpy serialization, rosbags storage)."""

import shutil

import numpy as np
import pytest
from conftest import write_demo_bag
from taksie_learning import episodes
from taksie_learning.episodes import EpisodeError, EpisodeTopics

N = 40  # camera frames at 30 Hz


def frame(i: int) -> np.ndarray:
    f = np.zeros((8, 8, 3), np.uint8)
    f[:, :, 0] = i
    f[:, :, 2] = 255 - i
    return f


def write_bag(path, **kw):
    return write_demo_bag(path, np.stack([frame(i) for i in range(N)]), **kw)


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


def test_actions_are_the_commanded_motion_where_the_bag_has_commands(tmp_path):
    measured = episodes.decode(write_bag(tmp_path / 'none'))
    assert measured.metadata['action_source'] == 'measured'
    twist = episodes.decode(write_bag(tmp_path / 'twist', commands='twist'))
    assert twist.metadata['action_source'] == 'twist'
    dx = twist.actions[:, 0]
    # 0.45 m/s over each 15 Hz step while twists come; the last before the gap (frame 9, t = 1.3 s)
    # is in force for Servo's 0.1 s, then nothing is commanded until frame 20 (step 10), though
    # the arm still moves 0.3 m/s
    assert np.allclose(dx[:6], 0.45 / 15, atol=1e-4) and np.allclose(dx[7:10], 0.0, atol=1e-9)
    assert np.allclose(dx[10:], 0.45 / 15, atol=1e-4) and np.allclose(twist.actions[:, 1:6], 0, atol=1e-9)
    assert np.array_equal(twist.actions[:, 6], measured.actions[:, 6])  # the gripper as before
    pose = episodes.decode(write_bag(tmp_path / 'pose', commands='pose'))
    assert pose.metadata['action_source'] == 'pose_target'
    # before the first target the measured pose stands in: the first target jumps 2 cm ahead
    assert np.allclose(pose.actions[1, 0], 0.02 + 0.3 / 15, atol=1e-4)
    assert np.allclose(pose.actions[3:, 0], 0.3 / 15, atol=1e-4)


def wrist_frame(i: int) -> np.ndarray:
    f = np.zeros((6, 4, 3), np.uint8)
    f[:, :, 1] = 100 + i
    return f


def no_decode(*a, **k):
    raise AssertionError('decoded, not read from the cache')


def test_the_wrist_camera_is_sampled_at_the_camera_frames_and_cached(tmp_path, monkeypatch):
    wrist = np.stack([wrist_frame(i) for i in range(N)])
    bag = write_bag(tmp_path / 'wrist', wrist=wrist)
    ep = episodes.decode(bag)
    assert ep.wrist.shape == (N // 2, 6, 4, 3) and ep.wrist.dtype == np.uint8
    # each wrist frame comes 10 ms after its camera frame: the latest at or before camera frame
    # 2k is wrist frame 2k - 1 (the first one for k = 0, before the wrist stream starts)
    assert [int(f[0, 0, 1]) - 100 for f in ep.wrist] == [0] + list(range(1, N - 2, 2))
    assert np.array_equal(ep.frames, episodes.decode(write_bag(tmp_path / 'plain')).frames)
    episodes.load(bag, cache=tmp_path / 'cache')
    monkeypatch.setattr(episodes, 'decode', no_decode)
    cached = episodes.load(bag, cache=tmp_path / 'cache')
    assert np.array_equal(cached.wrist, ep.wrist)


def test_a_bag_without_the_wrist_camera_loads_without_it(tmp_path, monkeypatch):
    bag = write_bag(tmp_path / 'plain')
    assert episodes.decode(bag).wrist is None
    episodes.load(bag, cache=tmp_path / 'cache')
    monkeypatch.setattr(episodes, 'decode', no_decode)
    cached = episodes.load(bag, cache=tmp_path / 'cache')
    assert cached.wrist is None and len(cached) == N // 2


def test_foreign_topic_names_and_bgr8_read_after_remapping(tmp_path):
    topics = EpisodeTopics.parse(['image=/rs/color/image_raw', 'pose=/ee', 'gripper=/hand/js',
                                  'joints=/arm/js', 'instruction=/lang'])
    bag = write_bag(tmp_path / 'foreign', topics=topics, encoding='bgr8')
    with pytest.raises(EpisodeError, match='lacks image'):
        episodes.decode(bag)
    ep = episodes.decode(bag, topics)
    assert np.array_equal(ep.frames[1], frame(2))


def test_compressed_frames_are_decoded(tmp_path):
    topics = EpisodeTopics.parse(['image=/rs/color/image_raw/compressed'])
    ep = episodes.decode(write_bag(tmp_path / 'png', topics=topics, encoding='png'), topics)
    assert len(ep) == N // 2 and np.array_equal(ep.frames[3], frame(6))


@pytest.mark.parametrize('skip, match', [(('pose',), r'pose \(/franka_robot_state_broadcaster'),
                                         (('image', 'joints'), 'image .* joints')])
def test_a_missing_topic_is_named(tmp_path, skip, match):
    with pytest.raises(EpisodeError, match=match):
        episodes.decode(write_bag(tmp_path / 'b', skip=skip))


def test_a_state_stream_that_ends_before_the_camera_is_refused(tmp_path):
    """A recorder that fell 0.5 s behind the pose stream never wrote the last 0.5 s of poses: the
    episode's last frames would show the arm with a pose from before them."""
    with pytest.raises(EpisodeError, match=r'current_pose has nothing within 0.25 s before camera frame 16 of 20'):
        episodes.decode(write_bag(tmp_path / 'late', pose_lag=0.5))
    assert len(episodes.decode(write_bag(tmp_path / 'in_time', pose_lag=0.1))) == N // 2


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


def test_the_shared_options_leave_out_the_bags_named_in_skip_without_reading_them(tmp_path, monkeypatch):
    import argparse
    write_bag(tmp_path / 'bags' / 'a')
    write_bag(tmp_path / 'bags' / 'b')
    ap = argparse.ArgumentParser()
    episodes.add_arguments(ap)
    args = ap.parse_args(['--bags', str(tmp_path / 'bags'), '--no-cache', '--decode-workers', '1'])
    read = []
    real = episodes.load
    monkeypatch.setattr(episodes, 'load', lambda bag, *a, **k: read.append(bag.name) or real(bag, *a, **k))
    assert [e.name for e in episodes.iter_arguments(args, skip={'a'})] == ['b'] and read == ['b']
    args.decode_workers = 0
    with pytest.raises(ValueError, match='--decode-workers'):
        episodes.iter_arguments(args)


def test_commands_that_hold_nothing_out_take_no_val_fraction_and_read_every_demo(tmp_path):
    import argparse
    for name in 'abc':
        write_bag(tmp_path / 'bags' / name)
    ap = argparse.ArgumentParser()
    episodes.add_arguments(ap, split=False)
    with pytest.raises(SystemExit):
        ap.parse_args(['--val-fraction', '0.5'])
    train, held = episodes.from_arguments(ap.parse_args(['--bags', str(tmp_path / 'bags'), '--no-cache']))
    assert sorted(e.name for e in train) == ['a', 'b', 'c'] and held == []


def test_a_folder_of_links_to_bags_of_two_sets_is_one_data_set(tmp_path):
    write_bag(tmp_path / 'near' / 'a')
    write_bag(tmp_path / 'far' / 'b')
    mix = tmp_path / 'mix'
    mix.mkdir()
    (mix / 'near').symlink_to(tmp_path / 'near', target_is_directory=True)
    (mix / 'b').symlink_to(tmp_path / 'far' / 'b', target_is_directory=True)
    (mix / 'again').symlink_to(mix, target_is_directory=True)  # a loop is walked once
    assert [p.name for p in episodes.find_bags(mix)] == ['b', 'a']
    assert sorted(e.name for e in episodes.load_all(mix, cache=None)) == ['a', 'b']


def test_workers_decode_into_the_cache_and_a_transform_keeps_the_split(tmp_path, monkeypatch):
    for i in range(5):
        write_bag(tmp_path / 'bags' / f'demo{i}')
    write_bag(tmp_path / 'bags' / 'bad', instruction=False)
    messages = []
    eps = episodes.load_all(tmp_path / 'bags', cache=tmp_path / 'cache', log=messages.append, workers=2)
    assert len(eps) == 5 and len(list((tmp_path / 'cache').glob('*.npz'))) == 5
    assert any('bad' in m for m in messages)
    shutil.rmtree(tmp_path / 'bags' / 'bad')
    monkeypatch.setattr(episodes, 'decode', no_decode)  # every bag is in the cache now
    monkeypatch.setattr(episodes, 'CACHE', tmp_path / 'cache')

    class Args:
        bags, topic, rate, no_cache, val_fraction, decode_workers = tmp_path / 'bags', [], 15.0, False, 0.4, 1
    train, held = episodes.from_arguments(Args, log=lambda m: None, transform=lambda ep: ep.name)
    ref_train, ref_held = episodes.split(eps, 0.4)
    assert train == [e.name for e in ref_train] and held == [e.name for e in ref_held] and held
