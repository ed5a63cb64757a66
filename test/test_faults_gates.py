"""Plausibility gates before fusion (issue 10, item 2): spikes, NaN runs and saturated runs
in a simulated session with truth, against the same session without the faults.

The session (lab fixture, 100 Hz): the initial pose for 4 s, 10 s of finger, wrist and
forearm motion, the initial pose again for 5 s (a second initial pose: it re-anchors a
segment re-initialised after a long fault), 5 s of motion.
"""
import numpy as np
import pytest

from handtrack_ros.core.gates import GATE_KEYS, GateDiagnostics, GateLimits
from handtrack_ros.core.model import DOF_NAMES, FINGERS, SEG_INDEX, SEGMENTS, subject_from_dict
from handtrack_ros.core.pipeline import FusionStage, HandTracker, run_batch, SolverStage
from handtrack_ros.core.session import ImuStreams
from handtrack_ros.sim import simulate
from handtrack_ros.sim import virtual_hand
from handtrack_ros.sim.motion import MotionBuilder
from handtrack_ros.sim.protocols import INITIAL_POSE, LAB_WCS

METHODS = ('B', 'M1', 'M2', 'M3')
RATE = 100.0
DEG = np.pi / 180.0
TOL = 0.02                      # m, a fingertip flagged valid stays this close to fault-free
KINDS = {'forearm': 'forearm', 'hand': 'hand', 'thumb': 'F1m', 'proximal': 'F3p',
         'middle': 'F4m', 'distal': 'F2d'}


def _two_pose_motion(protocol, hand, rng, setting, duration=None, trial=1):
    """Motion with the initial pose at the start and again after 10 s of motion (its
    span in ``extra['second_pose']``)."""
    wcs0 = np.array(LAB_WCS)
    b = MotionBuilder(hand, wcs0)
    b.hold(INITIAL_POSE)
    a0 = hand.initial_angles()

    def pose(**deg):
        a = a0.copy()
        for k, v in deg.items():
            a[DOF_NAMES.index(k)] = v * DEG
        return a
    flex = {f'f{i}_{j}_flexion': v for i in range(2, 6)
            for j, v in (('mcp', 40.0 + 5 * i), ('pip', 50.0), ('dip', 20.0))}
    moves = [
        lambda: b.fingers_to(pose(f1_cmc_abduction=30, f1_mcp_flexion=30, f1_ip_flexion=30,
                                  **flex), 1.2),
        lambda: b.wrist_to(0.5, 0.15, 1.2),
        lambda: b.wcs_to(wcs0 + np.array([0.05, -0.03, 0.04, 20 * DEG, 10 * DEG, 0.0]), 1.2),
        lambda: b.fingers_to(pose(f2_mcp_abduction=-10, f3_mcp_flexion=70, f5_mcp_flexion=60,
                                  f1_cmc_flexion=30), 1.2),
        lambda: b.wrist_to(-0.4, -0.1, 1.2),
        lambda: b.fingers_to(pose(**flex), 1.2),
        lambda: b.wcs_to(wcs0, 1.2),
        lambda: b.fingers_to(a0, 1.2),
        lambda: b.wrist_to(0.0, 0.0, 1.2),
    ]
    for mv in moves:            # one after the other: the hand moves all the time
        mv()
        b.sync()
    t0 = b.now
    b.hold(5.0)
    t1 = b.now
    for mv in (lambda: b.fingers_to(pose(**flex), 1.5), lambda: b.wrist_to(0.3, 0.0, 1.2),
               lambda: b.fingers_to(a0, 1.5)):
        mv()
        b.sync()
    b.hold(0.5)
    m = b.build('FAULTS', hand.model.side, (0.5, INITIAL_POSE - 0.1), 'two initial poses')
    m.extra = {'second_pose': (t0, t1)}
    return m


@pytest.fixture(scope='module')
def session():
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(virtual_hand, 'build_motion', _two_pose_motion)
        s = simulate('F-F2', 'lab', seed=1, rate=RATE, optical=False)
    assert s.meta['second_pose'][0] > 12.0
    return s


@pytest.fixture(scope='module')
def model(session):
    return subject_from_dict(session.subject)


@pytest.fixture(scope='module')
def clean(session, model):
    return run_batch(session.imu, model, METHODS, ipa_window=session.initial_pose)


