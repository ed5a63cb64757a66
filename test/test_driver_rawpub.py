"""imu_driver's serialised messages (nodes/rawmsg.RawSampleMessages) against the object
route (driver/messages.MessageBuilder + rclpy's serialisation), and the timing log."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu, MagneticField

from handtrack_ros.driver.messages import MessageBuilder
from handtrack_ros.driver.stream import Sample
from handtrack_ros.nodes.rawmsg import parse_imu, parse_mag, RawSampleMessages
from handtrack_ros.nodes.timing_log import TimingLog


def _sample(rng, stamp_ns: int, present, mag_present) -> Sample:
    return Sample(seq=1, t_us=0, stamp_ns=stamp_ns, present=np.asarray(present, bool),
                  mag_present=np.asarray(mag_present, bool),
                  gyr=rng.normal(size=(17, 3)), acc=rng.normal(scale=9.8, size=(17, 3)),
                  mag=rng.normal(scale=5e-5, size=(17, 3)))


def _floats(m) -> bytes:
    """Every float64 of an Imu or MagneticField, as bytes (NaN and -0.0 compared too)."""
    if isinstance(m, Imu):
        o, w, a = m.orientation, m.angular_velocity, m.linear_acceleration
        vals = [o.x, o.y, o.z, o.w, *m.orientation_covariance, w.x, w.y, w.z,
                *m.angular_velocity_covariance, a.x, a.y, a.z,
                *m.linear_acceleration_covariance]
    else:
        f = m.magnetic_field
        vals = [f.x, f.y, f.z, *m.magnetic_field_covariance]
    return np.array(vals, dtype=np.float64).tobytes()


def _same(a, b) -> bool:
    """Same header and the same float64 values bit for bit (rclpy leaves CDR padding
    bytes uninitialised, so the serialised bytes themselves are not compared)."""
    return a.header == b.header and _floats(a) == _floats(b)


@pytest.mark.parametrize('prefix', ['', 'left/', 'abc/'])
def test_raw_driver_messages_equal_the_object_route(prefix):
    rng = np.random.default_rng(3)
    builder = MessageBuilder(1.2e-5, 4e-4, 4e-14, prefix)
    raw = RawSampleMessages(MessageBuilder(1.2e-5, 4e-4, 4e-14, prefix))
    present = np.ones(17, bool)
    present[[3, 9]] = False
    mag_present = present.copy()
    mag_present[[0, 16]] = False
    cases = [(present, mag_present, True), (present, mag_present, False),
             (np.ones(17, bool), np.zeros(17, bool), True)]
    for k, (pres, mpres, with_mag) in enumerate(cases):
        s = _sample(rng, 1_734_000_000_123_456_789 + k * 10_000_000, pres, mpres)
        s.gyr[1] = (np.nan, -0.0, 1e300)               # values pass through bit for bit
        objs = builder.build(s, with_mag)
        imu_b, mag_b = raw.encode(s, with_mag)
        assert [i for i, _ in imu_b] == [i for i, _ in objs[0]] == list(np.flatnonzero(pres))
        assert [i for i, _ in mag_b] == [i for i, _ in objs[1]]
        assert len(mag_b) == (int(mpres.sum()) if with_mag else 0)
        for (i, b), (_, m) in zip(imu_b, objs[0]):
            back = deserialize_message(b, Imu)
            assert _same(back, m), i
            fid = back.header.frame_id
            assert fid.startswith(prefix) and fid.endswith('_imu')
            st, g, a = parse_imu(b)
            assert st == s.stamp_ns
            assert np.array(g).tobytes() == s.gyr[i].tobytes()
            assert np.array(a).tobytes() == s.acc[i].tobytes()
        for (i, b), (_, m) in zip(mag_b, objs[1]):
            assert _same(deserialize_message(b, MagneticField), m)
            st, v = parse_mag(b)
            assert st == s.stamp_ns and np.array(v).tobytes() == s.mag[i].tobytes()


def test_raw_driver_messages_follow_a_covariance_change():
    rng = np.random.default_rng(4)
    builder = MessageBuilder(1e-5, 1e-4, 1e-14)
    raw = RawSampleMessages(builder)
    s = _sample(rng, 5_000_000_000, np.ones(17, bool), np.ones(17, bool))
    builder.set_covariances(2e-5, 3e-4, 5e-14)
    raw.refresh()
    imu_b, mag_b = raw.encode(s)
    m = deserialize_message(imu_b[4][1], Imu)
    assert m.angular_velocity_covariance[0] == 2e-5
    assert m.linear_acceleration_covariance[8] == 3e-4
    assert deserialize_message(mag_b[4][1], MagneticField).magnetic_field_covariance[4] == 5e-14
    assert m.orientation_covariance[0] == -1.0


def test_timing_log_keeps_rows_and_counts_overflow(tmp_path):
    off = TimingLog('', 3)
    assert not off.enabled and len(off.rows) == 0
    off.save()                                       # disabled: writes nothing
    path = tmp_path / 't.npy'
    tl = TimingLog(str(path), 3, capacity=2)
    tl.add(1, 2, 3)
    tl.add(4, 5, 6)
    tl.add(7, 8, 9)
    assert tl.overflow == 1
    tl.save()
    np.testing.assert_array_equal(np.load(path), [[1, 2, 3], [4, 5, 6]])


def test_timing_log_unwritable_file_is_logged_not_raised(tmp_path):
    """At a node's shutdown a timing log that cannot be written is one error line on the
    node's logger; the shutdown goes on."""
    class Logger:
        def __init__(self):
            self.lines = []

        def error(self, text):
            self.lines.append(text)

    log = Logger()
    tl = TimingLog(str(tmp_path / 'missing_dir' / 't.npy'), 2, capacity=4)
    tl.add(1, 2)
    tl.save_logged(log)
    assert len(log.lines) == 1 and 'missing_dir' in log.lines[0]
    ok = TimingLog(str(tmp_path / 'ok.npy'), 2, capacity=4)
    ok.add(3, 4)
    ok.save_logged(log)
    assert len(log.lines) == 1
    np.testing.assert_array_equal(np.load(tmp_path / 'ok.npy'), [[3, 4]])
