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
