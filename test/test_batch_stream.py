"""Batch and streaming give the same numbers (fusion, alignment, all methods)."""
import numpy as np
import pytest

from handtrack_ros.core.alignment import detect_batch, InitialPoseDetector
from handtrack_ros.core.fusion import SegmentFusion
from handtrack_ros.core.model import load_subject
from handtrack_ros.core.pipeline import HandTracker, run_batch
from handtrack_ros.core.session import ImuStreams


def synthetic_imu(n=1500, rate=100.0, seed=0, still=4.0, gaps=True):
    """Consistent-looking raw data: still for ``still`` s (neutral pose, hand flat), then
    smooth random rotation rates; magnetometer at half rate; a strip unplugged for a while,
    and one NaN sample."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    gyr = rng.normal(0, 0.005, (n, 17, 3)) + rng.normal(0, 0.01, (1, 17, 3))
    move = t >= still
    freqs = rng.uniform(0.2, 1.0, (17, 3))
    phase = rng.uniform(0, 6, (17, 3))
    gyr[move] += 0.8 * np.sin(2 * np.pi * freqs * t[move, None, None] + phase)
    acc = np.array([0, 0, 9.81]) + rng.normal(0, 0.05, (n, 17, 3))
    acc[move] += rng.normal(0, 1.0, (int(move.sum()), 17, 3))
    mag = np.full((n, 17, 3), np.nan)
    mag[::2] = np.array([0, 20e-6, -44e-6]) + rng.normal(0, 1e-7, (len(mag[::2]), 17, 3))
    present = np.ones((n, 17), dtype=bool)
    if gaps:
        present[900:1000, 5:8] = False
        gyr[1200, 3] = np.nan
    return ImuStreams(t, gyr, acc, mag, present)


def test_fusion_batch_equals_streaming():
    imu = synthetic_imu()
    fb = SegmentFusion(imu.rate, imu.mag_rate).batch(imu.gyr, imu.acc, imu.mag, imu.present)
    fs = SegmentFusion(imu.rate, imu.mag_rate)
    for k in range(len(imu)):
        q6, q9, valid = fs.update(imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k])
        np.testing.assert_array_equal(valid, fb.valid[k])
        np.testing.assert_array_equal(q6, fb.quat6d[k])
        np.testing.assert_array_equal(q9, fb.quat9d[k])
    assert not fb.valid[950, 6] and not fb.valid[1200, 3]
    assert np.isnan(fb.quat6d[950, 6]).all() and np.isfinite(fb.quat6d[950, 4]).all()


def test_detector_batch_equals_streaming():
    imu = synthetic_imu()
    model = load_subject()
    expected = model.initial_pose_relative()
    ev_b = detect_batch(imu.gyr, imu.acc, imu.present, imu.rate, expected=expected)
    det = InitialPoseDetector(imu.rate, expected=expected)
    ev_s = None
    for k in range(len(imu)):
        ev_s = det.update(k, imu.gyr[k], imu.acc[k], imu.present[k]) or ev_s
        if ev_s is not None:
            break
    assert ev_b is not None and ev_s is not None
    assert ev_b.index == ev_s.index == 299          # 3 s at 100 Hz, from the first sample
    np.testing.assert_array_equal(ev_b.bias, ev_s.bias)
    np.testing.assert_allclose(ev_b.bias, imu.gyr[:300].mean(0), atol=1e-15)


def test_motion_prevents_initial_pose():
    imu = synthetic_imu(still=1.0)
    ev = detect_batch(imu.gyr, imu.acc, imu.present, imu.rate)
    assert ev is None


def test_bent_finger_is_not_a_neutral_pose():
    imu = synthetic_imu()
    model = load_subject()
    # F2 distal phalanx bent by 90 deg: its gravity direction differs from the hand's
    imu.acc[:, 7] = np.array([9.81, 0, 0])
    ev = detect_batch(imu.gyr, imu.acc, imu.present, imu.rate,
                      expected=model.initial_pose_relative())
    assert ev is None
    ev = detect_batch(imu.gyr, imu.acc, imu.present, imu.rate, expected=None)
    assert ev is not None


@pytest.mark.parametrize('ipa_window', [None, (0.5, 3.5)])
def test_pipeline_batch_equals_streaming(ipa_window):
    imu = synthetic_imu()
    model = load_subject()
    methods = ('B', 'M1', 'M2', 'M3')
    batch = run_batch(imu, model, methods, ipa_window=ipa_window)
    tr = HandTracker(model, imu.rate, mag_rate=imu.mag_rate, ipa_window=ipa_window)
    worst = 0.0
    for k in range(len(imu)):
        res = tr.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k],
                        methods=methods)
        for m in methods:
            b = batch[m]
            np.testing.assert_array_equal(res[m].valid, b.valid[k])
            a, c = res[m].fingertips, b.fingertips[k]
            np.testing.assert_array_equal(np.isnan(a), np.isnan(c))
            if np.isfinite(a).any():
                worst = max(worst, np.nanmax(np.abs(a - c)))
            np.testing.assert_array_equal(np.isnan(res[m].joint_angles),
                                          np.isnan(b.joint_angles[k]))
    assert worst <= 1e-9, worst
    # M3's correction was active (else its equality would be M2's), and its segment
    # mounting was renewed while running (the heading part of the misalignment, b)
    assert np.nanmax(np.abs(batch['M3'].fingertips - batch['M2'].fingertips)) > 1e-6
    hc = tr.fusion.m3
    assert np.abs(hc.mount - hc.mount0).max() > 1e-6
    # M1/M2 only after the initial pose; B from the start; the unplugged strip is flagged
    k_ipa = 299 if ipa_window is None else 350
    assert not batch['M2'].valid[k_ipa - 1].any() and batch['M2'].valid[k_ipa].all()
    assert batch['B'].valid[0].all()
    assert not batch['M2'].valid[950, 1] and batch['M2'].valid[950, [0, 2, 3, 4]].all()


def test_pipeline_batch_equals_streaming_with_faults():
    """The gates in both paths: spikes, a bridged run, a long run (the segment then waits
    for an initial pose that never comes), acc and magnetometer faults, a rejected forearm."""
    imu = synthetic_imu()
    imu.gyr[500, 4, 0] = 1e6
    imu.gyr[520:523, 0, 1] = np.inf                  # forearm: bridged, hand invalid too
    imu.gyr[600:700, 9] = np.nan                     # F3m: re-initialised
    imu.acc[700, 2, 1] = 1e3
    imu.mag[800, 12] = np.inf
    model = load_subject()
    methods = ('B', 'M1', 'M2', 'M3')
    batch = run_batch(imu, model, methods)
    tr = HandTracker(model, imu.rate, mag_rate=imu.mag_rate)
    for k in range(len(imu)):
        res = tr.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k],
                        methods=methods)
        for m in methods:
            np.testing.assert_array_equal(res[m].valid, batch[m].valid[k])
            a, c = res[m].fingertips, batch[m].fingertips[k]
            np.testing.assert_array_equal(np.isnan(a), np.isnan(c))
            np.testing.assert_allclose(a, c, rtol=0, atol=1e-9)
    assert tr.fusion.resets[9] == 1 and tr.fusion.pending[9]
    assert tr.fusion.gate_counts.sum() == 1 + 3 + 100 + 1 + 1 + 1   # + the NaN sample at 1200
    m2 = batch['M2'].valid
    assert not m2[600:, 2].any() and m2[599, 2] and m2[700:, [1, 3, 4]].any()
    assert not m2[520:523].any() and m2[519].all() and m2[523].all()
