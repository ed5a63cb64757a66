"""Device clock faults (stuck, jumping back, jumping ahead, restarting, uint32 wrap): the
driver keeps stamping sanely and counts each kind. DriverStream fed with the virtual
device's frames (no DDS), and imu_driver on a pty with a stuck-then-jumping clock."""
import re
import time

import numpy as np
import pytest

from handtrack_ros.driver.stream import DriverStream
from handtrack_ros.driver.virtual_device import (builtin_session, ClockFault,
                                                 parse_clock_fault, VirtualDevice)

H0 = 1_700_000_000_000_000_000
SESSION = builtin_session(12.0, rate=100.0, mag_rate=50.0)
ZERO = {'clock_stuck': 0, 'clock_back': 0, 'clock_ahead': 0, 'clock_restarts': 0}


def run(faults, seed=0, dev0=0, burst=3):
    """Play the session with ``faults`` through a DriverStream. Host receive time = the
    true sample time + 0 ... 2 ms latency; every ``burst``-th read holds two frames."""
    dev = VirtualDevice(SESSION, clock_faults=faults, device_time_start_us=dev0)
    rng = np.random.default_rng(seed)
    n = len(dev)
    true = H0 + np.round(np.array([dev.elapsed(i) for i in range(n)]) * 1e9).astype(np.int64)
    recv = true + (rng.uniform(0, 2e-3, n) * 1e9).astype(np.int64)
    ds = DriverStream()
    samples = []
    i = 0
    while i < n:
        k = 2 if (burst and i % burst == 0 and i + 1 < n) else 1
        samples += ds.feed(b''.join(dev.frame(j) for j in range(i, i + k)), recv[i + k - 1])
        i += k
    assert len(samples) == n
    return ds, np.array([s.stamp_ns for s in samples]), true


def check_sane(ds, stamps, true, skip=3):
    """Monotonic stamps, steps of about one period, rate and error sane. The first
    ``skip`` frames are left out of the step and error checks: the very first read holds
    two frames, and before the second one nothing says the first was received late."""
    assert np.all(np.diff(stamps) > 0), 'stamps not strictly increasing'
    d = np.diff(stamps[skip:]) * 1e-9
    assert d.min() > 2e-3, f'a stamp step of {d.min() * 1e3:.4f} ms (a 1 ns step = "1 GHz")'
    assert d.max() < 30e-3, f'a stamp jump of {d.max() * 1e3:.1f} ms'
    assert np.median(d) == pytest.approx(0.01, abs=2e-4)
    assert ds.sample_rate_hz == pytest.approx(100.0, rel=0.01)
    err = np.abs(stamps - true)[skip:] * 1e-9
    assert err.max() < 5e-3, f'stamp error up to {err.max() * 1e3:.1f} ms'


def counters(ds):
    c = ds.clock
    return {'clock_stuck': c.clock_stuck, 'clock_back': c.clock_back,
            'clock_ahead': c.clock_ahead, 'clock_restarts': c.clock_restarts}


def test_no_fault_and_uint32_wrap_count_nothing():
    ds, st, true = run([], dev0=2 ** 32 - 3_000_000)          # wraps after 3 s
    check_sane(ds, st, true)
    assert counters(ds) == ZERO and ds.clock.resets == 0 and ds.clock.clock_stuck_frames == 0


@pytest.mark.parametrize('spec, kind', [
    ('stuck:3.0:1.5', 'clock_stuck'),         # kept counting inside
    ('back:4.0:0.3', 'clock_back'),
    ('back:4.0:0.007', 'clock_back'),         # less than a frame: seen by the counter
    ('ahead:4.0:10', 'clock_ahead'),
])
def test_single_fault_bridged(spec, kind):
    ds, st, true = run([parse_clock_fault(spec)])
    check_sane(ds, st, true)
    assert counters(ds) == {**ZERO, kind: 1}
    assert ds.clock.resets == 0                      # bridged, the fit goes on
    if kind == 'clock_stuck':
        assert ds.clock.clock_stuck_frames == 149    # 3.01 ... 4.49 s
        assert ds.clock.clock_faults == 1


def test_stuck_clock_that_stood_still_then_runs_on():
    # frozen for 1 s, then continuing from the frozen value (the clock was halted)
    ds, st, true = run([ClockFault('stuck', 3.0, 1.0), ClockFault('back', 4.0, 1.0)])
    check_sane(ds, st, true)
    assert counters(ds) == {**ZERO, 'clock_stuck': 1}
    assert ds.clock.clock_stuck_frames == 100


