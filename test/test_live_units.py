"""Unit tests of the node-side pure logic: frame assembly and message conversion."""
from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from handtrack_ros.nodes.assembly import FrameAssembler
from handtrack_ros.nodes.msgconv import ConversionError, rclpy_class, to_rclpy, to_rosbags

P = 10_000_000          # 100 Hz in ns


def _feed(asm, stamp, segs, now, mag=()):
    out = []
    for s in segs:
        if s in mag:
            out += asm.add_mag(s, stamp, (1e-5 * s, 0, 0), now)
        out += asm.add_imu(s, stamp, (0.1 * s, 0, 0), (0, 0, 9.81), now)
    return out


def test_frames_complete_when_all_segments_arrived():
    asm = FrameAssembler(4, 100.0)
    out = _feed(asm, P, range(4), 0.0, mag=range(4))
    assert [f.stamp for f in out] == [P]           # first frame: all four
    assert out[0].present.all() and out[0].reason == 'complete'
    assert np.allclose(out[0].mag[:, 0], 1e-5 * np.arange(4))
    out = _feed(asm, 2 * P, range(3), 0.01, mag=range(4))
    assert out == []                               # segment 3 still expected
    out = _feed(asm, 2 * P, [3], 0.011, mag=[3])
    assert [f.stamp for f in out] == [2 * P]
    # the magnetometer period is known now: at 3P the frame waits for the mags too
    out = _feed(asm, 3 * P, range(4), 0.02)
    assert out == []
    for s in range(4):
        out += asm.add_mag(s, 3 * P, (0, 0, 0), 0.021)
    assert [f.stamp for f in out] == [3 * P] and out[0].reason == 'complete'
    assert np.isfinite(out[0].mag).all()


def test_missing_segment_is_flagged_by_a_newer_stamp_or_the_timeout():
    asm = FrameAssembler(3, 100.0, timeout=1.5, recent=3.0)
    _feed(asm, P, range(3), 0.0)
    # segment 2 skips stamp 2P but already delivers 3P: 2P cannot get it any more
    assert _feed(asm, 2 * P, [0, 1], 0.01) == []
    out = asm.add_imu(2, 3 * P, (0, 0, 0), (0, 0, 9.81), 0.02)
    assert [f.stamp for f in out] == [2 * P]
    assert out[0].present.tolist() == [True, True, False]
    assert np.isnan(out[0].gyr[2]).all()
    # segment 1 goes silent: the frame waits for the timeout, then is flagged
    assert _feed(asm, 3 * P, [0], 0.02) == []
    assert asm.poll(0.02 + 0.014) == []
    out = asm.poll(0.02 + 0.016)
    assert [f.stamp for f in out] == [3 * P] and out[0].reason == 'timeout'
    assert out[0].present.tolist() == [True, False, True]
    # after `recent` periods it is no longer waited for
    for k in range(4, 9):
        out = asm.poll(0.01 * k) + _feed(asm, k * P, [0, 2], 0.01 * k)   # the node's timer
    assert out and out[-1].stamp == 8 * P and out[-1].reason == 'complete'
    # late data for an emitted stamp is counted, not inserted
    assert asm.add_imu(1, 3 * P, (0, 0, 0), (0, 0, 9.81), 0.1) == []
    assert asm.late == 1


def test_slow_magnetometer_joins_the_next_frame_when_late():
    asm = FrameAssembler(2, 100.0)
    _feed(asm, P, range(2), 0.0, mag=range(2))
    out = _feed(asm, 2 * P, range(2), 0.01)        # no mag at 2P (period unknown)
    assert [f.stamp for f in out] == [2 * P] and np.isnan(out[0].mag).all()
    # a magnetometer sample with an older stamp arriving late joins the next frame
    asm.add_mag(0, 2 * P, (5e-5, 0, 0), 0.015)
    out = _feed(asm, 3 * P, range(2), 0.02)
    assert out == []             # its period is known now, so a 3P sample is waited for
    out = asm.poll(0.02 + 0.016)
    assert out[0].reason == 'timeout' and out[0].mag[0, 0] == 5e-5
    assert np.isnan(out[0].mag[1]).all()


