"""Per-segment sensor fusion F (9D, Eq. (17)) and F~ (6D, Eq. (18)) with VQF.

One VQF filter runs per segment. VQF keeps the magnetometer-free estimate (``quat6D``,
Eq. (18)) separate from the heading-corrected one (``quat9D``, Eq. (17)): the magnetometer
only rotates the 6D estimate about the vertical, so both methods' orientations come from the
same filter at the cost of one, and the method can be switched while running.

Input handling (never lets bad data into the filter state): every sample passes the
plausibility gates of :mod:`.gates` (NaN/inf, out of range, saturated; per segment and
sensor, counted per reason in ``counts``), then

* a rejected gyroscope sample: for the first ``hold`` samples of a run (``hold_time``,
  50 ms) the filter propagates with the segment's last good rate (``bridge='hold'``; or is
  left alone, ``'skip'``); at the next one the filter is re-initialised (``resets``: state
  reset, its gyroscope bias estimate kept) and is fed again from the next good sample, its
  tilt from gravity there (VQF initialises its accelerometer low-pass from that sample);
  the caller decides when its heading is valid again (:class:`.pipeline.FusionStage`: at
  the next initial pose);
* a rejected accelerometer sample: the filter propagates with the gyroscope only (VQF
  ignores a zero specific force);
* a rejected magnetometer sample: not used (a zero magnetometer sample is "none" for VQF,
  as are the NaN rows of a slower magnetometer); only the 9D output of that sample is NaN;
* a missing sample of a tracked segment (one fed a good sample since the start or its last
  re-initialisation): not present in a sample (``present`` False: a strip unplugged, a
  message lost), or a whole sample that never came (:meth:`SegmentFusion.missing`, from a
  gap in the time stamps): counted (``missed``) in the same run as rejected gyroscope
  samples, so the first ``hold`` of a run are bridged with the held rate (gyroscope only,
  no specific force, no magnetometer) and the next one re-initialises the filter. A segment
  not tracked (absent from the start, or since its re-initialisation) is left alone;
* the output rows (6D and 9D) of a sample with a rejected gyr or acc, or of a segment not
  present, are NaN and ``valid`` is False.

Batch (:meth:`SegmentFusion.batch`, gates planned by :meth:`SegmentFusion.plan`) and
streaming (:meth:`SegmentFusion.update`) drive the same C++ filters with the same samples
in the same order, so they give identical numbers.

Streaming with the compiled kernels (:mod:`.compiled`): a clean sample (no run of rejected
samples going on, every present segment's values below the gates' fast thresholds, no
tracked segment missing: no gate can apply) is done whole by
``_fastframe.FusionKernel.sample``, the present segments' filters only; any other sample
goes to the Python paths below, which are the reference (same calls, same bits:
``test/test_fastframe.py``). The filter of a segment absent from the start (or since its
re-initialisation) is not touched in either.
"""
from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass, field

import numpy as np
from vqf import VQF

from . import compiled
from .gates import GATE_KEYS, GateLimits
from .model import SEGMENTS

__all__ = ['FusionOutput', 'GatePlan', 'SegmentFusion', 'valid_samples']

NSEG = len(SEGMENTS)
_all = np.logical_and.reduce           # ndarray.all() without its Python wrapper
_any = np.logical_or.reduce


def finite3(v: np.ndarray) -> np.ndarray:
    """``np.isfinite(v).all(axis=-1)`` for 3-vectors (..., 3), several times faster."""
    f = np.isfinite(v)
    return f[..., 0] & f[..., 1] & f[..., 2]


