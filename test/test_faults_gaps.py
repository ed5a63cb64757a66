"""Missing data before fusion (issue 10): a strip or the forearm absent for 1 s, whole-frame
gaps of the time stamps (1, 3, 5, 30 frames, 1 s), in a simulated session with truth and a
second initial pose, against the same session without the faults.

A missing sample of a tracked segment counts in the same run as a rejected gyroscope
sample: up to ``hold`` (50 ms) of them are bridged with the held rate, the next one
re-initialises the segment, which then stays invalid until the second initial pose
re-anchors it. Batch and streaming give the same numbers.
"""
import numpy as np
import pytest

from handtrack_ros.core.model import SEG_INDEX, SEGMENTS
from handtrack_ros.core.pipeline import FusionStage, HandTracker, SolverStage
from handtrack_ros.core.session import ImuStreams

# the two-pose session and its fault-free run are the gates tests' (module-scoped fixtures)
from test_faults_gates import (_copy, _fingers_of, clean, METHODS, model, RATE,  # noqa: F401
                               session, TOL)

HOLD = int(round(0.05 * RATE))
K0 = 900                        # first missing sample (9 s, the hand moving)
STRIP = ['F3p', 'F3m', 'F3d']


def _absent(session, segs, n=100):
    imu = _copy(session.imu)
    for g in segs:
        imu.present[K0:K0 + n, SEG_INDEX[g]] = False
        imu.gyr[K0:K0 + n, SEG_INDEX[g]] = np.nan       # whatever an absent row holds
    return imu, np.arange(len(imu))


def _gap(session, n):
    """Frames K0 .. K0 + n - 1 never came: the time stamps jump."""
    imu = session.imu
    keep = np.r_[0:K0, K0 + n:len(imu)]
    return ImuStreams(imu.t[keep], imu.gyr[keep], imu.acc[keep], imu.mag[keep],
                      imu.present[keep]), keep


def _run(session, model, imu):
    fs = FusionStage(model, imu.rate, imu.mag_rate, ipa_window=session.initial_pose)
    fb = fs.batch(imu)
    solver = SolverStage(model)
    return fs, fb, {m: solver.batch(fb, m) for m in METHODS}


def _assert_close(res, ref, keep, methods=METHODS):
    """Every fingertip flagged valid is within TOL of the fault-free run's (rows keep of
    it); returns the largest such error (m) per method."""
    worst = {}
    for m in methods:
        v = res[m].valid
        assert not (v & ~ref[m].valid[keep]).any(), m
        e = np.linalg.norm(res[m].fingertips - ref[m].fingertips[keep], axis=-1)[v]
        worst[m] = float(e.max()) if e.size else 0.0
        assert worst[m] < TOL, (m, worst[m])
    return worst


def _second_pose(fb, session, imu):
    """Row of the second initial pose (detected 2.5 s or more into the rest)."""
    assert len(fb.events) == 2, [ev.index for ev in fb.events]
    k2 = fb.events[1].index
    t0, t1 = session.meta['second_pose']
    assert t0 + 2.5 <= imu.t[k2] <= t1 + 1e-9
    return k2


def _streaming(session, model, imu):
    tr = HandTracker(model, imu.rate, mag_rate=imu.mag_rate, ipa_window=session.initial_pose)
    tips = {m: np.full((len(imu), 5, 3), np.nan) for m in METHODS}
    valid = {m: np.zeros((len(imu), 5), dtype=bool) for m in METHODS}
    for k in range(len(imu)):
        r = tr.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k],
                      methods=METHODS)
        for m in METHODS:
            tips[m][k] = r[m].fingertips
            valid[m][k] = r[m].valid
    return tr.fusion, tips, valid


def _report(name, worst):
    print(f'{name}: largest error of a valid fingertip vs fault-free (cm): '
          + ', '.join(f'{m} {100 * w:.2f}' for m, w in worst.items()))


@pytest.mark.parametrize('what', ['strip', 'forearm'])
def test_segments_absent_for_1s_reinitialise_until_the_next_initial_pose(
        session, model, clean, what):
    segs = STRIP if what == 'strip' else ['forearm']
    idx = [SEG_INDEX[g] for g in segs]
    imu, keep = _absent(session, segs)
    fs, fb, res = _run(session, model, imu)
    expect = np.zeros(len(SEGMENTS), dtype=np.int64)
    expect[idx] = 1
    np.testing.assert_array_equal(fs.resets, expect)
    np.testing.assert_array_equal(fs.missed, expect * (HOLD + 1))
    np.testing.assert_array_equal(fs.held, expect * HOLD)
    assert not fs.gate_counts.any()
    k2 = _second_pose(fb, session, imu)
    assert not fs.pending.any()
    np.testing.assert_array_equal(fs.reanchored, expect)
    sv = fb.out.valid
    for s in idx:
        assert sv[:K0, s].all() and not sv[K0:k2, s].any() and sv[k2:, s].all()
    fingers = _fingers_of(idx[0])
    for m in METHODS:
        v, ref = res[m].valid, clean[m].valid
        np.testing.assert_array_equal(v[:K0], ref[:K0], m)
        assert not v[K0:k2][:, fingers].any(), m       # from the return to the 2nd pose
        np.testing.assert_array_equal(v[K0:k2][:, ~fingers], ref[K0:k2][:, ~fingers], m)
        np.testing.assert_array_equal(v[k2:], ref[k2:], m)        # valid again after it
    _report(what, _assert_close(res, clean, keep))


