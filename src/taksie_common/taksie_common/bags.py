"""Reading and writing rosbag2 bags: the one place the project touches bag files.

ROS-free (rosbags only, no rclpy). Messages travel as their serialized CDR bytes, exactly as rclpy
publishes and receives them; `BagReader.deserialize` turns them into rosbags message objects, whose
field names are rclpy's, so `taksie_common.messages` reads them like live messages.

    with BagWriter(path, storage='mcap', custom_data={'task': 'open_drawer'}) as bag:
        bag.add_topic('/camera/color/image_raw', 'sensor_msgs/msg/Image', contract.SENSOR_DATA)
        bag.write('/camera/color/image_raw', stamp_ns, serialize_message(image))

    with open_bag(path) as bag:
        for topic, msgtype, stamp_ns, raw in bag.messages(['/camera/color/image_raw']):
            rgb = messages.image_to_rgb(bag.deserialize(raw, msgtype))

Crash safety. rosbags writes metadata.yaml only at close(), and its sqlite3 storage commits only
then, so a recorder killed mid-episode would lose its whole bag. `BagWriter` therefore flushes
every `flush_interval_s` (0.5 s by default) through rosbags' storage objects (guarded: the
constructor checks that the internals it uses are there): sqlite3 commits its open transaction,
MCAP closes its pending chunk and flushes the file. It also keeps `recording.partial.yaml` in the
bag directory until close() (storage and custom_data, plain YAML). After a crash,
`bag_repair.reindex(path)` rebuilds metadata.yaml from the storage files, as `ros2 bag reindex` does: for sqlite3 it lets
SQLite roll back the interrupted transaction (the hot journal) and counts what was committed; for
MCAP it copies every complete chunk of the footer-less file into a new, indexed MCAP file and keeps
the original as `<name>.mcap.interrupted`. Either way the bag reads back to its last flush.
"""

from __future__ import annotations

import os
import sqlite3
import struct
import time
from collections.abc import Iterable, Iterator
from contextlib import suppress
from pathlib import Path
from typing import NamedTuple

import yaml
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import ReaderError, StoragePlugin, Writer, WriterError
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, TypesysError
from rosbags.typesys import get_typestore

from .contract import Durability, QosSpec, Reliability

STORAGES = {'sqlite3': StoragePlugin.SQLITE3, 'mcap': StoragePlugin.MCAP}
PARTIAL = 'recording.partial.yaml'  # present while a BagWriter is open (or after it was killed)
METADATA = 'metadata.yaml'
_SUFFIX = {'sqlite3': '.db3', 'mcap': '.mcap'}
MCAP_MAGIC = b'\x89MCAP0\r\n'
_INFINITE = QosTime(9223372036, 854775807)  # rmw's infinite duration, as Jazzy's metadata has it
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


class BagError(Exception):
    """A bag that cannot be written or read; the message names the bag (or file) and the reason."""

    def __init__(self, path: Path | str, reason: str) -> None:
        super().__init__(f'bag {path}: {reason}')
        self.path = Path(path)
        self.reason = reason


class TopicInfo(NamedTuple):
    msgtype: str
    count: int


class BagMessage(NamedTuple):
    topic: str
    msgtype: str
    timestamp_ns: int
    raw: bytes


# --- QoS -------------------------------------------------------------------------------------

_TO_ROSBAGS_REL = {Reliability.RELIABLE: QosReliability.RELIABLE,
                   Reliability.BEST_EFFORT: QosReliability.BEST_EFFORT}
_TO_ROSBAGS_DUR = {Durability.VOLATILE: QosDurability.VOLATILE,
                   Durability.TRANSIENT_LOCAL: QosDurability.TRANSIENT_LOCAL}
_FROM_ROSBAGS_REL = {v: k for k, v in _TO_ROSBAGS_REL.items()}
_FROM_ROSBAGS_DUR = {v: k for k, v in _TO_ROSBAGS_DUR.items()}


def qos_to_rosbags(spec: QosSpec) -> Qos:
    """A contract QosSpec as the offered profile rosbag2 stores (keep-last, infinite durations)."""
    return Qos(QosHistory.KEEP_LAST, spec.depth, _TO_ROSBAGS_REL[spec.reliability],
               _TO_ROSBAGS_DUR[spec.durability], _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC,
               _INFINITE, False)


def qos_from_rosbags(qos: Qos) -> QosSpec | None:
    """An offered profile as a QosSpec; None when its reliability is not reliable/best-effort.

    The depth is what was recorded: 0 where the recorder did not know it (ros2 bag often stores
    0, the graph API does not report a publisher's depth). Unknown durability reads as volatile.
    """
    reliability = _FROM_ROSBAGS_REL.get(qos.reliability)
    if reliability is None:
        return None
    return QosSpec(reliability, max(int(qos.depth), 0),
                   _FROM_ROSBAGS_DUR.get(qos.durability, Durability.VOLATILE))


