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
bag directory until close() (storage and custom_data, plain YAML). After a crash, `reindex(path)`
rebuilds metadata.yaml from the storage files, as `ros2 bag reindex` does: for sqlite3 it lets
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
from dataclasses import dataclass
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
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg
from rosbags.typesys import get_typestore

from .contract import Durability, QosSpec, Reliability

STORAGES = {'sqlite3': StoragePlugin.SQLITE3, 'mcap': StoragePlugin.MCAP}
PARTIAL = 'recording.partial.yaml'  # present while a BagWriter is open (or after it was killed)
METADATA = 'metadata.yaml'
_SUFFIX = {'sqlite3': '.db3', 'mcap': '.mcap'}
_MCAP_MAGIC = b'\x89MCAP0\r\n'
_INFINITE = QosTime(9223372036, 854775807)  # rmw's infinite duration, as Jazzy's metadata has it
_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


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
                name, msgtype, typestore=_TYPESTORE,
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

def _storage_files(path: Path) -> dict[str, list[Path]]:
    return {name: sorted(path.glob(f'*{suffix}')) for name, suffix in _SUFFIX.items()
            if any(path.glob(f'*{suffix}'))}


def _reindex_hint(path: Path) -> str:
    return f'run `ros2 run taksie_demos reindex {path}` to rebuild it'


def _load_yaml(path: Path, file: Path) -> dict:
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
            self._reader = AnyReader([self.path], default_typestore=_TYPESTORE)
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
            found = _storage_files(path)
            if found:
                raise BagError(path, f'has no {METADATA} (was the recording interrupted?); '
                                     + _reindex_hint(path))
            raise BagError(path, f'is not a rosbag2 directory: no {METADATA} and no .db3 or '
                                 '.mcap file')
        info = _load_yaml(path, meta).get('rosbag2_bagfile_information')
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
                    if fh.read(8) != _MCAP_MAGIC:
                        raise BagError(f, 'is not an MCAP file (bad magic)')
                if not _mcap_complete(f):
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
        store = r.typestore if msgtype in r.typestore.fielddefs else _TYPESTORE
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


# --- reindex ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Topic:
    name: str
    msgtype: str
    serialization_format: str
    qos: tuple
    digest: str


@dataclass
class _FileStats:
    path: Path
    topics: dict  # name -> (_Topic, count)
    start_ns: int
    end_ns: int
    count: int


def _sqlite_stats(bag: Path, db: Path) -> _FileStats:
    try:
        # Read-write, so that SQLite rolls back a transaction a killed writer left (hot journal).
        con = sqlite3.connect(f'file:{db}?mode=rw', uri=True)
    except sqlite3.Error as err:
        raise BagError(db, f'cannot open the database: {err}') from err
    try:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if not {'messages', 'topics'} <= tables:
            raise BagError(db, 'is not a rosbag2 database (no messages/topics tables)')
        check = con.execute('PRAGMA quick_check').fetchone()[0]
        if check != 'ok':
            raise BagError(db, f'the database is corrupt: {check}')
        cols = {r[1] for r in con.execute('PRAGMA table_info(topics)')}
        qos_col = 'offered_qos_profiles' if 'offered_qos_profiles' in cols else "''"
        hash_col = 'type_description_hash' if 'type_description_hash' in cols else "''"
        counts = dict(con.execute('SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id'))
        topics = {}
        for tid, name, msgtype, fmt, qos, digest in con.execute(
                f'SELECT id, name, type, serialization_format, {qos_col}, {hash_col} FROM topics '
                'ORDER BY id'):
            topic = _Topic(name, msgtype, fmt, tuple(parse_qos(qos or [])), digest or '')
            topics[name] = (topic, counts.get(tid, 0))
        lo, hi, n = con.execute('SELECT MIN(timestamp), MAX(timestamp), COUNT(*) '
                                'FROM messages').fetchone()
        _drop_stale_journal(con, db)
    except sqlite3.Error as err:
        raise BagError(db, f'cannot read the database: {err}') from err
    except ReaderError as err:
        raise BagError(db, f'bad offered_qos_profiles: {err}') from err
    finally:
        con.close()
    return _FileStats(db, topics, lo or 0, hi or 0, n)


