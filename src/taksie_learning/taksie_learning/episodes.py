"""Episodes from bags: camera-aligned frames, poses, gripper and joint states, actions.

ROS-free (bags through `taksie_common.bags`). A demonstration bag becomes an `Episode` at the
training rate (15 Hz by default, the paper's: real demos are recorded at 30 Hz and downsampled):
- frames at the camera's stamps, every other one for 30 -> 15 Hz (the frames nearest a grid);
- end-effector pose, gripper width, joint positions and the wrist camera's frame (where the bag
  has a wrist camera) sampled at each frame (latest at or before it);
- actions (T-1, 7): the commanded TCP motion over the step, position (3, base frame, m) and
  rotation (3, rotation vector in the base frame, rad), and the gripper command (+1 open, -1 close)
  in force at the step, from the recorded width commands where the bag has them. The motion is
  what the operator commanded, not where the arm went: the integral of the Servo twists in force
  (a twist older than 0.1 s halts, as Servo) where the bag has twists, else the change of the pose
  target in force, else (no commands recorded) the measured pose change. Measured changes are
  the outcome of the commands: the arm lags them and stops at contacts, so replayed as commands
  they undershoot and push too little (on the sim demos: 10-15 of 34 tasks replayed, against 32
  of 34 with the commanded motion; `sim_check --goals replay`);
- the instruction (from `/instruction`, or the metadata's `instruction`) and the metadata.
Each bag is decoded once into an .npz cache (no pickles) keyed by its files, the topics and the rate.
"""

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from taksie_common import contract, geometry, messages
from taksie_common.bags import BagError, open_bag

CACHE = Path.home() / '.cache' / 'taksie' / 'episodes'
OPEN_WIDTH = 0.04  # m: a width command above this opens the gripper
CACHE_VERSION = 4  # 3: the wrist camera's frames; 4: stale state streams refused
# s: the oldest a state sample (pose, joints, gripper) may be at a camera frame; the gripper
# publishes at 15 Hz, so a sample is at most 1/15 s old in a good recording
MAX_STATE_AGE = 0.25


class EpisodeError(ValueError):
    """A bag that cannot become an episode; the message names the bag and what is missing."""


@dataclass(frozen=True)
class EpisodeTopics:
    """Where each stream is in a bag; change any of them for bags with other topic names."""

    image: str = contract.CAMERA_IMAGE.topic  # sensor_msgs/Image or CompressedImage
    pose: str = contract.CURRENT_POSE.topic
    gripper: str = contract.GRIPPER_JOINT_STATES.topic
    joints: str = contract.JOINT_STATES.topic
    wrist: str = contract.WRIST_IMAGE.topic  # optional: sensor_msgs/Image or CompressedImage
    gripper_command: str = contract.GRIPPER_WIDTH.topic  # optional
    twist_command: str = contract.SERVO_TWIST.topic  # optional: the teleop's Servo twists
    pose_command: str = contract.TARGET_POSE.topic  # optional: the teleop's pose targets
    instruction: str = contract.INSTRUCTION.topic  # optional when the metadata has one
    metadata: str = contract.EPISODE_METADATA.topic  # optional

    @classmethod
    def parse(cls, remaps: list) -> 'EpisodeTopics':
        """From ['image=/rs/color/image_raw/compressed', ...]."""
        names = {f.name for f in fields(cls)}
        values = {}
        for item in remaps:
            key, sep, topic = item.partition('=')
            if not sep or key not in names or not topic.startswith('/'):
                raise ValueError(f'topic remap {item!r} must be KEY=/topic with KEY in {sorted(names)}')
            values[key] = topic
        return cls(**values)


@dataclass
class Episode:
    name: str
    frames: np.ndarray  # (T, H, W, 3) uint8
    stamps: np.ndarray  # (T,) s
    ee_pose: np.ndarray  # (T, 7) position, quaternion x y z w
    gripper: np.ndarray  # (T,) width, m
    joints: np.ndarray  # (T, J) rad (and finger positions, where the bag has them)
    actions: np.ndarray  # (T-1, 7) dpos, drot, gripper +1 open / -1 close
    instruction: str
    metadata: dict = field(default_factory=dict)
    wrist: np.ndarray | None = None  # (T, H', W', 3) uint8 at the frames' stamps; None: no wrist camera

    def __len__(self) -> int:
        return len(self.frames)

    def save(self, path: Path) -> None:
        arrays = {k: v for k, v in asdict(self).items() if isinstance(v, np.ndarray)}
        text = json.dumps({'name': self.name, 'instruction': self.instruction,
                           'metadata': self.metadata, 'version': CACHE_VERSION})
        tmp = path.with_suffix(f'.{np.random.randint(1 << 30)}.tmp.npz')
        np.savez(tmp, info=np.array(text), **arrays)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> 'Episode':
        with np.load(path, allow_pickle=False) as z:
            info = json.loads(str(z['info']))
            if info.get('version') != CACHE_VERSION:
                raise EpisodeError(f'{path}: cache version {info.get("version")} is stale')
            return cls(name=info['name'], instruction=info['instruction'], metadata=info['metadata'],
                       **{f.name: z[f.name] for f in fields(cls) if f.name in z.files})


