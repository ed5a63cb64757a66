"""Recordings under faults: a killed recorder, damaged MCAP chunks, bad bag inputs of every
kind for every command-line tool, bag-named message types, overwrite of foreign folders.

The crash test is real DDS (domains 65 and 66): a publisher in this process, the
``bag_record`` node in its own process, SIGKILL after a known time.
"""
from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from bag_sessions import make_session, same_array, SUBJECT_YAML
from handtrack_ros.core.model import SEG_INDEX
from handtrack_ros.io import (BagExistsError, BagMessages, read_session, write_session)
from handtrack_ros.tools.live_chain import LiveChain, ros_env

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable

CRASH_SEGMENTS = ('forearm', 'hand', 'F1p', 'F2p', 'F3p', 'F5d')
CRASH_RATE = 100.0            # Hz per segment
CRASH_AFTER = 2.5             # s of publishing before the recorder is killed
MAX_LOST = 1.5                # s of data a killed recording may lose
T0_NS = 1_750_000_000_000_000_000


class _Publisher:
    """Raw IMU topics from this process: message k of segment j carries gyr (k, j, 0.25)
    and stamp T0 + k / rate."""

    def __init__(self, domain: int) -> None:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        import rclpy
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Imu
        self._rclpy = rclpy
        self.Imu = Imu
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('crash_test_publisher', namespace='/hand',
                                      context=self.context)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.pubs = [self.node.create_publisher(Imu, f'{s.lower()}/imu/data_raw', qos)
                     for s in CRASH_SEGMENTS]
        self.sent_at: list[float] = []      # wall time (time.time()) of tick k

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.pubs)

    def tick(self, k: int) -> None:
        stamp = T0_NS + int(round(k * 1e9 / CRASH_RATE))
        for j, pub in enumerate(self.pubs):
            m = self.Imu()
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            m.header.frame_id = CRASH_SEGMENTS[j].lower()
            m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = \
                float(k), float(j), 0.25
            m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = \
                0.0, 0.0, 9.81
            pub.publish(m)
        self.sent_at.append(time.time())

    def close(self) -> None:
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_killed_recorder_keeps_all_but_the_last_second(tmp_path, storage):
    domain = 65 if storage == 'mcap' else 66
    out = tmp_path / 'rec'
    pub = _Publisher(domain)
    try:
        with LiveChain(domain, tmp_path / 'logs') as chain:
            proc = chain.start('bag_record', [PY, '-m', 'handtrack_ros.nodes.bag_record',
                                              str(out), '--storage', storage,
                                              '--namespace', '/hand'])
            end = time.monotonic() + 30.0
            while not pub.matched() and time.monotonic() < end and proc.poll() is None:
                time.sleep(0.05)
            assert pub.matched(), chain.log('bag_record')
            time.sleep(0.5)
            start = time.monotonic()
            k = 0
            while True:
                due = start + k / CRASH_RATE
                now = time.monotonic()
                if now < due:
                    time.sleep(due - now)
                if now - start >= CRASH_AFTER:
                    break
                pub.tick(k)
                k += 1
            killed_at = time.time()
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
            assert proc.returncode == -signal.SIGKILL
    finally:
        pub.close()
    published = k
    assert not (out / 'metadata.yaml').exists()      # the recorder never closed the bag

    # every topic in the bag in log-time order, each message's stamp once and increasing
    with BagMessages(out) as bag:
        per_topic: dict[str, list[int]] = {}
        for topic, _, data in bag.messages():
            per_topic.setdefault(topic, []).append(bytes(data))
    s = read_session(out, subject=SUBJECT_YAML)
    kept = []
    for j, seg in enumerate(CRASH_SEGMENTS):
        col = SEG_INDEX[seg]
        rows = np.flatnonzero(s.imu.present[:, col])
        ks = s.imu.gyr[rows, col, 0]
        n = len(ks)
        kept.append(n)
        # a prefix of what was published, in order, unchanged
        assert same_array(ks, np.arange(n, dtype=float)), seg
        assert np.all(s.imu.gyr[rows, col, 1] == j) and np.all(s.imu.gyr[rows, col, 2] == 0.25)
        assert np.all(s.imu.acc[rows, col] == [0.0, 0.0, 9.81])
        assert len(per_topic[f'/hand/{seg.lower()}/imu/data_raw']) == n
    np.testing.assert_array_equal(s.imu.t, np.arange(len(s.imu)) / CRASH_RATE)
    first_lost = min(kept)
    lost_s = killed_at - pub.sent_at[first_lost] if first_lost < published else 0.0
    print(f'\n{storage}: published {published} x {len(CRASH_SEGMENTS)} messages in '
          f'{CRASH_AFTER} s, recovered {sum(kept)} ({min(kept)}..{max(kept)} per topic), '
          f'lost the last {lost_s:.3f} s')
    assert first_lost > 0
    assert lost_s <= MAX_LOST, (published, kept, lost_s)
    assert any('not closed' in w or 'damaged' in w or 'no metadata.yaml' in w
               for w in s.meta['warnings'])
