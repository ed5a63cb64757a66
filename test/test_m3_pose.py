"""M3's calibration does not take the initial pose as exact, nor the hand as flat."""
import numpy as np

from handtrack_ros.core.m3 import (M3Params, hand_up_estimate, mounting_calibration,
                                   pose_prior_correction)
from handtrack_ros.core.model import FINGER_SEGMENTS, SEG_INDEX, SEGMENTS, load_subject
from handtrack_ros.core.quaternion import qangle, qconj, qfrom_axis_angle, qmul, qrotate, qz
from handtrack_ros.sim.sensors import random_misalignment

HAND = SEG_INDEX['hand']
FINGER = np.array([s[0] == 'F' for s in SEGMENTS])


def _angle(a, b):
    return np.degrees(np.arccos(np.clip(np.dot(a, b), -1.0, 1.0)))


def _chain_pose(expected, rng, sd_deg):
    """Segment orientations relative to the hand of a pose held within N(0, sd) per
    finger flexion (F2-F5) and thumb CMC angle (2 sd): (17, 4)."""
    seg = expected.copy()
    for f, segs in FINGER_SEGMENTS.items():
        turn = np.array([1.0, 0, 0, 0])
        for k, s in enumerate(segs):
            sd = np.radians(sd_deg) * (2.0 if f == 'F1' and k == 0 else 1.0)
            turn = qmul(turn, qz(rng.normal(0.0, sd)))
            if f == 'F1' and k == 0:
                ax = rng.normal(size=3)
                turn = qmul(turn, qfrom_axis_angle(ax / np.linalg.norm(ax),
                                                   abs(rng.normal(0.0, sd))))
            seg[SEG_INDEX[s]] = qmul(expected[SEG_INDEX[s]], turn)
    return seg


def test_hand_tilt_is_estimated_from_the_straight_fingers():
    """A hand resting 8 deg from flat, every IMU 8-10 deg misaligned, the pose held within
    3 deg: gravity on the hand and the twelve finger IMUs gives the hand's upward axis
    within a few degrees (the flat-hand assumption is 8 deg off), and exactly the
    flat-hand axis when every IMU sits true on a flat hand."""
    model = load_subject()
    expected = model.initial_pose_relative()
    up = model.sign * np.array([1.0, 0.0, 0.0])
    rng = np.random.default_rng(5)
    errs = []
    for _ in range(20):
        ax = np.cross(up, rng.normal(size=3))
        tilt = qfrom_axis_angle(ax / np.linalg.norm(ax), np.radians(8.0))
        u = qrotate(tilt, up)                        # the hand's true up, hand frame
        seg = _chain_pose(expected, rng, 3.0)
        mis = random_misalignment(rng, 17, (8.0, 10.0))
        acc = 9.81 * qrotate(qconj(qmul(seg, mis)), np.broadcast_to(u, (17, 3)))
        g = hand_up_estimate(acc, expected, None, up, 0.09, 0.05, 0.17)
        errs.append(_angle(g, u))
    assert np.mean(errs) < 3.0 and np.max(errs) < 5.0, errs
    acc = 9.81 * qrotate(qconj(expected), np.broadcast_to(up, (17, 3)))
    np.testing.assert_allclose(hand_up_estimate(acc, expected, None, up, 0.09, 0.05, 0.17),
                               up, atol=1e-12)


def test_known_mcp_offset_is_recovered_with_a_tight_mounting_prior():
    """F2's MCP held 6 deg flexed, IMUs mounted true: the pose-exact calibration puts the
    6 deg into the three F2 IMUs' mountings; with the priors the segment frames move
    towards the truth, all the way when the mounting prior is tight, not at all with
    pose_sd = 0 (bit-identical to the pose-exact calibration)."""
    model = load_subject()
    expected = model.initial_pose_relative()
    seg = expected.copy()
    for s in FINGER_SEGMENTS['F2']:
        seg[SEG_INDEX[s]] = qmul(expected[SEG_INDEX[s]], qz(np.radians(6.0)))
    c0 = mounting_calibration(seg, expected)
    np.testing.assert_array_equal(mounting_calibration(seg, expected, pose_sd=0.0), c0)
    ok = np.ones(17, dtype=bool)
    err = {}
    for name, msd in (('exact', None), ('prior', 0.09), ('tight', 1e-4)):
        c = c0 if msd is None else pose_prior_correction(c0, ok, 0.05, msd)
        frames = qmul(seg, c)          # qa ⊗ c with the IMUs on the segments (qa = seg)
        err[name] = np.degrees(qangle(qmul(qconj(seg), frames)))
    f2 = [SEG_INDEX[s] for s in FINGER_SEGMENTS['F2']]
    np.testing.assert_allclose(err['exact'][f2], 6.0, atol=1e-9)
    assert np.all(err['prior'][f2] < 6.0 - 0.5) and np.all(err['prior'][f2] > 0.5)
    assert np.all(err['tight'][f2] < 0.01)
    others = FINGER & ~np.isin(np.arange(17), f2)
    np.testing.assert_allclose(err['prior'][others], 0.0, atol=1e-9)