def _drop_stale_journal(con: sqlite3.Connection, db: Path) -> None:
    """A killed writer leaves a -journal: SQLite rolled it back on our first read if it was hot;
    one still there is not (its header was never synced) and only makes readers refuse the bag."""
    journal = Path(f'{db}-journal')
    if not journal.exists():
        return
    try:
        con.execute('BEGIN IMMEDIATE')  # fails while a live writer holds the database
    except sqlite3.OperationalError as err:
        raise BagError(db, f'is being written by another process ({err}); reindex it after the '
                           'recording has ended') from err
    try:
        journal.unlink(missing_ok=True)
    finally:
        con.rollback()


def _rihs01(msgtype: str, msgdef: str, encoding: str) -> str:
    if msgtype in _TYPESTORE.fielddefs:
        return _TYPESTORE.hash_rihs01(msgtype)
    store = get_typestore(Stores.EMPTY)
    if encoding == 'ros2idl':
        sep = '=' * 80 + '\n'
        parts = msgdef.split(sep)[1:] if msgdef.startswith(sep + 'IDL: ') else [None, msgdef]
        for part in parts:
            if part:
                store.register(get_types_from_idl(part.split('\n', 1)[1] if part.startswith(
                    'IDL: ') else part))
    else:
        store.register(get_types_from_msg(msgdef, msgtype))
    return store.hash_rihs01(msgtype)


def _mcap_complete(file: Path) -> bool:
    size = file.stat().st_size
    if size < 8 + 37:
        return False
    with file.open('rb') as f:
        f.seek(-8, os.SEEK_END)
        return f.read(8) == _MCAP_MAGIC


