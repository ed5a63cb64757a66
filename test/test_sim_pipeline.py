"""Simulated sessions through the core pipeline; optical reference; CLI."""
import numpy as np

from handtrack_ros.core.kinematics import Kinematics
from handtrack_ros.core.model import subject_from_dict
from handtrack_ros.core.pipeline import run_batch
from handtrack_ros.core.quaternion import qconj, qrotate
from handtrack_ros.sim import SensorParams, load_npz, simulate
from handtrack_ros.tools.simulate import main


def _rmse(res, s):
    e = np.linalg.norm(res.fingertips - s.truth.fingertips, axis=-1)[res.aligned]
    return np.sqrt(np.mean(e ** 2, axis=0))


def test_clean_lab_session_is_tracked_exactly():
    """Ideal sensors, no misalignment and an exactly held initial pose: M1 and M2 are
    exact up to the joint-constraint projection."""
    s = simulate('AF-F2', 'lab', seed=0, sensors=SensorParams.clean(), pose_sd_deg=0.0)
    res = run_batch(s.imu, subject_from_dict(s.subject), ipa_window=s.initial_pose)
    for m in ('M1', 'M2'):
        assert np.all(_rmse(res[m], s) < 3e-3), m
    assert res['M2'].aligned[int(s.initial_pose[1] * 100) + 1]


def test_realistic_lab_session_errors_are_plausible():
    s = simulate('F-F3', 'lab', seed=0)
    res = run_batch(s.imu, subject_from_dict(s.subject), ipa_window=s.initial_pose,
                    methods=('M2',))
    r = _rmse(res['M2'], s)[:3]
    assert np.all(r > 5e-4) and np.all(r < 0.05)


def test_optical_reference_clock_frame_and_wrist_centre():
    s = simulate('F-F2', 'lab', seed=3, optical_gaps=False)
    o = s.optical
    info = s.meta['optical']
    assert 0.2 <= -info['clock_offset_s'] <= 2.0
    dt = np.diff(o.t)
    np.testing.assert_allclose(dt, 0.01, atol=1e-9)
    # markers = truth fingertips transformed into the optical frame, on the optical clock
    q = np.array(info['opt_q_wcs'])
    c = np.array(info['opt_c'])
    back = qrotate(qconj(q), o.markers - c)             # optical -> WCS
    t_sess = o.t + info['clock_offset_s']
    tip = np.stack([np.interp(t_sess, s.imu.t, s.truth.fingertips[:, f, k])
                    for f in range(3) for k in range(3)], -1).reshape(-1, 3, 3)
    inside = (t_sess > 0.1) & (t_sess < s.imu.t[-1] - 0.1)
    err = np.linalg.norm(back[inside] - tip[inside], axis=-1)
    assert np.sqrt(np.mean(err ** 2)) < 2e-3
    # fixture convention gives opt_q_WCS
    f = o.fixture
    x = (f[1] - f[0]) / np.linalg.norm(f[1] - f[0])
    y = f[2] - f[0] - x * np.dot(f[2] - f[0], x)
    y /= np.linalg.norm(y)
    np.testing.assert_allclose(qrotate(q, np.array([1.0, 0, 0])), x, atol=2e-3)
    np.testing.assert_allclose(qrotate(q, np.array([0, 1.0, 0])), y, atol=2e-3)
    # Eq. (28): the wrist centre is the centre of the F3 tip sphere
    p = o.wrist_calibration
    a = np.c_[2 * p, np.ones(len(p))]
    sol = np.linalg.lstsq(a, (p ** 2).sum(1), rcond=None)[0]
    assert np.linalg.norm(sol[:3] - c) < 5e-3
    # the sync motion: F2 tip moves right after the initial pose
    sync = s.meta['sync_event_s']
    assert s.initial_pose[1] <= sync <= s.initial_pose[1] + 1.0
    kin_tip = s.truth.fingertips[:, 1]
    moved = np.linalg.norm(kin_tip - kin_tip[0], axis=-1) > 0.01
    assert abs(s.imu.t[np.argmax(moved)] - sync) < 1.0


def test_cli_writes_sessions(tmp_path, capsys):
    rc = main(['--out', str(tmp_path), '--suite', 'clinic', '--protocols', 'P2', '--seed', '4',
               '--format', 'npz', '--check'])
    assert rc == 0
    files = sorted(tmp_path.glob('*.npz'))
    assert [p.name for p in files] == ['sim_clinic_P2-2_s4.npz', 'sim_clinic_P2_s4.npz']
    s = load_npz(files[1])
    assert s.meta['experiment'] == 'P2' and s.annotations
    assert 'M2' in capsys.readouterr().out
    assert main(['--out', str(tmp_path), '--suite', 'bogus']) == 2
    kin = Kinematics(subject_from_dict(s.subject))
    assert kin.model.side == 'left'
