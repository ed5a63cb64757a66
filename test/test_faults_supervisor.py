"""The supervisor over real DDS: a raising stage drops its frames only, the node goes on, and
/diagnostics says so; a fault the node cannot recover from ends it with exit code 2 and a
one-line reason; a silent device shows as "no ... for N s".

A fault is injected into a real node process through a wrapper script (written into
tmp_path) that patches a stage of :mod:`handtrack_ros.core.pipeline` or the driver's
stream, then runs the node's ``main``. The device is the virtual base unit on a pty.
"""
from __future__ import annotations

import os
from pathlib import Path
import signal
import sys
import textwrap
import time

import numpy as np
import pytest

from handtrack_ros.core.model import SEGMENTS
from handtrack_ros.tools.live_chain import (ChainRecorder, LiveChain, save_session_npz,
                                            separate_chain_matched)
from handtrack_ros.tools.synthetic import synthetic_session

RATE = 100.0
MAG_EVERY = 2
FAULT_N = 10                            # calls of the patched stage that raise
# the fault starts with the first call after the test has seen this many frames of
# valid fingertips in a row (the chain aligned and tracking: what the fault interrupts)
TRACKING_FRAMES = 60
# the three-process chain runs at 50 Hz: on a 2-core machine shared with other tests its
# frame assembly stays clear of the overload that blanks frames at 100 Hz (issue 10, 1.)
SEP_RATE = 50.0
DIAG = 0.25
SUPERVISION = {'diagnostics_period': DIAG, 'supervisor.no_data_warn': 0.5,
               'supervisor.no_data_error': 1.5}


WHAT = {'imu_driver': 'data from the device', 'hand_composed': 'data from the device',
        'segment_fusion': 'IMU messages', 'hand_solver': 'orientation messages'}


@pytest.fixture
def domain():
    return 50 + (os.getpid() % 5) * 2


PATCH_STAGE = '''
import os
from handtrack_ros.core import pipeline
_log = open({log!r}, 'w')
_n = [0]
_t = [0.0]
_k0 = [None]
_fusion_update = pipeline.FusionStage.update
_solver_update = pipeline.SolverStage.update


def _raise(i):
    # FAULT_N calls from the first one after the test created the trigger file
    if _k0[0] is None:
        if not os.path.exists({go!r}):
            return
        _k0[0] = i
    if i < _k0[0] + {n}:
        _log.write(repr(_t[0]) + '\\n')
        _log.flush()
        raise RuntimeError(f'injected fault at call {{i}}')


def fusion_update(self, t, *args, **kwargs):
    _t[0] = t
    if {stage!r} == 'fusion':
        i = _n[0]
        _n[0] += 1
        _raise(i)
    return _fusion_update(self, t, *args, **kwargs)


def solver_update(self, *args, **kwargs):
    if {stage!r} == 'solver':
        i = _n[0]
        _n[0] += 1
        _raise(i)
    return _solver_update(self, *args, **kwargs)


pipeline.FusionStage.update = fusion_update
pipeline.SolverStage.update = solver_update
'''

PATCH_FEED = '''
from handtrack_ros.driver import stream
_feed = stream.DriverStream.feed
_n = [0]


def feed(self, data, host_ns):
    _n[0] += 1
    if _n[0] > {after}:
        raise {exc}('injected reader fault')
    return _feed(self, data, host_ns)


stream.DriverStream.feed = feed
'''


def trigger(fault_log: Path) -> Path:
    """The file whose creation starts the injected fault (PATCH_STAGE)."""
    return fault_log.with_suffix('.go')


def wrapper(tmp_path: Path, module: str, patch: str) -> Path:
    """A script that applies ``patch`` and runs ``module``'s main (argv passed on)."""
    p = tmp_path / f'faulty_{module.rsplit(".", 1)[1]}.py'
    p.write_text(textwrap.dedent(patch) + textwrap.dedent(f'''
        import sys
        from {module} import main
        sys.exit(main())
        '''), encoding='utf-8')
    return p


