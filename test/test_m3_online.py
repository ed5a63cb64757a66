"""M3's online estimation of the MCP flexion held at the initial pose (the corrector's
first-axis offsets of the F2-F5 MCPs): it converges towards a known offset when the MCP
abducts, an exact pose stays put, and the hand held still does not move it."""
import numpy as np
import pytest

import handtrack_ros.sim.virtual_hand as vh
from handtrack_ros.core.m3 import M3Params
from handtrack_ros.core.model import DOF_NAMES, JOINTS, subject_from_dict
from handtrack_ros.core.pipeline import FusionStage, run_batch

F2_MCP = [j.name for j in JOINTS].index('F2_mcp')


def _session(monkeypatch, flex_deg: float):
    """A-F2 (F2 abducting, 43 s, lab, seed 0, default sensors), the initial pose exact but
    for F2's MCP held ``flex_deg`` flexed."""
    orig = vh.initial_pose_deviation

    def deviation(rng, sd_deg):
        d = orig(rng, 0.0)
        d[DOF_NAMES.index('f2_mcp_flexion')] = np.radians(flex_deg)
        return d

    with monkeypatch.context() as m:
        m.setattr(vh, 'initial_pose_deviation', deviation)
        s = vh.simulate('A-F2', seed=0, pose_sd_deg=1.0)
    assert s.meta['initial_pose_deviation_deg']['f2_mcp_flexion'] == pytest.approx(flex_deg)
    return s


def _run(s, **kw):
    """(F2 fingertip RMSE in cm after the initial pose, the corrector)."""
    model = subject_from_dict(s.subject)
    p = M3Params(**kw)
    r = run_batch(s.imu, model, ('M3',), ipa_window=s.initial_pose, m3_params=p)['M3']
    e = np.linalg.norm(r.fingertips - s.truth.fingertips, axis=-1)[:, 1]
    rmse = 100.0 * float(np.sqrt(np.nanmean(e[np.asarray(r.aligned, dtype=bool)] ** 2)))
    fs = FusionStage(model, s.imu.rate, ipa_window=s.initial_pose, m3_params=p)
    fs.batch(s.imu)
    return rmse, fs


def test_known_mcp_flexion_offset_is_estimated_online(monkeypatch):
    """F2's MCP held 6 deg flexed (the calibration finds the pose exact, p_pose < 0.1, and
    leaves the 6 deg in F2's frames): in these 43 s the online offset moves towards
    +6 deg (more than 2 deg of it, not past it) and F2's fingertip error drops below
    the calibration-only one by over 0.1 cm; the other MCPs' offsets stay within
    0.5 deg."""
    s = _session(monkeypatch, 6.0)
    off, _ = _run(s, online_mcp_flexion=False)
    on, fs = _run(s)
    cc = fs.m3.chain
    assert fs.m3.p_pose < 0.1
    eps = np.degrees(cc.offsets)
    assert 2.0 < eps[F2_MCP] < 6.5, eps
    others = [k for k in cc.off_j if k != F2_MCP]
    assert len(others) == 3 and np.all(np.abs(eps[others]) < 0.5), eps
    assert cc.counts['off']['used'][F2_MCP] > 10
    assert on < off - 0.1, (on, off)


def test_exact_pose_stays_put_and_rest_does_not_move_it(monkeypatch):
    """The same motion with an exact pose: every online offset within 0.5 deg of zero and
    F2's fingertip error within 0.02 cm of the calibration-only one. Then the hand held
    still for 5 s (the last sample repeated, gyros zero, at rest): the offsets, the
    mounting headings and the covariance do not change."""
    s = _session(monkeypatch, 0.0)
    off, _ = _run(s, online_mcp_flexion=False)
    on, fs = _run(s)
    cc = fs.m3.chain
    assert cc.off_j.size == 4 and cc.n_tilt == 2
    assert np.all(np.abs(np.degrees(cc.offsets)) < 0.5), np.degrees(cc.offsets)
    assert on < off + 0.02, (on, off)
    eps, beta, P = cc.eps.copy(), cc.beta.copy(), cc.P.copy()
    n0 = cc.windows_done
    q6 = np.tile([1.0, 0.0, 0.0, 0.0], (17, 1))
    rest = np.ones(17, dtype=bool)
    acc = np.tile([0.0, 0.0, 9.81], (17, 1))
    for _ in range(500):                     # the corrector itself, sample by sample
        cc.update_joints(q6, np.zeros((17, 3)), acc, rest)
    assert cc.windows_done >= n0 + 4
    assert np.array_equal(cc.eps, eps) and np.array_equal(cc.beta, beta)
    k = 2 * cc.J                             # the block of the betas and the offsets
    assert np.array_equal(cc.P[k:, k:], P[k:, k:])


def test_study_options_batch_equals_streaming(monkeypatch):
    """The options kept for studies (off by default): the common tilt (applied to the
    output too), the hinges' whole axis residual and the initial relative-heading priors
    of the MCPs and the wrist.
    With all of them on, batch and streaming leave the corrector with the same bits
    (states, covariance, counters of every constraint), the M3 orientations agree, and
    each option did something (the tilt and 'tilt' constraint informed, the priors
    wider)."""
    s = _session(monkeypatch, 6.0)
    model = subject_from_dict(s.subject)
    p = M3Params(online_tilt_sd=0.05, hinge_tilt=True, online_mcp_abduction=1.0,
                 online_wrist_deviation=1.0, apply_tilt=True)
    imu = s.imu
    fb = FusionStage(model, imu.rate, ipa_window=s.initial_pose, m3_params=p)
    out = fb.batch(imu)
    fs = FusionStage(model, imu.rate, ipa_window=s.initial_pose, m3_params=p)
    q3 = np.array([fs.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k],
                             imu.present[k])[2] for k in range(len(imu))])
    a, b = fb.m3.chain, fs.m3.chain
    k = out.events[0].index
    np.testing.assert_allclose(q3[k:], out.quat_m3[k:], rtol=0, atol=1e-12)
    for name in ('x', 'P', 'beta', 'eps', 'trusted'):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for c in a.counts:
        for key in a.counts[c]:
            assert np.array_equal(a.counts[c][key], b.counts[c][key]), (c, key)
    assert a.E == 6 and a.n_tilt == 2 and np.abs(a.common_tilt).max() > 1e-5
    # apply_tilt: the output's mountings carry the tilt of the last window
    assert np.array_equal(fb.m3.tilt, a.common_tilt) and np.array_equal(fs.m3.tilt, b.common_tilt)
    assert a.counts['tilt']['used'][[j.name for j in JOINTS].index('F2_pip')] > 5
    assert a.heading_sd[F2_MCP] > 10 * a.heading_sd[[j.name for j in JOINTS].index('F2_pip')]
