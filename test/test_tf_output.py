"""The solver's TF (``publish_tf``): the frames are the URDF's segment links under its root
``<prefix>wcs``, and each transform is where the URDF (parsed by yourdfpy) puts that link for
the same joint angles; an invalid finger's segments and anything before the initial pose
are not sent. tf2_msgs has no wheel on PyPI, so over DDS only the one-line "unavailable"
warning is checked here (a ROS install has tf2_msgs and publishes)."""
from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import yourdfpy

from driver_helpers import env, ROOT
from handtrack_ros.core.kinematics import Kinematics
from handtrack_ros.core.model import default_subject_path, DOF_NAMES, load_subject, SEG_INDEX
from handtrack_ros.nodes.tf_out import (fill_transforms, make_transforms, segment_frames,
                                        TF_SEGMENTS, tf_message_type)
from handtrack_ros.tools.urdf import hand_urdf

from test_urdf import random_poses


def test_tf_frames_are_the_urdf_links_where_the_urdf_puts_them(tmp_path):
    for side, prefix in (('left', 'left/'), ('right', 'right/')):
        model = load_subject(default_subject_path(), side=side)
        path = tmp_path / f'{side}.urdf'
        path.write_text(hand_urdf(model, prefix), encoding='utf-8')
        robot = yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=False)
        angles, rel = random_poses(np.random.default_rng(3))
        poses = Kinematics(model).forward(rel)
        ts = make_transforms(prefix)
        assert {t.header.frame_id for t in ts} == {robot.base_link} == {f'{prefix}wcs'}
        assert {t.child_frame_id for t in ts} <= set(robot.link_map)
        worst = 0.0
        for k in range(0, len(angles), 5):
            robot.update_cfg(dict(zip(DOF_NAMES, angles[k])))
            out = fill_transforms(ts, 123_000_000_007, poses[k], np.ones(5, bool), True)
            assert len(out) == len(TF_SEGMENTS) == 16
            for t in out:
                m = robot.get_transform(t.child_frame_id, f'{prefix}wcs')
                p, q = t.transform.translation, t.transform.rotation
                worst = max(worst, float(np.abs(m[:3, 3] - (p.x, p.y, p.z)).max()))
                # the rotation matrix of the quaternion (x, y, z, w)
                x, y, z, w = q.x, q.y, q.z, q.w
                r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                              [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                              [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
                worst = max(worst, float(np.abs(m[:3, :3] - r).max()))
                assert (t.header.stamp.sec, t.header.stamp.nanosec) == (123, 7)
        assert worst < 1e-9, worst


def test_tf_sends_only_what_the_solver_vouches_for():
    model = load_subject()
    _, rel = random_poses(np.random.default_rng(4))
    poses = Kinematics(model).forward(rel)[0]
    assert len(segment_frames(poses, np.ones(5, bool), aligned=False)[0]) == 0
    valid = np.array([True, False, True, True, False])
    idx, xyz, quat = segment_frames(poses, valid, aligned=True)
    sent = {TF_SEGMENTS[i] for i in idx}
    assert sent == set(TF_SEGMENTS) - {'F2p', 'F2m', 'F2d', 'F5p', 'F5m', 'F5d'}
    assert np.allclose(np.linalg.norm(quat, axis=1), 1.0) and np.isfinite(xyz).all()
    bad = poses.copy()
    bad[SEG_INDEX['F3m']] = np.nan
    idx, _, _ = segment_frames(bad, np.ones(5, bool), aligned=True)
    assert 'F3m' not in {TF_SEGMENTS[i] for i in idx} and len(idx) == 15


def test_publish_tf_without_tf2_msgs_is_one_warning_and_the_node_runs(tmp_path):
    if tf_message_type() is not None:
        import pytest
        pytest.skip('tf2_msgs is installed: TF is published')
    p = subprocess.Popen([sys.executable, '-m', 'handtrack_ros.nodes.solver_node', '--ros-args',
                          '-r', '__ns:=/hand', '-p', 'publish_tf:=true'], cwd=ROOT,
                         env=env(138 + os.getpid() % 2), stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    try:
        end = time.monotonic() + 60.0
        while time.monotonic() < end:
            line = p.stdout.readline()
            if not line:
                break
            lines.append(line)
            if 'hand_solver: method' in line:           # up and running
                break
        time.sleep(1.0)
        assert p.poll() is None, ''.join(lines)
    finally:
        p.terminate()
        rest = p.communicate(timeout=20)[0]
    text = ''.join(lines) + rest
    warn = [ln for ln in text.splitlines() if 'publish_tf' in ln]
    assert len(warn) == 1 and warn[0].startswith('[WARN]') and 'tf2_msgs' in warn[0], text
    assert 'robot_state_publisher' in warn[0]
    assert p.returncode == 0, text
