"""Device-to-host time mapping: wrap, skew, jitter, bursts, restarts, monotonicity."""
import numpy as np
import pytest

from handtrack_ros.driver.timesync import TimeSync

H0 = 1_700_000_000_000_000_000


def simulate(n=6000, rate=100.0, skew=100e-6, jitter=5e-3, dev0=4_294_000_000, seed=0,
             burst=0):
    """True sample times on the host clock, device stamps (uint32 us, wrapping) and
    receive times (true + U(0, jitter); with ``burst`` every burst-th frame is held
    back and delivered together with the next one)."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    dev = (dev0 + np.round(k / rate * 1e6).astype(np.int64)) & 0xFFFFFFFF
    true = H0 + np.round(k / rate * (1 + skew) * 1e9).astype(np.int64)
    recv = true + (rng.uniform(0, jitter, n) * 1e9).astype(np.int64)
    if burst:
        for i in range(0, n - 1, burst):
            recv[i] = recv[i + 1]
    return dev, true, recv


def run(ts, dev, recv):
    return np.array([ts.update(int(d), int(r)) for d, r in zip(dev, recv)])


@pytest.mark.parametrize('skew', [100e-6, -100e-6, 0.0])
def test_jitter_and_skew_do_not_enter_stamps(skew):
    dev, true, recv = simulate(skew=skew)
    assert np.any(np.diff(dev) < 0)                  # the uint32 wrap is in the data
    ts = TimeSync()
    st = run(ts, dev, recv)
    err = (st - true) * 1e-9
    assert np.all(np.diff(st) > 0)
    assert np.abs(err[200:]).max() < 1e-3            # within 1 ms after 2 s
    assert np.abs(err[200:]).mean() < 0.4e-3
    assert ts.state.skew_ppm == pytest.approx(skew * 1e6, abs=20)
    assert ts.resets == 0
    raw = (recv - true) * 1e-9                       # what naive stamping would give
    assert np.abs(raw).mean() > 2e-3


def test_bursty_delivery():
    dev, true, recv = simulate(burst=3, seed=1)
    st = run(TimeSync(), dev, recv)
    assert np.all(np.diff(st) > 0)
    assert np.abs((st - true)[200:] * 1e-9).max() < 1e-3


def test_device_restart_resets_without_going_back():
    dev, true, recv = simulate(n=4000, seed=2)
    dev2, true2, recv2 = simulate(n=3000, dev0=0, seed=3)
    off = true[-1] + 50_000_000 - H0                 # restart 50 ms after the last frame
    ts = TimeSync()
    st = run(ts, np.r_[dev, dev2], np.r_[recv, recv2 + off])
    truth = np.r_[true, true2 + off]
    assert ts.resets == 1
    assert np.all(np.diff(st) > 0)
    err = (st - truth) * 1e-9
    assert np.abs(err[4000 + 200:]).max() < 1e-3


def test_device_time_jump_forward_resets():
    dev, true, recv = simulate(n=2000, seed=4)
    dev = dev.copy()
    dev[1000:] = (dev[1000:] + 30_000_000) & 0xFFFFFFFF   # +30 s on the device only
    ts = TimeSync()
    st = run(ts, dev, recv)
    assert ts.resets == 1
    assert np.all(np.diff(st) > 0)
    assert np.abs((st - true)[1300:] * 1e-9).max() < 1e-3


def test_consistent_gap_is_not_a_reset():
    dev, true, recv = simulate(n=3000, seed=5)
    keep = np.r_[0:1000, 1500:3000]                   # 5 s without frames (port unplugged)
    ts = TimeSync()
    st = run(ts, dev[keep], recv[keep])
    assert ts.resets == 0
    assert np.abs((st - true[keep])[200:] * 1e-9).max() < 1e-3


def test_host_clock_restart_follows_new_clock():
    dev, true, recv = simulate(n=2000, seed=6)
    recv2 = recv.copy()
    recv2[1000:] -= 3600 * 10 ** 9                    # e.g. a simulated clock restarting
    ts = TimeSync()
    st = run(ts, dev, recv2)
    assert ts.resets == 1
    assert np.all(np.diff(st[1000:]) > 0)
    assert np.abs((st[1300:] - (true[1300:] - 3600 * 10 ** 9)) * 1e-9).max() < 1e-3


def test_fixed_delay_and_arguments():
    dev, true, recv = simulate(n=1000, jitter=0.0, seed=7)
    st = run(TimeSync(fixed_delay_s=2e-3), dev, recv + 2_000_000)
    assert np.abs((st - true)[200:] * 1e-9).max() < 0.2e-3
    with pytest.raises(ValueError):
        TimeSync(bin_s=0)


def _held_up_reader(stalls, n=1200, seed=0):
    """Stamps of a 100 Hz stream read every ~10 ms (jitter 1 ms), the reader held up in
    each ``(start_s, duration_s)`` of ``stalls`` and then reading the backlog at once."""
    rng = np.random.default_rng(seed)
    ts = TimeSync()
    stamps, pending, i, t = [], [], 0, 0.0105
    while i < n:
        while i < n and i * 0.01 <= t - 0.0003:
            pending.append((i * 10_000, i & 0xFFFF))
            i += 1
        if pending:
            stamps += ts.update_many(pending, H0 + int(t * 1e9))
            pending = []
        t += 0.010 + abs(rng.normal(0, 0.001))
        for a, dur in stalls:
            if a <= t < a + dur:
                t = a + dur
    return np.array(stamps), ts


@pytest.mark.parametrize('stalls', [[], [(1.0, 0.6)], [(0.6, 0.5), (1.2, 0.5)],
                                    [(4.5, 0.7), (5.3, 0.6)]])
def test_a_reader_held_up_for_whole_bins_never_steps_the_stamps(stalls):
    """A reader held up for a whole bin early on (the first fits rest on two or three bin
    minima) neither jumps the stamps ahead nor squeezes them into 1 ns steps: every step
    stays within 0.5 ms of the 10 ms period, and the skew stays near the true 0."""
    st, ts = _held_up_reader(stalls)
    step = np.diff(st) * 1e-9
    assert np.abs(step - 0.01).max() < 0.5e-3, (step.min(), step.max())
    assert abs(ts.state.skew_ppm) < 100


def test_the_applied_offset_grows_only_by_the_slew():
    """An offset that must grow (the latency floor rose by 5 ms for good) is followed at
    no more than slew_ppm, never as a step; a lower floor is taken at once."""
    n = 4000
    dev = np.arange(n) * 10_000
    recv = H0 + np.arange(n) * 10_000_000 + 1_000_000
    recv[2000:] += 5_000_000                          # +5 ms from frame 2000 on
    st = run(TimeSync(slew_ppm=500), dev, recv)
    step = np.diff(st) * 1e-9
    # the slew plus the fit's own skew (pulled up by the rise meanwhile): 0.1 % at most
    assert step.max() < 0.01 * (1 + 1e-3), step.max()
    late = (st[-1] - (recv[-1] - 5_000_000)) * 1e-9       # caught up by the end
    assert 4.5e-3 < late < 5.1e-3, late
    recv2 = recv.copy()
    recv2[3000:] -= 8_000_000                         # 3 ms below the start's floor
    st2 = run(TimeSync(), dev, recv2)
    assert (recv2[3500] - st2[3500]) * 1e-9 == pytest.approx(0.0, abs=1e-3)   # not 8 ms
    assert np.all(np.diff(st2) > 0)


def test_stream_stops_and_comes_back_stamps_follow_the_device_time():
    """The stream stops for 2 s (the device keeps its clock running, nothing arrives), then
    comes back: the frames after the outage are stamped at their true times (within 1 ms)
    with the steps of the device clock, no slew lag and no step at the resumption."""
    dev, true, recv = simulate(n=3000, skew=50e-6, jitter=2e-3)
    keep = np.r_[0:1000, 1200:3000]                    # frames 1000..1199 never arrive
    ts = TimeSync()
    st = np.array([ts.update(int(dev[k]), int(recv[k]), int(k) & 0xFFFF) for k in keep])
    err = (st - true[keep]) * 1e-9
    assert np.abs(err[200:]).max() < 1e-3
    after = np.flatnonzero(keep >= 1200)
    assert np.abs(err[after]).max() < 1e-3
    step = np.diff(st[after]) * 1e-9
    assert np.abs(step - 0.01).max() < 0.5e-3
    assert (st[after[0]] - st[after[0] - 1]) * 1e-9 == pytest.approx(2.01, abs=1e-3)


def test_host_clock_stepping_forward_is_followed_not_slewed():
    """The host clock steps forward by 2 s (e.g. NTP at start-up): that is the time line
    moving, not estimation noise, so the stamps take it up as the fit follows (within
    5 ms 10 s later) instead of slewing at slew_ppm for an hour; they never go back."""
    dev, true, recv = simulate(n=6000, skew=0.0, jitter=2e-3)
    recv, true = recv.copy(), true.copy()
    recv[3000:] += 2_000_000_000
    true[3000:] += 2_000_000_000
    ts = TimeSync()
    st = np.array([ts.update(int(dev[k]), int(recv[k]), k & 0xFFFF) for k in range(6000)])
    assert np.all(np.diff(st) > 0)
    assert abs((st[4000] - true[4000]) * 1e-9) < 5e-3
    assert abs((st[5999] - true[5999]) * 1e-9) < 1e-3


@pytest.mark.parametrize('late_ms', [3.7, 9.2, 25.0])
def test_reads_late_at_start_up_then_on_time_keep_half_a_period_apart(late_ms):
    """The driver's first reads come ``late_ms`` late (a loaded machine at start-up: the
    running minimum is that latency), then they come on time: the stamps come down to
    the true times by up to half a period per frame, never closer than that (before: a
    step of 10 - 9.2 = 0.8 ms, 1 ns from 10 ms on), and are on time again after it."""
    n = 400
    dev = np.arange(n) * 10_000
    true = H0 + np.arange(n) * 10_000_000
    recv = true + 300_000
    recv[:20] += int(late_ms * 1e6)
    ts = TimeSync()
    st = np.array([ts.update(int(d), int(r), k) for k, (d, r) in enumerate(zip(dev, recv))])
    step = np.diff(st[3:]) * 1e-9
    assert step.min() >= 0.005, step.min()
    assert step.max() < 0.0101
    catch_up = int(np.ceil(late_ms / 5.0)) + 1
    err = (st - true) * 1e-9
    assert np.abs(err[20 + catch_up:] - 0.3e-3).max() < 0.05e-3


def test_host_clock_stepping_back_a_little_keeps_half_a_period_apart():
    """The host clock steps back 0.2 s (less than reset_threshold_s: the same time line):
    the stamps never go back, and advance by half a period per frame until the device
    time line catches up with them (before: 1 ns steps for 0.2 s, 20 frames)."""
    dev, true, recv = simulate(n=2000, skew=0.0, jitter=1e-3, seed=9)
    recv = recv.copy()
    recv[1000:] -= 200_000_000
    ts = TimeSync()
    st = np.array([ts.update(int(dev[k]), int(recv[k]), k & 0xFFFF) for k in range(2000)])
    step = np.diff(st[3:]) * 1e-9
    assert step.min() >= 0.005 * (1 - 1e-6), step.min()
    # caught up after 0.2 s / 5 ms = 40 frames (the fit's later course is not this test's)
    assert abs((st[1040] - (true[1040] - 200_000_000)) * 1e-9) < 1e-3