def valid_samples(gyr: np.ndarray, acc: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Present with finite gyr and acc (..., 17) (finiteness only; the gates of
    :meth:`SegmentFusion.plan` also reject out-of-range and saturated samples)."""
    return present & finite3(gyr) & finite3(acc)


def _row(op: tuple) -> int:
    return op[0]


def _cut(runs, cuts) -> list:
    """Runs (a, b) of fed samples split at the samples ``cuts`` (ops before them)."""
    out = []
    for a, b in runs:
        a = int(a)
        for c in cuts:
            if a < c < b:
                out.append((a, c))
                a = c
        out.append((a, int(b)))
    return out


_GATE_BLOCK = 2048      # rows per block of the gates' fast check (temporaries in cache)


def _all_below(v: np.ndarray, fast: np.ndarray) -> bool:
    """Every ``|v| < fast`` for v (n, 17, 3), fast (17, 1), from the per-segment and axis
    extremes (two passes without temporaries; a NaN makes them NaN: False, and
    :func:`_below` finds where)."""
    if v.shape[0] == 0:
        return True
    with np.errstate(invalid='ignore'):
        hi = np.maximum(np.max(v, axis=0), -np.min(v, axis=0))
        return bool(_all(hi < fast, axis=None))


def _below(v: np.ndarray, fast: np.ndarray) -> np.ndarray:
    """(n, 17): all three ``|v| < fast`` for v (n, 17, 3), fast (17, 1) (NaN fails), in
    blocks of rows whose temporaries stay in the cache."""
    n = v.shape[0]
    ok = np.empty(v.shape[:2], dtype=bool)
    rows = max(1, min(n, _GATE_BLOCK))
    u = np.empty((rows,) + v.shape[1:])
    c = np.empty(u.shape, dtype=bool)
    with np.errstate(invalid='ignore'):
        for a in range(0, n, rows):
            b = min(n, a + rows)
            ua, ca = u[:b - a], c[:b - a]
            np.abs(v[a:b], out=ua)
            np.less(ua, fast, out=ca)
            np.logical_and(ca[..., 0], ca[..., 1], out=ok[a:b])
            ok[a:b] &= ca[..., 2]
    return ok


def _items(v: np.ndarray) -> np.ndarray | None:
    """A float64 array (a, b, k) whose last axis is contiguous as a view (a, b) of items
    of k floats (so that a transposed copy moves whole rows), else None."""
    if v.dtype != np.float64 or v.ndim != 3 or v.strides[2] != 8:
        return None
    return v.view(np.dtype((np.void, 8 * v.shape[2])))[..., 0]


def _transpose_into(dst: np.ndarray, src: np.ndarray) -> None:
    """``dst[...] = src.transpose(1, 0, 2)``, by whole rows where both allow it (the
    same values, a few times faster than numpy's element loop for rows of 3 or 4)."""
    d, s_ = _items(dst), _items(src)
    if d is None or s_ is None:
        dst[...] = src.transpose(1, 0, 2)
    else:
        d[...] = s_.T


def _segment_major(v: np.ndarray) -> np.ndarray:
    """A block (n, 17, 3) as a new float64 (17, n, 3) array (always a copy)."""
    out = np.empty((v.shape[1], v.shape[0], v.shape[2]))
    _transpose_into(out, v)
    return out


def _mag_for_vqf(mag: np.ndarray) -> np.ndarray:
    """A block of magnetometer rows (n, 17, 3) segment-major (17, n, 3) for the filters,
    rows with a non-finite axis zeroed (no sample)."""
    out = _segment_major(mag)
    ok = finite3(out)
    if not ok.all():
        out[~ok] = 0.0
    return out


@dataclass
class FusionOutput:
    """quat6d/quat9d: (N, 17, 4) sensor orientation relative to ENU, NaN where invalid;
    valid: (N, 17) samples whose gyr and acc passed the gates (present segments); rest
    (N, 17): VQF's rest detection after each fed sample (only when given an array to fill;
    samples not fed: False)."""
    quat6d: np.ndarray
    quat9d: np.ndarray
    valid: np.ndarray
    rest: np.ndarray | None = None


@dataclass
class GatePlan:
    """What the gates decided for samples ``start .. stop-1`` of a recording (rows of the
    arrays are those samples): ``valid`` (n, 17) gyr and acc passed; ``feed`` (n, 17) the
    filter is updated (valid, or a held gyroscope rate); ``gyr_bad``/``acc_bad``/
    ``mag_bad`` (n, 17) rejected (present segments); ``inputs``: per segment with a
    rejected sample, its (gyr, acc) columns (n, 3) as fed (held rates, zero specific
    force; absent rows bridged with a held rate); ``resets``: (sample, segment) where a
    filter is re-initialised, in order (also before a sample, after the missing samples of
    a gap); ``ops``: per segment, what is done to its filter before a sample ``i``, in
    order: ``(i, None)`` re-initialise, ``(i, (rate (3,), c))`` c steps with the held rate
    (the missing samples of a gap before sample i; a re-initialisation at a rejected or
    absent sample i is also given as ``(i, None)``, that sample is not fed);
    ``absent`` (n, 17): missing samples of tracked segments (None: none)."""
    start: int
    stop: int
    valid: np.ndarray
    feed: np.ndarray
    gyr_bad: np.ndarray
    acc_bad: np.ndarray
    mag_bad: np.ndarray
    inputs: dict = field(default_factory=dict)
    resets: list = field(default_factory=list)
    ops: dict = field(default_factory=dict)
    absent: np.ndarray | None = None

    @property
    def rejected(self) -> bool:
        return bool(self.gyr_bad.any() or self.acc_bad.any())


class SegmentFusion:
    """17 VQF filters, one per segment, with batch and per-sample interfaces.

    rate: gyroscope/accelerometer sampling rate in Hz (take it from the data);
    mag_rate: magnetometer rate in Hz (defaults to ``rate``);
    params: optional VQF parameter overrides (see the vqf documentation);
    limits: the plausibility gates (:class:`.gates.GateLimits`; default: the base unit's
    default ranges).

    Counters (since construction or :meth:`reset`): ``counts`` (17, 9) rejected samples per
    segment and :data:`.gates.GATE_KEYS` reason, ``held`` (17,) samples propagated with a
    held rate (rejected or missing), ``missed`` (17,) missing samples of tracked segments
    (absent, or in a gap), ``resets`` (17,) re-initialisations; ``reset_now`` (17,):
    re-initialised at the last :meth:`update`; ``rejected``: (gyr_bad, acc_bad, mag_bad)
    (17,) of the last update, or None when nothing was rejected; ``absent_now`` (17,): the
    missing samples of tracked segments in the last update, or None.
    """

    BLOCK = 1024    # samples per block in batch mode

    def __init__(self, rate: float, mag_rate: float | None = None,
                 params: dict | None = None, limits: GateLimits | None = None) -> None:
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError(f'rate must be a positive number of Hz, got {rate!r}')
        self.rate = float(rate)
        self.mag_rate = float(mag_rate) if mag_rate else self.rate
        self.params = dict(params or {})
        self.limits = limits if limits is not None else GateLimits()
        self.hold = int(round(self.limits.hold_time * self.rate))
        # the compiled loop over the filters (None: the Python loop; .compiled)
        self.kernels = compiled.kernels
        self.reset()

    def reset(self) -> None:
        ts = 1.0 / self.rate
        self.filters = [VQF(ts, ts, 1.0 / self.mag_rate, **self.params) for _ in range(NSEG)]
        # per-sample path: inputs are copied into fixed buffers whose row views (made once)
        # go to the filters, with the bound methods looked up once
        self._buf = np.zeros((3, NSEG, 3))
        self._abs = np.zeros((3, NSEG, 3))
        self._fast = self.limits.fast
        self._lt = np.zeros((3, NSEG, 3), dtype=bool)
        self._lt_ga = self._lt[:2]          # gyr and acc below the fast thresholds
        self._lt_m = self._lt[2]
        self._rows = [(f.update, f.getQuat6D, f.getQuat9D, self._buf[0, s], self._buf[1, s],
                       self._buf[2, s]) for s, f in enumerate(self.filters)]
        self._feeds = [(f.update, self._buf[0, s], self._buf[1, s], self._buf[2, s])
                       for s, f in enumerate(self.filters)]
        self._get6 = [f.getQuat6D for f in self.filters]
        self._get9 = [f.getQuat9D for f in self.filters]
        self._ok = np.zeros((3, NSEG, 3), dtype=bool)
        self._nan = np.full((NSEG, 4), np.nan)
        self._pkey = b''            # the last pattern of present segments (_update_subset)
        self.counts = np.zeros((NSEG, len(GATE_KEYS)), dtype=np.int64)
        self.held = np.zeros(NSEG, dtype=np.int64)
        self.resets = np.zeros(NSEG, dtype=np.int64)
        self.missed = np.zeros(NSEG, dtype=np.int64)
        self._zero3 = np.zeros(3)
        self.reset_now = np.zeros(NSEG, dtype=bool)
        self._reset_flag = False
        self.rejected: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.absent_now: np.ndarray | None = None
        self._run = np.zeros(NSEG, dtype=np.int64)       # rejected gyr samples in a row
        self._in_run = False
        self._last = np.zeros((NSEG, 3))                 # last good rate per segment
        self._has_last = np.zeros(NSEG, dtype=bool)
        self._last_all = False
        # compiled: a clean sample whole in one call (the fixed arrays above, made once;
        # an extension built from an older source has no FusionKernel: the Python paths)
        make = getattr(self.kernels, 'FusionKernel', None)
        self._sample = None if make is None else make(
            self._buf, np.ascontiguousarray(self._fast, dtype=float), self._has_last,
            self._last, self._feeds, self._get6, self._get9).sample

    def _reinit(self, s: int) -> None:
        """Re-initialise segment s's filter; its gyroscope bias estimate is kept."""
        f = self.filters[s]
        bias, sigma = f.getBiasEstimate()
        f.resetState()
        f.setBiasEstimate(np.ascontiguousarray(bias, dtype=float), float(sigma))

    # ---------------------------------------------------------------- streaming
    def update(self, gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray,
               present: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One sample of all segments: gyr/acc/mag (17, 3), present (17,).

        Returns (quat6d (17, 4), quat9d (17, 4), valid (17,)).
        """
        sample = self._sample
        if sample is not None and not self._in_run:
            # compiled: a clean sample (every present segment below the fast thresholds,
            # no tracked segment missing) is done whole in C, the others fall through
            q6 = np.empty((NSEG, 4))
            q9 = np.empty((NSEG, 4))
            if sample(gyr, acc, mag, present, q6, q9) >= 0:
                if self._reset_flag:    # _clean_sample, inline
                    self.reset_now[:] = False
                    self._reset_flag = False
                self.rejected = self.absent_now = None
                self._pkey = b''        # the tracking state may have changed
                return q6, q9, present.copy()
        buf = self._buf
        buf[0] = gyr
        buf[1] = acc
        buf[2] = mag
        a = np.abs(buf, out=self._abs)
        lt = np.less(a, self._fast, out=self._lt)               # NaN: False
        if self._in_run:
            return self._update_checked(present, lt)
        if not _all(present):
            return self._update_subset(present, lt)
        if not _all(lt, axis=None):
            if not _all(self._lt_ga, axis=None):
                return self._update_checked(present, lt)
            # NaN rows are "no sample" (a slower magnetometer): zero for VQF; anything
            # else above the threshold is checked
            if _any(a[2] >= self._fast[2], axis=None):
                return self._update_checked(present, lt)
            buf[2][_any(np.isnan(a[2]), axis=1)] = 0.0    # whole rows, as in batch
        self._clean_sample()
        np.copyto(self._last, buf[0])
        if not self._last_all:
            self._has_last[:] = True
            self._last_all = True
            self._pkey = b''
        kern = self.kernels
        if kern is not None:            # the same calls in the same order, from C
            q6 = np.empty((NSEG, 4))
            q9 = np.empty((NSEG, 4))
            kern.feed(self._feeds, self._get6, self._get9, q6, q9)
            return q6, q9, present.copy()
        for upd, g, a, m in self._feeds:
            upd(g, a, m)
        return (np.array([get() for get in self._get6]),
                np.array([get() for get in self._get9]), present.copy())

    def rest_detected(self) -> np.ndarray:
        """(17,) VQF's rest detection of each filter after its last sample."""
        return np.array([f.getRestDetected() for f in self.filters], dtype=bool)

    def _clean_sample(self) -> None:
        """The fast paths' bookkeeping: no re-initialisation, rejection or absence at this
        sample."""
        if self._reset_flag:
            self.reset_now[:] = False
            self._reset_flag = False
        self.rejected = None
        self.absent_now = None

    def _update_subset(self, present: np.ndarray, lt: np.ndarray):
        """:meth:`update` when some segments are not present: if none of them is tracked
        (absent from the start or since a re-initialisation) and the present ones pass the
        gates, only the present segments' filters are touched (an absent segment costs
        nothing); otherwise the checked path."""
        key = present.tobytes()
        if key != self._pkey:           # a new pattern (or something else ran since)
            if _any(~present & self._has_last):        # a tracked segment is missing
                return self._update_checked(present, lt)
            idx = np.flatnonzero(present)
            self._pidx = idx
            self._pfeeds = [self._feeds[s] for s in idx]
            self._pget = [(int(s), self._get6[s], self._get9[s]) for s in idx]
            self._pabsent3 = np.broadcast_to(~present[None, :, None], lt.shape).copy()
            self._pcol = present[:, None].copy()
            np.logical_or(self._has_last, present, out=self._has_last)
            self._pkey = key
        ok = np.logical_or(lt, self._pabsent3, out=self._ok)
        if not _all(ok, axis=None):
            if not _all(ok[:2], axis=None):
                return self._update_checked(present, lt)
            a = self._abs
            if _any((a[2] >= self._fast[2]) & self._pcol, axis=None):
                return self._update_checked(present, lt)
            buf = self._buf
            buf[2][_any(np.isnan(a[2]), axis=1)] = 0.0    # whole rows, as in batch
        self._clean_sample()
        np.copyto(self._last, self._buf[0], where=self._pcol)
        for upd, g, a, m in self._pfeeds:
            upd(g, a, m)
        q6 = self._nan.copy()
        q9 = self._nan.copy()
        if len(self._pget) <= 4:
            for s, get6, get9 in self._pget:
                q6[s] = get6()
                q9[s] = get9()
        else:
            idx = self._pidx
            q6[idx] = np.array([get6() for _, get6, _ in self._pget])
            q9[idx] = np.array([get9() for _, _, get9 in self._pget])
        return q6, q9, present.copy()

    def _update_checked(self, present: np.ndarray, lt: np.ndarray):
        self._pkey = b''
        buf = self._buf
        ok = lt[..., 0] & lt[..., 1] & lt[..., 2]                # (3, 17)
        ok |= ~present                   # an absent segment's values are not looked at
        lim = self.limits
        bad = np.zeros((3, NSEG), dtype=bool)
        for k in range(3):
            if _all(ok[k]):
                continue
            idx = np.flatnonzero(~ok[k])
            code = lim.classify(k, buf[k, idx], idx)
            sel = present[idx] & (code > 0)
            np.add.at(self.counts, (idx[sel], 3 * k + code[sel] - 1), 1)
            bad[k, idx[sel]] = True
            if k == 2:                   # rejected, or NaN rows (no sample): none for VQF;
                # a row above the fast threshold that passed (a finite mag_physical) is used,
                # as in batch
                nan_row = np.isnan(buf[2, idx]).any(axis=1)
                buf[2, idx[(code > 0) | nan_row]] = 0.0
        gbad, abad, mbad = bad
        buf[1, abad] = 0.0               # VQF ignores a zero specific force
        good = present & ~gbad
        feed = present.copy()
        self.reset_now[:] = False
        self._reset_flag = False
        absent = ~present & self._has_last          # missing samples of tracked segments
        self.absent_now = absent if _any(absent) else None
        self._run[good] = 0
        self._last[good] = buf[0, good]
        self._has_last |= good
        for s in np.flatnonzero(gbad | absent):
            self._run[s] += 1
            r = self._run[s]
            if absent[s]:
                self.missed[s] += 1
            if r <= self.hold and self._has_last[s] and self.limits.bridge == 'hold':
                buf[0, s] = self._last[s]
                if absent[s]:                       # gyroscope only
                    buf[1, s] = 0.0
                    buf[2, s] = 0.0
                    feed[s] = True
                self.held[s] += 1
            else:
                feed[s] = False
                if r == self.hold + 1:
                    self._reset(s)
        self._in_run = bool(self._run.any())
        valid = good & ~abad
        self.rejected = (gbad, abad, mbad) if (gbad.any() or abad.any() or mbad.any()) \
            else None
        q6 = np.full((NSEG, 4), np.nan)
        q9 = np.full((NSEG, 4), np.nan)
        rows = self._rows
        for s in np.flatnonzero(feed):
            upd, get6, get9, g, a, m = rows[s]
            upd(g, a, m)
            if valid[s]:
                q6[s] = get6()
                if not mbad[s]:
                    q9[s] = get9()
        return q6, q9, valid

    @property
    def was_reset(self) -> bool:
        """A filter was re-initialised at the last :meth:`update` (``reset_now``)."""
        return self._reset_flag

    def _reset(self, s: int) -> None:
        self._reinit(s)
        self.resets[s] += 1
        self.reset_now[s] = True
        self._reset_flag = True
        self._has_last[s] = False
        self._last_all = False
        self._pkey = b''

    def missing(self, k: int) -> np.ndarray:
        """k whole samples that never came (a gap in the time stamps), before the next
        :meth:`update`: missing samples of every tracked segment (see the module). Only the
        first ``hold + 1`` can change anything. Returns the segments re-initialised (17,)."""
        reset = np.zeros(NSEG, dtype=bool)
        self._pkey = b''
        bridge = self.limits.bridge == 'hold'
        zero = self._zero3
        for _ in range(min(int(k), self.hold + 1)):
            tracked = np.flatnonzero(self._has_last)
            if not len(tracked):
                break
            for s in tracked:
                self.missed[s] += 1
                self._run[s] += 1
                if self._run[s] <= self.hold:
                    if bridge:
                        self.filters[s].update(self._last[s], zero, zero)
                        self.held[s] += 1
                else:
                    self._reset(s)
                    reset[s] = True
        self._in_run = bool(self._run.any())
        return reset

    def _apply_ops(self, s: int, ol: list, q: int, before: int) -> int:
        """Apply segment s's ops ``ol[q:]`` of the samples before ``before``; returns the
        index of the next op."""
        f = self.filters[s]
        zero = self._zero3
        while q < len(ol) and ol[q][0] < before:
            op = ol[q][1]
            if op is None:
                self._reinit(s)
            else:
                rate, c = op
                for _ in range(c):
                    f.update(rate, zero, zero)
            q += 1
        return q

    def set_bias(self, segment: int, bias: np.ndarray, sigma: float) -> None:
        """Set a segment's gyroscope bias estimate (rad/s) and its uncertainty (rad/s)."""
        self.filters[segment].setBiasEstimate(np.ascontiguousarray(bias, dtype=float),
                                              float(sigma))

    def bias(self) -> np.ndarray:
        return np.array([f.getBiasEstimate()[0] for f in self.filters])

    # ---------------------------------------------------------------- batch
    def plan(self, gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray, present: np.ndarray,
             start: int = 0, stop: int | None = None,
             gaps: np.ndarray | None = None) -> GatePlan:
        """The gates for samples ``start .. stop-1`` (N, 17, 3), as :meth:`update` would
        decide them sample by sample; advances the counters and run state as it does.
        ``gaps`` (N,): whole samples missing before each sample (as :meth:`missing`)."""
        stop = gyr.shape[0] if stop is None else stop
        self._pkey = b''
        g, a, m = gyr[start:stop], acc[start:stop], mag[start:stop]
        p = np.asarray(present[start:stop], dtype=bool)
        n = g.shape[0]
        gap = None
        if gaps is not None and np.any(gaps[start:stop] > 0):
            gap = np.asarray(gaps[start:stop], dtype=np.int64)
        lim = self.limits
        bad = np.zeros((3, n, NSEG), dtype=bool)
        for k, v in enumerate((g, a, m)):
            if _all_below(v, lim.fast[k]):
                continue
            ok = _below(v, lim.fast[k])
            if _all(ok, axis=None):
                continue
            ii, ss = np.nonzero(~ok)
            code = lim.classify(k, v[ii, ss], ss)
            sel = p[ii, ss] & (code > 0)
            np.add.at(self.counts, (ss[sel], 3 * k + code[sel] - 1), 1)
            bad[k, ii[sel], ss[sel]] = True
        gbad, abad, mbad = bad
        good = p & ~gbad
        valid = good & ~abad
        feed = p.copy()
        plan = GatePlan(start, stop, valid, feed, gbad, abad, mbad)
        slow = (gbad | abad | ~p).any(0) if gap is None else np.ones(NSEG, dtype=bool)
        gap_rows = np.flatnonzero(gap) if gap is not None else np.zeros(0, dtype=np.int64)
        for s in np.flatnonzero(slow):
            self._plan_segment(plan, s, g, a, good, gap, gap_rows)
        # the other segments: the run ends at their last good sample
        rest = ~slow & good.any(0)
        if rest.any():
            last_good = n - 1 - np.argmax(good[::-1], axis=0)
            idx = np.flatnonzero(rest)
            self._run[idx] = 0
            self._has_last[idx] = True
            self._last[idx] = g[last_good[idx], idx]
        self._in_run = bool(self._run.any())
        self._last_all = bool(self._has_last.all())
        plan.resets.sort()
        return plan

    def _plan_segment(self, plan: GatePlan, s: int, g: np.ndarray, a: np.ndarray,
                      good: np.ndarray, gap: np.ndarray | None, gap_rows: np.ndarray) -> None:
        """:meth:`plan` for one segment with rejected, absent or missing samples: the
        events (rejected gyr or absent samples, gaps) in order, as :meth:`update` and
        :meth:`missing` meet them (rows between two events are good)."""
        start, feed, gbad, abad = plan.start, plan.feed, plan.gyr_bad, plan.acc_bad
        n = g.shape[0]
        hold = self.limits.bridge == 'hold'
        gs, ab = gbad[:, s], abad[:, s]
        gd = good[:, s]
        good_idx = np.flatnonzero(gd)
        ev = np.flatnonzero(~gd)                 # rejected gyr or absent
        if len(gap_rows):
            ev = np.union1d(ev, gap_rows)
        gc = ac = None
        if gs.any() or ab.any():
            gc = np.array(g[:, s], dtype=float)
            ac = np.array(a[:, s], dtype=float)
            ac[ab] = 0.0
        ops: list = []
        run, has, last = int(self._run[s]), bool(self._has_last[s]), self._last[s].copy()
        prev = -1
        e = 0
        while e < len(ev):
            i = int(ev[e])
            e += 1
            if i - 1 > prev:                    # good samples since the last event
                run, has, last = 0, True, g[i - 1, s].astype(float)
            prev = i
            if not has and not gs[i]:
                # untracked: nothing counts until the next good or rejected-gyr sample
                j = np.searchsorted(good_idx, i)
                nxt = good_idx[j] if j < len(good_idx) else n
                if gd[i]:
                    run, has, last = 0, True, g[i, s].astype(float)
                    continue
                nb = np.flatnonzero(gs[i:nxt])
                stop_at = i + int(nb[0]) if len(nb) else nxt
                # skip the events before stop_at (absent samples, gaps: they do not count)
                e = int(np.searchsorted(ev, stop_at))
                prev = stop_at - 1
                continue
            if gap is not None and gap[i] > 0 and has:     # missing samples before i
                c = 0
                for _ in range(min(int(gap[i]), self.hold + 1)):
                    self.missed[s] += 1
                    run += 1
                    if run <= self.hold:
                        if hold:
                            c += 1
                            self.held[s] += 1
                    else:
                        if c:
                            ops.append((start + i, (last.copy(), c)))
                            c = 0
                        ops.append((start + i, None))
                        plan.resets.append((start + i, int(s)))
                        self.resets[s] += 1
                        has = False
                        break
                if c:
                    ops.append((start + i, (last.copy(), c)))
            if gd[i]:
                run, has, last = 0, True, g[i, s].astype(float)
                continue
            absent = not gs[i]
            if absent and not has:
                continue
            run += 1
            if absent:
                self.missed[s] += 1
                if plan.absent is None:
                    plan.absent = np.zeros((n, NSEG), dtype=bool)
                plan.absent[i, s] = True
            if run <= self.hold and has and hold:
                if gc is None:
                    gc = np.array(g[:, s], dtype=float)
                    ac = np.array(a[:, s], dtype=float)
                    ac[ab] = 0.0
                gc[i] = last
                if absent:
                    ac[i] = 0.0
                    feed[i, s] = True
                self.held[s] += 1
            else:
                feed[i, s] = False
                if run == self.hold + 1:
                    ops.append((start + i, None))
                    plan.resets.append((start + i, int(s)))
                    self.resets[s] += 1
                    has = False
        if n - 1 > prev and n > 0:
            run, has, last = 0, True, g[n - 1, s].astype(float)
        self._run[s], self._has_last[s], self._last[s] = run, has, last
        if gc is not None:
            plan.inputs[int(s)] = (gc, ac)
        if ops:
            plan.ops[int(s)] = ops

    def batch(self, gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray, present: np.ndarray,
              stop: int | None = None, start: int = 0,
              out: FusionOutput | None = None, plan: GatePlan | None = None) -> FusionOutput:
        """Samples ``start .. stop-1`` of a whole recording (N, 17, 3) through the filters.

        The filters keep their state, so a recording can be processed in consecutive
        pieces (this is how bias updates at the initial-pose instant are applied at the
        same sample as in streaming). ``out`` is filled in place when given (rows
        ``start .. stop-1`` completely: NaN where a sample is not valid); ``plan``: the
        gates (:meth:`plan`) of a range that contains this one, when the caller has them
        (else they are planned here).
        """
        n = gyr.shape[0]
        stop = n if stop is None else stop
        if out is None:
            out = FusionOutput(np.full((n, NSEG, 4), np.nan), np.full((n, NSEG, 4), np.nan),
                               np.zeros((n, NSEG), dtype=bool))
        if plan is None:
            plan = self.plan(gyr, acc, mag, present, start, stop)
        o = plan.start
        valid = plan.valid[start - o:stop - o]
        feed = plan.feed[start - o:stop - o]
        out.valid[start:stop] = valid
        # what is done to a filter before a sample (re-initialisations, held-rate steps of
        # a gap), from sample ``start`` on
        ops = {s: ol for s, ol in plan.ops.items()}
        ptr = {s: bisect_left(ol, start, key=_row) for s, ol in ops.items()}
        pres = np.asarray(present, dtype=bool)
        # Blocks of BLOCK samples, all segments per block: inputs and outputs of a block
        # stay in the cache (the filters keep their state, so this equals one whole run).
        # A block's inputs are copied once, transposed, into segment-major (17, block, 3)
        # arrays, whose rows per segment are contiguous views for the filters (one
        # sequential copy instead of a strided gather per segment and input); each
        # segment's output goes to a contiguous (17, block, 4) buffer first, which is then
        # copied (transposed) into the (N, 17, 4) outputs at once.
        buf = np.empty((2, NSEG, min(self.BLOCK, max(stop - start, 1)), 4))
        rbuf = None if out.rest is None else np.zeros((NSEG, buf.shape[2]), dtype=bool)
        for a0 in range(start, stop, self.BLOCK):
            b0 = min(stop, a0 + self.BLOCK)
            nb = b0 - a0
            blk = slice(a0, b0)
            gt = _segment_major(gyr[blk])
            at = _segment_major(acc[blk])
            m = _mag_for_vqf(mag[blk])
            mb = plan.mag_bad[a0 - o:b0 - o].T
            if mb.any():
                m[mb] = 0.0
            vb = feed[a0 - start:b0 - start]
            held = (vb & ~pres[blk]).T          # absent samples bridged: gyroscope only
            if held.any():
                m[held] = 0.0
            full = _all(vb, axis=0)             # segments fed at every sample
            for s in range(NSEG):
                ol = ops.get(s)
                cuts = ()
                if ol is not None:
                    q = ptr[s]
                    cuts = [r - a0 for r, _ in ol[q:bisect_left(ol, b0, lo=q, key=_row)]]
                if full[s] and not cuts:
                    runs = ((0, nb),)
                else:       # contiguous runs of fed samples, in order, cut where ops are
                    v = vb[:, s]
                    buf[:, s, :nb] = np.nan
                    edges = np.flatnonzero(np.diff(np.concatenate([[0], v.astype(np.int8),
                                                                   [0]])))
                    runs = _cut(zip(edges[::2], edges[1::2]), cuts)
                f = self.filters[s]
                cols = plan.inputs.get(s)
                for a, b in runs:
                    if ol is not None:
                        ptr[s] = self._apply_ops(s, ol, ptr[s], a0 + a + 1)
                    if cols is None:
                        gs = gt[s, a:b]
                        as_ = at[s, a:b]
                    else:
                        gs = np.ascontiguousarray(cols[0][a0 + a - o:a0 + b - o])
                        as_ = np.ascontiguousarray(cols[1][a0 + a - o:a0 + b - o])
                    r = f.updateBatch(gs, as_, m[s, a:b])
                    buf[0, s, a:b] = r['quat6D']
                    buf[1, s, a:b] = r['quat9D']
                    if rbuf is not None:
                        rbuf[s, a:b] = r['restDetected']
                if ol is not None:
                    ptr[s] = self._apply_ops(s, ol, ptr[s], b0)
            _transpose_into(out.quat6d[blk], buf[0, :, :nb])
            _transpose_into(out.quat9d[blk], buf[1, :, :nb])
            if rbuf is not None:
                out.rest[blk] = rbuf[:, :nb].T
                rbuf[:] = False
            hidden = vb & ~valid[a0 - start:b0 - start]        # fed, but not valid
            if hidden.any():
                out.quat6d[blk][hidden] = np.nan
                out.quat9d[blk][hidden] = np.nan
            if mb.any():
                out.quat9d[blk][mb.T] = np.nan
        return out
