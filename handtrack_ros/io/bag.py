"""Self-describing rosbag2 sessions: :class:`Session` <-> rosbag2 (mcap or sqlite3).

A bag written by :func:`write_session` holds the raw IMU streams on the driver's topics
(REP 145: ``<seg>/imu/data_raw``, ``<seg>/imu/mag``), ground truth on ``truth/*`` and the
session metadata as handtrack_ros messages on ``session/*``, with every message definition
embedded. :func:`read_session` turns such a bag back into the same Session, and also reads a
bag recorded from the live driver with only the raw topics (then the subject must be given).
Topics, types and error behaviour: docs/bags.md.

Time: every stamp is ``start_time_ns + round(t * 1e9)`` (int ns). Reading gives
``t = (stamp - start_time_ns) / 1e9``, so ``t`` round-trips exactly when it is a multiple of
1 ns as float64 (e.g. ``np.arange(n) / 100``) and otherwise to within 0.5 ns (use
:func:`quantise_time`). IMU, mag and truth values are stored as float64 and round-trip
bit-exactly.
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
import re
import shutil
import sqlite3
import struct
from typing import Any, Iterator, Mapping

import numpy as np
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, WriterError
from rosbags.serde import SerdeError
from rosbags.typesys import get_types_from_msg, get_typestore, Stores, TypesysError

from . import convert
from .mcap_fast import FastPathUnavailable, iter_messages, read_topics
from .mcap_io import ChunkError
from .mcap_recover import recover_mcap
from .msgs import (ANNOTATIONS, CUSTOM_TYPES, INFO, INITIAL_POSE, LAYOUT, layouts, OPTICAL,
                   poses_to_values, SUBJECT, typestore, values_to_poses)
from .storage import (BagWriter, LATCHED_QOS, SQLITE_SIDE_FILES, sqlite_side_files,
                      sqlite_snapshot)
from ..core.model import (CONTACT_POINTS, DOF_NAMES, FINGERS, HandModel, SEGMENTS,
                          SubjectError)
from ..core.session import GroundTruth, ImuStreams, Session

try:  # rosbags' sqlite3 storage uses apsw
    import apsw
    _APSW_ERRORS: tuple[type[BaseException], ...] = (apsw.Error,)
except ImportError:  # pragma: no cover - rosbags without apsw
    _APSW_ERRORS = ()

__all__ = [
    'BagError', 'NotABagError', 'BagCorruptError', 'BagContentError', 'BagExistsError',
    'write_session', 'read_session', 'bag_info', 'BagMessages', 'check_replaceable',
    'quantise_time', 'imu_topic', 'mag_topic', 'TRUTH_TOPICS', 'SESSION_TOPICS', 'STORAGES',
]

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
BAG_VERSION = 9   # rosbag2 metadata version written (Jazzy)

SESSION_TOPICS = {
    'subject': 'session/subject', 'layout': 'session/layout',
    'initial_pose': 'session/initial_pose', 'annotations': 'session/annotations',
    'info': 'session/info', 'optical': 'session/optical',
}
_SESSION_TYPES = {'subject': SUBJECT, 'layout': LAYOUT, 'initial_pose': INITIAL_POSE,
                  'annotations': ANNOTATIONS, 'info': INFO, 'optical': OPTICAL}
TRUTH_TOPICS = {
    'segment_poses': 'truth/segment_poses', 'fingertips': 'truth/fingertips',
    'contacts': 'truth/contacts', 'joint_states': 'truth/joint_states',
    'wcs_pose': 'truth/wcs_pose',
}
_STREAM_RE = re.compile(
    r'^/?(?:(?P<ns>.*)/)?(?:(?P<seg>forearm|hand|f[1-5][pmd])/imu/(?P<kind>data_raw|mag)'
    r'|(?P<group>session|truth)/(?P<name>[a-z_]+))$')
_SEG_BY_LOWER = {s.lower(): s for s in SEGMENTS}
# session/* are written once at the session start with LATCHED_QOS (transient local), so
# that a player that offers them again (bag_play does for the standard types) latches them
# for late subscribers.
_BLOCK_ROWS = 2000   # rows encoded and written per block (bounds memory on long sessions)
_MAX_LISTED = 10     # gaps etc. listed one by one in the warnings before summarising
# Exceptions that rosbags (and its storage back ends) raise on unreadable input.
_READ_ERRORS = (ReaderError, SerdeError, TypesysError, OSError, EOFError, ValueError,
                KeyError, IndexError, TypeError, struct.error, AssertionError,
                ArithmeticError) + _APSW_ERRORS


class BagError(Exception):
    """A bag cannot be written or read; the message names the path and what failed."""

    def __init__(self, path: str | Path, what: str) -> None:
        what = ' '.join(str(what).split())   # one line, whatever the cause's text
        super().__init__(f'{path}: {what}')
        self.path = Path(path)
        self.what = what


class NotABagError(BagError):
    """The path does not exist or is not a rosbag2 directory / .mcap / .db3 file."""


class BagCorruptError(BagError):
    """The bag's files are truncated or damaged and nothing usable could be recovered."""


class BagContentError(BagError):
    """The bag is readable but does not hold a usable session (no IMU topics, no subject,
    ambiguous namespaces, or warnings with ``strict=True``)."""


class BagExistsError(BagError):
    """The output path exists and ``overwrite`` was not given (or it is not a bag)."""


def imu_topic(seg: str, namespace: str = '') -> str:
    """Relative topic of a segment's raw IMU data, e.g. 'f2p/imu/data_raw'."""
    return _ns_join(namespace, f'{seg.lower()}/imu/data_raw')


def mag_topic(seg: str, namespace: str = '') -> str:
    return _ns_join(namespace, f'{seg.lower()}/imu/mag')


def _ns_join(ns: str, rel: str) -> str:
    ns = ns.strip('/')
    return f'{ns}/{rel}' if ns else rel


def quantise_time(t: np.ndarray) -> np.ndarray:
    """The sample times as a bag stores them (1 ns grid): what :func:`read_session` returns."""
    t = np.asarray(t, dtype=np.float64)
    return np.round(t * 1e9).astype(np.int64) / 1e9