def _copy(imu):
    return ImuStreams(imu.t.copy(), imu.gyr.copy(), imu.acc.copy(), imu.mag.copy(),
                      imu.present.copy())


def _run(session, model, imu, **kw):
    fs = FusionStage(model, imu.rate, imu.mag_rate, ipa_window=session.initial_pose, **kw)
    fb = fs.batch(imu)
    solver = SolverStage(model)
    return fs, fb, {m: solver.batch(fb, m) for m in METHODS}


def _fingers_of(seg):
    """Fingers (5,) whose fingertip depends on segment seg."""
    name = SEGMENTS[seg]
    if name in ('forearm', 'hand'):
        return np.ones(5, dtype=bool)
    return np.array([name.startswith(f) for f in FINGERS])


def _assert_close(res, ref, methods, rows=slice(None)):
    """Every fingertip flagged valid is within TOL of the fault-free run's; returns the
    largest such error (m) per method."""
    worst = {}
    for m in methods:
        v = res[m].valid[rows]
        assert not (v & ~ref[m].valid[rows]).any(), m       # no valid flag the clean lacks
        e = np.linalg.norm(res[m].fingertips[rows] - ref[m].fingertips[rows], axis=-1)[v]
        worst[m] = float(e.max()) if e.size else 0.0
        assert worst[m] < TOL, (m, worst[m])
    return worst


SPIKES = {'sat35': (35.0, 'gyr_saturated'), '1e6': (1e6, 'gyr_range'),
          '1e200': (1e200, 'gyr_range'), 'inf': (np.inf, 'gyr_nonfinite'),
          'nan': (np.nan, 'gyr_nonfinite'), '-1e6': (-1e6, 'gyr_range')}


def _spike_rows(imu):
    """One sample per segment kind, 0.7 s apart during the motion."""
    return {SEG_INDEX[seg]: int(round((6.0 + 0.7 * i) * RATE))
            for i, seg in enumerate(KINDS.values())}


@pytest.mark.parametrize('what', list(SPIKES))
def test_one_gyro_spike_per_segment_kind(session, model, clean, what):
    value, key = SPIKES[what]
    imu = _copy(session.imu)
    rows = _spike_rows(imu)
    for s, k in rows.items():
        imu.gyr[k, s, 1] = value
    fs, fb, res = _run(session, model, imu)
    counts = fs.gate_counts
    expected = np.zeros_like(counts)
    for s in rows:
        expected[s, GATE_KEYS.index(key)] = 1
    np.testing.assert_array_equal(counts, expected)
    assert not fs.resets.any() and fs.held.sum() == len(rows)
    # exactly the spike samples are invalid: of the segment, and of the fingertips on it
    seg_invalid = np.zeros_like(fb.out.valid)
    tip_invalid = np.zeros((len(imu), 5), dtype=bool)
    for s, k in rows.items():
        seg_invalid[k, s] = True
        seg_invalid[k, SEG_INDEX['hand']] |= s == SEG_INDEX['forearm']
        tip_invalid[k] = _fingers_of(s)
    np.testing.assert_array_equal(fb.out.valid, ~seg_invalid)
    for m in METHODS:
        np.testing.assert_array_equal(res[m].valid, clean[m].valid & ~tip_invalid, m)
    _assert_close(res, clean, METHODS)


@pytest.mark.parametrize('value,key', [(157.0, 'acc_saturated'), (-156.0, 'acc_saturated'),
                                       (400.0, 'acc_range'), (np.inf, 'acc_nonfinite')])
def test_one_acc_spike_per_segment_kind(session, model, clean, value, key):
    imu = _copy(session.imu)
    rows = _spike_rows(imu)
    for s, k in rows.items():
        imu.acc[k, s, 2] = value
    fs, fb, res = _run(session, model, imu)
    counts = fs.gate_counts
    assert counts.sum() == len(rows)
    assert all(counts[s, GATE_KEYS.index(key)] == 1 for s in rows)
    assert not fs.resets.any() and not fs.held.any()
    tip_invalid = np.zeros((len(imu), 5), dtype=bool)
    for s, k in rows.items():
        tip_invalid[k] = _fingers_of(s)
    for m in METHODS:
        np.testing.assert_array_equal(res[m].valid, clean[m].valid & ~tip_invalid, m)
    _assert_close(res, clean, METHODS)


