"""sensor_msgs for driver samples, built without a node (used by the node and by a
composed pipeline). Needs only the message packages, not rclpy.

REP 145: ``sensor_msgs/Imu`` on ``<seg>/imu/data_raw`` carries what the IMU measured,
calibrated, in its own frame ``<seg>_imu``; it has no orientation, so
``orientation_covariance[0] = -1``. ``sensor_msgs/MagneticField`` on ``<seg>/imu/mag``
is in tesla. Segment names in topics and frames are the lower-case SEGMENTS entries.
"""
from __future__ import annotations

import numpy as np

from ..core.model import SEGMENTS
from .stream import Sample

__all__ = ['segment_key', 'imu_topic', 'mag_topic', 'frame_id', 'diag_covariance',
           'MessageBuilder']


def segment_key(seg: str) -> str:
    """'F2p' -> 'f2p' (topic/frame form of a segment name)."""
    return seg.lower()


def imu_topic(seg: str) -> str:
    return f'{segment_key(seg)}/imu/data_raw'


def mag_topic(seg: str) -> str:
    return f'{segment_key(seg)}/imu/mag'


def frame_id(seg: str, prefix: str = '') -> str:
    """The IMU frame of a segment, e.g. 'f2p_imu' (with ``prefix`` 'left/': 'left/f2p_imu')."""
    return f'{prefix}{segment_key(seg)}_imu'


def diag_covariance(variance: float) -> np.ndarray:
    """Row-major 3x3 covariance with ``variance`` on the diagonal, as a float64 (9,)."""
    return (np.eye(3) * float(variance)).reshape(9)


class MessageBuilder:
    """Holds one Imu and one MagneticField message per segment and fills them from a
    :class:`~handtrack_ros.driver.stream.Sample` (a message is serialised by ``publish``,
    so reusing the objects is safe and keeps the hot path cheap)."""

    def __init__(self, gyr_variance: float = 0.0, acc_variance: float = 0.0,
                 mag_variance: float = 0.0, frame_prefix: str = '') -> None:
        from sensor_msgs.msg import Imu, MagneticField
        self.imu = []
        self.mag = []
        orient_cov = np.zeros(9)
        orient_cov[0] = -1.0
        for seg in SEGMENTS:
            m = Imu()
            m.header.frame_id = frame_id(seg, frame_prefix)
            m.orientation.w = 1.0        # unused (covariance[0] = -1), but a valid value
            m.orientation_covariance = orient_cov
            self.imu.append(m)
            f = MagneticField()
            f.header.frame_id = frame_id(seg, frame_prefix)
            self.mag.append(f)
        self.set_covariances(gyr_variance, acc_variance, mag_variance)

    def set_covariances(self, gyr_variance: float, acc_variance: float,
                        mag_variance: float) -> None:
        g, a, m = (diag_covariance(v) for v in (gyr_variance, acc_variance, mag_variance))
        for msg in self.imu:
            msg.angular_velocity_covariance = g
            msg.linear_acceleration_covariance = a
        for msg in self.mag:
            msg.magnetic_field_covariance = m

    def build(self, sample: Sample, with_mag: bool = True) -> tuple[list, list]:
        """``([(index, Imu), ...], [(index, MagneticField), ...])`` for the present IMUs
        (and those with a magnetometer sample). The messages are the builder's own
        objects: publish them before the next call."""
        sec, nsec = divmod(int(sample.stamp_ns), 1_000_000_000)
        gyr = sample.gyr.tolist()
        acc = sample.acc.tolist()
        imu_out = []
        for i in np.flatnonzero(sample.present).tolist():
            m = self.imu[i]
            st = m.header.stamp
            st.sec = sec
            st.nanosec = nsec
            v = m.angular_velocity
            v.x, v.y, v.z = gyr[i]
            v = m.linear_acceleration
            v.x, v.y, v.z = acc[i]
            imu_out.append((i, m))
        mag_out = []
        if with_mag and sample.mag_present.any():
            mag = sample.mag.tolist()
            for i in np.flatnonzero(sample.mag_present).tolist():
                m = self.mag[i]
                st = m.header.stamp
                st.sec = sec
                st.nanosec = nsec
                v = m.magnetic_field
                v.x, v.y, v.z = mag[i]
                mag_out.append((i, m))
        return imu_out, mag_out
