"""Faults on the serial byte stream between a simulated base unit and the driver.

No ROS here. :func:`make_schedule` draws a seeded random fault schedule (Poisson arrivals,
every kind in turn), :class:`FaultyDevice` builds the bytes the base unit writes for each
frame of a session with the schedule's faults applied (frames built with the public
:func:`~handtrack_ros.driver.protocol.encode_frame`, so whichever format version the
encoder writes by default), and :func:`play_faulty` paces them onto a port at the session
rate, with a preallocated per-frame send log. Fault kinds:

``gap``
    ``frames`` consecutive frames (1-100, log-uniform) are withheld (sequence counter and
    device time go on, as when a USB-serial adapter drops data).
``spike``
    one sample of one IMU's ``sensor`` (gyr, acc or mag) on one ``axis`` is replaced by
    ``counts`` (implausible: gyr >= 35 rad/s or full scale if that is lower, acc >= 12 g,
    mag >= 500 uT, up to full scale; random sign).
``unplug``
    finger strip ``finger``'s three IMUs are absent from the present mask for ``seconds``
    (0.5-3 s).
``garbage``
    ``bytes`` random bytes (10-500) are written between two frames (``sync`` = the burst
    contains the sync pattern, which starts a false frame).
``truncate``
    only the first ``kept`` bytes of the frame are written; the next frame follows.

``python -m handtrack_ros.tools.faults --counts C.npz --schedule S.json --link L
--send-log LOG.npz`` plays a session file written by :func:`save_counts`.
"""
from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass, field
import json
import math
from pathlib import Path
import signal
import sys
import threading
import time
from typing import Callable, Sequence

import numpy as np

from ..core.model import FINGER_SEGMENTS, FINGERS, SEG_INDEX, SEGMENTS
from ..core.session import ImuStreams
from ..driver.protocol import FullScale, SYNC, encode_frame, mask_from_bools

__all__ = ['FAULT_KINDS', 'Fault', 'FaultError', 'make_schedule', 'save_schedule',
           'load_schedule', 'DeviceCounts', 'save_counts', 'load_counts', 'counts_to_si',
           'FaultyDevice', 'FaultSendLog', 'play_faulty', 'main',
           'ST_WITHHELD', 'ST_TRUNCATED', 'ST_GARBAGE', 'ST_SPIKE', 'ST_UNPLUG',
           'ST_DROPPED']

FAULT_KINDS = ('gap', 'spike', 'unplug', 'garbage', 'truncate')
NSEG = len(SEGMENTS)

# per-frame status bits of the send log
ST_WITHHELD = 1       # not written (gap)
ST_TRUNCATED = 2      # written cut short
ST_GARBAGE = 4        # garbage written right before it
ST_SPIKE = 8          # carries a spike sample
ST_UNPLUG = 16        # a strip is unplugged in it
ST_DROPPED = 32       # the port did not take it (nobody reading)

SPIKE_MIN = {'gyr': 35.0, 'acc': 12.0 * 9.80665, 'mag': 500e-6}   # SI, implausible
SPIKE_SENSORS = ('gyr', 'gyr', 'gyr', 'acc', 'acc', 'mag')          # drawn uniformly


class FaultError(ValueError):
    """A schedule or session file that cannot be used."""


@dataclass(frozen=True)
class Fault:
    """One fault at frame ``frame`` (device time ``t`` s since the first frame)."""
    t: float
    frame: int
    kind: str
    params: dict = field(default_factory=dict)


def _spike_counts(rng: np.random.Generator, sensor: str, fs: FullScale) -> int:
    lo = min(int(math.ceil(SPIKE_MIN[sensor] / fs.lsb(sensor))), 32767)
    return int(rng.integers(lo, 32768)) * (1 if rng.random() < 0.5 else -1)