def test_bad_magnetometer_sample_costs_only_the_9d_output(session, model, clean):
    imu = _copy(session.imu)
    mag_rows = np.flatnonzero(np.isfinite(imu.mag[:, 0, 0]))
    rows = {s: int(mag_rows[np.searchsorted(mag_rows, k)]) for s, k in _spike_rows(imu).items()}
    bad = {SEG_INDEX['forearm']: 1e-2, SEG_INDEX['hand']: np.inf, SEG_INDEX['F1m']: -1.3e-3}
    for s, k in rows.items():
        imu.mag[k, s, 0] = bad.get(s, 1.0)
    fs, fb, res = _run(session, model, imu)
    counts = fs.gate_counts
    assert counts[SEG_INDEX['hand'], GATE_KEYS.index('mag_nonfinite')] == 1
    assert counts[SEG_INDEX['F1m'], GATE_KEYS.index('mag_saturated')] == 1
    assert counts[:, GATE_KEYS.index('mag_range')].sum() == len(rows) - 2
    assert counts.sum() == len(rows)
    for m in ('M2', 'M3'):          # 6D methods: the same numbers as without the faults
        np.testing.assert_array_equal(res[m].fingertips, clean[m].fingertips, m)
        np.testing.assert_array_equal(res[m].valid, clean[m].valid, m)
    tip_invalid = np.zeros((len(imu), 5), dtype=bool)
    for s, k in rows.items():
        tip_invalid[k] = _fingers_of(s)
    for m in ('B', 'M1'):
        np.testing.assert_array_equal(res[m].valid, clean[m].valid & ~tip_invalid, m)
    _assert_close(res, clean, METHODS)


def _event_k2(fb, session):
    """The second initial pose: detected 3 s after the hand came to rest in it."""
    assert len(fb.events) == 2, [ev.index for ev in fb.events]
    k2 = fb.events[1].index
    t0, t1 = session.meta['second_pose']
    assert (t0 + 2.5) * RATE <= k2 <= t1 * RATE
    return k2


@pytest.mark.parametrize('seg', ['F3m', 'hand', 'F1p'])
def test_run_of_50_nan_samples_reinitialises_until_the_next_initial_pose(
        session, model, clean, seg):
    s = SEG_INDEX[seg]
    imu = _copy(session.imu)
    k0 = int(9.0 * RATE)
    imu.gyr[k0:k0 + 50, s] = np.nan
    imu.acc[k0:k0 + 50, s] = np.nan
    fs, fb, res = _run(session, model, imu)
    counts = fs.gate_counts
    assert counts[s, GATE_KEYS.index('gyr_nonfinite')] == 50
    assert counts[s, GATE_KEYS.index('acc_nonfinite')] == 50
    assert counts.sum() == 100
    hold = int(round(0.05 * RATE))
    assert fs.resets[s] == 1 and fs.resets.sum() == 1
    assert fs.held[s] == hold
    k2 = _event_k2(fb, session)
    assert not fs.pending.any() and fs.reanchored[s] == 1
    # the segment: invalid from the run's first sample to the second initial pose
    sv = fb.out.valid[:, s]
    assert sv[:k0].all() and not sv[k0:k2].any() and sv[k2:].all()
    others = np.ones(len(SEGMENTS), dtype=bool)
    others[s] = False
    assert fb.out.valid[:, others].all()
    fingers = _fingers_of(s)
    for m in METHODS:
        v = res[m].valid
        ref = clean[m].valid
        np.testing.assert_array_equal(v[:k0], ref[:k0], m)
        assert not v[k0:k2][:, fingers].any(), m
        np.testing.assert_array_equal(v[k0:k2][:, ~fingers], ref[k0:k2][:, ~fingers], m)
        np.testing.assert_array_equal(v[k2:], ref[k2:], m)       # valid again after it
    worst = _assert_close(res, clean, METHODS)
    print(f'{seg}: largest error of a valid fingertip vs fault-free (cm): '
          + ', '.join(f'{m} {100 * w:.2f}' for m, w in worst.items()))


