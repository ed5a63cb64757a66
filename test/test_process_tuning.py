"""The ``process.*`` parameters every node declares (runtime.ProcessTuning): the collector
and spin modes are accepted, put in force and reported in ``<node>: supervisor``; a bad value stops
the node with a one-line message; process-wide SCHED_FIFO reaches every thread or falls
back to normal scheduling with a warning."""
import os
import subprocess
import sys
import textwrap

from driver_helpers import ROOT, env

from handtrack_ros.tools.live_chain import ChainRecorder, LiveChain

DOMAIN = 166 + (os.getpid() % 3)
SOLVER = 'handtrack_ros.nodes.solver_node'


def _supervisor_values(rec: ChainRecorder, name: str, until, timeout: float = 20.0):
    """The values of the latest ``/hand/<name>: supervisor`` status once ``until(values)``."""
    found = {}

    def ready():
        for _, n, _, _, values in rec.data.diagnostics:
            if n == f'{rec.namespace}/{name}: supervisor':
                found.clear()
                found.update(values)
        return bool(found) and until(found)
    rec.spin_for(timeout, ready)
    return found


def test_gc_idle_is_applied_and_reported(tmp_path):
    with LiveChain(DOMAIN, tmp_path / 'logs') as chain:
        rec = ChainRecorder(DOMAIN, raw=False, raw_stamps=False)
        try:
            chain.start_node('hand_solver', SOLVER, {'process.gc': 'idle',
                                                     'process.gc_period': 0.1,
                                                     'process.spin': 'event',
                                                     'diagnostics_period': 0.5})
            values = _supervisor_values(
                rec, 'hand_solver', lambda v: int(v.get('gc_collections_total', 0)) >= 5)
        finally:
            rec.close()
        log = chain.log('hand_solver')
    assert values.get('process.gc') == 'idle', (values, log)
    # back to Python after each event: the loop's collector passes still run
    assert values.get('process.spin') == 'event', values
    # automatic passes are off: the ones counted are the executor loop's, ten a second
    assert int(values['gc_collections_total']) >= 5, (values, log)
    assert values['process.scheduling'] == 'other'
    assert float(values['gc_pause_ms_max']) > 0.0


def test_shared_file_mode_is_freeze_and_bad_mode_refused(tmp_path):
    with LiveChain(DOMAIN, tmp_path / 'logs') as chain:
        rec = ChainRecorder(DOMAIN, raw=False, raw_stamps=False)
        try:
            # the shared parameter file sets process.* in its '/**' section
            chain.start_node('hand_solver', SOLVER, {'diagnostics_period': 0.5},
                             params_file=ROOT / 'config' / 'hand.yaml')
            values = _supervisor_values(rec, 'hand_solver', lambda v: True)
        finally:
            rec.close()
    assert values.get('process.gc') == 'freeze', values
    assert values.get('process.spin') == 'batch', values
    bad = subprocess.run([sys.executable, '-m', SOLVER, '--ros-args', '-r', '__ns:=/hand',
                          '-p', 'process.gc:=sometimes'], cwd=ROOT, env=env(DOMAIN),
                         capture_output=True, text=True, timeout=60)
    text = bad.stdout + bad.stderr
    assert bad.returncode == 1, text
    assert "'process.gc'" in text and 'sometimes' in text, text


def test_process_realtime_reaches_every_thread_or_falls_back():
    code = textwrap.dedent('''
        import os, threading, time
        from handtrack_ros.nodes.runtime import set_process_realtime
        class Log:
            def warning(self, text):
                print('WARNING', text)
        ev = threading.Event()
        t = threading.Thread(target=ev.wait, daemon=True)
        t.start()
        got = set_process_realtime(7, Log())
        pol = {int(tid): os.sched_getscheduler(int(tid))
               for tid in os.listdir('/proc/self/task')}
        ev.set()
        print('RESULT', got, sorted(set(pol.values())) == [os.SCHED_FIFO], len(pol))
    ''')
    out = subprocess.run([sys.executable, '-c', code], cwd=ROOT, env=env(DOMAIN),
                         capture_output=True, text=True, timeout=60)
    text = out.stdout + out.stderr
    line = [x for x in out.stdout.splitlines() if x.startswith('RESULT')]
    assert line, text
    _, got, all_fifo, n = line[0].split()
    assert int(n) >= 2, text
    if got == 'fifo:7':
        assert all_fifo == 'True', text         # both threads, not only the caller
    else:
        assert got == 'other' and 'WARNING process.realtime_priority 7' in text, text


# ---------------------------------------------------------------- process.dds_priority
import pytest                                                      # noqa: E402