def test_message_conversion_round_trip():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import Pose, PoseArray
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Imu, JointState
    from visualization_msgs.msg import Marker, MarkerArray
    ts = get_typestore(Stores.ROS2_JAZZY)
    imu = Imu()
    imu.header.stamp.sec, imu.header.stamp.nanosec = 17, 5
    imu.header.frame_id = 'f2p_imu'
    imu.orientation_covariance[0] = -1.0
    imu.angular_velocity.x = 0.25
    js = JointState(name=['a', 'b'], position=[1.0, -2.5])
    diag = DiagnosticArray(status=[DiagnosticStatus(level=b'\x02', name='n', message='m',
                                                    values=[KeyValue(key='k', value='v')])])
    mk = MarkerArray(markers=[Marker(type=Marker.LINE_LIST, id=3)])
    pa = PoseArray(poses=[Pose(), Pose()])
    pa.poses[1].orientation.w = 1.0
    for msg in (imu, js, diag, mk, pa):
        rb = to_rosbags(msg, ts)
        data = bytes(ts.serialize_cdr(rb, rb.__msgtype__))
        assert deserialize_message(data, type(msg)) == msg      # rclpy reads rosbags' CDR
        back = to_rclpy(ts.deserialize_cdr(data, rb.__msgtype__))
        assert back == msg
    assert to_rosbags(diag, ts).status[0].level == 2
    with pytest.raises(ConversionError):
        rclpy_class('handtrack_ros/msg/SubjectMeasurements')


def _same_poses(raw, msg):
    from rclpy.serialization import deserialize_message, serialize_message
    from handtrack_ros.nodes.rawmsg import parse_pose_array
    a, b = parse_pose_array(raw), parse_pose_array(serialize_message(msg))
    back = deserialize_message(raw, type(msg))
    return (a[0] == b[0] and a[1].tobytes() == b[1].tobytes()
            and back.header.frame_id == msg.header.frame_id and len(raw) == len(
                serialize_message(msg)))


def test_raw_messages_equal_the_object_route():
    """The serialised hot-path messages (nodes.rawmsg) hold the values (bit for bit) that
    rclpy serialises from the message objects (padding bytes aside: rclpy leaves them
    uninitialised), and the parsers read what rclpy serialised."""
    from rclpy.serialization import deserialize_message
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Imu, MagneticField
    from handtrack_ros.core.model import load_subject
    from handtrack_ros.core.pipeline import HandTracker
    from handtrack_ros.nodes.fusion_node import (fill_pose_array, pose_array_template,
                                                  pose_array_values)
    from handtrack_ros.nodes.rawmsg import parse_imu, parse_mag, parse_pose_array
    from handtrack_ros.nodes.solver_node import (TrackOutputs, pose_values_to_quats,
                                                  poses_to_quats)
    from handtrack_ros.tools.bench_core import bench_input
    for frame in ('f2p_imu', '', 'x', 'abcdefgh'):        # every frame_id padding
        m = Imu()
        m.header.frame_id = frame
        m.header.stamp.sec, m.header.stamp.nanosec = 1234, 567
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = 0.1, -0.2, 3e-7
        m.linear_acceleration.x, m.linear_acceleration.z = -9.81, 1e300
        m.orientation.w = 1.0
        st, g, a = parse_imu(serialize_message(m))
        assert st == 1234_000_000_567 and g == (0.1, -0.2, 3e-7) and a == (-9.81, 0.0, 1e300)
        mm = MagneticField()
        mm.header.frame_id = frame
        mm.header.stamp.sec = 9
        mm.magnetic_field.y = 2e-5
        assert parse_mag(serialize_message(mm)) == (9_000_000_000, (0.0, 2e-5, 0.0))
    model = load_subject()
    imu = bench_input(0.1)
    tr = HandTracker(model, imu.rate, mag_rate=imu.mag_rate)
    out = TrackOutputs(model)
    tmpl = pose_array_template('enu', 17)
    checked = hidden = 0
    for i, k in enumerate(range(0, len(imu), 37)):
        # every 37th sample, given to the fusion as consecutive ones (a gap in its time
        # stamps would re-initialise every segment)
        q6, q9, q3, _, ev = tr.fusion.update(i / imu.rate, imu.gyr[k], imu.acc[k],
                                             imu.mag[k], imu.present[k])
        if ev is not None:
            tr.solver.on_initial_pose(ev, q6, q9, q3)
        q6 = q6.copy()
        q6[5] = np.nan                                   # a missing segment
        if k % 2:
            q9 = q9.copy()
            q9[5] = np.nan                               # and for B every other frame
        st = int(imu.t[k] * 1e9) + 1
        msg = PoseArray()
        msg.header.frame_id = 'enu'
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(st, 1_000_000_000)
        msg.poses = tmpl.decode(tmpl.encode(0, np.zeros(17 * 7))).poses
        fill_pose_array(msg, q6)
        raw = tmpl.encode(st, pose_array_values(q6))
        assert _same_poses(raw, msg)
        st2, vals = parse_pose_array(raw)
        assert st2 == st
        np.testing.assert_array_equal(pose_values_to_quats(vals), poses_to_quats(msg))
        for r in (tr.solver.update(q6, q9, 'M2'), tr.solver.update(q6, q9, 'B')):
            stamp = msg.header.stamp
            assert _same_poses(out.fingertips_raw(st, r), out.fingertips(stamp, r))
            js = out.joint_states(stamp, r)
            back = deserialize_message(out.joint_states_raw(st, r), type(js))
            assert list(back.name) == list(js.name) and back.header == js.header
            assert np.array(back.position).tobytes() == np.array(js.position).tobytes()
            assert len(back.velocity) == len(back.effort) == 0
            if bool(r.aligned):
                checked += 1
                mk = out.markers(stamp, r)
                back = deserialize_message(out.markers_raw(st, r), type(mk))
                assert back == mk
                bones, tips = back.markers
                # fixed layout: every bone and tip, the invalid ones transparent
                assert len(bones.points) == len(bones.colors) == 42
                assert len(tips.points) == len(tips.colors) == 5
                alpha = np.array([c.a for c in bones.colors])
                pts = np.array([(p.x, p.y, p.z) for p in bones.points])
                assert np.isfinite(pts).all()
                # an invalid finger (F2: its segment made missing above) is hidden
                assert r.valid[[0, 2, 3, 4]].all()
                hidden += int(not r.valid[1])
                per_bone = alpha.reshape(-1, 2)
                assert (per_bone[:, 0] == per_bone[:, 1]).all()
                np.testing.assert_array_equal(per_bone[1:, 0].reshape(5, 4) == 1,
                                              np.repeat(r.valid[:, None], 4, 1))
                assert np.abs(pts[alpha == 1]).max() > 0.05 and not pts[alpha == 0].any()
                tip_alpha = np.array([c.a for c in tips.colors])
                np.testing.assert_array_equal(tip_alpha == 1, r.valid)
    assert checked > 10 and 0 < hidden < checked


