"""Bags written and read for real: rclpy-serialized messages through rosbags, both storages,
foreign bags, a writer killed with SIGKILL, broken files."""

import dataclasses
import io
import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from array import array

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from PIL import Image as PILImage
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import String

from taksie_common import bags, contract, messages
from taksie_common.bag_repair import reindex
from taksie_common.bags import BagError, BagWriter, open_bag
from taksie_ros import convert

STORAGES = ['sqlite3', 'mcap']
TS = get_typestore(Stores.ROS2_JAZZY)
RNG = np.random.default_rng(7)
TOPICS = {  # topic -> (msgtype, rclpy class, QoS written)
    '/camera/color/image_raw': ('sensor_msgs/msg/Image', Image, contract.SENSOR_DATA),
    '/joint_states': ('sensor_msgs/msg/JointState', JointState, contract.RELIABLE_10),
    '/franka_robot_state_broadcaster/current_pose': ('geometry_msgs/msg/PoseStamped',
                                                     PoseStamped, contract.BEST_EFFORT_1),
    '/sim/scene_state': ('std_msgs/msg/String', String, contract.LATCHED),
}


def plain(value):
    """A message (rclpy's or rosbags') as plain Python data, to compare across the two."""
    if hasattr(value, 'get_fields_and_field_types'):
        return {k: plain(getattr(value, k)) for k in value.get_fields_and_field_types()}
    if dataclasses.is_dataclass(value):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if not f.name.startswith('__')}  # rosbags' __msgtype__
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (bytes, bytearray, array)):
        return list(value)
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


def episode(n: int = 12):
    """(topic, stamp_ns, rclpy message): all four types interleaved, JointState with and
    without effort (Fast DDS pads the empty one)."""
    out = []
    for i in range(n):
        t = 1_700_000_000_000_000_000 + i * 33_000_000
        rgb = RNG.integers(0, 256, (64, 64, 3), dtype=np.uint8)
        out.append(('/camera/color/image_raw', t, convert.rgb_to_image(rgb, t * 1e-9, 'cam')))
        js = JointState(name=['fr3_joint1', 'fr3_joint2'], position=[0.1 * i, -0.2],
                        velocity=[0.0, 0.5 * i], effort=[] if i % 2 else [1.5, -2.0])
        js.header.stamp = convert.to_time(t * 1e-9)
        out.append(('/joint_states', t + 1_000_000, js))
        out.append(('/franka_robot_state_broadcaster/current_pose', t + 2_000_000,
                    convert.pose_stamped([0.3, 0.1 * i, 0.5], [0.0, 1.0, 0.0, 0.0], t * 1e-9,
                                         'base')))
        out.append(('/sim/scene_state', t + 3_000_000, String(data=f'{{"step": {i}}}')))
    return out


def write_episode(path, storage, msgs, **kw):
    with BagWriter(path, storage=storage, **kw) as bag:
        for topic, (msgtype, _, qos) in TOPICS.items():
            bag.add_topic(topic, msgtype, qos)
        for topic, stamp, msg in msgs:
            bag.write(topic, stamp, serialize_message(msg))


