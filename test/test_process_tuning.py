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
