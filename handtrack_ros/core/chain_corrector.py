"""Magnetometer-free relative headings on any kinematic chain (docs/chain.md).

The idea of method M3 (:mod:`.m3`; Laidig, Schauer, Seel 2017; Seel, Raisch, Schauer 2014)
written against a :class:`~.chain.Chain`: the 6D orientations of the chain's IMUs have
correct tilts but headings that drift apart, mostly because of the residual gyro bias about
the vertical, a nearly linear ramp on real gyros. Per joint j the corrector estimates the
child's heading relative to its parent's, applied on the left (global vertical) of the
child's 6D orientation, accumulated along the tree into one heading per segment:

    q_s = qz(h_s) ⊗ q6_s,   h_child = h_parent + delta_j

State per joint (i.e. per segment, relative to its parent): ``x_j = (delta_j, rho_j)``,
the heading offset and its drift rate (the residual gyro biases about the vertical of the
two IMUs, ``rho_j = b_child - b_parent``), a Kalman filter per joint (the joints share no
state, so a bad constraint can only touch its own joint):

* prediction over a window: ``delta += rho * T`` with T the time the joint was not at rest
  (VQF's rest detection: a joint rests when both its IMUs do; at rest the 6D filters learn
  the full gyro bias, the headings do not drift and the rate is not extrapolated); at rest
  the rate forgets towards zero with ``rest_forget`` (the 6D filter has just learnt the
  bias); process noise ``drift`` (heading) and ``bias_rw`` (rate); prior of rho from the
  gyros' bias stability (``bias_stability`` per IMU);
* measurements, each sample (every d-th above ``measure_rate``) a residual f and its slope,
  summed per window of ``window`` s into information and gradient on (delta, rho) (the
  sample at moving time tau into the window sees ``delta + rho tau``): a hinge's axis seen
  from both segments points the same way (``f = (u × Rz(delta) v)_z``, informative when
  the axis is not vertical); a 2D joint has no axial rotation (``f = u · Rz(delta) v -
  cos(axis_angle)``); the joint-centre acceleration ``a + dω/dt × r + ω × (ω × r)`` seen
  from both IMUs agrees horizontally (lever arms known).

Consistency gates, per constraint and window (counted in :attr:`ChainCorrector.counts`):

* residual: after the best heading for the window alone, the weighted residual sum (each
  measured sample counting ``1 / correlated``) against the chi-square quantile of its
  degrees of freedom (``gate_alpha``): above it the window is rejected (a joint that is not
  the hinge it was declared to be, soft-tissue acceleration); between its dof and the
  quantile the window's information is down-weighted by dof / residual;
* innovation: the window's own heading against the prediction and its variance (normalised
  innovation squared, 1 dof); rejected, unless ``relock`` windows in a row were rejected so
  while consistent in themselves (then the heading variance is widened and it is taken);
* probation: a joint's estimate is applied to its samples only once one of its
  constraints has had ``disable_min`` informative windows with at most
  ``probation_share`` of its last ``disable_windows`` rejected (before that the joint
  is plain 6D while its filter learns);
* a constraint that had more than ``disable_share`` of its last ``disable_windows``
  informative windows rejected is switched off for good, and its joint goes back to plain
  6D (its state reset; its other constraints start again from there, on probation).

Causal: the correction of a sample comes from the windows before its own (and the rate
times the moving time since the window began); batch and streaming give identical
numbers.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import chdtri

from . import compiled
from .chain import Chain, ChainError
from .quaternion import cross, qangle, qconj, qfrom_axis_angle, qmul, qrotate, qz

__all__ = ['ChainParams', 'ChainCorrector', 'fuse_6d', 'COUNT_KEYS', 'relative_heading_error',
           'apply_headings', 'initial_headings']

COUNT_KEYS = ('windows', 'used', 'downweighted', 'rejected_residual', 'rejected_innovation',
              'relocked', 'disabled')
_CONS = ('hinge', '2d', 'acc')
DEG = np.pi / 180.0
_CHI2_CACHE: dict[tuple[float, float], float] = {}


def chi2_upper(q: float, dof: np.ndarray) -> np.ndarray:
    """The chi-square quantile ``q`` (``scipy.stats.chi2.ppf(q, dof)``, computed as
    ``scipy.special.chdtri(dof, 1 - q)``: the same values, and scipy.special imports in
    a fraction of scipy.stats' second) per element, each distinct (q, dof) computed
    once: a window has a few distinct degrees of freedom."""
    out = np.empty(len(dof))
    for i, d in enumerate(dof.tolist()):
        v = _CHI2_CACHE.get((q, d))
        if v is None:
            if len(_CHI2_CACHE) > 4096:
                _CHI2_CACHE.clear()
            v = _CHI2_CACHE[(q, d)] = float(chdtri(d, 1.0 - q))
        out[i] = v
    return out


@dataclass
class ChainParams:
    window: float = 1.0            # s, accumulation window
    measure_rate: float = 100.0    # Hz, samples measured at about this rate (0: every one)
    sigma_hinge: float = 0.08      # rad, model error of the hinge-axis constraint
    sigma_2d: float = 0.08         # rad, model error of the no-axial-rotation constraint
    sigma_acc: float = 0.2         # m/s^2, error of the joint-centre accelerations
    min_rate: float = 0.3          # rad/s, joint motion needed for the rotational constraints
    min_acc: float = 0.3           # m/s^2, horizontal joint-centre acceleration needed
    min_horizontal: float = 0.2    # min horizontal share of a hinge axis / 2D slope
    correlated: float = 20.0       # measured samples per effectively independent one
    min_information: float = 25.0  # 1/rad^2, a constraint's window below this is not used
    heading_prior: float = 2.0 * DEG   # rad, std of each joint's heading at the start
    # rad/s, std of each IMU's residual gyro bias about the vertical (the gyro's bias
    # stability after the 6D filter's own estimation); a joint's rate prior is sqrt(2) x
    bias_stability: float = 0.5 * DEG
    bias_rw: float = 0.01 * DEG    # rad/s/sqrt(s), random walk of the rate (per joint)
    drift: float = 0.001           # rad/sqrt(s), random walk of the heading (per joint)
    rest_forget: float = 10.0      # s, at rest the rate decays with this time constant (0: off)
    max_step: float = 0.1          # rad (and rad/s for the rate: / window), largest step
    gate_alpha: float = 1e-3       # false-alarm probability of each consistency test
    relock: int = 5                # consistent windows rejected in a row before relocking
    disable_windows: int = 30      # a constraint's last informative windows ...
    disable_share: float = 0.5     # ... rejected above this share: switched off
    disable_min: int = 10          # (only after this many informative windows)
    probation_share: float = 0.2   # applied once this many windows had at most this share
    #                                 rejected (see the module docstring)
    rate_state: bool = True        # False: random-walk heading only (M3's model)
    gates: bool = True             # False: no consistency gates (studies only)
    # rad, prior std of the heading part of each IMU's mounting misalignment, a state per
    # segment from :meth:`ChainCorrector.on_initial_pose` on (0: none; see the class)
    mount_heading_prior: float = 0.0
    min_excursion: float = 0.0     # rad, a window counts only if the joint's segments
    #                                 turned this far within it (0: off)
    # smallest slope on a first-axis offset (on_initial_pose's offset_sd) that a sample
    # needs to count towards it (the sine of the joint's second angle)
    min_offset_slope: float = 0.1
    # rad, model error of the no-axial-rotation constraint for the offsets (0: sigma_2d)
    sigma_offset: float = 0.0
    # the 2d constraint's own samples (the joint flexed) inform the offsets too (False:
    # only the samples of the constraint 'off', the joint not flexed)
    offset_from_2d: bool = True
    # hinge joints (names) whose axis residual is taken whole, its horizontal part too
    # (the constraint 'tilt', on the mounting headings; needs mount_heading_prior > 0)
    hinge_tilt: tuple = ()
    sigma_tilt: float = 0.0        # rad, its model error (0: sigma_hinge)
    # each offset state (own offsets and the common tilt) is kept within this many of its
    # prior std of zero (a constrained update: see ChainCorrector._bound; 0: unbounded)
    offset_bound: float = 3.0
    # the lever arms (IMU to joint centre, for the joint-centre accelerations) turn with
    # their segment's frame (the mounting heading, the offsets, the common tilt) like the
    # axes do (False: fixed in the IMU frames at the mounting given)
    turn_levers: bool = True


def fuse_6d(gyr: np.ndarray, acc: np.ndarray, rate: float,
            params: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plain 6D fusion of each IMU with VQF: (quat6D (N, S, 4), restDetected (N, S),
    bias estimate (N, S, 3)) from gyr, acc (N, S, 3)."""
    from vqf import VQF
    n, S = gyr.shape[:2]
    q = np.zeros((n, S, 4))
    rest = np.zeros((n, S), dtype=bool)
    bias = np.zeros((n, S, 3))
    for s in range(S):
        f = VQF(1.0 / rate, **(params or {}))
        out = f.updateBatchFullState(np.ascontiguousarray(gyr[:, s], dtype=float),
                                     np.ascontiguousarray(acc[:, s], dtype=float))
        q[:, s] = out['quat6D']
        rest[:, s] = out['restDetected']
        bias[:, s] = out['bias']
    return q, rest, bias


def apply_headings(q6: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``qz(h_s) ⊗ q6_s`` (..., S, 4) for headings h (..., S)."""
    return qmul(qz(h), q6)


def relative_heading_error(q_est: np.ndarray, q_true: np.ndarray, chain: Chain,
                           align: int = 0) -> np.ndarray:
    """(N, J) rad: each joint's relative heading error, the heading of ``q_true ⊗ q_est*``
    of the child minus the parent's, taken as zero at sample ``align``, wrapped."""
    err = qmul(q_true, q_est * np.array([1.0, -1.0, -1.0, -1.0]))
    hd = 2.0 * np.arctan2(err[..., 3], err[..., 0])
    par = np.array([j.parent for j in chain.joints])
    chi = np.array([j.child for j in chain.joints])
    r = hd[:, chi] - hd[:, par]
    r = r - r[align]
    return (r + np.pi) % (2 * np.pi) - np.pi


class ChainCorrector:
    """Relative headings of a chain's segments from its joint constraints (streaming and
    batch; see the module docstring).

    Inputs per sample: the IMUs' 6D orientations q6 (S, 4), rates gyr (S, 3) and specific
    forces acc (S, 3) in the IMU frames, VQF's rest flags (S,) and validity (S,). ``mount``
    (S, 4) is the fixed rotation from each IMU frame to its segment frame (the frame of
    the chain's axes and lever arms; default identity). ``initial_heading`` (S,) is each
    segment's heading offset at the start (e.g. from an initial-pose alignment).

    Mounting headings (``mount_heading_prior`` > 0, after :meth:`on_initial_pose`): an
    initial pose fixes each segment's whole orientation but not how it splits between the
    6D heading (left) and the IMU's mounting (right); a misalignment about the axis n_s
    that was vertical there shows once the segment turns away. Each segment then has a
    state beta_s (constant, prior N(0, mount_heading_prior^2), independent per IMU), its
    frame is ``q6_s ⊗ rot(n_s, -beta_s) ⊗ mount_s`` (n_s in the IMU frame), and since both
    rotations cancel at the initial pose, ``delta_j - (beta_child - beta_parent)`` starts
    at zero there (within ``heading_prior``). The rotational constraints see the betas
    (dv/dbeta = -N x v for a vector v of the segment, N the global direction of n); the
    joints then share states and one filter over (delta, rho, beta) takes every window
    (the gates stay per constraint and joint). A joint not (or no longer) trusted keeps
    plain 6D's relative heading at the initial-pose orientation: ``delta0 + beta_child -
    beta_parent``."""

    # a window's gates for all constraints at once (:meth:`_gates_at_once`; False: one
    # after the other, :meth:`_gates_in_turn`, the same numbers; tests compare the two)
    gates_at_once = True

    def __init__(self, chain: Chain, rate: float, params: ChainParams | None = None,
                 mount: np.ndarray | None = None, initial_heading: np.ndarray | None = None):
        self.chain = chain
        self.rate = float(rate)
        self.p = params or ChainParams()
        p = self.p
        S = chain.n_segments
        self.S = S
        mr = p.measure_rate
        self.d = max(1, int(round(rate / mr))) if mr > 0 else 1
        self.W = max(1, int(round(p.window * rate / self.d)))
        self.span = self.W * self.d
        # measured samples taken together: streaming measures each such block as soon as
        # it is buffered (no frame pays for a whole window), batch the same blocks
        self.sub = max(1, min(self.W, 50))
        js = chain.joints
        if not js:
            raise ChainError(f'{chain.name}: no joints, nothing to correct')
        if not (np.isfinite(self.rate) and self.rate > 0):
            raise ChainError(f'rate must be positive, got {rate!r}')
        self.J = len(js)
        self.par = np.array([j.parent for j in js], dtype=int)
        self.chi = np.array([j.child for j in js], dtype=int)
        self._pc = np.stack([self.par, self.chi], -1).astype(float)     # (chain_sample)
        self.mount = (np.tile([1.0, 0.0, 0.0, 0.0], (S, 1)) if mount is None
                      else np.asarray(mount, dtype=float))
        if self.mount.shape != (S, 4):
            raise ChainError(f'mount: expected ({S}, 4), got {self.mount.shape}')
        ez = np.array([0.0, 0.0, 1.0])
        ax_p = np.array([j.axis_parent if j.axis_parent is not None else ez for j in js])
        ax_c = np.array([j.axis_child if j.axis_child is not None else ez for j in js])
        # axes and lever arms in the IMU frames
        self.ax_p = qrotate(self.mount[self.par], ax_p).reshape(-1, 3)
        self.ax_c = qrotate(self.mount[self.chi], ax_c).reshape(-1, 3)
        self.cos2 = np.array([np.cos(j.axis_angle) for j in js])
        zero = np.zeros(3)
        lp = np.array([j.lever_parent if j.lever_parent is not None else zero for j in js])
        lc = np.array([j.lever_child if j.lever_child is not None else zero for j in js])
        self.r_p = qrotate(self.mount[self.par], lp).reshape(-1, 3)
        self.r_c = qrotate(self.mount[self.chi], lc).reshape(-1, 3)
        self.uses = {c: np.array([c in j.use for j in js], dtype=bool) for c in _CONS}
        # the path of joints from a root to each segment (for the segment headings)
        self.path = np.zeros((S, self.J))
        by_child = {j.child: k for k, j in enumerate(js)}
        for s in range(S):
            a = s
            while a in by_child:
                k = by_child[a]
                self.path[s, k] = 1.0
                a = int(self.par[k])
        self.h0 = (np.zeros(S) if initial_heading is None
                   else np.asarray(initial_heading, dtype=float).copy())
        if self.h0.shape != (S,) or not np.isfinite(self.h0).all():
            raise ChainError(f'initial_heading: expected ({S},) finite, got {self.h0.shape}')
        root = np.arange(S)
        for s in range(S):
            while chain.parent[root[s]] >= 0:
                root[s] = chain.parent[root[s]]
        self.h_root = self.h0[root]
        self._q_innov = float(chi2_upper(1.0 - p.gate_alpha, np.ones(1))[0])
        # the compiled _measure (None: the numpy one; .compiled)
        self.kernels = compiled.kernels
        # mounting headings (on_initial_pose): off until then
        self.beta_on = False
        self.n_imu = np.tile(ez, (S, 1))
        self._ax_p0, self._ax_c0 = self.ax_p, self.ax_c
        self._r_p0, self._r_c0 = self.r_p, self.r_c
        self._offsets_off()
        self.reset()

    def on_initial_pose(self, q6: np.ndarray, offset_sd: np.ndarray | None = None,
                        heading_sd: np.ndarray | None = None, tilt_sd: float = 0.0) -> None:
        """The initial pose: q6 (S, 4) the IMUs' 6D orientations there (with the headings
        given at construction). Starts afresh (state, counters; the ring of rates is kept)
        and, with ``mount_heading_prior`` > 0, adds the mounting-heading states (see the
        class): n_s, each IMU's axis that is vertical here. ``offset_sd`` (J,) rad, with
        the mounting headings only: a 2d joint with a positive value gets a first-axis
        offset state with that prior std (see :meth:`_offsets_on`). ``heading_sd`` (J,)
        rad, with the mounting headings only: each joint's std of ``delta_j - (beta_child
        - beta_parent)`` at the initial pose, the relative heading held there (default
        ``heading_prior``; larger for a joint whose angle about the vertical there is not
        known exactly, e.g. an MCP's abduction). ``tilt_sd`` rad, with the mounting
        headings only: a common tilt of all segment frames (see :meth:`_offsets_on`)."""
        ring, g = self._ring, self._g
        n = qrotate(qconj(np.asarray(q6, dtype=float)), np.array([0.0, 0.0, 1.0]))
        ok = np.isfinite(n).all(axis=-1)
        self.n_imu = np.where(ok[:, None], n, np.array([0.0, 0.0, 1.0]))
        self.beta_on = self.p.mount_heading_prior > 0
        self._offsets_off()
        if heading_sd is not None and self.beta_on:
            hs = np.asarray(heading_sd, dtype=float)
            if hs.shape != (self.J,) or not (np.isfinite(hs) & (hs >= 0)).all():
                raise ChainError(f'heading_sd: expected ({self.J},) >= 0, got {hs.shape}')
            self.heading_sd = hs
        if (offset_sd is not None or tilt_sd > 0) and self.beta_on:
            sd = np.zeros(self.J) if offset_sd is None else np.asarray(offset_sd, dtype=float)
            self._offsets_on(np.asarray(q6, dtype=float), sd, float(tilt_sd))
        if self.p.hinge_tilt and self.beta_on:
            names = [j.name for j in self.chain.joints]
            for n_ in self.p.hinge_tilt:
                if n_ not in names:
                    raise ChainError(f'hinge_tilt: unknown joint {n_!r}')
            self.tilt_j = np.array([k for k, j in enumerate(self.chain.joints)
                                    if j.name in self.p.hinge_tilt and self.uses['hinge'][k]],
                                   dtype=int)
        self.reset()
        self._ring, self._g = ring, g

    # ------------------------------------------------------------------ offsets
    def _offsets_off(self) -> None:
        self.off_j = np.zeros(0, dtype=int)     # joints with a first-axis offset state
        self.slot = np.full(self.J, -1)          # joint -> its own offset state (-1: none)
        self.st_sd = np.zeros(0)                 # prior std of each offset state
        self.st_axis = np.zeros((0, self.S, 3))  # its axis per segment, IMU frame (0: none)
        self.E = 0
        self.n_tilt = 0                          # of which the common tilt (the last ones)
        self.tilt_j = np.zeros(0, dtype=int)     # hinges with the whole axis residual
        self.heading_sd = np.full(self.J, self.p.heading_prior)

    def _offsets_on(self, q6: np.ndarray, sd: np.ndarray, tilt_sd: float) -> None:
        """Constant small rotations of segment frames, each about an axis fixed in them
        (a state eps_e per rotation, prior N(0, sd_e^2)), seen by the no-axial-rotation
        constraint of the 2d joints they touch (df/deps = A_c · (v × u) + A_p · (u × v),
        A the axis in the world for the child and the parent, zero where the joint's
        segment does not turn):

        * first-axis offsets of 2d joints (``sd`` (J,) > 0): the angle about the parent's
          first axis in the initial pose need not be the one assumed there (a finger's
          MCP held a few degrees flexed); the child's frame turns about that axis (seen
          in its IMU frame at the initial pose). The constraint sees it whenever the
          second angle moves; a hinge about the same axis does not, so only the 2d
          constraint's slope is taken;
        * a common tilt (``tilt_sd`` > 0; two states): every segment's frame turned about
          the same two horizontal axes of the initial pose, which is what an error of
          the reference frame of a calibration at the initial pose (e.g. the hand's tilt)
          does to all segments calibrated against it; relative orientations change only
          as the joints move (a conjugation).

        The segments' axes turn with them, and their lever arms (``turn_levers``)."""
        if sd.shape != (self.J,) or not np.isfinite(sd).all():
            raise ChainError(f'offset_sd: expected ({self.J},) finite, got {sd.shape}')
        js = np.flatnonzero((sd > 0) & self.uses['2d'])
        a = qrotate(qconj(q6[self.chi[js]]), qrotate(q6[self.par[js]], self._ax_p0[js]))
        ok = np.isfinite(a).all(-1)
        js, a = js[ok], a[ok]
        axes, sds = [], []
        for k, j in enumerate(js):
            ax = np.zeros((self.S, 3))
            ax[self.chi[j]] = a[k] / np.linalg.norm(a[k])
            axes.append(ax)
            sds.append(sd[j])
        self.off_j = js
        self.slot[js] = np.arange(js.size)
        if tilt_sd > 0:
            for e in np.eye(3)[:2]:
                ax = qrotate(qconj(q6), e)
                ax = np.where(np.isfinite(ax), ax, 0.0)
                axes.append(ax)
                sds.append(tilt_sd)
            self.n_tilt = 2
        if axes:
            self.st_axis = np.array(axes)
            self.st_sd = np.array(sds, dtype=float)
            self.E = len(axes)

    @property
    def offsets(self) -> np.ndarray:
        """(J,) rad, each joint's first-axis offset estimate (0 without the state)."""
        out = np.zeros(self.J)
        out[self.off_j] = self.eps[:self.off_j.size]
        return out

    @property
    def common_tilt(self) -> np.ndarray:
        """(2,) rad, the common tilt's estimate (zeros without it)."""
        return self.eps[self.E - self.n_tilt:].copy() if self.n_tilt else np.zeros(2)

    # ------------------------------------------------------------------ state
    def _p0(self) -> np.ndarray:
        p = self.p
        P = np.zeros((self.J, 2, 2))
        P[:, 0, 0] = p.heading_prior ** 2
        P[:, 1, 1] = 2.0 * p.bias_stability ** 2 if p.rate_state else 0.0
        return P

    def _p0_full(self) -> np.ndarray:
        """Initial covariance of (delta (J), rho (J), beta (S)): delta_j = beta_child -
        beta_parent within ``heading_prior`` at the initial pose."""
        p = self.p
        J, S = self.J, self.S
        M = np.zeros((J, S))
        M[np.arange(J), self.chi] = 1.0
        M[np.arange(J), self.par] = -1.0
        s2 = p.mount_heading_prior ** 2
        E = self.E
        P = np.zeros((2 * J + S + E, 2 * J + S + E))
        P[2 * J + S:, 2 * J + S:] = np.diag(self.st_sd ** 2)
        P[:J, :J] = s2 * (M @ M.T) + np.diag(self.heading_sd ** 2)
        P[:J, 2 * J:2 * J + S] = s2 * M
        P[2 * J:2 * J + S, :J] = s2 * M.T
        P[2 * J:2 * J + S, 2 * J:2 * J + S] = s2 * np.eye(S)
        if p.rate_state:
            P[J:2 * J, J:2 * J] = 2.0 * p.bias_stability ** 2 * np.eye(J)
        return P

    def reset(self) -> None:
        J = self.J
        self.delta0 = self.h0[self.chi] - self.h0[self.par]
        self.x = np.zeros((J, 2))
        self.x[:, 0] = self.delta0
        self.beta = np.zeros(self.S)
        self.eps = np.zeros(self.E)
        self.bound_hits = np.zeros(self.E, dtype=int)   # windows the bound acted in (_bound)
        self.P = self._p0_full() if self.beta_on else self._p0()
        self.windows_done = 0
        self._axes()
        self.t_moving = np.zeros(J)                # moving time since the start (per joint)
        cons = _CONS + ('off', 'tilt')
        self.counts = {c: {k: np.zeros(J, dtype=int) for k in COUNT_KEYS} for c in cons}
        self.enabled = {c: self.uses[c].copy() for c in _CONS}
        self.enabled['off'] = self.slot >= 0
        self.enabled['tilt'] = np.isin(np.arange(J), self.tilt_j)
        # a joint's estimate is applied once one of its constraints has passed probation
        self.trusted = np.full(J, not self.p.gates)
        self._hist = {c: np.zeros((self.disable_windows, J), dtype=int) - 1 for c in _CONS}
        self._hist_i = {c: np.zeros(J, dtype=int) for c in _CONS}
        self._streak = {c: np.zeros(J, dtype=int) for c in cons}
        self._ring = np.full((self.d, self.S, 3), np.nan)
        self._g = 0
        self._n = 0
        self._xsum = None           # the offsets' / tilt's sums of the window's blocks
        self._tau = np.zeros(J)
        self._rest_t = np.zeros(J)
        W, S = self.W, self.S
        self._buf = (np.empty((W, S, 4)), np.empty((W, S, 3)), np.empty((W, S, 3)),
                     np.empty((W, S, 3)), np.zeros((W, S), dtype=bool), np.zeros((W, J)))

    def _axes(self) -> None:
        """The axes (and lever arms, :meth:`_levers`) in the IMU frames, turned by the
        mounting headings beta and the offsets."""
        if not self.beta_on:
            self.ax_p, self.ax_c = self._ax_p0, self._ax_c0
            self.r_p, self.r_c = self._r_p0, self._r_c0
            self._plain = self.delta0
            return
        # plain 6D's relative heading at the initial-pose orientation (see the class)
        self._plain = self.delta0 + self.beta[self.chi] - self.beta[self.par]
        if not self.E:
            turn = qfrom_axis_angle(self.n_imu, -self.beta)
            self.ax_p = qrotate(turn[self.par], self._ax_p0)
            self.ax_c = qrotate(turn[self.chi], self._ax_c0)
            self._levers(turn)
            return
        # the offsets turn their segments' frames (after beta's turn): each joint's own
        # offset its child only, the common tilt every segment; the rotations of beta, the
        # own offsets and the tilts in one call (elementwise: the same numbers)
        J, S, E0 = self.J, self.S, self.off_j.size
        nt = self.E - E0
        c = self.chi[self.off_j]
        own = self.st_axis[np.arange(E0), c]
        rots = qfrom_axis_angle(
            np.concatenate([self.n_imu, own] + [self.st_axis[e] for e in range(E0, self.E)]),
            np.concatenate([-self.beta, self.eps[:E0]]
                           + [np.full(S, self.eps[e]) for e in range(E0, self.E)]))
        turn = rots[:S]
        if E0:                 # (the other segments' turn by the identity: themselves)
            turn = turn.copy()
            turn[c] = qmul(turn[c], rots[S:S + E0])
        for k in range(nt):
            turn = qmul(turn, rots[S + E0 + k * S:S + E0 + (k + 1) * S])
        # the own offsets' axes in their child's IMU frame, the tilt's per segment, the
        # joint axes and the lever arms (_levers): one rotation call for all
        lev = self.p.turn_levers and self.uses['acc'].any()
        q = np.concatenate([turn[self.par], turn[self.chi], turn[c]] + [turn] * nt
                           + ([turn[self.par], turn[self.chi]] if lev else []))
        v = np.concatenate([self._ax_p0, self._ax_c0, own]
                           + [self.st_axis[e] for e in range(E0, self.E)]
                           + ([self._r_p0, self._r_c0] if lev else []))
        r = qrotate(q, v)
        self.ax_p, self.ax_c = r[:J], r[J:2 * J]
        self._own_imu = r[2 * J:2 * J + E0]
        i = 2 * J + E0 + nt * S
        self._tilt_imu = [r[2 * J + E0 + k * S:2 * J + E0 + (k + 1) * S] for k in range(nt)]
        if lev:
            self.r_p, self.r_c = r[i:i + J], r[i + J:i + 2 * J]
        else:
            self.r_p, self.r_c = self._r_p0, self._r_c0

    def _levers(self, turn: np.ndarray) -> None:
        """The lever arms in the IMU frames, turned with their segments' frames
        (``turn`` (S, 4), as the axes; ``turn_levers``): a lever arm is a vector of the
        segment, so the mounting found for the segment carries it as it does the axes.
        Only the joint-centre accelerations use them (the wrist and the thumb's CMC in
        the hand)."""
        if not self.p.turn_levers or not self.uses['acc'].any():
            self.r_p, self.r_c = self._r_p0, self._r_c0
            return
        self.r_p = qrotate(turn[self.par], self._r_p0)
        self.r_c = qrotate(turn[self.chi], self._r_c0)

    def _gated_index(self, L: int) -> np.ndarray:
        """(J,) the full filter's index of each joint's state L (2: beta_child, 4: its own
        offset; a joint without an offset: its delta, never informative there)."""
        if L == 2:
            return 2 * self.J + self.chi
        return np.where(self.slot >= 0, 2 * self.J + self.S + self.slot, np.arange(self.J))

    def _lead(self, L: int) -> np.ndarray:
        """(J,) the column of the window's measurements a constraint is gated on."""
        if L == 4:
            return 4 + np.maximum(self.slot, 0)
        return np.full(self.J, L)

    def _var_gated(self, L: int) -> np.ndarray:
        """(J,) the variance of each joint's state L (0: delta; see _gated_index)."""
        if L == 0:
            return self._var_delta()
        return np.diagonal(self.P)[self._gated_index(L)].copy()

    def _var_delta(self) -> np.ndarray:
        """(J,) the variance of each joint's heading offset."""
        if self.beta_on:
            return np.diagonal(self.P)[:self.J].copy()
        return self.P[:, 0, 0].copy()

    @property
    def disable_windows(self) -> int:
        return max(1, int(self.p.disable_windows))

    @property
    def delta(self) -> np.ndarray:
        """(J,) each joint's current relative heading offset (at the window's start)."""
        return self.x[:, 0].copy()

    @property
    def rate_estimate(self) -> np.ndarray:
        """(J,) rad/s, each joint's drift-rate estimate."""
        return self.x[:, 1].copy()

    def _delta_out(self, tau: np.ndarray) -> np.ndarray:
        """The joint offsets applied to samples at moving time tau (..., J) into the
        window: the estimate for joints whose constraints have passed probation, plain 6D
        (the initial offset) for the others."""
        return np.where(self.trusted, self.x[:, 0] + self.x[:, 1] * tau, self._plain)

    def headings(self, delta: np.ndarray) -> np.ndarray:
        """Segment headings (..., S) from joint offsets (..., J): each root's initial
        heading plus the offsets along the path to the segment (joint by joint, the same
        sums for one sample as for many: batch = streaming bit for bit)."""
        out = np.zeros(delta.shape[:-1] + (self.S,)) + self.h_root
        for k in range(self.J):
            out += delta[..., k, None] * self.path[:, k]
        return out

    # ------------------------------------------------------------------ measurement
    def _joint_moving(self, rest: np.ndarray) -> np.ndarray:
        """(..., J) the joint is not at rest (a joint rests when both its IMUs do)."""
        return ~(rest[..., self.par] & rest[..., self.chi])

    def _measure(self, qa, gyr, acc, prev, valid, tau, ref):
        """One block's measurements (see :meth:`_measure_numpy`), by the compiled kernel
        when it is built (streaming and batch both come here: the same numbers)."""
        if self.kernels is None:
            return self._measure_numpy(qa, gyr, acc, prev, valid, tau, ref)
        return self._measure_compiled(self.kernels, qa, gyr, acc, prev, valid, tau, ref)

    def _extras(self, tot, qa, gyr, valid, tau):
        """A whole window's measurements (``tot``, summed over its blocks) with the
        offsets' slopes and the hinges' whole axis residual added: their sums over the
        window's measured samples (qa .. tau) summed block by block as the blocks were
        measured (:meth:`_extra_sums`, batch as streaming: the same sums), or over the
        samples given at once when there are none."""
        if self.E:
            tot = self._with_offsets(tot, qa, gyr, valid, tau)
        if self.tilt_j.size:
            tot = self._with_tilt(tot, qa, gyr, valid, tau)
        self._xsum = None
        return tot

    def _offset_js(self) -> np.ndarray:
        """The joints the offsets touch: those with an own offset, with the common tilt
        every 2d joint (its constraint on)."""
        js = (np.flatnonzero(self.uses['2d']) if self.n_tilt else self.off_j)
        return js[self.enabled['2d'][js]]

    def _offset_sums(self, js, qa, gyr, valid, tau):
        kern = self.kernels
        if kern is not None and hasattr(kern, 'chain_offsets'):
            return self._offset_sums_compiled(kern, js, qa, gyr, valid, tau)
        return self._offset_sums_numpy(js, qa, gyr, valid, tau)

    def _extra_sums(self, qa, gyr, valid, tau, into: dict | None) -> dict:
        """The sums of :meth:`_with_offsets` and :meth:`_with_tilt` over one block's
        measured samples, added to those of the window's blocks before (``into``; None:
        the window's first block): sums over samples, so that the window's are its
        blocks' (within rounding), measured as the blocks are, not all at its end."""
        out = {}
        if self.E:
            js = self._offset_js()
            if js.size:
                out['off'] = (js,) + tuple(self._offset_sums(js, qa, gyr, valid, tau))
        if self.tilt_j.size:
            out['tilt'] = self._tilt_sums(qa, gyr, valid, tau)
        if into is None:
            return out
        for key, v in out.items():
            w = into[key]
            out[key] = ((v[0],) + tuple(a + b for a, b in zip(w[1:], v[1:])) if key == 'off'
                        else tuple(a + b for a, b in zip(w, v)))
        return out

    def _pair_frames(self, js, qa, gyr, valid, tau):
        """What :meth:`_with_tilt` and :meth:`_offset_sums_numpy` take for the joints
        ``js`` over a window: their parent and child segments, the heading turn of the
        child side (cos, sin and the turn ``rz`` about z by the joints' delta + rho tau),
        the two segments' orientations, the samples where both are valid and finite and
        where they turn (``min_rate``), and the joint axis seen from the parent (u) and,
        turned, from the child (v)."""
        p = self.p
        par, chi = self.par[js], self.chi[js]
        d = self.x[js, 0] + self.x[js, 1] * tau[:, js]
        cz, sz = np.cos(d), np.sin(d)

        def rz(v):
            return np.stack([cz * v[..., 0] - sz * v[..., 1], sz * v[..., 0] + cz * v[..., 1],
                             v[..., 2]], -1)

        qp, qc = qa[:, par], qa[:, chi]
        ok = (valid[:, par] & valid[:, chi] & np.isfinite(qp[..., 0])
              & np.isfinite(qc[..., 0]))
        moving = (np.linalg.norm(gyr[:, par], axis=-1)
                  + np.linalg.norm(gyr[:, chi], axis=-1)) > p.min_rate
        u = qrotate(qp, self.ax_p[js])
        v = rz(qrotate(qc, self.ax_c[js]))
        return par, chi, cz, sz, rz, qp, qc, ok, moving, u, v

    def _with_tilt(self, out, qa, gyr, valid, tau):
        """The hinges' whole axis residual (``hinge_tilt``): ``e = u × v`` of the hinge
        axis seen from both segments has, besides its vertical part (the constraint
        'hinge'), a horizontal one, which the 6D tilts make meaningful: a common turn of
        a finger's segments about their initial vertical (an MCP held abducted, the betas
        of the finger alike) tilts the PIP's axis as it flexes, to first order, where the
        vertical part sees it to second order only. Constraint 'tilt' (its two horizontal
        components per sample, on delta, rho, beta_child, beta_parent; numpy)."""
        m, ex = out
        xs = self._xsum.get('tilt') if self._xsum else None
        Yt, yt, rt, nt = xs if xs is not None else self._tilt_sums(qa, gyr, valid, tau)
        m = dict(m)
        m['tilt'] = (Yt, yt, rt, nt)
        return m, ex

    def _tilt_sums(self, qa, gyr, valid, tau):
        """:meth:`_with_tilt`'s sums (Yt (J, k, k), yt (J, k), rt, nt (J,)) over the
        samples given."""
        p = self.p
        J = self.J
        k = 4 + self.E
        js = self.tilt_j
        par, chi, cz, sz, rz, qp, qc, ok, moving, u, v = self._pair_frames(
            js, qa, gyr, valid, tau)
        e = cross(u, v)[..., :2]
        ez = np.broadcast_to(np.array([0.0, 0.0, 1.0]), v.shape)
        dd = cross(u, cross(ez, v))[..., :2]
        mc = rz(qrotate(qc, self.n_imu[chi]))
        mp = qrotate(qp, self.n_imu[par])
        db_c = -cross(u, cross(mc, v))[..., :2]
        db_p = -cross(cross(mp, u), v)[..., :2]
        use = ok & moving & self.enabled['hinge'][js]
        st = p.sigma_tilt if p.sigma_tilt > 0 else p.sigma_hinge
        w = np.where(use, 1.0 / st ** 2, 0.0)
        H = np.zeros(e.shape + (k,))                                  # (n, T, 2, k)
        H[..., 0] = dd
        if p.rate_state:
            H[..., 1] = dd * tau[:, js, None]
        H[..., 2] = db_c
        H[..., 3] = db_p
        H = np.where(use[..., None, None], H, 0.0)
        e = np.where(use[..., None], e, 0.0)
        Yt, yt = np.zeros((J, k, k)), np.zeros((J, k))
        rt, nt = np.zeros(J), np.zeros(J, dtype=int)
        Yt[js] = np.einsum('nt,ntca,ntcb->tab', w, H, H)
        yt[js] = np.einsum('nt,ntca,ntc->ta', w, H, e)
        rt[js] = np.einsum('nt,ntc,ntc->t', w, e, e)
        nt[js] = 2 * np.count_nonzero(use, axis=0)
        return Yt, yt, rt, nt

    def _with_offsets(self, out, qa, gyr, valid, tau):
        """The measurements on (delta, rho, beta_child, beta_parent) widened by the
        offset states (:meth:`_offsets_on`): the 2d constraint's slopes on them (the
        compiled kernel or numpy, for the 2d joints; the other constraints get zeros
        there), and the constraint
        'off': the samples the 2d constraint does not take (its heading slope too small:
        an MCP not flexed) but whose slope on the joint's own offset is large enough
        (abducted), gated on that offset."""
        m, ex = out
        p = self.p
        J, E = self.J, self.E
        K = 4 + E
        wide = {}
        for name, (Y, y, r, n) in m.items():
            Yw = np.zeros((J, K, K))
            Yw[:, :4, :4] = Y
            yw = np.zeros((J, K))
            yw[:, :4] = y
            wide[name] = (Yw, yw, r, n)
        # the joints the offsets touch: those with an own offset, with the common tilt
        # every 2d joint
        js = self._offset_js()
        if not js.size:
            return wide, ex
        xs = self._xsum.get('off') if self._xsum else None
        if xs is not None and np.array_equal(xs[0], js):     # summed block by block
            Ye, ye, Yo, yo, ro, no = xs[1:]
        else:
            Ye, ye, Yo, yo, ro, no = self._offset_sums(js, qa, gyr, valid, tau)
        Yw, yw, r, n = wide['2d']
        if p.offset_from_2d:
            Yw[js, :, 4:] = Ye
            Yw[js, 4:, :] = np.swapaxes(Ye, 1, 2)
            yw[js, 4:] = ye
        Yf, yf = np.zeros((J, K, K)), np.zeros((J, K))
        rf, nf = np.zeros(J), np.zeros(J, dtype=int)
        Yf[js], yf[js], rf[js], nf[js] = Yo, yo, ro, no
        wide['off'] = (Yf, yf, rf, nf)
        return wide, ex

    def _offset_sums_numpy(self, js, qa, gyr, valid, tau):
        """:meth:`_with_offsets`' sums over the window's samples for the joints ``js``:
        the 2d constraint's slopes on the offset states (Ye (m, K, E), ye (m, E)) and the
        constraint 'off' (Yo (m, K, K), yo (m, K), ro, no (m,))."""
        p = self.p
        E = self.E
        K = 4 + E
        par, chi, cz, sz, rz, qp, qc, ok, moving, u, v = self._pair_frames(
            js, qa, gyr, valid, tau)
        f2 = np.sum(u * v, -1) - self.cos2[js]
        J2 = -u[..., 0] * v[..., 1] + u[..., 1] * v[..., 0]
        use = ok & moving & (np.abs(J2) > p.min_horizontal)
        w = np.where(use, 1.0 / p.sigma_2d ** 2, 0.0)
        so = p.sigma_offset if p.sigma_offset > 0 else p.sigma_2d
        # every slope but delta's and rho's is a vector turned with a segment dotted with
        # v × u (the triple product: u · (m_c × v) = m_c · (v × u)), so v × u is turned
        # back into each IMU frame once, gc = qc* (Rz(-delta) (v × u)), gp = qp* (v × u),
        # and dotted with the IMU-frame vectors there: n_imu, the own offset's axis and
        # the common tilt's (the rotations of these by the samples were most of the cost)
        vu = cross(v, u)
        vz = np.stack([cz * vu[..., 0] + sz * vu[..., 1], cz * vu[..., 1] - sz * vu[..., 0],
                       vu[..., 2]], -1)
        gc = qrotate(qconj(qc), vz)
        gp = qrotate(qconj(qp), vu)
        own = self.slot[js]
        ho = np.flatnonzero(own >= 0)
        nt = len(self._tilt_imu)
        ac = np.zeros((js.size, 3, 2 + nt))        # child: n_imu, own axis, tilts
        ap = np.zeros((js.size, 3, 1 + nt))        # parent: n_imu, tilts
        ac[:, :, 0], ap[:, :, 0] = self.n_imu[chi], self.n_imu[par]
        ac[ho, :, 1] = self._own_imu[own[ho]]
        for k, ti in enumerate(self._tilt_imu):
            ac[:, :, 2 + k], ap[:, :, 1 + k] = ti[chi], ti[par]
        dc = np.matmul(gc[:, :, None, :], ac)[:, :, 0]             # (n, j, 2 + nt)
        dp = np.matmul(gp[:, :, None, :], ap)[:, :, 0]             # (n, j, 1 + nt)
        n_ = qa.shape[0]
        Hall = np.zeros((n_, js.size, K))                             # (n, j, K)
        Hall[..., 0] = J2
        if p.rate_state:
            Hall[..., 1] = J2 * tau[:, js]
        Hall[..., 2] = -dc[..., 0]                 # -u · (m_c × v)
        Hall[..., 3] = dp[..., 0]                  # -(m_p × u) · v
        if ho.size:            # an own offset turns the child: A_c · (v × u)
            Hall[:, ho, 4 + own[ho]] = dc[:, ho, 1]
        if nt:                 # the common tilt: the child's turn minus the parent's
            Hall[..., 4 + E - nt:] = dc[..., 2:] - dp[..., 1:]
        # the sums over the samples as batched products (j, K, n) @ (j, n, .)
        Hw = np.where(use[..., None], Hall * w[..., None], 0.0).transpose(1, 2, 0)
        f2a = np.where(use, f2, 0.0)
        Ye = np.matmul(Hw, np.where(use[..., None], Hall[..., 4:], 0.0).transpose(1, 0, 2))
        ye = np.matmul(Hw[:, 4:], f2a.T[:, :, None])[..., 0]
        je = Hall[:, np.arange(js.size), 4 + np.maximum(own, 0)]
        use_o = (ok & moving & ~use & (own >= 0) & (np.abs(je) > p.min_offset_slope))
        wo = np.where(use_o, 1.0 / so ** 2, 0.0)
        Ho = np.where(use_o[..., None], Hall, 0.0).transpose(1, 0, 2)      # (j, n, K)
        fo = np.where(use_o, f2, 0.0)
        Hwo = np.swapaxes(Ho * wo.T[..., None], 1, 2)                      # (j, K, n)
        Yo = np.matmul(Hwo, Ho)
        yo = np.matmul(Hwo, fo.T[:, :, None])[..., 0]
        ro = np.sum(wo * fo * fo, 0)
        no = np.count_nonzero(use_o, axis=0)
        return Ye, ye, Yo, yo, ro, no

    def _offset_sums_compiled(self, kern, js, qa, gyr, valid, tau):
        """:meth:`_offset_sums_numpy` by ``kern.chain_offsets`` (within rounding)."""
        p = self.p
        E0, E = self.off_j.size, self.E
        nt = E - E0
        K, m = 4 + E, js.size
        c = np.ascontiguousarray
        table = c(np.stack([js, self.par[js], self.chi[js], self.slot[js]], -1), dtype=float)
        tilt = (c(np.stack(self._tilt_imu), dtype=float) if nt
                else np.zeros((0, self.S, 3)))
        so = p.sigma_offset if p.sigma_offset > 0 else p.sigma_2d
        Ye, ye = np.empty((m, K, E)), np.empty((m, E))
        Yo, yo = np.empty((m, K, K)), np.empty((m, K))
        ro, no = np.empty(m), np.empty(m)
        kern.chain_offsets(
            c(qa, float), c(gyr, float), c(valid, bool), c(tau, float), c(self.x, float),
            table, c(self.ax_p, float), c(self.ax_c, float), c(self.n_imu, float),
            c(self.cos2, float), c(self._own_imu, float).reshape(-1, 3), tilt,
            (float(p.min_rate), float(p.min_horizontal), float(p.sigma_2d), float(so),
             float(p.min_offset_slope), float(p.rate_state), float(p.offset_from_2d)),
            Ye, ye, Yo, yo, ro, no, qa.shape[0], (self.S, self.J, m, E0, nt))
        return Ye, ye, Yo, yo, ro, no.astype(int)

    def _measure_compiled(self, kern, qa, gyr, acc, prev, valid, tau, ref):
        """:meth:`_measure_numpy` by ``kern.chain_measure`` (within rounding, ~1e-16)."""
        p = self.p
        J = self.J
        k = 4 if self.beta_on else 2
        c = np.ascontiguousarray
        Y, y = np.empty((3, J, k, k)), np.empty((3, J, k))
        r, cnt, ex = np.empty((3, J)), np.empty((3, J)), np.empty(J)
        table = c(np.stack([self.par, self.chi, self.enabled['hinge'], self.enabled['2d'],
                            self.enabled['acc']], -1), dtype=float)
        use_ref = p.min_excursion > 0
        kern.chain_measure(
            c(qa, float), c(gyr, float), c(acc, float), c(prev, float), c(valid, bool),
            c(tau, float), c(self.x, float), table, c(self.ax_p, float), c(self.ax_c, float),
            c(self.n_imu, float), c(self.cos2, float), c(self.r_p, float),
            c(self.r_c, float), c(ref, float) if use_ref else None,
            (float(p.min_rate), float(p.min_horizontal), float(p.sigma_hinge),
             float(p.sigma_2d), float(p.sigma_acc), float(p.min_acc), self.rate / self.d,
             float(p.rate_state), float(self.beta_on)),
            Y, y, r, cnt, ex, qa.shape[0], (self.S, J))
        out = {name: (Y[i], y[i], r[i], cnt[i].astype(int)) for i, name in enumerate(_CONS)}
        return out, (ex if use_ref else None)

    def _measure_numpy(self, qa, gyr, acc, prev, valid, tau, ref):
        """Per constraint: information Y (J, k, k), gradient y (J, k), weighted residual
        sum r (J,) and count n (J,) over measured samples (n, ...) of a window (one block
        of it), with the correction ``delta + rho tau`` of each sample; and the excursion
        (J,) from ``ref`` (S, 4), the window's first measured sample (None without the
        excursion gate)."""
        p = self.p
        d = self.x[:, 0] + self.x[:, 1] * tau                    # (n, J)
        cz, sz = np.cos(d), np.sin(d)

        def rz(v):
            return np.stack([cz * v[..., 0] - sz * v[..., 1], sz * v[..., 0] + cz * v[..., 1],
                             v[..., 2]], -1)

        qp, qc = qa[:, self.par], qa[:, self.chi]
        ok = (valid[:, self.par] & valid[:, self.chi] & np.isfinite(qp[..., 0])
              & np.isfinite(qc[..., 0]))
        gp, gc = gyr[:, self.par], gyr[:, self.chi]
        moving = (np.linalg.norm(gp, axis=-1) + np.linalg.norm(gc, axis=-1)) > p.min_rate
        u = qrotate(qp, self.ax_p)
        v = rz(qrotate(qc, self.ax_c))
        out = {}
        jb = jp = jb2 = jp2 = None
        if self.beta_on:
            # a change of beta turns the segment's vectors about its n (global N)
            m = cross(rz(qrotate(qc, self.n_imu[self.chi])), v)
            mp = cross(qrotate(qp, self.n_imu[self.par]), u)
            jb = -(u[..., 0] * m[..., 1] - u[..., 1] * m[..., 0])
            jp = -(mp[..., 0] * v[..., 1] - mp[..., 1] * v[..., 0])
            jb2 = -np.sum(u * m, -1)
            jp2 = -np.sum(mp * v, -1)
        # hinge
        f = u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
        Jd = u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1]
        mag = np.hypot(u[..., 0], u[..., 1]) * np.hypot(v[..., 0], v[..., 1])
        use = (ok & moving & self.enabled['hinge'] & (Jd > p.min_horizontal ** 2)
               & (mag > p.min_horizontal ** 2))
        w = np.where(use, 1.0 / (p.sigma_hinge ** 2 * np.maximum(mag, 1e-9)), 0.0)
        out['hinge'] = self._sums(w, f, Jd, tau, jb, jp)
        # 2d: no axial rotation
        f2 = np.sum(u * v, -1) - self.cos2
        J2 = -u[..., 0] * v[..., 1] + u[..., 1] * v[..., 0]
        use2 = ok & moving & self.enabled['2d'] & (np.abs(J2) > p.min_horizontal)
        w2 = np.where(use2, 1.0 / p.sigma_2d ** 2, 0.0)
        out['2d'] = self._sums(w2, f2, J2, tau, jb2, jp2)
        # joint-centre acceleration
        en = self.enabled['acc']
        if en.any():
            dgyr = (gyr - prev) * (self.rate / self.d)
            ap = self._centre(acc[:, self.par], gp, dgyr[:, self.par], self.r_p)
            ac = self._centre(acc[:, self.chi], gc, dgyr[:, self.chi], self.r_c)
            ua = qrotate(qp, ap)
            va = rz(qrotate(qc, ac))
            fa = ua[..., 0] * va[..., 1] - ua[..., 1] * va[..., 0]
            Ja = ua[..., 0] * va[..., 0] + ua[..., 1] * va[..., 1]
            nu = np.hypot(ua[..., 0], ua[..., 1])
            nv = np.hypot(va[..., 0], va[..., 1])
            fin = np.isfinite(fa) & np.isfinite(Ja)
            use3 = ok & en & fin & (nu > p.min_acc) & (nv > p.min_acc) & (Ja > 0.0)
            w3 = np.where(use3, 1.0 / (p.sigma_acc ** 2 * np.maximum(nu * nv, 1e-9)), 0.0)
            out['acc'] = self._sums(w3, np.where(use3, fa, 0.0), np.where(use3, Ja, 0.0), tau)
        else:
            out['acc'] = self._sums(np.zeros_like(f), f, f, tau)
        ex = self._excursion(qa, ref) if p.min_excursion > 0 else None
        return out, ex

    @staticmethod
    def _centre(acc, w, dw, r):
        return acc + cross(dw, r) + cross(w, cross(w, r))

    def _excursion(self, qa: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """(J,) the largest turn (rad) of either of each joint's IMUs away from its
        orientation at the window's first measured sample ``ref`` (invalid: 0)."""
        ang = qangle(qmul(qa, qconj(ref[None])))
        ang = np.max(np.where(np.isfinite(ang), ang, 0.0), axis=0)
        return np.maximum(ang[self.par], ang[self.chi])

    def _sums(self, w, f, Jd, tau, jb=None, jp=None):
        """Sums over the samples (n, J) with weight w > 0 (the others, NaN included, are
        zeroed first); with the mounting headings, on (delta, rho, beta_child, beta_parent)
        (jb, jp: the slopes on the betas; None: zero)."""
        used = w > 0
        f = np.where(used, f, 0.0)
        Jd = np.where(used, Jd, 0.0)
        cols = [Jd, Jd * tau if self.p.rate_state else 0.0 * tau]
        if self.beta_on:
            cols += [0.0 * tau if jb is None else np.where(used, jb, 0.0),
                     0.0 * tau if jp is None else np.where(used, jp, 0.0)]
        H = np.stack(cols, -1)                                        # (n, J, 2 or 4)
        Y = np.einsum('nj,nja,njb->jab', w, H, H)
        y = np.einsum('nj,nja,nj->ja', w, H, f)
        r = np.einsum('nj,nj,nj->j', w, f, f)
        n = np.count_nonzero(used, axis=0)
        return Y, y, r, n

    # ------------------------------------------------------------------ window
    def _measure_blocks(self, qa, gyr, acc, prev, valid, tau):
        """A whole window's measured samples, in the blocks of ``sub`` samples that
        streaming measures (the same sums in the same order)."""
        tot = None
        for a in range(0, qa.shape[0], self.sub):
            b = min(qa.shape[0], a + self.sub)
            part = self._measure(qa[a:b], gyr[a:b], acc[a:b], prev[a:b], valid[a:b],
                                 tau[a:b], qa[0])
            tot = part if tot is None else self._add(tot, part)
            if self.E or self.tilt_j.size:
                self._xsum = self._extra_sums(qa[a:b], gyr[a:b], valid[a:b], tau[a:b],
                                              None if a == 0 else self._xsum)
        return tot

    @staticmethod
    def _add(tot, part):
        m, ex = tot
        m2, ex2 = part
        out = {c: tuple(x + y for x, y in zip(m[c], m2[c])) for c in m}
        return out, (None if ex is None else np.maximum(ex, ex2))

    def _window(self, tot, T, rest_t) -> None:
        """The window's measurements (:meth:`_measure` summed over its blocks): the
        excursion gate, the consistency gates per constraint, the update and the
        prediction through the window."""
        m, ex = tot
        p = self.p
        if ex is not None and self.W > 1:
            # a window counts only if the joint's segments turned far enough in it
            still = ~(ex > p.min_excursion)
            if still.any():
                m = {c: (np.where(still[:, None, None], 0.0, Y),
                         np.where(still[:, None], 0.0, y), np.where(still, 0.0, r),
                         np.where(still, 0, n)) for c, (Y, y, r, n) in m.items()}
        k = 4 + self.E if self.beta_on else 2
        names = [name for name in _CONS + (('off',) if self.E else ())
                 + (('tilt',) if self.tilt_j.size else ())]
        res = self._gates_at_once(m, names, k) if self.gates_at_once else None
        if res is None:
            res = self._gates_in_turn(m, names, k)
        Ysum, ysum, switched = res
        # a joint reset to 6D in this window takes none of it (linearised at the old state)
        Ysum[switched] = 0.0
        ysum[switched] = 0.0
        if self.beta_on:
            self._update_full(Ysum, ysum)
            self._predict_full(T, rest_t)
        else:
            self._update(Ysum, ysum)
            self._predict(T, rest_t)
        self.windows_done += 1

    def _gates_in_turn(self, m, names, k):
        """The consistency gates of the window's constraints ``names``, one after the
        other (each one's relock or a constraint switched off changes the covariance that
        the next one is gated on); returns (Ysum (J, k, k), ysum (J, k), the joints
        switched off now)."""
        p = self.p
        c = 1.0 / p.correlated
        Ysum = np.zeros((self.J, k, k))
        ysum = np.zeros((self.J, k))
        switched = np.zeros(self.J, dtype=bool)
        for name in names:
            Y, y, r, n = m[name]
            cnt = self.counts[name]
            # the state the constraint is gated on: delta, the offset, beta_child
            L = {'off': 4, 'tilt': 2}.get(name, 0)
            ar, lc = np.arange(self.J), self._lead(L)
            inform = self.enabled[name] & (Y[ar, lc, lc] > p.min_information)
            if not inform.any():
                continue
            cnt['windows'] += inform
            Y00 = np.maximum(Y[ar, lc, lc], 1e-12)
            scale = np.ones(self.J)
            rej_r = np.zeros(self.J, dtype=bool)
            rej_i = np.zeros(self.J, dtype=bool)
            relock = np.zeros(self.J, dtype=bool)
            if p.gates:
                rss = c * np.maximum(r - y[ar, lc] ** 2 / Y00, 0.0)
                dof = np.maximum(c * n - 1.0, 1.0)
                rej_r = inform & (rss > chi2_upper(1.0 - p.gate_alpha, dof))
                down = inform & ~rej_r & (rss > dof)
                scale = np.where(down, dof / np.maximum(rss, 1e-12), 1.0)
                cnt['downweighted'] += down
                nu = -y[ar, lc] / Y00
                var = 1.0 / (c * scale * Y00) + self._var_gated(L)
                bad_i = inform & ~rej_r & (nu * nu / var > self._q_innov)
                streak = np.where(bad_i, self._streak[name] + 1, 0)
                relock = bad_i & (streak >= max(1, p.relock))
                rej_i = bad_i & ~relock
                self._streak[name] = np.where(relock, 0, streak)
                cnt['rejected_residual'] += rej_r
                cnt['rejected_innovation'] += rej_i
                cnt['relocked'] += relock
                if relock.any():
                    if L:
                        jr = self._gated_index(L)[relock]
                        self.P[jr, jr] += nu[relock] ** 2
                    elif self.beta_on:
                        jr = np.flatnonzero(relock)
                        self.P[jr, jr] += nu[relock] ** 2
                    else:
                        self.P[relock, 0, 0] += nu[relock] ** 2
            acc_ = inform & ~rej_r & ~rej_i
            cnt['used'] += acc_
            s = np.where(acc_, c * scale, 0.0)
            Ysum += s[:, None, None] * Y
            ysum += s[:, None] * y
            if not L:              # the offsets and tilts do not decide a joint's trust
                switched |= self._history(name, inform, rej_r | rej_i)
        return Ysum, ysum, switched

    def _gates_at_once(self, m, names, k):
        """:meth:`_gates_in_turn` for all constraints at once (the same numbers), or None
        without having changed anything when one of them relocks or is switched off (the
        next ones would be gated on the covariance that changes: then in turn)."""
        p = self.p
        J = self.J
        c = 1.0 / p.correlated
        Ls = [{'off': 4, 'tilt': 2}.get(name, 0) for name in names]
        ci = np.arange(len(names))[:, None]
        lc = np.array([self._lead(L) for L in Ls])                   # (C, J)
        Ys = np.array([m[name][0] for name in names])                # (C, J, k, k)
        ys = np.array([m[name][1] for name in names])
        Yl = Ys[ci, np.arange(J), lc, lc]
        yl = ys[ci, np.arange(J), lc]
        en = np.array([self.enabled[name] for name in names])
        inform = en & (Yl > p.min_information)
        called = inform.any(axis=1)         # (the constraints _gates_in_turn looks at)
        Ysum = np.zeros((J, k, k))
        ysum = np.zeros((J, k))
        switched = np.zeros(J, dtype=bool)
        if not called.any():
            return Ysum, ysum, switched
        Y00 = np.maximum(Yl, 1e-12)
        scale = np.ones(Yl.shape)
        rej_r = np.zeros(Yl.shape, dtype=bool)
        rej_i = rej_r
        if p.gates:
            rs = np.array([m[name][2] for name in names])
            ns = np.array([m[name][3] for name in names])
            rss = c * np.maximum(rs - yl ** 2 / Y00, 0.0)
            dof = np.maximum(c * ns - 1.0, 1.0)
            q = np.full(dof.shape, np.inf)
            q[inform] = chi2_upper(1.0 - p.gate_alpha, dof[inform])
            rej_r = inform & (rss > q)
            down = inform & ~rej_r & (rss > dof)
            scale = np.where(down, dof / np.maximum(rss, 1e-12), 1.0)
            nu = -yl / Y00
            var = 1.0 / (c * scale * Y00) + self._var_gated_all(Ls)
            rej_i = inform & ~rej_r & (nu * nu / var > self._q_innov)
            prev = np.array([self._streak[name] for name in names])
            streak = np.where(rej_i, prev + 1, 0)
            if (rej_i & (streak >= max(1, p.relock))).any():
                return None                 # a relock: in turn
            streak = np.where(called[:, None], streak, prev)
            hist = [i for i, L in enumerate(Ls) if L == 0 and called[i]]
            if hist:                        # _history's rings, on copies
                hn = [names[i] for i in hist]
                h = np.array([self._hist[name] for name in hn])      # (H, D, J)
                ptr = np.array([self._hist_i[name] for name in hn])  # (H, J)
                hi, hj = np.nonzero(inform[hist])
                h[hi, ptr[hi, hj], hj] = (rej_r | rej_i)[hist][hi, hj]
                ptr[hi, hj] = (ptr[hi, hj] + 1) % h.shape[1]
                seen = np.sum(h >= 0, axis=1)
                share = np.sum(h == 1, axis=1) / np.maximum(seen, 1)
                enough = en[hist] & (seen >= max(1, p.disable_min))
                if (enough & inform[hist] & (share > p.disable_share)).any():
                    return None             # a constraint switched off: in turn
                self.trusted = self.trusted | (enough & (share <= p.probation_share)).any(0)
                for r, name in enumerate(hn):
                    self._hist[name], self._hist_i[name] = h[r], ptr[r]
        acc_ = inform & ~rej_r & ~rej_i
        s = np.where(acc_, c * scale, 0.0)
        for i, name in enumerate(names):
            if not called[i]:
                continue
            cnt = self.counts[name]
            cnt['windows'] += inform[i]
            if p.gates:
                cnt['downweighted'] += down[i]
                cnt['rejected_residual'] += rej_r[i]
                cnt['rejected_innovation'] += rej_i[i]
                self._streak[name] = streak[i]
            cnt['used'] += acc_[i]
            Ysum += s[i, :, None, None] * Ys[i]
            ysum += s[i, :, None] * ys[i]
        return Ysum, ysum, switched

    def _var_gated_all(self, Ls: list) -> np.ndarray:
        """(C, J) :meth:`_var_gated` of each state L in ``Ls``."""
        if not self.beta_on:
            return np.array([self._var_gated(L) for L in Ls])
        dg = np.diagonal(self.P)
        idx = np.array([np.arange(self.J) if L == 0 else self._gated_index(L) for L in Ls])
        return dg[idx]

    def _history(self, name: str, inform: np.ndarray, rejected: np.ndarray) -> np.ndarray:
        """Remember the outcome of each informative window; switch a constraint off whose
        recent windows were mostly rejected (its joint back to plain 6D); returns the
        joints switched off now."""
        p = self.p
        if not p.gates:
            return np.zeros(self.J, dtype=bool)
        h = self._hist[name]               # a ring per joint: only informative windows
        cols = np.flatnonzero(inform)
        ptr = self._hist_i[name]
        h[ptr[cols], cols] = rejected[cols]
        ptr[cols] = (ptr[cols] + 1) % h.shape[0]
        seen = np.sum(h >= 0, axis=0)
        share = np.sum(h == 1, axis=0) / np.maximum(seen, 1)
        off = (self.enabled[name] & inform & (seen >= max(1, p.disable_min))
               & (share > p.disable_share))
        passed = (self.enabled[name] & ~off & (seen >= max(1, p.disable_min))
                  & (share <= p.probation_share))
        self.trusted = self.trusted | passed
        if off.any():
            self.trusted = self.trusted & ~off
            self.enabled[name] = self.enabled[name] & ~off
            self.counts[name]['disabled'] += off
            self.x[off, 0] = self._plain[off]
            self.x[off, 1] = 0.0
            P0 = self._p0()
            # plain 6D's relative heading has drifted for t_moving (at most 1 rad std)
            P0[:, 0, 0] = np.minimum(P0[:, 0, 0] + 2.0 * p.bias_stability ** 2
                                     * self.t_moving ** 2, 1.0)
            if self.beta_on:       # the joint's rows start afresh, uncorrelated
                J = self.J
                for j in np.flatnonzero(off):
                    for i in (j, J + j):
                        self.P[i, :] = 0.0
                        self.P[:, i] = 0.0
                    self.P[j, j] = P0[j, 0, 0]
                    self.P[J + j, J + j] = P0[j, 1, 1]
                    if self.slot[j] >= 0:       # its offset too, back to its prior
                        i = 2 * J + self.S + self.slot[j]
                        self.P[i, :] = 0.0
                        self.P[:, i] = 0.0
                        self.P[i, i] = self.st_sd[self.slot[j]] ** 2
                        self.eps[self.slot[j]] = 0.0
                if self.E:
                    self._axes()
            else:
                self.P[off] = P0[off]
        return off

    def _update(self, Y: np.ndarray, y: np.ndarray) -> None:
        """Information-form update per joint: ``P = (P^-1 + Y)^-1``, ``x -= P y``."""
        p = self.p
        use = Y[:, 0, 0] > 0
        if not use.any():
            return
        P = self.P[use]
        if not p.rate_state:
            P = P.copy()
            P[:, 1, 1] = 1.0            # a dummy rate variance; its information is zero
        Pn = np.linalg.inv(np.linalg.inv(P) + Y[use])
        Pn = 0.5 * (Pn + np.swapaxes(Pn, 1, 2))
        dx = -np.einsum('jab,jb->ja', Pn, y[use])
        lim = np.array([p.max_step, p.max_step / max(p.window, 1e-9)])
        dx = np.clip(dx, -lim, lim)
        if not p.rate_state:
            dx[:, 1] = 0.0
            Pn[:, 1, :] = 0.0
            Pn[:, :, 1] = 0.0
        self.P[use] = Pn
        self.x[use] += dx

    def _update_full(self, Y: np.ndarray, y: np.ndarray) -> None:
        """:meth:`_update` on (delta, rho, beta) (Y (J, 4, 4), y (J, 4) per joint on
        (delta_j, rho_j, beta_child, beta_parent))."""
        p = self.p
        J, S = self.J, self.S
        if not (Y[:, 0, 0] > 0).any():
            return
        E = self.E
        nx = 2 * J + S + E
        idx, flat, lim = self._full_layout()
        # scattered sums in the order of the entries (np.add.at's numbers, cheaper)
        Yf = np.bincount(flat, weights=Y.ravel(), minlength=nx * nx).reshape(nx, nx)
        yf = np.bincount(idx.ravel(), weights=y.ravel(), minlength=nx)
        P = self.P.copy()
        if not p.rate_state:
            P[J:2 * J, J:2 * J] = np.eye(J)     # dummy rate variances; no information
        Pn = np.linalg.inv(np.linalg.inv(P) + Yf)
        Pn = 0.5 * (Pn + Pn.T)
        dx = np.clip(-Pn @ yf, -lim, lim)
        if not p.rate_state:
            dx[J:2 * J] = 0.0
            Pn[J:2 * J, :] = 0.0
            Pn[:, J:2 * J] = 0.0
        if E and p.offset_bound > 0:
            dx = self._bound(dx, Pn)
        self.P = Pn
        self.x[:, 0] += dx[:J]
        self.x[:, 1] += dx[J:2 * J]
        self.beta = self.beta + dx[2 * J:2 * J + S]
        if E:
            self.eps = self.eps + dx[2 * J + S:]
        self._axes()

    def _full_layout(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For :meth:`_update_full`: each joint's indices in the full state (J, 4 + E),
        those of its (4 + E)^2 entries in the flat (nx * nx) matrix, and the largest step
        of each state; kept while E and the largest steps stay."""
        J, S, E = self.J, self.S, self.E
        key = (E, self.p.max_step, self.p.window)
        if getattr(self, '_layout_key', None) != key:
            nx = 2 * J + S + E
            ar = np.arange(J)
            cols = [ar, J + ar, 2 * J + self.chi, 2 * J + self.par]
            cols += [np.full(J, 2 * J + S + e) for e in range(E)]
            idx = np.stack(cols, -1)
            flat = (idx[:, :, None] * nx + idx[:, None, :]).ravel()
            p = self.p
            lim = np.concatenate([np.full(J, p.max_step),
                                  np.full(J, p.max_step / max(p.window, 1e-9)),
                                  np.full(S + E, p.max_step)])
            self._layout = (idx, flat, lim)
            self._layout_key = key
        return self._layout

    def _bound(self, dx: np.ndarray, P: np.ndarray) -> np.ndarray:
        """The step dx of the full state with every offset state kept within
        ``offset_bound`` times its prior std (b_e) of zero: the updated estimate projected
        onto the bounds of the states that would leave them, in the metric of the updated
        covariance P (the estimate that maximises the posterior subject to eps_A = +-b_A:
        ``x -= P[:, A] P[A, A]^-1 (eps_A - b_A)``, the others following through their
        correlations), the active set grown until no state is outside; P itself is kept
        (the bound is a constraint on the estimate, not a measurement). Counted per state
        in :attr:`bound_hits`. The same numbers in batch and streaming (per window)."""
        i0 = 2 * self.J + self.S
        b = self.p.offset_bound * self.st_sd
        act = np.zeros(self.E, dtype=bool)
        tgt = np.zeros(self.E)
        for _ in range(self.E):
            eps = self.eps + dx[i0:]
            out = ~act & (np.abs(eps) > b)
            if not out.any():
                break
            tgt[out] = np.sign(eps[out]) * b[out]
            act |= out
            A = i0 + np.flatnonzero(act)
            dx = dx - P[:, A] @ np.linalg.solve(P[np.ix_(A, A)], eps[act] - tgt[act])
        if act.any():
            self.bound_hits[act] += 1
        return dx

    def _predict_full(self, T: np.ndarray, rest_t: np.ndarray) -> None:
        """:meth:`_predict` on (delta, rho, beta) (the betas are constant): ``F P F^T``
        with F the identity but for ``delta_j += T_j rho_j`` and ``rho_j *= a_j`` (the
        rate's forgetting at rest), written as the rows and columns it changes."""
        p = self.p
        J = self.J
        nx = self.P.shape[0]
        q = np.zeros(nx)
        q[:J] = p.drift ** 2 * T
        P = self.P.copy()
        if p.rate_state:
            q[J:2 * J] = p.bias_rw ** 2 * T
            a = None
            if p.rest_forget > 0:
                a = np.exp(-rest_t / p.rest_forget)
                q[J:2 * J] += (1.0 - a * a) * (p.bias_rw ** 2 * p.rest_forget)
            self.x[:, 0] = self.x[:, 0] + T * self.x[:, 1]
            P[:J] += T[:, None] * P[J:2 * J]           # F P: the rows
            P[:, :J] += P[:, J:2 * J] * T              # (F P) F^T: the columns
            if a is not None:
                self.x[:, 1] = a * self.x[:, 1]
                P[J:2 * J] *= a[:, None]
                P[:, J:2 * J] *= a
        P[np.arange(nx), np.arange(nx)] += q
        self.P = P
        self.t_moving += T

    def _predict(self, T: np.ndarray, rest_t: np.ndarray) -> None:
        """Through the window: ``delta += rho T`` (T: moving time), rate forgetting at
        rest, process noise."""
        p = self.p
        F = np.zeros((self.J, 2, 2))
        F[:, 0, 0] = 1.0
        F[:, 1, 1] = 1.0
        if p.rate_state:
            F[:, 0, 1] = T
            if p.rest_forget > 0:
                F[:, 1, 1] = np.exp(-rest_t / p.rest_forget)
        self.x = np.einsum('jab,jb->ja', F, self.x)
        P = np.einsum('jab,jbc,jdc->jad', F, self.P, F)
        P[:, 0, 0] += p.drift ** 2 * T
        if p.rate_state:
            P[:, 1, 1] += p.bias_rw ** 2 * T
            if p.rest_forget > 0:       # at rest the rate's uncertainty returns to a prior
                a2 = np.exp(-2.0 * rest_t / p.rest_forget)
                P[:, 1, 1] += (1.0 - a2) * (p.bias_rw ** 2 * p.rest_forget)
        self.P = P
        self.t_moving += T

    # ------------------------------------------------------------------ streaming
    def _push(self, gyr: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Remember this sample's rates; returns those of d samples before (NaN: none)."""
        k = self._g % self.d
        prev = self._ring[k].copy()
        self._ring[k] = np.where(valid[:, None], gyr, np.nan)
        self._g += 1
        return prev

    def update(self, q6: np.ndarray, gyr: np.ndarray, acc: np.ndarray, rest: np.ndarray,
               valid: np.ndarray | None = None) -> np.ndarray:
        """One sample; returns the segment headings h (S,) for it (``apply_headings``)."""
        return self.headings(self.update_joints(q6, gyr, acc, rest, valid))

    def update_joints(self, q6: np.ndarray, gyr: np.ndarray, acc: np.ndarray,
                      rest: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """:meth:`update`, returning the joint offsets delta (J,) of the sample."""
        valid = np.ones(self.S, dtype=bool) if valid is None else np.asarray(valid, bool)
        rest = np.asarray(rest, dtype=bool)
        kern = self.kernels
        if kern is not None and hasattr(kern, 'chain_sample'):
            out = self._sample_compiled(kern, q6, gyr, acc, rest, valid)
            if out is not None:
                return out
        prev = self._push(np.asarray(gyr, dtype=float), valid)
        mv = self._joint_moving(rest) if rest.any() else None     # None: every joint moves
        return self._sample(q6, gyr, acc, prev, valid, mv)

    def _sample_compiled(self, kern, q6, gyr, acc, rest, valid) -> np.ndarray | None:
        """:meth:`_push` and :meth:`_sample` by ``kern.chain_sample`` (the same numbers);
        None, nothing done, when an input is not an array the kernel takes (then numpy)."""
        i = self._n
        j = i // self.d if i % self.d == 0 else -1
        out = np.empty(self.J)
        try:
            kern.chain_sample(q6, gyr, acc, rest, valid, self._ring, *self._buf, self._tau,
                              self._rest_t, self.x, self.trusted, self._plain, self._pc, out,
                              (self.S, self.J, self.d, self.W, self._g % self.d, j),
                              1.0 / self.rate)
        except (TypeError, ValueError):
            return None
        self._g += 1
        self._advance(j)
        return out

    def _sample(self, q6, gyr, acc, prev, valid, mv) -> np.ndarray:
        """The correction (joint offsets) of one sample, then buffer it (a full window is
        measured)."""
        out = self._delta_out(self._tau)
        i = self._n
        j = i // self.d if i % self.d == 0 else -1
        if j >= 0:
            bq, bg, ba, bp, bv, bt = self._buf
            bq[j], bg[j], ba[j], bp[j], bv[j], bt[j] = q6, gyr, acc, prev, valid, self._tau
        dt = 1.0 / self.rate
        if mv is None:
            self._tau = self._tau + dt
        else:
            self._tau = self._tau + dt * mv
            self._rest_t = self._rest_t + dt * ~mv
        self._advance(j)
        return out

    def _advance(self, j: int) -> None:
        """After a sample went into row j of the window's buffer (-1: not measured): a
        block complete is measured, a window complete is ended (:meth:`_window`)."""
        if j >= 0:
            k = j + 1
            if k % self.sub == 0 or k == self.W:        # a block is complete: measure it
                bq, bg, ba, bp, bv, bt = self._buf
                a = (k - 1) // self.sub * self.sub
                part = self._measure(bq[a:k], bg[a:k], ba[a:k], bp[a:k], bv[a:k], bt[a:k],
                                     bq[0])
                self._tot = part if a == 0 else self._add(self._tot, part)
                if self.E or self.tilt_j.size:
                    self._xsum = self._extra_sums(bq[a:k], bg[a:k], bv[a:k], bt[a:k],
                                                  None if a == 0 else self._xsum)
        self._n += 1
        if self._n == self.span:
            tot = self._tot
            if self.E or self.tilt_j.size:
                bq, bg, _, _, bv, bt = self._buf
                tot = self._extras(tot, bq, bg, bv, bt)
            self._window(tot, self._tau, self._rest_t)
            self._n = 0
            self._tau = np.zeros(self.J)
            self._rest_t = np.zeros(self.J)

    # ------------------------------------------------------------------ batch
    def batch(self, q6: np.ndarray, gyr: np.ndarray, acc: np.ndarray, rest: np.ndarray,
              valid: np.ndarray | None = None) -> np.ndarray:
        """The whole recording (N, S, ...) at once; returns the headings (N, S), the same
        numbers as :meth:`update` sample by sample (whole windows are measured as one
        block, a window begun before or left open at the end goes sample by sample)."""
        return self.headings(self.batch_joints(q6, gyr, acc, rest, valid))

    def batch_joints(self, q6: np.ndarray, gyr: np.ndarray, acc: np.ndarray,
                     rest: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """:meth:`batch`, returning the joint offsets (N, J)."""
        n = q6.shape[0]
        gyr = np.asarray(gyr, dtype=float)
        valid = (np.ones((n, self.S), dtype=bool) if valid is None
                 else np.asarray(valid, dtype=bool))
        mv = self._joint_moving(np.asarray(rest, dtype=bool))
        prev = np.zeros(gyr.shape)
        d = self.d
        g0 = self._g
        head = min(d, n)
        for i in range(head):                      # the ring carries the samples before
            prev[i] = self._push(gyr[i], valid[i])
        if n > d:
            prev[d:] = np.where(valid[:-d, :, None], gyr[:-d], np.nan)
            for i in range(max(head, n - d), n):
                self._ring[(g0 + i) % d] = np.where(valid[i][:, None], gyr[i], np.nan)
        self._g = g0 + n
        dt = 1.0 / self.rate
        out = np.zeros((n, self.J))
        a = 0
        while a < n:
            if self._n or n - a < self.span:
                b = min(n, a + self.span - self._n)
                for i in range(a, b):
                    out[i] = self._sample(q6[i], gyr[i], acc[i], prev[i], valid[i], mv[i])
                a = b
                continue
            b = a + self.span
            cum = np.cumsum(dt * mv[a:b], axis=0)
            rest_t = np.cumsum(dt * ~mv[a:b], axis=0)[-1]
            tau = np.concatenate([np.zeros((1, self.J)), cum[:-1]])
            out[a:b] = self._delta_out(tau)
            sel = slice(a, b, d)
            blk = [np.ascontiguousarray(v[sel]) for v in (q6, gyr, acc, prev, valid)]
            tw = np.ascontiguousarray(tau[::d])
            tot = self._measure_blocks(*blk, tw)
            if self.E or self.tilt_j.size:
                tot = self._extras(tot, blk[0], blk[1], blk[4], tw)
            self._window(tot, cum[-1], rest_t)
            a = b
        return out

    def summary(self) -> dict:
        """Counters per constraint and joint name (only constraints a joint uses)."""
        out = {}
        for k, j in enumerate(self.chain.joints):
            out[j.name] = {c: {key: int(self.counts[c][key][k]) for key in COUNT_KEYS}
                           for c in j.use}
            for c in j.use:
                out[j.name][c]['enabled'] = bool(self.enabled[c][k])
        return out


def initial_headings(chain: Chain, q6: np.ndarray, gyr: np.ndarray, acc: np.ndarray,
                     rate: float, params: ChainParams | None = None,
                     mount: np.ndarray | None = None) -> np.ndarray:
    """Segment headings (S,) that best fit the hinge and joint-centre constraints over the
    samples given (e.g. the first 20 s of a recording without a reference), for a start
    far from the truth: per joint the offset maximising ``sum w u · Rz(delta) v`` in
    closed form, ``delta = -atan2(sum w (u × v)_z, sum w (u · v)_h)``; a joint with
    neither constraint (or no information) keeps its 6D relative heading (0). Roots get 0."""
    c = ChainCorrector(chain, rate, params, mount)
    p = c.p
    n = q6.shape[0]
    prev = np.full(gyr.shape, np.nan)
    d = c.d
    if n > d:
        prev[d:] = gyr[:-d]
    qp, qc = q6[:, c.par], q6[:, c.chi]
    moving = (np.linalg.norm(gyr[:, c.par], axis=-1)
              + np.linalg.norm(gyr[:, c.chi], axis=-1)) > p.min_rate
    A = np.zeros(c.J)
    B = np.zeros(c.J)
    pairs = []
    hinge = c.uses['hinge']
    u = qrotate(qp, c.ax_p)
    v = qrotate(qc, c.ax_c)
    w = (moving & hinge & np.isfinite(u[..., 0]) & np.isfinite(v[..., 0])).astype(float)
    pairs.append((w, u, v))
    if c.uses['acc'].any():
        dg = (gyr - prev) * (rate / d)
        ap = c._centre(acc[:, c.par], gyr[:, c.par], dg[:, c.par], c.r_p)
        ac = c._centre(acc[:, c.chi], gyr[:, c.chi], dg[:, c.chi], c.r_c)
        ua, va = qrotate(qp, ap), qrotate(qc, ac)
        ok = np.isfinite(ua[..., 0]) & np.isfinite(va[..., 0])
        wa = np.where(ok & c.uses['acc'] & ~hinge, 1.0, 0.0)
        pairs.append((wa, np.where(ok[..., None], ua, 0.0),
                      np.where(ok[..., None], va, 0.0)))
    for w, u, v in pairs:
        w = np.where(np.isfinite(w), w, 0.0)
        u = np.where(np.isfinite(u), u, 0.0)
        v = np.where(np.isfinite(v), v, 0.0)
        # u · Rz(delta) v = cos(delta) (u · v)_h + sin(delta) (u × v)_z (horizontal parts)
        A += np.sum(w * (u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1]), 0)
        B += np.sum(w * (u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]), 0)
    delta = np.where(np.hypot(A, B) > 0, -np.arctan2(B, A), 0.0)
    return delta @ c.path.T