def _draw(kind: str, rng: np.random.Generator, fs: FullScale) -> dict:
    if kind == 'gap':
        return {'frames': int(np.clip(round(math.exp(rng.uniform(0.0, math.log(100.0)))),
                                      1, 100))}
    if kind == 'spike':
        sensor = SPIKE_SENSORS[int(rng.integers(0, len(SPIKE_SENSORS)))]
        return {'segment': SEGMENTS[int(rng.integers(0, NSEG))], 'sensor': sensor,
                'axis': int(rng.integers(0, 3)), 'counts': _spike_counts(rng, sensor, fs)}
    if kind == 'unplug':
        return {'finger': FINGERS[int(rng.integers(0, len(FINGERS)))],
                'seconds': round(float(rng.uniform(0.5, 3.0)), 2)}
    if kind == 'garbage':
        return {'bytes': int(rng.integers(10, 501)), 'sync': bool(rng.random() < 0.25),
                'seed': int(rng.integers(0, 2**31))}
    if kind == 'truncate':
        return {'fraction': round(float(rng.uniform(0.02, 0.98)), 3)}
    raise FaultError(f'unknown fault kind {kind!r} (known: {", ".join(FAULT_KINDS)})')


def make_schedule(n_frames: int, rate: float, mean_every: float, seed: int,
                  start: float, end_margin: float = 2.0,
                  kinds: Sequence[str] = FAULT_KINDS,
                  full_scale: FullScale | None = None) -> list[Fault]:
    """Faults at Poisson times (mean ``mean_every`` s apart, at least 50 ms) from
    ``start`` s to ``end_margin`` s before the end; the kinds come in shuffled rounds of
    all ``kinds``, so that every kind occurs once there are as many faults as kinds."""
    if not mean_every > 0:
        raise FaultError(f'fault interval {mean_every!r} must be > 0 s')
    for k in kinds:
        if k not in FAULT_KINDS:
            raise FaultError(f'unknown fault kind {k!r} (known: {", ".join(FAULT_KINDS)})')
    fs = full_scale or FullScale()
    rng = np.random.default_rng([int(seed), 10])
    end = n_frames / rate - end_margin
    out: list[Fault] = []
    bag: list[str] = []
    t = start + float(rng.exponential(mean_every))
    while t < end:
        if not bag:
            bag = [kinds[i] for i in rng.permutation(len(kinds))]
        kind = bag.pop()
        frame = int(round(t * rate))
        out.append(Fault(round(frame / rate, 4), frame, kind, _draw(kind, rng, fs)))
        t += max(float(rng.exponential(mean_every)), 0.05)
    return out


def save_schedule(faults: Sequence[Fault], path: str | Path, meta: dict | None = None) -> None:
    doc = {'meta': meta or {}, 'faults': [asdict(f) for f in faults]}
    Path(path).write_text(json.dumps(doc, indent=1) + '\n', encoding='utf-8')


def load_schedule(path: str | Path) -> list[Fault]:
    try:
        doc = json.loads(Path(path).read_text(encoding='utf-8'))
        return [Fault(float(f['t']), int(f['frame']), str(f['kind']), dict(f['params']))
                for f in doc['faults']]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise FaultError(f'{path}: not a fault schedule ({exc})') from None


# ---------------------------------------------------------------- device counts

@dataclass
class DeviceCounts:
    """A session as the base unit holds it: int16 counts (N, 17, 3), present and
    magnetometer masks (N, 17), and the rate."""
    rate: float
    acc: np.ndarray
    gyr: np.ndarray
    mag: np.ndarray
    present: np.ndarray
    mag_valid: np.ndarray
    full_scale: FullScale = field(default_factory=FullScale)

    @classmethod
    def from_streams(cls, imu: ImuStreams, full_scale: FullScale | None = None
                     ) -> 'DeviceCounts':
        """Counts as :class:`~handtrack_ros.driver.virtual_device.VirtualDevice` makes
        them with the identity calibration (rounded, saturated at the full scale)."""
        fs = full_scale or FullScale()
        present = imu.present.astype(bool)
        return cls(float(imu.rate), fs.to_counts('acc', imu.acc), fs.to_counts('gyr', imu.gyr),
                   fs.to_counts('mag', imu.mag), present,
                   np.isfinite(imu.mag).all(axis=2) & present, fs)

    def __len__(self) -> int:
        return self.acc.shape[0]


def save_counts(dc: DeviceCounts, path: str | Path) -> None:
    fs = dc.full_scale
    np.savez(path, rate=dc.rate, acc=dc.acc, gyr=dc.gyr, mag=dc.mag, present=dc.present,
             mag_valid=dc.mag_valid, full_scale=np.array([fs.acc_g, fs.gyr_dps, fs.mag_ut]))


