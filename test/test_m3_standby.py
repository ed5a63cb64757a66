"""M3 off the M2 path: FusionStage(m3_from=...) / start_m3 / stop_m3, and hand_composed's
``m3_standby`` (false: M3 runs only while the method is M3; a live switch to M3 starts it
at that frame, from the last initial pose).

A late start must give the numbers of the batch path started at the same sample, never a
valid output before M3 has its initial pose, and with standby on the behaviour of M3 from
the start."""
import os
import tty

import numpy as np
import pytest
from rclpy.parameter import Parameter

from handtrack_ros.core.model import load_subject
from handtrack_ros.core.pipeline import HandTracker, run_batch
from handtrack_ros.core.session import ImuStreams
from handtrack_ros.driver.stream import DriverStream
from handtrack_ros.driver.virtual_device import VirtualDevice
from handtrack_ros.tools.synthetic import synthetic_session

from test_batch_stream import synthetic_imu

MODEL = load_subject()
METHODS = ('M2', 'M3')
K_IPA = 299                 # the initial pose of synthetic_imu (test_batch_stream)
DOMAIN = 180 + os.getpid() % 10


def _stream(imu, start=None, stop=None, restart=None, **kw):
    """Per-sample results {method: TrackResult} of a HandTracker started without M3;
    start_m3 before sample ``start``, stop_m3 before ``stop``, start again before
    ``restart``."""
    tr = HandTracker(MODEL, imu.rate, mag_rate=imu.mag_rate, m3_from=None, **kw)
    out = []
    for k in range(len(imu)):
        if k == start or k == restart:
            tr.fusion.start_m3()
        if k == stop:
            tr.fusion.stop_m3()
        out.append(tr.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k],
                             methods=METHODS))
    return tr, out


def _assert_equal(stream, batch, rows):
    worst = 0.0
    for k in rows:
        for m in METHODS:
            a, b = stream[k][m], batch[m]
            np.testing.assert_array_equal(a.valid, b.valid[k], err_msg=f'{m} {k}')
            np.testing.assert_array_equal(np.isnan(a.fingertips), np.isnan(b.fingertips[k]))
            if np.isfinite(a.fingertips).any():
                worst = max(worst, float(np.nanmax(np.abs(a.fingertips - b.fingertips[k]))))
    assert worst <= 1e-9, worst


@pytest.mark.parametrize('start', [700, 200])
def test_started_late_equals_batch_started_at_the_same_sample(start):
    """After the initial pose (700) M3 starts there from what the pose kept; before it
    (200) at the pose, from the rates it remembered since 200."""
    imu = synthetic_imu()
    batch = run_batch(imu, MODEL, METHODS, m3_from=start)
    tr, stream = _stream(imu, start=start)
    _assert_equal(stream, batch, range(len(imu)))
    m3 = batch['M3'].valid
    first = max(start, K_IPA)
    assert not m3[:first].any() and m3[first].all()
    assert not np.asarray(batch['M3'].aligned)[:first].any()
    assert all(not r['M3'].valid.any() for r in stream[:first])
    # M2 untouched by M3's start; M3's correction works from the start on
    full = run_batch(imu, MODEL, METHODS)
    np.testing.assert_array_equal(batch['M2'].fingertips, full['M2'].fingertips)
    assert np.nanmax(np.abs(batch['M3'].fingertips[first:]
                            - batch['M2'].fingertips[first:])) > 1e-4
    if start > K_IPA:           # from the late start, not M3 from the initial pose
        assert np.nanmax(np.abs(batch['M3'].fingertips[start:]
                                - full['M3'].fingertips[start:])) > 1e-6
        assert tr.fusion.m3_from == start and tr.fusion.m3.active


def test_standby_is_m3_from_the_start():
    imu = synthetic_imu()
    full = run_batch(imu, MODEL, METHODS)
    same = run_batch(imu, MODEL, METHODS, m3_from=0)
    for m in METHODS:
        np.testing.assert_array_equal(same[m].fingertips, full[m].fingertips)
    tr, stream = _stream(imu, start=0)
    _assert_equal(stream, full, range(len(imu)))


def test_not_started_runs_no_m3_and_stop_restart():
    imu = synthetic_imu()
    tr = HandTracker(MODEL, imu.rate, mag_rate=imu.mag_rate, m3_from=None)
    calls = []
    tr.fusion.m3.update = lambda *a, **k: calls.append(1)
    tr.fusion.m3.track = lambda *a, **k: calls.append(1)
    for k in range(500):
        q6, q9, q3, valid, ev = tr.fusion.update(imu.t[k], imu.gyr[k], imu.acc[k],
                                                 imu.mag[k], imu.present[k])
        assert q3 is None
        r = tr.solver.update(q6, q9, 'M3', q3)
        assert not r.valid.any() and not r.aligned
    assert not calls and tr.fusion.m3.chain is None and tr.fusion.mount[0, 0] == 1.0
    assert tr.fusion._pose is not None            # the initial pose kept, cheaply
    # stopped after running: no M3 output; started again: valid from that sample on, the
    # batch path started there gives the same numbers from it on
    tr, stream = _stream(imu, start=400, stop=800, restart=1000)
    assert all(not r['M3'].valid.any() for r in stream[800:1000])
    assert all(r['M2'].valid.any() for r in stream[800:1000])
    np.testing.assert_array_equal(stream[1000]['M3'].valid, stream[1000]['M2'].valid)
    assert stream[1000]['M3'].valid.sum() >= 4
    batch = run_batch(imu, MODEL, METHODS, m3_from=1000)
    _assert_equal(stream, batch, range(1000, len(imu)))