def start_script(chain: LiveChain, name: str, script: Path, params: dict):
    argv = [sys.executable, str(script), '--ros-args', '-r', f'__ns:={chain.namespace}']
    for k, v in params.items():
        argv += ['-p', f'{k}:={v}']
    return chain.start(name, argv)


def statuses(rec: ChainRecorder, name: str):
    """The statuses ``<node>: <what>`` of the recorder's namespace (named by the node's
    fully qualified name, ``/hand/segment_fusion: frames``)."""
    full = f'{rec.namespace.rstrip("/")}/{name}'
    return [d for d in rec.data.diagnostics if d[1] == full]


def assert_recovers(st: np.ndarray, valid: np.ndarray, fault: np.ndarray, order: np.ndarray,
                    context: str = '', spare: int = 0, after_frames: int = 100,
                    reinit: bool = False):
    """Frames ``fault`` (stamps) are not published valid, frames before were valid, and
    every fingertip is valid again within 2 frames after the last faulty one and for the
    next second. ``spare``: frames of that second (and of the 50 before the fault) that
    may be absent or invalid for a reason other than the fault (the three-process chain
    under CPU contention: an incomplete frame, counted by segment_fusion). ``reinit``: the
    fusion never saw the faulty frames and they are more than hold_time (50 ms): every
    segment was re-initialised, so no fingertip is valid in the next second instead (until
    the next initial pose, which does not come in it)."""
    assert len(fault) == FAULT_N, fault
    for s in fault:
        hit = st == s
        assert not valid[hit].any(), f'faulty frame {s} published valid'
    k = {int(s): i for i, s in enumerate(order)}
    kf = [k[int(s)] for s in fault]
    # consecutive calls of the stage: consecutive frames, unless the frame assembly
    # emitted one out of order under load
    assert kf == sorted(kf) and kf[-1] - kf[0] < FAULT_N + 5, \
        f'faulty frames: {fault.tolist()} {order[kf[0] - 2:kf[-1] + 3].tolist()}'
    lut = {int(s): v for s, v in zip(st, valid)}

    def bad(stamps):
        return [(i, None if lut.get(int(s)) is None else lut[int(s)].tolist())
                for i, s in enumerate(stamps)
                if lut.get(int(s)) is None or not lut[int(s)].all()]

    before = bad(order[kf[0] - 50:kf[0]])
    assert len(before) <= spare, f'not tracking before the fault: {before} {context}'
    if reinit:
        after = [int(s) for s in order[kf[-1] + 1:kf[-1] + 1 + after_frames]]
        assert len(after) == after_frames
        out = [s for s in after if s in lut]
        assert len(out) >= after_frames - spare, (len(out), context)
        assert not any(lut[s].any() for s in out), 'a fingertip valid after the gap'
        return
    # within 2 frames after the last faulty one
    assert not bad(order[kf[-1] + 2:kf[-1] + 3]), f'not valid 2 frames after the fault'
    # and for the next second (well before the session's second lap, which starts with a
    # new initial pose)
    after = order[kf[-1] + 3:kf[-1] + 3 + after_frames]
    assert len(after) == after_frames
    invalid = bad(after)
    assert len(invalid) <= spare, f'frames (after the fault + 3) invalid: {invalid} {context}'


def assert_error_reported(rec: ChainRecorder, node: str, stage: str):
    sup = statuses(rec, f'{node}: supervisor')
    assert sup, f'no {node}: supervisor status'
    err = [d for d in sup if d[2] == 2 and d[4]['exceptions_total'] == str(FAULT_N)]
    assert err, [(d[2], d[3]) for d in sup[-5:]]
    v = err[-1][4]
    assert v[f'exceptions.{stage}'] == str(FAULT_N)
    assert v['last_exception'].startswith('RuntimeError: injected fault'), v
    assert v['last_exception_time'] != 'none'
    assert f'{FAULT_N} exceptions' in err[-1][3]
    # and nothing else was counted: the count rises from 0 to FAULT_N and stays there
    counts = [int(d[4]['exceptions_total']) for d in sup]
    assert counts[0] == 0 and counts[-1] == FAULT_N and sorted(counts) == counts, counts


