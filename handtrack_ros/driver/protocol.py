"""Binary frame format of the IMU base unit, and a streaming parser for it.

One frame carries one sample instant of every IMU that is plugged in. Two versions exist;
the parser reads both, :func:`encode_frame` writes version 2 unless told otherwise. All
fields are little-endian::

    offset  size      field
    0       2         sync bytes 0xA5 0x5A
    2       2         length L (uint16): bytes from offset 4 up to, excluding, the CRC
    4       1         format version (1 or 2)
    5       1         flags (reserved, 0)
    6       2         sequence counter (uint16, +1 per frame, wraps 65535 -> 0)
    8       4         device timestamp of the sample instant, microseconds (uint32, wraps)
    12      4         present mask: bit i set = IMU SEGMENTS[i] delivered a sample (17 bits)
    16      4         magnetometer mask: bit i set = IMU i carries a magnetometer sample
                      in this frame (a subset of the present mask)
    20      12 n      per present IMU, in SEGMENTS order: acc x, y, z, gyr x, y, z (int16)
    20+12n  6 m       per IMU with a magnetometer sample, in SEGMENTS order: mag x, y, z
    4+L     4         version 2: CRC-32 (ISO-HDLC, the CRC of zlib/binascii.crc32: poly
                      0x04C11DB7 reflected, init and final xor 0xFFFFFFFF) over offsets
                      0 .. 4+L-1 (sync to the last data byte); frame size L + 8
    4+L     2         version 1: CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no
                      reflection) over offsets 2 .. 4+L-1; frame size L + 6

with n = popcount(present mask), m = popcount(magnetometer mask), so L = 16 + 12 n + 6 m
(16 ... 322 bytes); a version 2 frame is 24 ... 330 bytes, a version 1 frame 22 ... 328.

Why version 2: a frame cut short and followed by the next frame is checked against bytes
of that next frame. A 16-bit CRC lets 1 in 65 536 of these through (data from the wrong
place, e.g. |acc| 129 m/s^2 for a true 9.81); a 32-bit CRC lets 1 in 4.3e9 through.
CRC-32 rather than CRC-32C (Castagnoli) because it is in the standard library as C code
(``binascii.crc32``, 0.3 us for 326 bytes; a pure-Python CRC-32C takes 35 us, more than the
whole per-frame budget); for frames this short both detect every burst of up to 32 bits
and, CRC-32, every error of up to 4 bits (Hamming distance 5 up to 2974 bits, Koopman).

A frame candidate is accepted only when: the sync is there, the version is 1 or 2, the
masks use only the 17 IMU bits and the magnetometer mask is a subset of the present
mask, L equals 16 + 12 n + 6 m, and the CRC matches. The sequence counter is then checked
against the previous frame: a gap counts the missing frames, a repeat of the previous
frame (same sequence counter and device time) is dropped as a duplicate, a step back is a
restart.

Raw values are signed counts of the sensor's full-scale range (:class:`FullScale`):
``value = count * full_scale / 32768`` in the sensor's unit (g, deg/s, uT) before the
conversion to SI and the per-sensor calibration (:mod:`handtrack_ros.driver.calibration`).

Everything here is a pure function of bytes. :func:`decode_frame` raises a
:class:`ProtocolError` subclass for a bad frame; :class:`FrameParser` takes arbitrary
chunks of a byte stream, yields every intact frame, counts every error and never stops.
After a bad candidate it searches again from the byte after that candidate's sync (never
from its claimed end), so an intact frame next to a damaged one is always found.
"""
from __future__ import annotations

import binascii
from dataclasses import dataclass, fields
import math
import struct
from typing import Callable, Iterable, Iterator

import numpy as np

from ..core.model import SEGMENTS

__all__ = [
    'SYNC', 'VERSION', 'VERSIONS', 'N_IMUS', 'HEADER_SIZE', 'MIN_LENGTH', 'MAX_LENGTH',
    'MAX_FRAME_SIZE', 'CRC_SIZE', 'ALL_MASK', 'GRAVITY', 'ProtocolError', 'SyncError',
    'FrameHeaderError', 'FrameLengthError', 'TruncatedFrameError', 'CrcError', 'EncodeError',
    'FullScale', 'Frame', 'ParserStats', 'FrameParser', 'crc16', 'crc32', 'encode_frame',
    'decode_frame', 'mask_from_bools', 'bools_from_mask', 'frame_length', 'frame_size',
    'iter_frames',
]

