"""bag_play -> DDS -> bag_record round trip, each its own process, and /clock."""
from __future__ import annotations

import os
import sys
import time

import numpy as np
import pytest

from handtrack_ros.core.model import default_subject_path
from handtrack_ros.io.bag import read_session, write_session
from handtrack_ros.tools.live_chain import ChainRecorder, LiveChain
from handtrack_ros.tools.synthetic import synthetic_session


@pytest.mark.parametrize('mode,rate', [('raw', 2.0), ('convert', 1.0)])
def test_play_record_round_trip(tmp_path, mode, rate):
    domain = 30 + os.getpid() % 4 + (4 if mode == 'convert' else 0)
    session = synthetic_session(3.0, 100.0, rest=1.0, seed=5, mag_every=2)
    session.meta['start_time_ns'] = 1_700_000_000_000_000_000
    src = write_session(session, tmp_path / 'src_bag')
    out = tmp_path / 'recorded'
    rec = None
    clock = []
    with LiveChain(domain, tmp_path / 'logs') as chain:
        try:
            rec = ChainRecorder(domain, raw=False, raw_stamps=False)
            from rosgraph_msgs.msg import Clock
            rec.node.create_subscription(
                Clock, '/clock',
                lambda m: clock.append((m.clock.sec * 1_000_000_000 + m.clock.nanosec,
                                        time.monotonic())), 100)
            chain.start('bag_record', [sys.executable, '-m', 'handtrack_ros.nodes.bag_record',
                                       str(out), '--namespace', '/hand'] +
                        (['--convert'] if mode == 'convert' else []))
            assert rec.wait_graph({'forearm/imu/data_raw': (0, 1), 'f5d/imu/mag': (0, 1)})
            chain.start('bag_play', [sys.executable, '-m', 'handtrack_ros.nodes.bag_play',
                                     str(src), '--rate', str(rate), '--clock', '--exit',
                                     '--wait-for', '/imu/|^/clock$',
                                     '--ros-args', '-r', '__ns:=/hand'])
            ok = rec.spin_for(30.0, lambda: chain.procs['bag_play'].poll() is not None)
            assert ok and chain.procs['bag_play'].returncode == 0, chain.log('bag_play')
            rec.spin_for(2.0)                   # let the recorder write what is queued
            chain.stop('bag_record')            # SIGTERM: the bag must be closed cleanly
            assert chain.procs['bag_record'].returncode == 0, chain.log('bag_record')
        finally:
            if rec is not None:
                rec.close()
    assert (out / 'metadata.yaml').exists()
    got = read_session(out, subject=default_subject_path())
    a, b = session.imu, got.imu
    assert len(b) == len(a)
    np.testing.assert_allclose(b.t, a.t - a.t[0], atol=1e-9)
    for name in ('gyr', 'acc', 'mag'):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name))
    assert b.present.all()
    # /clock followed the bag time: from the session start to its end
    assert len(clock) > 50
    c = np.array([v for v, _ in clock]) - session.meta['start_time_ns']
    wall = np.array([w for _, w in clock])
    # played at the rate asked: never ahead of the schedule "bag time / rate" — the
    # receive time minus the schedule never falls more than 0.25 s below its lowest value
    # in the first fifth of the messages (anchoring there, not at the first message alone,
    # keeps one late delivery from deciding; unpaced playback falls 1.5 s or 3 s below) —
    # and the whole took less than twice the schedule (an overloaded player may lag)
    bag_s = (c - c[0]) * 1e-9
    elapsed = wall - wall[0]
    off = elapsed - bag_s / rate
    anchor = off[:max(1, len(off) // 5)].min()
    assert (off - anchor).min() > -0.25, (off - anchor).min()
    assert elapsed[-1] < 2.0 * bag_s[-1] / rate + 0.5
    assert bag_s[-1] > 0.9 * a.t[-1]
    assert c.min() >= 0 and abs(c.max() * 1e-9 - a.t[-1]) < 0.05
    assert np.all(np.diff(c) >= 0)


def test_play_publishes_the_recorded_bytes_and_skips_a_message_that_does_not_decode(tmp_path):
    """bag_play sends each message's recorded CDR as it is (a serialised publish): a
    subscriber receives exactly the bytes in the bag, in order. A message cut short in the
    bag does not decode: it is skipped and counted, the ones after it still go out."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Imu
    from handtrack_ros.io.storage import BagWriter
    from handtrack_ros.io.msgs import typestore
    from handtrack_ros.nodes.bag_play import BagPlayNode
    from handtrack_ros.nodes.runtime import output_qos
    ts = typestore()
    Rb = ts.types['sensor_msgs/msg/Imu']
    Hdr = ts.types['std_msgs/msg/Header']
    Time = ts.types['builtin_interfaces/msg/Time']
    Quat = ts.types['geometry_msgs/msg/Quaternion']
    Vec = ts.types['geometry_msgs/msg/Vector3']
    rng = np.random.default_rng(3)
    datas = []
    for i in range(20):
        m = Rb(header=Hdr(stamp=Time(sec=10, nanosec=i * 10_000_000), frame_id='f2p_imu'),
               orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
               orientation_covariance=np.r_[-1.0, np.zeros(8)],
               angular_velocity=Vec(*rng.normal(size=3)),
               angular_velocity_covariance=np.zeros(9),
               linear_acceleration=Vec(*rng.normal(size=3)),
               linear_acceleration_covariance=np.zeros(9))
        datas.append(bytes(ts.serialize_cdr(m, 'sensor_msgs/msg/Imu')))
    bad = 7
    sent = [d[:40] if i == bad else d for i, d in enumerate(datas)]
    with BagWriter(tmp_path / 'bag') as w:
        conn = w.add_connection('/hand/f2p/imu/data_raw', 'sensor_msgs/msg/Imu',
                                typestore=ts)
        for i, d in enumerate(sent):
            w.write(conn, 10_000_000_000 + i * 10_000_000, d)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=170 + os.getpid() % 4)
    got = []
    try:
        sub_node = rclpy.create_node('probe', context=ctx)
        sub_node.create_subscription(Imu, '/hand/f2p/imu/data_raw', got.append,
                                     output_qos(100), raw=True)
        player = BagPlayNode(tmp_path / 'bag', rate=1.0, start_delay=0.0,
                             wait_for='/imu/', wait_timeout=10.0, context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(sub_node)
        ex.add_node(player)
        end = time.monotonic() + 20.0
        while time.monotonic() < end and not (player.finished and len(got) >= 19):
            ex.spin_once(timeout_sec=0.01)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.01)
        assert player.finished and not player.failed
        assert player.undecodable == 1
        assert player.published == 19
        assert [bytes(g) for g in got] == [d for i, d in enumerate(datas) if i != bad]
        player.close()
        ex.shutdown()
    finally:
        rclpy.shutdown(context=ctx)
