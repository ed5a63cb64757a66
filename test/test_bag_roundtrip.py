"""Session -> rosbag2 (mcap and sqlite3) -> Session gives identical arrays and metadata."""
from __future__ import annotations

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores

from bag_sessions import ABSENT, DROPOUT, make_session, same_array, START_NS
from handtrack_ros.core.model import DOF_NAMES, SEG_INDEX, SEGMENTS, subject_from_dict
from handtrack_ros.io import (BagExistsError, quantise_time, read_session, typestore,
                              write_session)
from handtrack_ros.io.bag import imu_topic, mag_topic, SESSION_TOPICS, TRUTH_TOPICS

IMU_FIELDS = ('t', 'gyr', 'acc', 'mag', 'present')
TRUTH_FIELDS = ('seg_quat', 'seg_pos', 'fingertips', 'contacts', 'joint_angles', 'wcs_quat',
                'wcs_pos')


@pytest.fixture(scope='module')
def session():
    return make_session()


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_round_trip_identical(session, tmp_path, storage):
    path = write_session(session, tmp_path / 'bag', storage=storage)
    back = read_session(path)
    for name in IMU_FIELDS:
        assert same_array(getattr(session.imu, name), getattr(back.imu, name)), name
        assert getattr(back.imu, name).dtype == getattr(session.imu, name).dtype, name
    # NaN pattern of the 50 Hz magnetometer: NaN exactly on odd rows of present cells
    assert np.isnan(back.imu.mag[1::2][session.imu.present[1::2]]).all()
    assert np.isfinite(back.imu.mag[0::2]).all()
    for name in TRUTH_FIELDS:
        assert same_array(getattr(session.truth, name), getattr(back.truth, name)), name
    assert back.subject == session.subject
    assert (subject_from_dict(back.subject).to_dict()
            == subject_from_dict(session.subject).to_dict())
    assert back.initial_pose == session.initial_pose
    assert back.annotations == session.annotations
    extra = set(back.meta) - set(session.meta)
    assert extra == {'warnings', 'bag_report'}
    assert {k: back.meta[k] for k in session.meta} == session.meta
    assert back.meta['warnings'] == []
    assert back.meta['bag_report']['storage'] == storage


def test_absent_and_dropout_segments_round_trip(session, tmp_path):
    back = read_session(write_session(session, tmp_path / 'bag'))
    for seg in ABSENT:
        assert not back.imu.present[:, SEG_INDEX[seg]].any()
        assert not back.imu.gyr[:, SEG_INDEX[seg]].any()
    seg, a, b = DROPOUT
    assert not back.imu.present[a:b, SEG_INDEX[seg]].any()
    assert back.imu.present[b:, SEG_INDEX[seg]].all()
    assert not np.isnan(back.imu.gyr).any() and not np.isnan(back.imu.acc).any()


def test_valid_rosbag2_directory_with_expected_topics(session, tmp_path):
    path = write_session(session, tmp_path / 'bag')
    assert (path / 'metadata.yaml').is_file()
    assert (path / 'bag.mcap').is_file()
    with Reader(path) as reader:
        topics = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        assert reader.start_time == START_NS
    present = session.imu.present
    mag_ok = present & np.isfinite(session.imu.mag).all(axis=2)
    for j, seg in enumerate(SEGMENTS):
        if seg in ABSENT:
            assert imu_topic(seg) not in topics and mag_topic(seg) not in topics
            continue
        assert topics[imu_topic(seg)] == ('sensor_msgs/msg/Imu', int(present[:, j].sum()))
        assert topics[mag_topic(seg)] == ('sensor_msgs/msg/MagneticField',
                                          int(mag_ok[:, j].sum()))
    assert imu_topic('F2p') == 'f2p/imu/data_raw'
    for topic in SESSION_TOPICS.values():
        assert topics[topic][1] == 1
    assert topics[TRUTH_TOPICS['segment_poses']] == ('geometry_msgs/msg/PoseArray',
                                                     len(session.imu))
    assert topics[TRUTH_TOPICS['joint_states']][0] == 'sensor_msgs/msg/JointState'
    assert topics[TRUTH_TOPICS['wcs_pose']][0] == 'geometry_msgs/msg/PoseStamped'


