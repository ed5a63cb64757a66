"""handtrack-bench-live: throughput, latency and CPU of the live chain over real DDS.

For 17 IMUs at 100 Hz, 250 Hz and 1 kHz, the virtual device plays a synthetic session
through a pseudo-terminal into either

* ``separate``: imu_driver -> segment_fusion -> hand_solver, each its own process
  (34 raw messages + 2 orientation messages per frame on the wire), or
* ``composed``: hand_composed (serial port to fingertips in one process),

and a subscriber in this process stands in for the FES controller. Reported per run:
frames delivered / sent (fingertips received for distinct frames / frames written since the
first one the chain saw, up to the end of the session), end-to-end latency p50 / p99 / max
(serial frame written -> fingertips received; both on CLOCK_MONOTONIC, the fingertips
stamp is mapped back to the frame via the send log), and CPU per process in % of one core
(from /proc/<pid>/stat).

``--profile NODE`` runs that node (driver, fusion, solver or composed) under cProfile in
the first run that has it and prints where its time goes. Not a test: it prints a table.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import pstats
import sys
import tempfile
import time

import numpy as np

from .live_chain import (ChainRecorder, LiveChain, load_send_log, map_stamps,
                         save_session_npz)
from .synthetic import synthetic_session
from ..nodes.runtime import set_realtime

__all__ = ['main', 'run_one']

MODULES = {'driver': 'handtrack_ros.nodes.driver_node',
           'fusion': 'handtrack_ros.nodes.fusion_node',
           'solver': 'handtrack_ros.nodes.solver_node',
           'composed': 'handtrack_ros.nodes.composed'}
NODE_NAMES = {'driver': 'imu_driver', 'fusion': 'segment_fusion', 'solver': 'hand_solver',
              'composed': 'hand_composed'}


def _node_argv(module: str, params: dict, profile: Path | None) -> list[str]:
    argv = [sys.executable]
    if profile is not None:
        argv += ['-m', 'cProfile', '-o', str(profile)]
    argv += ['-m', module, '--ros-args', '-r', '__ns:=/hand']
    for k, v in params.items():
        v = ('true' if v else 'false') if isinstance(v, bool) else v
        argv += ['-p', f'{k}:={v}']
    return argv


def run_one(mode: str, rate: float, duration: float, domain: int, workdir: Path,
            profile: str | None = None, executor_note: str = '', rest: float = 4.0,
            realtime: int = 0) -> dict:
    """One measurement; returns the row of the table (and the profile path, if any).

    ``rest``: seconds of still initial pose at the start of the session; with the default
    (longer than the 3 s the detector needs) the chain aligns and the solver does its full
    work for the rest of the run. ``realtime``: SCHED_FIFO priority of the composed node's
    reader thread and of this process's receiving thread (0: normal scheduling)."""
    mag_every = max(1, int(round(rate / 100.0)))
    session = synthetic_session(duration, rate, rest=rest, seed=1, mag_every=mag_every,
                                noise=True)
    npz = save_session_npz(session.imu, workdir / f'session_{int(rate)}.npz')
    link = workdir / f'tty_{mode}_{int(rate)}'
    send_log = workdir / f'send_{mode}_{int(rate)}.npz'
    prof_path = None
    rec = None
    row = {'mode': mode, 'rate': rate}
    timing = workdir / f'timing_{mode}{"_rt" if realtime else ""}_{int(rate)}.npy'
    if realtime:
        row['mode'] = f'{mode}/rt'
    with LiveChain(domain, workdir / f'logs_{mode}_{int(rate)}') as chain:
        try:
            rec = ChainRecorder(domain, fes_only=True)
            sched = os.sched_getparam(0).sched_priority, os.sched_getscheduler(0)
            if realtime:
                set_realtime(realtime)
            if mode == 'separate':
                nodes = [('driver', {'port': str(link), 'reconnect_interval': 0.05,
                                     'expected_rate': rate}),
                         ('fusion', {'rate': rate, 'rate_from_stamps': False,
                                     'mag_rate': rate / mag_every}),
                         ('solver', {'method': 'M2'})]
            else:
                nodes = [('composed', {'port': str(link), 'reconnect_interval': 0.05,
                                       'rate': rate, 'mag_rate': rate / mag_every,
                                       'method': 'M2', 'realtime_priority': realtime,
                                       'timing_log': str(timing)})]
            for key, params in nodes:
                pp = None
                if profile == key:
                    pp = prof_path = workdir / f'{key}_{mode}_{int(rate)}.prof'
                chain.start(NODE_NAMES[key], _node_argv(MODULES[key], params, pp))
            topics = {'fingertips': (1, 1)}
            if mode == 'separate':
                topics.update({'forearm/imu/data_raw': (1, 1), 'segment_orientations': (1, 1),
                               'f5d/imu/data_raw': (1, 1)})
            if not rec.wait_graph(topics, 30.0):
                row['error'] = 'graph did not come up'
                return row
            # a 0.5 s second lap, so that the port closing at the end of playback cannot
            # take the last session frames with it
            chain.start_device(npz, link, send_log,
                               ['--loop', '--run-time', str(duration + 0.5)])
            rec.spin_for(1.5)
            chain.cpu_mark()
            # CPU over the session's middle, while the device still plays (it stops at
            # duration + 0.5 s after its start, 1.5 s before the mark)
            cpu_at = time.monotonic() + duration - 2.0
            deadline = time.monotonic() + duration + 10.0
            while chain.alive('virtual_device') and time.monotonic() < deadline:
                rec.spin_for(0.2)
                if time.monotonic() > cpu_at and 'cpu' not in row:
                    row['cpu'] = chain.cpu_share()
            if 'cpu' not in row:
                row['cpu'] = chain.cpu_share()
            rec.spin_for(1.0)
        finally:
            if realtime:
                os.sched_setscheduler(0, sched[1], os.sched_param(sched[0]))
            if rec is not None:
                rec.close()
    log = load_send_log(send_log)
    st, recv, _, valid = rec.data.tip_arrays()
    if len(st) == 0:
        row['error'] = 'no fingertips received'
        return row
    n = len(session.imu)
    idx = map_stamps(st, log['send_wall_ns'], rate)
    ok = idx < n
    idx, recv, st, valid = idx[ok], recv[ok], st[ok], valid[ok]
    first = int(idx.min())
    sent = n - first
    row['sent'] = sent
    row['delivered'] = len(np.unique(idx))
    lat = (recv - log['send_mono_ns'][idx]) * 1e-6
    np.savez(workdir / f'latency_{mode}_{int(rate)}.npz', frame=idx, stamp_ns=st, latency_ms=lat,
             send_mono_ns=log['send_mono_ns'][idx], recv_ns=recv)
    row['p50'] = float(np.percentile(lat, 50))
    row['p99'] = float(np.percentile(lat, 99))
    row['max'] = float(lat.max())
    row['valid'] = float(valid.all(axis=1).mean())
    if mode == 'composed' and timing.exists() and len(st):
        row['parts'] = _latency_parts(np.load(timing), st, recv, log['send_mono_ns'][idx])
    row['profile'] = prof_path
    return row