# ====================================================================== writing
def write_session(session: Session, path: str | Path, storage: str = 'mcap',
                  overwrite: bool = False) -> Path:
    """Write a Session as a rosbag2 directory at ``path`` (mcap or sqlite3 storage).

    ``session.meta['start_time_ns']`` (int, ns since the epoch) is the absolute time of
    session t = 0 (default 0). Raises :class:`BagExistsError` if ``path`` exists (with
    ``overwrite=True`` an existing rosbag2 directory is replaced), :class:`SubjectError` for
    an invalid subject, :class:`BagError` for anything that cannot be stored. Returns the path.
    """
    path = Path(path)
    if storage not in STORAGES:
        raise ValueError(f'storage: expected one of {sorted(STORAGES)}, got {storage!r}')
    subject = convert.normalise_subject(session.subject)
    imu = session.imu
    n = len(imu)
    start_ns = _start_time_ns(session.meta, path)
    stamps = _stamps(imu.t, start_ns, path)
    ts = typestore()
    try:
        info_msg = convert.info_to_msg(ts, session.meta, start_ns)
    except convert.MetaError as exc:
        raise BagError(path, str(exc)) from None
    truth = _truth_columns(session.truth, n, path) if session.truth is not None else None
    _prepare_target(path, overwrite)

    present = np.asarray(imu.present, dtype=bool)
    mag_ok = present & np.isfinite(imu.mag).all(axis=2)
    seg_present = present.any(axis=0)
    rate = imu.rate if n >= 2 else 0.0
    mag_rate = _mag_rate(imu.t, mag_ok) if n >= 2 else 0.0
    first_ns = int(stamps[0]) if n else start_ns
    session_msgs = {
        'info': info_msg,
        'subject': convert.subject_to_msg(ts, subject),
        'layout': convert.layout_to_msg(ts, seg_present, present.sum(axis=0),
                                        mag_ok.sum(axis=0), n, rate, mag_rate),
        'initial_pose': convert.initial_pose_to_msg(ts, session.initial_pose),
        'annotations': convert.annotations_to_msg(ts, session.annotations),
        'optical': convert.optical_to_msg(ts, session.optical),
    }
    try:
        with BagWriter(path, version=BAG_VERSION, storage_plugin=STORAGES[storage]) as writer:
            for key, msg in session_msgs.items():
                conn = writer.add_connection(SESSION_TOPICS[key], _SESSION_TYPES[key],
                                             typestore=ts,
                                             offered_qos_profiles=[LATCHED_QOS])
                writer.write(conn, first_ns, ts.serialize_cdr(msg, _SESSION_TYPES[key]))
            streams = _stream_plan(writer, ts, seg_present, mag_ok.any(axis=0), truth)
            for a in range(0, n, _BLOCK_ROWS):
                b = min(n, a + _BLOCK_ROWS)
                _write_block(writer, streams, stamps[a:b], imu, present[a:b], mag_ok[a:b],
                             a, truth)
    except (WriterError, OSError) as exc:
        shutil.rmtree(path, ignore_errors=True)
        raise BagError(path, f'writing failed: {exc}') from exc
    except BaseException:
        shutil.rmtree(path, ignore_errors=True)
        raise
    return path


def _mag_rate(t: np.ndarray, mag_ok: np.ndarray) -> float:
    """Magnetometer rate from the rows where a present segment has a mag sample (absent
    cells hold zeros, which ImuStreams.mag_rate would count as samples)."""
    rows = np.flatnonzero(mag_ok.any(axis=1))
    if len(rows) < 2:
        return 0.0
    return float(1.0 / np.median(np.diff(np.asarray(t, dtype=np.float64)[rows])))


def _start_time_ns(meta: Mapping[str, Any], path: Path) -> int:
    value = meta.get('start_time_ns', 0)
    try:
        start = int(value)
    except (TypeError, ValueError):
        raise BagError(path, f"meta['start_time_ns']: expected int ns, got {value!r}") from None
    if start != value or start < 0:
        raise BagError(path, f"meta['start_time_ns']: expected a non-negative int, got {value!r}")
    return start


def _stamps(t: np.ndarray, start_ns: int, path: Path) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        raise BagError(path, 'imu.t: non-finite sample times')
    stamps = np.round(t * 1e9).astype(np.int64) + np.int64(start_ns)
    if len(t) and stamps[0] < 0:
        raise BagError(path, f'imu.t: first sample at {t[0]} s is before the epoch; '
                             "set meta['start_time_ns']")
    if len(t) > 1 and not np.all(np.diff(stamps) > 0):
        raise BagError(path, 'imu.t: sample times closer than 1 ns cannot be stored')
    return stamps


def _prepare_target(path: Path, overwrite: bool) -> None:
    if not path.exists() and not path.is_symlink():
        path.parent.mkdir(parents=True, exist_ok=True)
        return
    if not overwrite:
        raise BagExistsError(path, 'exists already (pass overwrite=True to replace a bag)')
    check_replaceable(path)
    shutil.rmtree(path)


def is_bag_file(name: str) -> bool:
    """Whether a file name is one a rosbag2 directory of this package can hold: the
    metadata, storage files and sqlite's side files."""
    if name == 'metadata.yaml' or name.endswith(('.mcap', '.db3')):
        return True
    return any(name.endswith('.db3' + side) for side in SQLITE_SIDE_FILES)


def check_replaceable(path: Path) -> None:
    """Raise :class:`BagExistsError` unless ``path`` is a folder that this package could
    have written as a bag (``metadata.yaml`` and storage files, nothing else, or empty)."""
    if path.is_symlink() or not path.is_dir():
        raise BagExistsError(path, 'exists and is not a rosbag2 directory; not replacing it')
    entries = sorted(path.iterdir())
    for entry in entries:
        if entry.is_symlink() or not entry.is_file() or not is_bag_file(entry.name):
            kind = 'folder' if entry.is_dir() and not entry.is_symlink() else 'file'
            raise BagExistsError(path, f'is not a rosbag2 directory of this package: it holds '
                                       f'the {kind} {entry.name!r}; not replacing it')
    if entries and not any(e.name == 'metadata.yaml' or e.name.endswith(('.mcap', '.db3'))
                           for e in entries):
        raise BagExistsError(path, 'is not a rosbag2 directory: no metadata.yaml or storage '
                                   'file; not replacing it')


@dataclass
class _Stream:
    topic: str
    conn: Any
    layout: Any


