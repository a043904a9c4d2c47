"""Restoring a rosbag2 bag a killed recorder left (`reindex`): the sqlite3 transaction it never
committed is rolled back, a footer-less MCAP is rewritten from its complete chunks, and the
metadata.yaml is rebuilt from what the storage files hold. ROS-free."""
from __future__ import annotations

import sqlite3
import struct
from collections.abc import Iterator
from contextlib import suppress
from dataclasses import dataclass
from pathlib import Path

import yaml
from rosbags.rosbag2 import ReaderError, StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore

from .bags import MCAP_MAGIC, METADATA, PARTIAL, TYPESTORE, BagError, load_yaml, mcap_complete, storage_files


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
    if msgtype in TYPESTORE.fielddefs:
        return TYPESTORE.hash_rihs01(msgtype)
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
        if head != MCAP_MAGIC:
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
    found = storage_files(bag)
    if not found:
        raise BagError(bag, 'holds no .db3 or .mcap storage file')
    if len(found) > 1:
        raise BagError(bag, 'holds both .db3 and .mcap files; which storage is it?')
    storage, files = next(iter(found.items()))
    custom, distro = {}, 'rosbags'
    if (bag / METADATA).exists():
        with suppress(BagError, AttributeError, TypeError):
            info = load_yaml(bag, bag / METADATA)['rosbag2_bagfile_information']
            custom = dict(info.get('custom_data') or {})
            distro = info.get('ros_distro') or distro
    if (bag / PARTIAL).exists():
        custom.update(load_yaml(bag, bag / PARTIAL).get('custom_data') or {})
    stats = []
    for file in files:
        if storage == 'mcap' and not mcap_complete(file):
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