def _mcap_scan(file: Path) -> Iterator[tuple[str, object]]:
    """Records of an MCAP file whose summary and footer are missing: ('schema', (id, name, enc,
    data)), ('channel', (id, schema_id, topic, encoding, metadata dict)), ('message', (channel_id,
    log_time, data)), up to the first truncated or damaged record; complete chunks only (the
    `mcap` package's stream reader yields a chunk's records once the whole chunk has been read and
    its CRC checked)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, DataEnd, Message, Schema
    from mcap.stream_reader import StreamReader
    with file.open('rb') as f:
        head = f.read(8)
        if not head:
            raise BagError(file, 'is empty (its writer was killed before writing anything): '
                                 'nothing can be recovered')
        if head != _MCAP_MAGIC:
            raise BagError(file, 'is not an MCAP file (bad magic)')
        f.seek(0)
        reader = StreamReader(f, validate_crcs=True, record_size_limit=file.stat().st_size)
        try:
            for record in reader.records:
                if isinstance(record, DataEnd):  # the data section is complete
                    return
                if isinstance(record, Schema):
                    yield 'schema', (record.id, record.name, record.encoding, record.data.decode())
                elif isinstance(record, Channel):
                    yield 'channel', (record.id, record.schema_id, record.topic, record.message_encoding,
                                      record.metadata)
                elif isinstance(record, Message):
                    yield 'message', (record.channel_id, record.log_time, record.data)
        except (McapError, struct.error, UnicodeDecodeError, ValueError, EOFError):
            return  # the record the writer was in the middle of, or a damaged chunk


def _mcap_recover(bag: Path, file: Path) -> None:
    """Rewrite the complete chunks of a footer-less MCAP into an indexed one (same name)."""
    schemas, channels, conns = {}, {}, {}
    tmpdir = bag / '.reindex'
    if tmpdir.exists():
        for p in tmpdir.iterdir():
            p.unlink()
        tmpdir.rmdir()
    writer = Writer(tmpdir, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    count = 0
    try:
        for kind, item in _mcap_scan(file):
            if kind == 'schema':
                schemas[item[0]] = item
            elif kind == 'channel':
                channels[item[0]] = item
            elif item[0] in channels:
                cid = item[0]
                if cid not in conns:
                    _, sid, topic, enc, meta = channels[cid]
                    if sid not in schemas:
                        raise BagError(file, f'channel {topic} has no schema record')
                    _, msgtype, fmt, msgdef = schemas[sid]
                    try:
                        digest = _rihs01(msgtype, msgdef, fmt)
                    except (TypesysError, KeyError, ValueError) as err:
                        raise BagError(file, f'the message definition of {msgtype} does not '
                                             f'parse: {err}') from err
                    conns[cid] = writer.add_connection(
                        topic, msgtype, msgdef=msgdef, rihs01=digest, serialization_format=enc,
                        offered_qos_profiles=_channel_qos(meta))
                writer.write(conns[cid], item[1], item[2])
                count += 1
    except BaseException:
        writer.abort()
        raise
    if not count:
        writer.abort()
        for p in tmpdir.iterdir():
            p.unlink()
        tmpdir.rmdir()
        raise BagError(file, 'holds no complete chunk (killed before its first flush?): nothing '
                             'can be recovered')
    writer.close()
    file.replace(file.with_name(file.name + '.interrupted'))
    (tmpdir / f'{tmpdir.name}.mcap').replace(file)
    for p in tmpdir.iterdir():
        p.unlink()
    tmpdir.rmdir()


def _channel_qos(meta: dict) -> list:
    try:
        return parse_qos(meta.get('offered_qos_profiles', ''))
    except (ReaderError, ValueError, TypeError):
        return []


def _mcap_stats(bag: Path, file: Path) -> _FileStats:
    from rosbags.rosbag2.storage_mcap import McapReader
    reader = McapReader(file)
    try:
        reader.open()
    except (ReaderError, OSError, struct.error, ValueError, TypeError) as err:
        raise BagError(file, f'cannot read the MCAP file: {err}') from err
    try:
        topics = {}
        for c in reader.connections:
            digest = ''
            with suppress(TypesysError, KeyError, ValueError):
                digest = _rihs01(c.msgtype, c.msgdef.data,
                                 'ros2idl' if c.msgdef.format.name == 'IDL' else 'ros2msg')
            topics[c.topic] = (_Topic(c.topic, c.msgtype, c.ext.serialization_format,
                                      tuple(c.ext.offered_qos_profiles), digest), c.msgcount)
        md = reader.metadata
        n = md.message_count
        return _FileStats(file, topics, md.start_time if n else 0, md.end_time - 1 if n else 0, n)
    finally:
        reader.close()


def reindex(path: Path | str) -> Path:
    """Rebuild `path/metadata.yaml` from the bag's storage files (as `ros2 bag reindex` does).

    For a bag whose writer was killed: sqlite3 keeps every committed message; an MCAP file
    without footer is rewritten from its complete chunks (the original is kept as
    `.mcap.interrupted`). custom_data comes from recording.partial.yaml or the old metadata.yaml.
    Returns the metadata file's path.
    """
    bag = Path(path)
    if not bag.is_dir():
        raise BagError(bag, 'does not exist' if not bag.exists() else 'is not a directory')
    found = _storage_files(bag)
    if not found:
        raise BagError(bag, 'holds no .db3 or .mcap storage file')
    if len(found) > 1:
        raise BagError(bag, 'holds both .db3 and .mcap files; which storage is it?')
    storage, files = next(iter(found.items()))
    custom, distro = {}, 'rosbags'
    if (bag / METADATA).exists():
        with suppress(BagError, AttributeError, TypeError):
            info = _load_yaml(bag, bag / METADATA)['rosbag2_bagfile_information']
            custom = dict(info.get('custom_data') or {})
            distro = info.get('ros_distro') or distro
    if (bag / PARTIAL).exists():
        custom.update(_load_yaml(bag, bag / PARTIAL).get('custom_data') or {})
    stats = []
    for file in files:
        if storage == 'mcap' and not _mcap_complete(file):
            _mcap_recover(bag, file)
        stats.append(_sqlite_stats(bag, file) if storage == 'sqlite3' else _mcap_stats(bag, file))

    topics: dict[str, list] = {}
    for st in stats:
        for name, (topic, n) in st.topics.items():
            if name in topics:
                topics[name][1] += n
            else:
                topics[name] = [topic, n]
    nonempty = [s for s in stats if s.count]
    start = min((s.start_ns for s in nonempty), default=0)
    end = max((s.end_ns for s in nonempty), default=0)
    count = sum(s.count for s in stats)
    info = {
        'version': 9,
        'storage_identifier': storage,
        'relative_file_paths': [s.path.name for s in stats],
        'duration': {'nanoseconds': end - start},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': t.name, 'type': t.msgtype,
                                'serialization_format': t.serialization_format,
                                'offered_qos_profiles': dump_qos_v9(list(t.qos)),
                                'type_description_hash': t.digest},
             'message_count': n}
            for t, n in topics.values()],
        'compression_format': '',
        'compression_mode': '',
        'files': [{'path': s.path.name,
                   'starting_time': {'nanoseconds_since_epoch': s.start_ns},
                   'duration': {'nanoseconds': s.end_ns - s.start_ns},
                   'message_count': s.count} for s in stats],
        'custom_data': custom or None,
        'ros_distro': distro,
    }
    meta = bag / METADATA
    tmp = bag / (METADATA + '.tmp')
    tmp.write_text(yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False))
    tmp.replace(meta)
    with suppress(FileNotFoundError):
        (bag / PARTIAL).unlink()
    return meta