def test_anyreader_decodes_without_registration(session, tmp_path):
    """The definitions are embedded: AnyReader (which only knows what the bag tells it)
    decodes the custom session types and the streams as rosbags would encode them."""
    path = write_session(session, tmp_path / 'bag')
    j = SEG_INDEX['F2p']
    typestore()   # registered in this process, but only in our own typestore:
    assert 'handtrack_ros/msg/SessionInfo' not in get_typestore(Stores.ROS2_JAZZY).types
    with AnyReader([path]) as reader:
        by_topic = {c.topic: c for c in reader.connections}
        msgs = {}
        for conn, stamp, raw in reader.messages(connections=[by_topic[t] for t in (
                *SESSION_TOPICS.values(), 'f2p/imu/data_raw', 'f2p/imu/mag',
                'truth/segment_poses', 'truth/joint_states')]):
            msg = reader.deserialize(raw, conn.msgtype)
            msgs.setdefault(conn.topic, []).append((stamp, msg))
    info = msgs['session/info'][0][1]
    assert info.name == 'synthetic' and info.experiment == 'A-F2' and info.seed == 1
    assert info.start_time_ns == START_NS
    subj = msgs['session/subject'][0][1]
    assert subj.side == 'left' and list(subj.fingers) == ['F1', 'F2', 'F3', 'F4', 'F5']
    assert subj.finger_length[2] == session.subject['finger_length']['F3']
    layout = msgs['session/layout'][0][1]
    assert list(layout.segments) == list(SEGMENTS)
    assert [bool(v) for v in layout.present] == [s not in ABSENT for s in SEGMENTS]
    assert layout.rate == pytest.approx(100.0) and layout.mag_rate == pytest.approx(50.0)
    ann = msgs['session/annotations'][0][1].annotations
    assert [a.kind for a in ann] == ['P1', 'P4'] and ann[1].distance == 0.012
    assert msgs['session/initial_pose'][0][1].known
    imu = msgs['f2p/imu/data_raw']
    stamp, m = imu[7]
    assert m.header.frame_id == 'f2p_imu'
    assert stamp == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == START_NS + 70_000_000
    assert m.orientation_covariance[0] == -1.0
    assert (m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w) == (0, 0, 0, 0)
    g = m.angular_velocity
    a = m.linear_acceleration
    assert [g.x, g.y, g.z] == session.imu.gyr[7, j].tolist()
    assert [a.x, a.y, a.z] == session.imu.acc[7, j].tolist()
    _, mm = msgs['f2p/imu/mag'][3]
    f = mm.magnetic_field
    assert [f.x, f.y, f.z] == session.imu.mag[6, j].tolist()   # mag rows 0, 2, 4, 6, ...
    poses = msgs['truth/segment_poses'][5][1]
    assert poses.header.frame_id == 'wcs' and len(poses.poses) == len(SEGMENTS)
    q = poses.poses[j].orientation
    assert [q.w, q.x, q.y, q.z] == session.truth.seg_quat[5, j].tolist()   # ROS order x,y,z,w
    js = msgs['truth/joint_states'][5][1]
    assert list(js.name) == list(DOF_NAMES)
    assert js.position.tolist() == session.truth.joint_angles[5].tolist()


