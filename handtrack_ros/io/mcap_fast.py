"""Bulk reading of stream topics from an indexed MCAP file, without per-message Python work.

``rosbags`` yields one (connection, timestamp, bytes) tuple per message, which dominates the
time to read a long session (millions of IMU messages). An indexed MCAP file lists, after
every chunk, the offset of each message of each channel inside the chunk (message index
records). This module reads the file's summary (:func:`.mcap_io.read_index`), reads a chunk,
decompresses and checks it (:func:`.mcap_io.decompress`), and cuts all messages of a channel
out of it at once with numpy fancy indexing, giving ``(k, L)`` arrays of serialised messages
of equal length ``L``.

It runs on files that ``rosbags.rosbag2.Reader`` has opened (so its checks have passed) and
raises :class:`FastPathUnavailable` on anything unexpected (no summary or chunk index, a
record that is not the message the index promises); the caller then reads the same topics
through ``rosbags``' ordinary message iterator. A damaged chunk (CRC-32 mismatch, does not
decompress) raises :class:`.mcap_io.ChunkError`; the caller then goes to the recovery,
which skips that chunk.
"""
from __future__ import annotations

from pathlib import Path
import struct
from typing import Any, Iterator

import numpy as np

from .mcap_io import decompress, McapIndexError, read_index

__all__ = ['FastPathUnavailable', 'iter_messages', 'read_topics']

_OP_MESSAGE = 0x05
_OP_MESSAGE_INDEX = 0x07
_MSG_HEADER = 1 + 8 + 2 + 4 + 8 + 8   # opcode, length, channel, sequence, log/publish time


class FastPathUnavailable(Exception):
    """The file does not allow the bulk path; read it message by message instead."""


def read_topics(files: list[Path], topics: set[str], stats: dict[str, int] | None = None
                ) -> dict[str, list[np.ndarray]]:
    """Serialised messages of ``topics`` in the MCAP ``files`` as lists of ``(k, L)`` uint8
    arrays (file order).

    Every chunk read is checked against its CRC-32 (a mismatch raises
    :class:`.mcap_io.ChunkError`). ``stats`` (if given) gets ``chunks`` read and
    ``unchecked``: those written without a CRC (0, "not computed"), whose damage cannot be
    detected."""
    out: dict[str, list[np.ndarray]] = {t: [] for t in topics}
    for path in files:
        with open(path, 'rb') as bio:
            _read_file(bio, topics, out, stats)
    return out


def _read_file(bio: Any, topics: set[str], out: dict[str, list[np.ndarray]],
               stats: dict[str, int] | None) -> None:
    index = _index(bio)
    wanted = {cid: ch[0] for cid, ch in index.channels.items() if ch[0] in topics}
    if wanted and not index.chunks:
        raise FastPathUnavailable('MCAP file without a chunk index')
    for chunk in index.chunks:
        # every chunk is checked, also those without a wanted topic: what the caller then
        # reads through rosbags comes from checked chunks
        raw = _chunk_records(bio, chunk, stats)
        cids = [c for c in wanted if chunk.message_index_offsets.get(c)]
        arr = np.frombuffer(raw, dtype=np.uint8)
        for cid in cids:
            offsets = _index_offsets(bio, chunk.message_index_offsets[cid], cid)
            for rows in _cut(arr, offsets, cid):
                out[wanted[cid]].append(rows)


def _index(bio: Any) -> Any:
    try:
        return read_index(bio)
    except McapIndexError as exc:
        raise FastPathUnavailable(f'MCAP file without a usable summary: {exc}') from None


def _chunk_records(bio: Any, chunk: Any, stats: dict[str, int] | None = None) -> bytes:
    """The checked records of one chunk (:class:`.mcap_io.ChunkError` if damaged)."""
    bio.seek(chunk.chunk_start_offset)
    head = bio.read(9 + 28 + 4 + len(chunk.compression.encode()) + 8)
    if len(head) < 49 or head[0] != 0x06:
        raise FastPathUnavailable(f'no chunk record at byte {chunk.chunk_start_offset}')
    (crc,) = struct.unpack_from('<I', head, 9 + 24)
    if stats is not None:
        stats['chunks'] = stats.get('chunks', 0) + 1
        stats['unchecked'] = stats.get('unchecked', 0) + (crc == 0)
    data = bio.read(chunk.compressed_size)
    if len(data) != chunk.compressed_size:
        raise FastPathUnavailable(f'chunk at byte {chunk.chunk_start_offset} is cut off')
    return decompress(data, chunk.compression, chunk.uncompressed_size, crc)


