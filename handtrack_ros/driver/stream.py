"""Bytes in, calibrated SI samples out: the whole driver logic without ROS.

:class:`DriverStream` chains :class:`~handtrack_ros.driver.protocol.FrameParser`,
the full-scale conversion, :class:`~handtrack_ros.driver.calibration.Calibration` and
:class:`~handtrack_ros.driver.timesync.TimeSync`. The ROS node is a thin adapter around
it, and a composed (single-process) pipeline can call it directly.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..core.model import FINGER_SEGMENTS, FINGERS, SEG_INDEX, SEGMENTS
from ..core.session import ImuStreams
from .calibration import Calibration
from .protocol import ALL_MASK, Frame, FrameParser, FullScale, ParserStats, ProtocolError
from .timesync import TimeSync, TimeSyncState

__all__ = ['Sample', 'DriverStream', 'samples_to_streams', 'strip_state', 'STRIPS']

# A strip is one finger's three IMUs; forearm and hand are single IMUs.
STRIPS: dict[str, tuple[int, ...]] = {
    'forearm': (SEG_INDEX['forearm'],), 'hand': (SEG_INDEX['hand'],),
    **{f: tuple(SEG_INDEX[s] for s in FINGER_SEGMENTS[f]) for f in FINGERS},
}


@dataclass(frozen=True)
class Sample:
    """One sample instant of all IMUs, calibrated, in SI units, REP 103 sensor frames.

    seq: frame sequence counter (uint16); t_us: raw device timestamp (uint32 us);
    stamp_ns: the mapped host/ROS time of the sample instant (ns);
    present: (17,) bool; mag_present: (17,) bool (a magnetometer sample in this frame);
    gyr: (17, 3) rad/s; acc: (17, 3) m/s^2 (specific force); mag: (17, 3) tesla.
    Rows of absent IMUs are NaN, and so are mag rows without a magnetometer sample.
    """
    seq: int
    t_us: int
    stamp_ns: int
    present: np.ndarray
    mag_present: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray


def strip_state(present: np.ndarray) -> dict[str, str]:
    """'present' / 'partial' / 'absent' for each strip of a (17,) present array."""
    out = {}
    for name, idx in STRIPS.items():
        k = int(np.count_nonzero(present[list(idx)]))
        out[name] = 'present' if k == len(idx) else ('absent' if k == 0 else 'partial')
    return out


class DriverStream:
    """Feed raw bytes with their host receive time; get calibrated :class:`Sample` s."""

    def __init__(self, calibration: Calibration | None = None,
                 full_scale: FullScale | None = None, timesync: TimeSync | None = None,
                 on_error: Callable[[ProtocolError], None] | None = None) -> None:
        self.calibration = calibration if calibration is not None else Calibration.identity()
        self.full_scale = full_scale if full_scale is not None else FullScale()
        self.timesync = timesync if timesync is not None else TimeSync()
        self.parser = FrameParser(on_error=on_error)
        self._lsb: tuple = (None, 0.0, 0.0, 0.0)     # (full_scale, gyr, acc, mag lsb)

    @property
    def stats(self) -> ParserStats:
        return self.parser.stats

    @property
    def clock(self) -> TimeSyncState:
        """Time mapping state: sample period estimate and device clock fault counters."""
        return self.timesync.state

    @property
    def sample_rate_hz(self) -> float:
        """Sample rate estimated from the device time steps per frame (robust to a stuck
        or jumping device clock; see :mod:`handtrack_ros.driver.timesync`)."""
        return 1.0 / self.timesync.period_s

    def reset(self) -> None:
        """After a reconnect: drop partial bytes (counted) and sequence history, keep
        counters and the time mapping (a restarted device is detected by the time sync
        itself)."""
        self.parser.reset()

    def convert(self, frame: Frame, stamp_ns: int) -> Sample:
        """SI sample of one decoded frame (per frame on the live path: the calibration's
        :meth:`~.Calibration.apply_frame`, and no NaN masking when every IMU is there)."""
        fs = self.full_scale
        if fs is not self._lsb[0]:
            self._lsb = (fs, fs.gyr_lsb, fs.acc_lsb, fs.mag_lsb)
        _, gyr_lsb, acc_lsb, mag_lsb = self._lsb
        pres = frame.present_bools
        magp = frame.mag_bools
        apply = self.calibration.apply_frame
        gyr = apply('gyr', frame.gyr * gyr_lsb)
        acc = apply('acc', frame.acc * acc_lsb)
        if frame.present != ALL_MASK:
            gyr[~pres] = np.nan
            acc[~pres] = np.nan
        if frame.mag_mask:
            mag = apply('mag', frame.mag * mag_lsb)
            if frame.mag_mask != ALL_MASK:
                mag[~magp] = np.nan
        else:
            mag = np.full((len(SEGMENTS), 3), np.nan)
        return Sample(frame.seq, frame.t_us, stamp_ns, pres, magp, gyr, acc, mag)

    def feed(self, data: bytes, host_ns: int) -> list[Sample]:
        """Decode ``data`` (any chunk of the byte stream) received at ``host_ns``."""
        frames = self.parser.feed(data)
        if len(frames) == 1:
            f = frames[0]
            return [self.convert(f, self.timesync.update(f.t_us, host_ns, f.seq))]
        stamps = self.timesync.update_many([(f.t_us, f.seq) for f in frames], host_ns)
        return [self.convert(f, s) for f, s in zip(frames, stamps)]


def samples_to_streams(samples: Sequence[Sample]) -> ImuStreams:
    """Stack samples into :class:`~handtrack_ros.core.session.ImuStreams` (t from the
    stamps, seconds relative to the first sample)."""
    if not samples:
        raise ValueError('samples_to_streams: no samples')
    t0 = samples[0].stamp_ns
    return ImuStreams(
        t=np.array([(s.stamp_ns - t0) * 1e-9 for s in samples]),
        gyr=np.stack([s.gyr for s in samples]), acc=np.stack([s.acc for s in samples]),
        mag=np.stack([s.mag for s in samples]),
        present=np.stack([s.present for s in samples]))
