"""A virtual base unit: plays a :class:`~handtrack_ros.core.session.Session` as serial frames.

No ROS here. :class:`VirtualDevice` turns the session's SI arrays back into raw counts
(inverse calibration, full-scale range, int16 saturation) and builds the frames;
:class:`PtyPort` offers them on a pseudo-terminal that the driver opens like a USB-UART;
:func:`play` paces the frames at the session rate (or ``speed`` times it) against
absolute deadlines of ``time.perf_counter_ns()``, so timing errors do not accumulate.

Options for tests: unplugging strips for a time window (their present bits are cleared),
injecting garbage bytes and bit flips, device clock faults (:class:`ClockFault`), the
frame format version (2 by default, 1 as old base units send), and a send log of
``(seq, send time)`` per frame for latency measurements.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import errno
import os
from pathlib import Path
import threading
import time
import tty
from typing import Callable, Iterator, Sequence

import numpy as np

from ..core.model import FINGER_SEGMENTS, FINGERS, SEG_INDEX, SEGMENTS
from ..core.quaternion import qconj, qfrom_axis_angle, qmul, qrotate, qx, qz
from ..core.session import ImuStreams, Session, SessionError
from .calibration import Calibration
from .protocol import encode_frame, FullScale, mask_from_bools, VERSION, VERSIONS

__all__ = ['UnplugWindow', 'parse_unplug', 'CLOCK_FAULTS', 'ClockFault', 'parse_clock_fault',
           'VirtualDevice', 'PtyPort', 'SendLog', 'PlayStats', 'play', 'builtin_session',
           'load_or_simulate_session', 'EARTH_FIELD_ENU', 'GRAVITY_ENU']

GRAVITY_ENU = np.array([0.0, 0.0, 9.81])            # specific force at rest, ENU, m/s^2
EARTH_FIELD_ENU = np.array([0.0, 19.5e-6, -45.0e-6])  # central Europe, ENU, tesla


@dataclass(frozen=True)
class UnplugWindow:
    """IMUs ``indices`` deliver nothing for device time ``start <= t < end`` (seconds since
    the start of playback)."""
    name: str
    indices: tuple[int, ...]
    start: float
    end: float

    def active(self, t: float) -> bool:
        return self.start <= t < self.end


def parse_unplug(spec: str) -> UnplugWindow:
    """``'F2:10.0:15.0'`` (finger strip F2 from 10 s to 15 s) or a segment name
    (``'hand:1:2'``, ``'F3d:0:5'``)."""
    parts = spec.split(':')
    if len(parts) != 3:
        raise ValueError(f'unplug {spec!r}: expected NAME:START:END, e.g. F2:10.0:15.0')
    name = parts[0]
    if name in FINGER_SEGMENTS:
        idx = tuple(SEG_INDEX[s] for s in FINGER_SEGMENTS[name])
    elif name in SEG_INDEX:
        idx = (SEG_INDEX[name],)
    else:
        raise ValueError(f'unplug {spec!r}: {name!r} is neither a finger '
                         f'({", ".join(FINGERS)}) nor a segment')
    try:
        start, end = float(parts[1]), float(parts[2])
    except ValueError:
        raise ValueError(f'unplug {spec!r}: START and END must be seconds') from None
    if not end > start:
        raise ValueError(f'unplug {spec!r}: END must be after START')
    return UnplugWindow(name, idx, start, end)


CLOCK_FAULTS = ('stuck', 'back', 'ahead', 'restart')


@dataclass(frozen=True)
class ClockFault:
    """A fault of the device clock from ``start`` (s of playback) on.

    stuck: the reported device time stays at its value at ``start`` until ``start +
    value``, then is right again (the clock kept counting inside); back / ahead: the
    reported time is ``value`` seconds earlier / later from ``start`` on; restart: the
    device resets at ``start``: device time and sequence counter start again from 0.
    """
    kind: str
    start: float
    value: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in CLOCK_FAULTS:
            raise ValueError(f'clock fault {self.kind!r}: one of {", ".join(CLOCK_FAULTS)}')
        if not self.start >= 0 or (self.kind != 'restart' and not self.value > 0):
            raise ValueError(f'clock fault {self.kind}: need START >= 0 and a positive '
                             'duration/amount')


def parse_clock_fault(spec: str) -> ClockFault:
    """``'stuck:2.0:1.5'`` (stuck from 2 s for 1.5 s), ``'ahead:5:10'`` (+10 s from 5 s),
    ``'back:5:0.2'``, ``'restart:8'``."""
    parts = spec.split(':')
    try:
        vals = [float(v) for v in parts[1:]]
    except ValueError:
        raise ValueError(f'clock fault {spec!r}: START and VALUE must be seconds') from None
    if not parts or len(vals) not in (1, 2) or (parts[0] != 'restart' and len(vals) != 2):
        raise ValueError(f'clock fault {spec!r}: expected KIND:START:VALUE (stuck, back, '
                         'ahead) or restart:START')
    return ClockFault(parts[0], *vals)


@dataclass
class PlayStats:
    frames_sent: int = 0
    frames_dropped: int = 0       # not accepted by the port (nobody reading, buffer full)
    garbage_bursts: int = 0
    garbage_bytes: int = 0
    bit_flips: int = 0
    late_max_s: float = 0.0       # worst lateness of a write against its deadline


class VirtualDevice:
    """Frame generator for one session; :meth:`frame` is a pure function of the index."""

    def __init__(self, session: Session | ImuStreams, calibration: Calibration | None = None,
                 full_scale: FullScale | None = None, unplug: Sequence[UnplugWindow] = (),
                 loop: bool = False, device_time_start_us: int = 0, seq_start: int = 0,
                 garbage_rate: float = 0.0, seed: int = 0,
                 protocol_version: int = VERSION,
                 clock_faults: Sequence[ClockFault] = ()) -> None:
        imu = session.imu if isinstance(session, Session) else session
        if len(imu) < 2:
            raise SessionError('virtual device: the session needs at least two samples')
        if not 0.0 <= garbage_rate <= 1.0:
            raise ValueError(f'garbage_rate: {garbage_rate} is not a probability')
        if protocol_version not in VERSIONS:
            raise ValueError(f'protocol_version: {protocol_version!r} (known: '
                             f'{", ".join(map(str, VERSIONS))})')
        self.protocol_version = int(protocol_version)
        self.clock_faults = tuple(sorted(clock_faults, key=lambda f: f.start))
        self._first: dict[ClockFault, int] = {}     # first frame index of each restart
        self.imu = imu
        cal = calibration if calibration is not None else Calibration.identity()
        fs = full_scale if full_scale is not None else FullScale()
        self.full_scale = fs
        self.acc = fs.to_counts('acc', cal.invert('acc', imu.acc))
        self.gyr = fs.to_counts('gyr', cal.invert('gyr', imu.gyr))
        self.mag = fs.to_counts('mag', cal.invert('mag', imu.mag))
        self.present = imu.present.astype(bool)
        self.mag_valid = np.isfinite(imu.mag).all(axis=2) & self.present
        self.unplug = tuple(unplug)
        self.loop = loop
        self.t_rel = imu.t - imu.t[0]
        self.period = float(self.t_rel[-1] + np.median(np.diff(imu.t)))
        self.device_time_start_us = int(device_time_start_us)
        self.seq_start = int(seq_start)
        self.garbage_rate = float(garbage_rate)
        self._rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self.t_rel)

    @property
    def rate(self) -> float:
        return self.imu.rate

    def elapsed(self, i: int) -> float:
        """Device time of frame ``i`` in seconds since the start of playback."""
        lap, row = divmod(i, len(self.t_rel))
        return lap * self.period + float(self.t_rel[row])

    def row(self, i: int) -> int:
        return i % len(self.t_rel)

    def present_at(self, i: int) -> np.ndarray:
        pres = self.present[self.row(i)].copy()
        t = self.elapsed(i)
        for w in self.unplug:
            if w.active(t):
                pres[list(w.indices)] = False
        return pres

    def device_time_us(self, i: int) -> int:
        """Device timestamp of frame ``i`` (uint32 us), clock faults included."""
        el = self.elapsed(i)
        t = self.device_time_start_us + el * 1e6
        for f in self.clock_faults:
            if el < f.start:
                break
            if f.kind == 'stuck' and el < f.start + f.value:
                t = self.device_time_start_us + f.start * 1e6
            elif f.kind == 'back':
                t -= f.value * 1e6
            elif f.kind == 'ahead':
                t += f.value * 1e6
            elif f.kind == 'restart':
                t = (el - f.start) * 1e6
        return int(round(t)) & 0xFFFFFFFF

    def seq_of(self, i: int) -> int:
        """Sequence counter of frame ``i`` (uint16; from 0 again after a restart)."""
        seq = self.seq_start + i
        el = self.elapsed(i)
        for f in self.clock_faults:
            if f.kind == 'restart' and el >= f.start:
                if f not in self._first:
                    k = 0
                    while self.elapsed(k) < f.start:
                        k += 1
                    self._first[f] = k
                seq = i - self._first[f]
        return seq & 0xFFFF

    def frame(self, i: int) -> bytes:
        """The intact frame ``i`` (sequence counter ``seq_start + i``, wrapping)."""
        r = self.row(i)
        pres = self.present_at(i)
        magm = self.mag_valid[r] & pres
        return encode_frame(self.seq_of(i), self.device_time_us(i), self.acc[r],
                            self.gyr[r], self.mag[r], mask_from_bools(pres),
                            mask_from_bools(magm), version=self.protocol_version)

    def corrupt(self, data: bytes, stats: PlayStats) -> bytes:
        """With probability ``garbage_rate``: prepend 1-32 random bytes, or flip one bit."""
        if self.garbage_rate <= 0 or self._rng.random() >= self.garbage_rate:
            return data
        if self._rng.random() < 0.5:
            n = int(self._rng.integers(1, 33))
            stats.garbage_bursts += 1
            stats.garbage_bytes += n
            return self._rng.integers(0, 256, n, dtype=np.uint8).tobytes() + data
        b = bytearray(data)
        k = int(self._rng.integers(0, len(b) * 8))
        b[k // 8] ^= 1 << (k % 8)
        stats.bit_flips += 1
        return bytes(b)

    def indices(self) -> Iterator[int]:
        i = 0
        while self.loop or i < len(self.t_rel):
            yield i
            i += 1


class PtyPort:
    """A pseudo-terminal standing in for the USB-UART. The device side writes to the
    master; the driver opens :attr:`path` (the slave). The slave is put in raw mode and
    kept open here, so the port survives the driver closing and reopening it. Writes
    never block: bytes the port cannot take (nobody reading) are dropped frame-wise, as
    on a real link with a small FIFO."""

    def __init__(self, link: str | Path | None = None, fifo_limit: int = 1024) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self.link = Path(link) if link else None
        self.fifo_limit = fifo_limit
        self._pending = bytearray()
        if self.link is not None:
            if self.link.is_symlink() or self.link.exists():
                self.link.unlink()
            self.link.symlink_to(self.path)

    def write(self, data: bytes) -> bool:
        """Queue ``data`` and push what the port accepts; False if it was dropped."""
        accepted = len(self._pending) <= self.fifo_limit
        if accepted:
            self._pending += data
        try:
            n = os.write(self._master, self._pending)
            del self._pending[:n]
        except BlockingIOError:
            pass
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
        return accepted

    def close(self) -> None:
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass          # already closed
        if self.link is not None and self.link.is_symlink():
            self.link.unlink()
            self.link = None

    def __enter__(self) -> 'PtyPort':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class SendLog:
    """Per-frame record: frame index, sequence counter, device time (us), session row,
    host send time on the monotonic clock (``time.perf_counter_ns``, CLOCK_MONOTONIC
    on Linux) and on the wall clock (``time.time_ns``), present mask."""
    rows: list[tuple[int, int, int, int, int, int, int]] = field(default_factory=list)
    COLUMNS = ('index', 'seq', 'device_time_us', 'row', 'send_mono_ns', 'send_wall_ns',
               'present_mask')

    def add(self, *row: int) -> None:
        self.rows.append(tuple(int(v) for v in row))

    def save(self, path: str | Path) -> None:
        p = Path(path)
        arr = np.array(self.rows, dtype=np.int64).reshape(-1, len(self.COLUMNS))
        if p.suffix == '.npz':
            np.savez(p, **{c: arr[:, k] for k, c in enumerate(self.COLUMNS)})
        else:
            np.savetxt(p, arr, fmt='%d', delimiter=',', header=','.join(self.COLUMNS),
                       comments='')


def play(device: VirtualDevice, write: Callable[[bytes], bool], speed: float = 1.0,
         duration: float | None = None, stop: threading.Event | None = None,
         send_log: SendLog | None = None) -> PlayStats:
    """Write the device's frames at their device-time deadlines (scaled by ``speed``)
    until the session ends (unless looping), ``duration`` seconds of device time have
    been played, or ``stop`` is set."""
    if not speed > 0:
        raise ValueError(f'speed: {speed} must be > 0')
    stats = PlayStats()
    t0 = time.perf_counter_ns()
    for i in device.indices():
        el = device.elapsed(i)
        if duration is not None and el >= duration:
            break
        if stop is not None and stop.is_set():
            break
        deadline = t0 + int(el / speed * 1e9)
        wait = deadline - time.perf_counter_ns()
        if wait > 0:
            time.sleep(wait * 1e-9)
        data = device.frame(i)
        sent = write(device.corrupt(data, stats))
        now = time.perf_counter_ns()
        stats.late_max_s = max(stats.late_max_s, (now - deadline) * 1e-9)
        if sent:
            stats.frames_sent += 1
        else:
            stats.frames_dropped += 1
        if send_log is not None:
            pres = mask_from_bools(device.present_at(i))
            send_log.add(i, device.seq_of(i), device.device_time_us(i),
                         device.row(i), now, time.time_ns(), pres if sent else -1)
    return stats


# -------------------------------------------------------------------- sessions

def _segment_orientations(t: np.ndarray) -> np.ndarray:
    """(N, 17, 4) orientations [w, x, y, z] relative to ENU of a hand at rest with slow,
    small finger flexion and thumb motion."""
    t = np.asarray(t, dtype=float)
    n = t.shape[0]
    q = np.zeros((n, len(SEGMENTS), 4))
    # forearm: horizontal, pointing north-east, palm down; a slight tremor-free sway
    q_fore = qmul(qz(np.full(n, 0.6)), qx(np.full(n, 0.05) + 0.03 * np.sin(0.4 * t)))
    q[:, SEG_INDEX['forearm']] = q_fore
    q_hand = qmul(q_fore, qz(0.15 * np.sin(2 * np.pi * 0.2 * t)))
    q[:, SEG_INDEX['hand']] = q_hand
    freqs = {'F1': 0.23, 'F2': 0.31, 'F3': 0.37, 'F4': 0.43, 'F5': 0.29}
    for k, f in enumerate(FINGERS):
        w = 2 * np.pi * freqs[f]
        base = qmul(q_hand, qfrom_axis_angle(np.array([1.0, 0.0, 0.0]),
                                             0.05 * (k - 2) + 0.04 * np.sin(w * t + k)))
        parent = base
        for j, seg in enumerate(FINGER_SEGMENTS[f]):
            ang = (0.25 - 0.05 * j) * (1 - np.cos(w * t + 0.3 * j))
            parent = qmul(parent, qz(ang))
            q[:, SEG_INDEX[seg]] = parent
    return q


def builtin_session(duration: float = 20.0, rate: float = 100.0, mag_rate: float = 50.0,
                    seed: int = 0, noise: bool = True) -> Session:
    """A simple self-made session (until the simulator is plugged in): the hand at rest
    with small sinusoidal finger and wrist motion. Quasi-static specific force
    ``acc = R^T g_ENU`` (motion accelerations, under 0.1 m/s^2 here, are neglected),
    ``mag = R^T b_ENU`` and the body-frame angular rate from the orientation's derivative;
    the magnetometer delivers every ``rate/mag_rate``-th row, NaN otherwise. Seeded white
    noise (gyr 3 mrad/s, acc 0.02 m/s^2, mag 0.2 uT) makes every row distinct."""
    if not (duration > 0 and rate > 0 and 0 < mag_rate <= rate):
        raise ValueError('builtin_session: need duration > 0 and 0 < mag_rate <= rate')
    n = int(round(duration * rate))
    t = np.arange(n) / rate
    h = 1e-4
    q = _segment_orientations(t)
    qa = _segment_orientations(t - h / 2)
    qb = _segment_orientations(t + h / 2)
    dq = qmul(qconj(qa), qb)
    gyr = 2.0 * dq[..., 1:] / h * np.sign(dq[..., :1])
    qi = qconj(q)
    acc = qrotate(qi, np.broadcast_to(GRAVITY_ENU, q.shape[:-1] + (3,)))
    mag = qrotate(qi, np.broadcast_to(EARTH_FIELD_ENU, q.shape[:-1] + (3,)))
    if noise:
        rng = np.random.default_rng(seed)
        gyr = gyr + rng.normal(0, 3e-3, gyr.shape)
        acc = acc + rng.normal(0, 0.02, acc.shape)
        mag = mag + rng.normal(0, 0.2e-6, mag.shape)
    step = max(1, int(round(rate / mag_rate)))
    mag[np.arange(n) % step != 0] = np.nan
    imu = ImuStreams(t=t, gyr=gyr, acc=acc, mag=mag,
                     present=np.ones((n, len(SEGMENTS)), bool))
    return Session(imu=imu, subject={}, meta={
        'name': 'builtin-rest', 'setting': 'lab', 'seed': seed,
        'description': 'virtual device built-in session: hand at rest, small finger motion'})


def load_or_simulate_session(source: str | Path | None = None, duration: float = 20.0,
                             rate: float = 100.0, mag_rate: float = 50.0,
                             seed: int = 0) -> Session:
    """The session the virtual device plays.

    ``None`` or ``'builtin'``: :func:`builtin_session`. A ``.npz`` path: a session file
    (:mod:`handtrack_ros.io.npz`, e.g. from ``handtrack-simulate --format npz``). A
    rosbag2 session (directory, ``.mcap`` or ``.db3``): read with
    :func:`handtrack_ros.io.bag.read_session`.
    """
    if source is None or str(source) == 'builtin':
        return builtin_session(duration, rate, mag_rate, seed)
    p = Path(source)
    if p.suffix == '.npz':
        from ..io.npz import load_npz
        return load_npz(p)
    if p.is_dir() or p.suffix in ('.mcap', '.db3'):
        from ..io.bag import BagError, read_session
        try:
            return read_session(p)
        except BagError as exc:
            raise SessionError(f'{p}: {exc}') from None
    raise SessionError(f'{p}: unknown session source (use builtin, a .npz session file or '
                       'a rosbag2 session)')
