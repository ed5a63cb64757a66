"""The URDF of the hand model (handtrack-urdf), parsed by yourdfpy: its forward kinematics with
the package's joint angles puts the segment and fingertip links where Kinematics puts them,
for a left and a right hand; names, limits, prefix, the CLI and the committed default file."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
import yourdfpy       # the test extra of setup.py: a maintained URDF parser with FK

from handtrack_ros.core.constraints import JointConstraintTable, constrain, quat_from_euler_zxy
from handtrack_ros.core.kinematics import Kinematics
from handtrack_ros.core.model import (DOF_NAMES, FINGER_SEGMENTS, FINGERS, JOINTS, SEGMENTS,
                                      default_subject_path, load_subject)
from handtrack_ros.core.quaternion import dq_to_matrix, qnormalize
from handtrack_ros.tools.urdf import UrdfError, hand_urdf, main

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / 'urdf' / 'hand_default.urdf'
TABLE = JointConstraintTable()
N_POSES = 50
TIP_TOL = 1e-4      # m: the bound for the fingertip links
POSE_TOL = 1e-9     # m and rotation-matrix entries: both compute the same rigid transforms


def parse(text: str, tmp_path: Path, name: str = 'hand.urdf') -> 'yourdfpy.URDF':
    path = tmp_path / name
    path.write_text(text, encoding='utf-8')
    robot = yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=False)
    assert robot.validate(), robot.errors
    return robot


def expected_limits() -> dict[str, tuple[float, float]]:
    """The package's ranges per DoF: the model's clamping bounds, else the Euler range."""
    euler = {'z': (-np.pi, np.pi), 'x': (-np.pi / 2, np.pi / 2), 'y': (-np.pi, np.pi)}
    names = iter(DOF_NAMES)
    return {next(names): j.limits.get(a, euler[a]) for j in JOINTS for a in j.axes}


def angles_to_rel(angles: np.ndarray) -> np.ndarray:
    """(n, 23) DoF angles -> (n, 16, 4) relative orientations, as the solver defines them."""
    e = np.zeros((angles.shape[0], len(JOINTS) * 3))
    e[:, TABLE.dof_index] = angles
    e = e.reshape(-1, len(JOINTS), 3)
    return quat_from_euler_zxy(e[..., 0], e[..., 1], e[..., 2])


def random_poses(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """2 N_POSES poses: angles drawn uniformly within the limits, and the solver's path
    (random relative orientations -> joint constraints -> published angles)."""
    lim = expected_limits()
    lo = np.array([lim[n][0] for n in DOF_NAMES])
    hi = np.array([lim[n][1] for n in DOF_NAMES])
    a1 = rng.uniform(lo, hi, size=(N_POSES, len(DOF_NAMES)))
    q = qnormalize(rng.standard_normal((N_POSES, len(JOINTS), 4)))
    rel2, euler = constrain(q, TABLE)
    a2 = euler.reshape(N_POSES, -1)[:, TABLE.dof_index]
    return np.concatenate([a1, a2]), np.concatenate([angles_to_rel(a1), rel2])


@pytest.fixture(scope='module', params=['left', 'right'])
def hand(request, tmp_path_factory):
    model = load_subject(default_subject_path(), side=request.param)
    robot = parse(hand_urdf(model), tmp_path_factory.mktemp(request.param))
    return model, robot


def test_fk_matches_package(hand):
    model, robot = hand
    kin = Kinematics(model)
    angles, rel = random_poses(np.random.default_rng(7 if model.side == 'left' else 8))
    want = dq_to_matrix(kin.forward(rel))                       # (n, 17, 4, 4)
    tips = Kinematics.fingertips(kin.forward(rel))              # (n, 5, 3)
    assert np.all(angles >= [robot.joint_map[n].limit.lower for n in DOF_NAMES])
    assert np.all(angles <= [robot.joint_map[n].limit.upper for n in DOF_NAMES])
    tip_err, pose_err = 0.0, 0.0
    for k in range(len(angles)):
        robot.update_cfg(dict(zip(DOF_NAMES, angles[k])))
        for f, finger in enumerate(FINGERS):
            t = robot.get_transform(finger.lower() + '_tip', 'wcs')
            tip_err = max(tip_err, float(np.abs(t[:3, 3] - tips[k, f]).max()))
        for s, seg in enumerate(SEGMENTS):
            t = robot.get_transform(seg.lower(), 'wcs')
            pose_err = max(pose_err, float(np.abs(t - want[k, s]).max()))
    assert tip_err < TIP_TOL
    assert pose_err < POSE_TOL
    # the poses are not trivial: fingertips move by centimetres between the poses
    assert np.ptp(tips[..., 1], axis=0).min() > 0.02


def test_fk_at_zero_pose_mirrors(hand, tmp_path):
    """With all angles zero the right hand is the left one mirrored (every translation
    negated, model.py): checked on the URDFs of both sides."""
    model, robot = hand
    other = load_subject(default_subject_path(),
                         side='right' if model.side == 'left' else 'left')
    mirror = parse(hand_urdf(other), tmp_path)
    for r in (robot, mirror):
        r.update_cfg(np.zeros(len(DOF_NAMES)))
    for link in [s.lower() for s in SEGMENTS] + [f.lower() + '_tip' for f in FINGERS]:
        a = robot.get_transform(link, 'wcs')
        b = mirror.get_transform(link, 'wcs')
        np.testing.assert_allclose(a[:3, 3], -b[:3, 3], atol=1e-12)
        np.testing.assert_allclose(a[:3, :3], b[:3, :3], atol=1e-12)


def test_names_and_limits(hand):
    model, robot = hand
    revolute = [j.name for j in robot.robot.joints if j.type == 'revolute']
    assert revolute == list(DOF_NAMES)
    assert robot.actuated_joint_names == list(DOF_NAMES)
    assert {j.type for j in robot.robot.joints} == {'revolute', 'fixed'}
    for name, (lo, hi) in expected_limits().items():
        lim = robot.joint_map[name].limit
        assert (lim.lower, lim.upper) == (lo, hi), name
    assert robot.base_link == 'wcs'
    links = set(robot.link_map)
    assert {s.lower() for s in SEGMENTS} <= links
    assert {f.lower() + '_tip' for f in FINGERS} <= links
    # each revolute chain of a 2- or 3-DoF joint turns about z, then x, then y
    for joint in JOINTS:
        names = [n for n in DOF_NAMES if n.startswith(joint.name.lower() + '_')]
        axes = [tuple(robot.joint_map[n].axis) for n in names]
        unit = {'z': (0, 0, 1), 'x': (1, 0, 0), 'y': (0, 1, 0)}
        assert axes == [unit[a] for a in joint.axes], joint.name
    # the fingertip link hangs off the finger's distal segment
    parent = {j.child: j.parent for j in robot.robot.joints}
    for f in FINGERS:
        assert parent[f.lower() + '_tip'] == FINGER_SEGMENTS[f][2].lower()


def test_visuals_from_segment_sizes(hand):
    """Each phalanx carries a capsule of its functional length and half its finger width."""
    model, robot = hand
    for f in FINGERS:
        for seg in FINGER_SEGMENTS[f]:
            vis = robot.link_map[seg.lower()].visuals
            cyl = [v.geometry.cylinder for v in vis if v.geometry.cylinder is not None]
            sph = [v.geometry.sphere for v in vis if v.geometry.sphere is not None]
            assert len(cyl) == 1 and len(sph) == 2, seg
            assert cyl[0].length == pytest.approx(model.lengths[seg], abs=1e-12)
            assert cyl[0].radius == pytest.approx(0.5 * model.finger_width[f], abs=1e-12)
            assert all(s.radius == cyl[0].radius for s in sph)


def test_prefix_on_every_link(tmp_path):
    model = load_subject(default_subject_path())
    plain = parse(hand_urdf(model), tmp_path, 'plain.urdf')
    robot = parse(hand_urdf(model, prefix='left/'), tmp_path, 'left.urdf')
    assert set(robot.link_map) == {'left/' + n for n in plain.link_map}
    assert [j.name for j in robot.robot.joints] == [j.name for j in plain.robot.joints]
    assert robot.base_link == 'left/wcs'
    angles = np.linspace(-0.3, 0.6, len(DOF_NAMES))
    for r in (plain, robot):
        r.update_cfg(angles)
    np.testing.assert_allclose(robot.get_transform('left/f3_tip', 'left/wcs'),
                               plain.get_transform('f3_tip', 'wcs'), atol=1e-15)


@pytest.mark.parametrize('prefix', ['/left/', 'left//', 'le ft/', 'a"b', 'l<r/'])
def test_bad_prefix_refused(prefix):
    with pytest.raises(UrdfError, match='prefix'):
        hand_urdf(load_subject(default_subject_path()), prefix=prefix)


def test_cli_side_prefix_output(tmp_path, capsys):
    out = tmp_path / 'right.urdf'
    assert main([str(default_subject_path()), '--side', 'right', '--prefix', 'right/',
                 '-o', str(out)]) == 0
    assert out.read_text(encoding='utf-8') == hand_urdf(
        load_subject(default_subject_path(), side='right'), prefix='right/')
    assert main([]) == 0                       # default subject to stdout
    assert capsys.readouterr().out == COMMITTED.read_text(encoding='utf-8')
    assert main([str(tmp_path / 'missing.yaml')]) == 2
    assert 'subject file not found' in capsys.readouterr().err
    assert main(['--prefix', '/x']) == 2
    assert 'prefix' in capsys.readouterr().err


def test_committed_default_is_current():
    """urdf/hand_default.urdf (installed to share/handtrack_ros/urdf) is what the generator
    writes now for config/subject_default.yaml; regenerate with
    ``handtrack-urdf config/subject_default.yaml -o urdf/hand_default.urdf``."""
    assert COMMITTED.read_text(encoding='utf-8') == hand_urdf(load_subject(
        ROOT / 'config' / 'subject_default.yaml'))


def test_text_passes_as_one_yaml_string(tmp_path):
    """``ros2 run robot_state_publisher robot_state_publisher --ros-args -p
    robot_description:="$(cat FILE)"`` reads the file as a YAML value: it must stay one
    string (no ': ' or ' #' outside attribute values) that is still the same URDF."""
    model = load_subject(default_subject_path())
    model.subject_id = 'odd: id # -- x'
    text = hand_urdf(model, prefix='left/')
    value = yaml.safe_load(text)
    assert isinstance(value, str)
    a, b = parse(text, tmp_path, 'a.urdf'), parse(value, tmp_path, 'b.urdf')
    assert [j.name for j in a.robot.joints] == [j.name for j in b.robot.joints]
    assert set(a.link_map) == set(b.link_map)
