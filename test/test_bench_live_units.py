"""handtrack-bench-live's per-thread CPU split (no DDS)."""
import os
import threading
import time

from handtrack_ros.tools.bench_live import _thread_share, thread_cpu


def test_thread_cpu_splits_main_and_other_threads():
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            pass
    before = thread_cpu(os.getpid())
    t0 = time.monotonic()
    th = threading.Thread(target=spin, daemon=True)
    th.start()
    time.sleep(0.6)                  # the main thread sleeps, the other one spins
    after = thread_cpu(os.getpid())
    stop.set()
    th.join()
    share = _thread_share(before, after, time.monotonic() - t0)
    assert set(before) >= {'main'} and 'python' in after
    # a thread that spins shows (a generous margin: a shared machine), a sleeping one not
    assert share.get('python', 0.0) > 20.0
    assert share.get('main', 0.0) < share['python']


def test_thread_cpu_of_a_gone_process_is_empty():
    assert thread_cpu(2 ** 22 + 12345) == {}


def test_thread_profile_sees_the_work_of_other_threads(tmp_path):
    """``--profile NODE`` must show the serial reader's work, not only the executor's wait."""
    import pstats
    import subprocess
    import sys
    (tmp_path / 'probe_mod.py').write_text(
        'import threading\n'
        'def reader_work():\n'
        '    return sum(i * i for i in range(200000))\n'
        'th = threading.Thread(target=reader_work)\n'
        'th.start()\n'
        'th.join()\n'
        'raise SystemExit(3)\n')
    out = tmp_path / 'p.prof'
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join(
        [str(tmp_path), os.environ.get('PYTHONPATH', '')])}
    r = subprocess.run([sys.executable, '-m', 'handtrack_ros.tools.thread_profile', str(out),
                        'probe_mod'], env=env, capture_output=True, timeout=60)
    assert r.returncode == 3, r.stderr.decode()
    funcs = {f[2]: v for f, v in pstats.Stats(str(out)).stats.items()}
    assert 'reader_work' in funcs and funcs['reader_work'][3] > 0.0     # its cumulative time


def test_proc_stat_steal_and_total():
    from handtrack_ros.tools.bench_live import parse_proc_stat
    hz = os.sysconf('SC_CLK_TCK')
    text = ('cpu  100 5 50 1000 10 1 2 37 0 0\n'
            'cpu0 50 2 25 500 5 0 1 20 0 0\n'
            'intr 12345\n')
    got = parse_proc_stat(text)
    assert got['steal'] == 37 / hz
    assert got['total'] == (100 + 5 + 50 + 1000 + 10 + 1 + 2 + 37) / hz


def test_proc_stat_without_cpu_line_is_an_error():
    import pytest
    from handtrack_ros.tools.bench_live import parse_proc_stat
    with pytest.raises(ValueError):
        parse_proc_stat('intr 1\n')


def test_task_sched_counters():
    from handtrack_ros.tools.bench_live import parse_task_sched
    status = ('Name:\tpython3\nvoluntary_ctxt_switches:\t812\n'
              'nonvoluntary_ctxt_switches:\t17\n')
    got = parse_task_sched(status, '123456789 2500000000 999\n')
    assert got == {'nvcsw': 17.0, 'vcsw': 812.0, 'run_delay': 2.5}


def test_reader_sched_of_this_process_counts_other_threads():
    from handtrack_ros.tools.bench_live import reader_sched
    stop = threading.Event()
    live = threading.Thread(target=lambda: [time.sleep(0.001) for _ in range(20)] and
                            stop.wait(5.0))
    live.start()
    try:
        time.sleep(0.1)
        got = reader_sched(os.getpid())
        assert got['vcsw'] >= 20           # it slept 20 times: voluntary switches
    finally:
        stop.set()
        live.join()


def test_stall_clusters_group_late_frames():
    import numpy as np
    from handtrack_ros.tools.bench_live import stall_clusters
    frame = np.arange(100, 3100)
    lat = np.full(len(frame), 0.5)
    lat[1000:1012] = np.linspace(20.0, 4.0, 12)     # one stall at 1.0 s, 12 late frames
    lat[2500] = 3.5                                 # one late frame at 2.5 s
    proc = np.full(len(frame), 0.4)
    proc[1000] = 9.0
    got = stall_clusters(lat, frame, 1000.0, 3.0, proc, lambda i: float(i))
    assert [c['late'] for c in got] == [12, 1]
    assert got[0]['t'] == 1.0 and got[0]['peak'] == 20.0 and got[0]['proc'] == 9.0
    assert got[0]['steal'] == 1000.0
    assert got[1]['t'] == 2.5
    assert stall_clusters(np.full(5, 1.0), np.arange(5), 1000.0, 3.0) == []