def assert_silence_reported(rec: ChainRecorder, node: str, t_stop: int, t_cont: int):
    """WARN, then ERROR 'no ... for N s' while the device is stopped; gone once it
    streams again."""
    allst = statuses(rec, f'{node}: supervisor')
    sup = [d for d in allst if t_stop < d[0] < t_cont]
    assert sup, f'no {node}: supervisor status after the device stopped'
    ages = []
    for _, _, level, text, v in sup:
        age = float(v['data_age_s'])
        ages.append(age)
        recent = v['last_exception_age_s'] != 'none' and float(v['last_exception_age_s']) < 10
        want = max(2 if recent else 0, 0 if age < 0.5 else 1 if age < 1.5 else 2)
        assert level == want, (level, text, v)
        if age >= 0.5:
            assert f'no {WHAT[node]} for {age:.1f} s' in text, text
    assert any(0.5 <= a < 1.5 for a in ages) and max(ages) >= 1.5, ages
    # from the first status after the device continued that has data again (a loaded
    # node reports it a second or more later: run_and_silence waits for it), none says
    # "no ..." any more
    back = [k for k, d in enumerate(allst)
            if d[0] > t_cont and float(d[4]['data_age_s']) < 0.5]
    assert back, [(d[2], d[3]) for d in allst if d[0] > t_cont]
    after = allst[back[0]:]
    assert len(after) >= 2 and all('no ' not in d[3] for d in after), \
        [(d[2], d[3]) for d in after]


def tracking(rec: ChainRecorder, frames: int) -> bool:
    """The last ``frames`` fingertip messages received are valid, every finger."""
    tips = rec.data.tips
    return len(tips) >= frames and all(all(t[3]) for t in tips[-frames:])


def run_and_silence(chain, rec, link, npz, fault_log: Path, node_names):
    """Play until the chain tracks (TRACKING_FRAMES valid frames in a row), start the
    fault (the trigger file next to ``fault_log``), play until it has passed and 1.5 s
    more, then SIGSTOP the device (the port stays open, no byte comes) and wait until
    every node reported the silence at ERROR, and let it stream again until every node
    has reported data again; returns the stop and continue times (ns)."""
    chain.start_device(npz, link, None, ['--loop'])
    # the session loops (a new initial pose each lap): 60 s are several chances to align
    if not rec.spin_for(60.0, lambda: tracking(rec, TRACKING_FRAMES)):
        st = [(d[1], d[4]['state']) for d in rec.data.diagnostics if 'state' in d[4]]
        raise AssertionError(
            f'the chain never tracked for {TRACKING_FRAMES} frames before the fault: '
            f'{len(rec.data.tips)} fingertip messages, initial-pose events '
            f'{len(rec.data.events)}, last state {st[-1] if st else None}')
    trigger(fault_log).touch()
    end = time.monotonic() + 60.0
    after = None
    while time.monotonic() < end and (after is None or time.monotonic() < after):
        rec.spin_for(0.2)
        for n in node_names:
            assert chain.alive(n), f'{n} died: ' + chain.log(n)[-3000:]
        if after is None and fault_log.exists() and \
                len(fault_log.read_text().split()) >= FAULT_N:
            after = time.monotonic() + 1.5
    assert after is not None, 'the fault was never reached'
    os.killpg(chain.procs['virtual_device'].pid, signal.SIGSTOP)
    t_stop = time.perf_counter_ns()
    rec.spin_for(8.0, lambda: all(
        any(d[0] > t_stop and float(d[4]['data_age_s']) >= 1.5
            for d in statuses(rec, f'{n}: supervisor')) for n in node_names))
    os.killpg(chain.procs['virtual_device'].pid, signal.SIGCONT)
    t_cont = time.perf_counter_ns()

    def streaming_again(n: str) -> bool:
        # a status with data again, and two more after it
        sup = [d for d in statuses(rec, f'{n}: supervisor') if d[0] > t_cont]
        back = [k for k, d in enumerate(sup) if float(d[4]['data_age_s']) < 0.5]
        return bool(back) and len(sup) - back[0] >= 3
    rec.spin_for(30.0, lambda: all(streaming_again(n) for n in node_names))
    return t_stop, t_cont


