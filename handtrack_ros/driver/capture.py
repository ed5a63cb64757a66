"""A raw capture (``.htcap``, what imu_driver and hand_composed write with ``record_file``)
read back offline: its frames, what the parser made of them, and the session they hold.

The capture is replayed through :class:`~.transport.ReplayTransport` (the transport behind
``port:=replay:PATH``, here as fast as it reads) into a :class:`~.stream.DriverStream`, so
the samples, counters and stamps are those a node replaying it would produce. The session
(:func:`capture_session`) writes to a bag with :func:`handtrack_ros.io.bag.write_session`,
and the virtual device plays that bag (``--session BAG``). No ROS imports.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.model import load_subject
from ..core.session import ImuStreams, Session
from .calibration import Calibration
from .protocol import FullScale
from .stream import DriverStream, Sample, samples_to_streams
from .transport import ReplayTransport, TransportEOF

__all__ = ['CaptureReport', 'read_capture_samples', 'capture_session', 'device_times',
           'CaptureError']


class CaptureError(ValueError):
    """A capture holds no frame (empty, not a capture, or nothing intact in it)."""


@dataclass
class CaptureReport:
    """What one pass over a capture found."""
    path: Path
    bytes: int = 0                  # payload bytes read (records' data, without headers)
    chunks: int = 0                 # records (one per read of the port)
    frames: int = 0                 # intact frames decoded
    seq_gaps: int = 0               # sequence gaps (frames the port never delivered)
    lost_frames: int = 0            # frames missing by sequence number
    crc_errors: int = 0
    errors: int = 0                 # every parser error (CRC, header, length, truncation)
    counters: dict = field(default_factory=dict)   # the parser's ParserStats as a dict
    time_base: str = 'stamps'       # what the session's t comes from: 'device' or 'stamps'

    def line(self) -> str:
        return (f'{self.path.name}: {self.frames} frames, {self.bytes} bytes in '
                f'{self.chunks} reads, {self.lost_frames} lost by sequence, '
                f'{self.crc_errors} CRC errors, {self.errors} parser errors')


def read_capture_samples(path: str | Path, calibration: Calibration | None = None,
                         full_scale: FullScale | None = None
                         ) -> tuple[list[Sample], CaptureReport]:
    """Every sample of a capture, decoded as a node replaying it would, and the report."""
    path = Path(path)
    tr = ReplayTransport(path, realtime=False)
    tr.open()
    ds = DriverStream(calibration, full_scale)
    rep = CaptureReport(path)
    out: list[Sample] = []
    try:
        while True:
            data = tr.read()
            rep.chunks += 1
            rep.bytes += len(data)
            host = tr.last_host_ns if tr.last_host_ns is not None else 0
            out += ds.feed(data, host)
    except TransportEOF:
        pass
    finally:
        tr.close()
    st = ds.stats
    rep.frames = len(out)
    rep.seq_gaps, rep.lost_frames, rep.crc_errors = st.seq_gaps, st.lost_frames, st.crc_errors
    rep.errors = st.errors
    rep.counters = st.as_dict()
    return out, rep


def capture_session(path: str | Path, calibration: Calibration | None = None,
                    full_scale: FullScale | None = None, subject: dict | None = None,
                    name: str | None = None) -> tuple[Session, CaptureReport]:
    """The capture as a :class:`Session` and the report: t from the device timestamps
    (the sample clock; host receive times jitter by milliseconds under load) where they
    rise throughout, else from the samples' stamps (a device clock fault; the stamps are
    the ones the live chain published); ``start_time_ns`` = the first stamp; the default
    subject unless one is given. Raises :class:`CaptureError` when no frame could be
    decoded."""
    samples, rep = read_capture_samples(path, calibration, full_scale)
    if not samples:
        raise CaptureError(f'{path}: no intact frame in {rep.bytes} bytes')
    imu: ImuStreams = samples_to_streams(samples)
    dev = sample_times(samples)
    if dev is not None:                 # the sample clock itself, as Session.t wants it
        imu.t = dev
        rep.time_base = 'device'
    meta = {'name': name or Path(path).stem, 'setting': 'live',
            'start_time_ns': int(samples[0].stamp_ns),
            'description': f'raw capture {Path(path).name}: {rep.frames} frames'}
    subj = subject if subject is not None else load_subject().to_dict()
    return Session(imu=imu, subject=subj, meta=meta), rep


def sample_times(samples: list[Sample]) -> np.ndarray | None:
    """Seconds from the first sample by the device clock (uint32 us, unwrapped), or None
    when it does not rise from sample to sample (stuck, stepped back, restarted)."""
    t = device_times(samples)
    step = np.diff(t) % (1 << 32)                  # one wrap of the uint32 counter
    if (step == 0).any() or (step >= 1 << 31).any():
        return None
    return np.concatenate(([0], np.cumsum(step))) * 1e-6


def device_times(samples: list[Sample]) -> np.ndarray:
    """The device timestamps (us, uint32) of the samples, in order."""
    return np.array([s.t_us for s in samples], dtype=np.int64)