SYNC = b'\xa5\x5a'
VERSION = 2                              # written by default
VERSIONS = (1, 2)                        # read
N_IMUS = len(SEGMENTS)
ALL_MASK = (1 << N_IMUS) - 1
HEADER_SIZE = 20                         # sync .. magnetometer mask
MIN_LENGTH = HEADER_SIZE - 4             # L of a frame without any IMU
MAX_LENGTH = MIN_LENGTH + N_IMUS * 18    # every IMU with acc, gyr and mag
CRC_SIZE = {1: 2, 2: 4}                  # bytes of the CRC per version
MAX_FRAME_SIZE = MAX_LENGTH + 4 + max(CRC_SIZE.values())
GRAVITY = 9.80665                        # standard gravity, m/s^2 per g

_HEAD = struct.Struct('<2sHBBHIII')      # sync, length, version, flags, seq, t_us, masks
_CRC16 = struct.Struct('<H')
_CRC32 = struct.Struct('<I')
_I16 = np.dtype('<i2')
_POP = [bin(i).count('1') for i in range(256)]
_TRAIL = {1: 6, 2: 8}                    # frame size - L per version


class ProtocolError(ValueError):
    """A byte sequence is not a valid frame (base class of all frame errors)."""


class SyncError(ProtocolError):
    """The bytes do not start with the sync pattern."""


class FrameHeaderError(ProtocolError):
    """Unknown format version, mask bits beyond the 17 IMUs, or a magnetometer bit set for
    an IMU that is not present."""


class FrameLengthError(ProtocolError):
    """The length field is out of range (oversize/short) or disagrees with the masks."""


class TruncatedFrameError(ProtocolError):
    """Fewer bytes than the length field announces (only from :func:`decode_frame`)."""


class CrcError(ProtocolError):
    """The CRC does not match the frame contents."""


class EncodeError(ProtocolError):
    """Values that cannot be put into a frame (out of range, wrong shape)."""


def crc16(data: bytes | bytearray | memoryview, init: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF); ``crc16(b'123456789') == 0x29B1``."""
    return binascii.crc_hqx(data, init)


def crc32(data: bytes | bytearray | memoryview) -> int:
    """CRC-32/ISO-HDLC (zlib's); ``crc32(b'123456789') == 0xCBF43926``."""
    return binascii.crc32(data)


def _popcount(mask: int) -> int:
    return _POP[mask & 0xFF] + _POP[(mask >> 8) & 0xFF] + _POP[(mask >> 16) & 0xFF] + \
        _POP[(mask >> 24) & 0xFF]


def frame_length(present: int, mag_mask: int) -> int:
    """The length field L of a frame with these masks."""
    return MIN_LENGTH + 12 * _popcount(present) + 6 * _popcount(mag_mask)


def frame_size(length: int, version: int = VERSION) -> int:
    """Bytes of a whole frame with length field ``length`` in format ``version``."""
    return length + _TRAIL[version]


def mask_from_bools(flags: Iterable[bool] | np.ndarray) -> int:
    """Bitmask (bit i = SEGMENTS[i]) from a length-17 boolean sequence."""
    a = np.asarray(flags, dtype=bool).reshape(-1)
    if a.shape != (N_IMUS,):
        raise EncodeError(f'mask: expected {N_IMUS} flags, got {a.shape[0]}')
    return int(np.dot(a.astype(np.int64), 1 << np.arange(N_IMUS, dtype=np.int64)))


_BITS = 1 << np.arange(N_IMUS, dtype=np.int64)


def bools_from_mask(mask: int) -> np.ndarray:
    """(17,) bool array from a bitmask."""
    return (int(mask) & _BITS) != 0


class _MaskBools:
    """Read-only (17,) bool arrays of the masks seen, with their counts: a stream has a
    handful of distinct masks (all present, a strip unplugged), so the hot path looks them
    up instead of building them per frame. At most ``limit`` kept (then cleared)."""

    def __init__(self, limit: int = 256) -> None:
        self.limit = limit
        self._d: dict[int, tuple[np.ndarray, int]] = {}

    def __call__(self, mask: int) -> tuple[np.ndarray, int]:
        hit = self._d.get(mask)
        if hit is None:
            if len(self._d) >= self.limit:
                self._d.clear()
            b = bools_from_mask(mask)
            b.flags.writeable = False
            hit = self._d[mask] = (b, int(b.sum()))
        return hit


_mask_bools = _MaskBools()


@dataclass(frozen=True)
class FullScale:
    """Full-scale ranges of the sensors as configured in the base unit.

    acc_g: accelerometer range, +-g (default 16 g); gyr_dps: gyroscope range, +-deg/s
    (default 2000 dps); mag_ut: magnetometer range, +-microtesla (default 1300 uT).
    One count is ``range / 32768`` of the unit.
    """
    acc_g: float = 16.0
    gyr_dps: float = 2000.0
    mag_ut: float = 1300.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f'FullScale.{f.name}: expected a positive number, got {v!r}')

    @property
    def acc_lsb(self) -> float:
        """m/s^2 per count."""
        return self.acc_g * GRAVITY / 32768.0

    @property
    def gyr_lsb(self) -> float:
        """rad/s per count."""
        return math.radians(self.gyr_dps) / 32768.0

    @property
    def mag_lsb(self) -> float:
        """tesla per count."""
        return self.mag_ut * 1e-6 / 32768.0

    def lsb(self, kind: str) -> float:
        """SI units per count for 'acc', 'gyr' or 'mag'."""
        try:
            return {'acc': self.acc_lsb, 'gyr': self.gyr_lsb, 'mag': self.mag_lsb}[kind]
        except KeyError:
            raise ValueError(f'unknown sensor kind {kind!r} (acc, gyr, mag)') from None

    def to_counts(self, kind: str, si: np.ndarray) -> np.ndarray:
        """Round SI values to int16 counts, saturating at the range like the sensor does
        (NaN becomes 0)."""
        c = np.rint(np.nan_to_num(np.asarray(si, dtype=float)) / self.lsb(kind))
        return np.clip(c, -32768, 32767).astype(np.int16)