def test_start_m3_without_m3_is_an_error():
    tr = HandTracker(MODEL, 100.0, m3=False)
    with pytest.raises(ValueError, match='m3=False'):
        tr.fusion.start_m3()
    with pytest.raises(ValueError, match='m3_from'):
        HandTracker(MODEL, 100.0, m3_from=-1)


# ---------------------------------------------------------------- hand_composed
def _composed(ctx, session, switch_at=None, diag_at=(), **params):
    """A hand_composed node in this process fed the session's frames (no DDS traffic);
    ``method`` set to M3 before frame ``switch_at``. Returns (node, samples, results,
    diagnostics values before / after the switch)."""
    from handtrack_ros.nodes.composed import HandComposedNode
    master, slave = os.openpty()
    tty.setraw(slave)
    over = [Parameter('port', value=os.ttyname(slave)), Parameter('rate', value=100.0),
            Parameter('mag_rate', value=100.0)]
    over += [Parameter(k, value=v) for k, v in params.items()]
    node = HandComposedNode(context=ctx, parameter_overrides=over)
    samples, results, diag = [], [], []
    update = node.solver.update
    track = node._track

    def solve(*a, **k):
        r = update(*a, **k)
        results.append(r)
        return r

    def tracked(s):
        samples.append(s)
        track(s)

    node.solver.update = solve
    node._track = tracked
    node.pub_diag.publish = lambda raw: diag.append(raw)
    try:
        dev = VirtualDevice(session.imu)
        ds = DriverStream()
        for k in range(len(dev)):
            if k in diag_at:
                node._on_diag()
            if k == switch_at:
                node._on_diag()
                res = node.set_parameters([Parameter('method', value='M3')])
                assert res[0].successful
            for s in ds.feed(dev.frame(k), 1_000_000_000 + k * 10_000_000):
                node._on_sample(s)
        node._on_diag()
    finally:
        node._loop.stop()
        node.destroy_node()
        for fd in (master, slave):
            os.close(fd)
    return node, samples, results, diag


def _values(raw):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message
    msg = deserialize_message(raw, DiagnosticArray)
    st = [s for s in msg.status if s.name.endswith('pipeline')][0]
    return st, {kv.key: kv.value for kv in st.values}


def _reference(node, samples, switch, standby):
    """The core's streaming path on the samples the node tracked, with the node's
    settings, M3 started before sample ``switch`` (from the start with standby). (The
    core's streaming path equals its batch path, late starts included: the tests above;
    on these driver-decoded sessions M2's batch path differs from streaming by up to
    5e-6 m at and after the initial pose, on main as well, so the node is compared with
    streaming.)"""
    imu = _imu_of(samples)
    tr = HandTracker(MODEL, node.fusion.rate, mag_rate=node.fusion.fusion.mag_rate,
                     params=node.ip_params, neutral_check=node.neutral_check,
                     gate_limits=node.gate_limits, m3_from=0 if standby else None)
    out = []
    for k in range(len(imu)):
        if k == switch and not standby:
            tr.fusion.start_m3()
        out.append(tr.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k],
                             methods=METHODS))
    return out


def _imu_of(samples):
    return ImuStreams(np.array([s.stamp_ns * 1e-9 for s in samples]),
                      np.array([s.gyr for s in samples]), np.array([s.acc for s in samples]),
                      np.array([s.mag for s in samples]),
                      np.array([s.present for s in samples]))


@pytest.mark.parametrize('standby', [False, True])
def test_composed_live_switch_to_m3(ctx, standby):
    """Switched to M3 at frame 500 (the initial pose at 3 s): without standby M3 starts at
    that frame and equals the core's M3 started there; with standby M3 from the start. No
    fingertip valid before M3 has its initial pose, no frame lost."""
    session = synthetic_session(7.0, 100.0, rest=4.0, seed=3)
    switch = 500
    node, samples, results, diag = _composed(ctx, session, switch, m3_standby=standby)
    assert len(results) == len(samples) == len(session.imu)
    k_sw = switch           # every frame is tracked at once (rates configured)
    assert node.fusion.m3_from == (0 if standby else k_sw)
    ref = _reference(node, samples, k_sw, standby)
    for k in range(len(samples)):
        m = 'M3' if k >= k_sw else 'M2'
        r = results[k]
        assert r.method == m
        np.testing.assert_array_equal(r.valid, ref[k][m].valid, err_msg=str(k))
        a, b = r.fingertips, ref[k][m].fingertips
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
        if np.isfinite(a).any():
            assert np.nanmax(np.abs(a - b)) <= 1e-9, k
    assert results[k_sw].valid.all()
    before, after = _values(diag[0])[1], _values(diag[-1])
    assert before['m3_standby'] == ('true' if standby else 'false')
    assert before['m3_state'] == ('standby' if standby else 'off')
    assert after[1]['m3_state'] == 'running' and after[1]['method'] == 'M3'