def test_stuck_from_the_first_frame():
    """The start-up case that raised ZeroDivisionError in hand_composed: no device time
    step at all for the first 2 s; the period comes from the host clock per frame."""
    ds, st, true = run([ClockFault('stuck', 0.0, 2.0)])
    check_sane(ds, st, true, skip=10)         # the first 0.1 s: steps of 5 ... 21 ms
    assert counters(ds) == {**ZERO, 'clock_stuck': 1}
    assert ds.clock.clock_stuck_frames == 199
    # late in the stuck run: within about the 2 ms of receive jitter, from the host alone
    assert np.abs(st[150:200] - true[150:200]).max() * 1e-9 < 3e-3


def test_stuck_at_start_rate_estimate_before_any_device_step():
    dev = VirtualDevice(SESSION, clock_faults=[ClockFault('stuck', 0.0, 5.0)])
    ds = DriverStream()
    for i in range(20):                           # hand_composed's 20 warm-up frames
        ds.feed(dev.frame(i), H0 + i * 10_000_000 + (i % 3) * 700_000)
    assert ds.sample_rate_hz == pytest.approx(100.0, rel=0.05)


def test_device_restart_counted_and_stamped_sanely():
    ds, st, true = run([ClockFault('restart', 5.0)])
    assert counters(ds) == {**ZERO, 'clock_restarts': 1}
    assert ds.stats.seq_restarts == 1 and ds.stats.lost_frames == 0
    # the counter restarted too, so the estimation restarts from the new samples
    assert ds.clock.resets == 1
    check_sane(ds, st, true)


def test_stuck_then_jumping_ahead_then_back():
    ds, st, true = run([ClockFault('stuck', 1.0, 1.0), ClockFault('ahead', 4.0, 10.0),
                        ClockFault('back', 7.0, 30.0)])
    check_sane(ds, st, true)
    assert counters(ds) == {'clock_stuck': 1, 'clock_back': 1, 'clock_ahead': 1,
                            'clock_restarts': 0}


def test_late_read_is_not_a_clock_fault():
    """The reader held up for 0.8 s (a loaded machine): 80 frames come in one read."""
    dev = VirtualDevice(SESSION)
    n = 600
    true = H0 + np.arange(n) * 10_000_000
    recv = true + 500_000
    recv[300:380] = true[379] + 800_000
    ds = DriverStream()
    stamps = []
    i = 0
    while i < n:
        k = 80 if i == 300 else 1
        stamps += [s.stamp_ns for s in ds.feed(b''.join(dev.frame(j) for j in range(i, i + k)),
                                               recv[i + k - 1])]
        i += k
    st = np.array(stamps)
    check_sane(ds, st, true)
    assert counters(ds) == ZERO and ds.clock.resets == 0


def test_clock_fault_spec_errors():
    with pytest.raises(ValueError, match='KIND'):
        parse_clock_fault('stuck:1')
    with pytest.raises(ValueError, match='one of'):
        parse_clock_fault('late:1:2')
    assert parse_clock_fault('restart:8') == ClockFault('restart', 8.0)


# ------------------------------------------------------------------ real DDS

rclpy = pytest.importorskip('rclpy')


