"""M3 heading correction: each constraint on synthetic pairs with a known heading offset."""
import numpy as np
import pytest

from test_forward_model import independent_forward, joint_trajectories, rx, ry, rz

from handtrack_ros.core.m3 import HeadingCorrector, M3Params
from handtrack_ros.core.model import JOINTS, SEG_INDEX, load_subject
from handtrack_ros.core.quaternion import (qangle, qconj, qfrom_axis_angle, qfrom_matrix,
                                           qmul, qrotate, qz)

NAMES = [j.name for j in JOINTS]
RATE = 100.0


def scene(n=9000, seed=3, hand_motion=True, axis_vertical=False):
    rng = np.random.default_rng(seed)
    model = load_subject()
    ang = joint_trajectories(model, n, rng)
    tt = np.linspace(0, 1, n)
    if axis_vertical:
        # the segment z axes (flexion hinges) point up: hand still in this orientation
        ang[:, :, 1:] = 0.0     # no abduction: every hinge axis stays exactly vertical
        wcs = np.repeat(np.eye(3)[None], n, 0)
    elif hand_motion:
        wcs = np.array([rz(4 * np.pi * a) @ rx(0.6 * np.sin(9 * a)) @ ry(0.5 * np.sin(7 * a))
                        for a in tt])
    else:
        wcs = np.repeat(np.eye(3)[None], n, 0)
    seg_r, _ = independent_forward(model, ang, wcs)
    return model, qfrom_matrix(seg_r)


def corrupt(q, offsets_deg, start=100, ramp=2000):
    """Heading drift: each listed segment's heading turns by its offset, growing linearly
    over ``ramp`` samples from ``start`` on (a drift, not a jump: a heading that differs
    right at the initial pose is the IMU's mounting, see misalign)."""
    off = np.zeros(17)
    for seg, deg in offsets_deg.items():
        off[SEG_INDEX[seg]] = np.radians(deg)
    q = q.copy()
    k = np.arange(len(q) - start)
    frac = np.minimum(1.0, (k + 1) / max(1, ramp))
    q[start:] = qmul(qz(frac[:, None] * off), q[start:])
    return q


def misalign(q, offsets_deg, k):
    """IMU mounting misaligned about the axis that is vertical at sample k (the initial
    pose), as the initial-pose alignment leaves it: the aligned orientation is right at k
    (the alignment takes the offset as heading) and wrong once the segment turns:
    ``qz(-b) ⊗ q ⊗ rot(n, b)``, n the segment's axis that is vertical at k."""
    q = q.copy()
    for seg, deg in offsets_deg.items():
        i = SEG_INDEX[seg]
        b = np.radians(deg)
        n = qrotate(qconj(q[k, i]), np.array([0, 0, 1.0]))
        q[:, i] = qmul(qmul(qz(np.array(-b)), q[:, i]), qfrom_axis_angle(n, b))
    return q


def run(model, q, moving=True, params=None, hc_out=None):
    n = len(q)
    gyr = np.full((n, 17, 3), 0.5 if moving else 0.0)
    acc = np.zeros((n, 17, 3))
    hc = HeadingCorrector(model, RATE, params)
    hc.on_initial_pose(q[40], np.array([1.0, 0, 0, 0]))
    d = np.degrees(hc.batch(q, gyr, acc, np.ones((n, 17), dtype=bool), start=40))
    if hc_out is not None:
        hc_out.append(hc)
    return d


def test_hinge_constraint_converges_to_known_offset():
    model, q = scene()
    d = run(model, corrupt(q, {'F2m': 10.0, 'F4d': -7.0}))
    assert d[-1, NAMES.index('F2_pip')] == pytest.approx(-10.0, abs=1.0)
    assert d[-1, NAMES.index('F2_dip')] == pytest.approx(10.0, abs=1.0)
    assert d[-1, NAMES.index('F4_dip')] == pytest.approx(7.0, abs=1.0)
    # joints without an offset stay put
    assert abs(d[-1, NAMES.index('F3_pip')]) < 0.5
    assert abs(d[-1, NAMES.index('F5_dip')]) < 0.5


def test_two_dof_constraint_converges_to_known_offset():
    # a drift of 8 deg within 20 s is ~40x what the default drift density expects (the
    # filter would take much of it for mounting, b, at first): the filter is told
    model, q = scene(n=12000)
    d = run(model, corrupt(q, {'F3p': -8.0}), params=M3Params(drift=0.03))
    # F3p turned by -8 deg about the vertical: the MCP needs +8, the PIP -8
    assert d[-1, NAMES.index("F3_mcp")] == pytest.approx(8.0, abs=1.5)
    assert d[-1, NAMES.index("F3_pip")] == pytest.approx(-8.0, abs=1.0)