@dataclass(frozen=True)
class Frame:
    """One decoded frame. Arrays are (17, 3) int16 counts in SEGMENTS order, zero for IMUs
    that are absent (acc, gyr) or have no magnetometer sample in this frame (mag)."""
    seq: int
    t_us: int
    present: int
    mag_mask: int
    acc: np.ndarray
    gyr: np.ndarray
    mag: np.ndarray
    flags: int = 0

    @property
    def present_bools(self) -> np.ndarray:
        return _mask_bools(self.present)[0].copy()

    @property
    def mag_bools(self) -> np.ndarray:
        return _mask_bools(self.mag_mask)[0].copy()


def encode_frame(seq: int, t_us: int, acc: np.ndarray, gyr: np.ndarray,
                 mag: np.ndarray | None = None, present: int | np.ndarray | None = None,
                 mag_mask: int | np.ndarray | None = None, flags: int = 0,
                 version: int = VERSION) -> bytes:
    """Build one frame in format ``version`` (2 by default, 1 as old base units send).

    ``acc``, ``gyr``, ``mag``: (17, 3) integer counts (rows of absent IMUs are ignored).
    ``present``/``mag_mask``: bitmask or (17,) bools; default all present / no
    magnetometer (or all present IMUs when ``mag`` is given). ``seq`` is taken modulo
    2^16 and ``t_us`` modulo 2^32 (both wrap on the device).
    """
    present = ALL_MASK if present is None else present
    if not isinstance(present, (int, np.integer)):
        present = mask_from_bools(present)
    if mag_mask is None:
        mag_mask = present if mag is not None else 0
    elif not isinstance(mag_mask, (int, np.integer)):
        mag_mask = mask_from_bools(mag_mask)
    present, mag_mask = int(present), int(mag_mask)
    if present & ~ALL_MASK or mag_mask & ~present:
        raise EncodeError(f'masks: present 0x{present:05x}, mag 0x{mag_mask:05x} '
                          '(mag must be a subset of present, 17 bits)')
    if mag_mask and mag is None:
        raise EncodeError('mag_mask set but no magnetometer values given')
    if not 0 <= flags <= 255:
        raise EncodeError(f'flags: {flags} is not a byte')
    if version not in VERSIONS:
        raise EncodeError(f'version: {version!r} (known: {VERSIONS})')
    pb = bools_from_mask(present)
    parts = []
    for name, arr, sel in (('acc', acc, pb), ('gyr', gyr, pb)):
        a = np.asarray(arr)
        if a.shape != (N_IMUS, 3):
            raise EncodeError(f'{name}: expected shape ({N_IMUS}, 3), got {a.shape}')
        parts.append(a)
    acc_a, gyr_a = parts
    block = np.concatenate([acc_a[pb], gyr_a[pb]], axis=1)
    data = [block]
    if mag_mask:
        m = np.asarray(mag)
        if m.shape != (N_IMUS, 3):
            raise EncodeError(f'mag: expected shape ({N_IMUS}, 3), got {m.shape}')
        data.append(m[bools_from_mask(mag_mask)])
    out = []
    for d in data:
        if d.size and (d.min() < -32768 or d.max() > 32767 or not np.all(np.isfinite(d))):
            raise EncodeError('values outside int16 (clip with FullScale.to_counts first)')
        out.append(np.asarray(d).astype(_I16).tobytes())
    length = frame_length(present, mag_mask)
    body = _HEAD.pack(SYNC, length, version, flags, seq & 0xFFFF, t_us & 0xFFFFFFFF,
                      present, mag_mask) + b''.join(out)
    if version == 1:
        return body + _CRC16.pack(crc16(memoryview(body)[2:]))
    return body + _CRC32.pack(crc32(body))