def test_method_parameter_change_is_validated():
    """The solver's and composed node's `method` parameter: known values (any case) pass,
    unknown values and non-strings are rejected with a reason naming the known ones."""
    from types import SimpleNamespace as P

    from handtrack_ros.core.pipeline import METHODS
    from handtrack_ros.nodes.runtime import method_change
    assert method_change([P(name='method', value='m3')], METHODS) == ('M3', None)
    assert method_change([P(name='marker_rate', value=3.0)], METHODS) == (None, None)
    new, reason = method_change([P(name='method', value='M4')], METHODS)
    assert new is None and 'B, M1, M2, M3' in reason and "'M4'" in reason
    new, reason = method_change([P(name='method', value=2)], METHODS)
    assert new is None and reason


def test_map_stamps_counts_frames_through_clock_drift_and_losses():
    """The latency benchmark maps fingertip stamps back to the frames sent: exact even when
    the driver's clock fit wanders by +-0.6 ms against the send clock over the session (a
    count from the first stamp is then off by one in places), with frames lost, and in
    the order given."""
    from handtrack_ros.tools.live_chain import map_stamps
    rate = 1000.0
    n = 8000
    k = np.arange(n)
    send = 1_000_000_000 + k * 1_000_000                               # wall ns per frame
    wander = 0.6e6 * np.sin(2 * np.pi * k / 4000.0)
    stamps = (send + 150_000 + wander).astype(np.int64)
    lost = np.array([5, 2041, 2042, 6041, 7000])
    keep = np.setdiff1d(np.arange(40, n), lost)
    naive = np.rint((stamps[keep] - stamps[keep][0]) * 1e-6).astype(int) + 40
    assert (naive != keep).any()                # what the gap count is there for
    np.testing.assert_array_equal(map_stamps(stamps[keep], send, rate), keep)
    perm = np.random.default_rng(1).permutation(len(keep))
    np.testing.assert_array_equal(map_stamps(stamps[keep][perm], send, rate), keep[perm])
