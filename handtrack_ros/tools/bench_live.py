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

Each configuration (``--configs``, default separate 100, 250 and 1000 Hz and composed
1000 Hz) runs ``--runs`` times (default 5), interleaved, and a summary gives min / median /
max of p50, p99 and lost frames and in how many runs the target was met. Before each run
a bare pseudo-terminal is timed at the run's rate (``--floor``, :func:`pty_floor`): the
machine's own write -> read latency, printed beside the 1-minute load average, so that a
tail can be told from a loaded machine. ``--variant NAME=SPEC`` (repeatable) compares
settings run by run in the same minutes: node parameters (``fusion.sensor_qos:=
best_effort``, ``nodes.process.gc:=idle``), environment (``env:FASTDDS_BUILTIN_TRANSPORTS=
SHM``) or SCHED_FIFO for the whole chain (``rt=50``; also ``--realtime``).

``--profile NODE`` runs that node (driver, fusion, solver or composed) under cProfile, in
every thread (:mod:`.thread_profile`), in the first run that has it and prints where its
time goes. Not a test: it prints a table.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import pstats
import sys
import tempfile
import threading
import time
import tty
from typing import Callable

import numpy as np

from .live_chain import (ChainRecorder, LiveChain, load_send_log, map_stamps,
                         save_session_npz)
from .synthetic import synthetic_session

__all__ = ['main', 'run_one']

MODULES = {'driver': 'handtrack_ros.nodes.driver_node',
           'fusion': 'handtrack_ros.nodes.fusion_node',
           'solver': 'handtrack_ros.nodes.solver_node',
           'composed': 'handtrack_ros.nodes.composed'}
NODE_NAMES = {'driver': 'imu_driver', 'fusion': 'segment_fusion', 'solver': 'hand_solver',
              'composed': 'hand_composed'}


def _node_argv(module: str, params: dict, profile: Path | None) -> list[str]:
    argv = [sys.executable]
    if profile is not None:         # every thread (the serial reader is where the work is)
        argv += ['-m', 'handtrack_ros.tools.thread_profile', str(profile), module]
    else:
        argv += ['-m', module]
    argv += ['--ros-args', '-r', '__ns:=/hand']
    for k, v in params.items():
        v = ('true' if v else 'false') if isinstance(v, bool) else v
        argv += ['-p', f'{k}:={v}']
    return argv


def _set_fifo(pid: int, priority: int) -> None:
    """Every thread of process ``pid`` under SCHED_FIFO at ``priority`` (0: SCHED_OTHER)."""
    policy = os.SCHED_FIFO if priority > 0 else os.SCHED_OTHER
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            os.sched_setscheduler(int(tid), policy, os.sched_param(max(priority, 0)))
        except ProcessLookupError:
            pass


def set_named_fifo(pid: int, by_prefix: dict[str, int]) -> int:
    """The threads of process ``pid`` whose name starts with one of the keys of
    ``by_prefix`` under SCHED_FIFO at its value; returns how many were set."""
    if not by_prefix:
        return 0
    n = 0
    try:
        tids = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return 0
    for tid in tids:
        try:
            with open(f'/proc/{pid}/task/{tid}/comm', encoding='utf-8') as fh:
                name = fh.read().strip()
        except OSError:
            continue
        for prefix, prio in by_prefix.items():
            if name.startswith(prefix):
                try:
                    os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(prio))
                    n += 1
                except ProcessLookupError:
                    pass
                break
    return n


def pty_floor(rate: float = 1000.0, seconds: float = 2.0, frame_bytes: int = 400,
              priority: int = 0) -> dict[str, float]:
    """Latency of a bare pseudo-terminal at the moment: a thread writes ``frame_bytes``
    every 1/rate s (paced by sleep, as the virtual device), another reads; write -> read
    p50 / p99 / max in ms. No ROS and no decoding: what the machine alone adds to the
    chain's first step (the kernel hands pty data on in a worker thread of normal
    priority, so a loaded machine delays it whatever our scheduling)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    n = int(rate * seconds)
    sent = np.zeros(n, dtype=np.int64)
    recv = np.zeros(n, dtype=np.int64)

    def reader() -> None:
        if priority:
            _set_fifo_thread(priority)
        got = done = 0
        while done < n:
            chunk = os.read(slave, 65536)
            t = time.perf_counter_ns()
            got += len(chunk)
            k = min(got // frame_bytes, n)
            recv[done:k] = t
            done = k
    th = threading.Thread(target=reader, daemon=True)
    th.start()
    buf = b'\x55' * frame_bytes
    t0 = time.perf_counter()
    try:
        if priority:
            _set_fifo_thread(priority)
        for k in range(n):
            wait = t0 + k / rate - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            sent[k] = time.perf_counter_ns()
            os.write(master, buf)
        th.join(timeout=5.0)
    finally:
        if priority:
            _set_fifo_thread(0)
        os.close(master)
        os.close(slave)
    lat = (recv - sent)[recv > 0] * 1e-6
    if len(lat) == 0:
        return {'floor_p50': float('nan'), 'floor_p99': float('nan')}
    return {'floor_p50': float(np.percentile(lat, 50)),
            'floor_p99': float(np.percentile(lat, 99)), 'floor_max': float(lat.max())}


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds of a process's threads, summed by kind: ``main`` (the thread the process
    started with: the executor in our nodes), ``python`` (other Python threads: the serial
    reader), else the thread's name (Fast DDS names its threads ``dds.*``; digits dropped,
    so that one kind's threads add up)."""
    out: dict[str, float] = {}
    ticks = os.sysconf('SC_CLK_TCK')
    try:
        tids = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f'/proc/{pid}/task/{tid}/stat', encoding='ascii') as fh:
                head, _, rest = fh.read().rpartition(')')
        except OSError:
            continue
        name = head.partition('(')[2]
        kind = ('main' if int(tid) == pid else
                'python' if name.startswith('python') else name.rstrip('0123456789.'))
        parts = rest.split()
        out[kind] = out.get(kind, 0.0) + (int(parts[11]) + int(parts[12])) / ticks
    return out


