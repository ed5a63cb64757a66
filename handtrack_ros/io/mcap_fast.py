"""Bulk reading of stream topics from an indexed MCAP file, without per-message Python work.

``rosbags`` yields one (connection, timestamp, bytes) tuple per message, which dominates the
time to read a long session (millions of IMU messages). An indexed MCAP file lists, after
every chunk, the offset of each message of each channel inside the chunk (message index
records). This module reads a chunk, decompresses it with ``rosbags``' own function, and cuts
all messages of a channel out of it at once with numpy fancy indexing, giving ``(k, L)``
arrays of serialised messages of equal length ``L``.

It works on an opened ``rosbags`` MCAP storage reader (whose summary parsing and checks
have already run) and raises :class:`FastPathUnavailable` on anything unexpected (no chunk
index, a record that is not the message the index promises); the caller then reads the
same topics through ``rosbags``' ordinary message iterator.
"""
from __future__ import annotations

import struct
from typing import Any

import numpy as np

__all__ = ['FastPathUnavailable', 'mcap_storages', 'read_topics']

_OP_MESSAGE = 0x05
_OP_MESSAGE_INDEX = 0x07
_MSG_HEADER = 1 + 8 + 2 + 4 + 8 + 8   # opcode, length, channel, sequence, log/publish time


class FastPathUnavailable(Exception):
    """The file does not allow the bulk path; read it message by message instead."""


def mcap_storages(reader: Any) -> list[Any]:
    """The MCAP storage readers behind an opened ``rosbags.rosbag2.Reader`` (or [])."""
    storage = getattr(reader, 'storage', None)
    parts = getattr(storage, 'storages', [storage])
    out = [p for p in parts if type(p).__name__ == 'McapReader']
    return out if len(out) == len(parts) else []


def read_topics(storages: list[Any], topics: set[str], stats: dict[str, int] | None = None
                ) -> dict[str, list[np.ndarray]]:
    """Serialised messages of ``topics`` as lists of ``(k, L)`` uint8 arrays (file order).

    Every chunk read is checked against its CRC-32 (``rosbags``' ``decompress``; a mismatch
    raises its ReaderError and the caller falls back to the recovery, which skips the damaged
    chunk). ``stats`` (if given) gets ``chunks`` read and ``unchecked``: those written
    without a CRC (0, "not computed"), whose damage cannot be detected."""
    try:
        from rosbags.rosbag2.storage_mcap import decompress
    except ImportError:  # pragma: no cover - rosbags internals moved
        raise FastPathUnavailable('rosbags MCAP decompression not available') from None
    out: dict[str, list[np.ndarray]] = {t: [] for t in topics}
    for st in storages:
        chunks = getattr(st, 'chunks', None)
        channels = getattr(st, 'channels', None)
        bio = getattr(st, 'bio', None)
        if not chunks or channels is None or bio is None:
            raise FastPathUnavailable('MCAP file without a chunk index')
        wanted = {cid: ch.topic for cid, ch in channels.items() if ch.topic in topics}
        if not wanted:
            continue
        for chunk in sorted(chunks, key=lambda c: c.chunk_start_offset):
            cids = [c for c in wanted if chunk.message_index_offsets.get(c)]
            if not cids:
                continue
            bio.seek(chunk.chunk_start_offset + 9 + 24)
            (crc,) = struct.unpack('<I', bio.read(4))
            if stats is not None:
                stats['chunks'] = stats.get('chunks', 0) + 1
                stats['unchecked'] = stats.get('unchecked', 0) + (crc == 0)
            bio.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
            data = bio.read(chunk.compressed_size)
            raw = decompress(data, chunk.compression, chunk.uncompressed_size, crc)
            arr = np.frombuffer(raw, dtype=np.uint8)
            for cid in cids:
                offsets = _index_offsets(bio, chunk.message_index_offsets[cid], cid)
                for rows in _cut(arr, offsets, cid):
                    out[wanted[cid]].append(rows)
    return out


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


def _cut(arr: np.ndarray, offsets: np.ndarray, cid: int) -> list[np.ndarray]:
    """All messages at ``offsets`` (record starts) of one channel, grouped by length."""
    if not len(offsets):
        return []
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
    groups = []
    for size in np.unique(sizes):
        sel = offsets[sizes == size]
        groups.append(_gather(arr, sel + _MSG_HEADER, int(size)))
    return groups
