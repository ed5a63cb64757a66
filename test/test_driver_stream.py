"""Virtual device -> bytes -> DriverStream, transports (capture/replay, pty) and the CLI."""
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from driver_helpers import env, nonidentity_calibration, ROOT
from handtrack_ros.core.model import FINGER_SEGMENTS, SEG_INDEX
from handtrack_ros.core.quaternion import qmul
from handtrack_ros.driver.protocol import FullScale
from handtrack_ros.io.npz import save_npz
from handtrack_ros.driver.stream import DriverStream, samples_to_streams, strip_state
from handtrack_ros.driver.transport import (CaptureWriter, read_capture, RecordingTransport,
                                            ReplayTransport, SerialTransport, TransportEOF,
                                            TransportError)
from handtrack_ros.driver.virtual_device import (_segment_orientations, builtin_session,
                                                 EARTH_FIELD_ENU, GRAVITY_ENU,
                                                 load_or_simulate_session, parse_unplug,
                                                 play, PtyPort, SendLog, VirtualDevice)

F2 = [SEG_INDEX[s] for s in FINGER_SEGMENTS['F2']]


def quant_tol(cal, fs, kind):
    """Bound of the round-trip error: half a count through the calibration matrix."""
    m = np.abs(cal._m[kind]).sum(axis=2).max()
    return 0.5 * fs.lsb(kind) * m * 1.01 + 1e-12


def test_builtin_session_physics():
    s = builtin_session(4.0, noise=False)
    imu = s.imu
    assert imu.rate == pytest.approx(100.0) and imu.mag_rate == pytest.approx(50.0)
    np.testing.assert_allclose(np.linalg.norm(imu.acc, axis=-1), 9.81, rtol=1e-9)
    rows = np.isfinite(imu.mag[:, 0, 0])
    assert rows.sum() == 200
    np.testing.assert_allclose(np.linalg.norm(imu.mag[rows], axis=-1),
                               np.linalg.norm(EARTH_FIELD_ENU), rtol=1e-9)
    # rotation keeps the angle between gravity and the field in every sensor frame
    np.testing.assert_allclose(np.einsum('nsi,nsi->ns', imu.acc[rows], imu.mag[rows]),
                               GRAVITY_ENU @ EARTH_FIELD_ENU, rtol=1e-9)
    # the gyro is the body-frame rate of the orientation: q(t+dt) = q(t) (x) exp(w dt / 2)
    dt = 1e-3
    t = np.array([1.234])
    q0, q1 = _segment_orientations(t), _segment_orientations(t + dt)
    w = builtin_session(1.3, rate=1000.0, mag_rate=10.0, noise=False).imu.gyr[1234]
    ang = np.linalg.norm(w, axis=-1, keepdims=True)
    dq = np.concatenate([np.cos(ang * dt / 2), np.sin(ang * dt / 2) * w / ang], -1)
    np.testing.assert_allclose(qmul(q0[0], dq), q1[0], atol=1e-6)
    assert np.abs(w).max() > 0.1


def test_device_to_stream_si_within_quantisation():
    cal = nonidentity_calibration(1)
    fs = FullScale()
    session = builtin_session(3.0, seed=2)
    dev = VirtualDevice(session, cal, fs, [parse_unplug('F2:1.0:1.5')])
    ds = DriverStream(cal, fs)
    data = b''.join(dev.frame(i) for i in range(len(dev)))
    out = ds.feed(data, 10 ** 18)
    imu = session.imu
    assert len(out) == len(imu) == 300 and ds.stats.errors == 0
    got = samples_to_streams(out)
    win = (imu.t >= 1.0) & (imu.t < 1.5)
    assert not got.present[win][:, F2].any() and got.present[~win].all()
    assert got.present[win].sum() == win.sum() * 14
    assert np.isnan(got.gyr[win][:, F2]).all()
    ok = got.present
    for k in ('gyr', 'acc'):
        err = np.abs(getattr(got, k)[ok] - getattr(imu, k)[ok]).max()
        assert err <= quant_tol(cal, fs, k), k
    mrows = np.isfinite(imu.mag).all(-1) & ok
    np.testing.assert_array_equal(np.isfinite(got.mag).all(-1), mrows)
    assert np.abs(got.mag[mrows] - imu.mag[mrows]).max() <= quant_tol(cal, fs, 'mag')
    # without the calibration the driver would be off by far more than the quantisation
    raw = DriverStream(None, fs).feed(data, 10 ** 18)
    assert np.nanmax(np.abs(samples_to_streams(raw).gyr - imu.gyr)) > 10 * fs.gyr_lsb
    assert strip_state(out[120].present)['F2'] == 'absent'
    assert strip_state(out[0].present) == {k: 'present' for k in strip_state(out[0].present)}


def test_device_garbage_loses_only_corrupted_frames():
    dev = VirtualDevice(builtin_session(5.0), garbage_rate=0.2, seed=3)
    ds = DriverStream()
    from handtrack_ros.driver.virtual_device import PlayStats
    st = PlayStats()
    damaged = []
    blob = []
    for i in range(len(dev)):
        intact = dev.frame(i)
        sent = dev.corrupt(intact, st)
        if len(sent) == len(intact) and sent != intact:
            damaged.append(i)
        blob.append(sent)
    out = ds.feed(b''.join(blob), 0)
    assert st.bit_flips == len(damaged) > 10 and st.garbage_bursts > 10
    assert [s.seq for s in out] == [i for i in range(len(dev)) if i not in damaged]
    assert ds.stats.resyncs >= st.garbage_bursts // 2