def parse_proc_stat(text: str) -> dict[str, float]:
    """Machine-wide CPU seconds from the text of /proc/stat (its ``cpu`` line, summed over
    the CPUs): ``steal`` (time the hypervisor ran something else while one of our CPUs
    wanted to run: a stall of whatever thread was on it) and ``total`` (all the fields
    up to steal)."""
    ticks = os.sysconf('SC_CLK_TCK')
    for line in text.splitlines():
        parts = line.split()
        if parts and parts[0] == 'cpu':
            vals = [int(v) for v in parts[1:9]]          # user .. steal
            vals += [0] * (8 - len(vals))
            return {'steal': vals[7] / ticks, 'total': sum(vals) / ticks}
    raise ValueError('no cpu line in /proc/stat text')


def machine_cpu() -> dict[str, float]:
    """:func:`parse_proc_stat` of this machine now (empty if /proc/stat is unreadable)."""
    try:
        with open('/proc/stat', encoding='ascii') as fh:
            return parse_proc_stat(fh.read())
    except (OSError, ValueError):
        return {}


def parse_task_sched(status: str, schedstat: str) -> dict[str, float]:
    """Scheduling counters of one thread from the texts of /proc/PID/task/TID/status and
    .../schedstat: ``nvcsw`` (involuntary context switches: taken off the CPU while it
    wanted to run), ``vcsw`` (voluntary: it waited for data) and ``run_delay`` (seconds
    it was runnable but waited for a CPU, schedstat's second field)."""
    out = {'nvcsw': 0.0, 'vcsw': 0.0, 'run_delay': 0.0}
    for line in status.splitlines():
        key, _, val = line.partition(':')
        if key == 'nonvoluntary_ctxt_switches':
            out['nvcsw'] = float(val)
        elif key == 'voluntary_ctxt_switches':
            out['vcsw'] = float(val)
    fields = schedstat.split()
    if len(fields) >= 2:
        out['run_delay'] = int(fields[1]) * 1e-9
    return out


def reader_sched(pid: int) -> dict[str, float]:
    """:func:`parse_task_sched` summed over the threads of process ``pid`` other than the
    main one whose name starts with ``python`` (the serial reader of imu_driver and
    hand_composed; Fast DDS's threads are named ``dds.*``)."""
    out = {'nvcsw': 0.0, 'vcsw': 0.0, 'run_delay': 0.0}
    try:
        tids = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return out
    for tid in tids:
        base = f'/proc/{pid}/task/{tid}'
        try:
            with open(f'{base}/comm', encoding='ascii') as fh:
                name = fh.read().strip()
            if int(tid) == pid or not name.startswith('python'):
                continue
            with open(f'{base}/status', encoding='ascii') as fh:
                status = fh.read()
            with open(f'{base}/schedstat', encoding='ascii') as fh:
                sched = fh.read()
        except OSError:
            continue
        for k, v in parse_task_sched(status, sched).items():
            out[k] += v
    return out