def test_separate_chain_raising_fusion_stage(tmp_path, domain):
    """10 frames raise in segment_fusion's FusionStage: they are not published, the node
    goes on, /diagnostics counts 10; the filters never saw them, a gap of 200 ms (more
    than hold_time): every segment is re-initialised, no fingertip is valid after it (until
    the next initial pose) and the gates' diagnostics say so; a device that stops shows as
    "no ... for N s" in all three nodes."""
    session = synthetic_session(12.0, SEP_RATE, rest=4.0, seed=3, mag_every=MAG_EVERY)
    npz = save_session_npz(session.imu, tmp_path / 'session.npz')
    link = tmp_path / 'ttyHAND'
    fault_log = tmp_path / 'fault.txt'
    script = wrapper(tmp_path, 'handtrack_ros.nodes.fusion_node', PATCH_STAGE.format(
        log=str(fault_log), go=str(trigger(fault_log)), n=FAULT_N, stage='fusion'))
    nodes = ('imu_driver', 'segment_fusion', 'hand_solver')
    with LiveChain(domain, tmp_path / 'logs') as chain:
        rec = ChainRecorder(domain, raw=False)
        try:
            chain.start_node('imu_driver', 'handtrack_ros.nodes.driver_node',
                             {'port': str(link), 'reconnect_interval': 0.05,
                              'expected_rate': SEP_RATE, **SUPERVISION})
            start_script(chain, 'segment_fusion', script,
                         {'rate': SEP_RATE, 'rate_from_stamps': 'false',
                          'mag_rate': SEP_RATE / MAG_EVERY, **SUPERVISION})
            # a recorder stalled under load loses no fingertips to keep-last 5
            chain.start_node('hand_solver', 'handtrack_ros.nodes.solver_node',
                             {'method': 'M2', 'output_depth': 500, **SUPERVISION})
            assert rec.wait_graph({'forearm/imu/data_raw': (1, 2),
                                   'segment_orientations_m3': (1, 1),
                                   'fingertips': (1, 1)}, 30.0), \
                chain.log('segment_fusion')[-3000:]
            ok, seen = rec.wait_matched(separate_chain_matched(False), 60.0)
            assert ok, 'the chain did not match up: ' + seen
            t_stop, t_cont = run_and_silence(chain, rec, link, npz, fault_log, nodes)
            for n in nodes:
                assert chain.alive(n), chain.log(n)[-3000:]
            log = chain.log('segment_fusion')
        finally:
            rec.close()
    fault = np.array([round(float(x) * 1e9) for x in fault_log.read_text().split()],
                     dtype=np.int64)
    order = np.array(rec.data.raw_order, dtype=np.int64)
    # the float t of the frame maps back to its stamp within a microsecond (the recorder
    # may have missed a raw message under load: then the fault's own stamp is used)
    near = [int(np.argmin(np.abs(order - f))) for f in fault]
    fault = np.array([order[j] if abs(order[j] - f) < 2000 else f
                      for j, f in zip(near, fault)], dtype=np.int64)
    order = np.unique(np.concatenate([order, fault]))
    st, _, _, valid = rec.data.tip_arrays()
    frames = statuses(rec, 'segment_fusion: frames')
    assert_recovers(st, valid, fault, order, str(frames[-1][4]) if frames else '',
                    spare=3, after_frames=int(SEP_RATE), reinit=True)
    # (before the device stops: its silence is a gap of its own after it resumes)
    gates = [d for d in statuses(rec, 'segment_fusion: gates') if d[0] < t_stop]
    assert gates and int(gates[-1][4]['filter_resets_total']) >= len(SEGMENTS), gates[-1]
    assert gates[-1][4]['awaiting_initial_pose'] == ' '.join(SEGMENTS), gates[-1]
    assert_error_reported(rec, 'segment_fusion', 'frame')
    # logged once with its traceback, then counted
    assert log.count('Traceback') == 1, log[-3000:]
    for n in nodes:
        assert_silence_reported(rec, n, t_stop, t_cont)