def _latency_parts(tm: np.ndarray, stamps, recv, sent) -> dict:
    """Split the composed node's latency per frame (its timing_log joined by stamp):
    written -> read by the node, read -> processing starts (frames ahead of it in the same
    read), processing (core, serialising, publishing), published -> received."""
    if len(tm) == 0:
        return {}
    tm = tm[np.argsort(tm[:, 0])]
    pos = np.clip(np.searchsorted(tm[:, 0], stamps), 0, len(tm) - 1)
    ok = tm[pos, 0] == stamps
    t = tm[pos[ok]]
    parts = {'written->read': t[:, 1] - sent[ok], 'read->start': t[:, 2] - t[:, 1],
             'processing': t[:, 3] - t[:, 2], 'published->received': recv[ok] - t[:, 3]}
    return {k: (float(np.percentile(v, 50)) * 1e-6, float(np.percentile(v, 99)) * 1e-6)
            for k, v in parts.items()}


def _fmt_row(r: dict) -> str:
    if 'error' in r:
        return f"{r['mode']:11s} {r['rate']:7.0f}  {r['error']}"
    cpu = ', '.join(f'{k} {v:.0f}%' for k, v in sorted(r['cpu'].items()))
    loss = r['sent'] - r['delivered']
    return (f"{r['mode']:11s} {r['rate']:7.0f} {r['delivered']:6d}/{r['sent']:<6d} "
            f"{loss:6d} {r['p50']:8.2f} {r['p99']:8.2f} {r['max']:8.1f} {r['valid']:6.2f}   "
            f"{cpu}" + ('' if 'parts' not in r else '\n' + ' ' * 13 + 'p50 / p99 ms: ' +
                        ', '.join(f'{k} {a:.2f} / {b:.2f}' for k, (a, b) in
                                  r['parts'].items())))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='handtrack-bench-live', description=__doc__.split('\n')[0])
    ap.add_argument('--rates', type=float, nargs='+', default=[100.0, 250.0, 1000.0])
    ap.add_argument('--modes', nargs='+', default=['separate', 'composed'],
                    choices=['separate', 'composed'])
    ap.add_argument('--duration', type=float, default=10.0,
                    help='seconds of session per run (default 10)')
    ap.add_argument('--domain', type=int, default=int(os.environ.get('HANDTRACK_BENCH_DOMAIN',
                                                                     '36')))
    ap.add_argument('--rest', type=float, default=4.0,
                    help='still initial pose at the start, s (default 4: the chain aligns '
                    'after 3 s; below 3 s the solver never aligns and idles)')
    ap.add_argument('--realtime', type=int, default=0, metavar='PRIO',
                    help='also run the composed mode with its reader thread (and the '
                    'receiving thread here) under SCHED_FIFO at PRIO (needs CAP_SYS_NICE)')
    ap.add_argument('--profile', choices=tuple(MODULES), default=None,
                    help='run this node under cProfile (first run that has it)')
    ap.add_argument('--workdir', default=None, help='keep logs and send logs here')
    opt = ap.parse_args(argv)
    work = Path(opt.workdir) if opt.workdir else Path(tempfile.mkdtemp(prefix='bench_live_'))
    work.mkdir(parents=True, exist_ok=True)
    print(f'handtrack-bench-live: 17 IMUs, {opt.duration:g} s per run, '
          f'{os.cpu_count()} CPUs, ROS_DOMAIN_ID {opt.domain}, logs in {work}')
    print(f"{'mode':11s} {'rate Hz':>7s} {'delivered/sent':>13s} {'lost':>6s} "
          f"{'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s} {'valid':>6s}   CPU (% of one core)")
    rows = []
    profiled = None
    for mode in opt.modes:
        for rate in opt.rates:
            prof = opt.profile if profiled is None and (
                (mode == 'composed') == (opt.profile == 'composed')) else None
            runs = [0] + ([opt.realtime] if opt.realtime and mode == 'composed' else [])
            for rt in runs:
                r = run_one(mode, rate, opt.duration, opt.domain, work, prof, rest=opt.rest,
                            realtime=rt)
                if r.get('profile'):
                    profiled = r['profile']
                    prof = None
                rows.append(r)
                print(_fmt_row(r), flush=True)
    if profiled is not None and Path(profiled).exists():
        print(f'\ncProfile of {opt.profile} ({profiled}), top 25 by internal time:')
        pstats.Stats(str(profiled)).sort_stats('tottime').print_stats(25)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
