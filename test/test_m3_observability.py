"""What of an imperfect initial pose no sensor data can show, and M3's calibration there."""
import numpy as np
import pytest

from handtrack_ros.core.kinematics import Kinematics
from handtrack_ros.core.m3 import (POSE_GIVEN, mounting_calibration, pose_prior_correction,
                                   unobservable_pose_part)
from handtrack_ros.core.model import DOF_NAMES, FINGER_SEGMENTS, JOINTS, SEG_INDEX, load_subject
from handtrack_ros.core.quaternion import qangle, qconj, qmul, qx, qz
from handtrack_ros.sim.hand import VirtualHand
from handtrack_ros.sim.sensors import (SensorParams, gyro_from_quats, random_misalignment,
                                       specific_force)
from handtrack_ros.sim.virtual_hand import initial_pose_deviation, sensor_poses

RATE = 100.0
JOINT = {j.name: i for i, j in enumerate(JOINTS)}


def _signals(model, dev, left, right, seed=7):
    """IMU orientations, positions and fingertips (WCS) of a 6 s motion in which every DoF
    moves (10-30 deg, 0.3-1 Hz) from the held initial pose (nominal + dev) while the
    forearm turns and moves, and of its twin: relative orientations ``left* rel right*``,
    the forearm turned by left[wrist], each IMU's mounting the one that makes the twin's
    initial-pose sample agree with the truth's."""
    rng = np.random.default_rng(seed)
    hand = VirtualHand(model, dev)
    t = np.arange(0.0, 6.0, 1.0 / RATE)
    amp = np.radians(rng.uniform(10.0, 30.0, len(DOF_NAMES)))
    fr = rng.uniform(0.3, 1.0, len(DOF_NAMES))
    ph = rng.uniform(0.0, 2.0 * np.pi, len(DOF_NAMES))
    w = 2.0 * np.pi * fr * t[:, None] + ph
    ang = hand.initial_angles() + dev + amp * (np.sin(w) - np.sin(ph))
    rel = hand.relative(ang)
    alt = qmul(qmul(qconj(left), rel), qconj(right))
    wq = qmul(qz(0.4 * np.sin(0.6 * t)), qx(np.full_like(t, 0.12)))
    wp = np.stack([0.05 * np.sin(0.8 * t), 0.03 * np.cos(0.5 * t), 0.02 * np.sin(t)], -1)
    wq_alt = qmul(wq, left[JOINT['wrist']])
    mis = random_misalignment(rng, 17, (5.0, 10.0))
    kin = Kinematics(model)
    poses, poses_alt = kin.forward(rel), kin.forward(alt)
    seg = qmul(wq[0], poses[0, :, :4])
    seg_alt = qmul(wq_alt[0], poses_alt[0, :, :4])
    mis_alt = qmul(qmul(qconj(seg_alt), seg), mis)
    q, p = sensor_poses(kin, poses, wq, wp, mis)
    q2, p2 = sensor_poses(kin, poses_alt, wq_alt, wp, mis_alt)
    return (q, p, Kinematics.fingertips(poses)), (q2, p2, Kinematics.fingertips(poses_alt))


def _acc(q, p):
    return specific_force(q[1:-1], p[:-2], p[1:-1], p[2:], 1.0 / RATE)


def test_unobservable_part_of_the_pose_gives_the_same_imu_signals():
    """A pose held within 3 deg per joint (thumb CMC 6, wrist 4) and its twin without the
    unobservable part of the deviation (hinge flexions, the thumb CMC's twist about the
    thumb's hinge axis, the wrist's flexion), each IMU's mounting taking up the
    difference: the IMU orientations (so gravity in the IMU frames) and the rates are the
    same to rounding at every sample, the accelerations differ only by the lever-arm part
    (far below the sensors' noise), yet the fingertips differ by centimetres. An
    observable offset (F2's MCP abduction) cannot be taken up this way."""
    model = load_subject()
    dev = initial_pose_deviation(np.random.default_rng(3), 3.0)
    left, right = unobservable_pose_part(dev, model.thumb_initial_pose)
    (q, p, tips), (q2, p2, tips2) = _signals(model, dev, left, right)
    assert np.max(qangle(qmul(qconj(q), q2))) < 1e-9
    gyr, gyr2 = gyro_from_quats(q, 1.0 / RATE), gyro_from_quats(q2, 1.0 / RATE)
    assert np.max(np.abs(gyr - gyr2)) < 1e-7                       # rad/s
    # the accelerations: only the lever-arm part differs (in this draw the IMUs sit up to
    # 4 mm apart on the fingers, 12 mm on the forearm), about the accelerometer noise
    # (0.02 m/s^2 per axis at 100 Hz) in this brisk motion, below the default bias
    da = np.linalg.norm(_acc(q, p) - _acc(q2, p2), axis=-1)
    sd = SensorParams().acc_noise_density * np.sqrt(RATE / 2.0)
    assert np.sqrt(np.mean(da ** 2)) < sd and np.max(da) < SensorParams().acc_bias_max * 1.5
    dp = np.linalg.norm(p - p2, axis=-1)
    assert np.max(dp[:, 1:]) < 0.006 and np.max(dp) < 0.015, dp.max(0)
    assert np.max(da) > 1e-3                                       # but not identical
    dt = np.linalg.norm(tips - tips2, axis=-1)
    assert np.max(dt) > 0.01, dt.max(0)                            # the poses differ
    # an abduction offset of F2's MCP: no mounting takes it up (the PIP hinge shows it)
    left_b, right_b = left.copy(), right.copy()
    right_b[JOINT['F2_mcp']] = qx(np.radians(4.0))
    (q, _, _), (q2, _, _) = _signals(model, dev, left_b, right_b)
    f2 = [SEG_INDEX[s] for s in FINGER_SEGMENTS['F2'][1:]]
    assert np.degrees(np.max(qangle(qmul(qconj(q[:, f2]), q2[:, f2])))) > 1.0