def test_composed_raising_solver_stage(tmp_path, domain):
    """The same in hand_composed, with the solver stage raising."""
    session = synthetic_session(12.0, RATE, rest=4.0, seed=3, mag_every=MAG_EVERY)
    npz = save_session_npz(session.imu, tmp_path / 'session.npz')
    link = tmp_path / 'ttyHAND'
    fault_log = tmp_path / 'fault.txt'
    script = wrapper(tmp_path, 'handtrack_ros.nodes.composed', PATCH_STAGE.format(
        log=str(fault_log), go=str(trigger(fault_log)), n=FAULT_N, stage='solver'))
    with LiveChain(domain + 1, tmp_path / 'logs') as chain:
        rec = ChainRecorder(domain + 1, raw=False, raw_stamps=False)
        try:
            start_script(chain, 'hand_composed', script,
                         {'port': str(link), 'reconnect_interval': 0.05, 'rate': RATE,
                          'mag_rate': RATE / MAG_EVERY, **SUPERVISION})
            assert rec.wait_graph({'fingertips': (1, 1)}, 30.0), \
                chain.log('hand_composed')[-3000:]
            t_stop, t_cont = run_and_silence(chain, rec, link, npz, fault_log,
                                            ('hand_composed',))
            assert chain.alive('hand_composed'), chain.log('hand_composed')[-3000:]
            log = chain.log('hand_composed')
        finally:
            rec.close()
    st, _, _, valid = rec.data.tip_arrays()
    # the faulty frames' stamps from the float time the fusion got (within 1 us): no
    # fingertips were published for them
    fault = np.array([round(float(x) * 1e9) for x in fault_log.read_text().split()],
                     dtype=np.int64)
    assert all(np.min(np.abs(st - f)) > 1e6 for f in fault), 'a faulty frame was published'
    # the frame order around the fault: stamps one period apart, the faulty ones included
    near = st[(st > fault[0] - 1e9) & (st < fault[-1] + 1.1e9)]
    order = np.sort(np.concatenate([near, fault]))
    assert np.all(np.diff(order) < 1.5e9 / RATE), 'a frame is missing around the fault'
    assert_recovers(st, valid, fault, order)
    assert_error_reported(rec, 'hand_composed', 'frame')
    assert log.count('Traceback') == 1, log[-3000:]
    assert_silence_reported(rec, 'hand_composed', t_stop, t_cont)


@pytest.mark.parametrize('module,name,exc,says', [
    ('handtrack_ros.nodes.composed', 'hand_composed', 'ValueError',
     'read failed on every call'),
    ('handtrack_ros.nodes.driver_node', 'imu_driver', 'ValueError',
     'read failed on every call'),
    ('handtrack_ros.nodes.composed', 'hand_composed', 'SystemExit',
     'reader thread of'),
])
def test_unrecoverable_reader_fault_stops_the_node(tmp_path, domain, module, name, exc, says):
    """The reader raising on every read, or the reader thread ending: the node exits
    with code 2 and a one-line reason (never a live node with a dead reader)."""
    link = tmp_path / 'ttyHAND'
    script = wrapper(tmp_path, module, PATCH_FEED.format(after=50, exc=exc))
    with LiveChain(domain, tmp_path / 'logs') as chain:
        p = start_script(chain, name, script,
                         {'port': str(link), 'reconnect_interval': 0.05,
                          'supervisor.fail_exit_after': 1.0})
        chain.start_device('builtin', link, None, ['--loop'])
        try:
            code = p.wait(timeout=40)
        except Exception:
            pytest.fail('the node did not stop: ' + chain.log(name)[-3000:])
        log = chain.log(name)
    assert code == 2, log[-3000:]
    fatal = [ln for ln in log.splitlines() if ln.startswith('[FATAL]')]
    assert len(fatal) == 1, log[-3000:]
    assert f'{name}: stopping: ' in fatal[0] and says in fatal[0], fatal[0]
    assert 'injected reader fault' in fatal[0] or exc == 'SystemExit'