def test_pose_prior_lowers_the_expected_calibration_error():
    """Over random poses (3 deg per joint, thumb CMC 6 deg) and 5-10 deg mountings, the
    calibration with the priors leaves smaller segment-frame errors on average than the
    one that takes the pose as exact, and leaves the axial rotation (no DoF) alone."""
    model = load_subject()
    expected = model.initial_pose_relative()
    rng = np.random.default_rng(3)
    p = M3Params()
    before, after = [], []
    for _ in range(40):
        seg = _chain_pose(expected, rng, 3.0)
        mis = random_misalignment(rng, 17, (5.0, 10.0))
        mis[HAND] = [1.0, 0, 0, 0]
        qa = qmul(seg, mis)
        for c, out in ((mounting_calibration(qa, expected), before),
                       (mounting_calibration(qa, expected, pose_sd=p.pose_sd,
                                             mount_sd=p.mount_sd), after)):
            e = np.degrees(qangle(qmul(mis, c)))    # c should be mis*
            out.append(np.mean(e[FINGER] ** 2))
    assert np.mean(after) < 0.85 * np.mean(before), (np.mean(after), np.mean(before))


def test_imperfect_pose_session_tilt_and_batch_equals_streaming():
    """A short simulated session (F2 flexion, hand resting 8 deg tilted, pose within
    3 deg, IMUs 8-10 deg misaligned): M3's calibrated hand frame has the hand's true
    upward axis within 4 deg (the flat-hand calibration: over 6 deg off), and the live
    tracker gives M3's batch fingertips."""
    from handtrack_ros.core.pipeline import HandTracker, run_batch
    from handtrack_ros.sim.sensors import SensorParams
    from handtrack_ros.sim.virtual_hand import simulate
    s = simulate('F-F2', 'lab', seed=1, pose_sd_deg=3.0, rest_tilt_deg=8.0,
                 sensors=SensorParams(misalignment_deg=(8.0, 10.0)))
    model = load_subject()
    imu = s.imu
    n = min(len(imu), 2000)
    batch = run_batch(imu, model, ('M3',), ipa_window=s.initial_pose)['M3']
    tr = HandTracker(model, imu.rate, method='M3', mag_rate=imu.mag_rate,
                     ipa_window=s.initial_pose)
    k_pose = None
    for k in range(n):
        r = tr.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k])
        np.testing.assert_array_equal(r.valid, batch.valid[k])
        np.testing.assert_allclose(r.fingertips, batch.fingertips[k], rtol=0, atol=1e-9)
        if k_pose is None and tr.fusion.m3.active:
            k_pose = k
    assert k_pose is not None
    g = qmul(s.truth.wcs_quat[k_pose], s.truth.seg_quat[k_pose, HAND])
    up_true = qrotate(qconj(g), np.array([0.0, 0.0, 1.0]))
    up_flat = model.sign * np.array([1.0, 0.0, 0.0])
    flat_err = _angle(up_flat, up_true)        # the rest tilt and the held wrist angle
    assert flat_err > 6.0
    assert _angle(tr.fusion.m3.n_seg[HAND], up_true) < min(4.0, 0.5 * flat_err)
    # the wrist prior turned the forearm's output frame from the sample after the pose
    assert tr.fusion.m3.wrist_turn is not None