def test_saturated_runs_short_bridged_long_reinitialised(session, model, clean):
    imu = _copy(session.imu)
    fa, hd = SEG_INDEX['forearm'], SEG_INDEX['F2p']
    k_short, k_long = int(7.0 * RATE), int(11.0 * RATE)
    imu.gyr[k_short:k_short + 4, fa, 0] = 34.9         # 4 samples at full scale: bridged
    imu.gyr[k_long:k_long + 30, hd, 2] = -34.9         # 30 samples: re-initialised
    fs, fb, res = _run(session, model, imu)
    counts = fs.gate_counts
    assert counts[fa, GATE_KEYS.index('gyr_saturated')] == 4
    assert counts[hd, GATE_KEYS.index('gyr_saturated')] == 30
    assert counts.sum() == 34
    assert fs.held[fa] == 4 and fs.resets[fa] == 0
    assert fs.resets[hd] == 1 and fs.resets.sum() == 1
    k2 = _event_k2(fb, session)
    tip_invalid = np.zeros((len(imu), 5), dtype=bool)
    tip_invalid[k_short:k_short + 4] = True
    tip_invalid[k_long:k2, 1] = True
    for m in METHODS:
        np.testing.assert_array_equal(res[m].valid, clean[m].valid & ~tip_invalid, m)
    _assert_close(res, clean, METHODS)


def _batch_equals_streaming(model, imu, methods, **kw):
    """Batch and per-sample streaming of ``methods`` on ``imu``: the same validity, the
    same NaN pattern and fingertips within 1e-9 m in every frame. Returns (the batch
    FusionStage, its output, the streaming FusionStage) for the counters."""
    fs = FusionStage(model, imu.rate, imu.mag_rate, **kw)
    fb = fs.batch(imu)
    solver = SolverStage(model)
    batch = {m: solver.batch(fb, m) for m in methods}
    tr = HandTracker(model, imu.rate, mag_rate=imu.mag_rate, **kw)
    worst = 0.0
    for k in range(len(imu)):
        r = tr.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k],
                      methods=methods)
        for m in methods:
            np.testing.assert_array_equal(r[m].valid, batch[m].valid[k], (m, k))
            a, c = r[m].fingertips, batch[m].fingertips[k]
            np.testing.assert_array_equal(np.isnan(a), np.isnan(c))
            if np.isfinite(a).any():
                worst = max(worst, float(np.nanmax(np.abs(a - c))))
    assert worst <= 1e-9, worst
    return fs, fb, tr.fusion


def test_batch_equals_streaming_with_faults(session, model):
    """Spikes, a bridged run, a long run re-anchored by the second initial pose, acc and
    mag faults: batch and streaming give the same numbers and counters."""
    imu = _copy(session.imu)
    imu.gyr[600, SEG_INDEX['F3d'], 0] = 1e6
    imu.gyr[650:653, SEG_INDEX['hand'], 1] = np.nan
    imu.gyr[900:960, SEG_INDEX['F4p']] = np.inf
    imu.acc[1000, SEG_INDEX['F1d'], 0] = 200.0
    imu.mag[1002, SEG_INDEX['F5m']] = 5e-3
    imu.present[1100:1130, SEG_INDEX['F2m']] = False
    imu.gyr[1115, SEG_INDEX['F2m']] = np.nan             # not present: not counted
    fs, fb, st = _batch_equals_streaming(model, imu, METHODS,
                                         ipa_window=session.initial_pose)
    np.testing.assert_array_equal(st.gate_counts, fs.gate_counts)
    np.testing.assert_array_equal(st.resets, fs.resets)
    np.testing.assert_array_equal(st.held, fs.held)
    np.testing.assert_array_equal(st.reanchored, fs.reanchored)
    assert fs.resets[SEG_INDEX['F4p']] == 1 and fs.reanchored[SEG_INDEX['F4p']] == 1
    assert len(fb.events) == 2
    assert fs.gate_counts.sum() == 1 + 3 + 60 + 1 + 1


