"""Method M3: magnetometer-free and drift-free heading from joint constraints.

M2 takes every segment's heading from the initial pose only; gyroscope bias instability
then makes the relative headings between segments drift (paper, Discussion). M3 keeps each
relative heading where the initial-pose alignment put it by estimating, per joint j, a
heading offset ``Delta_j`` (rotation about the global vertical) between the parent's and
the child's magnetometer-free orientation such that their relative orientation fits the
joint model:

    rel_j = q_parent* ⊗ qz(Delta_j) ⊗ q_child

Constraints (each gives, per sample, a residual f(Delta) and its slope J = df/dDelta):

* hinge joints (PIP, DIP, thumb MCP and IP; Laidig, Schauer, Seel 2017): the hinge axis
  seen from both segments must point the same way. With u, v the horizontal projections
  of the axis in the global frame from parent and child: ``f = (u × Rz(Delta) v)_z``,
  ``J = u · Rz(Delta) v``. Informative only when the axis is not vertical;
* two-DoF joints (MCP of F2-F5 and the wrist, ``M3Params.two_dof_joints``; for the
  wrist it needs the hand IMU's tilt from gravity, else its misalignment biases it): no
  axial rotation, i.e.
  the parent's flexion axis z_p is perpendicular to the child's abduction axis x_c:
  ``f = z_p · Rz(Delta) x_c``;
* joint-centre acceleration (thumb CMC and wrist; Seel, Raisch, Schauer 2014): the
  acceleration of the joint centre computed from each adjacent IMU,
  ``a + dω/dt × r + ω × (ω × r)`` with r the lever arm from the IMU to the joint centre,
  must agree in the global frame; its horizontal part fixes the relative heading whenever
  the joint centre accelerates: ``f = (u × Rz(Delta) v)_z`` with u, v the horizontal
  joint-centre accelerations.

Before that, the initial pose calibrates each finger IMU's mounting rotation
(:func:`mounting_calibration`: the segment must have its known orientation relative to
the hand there; the hand IMU's tilt comes from gravity when the hand lies flat), so that
the joint axes are the segments' axes; the child axes are the parent's mapped through the
relative orientation measured there. What the initial pose cannot show is the heading part
of each IMU's misalignment (about the axis that was vertical there): it is estimated with
the joint headings, one Kalman state per IMU, and turns the segment's frame about that
axis (see :class:`HeadingCorrector`). The correction's reference is the alignment, not the IMU's
unknowable true heading.

Estimation is the generic chain corrector's (:mod:`.chain_corrector`, docs/chain.md) on
the hand's chain (:func:`.chain.hand_chain`), causal: samples (every d-th one above
``measure_rate``) are gated (the joint must move / the joint centre must accelerate / a
segment must turn by ``min_excursion`` within the window), accumulated over windows of
``window`` seconds into Gauss-Newton information and gradient, checked by the consistency
gates (counted), and one Kalman filter in information form over the headings, their drift
rates (not extrapolated at rest: VQF's rest flags) and the mounting headings takes them
when the window is informative enough. A hand held still gets no updates and keeps its
estimate. The correction found in a window applies from the next sample on, in batch
exactly as in streaming.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import compiled
from .chain import hand_chain
from .chain_corrector import ChainCorrector, ChainParams
from .constraints import quat_from_euler_zxy
from .model import DOF_NAMES, FINGER_SEGMENTS, FINGERS, JOINTS, SEG_INDEX, SEGMENTS, HandModel
from .quaternion import qconj, qfrom_axis_angle, qmul, qrotate

__all__ = ['M3Params', 'HeadingCorrector', 'mounting_calibration', 'hand_up_estimate',
           'pose_prior_correction', 'rotvec', 'unobservable_pose_part', 'POSE_GIVEN',
           'prepare']

NJ = len(JOINTS)
EZ = np.array([0.0, 0.0, 1.0])
EX = np.array([1.0, 0.0, 0.0])
_KIND = np.array([len(j.axes) for j in JOINTS])
HINGE = _KIND == 1
TWO_DOF = _KIND == 2
WRIST = np.array([j.name == 'wrist' for j in JOINTS])
NSEG_ALL = len(SEGMENTS)
FINGER_SEGMENTS_MASK = np.array([s_[:1] == 'F' for s_ in SEGMENTS])
PARENT = np.array([SEG_INDEX[j.parent] for j in JOINTS])
CHILD = np.array([SEG_INDEX[j.child] for j in JOINTS])


@dataclass
class M3Params:
    window: float = 1.0            # s, accumulation window
    # Hz: samples are measured at about this rate, every d-th with d = round(rate /
    # measure_rate) >= 1 (0: every sample), so that what a window learns (its information,
    # the noise of dω/dt over d samples) and the cost per second of data do not depend on
    # the sensors' rate; at 100 Hz every sample is measured
    measure_rate: float = 100.0
    sigma_hinge: float = 0.08      # rad, model error of the hinge-axis constraint
    sigma_2dof: float = 0.08       # rad, model error of the no-axial-rotation constraint
    sigma_acc: float = 0.2         # m/s^2, error of the joint-centre accelerations
    min_rate: float = 0.3          # rad/s, joint motion needed for rotational constraints
    min_acc: float = 0.3           # m/s^2, horizontal joint-centre acceleration needed
    min_excursion: float = 0.15    # rad, a segment must turn this far within a window
    min_horizontal: float = 0.2    # min horizontal share of a hinge axis / 2-DoF slope
    correlated: float = 20.0       # measured samples per effectively independent one
    min_information: float = 25.0  # 1/rad^2, a window below this is not used
    drift: float = 0.004           # rad/sqrt(s), random walk of each joint's heading
    #                                 (without the drift-rate state; see rate_drift)
    max_step: float = 0.1          # rad, largest step one window may propose
    # rad, prior std of the heading part of each IMU's mounting misalignment (what the
    # initial pose cannot show; see HeadingCorrector)
    mount_heading_prior: float = 0.2
    # robustness studies only: every lever arm to a joint centre is off by this length (m)
    # in a random direction (seeded by lever_arm_seed), as a wrong hand model would be
    lever_arm_error: float = 0.0
    lever_arm_seed: int = 0
    # Mounting calibration at the initial pose (see mounting_calibration): each finger
    # IMU's rotation relative to its segment is taken such that, in the initial pose, the
    # segment has exactly its known orientation relative to the hand
    mounting_calibration: bool = True
    # ... and the hand IMU's tilt from gravity (see hand_up_estimate): 'fingers' (the
    # hand's upward axis at the initial pose estimated from gravity on the hand IMU and the
    # IMUs of the straight fingers F2-F5, weighted by the priors below: the hand need not
    # lie flat), 'flat' (the hand lies flat, dorsum up, exactly), 'none' (no tilt part)
    hand_tilt: str = 'fingers'
    hand_tilt_from_gravity: bool = True    # False: as 'none' (kept for old configurations)
    flat_tolerance: float = 0.5    # rad, largest tilt of the hand IMU's mounting taken
    # Priors of the calibration (never take the initial pose as exact; see
    # pose_prior_correction): how well the subject holds the initial pose, per finger joint
    # angle (rad; the thumb CMC's angles pose_sd_cmc times that), the IMUs' mounting
    # misalignment per axis (rad) and how far from flat the hand may rest (rad)
    pose_sd: float = 0.05
    pose_sd_cmc: float = 2.0
    pose_sd_wrist: float = 4.0 / 3.0   # the wrist's flexion/deviation: this times pose_sd
    mount_sd: float = 0.09
    rest_tilt_sd: float = 0.17
    # ... and the prior probabilities that the hand lies exactly flat and that the pose is
    # held exactly (a table, a jig): the data at the initial pose weigh these against the
    # tilted hand and the deviating pose (hand_up_estimate, pose_prior_correction), so that
    # an exact pose is not made worse by the priors; 0: always the tilted/deviating models
    flat_prior: float = 0.5
    exact_pose_prior: float = 0.1
    # which parts of the initial-pose deviation the calibration takes as given (its prior
    # correction set to zero there, as the pose-exact calibration does; see
    # unobservable_pose_part and POSE_GIVEN): 'none' (every component corrected by the
    # priors), 'unobservable' (the hinges' flexion and the thumb CMC's twist about the
    # thumb's hinge axis given: no data can tell them from a mounting), 'flexion' (also
    # the MCP flexion of F2-F5, which only the MCP's abduction moving shows). The priors'
    # correction is the better guess where nothing measures (docs/results.md)
    pose_given: str = 'none'
    # joints that use the joint-centre acceleration / the no-axial-rotation constraint
    acc_joints: tuple = ('wrist', 'F1_cmc')
    two_dof_joints: tuple = ('wrist', 'F2_mcp', 'F3_mcp', 'F4_mcp', 'F5_mcp')
    # the chain corrector's own (see ChainParams): the heading's random walk with the
    # drift-rate state (rad/sqrt(s); ``drift`` is the one without it, rate_state False),
    # residual gyro bias about the vertical per IMU (rad/s), its random walk
    # (rad/s/sqrt(s)), the rate's forgetting at rest (s), each joint heading's std at the
    # initial pose (rad), the drift-rate state and the consistency gates
    rate_drift: float = 0.004
    bias_stability: float = 0.5 * np.pi / 180.0
    bias_rw: float = 0.01 * np.pi / 180.0
    rest_forget: float = 10.0
    heading_prior: float = 0.001
    rate_state: bool = True
    gates: bool = True
    # informative windows before a joint's estimate is applied / a constraint may be
    # switched off (ChainParams.disable_min)
    disable_min: int = 10
    # online, from the initial pose on: the MCP (F2-F5) flexion held at the initial pose,
    # a state per finger (the corrector's first-axis offset of the 2d joint, seen by the
    # no-axial-rotation constraint whenever the MCP's abduction moves), prior std
    # pose_sd, turning the finger's three segments about the MCP's flexion axis (see
    # HeadingCorrector)
    online_mcp_flexion: bool = True
    # each online offset (and common tilt) kept within this many of its prior std of zero
    # (ChainParams.offset_bound, a constrained update; 0: unbounded)
    offset_bound: float = 3.0
    # the corrector's lever arms turn with the segment frames it finds (the mounting
    # headings, the offsets; ChainParams.turn_levers)
    turn_levers: bool = True
    sigma_offset: float = 0.0      # rad, its constraint's model error (0: sigma_2dof)
    mcp_flexion_from_flexed: bool = True   # ChainParams.offset_from_2d
    # rad, prior std of a common tilt of all segment frames (the hand's calibrated tilt
    # that every finger's calibration inherits), times sqrt(p_pose), estimated with the
    # MCP offsets through the same constraint and not applied to the output (0: none)
    online_tilt_sd: float = 0.05
    # the common tilt applied to the output too: every segment mounting turned by it
    # (about the initial pose's horizontal axes seen in each segment's calibrated frame
    # there), as the corrector turns its frames (False: a nuisance of the constraint only)
    apply_tilt: bool = False
    # the PIP and DIP hinges of F2-F5 take their whole axis residual (its horizontal part
    # too: an MCP held abducted tilts them as they flex; ChainParams.hinge_tilt), with
    # that residual's model error (0: sigma_hinge)
    hinge_tilt: bool = False
    sigma_tilt: float = 0.0
    # the MCP (F2-F5) abduction held at the initial pose is not taken as exact: the
    # relative heading of those joints there has the prior std pose_sd (instead of
    # heading_prior), so that the constraints can move it (0: off; a factor of pose_sd)
    online_mcp_abduction: float = 0.0
    # ... and the wrist's deviation: its relative heading there with the prior std this
    # times pose_sd * pose_sd_wrist (0: off)
    online_wrist_deviation: float = 0.0
    # with the mounting calibration, a 2-DoF joint's child axis (its abduction axis) is the
    # model's (the child's x) in the calibrated child frame, not the parent's x seen through
    # the calibrated relative orientation at the initial pose: that one takes the joint's
    # flexion there as zero and so undoes the calibration's share of a held flexion (the
    # online MCP offsets then converge to the whole held flexion, not to what is left of it
    # in the frames; see HeadingCorrector.on_initial_pose). False: the old axes (studies)
    calibrated_child_axes: bool = True


def _tilt_correction(acc: np.ndarray, up_seg: np.ndarray, tolerance: float) -> np.ndarray:
    """Body-frame rotation c with c ⊗ up_seg ⊗ c* = the measured up direction (acc, IMU
    frame, at rest), the smallest such rotation (none about the vertical); identity if the
    measured up is more than ``tolerance`` rad from up_seg (the hand is not flat)."""
    n = np.linalg.norm(acc)
    if not np.isfinite(n) or n < 1.0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    v = acc / n
    cos_a = float(np.clip(np.dot(up_seg, v), -1.0, 1.0))
    if np.arccos(cos_a) > tolerance:
        return np.array([1.0, 0.0, 0.0, 0.0])
    ax = np.cross(up_seg, v)
    s_ = np.linalg.norm(ax)
    if s_ < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    half = 0.5 * np.arctan2(s_, cos_a)
    return np.concatenate([[np.cos(half)], np.sin(half) * ax / s_])


def rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of unit quaternions (..., 4) (angle in [0, pi])."""
    q = np.where(q[..., :1] < 0, -q, q)
    s_ = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    ang = 2.0 * np.arctan2(s_, q[..., :1])
    return np.where(s_ > 1e-12, q[..., 1:] * ang / np.maximum(s_, 1e-300), 2.0 * q[..., 1:])