def test_mounting_heading_misalignment_is_found():
    """A misalignment about the initial vertical (what the initial pose cannot show): both
    Delta and b converge to it, the corrected segment orientations match the true ones,
    and joints without one stay put."""
    from handtrack_ros.core.pipeline import chain_headings
    model, q = scene(n=12000)
    qq = misalign(q, {'F3p': 7.0, 'F2m': -6.0}, 40)
    hcs = []
    d = run(model, qq, hc_out=hcs)
    hc = hcs[0]
    b = np.degrees(hc.bias)
    for jn, want in (('F3_mcp', 7.0), ('F3_pip', -7.0), ('F2_pip', -6.0), ('F2_dip', 6.0)):
        assert d[-1, NAMES.index(jn)] == pytest.approx(want, abs=0.5), jn
        assert b[NAMES.index(jn)] == pytest.approx(want, abs=0.5), jn
    for jn in ('F2_mcp', 'F4_mcp', 'F4_pip', 'F5_dip'):
        assert abs(d[-1, NAMES.index(jn)]) < 0.3 and abs(b[NAMES.index(jn)]) < 0.3, jn
    # the corrected orientations over the last 20 s: qz(h) ⊗ q ⊗ mount
    h = chain_headings(np.radians(d[-2000:]))
    got = qmul(qmul(qz(h), qq[-2000:]), hc.mount)
    err = np.degrees(qangle(qmul(qconj(q[-2000:]), got)))
    raw = np.degrees(qangle(qmul(qconj(q), qq)))
    for seg in ('F3p', 'F2m'):
        i = SEG_INDEX[seg]
        assert raw[:, i].max() > 4.0, seg                  # the misalignment shows
        assert err[:, i].max() < 0.7, seg                  # and is corrected


def _imu_scene(n=9000, seed=4):
    """Segment orientations (n, 17, 4) and physically consistent rates and specific forces
    of IMUs at the model's IMU positions (no misalignment), while the whole hand moves
    and translates (0.15 m at 0.5-0.9 Hz: horizontal accelerations of 1-3 m/s^2)."""
    from handtrack_ros.core.model import SEGMENTS
    from handtrack_ros.sim.sensors import gyro_from_quats
    rng = np.random.default_rng(seed)
    model = load_subject()
    ang = joint_trajectories(model, n + 2, rng)
    tt = np.arange(n + 2) / RATE
    wrot = np.array([rz(0.8 * np.sin(0.3 * a)) @ rx(0.4 * np.sin(0.7 * a))
                     @ ry(0.3 * np.sin(0.5 * a)) for a in tt])
    wpos = 0.15 * np.stack([np.sin(2 * np.pi * 0.7 * tt), np.sin(2 * np.pi * 0.5 * tt + 1.0),
                            0.3 * np.sin(2 * np.pi * 0.9 * tt)], -1)
    s_ = model.sign
    R = np.zeros((n + 2, 17, 3, 3))
    p = np.zeros((n + 2, 17, 3))
    for i in range(n + 2):
        Rs = {'forearm': np.eye(3)}
        Ps = {'forearm': np.zeros(3)}
        for j, jt in enumerate(JOINTS):
            z, x, y = ang[i, j]
            origin = Ps[jt.parent]
            if jt.parent == 'hand':
                origin = origin + Rs[jt.parent] @ model.base_offset[jt.child[:2]]
            Rs[jt.child] = Rs[jt.parent] @ rz(z) @ rx(x) @ ry(y)
            Ps[jt.child] = origin + Rs[jt.child] @ np.array([0.0, s_ * model.lengths[jt.child],
                                                            0.0])
        for k, seg in enumerate(SEGMENTS):
            R[i, k] = wrot[i] @ Rs[seg]
            p[i, k] = wpos[i] + wrot[i] @ (Ps[seg] + Rs[seg] @ model.imu_offset[seg])
    q = qfrom_matrix(R)
    acc_w = (p[2:] - 2 * p[1:-1] + p[:-2]) * RATE ** 2
    acc_w[..., 2] += 9.81
    acc = np.einsum('nkji,nkj->nki', R[1:-1], acc_w)             # R^T (a + g)
    gyr = gyro_from_quats(q[:-1], 1.0 / RATE)[:n]                # (q_{k-1}, q_k] rates
    return model, q[1:-1], gyr, acc


