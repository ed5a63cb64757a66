"""Byte transports for the driver: a serial port, and recording/replay of raw captures.

Reading bytes and interpreting them are separate: every transport returns raw chunks,
and :class:`CaptureWriter`/:class:`ReplayTransport` store and play them back with their
receive times, so a session can be decoded again offline with a different parser or
calibration. Errors are raised as :class:`TransportError`; nothing here exits.

Capture file format (``.htcap``): the 8 bytes ``b'HTCAP01\\n'``, then records of
``uint64 host_ns, uint32 n`` (little-endian) followed by the ``n`` bytes read then. A file
without that magic is replayed as plain bytes (e.g. a ``cat /dev/ttyUSB0 > file`` dump).
"""
from __future__ import annotations

import os
from pathlib import Path
import select
import struct
import time
from typing import BinaryIO, Iterator, Protocol

__all__ = ['TransportError', 'TransportEOF', 'Transport', 'SerialTransport',
           'CaptureWriter', 'read_capture', 'ReplayTransport', 'RecordingTransport',
           'open_transport', 'CAPTURE_MAGIC', 'REPLAY_PREFIX']

CAPTURE_MAGIC = b'HTCAP01\n'
REPLAY_PREFIX = 'replay:'
_REC = struct.Struct('<QI')
_READ_MAX = 65536            # bytes per read: more than the port buffers between two reads


class TransportError(OSError):
    """The port cannot be opened or read (missing, unplugged, permission, I/O error)."""


class TransportEOF(TransportError):
    """A replayed capture has ended."""


class Transport(Protocol):
    name: str

    @property
    def is_open(self) -> bool: ...

    def open(self) -> None: ...

    def read(self) -> bytes: ...

    def close(self) -> None: ...


class SerialTransport:
    """A serial port (USB-UART of the base unit, or a pseudo-terminal) through pyserial.

    :meth:`read` blocks for at most ``timeout`` seconds until at least one byte arrives and
    returns everything available then (low latency, few system calls).
    """

    def __init__(self, port: str, baud: int = 921600, timeout: float = 0.05) -> None:
        self.name = port
        self.port = port
        self.baud = int(baud)
        self.timeout = float(timeout)
        self._timeout_ms = max(0, int(round(self.timeout * 1000)))
        self._ser = None
        self._poll = None
        self._fd = -1
        self.low_latency: bool | None = None    # ASYNC_LOW_LATENCY taken (None: not open)

    @property
    def is_open(self) -> bool:
        return self._ser is not None and self._ser.is_open

    def open(self) -> None:
        import serial
        self.close()
        try:
            ser = serial.Serial(self.port, self.baud, timeout=self.timeout)
            ser.reset_input_buffer()      # drop stale bytes queued while nobody listened
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(f'cannot open {self.port}: {exc}') from exc
        self._ser = ser
        self.low_latency = _low_latency(ser)
        fd = getattr(ser, 'fd', None)
        if isinstance(fd, int) and fd >= 0 and hasattr(select, 'poll'):
            self._fd = fd
            self._poll = select.poll()
            self._poll.register(fd, select.POLLIN)

    def read(self) -> bytes:
        """One wait for data (``poll`` on the port's descriptor, at most ``timeout``) and
        one ``read`` of all there is: 2 system calls a frame at 1 kHz where pyserial's
        ``read(1)``, ``in_waiting`` and ``read(n)`` take 5 and about three times the CPU
        (pyserial still opens and configures the port, and reads where there is no
        descriptor to poll)."""
        import serial
        if self._ser is None:
            raise TransportError(f'{self.port} is not open')
        try:
            if self._poll is not None:
                return self._read_fd()
            first = self._ser.read(1)
            if not first:
                return b''
            n = self._ser.in_waiting
            return first + self._ser.read(n) if n else first
        except (serial.SerialException, OSError, TypeError) as exc:
            # pyserial raises TypeError from in_waiting when the fd vanished meanwhile
            self.close()
            raise TransportError(f'{self.port}: read failed ({exc})') from exc

    def _read_fd(self) -> bytes:
        if not self._poll.poll(self._timeout_ms):
            return b''
        try:
            data = os.read(self._fd, _READ_MAX)
        except BlockingIOError:          # woken, but another reader took the bytes
            return b''
        if not data:                     # readable but nothing: the device is gone
            raise TransportError('the device reports data but returned none (unplugged?)')
        return data

    def close(self) -> None:
        import serial
        self._poll = None
        self._fd = -1
        if self._ser is not None:
            try:
                self._ser.close()
            except (serial.SerialException, OSError):
                pass          # the device is already gone; nothing left to release
            self._ser = None