def _stream_plan(writer: BagWriter, ts: Any, seg_present: np.ndarray, seg_mag: np.ndarray,
                 truth: dict[str, np.ndarray] | None) -> dict[str, _Stream]:
    lay = layouts()
    plan: dict[str, _Stream] = {}

    def add(key: str, topic: str) -> None:
        layout = lay[topic]
        plan[key] = _Stream(topic, writer.add_connection(topic, layout.msgtype, typestore=ts),
                            layout)

    for j, seg in enumerate(SEGMENTS):
        if seg_present[j]:
            add(f'imu:{j}', imu_topic(seg))
        if seg_mag[j]:
            add(f'mag:{j}', mag_topic(seg))
    if truth is not None:
        for key, topic in TRUTH_TOPICS.items():
            add(f'truth:{key}', topic)
    return plan


def _truth_columns(truth: GroundTruth, n: int, path: Path) -> dict[str, np.ndarray]:
    shapes = {'seg_quat': (n, len(SEGMENTS), 4), 'seg_pos': (n, len(SEGMENTS), 3),
              'fingertips': (n, len(FINGERS), 3),
              'contacts': (n, len(FINGERS), len(CONTACT_POINTS), 3),
              'joint_angles': (n, len(DOF_NAMES)), 'wcs_quat': (n, 4), 'wcs_pos': (n, 3)}
    arrs = {}
    for name, shape in shapes.items():
        a = np.asarray(getattr(truth, name), dtype=np.float64)
        if a.shape != shape:
            raise BagError(path, f'truth.{name}: expected shape {shape}, got {a.shape}')
        arrs[name] = a
    return {
        'segment_poses': poses_to_values(arrs['seg_pos'], arrs['seg_quat']).reshape(n, -1),
        'fingertips': poses_to_values(arrs['fingertips'], None).reshape(n, -1),
        'contacts': poses_to_values(arrs['contacts'].reshape(n, -1, 3), None).reshape(n, -1),
        'joint_states': arrs['joint_angles'],
        'wcs_pose': poses_to_values(arrs['wcs_pos'][:, None, :],
                                    arrs['wcs_quat'][:, None, :]).reshape(n, -1),
    }


_TRUTH_FIELD = {'segment_poses': 'poses', 'fingertips': 'poses', 'contacts': 'poses',
                'joint_states': 'position', 'wcs_pose': 'poses'}


def _write_block(writer: BagWriter, streams: dict[str, _Stream], stamps: np.ndarray,
                 imu: ImuStreams, present: np.ndarray, mag_ok: np.ndarray, a: int,
                 truth: dict[str, np.ndarray] | None) -> None:
    """Encode rows [a, a + len(stamps)) of every stream and write them in time order."""
    b = a + len(stamps)
    bufs: list[memoryview] = []
    conns: list[Any] = []
    lengths: list[int] = []
    keys_t: list[np.ndarray] = []
    keys_c: list[np.ndarray] = []
    keys_i: list[np.ndarray] = []

    def add(stream: _Stream, rows_stamps: np.ndarray, rows: np.ndarray) -> None:
        if not len(rows):
            return
        c = len(conns)
        conns.append(stream.conn)
        lengths.append(rows.shape[1])
        bufs.append(memoryview(rows.tobytes()))
        keys_t.append(rows_stamps)
        keys_c.append(np.full(len(rows), c, dtype=np.int64))
        keys_i.append(np.arange(len(rows), dtype=np.int64))

    for j in range(len(SEGMENTS)):
        if (s := streams.get(f'imu:{j}')) is not None:
            m = present[:, j]
            add(s, stamps[m], s.layout.encode(stamps[m], gyr=imu.gyr[a:b, j][m],
                                              acc=imu.acc[a:b, j][m]))
        if (s := streams.get(f'mag:{j}')) is not None:
            m = mag_ok[:, j]
            add(s, stamps[m], s.layout.encode(stamps[m], mag=imu.mag[a:b, j][m]))
    if truth is not None:
        for key, cols in truth.items():
            s = streams[f'truth:{key}']
            add(s, stamps, s.layout.encode(stamps, **{_TRUTH_FIELD[key]: cols[a:b]}))
    if not conns:
        return
    st = np.concatenate(keys_t)
    ci = np.concatenate(keys_c)
    li = np.concatenate(keys_i)
    order = np.lexsort((ci, st))
    write = writer.write
    for c, i, t in zip(ci[order].tolist(), li[order].tolist(), st[order].tolist()):
        size = lengths[c]
        write(conns[c], t, bufs[c][i * size:(i + 1) * size])


# ====================================================================== reading
@dataclass
class _Topic:
    name: str
    msgtype: str
    msgdef: str
    count: int
    latched: bool = False


def _is_latched(conn: Any) -> bool:
    """Whether a rosbags connection was offered transient local (a latched topic)."""
    profiles = getattr(conn.ext, 'offered_qos_profiles', None) or []
    if isinstance(profiles, str):        # the YAML text of rosbag2 metadata before v9
        return 'durability: 1' in profiles or 'transient_local' in profiles
    for p in profiles:
        dur = getattr(p, 'durability', None)
        if str(getattr(dur, 'name', dur)).lower() == 'transient_local':
            return True
    return False


@dataclass
class _Source:
    """Opened bag: topics and a message iterator, from rosbags or from MCAP recovery."""
    path: Path
    storage: str
    topics: dict[str, _Topic]
    warnings: list[str] = field(default_factory=list)
    reader: Any = None
    recovered: Any = None
    snapshot: Any = None     # temporary copy of an unclosed sqlite3 database
    chunk_stats: dict[str, int] = field(default_factory=dict)   # MCAP fast path: chunks read

    def messages(self, names: set[str]) -> Iterator[tuple[str, bytes]]:
        if self.recovered is not None:
            wanted = {cid: ch[0] for cid, ch in self.recovered.channels.items()
                      if ch[0] in names}
            for cid, _, data in self.recovered.messages:
                if cid in wanted:
                    yield wanted[cid], data
            return
        conns = [c for c in self.reader.connections if c.topic in names]
        if not conns:
            return
        for conn, _, data in self.reader.messages(connections=conns):
            yield conn.topic, data

    def close(self) -> None:
        if self.reader is not None:
            try:
                self.reader.close()
            except _READ_ERRORS:
                pass
            self.reader = None
        if self.snapshot is not None:
            self.snapshot.cleanup()
            self.snapshot = None

    @property
    def cut_off(self) -> bool:
        """The storage file ends before its end-of-data record (a cut or killed recording)."""
        return self.recovered is not None and not self.recovered.data_end