# --- writing ---------------------------------------------------------------------------------

def _check_raw(path: Path, topic: str, raw) -> None:
    if not isinstance(raw, (bytes, bytearray, memoryview)):
        raise BagError(path, f'message on {topic} must be serialized bytes, got '
                             f'{type(raw).__name__}')
    if len(raw) < 4 or bytes(raw[:2]) not in (b'\x00\x00', b'\x00\x01'):
        raise BagError(path, f'message on {topic} is not CDR (no CDR encapsulation header)')


class BagWriter:
    """Writes a new rosbag2 bag (metadata version 9) of serialized messages.

    A context manager; leaving the block closes the bag, also when the block raised (a recorder
    keeps what it has). `flush_interval_s` bounds what a crash can lose (see the module doc);
    0 flushes after every message.
    """

    def __init__(self, path: Path | str, *, storage: str = 'sqlite3',
                 custom_data: dict[str, str] | None = None, flush_interval_s: float = 0.5) -> None:
        self.path = Path(path)
        if storage not in STORAGES:
            raise ValueError(f'storage must be one of {sorted(STORAGES)}, got {storage!r}')
        if flush_interval_s < 0:
            raise ValueError(f'flush_interval_s must be >= 0, got {flush_interval_s}')
        self.storage = storage
        self.flush_interval_s = float(flush_interval_s)
        self.custom_data: dict[str, str] = {}
        self.message_count = 0
        self._connections = {}
        self._unflushed = 0
        self._last_flush = time.monotonic()
        if self.path.exists():
            raise BagError(self.path, 'exists already; a bag is never overwritten')
        self._writer: Writer | None = Writer(self.path, version=9,
                                             storage_plugin=STORAGES[storage])
        try:
            self._writer.open()
        except (WriterError, OSError) as err:
            raise BagError(self.path, f'cannot create the bag: {err}') from err
        self._check_internals()
        if self.storage == 'mcap':
            self._writer.storage.bio.flush()  # the header, so that even an early crash is MCAP
        for key, value in (custom_data or {}).items():
            self._set_custom(key, value)
        self._write_partial()

    def _check_internals(self) -> None:
        # Crash-safe flushing reaches into rosbags' storage writers (checked against 0.11.9).
        st = self._writer.storage
        ok = (hasattr(st, 'conn') and hasattr(st.conn, 'commit')) if self.storage == 'sqlite3' \
            else all(hasattr(st, a) for a in ('close_chunk', 'chunk', 'bio'))
        if not ok:
            self._writer.abort()
            raise BagError(self.path, f'this rosbags version changed the {self.storage} '
                                      'writer internals that crash-safe flushing uses; pin '
                                      'rosbags==0.11.9')

    def _set_custom(self, key: str, value: str) -> None:
        if not isinstance(key, str) or not isinstance(value, str):
            raise BagError(self.path, f'custom_data must map str to str, got {key!r}: {value!r}')
        self.custom_data[key] = value
        self._writer.set_custom_data(key, value)

    def set_custom_data(self, key: str, value: str) -> None:
        """Add or change one custom_data entry (kept across a crash, too)."""
        self._set_custom(key, value)
        self._write_partial()

    def _write_partial(self) -> None:
        tmp = self.path / (PARTIAL + '.tmp')
        tmp.write_text(yaml.safe_dump({'storage': self.storage, 'custom_data': self.custom_data}))
        tmp.replace(self.path / PARTIAL)

    def add_topic(self, name: str, msgtype: str, qos: QosSpec | None = None) -> None:
        """Declare a topic before writing to it; `qos` becomes its offered_qos_profiles."""
        self._check_open()
        if name in self._connections:
            raise BagError(self.path, f'topic {name} was added twice')
        try:
            conn = self._writer.add_connection(
                name, msgtype, typestore=TYPESTORE,
                offered_qos_profiles=[qos_to_rosbags(qos)] if qos is not None else [])
        except (TypesysError, KeyError) as err:
            raise BagError(self.path, f'message type {msgtype!r} of {name} is not a known ROS 2 '
                                      f'Jazzy type') from err
        self._connections[name] = conn

    def write(self, topic: str, timestamp_ns: int, raw: bytes) -> None:
        """Append one serialized message with its timestamp (int nanoseconds)."""
        self._check_open()
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(self.path, f'topic {topic} was not added (add_topic first)')
        if isinstance(timestamp_ns, bool) or not isinstance(timestamp_ns, int) or timestamp_ns < 0:
            raise BagError(self.path, f'timestamp of a message on {topic} must be a non-negative '
                                      f'int of nanoseconds, got {timestamp_ns!r}')
        _check_raw(self.path, topic, raw)
        self._writer.write(conn, timestamp_ns, raw)
        self.message_count += 1
        self._unflushed += 1
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Make everything written so far survive a killed process (not a power cut)."""
        self._check_open()
        st = self._writer.storage
        if self._unflushed:
            if self.storage == 'sqlite3':
                st.conn.commit()
            elif st.chunk.msgs:
                st.close_chunk()
                st.bio.flush()
        self._unflushed = 0
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the index and metadata.yaml. Idempotent."""
        if self._writer is None:
            return
        writer, self._writer = self._writer, None
        try:
            writer.close()
        except (WriterError, OSError, sqlite3.Error) as err:
            raise BagError(self.path, f'closing failed: {err}') from err
        with suppress(FileNotFoundError):
            (self.path / PARTIAL).unlink()

    def _check_open(self) -> None:
        if self._writer is None:
            raise BagError(self.path, 'the writer is closed')

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- reading ---------------------------------------------------------------------------------

