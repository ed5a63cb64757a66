"""The MCAP records this package writes and indexes itself (MCAP format version 0).

The format is public and small (https://mcap.dev/spec): a magic, then records of opcode u8,
length u64 and body; strings are u32 length + UTF-8, maps u32 byte length + entries. This
module holds what :mod:`.storage` (writing), :mod:`.mcap_fast` (bulk reading) and
:mod:`.mcap_recover` (recovery) share, so that none of them depends on another library's
internals:

- :class:`McapWriter`: chunked writing with the CRC-32 of every chunk's records, a message
  index after every chunk, :meth:`McapWriter.flush` (the pending chunk is closed and the file
  handed to the OS: a crash loses nothing written before) and the summary section (schemas,
  channels, chunk indexes, statistics, summary offsets) on close;
- :func:`read_index`: channels, schemas and chunk indexes from a file's summary section;
- :func:`decompress`: a chunk's records, checked against its size and CRC-32.
"""
from __future__ import annotations

from array import array
from dataclasses import dataclass, field
from pathlib import Path
import struct
from typing import BinaryIO
from zlib import crc32

import numpy as np

__all__ = ['MAGIC', 'ChunkError', 'ChunkInfo', 'McapIndex', 'McapIndexError', 'McapWriter',
           'decompress', 'read_index']

MAGIC = b'\x89MCAP0\r\n'
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x07, 0x08, 0x0B
OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F

CHUNK_SIZE = 1 << 20          # uncompressed bytes of records per chunk (as rosbag2 writes)
_MSG_HEAD = struct.Struct('<BQHIQQ')   # opcode, length, channel, sequence, log, publish time
_REC_HEAD = struct.Struct('<BQ')
_END_NS = 2**63 - 1


class ChunkError(Exception):
    """A chunk's records do not decompress, or not to the size and CRC-32 its header
    states."""


class McapIndexError(Exception):
    """The file has no readable summary section (not closed, cut off, or damaged)."""


def _string(s: str) -> bytes:
    b = s.encode('utf-8')
    return struct.pack('<I', len(b)) + b


def _record(op: int, body: bytes) -> bytes:
    return _REC_HEAD.pack(op, len(body)) + body


def _zstd_decompress(data: bytes, size: int) -> bytes:
    try:
        import zstandard
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    except ImportError:
        pass
    try:
        from compression import zstd   # Python >= 3.14
    except ImportError:
        try:
            from backports import zstd
        except ImportError:
            raise ChunkError("chunk compression 'zstd' not supported (no zstandard module)"
                             ) from None
    return zstd.decompress(data)


def decompress(data: bytes, compression: str, size: int, crc: int) -> bytes:
    """The records of a chunk; :class:`ChunkError` when they do not decompress, differ from
    the stated uncompressed ``size`` or (``crc`` not 0, "not computed") their CRC-32."""
    try:
        if compression == '':
            raw = data
        elif compression == 'zstd':
            raw = _zstd_decompress(data, size)
        elif compression == 'lz4':
            try:
                import lz4.frame
            except ImportError:
                raise ChunkError("chunk compression 'lz4' not supported (no lz4 module)"
                                 ) from None
            raw = lz4.frame.decompress(data)
        else:
            raise ChunkError(f'chunk compression {compression!r} not supported')
    except ChunkError:
        raise
    except Exception as exc:  # noqa: B902 - any decompressor error means a damaged chunk
        raise ChunkError(f'chunk does not decompress: {exc}') from None
    if len(raw) != size:
        raise ChunkError(f'chunk holds {len(raw)} bytes of records, its header says {size}')
    if crc and crc32(raw) != crc:
        raise ChunkError('chunk CRC-32 mismatch (its records are damaged)')
    return raw


