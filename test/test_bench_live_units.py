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
