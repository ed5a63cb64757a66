"""Recovery of the readable prefix of a truncated or damaged MCAP file.

``rosbags`` refuses an MCAP file without a valid footer (a recording that was cut off, a
copy that did not finish). The records before the damage are usually intact: this module
walks the top-level records (MCAP spec: opcode u8, length u64, body) and the records inside
every complete chunk, and stops at the first top-level record that is cut off or does not
parse. A chunk whose own framing is intact but whose content is damaged (CRC-32 mismatch,
does not decompress, records inside that do not parse) is skipped: none of its messages is
returned, it is listed in :attr:`RecoveredMcap.damaged` (offset, time range, message count
from the message index records that follow it) and reading goes on with the next record.
Chunk decompression and CRC checks: :func:`.mcap_io.decompress`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import mmap
from pathlib import Path
import struct

from .mcap_io import ChunkError, decompress

__all__ = ['DamagedChunk', 'RecoveredMcap', 'recover_mcap']

_MAGIC = b'\x89MCAP0\r\n'
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX = 0x07
_OP_DATA_END = 0x0F


class _Damaged(Exception):
    pass


@dataclass
class DamagedChunk:
    """A chunk that was skipped: byte offset of its record, log time range (ns) from its
    header, message count (from the message index records after it; -1 if there are none)
    and why."""
    offset: int
    start_ns: int
    end_ns: int
    messages: int
    reason: str


@dataclass
class RecoveredMcap:
    """What could be read: channels (id -> (topic, msgtype, msgdef text, encoding)) and
    messages (channel id, log time ns, serialised data) in file order, time-sorted within
    each chunk. ``stopped`` says why reading stopped ('' when the file was complete)."""
    path: Path
    channels: dict[int, tuple[str, str, str, str]] = field(default_factory=dict)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)
    stopped: str = ''
    offset: int = 0          # byte offset up to which the file was readable
    size: int = 0
    data_end: bool = False   # the end-of-data record was reached
    damaged: list[DamagedChunk] = field(default_factory=list)
    chunks: int = 0          # chunks read (damaged ones included)
    unchecked: int = 0       # chunks without a CRC (written as 0: "not computed")


def _decompress(data: bytes, compression: str, size: int, crc: int) -> bytes:
    if compression == '' and not crc:
        return data
    try:
        return decompress(data, compression, size, crc)
    except ChunkError as exc:
        raise _Damaged(str(exc)) from None


class _Cursor:
    def __init__(self, buf: memoryview, pos: int = 0, end: int | None = None) -> None:
        self.buf = buf
        self.pos = pos
        self.end = len(buf) if end is None else end

    def take(self, n: int) -> memoryview:
        if n < 0 or self.pos + n > self.end:
            raise _Damaged('record extends past the end of the data')
        out = self.buf[self.pos:self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return struct.unpack('<H', self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack('<I', self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack('<Q', self.take(8))[0]

    def string(self) -> str:
        try:
            return bytes(self.take(self.u32())).decode('utf-8')
        except UnicodeDecodeError:
            raise _Damaged('string is not UTF-8') from None


def _records(rec: RecoveredMcap, cur: _Cursor, schemas: dict[int, tuple[str, str]],
             top: bool) -> None:
    """Parse records from ``cur`` into ``rec``; top-level records update ``rec.offset``."""
    last_damaged: DamagedChunk | None = None
    while cur.pos < cur.end:
        start = cur.pos
        if cur.end - cur.pos < 9:
            raise _Damaged('cut off inside a record header')
        op = cur.take(1)[0]
        length = cur.u64()
        body = _Cursor(cur.buf, cur.pos, cur.pos + length)
        if body.end > cur.end:
            raise _Damaged(f'record at byte {start} is cut off')
        cur.pos = body.end
        if op == _OP_MESSAGE_INDEX and last_damaged is not None:
            body.u16()
            last_damaged.messages = max(last_damaged.messages, 0) + body.u32() // 16
            if top:
                rec.offset = cur.pos
            continue
        last_damaged = None
        if op == _OP_SCHEMA:
            sid = body.u16()
            name = body.string()
            body.string()   # encoding
            schemas[sid] = (name, bytes(body.take(body.u32())).decode('utf-8', 'replace'))
        elif op == _OP_CHANNEL:
            cid = body.u16()
            sid = body.u16()
            topic = body.string()
            encoding = body.string()
            name, text = schemas.get(sid, ('', ''))
            rec.channels[cid] = (topic, name, text, encoding)
        elif op == _OP_MESSAGE:
            cid = body.u16()
            body.u32()      # sequence
            log_time = body.u64()
            body.u64()      # publish time
            rec.messages.append((cid, log_time, bytes(body.take(body.end - body.pos))))
        elif op == _OP_CHUNK:
            if not top:
                raise _Damaged('nested chunk')
            rec.chunks += 1
            first = len(rec.messages)
            t0 = t1 = 0
            try:
                t0 = body.u64()
                t1 = body.u64()
                size = body.u64()
                crc = body.u32()
                rec.unchecked += crc == 0
                compression = body.string()
                data = bytes(body.take(body.u64()))
                raw = _decompress(data, compression, size, crc)
                _records(rec, _Cursor(memoryview(raw)), schemas, top=False)
            except _Damaged as exc:
                del rec.messages[first:]
                last_damaged = DamagedChunk(start, t0, t1, -1, str(exc))
                rec.damaged.append(last_damaged)
            else:
                rec.messages[first:] = sorted(rec.messages[first:], key=lambda m: m[1])
        elif op in (_OP_DATA_END, _OP_FOOTER):
            if top:
                rec.offset = cur.pos
                rec.data_end = True
            return
        if top:
            rec.offset = cur.pos


def recover_mcap(path: Path) -> RecoveredMcap:
    """Read every intact record of an MCAP file, up to the first damaged one."""
    path = Path(path)
    rec = RecoveredMcap(path)
    with open(path, 'rb') as fh:
        size = fh.seek(0, 2)
        rec.size = size
        if size < len(_MAGIC) or (fh.seek(0) == 0 and fh.read(8) != _MAGIC):
            rec.stopped = 'no MCAP magic at the start of the file'
            return rec
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            buf = memoryview(mm)
            try:
                rec.offset = len(_MAGIC)
                _records(rec, _Cursor(buf, len(_MAGIC)), {}, top=True)
                if not rec.data_end:
                    rec.stopped = (f'file ends after byte {rec.offset} without an '
                                   'end-of-data record')
            except _Damaged as exc:
                rec.stopped = f'{exc}; readable up to byte {rec.offset} of {size}'
            finally:
                buf.release()
    return rec