class StealWatch:
    """Steal time over a run: a thread reads /proc/stat every ``period`` s (its counters
    move in 10 ms ticks) until :meth:`stop`. :meth:`values`: ``steal_pct`` (% of all CPU
    time over the run) and ``steal_max_ms`` (the most stolen in one period, summed over
    the CPUs); :meth:`around` the steal in a window around a moment (CLOCK_MONOTONIC ns),
    to tell a stall the hypervisor caused from one of ours."""

    def __init__(self, period: float = 0.02) -> None:
        self.period = period
        self.t: list[int] = []
        self.steal: list[float] = []
        self.total: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> 'StealWatch':
        self.sample()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        self.sample()

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            self.sample()

    def sample(self) -> None:
        now = machine_cpu()
        if now:
            self.t.append(time.perf_counter_ns())
            self.steal.append(now['steal'])
            self.total.append(now['total'])

    def values(self) -> dict[str, float]:
        if len(self.t) < 2:
            return {}
        total = self.total[-1] - self.total[0]
        steal = self.steal[-1] - self.steal[0]
        return {'steal_pct': 100.0 * steal / total if total > 0 else 0.0,
                'steal_max_ms': 1e3 * float(np.diff(self.steal).max())}

    def around(self, t_ns: int, before: float = 0.1, after: float = 0.02) -> float:
        """ms stolen (summed over the CPUs) between the samples that bracket
        [t - before, t + after]."""
        if len(self.t) < 2:
            return float('nan')
        t = np.asarray(self.t)
        a = max(int(np.searchsorted(t, t_ns - before * 1e9)) - 1, 0)
        b = min(int(np.searchsorted(t, t_ns + after * 1e9)), len(t) - 1)
        return 1e3 * (self.steal[b] - self.steal[a])


def _thread_share(before: dict, after: dict, seconds: float) -> dict[str, float]:
    """% of one core per thread kind between two :func:`thread_cpu` readings (kinds below
    1 % left out)."""
    out = {k: 100.0 * (v - before.get(k, 0.0)) / max(seconds, 1e-9) for k, v in after.items()}
    return {k: v for k, v in sorted(out.items(), key=lambda kv: -kv[1]) if v >= 1.0}


def _set_fifo_thread(priority: int) -> None:
    policy = os.SCHED_FIFO if priority > 0 else os.SCHED_OTHER
    os.sched_setscheduler(0, policy, os.sched_param(max(priority, 0)))