def pose_changes(poses: np.ndarray) -> np.ndarray:
    """(T-1, 6): position change and rotation vector (base frame) between consecutive poses (T, 7)."""
    pos, quat = poses[:, :3], poses[:, 3:]
    drot = np.array([geometry.rotation_between(quat[t], quat[t + 1]) for t in range(len(quat) - 1)])
    return np.concatenate([pos[1:] - pos[:-1], drot.reshape(-1, 3)], axis=1)


def twist_motion(stamps: np.ndarray, times: np.ndarray, twists: np.ndarray,
                 timeout: float = contract.TWIST_TIMEOUT, resolution: float = 1e-3) -> np.ndarray:
    """(T-1, 6): the integral over each step [stamps[t], stamps[t+1]) of the twist in force (the
    latest at or before, none once it is older than ``timeout``); ``twists`` (N, 6) at sorted ``times``."""
    out = np.zeros((len(stamps) - 1, 6))
    for t in range(len(stamps) - 1):
        ts = np.arange(stamps[t], stamps[t + 1] - 1e-9, resolution)
        idx = np.searchsorted(times, ts, side='right') - 1
        live = (idx >= 0) & (ts - times[np.maximum(idx, 0)] <= timeout)
        dt = np.diff(np.append(ts, stamps[t + 1]))
        out[t] = (twists[np.maximum(idx, 0)] * (live * dt)[:, None]).sum(0)
    return out


def actions_from(motion: np.ndarray, gripper_cmd: np.ndarray) -> np.ndarray:
    """(T-1, 7): the step's motion (T-1, 6) and gripper command (T-1,)."""
    return np.concatenate([motion, gripper_cmd[:, None]], axis=1).astype(np.float32)


def downsample_indices(stamps: np.ndarray, rate: float) -> np.ndarray:
    """Indices of the frames nearest a `rate` grid from the first frame (each used once)."""
    if len(stamps) == 0:
        return np.zeros(0, dtype=int)
    grid = np.arange(stamps[0], stamps[-1] + 0.5 / rate, 1.0 / rate)
    idx = np.clip(np.searchsorted(stamps, grid), 0, len(stamps) - 1)
    prev = np.clip(idx - 1, 0, len(stamps) - 1)
    nearer = np.where(np.abs(stamps[prev] - grid) <= np.abs(stamps[idx] - grid), prev, idx)
    return np.unique(nearer)


