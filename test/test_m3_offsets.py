"""M3's online MCP offsets against the simulator's truth: the abduction axis the MCP's
no-axial-rotation constraint uses agrees with the segment frame the offset corrects (no
overshoot), the offsets are bounded (the same in batch and streaming), and the lever arms
turn with the segment frames."""
import numpy as np
import pytest

import handtrack_ros.core.m3 as m3
import handtrack_ros.sim.virtual_hand as vh
from handtrack_ros.core.m3 import M3Params, rotvec
from handtrack_ros.core.model import DOF_NAMES, JOINTS, SEG_INDEX, subject_from_dict
from handtrack_ros.core.pipeline import FusionStage
from handtrack_ros.core.quaternion import cross, qconj, qmul, qrotate

NAMES = [j.name for j in JOINTS]
F2_MCP = NAMES.index('F2_mcp')
HAND, F2P = SEG_INDEX['hand'], SEG_INDEX['F2p']


@pytest.fixture(scope='module')
def session():
    """A-F2 (F2 abducting, 43 s, lab, seed 0), the pose exact but for F2's MCP held 6 deg
    flexed."""
    orig = vh.initial_pose_deviation

    def deviation(rng, sd_deg):
        d = orig(rng, 0.0)
        d[DOF_NAMES.index('f2_mcp_flexion')] = np.radians(6.0)
        return d

    mp = pytest.MonkeyPatch()
    mp.setattr(vh, 'initial_pose_deviation', deviation)
    try:
        return vh.simulate('A-F2', seed=0, pose_sd_deg=1.0)
    finally:
        mp.undo()


def _stage(s, monkeypatch, **kw):
    """The fusion stage after the whole session (batch) and the calibrated segment frames
    ``qa ⊗ c0`` at the initial pose."""
    seen = {}
    orig = m3.HeadingCorrector.on_initial_pose

    def on_pose(self, qa, wcs, mount=None, p_pose=1.0):
        seen['seg'] = qmul(qa, mount)
        return orig(self, qa, wcs, mount, p_pose)

    monkeypatch.setattr(m3.HeadingCorrector, 'on_initial_pose', on_pose)
    fs = FusionStage(subject_from_dict(s.subject), s.imu.rate, ipa_window=s.initial_pose,
                     m3_params=M3Params(**kw))
    out = fs.batch(s.imu)
    return fs, out, seen['seg']


@pytest.mark.parametrize('calibrated', [True, False])
def test_abduction_axis_agrees_with_the_frame_the_offset_corrects(session, monkeypatch,
                                                                  calibrated):
    """The calibration takes its share (1-4 deg) of the 6 deg (the deviating-pose model on,
    exact_pose_prior 0), the rest, eps_true (from the truth: F2's proximal phalanx
    relative to the hand about the offset's axis), stays in F2's frames. With the offset
    set to eps_true the constraint's child axis (the MCP's abduction axis, in the IMU
    frame) must be the true one about that axis within 0.05 deg: the model's axis in the
    calibrated frame does that; the old axis (the hand's x through the calibrated initial
    relative orientation, ``calibrated_child_axes`` False) is off by the calibration's
    share (> 1 deg), which made the offset overshoot to the whole held flexion."""
    s = session
    fs, out, seg = _stage(s, monkeypatch, exact_pose_prior=0.0,
                          calibrated_child_axes=calibrated)
    k = out.events[0].index
    pose = s.truth.seg_quat[k]
    rel_est = qmul(qconj(seg[HAND]), seg[F2P])
    rel_true = qmul(qconj(pose[HAND]), pose[F2P])
    a = fs.m3.off_axis[F2P]
    eps_true = float(rotvec(qmul(qconj(rel_est), rel_true)) @ a)
    share = np.radians(6.0) - eps_true
    assert fs.m3.p_pose > 0.99 and np.radians(1.0) < share < np.radians(4.0), share
    cc = fs.m3.chain
    cc.beta[:] = 0.0
    cc.eps[:] = 0.0
    cc.eps[cc.slot[F2_MCP]] = eps_true
    cc._axes()
    # the axis seen from the hand (its calibrated frame) at the initial pose, against the
    # truth's (the proximal phalanx's x seen from the true hand frame)
    qa_p = qmul(seg[F2P], qconj(cc.mount[F2P]))
    ax = qrotate(qconj(seg[HAND]), qrotate(qa_p, cc.ax_c[F2_MCP]))
    true_ax = qrotate(rel_true, np.array([1.0, 0.0, 0.0]))
    a_hand = qrotate(qconj(seg[HAND]), qrotate(seg[F2P], a))
    about = float(np.degrees(cross(ax, true_ax) @ a_hand))
    if calibrated:
        assert abs(about) < 0.05, about
    else:
        assert abs(about) > 1.0, about


