"""Assembly of per-segment IMU messages into frames (one sample instant of all segments).

No ROS code here: the fusion node feeds messages in, this module decides when a frame is
complete. Stamps are integer nanoseconds: the driver stamps every IMU of one serial frame
with the same sample time (the header stamp of sensor_msgs/Imu), so a frame is *defined*
by its stamp, not by the order in which its messages arrive.

Which segments a frame waits for (the *expected* set) is counted in emitted frames, not in
time: a segment is expected while it delivered one of the last ``recent`` emitted frames
(or a later stamp), or was heard since (any message, even a late one). A gap of the whole
stream emits no frames, so after it every segment is still expected and the first frame
waits for all of them (a time window would have expected none, and the first message
alone would have completed it). A segment
that comes back is expected again at its first message, so the frame after it waits for
it. At start-up all segments are expected.

A pending frame (one stamp) is emitted, in stamp order, when

* ``complete``: every expected segment has delivered this stamp or already a later one
  (each topic arrives in order, so a later stamp means this one will not come), and every
  magnetometer due at this stamp has arrived (or its segment moved on);
* ``timeout``: ``wait`` periods of wall time have passed since its first message; checked
  only in :meth:`FrameAssembler.poll` (a timer: the node calls it when no message came
  during a poll interval), never while messages are being taken: a node that was held up
  takes its backlog in bursts, and (rclpy's EventsExecutor) one topic's queued messages at
  a time, so that one topic runs many frames ahead of another for a while;
* ``stale``: a frame more than ``stale`` periods (and more than ``wait``) newer holds
  messages of two segments (one segment alone, e.g. a garbled stamp, does not push frames
  out): the backstop when the node is busy all the time and the timer never finds a
  quiet interval;
* ``overflow``: more than ``max_pending`` frames are pending (the oldest goes).

``wait`` is ``timeout`` periods, raised to one period more than the lag of a segment whose
message arrived after its frame was emitted (at most ``max_wait`` periods): a topic that
lags steadily joins its frames again from the next one on. It falls back by one period
after ``decay`` frames without a late message in which no frame needed that long.

A segment absent from an emitted frame is flagged (``present[s] = False``), never silently
dropped. Every message that does not go into a frame is counted by reason
(:meth:`FrameAssembler.drops`):

* ``late``: IMU sample for a stamp already emitted (at most ``history`` periods before the
  last emitted stamp);
* ``duplicate``: IMU sample of a segment and stamp already received (one of the segment's
  last 16);
* ``too_old``: IMU stamp more than ``history`` periods before the last emitted one (a
  clock that went back); when the whole stream goes on that way (``2 x`` the expected
  segments in a row, from more than half of them) the assembler restarts at the new stamps
  (``resyncs``);
* ``bad_stamp``: negative or non-finite stamp; ``bad_segment``: segment index out of range;
* ``mag_duplicate`` / ``mag_too_old`` / ``mag_bad_stamp``: magnetometer sample with the
  stamp of one of the segment's last 16 / older than the segment's newest or than
  ``history`` periods before the last emitted frame / a bad stamp;
* ``mag_superseded``: a magnetometer sample replaced by a newer one before a frame used it
  (also the oldest of 64 waiting when no frame comes, e.g. the IMU topic stopped).

Frames that never came (no message at all for a stamp on the period grid between two
emitted frames: a gap of the stream, or all of a frame's messages lost) are counted in
``skipped``.

Magnetometer samples (often slower than gyr/acc) join the frame with the same stamp, or
the next one if they came too late; ``mag`` is NaN for segments without one.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math

import numpy as np

__all__ = ['AssembledFrame', 'FrameAssembler', 'DROP_REASONS', 'REASONS']

# every reason a message is dropped (attributes of FrameAssembler, keys of drops())
DROP_REASONS = ('late', 'duplicate', 'too_old', 'bad_stamp', 'bad_segment',
                'mag_duplicate', 'mag_too_old', 'mag_bad_stamp', 'mag_superseded')
# why a frame was emitted
REASONS = ('complete', 'stale', 'timeout', 'overflow', 'flush')
_MAG_QUEUE = 64              # magnetometer samples kept per segment for the next frame


@dataclass
class AssembledFrame:
    stamp: int                 # ns
    gyr: np.ndarray            # (S, 3) rad/s, NaN where absent
    acc: np.ndarray            # (S, 3) m/s^2
    mag: np.ndarray            # (S, 3) T, NaN where no magnetometer sample
    present: np.ndarray        # (S,) bool
    reason: str                # one of REASONS

    @property
    def t(self) -> float:
        return self.stamp * 1e-9


class _Pending:
    """One stamp being assembled. ``done[s]``: segment s delivered this stamp or a later
    one (``ndone`` of them); ``npresent``: segments that delivered this stamp."""
    __slots__ = ('stamp', 'gyr', 'acc', 'present', 'first', 'done', 'ndone', 'npresent',
                 'scan')

    def __init__(self, stamp: int, nseg: int, now: float, done: list) -> None:
        self.stamp = stamp
        self.gyr = np.full((nseg, 3), np.nan)
        self.acc = np.full((nseg, 3), np.nan)
        self.present = [False] * nseg
        self.first = now
        self.done = done
        self.ndone = sum(done)
        self.npresent = 0
        self.scan = 0                  # the segment _complete found the frame waiting for


def _now(now) -> float:
    return now() if callable(now) else now


def _bad_stamp(stamp) -> bool:
    if isinstance(stamp, int):
        return stamp < 0
    try:
        return not (math.isfinite(stamp) and stamp >= 0 and stamp == int(stamp))
    except (TypeError, ValueError, OverflowError):
        return True


class FrameAssembler:
    """rate: sample rate hint in Hz (the period is re-estimated from the stamps);
    timeout: base wait in sample periods (by newer stamps or wall time); recent: how many
    emitted frames a silent segment stays expected; max_wait: the most periods a frame is
    held for a lagging segment; stale: periods of newer stamps after which a frame goes
    without the timer; history: how many periods before the last emitted stamp a
    message is late rather than too old."""

    def __init__(self, nseg: int, rate: float, timeout: float = 1.5, recent: float = 3.0,
                 max_pending: int = 64, max_wait: float = 10.0, history: int = 64,
                 decay: int = 100, stale: float = 25.0) -> None:
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError(f'rate must be positive, got {rate!r}')
        if not (np.isfinite(timeout) and timeout > 0):
            raise ValueError(f'timeout must be positive, got {timeout!r}')
        self.nseg = nseg
        self.period = 1.0 / rate
        self._period_ns = int(round(self.period * 1e9))
        self.timeout_periods = float(timeout)
        self.recent_frames = int(math.ceil(recent))
        self.max_wait = max(float(max_wait), self.timeout_periods)
        self.stale_periods = max(float(stale), self.max_wait)
        self.max_pending = max(int(max_pending), int(math.ceil(self.stale_periods)) + 2)
        self.decay = int(decay)
        self.wait_periods = self.timeout_periods
        self._pending: dict[int, _Pending] = {}
        self._oldest: int | None = None          # min(self._pending) or None
        self._last_imu = [-1] * nseg             # newest IMU stamp per segment
        self._recent_imu = [deque(maxlen=16) for _ in range(nseg)]   # for duplicates
        self._last_mag = [-1] * nseg
        self._recent_mag = [deque(maxlen=16) for _ in range(nseg)]
        self._mag_period = [0] * nseg            # ns, 0 = unknown
        self._mag_queue: list[deque] = [deque() for _ in range(nseg)]
        self._heard = [0] * nseg                 # self.frames when last heard
        self._nexp = nseg
        self._emitted = -1                       # last emitted stamp
        self.history_periods = int(history)
        self._ref = -1                           # newest stamp with >= 2 segments
        self._dts: deque = deque(maxlen=64)
        self._last_new = -1
        self._since_late = 0
        self._need = 0.0              # the longest wait a complete frame needed, periods
        self._old_run = 0
        self._old_segs: set = set()
        self._flushed: list[AssembledFrame] = []
        self.frames = 0
        self.incomplete = 0
        self.resyncs = 0
        self.skipped = 0                # frames (period grid) with no message at all
        self.reasons = {r: 0 for r in REASONS}
        for r in DROP_REASONS:
            setattr(self, r, 0)

    # ---------------------------------------------------------------- queries
    @property
    def period_ns(self) -> int:
        return self._period_ns

    def drops(self) -> dict[str, int]:
        """Dropped messages by reason (see the module docstring)."""
        return {r: getattr(self, r) for r in DROP_REASONS}

    def dropped_total(self) -> int:
        return sum(getattr(self, r) for r in DROP_REASONS)

    def expected(self) -> list[bool]:
        """Segments a pending frame waits for now."""
        f, k = self.frames, self.recent_frames
        return [f - h <= k for h in self._heard]

    # ---------------------------------------------------------------- input
    def add_imu(self, seg: int, stamp: int, gyr, acc, now) -> list[AssembledFrame]:
        """``now``: seconds, or a function returning them (called only when needed)."""
        if not 0 <= seg < self.nseg:
            self.bad_segment += 1
            return []
        if stamp <= self._emitted or not isinstance(stamp, int):
            if self._reject_imu(seg, stamp):
                out, self._flushed = self._flushed, []
                return out
            stamp = int(stamp)
        p = self._pending.get(stamp)
        if p is None:
            if stamp < 0:
                self.bad_stamp += 1
                return []
            p = self._open(stamp, now)
        elif p.present[seg]:
            self.duplicate += 1
            return []
        self._old_run = 0
        p.gyr[seg] = gyr
        p.acc[seg] = acc
        p.present[seg] = True
        p.npresent += 1
        if p.npresent == 2 and stamp > self._ref:
            self._ref = stamp
        self._recent_imu[seg].append(stamp)
        self._hear(seg)
        if stamp > self._last_imu[seg]:
            self._last_imu[seg] = stamp
        # this segment is done for this stamp and for every older pending one
        for q in self._pending.values():
            if q.stamp <= stamp and not q.done[seg]:
                q.done[seg] = True
                q.ndone += 1
        o = self._oldest
        if (self._pending[o].ndone >= self._nexp
                or self._ref - o > self.stale_periods * self._period_ns
                or len(self._pending) > self.max_pending):
            return self._drain(now, False)
        return []

    def add_mag(self, seg: int, stamp: int, mag, now) -> list[AssembledFrame]:
        if not 0 <= seg < self.nseg:
            self.bad_segment += 1
            return []
        if _bad_stamp(stamp):
            self.mag_bad_stamp += 1
            return []
        stamp = int(stamp)
        last = self._last_mag[seg]
        if stamp <= last:
            if stamp in self._recent_mag[seg]:
                self.mag_duplicate += 1
            else:
                self.mag_too_old += 1
            return []
        if self._emitted >= 0 and stamp < self._emitted - self._history_ns():
            self.mag_too_old += 1
            return []
        if last >= 0:
            self._mag_period[seg] = stamp - last
        self._last_mag[seg] = stamp
        self._recent_mag[seg].append(stamp)
        # a sample too late for its own frame joins the next one
        q = self._mag_queue[seg]
        if len(q) >= _MAG_QUEUE:
            q.popleft()                     # no frame for a long time: keep the newest
            self.mag_superseded += 1
        q.append((stamp, mag))
        if self._pending and self._pending[self._oldest].ndone >= self._nexp:
            return self._drain(now, False)    # it may be the last one a frame waits for
        return []

    def poll(self, now) -> list[AssembledFrame]:
        """Emit frames whose timeout has passed (call from a timer)."""
        return self._drain(now, True) if self._pending else []

    def flush(self) -> list[AssembledFrame]:
        out = []
        while self._pending:
            out.append(self._emit(self._oldest, 'flush'))
        return out

    # ---------------------------------------------------------------- slow paths
    def _reject_imu(self, seg: int, stamp) -> bool:
        """A stamp at or before the last emitted one, or not an int: count why it is
        dropped (True), or False when it is a valid new stamp after all."""
        if _bad_stamp(stamp):
            self.bad_stamp += 1
            return True
        stamp = int(stamp)
        if stamp > self._emitted:
            return False
        if stamp in self._recent_imu[seg]:
            self.duplicate += 1
            return True
        if stamp < self._emitted - self._history_ns():
            self.too_old += 1
            self._old_run += 1
            self._old_segs.add(seg)
            if (self._old_run >= 2 * max(self._nexp, 1)
                    and 2 * len(self._old_segs) > self._nexp):
                self._resync()
            return True
        self.late += 1
        self._recent_imu[seg].append(stamp)     # a copy of it is a duplicate, not late
        self._hear(seg)
        # the lag of this segment behind the stream, in periods: wait that long from now on
        lag = (max(self._ref, self._emitted) - stamp) / self._period_ns + 1.0
        if lag > self.wait_periods:
            self.wait_periods = min(self.max_wait, lag)
        self._since_late = 0
        return True

    def _resync(self) -> None:
        """The stream's stamps went back for good (a device clock restart): forget the
        stamps seen so far and start again at the new ones."""
        self.resyncs += 1
        self._flushed = self.flush()
        self._emitted = -1
        self._ref = -1
        self._last_imu = [-1] * self.nseg
        self._last_mag = [-1] * self.nseg
        for d in self._recent_imu + self._recent_mag:
            d.clear()
        for q in self._mag_queue:
            q.clear()
        self._dts.clear()
        self._last_new = -1
        self._old_run = 0
        self._old_segs = set()

    def _open(self, stamp: int, now) -> _Pending:
        done = [last > stamp for last in self._last_imu]
        p = _Pending(stamp, self.nseg, _now(now), done)
        self._pending[stamp] = p
        if self._oldest is None or stamp < self._oldest:
            self._oldest = stamp
        if stamp > self._last_new:
            if self._last_new >= 0:
                self._dts.append(stamp - self._last_new)
                if len(self._dts) >= 8 and len(self._dts) % 8 == 0:
                    self._period_ns = int(np.median(self._dts))
                    self.period = self._period_ns * 1e-9
            self._last_new = stamp
        return p

    def _history_ns(self) -> int:
        return self.history_periods * self._period_ns

    def _hear(self, seg: int) -> None:
        if self.frames - self._heard[seg] > self.recent_frames:
            self._nexp += 1                 # back: expected again at once
        self._heard[seg] = self.frames

    # ---------------------------------------------------------------- logic
    def _complete(self, p: _Pending) -> bool:
        if p.ndone < self._nexp:
            return False
        # the check resumes at the segment it stopped at last time (the frame's
        # magnetometer samples come one by one, in segment order) and a frame found
        # complete from there is checked once more from the start: the same answer as a
        # full pass, without 17 passes per frame
        start = p.scan
        s = self._waiting_segment(p, start, self.nseg)
        if s < 0 and start > 0:
            s = self._waiting_segment(p, 0, start)
        if s >= 0:
            p.scan = s
            return False
        return True

    def _waiting_segment(self, p: _Pending, lo: int, hi: int) -> int:
        """The first segment in [lo, hi) the frame still waits for, or -1."""
        f, k, done = self.frames, self.recent_frames, p.done
        heard, last = self._heard, self._last_imu
        per, lmag = self._mag_period, self._last_mag
        half = self._period_ns // 2
        st = p.stamp
        for s in range(lo, hi):
            if f - heard[s] > k:
                continue                    # not expected
            if not done[s]:
                return s
            # a due magnetometer sample is waited for until the segment moved on to a
            # later stamp (the driver sends a frame's magnetometer with its gyr/acc)
            if (per[s] > 0 and lmag[s] < st - half and abs(lmag[s] + per[s] - st) <= half
                    and last[s] <= st):
                return s
        return -1

    def _drain(self, now, timeouts: bool) -> list[AssembledFrame]:
        out = []
        stale_ns = self.stale_periods * self._period_ns
        while self._pending:
            p = self._pending[self._oldest]
            wait_ns = self.wait_periods * self._period_ns
            if self._complete(p):
                reason = 'complete'
                if self._ref > p.stamp:
                    need = (self._ref - p.stamp) / self._period_ns + 1.0
                    if need > self._need:
                        self._need = need
            elif self._ref - p.stamp > stale_ns:
                reason = 'stale'
            elif timeouts and (now := _now(now)) - p.first >= wait_ns * 1e-9:
                reason = 'timeout'
            elif len(self._pending) > self.max_pending:
                reason = 'overflow'
            else:
                break
            out.append(self._emit(p.stamp, reason))
        return out

    def _emit(self, stamp: int, reason: str) -> AssembledFrame:
        p = self._pending.pop(stamp)
        self._oldest = min(self._pending) if self._pending else None
        mag = np.full((self.nseg, 3), np.nan)
        for s, q in enumerate(self._mag_queue):
            best = None
            while q and q[0][0] <= stamp:
                if best is not None:
                    self.mag_superseded += 1
                best = q.popleft()
            if best is not None:
                mag[s] = best[1]
        if self._emitted >= 0:
            # stamps on the period grid between the last frame and this one had no data
            # at all (a gap of the stream, or every message of a frame lost)
            miss = round((stamp - self._emitted) / self._period_ns) - 1
            if miss > 0:
                self.skipped += miss
        self._emitted = stamp
        self.frames += 1
        self.reasons[reason] += 1
        present = np.array(p.present, dtype=bool)
        if p.npresent < self.nseg:
            self.incomplete += 1
        # a segment that delivered this stamp or a later one is heard as of this frame
        # (also when a backlog of frames goes out at once)
        f, k, heard = self.frames, self.recent_frames, self._heard
        nexp = 0
        for i, d in enumerate(p.done):
            if d:
                heard[i] = f
            if f - heard[i] <= k:
                nexp += 1
        self._nexp = nexp
        self._since_late += 1
        if self._since_late >= self.decay and self.wait_periods > self.timeout_periods:
            if self._need < self.wait_periods - 1.0:
                self.wait_periods = max(self.timeout_periods, self.wait_periods - 1.0)
            self._since_late = 0
            self._need = 0.0
        return AssembledFrame(stamp, p.gyr, p.acc, mag, present, reason)
