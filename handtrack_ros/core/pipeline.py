"""Methods B, M1, M2 (Figure 6) and M3 as one pipeline with switches, batch and streaming.

Two stages, each with a batch (whole recording, vectorised over time) and a streaming
(one sample) interface that give identical numbers:

* :class:`FusionStage` — per-segment VQF (Eqs. (17)/(18)), the initial-pose detector and
  the gyroscope bias from the initial pose (Section 2.4.2);
* :class:`SolverStage` — heading alignment at the initial pose (Section 2.4.2), relative
  orientations and joint constraints (Section 2.4.3), fingertips by dual-quaternion
  kinematics (Section 2.4.4).

=======  ==========  =====================  ================  ===========
method   fusion      initial-pose alignment  gyro bias from IP  constraints
=======  ==========  =====================  ================  ===========
B        9D, Eq. 17  no                     yes (see below)   no
M1       9D, Eq. 17  yes                    yes               yes
M2       6D, Eq. 18  yes                    yes               yes
M3       6D, Eq. 18  yes                    yes               yes, plus the heading
                                                                correction of :mod:`.m3`
=======  ==========  =====================  ================  ===========

The fusion stage always runs the filters with the magnetometer; VQF's 6D output does not
depend on it (see :mod:`.fusion`), so every method can be selected at any time from one set
of filters. One deviation from Figure 6 follows: the gyroscope bias from the initial pose is
given to the filters that B reads too. B stays the paper's baseline in what makes it one (no
alignment, no constraints); with 9D fusion the bias matters little because the magnetometer
corrects heading drift, and VQF estimates the bias at rest by itself anyway.

:class:`HandTracker` chains both stages per sample; :func:`run_batch` runs a whole record.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import compiled
from .alignment import (AlignmentParams, InitialPoseDetector, IpaEvent, apply_heading,
                        detect_batch, heading_offsets)
from .constraints import JointConstraintTable
from .fusion import FusionOutput, SegmentFusion, finite3
from .gates import GateLimits
from .kinematics import (JOINT_CHILD, JOINT_PARENT, LEVEL_ORDER, LEVEL_SLICES, ROT_FORMS,
                         ROT_Y_FORMS, SLOT_SEGMENT, Kinematics, outer4, qmul_c, qmul_hinge_c,
                         quadratic_forms)
from .m3 import HeadingCorrector, M3Params, mounting_calibration
from .model import SEG_INDEX, SEGMENTS, HandModel
from .quaternion import IDENTITY, qconj, qmul
from .session import ImuStreams

__all__ = ['METHODS', 'MethodSpec', 'FusionStage', 'SolverStage', 'HandTracker',
           'TrackResult', 'FusionBatch', 'run_batch']

NSEG = len(SEGMENTS)
FOREARM = SEG_INDEX['forearm']
HAND = SEG_INDEX['hand']
_SLOT_PARENT = JOINT_PARENT[LEVEL_ORDER]
_SLOT_CHILD = JOINT_CHILD[LEVEL_ORDER]
_any = np.logical_or.reduce          # ndarray.any() without its Python wrapper
_NONE = bytes(NSEG)                  # the bytes of a (17,) bool array with none set
_all = np.logical_and.reduce
_SMALL_N = 4        # up to this many samples _solve uses the forms with fewer numpy calls
_CONJ_COL = np.array([1.0, -1.0, -1.0, -1.0])[:, None, None]
# qz(z) ⊗ qx(x) = (cz cx, cz sx, sz sx, sz cx): which of (c, s) of z and of x per component
_ZX_Z = np.array([0, 0, 1, 1])
_ZX_X = np.array([0, 1, 1, 0])
# Eqs. (20)-(22): phi_z = atan2(2(q0 q3 - q1 q2), q0^2 - q1^2 + q2^2 - q3^2),
# phi_x = asin(2(q0 q1 + q2 q3)), phi_y = atan2(2(q0 q2 - q1 q3), q0^2 - q1^2 - q2^2 + q3^2)
_EULER_FORMS = quadratic_forms([
    [(0, 3, 2.0), (1, 2, -2.0)], [(0, 0, 1.0), (1, 1, -1.0), (2, 2, 1.0), (3, 3, -1.0)],
    [(0, 1, 2.0), (2, 3, 2.0)],
    [(0, 2, 2.0), (1, 3, -2.0)], [(0, 0, 1.0), (1, 1, -1.0), (2, 2, -1.0), (3, 3, 1.0)]])


@dataclass(frozen=True)
class MethodSpec:
    name: str
    fusion: str        # '9d' | '6d' | 'm3' (6D with M3's heading correction)
    align: bool
    constrain: bool


METHODS: dict[str, MethodSpec] = {
    'B': MethodSpec('B', '9d', False, False),
    'M1': MethodSpec('M1', '9d', True, True),
    'M2': MethodSpec('M2', '6d', True, True),
    'M3': MethodSpec('M3', 'm3', True, True),
}


def method_spec(name: str) -> MethodSpec:
    try:
        return METHODS[name.upper()]
    except KeyError:
        raise ValueError(f'unknown method {name!r} (known: {", ".join(METHODS)})') from None


# ====================================================================== fusion stage

@dataclass
class FusionBatch:
    """Output of :meth:`FusionStage.batch`: fused orientations, completed initial poses,
    and (when M3 ran) the M3-corrected 6D orientations (N, 17, 4). ``m3_from``: the sample
    M3 started at (rows before it NaN); ``m3_late``: (event, M3's orientations (17, 4) of
    its initial pose) when M3 started after that initial pose (for the solver's
    alignment, :meth:`SolverStage.on_m3_start`), else None."""
    out: FusionOutput
    events: list[IpaEvent]
    quat_m3: np.ndarray | None = None
    m3_from: int = 0
    m3_late: tuple[IpaEvent, np.ndarray] | None = None


@dataclass
class Alignment:
    """Initial-pose alignment: heading corrections (17,) and the WCS constant c
    (``G_q_WCS = G_q_forearm_ipa ⊗ c``).

    Derived per-sample constants: ``cos``/``sin`` of the half heading angles (17, 1) and the
    matrix ``wcs_right`` (4, 4) with ``q ⊗ c = wcs_right @ q``."""
    delta: np.ndarray
    wcs: np.ndarray

    def __post_init__(self) -> None:
        half = 0.5 * np.asarray(self.delta, dtype=float)
        self.cos_col = np.cos(half)[:, None]
        self.sin_col = np.sin(half)[:, None]
        cw, cx, cy, cz = np.asarray(self.wcs, dtype=float)
        self.wcs_right = np.array([[cw, -cx, -cy, -cz], [cx, cw, cz, -cy],
                                   [cy, -cz, cw, cx], [cz, cy, -cx, cw]])


def initial_alignment(q: np.ndarray, expected: np.ndarray, segments: np.ndarray) -> Alignment:
    """Section 2.4.2 from the orientations q (17, 4) at the initial-pose sample."""
    delta = heading_offsets(q, expected, segments & np.isfinite(q[:, 0]))
    qa = apply_heading(delta, q)
    if np.isfinite(qa[FOREARM, 0]):
        c = qmul(qconj(qa[FOREARM]), qa[HAND])
    else:
        c = IDENTITY.copy()
    return Alignment(delta, c)


def _right_matrices(c: np.ndarray) -> np.ndarray:
    """(17, 4, 4) matrices R with ``q ⊗ c = R @ q`` per segment."""
    w, x, y, z = np.moveaxis(np.asarray(c, dtype=float), -1, 0)
    return np.stack([np.stack([w, -x, -y, -z], -1), np.stack([x, w, z, -y], -1),
                     np.stack([y, -z, w, x], -1), np.stack([z, y, -x, w], -1)], -2)


def chain_headings(corr: np.ndarray) -> np.ndarray:
    """Per-joint relative heading corrections (..., 16) -> per-segment headings (..., 17),
    accumulated from the forearm along the kinematic chain, one level of joints at a time
    (the wrist, then levels 1-3 of the fingers: parents come first)."""
    c = corr[..., LEVEL_ORDER]                  # slot order: each level a slice
    s1, s2, s3 = LEVEL_SLICES
    c[..., s1] += c[..., 0:1]
    c[..., s2] += c[..., s1]
    c[..., s3] += c[..., s2]
    h = np.zeros(corr.shape[:-1] + (NSEG,))
    h[..., SLOT_SEGMENT] = c
    return h


_ZPERM = np.array([3, 2, 1, 0])
_ZSIGN = np.array([-1.0, -1.0, 1.0, 1.0])


def rotate_heading(c: np.ndarray, s: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``qz(h) ⊗ q`` from ``c, s = cos(h/2), sin(h/2)`` (..., 17, 1) and q (..., 17, 4):
    ``(c w - s z, c x - s y, c y + s x, c z + s w)`` in four numpy calls for any size, so
    a streaming frame and a batch give the same bits."""
    return c * q + s * (q[..., _ZPERM] * _ZSIGN)