from handtrack_ros.nodes import runtime                            # noqa: E402
from handtrack_ros.nodes.runtime import (check_dds_priority, dds_priority_in_force,  # noqa
                                         dds_threads, DdsPriorityError, ProcessTuning,
                                         thread_names)

DDS_DOMAIN = 150 + (os.getpid() % 5)       # this file's DDS tests below: 150-154


def _fake_tasks(root, names):
    for tid, name in names.items():
        (root / str(tid)).mkdir()
        (root / str(tid) / 'comm').write_text(name + '\n')
    (root / '999').mkdir()                  # a thread that ended while listed: no comm
    return str(root)


def test_dds_threads_are_selected_by_name(tmp_path):
    names = thread_names(_fake_tasks(tmp_path, {
        10: 'python', 11: 'dds.ev.0', 12: 'dds.udp.7400', 13: 'dds.shm.wdog',
        14: 'python3', 15: 'ddsx', 16: 'dds.asyn.0.0'}))
    assert names[11] == 'dds.ev.0' and 999 not in names
    assert dds_threads(names) == [11, 12, 13, 16]
    assert dds_threads(names, 'dds.ev') == [11]
    assert thread_names(str(tmp_path / 'absent')) == {}
    # this process's own threads are found (the caller among them)
    assert threading_native_id() in thread_names()


def threading_native_id():
    import threading
    return threading.get_native_id()


@pytest.mark.parametrize('rt, dds, want', [
    (0, 0, 0), (0, -1, 0),                  # normal scheduling: no FIFO for DDS either
    (50, -1, 51), (99, -1, 99),             # auto: one above, at most 99
    (50, 0, 50),                            # the same as the process
    (50, 60, 60), (50, 50, 50)])
def test_dds_priority_in_force(rt, dds, want):
    assert dds_priority_in_force(rt, dds) == want


def test_dds_priority_must_not_be_below_the_process_or_without_fifo():
    check_dds_priority(50, 0)
    check_dds_priority(50, -1)
    check_dds_priority(0, -1)
    check_dds_priority(50, 50)
    with pytest.raises(DdsPriorityError, match='below process.realtime_priority 50'):
        check_dds_priority(50, 49)
    with pytest.raises(DdsPriorityError, match='needs process.realtime_priority'):
        check_dds_priority(0, 60)
    with pytest.raises(DdsPriorityError):
        ProcessTuning('freeze', 1.0, 50, '', 'batch', 10)


class _Log:
    def __init__(self):
        self.lines = []

    def warning(self, text):
        self.lines.append(text)

    def info(self, text):
        self.lines.append(text)


def _tuning(monkeypatch, rt, dds, refuse=False):
    calls = []

    def fake_set(tid, policy, param):
        if refuse and tid != 0:
            raise PermissionError(1, 'Operation not permitted')
        calls.append((tid, policy, param.sched_priority))
    monkeypatch.setattr(runtime.os, 'sched_setscheduler', fake_set)
    t = ProcessTuning('default', 1.0, rt, '', 'batch', dds)
    t.scheduling = f'fifo:{rt}' if rt else 'other'     # as apply() leaves it when allowed
    t._log = _Log()
    return t, calls


def test_refresh_sets_new_dds_threads_once_above_the_process(monkeypatch):
    t, calls = _tuning(monkeypatch, 50, -1)
    names = {1: 'python', 2: 'dds.ev.0', 3: 'dds.shm.7003'}
    assert t.refresh_dds(names) == 2
    assert calls == [(2, runtime.os.SCHED_FIFO, 51), (3, runtime.os.SCHED_FIFO, 51)]
    # a later look: only the thread that appeared since
    assert t.refresh_dds({**names, 4: 'dds.udp.7411', 5: 'python'}) == 1
    assert calls[-1] == (4, runtime.os.SCHED_FIFO, 51) and len(calls) == 3
    v = t.values()
    assert v['process.dds_scheduling'] == 'fifo:51' and v['process.dds_threads'] == 3


def test_refresh_leaves_dds_threads_alone_when_same_or_no_fifo(monkeypatch):
    names = {1: 'python', 2: 'dds.ev.0'}
    for rt, dds, sched in ((50, 0, 'fifo:50'), (0, -1, 'other')):
        t, calls = _tuning(monkeypatch, rt, dds)
        assert t.refresh_dds(names) == 0 and calls == []
        assert t.dds_scheduling == sched
        assert t.dds_refresher() is None        # nothing for the executor loop to do
    # the process's FIFO refused at start-up: the DDS threads are not raised either
    t, calls = _tuning(monkeypatch, 50, -1)
    t.scheduling = 'other'
    assert t.refresh_dds(names) == 0 and calls == []


