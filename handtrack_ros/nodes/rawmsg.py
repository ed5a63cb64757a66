"""Serialised (CDR) messages on the hot paths of the nodes, without Python message objects.

rclpy builds a Python object tree for every message it takes (``sensor_msgs/Imu``: about
20 µs) and converts one back for every message it publishes; at 34 raw messages per frame
that, not the algorithm, bounds the separate-process chain. The types used per frame have a
layout that is fixed once their strings and sequence lengths are:

* taking: ``create_subscription(..., raw=True)`` hands the callback the serialised bytes;
  :func:`parse_imu` / :func:`parse_mag` read the stamp and the vectors with ``struct``
  (CDR: 4-byte encapsulation header, then the Header with its frame_id string, then
  8-byte-aligned float64 fields);
* publishing: ``Publisher.publish(bytes)`` sends serialised bytes; :class:`RawTemplate`
  serialises one template message with rclpy itself (so layout and padding are rclpy's),
  locates its float64 block by sentinel values, and per message only writes the stamp and
  the values into a copy.

Both directions give the same messages bit for bit as the object route (checked in
test/test_live_units.py).
"""
from __future__ import annotations

import struct
from typing import Any

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message

__all__ = ['parse_imu', 'parse_mag', 'parse_pose_array', 'RawLayout', 'RawTemplate',
           'RawFormatError', 'RawSampleMessages']

_STAMP = {True: struct.Struct('<iII'), False: struct.Struct('>iII')}   # sec, nsec, len(frame)
_D3 = {True: struct.Struct('<3d'), False: struct.Struct('>3d')}
_U32 = {True: struct.Struct('<I'), False: struct.Struct('>I')}
_IMU_TAIL = 37 * 8      # orientation 4, covariance 9, angular_velocity 3, cov 9, lin_acc 3, cov 9
_MAG_TAIL = 12 * 8      # magnetic_field 3, covariance 9


class RawFormatError(ValueError):
    """Bytes that are not a CDR message of the expected type."""


def _header(data: bytes) -> tuple[bool, int, int]:
    """(little endian, stamp ns, offset of the first 8-aligned field after the Header)."""
    if len(data) < 16 or data[0] != 0 or data[1] not in (0, 1):
        raise RawFormatError('not a CDR encapsulation header')
    le = data[1] == 1
    sec, nsec, n = _STAMP[le].unpack_from(data, 4)
    off = 16 + n
    off += (-(off - 4)) % 8          # alignment is counted from the end of the 4-byte header
    return le, sec * 1_000_000_000 + nsec, off


def parse_imu(data: bytes) -> tuple[int, tuple, tuple]:
    """sensor_msgs/Imu: (stamp ns, angular_velocity (x, y, z), linear_acceleration)."""
    le, stamp, off = _header(data)
    if len(data) != off + _IMU_TAIL:
        raise RawFormatError(f'Imu: {len(data)} bytes, expected {off + _IMU_TAIL}')
    d3 = _D3[le]
    return stamp, d3.unpack_from(data, off + 13 * 8), d3.unpack_from(data, off + 25 * 8)


def parse_mag(data: bytes) -> tuple[int, tuple]:
    """sensor_msgs/MagneticField: (stamp ns, magnetic_field (x, y, z))."""
    le, stamp, off = _header(data)
    if len(data) != off + _MAG_TAIL:
        raise RawFormatError(f'MagneticField: {len(data)} bytes, expected {off + _MAG_TAIL}')
    return stamp, _D3[le].unpack_from(data, off)


def parse_pose_array(data: bytes) -> tuple[int, np.ndarray]:
    """geometry_msgs/PoseArray: (stamp ns, (n, 7) float64: position x y z, orientation
    x y z w per pose)."""
    le, stamp, off = _header(data)
    # the poses' length field is 4-aligned right after the frame_id (before the 8 padding)
    n_off = 16 + _U32[le].unpack_from(data, 12)[0]
    n_off += (-(n_off - 4)) % 4
    if len(data) < n_off + 4:
        raise RawFormatError('PoseArray: truncated')
    n = _U32[le].unpack_from(data, n_off)[0]
    start = n_off + 4
    start += (-(start - 4)) % 8
    if len(data) != start + 56 * n:
        raise RawFormatError(f'PoseArray: {len(data)} bytes for {n} poses')
    vals = np.frombuffer(data, dtype='<f8' if le else '>f8', count=7 * n, offset=start)
    return stamp, vals.reshape(n, 7)