def sample_at(times: np.ndarray, sample_times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The latest value at or before each time (the first one before the stream starts)."""
    idx = np.searchsorted(sample_times, times, side='right') - 1
    return values[np.clip(idx, 0, len(values) - 1)]


def _stamp(msg, bag_ns: int) -> float:
    header = getattr(msg, 'header', None)
    if header is not None and (header.stamp.sec or header.stamp.nanosec):
        return messages.from_time(header.stamp)
    return bag_ns * 1e-9


def check_fresh(bag: Path, topic: str, stamps: np.ndarray, times: np.ndarray, max_age: float = MAX_STATE_AGE) -> None:
    """Raises :class:`EpisodeError` when a state stream (sorted stamps ``times``) has no message
    within ``max_age`` s before some camera frame (``stamps``): the episode would show that frame
    with a state that is older, as from a recorder that fell behind the stream."""
    if not len(times):
        raise EpisodeError(f'bag {bag}: {topic} has no messages')
    idx = np.searchsorted(times, stamps, side='right') - 1
    # before the stream's first message the decoder takes that one: fine if it comes soon after
    age = np.where(idx >= 0, stamps - times[np.maximum(idx, 0)], times[0] - stamps)
    stale = np.nonzero(age > max_age)[0]
    if len(stale):
        t = int(stale[0])
        raise EpisodeError(f'bag {bag}: {topic} has nothing within {max_age} s before camera frame {t} of '
                           f'{len(stamps)} ({age[t]:.2f} s away; {len(stale)} frames so); '
                           f'the recording fell behind this stream: record the episode again')


def _image(msg, msgtype: str) -> np.ndarray:
    if msgtype == 'sensor_msgs/msg/CompressedImage':
        return messages.compressed_to_rgb(msg)
    return messages.image_to_rgb(msg)


STREAMS = ('image', 'wrist', 'pose', 'gripper', 'joints', 'gripper_command', 'twist_command', 'pose_command')


def _read_streams(bag: Path, topics: EpisodeTopics) -> tuple[dict, str | None, dict]:
    """({stream key: (times, values)}, instruction, metadata) of a bag; raises EpisodeError when a
    required stream is missing."""
    with open_bag(bag) as reader:
        present = reader.topics
        required = {'image': topics.image, 'pose': topics.pose, 'gripper': topics.gripper,
                    'joints': topics.joints}
        missing = [f'{k} ({t})' for k, t in required.items() if t not in present or not present[t].count]
        if missing:
            raise EpisodeError(f'bag {bag} lacks {", ".join(missing)}; it has {sorted(present)}')
        streams = {key: ([], []) for key in STREAMS}
        by_topic = {getattr(topics, k): k for k in streams}
        instruction, metadata = None, {}
        wanted = [t for t in list(by_topic) + [topics.instruction, topics.metadata] if t in present]
        for m in reader.messages(wanted):
            msg = reader.deserialize(m.raw, m.msgtype)
            if m.topic == topics.instruction:
                instruction = msg.data
                continue
            if m.topic == topics.metadata:
                data = json.loads(msg.data)
                metadata = dict(metadata, **data) if isinstance(data, dict) else metadata
                continue
            key = by_topic[m.topic]
            times, values = streams[key]
            if key in ('image', 'wrist'):
                values.append(_image(msg, m.msgtype))
            elif key in ('pose', 'pose_command'):
                pos, quat = messages.pose_to_arrays(msg)
                values.append(np.concatenate([pos, quat]))
            elif key == 'gripper':
                values.append(float(np.sum(msg.position)))
            elif key == 'twist_command':
                values.append(np.concatenate(messages.twist_to_arrays(msg)))
            elif key == 'joints':
                values.append(np.asarray(msg.position, dtype=float))
            else:
                values.append(float(msg.data))
            times.append(m.timestamp_ns * 1e-9 if key == 'gripper_command' else _stamp(msg, m.timestamp_ns))
    return streams, instruction, metadata


def _in_order(stream: tuple) -> tuple[np.ndarray, np.ndarray]:
    """(times, values) of a stream sorted by time (stable)."""
    times, values = stream
    o = np.argsort(times, kind='stable')
    return np.asarray(times)[o], np.asarray(values)[o]


def _actions(streams: dict, stamps: np.ndarray, ee_pose: np.ndarray, gripper: np.ndarray,
             metadata: dict) -> tuple[np.ndarray, dict]:
    """(T-1, 7) actions at the frames ``stamps`` and the metadata with its ``action_source``."""
    # The action of step t is what was commanded after frame t, up to frame t + 1.
    if streams['gripper_command'][0]:
        width_cmd = sample_at(stamps[1:], *_in_order(streams['gripper_command']))
    else:  # no commands recorded: opening where the gripper widens, closing where it narrows
        step = gripper[1:] - gripper[:-1]
        width_cmd = np.where(step > 1e-3, 1.0, np.where(step < -1e-3, 0.0, gripper[:-1]))
    gripper_cmd = np.where(width_cmd > OPEN_WIDTH, 1.0, -1.0)
    if streams['twist_command'][0]:
        motion = twist_motion(stamps, *_in_order(streams['twist_command']))
        source = 'twist'
    elif streams['pose_command'][0]:  # the target in force at each frame (the measured pose before the first)
        t_cmd, values = _in_order(streams['pose_command'])
        targets = sample_at(stamps, t_cmd, values)
        motion = pose_changes(np.where((stamps < t_cmd[0])[:, None], ee_pose, targets))
        source = 'pose_target'
    else:
        motion, source = pose_changes(ee_pose), 'measured'
    return actions_from(motion, gripper_cmd), dict(metadata, action_source=source)


def decode(bag: Path, topics: EpisodeTopics = EpisodeTopics(), *, rate: float = contract.CONTROL_RATE) -> Episode:
    """Reads one bag into an Episode (no cache)."""
    bag = Path(bag)
    streams, instruction, metadata = _read_streams(bag, topics)
    instruction = instruction or metadata.get('instruction')
    if not instruction:
        raise EpisodeError(f'bag {bag} has no instruction: neither {topics.instruction} nor an '
                           f'"instruction" in {topics.metadata}')
    t_img = np.asarray(streams['image'][0])
    order = np.argsort(t_img, kind='stable')
    keep = order[downsample_indices(t_img[order], rate)]
    frames = np.stack([streams['image'][1][i] for i in keep])
    stamps = t_img[keep]
    if len(frames) < 2:
        raise EpisodeError(f'bag {bag} holds {len(frames)} camera frame(s); an episode needs 2')
    for key in ('pose', 'gripper', 'joints'):
        check_fresh(bag, getattr(topics, key), stamps, np.sort(np.asarray(streams[key][0])))
    ee_pose, gripper, joints = (sample_at(stamps, *_in_order(streams[k])) for k in ('pose', 'gripper', 'joints'))
    wrist = None
    if streams['wrist'][0]:  # picked before stacking: no copy of the wrist frames left out
        times, values = streams['wrist']
        o = np.argsort(times, kind='stable')
        wrist = np.stack([values[i] for i in sample_at(stamps, np.asarray(times)[o], o)])
    actions, metadata = _actions(streams, stamps, ee_pose, gripper, metadata)
    return Episode(name=bag.name, frames=frames, stamps=stamps, ee_pose=ee_pose.astype(np.float64),
                   gripper=gripper.astype(np.float32), joints=joints.astype(np.float32),
                   actions=actions, instruction=instruction, metadata=metadata, wrist=wrist)


def _cache_key(bag: Path, topics: EpisodeTopics, rate: float) -> str:
    h = hashlib.sha1(f'{CACHE_VERSION}|{bag.resolve()}|{asdict(topics)}|{rate}'.encode())
    for f in sorted(bag.iterdir()):
        if f.is_file():
            st = f.stat()
            h.update(f'{f.name}:{st.st_size}:{st.st_mtime_ns}'.encode())
    return h.hexdigest()[:16]


def load(bag: Path, topics: EpisodeTopics = EpisodeTopics(), *, rate: float = contract.CONTROL_RATE,
         cache: Path | None = CACHE) -> Episode:
    """An episode from the cache, decoding the bag the first time."""
    bag = Path(bag)
    if not bag.is_dir():
        raise EpisodeError(f'bag {bag} does not exist or is not a rosbag2 directory')
    if cache is None:
        return decode(bag, topics, rate=rate)
    path = Path(cache) / f'{bag.name}-{_cache_key(bag, topics, rate)}.npz'
    if path.exists():
        try:
            return Episode.load(path)
        except (EpisodeError, OSError, ValueError, KeyError):
            path.unlink(missing_ok=True)  # a stale or broken cache entry is rebuilt
    episode = decode(bag, topics, rate=rate)
    path.parent.mkdir(parents=True, exist_ok=True)
    episode.save(path)
    return episode


def find_bags(root: Path) -> list:
    """Every rosbag2 directory (one holding metadata.yaml) under root, sorted. Links to folders are
    followed, each folder once, so a data set can be a folder of links to bags of several sets."""
    root = Path(root)
    if (root / 'metadata.yaml').exists():
        return [root]
    if not root.is_dir():
        raise EpisodeError(f'{root} is not a folder of bags')
    found, seen = [], set()
    for folder, subfolders, files in os.walk(root, followlinks=True):
        real = os.path.realpath(folder)
        if real in seen:  # a link back up, or two links to one folder
            subfolders.clear()
            continue
        seen.add(real)
        if 'metadata.yaml' in files:
            found.append(Path(folder))
    return sorted(found)


def _warm(job: tuple) -> str | None:
    """Decode one bag into the cache (a worker's job); the error text, or None."""
    bag, topics, rate, cache = job
    try:
        load(bag, topics, rate=rate, cache=cache)
    except (EpisodeError, BagError) as err:
        return f'skipping {bag}: {err}'
    return None


def warm_cache(bags: list, topics: EpisodeTopics = EpisodeTopics(), *, rate: float = contract.CONTROL_RATE,
               cache: Path = CACHE, log=print, workers: int = 2) -> None:
    """Decode the ``bags`` not yet in the cache, ``workers`` processes at a time."""
    import multiprocessing
    with multiprocessing.get_context('spawn').Pool(workers) as pool:
        for message in pool.imap_unordered(_warm, [(b, topics, rate, cache) for b in bags]):
            if message:
                log(message)


def iter_all(root: Path, topics: EpisodeTopics = EpisodeTopics(), *, rate: float = contract.CONTROL_RATE,
             cache: Path | None = CACHE, skip_bad: bool = True, log=print, workers: int = 1, skip=()):
    """Episodes of every bag under root but those named in ``skip``, one at a time; a bag that
    cannot be read is reported and skipped. With ``workers`` > 1 the bags not yet cached are
    decoded into the cache by that many processes first."""
    bags = [b for b in find_bags(root) if b.name not in skip]
    if workers > 1 and cache is not None:
        warm_cache(bags, topics, rate=rate, cache=cache, log=log, workers=workers)
    for bag in bags:
        try:
            yield load(bag, topics, rate=rate, cache=cache)
        except (EpisodeError, BagError) as err:
            if not skip_bad:
                raise
            log(f'skipping {bag}: {err}')


def load_all(root: Path, topics: EpisodeTopics = EpisodeTopics(), *, rate: float = contract.CONTROL_RATE,
             cache: Path | None = CACHE, skip_bad: bool = True, log=print, workers: int = 1) -> list:
    """Episodes of every bag under root; a bag that cannot be read is reported and skipped."""
    return list(iter_all(root, topics, rate=rate, cache=cache, skip_bad=skip_bad, log=log, workers=workers))


def _hash(name: str) -> str:
    return hashlib.sha1(name.encode()).hexdigest()


def is_held_out(name: str, val_fraction: float) -> bool:
    """Whether the episode ``name`` is on the held-out side of the name-hash split."""
    return int(_hash(name)[:8], 16) / 16**8 < val_fraction


def split(episodes: list, val_fraction: float = 0.1) -> tuple:
    """(train, held out) by a hash of each episode's name: stable across runs and machines, and
    an episode never changes sides when others are added."""
    train, held = split_named([(e.name, e) for e in episodes], val_fraction)
    return train, held


def split_named(items: list, val_fraction: float) -> tuple:
    """:func:`split` of ``(name, item)`` pairs: (train items, held-out items)."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f'val_fraction = {val_fraction} must lie in [0, 1)')
    held = {n for n, _ in items if is_held_out(n, val_fraction)}
    if val_fraction > 0 and not held and len(items) > 1:
        held = {max((n for n, _ in items), key=_hash)}
    return [i for n, i in items if n not in held], [i for n, i in items if n in held]


def add_arguments(parser, *, split: bool = True) -> None:
    """The options every command that reads demonstrations shares; ``--val-fraction`` only for
    the commands that hold episodes out (``split``)."""
    parser.add_argument('--bags', type=Path, default=Path('bags'),
                        help='a bag, or a folder searched for bags (default: bags)')
    parser.add_argument('--topic', action='append', default=[], metavar='KEY=/TOPIC',
                        help='where a stream is in the bags, e.g. image=/rs/color/image_raw/compressed '
                             f'(keys: {", ".join(f.name for f in fields(EpisodeTopics))})')
    parser.add_argument('--rate', type=float, default=contract.CONTROL_RATE, help='episode rate (Hz)')
    if split:
        parser.add_argument('--val-fraction', type=float, default=0.1,
                            help='share of the episodes held out (by a hash of their names)')
    parser.add_argument('--no-cache', action='store_true', help='decode the bags without the cache')
    parser.add_argument('--decode-workers', type=int, default=2,
                        help='processes that decode bags not yet in the cache (default %(default)s)')


def iter_arguments(args, *, log=print, skip=()):
    """The episodes of the shared options' bags (:func:`add_arguments`) but those named in
    ``skip``, one at a time (:func:`iter_all`); the options are checked before the first."""
    if args.decode_workers < 1:
        raise ValueError(f'--decode-workers must be at least 1, got {args.decode_workers}')
    return iter_all(args.bags, EpisodeTopics.parse(args.topic), rate=args.rate,
                    cache=None if args.no_cache else CACHE, log=log, workers=args.decode_workers, skip=skip)


def from_arguments(args, *, log=print, transform=None) -> tuple:
    """(train, held out) episodes as the shared options ask, each passed through ``transform``
    as it is loaded (so that only what a training keeps stays in memory; all of them train when
    the options hold none out: ``add_arguments(split=False)``); raises EpisodeError when none load."""
    items = [(ep.name, transform(ep) if transform else ep) for ep in iter_arguments(args, log=log)]
    if not items:
        raise EpisodeError(f'no readable demonstration bags under {args.bags}')
    return split_named(items, getattr(args, 'val_fraction', 0.0))