def test_offsets_are_bounded_the_same_in_batch_and_streaming(session, monkeypatch):
    """``offset_bound`` 0.2 (prior std): after every window of the corrector each offset
    state (the MCPs' and the common tilt) is within 0.2 of its prior std of zero, F2's
    offset ends at its bound (unbounded it passes it by more than 0.5 deg) and the bound
    acted (``bound_hits``); batch and streaming leave the corrector with the same bits
    (states, covariance, counters) and the same orientations."""
    from handtrack_ros.core.chain_corrector import ChainCorrector
    s = session
    worst = []
    orig = ChainCorrector._update_full

    def update(self, Y, y):
        orig(self, Y, y)
        if self.E:
            worst.append(float(np.max(np.abs(self.eps) / self.st_sd)))

    free, _, _ = _stage(s, monkeypatch, offset_bound=0.0)
    k = 0.2
    monkeypatch.setattr(ChainCorrector, '_update_full', update)
    model = subject_from_dict(s.subject)
    p = M3Params(offset_bound=k)
    imu = s.imu
    fb = FusionStage(model, imu.rate, ipa_window=s.initial_pose, m3_params=p)
    out = fb.batch(imu)
    a = fb.m3.chain
    bound = k * a.st_sd[a.slot[F2_MCP]]
    assert free.m3.chain.offsets[F2_MCP] > bound + np.radians(0.5)
    assert worst and max(worst) <= k * (1 + 1e-9), max(worst)
    assert a.offsets[F2_MCP] == pytest.approx(bound, rel=1e-9)
    assert a.bound_hits[a.slot[F2_MCP]] > 5
    fs = FusionStage(model, imu.rate, ipa_window=s.initial_pose, m3_params=p)
    q3 = np.array([fs.update(imu.t[i], imu.gyr[i], imu.acc[i], imu.mag[i],
                             imu.present[i])[2] for i in range(len(imu))])
    b = fs.m3.chain
    i0 = out.events[0].index
    np.testing.assert_allclose(q3[i0:], out.quat_m3[i0:], rtol=0, atol=1e-12)
    for name in ('x', 'P', 'beta', 'eps', 'trusted', 'bound_hits', 'r_p', 'r_c'):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for c in a.counts:
        for key in a.counts[c]:
            assert np.array_equal(a.counts[c][key], b.counts[c][key]), (c, key)


def test_lever_arms_turn_with_the_segment_frames(monkeypatch):
    """WRIST-CAL (the wrist moving, lab, seed 0, default sensors): the hand's mounting
    heading moves; with ``turn_levers`` the lever arm from the hand IMU to the wrist
    centre keeps its angle to the wrist's axis on the hand (both vectors of the hand's
    frame, in the IMU frame: the corrector turns both by the frame it found), as in the
    model; without it the lever arm stays put while the axis turns (the inconsistency:
    the angle between them changes by the turn)."""
    s = vh.simulate('WRIST-CAL', seed=0)
    wrist = NAMES.index('wrist')

    def angle(a, b):
        return float(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b),
                                       -1.0, 1.0)))

    for turned in (True, False):
        fs, _, _ = _stage(s, monkeypatch, turn_levers=turned)
        cc = fs.m3.chain
        assert abs(cc.beta[HAND]) > np.radians(0.2), np.degrees(cc.beta[HAND])
        a0 = angle(cc._r_c0[wrist], cc._ax_c0[wrist])
        a1 = angle(cc.r_c[wrist], cc.ax_c[wrist])
        np.testing.assert_allclose(np.linalg.norm(cc.r_c[wrist]),
                                   np.linalg.norm(cc._r_c0[wrist]), rtol=1e-12)
        if turned:
            assert abs(a1 - a0) < 1e-9, (a0, a1)
        else:
            assert abs(a1 - a0) > 1e-4, (a0, a1)