@pytest.mark.parametrize('errors', [False, True])
def test_joint_centre_acceleration_converges_to_known_offset(errors):
    """Thumb CMC (3 DoF: only the joint-centre acceleration constraint): the F1p IMU's
    heading drifts by 8 deg; the estimate converges to it, also with accelerometer biases
    of 0.1 m/s^2 per axis and every lever arm 2 cm off (``errors``)."""
    model, q, gyr, acc = _imu_scene()
    n = len(q)
    qq = corrupt(q, {'F1p': 8.0}, ramp=1500)
    params = M3Params(drift=0.03)
    if errors:
        rng = np.random.default_rng(8)
        acc = acc + rng.choice([-0.1, 0.1], size=(1, 17, 3))
        params = M3Params(drift=0.03, lever_arm_error=0.02, lever_arm_seed=3)
    hc = HeadingCorrector(model, RATE, params)
    for k in range(40):
        hc.track(gyr[k], np.ones(17, dtype=bool))
    hc.on_initial_pose(qq[40], np.array([1.0, 0, 0, 0]))
    d = np.degrees(hc.batch(qq, gyr, acc, np.ones((n, 17), dtype=bool), start=40))
    j = NAMES.index('F1_cmc')
    assert d[-1, j] == pytest.approx(-8.0, abs=1.5 if errors else 0.7)
    assert abs(d[-1, NAMES.index('F2_mcp')]) < 1.0      # a joint without an offset
    # the rotational constraints do not reach the CMC: without this one its drift
    # estimate (Delta - b) stays put, and Delta only follows F1p's beta (< 2 deg, far
    # from the 8 deg drift)
    hc = HeadingCorrector(model, RATE, M3Params(drift=0.03, acc_joints=()))
    hc.on_initial_pose(qq[40], np.array([1.0, 0, 0, 0]))
    d = np.degrees(hc.batch(qq, gyr, acc, np.ones((n, 17), dtype=bool), start=40))
    assert abs(d[-1, j] - np.degrees(hc.bias[j])) < 0.05
    assert np.abs(d[:, j]).max() < 2.0


def test_no_motion_no_update():
    model, q = scene(hand_motion=False)
    d = run(model, corrupt(q, {'F2m': 10.0}), moving=False)
    assert np.abs(d).max() == 0.0


def test_vertical_hinge_axis_is_uninformative():
    model, q = scene(axis_vertical=True)
    d = run(model, corrupt(q, {'F2m': 10.0}))
    for nm in ('F2_pip', 'F2_dip', 'F3_pip', 'F3_dip'):
        assert abs(d[-1, NAMES.index(nm)]) < 0.2, nm