@pytest.mark.parametrize('n', [1, 3, 5, 30, 100])
def test_whole_frame_gaps(session, model, clean, n):
    imu, keep = _gap(session, n)
    fs, fb, res = _run(session, model, imu)
    assert not fs.gate_counts.any()
    if n <= HOLD:               # bridged: valid at once when the data returns
        assert len(fb.events) == 1
        np.testing.assert_array_equal(fs.missed, np.full(len(SEGMENTS), n))
        np.testing.assert_array_equal(fs.held, np.full(len(SEGMENTS), n))
        assert not fs.resets.any() and not fs.reanchored.any()
        assert fb.out.valid.all()
        for m in METHODS:
            np.testing.assert_array_equal(res[m].valid, clean[m].valid[keep], m)
            assert res[m].valid[K0].all() and res[m].valid[K0 + 1].all(), m
    else:                       # every segment re-initialised: invalid until the 2nd pose
        k2 = _second_pose(fb, session, imu)
        np.testing.assert_array_equal(fs.missed, np.full(len(SEGMENTS), HOLD + 1))
        np.testing.assert_array_equal(fs.held, np.full(len(SEGMENTS), HOLD))
        np.testing.assert_array_equal(fs.resets, np.ones(len(SEGMENTS)))
        np.testing.assert_array_equal(fs.reanchored, np.ones(len(SEGMENTS)))
        assert not fs.pending.any()
        assert fb.out.valid[:K0].all() and not fb.out.valid[K0:k2].any()
        assert fb.out.valid[k2:].all()
        for m in METHODS:
            v, ref = res[m].valid, clean[m].valid[keep]
            np.testing.assert_array_equal(v[:K0], ref[:K0], m)
            assert not v[K0:k2].any(), m
            np.testing.assert_array_equal(v[k2:], ref[k2:], m)
    _report(f'gap of {n} frames', _assert_close(res, clean, keep))


def test_forearm_absent_from_the_start_is_not_reset(session, model, clean):
    """No forearm IMU: the hand is tracked as before (no reset, nothing pending), and a
    long gap re-initialises the 16 others but never counts the forearm."""
    fa = SEG_INDEX['forearm']
    imu = _copy(session.imu)
    imu.present[:, fa] = False
    fs, fb, res = _run(session, model, imu)
    assert not fs.missed.any() and not fs.resets.any() and not fs.pending.any()
    assert len(fb.events) == 1
    others = np.arange(len(SEGMENTS)) != fa
    assert fb.out.valid[:, others].all() and not fb.out.valid[:, fa].any()
    for m in METHODS:
        np.testing.assert_array_equal(res[m].valid, clean[m].valid, m)
    keep = np.r_[0:K0, K0 + 30:len(imu)]
    gap = ImuStreams(imu.t[keep], imu.gyr[keep], imu.acc[keep], imu.mag[keep],
                     imu.present[keep])
    fs, fb, res = _run(session, model, gap)
    assert fs.missed[fa] == 0 and fs.resets[fa] == 0
    np.testing.assert_array_equal(fs.resets[others], 1)
    np.testing.assert_array_equal(fs.missed[others], HOLD + 1)
    assert not fs.pending.any()
    k2 = _second_pose(fb, session, gap)
    for m in METHODS:
        assert not res[m].valid[K0:k2].any() and res[m].valid[k2:].all(), m


CASES = {'strip': lambda s: _absent(s, STRIP), 'forearm': lambda s: _absent(s, ['forearm']),
         'strip 3': lambda s: _absent(s, STRIP, 3),
         **{f'gap {n}': (lambda s, n=n: _gap(s, n)) for n in (1, 3, 5, 30, 100)},
         'mixed': None}


def _mixed(session):
    """A strip out for 3 samples, then a 2-frame gap while it is out (one run of 5, still
    bridged; later a 4-frame gap, bridged), the forearm absent from the start, a rejected
    run of 2 continued by the 4-frame gap (one run of 6: re-initialised)."""
    imu = _copy(session.imu)
    imu.present[:, SEG_INDEX['forearm']] = False
    for g in STRIP:
        imu.present[K0 - 3:K0 + 2, SEG_INDEX[g]] = False
    imu.gyr[1198:1200, SEG_INDEX['F1m']] = np.nan
    keep = np.r_[0:K0, K0 + 2:1200, 1204:len(imu)]
    return ImuStreams(imu.t[keep], imu.gyr[keep], imu.acc[keep], imu.mag[keep],
                      imu.present[keep]), keep


@pytest.mark.parametrize('case', list(CASES))
def test_batch_equals_streaming_with_missing_data(session, model, case):
    imu, _ = _mixed(session) if case == 'mixed' else CASES[case](session)
    fs, fb, res = _run(session, model, imu)
    st, tips, valid = _streaming(session, model, imu)
    worst = 0.0
    for m in METHODS:
        np.testing.assert_array_equal(valid[m], res[m].valid, m)
        a, c = tips[m], res[m].fingertips
        np.testing.assert_array_equal(np.isnan(a), np.isnan(c))
        if np.isfinite(a).any():
            worst = max(worst, float(np.nanmax(np.abs(a - c))))
    assert worst <= 1e-9, worst
    for name in ('gate_counts', 'resets', 'held', 'missed', 'reanchored', 'pending'):
        np.testing.assert_array_equal(getattr(st, name), getattr(fs, name), name)
    if case == 'mixed':         # the strip's run of 3 + 2 = 5 is bridged, F1m's 2 + 4 not
        strip = [SEG_INDEX[g] for g in STRIP]
        np.testing.assert_array_equal(fs.missed[strip], 3 + 2 + 4)
        assert not fs.resets[strip].any()
        assert fs.resets[SEG_INDEX['F1m']] == 1 and fs.resets.sum() == 1
        assert fs.missed[SEG_INDEX['forearm']] == 0