def test_steal_watch_samples_and_brackets():
    from handtrack_ros.tools.bench_live import StealWatch
    w = StealWatch(0.01).start()
    time.sleep(0.1)
    w.stop()
    assert len(w.t) >= 3
    v = w.values()
    assert 0.0 <= v['steal_pct'] <= 100.0 and v['steal_max_ms'] >= 0.0
    assert w.around(w.t[len(w.t) // 2]) >= 0.0


def test_gc_in_run_counts_passes_after_the_start():
    from handtrack_ros.tools.bench_live import gc_in_run
    sup = '/hand/hand_composed: supervisor'
    diag = [(100, sup, 0, 'ok', {'gc_collections_total': '7', 'gc_pause_ms_max': '2.5'}),
            (200, sup, 0, 'ok', {'gc_collections_total': '8', 'gc_pause_ms_max': '2.5'}),
            (300, sup, 0, 'ok', {'gc_collections_total': '11', 'gc_pause_ms_max': '4.0'}),
            (250, '/hand/other: pipeline', 0, 'ok', {'frames_total': '3'})]
    assert gc_in_run(diag, 150) == {'hand_composed': (4, 4.0)}
    assert gc_in_run(diag, 50) == {'hand_composed': (11, 4.0)}
    assert gc_in_run([], 0) == {}


def test_slow_frames_of_the_timing_log():
    """The composed node's frames processed in over 2 ms, in time order, from its
    timing_log rows (stamp, read, start, end; ns)."""
    import numpy as np
    from handtrack_ros.tools.bench_live import slow_frames
    n = 50
    tm = np.zeros((n, 4), dtype=np.int64)
    tm[:, 0] = 5_000_000_000 + np.arange(n) * 1_000_000
    tm[:, 2] = np.arange(n) * 1_000_000
    tm[:, 3] = tm[:, 2] + 300_000                       # 0.3 ms each
    tm[30, 3] = tm[30, 2] + 8_000_000                   # the aligning frame
    tm[10, 3] = tm[10, 2] + 2_500_000
    tm[20, 3] = tm[20, 2] + 2_000_000                   # not over 2 ms
    got = slow_frames(tm[::-1].copy())
    assert [round(t, 3) for t, _ in got] == [0.010, 0.030]
    assert [round(m, 1) for _, m in got] == [2.5, 8.0]
    assert slow_frames(tm[:0]) == []


def test_variant_items_for_the_harness_and_named_threads():
    import argparse
    import pytest
    from handtrack_ros.tools.bench_live import parse_variant
    name, v = parse_variant('h=rt=50,dev=49,rec=0,thr:dds.ev=51,composed.deadline_periods:=0')
    assert name == 'h'
    assert (v['realtime'], v['device_rt'], v['recorder_rt']) == (50, 49, 0)
    assert v['thread_rt'] == {'dds.ev': 51}
    assert v['params'] == {'composed': {'deadline_periods': '0'}}
    _, plain = parse_variant('base=')
    assert plain['device_rt'] is None and plain['recorder_rt'] is None   # = the chain's
    for bad in ('x=dev=100', 'x=rec=high', 'x=thr:dds.ev=0', 'x=thr:=5', 'x=bogus'):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_variant(bad)


def test_set_named_fifo_of_a_gone_process_sets_nothing():
    from handtrack_ros.tools.bench_live import set_named_fifo
    assert set_named_fifo(2 ** 22 + 12345, {'dds.': 51}) == 0
    assert set_named_fifo(os.getpid(), {}) == 0


def test_burst_is_a_big_cluster_or_a_slow_frame_other_than_the_aligning_one():
    from handtrack_ros.tools.bench_live import has_burst
    quiet = {'stalls': [{'late': 8}], 'slow': [(3.01, 3.5)], 'big_clusters': 0}
    assert not has_burst(quiet)                  # the aligning frame alone
    assert has_burst({**quiet, 'big_clusters': 1})
    assert has_burst({**quiet, 'stalls': [{'late': 25}]})
    assert has_burst({**quiet, 'slow': [(1.80, 4.2), (3.01, 3.5)]})
    # two slow frames near the alignment: only the one nearest 3.0 s is the aligning frame
    assert has_burst({**quiet, 'slow': [(2.75, 19.7), (3.01, 2.1)]})
    assert has_burst({**quiet, 'slow': [(3.01, 2.1), (3.25, 4.0)]})
    assert not has_burst({'stalls': [], 'slow': []})
