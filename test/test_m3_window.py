"""The chain corrector's per-sample step and the end of its windows (docs/performance.md,
"Streaming (one frame)"): the cheaper forms give the numbers of the forms they replace.

* the gates of a window for all constraints at once (``gates_at_once``) against one
  after the other, on a chain whose windows relock, are rejected and switch a constraint
  off (those go the way in turn): the same headings, counters, state, bit for bit;
* the compiled per-sample step (``chain_sample``) against numpy's: the same bits, with
  rests, dropouts and NaN orientations, and an input the kernel does not take falls back
  to numpy;
* M3 on the hand, streaming against batch over a session with faults (a strip unplugged,
  a NaN rate run, bad acc and mag samples) over several windows: within 1e-12.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest

try:
    from handtrack_ros.core import _fastframe
except ImportError:              # not built: numpy only
    _fastframe = None
from handtrack_ros.core.chain_corrector import ChainCorrector, ChainParams, fuse_6d
from handtrack_ros.core.m3 import M3Params
from handtrack_ros.core.model import load_subject
from handtrack_ros.core.pipeline import HandTracker, run_batch
from handtrack_ros.core.quaternion import qmul, qz
from handtrack_ros.sim.chain import ChainSimParams, simulate_chain

from test_batch_stream import synthetic_imu

MODEL = load_subject()


@functools.lru_cache(maxsize=None)
def _chain_session():
    """A chain whose tip abducts but is declared a hinge (its windows rejected, the
    constraint switched off), soft tissue (the joint-centre constraint off), a rest, a
    dropout, NaN orientations and a heading jump of one IMU (its joints relock)."""
    r = simulate_chain(ChainSimParams(duration=80.0, soft=True, seed=1,
                                      tip_abduction_deg=30.0, rest_every=40.0,
                                      rest_duration=8.0))
    q6, rest, _ = fuse_6d(r.gyr, r.acc, 100.0)
    e = qmul(r.quat[0], q6[0] * np.array([1.0, -1.0, -1.0, -1.0]))
    h0 = 2.0 * np.arctan2(e[..., 3], e[..., 0])
    valid = np.ones(rest.shape, dtype=bool)
    valid[1500:1530, 2] = False
    q6 = q6.copy()
    q6[2500:2520, 3] = np.nan
    valid[2500:2520, 3] = False
    q6[4000:, 2] = qmul(qz(0.5), q6[4000:, 2])     # a heading jump (a re-initialised filter)
    return r, q6, rest, valid, h0


def _state(c: ChainCorrector):
    counts = {k: {q: v.copy() for q, v in d.items()} for k, d in c.counts.items()}
    return c.x.copy(), c.P.copy(), c.trusted.copy(), counts


@pytest.mark.parametrize('mount_deg', [0.0, 2.0])
def test_gates_at_once_equal_gates_in_turn(mount_deg):
    """Without and with the mounting-heading states (one filter over all joints)."""
    r, q6, rest, valid, h0 = _chain_session()
    p = ChainParams(relock=2, mount_heading_prior=np.radians(mount_deg))
    runs = {}
    for at_once in (True, False):
        c = ChainCorrector(r.chain, 100.0, p, initial_heading=h0)
        if mount_deg:
            c.on_initial_pose(q6[0])
            assert c.beta_on
        c.gates_at_once = at_once
        calls = {'turn': 0}
        turn = c._gates_in_turn

        def counted(*a, _turn=turn, _calls=calls):
            _calls['turn'] += 1
            return _turn(*a)
        c._gates_in_turn = counted
        h = np.array([c.update(q6[i], r.gyr[i], r.acc[i], rest[i], valid[i])
                      for i in range(len(q6))])
        runs[at_once] = (h, _state(c), calls['turn'], c.windows_done)
    (ha, sa, turn_a, win), (hb, sb, turn_b, _) = runs[True], runs[False]
    assert win >= 70
    assert turn_b == win                    # in turn: every window
    assert 0 < turn_a < win // 2            # at once: all but those that relock / switch
    assert np.array_equal(ha, hb)
    assert np.array_equal(sa[0], sb[0]) and np.array_equal(sa[1], sb[1])
    assert np.array_equal(sa[2], sb[2])
    for k in sa[3]:
        for q in sa[3][k]:
            assert np.array_equal(sa[3][k][q], sb[3][k][q]), (k, q)
    # the windows that went the way in turn did what only it does
    relocked = sum(int(v['relocked'].sum()) for v in sa[3].values())
    assert relocked > 0 and sa[3]['hinge']['disabled'].sum() > 0
    assert sa[3]['acc']['disabled'].sum() > 0
    assert np.ptp(ha, axis=0)[1:].max() > 1e-3          # it did correct something


@pytest.mark.skipif(_fastframe is None, reason='compiled kernels not built')
def test_compiled_sample_step_equals_numpy():
    r, q6, rest, valid, h0 = _chain_session()
    n = 4000
    p = ChainParams(measure_rate=50.0)      # every second sample buffered
    out = {}
    for kern in (_fastframe, None):
        c = ChainCorrector(r.chain, 100.0, p, initial_heading=h0)
        c.kernels = kern
        h = np.array([c.update_joints(q6[i], r.gyr[i], r.acc[i], rest[i], valid[i])
                      for i in range(n)])
        out[kern is None] = (h, c._tau.copy(), c._rest_t.copy(), c._ring.copy(),
                             [b.copy() for b in c._buf], _state(c))
    a, b = out[False], out[True]
    assert rest[:n].any() and not valid[:n].all()
    assert np.array_equal(a[0], b[0])
    assert np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])
    assert np.array_equal(a[3], b[3], equal_nan=True)
    for x, y in zip(a[4], b[4]):
        assert np.array_equal(x, y, equal_nan=True)
    assert np.array_equal(a[5][0], b[5][0]) and np.array_equal(a[5][1], b[5][1])
    assert np.ptp(a[0], axis=0).max() > 1e-3
    # an input the kernel does not take (float32 rates): numpy's step, the same numbers
    c = ChainCorrector(r.chain, 100.0, p, initial_heading=h0)
    c.kernels = _fastframe
    d = ChainCorrector(r.chain, 100.0, p, initial_heading=h0)
    d.kernels = None
    for i in range(300):
        g32 = r.gyr[i].astype(np.float32)
        assert np.array_equal(c.update_joints(q6[i], g32, r.acc[i], rest[i], valid[i]),
                              d.update_joints(q6[i], g32, r.acc[i], rest[i], valid[i]))
    assert np.array_equal(c._ring, d._ring, equal_nan=True) and c._g == d._g == 300


@pytest.mark.parametrize('tilt', [False, True])
def test_m3_streaming_equals_batch_with_faults_over_windows(tilt):
    """M3's defaults (the MCP offsets and the common tilt: the offsets' sums block by
    block) and with the hinges' whole axis residual (``hinge_tilt``: its sums too)."""
    imu = synthetic_imu(n=1600)             # a strip unplugged at 9-10 s, one NaN rate
    imu.gyr[600:640, 9] = np.nan            # a NaN run
    imu.acc[800, 4] = [1e3, 0.0, 0.0]       # a bad acc sample
    imu.mag[1100, 6] = np.nan               # and a bad mag sample
    mp = M3Params(hinge_tilt=tilt)
    batch = run_batch(imu, MODEL, ('M3',), m3_params=mp)['M3']
    tr = HandTracker(MODEL, imu.rate, mag_rate=imu.mag_rate, method='M3', m3_params=mp)
    worst, compared = 0.0, 0
    for k in range(len(imu)):
        a = tr.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k])
        np.testing.assert_array_equal(a.valid, batch.valid[k], err_msg=str(k))
        np.testing.assert_array_equal(np.isnan(a.fingertips), np.isnan(batch.fingertips[k]))
        if np.isfinite(a.fingertips).any():
            worst = max(worst, float(np.nanmax(np.abs(a.fingertips - batch.fingertips[k]))))
            compared += 1
    assert worst <= 1e-12, worst
    assert compared > 1000
    cc = tr.fusion.m3.chain
    assert cc.windows_done >= 10 and cc.E > 0 and (cc.tilt_j.size > 0) == tilt
    # the corrector did move the result away from plain 6D's headings
    m2 = run_batch(imu, MODEL, ('M2',))['M2']
    assert np.nanmax(np.abs(batch.fingertips - m2.fingertips)) > 1e-4
