"""rosbag2 storage that survives a crash and carries chunk checksums.

:class:`BagWriter` is the ``rosbags`` Writer with two changes that every bag this package
writes gets (:func:`handtrack_ros.io.bag.write_session`, the ``bag_record`` node):

- MCAP chunks carry the CRC-32 of their uncompressed records (the MCAP spec's chunk
  ``uncompressed_crc``; ``rosbags`` writes 0, "not computed"), so that a reader can tell a
  damaged chunk from data;
- :meth:`BagWriter.flush` makes everything written so far survive a crash of the writing
  process: for MCAP it closes the pending chunk (with its message index) and flushes the
  file to the OS; for sqlite3 it commits. With ``crash_safe=True`` the sqlite3 database runs
  in WAL mode while recording (a commit appends to ``<name>.db3-wal``, the main file stays
  consistent) and is switched back to a plain rollback-journal database on close.

:func:`sqlite_snapshot` is the reading side: a sqlite3 bag left with a ``-wal`` or hot
``-journal`` file (a recorder that was killed, or one still recording) is copied with those
files into a temporary folder, where sqlite replays the WAL (or rolls back the unfinished
transaction); the copy is a complete database that ``rosbags`` reads. The original files
are never modified.
"""
from __future__ import annotations

from collections import defaultdict
from io import BytesIO
from pathlib import Path
import shutil
import sqlite3
import tempfile
from zlib import crc32

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import (McapWriter, PendingChunk, write_record, write_string,
                                          write_uint16, write_uint32, write_uint64)
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

__all__ = ['BagWriter', 'CrcMcapWriter', 'SQLITE_SIDE_FILES', 'sqlite_snapshot',
           'sqlite_side_files']

# Files sqlite keeps next to a database while it is open (or after a crash).
SQLITE_SIDE_FILES = ('-wal', '-shm', '-journal')


class CrcMcapWriter(McapWriter):
    """``rosbags``' MCAP writer with the CRC-32 of every chunk's records and
    :meth:`flush`."""

    def close_chunk(self) -> None:
        """Write the pending chunk (same layout as ``rosbags``, plus its CRC-32)."""
        raw = self.chunk.bio.getvalue()
        rec = BytesIO()
        write_uint64(rec, self.chunk.message_start_time)
        write_uint64(rec, self.chunk.message_end_time)
        write_uint64(rec, len(raw))
        write_uint32(rec, crc32(raw))
        compressed = self.compressor(raw)
        write_string(rec, self.compression)
        write_uint64(rec, len(compressed))
        rec.write(compressed)

        chunk_start = self.bio.tell()
        write_record(self.bio, 0x06, rec)
        chunk_end = self.bio.tell()

        offsets: list[tuple[int, int]] = []
        for cid, msgs in self.chunk.msgs.items():
            offsets.append((cid, self.bio.tell()))
            rec = BytesIO()
            write_uint16(rec, cid)
            write_uint32(rec, len(msgs) * 16)
            for ts, offset in msgs:
                write_uint64(rec, ts)
                write_uint64(rec, offset)
            write_record(self.bio, 0x07, rec)

        rec = BytesIO()
        write_uint64(rec, self.chunk.message_start_time)
        write_uint64(rec, self.chunk.message_end_time)
        write_uint64(rec, chunk_start)
        write_uint64(rec, chunk_end - chunk_start)
        write_uint32(rec, len(offsets) * 10)
        for cid, offset in offsets:
            write_uint16(rec, cid)
            write_uint64(rec, offset)
        write_uint64(rec, self.bio.tell() - chunk_end)
        write_string(rec, self.compression)
        write_uint64(rec, len(compressed))
        write_uint64(rec, len(raw))
        self.chunks.append(rec)
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))

    def flush(self) -> None:
        """Close the pending chunk if it holds messages and hand the file to the OS."""
        if self.chunk.msgs:
            self.close_chunk()
        self.bio.flush()


class BagWriter(Writer):
    """``rosbags.rosbag2.Writer`` with checksummed MCAP chunks and :meth:`flush`.

    ``crash_safe=True`` (the recorder) puts a sqlite3 database in WAL mode while it is
    written; call :meth:`flush` periodically (e.g. every 0.5 s) so that a crash loses at most
    what came after the last flush.
    """

    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: CrcMcapWriter}

    def __init__(self, *args, crash_safe: bool = False, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.crash_safe = crash_safe

    def open(self) -> None:
        super().open()
        if self.crash_safe and isinstance(self.storage, Sqlite3Writer):
            conn = self.storage.conn
            conn.commit()
            conn.execute('PRAGMA journal_mode=WAL')
            conn.execute('PRAGMA synchronous=NORMAL')

    def flush(self) -> None:
        """Make what was written so far readable after a crash of this process."""
        storage = self.storage
        if isinstance(storage, CrcMcapWriter):
            storage.flush()
        elif isinstance(storage, Sqlite3Writer):
            storage.conn.commit()

    def close(self) -> None:
        storage = self.storage
        if self.crash_safe and isinstance(storage, Sqlite3Writer):
            storage.conn.commit()
            storage.conn.execute('PRAGMA journal_mode=DELETE')
        super().close()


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