def _header_problem(version: int, length: int, present: int,
                    mag_mask: int) -> ProtocolError | None:
    """The reason a header is not acceptable, or None (nothing is raised on the hot path:
    most rejected candidates are sync patterns inside data or garbage)."""
    if version != 2 and version != 1:
        return FrameHeaderError(f'unknown format version {version}')
    if present & ~ALL_MASK or mag_mask & ~present:
        return FrameHeaderError(f'bad masks: present 0x{present:x}, mag 0x{mag_mask:x}')
    if not MIN_LENGTH <= length <= MAX_LENGTH:
        return FrameLengthError(f'length {length} outside [{MIN_LENGTH}, {MAX_LENGTH}]')
    if length != MIN_LENGTH + 12 * _popcount(present) + 6 * _popcount(mag_mask):
        return FrameLengthError(f'length {length} but the masks need '
                                f'{frame_length(present, mag_mask)}')
    return None


def _check_header(version: int, length: int, present: int, mag_mask: int) -> None:
    exc = _header_problem(version, length, present, mag_mask)
    if exc is not None:
        raise exc


def _crc_ok(buf, version: int, total: int) -> bool:
    """CRC check of the complete candidate ``buf[:total]``."""
    if version == 2:
        return binascii.crc32(memoryview(buf)[:total - 4]) == \
            _CRC32.unpack_from(buf, total - 4)[0]
    return binascii.crc_hqx(memoryview(buf)[2:total - 2], 0xFFFF) == \
        _CRC16.unpack_from(buf, total - 2)[0]


def _unpack(buf, off: int, seq: int, t_us: int, present: int, mag_mask: int,
            flags: int) -> Frame:
    pb, n = _mask_bools(present)
    if n == N_IMUS:                  # all present (the common case): no scatter
        block = np.frombuffer(buf, _I16, n * 6, off + HEADER_SIZE).reshape(n, 6)
        acc = block[:, :3].copy()
        gyr = block[:, 3:].copy()
    else:
        acc = np.zeros((N_IMUS, 3), np.int16)
        gyr = np.zeros((N_IMUS, 3), np.int16)
        if n:
            block = np.frombuffer(buf, _I16, n * 6, off + HEADER_SIZE).reshape(n, 6)
            acc[pb] = block[:, :3]
            gyr[pb] = block[:, 3:]
    mag = np.zeros((N_IMUS, 3), np.int16)
    if mag_mask:
        mb, m = _mask_bools(mag_mask)
        mag[mb] = np.frombuffer(buf, _I16, m * 3, off + HEADER_SIZE + 12 * n).reshape(m, 3)
    return Frame(seq, t_us, present, mag_mask, acc, gyr, mag, flags)


def decode_frame(data: bytes | bytearray | memoryview) -> Frame:
    """Decode exactly one frame (version 1 or 2) at the start of ``data`` (trailing bytes
    are ignored).

    Raises :class:`SyncError`, :class:`FrameHeaderError`, :class:`FrameLengthError`,
    :class:`TruncatedFrameError` or :class:`CrcError`.
    """
    buf = bytes(data)
    if len(buf) < HEADER_SIZE:
        if buf[:2] != SYNC[:len(buf[:2])]:
            raise SyncError('no sync pattern at the start')
        raise TruncatedFrameError(f'{len(buf)} bytes, the header alone needs {HEADER_SIZE}')
    sync, length, version, flags, seq, t_us, present, mag_mask = _HEAD.unpack_from(buf)
    if sync != SYNC:
        raise SyncError('no sync pattern at the start')
    _check_header(version, length, present, mag_mask)
    total = length + _TRAIL[version]
    if len(buf) < total:
        raise TruncatedFrameError(f'{len(buf)} bytes, the frame needs {total}')
    if not _crc_ok(buf, version, total):
        raise CrcError(f'CRC mismatch in frame seq {seq} (version {version})')
    return _unpack(buf, 0, seq, t_us, present, mag_mask, flags)