def iter_messages(path: Path, topics: set[str]) -> Iterator[tuple[str, int, bytes]]:
    """``(topic, log time ns, data)`` of ``topics`` in one indexed MCAP file, in log-time
    order, every chunk checked (:class:`.mcap_io.ChunkError` when one is damaged; the
    messages before it have been yielded). :class:`FastPathUnavailable` (before the first
    message) when the file has no usable index or its chunks overlap in time."""
    bio = open(path, 'rb')
    try:
        index = _index(bio)
        wanted = {cid: ch[0] for cid, ch in index.channels.items() if ch[0] in topics}
        chunks = sorted(index.chunks,
                        key=lambda c: (c.message_start_time, c.chunk_start_offset))
        end = -1
        for c in chunks:
            if c.message_index_offsets and c.message_start_time < end:
                raise FastPathUnavailable('MCAP chunks overlap in time')
            if c.message_index_offsets:
                end = c.message_end_time
        for chunk in chunks:
            cids = [c for c in wanted if chunk.message_index_offsets.get(c)]
            raw = _chunk_records(bio, chunk)
            arr = np.frombuffer(raw, dtype=np.uint8)
            ts, offs, ends, chans = [], [], [], []
            for cid in cids:
                offsets = _index_offsets(bio, chunk.message_index_offsets[cid], cid)
                sizes = _check(arr, offsets, cid)
                ts.append(np.ascontiguousarray(_gather(arr, offsets + 15, 8)).view('<u8')
                          .reshape(-1))
                offs.append(offsets)
                ends.append(offsets + _MSG_HEADER + sizes)
                chans.append(np.full(len(offsets), cid, dtype=np.int64))
            if not ts:
                continue
            t_all = np.concatenate(ts)
            o_all = np.concatenate(offs)
            order = np.lexsort((o_all, t_all))
            e_all = np.concatenate(ends)
            c_all = np.concatenate(chans)
            for t_ns, off, end, cid in zip(t_all[order].tolist(), o_all[order].tolist(),
                                           e_all[order].tolist(), c_all[order].tolist()):
                yield wanted[cid], t_ns, raw[off + _MSG_HEADER:end]
    finally:
        bio.close()


def _index_offsets(bio: Any, pos: int, cid: int) -> np.ndarray:
    bio.seek(pos)
    head = bio.read(15)
    if len(head) != 15 or head[0] != _OP_MESSAGE_INDEX:
        raise FastPathUnavailable(f'no message index record at byte {pos}')
    channel, size = struct.unpack_from('<HI', head, 9)
    if channel != cid or size % 16:
        raise FastPathUnavailable(f'message index at byte {pos} does not match channel {cid}')
    body = bio.read(size)
    if len(body) != size:
        raise FastPathUnavailable(f'message index at byte {pos} is cut off')
    return np.frombuffer(body, dtype='<u8').reshape(-1, 2)[:, 1].astype(np.int64)


def _gather(arr: np.ndarray, start: np.ndarray, width: int) -> np.ndarray:
    """(k, width) copy of the byte runs of ``arr`` starting at ``start``."""
    if width == 0:
        return np.zeros((len(start), 0), dtype=np.uint8)
    return np.lib.stride_tricks.sliding_window_view(arr, width)[start]


def _check(arr: np.ndarray, offsets: np.ndarray, cid: int) -> np.ndarray:
    """The payload sizes of the message records at ``offsets`` of one channel, checked
    against the chunk (``FastPathUnavailable`` for anything but such records)."""
    if not len(offsets):
        return np.zeros(0, dtype=np.int64)
    if offsets.min() < 0 or offsets.max() + _MSG_HEADER > len(arr):
        raise FastPathUnavailable('message index points outside its chunk')
    if not np.all(arr[offsets] == _OP_MESSAGE):
        raise FastPathUnavailable('message index points at a record that is not a message')
    lengths = np.ascontiguousarray(_gather(arr, offsets + 1, 8)).view('<u8').reshape(-1)
    channel = np.ascontiguousarray(_gather(arr, offsets + 9, 2)).view('<u2').reshape(-1)
    if not np.all(channel == cid):
        raise FastPathUnavailable('message index points at a message of another channel')
    sizes = lengths.astype(np.int64) - (_MSG_HEADER - 9)
    if sizes.min() < 0 or np.any(offsets + _MSG_HEADER + sizes > len(arr)):
        raise FastPathUnavailable('message record extends past its chunk')
    return sizes


def _cut(arr: np.ndarray, offsets: np.ndarray, cid: int) -> list[np.ndarray]:
    """All messages at ``offsets`` (record starts) of one channel, grouped by length."""
    if not len(offsets):
        return []
    sizes = _check(arr, offsets, cid)
    groups = []
    for size in np.unique(sizes):
        sel = offsets[sizes == size]
        groups.append(_gather(arr, sel + _MSG_HEADER, int(size)))
    return groups