def load_counts(path: str | Path) -> DeviceCounts:
    try:
        with np.load(path) as z:
            fs = FullScale(*(float(v) for v in z['full_scale']))
            return DeviceCounts(float(z['rate']), z['acc'], z['gyr'], z['mag'],
                                z['present'].astype(bool), z['mag_valid'].astype(bool), fs)
    except (OSError, ValueError, KeyError) as exc:
        raise FaultError(f'{path}: not a device counts file ({exc})') from None


def counts_to_si(dc: DeviceCounts, start: int = 0) -> ImuStreams:
    """The fault-free streams as the driver publishes them (counts times the LSB, identity
    calibration, NaN magnetometer where the frame has none), from frame ``start``;
    t = row / rate."""
    fs = dc.full_scale
    sl = slice(start, None)
    pres = dc.present[sl]
    gyr = dc.gyr[sl] * fs.gyr_lsb
    acc = dc.acc[sl] * fs.acc_lsb
    mag = np.where(dc.mag_valid[sl][..., None], dc.mag[sl] * fs.mag_lsb, np.nan)
    gyr[~pres] = np.nan
    acc[~pres] = np.nan
    n = pres.shape[0]
    return ImuStreams(np.arange(n) / dc.rate, gyr, acc, mag, pres)


# ---------------------------------------------------------------- faulty device

def _garbage(params: dict) -> bytes:
    """The random bytes of a garbage burst (seeded by its ``seed``)."""
    g = np.random.default_rng(int(params['seed']))
    b = bytearray(g.integers(0, 256, int(params['bytes']), dtype=np.uint8).tobytes())
    if params.get('sync') and len(b) >= 2:
        k = int(g.integers(0, len(b) - 1))
        b[k:k + 2] = SYNC
    return bytes(b)


class FaultyDevice:
    """The bytes the base unit writes for frame ``i`` of ``counts`` with ``faults``."""

    def __init__(self, counts: DeviceCounts, faults: Sequence[Fault]) -> None:
        self.c = counts
        n = len(counts)
        self.withheld = np.zeros(n, bool)
        self.unplugged = np.zeros((n, NSEG), bool)
        self.at: dict[int, list[Fault]] = {}
        self.garbage: dict[int, bytes] = {}      # made up front: nothing to allocate later
        for f in faults:
            if not 0 <= f.frame < n:
                continue
            if f.kind == 'gap':
                self.withheld[f.frame:f.frame + int(f.params['frames'])] = True
            elif f.kind == 'unplug':
                k = int(round(float(f.params['seconds']) * counts.rate))
                idx = [SEG_INDEX[s] for s in FINGER_SEGMENTS[f.params['finger']]]
                self.unplugged[f.frame:f.frame + k, idx] = True
            elif f.kind in ('spike', 'garbage', 'truncate'):
                self.at.setdefault(f.frame, []).append(f)
                if f.kind == 'garbage':
                    self.garbage[id(f)] = _garbage(f.params)
            else:
                raise FaultError(f'unknown fault kind {f.kind!r}')

    def __len__(self) -> int:
        return len(self.c)

    def present_at(self, i: int) -> np.ndarray:
        return self.c.present[i] & ~self.unplugged[i]

    def frame_bytes(self, i: int) -> tuple[bytes, int]:
        """(bytes to write, status bits) of frame ``i``."""
        status = 0
        if self.unplugged[i].any():
            status |= ST_UNPLUG
        if self.withheld[i]:
            return b'', status | ST_WITHHELD
        c = self.c
        arrs = {'acc': c.acc[i], 'gyr': c.gyr[i], 'mag': c.mag[i]}
        pres = self.present_at(i)
        magm = c.mag_valid[i] & pres
        prefix = b''
        keep = None
        for f in self.at.get(i, ()):
            if f.kind == 'spike':
                s = SEG_INDEX[f.params['segment']]
                sensor = f.params['sensor']
                if sensor == 'mag' and not magm[s]:
                    sensor = 'gyr'
                if pres[s]:
                    arr = arrs[sensor].copy()
                    arr[s, int(f.params['axis'])] = int(np.clip(f.params['counts'], -32768,
                                                                32767))
                    arrs[sensor] = arr
                    status |= ST_SPIKE
            elif f.kind == 'garbage':
                prefix += self.garbage[id(f)]
                status |= ST_GARBAGE
            elif f.kind == 'truncate':
                keep = float(f.params['fraction'])
        t_us = int(round(i / c.rate * 1e6))
        data = encode_frame(seq=i, t_us=t_us, acc=arrs['acc'], gyr=arrs['gyr'],
                            mag=arrs['mag'], present=mask_from_bools(pres),
                            mag_mask=mask_from_bools(magm))
        if keep is not None:
            data = data[:min(max(1, int(len(data) * keep)), len(data) - 1)]
            status |= ST_TRUNCATED
        return prefix + data, status


