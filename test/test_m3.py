"""M3 heading correction: each constraint on synthetic pairs with a known heading offset."""
import numpy as np
import pytest

from test_forward_model import independent_forward, joint_trajectories, rx, ry, rz

from handtrack_ros.core.m3 import HeadingCorrector
from handtrack_ros.core.model import JOINTS, SEG_INDEX, load_subject
from handtrack_ros.core.quaternion import qfrom_matrix, qmul, qz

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


def corrupt(q, offsets_deg, start=100):
    off = np.zeros(17)
    for seg, deg in offsets_deg.items():
        off[SEG_INDEX[seg]] = np.radians(deg)
    q = q.copy()
    q[start:] = qmul(qz(off), q[start:])
    return q


def run(model, q, moving=True):
    n = len(q)
    gyr = np.full((n, 17, 3), 0.5 if moving else 0.0)
    acc = np.zeros((n, 17, 3))
    hc = HeadingCorrector(model, RATE)
    hc.on_initial_pose(q[40], np.array([1.0, 0, 0, 0]))
    return np.degrees(hc.batch(q, gyr, acc, np.ones((n, 17), dtype=bool), start=40))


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
    model, q = scene(n=12000)
    d = run(model, corrupt(q, {'F3p': -8.0}))
    # F3p turned by -8 deg about the vertical: the MCP needs +8, the PIP -8
    assert d[-1, NAMES.index("F3_mcp")] == pytest.approx(8.0, abs=1.5)
    assert d[-1, NAMES.index("F3_pip")] == pytest.approx(-8.0, abs=1.0)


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
    for rate, n in ((100.0, 6000), (1000.0, 60000)):
        model, q = scene(n=n)
        q = corrupt(q, {'F2m': 10.0}, start=int(0.4 * rate) + 1)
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