def test_imu_driver_stuck_then_jumping_clock_dds(tmp_path):
    from driver_helpers import kill, spawn, wait_for
    from test_driver_node import Listener, stamp_ns
    link = tmp_path / 'ttyCLK'
    driver = device = listener = None
    try:
        listener = Listener(81)
        driver = spawn('handtrack_ros.nodes.driver_node', [
            '--ros-args', '-p', f'port:={link}', '-p', 'reconnect_interval:=0.1',
            '-p', 'diagnostics_period:=0.5'], 81, tmp_path / 'driver.log')

        def matched():
            # the driver is up and its writers have matched the listener's readers (and
            # those the writers): what is published before is not delivered (volatile)
            s = listener.status('serial link')
            return s is not None and int(s[2].get('subscribers_max', 0)) >= 1 and \
                all(sub.get_publisher_count() > 0 for sub, _ in listener._data)
        assert wait_for(matched, 60), (listener.status('serial link'),
                                       (tmp_path / 'driver.log').read_text())
        # stuck from 7 s for 1.5 s, then +10 s ahead from 10 s of playback
        device = spawn('handtrack_ros.nodes.virtual_device', [
            '--link', str(link), '--duration', '14', '--clock-fault', 'stuck:7:1.5',
            '--clock-fault', 'ahead:10:10'], None, tmp_path / 'device.log')
        assert wait_for(lambda: len(listener.imu['hand']) > 0, 20), \
            (tmp_path / 'driver.log').read_text()
        first = len(listener.imu['hand'])
        assert wait_for(lambda: listener.status('serial link') is not None and
                        listener.status('serial link')[2].get('clock_ahead') == '1', 30), \
            (tmp_path / 'driver.log').read_text()
        time.sleep(1.0)
        msgs = list(listener.imu['hand'])
        assert len(msgs) - first >= 300
        st = np.array([stamp_ns(m) for m in msgs], dtype=np.int64)
        d = np.diff(st) * 1e-9
        assert np.all(d > 0)
        # at least half a period apart once the device clock has given the period (its
        # third step; the driver's first reads on a loaded machine may come late, and the
        # stamps come down from that latency by half a period per frame: driver.md)
        k = 3 + int(np.argmin(d[3:]))
        assert np.diff(st)[3:].min() >= 5_000_000, \
            (f'stamp step {d[k] * 1e3:.4f} ms at {k} of {len(d)}:',
             (d[max(k - 5, 0):k + 6] * 1e3).round(3).tolist())
        assert d.max() < 0.2, f'stamp jump {d.max():.3f} s'
        assert np.median(d) == pytest.approx(0.01, abs=5e-4)
        # the span of the stamps is the span of the frames, not 10 s more
        assert (st[-1] - st[0]) * 1e-9 == pytest.approx((len(msgs) - 1) * 0.01, rel=0.05)
        vals = listener.status('serial link')[2]
        assert vals['clock_stuck'] == '1' and vals['clock_back'] == '0'
        assert int(vals['clock_stuck_frames']) >= 140
        assert vals['clock_restarts'] == '0' and vals['protocol_version'] == '2'
        assert float(vals['sample_rate_hz']) == pytest.approx(100.0, rel=0.02)
        assert driver.poll() is None
    finally:
        kill(device)
        kill(driver)
        if listener is not None:
            listener.close()


def test_hand_composed_stuck_clock_from_start_keeps_tracking_dds(tmp_path):
    """The device time does not advance for the first 3 s (hand_composed's warm-up falls
    into it): before, the rate measurement divided by zero and the reader thread died."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from driver_helpers import kill, spawn, wait_for
    link = tmp_path / 'ttyCMP'
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=82)
    node = rclpy.create_node('composed_clock_listener', context=ctx)
    tips, diag = [], []
    node.create_subscription(PoseArray, '/hand/fingertips', tips.append,
                             QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE))
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 50)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)

    def spin(t):
        end = time.monotonic() + t
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)

    def values():
        for arr in reversed(diag):
            for st in arr.status:
                if st.name == '/hand/hand_composed: pipeline':
                    return {kv.key: kv.value for kv in st.values}
        return {}
    composed = device = None
    try:
        composed = spawn('handtrack_ros.nodes.composed', [
            '--ros-args', '-r', '__ns:=/hand', '-p', f'port:={link}',
            '-p', 'reconnect_interval:=0.05', '-p', 'diagnostics_period:=0.5'],
            82, tmp_path / 'composed.log')
        spin(1.0)
        device = spawn('handtrack_ros.nodes.virtual_device', [
            '--link', str(link), '--duration', '12', '--clock-fault', 'stuck:0:3'],
            None, tmp_path / 'device.log')
        end = time.monotonic() + 40
        while time.monotonic() < end and (len(tips) < 300 or
                                          values().get('clock_stuck') != '1'):
            spin(0.2)
        log = (tmp_path / 'composed.log').read_text()
        assert len(tips) >= 300, log
        assert composed.poll() is None
        assert 'ZeroDivisionError' not in log and 'Traceback' not in log
        rate = re.search(r'tracking at ([0-9.]+) Hz', log)
        assert rate and float(rate.group(1)) == pytest.approx(100.0, rel=0.01), log
        v = values()
        assert v['clock_stuck'] == '1' and int(v['clock_stuck_frames']) >= 20
        assert v['clock_back'] == '0' and v['clock_ahead'] == '0'
        assert float(v['sample_rate_hz']) == pytest.approx(100.0, rel=0.02)
        st = np.array([m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for m in tips])
        assert np.all(np.diff(st) > 0)
        assert np.median(np.diff(st)) * 1e-9 == pytest.approx(0.01, abs=5e-4)
    finally:
        kill(device)
        kill(composed)
        ctx.try_shutdown()
        ex.shutdown()
        node.destroy_node()