def test_refresh_refused_falls_back_with_one_warning(monkeypatch):
    t, calls = _tuning(monkeypatch, 50, 70, refuse=True)
    names = {1: 'python', 2: 'dds.ev.0'}
    assert t.refresh_dds(names) == 0
    assert t.refresh_dds({**names, 3: 'dds.udp.1'}) == 0
    warnings = [x for x in t._log.lines if 'process.dds_priority 70' in x]
    assert len(warnings) == 1 and 'not allowed' in warnings[0]
    assert t.values()['process.dds_scheduling'] == 'refused'


def test_refresher_looks_again_at_doubling_intervals(monkeypatch):
    t, calls = _tuning(monkeypatch, 50, -1)
    now = [100.0]
    monkeypatch.setattr(runtime.time, 'monotonic', lambda: now[0])
    looks = []
    monkeypatch.setattr(t, 'refresh_dds', lambda names=None: looks.append(now[0]) or 0)
    tick = t.dds_refresher()
    for step in range(2000):                 # 200 s of executor loop turns, 0.1 s apart
        now[0] = 100.0 + 0.1 * step
        tick()
    gaps = [round(b - a, 1) for a, b in zip(looks, looks[1:])]
    assert round(looks[0] - 100.0, 1) == runtime.DDS_REFRESH_FIRST_S
    assert gaps[:5] == [1.0, 2.0, 4.0, 8.0, 16.0]
    assert max(gaps) == runtime.DDS_REFRESH_MAX_S and len(looks) < 15


def test_dds_threads_of_a_real_process_get_their_priority_or_fall_back():
    """A thread named like Fast DDS's (prctl PR_SET_NAME) gets one above the process's
    FIFO priority; the others keep the process's. Without CAP_SYS_NICE: the warning of
    process.realtime_priority and normal scheduling, the DDS thread untouched."""
    code = textwrap.dedent('''
        import ctypes, os, threading
        from handtrack_ros.nodes.runtime import ProcessTuning
        class Log:
            def warning(self, text):
                print('WARNING', text)
            def info(self, text):
                print('INFO', text)
        libc = ctypes.CDLL(None)
        ready, ev = threading.Event(), threading.Event()
        tid = []
        def body():
            libc.prctl(15, b'dds.ev.0', 0, 0, 0)       # PR_SET_NAME
            tid.append(threading.get_native_id())
            ready.set()
            ev.wait()
        t = threading.Thread(target=body, daemon=True)
        t.start()
        ready.wait()
        tune = ProcessTuning('default', 1.0, 7, '', 'batch', -1)
        tune.apply(Log())
        prio = {int(x): os.sched_getparam(int(x)).sched_priority
                for x in os.listdir('/proc/self/task')}
        ev.set()
        others = sorted({p for x, p in prio.items() if x != tid[0]})
        print('RESULT', tune.scheduling, tune.dds_scheduling, prio[tid[0]], others)
    ''')
    out = subprocess.run([sys.executable, '-c', code], cwd=ROOT, env=env(DDS_DOMAIN),
                         capture_output=True, text=True, timeout=60)
    text = out.stdout + out.stderr
    line = [x for x in out.stdout.splitlines() if x.startswith('RESULT')]
    assert line, text
    _, sched, dds_sched, dds_prio, *others = line[0].split(maxsplit=4)
    if sched == 'fifo:7':
        assert dds_sched == 'fifo:8' and dds_prio == '8', text
        assert others == ['[7]'], text
    else:
        assert sched == 'other' and dds_sched == 'other' and dds_prio == '0', text
        assert 'WARNING process.realtime_priority 7' in text, text


@pytest.mark.parametrize('params, words', [
    (['process.dds_priority:=100'], ["'process.dds_priority'", '100', 'out of range']),
    (['process.dds_priority:=60'], ['process.dds_priority 60', 'needs']),
    (['process.realtime_priority:=50', 'process.dds_priority:=40'],
     ['process.dds_priority 40', 'below process.realtime_priority 50'])])
def test_wrong_dds_priority_is_a_startup_error(params, words):
    argv = [sys.executable, '-m', SOLVER, '--ros-args', '-r', '__ns:=/hand']
    for p in params:
        argv += ['-p', p]
    bad = subprocess.run(argv, cwd=ROOT, env={**env(DDS_DOMAIN), 'HANDTRACK_ROSOUT_WAIT': '0'},
                         capture_output=True, text=True, timeout=60)
    text = bad.stdout + bad.stderr
    assert bad.returncode == 1, text
    for w in words:
        assert w in text, text
    assert 'Traceback' not in text, text