def test_gate_limits_and_diagnostics():
    lim = GateLimits.from_full_scale(acc_g=8.0, gyr_dps=1000.0, mag_ut=1300.0)
    seg = np.zeros(6, dtype=int)
    v = np.array([[1.0, 0, 0], [17.3, 0, 0], [30.0, 0, 0], [np.nan, 0, 0], [-np.inf, 0, 0],
                  [1e300, 1e300, 0]])
    np.testing.assert_array_equal(lim.classify(0, v, seg), [0, 3, 2, 1, 1, 2])
    # physical limit: 3000 deg/s in norm, with a 4000 deg/s gyroscope
    lim4 = GateLimits.from_full_scale(gyr_dps=4000.0)
    np.testing.assert_array_equal(lim4.classify(0, np.array([[40.0, 0, 0], [40.0, 40, 0]]),
                                                seg[:2]), [0, 2])
    # magnetometer: NaN rows are no sample
    np.testing.assert_array_equal(lim.classify(2, np.array([[np.nan] * 3, [np.inf, 0, 0]]),
                                               seg[:2]), [0, 1])
    # a calibration gain: the sensor clips on its uncalibrated value
    m = np.tile(np.diag([1.1, 1.0, 1.0]), (17, 1, 1))
    limc = GateLimits(raw={'gyr': (np.linalg.inv(m), np.zeros((17, 3)))})
    fs_ = 2000.0 * DEG
    np.testing.assert_array_equal(limc.classify(0, np.array([[1.09 * fs_, 0, 0],
                                                             [0, 1.0 * fs_, 0]]), seg[:2]),
                                  [3, 3])
    assert limc.fast[0, 0, 0] < lim.fast[0, 0, 0] * 2
    with pytest.raises(ValueError):
        GateLimits(gyr_full_scale=-1.0)
    d = GateDiagnostics()
    counts = np.zeros((17, 9), dtype=int)
    values, msg = d(counts, np.zeros(17), np.zeros(17, dtype=bool))
    assert msg is None and values['rejected_samples_total'] == 0
    counts[SEG_INDEX['F2d'], GATE_KEYS.index('gyr_range')] = 2
    pend = np.zeros(17, dtype=bool)
    pend[SEG_INDEX['F2d']] = True
    values, msg = d(counts, np.eye(17, dtype=int)[SEG_INDEX['F2d']], pend)
    assert 'F2d' in msg and 'gyr_range 2' in msg and 'initial pose' in msg
    assert values['rejected_total.gyr_range'] == 2 and values['filter_resets_total'] == 1
    values, msg = d(counts, np.eye(17, dtype=int)[SEG_INDEX['F2d']], ~pend & pend)
    assert msg is None and values['rejected_samples_window'] == 0


def test_magnetometer_row_with_a_nan_is_no_sample_in_both_paths():
    """A row with one NaN axis is "no sample" (not a fault) in batch and streaming alike."""
    from handtrack_ros.core.fusion import SegmentFusion
    rng = np.random.default_rng(2)
    n = 200
    gyr = rng.normal(0, 0.3, (n, 17, 3))
    acc = np.array([0, 0, 9.81]) + rng.normal(0, 0.2, (n, 17, 3))
    mag = np.tile([0, 20e-6, -44e-6], (n, 17, 1)) + rng.normal(0, 1e-7, (n, 17, 3))
    mag[50:60, 4, 1] = np.nan
    present = np.ones((n, 17), dtype=bool)
    fb = SegmentFusion(RATE).batch(gyr, acc, mag, present)
    fs = SegmentFusion(RATE)
    for k in range(n):
        q6, q9, v = fs.update(gyr[k], acc[k], mag[k], present[k])
        np.testing.assert_array_equal(q9, fb.quat9d[k])
        np.testing.assert_array_equal(q6, fb.quat6d[k])
    assert not fs.counts.any() and fb.valid.all()


def test_batch_equals_streaming_with_a_finite_mag_physical(session, model):
    """With ``mag_physical`` inside the data's range, magnetometer rows above it are
    rejected (range) and rows between the fast threshold (mag_physical / sqrt 3 per axis)
    and the limit pass: both paths use those rows, so B and M1 (the methods with the
    magnetometer) give the same numbers in batch and streaming, with the same counters."""
    imu = _copy(session.imu)
    norm = np.linalg.norm(imu.mag, axis=-1)
    lim = GateLimits(mag_physical=float(np.nanpercentile(norm, 99)))
    axis = np.nanmax(np.abs(imu.mag), axis=-1)
    passing = (axis >= lim.fast[2, 0, 0]) & (norm < lim.phys[2, 0])
    assert passing.sum() > 100                # rows the streaming fast path does not take
    fs, _, st = _batch_equals_streaming(model, imu, ('B', 'M1'),
                                        ipa_window=session.initial_pose, gate_limits=lim)
    np.testing.assert_array_equal(st.gate_counts, fs.gate_counts)
    assert fs.gate_counts[:, GATE_KEYS.index('mag_range')].sum() > 0