def test_composed_m3_before_the_initial_pose_is_invalid_until_it(ctx):
    """Switched to M3 before the initial pose without standby: invalid (with the reason in
    /diagnostics) until the pose, then the core's M3 started at the switch."""
    session = synthetic_session(5.0, 100.0, rest=4.0, seed=4)
    node, samples, results, diag = _composed(ctx, session, 100, diag_at=(200,))
    ref = _reference(node, samples, 100, False)
    k_ipa = int(np.argmax([r['M2'].valid.all() for r in ref]))
    assert k_ipa > 100 and node.events == 1
    assert not any(r.valid.any() for r in results[:k_ipa]) and results[k_ipa].valid.all()
    for k in range(100, len(samples)):
        np.testing.assert_array_equal(results[k].valid, ref[k]['M3'].valid)
        a, b = results[k].fingertips, ref[k]['M3'].fingertips
        if np.isfinite(a).any():
            assert np.nanmax(np.abs(a - b)) <= 1e-9, k
    st, v = _values(diag[0])
    assert v['m3_state'] == 'off' and v['method'] == 'M2'
    st, v = _values(diag[1])            # switched, before the pose: WARN with the reason
    assert v['m3_state'] == 'waiting for the initial pose' and st.level == b'\x01'
    assert v['aligned'] == 'false' and v['fingers_valid_now'] == 'none'


def test_solver_node_without_m3_orientations_is_invalid_with_a_reason(ctx):
    """hand_solver with M3 behind a segment_fusion that runs without M3 (m3_standby false:
    segment_orientations_m3 all invalid): no fingertip valid, WARN naming the cause; M2
    from the same frames is valid."""
    from handtrack_ros.nodes.solver_node import HandSolverNode
    imu = synthetic_imu()
    tr = HandTracker(MODEL, imu.rate, mag_rate=imu.mag_rate, m3_from=None)
    frames = []
    for k in range(K_IPA + 5):
        q6, q9, q3, valid, ev = tr.fusion.update(imu.t[k], imu.gyr[k], imu.acc[k],
                                                 imu.mag[k], imu.present[k])
        frames.append((q6, q9))
    none = np.full((17, 4), np.nan)
    node = HandSolverNode(context=ctx, parameter_overrides=[Parameter('method', value='M3')])
    diag = []
    node.pub_diag.publish = diag.append
    try:
        for m in ('M3', 'M2'):
            node.set_parameters([Parameter('method', value=m)])
            for k in range(K_IPA, K_IPA + 5):
                node._ring[k] = (frames[k][0], frames[k][1], none)
                if k == K_IPA:
                    assert node._align(k)
                node._solve(k, frames[k][0], frames[k][1], none)
                assert node._last_valid.all() == (m == 'M2'), (m, k)
            node._on_diag()
    finally:
        node.destroy_node()
    st, v = _values_of(diag[0], 'tracking')
    assert st.level == b'\x01' and 'no M3 orientations' in st.message
    assert v['fingers_valid_now'] == 'none'
    st, v = _values_of(diag[1], 'tracking')
    assert 'M2' in st.message and v['fingers_valid_now'] == 'F1 F2 F3 F4 F5'


def _values_of(raw, what):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message
    msg = deserialize_message(raw, DiagnosticArray)
    st = [s for s in msg.status if s.name.endswith(what)][0]
    return st, {kv.key: kv.value for kv in st.values}


def test_started_late_into_faults_equals_batch_and_flags_what_m2_flags():
    """M3 started at 550, just before a segment's long run of NaN (600-700, re-initialised),
    a rejected acceleration and magnetometer sample, an unplugged strip (900-1000) and a
    NaN sample (1200): streaming = batch, and M3 never flags a fingertip valid that the
    same faults make M2 flag invalid."""
    from test_batch_stream import synthetic_imu as faulty
    imu = faulty()
    imu.gyr[600:700, 9] = np.nan
    imu.acc[700, 2, 1] = 1e3
    imu.mag[800, 12] = np.inf
    batch = run_batch(imu, MODEL, METHODS, m3_from=550)
    _, stream = _stream(imu, start=550)
    _assert_equal(stream, batch, range(len(imu)))
    m2, m3 = batch['M2'].valid, batch['M3'].valid
    assert not (m3 & ~m2).any()
    assert not m3[:550].any() and m3[550:600].all()
    assert not m3[600:, 2].any()                  # F3: waits for an initial pose
    assert m3[1001:, [0, 1, 3, 4]].any()          # the others recover after the unplug