def test_fast_encoding_matches_rosbags_serializer(tmp_path):
    """The bulk numpy encoder writes the same bytes as typestore.serialize_cdr."""
    from handtrack_ros.io.msgs import layouts
    ts = typestore()
    lay = layouts()['f1d/imu/data_raw']
    rows = lay.encode(np.array([5_000_000_123]), gyr=np.array([[1.0, -2.0, 3.5]]),
                      acc=np.array([[0.1, 9.81, -0.2]]))
    msg = ts.deserialize_cdr(rows[0].tobytes(), 'sensor_msgs/msg/Imu')
    assert bytes(ts.serialize_cdr(msg, 'sensor_msgs/msg/Imu')) == rows[0].tobytes()
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (5, 123)


def test_time_not_on_ns_grid_round_trips_within_half_ns(tmp_path):
    t = np.arange(150) * 0.01 + 1e-3 / 3.0
    s = make_session(n=150, t=t, truth=False)
    back = read_session(write_session(s, tmp_path / 'bag'))
    assert np.max(np.abs(back.imu.t - t)) <= 0.5e-9
    assert same_array(back.imu.t, quantise_time(t))
    assert same_array(back.imu.gyr, s.imu.gyr)


def test_optional_parts_absent(tmp_path):
    s = make_session(n=50, truth=False)
    s.initial_pose = None
    s.annotations = []
    s.meta = {}
    back = read_session(write_session(s, tmp_path / 'bag', storage='sqlite3'))
    assert back.truth is None
    assert back.initial_pose is None
    assert back.annotations == []
    assert back.meta['start_time_ns'] == 0
    assert set(back.meta) == {'start_time_ns', 'warnings', 'bag_report'}
    assert same_array(back.imu.t, s.imu.t)


def test_overwrite(session, tmp_path):
    path = write_session(session, tmp_path / 'bag')
    with pytest.raises(BagExistsError, match='exists'):
        write_session(session, path)
    s2 = make_session(n=30, seed=5, truth=False)
    write_session(s2, path, overwrite=True)
    assert len(read_session(path).imu) == 30
    other = tmp_path / 'notes'
    other.mkdir()
    (other / 'keep.txt').write_text('x')
    with pytest.raises(BagExistsError, match='not a rosbag2 directory'):
        write_session(session, other, overwrite=True)
    assert (other / 'keep.txt').exists()


def test_subject_is_validated_before_writing(session, tmp_path):
    from handtrack_ros.core.model import SubjectError
    bad = make_session(n=20, truth=False)
    bad.subject = dict(bad.subject, palm_lenght=0.1)
    with pytest.raises(SubjectError, match='palm_lenght'):
        write_session(bad, tmp_path / 'bag')
    assert not (tmp_path / 'bag').exists()


def test_bulk_mcap_path_equals_message_by_message(session, tmp_path, monkeypatch):
    """The indexed-MCAP bulk reader gives the same session as rosbags' message iterator."""
    from handtrack_ros.io import bag as bagmod
    path = write_session(session, tmp_path / 'bag')
    used = []
    real = bagmod.read_topics

    def spy(storages, topics, *args):
        used.append(len(topics))
        return real(storages, topics, *args)

    monkeypatch.setattr(bagmod, 'read_topics', spy)
    fast = read_session(path)
    assert used and used[0] > 30

    def unavailable(*args):
        raise bagmod.FastPathUnavailable('test: message by message')

    monkeypatch.setattr(bagmod, 'read_topics', unavailable)
    slow = read_session(path)
    for name in IMU_FIELDS:
        assert same_array(getattr(fast.imu, name), getattr(slow.imu, name)), name
    for name in TRUTH_FIELDS:
        assert same_array(getattr(fast.truth, name), getattr(slow.truth, name)), name
    assert fast.meta == slow.meta