class FaultSendLog:
    """Per-frame send record, preallocated: host send time (intended time for withheld
    frames) on CLOCK_MONOTONIC and on the wall clock, the frame's deadline on the wall
    clock (start + i / rate: what the device clock says), bytes written, status bits,
    present mask."""
    COLUMNS = ('send_mono_ns', 'send_wall_ns', 'deadline_wall_ns', 'nbytes', 'status',
               'present_mask')

    def __init__(self, n: int) -> None:
        self.n = 0
        self.a = {c: np.full(n, -1, np.int64) for c in self.COLUMNS}   # resident now

    def add(self, mono: int, wall: int, deadline_wall: int, nbytes: int, status: int,
            present: int) -> None:
        k = self.n
        a = self.a
        a['send_mono_ns'][k] = mono
        a['send_wall_ns'][k] = wall
        a['deadline_wall_ns'][k] = deadline_wall
        a['nbytes'][k] = nbytes
        a['status'][k] = status
        a['present_mask'][k] = present
        self.n = k + 1

    def save(self, path: str | Path) -> None:
        np.savez(path, index=np.arange(self.n), **{c: v[:self.n] for c, v in self.a.items()})


def play_faulty(dev: FaultyDevice, write: Callable[[bytes], bool],
                stop: threading.Event | None = None, log: FaultSendLog | None = None,
                speed: float = 1.0) -> int:
    """Write every frame at its deadline (``i / rate / speed`` after the start); returns
    the number of frames played."""
    t0 = time.perf_counter_ns()
    wall0 = time.time_ns()
    rate = dev.c.rate
    played = 0
    for i in range(len(dev)):
        if stop is not None and stop.is_set():
            break
        deadline = t0 + int(i / rate / speed * 1e9)
        wait = deadline - time.perf_counter_ns()
        if wait > 0:
            time.sleep(wait * 1e-9)
        data, status = dev.frame_bytes(i)
        if data and not write(data):
            status |= ST_DROPPED
        now = time.perf_counter_ns()
        if log is not None:
            dwall = wall0 + (deadline - t0)
            log.add(now if data else deadline, time.time_ns() if data else dwall, dwall,
                    len(data), status,
                    mask_from_bools(dev.present_at(i)))
        played += 1
    return played


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='handtrack_ros.tools.faults',
                                 description='play a session with faults on a pseudo-terminal')
    ap.add_argument('--counts', required=True, help='device counts file (save_counts)')
    ap.add_argument('--schedule', required=True, help='fault schedule JSON')
    ap.add_argument('--link', required=True, help='symlink to the port')
    ap.add_argument('--send-log', required=True, help='per-frame send log (.npz)')
    ap.add_argument('--hold', type=float, default=1.0,
                    help='keep the port open this long after the last frame, s')
    opt = ap.parse_args(argv)
    from ..driver.virtual_device import PtyPort
    try:
        dev = FaultyDevice(load_counts(opt.counts), load_schedule(opt.schedule))
    except FaultError as exc:
        print(f'faults: {exc}', file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    log = FaultSendLog(len(dev))
    port = PtyPort(opt.link)
    try:
        print(f'faults: {port.path} -> {opt.link}, {dev.c.rate:.0f} Hz, {len(dev)} frames',
              file=sys.stderr, flush=True)
        n = play_faulty(dev, port.write, stop, log)
        stop.wait(opt.hold)
    finally:
        port.close()
        log.save(opt.send_log)
    print(f'faults: played {n} frames', file=sys.stderr)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
