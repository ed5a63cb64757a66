"""Plausibility gates before fusion: which IMU samples may enter a segment's filter.

Each sensor of each segment (gyroscope, accelerometer, magnetometer) is checked per sample
against limits from the sensors' full-scale ranges and from physics; a sample that fails
has one reason per sensor, in this order:

* ``nonfinite``: NaN or inf in an axis (for the magnetometer a row with a NaN is "no
  sample": the magnetometer is slower than gyr/acc; only inf counts there);
* ``range``: a value no sensor of that range can report (an axis beyond ``overrange`` times
  the full scale, a garbled reading) or beyond what a hand can do (|gyr| above
  ``gyr_physical``; ``acc_physical``/``mag_physical`` are off by default, their ranges are
  the limit);
* ``saturated``: an axis at or beyond ``saturation`` times the full scale: the sensor clipped
  and the true value is unknown.

The limits are plain numbers in SI units (rad/s, m/s^2, T), one per segment or one for
all; :meth:`GateLimits.from_full_scale` takes the base unit's ranges in the units of its
configuration (g, deg/s, uT). With a calibration ``y = M (u - b)`` the check is made on the
uncalibrated value ``u = M^-1 y + b`` (what the sensor reported, where it clips); pass
``raw={'gyr': (M^-1 (17, 3, 3), b (17, 3)), ...}`` for that (:func:`raw_from_matrices`).

The per-sample path first compares every axis with one threshold per segment and sensor
(``fast``), below which no reason can apply (four numpy calls for all 17 segments); only
the rows above it are classified (:meth:`GateLimits.classify`), with elementwise arithmetic
only, so that batch and streaming give the same reasons.

What the filters do with a rejected sample (hold, re-initialisation) is in
:mod:`.fusion`; counters are named by :data:`GATE_KEYS` (``<sensor>_<reason>``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any, Mapping

import numpy as np

from .model import SEGMENTS

__all__ = ['SENSORS', 'REASONS', 'GATE_KEYS', 'GateError', 'GateLimits', 'GateDiagnostics',
           'raw_from_matrices', 'gate_counts_dict']

SENSORS = ('gyr', 'acc', 'mag')
REASONS = ('nonfinite', 'range', 'saturated')
GATE_KEYS = tuple(f'{s}_{r}' for s in SENSORS for r in REASONS)
NSEG = len(SEGMENTS)
GRAVITY = 9.80665
DEG = math.pi / 180.0
OK, NONFINITE, RANGE, SATURATED = 0, 1, 2, 3


class GateError(ValueError):
    """Gate limits that are not positive numbers (or not one per segment)."""


def _per_segment(name: str, v: Any) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape not in ((), (NSEG,)) or not np.all(a > 0):
        raise GateError(f'GateLimits.{name}: expected a positive number or {NSEG} of them, '
                        f'got {v!r}')
    return np.broadcast_to(a, (NSEG,)).copy()


@dataclass(eq=False)
class GateLimits:
    """Per-segment limits (scalars or (17,) arrays, SI units) and the run policy.

    hold_time: s, the longest run of rejected gyroscope samples that is bridged (the filter
    propagates with the segment's last good rate); a longer run re-initialises the filter
    (see :mod:`.fusion`). ``bridge='skip'`` leaves the filter alone for those samples
    instead of holding the rate.
    """
    gyr_full_scale: Any = 2000.0 * DEG            # rad/s (base unit default: +-2000 dps)
    acc_full_scale: Any = 16.0 * GRAVITY          # m/s^2 (+-16 g)
    mag_full_scale: Any = 1300e-6                 # T (+-1300 uT)
    gyr_physical: Any = 3000.0 * DEG              # rad/s: no finger turns faster
    acc_physical: Any = math.inf
    mag_physical: Any = math.inf
    saturation: float = 0.99       # an axis at this fraction of full scale is clipped
    overrange: float = 1.25        # beyond this fraction no sensor reading is possible
    hold_time: float = 0.05        # s
    bridge: str = 'hold'           # 'hold' | 'skip'
    raw: Mapping[str, tuple] | None = None
    full: np.ndarray = field(init=False, repr=False)
    phys: np.ndarray = field(init=False, repr=False)
    fast: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not (0.0 < self.saturation <= 1.0 < self.overrange):
            raise GateError('GateLimits: need 0 < saturation <= 1 < overrange, got '
                            f'{self.saturation!r}, {self.overrange!r}')
        if not (math.isfinite(self.hold_time) and self.hold_time >= 0):
            raise GateError(f'GateLimits.hold_time: expected >= 0 s, got {self.hold_time!r}')
        if self.bridge not in ('hold', 'skip'):
            raise GateError(f"GateLimits.bridge: 'hold' or 'skip', got {self.bridge!r}")
        self.full = np.stack([_per_segment(f'{s}_full_scale', getattr(self, f'{s}_full_scale'))
                              for s in SENSORS])                                     # (3, 17)
        self.phys = np.stack([_per_segment(f'{s}_physical', getattr(self, f'{s}_physical'))
                              for s in SENSORS])
        self._raw = []
        fast = np.minimum(self.saturation * self.full, self.phys / math.sqrt(3.0))
        for k, s in enumerate(SENSORS):
            r = (self.raw or {}).get(s)
            if r is None:
                self._raw.append(None)
                continue
            minv = np.asarray(r[0], dtype=float).reshape(NSEG, 3, 3)
            b = np.asarray(r[1], dtype=float).reshape(NSEG, 3)
            self._raw.append((minv, b))
            # |u_i| <= sum_j |M^-1_ij| max|y| + |b_i|: below this max|y| no axis clips
            gain = np.abs(minv).sum(-1).max(-1)
            head = (self.saturation * self.full[k] - np.abs(b).max(-1)) / gain
            fast[k] = np.minimum(fast[k], np.maximum(head, 0.0))
        self.fast = fast[..., None]                                             # (3, 17, 1)

    @classmethod
    def from_full_scale(cls, acc_g: float = 16.0, gyr_dps: float = 2000.0,
                        mag_ut: float = 1300.0, **kw) -> 'GateLimits':
        """Limits from the base unit's ranges (the driver's ``FullScale``: +-g, +-deg/s,
        +-uT); other fields as keywords."""
        return cls(gyr_full_scale=float(gyr_dps) * DEG, acc_full_scale=float(acc_g) * GRAVITY,
                   mag_full_scale=float(mag_ut) * 1e-6, **kw)

    def classify(self, k: int, v: np.ndarray, seg: np.ndarray) -> np.ndarray:
        """Reason codes (m,) (0 ok, 1 nonfinite, 2 range, 3 saturated) of sensor k's values
        v (m, 3) of segments ``seg`` (m,). Elementwise arithmetic only (same bits for any m).
        """
        v = np.asarray(v, dtype=float)
        seg = np.asarray(seg, dtype=int)
        with np.errstate(over='ignore', invalid='ignore'):
            fin = np.isfinite(v)
            fin = fin[:, 0] & fin[:, 1] & fin[:, 2]
            raw = self._raw[k]
            if raw is None:
                u = np.abs(v)
            else:
                minv, b = raw[0][seg], raw[1][seg]
                u = np.abs(minv[:, :, 0] * v[:, 0:1] + minv[:, :, 1] * v[:, 1:2]
                           + minv[:, :, 2] * v[:, 2:3] + b)
            amax = np.maximum(np.maximum(u[:, 0], u[:, 1]), u[:, 2])
            norm = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
            full = self.full[k, seg]
            rng = ~(amax <= self.overrange * full) | (norm > self.phys[k, seg])
            sat = amax >= self.saturation * full
        code = np.where(sat, SATURATED, OK)
        code = np.where(rng, RANGE, code)
        code = np.where(fin, code, NONFINITE)
        if k == 2:                  # a magnetometer row with a NaN: no sample there
            code = np.where(np.isnan(v).any(-1), OK, code)
        return code.astype(np.int8)


def raw_from_matrices(calibration: Mapping[str, tuple[np.ndarray, np.ndarray]] | None
                      ) -> dict | None:
    """``{'gyr': (M (17, 3, 3), b (17, 3)), ...}`` of a calibration ``y = M (u - b)`` ->
    the ``raw`` argument of :class:`GateLimits` (M inverted); None or identity -> None."""
    if not calibration:
        return None
    out = {}
    for s, (m, b) in calibration.items():
        m = np.asarray(m, dtype=float).reshape(NSEG, 3, 3)
        b = np.asarray(b, dtype=float).reshape(NSEG, 3)
        if np.array_equal(m, np.broadcast_to(np.eye(3), m.shape)) and not b.any():
            continue
        out[s] = (np.linalg.inv(m), b)
    return out or None


def gate_counts_dict(counts: np.ndarray) -> dict[str, dict[str, int]]:
    """(17, 9) counters -> {segment: {key: n}} for the segments and keys that are non-zero."""
    out: dict[str, dict[str, int]] = {}
    for s in np.flatnonzero(counts.any(1)):
        out[SEGMENTS[s]] = {GATE_KEYS[i]: int(counts[s, i]) for i in np.flatnonzero(counts[s])}
    return out


class GateDiagnostics:
    """Key/values of the gates for a /diagnostics status, and the segments with rejected
    samples since the previous call (the last diagnostics period).

    ``__call__(counts (17, 9), resets (17,), pending (17,), missed (17,) = None)`` ->
    (values, message or None) (``missed``: samples of tracked segments that never came);
    message names the segments (and reasons) that rejected samples in this period, or
    that await re-anchoring by the next initial pose.
    """

    def __init__(self) -> None:
        self._prev = np.zeros((NSEG, len(GATE_KEYS)), dtype=np.int64)
        self._prev_resets = np.zeros(NSEG, dtype=np.int64)

    def __call__(self, counts: np.ndarray, resets: np.ndarray, pending: np.ndarray,
                 missed: np.ndarray | None = None) -> tuple[dict[str, Any], str | None]:
        counts = np.asarray(counts, dtype=np.int64)
        resets = np.asarray(resets, dtype=np.int64)
        new = counts - self._prev
        new_resets = resets - self._prev_resets
        self._prev = counts.copy()
        self._prev_resets = resets.copy()
        values: dict[str, Any] = {'rejected_samples_total': int(counts.sum()),
                                  'rejected_samples_window': int(new.sum()),
                                  'filter_resets_total': int(resets.sum())}
        if missed is not None:
            values['missed_samples_total'] = int(np.asarray(missed).sum())
        for k, key in enumerate(GATE_KEYS):
            values[f'rejected_total.{key}'] = int(counts[:, k].sum())
        for s in np.flatnonzero(counts.any(1) | (resets > 0)):
            values[f'rejected.{SEGMENTS[s]}'] = ' '.join(
                f'{GATE_KEYS[i]}={int(counts[s, i])}' for i in np.flatnonzero(counts[s])) \
                + (f' resets={int(resets[s])}' if resets[s] else '')
        waiting = [SEGMENTS[s] for s in np.flatnonzero(pending)]
        values['awaiting_initial_pose'] = ' '.join(waiting) or 'none'
        parts = []
        for s in np.flatnonzero(new.any(1) | (new_resets > 0)):
            why = ', '.join(f'{GATE_KEYS[i]} {int(new[s, i])}' for i in np.flatnonzero(new[s]))
            if new_resets[s]:
                why += (', ' if why else '') + 'filter re-initialised'
            parts.append(f'{SEGMENTS[s]} ({why})')
        msg = ('rejected samples: ' + '; '.join(parts)) if parts else None
        if waiting:
            tail = 'invalid until the next initial pose: ' + ', '.join(waiting)
            msg = tail if msg is None else f'{msg}; {tail}'
        return values, msg
