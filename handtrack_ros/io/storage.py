"""rosbag2 bags written by this package: crash-safe, with chunk checksums.

:class:`BagWriter` writes a rosbag2 directory (metadata version 9, Jazzy) with one ``.mcap``
or ``.db3`` storage file; every bag this package writes uses it
(:func:`handtrack_ros.io.bag.write_session`, the ``bag_record`` node, the ``--recover``
tool). Its interface is that of ``rosbags.rosbag2.Writer`` (open/close or a ``with`` block,
``add_connection``, ``write``), with two additions that rosbags' public API does not offer:

- MCAP chunks carry the CRC-32 of their uncompressed records (the MCAP spec's chunk
  ``uncompressed_crc``; ``rosbags`` writes 0, "not computed"), so that a reader can tell a
  damaged chunk from data (the MCAP records: :mod:`.mcap_io`);
- :meth:`BagWriter.flush` makes everything written so far survive a crash of the writing
  process: for MCAP it closes the pending chunk (with its message index) and flushes the
  file to the OS; for sqlite3 it commits. With ``crash_safe=True`` the sqlite3 database runs
  in WAL mode while recording (a commit appends to ``<name>.db3-wal``, the main file stays
  consistent) and is switched back to a plain rollback-journal database on close.

Message definitions and their RIHS01 hashes come from a ``rosbags`` typestore (its public
``generate_msgdef`` / ``hash_rihs01``); the files have the layout that ``rosbags`` writes
(``rosbags.rosbag2.Reader`` and the ``mcap`` library read them back in the tests; ``ros2
bag`` was not run here).

:func:`sqlite_snapshot` is the reading side: a sqlite3 bag left with a ``-wal`` or hot
``-journal`` file (a recorder that was killed, or one still recording) is copied with those
files into a temporary folder, where sqlite replays the WAL (or rolls back the unfinished
transaction); the copy is a complete database that ``rosbags`` reads. The original files
are never modified.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import shutil
import sqlite3
import tempfile
from typing import Any, Mapping, Sequence

from rosbags.rosbag2 import WriterError
import yaml

from .mcap_io import McapWriter

__all__ = ['BagWriter', 'BagConnection', 'LATCHED_QOS', 'SQLITE_SIDE_FILES', 'qos_dict',
           'sqlite_snapshot', 'sqlite_side_files']

# Files sqlite keeps next to a database while it is open (or after a crash).
SQLITE_SIDE_FILES = ('-wal', '-shm', '-journal')

_INFINITE = {'sec': 9223372036, 'nsec': 854775807}
# A topic written once (the session start): reliable, transient local, keep last 1, in the
# v9 metadata form of an offered QoS profile.
LATCHED_QOS = {'history': 'keep_last', 'depth': 1, 'reliability': 'reliable',
               'durability': 'transient_local', 'deadline': dict(_INFINITE),
               'lifespan': dict(_INFINITE), 'liveliness': 'automatic',
               'liveliness_lease_duration': dict(_INFINITE),
               'avoid_ros_namespace_conventions': False}
_QOS_TIMES = ('deadline', 'lifespan', 'liveliness_lease_duration')
_QOS_NAMES = ('history', 'reliability', 'durability', 'liveliness')

# rosbag2's sqlite3 schema (version 4: message definitions and type hashes, Iron and later)
_SQLITE_SCHEMA = """
CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL,
                      metadata TEXT NOT NULL);
CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                    serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL,
                    type_description_hash TEXT NOT NULL);
CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL,
                                 encoding TEXT NOT NULL,
                                 encoded_message_definition TEXT NOT NULL,
                                 type_description_hash TEXT NOT NULL);
CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
                      timestamp INTEGER NOT NULL, data BLOB NOT NULL);