def test_unobservable_part_components():
    """The twin's rotations: hinge flexions about z on the child side, the wrist's flexion
    about z on the parent side, the thumb CMC's twist about F1p's z (nothing else of a
    CMC deviation that is pure abduction), identity for the MCPs of F2-F5 and an exact
    pose."""
    model = load_subject()
    cmc0 = model.thumb_initial_pose
    left, right = unobservable_pose_part(np.zeros(len(DOF_NAMES)), cmc0)
    np.testing.assert_array_equal(np.concatenate([left, right]), np.tile([1.0, 0, 0, 0], (32, 1)))
    dev = np.zeros(len(DOF_NAMES))
    k = {n: i for i, n in enumerate(DOF_NAMES)}
    dev[k['f3_pip_flexion']] = 0.05
    dev[k['f2_mcp_flexion']] = 0.07
    dev[k['f2_mcp_abduction']] = 0.04
    dev[k['wrist_flexion']] = -0.06
    dev[k['wrist_deviation']] = 0.03
    dev[k['f1_cmc_abduction']] = 0.1
    left, right = unobservable_pose_part(dev, cmc0)
    np.testing.assert_allclose(right[JOINT['F3_pip']], qz(0.05), atol=1e-15)
    np.testing.assert_allclose(left[JOINT['wrist']], qz(-0.06), atol=1e-15)
    np.testing.assert_allclose(right[JOINT['F2_mcp']], [1.0, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(right[JOINT['F1_cmc']], [1.0, 0, 0, 0], atol=1e-15)
    dev[k['f1_cmc_flexion']] = 0.08          # flexion with the CMC abducted 30 deg: a twist
    _, right = unobservable_pose_part(dev, cmc0)
    assert 0.03 < qangle(right[JOINT['F1_cmc']]) < 0.08
    np.testing.assert_allclose(right[JOINT['F1_cmc']][1:3], 0.0, atol=1e-15)


def test_pose_floor_of_a_single_hinge_offset():
    """The study's floor (the fingertip error of the twin) for an F2 PIP held 5 deg flexed
    and nothing else: zero for the other fingers, at the initial pose the chord of 5 deg
    about the PIP centre for F2; zero for an exact pose."""
    from handtrack_ros.sim.virtual_hand import simulate
    from handtrack_ros.tools.m3_study import pose_floor
    s = simulate('A-F2', seed=4)
    assert np.max(pose_floor(s)) == 0.0
    dev = {n: 0.0 for n in DOF_NAMES}
    dev['f2_pip_flexion'] = 5.0
    s.meta['initial_pose_deviation_deg'] = dev
    fl = pose_floor(s)
    model = load_subject()
    k = int(np.flatnonzero(s.imu.t <= s.initial_pose[1])[-1])
    lever = model.lengths['F2m'] + model.lengths['F2d']       # straight finger: PIP to tip
    assert fl[k, 1] == pytest.approx(2.0 * np.sin(np.radians(2.5)) * lever, rel=0.05)
    assert np.max(fl[:, [0, 2, 3, 4]]) == 0.0
    assert np.max(fl[:, 1]) > 0.5 * fl[k, 1]


def _calibrate(seg, expected, given):
    c0 = mounting_calibration(seg, expected)
    return c0, pose_prior_correction(c0, np.ones(17, dtype=bool), 0.05, 0.09, given=given)


def test_pose_given_leaves_the_unobservable_part_as_the_pose_exact_calibration():
    """IMUs mounted true, the thumb held with its CMC twisted 4 deg about the thumb's
    hinge axis and MCP and IP 3 deg flexed (all unobservable): 'unobservable' leaves the
    thumb's frames where the pose-exact calibration puts them (to rounding), 'none' moves
    them; F2's MCP 6 deg flexed: 'flexion' leaves F2's frames, 'unobservable' does not."""
    model = load_subject()
    expected = model.initial_pose_relative()
    seg = expected.copy()
    turn = np.array([1.0, 0, 0, 0])
    for s_, a in zip(FINGER_SEGMENTS['F1'], (4.0, 3.0, 3.0)):
        turn = qmul(turn, qz(np.radians(a)))
        seg[SEG_INDEX[s_]] = qmul(expected[SEG_INDEX[s_]], turn)
    for s_ in FINGER_SEGMENTS['F2']:
        seg[SEG_INDEX[s_]] = qmul(expected[SEG_INDEX[s_]], qz(np.radians(6.0)))
    f1 = [SEG_INDEX[s_] for s_ in FINGER_SEGMENTS['F1']]
    f2 = [SEG_INDEX[s_] for s_ in FINGER_SEGMENTS['F2']]
    c0, c = _calibrate(seg, expected, 'unobservable')
    np.testing.assert_allclose(c[f1], c0[f1], rtol=0, atol=1e-15)
    assert np.min(qangle(qmul(qconj(c0[f2]), c[f2]))) > np.radians(0.5)
    _, c = _calibrate(seg, expected, 'none')
    assert np.min(qangle(qmul(qconj(c0[f1]), c[f1]))) > np.radians(0.2)
    _, c = _calibrate(seg, expected, 'flexion')
    np.testing.assert_allclose(c[f1 + f2], c0[f1 + f2], rtol=0, atol=1e-15)
    _, c = _calibrate(seg, expected, frozenset())
    np.testing.assert_array_equal(c, _calibrate(seg, expected, 'none')[1])
    assert POSE_GIVEN['unobservable'] < POSE_GIVEN['flexion']
    with pytest.raises(ValueError):
        _calibrate(seg, expected, 'all')


def test_simulated_twin_sessions_give_the_same_data_and_the_same_estimates():
    """The simulator's twin of a session held within 3 deg (``simulate(twin=True)``: the
    same motion without the unobservable part of the deviation, the mountings taking it
    up): the gyroscope and magnetometer streams are the original's to rounding, the
    accelerometers' differ by the lever-arm part only, the truths' fingertips by
    millimetres to centimetres; M2 and M3 give the same fingertips for both (within
    0.1 mm; observed 2 µm), so one of the two sessions has at least half the floor as
    error.
    The twin's own floor is zero."""
    from handtrack_ros.core.pipeline import run_batch
    from handtrack_ros.sim.virtual_hand import SimulationError, simulate
    from handtrack_ros.tools.m3_study import pose_floor
    kw = dict(seed=1, pose_sd_deg=3.0, optical=False, rest_tilt_deg=6.0,
              sensors=SensorParams(misalignment_deg=(8.0, 10.0)))
    a = simulate('F-F2', 'lab', **kw)
    b = simulate('F-F2', 'lab', twin=True, **kw)
    assert b.meta['unobservable_twin'] and not a.meta['unobservable_twin']
    np.testing.assert_allclose(a.imu.gyr, b.imu.gyr, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.imu.mag, b.imu.mag, rtol=0, atol=1e-15)
    da = np.linalg.norm(a.imu.acc - b.imu.acc, axis=-1)
    sd = SensorParams().acc_noise_density * np.sqrt(a.imu.rate / 2.0)
    assert np.sqrt(np.mean(da ** 2)) < sd and 1e-4 < np.max(da) < 0.1
    dt = np.linalg.norm(a.truth.fingertips - b.truth.fingertips, axis=-1)
    assert np.max(dt) > 0.004, dt.max(0)
    np.testing.assert_allclose(pose_floor(a), dt, rtol=0, atol=1e-5)    # subject rounding
    assert np.max(pose_floor(b)) < 1e-5          # the meta's deviation: 0.001 deg
    model = load_subject()
    for m in ('M2', 'M3'):
        ra, rb = (run_batch(s.imu, model, (m,), ipa_window=s.initial_pose)[m] for s in (a, b))
        de = np.linalg.norm(ra.fingertips - rb.fingertips, axis=-1)
        assert np.nanmax(de) < 1e-4, (m, np.nanmax(de), np.max(dt))     # 0.1 mm
    with pytest.raises(SimulationError):
        simulate('F-F2', 'lab', seed=1, twin=True, optical=True)


def test_study_tool_reports_the_floor():
    """m3_study: a short lab trial gets a floor per row (the twin pose scored by the same
    evaluation: against the optical reference, whose own error it then carries: under
    1 mm with an exact pose, well above that with the pose held within 3 deg); a long
    session's windows get rows 'floor' and 'nominal', zero for an exact pose."""
    from handtrack_ros.sim.virtual_hand import simulate
    from handtrack_ros.tools.m3_study import short_study, study
    exact = short_study(simulate('F-F2', 'lab', seed=1))
    off = short_study(simulate('F-F2', 'lab', seed=1, pose_sd_deg=3.0))
    assert [r[0] for r in exact] == [r[0] for r in off] == ['F2 position']
    assert exact[0][3] < 1e-3 and off[0][3] > exact[0][3] + 2e-3, (exact, off)
    s = simulate('LONG', seed=0, duration=60.0, pose_sd_deg=3.0)
    r = study(s, 30.0, rows=('M3',))
    assert set(r['windows']) == {'M3', 'floor', 'nominal'}
    assert np.shape(r['windows']['floor']) == (2, 5) and np.min(r['windows']['floor']) > 0
    assert 'floor' not in study(simulate('LONG', seed=0, duration=60.0), 30.0,
                                rows=('M3',))['windows']