def test_simulated_rest_tilt():
    """rest_tilt_deg: the hand (with the forearm) rests that far from flat, initial pose
    included (the hand's dorsal axis that far from the vertical), recorded in the meta;
    the joint angles and the other random streams are unchanged; bad values raise."""
    import pytest
    from handtrack_ros.sim.virtual_hand import SimulationError, simulate
    flat = simulate('A-F2', seed=4)
    tilted = simulate('A-F2', seed=4, rest_tilt_deg=7.0)
    model = load_subject()
    k = int(np.flatnonzero(flat.imu.t <= flat.initial_pose[1])[-1])
    for s, want in ((flat, 0.0), (tilted, 7.0)):
        g = qmul(s.truth.wcs_quat[k], s.truth.seg_quat[k, HAND])
        up = qrotate(g, model.sign * np.array([1.0, 0.0, 0.0]))
        assert abs(_angle(up, np.array([0.0, 0.0, 1.0])) - want) < 0.02   # pitch, then roll
    assert np.hypot(*tilted.meta['rest_tilt_deg']) == pytest.approx(7.0, abs=2e-3)
    np.testing.assert_array_equal(flat.truth.joint_angles, tilted.truth.joint_angles)
    assert flat.meta['imu_misalignment_wxyz'] == tilted.meta['imu_misalignment_wxyz']
    assert flat.meta['gyr_bias_rad_s'] == tilted.meta['gyr_bias_rad_s']
    for bad in (-1.0, float('nan'), 50.0, (8.0, 5.0)):
        with pytest.raises(SimulationError):
            simulate('A-F2', seed=4, rest_tilt_deg=bad)


def _calibration_errors(rng, pose_deg, tilt_deg, mis_deg, variants, n=40):
    """Mean squared finger-frame error (deg^2) of each calibration variant over n random
    initial poses: the frame ``qa ⊗ c`` against the segment's true one, i.e. the angle of
    ``mis ⊗ c`` (the hand's own heading misalignment, common to all, included)."""
    model = load_subject()
    expected = model.initial_pose_relative()
    up = model.sign * np.array([1.0, 0.0, 0.0])
    out = {k: [] for k in variants}
    for _ in range(n):
        seg = _chain_pose(expected, rng, pose_deg) if pose_deg else expected.copy()
        ax = np.cross(up, rng.normal(size=3))
        tilt = qfrom_axis_angle(ax / np.linalg.norm(ax), np.radians(rng.uniform(*tilt_deg)))
        mis = random_misalignment(rng, 17, mis_deg)
        qa = qmul(seg, mis)
        acc = 9.81 * qrotate(qconj(qa), np.broadcast_to(qrotate(tilt, up), (17, 3)))
        for k, kw in variants.items():
            c = mounting_calibration(qa, expected, acc=acc, up_hand=up, **kw)
            out[k].append(np.mean(np.degrees(qangle(qmul(mis, c)))[FINGER] ** 2))
    return {k: float(np.mean(v)) for k, v in out.items()}


def test_exact_pose_and_flat_hand_are_recognised():
    """The calibration weighs 'pose held exactly, hand flat' against 'pose off, hand
    tilted': on exact poses of a flat hand (IMUs 5-10 deg misaligned) it is as good as the
    calibration that takes them as exact (within 3 %), where the priors alone (no such
    hypothesis) are over 15 % worse; on imperfect poses (3 deg per joint, hand 5-10 deg
    tilted, IMUs 8-10 deg) it keeps the priors' gain (under half the exact calibration's
    error, within 15 % of the priors alone)."""
    p = M3Params()
    variants = {
        'exact': dict(pose_sd=0.0, hand_tilt='flat'),
        'weighed': dict(pose_sd=p.pose_sd, hand_tilt='fingers', mount_sd=p.mount_sd,
                        rest_tilt_sd=p.rest_tilt_sd, flat_prior=p.flat_prior,
                        exact_pose_prior=p.exact_pose_prior),
        'priors': dict(pose_sd=p.pose_sd, hand_tilt='fingers', mount_sd=p.mount_sd,
                       rest_tilt_sd=p.rest_tilt_sd)}
    assert p.flat_prior > 0 and p.exact_pose_prior > 0
    rng = np.random.default_rng(11)
    e = _calibration_errors(rng, 0.0, (0.0, 0.0), (5.0, 10.0), variants)
    assert e['weighed'] <= 1.03 * e['exact'], e
    assert e['priors'] > 1.15 * e['exact'], e
    e = _calibration_errors(rng, 3.0, (5.0, 10.0), (8.0, 10.0), variants)
    assert e['weighed'] < 0.5 * e['exact'], e
    assert e['weighed'] < 1.15 * e['priors'], e