def run_one(mode: str, rate: float, duration: float, domain: int, workdir: Path,
            profile: str | None = None, rest: float = 4.0, realtime: int = 0,
            params: dict[str, dict] | None = None, env: dict[str, str] | None = None,
            tag: str = '', device_rt: int | None = None,
            recorder_rt: int | None = None, thread_rt: dict[str, int] | None = None) -> dict:
    """One measurement; returns the row of the table (and the profile path, if any).

    ``rest``: seconds of still initial pose at the start of the session; with the default
    (longer than the 3 s the detector needs) the chain aligns and the solver does its full
    work for the rest of the run. ``realtime``: SCHED_FIFO priority of the whole chain
    (every node's ``process.realtime_priority``, the virtual device and this process's
    threads; 0: normal scheduling). ``params``: extra node parameters per node key
    (driver, fusion, solver, composed, or nodes for every node); ``env``: extra
    environment of the chain's processes and of the recorder (e.g. Fast DDS transports).
    ``device_rt`` / ``recorder_rt``: SCHED_FIFO priority of the virtual device / of this
    process's threads (the recorder standing in for the controller) instead of
    ``realtime`` (None: ``realtime``; 0: normal scheduling). ``thread_rt``: thread name
    prefix -> SCHED_FIFO priority for the threads of the chain's first node so named
    (``dds.ev``), set from outside once its graph is up and again as the device starts
    (a diagnosis: the node's own setting is ``process.dds_priority``).
    """
    params = params or {}
    saved_env = {k: os.environ.get(k) for k in (env or {})}
    os.environ.update(env or {})
    try:
        return _run_one(mode, rate, duration, domain, workdir, profile, rest, realtime,
                        params, env or {}, tag,
                        realtime if device_rt is None else device_rt,
                        realtime if recorder_rt is None else recorder_rt, thread_rt or {})
    finally:
        for k, v in saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_one(mode, rate, duration, domain, workdir, profile, rest, realtime, params, env,
             tag, device_rt, recorder_rt, thread_rt) -> dict:
    mag_every = max(1, int(round(rate / 100.0)))
    session = synthetic_session(duration, rate, rest=rest, seed=1, mag_every=mag_every,
                                noise=True)
    npz = save_session_npz(session.imu, workdir / f'session_{int(rate)}.npz')
    key = f'{mode}_{int(rate)}{tag}'
    link = workdir / f'tty_{key}'
    send_log = workdir / f'send_{key}.npz'
    prof_path = None
    rec = None
    steal = None
    row = {'mode': mode, 'rate': rate}
    timing = workdir / f'timing_{key}.npy'
    with LiveChain(domain, workdir / f'logs_{key}') as chain:
        chain.env.update(env)
        try:
            rec = ChainRecorder(domain, fes_only=True)
            if recorder_rt:
                _set_fifo(os.getpid(), recorder_rt)
            if mode == 'separate':
                nodes = [('driver', {'port': str(link), 'reconnect_interval': 0.05,
                                     'expected_rate': rate}),
                         ('fusion', {'rate': rate, 'rate_from_stamps': False,
                                     'mag_rate': rate / mag_every}),
                         ('solver', {'method': 'M2'})]
            else:
                nodes = [('composed', {'port': str(link), 'reconnect_interval': 0.05,
                                       'rate': rate, 'mag_rate': rate / mag_every,
                                       'method': 'M2', 'timing_log': str(timing)})]
            for node, node_params in nodes:
                pp = None
                if profile == node:
                    pp = prof_path = workdir / f'{node}_{key}.prof'
                node_params = {**node_params, **params.get('nodes', {}),
                               **params.get(node, {})}
                if realtime:
                    node_params['process.realtime_priority'] = realtime
                chain.start(NODE_NAMES[node], _node_argv(MODULES[node], node_params, pp))
            topics = {'fingertips': (1, 1)}
            if mode == 'separate':
                topics.update({'forearm/imu/data_raw': (1, 1), 'segment_orientations': (1, 1),
                               'f5d/imu/data_raw': (1, 1)})
            if not rec.wait_graph(topics, 30.0):
                row['error'] = 'graph did not come up'
                return row
            first_pid = chain.procs[NODE_NAMES[nodes[0][0]]].pid
            set_named_fifo(first_pid, thread_rt)
            # a 0.5 s second lap, so that the port closing at the end of playback cannot
            # take the last session frames with it
            dev = chain.start_device(npz, link, send_log,
                                     ['--loop', '--run-time', str(duration + 0.5)])
            if device_rt:
                _set_fifo(dev.pid, device_rt)
            rec.spin_for(1.5)
            row['thread_rt'] = set_named_fifo(first_pid, thread_rt)
            chain.cpu_mark()
            main_node = NODE_NAMES[nodes[0][0] if mode == 'composed' else 'fusion']
            main_pid = chain.procs[main_node].pid
            threads0 = (time.monotonic(), thread_cpu(main_pid))
            # the first hop's reader (hand_composed's or imu_driver's) and the machine's
            # steal time from the session's start: a stall the hypervisor or the scheduler
            # caused shows here
            reader_pid = chain.procs[NODE_NAMES[nodes[0][0]]].pid
            sched0 = reader_sched(reader_pid)
            steal = StealWatch().start()
            # CPU over the session's middle, while the device still plays (it stops at
            # duration + 0.5 s after its start, 1.5 s before the mark)
            cpu_at = time.monotonic() + duration - 2.0
            deadline = time.monotonic() + duration + 10.0
            while chain.alive('virtual_device') and time.monotonic() < deadline:
                rec.spin_for(0.2)
                if time.monotonic() > cpu_at and 'cpu' not in row:
                    row['cpu'] = chain.cpu_share()
                    row['threads'] = (main_node, _thread_share(
                        threads0[1], thread_cpu(main_pid), time.monotonic() - threads0[0]))
            if 'cpu' not in row:
                row['cpu'] = chain.cpu_share()
            steal.stop()
            row.update(steal.values())
            sched1 = reader_sched(reader_pid)
            row['reader_nvcsw'] = int(sched1['nvcsw'] - sched0['nvcsw'])
            row['reader_run_delay_ms'] = 1e3 * (sched1['run_delay'] - sched0['run_delay'])
            rec.spin_for(1.0)
            row['load'] = os.getloadavg()[0]
        finally:
            if steal is not None:
                steal.stop()
            if recorder_rt:
                _set_fifo(os.getpid(), 0)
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
    np.savez(workdir / f'latency_{key}.npz', frame=idx, stamp_ns=st, latency_ms=lat,
             send_mono_ns=log['send_mono_ns'][idx], recv_ns=recv)
    row['p50'] = float(np.percentile(lat, 50))
    row['p99'] = float(np.percentile(lat, 99))
    row['max'] = float(lat.max())
    row['valid'] = float(valid.all(axis=1).mean())
    proc = None
    if mode == 'composed' and timing.exists() and len(st):
        tm = np.load(timing)
        row['parts'] = _latency_parts(tm, st, recv, log['send_mono_ns'][idx])
        proc = _processing_ms(tm, st)
        row['slow'] = slow_frames(tm)
    row['gc'] = gc_in_run(rec.data.diagnostics, int(log['send_mono_ns'][0]))
    limit = TARGETS.get((mode, float(rate)), (10.0, None))[0]
    sent_ns = log['send_mono_ns'][idx]
    row['big_clusters'] = sum(c['late'] >= BURST_LATE for c in
                              stall_clusters(lat, idx, rate, limit, top=len(lat)))
    row['stalls'] = stall_clusters(lat, idx, rate, limit, proc,
                                   None if steal is None else
                                   lambda i: steal.around(int(sent_ns[i])))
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


