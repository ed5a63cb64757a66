"""Virtual hand: reproducibility, kinematic truth, protocol structure, typed errors."""
import numpy as np
import pytest

from handtrack_ros.core.constraints import quat_from_euler_zxy
from handtrack_ros.core.kinematics import Kinematics, contact_index
from handtrack_ros.core.model import DOF_NAMES, JOINTS, subject_from_dict
from handtrack_ros.sim import SimulationError, list_protocols, load_npz, save_npz, simulate
from handtrack_ros.sim.hand import ContactTarget, GraspFamily, IkError, VirtualHand
from handtrack_ros.sim.protocols import GRASPS, grasp_family


def _arrays(s):
    out = [s.imu.t, s.imu.gyr, s.imu.acc, s.imu.mag, s.truth.fingertips, s.truth.joint_angles]
    if s.optical is not None:
        out += [s.optical.t, s.optical.markers, s.optical.fixture]
    return out


@pytest.mark.parametrize('proto', ['A-F2', 'P3'])
def test_same_seed_bit_identical_other_seed_differs(proto):
    a, b, c = simulate(proto, seed=3), simulate(proto, seed=3), simulate(proto, seed=4)
    for x, y in zip(_arrays(a), _arrays(b)):
        assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True)
    assert a.imu.gyr.shape != c.imu.gyr.shape or not np.array_equal(a.imu.gyr, c.imu.gyr)


def test_npz_roundtrip(tmp_path):
    s = simulate('P1', seed=1)
    s2 = load_npz(save_npz(s, tmp_path / 'p1'))
    for x, y in zip(_arrays(s), _arrays(s2)):
        assert np.array_equal(x, y, equal_nan=True)
    assert s2.annotations == s.annotations and s2.initial_pose == s.initial_pose
    assert s2.meta['name'] == s.meta['name'] and s2.subject == s.subject
    s = simulate('A-F1', seed=1)
    s2 = load_npz(save_npz(s, tmp_path / 'af1.npz'))
    assert np.array_equal(s.optical.wrist_calibration, s2.optical.wrist_calibration)


def _from_angles(model, angles):
    """Independent route: Euler angles -> relative quaternions -> Kinematics."""
    e = np.zeros(angles.shape[:-1] + (len(JOINTS), 3))
    k = 0
    ax = {'z': 0, 'x': 1, 'y': 2}
    for j, jt in enumerate(JOINTS):
        for a in jt.axes:
            e[..., j, ax[a]] = angles[..., k]
            k += 1
    assert k == len(DOF_NAMES)
    rel = quat_from_euler_zxy(e[..., 0], e[..., 1], e[..., 2])
    return Kinematics(model).forward(rel)


@pytest.mark.parametrize('proto,side', [('AF-F1', 'left'), ('P4', 'right')])
def test_truth_is_kinematics_of_truth_angles(proto, side):
    s = simulate(proto, seed=2, side=side)
    model = subject_from_dict(s.subject)
    assert model.side == side
    poses = _from_angles(model, s.truth.joint_angles)
    kin = Kinematics(model)
    np.testing.assert_allclose(kin.fingertips(poses), s.truth.fingertips, atol=1e-12)
    np.testing.assert_allclose(kin.contacts(poses), s.truth.contacts, atol=1e-12)
    np.testing.assert_allclose(poses[..., :4], s.truth.seg_quat, atol=1e-12)
    # forearm frame = WCS
    np.testing.assert_allclose(s.truth.seg_pos[:, 0], 0.0, atol=1e-15)


@pytest.mark.parametrize('proto', list_protocols('clinic'))
def test_contact_distances_hold_during_annotations(proto):
    s = simulate(proto, seed=5)
    assert s.annotations
    expected = {t.point_a + '-' + t.point_b: t.distance for t in GRASPS[proto]['targets']}
    t = s.imu.t
    for a in s.annotations:
        assert a.kind == proto and expected[a.point_a + '-' + a.point_b] == a.distance
        sel = (t >= a.t_start) & (t <= a.t_end)
        assert sel.sum() > 3 * 100           # several seconds held
        fa, ca = contact_index(a.point_a)
        fb, cb = contact_index(a.point_b)
        d = np.linalg.norm(s.truth.contacts[sel, fa, ca] - s.truth.contacts[sel, fb, cb],
                           axis=-1)
        assert np.max(np.abs(d - a.distance)) < 1e-3
        # ... while the whole hand moves and turns in space
        p = s.truth.wcs_pos[sel]
        assert np.ptp(p, axis=0).max() > 0.05
        ang = 2 * np.arccos(np.clip(np.abs(s.truth.wcs_quat[sel] @ s.truth.wcs_quat[sel][0]),
                                    0, 1))
        assert ang.max() > np.radians(20)
    if proto == 'P3':
        assert len(s.annotations) == 2          # closed and opened twice
    assert 15.0 <= s.imu.t[-1] <= 35.0