CREATE INDEX timestamp_idx ON messages (timestamp ASC);
INSERT INTO schema(schema_version, ros_distro) VALUES (4, 'jazzy');
"""


def qos_dict(qos: Any) -> dict[str, Any]:
    """An offered QoS profile in the v9 metadata form, from that form or from an object with
    those attributes (e.g. a QoS profile of a ``rosbags`` reader's connection)."""
    if isinstance(qos, Mapping):
        return {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in qos.items()}
    out: dict[str, Any] = {'depth': int(qos.depth),
                           'avoid_ros_namespace_conventions':
                               bool(qos.avoid_ros_namespace_conventions)}
    for k in _QOS_NAMES:
        v = getattr(qos, k)
        out[k] = str(getattr(v, 'name', v)).lower()
    for k in _QOS_TIMES:
        v = getattr(qos, k)
        out[k] = {'sec': int(v.sec), 'nsec': int(v.nsec)}
    return {k: out[k] for k in ('history', 'depth', 'reliability', 'durability', 'deadline',
                                'lifespan', 'liveliness', 'liveliness_lease_duration',
                                'avoid_ros_namespace_conventions')}


@dataclass(frozen=True, eq=False)
class BagConnection:
    """A topic of a bag being written (what :meth:`BagWriter.add_connection` returns)."""
    id: int
    topic: str
    msgtype: str
    msgdef: str
    digest: str
    serialization_format: str
    offered_qos_profiles: tuple
    owner: Any


def _storage_name(plugin: Any) -> str:
    name = str(getattr(plugin, 'name', plugin)).lower()
    if name not in ('mcap', 'sqlite3'):
        raise WriterError(f'storage {plugin!r}: expected mcap or sqlite3')
    return name


def _dump(data: Any) -> str:
    return yaml.safe_dump(data, default_flow_style=False, sort_keys=False)


class BagWriter:
    """A new rosbag2 directory at ``path`` with one mcap or sqlite3 storage file.

    ``storage_plugin``: ``rosbags.rosbag2.StoragePlugin.MCAP`` / ``SQLITE3`` or the names
    'mcap' / 'sqlite3'. ``crash_safe=True`` (the recorder) puts a sqlite3 database in WAL
    mode while it is written; call :meth:`flush` periodically (e.g. every 0.5 s) so that a
    crash loses at most what came after the last flush. Errors: ``rosbags.rosbag2.WriterError``
    (path exists, bag not open, unknown or duplicate connection) and ``OSError``.
    """

    def __init__(self, path: str | Path, *, version: int = 9, storage_plugin: Any = 'mcap',
                 crash_safe: bool = False) -> None:
        path = Path(path)
        if version != 9:
            raise WriterError(f'rosbag2 metadata version {version}: only 9 (Jazzy) is written')
        if path.exists():
            raise WriterError(f'{path} exists already, not overwriting.')
        self.path = path
        self.version = version
        self.storage = _storage_name(storage_plugin)
        self.crash_safe = crash_safe
        self.connections: list[BagConnection] = []
        self._counts: dict[int, int] = {}
        self._types: dict[str, int] = {}      # msgtype -> MCAP schema id
        self._mcap: McapWriter | None = None
        self._db: sqlite3.Connection | None = None
        self._cursor: Any = None
        self._open = False
        self.min_ns = 2**63 - 1
        self.max_ns = 0

    @property
    def file(self) -> Path:
        """The storage file."""
        return self.path / f'{self.path.name}.{"mcap" if self.storage == "mcap" else "db3"}'

    def open(self) -> None:
        """Create the directory and the storage file."""
        try:
            self.path.mkdir(mode=0o755, parents=True)
        except FileExistsError:
            raise WriterError(f'{self.path} exists already, not overwriting.') from None
        if self.storage == 'mcap':
            self._mcap = McapWriter(self.file)
        else:
            self._db = sqlite3.connect(f'file:{self.file}', uri=True)
            self._db.executescript(_SQLITE_SCHEMA)
            if self.crash_safe:
                self._db.commit()
                self._db.execute('PRAGMA journal_mode=WAL')
                self._db.execute('PRAGMA synchronous=NORMAL')
            self._cursor = self._db.cursor()
        self._open = True

    def add_connection(self, topic: str, msgtype: str, *, typestore: Any = None,
                       msgdef: str | None = None, rihs01: str | None = None,
                       serialization_format: str = 'cdr',
                       offered_qos_profiles: Sequence[Any] = ()) -> BagConnection:
        """A new topic; its definition and hash from ``typestore`` (a ``rosbags`` typestore)
        or given as ``msgdef`` + ``rihs01``. ``offered_qos_profiles``: v9 metadata dicts
        (e.g. :data:`LATCHED_QOS`) or QoS objects with those attributes."""
        if not self._open:
            raise WriterError('Bag was not opened.')
        if msgdef is None or rihs01 is None:
            if typestore is None:
                raise WriterError('Cannot determine message definition. Use either the '
                                  'typestore or msgdef+rihs01 arguments.')
            msgdef = typestore.generate_msgdef(msgtype, ros_version=2)[0]
            rihs01 = typestore.hash_rihs01(msgtype)
        qos = tuple(qos_dict(q) for q in offered_qos_profiles)
        for c in self.connections:
            if (c.topic, c.msgtype, c.serialization_format, c.offered_qos_profiles) == (
                    topic, msgtype, serialization_format, qos):
                raise WriterError(f'Connection can only be added once: {topic} ({msgtype}).')
        conn = BagConnection(len(self.connections) + 1, topic, msgtype, msgdef, rihs01,
                             serialization_format, qos, self)
        encoding = 'ros2idl' if msgdef.startswith('=' * 80 + '\nIDL: ') else 'ros2msg'
        qos_text = _dump([dict(q) for q in qos]).strip()
        if self._mcap is not None:
            sid = self._types.get(msgtype)
            if sid is None:
                sid = self._types[msgtype] = self._mcap.add_schema(msgtype, encoding, msgdef)
            cid = self._mcap.add_channel(topic, sid, serialization_format,
                                         {'offered_qos_profiles': qos_text})
            assert cid == conn.id
        else:
            if msgtype not in self._types:
                self._types[msgtype] = 0
                self._cursor.execute(
                    'INSERT INTO message_definitions (topic_type, encoding, '
                    'encoded_message_definition, type_description_hash) VALUES(?, ?, ?, ?)',
                    (msgtype, encoding, msgdef, rihs01))
            self._cursor.execute('INSERT INTO topics VALUES(?, ?, ?, ?, ?, ?)',
                                 (conn.id, topic, msgtype, serialization_format, qos_text,
                                  rihs01))
        self.connections.append(conn)
        self._counts[conn.id] = 0
        return conn

    def write(self, connection: BagConnection, timestamp: int, data: bytes | memoryview
              ) -> None:
        """One serialised message at ``timestamp`` (int ns)."""
        if connection.owner is not self or not self._open:
            raise WriterError('Bag was not opened.' if not self._open else
                              f'Tried to write to unknown connection {connection.topic!r}.')
        if self._mcap is not None:
            self._mcap.write(connection.id, timestamp, data)
        else:
            self._cursor.execute(
                'INSERT INTO messages (topic_id, timestamp, data) VALUES(?, ?, ?)',
                (connection.id, timestamp, data))
        self._counts[connection.id] += 1
        if timestamp < self.min_ns:
            self.min_ns = timestamp
        if timestamp > self.max_ns:
            self.max_ns = timestamp

    def flush(self) -> None:
        """Make what was written so far readable after a crash of this process."""
        if self._mcap is not None:
            self._mcap.flush()
        elif self._db is not None:
            self._db.commit()

    def _metadata(self) -> dict[str, Any]:
        count = sum(self._counts.values())
        start = self.min_ns if count else 0
        duration = max(0, self.max_ns - self.min_ns) if count else 0
        return {
            'version': self.version,
            'storage_identifier': self.storage,
            'relative_file_paths': [self.file.name],
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': c.topic, 'type': c.msgtype,
                                    'serialization_format': c.serialization_format,
                                    'offered_qos_profiles': [dict(q)
                                                             for q in c.offered_qos_profiles],
                                    'type_description_hash': c.digest},
                 'message_count': self._counts[c.id]}
                for c in self.connections],
            'compression_format': '',
            'compression_mode': '',
            'files': [{'path': self.file.name, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration}, 'message_count': count}],
            'custom_data': None,
            'ros_distro': 'jazzy',
        }

    def close(self) -> None:
        """Finish the storage file and write ``metadata.yaml``."""
        if not self._open:
            raise WriterError('Bag was not opened.')
        info = self._metadata()
        inner = _dump(info).strip()
        if self._mcap is not None:
            self._mcap.close({'rosbag2': {'serialized_metadata': inner}})
            self._mcap = None
        else:
            db = self._db
            assert db is not None
            self._cursor.execute('INSERT INTO metadata(metadata_version, metadata) '
                                 'VALUES(?, ?)', (self.version, inner))
            db.commit()
            db.execute('PRAGMA optimize')
            if self.crash_safe:
                db.execute('PRAGMA journal_mode=DELETE')
            db.close()
            self._db = None
        self._open = False
        meta = self.path / 'metadata.yaml'
        tmp = meta.with_suffix('.yaml.tmp')
        tmp.write_text(_dump({'rosbag2_bagfile_information': info}), 'utf-8')
        tmp.replace(meta)

    def abort(self) -> None:
        """Close the storage file without its index and without ``metadata.yaml``."""
        self._open = False
        if self._mcap is not None:
            mcap, self._mcap = self._mcap, None
            mcap.abort()
        if self._db is not None:
            db, self._db = self._db, None
            try:
                db.rollback()
            finally:
                db.close()

    def __enter__(self) -> 'BagWriter':
        self.open()
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        if exc_type is None:
            try:
                self.close()
            except BaseException:
                self.abort()
                raise
        else:
            self.abort()