_CHAIN_H = chain_headings(np.eye(16))          # (16, 17): h = corr @ _CHAIN_H
_ZP = np.zeros((4, 4))                          # P q = q[_ZPERM] * _ZSIGN
_ZP[np.arange(4), _ZPERM] = _ZSIGN
_add_reduce = np.add.reduce


def rotate_heading_by(h: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``qz(h) ⊗ q`` for headings h (..., 17)."""
    half = 0.5 * h[..., None]
    return rotate_heading(np.cos(half), np.sin(half), q)


class FusionStage:
    """Per-segment fusion plus the initial-pose detector (bias at the initial pose), and
    M3's heading correction (:mod:`.m3`), which needs the raw rates and so lives here: it
    replaces the magnetometer's heading correction by one from the joint constraints and
    gives a third set of orientations, ``q_m3 = qz(h) ⊗ q6 ⊗ c`` with per-segment
    headings h accumulated along the chain and the segment mounting c: the calibration of
    the initial pose (:func:`.m3.mounting_calibration`; identity if switched off in
    M3Params) turned by the heading part of the misalignment M3 finds, renewed after each
    informative window (``m3=False`` switches M3 off).

    ``m3_from``: the sample (index from the first one) from which M3 runs (0: from the
    start; None: not yet, :meth:`start_m3` starts it at the next sample, :meth:`stop_m3`
    stops it). M3 started before an initial pose starts at it, as from the start (it
    remembers the rates from ``m3_from`` on); started after one, it starts at that sample
    from what the last initial pose kept (its event, 6D orientations and specific forces:
    the mounting calibration and the corrector's start are computed then), with no heading
    correction yet (the 6D filters' drift since that initial pose is not known to it). The
    solver then needs the M3 orientations of that initial pose for its alignment:
    ``m3_late`` (event, (17, 4)) on the sample of such a start, else None. Until M3 runs,
    ``update`` gives no M3 orientations (None) and :meth:`batch` NaN rows; the batch path
    with the same ``m3_from`` gives the numbers of streaming (``test/test_m3_standby.py``).

``ipa_window``: (t_start, t_end) of a known initial pose in session time, which then
    replaces detection (the event fires at the last sample with t <= t_end).

    Faults (``gate_limits``: the plausibility gates of :mod:`.gates`, see :mod:`.fusion`):
    a segment whose filter was re-initialised after a long run of rejected samples has no
    heading any more; its outputs (6D, 9D, M3; ``valid``) stay invalid until the next
    initial pose re-anchors it (``pending``). The detector is armed for that when the
    reset happens (if no initial pose is armed or due), and again after an initial pose
    that did not re-anchor every pending segment. The initial pose then aligns every
    segment, as one requested by :meth:`request_alignment` does. Counters:
    ``gate_counts`` (17, 9) per segment and :data:`.gates.GATE_KEYS` reason, ``resets``
    (17,), ``held`` (17,) samples bridged with a held rate, ``reanchored`` (17,).
    The fingertips are given in the frame of the forearm (the WCS), so a forearm sample that
    is rejected, or a forearm awaiting re-anchoring, invalidates the hand's outputs too
    (except at an initial-pose sample, which needs the hand): no fingertip is then valid;
    a rejected forearm magnetometer sample, the hand's 9D output.
    (A forearm that is not present from the start, or since its re-initialisation, keeps
    the solver's fallback, the WCS on the hand; a missing sample of a tracked forearm
    invalidates the hand as a rejected one does.)

    Missing data: a tracked segment's samples that are not present, and whole samples that
    never came (a step of the time stamps t of more than 1.5 sample periods: k =
    round(dt * rate) - 1 samples missing for every segment, applied to the fusion before
    the sample; the detector and M3 see the real samples only), count in the same runs as
    rejected gyroscope samples (:mod:`.fusion`): a short gap is bridged, a longer one
    re-initialises the segment, pending as above. ``missed`` (17,) counts them.
    """

    def __init__(self, model: HandModel, rate: float, mag_rate: float | None = None,
                 params: AlignmentParams | None = None, vqf_params: dict | None = None,
                 required: np.ndarray | None = None, neutral_check: bool = True,
                 ipa_window: tuple[float, float] | None = None, m3: bool = True,
                 m3_params: M3Params | None = None,
                 gate_limits: GateLimits | None = None, m3_from: int | None = 0) -> None:
        self.model = model
        self.rate = float(rate)
        self.params = params or AlignmentParams()
        self.fusion = SegmentFusion(rate, mag_rate, vqf_params, gate_limits)
        self.pending = np.zeros(NSEG, dtype=bool)      # re-initialised, not re-anchored
        self.reanchored = np.zeros(NSEG, dtype=np.int64)
        expected = model.initial_pose_relative() if neutral_check else None
        self.expected = model.initial_pose_relative()
        self.detector = InitialPoseDetector(rate, self.params, required, expected)
        self.ipa_window = ipa_window
        self._k = 0
        self._win_sum = np.zeros((NSEG, 3))
        self._win_n = np.zeros(NSEG)
        self._win_start = -1
        self._win_done = False
        self.m3 = HeadingCorrector(model, rate, m3_params) if m3 else None
        if m3_from is not None and m3_from < 0:
            raise ValueError(f'm3_from: expected a sample index >= 0, got {m3_from}')
        self._m3_from = m3_from if m3 else None     # M3 runs from this sample (None: not)
        self._pose: tuple[IpaEvent, np.ndarray, np.ndarray] | None = None  # last initial pose
        self.m3_late: tuple[IpaEvent, np.ndarray] | None = None
        self.alignment: Alignment | None = None
        self.mount = np.tile(IDENTITY, (NSEG, 1))     # M3's mounting calibration c
        self._mount_right = _right_matrices(self.mount)
        self._m3_form_mount: np.ndarray | None = None  # mount of _m3_form
        self._m3_key = b''                              # corrections of _m3_cs
        self._t_prev: float | None = None             # time of the last sample
        self.kernels = compiled.kernels                 # None: the numpy forms

    @property
    def _m3_chain(self) -> bool:
        """M3 runs (its chain corrector takes VQF's rest flags)."""
        return self.m3 is not None

    @property
    def m3_running(self) -> bool:
        """M3 is started (it may still wait for an initial pose: ``m3.active``)."""
        return self._m3_from is not None and self._k >= self._m3_from

    @property
    def m3_from(self) -> int | None:
        """The sample M3 runs from (None: not started)."""
        return self._m3_from

    def start_m3(self) -> None:
        """Start M3 at the next sample (see the class); no change if it is started."""
        if self.m3 is None:
            raise ValueError('start_m3: this fusion stage was built with m3=False')
        if self._m3_from is None:
            self._m3_from = self._k

    def stop_m3(self) -> None:
        """Stop M3 (no M3 orientations from the next sample on; a new start begins
        afresh)."""
        if self._m3_from is not None:
            self._m3_from = None
            self.m3.reset()
        self.m3_late = None

    def request_alignment(self) -> None:
        """Re-arm the initial-pose detection (e.g. from a Trigger service)."""
        self.ipa_window = None
        self.detector.arm()

    @property
    def gate_counts(self) -> np.ndarray:
        """(17, 9) rejected samples per segment and :data:`.gates.GATE_KEYS` reason."""
        return self.fusion.counts

    @property
    def resets(self) -> np.ndarray:
        """(17,) filter re-initialisations after a long run of rejected samples."""
        return self.fusion.resets

    @property
    def held(self) -> np.ndarray:
        """(17,) samples bridged with the segment's last good rate."""
        return self.fusion.held

    @property
    def missed(self) -> np.ndarray:
        """(17,) missing samples of tracked segments (not present, or in a gap of the
        time stamps; see :mod:`.fusion`)."""
        return self.fusion.missed

    def _gap(self, t: float) -> int:
        """Whole samples missing before a sample at time t (a step of more than 1.5
        sample periods after the last one)."""
        tp = self._t_prev
        self._t_prev = t
        if tp is None:
            return 0
        dt = t - tp
        if dt > 1.5 / self.rate:
            return int(np.rint(dt * self.rate)) - 1
        return 0

    def _gaps(self, t: np.ndarray) -> np.ndarray | None:
        """:meth:`_gap` of every sample (N,) (None: no gap)."""
        t = np.asarray(t, dtype=float)
        if not len(t):
            return None
        prev = np.concatenate([[np.nan if self._t_prev is None else self._t_prev], t[:-1]])
        self._t_prev = float(t[-1])
        dt = t - prev
        with np.errstate(invalid='ignore'):
            big = dt > 1.5 / self.rate
        if not big.any():
            return None
        gaps = np.zeros(len(t), dtype=np.int64)
        gaps[big] = np.rint(dt[big] * self.rate).astype(np.int64) - 1
        return gaps

    def _rearm(self) -> None:
        """A segment awaits re-anchoring: arm the detector unless an initial pose is armed
        or the known window is still to come."""
        if self.ipa_window is not None:
            if not self._win_done:
                return
            self.ipa_window = None
        if not self.detector.armed:
            self.detector.arm()

    def _reanchor(self, ev: IpaEvent, q6: np.ndarray) -> None:
        """At an initial pose: the pending segments in it with an orientation there are
        re-anchored (aligned with the others from now on)."""
        clear = self.pending & ev.segments & np.isfinite(q6[:, 0])
        self.reanchored += clear
        self.pending &= ~clear

    @property
    def aligning(self) -> bool:
        return self.detector.armed if self.ipa_window is None else not self._win_done

    def _apply(self, ev: IpaEvent) -> None:
        for s in np.flatnonzero(ev.segments):
            self.fusion.set_bias(s, ev.bias[s], self.params.bias_sigma)

    def _m3_late_start(self) -> None:
        """M3 started after the last initial pose: calibrate from what it kept; the solver
        aligns M3 with its orientations there (no heading correction: ``qa ⊗ c``, what M3
        gives at an initial pose)."""
        ev, q6, acc = self._pose
        self._m3_start(ev, q6, acc)
        self.m3_late = (ev, self._heading_mounted(np.zeros(_CHAIN_H.shape[0]), q6))

    def _m3_start(self, ev: IpaEvent, q6: np.ndarray, acc: np.ndarray) -> None:
        self.alignment = al = initial_alignment(q6, self.expected, ev.segments)
        if self.m3 is not None:
            qa = rotate_heading(al.cos_col, al.sin_col, q6)
            p = self.m3.p
            cal: dict = {}
            if p.mounting_calibration:
                up = (self.model.sign * np.array([1.0, 0.0, 0.0])
                      if p.hand_tilt_from_gravity else None)
                self.mount = mounting_calibration(
                    qa, self.expected, ev.segments, acc, up, p.flat_tolerance, p.hand_tilt,
                    p.pose_sd, p.mount_sd, p.rest_tilt_sd, p.pose_sd_cmc, p.flat_prior,
                    p.exact_pose_prior, cal, p.pose_given)
            else:
                self.mount = np.tile(IDENTITY, (NSEG, 1))
            self._mount_right = _right_matrices(self.mount)
            # the wrist's parent frame: the forearm IMU turned so that it is the calibrated
            # hand frame at the initial pose (as the solver's alignment of the M3
            # orientations makes it), not the hand IMU's own frame
            seg = qmul(qa, self.mount)
            wcs = (qmul(qconj(seg[FOREARM]), seg[HAND]) if np.isfinite(seg[FOREARM, 0])
                   else al.wcs)
            self.m3.on_initial_pose(qa, wcs, self.mount, cal.get('p_pose', 1.0))

    def _heading_mounted(self, corr: np.ndarray, q6: np.ndarray) -> np.ndarray:
        """``qz(h) ⊗ q6 ⊗ c`` of one frame (17, 4), h = :func:`chain_headings` of the
        joint corrections corr (16,): the chain as one product with its (16, 17) matrix
        (when corr is finite), and per segment one bilinear form of (cos, sin)(h/2) and
        q6 (the batch path's :func:`rotate_heading_by` and :meth:`_mounted`, within
        rounding)."""
        if self._m3_form_mount is not self.mount:
            self._m3_form_mount = self.mount
            # q ⊗ c = R q; qz(h) ⊗ q = cos q + sin P q: form rows (cos: R^T, sin: (R P)^T)
            r = self._mount_right
            self._m3_form = np.concatenate([r.transpose(0, 2, 1),
                                            (r @ _ZP).transpose(0, 2, 1)], axis=1)
            self._m3_form_c = np.ascontiguousarray(self._m3_form)      # the kernel's copy
        key = corr.tobytes()            # constant within an M3 window
        if key != self._m3_key:
            self._m3_key = key
            h = corr @ _CHAIN_H
            if not -np.inf < _add_reduce(h) < np.inf:      # NaN: keep it to its own chain
                h = chain_headings(corr)
            half = h * 0.5
            self._m3_cs = cs = np.empty((NSEG, 2))
            np.cos(half, out=cs[:, 0])
            np.sin(half, out=cs[:, 1])
        cs = self._m3_cs
        kern = self.kernels
        if kern is not None:
            out = np.empty((NSEG, 4))
            kern.heading_mounted(cs, np.ascontiguousarray(q6, dtype=np.float64),
                                 self._m3_form_c, out)
            return out
        return ((cs[:, :, None] * q6[:, None, :]).reshape(NSEG, 1, 8)
                @ self._m3_form).reshape(NSEG, 4)

    def _aligned(self, al: Alignment, q: np.ndarray) -> np.ndarray:
        """:func:`rotate_heading` of one frame (17, 4) by the alignment's headings (the
        compiled kernel does the same operations: the same bits)."""
        kern = self.kernels
        if kern is None:
            return rotate_heading(al.cos_col, al.sin_col, q)
        out = np.empty((NSEG, 4))
        kern.rotate_heading(al.cos_col, al.sin_col, np.ascontiguousarray(q, dtype=np.float64),
                            out, NSEG)
        return out

    def _mounted(self, q: np.ndarray) -> np.ndarray:
        """``q ⊗ c`` for orientations (..., 17, 4) (one matrix product per segment)."""
        return np.einsum('sij,...sj->...si', self._mount_right, q)

    # ---------------------------------------------------------------- streaming
    def update(self, t: float, gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray,
               present: np.ndarray):
        """One sample. Returns (q6, q9, q_m3 (17, 4) each, valid (17,), event or None);
        q_m3 is None when M3 is off."""
        tp = self._t_prev
        if tp is None or t - tp > 1.5 / self.rate:       # the first sample, or a gap
            gap = self._gap(t)
            if gap > 0:         # whole samples missing: the fusion sees them as absent
                lost = self.fusion.missing(gap)
                if lost.any():
                    self.pending |= lost
                    self._rearm()
        else:
            self._t_prev = t
        q6, q9, valid = self.fusion.update(gyr, acc, mag, present)
        rej = self.fusion.rejected
        if rej is not None:     # the detector and M3 see NaN for a rejected sample
            gyr = np.where(rej[0][:, None], np.nan, gyr)
            acc = np.where(rej[1][:, None], np.nan, acc)
        if self.fusion.was_reset:
            self.pending |= self.fusion.reset_now
            self._rearm()
        k = self._k
        self._k += 1
        ev = None
        if self.ipa_window is not None:
            if not self._win_done:
                t0, t1 = self.ipa_window
                if t >= t0 and t <= t1:
                    if self._win_start < 0:
                        self._win_start = k
                    self._win_sum += np.where(valid[:, None], gyr, 0.0)
                    self._win_n += valid
                if t <= t1 < t + 1.0 / self.rate - 1e-12 and self._win_start >= 0:
                    ev = _window_event(k, self._win_start, self._win_sum, self._win_n,
                                       self.params)
                    self._win_done = True
        elif self.detector.armed:
            ev = self.detector.update(k, gyr, acc, valid)
        if self.pending.tobytes() != _NONE:     # _any(pending) at a twentieth of its cost
            if ev is not None:
                self._reanchor(ev, q6)
                if _any(self.pending):
                    self._rearm()
            p = self.pending
            q6 = np.where(p[:, None], np.nan, q6)
            q9 = np.where(p[:, None], np.nan, q9)
            valid = valid & ~p
        m3_on = self._m3_from is not None and k >= self._m3_from
        if ev is not None:
            ev.t = t
            self._apply(ev)
            self._pose = (ev, q6.copy(), np.array(acc, dtype=float))
            if m3_on:
                self._m3_start(ev, q6, acc)
        q3 = None
        if self.m3_late is not None:
            self.m3_late = None
        if m3_on:
            if (k == self._m3_from and ev is None and self._pose is not None
                    and not self.m3.active):
                self._m3_late_start()       # started after an initial pose: from it
            if self.m3.active:
                al = self.alignment
                rest = (self.fusion.rest_detected() & valid if self.m3.chain is not None
                        else None)
                corr = self.m3.update(self._aligned(al, q6), gyr, acc, valid, rest)
                if self.m3.sample_mount is not self.mount:
                    self.mount = self.m3.sample_mount
                    self._mount_right = _right_matrices(self.mount)
                q3 = self._heading_mounted(corr, q6)
            else:
                self.m3.track(gyr, valid)
                q3 = q6
        miss = self.fusion.absent_now
        fa_miss = miss is not None and miss[FOREARM]
        if (rej is not None or self.pending[FOREARM] or fa_miss) and ev is None:
            if (self.pending[FOREARM] or fa_miss
                    or rej[0][FOREARM] or rej[1][FOREARM]):
                q6[HAND] = np.nan       # no forearm frame: no hand in it (see the class)
                q9[HAND] = np.nan
                if q3 is not None:
                    q3[HAND] = np.nan
                valid[HAND] = False
            elif rej is not None and rej[2][FOREARM]:
                q9[HAND] = np.nan
        return q6, q9, q3, valid, ev

    # ---------------------------------------------------------------- batch
    def batch(self, imu: ImuStreams) -> FusionBatch:
        """Whole recording: the first initial pose, and those that re-anchor segments
        re-initialised after a fault (see the class), exactly as :meth:`update` finds
        them sample by sample."""
        g, a, m, p = imu.gyr, imu.acc, imu.mag, imu.present
        n = len(imu)
        plan = self.fusion.plan(g, a, m, p, gaps=self._gaps(imu.t))
        valid = plan.valid
        if plan.rejected:       # the detector and M3 see NaN for a rejected sample
            g = np.where(plan.gyr_bad[..., None], np.nan, g)
            a = np.where(plan.acc_bad[..., None], np.nan, a)
        resets = plan.resets
        # every row is written by the runs below (NaN where not valid)
        out = FusionOutput(np.empty((n, NSEG, 4)), np.empty((n, NSEG, 4)),
                           np.zeros((n, NSEG), dtype=bool),
                           np.zeros((n, NSEG), dtype=bool) if self._m3_chain else None)
        events: list[IpaEvent] = []
        since = np.full(NSEG, -1)       # pending segments: from which sample
        hidden: list[tuple[int, int, int]] = []     # (segment, first, stop) not anchored
        window = self.ipa_window is not None and not self._win_done
        armed = self.detector.armed and self.ipa_window is None
        arm_at = 0
        pos = 0
        ri = 0
        while True:
            ev = None
            if window:
                ev = self._window_batch(imu.t, g, valid)
            elif armed:
                ev = detect_batch(g, a, valid, self.rate, self.params, self.detector.required,
                                  self.detector.expected, arm_at=arm_at)
            elif ri < len(resets):      # disarmed: the next reset arms the detector
                arm_at = resets[ri][0]
                armed = True
                self.ipa_window = None
                continue
            if ev is None:
                break
            k = ev.index
            ev.t = float(imu.t[k])
            self.fusion.batch(g, a, m, p, start=pos, stop=k + 1, out=out, plan=plan)
            pos = k + 1
            while ri < len(resets) and resets[ri][0] <= k:
                r, s_ = resets[ri]
                if since[s_] < 0:
                    since[s_] = r
                ri += 1
            self.pending = since >= 0
            was = self.pending.copy()
            self._reanchor(ev, out.quat6d[k])
            for s_ in np.flatnonzero(was & ~self.pending):
                hidden.append((s_, since[s_], k))
                since[s_] = -1
            self._apply(ev)
            events.append(ev)
            if window:
                window = False
                self._win_done = True
            armed = bool(self.pending.any())
            if armed:
                self.ipa_window = None
            arm_at = k + 1
        self.fusion.batch(g, a, m, p, start=pos, stop=n, out=out, plan=plan)
        for r, s_ in resets[ri:]:
            if since[s_] < 0:
                since[s_] = r
        self.pending = since >= 0
        for s_ in np.flatnonzero(self.pending):
            hidden.append((s_, since[s_], n))
        for s_, r0, r1 in hidden:
            out.quat6d[r0:r1, s_] = np.nan
            out.quat9d[r0:r1, s_] = np.nan
            out.valid[r0:r1, s_] = False
        if self.ipa_window is None:     # (an armed detector starts counting afresh)
            self.detector.arm()
            self.detector.armed = armed
        self._k = n
        q3 = None
        s0 = self._m3_from
        late = None
        if events:
            ev_ = events[-1]
            self._pose = (ev_, out.quat6d[ev_.index].copy(), np.array(a[ev_.index]))
        if self.m3 is not None and s0 is not None and s0 < n:
            q3 = out.quat6d.copy()
            q3[:s0] = np.nan                    # M3 not started yet
            ends = [ev.index for ev in events[1:]] + [n]
            for ev, end in zip(events, ends):
                if end <= s0:           # this initial pose's span ends before M3 starts
                    continue
                k = ev.index
                self._m3_start(ev, out.quat6d[k], a[k])
                k1 = max(k, s0)         # M3's first sample in this span
                if k1 > k:              # started after this initial pose (see the class)
                    late = (ev, self._heading_mounted(np.zeros(_CHAIN_H.shape[0]),
                                                      out.quat6d[k]))
                al = self.alignment
                # the rates M3 remembers are those from its start on: the rows from s0
                qa = rotate_heading(al.cos_col, al.sin_col, out.quat6d[s0:end])
                mounts: list = []
                rest = (out.rest[s0:end] & out.valid[s0:end] if out.rest is not None
                        else None)
                corr = self.m3.batch(qa, g[s0:end], a[s0:end], out.valid[s0:end],
                                     start=k1 - s0, mounts=mounts, rest=rest)
                q3[k1:end] = rotate_heading_by(chain_headings(corr), out.quat6d[k1:end])
                r_ends = [r for r, _ in mounts[1:]] + [end - k1]
                for (r0, mount), r1 in zip(mounts, r_ends):
                    self.mount = mount
                    self._mount_right = _right_matrices(mount)
                    q3[k1 + r0:k1 + r1] = self._mounted(q3[k1 + r0:k1 + r1])
        drop = plan.gyr_bad[:, FOREARM] | plan.acc_bad[:, FOREARM]
        if plan.absent is not None:     # a tracked forearm's missing sample (bridged)
            drop |= plan.absent[:, FOREARM]
        for s_, r0, r1 in hidden:
            if s_ == FOREARM:
                drop[r0:r1] = True
        if drop.any():          # no forearm frame: no hand in it (see the class)
            for ev in events:
                drop[ev.index] = False
            for q in (out.quat6d, out.quat9d) + ((q3,) if q3 is not None else ()):
                q[drop, HAND] = np.nan
            out.valid[drop, HAND] = False
        drop9 = plan.mag_bad[:, FOREARM] & ~drop
        if drop9.any():
            for ev in events:
                drop9[ev.index] = False
            out.quat9d[drop9, HAND] = np.nan
        return FusionBatch(out, events, q3, s0 or 0, late)

    def _window_batch(self, t: np.ndarray, g: np.ndarray, valid: np.ndarray
                      ) -> IpaEvent | None:
        """The event of the known initial-pose window (as :meth:`update` fires it)."""
        t0, t1 = self.ipa_window
        idx = np.flatnonzero((t >= t0) & (t <= t1))
        if not len(idx):
            return None
        k = int(idx[-1])
        if k + 1 < len(t) and t[k + 1] <= t1:
            return None
        total = np.zeros((NSEG, 3))
        cnt = np.zeros(NSEG)
        for i in idx:
            total += np.where(valid[i][:, None], g[i], 0.0)
            cnt += valid[i]
        return _window_event(k, int(idx[0]), total, cnt, self.params)


def _window_event(k: int, start: int, total: np.ndarray, cnt: np.ndarray,
                  p: AlignmentParams) -> IpaEvent:
    n = k - start + 1
    ok = cnt >= p.min_fraction * n
    bias = np.full((NSEG, 3), np.nan)
    bias[ok] = total[ok] / cnt[ok, None]
    return IpaEvent(index=k, start=start, bias=bias, segments=ok)


# ====================================================================== solver stage

@dataclass
class TrackResult:
    """Per-sample output (leading axis N in batch, absent in streaming).

    fingertips: (N, 5, 3) WCS, m, NaN where the finger is invalid; valid: (N, 5);
    joint_angles: (N, 23) rad in DOF_NAMES order (NaN where unknown);
    poses: (N, 17, 8) segment dual quaternions in the WCS; aligned: (N,) initial pose done.
    """
    fingertips: np.ndarray
    valid: np.ndarray
    joint_angles: np.ndarray
    poses: np.ndarray
    aligned: np.ndarray
    method: str = ''


def _as_slice(idx: np.ndarray):
    """A run of consecutive indices as a slice (views instead of gathers), else the array."""
    idx = np.asarray(idx, dtype=int)
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class _SlotTable:
    """The joint constraint table in the solver's slot order (:data:`LEVEL_ORDER`): which
    slots have the x / y Euler axis as a DoF (z is one everywhere), their clamping bounds,
    and where each of the 23 DoF comes from in ``concat(ez (16), ex, ey)``."""

    def __init__(self, table: JointConstraintTable) -> None:
        mask = table.mask[LEVEL_ORDER] > 0
        if not mask[:, 0].all():
            raise ValueError('every joint needs flexion (z) as a DoF')
        xs = np.flatnonzero(mask[:, 1])
        ys = np.flatnonzero(mask[:, 2])
        self.xs, self.ys = _as_slice(xs), _as_slice(ys)
        lo, hi = table.lo[LEVEL_ORDER], table.hi[LEVEL_ORDER]
        nx, ny = len(xs), len(ys)
        self.neul = 16 + nx + ny
        self.ex = slice(16, 16 + nx)                 # rows of phi_x / phi_y in eul
        self.ey = slice(16 + nx, 16 + nx + ny)
        self.lo = np.concatenate([lo[:, 0], lo[xs, 1], lo[ys, 2]])[:, None]
        self.hi = np.concatenate([hi[:, 0], hi[xs, 1], hi[ys, 2]])[:, None]
        slot_of_joint = np.argsort(LEVEL_ORDER)
        where = []
        for flat in table.dof_index:
            j, ax = divmod(int(flat), 3)
            sl = int(slot_of_joint[j])
            where.append(sl if ax == 0 else
                         16 + int(np.flatnonzero(xs == sl)[0]) if ax == 1 else
                         16 + len(xs) + int(np.flatnonzero(ys == sl)[0]))
        self.dof_index = table.dof_index
        self.dof_from_slots = np.array(where)
        tail = np.arange(LEVEL_SLICES[1].start, 16)
        # levels 2 and 3 are hinges (z only): the chain can use the cheaper product
        self.hinge_tail = not (mask[tail, 1].any() or mask[tail, 2].any())


class SolverStage:
    """Alignment, joint constraints and kinematics for one hand model."""

    CHUNK = 1024  # samples per vectorised block in batch mode

    def __init__(self, model: HandModel, method: str = 'M2') -> None:
        self.model = model
        self.kin = Kinematics(model)
        self.table = JointConstraintTable()
        self._tab = _SlotTable(self.table)
        self.frame = _FrameSolver(self.kin, self._tab)
        self.expected = model.initial_pose_relative()
        self.set_method(method)
        self.align: dict[str, Alignment] = {}

    def set_method(self, method: str) -> None:
        self.spec = method_spec(method)
        self.method = self.spec.name

    # ---------------------------------------------------------------- alignment
    def on_initial_pose(self, ev: IpaEvent, q6: np.ndarray, q9: np.ndarray,
                        q3: np.ndarray | None = None) -> None:
        """Heading offsets and the WCS from the orientations (17, 4) at ``ev.index``
        (q3: M3's; None when M3 does not run: M3 then has no alignment until
        :meth:`on_m3_start`)."""
        for kind, q in (('6d', q6), ('9d', q9), ('m3', q3)):
            if q is None:
                self.align.pop(kind, None)
            else:
                self.align[kind] = initial_alignment(q, self.expected, ev.segments)

    def on_m3_start(self, ev: IpaEvent, q3: np.ndarray) -> None:
        """M3 started after the initial pose ``ev`` (``FusionStage.m3_late``): its
        alignment from M3's orientations (17, 4) of that initial pose."""
        self.align['m3'] = initial_alignment(q3, self.expected, ev.segments)

    @property
    def aligned(self) -> bool:
        """The current method has its alignment (the initial pose, and for M3 M3 started)."""
        return not self.spec.align or self.spec.fusion in self.align

    # ---------------------------------------------------------------- core (vectorised)
    def _solve(self, q: np.ndarray, al: Alignment | None, spec: MethodSpec, out=None):
        """q (n, 17, 4) sensor orientations -> (fingertips, valid, angles, poses).

        One vectorised implementation for a streaming frame (n = 1) and a batch chunk:
        component-first arrays (4, 16, n) with the joints in the slot order of
        :mod:`.kinematics` (level by level) and the samples last, so that every step is a
        few whole-array operations with contiguous inner loops.
        ``out``: optional (tips, valid, angles, poses) arrays to fill.
        """
        n = q.shape[0]
        small = n <= _SMALL_N       # a streaming frame: forms with fewer numpy calls
        if al is None:
            qt = q.T                                              # (4, 17, n) view
        elif small:                 # heading alignment, Section 2.4.2: qz(delta) ⊗ q
            qt = rotate_heading(al.cos_col, al.sin_col, q).T
        else:                       # the same written out per component
            c, s_ = al.cos_col, al.sin_col
            w, x, y, z = q.T
            qt = np.empty((4, NSEG, n))
            qt[0] = c * w - s_ * z
            qt[1] = c * x - s_ * y
            qt[2] = c * y + s_ * x
            qt[3] = c * z + s_ * w
        qp = qt[:, _SLOT_PARENT]
        qc = qt[:, _SLOT_CHILD]
        if al is not None:                  # the wrist's parent is the WCS: q_forearm ⊗ c
            qp[:, 0] = al.wcs_right @ qp[:, 0]
        qp *= _CONJ_COL
        rel = qmul_c(qp, qc)                                      # Eq. (19)
        no_forearm = ~np.isfinite(rel[0, 0])
        nf = _any(no_forearm)
        if nf:
            rel[:, 0, no_forearm] = IDENTITY[:, None]
        # intrinsic z-x-y Euler angles of Eqs. (20)-(22), only where they are a DoF, from
        # five quadratic forms of rel (entries of its rotation matrix) in one product;
        # eul = (phi_z of all slots, phi_x of the slots xs, phi_y of the slots ys)
        t = self._tab
        xs, ys = t.xs, t.ys
        if small:
            f = (_EULER_FORMS @ outer4(rel)).reshape(5, 16, n)
            num_z, den_z, sin_x, num_y, den_y = f[0], f[1], f[2, xs], f[3, ys], f[4, ys]
        else:                       # the same forms written out (fewer flops)
            r0, r1, r2, r3 = rel
            num_z = 2.0 * (r0 * r3 - r1 * r2)
            den_z = r0 * r0 - r1 * r1 + r2 * r2 - r3 * r3
            sin_x = 2.0 * (r0[xs] * r1[xs] + r2[xs] * r3[xs])
            a0, a1, a2, a3 = rel[:, ys]
            num_y = 2.0 * (a0 * a2 - a1 * a3)
            den_y = a0 * a0 - a1 * a1 - a2 * a2 + a3 * a3
        eul = np.empty((t.neul, n))
        np.arctan2(num_z, den_z, out=eul[:16])
        np.arcsin(np.minimum(np.maximum(sin_x, -1.0), 1.0), out=eul[t.ex])
        np.arctan2(num_y, den_y, out=eul[t.ey])
        if spec.constrain:                  # Section 2.4.3: clamp, rebuild qz ⊗ qx ⊗ qy
            eul = np.minimum(np.maximum(eul, t.lo), t.hi)
            half = 0.5 * eul
            cs = np.empty((2,) + half.shape)
            np.cos(half, out=cs[0])
            np.sin(half, out=cs[1])
            rel = np.zeros((4, 16, n))
            rel[0] = cs[0, :16]             # hinges: qz(phi_z)
            rel[3] = cs[1, :16]
            czs = cs[:, :16][:, xs]         # qz(phi_z) ⊗ qx(phi_x)
            cxs = cs[:, t.ex]
            rel[:, xs] = czs[_ZX_Z] * cxs[_ZX_X]
            rel[:, ys] = qmul_hinge_c(rel[:, ys], cs[:, t.ey], axis='y')      # ⊗ qy(phi_y)
        if out is None:
            tips = np.empty((n, 5, 3))
            valid = np.empty((n, 5), dtype=bool)
            angles = np.empty((n, len(t.dof_index)))
            poses = np.empty((n, NSEG, 8))
        else:
            tips, valid, angles, poses = out
        angles[...] = eul[t.dof_from_slots].T
        if nf:
            angles[no_forearm, :2] = np.nan
        o, p = self.kin.chain(rel, hinge=spec.constrain and t.hinge_tail)   # Eqs. (23)-(26)
        self.kin.assemble(o, p, poses)
        tips[...] = p[:, LEVEL_SLICES[2]].T                                 # Eq. (27)
        valid[...] = finite3(tips)
        return tips, valid, angles, poses

    def _inputs(self, spec: MethodSpec, q6, q9, q3=None):
        q = {'6d': q6, '9d': q9, 'm3': q3}[spec.fusion]
        if q is None:
            raise ValueError(f'{spec.name} needs the M3 orientations of FusionStage(m3=True)')
        if not spec.align:
            return q, None
        al = self.align.get(spec.fusion)
        if al is None:
            return None, None
        return q, al

    # ---------------------------------------------------------------- streaming
    def update(self, q6: np.ndarray, q9: np.ndarray, method: str | None = None,
               q3: np.ndarray | None = None) -> TrackResult:
        """One sample: 6D, 9D and (for M3) M3-corrected orientations (17, 4)."""
        spec = method_spec(method) if method else self.spec
        if q3 is None and spec.fusion == 'm3':      # M3 not running (yet): no output
            return _invalid_result(spec.name)
        q, al = self._inputs(spec, q6, q9, q3)
        if q is None:
            return _invalid_result(spec.name)
        tips, valid, angles, poses = self.frame.solve(q, al, spec)
        return TrackResult(tips, valid, angles, poses, np.bool_(True), spec.name)

    # ---------------------------------------------------------------- batch
    def batch(self, fb: FusionBatch, method: str | None = None) -> TrackResult:
        """Whole recording; each initial pose of ``fb.events`` aligns the samples from it
        to the next (as :meth:`on_initial_pose` does in streaming)."""
        spec = method_spec(method) if method else self.spec
        out = fb.out
        n = out.quat6d.shape[0]
        if spec.align and not fb.events:
            return _invalid_result(spec.name, n)
        k = fb.events[0].index if spec.align else 0
        s0 = fb.m3_from if spec.fusion == 'm3' else 0    # M3 started at this sample
        k = max(k, s0)
        # rows from k on are all written by _solve; only those before it are filled here
        # (first-touch writes: no extra pass over the 65 MB of poses of a 10-min record)
        tips = np.empty((n, 5, 3))
        valid = np.empty((n, 5), dtype=bool)
        angles = np.empty((n, 23))
        poses = np.empty((n, NSEG, 8))
        for arr in (tips, angles, poses):
            arr[:k] = np.nan
        valid[:k] = False
        aligned = np.arange(n) >= k
        pieces = ([(ev, ev.index, e) for ev, e in
                   zip(fb.events, [ev.index for ev in fb.events[1:]] + [n])]
                  if spec.align else [(None, 0, n)])
        for ev, k0, k1 in pieces:
            if k1 <= s0:
                continue
            if ev is not None:
                late = k0 < s0          # M3 started after this initial pose
                q3 = None if fb.quat_m3 is None or late else fb.quat_m3[ev.index]
                self.on_initial_pose(ev, out.quat6d[ev.index], out.quat9d[ev.index], q3)
                if late:
                    self.on_m3_start(*fb.m3_late)
                    k0 = s0
            q, al = self._inputs(spec, out.quat6d, out.quat9d, fb.quat_m3)
            if self._batch_kernel is not None and q.flags.c_contiguous:
                self._solve_compiled(q[k0:k1], al, spec,
                                     (tips[k0:k1], valid[k0:k1], angles[k0:k1], poses[k0:k1]))
                continue
            # time chunks that stay in the CPU cache: the same vectorised code as streaming
            for a in range(k0, k1, self.CHUNK):
                b = min(k1, a + self.CHUNK)
                self._solve(q[a:b], al, spec,
                            (tips[a:b], valid[a:b], angles[a:b], poses[a:b]))
        return TrackResult(tips, valid, angles, poses, aligned, spec.name)

    @property
    def _batch_kernel(self):
        """The compiled frame kernel when it has the batch form (None: numpy)."""
        kern = self.frame.kernel
        return kern if kern is not None and hasattr(kern, 'solve_batch') else None

    def _solve_compiled(self, q: np.ndarray, al: Alignment | None, spec: MethodSpec,
                        out) -> None:
        """:meth:`_solve`'s batch form frame by frame in C (``FrameKernel.solve_batch``:
        the same operations, within rounding of the numpy steps) into ``out``."""
        if q.dtype != np.float64:
            q = q.astype(np.float64)
        par = None
        if al is not None:
            par = np.concatenate([al.cos_col.ravel(), al.sin_col.ravel(),
                                  al.wcs_right.ravel()])
        self._batch_kernel.solve_batch(q, par, spec.constrain,
                                       bool(spec.constrain and self._tab.hinge_tail),
                                       *out, q.shape[0])


# ====================================================================== one frame

def _qmul_tensor() -> np.ndarray:
    """TQ (16, 4): ``a ⊗ b = (a b^T).ravel() @ TQ`` (the Hamilton product as a bilinear
    form of the 16 products a_i b_j)."""
    e = np.eye(4)
    return np.array([qmul(e[i], e[j]) for i in range(4) for j in range(4)])


_TQ = _qmul_tensor()
# qz(z) ⊗ qx(x) ⊗ qy(y) as a trilinear form of (cos, sin) of the half angles:
# rel = (z ⊗ x ⊗ y outer).ravel() @ _ZXY, index 4 iz + 2 ix + iy (0: cos, 1: sin)
_EZ = np.array([[1.0, 0, 0, 0], [0, 0, 0, 1]])
_EX = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0]])
_EY = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0]])
_ZXY = np.array([qmul(qmul(_EZ[i], _EX[j]), _EY[k])
                 for i in range(2) for j in range(2) for k in range(2)])