@pytest.mark.parametrize('storage', STORAGES)
def test_round_trip_of_rclpy_messages(tmp_path, storage):
    msgs = episode()
    path = tmp_path / 'episode'
    write_episode(path, storage, msgs, custom_data={'task': 'open_drawer'})
    assert not (path / bags.PARTIAL).exists()

    with open_bag(path) as bag:
        assert bag.storage == storage and bag.version == 9
        assert bag.custom_data == {'task': 'open_drawer'}
        assert bag.topics == {t: (m, len(msgs) // 4) for t, (m, _, _) in TOPICS.items()}
        assert bag.start_ns == msgs[0][1]
        assert bag.duration_ns == msgs[-1][1] - msgs[0][1]
        for topic, (_, _, qos) in TOPICS.items():
            assert bag.offered_qos(topic) == [qos]
        got = list(bag.messages())
        assert [(m.topic, m.timestamp_ns) for m in got] == [(t, s) for t, s, _ in msgs]
        for (topic, _, sent), m in zip(msgs, got):
            cls = TOPICS[topic][1]
            assert deserialize_message(m.raw, cls) == sent
            assert plain(bag.deserialize(m.raw, m.msgtype)) == plain(sent)
        image = bag.deserialize(got[0].raw, got[0].msgtype)
        assert np.array_equal(messages.image_to_rgb(image), messages.image_to_rgb(msgs[0][2]))
        only = list(bag.messages(['/joint_states'], start_ns=msgs[8][1]))
        assert [m.timestamp_ns for m in only] == [s for t, s, _ in msgs[8:] if t == '/joint_states']


@pytest.mark.parametrize('storage', STORAGES)
def test_joint_states_with_empty_sequences_read_back(tmp_path, storage):
    """Fast DDS leaves 4 or 8 spare bytes after empty double sequences, which rosbags' strict
    deserialize_cdr rejects; BagReader.deserialize reads them as rclpy does."""
    sent = [JointState(name=['a', 'b'], position=[1.0, 3.0], velocity=v, effort=e)
            for v in ([], [2.0, 4.0]) for e in ([], [1.0, -1.0])]
    raws = [serialize_message(m) for m in sent]
    with pytest.raises(Exception, match='size mismatch'):  # why the workaround exists
        TS.deserialize_cdr(raws[0], 'sensor_msgs/msg/JointState')
    with BagWriter(tmp_path / 'js', storage=storage) as bag:
        bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for i, raw in enumerate(raws):
            bag.write('/joint_states', i, raw)
    with open_bag(tmp_path / 'js') as bag:
        got = [bag.deserialize(m.raw, m.msgtype) for m in bag.messages()]
    assert [plain(m) for m in got] == [plain(m) for m in sent]


def jpeg(rgb: np.ndarray) -> bytes:
    out = io.BytesIO()
    PILImage.fromarray(rgb).save(out, format='JPEG', quality=95)
    return out.getvalue()


def gradient(h=48, w=64, shift=0) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([(x * 4 + shift) % 256, y * 5 % 256, np.full_like(x, 128)], 2).astype(np.uint8)


def write_foreign(path, storage: StoragePlugin, n: int = 5):
    """A bag as another stack would record it: rosbags' own serializer, foreign topic names,
    no QoS metadata."""
    Compressed = TS.types['sensor_msgs/msg/CompressedImage']
    Img, Header, Stamp = (TS.types['sensor_msgs/msg/Image'], TS.types['std_msgs/msg/Header'],
                          TS.types['builtin_interfaces/msg/Time'])
    frames = []
    with Writer(path, version=9, storage_plugin=storage) as w:
        cc = w.add_connection('/rs/color/image_raw/compressed', 'sensor_msgs/msg/CompressedImage',
                              typestore=TS)
        cb = w.add_connection('/cam/bgr', 'sensor_msgs/msg/Image', typestore=TS)
        for i in range(n):
            t = 5_000_000_000 + i * 100_000_000
            rgb = gradient(shift=20 * i)
            frames.append(rgb)
            header = Header(stamp=Stamp(sec=t // 10**9, nanosec=t % 10**9), frame_id='rs')
            msg = Compressed(header=header, format='rgb8; jpeg compressed bgr8',
                             data=np.frombuffer(jpeg(rgb), np.uint8))
            w.write(cc, t, TS.serialize_cdr(msg, 'sensor_msgs/msg/CompressedImage'))
            bgr = np.ascontiguousarray(rgb[:, :, ::-1])
            msg = Img(header=header, height=48, width=64, encoding='bgr8', is_bigendian=0,
                      step=64 * 3, data=bgr.reshape(-1))
            w.write(cb, t + 1, TS.serialize_cdr(msg, 'sensor_msgs/msg/Image'))
    return frames


@pytest.mark.parametrize('storage', [StoragePlugin.SQLITE3, StoragePlugin.MCAP],
                         ids=STORAGES)
def test_foreign_bag_reads_and_converts_to_rgb(tmp_path, storage):
    frames = write_foreign(tmp_path / 'rs', storage)
    with open_bag(tmp_path / 'rs') as bag:
        assert bag.topics == {'/cam/bgr': ('sensor_msgs/msg/Image', 5),
                              '/rs/color/image_raw/compressed':
                                  ('sensor_msgs/msg/CompressedImage', 5)}
        assert bag.offered_qos('/cam/bgr') == []
        got = {'/cam/bgr': [], '/rs/color/image_raw/compressed': []}
        for m in bag.messages():
            msg = bag.deserialize(m.raw, m.msgtype)
            compressed = m.msgtype == 'sensor_msgs/msg/CompressedImage'
            got[m.topic].append((messages.compressed_to_rgb if compressed
                                 else messages.image_to_rgb)(msg))
    assert all(np.array_equal(a, b) for a, b in zip(got['/cam/bgr'], frames, strict=True))
    for a, b in zip(got['/rs/color/image_raw/compressed'], frames, strict=True):
        assert a.shape == b.shape and np.abs(a.astype(int) - b).mean() < 4  # JPEG is lossy


def test_humble_style_bag_without_type_definitions(tmp_path):
    """Metadata version 5 and a schema-3 database (no message_definitions), as Humble's ros2 bag
    writes them: types come from the Jazzy typestore."""
    path = tmp_path / 'humble'
    path.mkdir()
    db = sqlite3.connect(path / 'humble_0.db3')
    db.executescript("""
        CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
        INSERT INTO schema VALUES (3, 'humble');
        CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
            serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
        CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
            timestamp INTEGER NOT NULL, data BLOB NOT NULL);""")
    qos = ('- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n'
           '    sec: 2147483647\n    nsec: 4294967295\n  lifespan:\n    sec: 2147483647\n'
           '    nsec: 4294967295\n  liveliness: 1\n  liveliness_lease_duration:\n'
           '    sec: 2147483647\n    nsec: 4294967295\n  avoid_ros_namespace_conventions: false')
    db.execute("INSERT INTO topics VALUES (1, '/joint_states', 'sensor_msgs/msg/JointState', "
               "'cdr', ?)", (qos,))
    sent = [JointState(name=['j'], position=[float(i)], velocity=[], effort=[]) for i in range(3)]
    for i, msg in enumerate(sent):
        db.execute('INSERT INTO messages (topic_id, timestamp, data) VALUES (1, ?, ?)',
                   (10**9 + i * 10**8, serialize_message(msg)))
    db.commit()
    db.close()
    (path / 'metadata.yaml').write_text(textwrap.dedent(f"""\
        rosbag2_bagfile_information:
          version: 5
          storage_identifier: sqlite3
          duration: {{nanoseconds: 200000000}}
          starting_time: {{nanoseconds_since_epoch: 1000000000}}
          message_count: 3
          topics_with_message_count:
            - topic_metadata:
                name: /joint_states
                type: sensor_msgs/msg/JointState
                serialization_format: cdr
                offered_qos_profiles: {json.dumps(qos)}
              message_count: 3
          compression_format: ""
          compression_mode: ""
          relative_file_paths: [humble_0.db3]
          files:
            - path: humble_0.db3
              starting_time: {{nanoseconds_since_epoch: 1000000000}}
              duration: {{nanoseconds: 200000000}}
              message_count: 3
        """))
    with open_bag(path) as bag:
        assert bag.version == 5
        assert bag.topics == {'/joint_states': ('sensor_msgs/msg/JointState', 3)}
        assert bag.offered_qos('/joint_states') == [
            contract.QosSpec(contract.Reliability.RELIABLE, 0)]  # depth 0: not recorded
        got = [bag.deserialize(m.raw, m.msgtype) for m in bag.messages()]
    assert [plain(m) for m in got] == [plain(m) for m in sent]


CHILD = textwrap.dedent("""
    import sys, time
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    from taksie_common.bags import BagWriter
    from taksie_ros import convert
    import numpy as np
    path, storage = sys.argv[1], sys.argv[2]
    bag = BagWriter(path, storage=storage, custom_data={'task': 'stack_blocks'},
                    flush_interval_s=0.1)
    bag.add_topic('/image', 'sensor_msgs/msg/Image')
    bag.add_topic('/step', 'std_msgs/msg/String')
    i = 0
    while True:  # never closes: the parent kills it
        rgb = np.full((64, 64, 3), i % 256, np.uint8)
        bag.write('/image', 10**9 + i * 10**7, serialize_message(convert.rgb_to_image(rgb, 0, 'c')))
        bag.write('/step', 10**9 + i * 10**7 + 1, serialize_message(String(data=str(i))))
        print(i, time.monotonic(), flush=True)
        i += 1
        time.sleep(0.002)
""")


@pytest.mark.parametrize('storage', STORAGES)
def test_killed_writer_recovers_after_reindex(tmp_path, storage):
    path = tmp_path / 'killed'
    proc = subprocess.Popen([sys.executable, '-c', CHILD, str(path), storage],
                            stdout=subprocess.PIPE, text=True)
    written = []
    try:
        for line in proc.stdout:
            i, t = line.split()
            written.append(float(t))
            if len(written) >= 150:
                break
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    with pytest.raises(BagError, match='reindex') as err:
        open_bag(path)
    assert str(path) in str(err.value)

    meta = reindex(path)
    assert meta == path / 'metadata.yaml'
    assert not list(path.glob('*-journal')) and not (path / bags.PARTIAL).exists()
    with open_bag(path) as bag:
        assert bag.custom_data == {'task': 'stack_blocks'}
        steps = [bag.deserialize(m.raw, m.msgtype).data for m in bag.messages(['/step'])]
        images = [messages.image_to_rgb(bag.deserialize(m.raw, m.msgtype))[0, 0, 0]
                  for m in bag.messages(['/image'])]
    # Everything up to the last flush is there, in order and intact: at most the last 0.1 s
    # flush interval (plus the time the parent took to kill) is lost.
    assert steps == [str(i) for i in range(len(steps))]
    assert images == [i % 256 for i in range(len(images))]
    assert len(images) - len(steps) in (0, 1)  # a flush may fall between the two writes
    safe = sum(1 for t in written if t < written[-1] - 0.1 - 0.05)
    assert len(steps) >= safe, (len(steps), safe, len(written))
    if storage == 'mcap':
        assert (path / 'killed.mcap.interrupted').exists()
    assert reindex(path) == meta  # idempotent on a recovered bag


HOT = textwrap.dedent("""
    import sys, time
    import numpy as np
    from rclpy.serialization import serialize_message
    from taksie_common.bags import BagWriter
    from taksie_ros import convert
    bag = BagWriter(sys.argv[1], storage='sqlite3', flush_interval_s=3600)
    bag.add_topic('/image', 'sensor_msgs/msg/Image')
    for i in range(60):  # 120 KB frames: 40 uncommitted ones overflow SQLite's 2 MB page cache
        rgb = np.full((160, 256, 3), i, np.uint8)
        bag.write('/image', 10**9 + i, serialize_message(convert.rgb_to_image(rgb, 0, 'c')))
        if i == 19:
            bag.flush()
    print('ready', flush=True)
    time.sleep(60)
""")


def test_reindex_rolls_back_the_transaction_a_killed_sqlite_writer_left(tmp_path):
    """Uncommitted pages SQLite spilled into the .db3 before the kill are undone (from the hot
    journal), so exactly the committed messages come back."""
    path = tmp_path / 'hot'
    proc = subprocess.Popen([sys.executable, '-c', HOT, str(path)], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == 'ready'
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    db = path / 'hot.db3'
    journal = path / 'hot.db3-journal'
    assert journal.exists()
    spilled = db.stat().st_size
    assert spilled > 3 * 2**20  # more than the 20 committed frames
    reindex(path)
    assert not journal.exists() and db.stat().st_size < spilled
    with open_bag(path) as bag:
        assert bag.topics == {'/image': ('sensor_msgs/msg/Image', 20)}
        firsts = [messages.image_to_rgb(bag.deserialize(m.raw, m.msgtype))[0, 0, 0]
                  for m in bag.messages()]
    assert firsts == list(range(20))


def test_mcap_killed_before_its_first_flush_cannot_be_recovered(tmp_path):
    path = tmp_path / 'early'
    bag = BagWriter(path, storage='mcap', flush_interval_s=3600)
    bag.add_topic('/step', 'std_msgs/msg/String')
    bag.write('/step', 1, serialize_message(String(data='lost')))
    # abandoned without close: the pending chunk is only in the dead writer's memory
    with pytest.raises(BagError, match='nothing can be recovered') as err:
        reindex(path)
    assert 'early.mcap' in str(err.value)


@pytest.mark.parametrize('storage', STORAGES)
def test_reindex_rebuilds_the_metadata_of_a_closed_bag(tmp_path, storage):
    msgs = episode(4)
    write_episode(tmp_path / 'b', storage, msgs)
    with open_bag(tmp_path / 'b') as bag:
        before = (bag.topics, bag.start_ns, bag.duration_ns,
                  {t: bag.offered_qos(t) for t in bag.topics})
    (tmp_path / 'b' / 'metadata.yaml').unlink()
    reindex(tmp_path / 'b')
    with open_bag(tmp_path / 'b') as bag:
        assert (bag.topics, bag.start_ns, bag.duration_ns,
                {t: bag.offered_qos(t) for t in bag.topics}) == before
        assert len(list(bag.messages())) == len(msgs)
    assert sorted(p.name for p in (tmp_path / 'b').iterdir()) == ['b' + bags._SUFFIX[storage],
                                                                  'metadata.yaml']


def test_broken_bags_raise_bag_error_naming_the_file(tmp_path):
    msgs = episode(6)
    write_episode(tmp_path / 's', 'sqlite3', msgs)
    db = tmp_path / 's' / 's.db3'
    with db.open('r+b') as f:
        f.truncate(db.stat().st_size // 2)
    with pytest.raises(BagError, match='s.db3') as err:
        with open_bag(tmp_path / 's') as bag:
            list(bag.messages())
    assert 'malformed' in str(err.value)

    write_episode(tmp_path / 'm', 'mcap', msgs)
    mcap = tmp_path / 'm' / 'm.mcap'
    mcap.write_bytes(RNG.bytes(4096))
    with pytest.raises(BagError, match=r'm\.mcap.*not an MCAP file'):
        open_bag(tmp_path / 'm')

    write_episode(tmp_path / 't', 'mcap', msgs)
    mcap = tmp_path / 't' / 't.mcap'
    with mcap.open('r+b') as f:
        f.truncate(mcap.stat().st_size - 100)
    with pytest.raises(BagError, match=r't\.mcap.*no footer.*reindex'):
        open_bag(tmp_path / 't')

    (tmp_path / 'nometa').mkdir()
    (tmp_path / 'nometa' / 'x.db3').write_bytes(b'')
    with pytest.raises(BagError, match=r'nometa: has no metadata.yaml.*reindex'):
        open_bag(tmp_path / 'nometa')
    with pytest.raises(BagError, match='does not exist'):
        open_bag(tmp_path / 'missing')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagError, match='not a rosbag2 directory'):
        open_bag(tmp_path / 'empty')


def test_reader_and_writer_reject_bad_use(tmp_path):
    write_episode(tmp_path / 'b', 'mcap', episode(2))
    with pytest.raises(BagError, match='exists already'):
        BagWriter(tmp_path / 'b')
    with open_bag(tmp_path / 'b') as bag:
        with pytest.raises(BagError, match='no topic /nope'):
            bag.messages(['/nope'])
        with pytest.raises(BagError, match="'foo_msgs/msg/Bar' is unknown"):
            bag.deserialize(b'\x00\x01\x00\x00', 'foo_msgs/msg/Bar')
        raw = next(bag.messages(['/camera/color/image_raw'])).raw
        with pytest.raises(BagError, match='cannot deserialize a sensor_msgs/msg/Image'):
            bag.deserialize(raw[:100], 'sensor_msgs/msg/Image')
    with BagWriter(tmp_path / 'w') as w:
        with pytest.raises(BagError, match='not a known ROS 2 Jazzy type'):
            w.add_topic('/x', 'foo_msgs/msg/Bar')
        w.add_topic('/s', 'std_msgs/msg/String')
        with pytest.raises(BagError, match='/other was not added'):
            w.write('/other', 0, serialize_message(String()))
        with pytest.raises(BagError, match='int of nanoseconds'):
            w.write('/s', 1.5, serialize_message(String()))
        with pytest.raises(BagError, match='not CDR'):
            w.write('/s', 1, b'hello')
    with pytest.raises(BagError, match='writer is closed'):
        w.write('/s', 1, serialize_message(String()))