def _resolve(path: Path) -> tuple[Path, list[str]]:
    """The path rosbags should open (bag directory or storage file) and notes about it."""
    if not path.exists():
        raise NotABagError(path, 'no such file or directory')
    if path.is_file() and path.name == 'metadata.yaml':
        path = path.parent
    if path.is_dir():
        if (path / 'metadata.yaml').is_file():
            return path, []
        files = sorted(path.glob('*.mcap')) + sorted(path.glob('*.db3'))
        if len(files) == 1:
            return files[0], [f'{path}: no metadata.yaml; read {files[0].name} directly']
        if not files:
            raise NotABagError(path, 'not a rosbag2 directory (no metadata.yaml and no '
                                     '.mcap or .db3 file)')
        raise NotABagError(path, 'no metadata.yaml and several storage files: '
                                 + ', '.join(f.name for f in files))
    if path.suffix not in ('.mcap', '.db3'):
        raise NotABagError(path, 'not a rosbag2 directory, .mcap or .db3 file')
    return path, []


def _storage_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    return sorted(path.glob('*.mcap')) + sorted(path.glob('*.db3'))


def _open(path: Path) -> _Source:
    target, notes = _resolve(path)
    files = _storage_files(target)
    storage = 'sqlite3' if any(f.suffix == '.db3' for f in files) else 'mcap'
    snapshot = None
    if storage == 'sqlite3':
        target, snapshot = _unclosed_sqlite(path, target, files, notes)
    reader = None
    try:
        reader = Reader(target)
        reader.open()
        topics = {c.topic: _Topic(c.topic, c.msgtype, c.msgdef.data, c.msgcount,
                                  _is_latched(c))
                  for c in reader.connections}
        return _Source(path, storage, topics, notes, reader=reader, snapshot=snapshot)
    except Exception as exc:  # noqa: B902 - rosbags raises anything on garbage input
        if reader is not None and getattr(reader, 'is_open', False):
            try:
                reader.close()
            except Exception:  # noqa: B902
                pass
        if snapshot is not None:
            snapshot.cleanup()
        if not isinstance(exc, _READ_ERRORS) or isinstance(exc, TypeError):
            exc = f'not a valid {storage} file ({type(exc).__name__})'
        text = str(exc)
        for p in sorted({str(target), str(path)}, key=len, reverse=True):
            text = text.replace(p, Path(p).name)   # the path is named once, in front
        return _recover(path, target, storage, notes, f'rosbags cannot open it: {text}')


def _unclosed_sqlite(path: Path, target: Path, files: list[Path], notes: list[str]
                     ) -> tuple[Path, Any]:
    """For a sqlite3 bag whose database was not closed (a ``-wal`` or hot ``-journal`` file
    next to it: the recorder was killed or is still running): a snapshot of the committed
    data to read instead (see :func:`storage.sqlite_snapshot`)."""
    dbs = [f for f in files if f.suffix == '.db3']
    unclosed = [f for f in dbs if sqlite_side_files(f)]
    if not unclosed:
        return target, None
    if len(dbs) != 1:
        notes.append(f'{path}: ' + ', '.join(f.name for f in unclosed) + ' not closed; '
                     'only a single .db3 file is read from its write-ahead log')
        return target, None
    side = ', '.join(p.name for p in sqlite_side_files(dbs[0]))
    try:
        db, tmp = sqlite_snapshot(dbs[0])
    except (OSError, sqlite3.Error) as exc:
        raise BagCorruptError(path, f'{dbs[0].name} was not closed ({side} present) and does '
                                    f'not open: {exc}') from None
    notes.append(f'{dbs[0].name} was not closed ({side} present: the recording was cut off '
                 'or is still running); read what was committed')
    return db, tmp


def _recover(path: Path, target: Path, storage: str, notes: list[str], why: str) -> _Source:
    """For MCAP: the readable prefix of the one storage file; otherwise BagCorruptError."""
    files = _storage_files(target)
    mcaps = [f for f in files if f.suffix == '.mcap']
    if storage != 'mcap' or len(mcaps) != 1:
        hint = (' (the sqlite3 shell\'s ".recover" may salvage it)' if storage == 'sqlite3'
                else ' (no .mcap or .db3 file in it)' if not files
                else f' (only a single .mcap file can be recovered, found {len(mcaps)})')
        raise BagCorruptError(path, f'{why}; cannot recover{hint}')
    try:
        rec = recover_mcap(mcaps[0])
    except OSError as exc:
        raise BagCorruptError(path, f'{why}; reading {mcaps[0].name} failed: {exc}') from None
    if not rec.messages:
        raise BagCorruptError(path, f'{why}; no readable messages in {mcaps[0].name}'
                                    + (f' ({rec.stopped})' if rec.stopped else '')
                                    + (f' ({len(rec.damaged)} damaged chunks)'
                                       if rec.damaged else ''))
    topics: dict[str, _Topic] = {}
    counts: dict[int, int] = defaultdict(int)
    for cid, _, _ in rec.messages:
        counts[cid] += 1
    for cid, (topic, msgtype, msgdef, _) in rec.channels.items():
        topics[topic] = _Topic(topic, msgtype, msgdef, counts.get(cid, 0))
    note = (f'{mcaps[0].name} is damaged: {why}; recovered {len(rec.messages)} messages'
            + (' from its readable prefix' if not rec.data_end else '')
            + (f' ({rec.stopped})' if rec.stopped else ''))
    notes = notes + [note]
    for d in rec.damaged[:_MAX_LISTED]:
        count = f'{d.messages} messages' if d.messages >= 0 else 'message count unknown'
        notes.append(f'{mcaps[0].name}: chunk at byte {d.offset} (log time {d.start_ns / 1e9:.6f}'
                     f' to {d.end_ns / 1e9:.6f} s, {count}) is damaged ({d.reason}); its '
                     'messages are skipped')
    if len(rec.damaged) > _MAX_LISTED:
        notes.append(f'{mcaps[0].name}: ... {len(rec.damaged) - _MAX_LISTED} further damaged '
                     'chunks skipped')
    return _Source(path, storage, topics, notes, recovered=rec)