class RawTemplate:
    """Serialised messages of one type whose float64 values sit in one contiguous block.

    ``msg``: a template message (strings and sequence lengths as they will be sent);
    ``setter(msg, values)`` writes ``n`` float64 values into it (the block). The template
    is serialised with rclpy once with sentinel values to find the block; :meth:`encode`
    then returns the bytes of the message with the given stamp and values.
    """

    def __init__(self, msg: Any, n: int, setter) -> None:
        self.n = n
        sentinel = 1.0e-300 * (np.arange(n, dtype=np.float64) + 3.0)
        setter(msg, sentinel)
        msg.header.stamp.sec = 1
        msg.header.stamp.nanosec = 2
        raw = bytearray(serialize_message(msg))
        if raw[:2] != b'\x00\x01' or struct.unpack_from('<iI', raw, 4) != (1, 2):
            raise RawFormatError('template: not little-endian CDR with the stamp at 4..12')
        key = sentinel.astype('<f8').tobytes()
        start = bytes(raw).find(key)
        if start < 0:
            raise RawFormatError('template: float block not found')
        self._buf = raw
        self._view = np.frombuffer(self._buf, dtype=np.uint8)
        self.start = start
        self.type = type(msg)

    def encode(self, stamp_ns: int, values: np.ndarray) -> bytes:
        """Bytes of the template with this stamp and these n float64 values."""
        buf = self._buf
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        struct.pack_into('<iI', buf, 4, sec, nsec)
        v = np.ascontiguousarray(values, dtype='<f8').reshape(-1)
        if v.size != self.n:
            raise ValueError(f'expected {self.n} values, got {v.size}')
        self._view[self.start:self.start + 8 * self.n] = v.view(np.uint8)
        return bytes(buf)

    def decode(self, data: bytes):
        """The message object of bytes (for checks and tests)."""
        return deserialize_message(data, self.type)


class RawLayout:
    """Serialised messages with several stamps and numeric blocks at fixed offsets (a
    MarkerArray of fixed point counts): the generalisation of :class:`RawTemplate`.

    ``msg``: the template; ``stamps``: the builtin_interfaces/Time objects inside it that
    carry the message stamp; ``blocks``: (setter(msg, values), n, dtype) per block of n
    contiguous float64 or float32 values (a sequence of Points, of ColorRGBA). The template
    is serialised once with sentinel stamps and values to find the offsets;
    :meth:`encode` then writes the stamp and each block's values into a copy.
    """

    _SEC, _NSEC = 0x3141592, 0x2718281

    def __init__(self, msg: Any, stamps: list, blocks: list) -> None:
        for st in stamps:
            st.sec, st.nanosec = self._SEC, self._NSEC
        keys = []
        for k, (setter, n, dtype) in enumerate(blocks):
            dt = np.dtype(dtype)
            tiny = 1.0e-300 if dt == np.float64 else 1.0e-36
            sentinel = (tiny * (1000.0 * (k + 1) + np.arange(n) + 3.0)).astype(dt)
            setter(msg, sentinel)
            keys.append((sentinel.astype(dt.newbyteorder('<')).tobytes(), n, dt))
        raw = bytearray(serialize_message(msg))
        if raw[:2] != b'\x00\x01':
            raise RawFormatError('layout: not little-endian CDR')
        st_key = struct.pack('<iI', self._SEC, self._NSEC)
        self.stamp_offsets = _find_all(bytes(raw), st_key)
        if len(self.stamp_offsets) != len(stamps):
            raise RawFormatError(f'layout: {len(self.stamp_offsets)} stamps found, '
                                 f'{len(stamps)} expected')
        self.blocks = []
        for key, n, dt in keys:
            found = _find_all(bytes(raw), key)
            if len(found) != 1:
                raise RawFormatError(f'layout: a block of {n} {dt} found {len(found)} times')
            self.blocks.append((found[0], n, dt.newbyteorder('<')))
        self._buf = raw
        self._view = np.frombuffer(self._buf, dtype=np.uint8)
        self.type = type(msg)

    def encode(self, stamp_ns: int, *values: np.ndarray) -> bytes:
        """Bytes of the template with this stamp and these values, one array per block."""
        if len(values) != len(self.blocks):
            raise ValueError(f'expected {len(self.blocks)} blocks, got {len(values)}')
        buf = self._buf
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        for off in self.stamp_offsets:
            struct.pack_into('<iI', buf, off, sec, nsec)
        for (off, n, dt), v in zip(self.blocks, values):
            v = np.ascontiguousarray(v, dtype=dt).reshape(-1)
            if v.size != n:
                raise ValueError(f'expected {n} values, got {v.size}')
            self._view[off:off + v.nbytes] = v.view(np.uint8)
        return bytes(buf)

    def decode(self, data: bytes):
        """The message object of bytes (for checks and tests)."""
        return deserialize_message(data, self.type)


