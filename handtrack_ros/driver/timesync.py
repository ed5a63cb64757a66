"""Map device timestamps (uint32 microseconds) to host/ROS time without drift or jumps.

Model: the host time at which sample i was taken is ``h_i = a + (1 + skew) d_i`` for the
unwrapped device time ``d_i``; it is received at ``h_i + latency_i`` with latency >= 0 and
jittering (USB polling, scheduling, several frames arriving in one read). The lowest
latencies are the tight ones, so the estimator follows the *lower envelope* of the
offsets ``o_i = receive_i - d_i``: the minimum offset of every ``bin_s`` long bin of device
time is kept for the last ``window_s`` seconds, and a least-squares line through these
minima (bins lying more than ``outlier_s`` above it are dropped and the line refitted)
gives offset and skew. Latency jitter therefore does not enter the stamps; what remains is
the minimal transport latency, which ``fixed_delay_s`` can subtract if it is known.

Two guards keep a short or disturbed history from reaching the stamps as a step. The skew
has a prior (``skew_prior_ppm``, the sd of a device clock's rate error): the fit is a ridge
regression that keeps the skew near 0 until the bins span enough time to show it (through
two or three bins of minima a few milliseconds apart, a plain line gives thousands of ppm).
And the offset applied to the stamps may grow by at most ``slew_ppm`` (plus the skew) of the
device time elapsed: a fit pulled up by a reader held up for a whole bin, or the switch from
the running minimum to the first fit, is taken up as a slew of the stamps' rate (0.05 % at
the default), never as a jump. A lower offset (a lower latency seen) is taken as fast as
the spacing below allows. A rise of more than ``reset_threshold_s`` is the host clock
stepping forward (not an estimate's noise): it is taken at once.

Stamps are strictly increasing, and once the device clock has given the sample period (its
third step), each is at least half a period after the previous one: a fit that must come
down (the first reads of a loaded machine came late, then one comes on time; the host
clock stepped back a little) is taken up by up to half a period per frame, instead of
squeezing stamps closer (down to 1 ns: a "1 GHz" rate for whoever differentiates over
the stamps). So a stall of X ms before a frame that shows the true latency delays its
stamp by X - period / 2 at most and only for X / (period / 2) frames. The uint32
wrap (every 71.6 min) is unwrapped. If the *host* clock jumps backwards by more than
``reset_threshold_s`` (e.g. a simulated clock restarting), the monotonic guard is released,
since the old stamps no longer belong to the same time line.

Device clock faults. Each frame's device time is checked against the previous one, the
frame sequence counter (``seq``, frames elapsed) and the sample period, which is the median
of the last 31 per-frame device time steps (before three of them exist: the host time per
frame over the reads so far, from the fifth read on; before that,
``nominal_period_s``; see :attr:`TimeSync.period_source`):

* stuck -- the device time did not advance (also from the first frame on): the frame's
  device time is replaced by the previous one plus (frames elapsed) x (period); counted
  once per run (``clock_stuck``) and per frame (``clock_stuck_frames``). When the clock
  moves again, both a clock that kept counting and one that stood still are taken up
  without a further fault;
* jump back -- earlier than the previous frame, or by more than half a period less than
  the sequence counter says (``clock_back``);
* jump ahead -- more than half a period (plus 0.2 % of the step) ahead of what the
  sequence counter says (``clock_ahead``), e.g. +10 s;
* restart -- the device time went back to below ``restart_window_s`` (the device was
  reset; the uint32 wrap is not a restart) (``clock_restarts``).

A jump or restart with a usable sequence counter (it advanced by 1 ... 32767 frames, not
more than the host clock allows within ``reset_threshold_s``, and less than 32768 frames
behind it) is bridged the same way as a stuck clock: the device time line continues by
(frames elapsed) x (period) and the fit goes on undisturbed. Without one (no ``seq``
given, or the counter restarted too), the estimation restarts from the new sample
(counted in :attr:`TimeSync.resets`). A read that comes late (the reader was held up) is
not a fault when the counter vouches for the device time. So stamps stay monotonic and
their rate that of the sequence counter; the fault never reaches the stamps as a 1 ns
step (a "1 GHz" rate) or a jump.

Pure Python, no ROS: ``host_ns`` is whatever clock the caller uses (the node's clock,
which honours ``use_sim_time``).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ['TimeSync', 'TimeSyncState']

_WRAP = 1 << 32
_HALF = 1 << 31
_MIN_PERIOD_US = 20.0        # 50 kHz
_MAX_PERIOD_US = 1e6         # 1 Hz


@dataclass(frozen=True)
class TimeSyncState:
    """Snapshot for diagnostics: current offset (s, host minus device at the reference),
    skew (ppm, device clock slow = positive), number of bins in the fit, resets of the
    estimation, whether a fit exists, the sample period estimate (s) and the device clock
    fault counters (see the module docstring)."""
    offset_s: float
    skew_ppm: float
    bins: int
    resets: int
    locked: bool
    period_s: float = 0.0
    clock_stuck: int = 0
    clock_stuck_frames: int = 0
    clock_back: int = 0
    clock_ahead: int = 0
    clock_restarts: int = 0

    @property
    def rate_hz(self) -> float:
        """Sample rate from the period estimate."""
        return 1.0 / self.period_s if self.period_s > 0 else 0.0

    @property
    def clock_faults(self) -> int:
        """Device clock faults of every kind (stuck runs, jumps, restarts)."""
        return self.clock_stuck + self.clock_back + self.clock_ahead + self.clock_restarts


class TimeSync:
    """Device-to-host time mapping; call :meth:`update` once per frame, in stream order."""

    def __init__(self, bin_s: float = 0.5, window_s: float = 20.0,
                 reset_threshold_s: float = 0.5, fixed_delay_s: float = 0.0,
                 outlier_s: float = 1e-3, nominal_period_s: float = 0.01,
                 restart_window_s: float = 60.0, skew_prior_ppm: float = 200.0,
                 slew_ppm: float = 500.0) -> None:
        if not (bin_s > 0 and window_s >= 2 * bin_s and reset_threshold_s > 0 and
                _MIN_PERIOD_US * 1e-6 <= nominal_period_s <= _MAX_PERIOD_US * 1e-6 and
                restart_window_s >= 0 and skew_prior_ppm > 0 and slew_ppm > 0):
            raise ValueError('TimeSync: need bin_s > 0, window_s >= 2 bin_s, '
                             'reset_threshold_s > 0, nominal_period_s in [20 us, 1 s], '
                             'restart_window_s >= 0, skew_prior_ppm > 0, slew_ppm > 0')
        # ridge term of the skew: (sd of a bin minimum ~ outlier_s / sd of the skew)^2
        self._ridge = (float(outlier_s) / (float(skew_prior_ppm) * 1e-6)) ** 2
        self.slew = float(slew_ppm) * 1e-6
        self.bin_s = float(bin_s)
        self.window_s = float(window_s)
        self.reset_threshold_s = float(reset_threshold_s)
        self.fixed_delay_ns = int(round(fixed_delay_s * 1e9))
        self.outlier_s = float(outlier_s)
        self.resets = 0
        self.nominal_period_us = float(nominal_period_s) * 1e6
        self.restart_window_us = float(restart_window_s) * 1e6
        self.clock_stuck = 0
        self.clock_stuck_frames = 0
        self.clock_back = 0
        self.clock_ahead = 0
        self.clock_restarts = 0
        self._steps: deque[float] = deque(maxlen=31)    # device us per frame, good frames
        self._period_med: float | None = None
        self._n_steps = 0
        self._stuck = False
        self._last_seq: int | None = None
        self._prev_host: int | None = None
        self._read_sums = [0.0, 0, 0]                  # host us, frames, reads
        self._read = [None, None, 0]                   # previous, current read time, frames
        self._last_stamp: int | None = None
        self._last_host: int | None = None
        self._pending: list[float] | None = None        # update_many: observed, unstamped
        self._by_seq = False                           # the last step was by the counter
        self._start(None, None)

    def _start(self, t_us: int | None, host_ns: int | None) -> None:
        self._raw: int | None = t_us
        self._dev_us = 0.0                       # unwrapped (repaired) device time, us
        self._raw_good = t_us                    # last device time taken as it came
        self._dev_good = 0.0
        self._n_since = 0                        # frames since the anchor (_dev_good)
        self._stuck = False
        self._ref_host = host_ns
        self._bins: deque[tuple[float, float]] = deque()
        self._bin_start = 0.0
        self._bin_min: tuple[float, float] | None = None
        self._min_o = np.inf                     # running minimum before the fit exists
        self._fit: tuple[float, float] | None = None   # (a, b): o = a + b d
        self._applied: tuple[float, float] | None = None   # (d, offset) of the last stamp

    # ---------------------------------------------------------------- estimate
    def _refit(self) -> None:
        if len(self._bins) < 2 or self._bins[-1][0] - self._bins[0][0] < self.bin_s:
            self._fit = None
            return
        d = np.array([p[0] for p in self._bins])
        o = np.array([p[1] for p in self._bins])
        keep = np.ones(d.size, bool)
        for _ in range(2):
            dm = d[keep].mean()
            dd = d[keep] - dm
            den = float(np.dot(dd, dd)) + self._ridge       # the skew prior (ridge)
            b = float(np.dot(dd, o[keep] - o[keep].mean()) / den)
            a = float(o[keep].mean() - b * dm)
            new = (o - (a + b * d)) <= self.outlier_s
            if new.sum() < 2 or np.array_equal(new, keep):
                break
            keep = new
        self._fit = (a, b)

    def _offset(self, d: float) -> float:
        if self._fit is None:
            return self._min_o
        a, b = self._fit
        est = a + b * d
        if self._bin_min is not None:      # never above what the current bin has shown
            bd, bo = self._bin_min
            est = min(est, bo + b * (d - bd))
        return est

    @property
    def state(self) -> TimeSyncState:
        a, b = self._fit if self._fit is not None else (self._min_o, 0.0)
        return TimeSyncState(float(a), float(b * 1e6), len(self._bins), self.resets,
                             self._fit is not None, self.period_s, self.clock_stuck,
                             self.clock_stuck_frames, self.clock_back, self.clock_ahead,
                             self.clock_restarts)

    @property
    def period_s(self) -> float:
        """Sample period estimate, s (see the module docstring)."""
        return self._period_us() * 1e-6

    def _period_us(self) -> float:
        if self._period_med is not None:
            return self._period_med
        if self._read_sums[2] >= 5:
            p = self._read_sums[0] / self._read_sums[1]
            if _MIN_PERIOD_US <= p <= _MAX_PERIOD_US:
                return p
        return self.nominal_period_us

    # ---------------------------------------------------------------- update
    def update(self, t_us: int, host_ns: int, seq: int | None = None) -> int:
        """Stamp (ns on the host clock) of the sample with device time ``t_us``
        (uint32 us) that was received at ``host_ns``; ``seq`` (the frame's uint16
        sequence counter) lets device clock faults be bridged exactly."""
        return self._stamp(self._observe(t_us, host_ns, seq))

    def update_many(self, frames: Sequence[tuple[int, int | None]], host_ns: int) -> list[int]:
        """Stamps of several frames ``(t_us, seq)`` received together (one read) at
        ``host_ns``. All are observed before any is stamped, so that the earlier frames
        of the read are stamped with the offset the later ones show (before the fit
        exists, a read of many buffered frames would otherwise be stamped at its
        receive time, 1 ns apart)."""
        self._pending = []
        self._batch: list[int] = []
        try:
            for t_us, seq in frames:
                self._pending.append(self._observe(t_us, host_ns, seq))
            self._flush()
            return self._batch
        finally:
            self._pending = None

    def _flush(self) -> None:
        """Stamp the frames observed so far in :meth:`update_many` (also before the
        estimation restarts, with the mapping they belong to)."""
        if self._pending:
            self._batch += [self._stamp(d) for d in self._pending]
            self._pending.clear()

    def _stamp(self, d: float) -> int:
        off = self._offset(d)
        if self._applied is not None:          # grows at most by the slew (module doc)
            d0, off0 = self._applied
            b = abs(self._fit[1]) if self._fit is not None else 0.0
            lim = off0 + (b + self.slew) * max(d - d0, 0.0)
            # a rise beyond reset_threshold_s is the host time line moving (a clock
            # stepped forward), not estimation noise: taken at once
            if off - lim <= self.reset_threshold_s:
                off = min(off, lim)
        self._applied = (d, off)
        stamp = self._ref_host + int(round((d + off) * 1e9)) - self.fixed_delay_ns
        last = self._last_stamp
        if last is not None:
            # at least half a sample period after the previous stamp (module doc);
            # _period_med is in us: half of it in ns is us * 1e3 / 2
            gap = int(self._period_med * 1e3 / 2) if self._period_med else 1
            if stamp < last + gap:
                stamp = last + gap
        self._last_stamp = stamp
        return stamp

    def _observe(self, t_us: int, host_ns: int, seq: int | None) -> float:
        """Take one frame into the estimation; its device time (s since the reference)."""
        t_us = int(t_us) & 0xFFFFFFFF
        host_ns = int(host_ns)
        if self._last_host is not None and \
                host_ns < self._last_host - self.reset_threshold_s * 1e9:
            self._flush()
            self._last_stamp = None          # host clock restarted: a new time line
            self._start(None, None)
            self._prev_host = None
            self._read = [None, None, 0]
            self.resets += 1
        self._last_host = host_ns
        if self._raw is None:
            self._start(t_us, host_ns)
            self._read = [None, host_ns, 1]
        elif self._device_step(t_us, host_ns, seq):
            d = self._dev_us * 1e-6
            h = (host_ns - self._ref_host) * 1e-9
            resid = h - d - self._offset(d)
            # received long after the fit says: a late read (the reader was held up) if
            # the sequence counter vouched for the device time, else the device clock;
            # received before it was taken: the device clock is wrong either way
            if resid < -self.reset_threshold_s or \
                    (resid > self.reset_threshold_s and not self._by_seq):
                self._restart(t_us, host_ns)
        self._prev_host = host_ns
        self._last_seq = None if seq is None else int(seq) & 0xFFFF
        d = self._dev_us * 1e-6
        o = (host_ns - self._ref_host) * 1e-9 - d
        self._add(d, o)
        return d

    def _frames_elapsed(self, host_ns: int, seq: int | None,
                        period: float) -> tuple[int, bool]:
        """(frames since the previous one, whether the sequence counter gave it)."""
        h_el = (host_ns - self._prev_host) * 1e-3 if self._prev_host is not None else period
        if seq is not None and self._last_seq is not None:
            k = (int(seq) - self._last_seq) & 0xFFFF
            # not more frames than the host saw time for; and if far more time passed,
            # the 16-bit counter may have wrapped (a late read is not: it came later)
            if 0 < k < 0x8000 and k * period - h_el <= self.reset_threshold_s * 1e6 and \
                    h_el - k * period < 0x8000 * period:
                return k, True
        return max(1, int(round(h_el / period))), False

    def _device_step(self, t_us: int, host_ns: int, seq: int | None) -> bool:
        """Advance the device time line by this frame; False if the estimation was
        restarted (nothing more to check)."""
        period = self._period_med or self._period_us()
        last = self._last_seq
        if seq is not None and last is not None and (seq - last) & 0xFFFF == 1 and \
                self._prev_host is not None and \
                host_ns - self._prev_host < 0x8000 * period * 1e3:
            k, by_seq = 1, True                       # the common case, checked quickly
        else:
            k, by_seq = self._frames_elapsed(host_ns, seq, period)
        self._by_seq = by_seq
        if by_seq and self._period_med is None:     # until the device clock gives it
            self._host_period(host_ns, k)
        expect = k * period
        n = self._n_since + k                         # frames since the last anchor
        du = (t_us - self._raw) & 0xFFFFFFFF
        back = du >= _HALF
        if du == 0:                                   # stuck
            if not self._stuck:
                self.clock_stuck += 1
                self._stuck = True
            self.clock_stuck_frames += 1
            # from the anchor, so that an early (host-based) period does not accumulate
            self._n_since = n
            self._dev_us = self._dev_good + n * period
            return True
        tight = by_seq and len(self._steps) >= 3
        if tight:
            tol = 0.5 * period + 2e-3 * expect
            err = du - expect
        else:                                         # start-up or no counter: the host
            tol = self.reset_threshold_s * 1e6
            err = du - (host_ns - self._prev_host) * 1e-3
        if self._stuck and not back:
            self._stuck = False
            kept = (t_us - self._raw_good) & 0xFFFFFFFF
            if abs(kept - n * period) <= tol:
                self._good(t_us, self._dev_good + kept, None)   # the clock kept counting
                return True
            if err <= tol:                            # it stood still, now it runs again
                self._bridge(t_us, n * period)
                return True
        self._stuck = False
        if back:
            if t_us < self.restart_window_us and t_us < self._raw // 2:
                self.clock_restarts += 1
            else:
                self.clock_back += 1
        elif err > tol:
            self.clock_ahead += 1
        elif err < -tol:
            self.clock_back += 1
        else:
            self._good(t_us, self._dev_us + du, du / k)
            return True
        if by_seq:
            self._bridge(t_us, n * period)
            return True
        self._restart(t_us, host_ns)
        return False

    def _host_period(self, host_ns: int, k: int) -> None:
        """Host time per frame over the reads so far: the frames of a read were taken
        between the previous read and this one, so the sum of the times between reads
        over the sum of their frames is unbiased by several frames per read, a backlog
        read first or a stalled reader."""
        r = self._read
        if host_ns == r[1]:
            r[2] += k
            return
        if r[0] is not None and r[2] > 0:
            sums = self._read_sums
            sums[0] += (r[1] - r[0]) * 1e-3
            sums[1] += r[2]
            sums[2] += 1
        r[0], r[1], r[2] = r[1], host_ns, k

    @property
    def period_source(self) -> str:
        """Where :attr:`period_s` comes from: 'device' (device time steps), 'host' (host
        time per frame of the reads) or 'nominal' (``nominal_period_s``)."""
        if self._period_med is not None:
            return 'device'
        return 'host' if self._read_sums[2] >= 5 else 'nominal'

    def _good(self, t_us: int, dev_us: float, step_us: float | None) -> None:
        self._raw = self._raw_good = t_us
        self._dev_us = self._dev_good = dev_us
        self._n_since = 0
        if step_us is not None and _MIN_PERIOD_US <= step_us <= _MAX_PERIOD_US:
            steps = self._steps
            steps.append(step_us)
            n = self._n_steps = self._n_steps + 1
            if n >= 3 and (n < 31 or not n & 15):     # the median every 16 frames
                self._period_med = sorted(steps)[len(steps) // 2]

    def _bridge(self, t_us: int, advance: float) -> None:
        """Continue the device time line ``advance`` us after the last anchor and take
        ``t_us`` as the new reference of the device clock."""
        self._dev_us = self._dev_good + advance
        self._raw = self._raw_good = t_us
        self._dev_good = self._dev_us
        self._n_since = 0

    def _restart(self, t_us: int, host_ns: int) -> None:
        self._flush()
        self.resets += 1
        self._start(t_us, host_ns)

    def _add(self, d: float, o: float) -> None:
        if o < self._min_o:
            self._min_o = o
        if self._bin_min is None:
            self._bin_start = d
            self._bin_min = (d, o)
            return
        if d - self._bin_start >= self.bin_s:
            self._bins.append(self._bin_min)
            while self._bins and d - self._bins[0][0] > self.window_s:
                self._bins.popleft()
            self._refit()
            self._bin_start = d
            self._bin_min = (d, o)
        elif o < self._bin_min[1]:
            self._bin_min = (d, o)