def _collect(src: _Source, names: set[str], bulk: set[str] | None = None
             ) -> dict[str, list[Any]]:
    """Serialised messages per topic: lists of bytes, or for the ``bulk`` topics of an indexed
    MCAP file lists of (k, L) arrays (see mcap_fast)."""
    every = set(names)
    out: dict[str, list[Any]] = {n: [] for n in names}
    bulk = (bulk or set()) & names
    files = _storage_files(_resolve(src.path)[0]) if src.reader is not None and bulk else []
    try:
        if files and all(f.suffix == '.mcap' for f in files):
            try:
                out.update(read_topics(files, bulk, src.chunk_stats))
                names = names - bulk
            except ChunkError:
                raise
            except (FastPathUnavailable,) + _READ_ERRORS:
                out.update({n: [] for n in bulk})
        for topic, data in src.messages(names):
            out[topic].append(data)
    except (ChunkError,) + _READ_ERRORS as exc:
        if src.recovered is not None:
            raise BagCorruptError(src.path, f'reading messages failed: {exc}') from None
        src.close()
        target, notes = _resolve(src.path)
        rec = _recover(src.path, target, src.storage, [],
                       f'reading messages failed: {exc}')
        src.recovered = rec.recovered
        src.topics = rec.topics
        src.warnings.extend(rec.warnings)
        return _collect(src, every & set(rec.topics))
    return out


def _decoder(src: _Source, topic: _Topic) -> Any:
    """Typestore that decodes ``topic``: ours, or one built from the bag's own definition
    when it differs (another version of the session types)."""
    ts = typestore()
    if topic.msgtype in CUSTOM_TYPES and topic.msgdef:
        ours = ts.generate_msgdef(topic.msgtype, ros_version=2)[0]
        if ours.strip() != topic.msgdef.strip():
            try:
                own = get_typestore(Stores.ROS2_JAZZY)
                own.register(get_types_from_msg(topic.msgdef, topic.msgtype))
                return own
            except TypesysError as exc:
                raise BagContentError(src.path, f'{topic.name}: embedded definition of '
                                                f'{topic.msgtype} does not parse: {exc}'
                                      ) from None
    return ts


def _split_topics(src: _Source, namespace: str | None) -> tuple[str, dict[str, str]]:
    """Namespace and relative name -> full topic name of the topics this package reads."""
    by_ns: dict[str, dict[str, str]] = defaultdict(dict)
    for name in src.topics:
        m = _STREAM_RE.match(name)
        if m is None:
            continue
        ns = (m.group('ns') or '').strip('/')
        rel = name.strip('/')[len(ns):].strip('/') if ns else name.strip('/')
        by_ns[ns][rel] = name
    if namespace is not None:
        ns = namespace.strip('/')
        if ns not in by_ns:
            raise BagContentError(src.path, f'no handtrack topics in namespace {ns!r} (found: '
                                            + ', '.join(repr(k) for k in sorted(by_ns)) + ')')
        return ns, by_ns[ns]
    with_imu = {k: v for k, v in by_ns.items()
                if any(r.endswith('/imu/data_raw') for r in v)}
    if not with_imu:
        raise BagContentError(src.path, 'no <segment>/imu/data_raw topics (e.g. '
                                        'f2p/imu/data_raw); topics found: '
                                        + (', '.join(sorted(src.topics)) or 'none'))
    if len(with_imu) > 1:
        raise BagContentError(src.path, 'IMU topics in several namespaces ('
                                        + ', '.join(repr(k) for k in sorted(with_imu))
                                        + '); pass namespace=')
    ns = next(iter(with_imu))
    return ns, by_ns[ns]


def read_session(path: str | Path,
                 subject: str | Path | Mapping[str, Any] | HandModel | None = None, *,
                 namespace: str | None = None, strict: bool = False) -> Session:
    """Read a rosbag2 session (written by :func:`write_session` or recorded live).

    ``subject`` (a subject YAML path, a mapping or a HandModel) is required for a bag without
    ``session/subject`` and overrides the stored one otherwise. ``namespace`` selects the
    device when the bag holds IMU topics under several namespaces.

    Problems that leave a usable session (missing segments, time gaps, samples that fit no
    row, a damaged MCAP file whose readable prefix was recovered) are listed in
    ``meta['warnings']`` and summarised in ``meta['bag_report']``; with ``strict=True`` they
    raise :class:`BagContentError`. Unreadable input raises a :class:`BagError` subclass; a
    wrong subject key raises :class:`SubjectError`.
    """
    path = Path(path)
    given_subject = convert.load_subject_mapping(subject) if subject is not None else None
    src = _open(path)
    try:
        return _read(src, given_subject, namespace, strict)
    finally:
        src.close()