def test_decoder_handles_mixed_frames_and_falls_back():
    """Messages of one topic with other frame_ids (other lengths, other fixed bytes) decode
    exactly as rosbags decodes them, in their original order."""
    from handtrack_ros.io.msgs import layouts
    ts = typestore()
    lay = layouts()['hand/imu/data_raw']
    rng = np.random.default_rng(0)
    blobs, want = [], []
    for i, frame in enumerate(['hand_imu', 'x', 'hand_imu', 'hand_imv', 'a_much_longer_frame']):
        rows = lay.encode(np.array([10**9 + i]), gyr=rng.normal(size=(1, 3)),
                          acc=rng.normal(size=(1, 3)))
        msg = ts.deserialize_cdr(rows[0].tobytes(), 'sensor_msgs/msg/Imu')
        msg.header.frame_id = frame
        blobs.append(bytes(ts.serialize_cdr(msg, 'sensor_msgs/msg/Imu')))
        want.append(msg.angular_velocity.x)
    stamps, vals = lay.decode(blobs)
    assert stamps.tolist() == [10**9 + i for i in range(5)]
    assert lay.column(vals, 'gyr')[:, 0].tolist() == want


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_optical_reference_round_trip(tmp_path, storage):
    """Setting 1's optical reference (own clock and frame) travels in the bag."""
    from handtrack_ros.core.session import OpticalReference
    from handtrack_ros.io import read_session, write_session
    rng = np.random.default_rng(5)
    s = make_session(n=120)
    m = 90
    markers = rng.normal(size=(m, 3, 3))
    markers[10, 1] = np.nan                      # a marker not seen
    s.optical = OpticalReference(t=np.arange(m) / 100.0 - 0.37, markers=markers,
                                 fixture=rng.normal(size=(3, 3)),
                                 wrist_calibration=rng.normal(size=(40, 3)))
    p = write_session(s, tmp_path / 'opt', storage=storage)
    back = read_session(p)
    o, b = s.optical, back.optical
    assert b is not None
    np.testing.assert_array_equal(b.t, o.t)
    np.testing.assert_array_equal(b.markers, o.markers)
    np.testing.assert_array_equal(b.fixture, o.fixture)
    np.testing.assert_array_equal(b.wrist_calibration, o.wrist_calibration)
    assert b.fixture_frame == o.fixture_frame
    s.optical = None
    assert read_session(write_session(s, tmp_path / 'noopt', storage=storage)).optical is None


def test_replay_reader_equals_rosbags_iterator(session, tmp_path):
    """The package's own MCAP replay path (every chunk checked against its CRC-32) yields
    exactly the messages, times and order of rosbags' message iterator."""
    from handtrack_ros.io import BagMessages
    from handtrack_ros.io.mcap_fast import iter_messages
    path = write_session(session, tmp_path / 'bag')
    with Reader(path) as r:
        want = [(c.topic, t, bytes(d)) for c, t, d in r.messages()]
    topics = {t for t, _, _ in want}
    own = [(t, s, bytes(d)) for t, s, d in iter_messages(path / 'bag.mcap', topics)]
    assert len(want) > 1000 and own == want
    with BagMessages(path) as bag:
        assert [(t, s, bytes(d)) for t, s, d in bag.messages()] == want
        assert not bag.warnings
        # the offered QoS written with the session topics reads back as transient local
        assert bag.latched('session/info') and not bag.latched(imu_topic('F2p'))


def test_written_mcap_reads_with_the_mcap_library(session, tmp_path):
    """The MCAP records the package writes itself are valid for an independent reader (the
    ``mcap`` library, CRCs checked): summary, statistics, chunk indexes and messages."""
    import mcap.reader as reader_mod             # a test dependency (setup.py extra 'test')
    path = write_session(session, tmp_path / 'bag')
    with Reader(path) as r:
        want = sorted((c.topic, t, bytes(d)) for c, t, d in r.messages())
    with open(path / 'bag.mcap', 'rb') as fh:
        reader = reader_mod.make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        assert reader.get_header().profile == 'ros2'
        assert summary.statistics.message_count == len(want)
        assert len(summary.chunk_indexes) >= 2
        got = sorted((ch.topic, m.log_time, bytes(m.data))
                     for _, ch, m in reader.iter_messages())
        assert [m.name for m in reader.iter_metadata()] == ['rosbag2']
    assert got == want
