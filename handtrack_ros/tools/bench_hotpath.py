"""handtrack-bench-hotpath: CPU per frame of hand_composed's hot path, step by step.

The node is built in this process on an idle pseudo-terminal; the frames of a synthetic
session (17 IMUs, magnetometer every 10th frame at 1 kHz) are handed to its reader's
``_handle`` one read each, as fast as it takes them, from this thread: decode (parser,
TimeSync, conversion to SI), FusionStage, solver, serialising and publishing (no
subscriber), with ``perf_counter`` around each step. No pty hop, no scheduling: what a
frame costs the reader thread, which is what drains a backlog after a late wake-up.
Then the CPU per read of a pty at the same rate, by ``SerialTransport.read`` and by
pyserial's ``read(1)`` + ``in_waiting`` + ``read(n)`` (the transport's read before).
Not a test: it prints a table (p50 / mean / p99 in microseconds).
"""
from __future__ import annotations

import argparse
from collections import defaultdict
import os
from pathlib import Path
import tempfile
import time
import tty

import numpy as np

__all__ = ['main', 'measure']

STEPS = (('stream.parser', 'feed', 'decode: parser (sync, CRC, unpack)'),
         ('stream.timesync', 'update', 'decode: TimeSync'),
         ('stream', 'convert', 'decode: SI and calibration'),
         ('fusion', 'update', 'FusionStage.update'),
         ('solver', 'update', 'SolverStage.update'),
         ('out', 'fingertips_raw', 'fingertips serialised'),
         ('pub_tips', 'publish', 'fingertips published'),
         ('out', 'joint_states_raw', 'joint_states serialised'),
         ('pub_joints', 'publish', 'joint_states published'))


def _timed(acc: list, on: list, f):
    def w(*a, **k):
        t = time.perf_counter_ns()
        r = f(*a, **k)
        if on[0]:
            acc.append(time.perf_counter_ns() - t)
        return r
    return w


def measure(rate: float = 1000.0, seconds: float = 3.0, warmup: float = 5.0,
            method: str = 'M2') -> dict[str, np.ndarray]:
    """Per-step times (ns) of ``seconds`` of frames after ``warmup`` seconds (the chain
    aligns after 3 s of rest); key 'frame' is the whole read's handling."""
    import rclpy
    from ..driver.virtual_device import VirtualDevice
    from .synthetic import synthetic_session
    mag_every = max(1, int(round(rate / 100.0)))
    sess = synthetic_session(warmup + seconds, rate, rest=4.0, seed=1, mag_every=mag_every,
                             noise=True)
    dev = VirtualDevice(sess.imu)
    frames = [dev.frame(i) for i in range(len(dev))]
    master, slave = os.openpty()
    tty.setraw(slave)
    tmp = Path(tempfile.mkdtemp(prefix='bench_hotpath_'))
    link = tmp / 'tty'
    os.symlink(os.ttyname(slave), link)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=['--ros-args', '-p', f'port:={link}', '-p', f'rate:={rate}',
                                  '-p', f'mag_rate:={rate / mag_every}', '-p',
                                  f'method:={method}'])
    from ..nodes.composed import HandComposedNode
    node = HandComposedNode(context=ctx)
    try:
        acc: dict[str, list] = defaultdict(list)
        on = [False]
        handle = node._loop._handle
        n0 = int(warmup * rate)
        for f in frames[:n0]:
            handle(f)
        if node.fusion is None:
            raise RuntimeError('bench_hotpath: the node did not start tracking')
        for path, name, label in STEPS:
            obj = node
            for part in path.split('.'):
                obj = getattr(obj, part)
            setattr(obj, name, _timed(acc[label], on, getattr(obj, name)))
        whole = acc['frame']
        on[0] = True
        for f in frames[n0:]:
            t = time.perf_counter_ns()
            handle(f)
            whole.append(time.perf_counter_ns() - t)
        return {k: np.array(v) for k, v in acc.items()}
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        os.close(master)
        os.close(slave)
        link.unlink()
        tmp.rmdir()


def read_cost(rate: float = 1000.0, frame_bytes: int = 240, seconds: float = 2.0,
              pyserial: bool = False) -> tuple[float, int]:
    """CPU (thread time) per read of a pty written ``frame_bytes`` every 1/rate s, with
    :meth:`SerialTransport.read <handtrack_ros.driver.transport.SerialTransport.read>`
    or (``pyserial``) with pyserial's ``read(1)``, ``in_waiting``, ``read(n)`` as the
    transport read before; (microseconds per read, reads)."""
    import threading
    from ..driver.transport import SerialTransport
    master, slave = os.openpty()
    tty.setraw(slave)
    tr = SerialTransport(os.ttyname(slave), 921600, timeout=0.05)
    tr.open()
    stop = threading.Event()

    def writer() -> None:
        t0 = time.perf_counter()
        k = 0
        while not stop.is_set():
            wait = t0 + k / rate - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            os.write(master, b'\x55' * frame_bytes)
            k += 1
    th = threading.Thread(target=writer, daemon=True)
    th.start()
    ser = tr._ser
    n = 0
    try:
        c0 = time.thread_time()
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            if pyserial:
                first = ser.read(1)
                if first and ser.in_waiting:
                    ser.read(ser.in_waiting)
            else:
                tr.read()
            n += 1
        cpu = time.thread_time() - c0
    finally:
        stop.set()
        th.join()
        tr.close()
        os.close(master)
        os.close(slave)
    return cpu / max(n, 1) * 1e6, n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='handtrack-bench-hotpath',
                                 description=__doc__.split('\n')[0])
    ap.add_argument('--rate', type=float, default=1000.0, help='frame rate, Hz (default 1000)')
    ap.add_argument('--seconds', type=float, default=3.0,
                    help='seconds of frames measured after the warm-up (default 3)')
    ap.add_argument('--method', default='M2')
    ap.add_argument('--read-seconds', type=float, default=2.0,
                    help='seconds of a pty at --rate read by SerialTransport and by '
                    'pyserial\'s read as before, CPU per read (0: off; default 2)')
    opt = ap.parse_args(argv)
    t = measure(opt.rate, opt.seconds, method=opt.method)
    from .bench_live import _uptime
    print(f'handtrack-bench-hotpath: hand_composed, {opt.rate:g} Hz, {opt.method}, '
          f'{len(t["frame"])} frames; {_uptime()}')
    print(f'{"step":40s} {"p50 us":>8s} {"mean us":>8s} {"p99 us":>8s}')
    for k in ['frame'] + [s[2] for s in STEPS]:
        v = t[k] * 1e-3
        print(f'{k:40s} {np.percentile(v, 50):8.1f} {v.mean():8.1f} '
              f'{np.percentile(v, 99):8.1f}')
    if opt.read_seconds > 0:
        for label, old in (('SerialTransport.read', False),
                           ('pyserial read(1) + in_waiting + read(n)', True)):
            us, n = read_cost(opt.rate, seconds=opt.read_seconds, pyserial=old)
            print(f'serial read, {label}: {us:.1f} us CPU per read ({n} reads)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