def _read(src: _Source, given_subject: dict[str, Any] | None, namespace: str | None,
          strict: bool) -> Session:
    path = src.path
    ns, rel = _split_topics(src, namespace)
    if given_subject is None and SESSION_TOPICS['subject'] not in rel:
        raise BagContentError(path, 'no session/subject topic (a bag recorded from the live '
                                    'driver): pass subject= (a subject YAML path or mapping)')
    wanted = set(rel.values())
    streams = {full for r, full in rel.items() if not r.startswith('session/')}
    data = _collect(src, wanted, bulk=streams)
    # The topic list may have changed if the bag had to be recovered while reading.
    ns, rel = _split_topics(src, ns)
    warnings = list(src.warnings)
    rec = src.recovered
    report: dict[str, Any] = {'storage': src.storage, 'namespace': ns,
                              'recovered': rec is not None,
                              'cut_off': src.cut_off,
                              'unclosed': src.snapshot is not None,
                              'damaged_chunks': len(rec.damaged) if rec is not None else 0,
                              'damaged_messages': (sum(max(d.messages, 0) for d in rec.damaged)
                                                   if rec is not None else 0),
                              'chunks_without_crc': (rec.unchecked if rec is not None else
                                                     src.chunk_stats.get('unchecked', 0)),
                              'ignored_topics': sorted(set(src.topics) - set(rel.values()))}

    # ---------------------------------------------------------- session/* metadata
    smsg: dict[str, Any] = {}
    for key, rel_name in SESSION_TOPICS.items():
        full = rel.get(rel_name)
        if full is None or not data.get(full):
            continue
        topic = src.topics[full]
        if topic.msgtype != _SESSION_TYPES[key]:
            warnings.append(f'{full}: type {topic.msgtype}, expected {_SESSION_TYPES[key]}; '
                            'ignored')
            continue
        if len(data[full]) > 1:
            warnings.append(f'{full}: {len(data[full])} messages, using the last')
        try:
            smsg[key] = _decoder(src, topic).deserialize_cdr(data[full][-1], topic.msgtype)
        except (SerdeError, ValueError, KeyError, IndexError, struct.error) as exc:
            raise BagCorruptError(path, f'{full}: message does not decode: {exc}') from None
    meta: dict[str, Any] = {}
    start_ns: int | None = None
    if 'info' in smsg:
        try:
            meta, start_ns, version = convert.msg_to_info(smsg['info'], f'{path}:session/info')
        except convert.MetaError as exc:
            raise BagContentError(path, str(exc)) from None
        if version > convert.FORMAT_VERSION:
            warnings.append(f'session/info: format version {version} is newer than this '
                            f'reader ({convert.FORMAT_VERSION}); fields may be missing')
    if given_subject is not None:
        subject = given_subject
        if 'subject' in smsg:
            try:
                stored = convert.msg_to_subject(smsg['subject'], f'{path}:session/subject')
            except SubjectError as exc:
                stored = None
                warnings.append(f'session/subject is invalid ({exc}); the given subject is used')
            if stored is not None and stored != subject:
                warnings.append('subject: the given subject overrides the one stored in the '
                                'bag')
    elif 'subject' in smsg:
        subject = convert.msg_to_subject(smsg['subject'], f'{path}:session/subject')
    else:
        raise BagContentError(path, 'session/subject could not be read: pass subject=')
    layout = convert.msg_to_layout(smsg['layout']) if 'layout' in smsg else None
    initial_pose = (convert.msg_to_initial_pose(smsg['initial_pose'])
                    if 'initial_pose' in smsg else None)
    annotations = (convert.msg_to_annotations(smsg['annotations'])
                   if 'annotations' in smsg else [])

    # ---------------------------------------------------------- IMU streams
    lay = layouts()
    imu_st: dict[int, np.ndarray] = {}
    imu_val: dict[int, np.ndarray] = {}
    mag_st: dict[int, np.ndarray] = {}
    mag_val: dict[int, np.ndarray] = {}
    for j, seg in enumerate(SEGMENTS):
        for kind, st_out, val_out in (('data_raw', imu_st, imu_val),
                                      ('mag', mag_st, mag_val)):
            rel_name = f'{seg.lower()}/imu/{kind}'
            full = rel.get(rel_name)
            if full is None or not data.get(full):
                continue
            st_out[j], val_out[j] = _decode_stream(src, full, rel_name, data[full], lay)
            data[full] = []   # free the raw bytes
    missing = [s for j, s in enumerate(SEGMENTS) if j not in imu_st]
    expected = ([s for s in SEGMENTS if layout['present'].get(s)] if layout is not None
                else list(SEGMENTS))
    absent = [s for s in expected if s in missing]
    if absent:
        warnings.append('no IMU data for ' + ', '.join(absent) + ' ('
                        + ', '.join(imu_topic(s, ns) for s in absent)
                        + '): present False everywhere')
    report['missing_segments'] = absent
    if not imu_st:
        raise BagContentError(path, 'no messages on the IMU topics ' + ', '.join(
            full for r, full in sorted(rel.items()) if r.endswith('/imu/data_raw')))

    period = _period_ns(imu_st, layout)
    rows, row_of, spread_bad = _group_rows(imu_st, period)
    n = len(rows)
    if start_ns is None:
        start_ns = int(rows[0])
        meta['start_time_ns'] = start_ns
    elif 'start_time_ns' not in meta:
        meta['start_time_ns'] = start_ns
    if spread_bad:
        warnings.append(f'{spread_bad} rows hold stamps more than half a sample period '
                        f'({period / 2e9:.6g} s) apart: check the clocks')
    s = len(SEGMENTS)
    gyr = np.zeros((n, s, 3))
    acc = np.zeros((n, s, 3))
    mag = np.zeros((n, s, 3))
    present = np.zeros((n, s), dtype=bool)
    report['duplicates'] = {}
    report['missing_rows'] = {}
    for j, r in row_of.items():
        keep = _first_per_row(r)
        if len(keep) < len(r):
            report['duplicates'][SEGMENTS[j]] = len(r) - len(keep)
            warnings.append(f'{SEGMENTS[j]}: {len(r) - len(keep)} samples share a row with '
                            'another sample of the same segment; kept the first')
        rr = r[keep]
        vals = imu_val[j][keep]
        gyr[rr, j] = lay[f'{SEGMENTS[j].lower()}/imu/data_raw'].column(vals, 'gyr')
        acc[rr, j] = lay[f'{SEGMENTS[j].lower()}/imu/data_raw'].column(vals, 'acc')
        present[rr, j] = True
        mag[rr, j] = np.nan
    if src.cut_off and layout is not None:
        # a cut-off recording: rows after the cut are not "missing samples"
        end = (rows[-1] - start_ns) / 1e9
        warnings.append(f'recording cut off: {n} of {layout["row_count"]} sample rows '
                        f'(up to t = {end:.6f} s of {layout["row_count"] / layout["rate"]:.6f} s'
                        ' nominal); the last row may be incomplete'
                        if layout['rate'] > 0 else
                        f'recording cut off: {n} of {layout["row_count"]} sample rows')
    for j, seg in enumerate(SEGMENTS):
        if j not in row_of or (src.cut_off and layout is not None):
            continue
        got = int(present[:, j].sum())
        want = layout['sample_count'].get(seg) if layout is not None else n
        if want is not None and got < want:
            report['missing_rows'][seg] = int(want - got)
            warnings.append(f'{seg}: {want - got} of {want} samples missing '
                            f'({imu_topic(seg, ns)}): present False in those rows')
    bad = ~np.isfinite(gyr).all(axis=2) | ~np.isfinite(acc).all(axis=2)
    for j in np.flatnonzero(bad.any(axis=0)):
        warnings.append(f'{SEGMENTS[j]}: {int(bad[:, j].sum())} samples with non-finite '
                        'gyr/acc values')
    if (layout is not None and layout['row_count'] and layout['row_count'] != n
            and not src.cut_off):
        warnings.append(f'{layout["row_count"]} sample rows written, {n} found')

    # magnetometer: nearest row within half a period, only where the IMU sample exists
    unmatched = 0
    dropped = 0
    for j, st in mag_st.items():
        r = _match_rows(rows, st, period)
        ok = r >= 0
        unmatched += int((~ok).sum())
        r_ok = r[ok]
        vals = lay[f'{SEGMENTS[j].lower()}/imu/mag'].column(mag_val[j][ok], 'mag')
        on = present[r_ok, j]
        dropped += int((~on).sum())
        keep = _first_per_row(r_ok[on])
        mag[r_ok[on][keep], j] = vals[on][keep]
    if unmatched:
        warnings.append(f'{unmatched} magnetometer samples match no IMU sample row '
                        '(more than half a period away); dropped')
    if dropped:
        warnings.append(f'{dropped} magnetometer samples fall in rows without that '
                        "segment's IMU sample; dropped")
    report['mag_unmatched'] = unmatched + dropped

    gaps = _gaps(rows, period, start_ns)
    report['gaps'] = gaps
    for g in gaps[:_MAX_LISTED]:
        warnings.append(f'time gap of {g[1] - g[0]:.6g} s between t = {g[0]:.6f} s and '
                        f't = {g[1]:.6f} s (about {g[2]} sample rows absent)')
    if len(gaps) > _MAX_LISTED:
        warnings.append(f'... {len(gaps) - _MAX_LISTED} further time gaps')

    t = (rows - np.int64(start_ns)) / 1e9
    imu = ImuStreams(t=t, gyr=gyr, acc=acc, mag=mag, present=present)

    # ---------------------------------------------------------- truth
    truth = _read_truth(src, ns, rel, data, rows, period, lay, warnings)
    report['has_truth'] = truth is not None
    meta['warnings'] = warnings
    meta['bag_report'] = report
    if strict and warnings:
        raise BagContentError(path, 'strict: ' + '; '.join(warnings))
    optical = None
    if 'optical' in smsg:
        try:
            optical = convert.msg_to_optical(smsg['optical'], f'{path}:session/optical')
        except convert.MetaError as exc:
            raise BagContentError(path, str(exc)) from None
    report['has_optical'] = optical is not None
    return Session(imu=imu, subject=subject, truth=truth, initial_pose=initial_pose,
                   annotations=annotations, meta=meta, optical=optical)


