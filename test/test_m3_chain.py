"""M3 on the generic chain corrector: the hand as one chain (core/chain.py) through
ChainCorrector, with its mounting-heading states, drift-rate state, rest flags and gates."""
import dataclasses

import numpy as np
import pytest

from test_m3 import corrupt, scene

from handtrack_ros.core.m3 import HeadingCorrector, M3Params
from handtrack_ros.core.model import JOINTS, SEG_INDEX, subject_from_dict
from handtrack_ros.core.pipeline import FusionStage
from handtrack_ros.core.quaternion import qfrom_axis_angle, qmul
from handtrack_ros.sim.virtual_hand import simulate

NAMES = [j.name for j in JOINTS]
RATE = 100.0
DEG = np.pi / 180.0


@pytest.fixture(scope='module')
def session():
    return simulate('A-F2', seed=0)


def _fusion(session, params=None):
    model = subject_from_dict(session.subject)
    return FusionStage(model, session.imu.rate, ipa_window=session.initial_pose,
                       m3_params=params)


def test_hand_batch_equals_streaming_through_the_chain_corrector(session):
    """FusionStage with M3 on the chain corrector: the corrector's state
    after batch and after streaming is the same bits (headings, rates, mounting headings,
    online MCP flexion offsets, covariance, trust) and so are its counters, the M3
    orientations agree; VQF's rest flags reached it (the still segments rest), and it
    corrected something."""
    imu = session.imu
    fb = _fusion(session)
    out = fb.batch(imu)
    fs = _fusion(session)
    q3 = np.array([fs.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k],
                             imu.present[k])[2] for k in range(len(imu))])
    a, b = fb.m3.chain, fs.m3.chain
    assert a is not None and b is not None
    k = out.events[0].index
    # (the pipeline rotates a streaming frame by one bilinear form: within rounding)
    np.testing.assert_allclose(q3[k:], out.quat_m3[k:], rtol=0, atol=1e-12)
    assert np.isfinite(q3[k:]).all()
    for name in ('x', 'P', 'beta', 'trusted', 'eps'):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.summary() == b.summary()
    # the online MCP flexion offsets (F2-F5) and the common tilt are states too, and
    # F2's offset moved
    assert a.off_j.size == 4 and a.n_tilt == 2
    assert all(np.array_equal(a.counts['off'][c], b.counts['off'][c]) for c in a.counts['off'])
    assert abs(a.offsets[NAMES.index('F2_mcp')]) > 1e-4
    assert a.windows_done == b.windows_done > 30
    # the still fingers rest most of the time (VQF), the moving F2 does not
    rest = out.out.rest
    assert rest[k:, SEG_INDEX['F4m']].mean() > 0.8 > 0.2 > rest[k:, SEG_INDEX['F2m']].mean()
    # it corrected: mounting headings found and the F2 hinges used
    assert np.abs(a.beta).max() > 0.01
    s = a.summary()
    assert s['F2_pip']['hinge']['used'] > 10 and s['F2_dip']['hinge']['used'] > 10


def _ramp_scene(n_move=6000, n_rest=3000):
    """The synthetic hand moving (test_m3's scene), F3m's heading drifting at 0.3 deg/s
    all along, then held still (the last orientation, no rates) for ``n_rest`` samples."""
    model, q = scene(n=n_move)
    q = np.concatenate([q, np.repeat(q[-1:], n_rest, 0)])
    n = len(q)
    t = np.arange(n) / RATE
    drift = np.zeros((n, 17))
    drift[:, SEG_INDEX['F3m']] = 0.3 * DEG * np.maximum(t - 0.4, 0.0)
    q = qmul(np.stack([np.cos(drift / 2), 0 * drift, 0 * drift, np.sin(drift / 2)], -1), q)
    gyr = np.full((n, 17, 3), 0.5)
    gyr[n_move:] = 0.0
    rest = np.zeros((n, 17), dtype=bool)
    rest[n_move:] = True
    return model, q, gyr, rest