@dataclass
class ParserStats:
    """Counters of a :class:`FrameParser` (never reset except by :meth:`FrameParser.reset`
    with ``counters=True``). Every byte fed ends up in an accepted frame, in
    ``bytes_discarded`` or in :attr:`FrameParser.pending`.

    frames: intact frames decoded (v1_frames of them in format version 1); bytes_in: bytes
    fed; bytes_discarded: bytes thrown away (garbage and rejected candidates); resyncs:
    contiguous runs of skipped bytes. Rejected frame candidates by cause: crc_errors (the
    CRC does not match and no other frame starts inside the candidate), truncated_frames
    (the candidate is cut short: another frame starts inside its claimed length, or the
    stream ended inside it), header_errors (unknown version, bad masks), length_errors
    (length out of range or not 16 + 12 n + 6 m). Every sync pattern in garbage is a
    candidate, so these can exceed the number of damaged frames. By the sequence counter:
    seq_gaps: gaps; lost_frames: frames missing in those gaps (each frame that did not
    arrive intact is one of them, except before the first and after the last frame
    received, which no counter can show); seq_restarts: the counter stepped back (device restart
    or reordering, not counted as loss); duplicates: a frame equal in sequence counter and
    device time to the one before, dropped.
    """
    frames: int = 0
    v1_frames: int = 0
    bytes_in: int = 0
    bytes_discarded: int = 0
    resyncs: int = 0
    crc_errors: int = 0
    truncated_frames: int = 0
    header_errors: int = 0
    length_errors: int = 0
    seq_gaps: int = 0
    lost_frames: int = 0
    seq_restarts: int = 0
    duplicates: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def errors(self) -> int:
        """Rejected frame candidates of every cause."""
        return self.crc_errors + self.truncated_frames + self.header_errors + \
            self.length_errors