# 0.5 (0, p) ⊗ o as a bilinear form of p (3) and o (4): index 4 a + b
_TD = 0.5 * _TQ[4:]
# Euler forms (columns num_z, num_y, den_z, den_y, sin_x) of Eqs. (20)-(22)
_EULER_COLS = np.ascontiguousarray(_EULER_FORMS[[0, 3, 1, 4, 2]].T)       # (16, 5)
_FOREARM_POSE = np.array([1.0, 0, 0, 0, 0, 0, 0, 0])
# y column of R(o) (3) and R(o) row-major (9) as quadratic forms of o
_POS_FORMS = np.ascontiguousarray(np.concatenate([ROT_Y_FORMS, ROT_FORMS]).T)   # (16, 12)


def _heading_left(delta: float) -> np.ndarray:
    """L (4, 4) with ``qz(delta) ⊗ q = L @ q``."""
    c, s = np.cos(0.5 * delta), np.sin(0.5 * delta)
    return np.array([[c, 0, 0, -s], [0, c, -s, 0], [0, s, c, 0], [s, 0, 0, c]])


class _FrameSolver:
    """:meth:`SolverStage._solve` for one frame, in few numpy calls on (16, k) arrays (one
    row per joint in slot order): every step is a product of the per-row outer products
    with a constant matrix (bilinear forms), so NaN stays in its own row. Within 1e-12 of
    the batch path (other order of the same sums; ``test/test_batch_stream.py``).

    The steps are methods so that ``handtrack-bench-core`` can time each one. ``kernels``:
    the compiled module (:mod:`.compiled`) whose ``FrameKernel`` runs :meth:`solve` with the
    same tables in one call (None: the numpy steps, the reference)."""

    def __init__(self, kin: Kinematics, tab: _SlotTable, kernels=...) -> None:
        if kernels is ...:
            kernels = compiled.kernels
        self.kin = kin
        self._idx = np.concatenate([_SLOT_PARENT, _SLOT_CHILD])       # (32,) segments
        self._length = kin.length[:, None]
        self._base = kin.base
        # Euler angles (16, 3) columns (z, y, x); bounds 0 where an axis is not a DoF, so
        # that qz ⊗ qx ⊗ qy rebuilds the hinges exactly (cos 0 = 1, sin 0 = 0)
        col = {0: 0, 1: 2, 2: 1}
        lo = np.zeros((16, 3))
        hi = np.zeros((16, 3))
        lo[:, 0], hi[:, 0] = tab.lo[:16, 0], tab.hi[:16, 0]
        xs = np.arange(16)[tab.xs]
        ys = np.arange(16)[tab.ys]
        lo[xs, 2], hi[xs, 2] = tab.lo[tab.ex, 0], tab.hi[tab.ex, 0]
        lo[ys, 1], hi[ys, 1] = tab.lo[tab.ey, 0], tab.hi[tab.ey, 0]
        self._lo, self._hi = lo, hi
        slot_of_joint = np.argsort(LEVEL_ORDER)
        self._dof = np.array([3 * int(slot_of_joint[f // 3]) + col[f % 3]
                              for f in tab.dof_index])
        self._pose_rows = np.zeros(NSEG, dtype=np.intp)      # segment <- row of slot poses
        self._pose_rows[SLOT_SEGMENT] = np.arange(1, 17)
        self._plain = self._relative_tensor(None)
        self._al: Alignment | None = None
        self._t = self._plain
        self._tensors: dict[int, tuple[Alignment, np.ndarray]] = {}    # per alignment
        self.kernel = None if kernels is None else self._kernel(kernels)

    def _kernel(self, kernels):
        """The compiled solver with this solver's tables (float64, C order)."""
        def f(a) -> np.ndarray:
            return np.ascontiguousarray(a, dtype=np.float64)
        return kernels.FrameKernel(
            f(_SLOT_PARENT), f(_SLOT_CHILD), f(self._lo), f(self._hi), f(self._length),
            f(self._base), f(self._dof), f(self._pose_rows), f(_FOREARM_POSE),
            f(_EULER_COLS), f(_ZXY), f(_TQ), f(_POS_FORMS), f(_TD))

    def _relative_tensor(self, al: Alignment | None) -> np.ndarray:
        """T (16, 16, 4): ``rel_j = (q_parent q_child^T).ravel() @ T_j`` (Eq. (19) with the
        heading alignment and, for the wrist, the WCS folded in)."""
        t = np.empty((16, 16, 4))
        conj = np.diag([1.0, -1.0, -1.0, -1.0])
        tq = _TQ.reshape(4, 4, 4)
        for j in range(16):
            if al is None:
                a, b = conj, np.eye(4)
            else:
                a = _heading_left(al.delta[_SLOT_PARENT[j]])
                if j == 0:
                    a = al.wcs_right @ a
                a = conj @ a
                b = _heading_left(al.delta[_SLOT_CHILD[j]])
            t[j] = np.einsum('au,bv,abi->uvi', a, b, tq).reshape(16, 4)
        return t

    def _select(self, al: Alignment | None) -> None:
        """The tensor of a new alignment (or another method's), cached per alignment."""
        self._al = al
        if al is None:
            self._t = self._plain
        else:
            hit = self._tensors.get(id(al))
            if hit is None or hit[0] is not al:
                if len(self._tensors) >= 8:
                    self._tensors.clear()
                hit = self._tensors[id(al)] = (al, self._relative_tensor(al))
            self._t = hit[1]

    def relative(self, q: np.ndarray, al: Alignment | None) -> tuple[np.ndarray, bool]:
        """Relative orientations (16, 4) of Eq. (19) from the sensor orientations (17, 4),
        and whether the wrist's was not finite (replaced by the identity)."""
        if al is not self._al:
            self._select(al)
        g = q.take(self._idx, axis=0)
        outer = (g[:16, :, None] * g[16:, None, :]).reshape(16, 1, 16)
        rel = (outer @ self._t).reshape(16, 4)
        nf = not rel[0, 0] == rel[0, 0]
        if nf:                  # no forearm (or no hand) frame: the wrist is the identity
            rel[0] = IDENTITY
        return rel, nf

    @staticmethod
    def euler(rel: np.ndarray) -> np.ndarray:
        """Intrinsic z-x-y Euler angles of Eqs. (20)-(22), (16, 3) columns (z, y, x)."""
        f = (rel[:, :, None] * rel[:, None, :]).reshape(16, 16) @ _EULER_COLS
        e = np.empty((16, 3))
        np.arctan2(f[:, :2], f[:, 2:4], out=e[:, :2])
        np.arcsin(np.minimum(np.maximum(f[:, 4], -1.0), 1.0), out=e[:, 2])
        return e

    def constrain(self, eul: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Section 2.4.3: clamped angles and the rebuilt ``qz ⊗ qx ⊗ qy`` (16, 4)."""
        eul = np.minimum(np.maximum(eul, self._lo), self._hi)
        half = eul * 0.5
        cs = np.empty((16, 3, 2))
        np.cos(half, out=cs[:, :, 0])
        np.sin(half, out=cs[:, :, 1])
        zx = cs[:, 0, :, None] * cs[:, 2, None, :]
        rel = (zx[:, :, :, None] * cs[:, 1, None, None, :]).reshape(16, 8) @ _ZXY
        return eul, rel

    def chain(self, rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. (23)-(26): orientations (16, 4) and origins (16, 3) of the child segments
        in the WCS (``O_child = O_parent ⊗ rel``, ``p_child = p_parent + R(O_parent) base
        + R(O_child) bone``, as :meth:`.kinematics.Kinematics.chain`)."""
        o = np.empty((16, 4))
        o[0] = rel[0]
        np.matmul((rel[0, None, :, None] * rel[1:6, None, :]).reshape(5, 16), _TQ,
                  out=o[1:6])
        np.matmul((o[1:6, :, None] * rel[6:11, None, :]).reshape(5, 16), _TQ, out=o[6:11])
        np.matmul((o[6:11, :, None] * rel[11:16, None, :]).reshape(5, 16), _TQ,
                  out=o[11:16])
        f = (o[:, :, None] * o[:, None, :]).reshape(16, 16) @ _POS_FORMS       # (16, 12)
        p = f[:, :3] * self._length
        p[1:6] += self._base @ f[0, 3:].reshape(3, 3).T
        p[1:6] += p[0]
        p[6:11] += p[1:6]
        p[11:16] += p[6:11]
        return o, p

    def output(self, eul: np.ndarray, o: np.ndarray, p: np.ndarray):
        """(fingertips (5, 3), valid (5,), angles (23,), poses (17, 8)), Eq. (27)."""
        ps = np.empty((17, 8))
        ps[0] = _FOREARM_POSE
        ps[1:, :4] = o
        np.matmul((p[:, :, None] * o[:, None, :]).reshape(16, 12), _TD, out=ps[1:, 4:])
        poses = ps.take(self._pose_rows, axis=0)
        tips = p[11:16].copy()
        valid = _all(np.isfinite(tips), axis=1)
        angles = eul.take(self._dof)
        return tips, valid, angles, poses

    def solve(self, q: np.ndarray, al: Alignment | None, spec: MethodSpec):
        kern = self.kernel
        if kern is not None:
            if al is not self._al:
                self._select(al)
            tips = np.empty((5, 3))
            valid = np.empty(5, dtype=bool)
            angles = np.empty(23)
            poses = np.empty((NSEG, 8))
            kern.solve(np.ascontiguousarray(q, dtype=np.float64), self._t, spec.constrain,
                       tips, valid, angles, poses)
            return tips, valid, angles, poses
        return self.solve_numpy(q, al, spec)

    def solve_numpy(self, q: np.ndarray, al: Alignment | None, spec: MethodSpec):
        """:meth:`solve` in numpy steps (the reference of the compiled kernel)."""
        rel, no_forearm = self.relative(q, al)
        eul = self.euler(rel)
        if spec.constrain:
            eul, rel = self.constrain(eul)
        o, p = self.chain(rel)
        tips, valid, angles, poses = self.output(eul, o, p)
        if no_forearm:
            angles[:2] = np.nan
        return tips, valid, angles, poses


def _invalid_result(method: str, n: int | None = None) -> TrackResult:
    lead = () if n is None else (n,)
    return TrackResult(np.full(lead + (5, 3), np.nan), np.zeros(lead + (5,), dtype=bool),
                       np.full(lead + (23,), np.nan), np.full(lead + (NSEG, 8), np.nan),
                       np.zeros(lead, dtype=bool) if n is not None else np.bool_(False),
                       method)


# ====================================================================== both stages

class HandTracker:
    """Streaming pipeline: one call per sample of all IMUs."""

    def __init__(self, model: HandModel, rate: float, method: str = 'M2',
                 mag_rate: float | None = None, params: AlignmentParams | None = None,
                 ipa_window: tuple[float, float] | None = None, **kw) -> None:
        self.fusion = FusionStage(model, rate, mag_rate, params, ipa_window=ipa_window, **kw)
        self.solver = SolverStage(model, method)

    def update(self, t: float, gyr, acc, mag, present, methods=None):
        """Returns a TrackResult for the current method, or a dict {method: TrackResult}
        when ``methods`` lists several."""
        q6, q9, q3, valid, ev = self.fusion.update(t, gyr, acc, mag, present)
        if ev is not None:
            self.solver.on_initial_pose(ev, q6, q9, q3)
        if self.fusion.m3_late is not None:
            self.solver.on_m3_start(*self.fusion.m3_late)
        if methods is None:
            return self.solver.update(q6, q9, q3=q3)
        return {m: self.solver.update(q6, q9, m, q3) for m in methods}


def run_batch(imu: ImuStreams, model: HandModel, methods=('B', 'M1', 'M2'),
              params: AlignmentParams | None = None,
              ipa_window: tuple[float, float] | None = None,
              m3_params: M3Params | None = None, **kw):
    """Whole recording through the pipeline; returns {method: TrackResult}."""
    m3 = any(method_spec(m).fusion == 'm3' for m in methods)
    fs = FusionStage(model, imu.rate, imu.mag_rate, params, ipa_window=ipa_window, m3=m3,
                     m3_params=m3_params, **kw)
    fb = fs.batch(imu)
    solver = SolverStage(model)
    return {m: solver.batch(fb, m) for m in methods}