def gc_in_run(diagnostics: list, t0_ns: int) -> dict[str, tuple[int, float]]:
    """Per node (its supervisor status): the collector's passes from the last status
    before ``t0_ns`` (CLOCK_MONOTONIC, the session's start) to the last one received, and
    its longest pause since the process started (ms; start-up passes included)."""
    by: dict[str, list] = {}
    for t, name, _, _, values in diagnostics:
        if 'gc_collections_total' in values:
            by.setdefault(name.rpartition(': ')[0].rpartition('/')[2], []).append(
                (t, int(values['gc_collections_total']), float(values['gc_pause_ms_max'])))
    out = {}
    for node, rows in by.items():
        rows.sort()
        before = [r for r in rows if r[0] <= t0_ns]
        base = before[-1][1] if before else 0
        out[node] = (rows[-1][1] - base, rows[-1][2])
    return out


def slow_frames(tm: np.ndarray, over_ms: float = 2.0) -> list[tuple[float, float]]:
    """The composed node's frames whose processing took more than ``over_ms`` (its
    timing_log): (s from the first frame's stamp, ms) in time order; e.g. the aligning
    frame and, with M3 running, the frames that end one of its windows (once a second)."""
    if len(tm) == 0:
        return []
    ms = (tm[:, 3] - tm[:, 2]) * 1e-6
    t = (tm[:, 0] - tm[:, 0].min()) * 1e-9
    idx = np.flatnonzero(ms > over_ms)
    return [(float(t[i]), float(ms[i])) for i in idx[np.argsort(t[idx], kind='stable')]]