def _decode_stream(src: _Source, full: str, rel_name: str, blobs: list[Any],
                   lay: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    topic = src.topics[full]
    layout = lay[rel_name]
    if topic.msgtype != layout.msgtype:
        raise BagContentError(src.path, f'{full}: type {topic.msgtype}, expected '
                                        f'{layout.msgtype}')
    try:
        st, vals = layout.decode(blobs)
    except (SerdeError, ValueError, KeyError, IndexError, struct.error) as exc:
        raise BagCorruptError(src.path, f'{full}: messages do not decode: {exc}') from None
    if len(st) < 2 or np.all(st[1:] >= st[:-1]):
        return st, vals
    order = np.argsort(st, kind='stable')
    return st[order], vals[order]


def _period_ns(stamps: dict[int, np.ndarray], layout: dict[str, Any] | None) -> int:
    if layout is not None and layout['rate'] > 0:
        return max(1, int(round(1e9 / layout['rate'])))
    meds = [np.median(np.diff(np.unique(st))) for st in stamps.values() if len(np.unique(st)) > 1]
    if not meds:
        return 10_000_000   # one row per stamp; the value only sets the tolerance
    return max(1, int(round(float(np.median(meds)))))


def _group_rows(stamps: dict[int, np.ndarray], period: int
                ) -> tuple[np.ndarray, dict[int, np.ndarray], int]:
    """Rows (earliest stamp of each, int64 ns), each segment's row per sample, and the count
    of rows whose stamps spread over more than half a period."""
    segs = sorted(stamps)
    allst = np.concatenate([stamps[j] for j in segs])
    order = np.argsort(allst, kind='stable')
    srt = allst[order]
    tol = period / 2.0
    brk = np.empty(len(srt), dtype=bool)
    brk[0] = True
    brk[1:] = np.diff(srt) > tol
    row_sorted = np.cumsum(brk) - 1
    rows = srt[brk]
    row_all = np.empty_like(row_sorted)
    row_all[order] = row_sorted
    last = np.maximum.reduceat(srt, np.flatnonzero(brk))
    spread_bad = int(((last - rows) > tol).sum())
    out: dict[int, np.ndarray] = {}
    pos = 0
    for j in segs:
        k = len(stamps[j])
        out[j] = row_all[pos:pos + k]
        pos += k
    return rows, out, spread_bad


def _first_per_row(r: np.ndarray) -> np.ndarray:
    """Indices of the first occurrence of each row id in ``r`` (in order)."""
    if not len(r):
        return np.zeros(0, dtype=np.int64)
    _, first = np.unique(r, return_index=True)
    return np.sort(first)


def _match_rows(rows: np.ndarray, st: np.ndarray, period: int) -> np.ndarray:
    """Nearest row of each stamp, -1 where more than half a period away."""
    if not len(st):
        return np.zeros(0, dtype=np.int64)
    k = np.clip(np.searchsorted(rows, st), 1, len(rows) - 1) if len(rows) > 1 else \
        np.zeros(len(st), dtype=np.int64)
    if len(rows) > 1:
        left = k - 1
        pick = np.where(np.abs(st - rows[left]) <= np.abs(rows[k] - st), left, k)
    else:
        pick = k
    ok = np.abs(st - rows[pick]) <= period / 2.0
    return np.where(ok, pick, -1)


def _gaps(rows: np.ndarray, period: int, start_ns: int) -> list[tuple[float, float, int]]:
    if len(rows) < 2:
        return []
    d = np.diff(rows)
    idx = np.flatnonzero(d > 1.5 * period)
    return [(float((rows[i] - start_ns) / 1e9), float((rows[i + 1] - start_ns) / 1e9),
             int(round(d[i] / period)) - 1) for i in idx]


def _read_truth(src: _Source, ns: str, rel: dict[str, str], data: dict[str, list[Any]],
                rows: np.ndarray, period: int, lay: dict[str, Any],
                warnings: list[str]) -> GroundTruth | None:
    found = {k: rel[t] for k, t in TRUTH_TOPICS.items() if t in rel and data.get(rel[t])}
    if not found:
        return None
    n = len(rows)
    vals: dict[str, np.ndarray] = {}
    for key, topic in TRUTH_TOPICS.items():
        layout = lay[topic]
        out = np.full((n, layout.n_float), np.nan)
        if key not in found:
            warnings.append(f'{_ns_join(ns, topic)}: missing; that part of the truth is NaN')
        else:
            st, v = _decode_stream(src, found[key], topic, data[found[key]], lay)
            r = _match_rows(rows, st, period)
            ok = r >= 0
            if (~ok).any():
                warnings.append(f'{found[key]}: {int((~ok).sum())} messages match no sample '
                                'row; dropped')
            keep = _first_per_row(r[ok])
            out[r[ok][keep]] = v[ok][keep]
            if len(keep) < n:
                warnings.append(f'{found[key]}: no message for {n - len(keep)} of {n} rows '
                                '(NaN there)')
        vals[key] = out
    s, f, c = len(SEGMENTS), len(FINGERS), len(CONTACT_POINTS)
    seg_pos, seg_quat = values_to_poses(vals['segment_poses'].reshape(n, s, 7))
    tips, _ = values_to_poses(vals['fingertips'].reshape(n, f, 7))
    contacts, _ = values_to_poses(vals['contacts'].reshape(n, f * c, 7))
    wcs_pos, wcs_quat = values_to_poses(vals['wcs_pose'].reshape(n, 7))
    return GroundTruth(seg_quat=seg_quat, seg_pos=seg_pos, fingertips=tips,
                       contacts=contacts.reshape(n, f, c, 3),
                       joint_angles=vals['joint_states'], wcs_quat=wcs_quat, wcs_pos=wcs_pos)


# ====================================================================== replay
class BagMessages:
    """The messages of any bag in log-time order, for replay (``bag_play``).

    Opened like :func:`read_session` (same errors, the same recovery of a cut-off or damaged
    MCAP file, the same snapshot of an unclosed sqlite3 database), but no session is built:
    :attr:`topics` lists what the bag holds and :meth:`messages` yields
    ``(topic, log time ns, serialised data)``. If a damaged chunk turns up while an
    indexed MCAP file is being played, the rest is read through the recovery (damaged
    chunks skipped), from the last log time already given on; :attr:`warnings` gets a line
    for each such event and ``on_warning`` (if set) is called with it.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._src = _open(self.path)
        self.warnings: list[str] = list(self._src.warnings)
        self.on_warning: Any = None

    @property
    def storage(self) -> str:
        return self._src.storage

    @property
    def topics(self) -> dict[str, tuple[str, int]]:
        """Topic -> (message type, message count)."""
        return {t.name: (t.msgtype, t.count) for t in self._src.topics.values()}

    def latched(self, topic: str) -> bool:
        """Whether the topic was recorded as transient local."""
        t = self._src.topics.get(topic)
        return bool(t is not None and t.latched)

    def _warn(self, text: str) -> None:
        self.warnings.append(text)
        if self.on_warning is not None:
            self.on_warning(text)

    def messages(self, names: set[str] | None = None) -> Iterator[tuple[str, int, bytes]]:
        """``(topic, log time ns, data)`` of the topics ``names`` (all if None), in time
        order."""
        src = self._src
        names = set(src.topics) if names is None else set(names)
        last = None
        if src.recovered is None:
            conns = [c for c in src.reader.connections if c.topic in names]
            if not conns:
                return
            files = _storage_files(_resolve(src.path)[0])
            try:
                if len(files) == 1 and files[0].suffix == '.mcap':
                    # our own chunk reader: every chunk checked against its CRC-32
                    try:
                        for topic, t_ns, data in iter_messages(files[0], names):
                            last = t_ns
                            yield topic, t_ns, data
                        return
                    except FastPathUnavailable:
                        if last is not None:
                            raise
                for conn, t_ns, data in src.reader.messages(connections=conns):
                    last = t_ns
                    yield conn.topic, t_ns, data
                return
            except (ChunkError, FastPathUnavailable) + _READ_ERRORS as exc:
                why = ' '.join(f'reading messages failed: {exc}'.split())
            src.close()
            target, _ = _resolve(src.path)
            rec = _recover(src.path, target, src.storage, [], why)
            src.recovered = rec.recovered
            src.topics = rec.topics
            for w in rec.warnings:
                self._warn(w)
            if last is not None:
                self._warn(f'{self.path}: played on from log time {last / 1e9:.6f} s')
        rec = src.recovered
        wanted = {cid: ch[0] for cid, ch in rec.channels.items() if ch[0] in names}
        msgs = sorted((m for m in rec.messages if m[0] in wanted and
                       (last is None or m[1] > last)), key=lambda m: m[1])
        for cid, t_ns, data in msgs:
            yield wanted[cid], t_ns, data

    def close(self) -> None:
        self._src.close()

    def __enter__(self) -> 'BagMessages':
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ====================================================================== inspection
def bag_info(path: str | Path) -> dict[str, Any]:
    """Topics (name -> (type, message count)), storage and whether session metadata is
    present: the local equivalent of ``ros2 bag info``."""
    path = Path(path)
    src = _open(path)
    try:
        info: dict[str, Any] = {
            'path': str(path), 'storage': src.storage,
            'topics': {name: (src.topics[name].msgtype, src.topics[name].count)
                       for name in sorted(src.topics)},
            'self_describing': any(t.strip('/').endswith(SESSION_TOPICS['info'])
                                   for t in src.topics),
            'warnings': list(src.warnings),
        }
        if src.reader is not None:
            info['start_time_ns'] = int(src.reader.start_time)
            info['duration_s'] = src.reader.duration / 1e9
            info['message_count'] = int(src.reader.message_count)
        else:
            info['message_count'] = sum(t.count for t in src.topics.values())
        return info
    finally:
        src.close()