@pytest.mark.parametrize('module,name', [('handtrack_ros.nodes.composed', 'hand_composed'),
                                         ('handtrack_ros.nodes.driver_node', 'imu_driver')])
def test_a_port_gone_for_good_stops_the_node(tmp_path, domain, module, name):
    """The device streams 3 s and goes away with its pty: with supervisor.port_timeout
    the node stops (exit code 2, one line); without it, it waits for the port."""
    link = tmp_path / 'ttyHAND'
    with LiveChain(domain, tmp_path / 'logs') as chain:
        p = chain.start_node(name, module, {'port': str(link), 'reconnect_interval': 0.05,
                                            'supervisor.port_timeout': 1.0})
        waits = chain.start_node('patient', module, {'port': str(link),
                                                     'reconnect_interval': 0.05})
        chain.start_device('builtin', link, None, ['--run-time', '3'])
        try:
            code = p.wait(timeout=40)
        except Exception:
            pytest.fail('the node did not stop: ' + chain.log(name)[-3000:])
        log = chain.log(name)
        assert waits.poll() is None, chain.log('patient')[-3000:]
    assert 'opened ' in log, log[-3000:]                 # it had the port first
    assert code == 2, log[-3000:]
    fatal = [ln for ln in log.splitlines() if ln.startswith('[FATAL]')]
    assert len(fatal) == 1, log[-3000:]
    assert f'{name}: stopping: port {link} not open for ' in fatal[0], fatal[0]
    assert '(supervisor.port_timeout)' in fatal[0]


# ---------------------------------------------------------------- the guard itself (no DDS)
@pytest.fixture
def sup():
    import rclpy
    from handtrack_ros.nodes.supervisor import Supervisor
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_unit())
    node = rclpy.create_node('guarded', context=ctx)
    yield Supervisor(node, 1.0, what='frames')
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def domain_unit() -> int:
    return 59


def status(sup, now=None):
    level, text, values = sup.status(now)
    return level[0], text, values


def test_guard_counts_and_goes_on(sup):
    calls = []

    def frame(i):
        calls.append(i)
        if 3 <= i < 6:
            raise ZeroDivisionError('float division by zero')
        return i

    g = sup.guard(frame, 'frame', data=True)
    out = [g(i) for i in range(10)]
    assert calls == list(range(10))                     # every frame was tried
    assert out == [0, 1, 2, None, None, None, 6, 7, 8, 9]
    k = sup.stages.index('frame')
    assert sup.errors[k] == 3 and sup.total == 3 and sup.streak[k] == 0
    assert sup.inputs == 10
    assert sup.last_text == 'ZeroDivisionError: float division by zero'
    assert sup.fatal_reason is None
    level, text, v = status(sup, )
    assert level == 2 and text.startswith('3 exceptions, last ZeroDivisionError in frame')
    assert v['exceptions.frame'] == 3 and v['last_exception_stage'] == 'frame'
    # past the hold time the level returns to OK, the count stays
    level, text, v = status(sup, sup.last_mono + 11.0)
    assert level == 2                           # no input for 11 s meanwhile
    sup.inputs += 1
    level, text, v = status(sup, sup.last_mono + 11.0)
    assert level == 0 and '3 exceptions' in text and v['exceptions_total'] == 3


def test_a_stage_failing_on_every_call_stops_the_node(sup):
    from handtrack_ros.nodes.supervisor import FAIL_EXIT_MIN_CALLS

    def bad():
        raise ValueError('no\nway')

    g = sup.guard(bad, 'read')
    sup.fail_exit_after = 0.0
    for _ in range(FAIL_EXIT_MIN_CALLS - 1):
        g()
    assert sup.fatal_reason is None             # a short run is not enough
    g()
    assert sup.fatal_reason is not None and '\n' not in sup.fatal_reason
    assert sup.fatal_reason.startswith('read failed on every call')
    assert 'ValueError: no way' in sup.fatal_reason