def _processing_ms(tm: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    """Processing time (ms) of each fingertips stamp from the composed node's timing_log
    (NaN where the stamp is not in it)."""
    out = np.full(len(stamps), np.nan)
    if len(tm) == 0:
        return out
    tm = tm[np.argsort(tm[:, 0])]
    pos = np.clip(np.searchsorted(tm[:, 0], stamps), 0, len(tm) - 1)
    ok = tm[pos, 0] == stamps
    out[ok] = (tm[pos[ok], 3] - tm[pos[ok], 2]) * 1e-6
    return out


def stall_clusters(lat_ms: np.ndarray, frame: np.ndarray, rate: float, limit_ms: float,
                   proc_ms: np.ndarray | None = None,
                   steal_at: Callable[[int], float] | None = None,
                   gap: int = 20, top: int = 4) -> list[dict]:
    """The late frames of a run (latency above ``limit_ms``) grouped into clusters (late
    frames less than ``gap`` frames apart), the ``top`` worst by peak: ``t`` (s from the
    run's first frame to the cluster's first late frame), ``peak`` ms, ``late`` frames,
    ``proc`` (the longest processing in it, ms, if given) and ``steal`` (ms stolen around
    its first late frame, if given: ``steal_at(i)`` for the i-th frame of the arrays)."""
    late = np.flatnonzero(lat_ms > limit_ms)
    if not len(late):
        return []
    order = np.argsort(frame[late], kind='stable')
    late = late[order]
    cuts = np.flatnonzero(np.diff(frame[late]) >= gap) + 1
    out = []
    first = int(frame.min())
    for grp in np.split(late, cuts):
        c = {'t': (int(frame[grp[0]]) - first) / rate, 'peak': float(lat_ms[grp].max()),
             'late': int(len(grp))}
        if proc_ms is not None:
            pm = proc_ms[grp]
            c['proc'] = float(np.nanmax(pm)) if np.isfinite(pm).any() else float('nan')
        if steal_at is not None:
            c['steal'] = float(steal_at(int(grp[0])))
        out.append(c)
    out.sort(key=lambda c: -c['peak'])
    return out[:top]


ALIGN_WINDOW_S = (2.7, 3.3)    # where the aligning frame falls (s from the first frame)
BURST_LATE = 20                # a cluster of this many late frames is a burst
DISTURBED_STEAL_PCT = 1.0      # a run with more steal than this: disturbed minutes


def has_burst(r: dict, over_ms: float = 2.0) -> bool:
    """Whether a run had a burst: a cluster of at least :data:`BURST_LATE` late frames, or
    a frame processed in over ``over_ms`` other than the aligning frame (the one nearest
    the middle of :data:`ALIGN_WINDOW_S`: with the default ``--rest`` the chain aligns at
    3.00 s; the composed node's timing_log)."""
    if r.get('big_clusters', 0) or any(c['late'] >= BURST_LATE for c in r.get('stalls', [])):
        return True
    slow = [(t, m) for t, m in r.get('slow', []) if m > over_ms]
    lo, hi = ALIGN_WINDOW_S
    align = [s for s in slow if lo <= s[0] <= hi]
    if align:
        mid = 0.5 * (lo + hi)
        slow.remove(min(align, key=lambda s: abs(s[0] - mid)))
    return bool(slow)


def _fmt_row(r: dict) -> str:
    head = f"{r.get('variant', ''):10s} {r['mode']:9s} {r['rate']:7.0f}"
    if 'error' in r:
        return f"{head}  {r['error']}"
    cpu = ', '.join(f'{k} {v:.0f}%' for k, v in sorted(r['cpu'].items()))
    loss = r['sent'] - r['delivered']
    return (f"{head} {r['delivered']:6d}/{r['sent']:<6d} "
            f"{loss:6d} {r['p50']:8.2f} {r['p99']:8.2f} {r['max']:8.1f} {r['valid']:6.2f} "
            f"{r.get('load', float('nan')):5.2f} {r.get('floor_p99', float('nan')):6.2f}   "
            f"{cpu}" + ('' if 'parts' not in r else '\n' + ' ' * 13 + 'p50 / p99 ms: ' +
                        ', '.join(f'{k} {a:.2f} / {b:.2f}' for k, (a, b) in
                                  r['parts'].items())) +
            ('' if 'threads' not in r else '\n' + ' ' * 13 + f'{r["threads"][0]} threads: ' +
             ', '.join(f'{k} {v:.0f}%' for k, v in r['threads'][1].items())) +
            _sched_line(r))


def _sched_line(r: dict) -> str:
    """Steal time and the reader's involuntary switches of a run (empty if not measured)."""
    if 'steal_pct' not in r and 'reader_nvcsw' not in r:
        return ''
    return ('\n' + ' ' * 13 + f"steal {r.get('steal_pct', float('nan')):.2f} % "
            f"(max {r.get('steal_max_ms', float('nan')):.0f} ms in 20 ms), reader: "
            f"{r.get('reader_nvcsw', 0)} involuntary switches, run delay "
            f"{r.get('reader_run_delay_ms', float('nan')):.1f} ms" +
            ('' if not r.get('gc') else '; gc passes in the run (longest since start): ' +
             ', '.join(f'{k} {n} ({m:.1f} ms)' for k, (n, m) in sorted(r['gc'].items()))) +
            ('' if 'slow' not in r else '\n' + ' ' * 13 +
             f"frames processed in over 2 ms: {len(r['slow'])}" +
             ''.join(f'{", " if i else ": "}{t:.2f} s {m:.1f} ms'
                     for i, (t, m) in enumerate(r['slow'][:12])) +
             (', ...' if len(r['slow']) > 12 else '')) +
            ('' if not r.get('stalls') else '\n' + ' ' * 13 + 'worst late clusters: ' +
             '; '.join(f"t {c['t']:.2f} s peak {c['peak']:.1f} ms, {c['late']} late" +
                       (f", proc max {c['proc']:.1f} ms" if 'proc' in c else '') +
                       (f", steal {c['steal']:.0f} ms" if 'steal' in c else '')
                       for c in r['stalls'])))


# (mode, rate) -> (p99 limit ms, frames lost allowed or None): the targets of issue 15
TARGETS = {('separate', 100.0): (10.0, None), ('separate', 250.0): (20.0, 0),
           ('composed', 1000.0): (3.0, 0)}


def meets_target(r: dict) -> bool | None:
    """Whether a run meets its configuration's target (None: no target)."""
    t = TARGETS.get((r['mode'], float(r['rate'])))
    if t is None:
        return None
    if 'error' in r:
        return False
    p99, lost = t
    return r['p99'] <= p99 and (lost is None or r['sent'] - r['delivered'] <= lost)


def summarise(rows: list[dict]) -> list[str]:
    """min / median / max of p50, p99 and lost frames per variant and configuration, and
    in how many runs the target was met."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r.get('variant', ''), r['mode'], r['rate']), []).append(r)
    out = [f"{'variant':10s} {'mode':9s} {'rate Hz':>7s} {'runs':>4s}  "
           f"{'p50 ms min/med/max':>20s}  {'p99 ms min/med/max':>20s}  "
           f"{'lost min/med/max':>18s}  {'load':>12s}  {'pty p99 ms':>16s}  "
           f"{'steal %':>14s}  {'reader invol.':>14s}  target"]
    for (variant, mode, rate), rs in groups.items():
        ok = [r for r in rs if 'error' not in r]

        def mmm(vals, fmt):
            if not vals:
                return '-'
            return '/'.join(fmt.format(v) for v in (min(vals), float(np.median(vals)),
                                                    max(vals)))
        met = [meets_target(r) for r in rs]
        target = ('-' if met[0] is None else f'{sum(bool(m) for m in met)} of {len(rs)}')
        loads = [r['load'] for r in ok if 'load' in r]
        floors = [r['floor_p99'] for r in rs if 'floor_p99' in r]
        steals = [r['steal_pct'] for r in ok if 'steal_pct' in r]
        bursts = sum(has_burst(r) for r in ok) if any('slow' in r for r in ok) else None
        disturbed = sum(s > DISTURBED_STEAL_PCT for s in steals)
        nvcsw = [r['reader_nvcsw'] for r in ok if 'reader_nvcsw' in r]
        out.append(f'{variant:10s} {mode:9s} {rate:7.0f} {len(rs):4d}  '
                   f"{mmm([r['p50'] for r in ok], '{:.2f}'):>20s}  "
                   f"{mmm([r['p99'] for r in ok], '{:.2f}'):>20s}  "
                   f"{mmm([r['sent'] - r['delivered'] for r in ok], '{:.0f}'):>18s}  "
                   f"{mmm(loads, '{:.1f}'):>12s}  {mmm(floors, '{:.1f}'):>16s}  "
                   f"{mmm(steals, '{:.1f}'):>14s}  {mmm(nvcsw, '{:.0f}'):>14s}  {target}"
                   + ('' if bursts is None else f', bursts in {bursts} of {len(ok)}')
                   + ('' if not disturbed else f' ({disturbed} disturbed: steal > 1 %)')
                   + (f'  ({len(rs) - len(ok)} failed)' if len(ok) < len(rs) else ''))
    return out


def parse_variant(text: str) -> tuple[str, dict]:
    """``NAME=ITEM,ITEM...`` with ITEM ``rt=PRIO`` (the whole chain), ``dev=PRIO`` (the
    virtual device alone), ``rec=PRIO`` (the recorder alone; 0: normal scheduling),
    ``thr:NAMEPREFIX=PRIO`` (the chain's first node's threads so named, e.g.
    ``thr:dds.ev=51``), ``env:KEY=VALUE`` or ``NODE.param:=value`` (NODE: driver, fusion,
    solver, composed or nodes)."""
    name, _, spec = text.partition('=')
    v = {'name': name, 'realtime': 0, 'env': {}, 'params': {}, 'device_rt': None,
         'recorder_rt': None, 'thread_rt': {}}
    for item in filter(None, (i.strip() for i in spec.split(','))):
        key = item.partition('=')[0]
        if item.startswith('thr:') and '=' in item:
            prefix, _, prio = item[4:].partition('=')
            if not prefix or not prio.isdigit() or not 0 < int(prio) <= 99:
                raise argparse.ArgumentTypeError(f'variant item {item!r}: expected '
                                                 'thr:NAMEPREFIX=PRIO, PRIO 1-99')
            v['thread_rt'][prefix] = int(prio)
            continue
        if key in ('rt', 'dev', 'rec') and ':' not in item:
            try:
                prio = int(item.partition('=')[2])
            except ValueError:
                prio = -1
            if not 0 <= prio <= 99:
                raise argparse.ArgumentTypeError(f'variant item {item!r}: expected '
                                                 f'{key}=PRIO, PRIO 0-99')
            v[{'rt': 'realtime', 'dev': 'device_rt', 'rec': 'recorder_rt'}[key]] = prio
        elif item.startswith('env:') and '=' in item:
            k, _, val = item[4:].partition('=')
            v['env'][k] = val
        elif ':=' in item and item.split('.', 1)[0] in (*MODULES, 'nodes'):
            lhs, _, val = item.partition(':=')
            node, _, param = lhs.partition('.')
            v['params'].setdefault(node, {})[param] = val
        else:
            raise argparse.ArgumentTypeError(f'variant item {item!r}: expected rt=PRIO, '
                                             'dev=PRIO, rec=PRIO, env:KEY=VALUE or '
                                             'NODE.param:=value')
    return name, v


def _configs(opt) -> list[tuple[str, float]]:
    if opt.modes or opt.rates:
        return [(m, float(r)) for m in (opt.modes or ['separate', 'composed'])
                for r in (opt.rates or [100.0, 250.0, 1000.0])]
    out = []
    for c in opt.configs:
        mode, _, rate = c.partition(':')
        if mode not in ('separate', 'composed'):
            raise SystemExit(f'--configs {c!r}: expected separate:RATE or composed:RATE')
        out.append((mode, float(rate)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='handtrack-bench-live', description=__doc__.split('\n')[0])
    ap.add_argument('--configs', nargs='+', default=['separate:100', 'separate:250',
                                                     'separate:1000', 'composed:1000'],
                    help='MODE:RATE to measure (default: separate 100, 250, 1000 Hz and '
                    'composed 1000 Hz)')
    ap.add_argument('--rates', type=float, nargs='+', default=None,
                    help='with --modes: every mode at every rate instead of --configs')
    ap.add_argument('--modes', nargs='+', default=None, choices=['separate', 'composed'])
    ap.add_argument('--runs', type=int, default=5,
                    help='runs of each configuration (default 5), interleaved')
    ap.add_argument('--duration', type=float, default=10.0,
                    help='seconds of session per run (default 10)')
    ap.add_argument('--domain', type=int, default=int(os.environ.get('HANDTRACK_BENCH_DOMAIN',
                                                                     '36')))
    ap.add_argument('--rest', type=float, default=4.0,
                    help='still initial pose at the start, s (default 4: the chain aligns '
                    'after 3 s; below 3 s the solver never aligns and idles)')
    ap.add_argument('--realtime', type=int, default=0, metavar='PRIO',
                    help='run the whole chain (every node, the virtual device, the '
                    'recorder) under SCHED_FIFO at PRIO (needs CAP_SYS_NICE)')
    ap.add_argument('--param', action='append', default=[], metavar='NODE.NAME:=VALUE',
                    help='extra node parameter (NODE: driver, fusion, solver, composed or '
                    'nodes for every node); repeatable')
    ap.add_argument('--env', action='append', default=[], metavar='KEY=VALUE',
                    help='extra environment of the chain and the recorder; repeatable')
    ap.add_argument('--variant', action='append', default=[], metavar='NAME=SPEC',
                    help='compare variants run by run: SPEC is a comma list of rt=PRIO, '
                    'dev=PRIO (the virtual device), rec=PRIO (the recorder), '
                    'thr:NAMEPREFIX=PRIO (threads of the first node so named), '
                    'env:KEY=VALUE, NODE.param:=value (empty: as given by the other '
                    'options); repeatable')
    ap.add_argument('--floor', type=float, default=2.0, metavar='S',
                    help='before each run, S seconds of a bare pty at the run\'s rate: the '
                    'machine\'s own write -> read latency (0: off; default 2)')
    ap.add_argument('--profile', choices=tuple(MODULES), default=None,
                    help='run this node under cProfile (first run that has it)')
    ap.add_argument('--workdir', default=None, help='keep logs and send logs here')
    opt = ap.parse_args(argv)
    configs = _configs(opt)
    base = {'name': '', 'realtime': opt.realtime, 'env': {}, 'params': {}}
    base_spec = ','.join([f'env:{e}' for e in opt.env] + opt.param)
    base.update({k: v for k, v in parse_variant('=' + base_spec)[1].items() if k != 'name'
                 and k != 'realtime'})
    variants = []
    for text in opt.variant or ['=']:
        name, v = parse_variant(text)
        merged = {'name': name, 'realtime': v['realtime'] or base['realtime'],
                  'env': {**base['env'], **v['env']}, 'params': {},
                  'device_rt': v['device_rt'], 'recorder_rt': v['recorder_rt'],
                  'thread_rt': v['thread_rt']}
        for node in set(base['params']) | set(v['params']):
            merged['params'][node] = {**base['params'].get(node, {}),
                                      **v['params'].get(node, {})}
        variants.append(merged)
    work = Path(opt.workdir) if opt.workdir else Path(tempfile.mkdtemp(prefix='bench_live_'))
    work.mkdir(parents=True, exist_ok=True)
    print(f'handtrack-bench-live: 17 IMUs, {opt.duration:g} s per run, {opt.runs} runs, '
          f'{os.cpu_count()} CPUs, ROS_DOMAIN_ID {opt.domain}, logs in {work}')
    print('uptime:', _uptime(), flush=True)
    print(f"{'variant':10s} {'mode':9s} {'rate Hz':>7s} {'delivered/sent':>13s} {'lost':>6s} "
          f"{'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s} {'valid':>6s} {'load':>5s} "
          f"{'pty99':>6s}   "
          'CPU (% of one core)')
    rows = []
    profiled = None
    for run in range(opt.runs):
        for v in variants:
            for mode, rate in configs:
                prof = opt.profile if profiled is None and (
                    (mode == 'composed') == (opt.profile == 'composed')) else None
                floor = (pty_floor(rate, opt.floor, priority=v['realtime'])
                         if opt.floor > 0 else {})
                r = run_one(mode, rate, opt.duration, opt.domain, work, prof, rest=opt.rest,
                            realtime=v['realtime'], params=v['params'], env=v['env'],
                            tag=f'_{v["name"] or "run"}{run}', device_rt=v['device_rt'],
                            recorder_rt=v['recorder_rt'], thread_rt=v['thread_rt'])
                r.update(floor)
                r['variant'] = v['name']
                r['run'] = run
                if r.get('profile'):
                    profiled = r['profile']
                rows.append(r)
                print(_fmt_row(r), flush=True)
    print('uptime:', _uptime())
    print(f'\nsummary over {opt.runs} runs (target: separate 100 Hz p99 <= 10 ms; separate '
          '250 Hz p99 <= 20 ms and 0 lost; composed 1 kHz p99 <= 3 ms and 0 lost):')
    print('\n'.join(summarise(rows)))
    with open(work / 'results.json', 'w', encoding='utf-8') as fh:
        json.dump([{k: v for k, v in r.items() if k not in ('profile',)} for r in rows], fh,
                  default=str, indent=1)
    if profiled is not None and Path(profiled).exists():
        print(f'\ncProfile of {opt.profile} ({profiled}), top 25 by internal time:')
        pstats.Stats(str(profiled)).sort_stats('tottime').print_stats(25)
    return 0


def _uptime() -> str:
    try:
        with open('/proc/loadavg', encoding='ascii') as fh:
            return 'load average ' + ', '.join(fh.read().split()[:3])
    except OSError:
        return 'unknown'


if __name__ == '__main__':
    raise SystemExit(main())