def test_capture_record_and_replay(tmp_path):
    dev = VirtualDevice(builtin_session(1.0))
    blob = b''.join(dev.frame(i) for i in range(len(dev)))
    cap = tmp_path / 'x.htcap'
    with CaptureWriter(cap) as w:
        for k in range(0, len(blob), 100):
            w.write(1000 + k, blob[k:k + 100])
    recs = list(read_capture(cap))
    assert b''.join(d for _, d in recs) == blob and recs[1][0] == 1100
    rt = ReplayTransport(cap, realtime=False)
    rec_path = tmp_path / 'again.htcap'
    tr = RecordingTransport(rt, rec_path)
    tr.open()
    ds = DriverStream()
    out = []
    with pytest.raises(TransportEOF):
        while True:
            out += ds.feed(tr.read(), rt.last_host_ns)
    tr.finish()
    assert [s.seq for s in out] == list(range(100))
    assert b''.join(d for _, d in read_capture(rec_path)) == blob
    plain = tmp_path / 'dump.bin'
    plain.write_bytes(blob)
    assert b''.join(d for h, d in read_capture(plain) if h is None) == blob
    with pytest.raises(TransportError):
        ReplayTransport(tmp_path / 'missing').open()


def test_pty_serial_link_and_disappearing_port(tmp_path):
    dev = VirtualDevice(builtin_session(2.0))
    link = tmp_path / 'ttyV'
    port = PtyPort(link)
    tr = SerialTransport(str(link), 921600, timeout=0.05)
    tr.open()
    stop = threading.Event()
    log = SendLog()
    th = threading.Thread(target=play, args=(dev, port.write, 1.0, 0.6, stop, log))
    th.start()
    ds = DriverStream()
    out = []
    t_end = time.monotonic() + 3.0
    while time.monotonic() < t_end and len(out) < 60:
        out += ds.feed(tr.read(), time.time_ns())
    th.join(5)
    assert [s.seq for s in out] == list(range(60))
    assert len(log.rows) == 60 and log.rows[5][1] == 5
    sent = np.array([r[4] for r in log.rows])
    # paced at 100 Hz against absolute deadlines: jitter (this process is busy reading)
    # but no drift
    sched = (sent - sent[0]) * 1e-9 - 0.01 * np.arange(60)
    # (one late send on a loaded machine is jitter; drift shows as the late sends' typical
    # offset moving away from the early ones')
    assert np.abs(sched).max() < 0.1
    assert abs(np.median(sched[-15:]) - np.median(sched[:15])) < 2e-3, sched
    port.close()
    assert not link.exists()
    with pytest.raises(TransportError):
        for _ in range(20):                                      # the port has vanished
            tr.read()
    assert not tr.is_open
    with pytest.raises(TransportError):
        tr.open()
    with pytest.raises(TransportError, match='cannot open'):
        SerialTransport(str(tmp_path / 'none')).open()


def test_virtual_device_cli(tmp_path):
    log = tmp_path / 'send.csv'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'handtrack_ros.nodes.virtual_device', '--print-port',
         '--duration', '2', '--run-time', '1.0', '--unplug', 'F4:0.2:0.4',
         '--send-log', str(log)],
        cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        start_new_session=True)
    try:
        path = proc.stdout.readline().decode().strip()
        assert path.startswith('/dev/')
        tr = SerialTransport(path, timeout=0.05)
        tr.open()
        ds = DriverStream()
        out = []
        try:
            while proc.poll() is None:
                out += ds.feed(tr.read(), time.time_ns())
        except TransportError:
            pass                              # the device closed the pty at the end
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert 80 <= len(out) <= 100
    assert any(not s.present[SEG_INDEX['F4p']] for s in out)
    rows = np.loadtxt(log, delimiter=',', skiprows=1, dtype=np.int64)
    assert rows.shape == (100, 7) and rows[-1, 1] == 99
    bad = subprocess.run([sys.executable, '-m', 'handtrack_ros.nodes.virtual_device',
                          '--unplug', 'F9:1:2'], cwd=ROOT, env=env(), capture_output=True,
                         timeout=30)
    assert bad.returncode == 2 and b'F9' in bad.stderr


def test_session_sources(tmp_path):
    s = load_or_simulate_session(None, duration=1.0)
    p = tmp_path / 's.npz'
    save_npz(s, p)
    s2 = load_or_simulate_session(p)
    np.testing.assert_array_equal(s2.imu.gyr, s.imu.gyr)
    from handtrack_ros.core.session import SessionError
    with pytest.raises(SessionError):
        load_or_simulate_session(tmp_path / 'x.bag')
    with pytest.raises(ValueError):
        parse_unplug('F2:5:1')
    w = parse_unplug('hand:1:2')
    assert w.indices == (SEG_INDEX['hand'],) and w.active(1.5) and not w.active(2.0)
