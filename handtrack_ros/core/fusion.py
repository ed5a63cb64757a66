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
* the output rows (6D and 9D) of a sample with a rejected gyr or acc, or of a segment not
  present, are NaN and ``valid`` is False (a segment not present leaves its filter alone).

Batch (:meth:`SegmentFusion.batch`, gates planned by :meth:`SegmentFusion.plan`) and
streaming (:meth:`SegmentFusion.update`) drive the same C++ filters with the same samples
in the same order, so they give identical numbers.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from vqf import VQF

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


def _mag_for_vqf(mag: np.ndarray) -> np.ndarray:
    out = np.array(mag, dtype=float)
    ok = finite3(out)
    if not ok.all():
        out[~ok] = 0.0
    return out


@dataclass
class FusionOutput:
    """quat6d/quat9d: (N, 17, 4) sensor orientation relative to ENU, NaN where invalid;
    valid: (N, 17) samples whose gyr and acc passed the gates (present segments)."""
    quat6d: np.ndarray
    quat9d: np.ndarray
    valid: np.ndarray


@dataclass
class GatePlan:
    """What the gates decided for samples ``start .. stop-1`` of a recording (rows of the
    arrays are those samples): ``valid`` (n, 17) gyr and acc passed; ``feed`` (n, 17) the
    filter is updated (valid, or a held gyroscope rate); ``gyr_bad``/``acc_bad``/
    ``mag_bad`` (n, 17) rejected (present segments); ``inputs``: per segment with a
    rejected sample, its (gyr, acc) columns (n, 3) as fed (held rates, zero specific
    force); ``resets``: (sample, segment) where a filter is re-initialised, in order."""
    start: int
    stop: int
    valid: np.ndarray
    feed: np.ndarray
    gyr_bad: np.ndarray
    acc_bad: np.ndarray
    mag_bad: np.ndarray
    inputs: dict = field(default_factory=dict)
    resets: list = field(default_factory=list)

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
    held rate, ``resets`` (17,) re-initialisations; ``reset_now`` (17,): re-initialised at
    the last :meth:`update`; ``rejected``: (gyr_bad, acc_bad, mag_bad) (17,) of the last
    update, or None when nothing was rejected.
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
        self.counts = np.zeros((NSEG, len(GATE_KEYS)), dtype=np.int64)
        self.held = np.zeros(NSEG, dtype=np.int64)
        self.resets = np.zeros(NSEG, dtype=np.int64)
        self.reset_now = np.zeros(NSEG, dtype=bool)
        self._reset_flag = False
        self.rejected: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._run = np.zeros(NSEG, dtype=np.int64)       # rejected gyr samples in a row
        self._in_run = False
        self._last = np.zeros((NSEG, 3))                 # last good rate per segment
        self._has_last = np.zeros(NSEG, dtype=bool)
        self._last_all = False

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
        buf = self._buf
        buf[0] = gyr
        buf[1] = acc
        buf[2] = mag
        a = np.abs(buf, out=self._abs)
        lt = np.less(a, self._fast, out=self._lt)               # NaN: False
        if self._in_run or not (_all(self._lt_ga, axis=None) and _all(present)):
            return self._update_checked(present, lt)
        if not _all(self._lt_m, axis=None):
            # NaN rows are "no sample" (a slower magnetometer): zero for VQF; anything
            # else above the threshold is checked
            if _any(a[2] >= self._fast[2], axis=None):
                return self._update_checked(present, lt)
            buf[2][_any(np.isnan(a[2]), axis=1)] = 0.0    # whole rows, as in batch
        if self._reset_flag:
            self.reset_now[:] = False
            self._reset_flag = False
        self.rejected = None
        np.copyto(self._last, buf[0])
        if not self._last_all:
            self._has_last[:] = True
            self._last_all = True
        rows = self._rows
        q6 = np.empty((NSEG, 4))
        q9 = np.empty((NSEG, 4))
        for s in range(NSEG):
            upd, get6, get9, g, a, m = rows[s]
            upd(g, a, m)
            q6[s] = get6()
            q9[s] = get9()
        return q6, q9, present.copy()

    def _update_checked(self, present: np.ndarray, lt: np.ndarray):
        buf = self._buf
        ok = lt[..., 0] & lt[..., 1] & lt[..., 2]                # (3, 17)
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
            if k == 2:
                buf[2, idx] = 0.0        # rejected, or NaN rows (no sample): none for VQF
        gbad, abad, mbad = bad
        buf[1, abad] = 0.0               # VQF ignores a zero specific force
        good = present & ~gbad
        feed = present.copy()
        self.reset_now[:] = False
        self._reset_flag = False
        self._run[good] = 0
        self._last[good] = buf[0, good]
        self._has_last |= good
        for s in np.flatnonzero(gbad):
            self._run[s] += 1
            r = self._run[s]
            if r <= self.hold and self._has_last[s] and self.limits.bridge == 'hold':
                buf[0, s] = self._last[s]
                self.held[s] += 1
            else:
                feed[s] = False
                if r == self.hold + 1:
                    self._reinit(s)
                    self.resets[s] += 1
                    self.reset_now[s] = True
                    self._reset_flag = True
                    self._has_last[s] = False
                    self._last_all = False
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

    def set_bias(self, segment: int, bias: np.ndarray, sigma: float) -> None:
        """Set a segment's gyroscope bias estimate (rad/s) and its uncertainty (rad/s)."""
        self.filters[segment].setBiasEstimate(np.ascontiguousarray(bias, dtype=float),
                                              float(sigma))

    def bias(self) -> np.ndarray:
        return np.array([f.getBiasEstimate()[0] for f in self.filters])

    # ---------------------------------------------------------------- batch
    def plan(self, gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray, present: np.ndarray,
             start: int = 0, stop: int | None = None) -> GatePlan:
        """The gates for samples ``start .. stop-1`` (N, 17, 3), as :meth:`update` would
        decide them sample by sample; advances the counters and run state as it does."""
        stop = gyr.shape[0] if stop is None else stop
        g, a, m = gyr[start:stop], acc[start:stop], mag[start:stop]
        p = np.asarray(present[start:stop], dtype=bool)
        n = g.shape[0]
        lim = self.limits
        bad = np.zeros((3, n, NSEG), dtype=bool)
        for k, v in enumerate((g, a, m)):
            with np.errstate(invalid='ignore'):
                ok = np.abs(v) < lim.fast[k]
            ok = ok[..., 0] & ok[..., 1] & ok[..., 2]
            if ok.all():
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
        hold = self.limits.bridge == 'hold'
        for s in np.flatnonzero((gbad | abad).any(0)):
            gc = np.array(g[:, s], dtype=float)
            ac = np.array(a[:, s], dtype=float)
            ac[abad[:, s]] = 0.0
            good_idx = np.flatnonzero(good[:, s])
            run, has, last = int(self._run[s]), bool(self._has_last[s]), self._last[s].copy()
            prev = -1
            for i in np.flatnonzero(gbad[:, s]):
                j = np.searchsorted(good_idx, i) - 1
                if j >= 0 and good_idx[j] > prev:           # a good sample since the last
                    run, has, last = 0, True, g[good_idx[j], s].astype(float)
                run += 1
                if run <= self.hold and has and hold:
                    gc[i] = last
                    self.held[s] += 1
                else:
                    feed[i, s] = False
                    if run == self.hold + 1:
                        plan.resets.append((start + int(i), int(s)))
                        self.resets[s] += 1
                        has = False
                prev = i
            if len(good_idx) and good_idx[-1] > prev:
                run, has, last = 0, True, g[good_idx[-1], s].astype(float)
            self._run[s], self._has_last[s], self._last[s] = run, has, last
            plan.inputs[int(s)] = (gc, ac)
        # segments without a rejected gyr sample: the run ends at their last good sample
        rest = ~gbad.any(0) & good.any(0)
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
        resets = {s: [i for i, s_ in plan.resets if s_ == s and start <= i < stop]
                  for s in {s_ for _, s_ in plan.resets}}
        ptr = dict.fromkeys(resets, 0)
        # Blocks of BLOCK samples, all segments per block: inputs and outputs of a block
        # stay in the cache (the filters keep their state, so this equals one whole run);
        # each segment's output goes to a contiguous (17, block, 4) buffer first, which
        # is then copied (transposed) into the (N, 17, 4) outputs at once.
        buf = np.empty((2, NSEG, min(self.BLOCK, max(stop - start, 1)), 4))
        for a0 in range(start, stop, self.BLOCK):
            b0 = min(stop, a0 + self.BLOCK)
            nb = b0 - a0
            blk = slice(a0, b0)
            m = _mag_for_vqf(mag[blk])
            mb = plan.mag_bad[a0 - o:b0 - o]
            if mb.any():
                m[mb] = 0.0
            vb = feed[a0 - start:b0 - start]
            for s in range(NSEG):
                v = vb[:, s]
                if v.all():
                    runs = ((0, nb),)
                else:       # contiguous runs of fed samples, in order
                    buf[:, s, :nb] = np.nan
                    edges = np.flatnonzero(np.diff(np.concatenate([[0], v.astype(np.int8),
                                                                   [0]])))
                    runs = zip(edges[::2], edges[1::2])
                f = self.filters[s]
                cols = plan.inputs.get(s)
                rs = resets.get(s)
                for a, b in runs:
                    while rs is not None and ptr[s] < len(rs) and rs[ptr[s]] < a0 + a:
                        self._reinit(s)
                        ptr[s] += 1
                    if cols is None:
                        gs = np.ascontiguousarray(gyr[a0 + a:a0 + b, s], dtype=float)
                        as_ = np.ascontiguousarray(acc[a0 + a:a0 + b, s], dtype=float)
                    else:
                        gs = np.ascontiguousarray(cols[0][a0 + a - o:a0 + b - o])
                        as_ = np.ascontiguousarray(cols[1][a0 + a - o:a0 + b - o])
                    r = f.updateBatch(gs, as_, np.ascontiguousarray(m[a:b, s]))
                    buf[0, s, a:b] = r['quat6D']
                    buf[1, s, a:b] = r['quat9D']
                while rs is not None and ptr[s] < len(rs) and rs[ptr[s]] < b0:
                    self._reinit(s)
                    ptr[s] += 1
            q6 = buf[0, :, :nb].transpose(1, 0, 2)
            q9 = buf[1, :, :nb].transpose(1, 0, 2)
            out.quat6d[blk] = q6
            out.quat9d[blk] = q9
            hidden = vb & ~valid[a0 - start:b0 - start]        # fed, but not valid
            if hidden.any():
                out.quat6d[blk][hidden] = np.nan
                out.quat9d[blk][hidden] = np.nan
            if mb.any():
                out.quat9d[blk][mb] = np.nan
        return out