def _inputs(n, seed=5):
    """Rates and specific forces that pass the motion gates, with a strip out for a while."""
    rng = np.random.default_rng(seed)
    gyr = 0.5 + 0.3 * rng.standard_normal((n, 17, 3))
    acc = 2.0 * rng.standard_normal((n, 17, 3))
    valid = np.ones((n, 17), dtype=bool)
    valid[n // 3:n // 3 + 200, SEG_INDEX['F3m']] = False
    return gyr, acc, valid


@pytest.mark.parametrize('rate', [100.0, 500.0, 1000.0])
def test_streaming_equals_batch_at_any_rate(rate):
    """Above measure_rate every d-th sample is measured (dω/dt over d samples); batch and
    streaming measure the same samples in the same blocks and give the same Delta."""
    n, start = max(4000, int(10 * rate)), 40          # at least 10 windows
    model, q = scene(n=n)
    q = corrupt(q, {'F2m': 6.0, 'F1m': -5.0, 'hand': 4.0})
    gyr, acc, valid = _inputs(n)
    wcs = np.array([1.0, 0, 0, 0])
    hb = HeadingCorrector(model, rate)
    assert hb.d == int(round(rate / 100.0)) and hb.span == hb.W * hb.d
    hb.on_initial_pose(q[start], wcs)
    d_batch = hb.batch(q, gyr, acc, valid, start=start)
    hs = HeadingCorrector(model, rate)
    d_stream = np.empty_like(d_batch)
    for k in range(n):
        if k < start:
            hs.track(gyr[k], valid[k])
            continue
        if k == start:
            hs.on_initial_pose(q[start], wcs)
        d_stream[k - start] = hs.update(q[k], gyr[k], acc[k], valid[k])
    np.testing.assert_allclose(d_stream, d_batch, rtol=0, atol=1e-12)
    assert np.abs(d_batch[-1]).max() > np.radians(0.3)      # it did correct something
    np.testing.assert_allclose(hs.bias, hb.bias, rtol=0, atol=1e-12)


def test_hinge_estimate_does_not_depend_on_the_rate():
    """The same motion sampled at 100 Hz and at 1 kHz: the same offset is found (at 1 kHz
    every 10th sample is measured, so a window holds as much information as at 100 Hz)."""
    out = {}
    model, q_hi = scene(n=60000)                 # one motion, 60 s at 1 kHz
    for rate, step in ((100.0, 10), (1000.0, 1)):
        q = q_hi[::step]
        q = corrupt(q, {'F2m': 10.0}, start=int(0.4 * rate) + 1, ramp=int(2 * rate))
        n = len(q)
        hc = HeadingCorrector(model, rate)
        start = int(0.4 * rate)
        hc.on_initial_pose(q[start], np.array([1.0, 0, 0, 0]))
        d = np.degrees(hc.batch(q, np.full((n, 17, 3), 0.5), np.zeros((n, 17, 3)),
                                np.ones((n, 17), dtype=bool), start=start))
        out[rate] = d[:, NAMES.index('F2_pip')]
    assert out[100.0][-1] == pytest.approx(-10.0, abs=1.0)
    assert out[1000.0][-1] == pytest.approx(-10.0, abs=1.0)
    # the estimate after each second of motion agrees (same windows in time)
    a = out[100.0][100::100][:50]
    b = out[1000.0][1000::1000][:50]
    assert np.abs(a - b).max() < 1.0


def test_mounting_calibration_removes_finger_imu_misalignment():
    """IMUs mounted with 5-10 deg misalignment: with the initial pose held exactly, the
    calibrated orientations qa ⊗ c equal the true segment orientations at any later time
    (the hand IMU is the reference); a segment without data keeps the identity."""
    from handtrack_ros.core.m3 import mounting_calibration
    from handtrack_ros.core.quaternion import qfrom_axis_angle
    from handtrack_ros.core.model import SEGMENTS
    from handtrack_ros.sim.sensors import random_misalignment
    rng = np.random.default_rng(11)
    model = load_subject()
    expected = model.initial_pose_relative()
    mis = random_misalignment(rng, 17, (5.0, 10.0))
    mis[SEG_INDEX['hand']] = [1.0, 0, 0, 0]
    hand0 = qfrom_axis_angle(np.array([0.3, -0.5, 0.8]) / np.sqrt(0.98), 0.7)
    seg0 = qmul(hand0, expected)                      # the exact initial pose
    c = mounting_calibration(qmul(seg0, mis), expected)
    axes = rng.normal(size=(17, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    later = qmul(qfrom_axis_angle(axes, rng.uniform(0, 1.5, 17)), seg0)
    got = qmul(qmul(later, mis), c)
    fingers = np.array([s[0] == 'F' for s in SEGMENTS])
    np.testing.assert_allclose(np.abs(np.sum(got[fingers] * later[fingers], -1)), 1.0,
                               atol=1e-12)
    # forearm and hand are not calibrated here (the WCS takes the forearm's, see Alignment)
    np.testing.assert_array_equal(c[~fingers], [[1.0, 0, 0, 0]] * int((~fingers).sum()))
    segs = np.ones(17, dtype=bool)
    segs[SEG_INDEX['F3m']] = False
    c2 = mounting_calibration(qmul(seg0, mis), expected, segs)
    np.testing.assert_array_equal(c2[SEG_INDEX['F3m']], [1.0, 0, 0, 0])
    np.testing.assert_allclose(c2[SEG_INDEX['F2m']], c[SEG_INDEX['F2m']], atol=1e-15)
    assert np.degrees(2 * np.arccos(min(1.0, abs(c[SEG_INDEX['F2m'], 0])))) > 4.9


def test_wrist_parent_frame_is_the_calibrated_hand_at_the_initial_pose():
    """The wrist's parent frame (forearm IMU ⊗ wcs) equals the calibrated hand frame at
    the initial pose, as the solver's alignment of the M3 orientations makes it, and not
    the hand IMU's own frame (its 5-10 deg misalignment would tilt the flexion axis)."""
    from handtrack_ros.core.model import subject_from_dict
    from handtrack_ros.core.pipeline import FusionStage, rotate_heading
    from handtrack_ros.sim.virtual_hand import simulate
    s = simulate('A-F2', seed=0)
    model = subject_from_dict(s.subject)
    fs = FusionStage(model, s.imu.rate, ipa_window=s.initial_pose)
    fb = fs.batch(s.imu)
    k = fb.events[0].index
    al = fs.alignment
    qa = rotate_heading(al.cos_col, al.sin_col, fb.out.quat6d[k])
    seg = qmul(qa, fs.m3.mount0)
    fa, hd = SEG_INDEX['forearm'], SEG_INDEX['hand']
    parent = qmul(seg[fa], fs.m3.wcs)
    assert np.degrees(qangle(qmul(qconj(parent), seg[hd])[None]))[0] < 1e-6
    # the hand IMU's own frame is what the alignment's WCS gives: degrees away here
    imu_frame = qmul(qa[fa], al.wcs)
    assert np.degrees(qangle(qmul(qconj(imu_frame), seg[hd])[None]))[0] > 2.0