# ====================================================================== writing
class McapWriter:
    """Writes one MCAP file: profile ``ros2``, uncompressed chunks of about
    :data:`CHUNK_SIZE` bytes, each with the CRC-32 of its records and followed by its
    message index records; schema and channel records go into the chunk that is open when
    they are added (with the first messages that use them) and into the summary."""

    def __init__(self, path: Path, profile: str = 'ros2', library: str = 'handtrack_ros',
                 chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(path)
        self.fh: BinaryIO = open(self.path, 'xb')
        self.fh.write(MAGIC + _record(OP_HEADER, _string(profile) + _string(library)))
        self.chunk_size = chunk_size
        self.schemas: list[bytes] = []            # schema record bodies
        self.channels: list[bytes] = []           # channel record bodies
        self.channel_counts: dict[int, int] = {}
        self.chunk_indexes: list[bytes] = []      # chunk index record bodies
        self.start_ns = _END_NS
        self.end_ns = 0
        self._new_chunk()

    def _new_chunk(self) -> None:
        self.buf = bytearray()
        self.index: dict[int, tuple[array, array]] = {}
        self.chunk_start_ns = _END_NS
        self.chunk_end_ns = 0

    def add_schema(self, name: str, encoding: str, data: str) -> int:
        sid = len(self.schemas) + 1
        body = struct.pack('<H', sid) + _string(name) + _string(encoding)
        raw = data.encode('utf-8')
        body += struct.pack('<I', len(raw)) + raw
        self.schemas.append(body)
        self.buf += _record(OP_SCHEMA, body)
        return sid

    def add_channel(self, topic: str, schema_id: int, encoding: str,
                    metadata: dict[str, str]) -> int:
        cid = len(self.channels) + 1
        meta = b''.join(_string(k) + _string(v) for k, v in metadata.items())
        body = (struct.pack('<HH', cid, schema_id) + _string(topic) + _string(encoding)
                + struct.pack('<I', len(meta)) + meta)
        self.channels.append(body)
        self.channel_counts[cid] = 0
        self.buf += _record(OP_CHANNEL, body)
        return cid

    def write(self, cid: int, t_ns: int, data: bytes | memoryview) -> None:
        """One message record (log time = publish time = ``t_ns``) into the open chunk."""
        buf = self.buf
        off = len(buf)
        buf += _MSG_HEAD.pack(OP_MESSAGE, 22 + len(data), cid, 0, t_ns, t_ns)
        buf += data
        idx = self.index.get(cid)
        if idx is None:
            idx = self.index[cid] = (array('Q'), array('Q'))
        idx[0].append(t_ns)
        idx[1].append(off)
        self.channel_counts[cid] += 1
        if t_ns < self.chunk_start_ns:
            self.chunk_start_ns = t_ns
        if t_ns > self.chunk_end_ns:
            self.chunk_end_ns = t_ns
        if len(buf) > self.chunk_size:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Write the open chunk (if it holds any record), its message indexes and keep its
        chunk index for the summary."""
        raw = bytes(self.buf)
        if not raw:
            return
        t0, t1 = (self.chunk_start_ns, self.chunk_end_ns) if self.index else (0, 0)
        body = (struct.pack('<QQQI', t0, t1, len(raw), crc32(raw)) + _string('')
                + struct.pack('<Q', len(raw)))
        fh = self.fh
        chunk_start = fh.tell()
        fh.write(_REC_HEAD.pack(OP_CHUNK, len(body) + len(raw)))
        fh.write(body)
        fh.write(raw)
        chunk_end = fh.tell()
        offsets = []
        for cid, (ts, offs) in self.index.items():
            offsets.append(struct.pack('<HQ', cid, fh.tell()))
            entries = np.empty((len(ts), 2), dtype='<u8')
            entries[:, 0] = np.frombuffer(ts, dtype=np.uint64)
            entries[:, 1] = np.frombuffer(offs, dtype=np.uint64)
            blob = entries.tobytes()
            fh.write(_record(OP_MESSAGE_INDEX, struct.pack('<HI', cid, len(blob)) + blob))
        mi = b''.join(offsets)
        self.chunk_indexes.append(
            struct.pack('<QQQQI', t0, t1, chunk_start, chunk_end - chunk_start, len(mi)) + mi
            + struct.pack('<Q', fh.tell() - chunk_end) + _string('')
            + struct.pack('<QQ', len(raw), len(raw)))
        if self.index:
            self.start_ns = min(self.start_ns, t0)
            self.end_ns = max(self.end_ns, t1)
        self._new_chunk()

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and hand the file to the OS:
        everything written so far is readable after a crash of this process."""
        if self.index:
            self.close_chunk()
        self.fh.flush()

    def close(self, metadata: dict[str, dict[str, str]] | None = None) -> None:
        """Close the open chunk, write the metadata records, the summary and the footer."""
        self.close_chunk()
        fh = self.fh
        meta_index = []
        for name, entries in (metadata or {}).items():
            m = b''.join(_string(k) + _string(v) for k, v in entries.items())
            start = fh.tell()
            fh.write(_record(OP_METADATA, _string(name) + struct.pack('<I', len(m)) + m))
            meta_index.append(struct.pack('<QQ', start, fh.tell() - start) + _string(name))
        fh.write(_record(OP_DATA_END, struct.pack('<I', 0)))
        summary_start = fh.tell()
        groups = []

        def group(op: int, bodies: list[bytes]) -> None:
            if bodies:
                start = fh.tell()
                for b in bodies:
                    fh.write(_record(op, b))
                groups.append(struct.pack('<BQQ', op, start, fh.tell() - start))

        group(OP_SCHEMA, self.schemas)
        group(OP_CHANNEL, self.channels)
        group(OP_CHUNK_INDEX, self.chunk_indexes)
        group(OP_METADATA_INDEX, meta_index)
        counts = b''.join(struct.pack('<HQ', c, n) for c, n in sorted(self.channel_counts.items()))
        start_ns = self.start_ns if self.start_ns != _END_NS else 0
        group(OP_STATISTICS, [struct.pack('<QHIIIIQQI', sum(self.channel_counts.values()),
                                          len(self.schemas), len(self.channels), 0,
                                          len(meta_index), len(self.chunk_indexes),
                                          start_ns, self.end_ns, len(counts)) + counts])
        offsets_start = fh.tell()
        for g in groups:
            fh.write(_record(OP_SUMMARY_OFFSET, g))
        fh.write(_record(OP_FOOTER, struct.pack('<QQI', summary_start, offsets_start, 0)))
        fh.write(MAGIC)
        fh.close()

    def abort(self) -> None:
        """Close the file as it is (no summary)."""
        self.fh.close()


# ====================================================================== index
@dataclass
class ChunkInfo:
    """A chunk index entry (field names as the MCAP spec's chunk index record)."""
    message_start_time: int
    message_end_time: int
    chunk_start_offset: int
    chunk_length: int
    message_index_offsets: dict[int, int]
    compression: str
    compressed_size: int
    uncompressed_size: int


@dataclass
class McapIndex:
    """A file's summary: channels (id -> (topic, schema id, message encoding, metadata)),
    schemas (id -> (name, encoding, data)) and chunk indexes in file order."""
    channels: dict[int, tuple[str, int, str, dict[str, str]]] = field(default_factory=dict)
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    chunks: list[ChunkInfo] = field(default_factory=list)


class _Body:
    def __init__(self, buf: bytes) -> None:
        self.buf = buf
        self.pos = 0

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.buf):
            raise McapIndexError('summary record cut off')
        out = self.buf[self.pos:self.pos + n]
        self.pos += n
        return out

    def num(self, fmt: str) -> int:
        return struct.unpack('<' + fmt, self.take(struct.calcsize('<' + fmt)))[0]

    def string(self) -> str:
        try:
            return self.take(self.num('I')).decode('utf-8')
        except UnicodeDecodeError:
            raise McapIndexError('summary string is not UTF-8') from None

    def str_map(self) -> dict[str, str]:
        end = self.num('I') + self.pos
        out = {}
        while self.pos < end:
            k = self.string()
            out[k] = self.string()
        return out