def sqlite_side_files(db: Path) -> list[Path]:
    """The non-empty ``-wal`` / ``-journal`` files next to a database (an unclosed one)."""
    out = []
    for suffix in ('-wal', '-journal'):
        p = db.with_name(db.name + suffix)
        if p.is_file() and p.stat().st_size > 0:
            out.append(p)
    return out


def sqlite_snapshot(db: Path) -> tuple[Path, tempfile.TemporaryDirectory]:
    """A complete copy of an unclosed sqlite3 database: (copied .db3, its temp folder).

    The database and its ``-wal`` / ``-journal`` are copied; opening the copy makes sqlite
    replay the committed WAL frames (or roll back the hot journal's transaction), and the
    copy is then checkpointed into a plain database file. Raises ``sqlite3.Error`` or
    ``OSError`` when the copy does not open.
    """
    tmp = tempfile.TemporaryDirectory(prefix='handtrack_bag_')
    try:
        dst = Path(tmp.name) / db.name
        shutil.copyfile(db, dst)
        for suffix in ('-wal', '-journal'):
            side = db.with_name(db.name + suffix)
            if side.is_file():
                shutil.copyfile(side, dst.with_name(dst.name + suffix))
        conn = sqlite3.connect(f'file:{dst}', uri=True)
        try:
            conn.execute('SELECT count(*) FROM sqlite_master').fetchone()
            conn.execute('PRAGMA wal_checkpoint(TRUNCATE)')
            conn.execute('PRAGMA journal_mode=DELETE')
        finally:
            conn.close()
    except BaseException:
        tmp.cleanup()
        raise
    return dst, tmp