def storage_files(path: Path) -> dict[str, list[Path]]:
    return {name: sorted(path.glob(f'*{suffix}')) for name, suffix in _SUFFIX.items()
            if any(path.glob(f'*{suffix}'))}


def _reindex_hint(path: Path) -> str:
    return f'run `ros2 run taksie_demos reindex {path}` to rebuild it'


def load_yaml(path: Path, file: Path) -> dict:
    try:
        data = yaml.safe_load(file.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise BagError(path, f'cannot read {file.name}: {err}') from err
    if not isinstance(data, dict):
        raise BagError(path, f'{file.name} is not a YAML mapping')
    return data


class BagReader:
    """An open rosbag2 bag (use `open_bag`). Timestamps are int nanoseconds."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._reader: AnyReader | None = None
        self._check_layout()
        try:
            self._reader = AnyReader([self.path], default_typestore=TYPESTORE)
            self._reader.open()
        except (AnyReaderError, ReaderError, TypesysError, OSError, KeyError, ValueError,
                struct.error) as err:
            self._reader = None
            raise BagError(self._where(), f'cannot open: {err}') from err
        r = self._reader
        self.topics: dict[str, TopicInfo] = {
            name: TopicInfo(info.msgtype, info.msgcount) for name, info in sorted(r.topics.items())
            if info.msgtype is not None}
        self.message_count: int = r.message_count
        self.start_ns: int = r.start_time if self.message_count else 0
        self.end_ns: int = r.end_time - 1 if self.message_count else 0  # the last message's
        self._qos: dict[str, list] = {}
        for c in r.connections:
            self._qos.setdefault(c.topic, []).extend(getattr(c.ext, 'offered_qos_profiles', []))
        self._conns: dict[str, list] = {}
        for c in r.connections:
            self._conns.setdefault(c.topic, []).append(c)

    def _check_layout(self) -> None:
        path = self.path
        if not path.exists():
            raise BagError(path, 'does not exist')
        self.files: list[Path] = [path]
        self.storage = {v: k for k, v in _SUFFIX.items()}.get(path.suffix, '')
        self.version = 0
        self.custom_data: dict[str, str] = {}
        if not path.is_dir():
            if not self.storage:
                raise BagError(path, 'is neither a rosbag2 directory nor a .db3 or .mcap file')
            return
        meta = path / METADATA
        if not meta.exists():
            found = storage_files(path)
            if found:
                raise BagError(path, f'has no {METADATA} (was the recording interrupted?); '
                                     + _reindex_hint(path))
            raise BagError(path, f'is not a rosbag2 directory: no {METADATA} and no .db3 or '
                                 '.mcap file')
        info = load_yaml(path, meta).get('rosbag2_bagfile_information')
        if not isinstance(info, dict):
            raise BagError(path, f'{METADATA} has no rosbag2_bagfile_information')
        self.version = info.get('version', 0)
        self.storage = info.get('storage_identifier', '')
        self.custom_data = dict(info.get('custom_data') or {})
        self.files = [path / Path(str(p)).name for p in info.get('relative_file_paths') or []]
        if not isinstance(self.version, int) or not 1 <= self.version <= 9:
            raise BagError(path, f'{METADATA} has version {self.version!r}; versions 1..9 are '
                                 'readable')
        if missing := [f.name for f in self.files if not f.exists()]:
            raise BagError(path, f'storage file(s) {missing} listed in {METADATA} are missing')
        if self.storage == 'mcap':
            for f in (f for f in self.files if f.suffix == '.mcap'):  # not .mcap.zstd
                with f.open('rb') as fh:
                    if fh.read(8) != MCAP_MAGIC:
                        raise BagError(f, 'is not an MCAP file (bad magic)')
                if not mcap_complete(f):
                    raise BagError(f, 'the MCAP file has no footer (truncated, or its writer was '
                                      'killed); ' + _reindex_hint(path) + ' from its complete '
                                      'chunks')
        if self.storage == 'sqlite3':
            for f in self.files:
                if Path(f'{f}-journal').exists() or Path(f'{f}-wal').exists():
                    raise BagError(f, 'has an interrupted transaction (a -journal/-wal file); '
                                      + _reindex_hint(path))

    def _where(self) -> Path:
        return self.files[0] if len(self.files) == 1 else self.path

    @property
    def duration_ns(self) -> int:
        """Time from the first to the last message."""
        return self.end_ns - self.start_ns

    def offered_qos(self, topic: str) -> list[QosSpec]:
        """The QoS profiles the topic's publishers offered when it was recorded (may be [])."""
        self._topic(topic)
        return [spec for q in self._qos.get(topic, []) if (spec := qos_from_rosbags(q))]

    def _topic(self, topic: str) -> TopicInfo:
        if topic not in self.topics:
            raise BagError(self.path, f'has no topic {topic}; it has {sorted(self.topics)}')
        return self.topics[topic]

    def messages(self, topics: Iterable[str] | None = None, *, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[BagMessage]:
        """(topic, msgtype, timestamp_ns, raw) in timestamp order, from start_ns to before stop_ns.

        All topics when `topics` is None; an unknown topic name raises BagError right away.
        """
        r = self._open_reader()
        if topics is None:
            return self._messages(r, [], start_ns, stop_ns)
        names = list(topics)
        for name in names:
            self._topic(name)
        conns = [c for name in names for c in self._conns[name]]
        return self._messages(r, conns, start_ns, stop_ns) if conns else iter(())

    def _messages(self, r: AnyReader, conns: list, start_ns, stop_ns) -> Iterator[BagMessage]:
        try:
            for conn, stamp, raw in r.messages(conns, start=start_ns, stop=stop_ns):
                yield BagMessage(conn.topic, conn.msgtype, stamp, bytes(raw))
        except GeneratorExit:
            raise
        except Exception as err:  # whatever rosbags, apsw or a decompressor raise on bad data
            raise BagError(self._where(), f'reading messages failed: {type(err).__name__}: '
                                          f'{err}') from err

    def deserialize(self, raw: bytes, msgtype: str):
        """A message object (rclpy's field names) from the bytes `messages` yields.

        Trailing bytes are ignored, as rclpy does: Fast DDS sizes its buffer for worst-case
        alignment (a JointState with empty sequences carries 4 or 8 spare bytes, not always
        zero), which rosbags' strict deserialize_cdr rejects.
        """
        r = self._open_reader()
        store = r.typestore if msgtype in r.typestore.fielddefs else TYPESTORE
        try:
            msgdef = store.get_msgdef(msgtype)
        except (TypesysError, KeyError) as err:
            raise BagError(self.path, f'message type {msgtype!r} is unknown: the bag carries no '
                                      'definition of it and it is no standard ROS 2 Jazzy type'
                           ) from err
        head = bytes(raw[:4])
        if len(raw) < 4 or head[:2] not in (b'\x00\x00', b'\x00\x01'):
            raise BagError(self.path, f'a {msgtype} message is not CDR (encapsulation {head!r})')
        func = msgdef.deserialize_cdr_le if head[1] else msgdef.deserialize_cdr_be
        try:
            message, pos = func(memoryview(raw)[4:], 0, msgdef.cls, store)
        except (SerdeError, struct.error, UnicodeDecodeError, ValueError, IndexError) as err:
            raise BagError(self.path, f'cannot deserialize a {msgtype} message: {err}') from err
        return message

    def _open_reader(self) -> AnyReader:
        if self._reader is None:
            raise BagError(self.path, 'the reader is closed')
        return self._reader

    def close(self) -> None:
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_bag(path: Path | str) -> BagReader:
    """Open a rosbag2 directory (sqlite3 or MCAP, metadata version 1..9) or a single .db3/.mcap."""
    return BagReader(path)


def mcap_complete(file: Path) -> bool:
    """Whether an MCAP file ends with its footer and magic (a killed writer leaves neither)."""
    size = file.stat().st_size
    if size < 8 + 37:
        return False
    with file.open('rb') as f:
        f.seek(-8, os.SEEK_END)
        return f.read(8) == MCAP_MAGIC