def read_index(fh: BinaryIO) -> McapIndex:
    """Channels, schemas and chunk indexes from the summary section of the MCAP file open
    in ``fh`` (binary, seekable); :class:`McapIndexError` if there is none or it is
    damaged."""
    size = fh.seek(0, 2)
    tail = 9 + 20 + len(MAGIC)
    if size < len(MAGIC) + tail:
        raise McapIndexError('file too short for a footer')
    fh.seek(size - tail)
    foot = fh.read(tail)
    if foot[-8:] != MAGIC or foot[0] != OP_FOOTER:
        raise McapIndexError('no footer at the end of the file')
    summary_start, offsets_start, _ = struct.unpack_from('<QQI', foot, 9)
    end = offsets_start or size - tail
    if not summary_start or not len(MAGIC) <= summary_start <= end <= size - tail:
        raise McapIndexError('no summary section')
    fh.seek(summary_start)
    data = fh.read(end - summary_start)
    out = McapIndex()
    pos = 0
    while pos < len(data):
        if pos + 9 > len(data):
            raise McapIndexError('summary record cut off')
        op, length = _REC_HEAD.unpack_from(data, pos)
        b = _Body(data[pos + 9:pos + 9 + length])
        if len(b.buf) != length:
            raise McapIndexError('summary record cut off')
        pos += 9 + length
        if op == OP_SCHEMA:
            sid = b.num('H')
            name = b.string()
            enc = b.string()
            out.schemas[sid] = (name, enc, b.take(b.num('I')))
        elif op == OP_CHANNEL:
            cid = b.num('H')
            sid = b.num('H')
            topic = b.string()
            out.channels[cid] = (topic, sid, b.string(), b.str_map())
        elif op == OP_CHUNK_INDEX:
            t0, t1, start, length_, mi_len = struct.unpack('<QQQQI', b.take(36))
            mi = b.take(mi_len)
            offsets = {c: o for c, o in struct.iter_unpack('<HQ', mi)} if mi_len % 10 == 0 \
                else None
            if offsets is None:
                raise McapIndexError('chunk index with a bad message index map')
            b.num('Q')   # message index length
            comp = b.string()
            csize, usize = struct.unpack('<QQ', b.take(16))
            out.chunks.append(ChunkInfo(t0, t1, start, length_, offsets, comp, csize, usize))
    out.chunks.sort(key=lambda c: c.chunk_start_offset)
    return out


def message_counts(fh: BinaryIO, chunk: ChunkInfo) -> dict[int, int]:
    """Messages per channel in ``chunk``, from its message index records."""
    out = {}
    for cid, pos in chunk.message_index_offsets.items():
        fh.seek(pos)
        head = fh.read(15)
        if len(head) != 15 or head[0] != OP_MESSAGE_INDEX:
            raise McapIndexError(f'no message index record at byte {pos}')
        out[cid] = struct.unpack_from('<I', head, 11)[0] // 16
    return out
