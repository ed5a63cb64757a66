"""SegmentFusion.batch block by block (segment-major copies of each block's inputs): the
same bits as streaming whatever the block size and where the pieces start and stop (a
block of one sample included), with faults, bad magnetometer rows, absent and bridged
samples and float32 inputs; the caller's arrays are left as they were."""
from __future__ import annotations

import numpy as np
import pytest

from handtrack_ros.core import fusion as F
from handtrack_ros.core.fusion import SegmentFusion
from test_batch_stream import synthetic_imu


def _faulty_imu(n=400):
    imu = synthetic_imu(n=n, gaps=False)
    imu.present[150:153, 5:8] = False       # bridged (within the hold time)
    imu.present[250:, 5:8] = False          # and unplugged for good
    imu.gyr[120, 4, 0] = 1e6                # rejected gyroscope sample (held rate)
    imu.acc[130:133, 2] = np.nan            # rejected specific force
    imu.mag[140, 9, 1] = 1.0                # a magnetometer row the gates reject
    imu.mag[141, 9, 2] = np.inf             # and one with a non-finite axis
    return imu


def _streaming(imu):
    fs = SegmentFusion(imu.rate, imu.mag_rate)
    out = [fs.update(imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k])
           for k in range(len(imu))]
    return [np.array([o[i] for o in out]) for i in range(3)]


@pytest.mark.parametrize('block,cuts', [(7, (0, 1, 2, 9, 15, 200, 400)), (64, (0, 65, 400)),
                                        (1024, (0, 399, 400))])
def test_blocks_equal_streaming(monkeypatch, block, cuts):
    imu = _faulty_imu()
    q6, q9, valid = _streaming(imu)
    monkeypatch.setattr(SegmentFusion, 'BLOCK', block)
    fb = SegmentFusion(imu.rate, imu.mag_rate)
    before = [v.copy() for v in (imu.gyr, imu.acc, imu.mag, imu.present)]
    plan = fb.plan(imu.gyr, imu.acc, imu.mag, imu.present)
    out = None
    for a, b in zip(cuts[:-1], cuts[1:]):      # consecutive pieces, as FusionStage does
        out = fb.batch(imu.gyr, imu.acc, imu.mag, imu.present, start=a, stop=b, out=out,
                       plan=plan)
    for v, w in zip((imu.gyr, imu.acc, imu.mag, imu.present), before):
        np.testing.assert_array_equal(v, w)     # inputs untouched
    np.testing.assert_array_equal(out.valid, valid)
    np.testing.assert_array_equal(out.quat6d, q6)
    np.testing.assert_array_equal(out.quat9d, q9)
    assert np.isnan(out.quat9d[140, 9]).all() and np.isfinite(out.quat6d[140, 9]).all()
    assert not out.valid[131, 2] and not out.valid[151, 6] and np.isnan(out.quat6d[151, 6]).all()
    assert np.isfinite(out.quat6d[153:250, 5:8]).all()
    assert np.isnan(out.quat6d[300:, 5:8]).all()


def test_float32_inputs_equal_float64():
    imu = _faulty_imu(200)
    g, a, m = (v.astype(np.float32) for v in (imu.gyr, imu.acc, imu.mag))
    f32 = SegmentFusion(imu.rate, imu.mag_rate).batch(g, a, m, imu.present)
    f64 = SegmentFusion(imu.rate, imu.mag_rate).batch(
        g.astype(float), a.astype(float), m.astype(float), imu.present)
    np.testing.assert_array_equal(f32.quat6d, f64.quat6d)
    np.testing.assert_array_equal(f32.quat9d, f64.quat9d)
    assert np.isfinite(f32.quat6d[100]).all()


def test_gate_fast_check_equals_its_definition(monkeypatch):
    """The gates' fast check (all three |v| < fast, NaN fails) from the extremes and in
    blocks equals the elementwise definition, at the threshold itself too."""
    monkeypatch.setattr(F, '_GATE_BLOCK', 7)
    rng = np.random.default_rng(2)
    fast = rng.uniform(1.0, 2.0, (17, 1))
    v = rng.uniform(-1.0, 1.0, (50, 17, 3))
    assert F._all_below(v, fast) and F._below(v, fast).all()
    for i, x in enumerate((np.nan, np.inf, -np.inf, 5.0, -5.0)):
        v[3 + 9 * i, 2 + i, i % 3] = x
    v[40, 9, 1] = fast[9, 0]                # at the threshold: not below
    v[41, 10, 2] = -fast[10, 0]
    v[42, 11, 0] = np.nextafter(fast[11, 0], 0.0)   # just below: passes
    with np.errstate(invalid='ignore'):
        ref = (np.abs(v) < fast).all(-1)
    np.testing.assert_array_equal(F._below(v, fast), ref)
    assert ref.sum() == 50 * 17 - 7 and not F._all_below(v, fast)
    assert F._all_below(v[:0], fast) and F._below(v[:0], fast).shape == (0, 17)
