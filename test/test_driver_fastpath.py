"""The driver's per-frame fast path (mask look-up, no scatter when every IMU is there, the
calibration without its checks) gives the same bits as the general formulas."""
import numpy as np
import pytest

from handtrack_ros.driver.calibration import Calibration, SensorCalibration, SENSORS
from handtrack_ros.driver.protocol import (ALL_MASK, bools_from_mask, encode_frame,
                                           FrameParser, FullScale)
from handtrack_ros.driver.stream import DriverStream


def random_calibration(rng) -> Calibration:
    sensors = {}
    for s in SENSORS:
        q = rng.normal(size=(17, 4)) * [1.0, 0.05, 0.05, 0.05]
        q[:, 0] = np.abs(q[:, 0]) + 1.0
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        mis = np.eye(3) + rng.normal(scale=0.02, size=(17, 3, 3))
        sensors[s] = SensorCalibration(rng.normal(scale=0.1, size=(17, 3)),
                                       rng.uniform(0.9, 1.1, (17, 3)), mis, q)
    return Calibration(sensors)


def reference_sample(cal: Calibration, fs: FullScale, counts, present: int, mag_mask: int):
    """The general formula: calibrate every row, then NaN for absent IMUs and magnetometer
    rows without a sample."""
    acc, gyr, mag = counts
    pb, mb = bools_from_mask(present), bools_from_mask(mag_mask)
    g = cal.apply('gyr', np.where(pb[:, None], gyr, 0) * fs.gyr_lsb)
    a = cal.apply('acc', np.where(pb[:, None], acc, 0) * fs.acc_lsb)
    g[~pb] = np.nan
    a[~pb] = np.nan
    if mag_mask:
        m = cal.apply('mag', np.where(mb[:, None], mag, 0) * fs.mag_lsb)
        m[~mb] = np.nan
    else:
        m = np.full((17, 3), np.nan)
    return pb, mb, g, a, m


def test_fast_path_same_bits_as_the_general_formula():
    rng = np.random.default_rng(7)
    cal = random_calibration(rng)
    fs = FullScale(8.0, 1000.0, 4900.0)
    stream = DriverStream(cal, fs)
    masks = [(ALL_MASK, ALL_MASK), (ALL_MASK, 0), (ALL_MASK, 0b101),
             (ALL_MASK & ~0b111000, ALL_MASK & ~0b111000), (0, 0), (0b1, 0b1)]
    masks += [(p, p & int(rng.integers(0, ALL_MASK + 1)))
              for p in rng.integers(0, ALL_MASK + 1, 30)]
    n = 0
    for rep in range(3):                  # a mask met again comes from the look-up
        for present, mag_mask in masks:
            counts = tuple(rng.integers(-32768, 32768, (17, 3)) for _ in range(3))
            data = encode_frame(n, 1000 * n, *counts, present, mag_mask)
            (s,) = stream.feed(data, 10_000_000 + 1_000_000 * n)
            pb, mb, g, a, m = reference_sample(cal, fs, counts, int(present), mag_mask)
            np.testing.assert_array_equal(s.present, pb)
            np.testing.assert_array_equal(s.mag_present, mb)
            for got, want in ((s.gyr, g), (s.acc, a), (s.mag, m)):
                assert got.shape == (17, 3) and got.dtype == np.float64
                assert np.array_equal(got, want, equal_nan=True)
            n += 1
    assert stream.stats.frames == n


def test_frames_own_their_arrays():
    """The mask look-up is shared between frames: what a frame hands out is its own copy,
    and the counts do not alias the parser's buffer."""
    rng = np.random.default_rng(3)
    parser = FrameParser()
    counts = [tuple(rng.integers(-32768, 32768, (17, 3)) for _ in range(3)) for _ in range(2)]
    data = b''.join(encode_frame(i, 1000 * i, *c, ALL_MASK, ALL_MASK)
                    for i, c in enumerate(counts))
    f0, f1 = parser.feed(data)
    pb = f0.present_bools
    pb[:] = False                          # a consumer writing into its array
    assert f1.present_bools.all() and f0.present_bools.all()
    assert f0.acc.flags.writeable and f0.acc.flags.c_contiguous
    f0.acc[:] = 0                          # and into the counts
    np.testing.assert_array_equal(f1.acc, counts[1][0])
    np.testing.assert_array_equal(f1.gyr, counts[1][1])
    np.testing.assert_array_equal(f1.mag, counts[1][2])


def test_apply_frame_is_apply():
    rng = np.random.default_rng(5)
    cal = random_calibration(rng)
    u = rng.normal(size=(17, 3)) * 20.0
    for s in SENSORS:
        np.testing.assert_array_equal(cal.apply_frame(s, u), cal.apply(s, u))


def test_serial_read_takes_all_there_is_in_one_call(tmp_path):
    """The port is read with one poll and one read (the descriptor pyserial opened): the
    bytes of several frames written before the read come in one chunk, a quiet port
    returns nothing after the timeout, and a vanished port is an error, not an empty read
    forever."""
    import time
    from handtrack_ros.driver.transport import SerialTransport, TransportError
    from handtrack_ros.driver.virtual_device import PtyPort
    link = tmp_path / 'ttyF'
    port = PtyPort(link)
    tr = SerialTransport(str(link), 921600, timeout=0.05)
    tr.open()
    assert tr._poll is not None
    assert tr.low_latency is False          # a pseudo-terminal has no ASYNC_LOW_LATENCY
    rng = np.random.default_rng(1)
    frames = [encode_frame(i, 1000 * i, *(rng.integers(-99, 99, (17, 3)) for _ in range(3)))
              for i in range(3)]
    for f in frames:
        assert port.write(f)
    want = b''.join(frames)
    got = b''
    t_end = time.monotonic() + 5.0
    while len(got) < len(want) and time.monotonic() < t_end:
        got += tr.read()
    assert got == want
    t0 = time.monotonic()
    assert tr.read() == b''                       # nothing written: the timeout
    assert time.monotonic() - t0 >= 0.03
    port.close()
    with pytest.raises(TransportError):
        for _ in range(20):
            tr.read()
    assert not tr.is_open