_HINGES = tuple(j.name for j in JOINTS if len(j.axes) == 1)
_FINGER_HINGES = tuple(f'{f}_{k}' for f in FINGERS[1:] for k in ('pip', 'dip'))
# (joint, axis of the child segment's frame) of the initial-pose deviation that the
# calibration takes as given, per M3Params.pose_given
POSE_GIVEN: dict[str, frozenset] = {
    'none': frozenset(),
    'unobservable': frozenset([(n, 'z') for n in _HINGES] + [('F1_cmc', 'z')]),
}
POSE_GIVEN['flexion'] = POSE_GIVEN['unobservable'] | frozenset(
    (f + '_mcp', 'z') for f in FINGERS[1:])


def unobservable_pose_part(dev: np.ndarray, cmc0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The part of an initial-pose deviation ``dev`` (23,) rad, DOF_NAMES order, that no
    sensor data can show, as rotations per joint (left, right), each (16, 4): the pose
    whose relative orientations are ``left_j* ⊗ rel_j ⊗ right_j*`` at every instant gives
    the same IMU orientations (hence rates and gravity) as the true one when the IMUs'
    mountings absorb the difference; only the IMUs' positions, and with them the lever-arm
    part of the accelerations, differ (by the angle times the lever arm).

    * hinges (PIP, DIP, thumb MCP and IP): a deviation d about the hinge axis, the child
      side's last (only) axis, turns the child and every segment distal to it about an
      axis parallel to it (the finger's flexion axes are parallel): ``right = qz(d)``, and
      a mounting ``qz(d) ⊗ m`` of each of these IMUs gives the same signals;
    * the thumb CMC (three DoF, any rotation a valid pose): the twist about the thumb's
      hinge axis (F1p's z) of its deviation ``E(cmc0)* ⊗ E(cmc0 + dev_cmc)`` (Eqs.
      (20)-(22)), for the same reason (its other parts tilt the MCP hinge axis: seen);
    * the wrist's flexion, its parent side's first axis: ``left = qz(d)``, absorbed by the
      forearm IMU's mounting (the forearm frame is the root; the hand's orientation is
      unchanged, the fingertips in the forearm frame are not).

    Not here: an MCP (F2-F5) flexion offset is seen whenever its abduction moves, an MCP
    abduction offset through the PIP hinge, the wrist's deviation through the MCP's
    no-axial-rotation constraint; a hand resting tilted is a rotation of the forearm frame
    (fingertips in it unchanged)."""
    dev = np.asarray(dev, dtype=float)
    left = np.tile([1.0, 0.0, 0.0, 0.0], (NJ, 1))
    right = left.copy()
    k = {n: i for i, n in enumerate(DOF_NAMES)}
    for j, jt in enumerate(JOINTS):
        if jt.name in _HINGES:
            right[j] = _qz(dev[k[jt.name.lower() + '_flexion']])
    j = [jt.name for jt in JOINTS].index('F1_cmc')
    c = np.asarray(cmc0, dtype=float)
    d = dev[[k['f1_cmc_flexion'], k['f1_cmc_abduction'], k['f1_cmc_rotation']]]
    q = qmul(qconj(quat_from_euler_zxy(*c)), quat_from_euler_zxy(*(c + d)))
    tw = np.array([q[0], 0.0, 0.0, q[3]])
    right[j] = tw / np.linalg.norm(tw)
    left[[jt.name for jt in JOINTS].index('wrist')] = _qz(dev[k['wrist_flexion']])
    return left, right


def _qz(a: float) -> np.ndarray:
    return np.array([np.cos(0.5 * a), 0.0, 0.0, np.sin(0.5 * a)])


# the IMUs that see the hand's up in hand_up_estimate: the hand and the straight fingers'
# segments F2-F5, and how many joints each is from the hand (segment index order)
_UP_VIEWS = np.array([SEG_INDEX['hand']] + [SEG_INDEX[sg] for f in FINGERS[1:]
                                            for sg in FINGER_SEGMENTS[f]])
_UP_DEPTH = np.zeros(NSEG_ALL)
_UP_DEPTH[_UP_VIEWS] = [0] + [k + 1 for f in FINGERS[1:] for k in range(len(FINGER_SEGMENTS[f]))]


def hand_up_estimate(acc: np.ndarray, expected: np.ndarray, segments: np.ndarray | None,
                     up_hand: np.ndarray, mount_sd: float, pose_sd: float,
                     rest_tilt_sd: float, flat_prior: float = 0.0,
                     info: dict | None = None) -> np.ndarray:
    """The hand's upward axis in its own frame at the initial pose (unit (3,)), from the
    specific forces ``acc`` (17, 3) there: each IMU of the hand and of the straight fingers
    F2-F5 sees the hand's up, ``expected_s ⊗ acc_s`` normalised, off by its own mounting
    misalignment (``mount_sd`` per axis) and, for a finger segment k joints from the hand,
    by the pose deviation of those k joints (``pose_sd`` each); the weighted mean of these
    13 views with the prior ``up_hand`` (a flat hand, dorsum up) of weight
    ``1 / rest_tilt_sd^2``. The misalignments, independent per IMU, average out (about
    mount_sd / 3.6 for 13 IMUs); a hand resting tilted is seen as tilted.

    The hand may also lie exactly flat (on a table), with prior probability
    ``flat_prior``: with t the views' mean tilt from ``up_hand`` (W its precision per
    axis) the likelihood ratio of "tilted" (t ~ N(0, rest_tilt_sd^2 + 1/W) per axis) to
    "flat" (t ~ N(0, 1/W)) gives p = P(tilted | views), and the result is the model
    average: ``up_hand`` turned by p times the tilt of the weighted mean above
    (``info['p_tilt']`` gets p). A tilt well inside the views' scatter is taken as flat;
    one of several times it, as estimated."""
    acc = np.asarray(acc, dtype=float)
    n = np.linalg.norm(acc, axis=-1)
    ok = np.isfinite(n) & (np.abs(n - 9.81) < 2.0)
    if segments is not None:
        ok &= np.asarray(segments, dtype=bool)
    prior = up_hand / max(rest_tilt_sd, 1e-6) ** 2
    # the views rotated in one call, summed in the order of _UP_VIEWS (as one at a time)
    use = _UP_VIEWS[ok[_UP_VIEWS]]
    data = np.zeros(3)
    W = 0.0
    if len(use):
        v = qrotate(expected[use], acc[use] / n[use, None])
        w = 1.0 / (mount_sd ** 2 + _UP_DEPTH[use] * pose_sd ** 2)
        for wk, vk in zip(w.tolist(), w[:, None] * v):
            data = data + vk
            W += wk
    total = prior + data
    tilted = total / np.linalg.norm(total)
    prob = 1.0
    if flat_prior > 0.0 and W > 0.0:
        t = data / W - np.dot(data / W, up_hand) * up_hand       # tangent part, rad
        s0 = 1.0 / W
        s1 = rest_tilt_sd ** 2 + s0
        llr = -np.log(s1 / s0) - 0.5 * float(t @ t) * (1.0 / s1 - 1.0 / s0)
        prob = _sigmoid(llr - _logit(flat_prior))
        if info is not None:
            info['llr_tilt'] = float(llr)
    if info is not None:
        info['p_tilt'] = prob
    if prob >= 1.0:
        return tilted
    ax = np.cross(up_hand, tilted)
    sn = np.linalg.norm(ax)
    if sn < 1e-15:
        return up_hand.copy()
    ang = prob * np.arctan2(sn, float(np.dot(up_hand, tilted)))
    return qrotate(qfrom_axis_angle(ax / sn, ang), up_hand)


def _logit(p: float) -> float:
    p = min(max(float(p), 1e-12), 1.0 - 1e-12)
    return float(np.log(p / (1.0 - p)))


def _sigmoid(x: float) -> float:
    return float(0.5 * (1.0 + np.tanh(0.5 * x)))


def _gauss_loglik(r: np.ndarray, C: np.ndarray) -> float:
    """log N(r; 0, C) without the constant."""
    return float(-0.5 * (r @ np.linalg.solve(C, r) + np.linalg.slogdet(C)[1]))


# (ok, pose_sd, cmc_factor, given, expected) -> the rows, prior and hand map of
# pose_prior_correction: they depend on the model and the parameters only, not on the
# data, and building them (Python loops over fingers, axes and joints) was most of the
# aligning frame's cost; a few entries (one per set of segments seen at an initial pose)
_POSE_STRUCT: dict = {}


def _pose_structure(ok: np.ndarray, pose_sd: float, cmc_factor: float, given: frozenset,
                    expected: np.ndarray | None):
    """(seg_i, ax_i, S, G) of :func:`pose_prior_correction` (cached): the (segment, axis)
    of every used component, the pose's prior covariance S (n, n) and the map G (n, 3) of
    the hand's rotation into them (None without ``expected``). The arrays are shared:
    read only."""
    key = (ok.tobytes(), pose_sd, cmc_factor, given,
           None if expected is None else np.asarray(expected, dtype=float).tobytes())
    hit = _POSE_STRUCT.get(key)
    if hit is not None:
        return hit
    L = np.tril(np.ones((3, 3)))
    rows: list[tuple[int, int]] = []       # (segment, axis) of every used component
    blocks: list[tuple[list[int], np.ndarray]] = []
    for f in FINGERS:
        segs = [SEG_INDEX[sg] for sg in FINGER_SEGMENTS[f]]
        use = np.flatnonzero(ok[segs])
        if not use.size:
            continue
        joints = [next(j for j in JOINTS if j.child == sg) for sg in FINGER_SEGMENTS[f]]
        for a, name in enumerate('xyz'):
            sd = np.array([pose_sd * (cmc_factor if j.name == 'F1_cmc' else 1.0)
                           if name in j.axes and (j.name, name) not in given else 0.0
                           for j in joints])
            S = (L @ np.diag(sd ** 2) @ L.T)[np.ix_(use, use)]
            idx = list(range(len(rows), len(rows) + use.size))
            rows += [(segs[u], a) for u in use]
            blocks.append((idx, S))
    n = len(rows)
    seg_i = np.array([s_ for s_, _ in rows], dtype=int)
    ax_i = np.array([a for _, a in rows], dtype=int)
    S = np.zeros((n, n))
    for idx, blk in blocks:
        S[np.ix_(idx, idx)] = blk
    G = None
    if expected is not None and n:
        # component a of the hand's rotation h seen in segment s's frame: (R_s^T h)_a
        G = np.stack([qrotate(qconj(expected[seg_i]), np.broadcast_to(e, (n, 3)))[
            np.arange(n), ax_i] for e in np.eye(3)], -1)
    for arr in (seg_i, ax_i, S, G):
        if arr is not None:
            arr.flags.writeable = False
    if len(_POSE_STRUCT) > 64:
        _POSE_STRUCT.clear()
    _POSE_STRUCT[key] = hit = (seg_i, ax_i, S, G)
    return hit


def pose_prior_correction(c: np.ndarray, ok: np.ndarray, pose_sd: float, mount_sd: float,
                          cmc_factor: float = 2.0, expected: np.ndarray | None = None,
                          up: np.ndarray | None = None, exact_prior: float = 0.0,
                          info: dict | None = None, llr_extra: float = 0.0,
                          given: frozenset | str = frozenset()) -> np.ndarray:
    """The finger calibrations c (17, 4) of a pose taken as exact, corrected by what the
    priors and the data say of the pose actually held (a new array).

    ``c_s = M_s* ⊗ D_s* ⊗ H_s`` mixes the IMU's mounting misalignment M_s (a priori N(0,
    mount_sd) per axis), the segment's deviation from the nominal pose relative to the
    hand, D_s (the sum of the deviations of the joints from the hand to it, each N(0,
    pose_sd) about each of its degrees of freedom, the thumb CMC's ``cmc_factor`` times
    that, none about the others) and, common to all fingers, the hand IMU's misalignment
    H_s that the hand's calibration left (with ``expected``: the heading about the hand's
    upward axis ``up``, N(0, mount_sd), and a tilt residue N(0, mount_sd / 3); all three
    axes N(0, mount_sd) without ``up``; none without ``expected``). With r = rotvec(c) ≈
    -(mu + d) + h stacked over the used segments and axes (one Gaussian, covariance C1 =
    mount_sd^2 I + S + G Sh G^T; S the pose's, block-wise per finger and axis), the
    posterior mean of the deviations is ``d^ = -S C1^-1 r``.

    The pose may also have been held exactly (a jig, a good subject): with prior
    probability ``exact_prior`` d = 0, C0 = mount_sd^2 I + G Sh G^T. Mounting errors are
    independent per IMU and axis, pose deviations correlated along each chain and only
    about the joints' axes, so the data weigh the two: ``p = P(deviating | r)`` from the
    likelihood ratio N(r; C1) / N(r; C0), and the correction is the model average
    ``p d^`` (``info['p_pose']`` gets p). ``llr_extra``, other evidence of a deviating
    pose (the hand tilt's log likelihood ratio, see :func:`mounting_calibration`), is added
    to the log ratio. Each segment frame becomes ``qa ⊗ c ⊗ exp(p d^)``. With pose_sd = 0
    this is c itself (p = 0).

    ``given``, (joint, axis) pairs or a key of POSE_GIVEN: components of the pose
    deviation taken as given (prior 0: no correction there, the pose-exact calibration's
    value, the held pose taken as the nominal one); for the components no data can show
    (see :func:`unobservable_pose_part`) that is one of the two answers between which the
    priors take their share (the mounting taken as exact, M2's, is the other)."""
    out = c.copy()
    if isinstance(given, str):
        if given not in POSE_GIVEN:
            raise ValueError(f'pose_given must be one of {", ".join(POSE_GIVEN)}, got {given!r}')
        given = POSE_GIVEN[given]
    if info is not None:
        info['p_pose'] = 0.0
    if pose_sd <= 0.0:
        return out
    ok = np.asarray(ok, dtype=bool)
    seg_i, ax_i, S, G = _pose_structure(ok, float(pose_sd), float(cmc_factor),
                                        frozenset(given), expected)
    n = len(seg_i)
    if n == 0:
        return out
    r = rotvec(c[seg_i])[np.arange(n), ax_i]
    C0 = mount_sd ** 2 * np.eye(n)
    if expected is not None:
        if up is None:
            Sh = mount_sd ** 2 * np.eye(3)
        else:
            u = np.asarray(up, dtype=float) / np.linalg.norm(up)
            P_up = np.outer(u, u)
            Sh = mount_sd ** 2 * P_up + (mount_sd / 3.0) ** 2 * (np.eye(3) - P_up)
        C0 = C0 + G @ Sh @ G.T
    C1 = C0 + S
    d_all = -S @ np.linalg.solve(C1, r)
    prob = 1.0
    if exact_prior > 0.0:
        llr = _gauss_loglik(r, C1) - _gauss_loglik(r, C0)
        prob = _sigmoid(llr + llr_extra - _logit(exact_prior))
        if info is not None:
            info['llr_pose'] = float(llr)
    if info is not None:
        info['p_pose'] = prob
    d = np.zeros((NSEG_ALL, 3))
    d[seg_i, ax_i] = prob * d_all
    use = np.flatnonzero(ok & FINGER_SEGMENTS_MASK)
    dd = d[use]
    ang = np.linalg.norm(dd, axis=-1)
    axis = np.where(ang[:, None] > 1e-15, dd / np.maximum(ang, 1e-300)[:, None], EZ)
    out[use] = qmul(c[use], qfrom_axis_angle(axis, ang))
    return out


def prepare(expected: np.ndarray, params: M3Params | None = None) -> None:
    """Build ahead what :func:`mounting_calibration` (through
    :func:`pose_prior_correction`) derives from the model and the parameters alone, for
    an initial pose with every segment there: a live node calls this at start-up, so that
    the frame that aligns does not pay for it (the same numbers either way)."""
    p = params or M3Params()
    if not (p.mounting_calibration and p.pose_sd > 0.0):
        return
    given = POSE_GIVEN[p.pose_given] if isinstance(p.pose_given, str) else p.pose_given
    _pose_structure(FINGER_SEGMENTS_MASK.copy(), float(p.pose_sd), float(p.pose_sd_cmc),
                    frozenset(given), np.asarray(expected, dtype=float))


def mounting_calibration(qa: np.ndarray, expected: np.ndarray,
                         segments: np.ndarray | None = None, acc: np.ndarray | None = None,
                         up_hand: np.ndarray | None = None,
                         flat_tolerance: float = 0.5, hand_tilt: str = 'flat',
                         pose_sd: float = 0.0, mount_sd: float = 0.09,
                         rest_tilt_sd: float = 0.17, cmc_factor: float = 2.0,
                         flat_prior: float = 0.0, exact_pose_prior: float = 0.0,
                         info: dict | None = None,
                         pose_given: frozenset | str = frozenset()) -> np.ndarray:
    """Body-frame corrections c (17, 4) from the aligned orientations qa (17, 4) at the
    initial pose: ``qa_j ⊗ c_j = qa_hand ⊗ expected_j`` for the finger segments, identity
    for the forearm, the hand and segments without data.

    M2 keeps each IMU's 5-10° mounting misalignment (only headings are aligned, Section
    2.4.2), which turns into joint-angle errors of that size, and biases M3's constraints
    (their axes are the segments' axes). In the initial pose the orientation of every
    finger segment relative to the hand is known, so the tilt part of the misalignment
    relative to the hand can be removed too; what remains is how far the subject's pose
    was from the nominal one (a few degrees) and the hand IMU's own misalignment.

    With ``acc`` (17, 3), the specific force at the initial pose, and ``up_hand``, the
    hand's upward axis in its own frame when it lies flat (dorsum up: +x for a left, -x for
    a right hand), the hand IMU's tilt is taken from gravity as well (its heading
    misalignment stays unknown), and the fingers are calibrated against that hand:
    ``hand_tilt`` 'flat' takes the hand as lying exactly flat, 'fingers' estimates its
    upward axis (:func:`hand_up_estimate`; a hand lying flat, with prior probability
    ``flat_prior``, is one hypothesis). ``pose_sd`` > 0 does not take the pose as exact
    (:func:`pose_prior_correction`; an exactly held pose, prior probability
    ``exact_pose_prior``, is one hypothesis; the hand tilt's evidence counts towards a
    deviating pose, as a hand that does not lie flat is not held in a jig). ``info``, a
    dict, gets the posterior probabilities ``p_tilt`` (hand tilted) and ``p_pose`` (pose
    deviating). ``pose_given``: the components of the deviation taken as given (the
    ``given`` of :func:`pose_prior_correction`; default none)."""
    c = np.zeros((NSEG_ALL, 4))
    c[:, 0] = 1.0
    hand = SEG_INDEX['hand']
    up_used = None
    if acc is not None and up_hand is not None and hand_tilt != 'none':
        up = up_hand
        if hand_tilt == 'fingers':
            up = hand_up_estimate(acc, expected, segments, up_hand, mount_sd, pose_sd,
                                  rest_tilt_sd, flat_prior, info)
        elif hand_tilt != 'flat':
            raise ValueError(f"hand_tilt must be 'fingers', 'flat' or 'none', got {hand_tilt!r}")
        c[hand] = _tilt_correction(np.asarray(acc[hand], dtype=float), up, flat_tolerance)
        if c[hand, 0] < 1.0:        # the hand IMU's tilt taken out: its heading is left
            up_used = np.asarray(up, dtype=float)
    ref = qmul(qmul(qa[hand], c[hand]), expected)
    cal = qmul(qconj(qa), ref)
    ok = np.isfinite(cal).all(-1) & FINGER_SEGMENTS_MASK
    if segments is not None:
        ok &= np.asarray(segments, dtype=bool) & bool(np.asarray(segments)[hand])
    cal = cal / np.linalg.norm(np.where(ok[:, None], cal, 1.0), axis=-1, keepdims=True)
    c[ok] = np.where(cal[ok, :1] < 0, -cal[ok], cal[ok])
    llr_tilt = 0.0 if info is None else info.get('llr_tilt', 0.0)
    return pose_prior_correction(c, ok, pose_sd, mount_sd, cmc_factor, expected, up_used,
                                 exact_pose_prior, info, llr_tilt, pose_given)


class HeadingCorrector:
    """M3's heading correction of the hand (streaming and batch): the hand's adapter over
    the generic :class:`~.chain_corrector.ChainCorrector` (docs/chain.md).

    Works on the initial-pose-aligned magnetometer-free orientations of all 17 segments
    (the wrist's parent is the WCS-aligned forearm frame), the raw gyro/acc and VQF's rest
    flags. At the initial pose (:meth:`on_initial_pose`) it builds the hand's chain
    (:func:`~.chain.hand_chain`) with what the pose calibrated and starts the corrector:

    * ``Delta_j`` (``self.delta``): joint j's child heading relative to its parent's,
      applied on the left (global vertical) of the child's orientation, accumulated along
      the chain into per-segment headings h, with its drift rate (the residual gyro biases
      about the vertical; not extrapolated while the joint rests);
    * ``beta_s`` (``self.beta``): the heading part of segment s's IMU mounting
      misalignment. The initial pose fixes each segment's full orientation, but not how
      to split it between the 6D filter's heading (left) and the IMU's mounting (right):
      the alignment takes it all as heading, so a misalignment about the axis that was
      vertical there (5-10 deg IMUs: up to ~9 deg) stays in the segment's frame and shows
      as soon as the segment turns away from that orientation (a hinge axis that sweeps a
      cone, an abduction error of an MCP). The segment frame is therefore
      ``qz(h_s) ⊗ q6_s ⊗ c0_s ⊗ rot(n_s, -beta_s)`` with ``c0`` the mounting calibration
      and ``n_s`` the segment's axis that was vertical in the initial pose (for the
      forearm, whose frame is the wrist's parent, before the WCS constant).

    Both rotations cancel in the initial pose, so ``Delta_j - (beta_child - beta_parent)``
    is the drift since then (zero at the initial pose) and beta is constant; the betas are
    independent a priori (one per IMU, ``mount_heading_prior``); the rotational
    constraints see the child's and the parent's beta whenever the segments have turned
    away from their initial orientation. Each constraint's windows pass the corrector's
    consistency gates (counted: ``self.chain.summary()``). ``self.bias`` is b_j =
    beta_child - beta_parent per joint.
    """

    def __init__(self, model: HandModel, rate: float, params: M3Params | None = None):
        self.model = model
        self.rate = float(rate)
        self.p = params or M3Params()
        mr = self.p.measure_rate
        self.d = max(1, int(round(rate / mr))) if mr > 0 else 1     # decimation
        self.W = max(1, int(round(self.p.window * rate / self.d)))  # measured per window
        self.span = self.W * self.d                                 # samples per window
        names = [j.name for j in JOINTS]
        for n in tuple(self.p.acc_joints) + tuple(self.p.two_dof_joints):
            if n not in names:
                raise ValueError(f'M3Params: unknown joint {n!r}')
        self.accj = np.array([n in self.p.acc_joints for n in names])
        self.rot2 = TWO_DOF & np.array([n in self.p.two_dof_joints for n in names])
        # lever arms from each IMU to the joint centre, in the segment frames
        imu = model.imu_offset
        r_par = np.zeros((NJ, 3))
        r_chi = np.zeros((NJ, 3))
        for j, jt in enumerate(JOINTS):
            centre_child = -model.segment_translation(jt.child)   # proximal end of child
            if jt.parent == 'hand':
                centre_parent = model.base_offset[jt.child[:2]]
            else:       # the forearm frame sits at the wrist, a phalanx's at its distal end
                centre_parent = np.zeros(3)
            r_par[j] = centre_parent - imu[jt.parent]
            r_chi[j] = centre_child - imu[jt.child]
        if self.p.lever_arm_error > 0:
            rng = np.random.default_rng(self.p.lever_arm_seed)
            for r in (r_par, r_chi):
                e = rng.normal(size=r.shape)
                r += self.p.lever_arm_error * e / np.linalg.norm(e, axis=-1, keepdims=True)
        self.r_par = r_par
        self.r_chi = r_chi
        # the compiled block measurement of the corrector (None: numpy; .compiled)
        self.kernels = compiled.kernels
        # what the initial pose's chain start takes from the model and the parameters
        # alone, built here so that the aligning frame does not pay for it
        self._base_chain = hand_chain(model, self.p.acc_joints, self.p.two_dof_joints)
        self._chain_params: ChainParams | None = None
        self._make_chain_params()
        self.reset()

    def reset(self) -> None:
        self.delta = np.zeros(NJ)
        self.beta = np.zeros(NSEG_ALL)    # heading part of each IMU's mounting misalignment
        self.active = False
        self.axis_c = np.tile(EZ, (NJ, 1))       # child-frame axis (hinge: z, 2-DoF: x)
        self.mount0 = np.tile([1.0, 0.0, 0.0, 0.0], (NSEG_ALL, 1))
        self.n_seg = np.tile(EZ, (NSEG_ALL, 1))
        self.mount = self.mount0.copy()
        self.wrist_turn = None
        self.eps = np.zeros(NJ)           # first-axis (flexion) offset per joint, online
        self.off_axis = np.tile(EZ, (NSEG_ALL, 1))
        self.off_joint = np.full(NSEG_ALL, -1)
        self.tilt = np.zeros(2)           # the corrector's common tilt (apply_tilt)
        self.tilt_axis = np.zeros((2, NSEG_ALL, 3))
        self.p_pose = 1.0
        self.p_wrist = 1.0
        self._out = self.mount
        self._first = False
        self._ring = np.full((self.d, 17, 3), np.nan)   # the last d rates (for dω/dt)
        self._g = 0                                      # samples seen in all
        self.chain = None           # the chain corrector (from the initial pose on)
        self._windows = 0

    # ---------------------------------------------------------------- calibration
    def on_initial_pose(self, qa: np.ndarray, wcs: np.ndarray,
                        mount: np.ndarray | None = None, p_pose: float = 1.0) -> None:
        """Calibrate at the initial pose: qa (17, 4) aligned orientations of the IMUs, wcs
        (4,), mount (17, 4) the mounting calibration c0 (:func:`mounting_calibration`;
        default identity): the corrector works on the segment frames ``qa ⊗ c`` (``c =
        c0 ⊗ rot(n, -beta)``, ``self.mount``, renewed after each window) and on rates and
        specific forces as measured (the axes and lever arms are turned into the IMU
        frames instead).

        Joint axes in the segment frames: the model's (hinge and flexion axes = segment
        z, abduction = segment x); the child axes are the parent's seen through the
        relative orientation at the initial pose (joint angles zero there), but with the
        mounting calibration a 2-DoF joint's child axis is the model's x in the calibrated
        child frame (``calibrated_child_axes``: the calibration's share of a held flexion
        stays in the frames and is not undone by the axis). ``p_pose``:
        the probability that the pose deviated from the nominal one (``info['p_pose']`` of
        :func:`mounting_calibration`), which weighs the wrist prior (see _wrist_prior)."""
        self.mount0 = (np.tile([1.0, 0.0, 0.0, 0.0], (NSEG_ALL, 1)) if mount is None
                       else np.asarray(mount, dtype=float))
        # the online pose offsets are deviations from the calibrated nominal pose: only
        # with a mounting calibration (an initial pose of arbitrary joint angles has none)
        self._pose_calibrated = mount is not None
        self.mount = self.mount0
        self.p_pose = float(p_pose)
        self.wrist_turn = self._wrist_prior(wcs)
        self._out = self._with_wrist(self.mount)
        self._first = True
        seg = qmul(qa, self.mount0)
        n_seg = qrotate(qconj(seg), EZ)
        self.n_seg = np.where(np.isfinite(n_seg), n_seg, EZ)
        self.wcs = wcs
        qp, qc = self._pairs(qa[None], wcs)
        rel = qmul(qconj(qp[0]), qc[0])
        xp = np.tile(EX, (NJ, 1))
        z = np.tile(EZ, (NJ, 1))
        # child axis: hinge axis (hinge), abduction axis = parent's dorsal axis (2-DoF)
        axis_c = qrotate(qconj(rel), np.where(HINGE[:, None], z, xp))
        self.axis_c = np.where(np.isfinite(axis_c), axis_c, np.where(HINGE[:, None], EZ, EX))
        if self._pose_calibrated and self.p.calibrated_child_axes:
            # the calibrated frames are the model's: the abduction axis is the child's x
            # (Eqs. (20)-(22), z then x), whatever flexion the calibration found held
            self.axis_c[TWO_DOF] = EX
        self.delta = np.zeros(NJ)
        self.beta = np.zeros(NSEG_ALL)
        self.eps = np.zeros(NJ)
        self._offset_axes(seg)
        self.active = True
        self._chain_start(qa, wcs)

    def _offset_axes(self, seg: np.ndarray) -> None:
        """For the online MCP flexion (``online_mcp_flexion``): each finger segment
        distal to an MCP of F2-F5 turns with that MCP's offset about the MCP's flexion
        axis (the hand's z at the initial pose) seen in its own calibrated frame there
        (``seg``, the segment frames ``qa ⊗ c0`` of the initial pose)."""
        self.off_joint = np.full(NSEG_ALL, -1)
        self.off_axis = np.tile(EZ, (NSEG_ALL, 1))
        self.tilt = np.zeros(2)
        # the common tilt's axes (the world's x and y at the initial pose) per segment frame
        ax = np.stack([qrotate(qconj(seg), e) for e in (EX, np.array([0.0, 1.0, 0.0]))])
        self.tilt_axis = np.where(np.isfinite(ax), ax, 0.0)
        if not self._mcp_offsets().any():
            return
        hand = SEG_INDEX['hand']
        zw = qrotate(seg[hand], EZ)
        for j in np.flatnonzero(self._mcp_offsets()):
            f = JOINTS[j].child[:2]
            for sg in FINGER_SEGMENTS[f]:
                s_ = SEG_INDEX[sg]
                a = qrotate(qconj(seg[s_]), zw)
                if np.isfinite(a).all():
                    self.off_joint[s_] = j
                    self.off_axis[s_] = a / np.linalg.norm(a)

    def _mcp_offsets(self) -> np.ndarray:
        """(16,) the joints with an online flexion offset state: the MCPs of F2-F5 that
        use the no-axial-rotation constraint."""
        p = self.p
        on = (p.online_mcp_flexion and p.mount_heading_prior > 0 and p.pose_sd > 0
              and p.mounting_calibration and getattr(self, '_pose_calibrated', False))
        mcp = np.array([j.name in ('F2_mcp', 'F3_mcp', 'F4_mcp', 'F5_mcp') for j in JOINTS])
        return mcp & self.rot2 & on

    # ---------------------------------------------------------------- chain corrector
    def _chain_start(self, qa: np.ndarray, wcs: np.ndarray) -> None:
        """The hand as a :class:`~.chain.Chain` (:func:`~.chain.hand_chain`) with what the
        initial pose calibrated, on the generic corrector: the child axes seen through the
        relative orientation there (``axis_c``), the lever arms (``r_par``, ``r_chi``),
        the segment mountings ``c0`` with the wrist's parent frame the forearm's ⊗ wcs
        (its lever arm stays in the forearm frame), a mounting-heading state per IMU
        (``mount_heading_prior``) and the excursion gate (``min_excursion``)."""
        p = self.p
        if self._base_chain is None:
            self._base_chain = hand_chain(self.model, p.acc_joints, p.two_dof_joints)
        base = self._base_chain
        joints = []
        for k, j in enumerate(base.joints):
            lp = self.r_par[k]
            if k == 0:                    # the wrist: forearm frame, not forearm ⊗ wcs
                lp = qrotate(qconj(wcs), lp)
            ac = self.axis_c[k] if j.kind != '3d' else None
            joints.append(replace(j, axis_child=ac, lever_parent=lp.copy(),
                                  lever_child=self.r_chi[k].copy()))
        chain = replace(base, joints=tuple(joints))
        mount = self.mount0.copy()
        fa = SEG_INDEX['forearm']
        mount[fa] = qmul(self.mount0[fa], wcs)
        cp = self._chain_params or self._make_chain_params()
        old = self.chain
        cc = ChainCorrector(chain, self.rate, cp, mount)
        cc.kernels = self.kernels               # the kernels this corrector was built with
        # the rates before the pose (for dω/dt): this corrector's ring, or the last one's
        src = self if old is None else old
        cc._ring, cc._g = src._ring.copy(), src._g
        sd = np.where(self._mcp_offsets(), p.pose_sd, 0.0)
        hs = None
        if (p.online_mcp_abduction > 0 or p.online_wrist_deviation > 0) and \
                p.mounting_calibration:
            mcp = np.array([j.name in ('F2_mcp', 'F3_mcp', 'F4_mcp', 'F5_mcp')
                            for j in JOINTS])
            hsd = np.where(mcp, p.online_mcp_abduction * p.pose_sd, 0.0)
            hsd[WRIST] = p.online_wrist_deviation * p.pose_sd * p.pose_sd_wrist
            hs = np.hypot(p.heading_prior, hsd)
        # the common tilt only with the MCP offsets (a nuisance of their constraint), its
        # prior weighted by the calibration's probability of a deviating pose or tilted
        # hand (an exactly held pose on a flat hand leaves no tilt to find)
        tilt = p.online_tilt_sd * np.sqrt(min(max(self.p_pose, 0.0), 1.0))
        cc.on_initial_pose(qa, sd if (sd > 0).any() else None, hs,
                           tilt if (sd > 0).any() else 0.0)
        self.chain = cc
        self._windows = 0

    def _make_chain_params(self) -> ChainParams:
        p = self.p
        self._chain_params = ChainParams(
            window=p.window, measure_rate=p.measure_rate, sigma_hinge=p.sigma_hinge,
            sigma_2d=p.sigma_2dof, sigma_acc=p.sigma_acc, min_rate=p.min_rate,
            min_acc=p.min_acc, min_horizontal=p.min_horizontal, correlated=p.correlated,
            min_information=p.min_information, heading_prior=p.heading_prior,
            bias_stability=p.bias_stability, bias_rw=p.bias_rw,
            drift=p.rate_drift if p.rate_state else p.drift, rest_forget=p.rest_forget,
            max_step=p.max_step, rate_state=p.rate_state, gates=p.gates,
            disable_min=p.disable_min, mount_heading_prior=p.mount_heading_prior,
            min_excursion=p.min_excursion, sigma_offset=p.sigma_offset,
            offset_bound=p.offset_bound, turn_levers=p.turn_levers,
            offset_from_2d=p.mcp_flexion_from_flexed,
            hinge_tilt=_FINGER_HINGES if p.hinge_tilt else (), sigma_tilt=p.sigma_tilt)
        return self._chain_params

    def _chain_window(self) -> None:
        """After a window of the chain corrector: its state, and the segment mountings
        turned by the mounting headings it found."""
        cc = self.chain
        if cc.windows_done == self._windows:
            return
        self._windows = cc.windows_done
        self.delta = cc.delta
        eps = cc.offsets
        tilt = cc.common_tilt if self.p.apply_tilt else self.tilt
        if (cc.beta != self.beta).any() or (eps != self.eps).any() or \
                (tilt != self.tilt).any():
            self.beta = cc.beta.copy()
            self.eps = eps
            self.tilt = tilt
            self._renew_mount()

    # ---------------------------------------------------------------- streaming
    def update(self, qa: np.ndarray, gyr: np.ndarray, acc: np.ndarray,
               valid: np.ndarray, rest: np.ndarray | None = None) -> np.ndarray:
        """One sample after the initial pose; returns the Delta (16,) for this sample
        (and leaves the segment mounting for it in ``self.sample_mount``). ``rest`` (17,):
        VQF's rest flags of the sample (the drift rate is not extrapolated while a joint
        rests; None: never at rest). The correction of a sample comes from the windows
        before its own (and the drift rate since), in batch exactly as in streaming."""
        if self.chain is None:
            self._push(gyr, valid)
            self.sample_mount = self.mount
            return self.delta.copy()
        # the initial-pose sample itself keeps the forearm as aligned (see _wrist_prior)
        self.sample_mount = self.mount if self._first else self._out
        self._first = False
        rest = np.zeros(NSEG_ALL, dtype=bool) if rest is None else rest
        out = self.chain.update_joints(qa, gyr, acc, rest, valid)
        self._chain_window()
        return out

    def batch(self, qa: np.ndarray, gyr: np.ndarray, acc: np.ndarray, valid: np.ndarray,
              start: int, mounts: list | None = None,
              rest: np.ndarray | None = None) -> np.ndarray:
        """Samples ``start`` .. N-1 (``start``: the initial-pose sample, after
        :meth:`on_initial_pose`); returns Delta (N - start, 16) applied to each of them,
        the numbers of :meth:`update` sample by sample. ``mounts``, if given a list, gets
        (row, mount (17, 4)) for each row (of the returned array) from which a segment
        mounting holds; ``rest`` (N, 17): VQF's rest flags (see :meth:`update`). Runs the
        corrector window by window, as streaming does."""
        cc = self.chain
        n = qa.shape[0]
        for i in range(max(0, start - cc.d), start):     # the rates before the pose
            cc._push(np.asarray(gyr[i], dtype=float), valid[i])
        rest = np.zeros(valid.shape, dtype=bool) if rest is None else rest
        out = np.zeros((n - start, NJ))
        if mounts is not None:
            mounts.append((0, self.mount))
            if self._out is not self.mount and n - start > 1:
                mounts.append((1, self._out))
        self._first = False
        for a in range(start, n, self.span):
            b = min(n, a + self.span)
            if mounts is not None and a > start and mounts[-1][1] is not self._out:
                mounts.append((a - start, self._out))
            out[a - start:b - start] = cc.batch_joints(qa[a:b], gyr[a:b], acc[a:b],
                                                       rest[a:b], valid[a:b])
            self._chain_window()
        return out

    @property
    def bias(self) -> np.ndarray:
        """b per joint (16,): the child's heading misalignment relative to the parent's."""
        return self.beta[CHILD] - self.beta[PARENT]

    def _renew_mount(self) -> None:
        """``c = c0 ⊗ rot(n, -beta) ⊗ rot(a, eps)`` per segment (eps: the online flexion
        offset of the finger's MCP about its axis a, see :meth:`_offset_axes`), with
        ``apply_tilt`` then ``⊗ rot(t_k, tau_k)`` for the common tilt tau about the
        initial pose's world x and y (t_k, in each segment frame); a new array: what was
        handed out for earlier samples stays as it was."""
        self.mount = qmul(self.mount0, qfrom_axis_angle(self.n_seg, -self.beta))
        on = self.off_joint >= 0
        if on.any():            # the online MCP flexion turns the finger's segments
            ang = self.eps[self.off_joint[on]]
            self.mount[on] = qmul(self.mount[on], qfrom_axis_angle(self.off_axis[on], ang))
        for k in np.flatnonzero(self.tilt != 0.0):     # apply_tilt: every segment
            self.mount = qmul(self.mount, qfrom_axis_angle(self.tilt_axis[k],
                                                           np.full(NSEG_ALL, self.tilt[k])))
        self._out = self._with_wrist(self.mount)

    def _wrist_prior(self, wcs: np.ndarray) -> np.ndarray | None:
        """The wrist's angles in the initial pose, not taken as zero: the solver aligns
        the forearm with the hand there (Section 2.4.2), which puts the wrist's deviation
        from neutral (a priori N(0, pose_sd_wrist * pose_sd) in flexion and deviation)
        into the forearm IMU's mounting (a priori N(0, mount_sd) per axis). With mu the
        rotation vector of ``wcs*`` (the forearm IMU relative to the calibrated hand) the
        posterior mean of the wrist angles is ``w = -k mu`` on the wrist's axes (hand z, x),
        ``k = sd_w^2 / (sd_w^2 + mount_sd^2)``; only mu's tilt part carries information (the
        heading part is zero after the alignment). Returns the body rotation X of the
        forearm's output frame that makes the solver see the wrist at W = exp(w) in the
        initial pose from the next sample on (``wcs ⊗ W* ⊗ wcs*``), None when off."""
        p = self.p
        sd_w = p.pose_sd * p.pose_sd_wrist
        if sd_w <= 0.0 or not p.mounting_calibration or not np.isfinite(wcs).all():
            return None
        mu = rotvec(qconj(np.asarray(wcs, dtype=float)))
        s0, s1 = p.mount_sd ** 2, p.mount_sd ** 2 + sd_w ** 2
        prob = self.p_pose
        if 0.0 < prob < 1.0:      # the wrist's own evidence of a deviating pose
            llr = -0.5 * np.log(s1 / s0) - 0.5 * mu[2] ** 2 * (1.0 / s1 - 1.0 / s0)
            prob = _sigmoid(_logit(prob) + llr)
        self.p_wrist = prob
        k = prob * sd_w ** 2 / s1
        w = -k * np.array([mu[0], 0.0, mu[2]])
        ang = float(np.linalg.norm(w))
        if ang < 1e-12:
            return None
        W = qfrom_axis_angle(w / ang, ang)
        return qmul(qmul(wcs, qconj(W)), qconj(wcs))

    def _with_wrist(self, mount: np.ndarray) -> np.ndarray:
        """The mounting handed out for the output (the forearm's turned by the wrist
        prior); ``mount`` itself when there is none."""
        if self.wrist_turn is None:
            return mount
        out = mount.copy()
        f = SEG_INDEX['forearm']
        out[f] = qmul(mount[f], self.wrist_turn)
        return out

    def _pairs(self, qa: np.ndarray, wcs: np.ndarray, mounted: bool = False):
        """(parent, child) segment orientations per joint of IMU orientations qa (of
        segment orientations with ``mounted``)."""
        if not mounted:
            qa = qmul(qa, self.mount)
        qp = qa[..., PARENT, :].copy()
        qc = qa[..., CHILD, :]
        qp[..., 0, :] = qmul(qp[..., 0, :], wcs)
        return qp, qc

    # ---------------------------------------------------------------- rates
    # the corrector's ring of delayed rates (uses self.d, self._ring, self._g)
    _push = ChainCorrector._push

    def track(self, gyr: np.ndarray, valid: np.ndarray) -> None:
        """Before the initial pose: only remember the rates (for dω/dt)."""
        self._push(gyr, valid)