def test_hand_corrections_batch_equal_streaming_bit_for_bit():
    """HeadingCorrector on the chain corrector, with rest flags, a dropout and an
    invalid orientation: the joint corrections and the segment mountings handed out per
    sample are the same bits in batch as sample by sample."""
    model, q, gyr, rest = _ramp_scene(3000, 600)
    n = len(q)
    q = q.copy()
    valid = np.ones((n, 17), dtype=bool)
    valid[1500:1530, SEG_INDEX['F2m']] = False
    q[2000:2010, SEG_INDEX['F4p']] = np.nan
    acc = np.random.default_rng(1).normal(size=(n, 17, 3))
    rest[1000:1100, :] = True
    start = 40
    hb = HeadingCorrector(model, RATE)
    hb.on_initial_pose(q[start], np.array([1.0, 0, 0, 0]))
    mounts = []
    d_batch = hb.batch(q, gyr, acc, valid, start=start, mounts=mounts, rest=rest)
    hs = HeadingCorrector(model, RATE)
    for k in range(start):
        hs.track(gyr[k], valid[k])
    hs.on_initial_pose(q[start], np.array([1.0, 0, 0, 0]))
    d_stream = np.empty_like(d_batch)
    m_stream = []
    for k in range(start, n):
        d_stream[k - start] = hs.update(q[k], gyr[k], acc[k], valid[k], rest[k])
        m_stream.append(hs.sample_mount)
    assert np.array_equal(d_batch, d_stream)
    rows = [r for r, _ in mounts] + [n - start]
    for (r0, m), r1 in zip(mounts, rows[1:]):
        for r in range(r0, r1):
            assert np.array_equal(m_stream[r], m)
    assert len(mounts) > 5                       # the mountings were renewed
    assert np.array_equal(hb.chain.P, hs.chain.P)
    assert np.abs(d_batch).max() > 1.0 * DEG


def test_hand_drift_rate_state_stops_at_rest():
    """F3m's heading drifts at a constant rate while the hand moves: the chain corrector
    learns the rate of F3_pip; while the hand rests (VQF's flags) its corrections do not
    move at all. Without the rest flags the rate is extrapolated through the rest."""
    model, q, gyr, rest = _ramp_scene()
    n = len(q)
    valid = np.ones((n, 17), dtype=bool)
    acc = np.zeros((n, 17, 3))
    j = NAMES.index('F3_pip')
    out = {}
    for label, flags in (('rest', rest), ('no rest', np.zeros_like(rest))):
        hc = HeadingCorrector(model, RATE)
        hc.on_initial_pose(q[40], np.array([1.0, 0, 0, 0]))
        out[label] = (hc.batch(q, gyr, acc, valid, start=40, rest=flags), hc)
    d, hc = out['rest']
    cc = hc.chain
    i = np.arange(6000 + 200, n) - 40             # rows of the rest (after one window)
    assert cc.trusted[j]
    assert abs(cc.rate_estimate[j]) > 0.1 * DEG or np.ptp(d[i[0] - 400:i[0], j]) > 0.1 * DEG
    assert np.ptp(d[i], axis=0).max() == 0.0
    d0, _ = out['no rest']
    assert np.ptp(d0[i, j]) > 1.0 * DEG           # 30 s at the learnt rate
    # before the rest the estimate follows the drift (the relative heading of F3m)
    assert d[6000 - 40 - 1, j] == pytest.approx(-0.3 * DEG * 59.6, abs=1.0 * DEG)


def test_hand_gate_counts_an_inconsistent_hinge():
    """F3m also turns about its own x axis (up to 25 deg) while declared a hinge at the
    PIP: the consistency gates reject and count F3_pip's windows and switch its hinge
    constraint off; the DIP hinges of the other fingers keep theirs."""
    model, q = scene()
    n = len(q)
    qq = corrupt(q, {'F3m': 5.0})
    t = np.arange(n) / RATE
    ang = 25.0 * DEG * np.sin(2 * np.pi * 0.37 * t)
    ax = np.tile([1.0, 0.0, 0.0], (n, 1))
    qq[:, SEG_INDEX['F3m']] = qmul(qq[:, SEG_INDEX['F3m']], qfrom_axis_angle(ax, ang))
    gyr = np.full((n, 17, 3), 0.5)
    hc = HeadingCorrector(model, RATE)
    hc.on_initial_pose(qq[40], np.array([1.0, 0, 0, 0]))
    hc.batch(qq, gyr, np.zeros((n, 17, 3)), np.ones((n, 17), dtype=bool), start=40)
    s = hc.chain.summary()
    bad = s['F3_pip']['hinge']
    assert bad['rejected_residual'] + bad['rejected_innovation'] > 5
    assert bad['disabled'] == 1 and not bad['enabled']
    for f in ('F2', 'F4', 'F5'):
        g = s[f + '_pip']['hinge']
        assert g['enabled'] and g['used'] > 20
    # without the gates the wrong hinge keeps being used
    hc0 = HeadingCorrector(model, RATE, dataclasses.replace(M3Params(), gates=False))
    hc0.on_initial_pose(qq[40], np.array([1.0, 0, 0, 0]))
    hc0.batch(qq, gyr, np.zeros((n, 17, 3)), np.ones((n, 17), dtype=bool), start=40)
    s0 = hc0.chain.summary()['F3_pip']['hinge']
    assert s0['enabled'] and s0['used'] > bad['used'] + 20
    assert s0['rejected_residual'] + s0['rejected_innovation'] == 0