def _low_latency(ser) -> bool:
    """Ask the serial driver for low latency (``ASYNC_LOW_LATENCY``; a USB-serial adapter
    such as an FTDI then hands on what it has after 1 ms instead of its default 16 ms
    latency timer, which would hold the last bytes of every frame at 100 Hz). False where
    the port refuses (a pseudo-terminal, a driver without the flag): nothing changes."""
    setter = getattr(ser, 'set_low_latency_mode', None)
    if setter is None:
        return False
    try:
        setter(True)
    except (ValueError, OSError, NotImplementedError):
        return False
    return True


class CaptureWriter:
    """Append raw chunks with their host receive times to a capture file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._fh: BinaryIO | None = open(self.path, 'wb')
            self._fh.write(CAPTURE_MAGIC)
        except OSError as exc:
            raise TransportError(f'cannot write capture {self.path}: {exc}') from exc

    def write(self, host_ns: int, data: bytes) -> None:
        if self._fh is not None and data:
            self._fh.write(_REC.pack(int(host_ns), len(data)))
            self._fh.write(data)

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> 'CaptureWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_capture(path: str | Path, chunk: int = 256) -> Iterator[tuple[int | None, bytes]]:
    """Yield ``(host_ns, data)`` records of a capture (``host_ns`` None for plain dumps)."""
    try:
        fh = open(path, 'rb')
    except OSError as exc:
        raise TransportError(f'cannot read capture {path}: {exc}') from exc
    with fh:
        head = fh.read(len(CAPTURE_MAGIC))
        if head != CAPTURE_MAGIC:
            data = head
            while True:
                if data:
                    yield None, data
                data = fh.read(chunk)
                if not data:
                    return
        while True:
            rec = fh.read(_REC.size)
            if len(rec) < _REC.size:
                return
            host_ns, n = _REC.unpack(rec)
            data = fh.read(n)
            if len(data) < n:
                return
            yield host_ns, data


class ReplayTransport:
    """Play a capture back as if it were the port.

    With ``realtime`` the chunks come at their recorded intervals (scaled by ``speed``);
    :attr:`last_host_ns` is the recorded receive time of the chunk just returned. At the
    end :meth:`read` raises :class:`TransportEOF` (or starts over with ``loop``).
    """

    def __init__(self, path: str | Path, realtime: bool = True, speed: float = 1.0,
                 loop: bool = False, plain_rate: float = 40000.0) -> None:
        self.name = REPLAY_PREFIX + str(path)
        self.path = Path(path)
        self.realtime = realtime
        self.speed = float(speed)
        self.loop = loop
        self.plain_rate = plain_rate          # bytes/s for plain dumps in real time
        self.last_host_ns: int | None = None
        self._it: Iterator[tuple[int | None, bytes]] | None = None

    @property
    def is_open(self) -> bool:
        return self._it is not None

    def open(self) -> None:
        if not self.path.is_file():
            raise TransportError(f'capture not found: {self.path}')
        self._it = read_capture(self.path)
        self._t0_wall = time.perf_counter_ns()
        self._t0_rec: int | None = None
        self._elapsed_plain = 0

    def read(self) -> bytes:
        if self._it is None:
            raise TransportError(f'{self.name} is not open')
        try:
            host_ns, data = next(self._it)
        except StopIteration:
            if not self.loop:
                self._it = None
                raise TransportEOF(f'{self.name}: end of capture') from None
            self.open()
            return b''
        if self.realtime:
            if host_ns is None:
                self._elapsed_plain += len(data)
                due = self._elapsed_plain / self.plain_rate * 1e9
            else:
                if self._t0_rec is None:
                    self._t0_rec = host_ns
                due = (host_ns - self._t0_rec) / self.speed
            wait = (self._t0_wall + due - time.perf_counter_ns()) * 1e-9
            if wait > 0:
                time.sleep(wait)
        self.last_host_ns = host_ns
        return data

    def close(self) -> None:
        self._it = None


class RecordingTransport:
    """Wrap a transport and write everything it reads to a capture file."""

    def __init__(self, inner: Transport, path: str | Path) -> None:
        self.inner = inner
        self.name = inner.name
        self.writer = CaptureWriter(path)

    @property
    def is_open(self) -> bool:
        return self.inner.is_open

    def open(self) -> None:
        self.inner.open()

    def read(self) -> bytes:
        data = self.inner.read()
        self.writer.write(time.time_ns(), data)
        return data

    def close(self) -> None:
        """Close the port; the capture stays open for a reconnect (see :meth:`finish`)."""
        self.inner.close()

    def finish(self) -> None:
        """Close the port and the capture file."""
        self.inner.close()
        self.writer.close()


def open_transport(port: str, baud: int = 921600, timeout: float = 0.05) -> Transport:
    """A transport for a port name: ``replay:PATH`` replays a capture in real time,
    anything else is a serial device. The transport is created closed; call ``open``."""
    if port.startswith(REPLAY_PREFIX):
        return ReplayTransport(port[len(REPLAY_PREFIX):])
    return SerialTransport(port, baud, timeout)