def test_grasp_family_keeps_distance_between_knots():
    hand = VirtualHand(subject_from_dict(simulate('P1', seed=0).subject))
    fam = grasp_family(hand, 'P2', np.random.default_rng(0))
    s = np.linspace(0, 1, 997)
    err = hand.contact_errors(fam(s), fam.targets)
    assert np.max(np.abs(err)) < 2e-4
    with pytest.raises(IkError):
        GraspFamily(hand, hand.initial_angles(), hand.initial_angles(), ['f2_dip_flexion'],
                    [ContactTarget('F1.tipd', 'F5.tipd', 0.30)])


@pytest.mark.parametrize('proto', list_protocols('lab')[:-1])
def test_lab_protocol_structure(proto):
    s = simulate(proto, seed=7)
    assert 30.0 <= s.imu.t[-1] <= 50.0
    assert 10 <= s.meta['repetitions'] <= 15
    t0, t1 = s.initial_pose
    assert t1 - t0 >= 3.0
    sel = (s.imu.t >= 0) & (s.imu.t <= t1)
    hand = VirtualHand(subject_from_dict(s.subject))
    np.testing.assert_allclose(s.truth.joint_angles[sel], hand.initial_angles()[None].repeat(
        sel.sum(), 0), atol=1e-12)
    # the forearm is fixed (fixture) and the other fingers stay still
    assert np.ptp(s.truth.wcs_pos, axis=0).max() < 1e-12
    moving = np.ptp(s.truth.joint_angles[s.imu.t > s.meta['sync_event_s'] + 3.5], axis=0) > 1e-9
    finger = proto[-2:].lower()
    assert all(DOF_NAMES[i].startswith(finger) for i in np.flatnonzero(moving))


def test_typed_errors():
    with pytest.raises(SimulationError):
        simulate('P9')
    with pytest.raises(SimulationError):
        simulate('P1', setting='moon')
    with pytest.raises(SimulationError):
        simulate('P1', rate=5.0)
    with pytest.raises(SimulationError):
        simulate('P1', duration=100.0)
    with pytest.raises(SimulationError):
        simulate('P1', seed=-1)
    s = simulate('P1', seed=0)
    with pytest.raises(SimulationError):
        simulate('P1', model=subject_from_dict(s.subject), side='right')


def test_initial_pose_deviation():
    """pose_sd_deg: the subject holds the initial pose only approximately; the truth joint
    angles over the initial-pose window are the nominal ones plus the recorded deviation,
    and the other random streams (sensors, field) are unchanged."""
    exact = simulate('A-F2', seed=4)
    dev = simulate('A-F2', seed=4, pose_sd_deg=2.0)
    a, b = exact.initial_pose
    sel = (exact.imu.t >= a) & (exact.imu.t <= b)
    d = np.radians([dev.meta['initial_pose_deviation_deg'][n] for n in DOF_NAMES])
    assert np.abs(np.degrees(d)).max() > 1.0 and np.abs(np.degrees(d)).max() <= 2.0 * 2 * 2.5
    np.testing.assert_allclose(dev.truth.joint_angles[sel],
                               exact.truth.joint_angles[sel] + d, atol=1e-5)
    assert not np.any(list(exact.meta['initial_pose_deviation_deg'].values()))
    assert exact.meta['imu_misalignment_wxyz'] == dev.meta['imu_misalignment_wxyz']
    assert exact.meta['gyr_bias_rad_s'] == dev.meta['gyr_bias_rad_s']
    for bad in (-1.0, float('nan'), 50.0):
        with pytest.raises(SimulationError):
            simulate('A-F2', seed=4, pose_sd_deg=bad)