def _find_all(data: bytes, key: bytes) -> list[int]:
    out = []
    i = data.find(key)
    while i >= 0:
        out.append(i)
        i = data.find(key, i + 1)
    return out


_STAMP_LE = struct.Struct('<iI')
_D3_LE = struct.Struct('<3d')


def _field_offset(raw: bytes) -> int:
    """Offset of the first float64 field after the Header of little-endian CDR bytes."""
    le, _, off = _header(raw)
    if not le:
        raise RawFormatError('not little-endian CDR')
    return off


class RawSampleMessages:
    """imu_driver's per-frame messages as serialised bytes: for each segment the
    ``Imu`` and ``MagneticField`` of a :class:`~handtrack_ros.driver.messages.
    MessageBuilder` (frame ids, covariances, the unused orientation) are serialised by
    rclpy once; per message only the stamp and the three vectors are written into that
    segment's buffer (the same values bit for bit as the object route,
    test/test_driver_rawpub.py). :meth:`refresh` re-serialises the templates after the
    builder's covariances changed."""

    def __init__(self, builder) -> None:
        self.builder = builder
        self.refresh()

    def refresh(self) -> None:
        b = self.builder
        self._imu = [bytearray(serialize_message(m)) for m in b.imu]
        self._mag = [bytearray(serialize_message(m)) for m in b.mag]
        # Imu: orientation 4 and its covariance 9 doubles, angular_velocity, covariance 9,
        # linear_acceleration; MagneticField: magnetic_field first
        self._imu_off = [(_field_offset(r) + 13 * 8, _field_offset(r) + 25 * 8)
                         for r in self._imu]
        self._mag_off = [_field_offset(r) for r in self._mag]

    def imu(self, sample):
        """``(index, bytes)`` of each present IMU's ``Imu``, in segment order, made one at a
        time (a generator: the caller publishes each before the next is made, so that the
        first message of a frame leaves without waiting for the others)."""
        sec, nsec = divmod(int(sample.stamp_ns), 1_000_000_000)
        gyr = sample.gyr.tolist()
        acc = sample.acc.tolist()
        stamp, d3 = _STAMP_LE.pack_into, _D3_LE.pack_into
        bufs, offs = self._imu, self._imu_off
        for i in np.flatnonzero(sample.present).tolist():
            buf = bufs[i]
            o_g, o_a = offs[i]
            stamp(buf, 4, sec, nsec)
            d3(buf, o_g, *gyr[i])
            d3(buf, o_a, *acc[i])
            yield i, bytes(buf)

    def mag(self, sample):
        """``(index, bytes)`` of each ``MagneticField`` of the sample (a generator)."""
        if not sample.mag_present.any():
            return
        sec, nsec = divmod(int(sample.stamp_ns), 1_000_000_000)
        mag = sample.mag.tolist()
        stamp, d3 = _STAMP_LE.pack_into, _D3_LE.pack_into
        bufs, offs = self._mag, self._mag_off
        for i in np.flatnonzero(sample.mag_present).tolist():
            buf = bufs[i]
            stamp(buf, 4, sec, nsec)
            d3(buf, offs[i], *mag[i])
            yield i, bytes(buf)

    def encode(self, sample, with_mag: bool = True) -> tuple[list, list]:
        """``([(index, bytes), ...], [(index, bytes), ...])`` as
        :meth:`MessageBuilder.build` gives message objects (present IMUs; those with a
        magnetometer sample when ``with_mag``)."""
        return list(self.imu(sample)), (list(self.mag(sample)) if with_mag else [])