def test_no_data_levels(sup):
    t0 = sup._t_progress
    assert status(sup, t0)[0] == 0
    assert status(sup, t0 + 0.9)[0] == 0        # supervisor.no_data_warn: 1 s
    level, text, _ = status(sup, t0 + 1.2)
    assert level == 1 and text == 'no frames for 1.2 s'
    level, text, _ = status(sup, t0 + 6.0)
    assert level == 2 and text == 'no frames for 6.0 s'
    sup.inputs += 1
    assert status(sup, t0 + 6.5)[:2] == (0, 'ok')


def test_a_short_drop_keeps_valid_fingertips_within_2_cm():
    """A dropped frame is a gap for the filters: after 1 or 5 dropped frames during
    motion (up to hold_time), every fingertip is valid and stays within 2 cm of the
    fault-free run; after 10 or 50 the segments are re-initialised and no fingertip is
    valid any more (this session has no later initial pose): never valid and wrong."""
    from handtrack_ros.core.model import load_subject
    from handtrack_ros.tools.drop_study import drop_error, stream_with_drops
    model = load_subject()
    imu = synthetic_session(11.0, RATE, rest=4.0, seed=3, mag_every=MAG_EVERY).imu
    ref = stream_with_drops(imu, model, set(), 'M2', RATE, RATE / MAG_EVERY)
    assert ref[1][800:].all()
    for n, bound in ((1, 0.005), (5, 0.02)):
        mx, med, vf = drop_error(imu, model, 800, n, 'M2', RATE, RATE / MAG_EVERY, ref)
        assert vf == 1.0 and 0 < mx < bound, (n, mx)
    for n in (10, 50):
        mx, med, vf = drop_error(imu, model, 800, n, 'M2', RATE, RATE / MAG_EVERY, ref)
        assert vf == 0.0 and np.isnan(mx), (n, mx, vf)


def test_an_unguarded_callback_is_counted_and_the_node_goes_on(tmp_path, domain):
    """A service handler that raises (no guard of its own): counted as stage 'executor',
    reported, and the node keeps serving."""
    from std_srvs.srv import Trigger
    script = wrapper(tmp_path, 'handtrack_ros.nodes.fusion_node', '''
        from handtrack_ros.nodes import fusion_node
        _n = [0]
        _orig = fusion_node.SegmentFusionNode._on_start_alignment


        def handler(self, request, response):
            _n[0] += 1
            if _n[0] == 1:
                raise KeyError('injected service fault')
            return _orig(self, request, response)


        fusion_node.SegmentFusionNode._on_start_alignment = handler
        ''')
    with LiveChain(domain + 1, tmp_path / 'logs') as chain:
        rec = ChainRecorder(domain + 1, raw=False, raw_stamps=False)
        try:
            start_script(chain, 'segment_fusion', script, {'diagnostics_period': DIAG})
            cli = rec.node.create_client(Trigger, 'start_alignment')
            assert rec.spin_for(30.0, lambda: cli.service_is_ready()), \
                chain.log('segment_fusion')[-3000:]
            first = cli.call_async(Trigger.Request())
            rec.spin_for(2.0, lambda: any(
                d[4].get('exceptions.executor') == '1'
                for d in statuses(rec, 'segment_fusion: supervisor')))
            second = cli.call_async(Trigger.Request())
            assert rec.spin_for(10.0, lambda: second.done()), chain.log('segment_fusion')
            assert second.result().success
            assert chain.alive('segment_fusion')
        finally:
            rec.close()
    sup = statuses(rec, 'segment_fusion: supervisor')
    last = sup[-1][4]
    assert last['exceptions.executor'] == '1' and last['exceptions_total'] == '1', last
    assert last['last_exception'] == "KeyError: 'injected service fault'"
    assert sup[-1][2] == 2