class FrameParser:
    """Streaming frame decoder: :meth:`feed` any chunks, get the intact frames back.

    The parser keeps at most one frame's worth of undecided bytes. A candidate is a sync
    pattern followed by an acceptable header; when it fails its CRC the parser searches
    again from the byte after its sync, never from its claimed end, so an intact frame
    that starts inside a damaged one (a frame cut short, bytes dropped) is found. While
    a candidate is incomplete, the bytes already there are searched for a complete intact
    frame; if one is found the candidate was cut short and is dropped at once, so the
    frame after a truncated one is not held back until the truncated one's claimed end.
    Each rejected candidate is passed as a typed :class:`ProtocolError` to ``on_error``
    (if given) and counted in :attr:`stats`.
    """

    def __init__(self, on_error: Callable[[ProtocolError], None] | None = None) -> None:
        self._buf = bytearray()
        self._on_error = on_error
        self.stats = ParserStats()
        self._last_seq: int | None = None
        self._last_t_us: int | None = None
        self._hunting = False     # inside a run of skipped bytes
        self._pos = 0             # stream offset of _buf[0]
        self._suspect: tuple[int, CrcError] | None = None   # (end offset, error)
        self.last_error: ProtocolError | None = None
        self.last_version: int | None = None

    def reset(self, counters: bool = False) -> None:
        """Forget buffered bytes and the sequence history (e.g. after a reconnect). The
        bytes held back are counted as discarded (a started frame as truncated)."""
        self.flush()
        self._last_seq = None
        self._last_t_us = None
        if counters:
            self.stats = ParserStats()

    def flush(self) -> None:
        """End of the stream: count what is held back (a started frame is truncated,
        anything else is garbage) and forget it."""
        buf = self._buf
        if len(buf) >= 2 and buf[:2] == SYNC:
            if len(buf) < HEADER_SIZE or _header_problem(*_peek(buf)) is None:
                self._settle(self._pos)
                self._count(TruncatedFrameError(f'stream ended {len(buf)} bytes into a '
                                                'frame'))
        self._settle(self._pos + len(buf))
        self._skip(len(buf))
        self._hunting = False

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def _count(self, exc: ProtocolError) -> None:
        st = self.stats
        if isinstance(exc, CrcError):
            st.crc_errors += 1
        elif isinstance(exc, TruncatedFrameError):
            st.truncated_frames += 1
        elif isinstance(exc, FrameLengthError):
            st.length_errors += 1
        else:
            st.header_errors += 1
        self.last_error = exc
        if self._on_error is not None:
            self._on_error(exc)

    def _settle(self, pos: int) -> None:
        """Decide the pending CRC failure once the scan has reached stream offset ``pos``
        at a header that is acceptable (or has passed the failed candidate's end): a
        frame starting inside the failed candidate means it was cut short."""
        if self._suspect is None:
            return
        end, exc = self._suspect
        if pos < end:
            self._suspect = None
            self._count(TruncatedFrameError(f'{exc}: cut short, a frame starts '
                                            f'{end - pos} bytes before its end'))
        else:
            self._suspect = None
            self._count(exc)

    def _skip(self, n: int) -> None:
        if n <= 0:
            return
        if not self._hunting:
            self.stats.resyncs += 1
            self._hunting = True
        self.stats.bytes_discarded += n
        self._pos += n
        del self._buf[:n]
        if self._suspect is not None and self._pos >= self._suspect[0]:
            self._settle(self._pos)

    def _sequence(self, seq: int) -> None:
        if self._last_seq is not None:
            gap = (seq - self._last_seq - 1) & 0xFFFF
            if gap >= 0x8000:
                self.stats.seq_restarts += 1
            elif gap:
                self.stats.seq_gaps += 1
                self.stats.lost_frames += gap
        self._last_seq = seq

    def _complete_inside(self, buf: bytearray) -> int:
        """Offset > 0 of a complete intact frame inside the incomplete candidate at 0,
        or -1."""
        i = buf.find(SYNC, 1)
        n = len(buf)
        while 0 < i <= n - HEADER_SIZE:
            _, length, version, _, _, _, present, mag_mask = _HEAD.unpack_from(buf, i)
            if _header_problem(version, length, present, mag_mask) is None:
                total = length + _TRAIL[version]
                if i + total <= n and _crc_ok(memoryview(buf)[i:], version, total):
                    return i
            i = buf.find(SYNC, i + 1)
        return -1

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Add bytes; return the frames completed by them, in stream order."""
        st = self.stats
        st.bytes_in += len(data)
        buf = self._buf
        buf += data
        out: list[Frame] = []
        while True:
            start = buf.find(SYNC)
            if start < 0:
                # keep a trailing first sync byte, it may be completed by the next chunk
                self._skip(len(buf) - (1 if buf[-1:] == SYNC[:1] else 0))
                return out
            if start:
                self._skip(start)
            if len(buf) < HEADER_SIZE:
                return out
            _, length, version, flags, seq, t_us, present, mag_mask = _HEAD.unpack_from(buf)
            exc = _header_problem(version, length, present, mag_mask)
            if exc is not None:
                self._count(exc)
                self._skip(1)
                continue
            if self._suspect is not None:
                self._settle(self._pos)
            total = length + (8 if version == 2 else 6)
            if len(buf) < total:
                inner = self._complete_inside(buf)
                if inner < 0:
                    return out
                self._count(TruncatedFrameError(
                    f'frame seq {seq} cut short after {inner} of {total} bytes'))
                self._skip(inner)
                continue
            if not _crc_ok(buf, version, total):
                self._suspect = (self._pos + total,
                                 CrcError(f'CRC mismatch in frame seq {seq} '
                                          f'(version {version})'))
                self._skip(1)
                continue
            self._hunting = False
            if seq == self._last_seq and t_us == self._last_t_us:
                st.duplicates += 1
                st.bytes_discarded += total
            else:
                out.append(_unpack(buf, 0, seq, t_us, present, mag_mask, flags))
                self._last_t_us = t_us
                st.frames += 1
                if version == 1:
                    st.v1_frames += 1
                self.last_version = version
                self._sequence(seq)
            del buf[:total]
            self._pos += total


def _peek(buf) -> tuple[int, int, int, int]:
    _, length, version, _, _, _, present, mag_mask = _HEAD.unpack_from(buf)
    return version, length, present, mag_mask


def iter_frames(chunks: Iterable[bytes], parser: FrameParser | None = None) -> Iterator[Frame]:
    """Decode a whole byte stream given as chunks (e.g. a replayed capture)."""
    p = parser if parser is not None else FrameParser()
    for chunk in chunks:
        yield from p.feed(chunk)