def test_posterior_probabilities_are_reported_and_switch_off():
    """``info`` gets p_tilt and p_pose in [0, 1]; pose_sd = 0 gives p_pose 0 and the
    pose-exact calibration; flat_prior = exact_pose_prior = 0 give probability 1."""
    model = load_subject()
    expected = model.initial_pose_relative()
    up = model.sign * np.array([1.0, 0.0, 0.0])
    rng = np.random.default_rng(2)
    seg = _chain_pose(expected, rng, 3.0)
    qa = qmul(seg, random_misalignment(rng, 17, (8.0, 10.0)))
    acc = 9.81 * qrotate(qconj(qa), np.broadcast_to(up, (17, 3)))
    info = {}
    mounting_calibration(qa, expected, acc=acc, up_hand=up, hand_tilt='fingers',
                         pose_sd=0.05, flat_prior=0.5, exact_pose_prior=0.5, info=info)
    assert 0.0 <= info['p_tilt'] <= 1.0 and 0.0 <= info['p_pose'] <= 1.0
    info = {}
    c = mounting_calibration(qa, expected, acc=acc, up_hand=up, hand_tilt='flat',
                             pose_sd=0.0, exact_pose_prior=0.5, info=info)
    assert info['p_pose'] == 0.0
    np.testing.assert_array_equal(
        c, mounting_calibration(qa, expected, acc=acc, up_hand=up, hand_tilt='flat'))
    info = {}
    mounting_calibration(qa, expected, acc=acc, up_hand=up, hand_tilt='fingers',
                         pose_sd=0.05, info=info)
    assert info['p_tilt'] == 1.0 and info['p_pose'] == 1.0
    # no finger segment present: nothing to weigh, the hand alone calibrated
    seg_ok = np.zeros(17, dtype=bool)
    seg_ok[HAND] = True
    c = mounting_calibration(qa, expected, seg_ok, acc, up, hand_tilt='fingers',
                             pose_sd=0.05, flat_prior=0.5, exact_pose_prior=0.1)
    np.testing.assert_array_equal(c[FINGER], np.tile([1.0, 0, 0, 0], (FINGER.sum(), 1)))


def _m3_rmse(s, model, **kw) -> float:
    from handtrack_ros.core.pipeline import run_batch
    r = run_batch(s.imu, model, ('M3',), ipa_window=s.initial_pose,
                  m3_params=M3Params(**kw))['M3']
    e = np.linalg.norm(r.fingertips - s.truth.fingertips, axis=-1)
    return float(np.sqrt(np.nanmean(e[np.asarray(r.aligned, dtype=bool)] ** 2)))


def test_short_sessions_exact_pose_not_worse_imperfect_pose_better():
    """Three short simulated F2 flexion sessions (seeds 1-3). Exact pose, flat hand,
    default sensors: M3's fingertip RMSE with its default calibration is within 0.1 cm of
    the calibration that takes the pose as exact and the hand as flat (pose_sd=0,
    hand_tilt='flat') in each session and within 0.03 cm on average; the priors without
    the exact-pose hypothesis are over 0.2 cm worse (seed 1).
    The same motion with the pose within 3 deg, the hand 5-10 deg tilted, IMUs 8-10 deg
    off and accelerometer biases within 0.2 m/s^2: M3's default is better on average than
    the pose-exact calibration by over 10 %."""
    from handtrack_ros.sim.sensors import SensorParams
    from handtrack_ros.sim.virtual_hand import simulate
    model = load_subject()
    exact_cal = dict(pose_sd=0.0, hand_tilt='flat')
    imperfect = {'new': [], 'exact_cal': []}
    exact = {'new': [], 'exact_cal': []}
    for seed in (1, 2, 3):
        s = simulate('F-F2', 'lab', seed=seed)
        new, old = _m3_rmse(s, model), _m3_rmse(s, model, **exact_cal)
        assert new <= old + 1e-3, (seed, new, old)
        exact['new'].append(new)
        exact['exact_cal'].append(old)
        if seed == 1:
            priors = _m3_rmse(s, model, flat_prior=0.0, exact_pose_prior=0.0)
            assert priors > new + 2e-3, (priors, new)
        s = simulate('F-F2', 'lab', seed=seed, pose_sd_deg=3.0, rest_tilt_deg=(5.0, 10.0),
                     sensors=SensorParams(misalignment_deg=(8.0, 10.0), acc_bias_max=0.2))
        imperfect['new'].append(_m3_rmse(s, model))
        imperfect['exact_cal'].append(_m3_rmse(s, model, **exact_cal))
    assert np.mean(exact['new']) <= np.mean(exact['exact_cal']) + 3e-4, exact
    assert np.mean(imperfect['new']) < 0.9 * np.mean(imperfect['exact_cal']), imperfect
