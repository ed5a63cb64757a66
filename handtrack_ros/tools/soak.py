"""handtrack-soak: a long simulated session with random faults through the live chain.

A simulated base unit (:mod:`handtrack_ros.tools.faults`, its own process) plays a session
at ``--rate`` through a pseudo-terminal into

* ``separate``: imu_driver -> segment_fusion -> hand_solver, each its own process, or
* ``composed``: hand_composed (same session, same faults),

and injects faults on the serial byte stream every ``--fault-every`` seconds on average
(gaps, spikes, strip unplugs, garbage bursts, truncated frames; the schedule is written to
``WORKDIR/faults.json``). A subscriber in this process records every fingertip message
(preallocated arrays) and the last status of every /diagnostics entry. Printed per mode:

* frames played / sent (written, whole or truncated) / delivered (fingertip messages for
  distinct frames) / valid (all five fingers, and per finger), from the first frame the
  chain saw;
* the fingertip error of every valid finger sample against the fault-free reference at the
  same frame: the offline batch (:func:`~handtrack_ros.core.pipeline.run_batch`) on the
  session quantised as the device sends it, from that first frame (mean, p99, max, and
  how many samples are > 2 cm off or valid where the reference is not);
* per fault kind: the share of frames with all fingers valid and the largest error of a
  valid sample in the 2 s after each fault ends;
* the last /diagnostics of every node (all key/values) and each node's exit state;
* the RSS of every process after the warm-up (``min(30 s, duration / 4)``) and at the end
  of the session, and the difference (a timeline every 5 s in ``WORKDIR/rss_MODE.csv``).

The session (``--motion long``: the simulator's long clinic session, needs >= 60 s; or
``synthetic``, the short live-test session; default long from 60 s on) starts with >= 4 s
of still initial pose, and no fault comes before 1.5 s after it. It is cached in the
workdir as device counts. Every wait has a timeout and every child process is killed at
the end, also on Ctrl-C. Not a test: it prints a report.
"""
from __future__ import annotations

import argparse
from collections import Counter
import gc
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time
from typing import Sequence

import numpy as np

from .faults import (counts_to_si, DeviceCounts, Fault, FAULT_KINDS, load_counts,
                     make_schedule, save_counts, save_schedule, ST_TRUNCATED, ST_WITHHELD)
from .live_chain import LiveChain, proc_cpu_seconds, REPO

__all__ = ['main', 'SoakRecorder', 'SoakError', 'prepare_session', 'analyse', 'rss_kb']

FINGER_NAMES = ('F1', 'F2', 'F3', 'F4', 'F5')
LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
DEVICE = 'fault_device'


class SoakError(RuntimeError):
    """The soak cannot go on (the chain did not come up, a bad option)."""


# ------------------------------------------------------------------ session

def _simulate_to(motion: str, duration: float, rate: float, seed: int, path: str,
                 meta: str) -> None:
    """Simulate the session and write its device counts (run in a child process, so that
    the simulator's working memory is not part of this process's RSS)."""
    if motion == 'long':
        from ..sim.virtual_hand import simulate
        session = simulate('LONG', seed=seed, rate=rate, duration=duration)
        rest_end = float(session.initial_pose[1])
    else:
        from .synthetic import synthetic_session
        session = synthetic_session(duration, rate, rest=4.0, seed=seed,
                                    mag_every=max(1, int(round(rate / 50.0))))
        rest_end = 4.0
    save_counts(DeviceCounts.from_streams(session.imu), path)
    Path(meta).write_text(json.dumps({'rest_end': rest_end, 'motion': motion}) + '\n',
                          encoding='utf-8')


def prepare_session(motion: str, duration: float, rate: float, seed: int, work: Path,
                    timeout: float = 900.0) -> tuple[DeviceCounts, Path, float, float]:
    """(device counts, their cache file in ``work``, end of the initial pose s, seconds it
    took); simulated in a child process unless cached."""
    tag = f'session_{motion}_{duration:g}s_{rate:g}Hz_seed{seed}'
    path = work / f'{tag}.npz'
    meta = work / f'{tag}.json'
    t0 = time.monotonic()
    if not (path.exists() and meta.exists()):
        code = ('import sys; from handtrack_ros.tools.soak import _simulate_to; '
                '_simulate_to(sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), '
                'int(sys.argv[4]), sys.argv[5], sys.argv[6])')
        env = dict(os.environ)
        env['PYTHONPATH'] = str(REPO) + (os.pathsep + env['PYTHONPATH']
                                         if env.get('PYTHONPATH') else '')
        proc = subprocess.Popen([sys.executable, '-c', code, motion, repr(duration),
                                 repr(rate), str(seed), str(path), str(meta)], env=env)
        try:
            rc = proc.wait(timeout)
        except subprocess.TimeoutExpired:
            rc = None
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5.0)
        if rc != 0 or not meta.exists():
            raise SoakError(f'simulating the session failed (exit code {rc})')
    dc = load_counts(path)
    rest_end = float(json.loads(meta.read_text(encoding='utf-8'))['rest_end'])
    return dc, path, rest_end, time.monotonic() - t0


def mag_rate_of(dc: DeviceCounts) -> float:
    """Magnetometer rate of the session (frames carrying the forearm's magnetometer)."""
    share = float(dc.mag_valid[:, 0].mean()) if len(dc) else 1.0
    every = max(1, int(round(1.0 / share))) if share > 0 else 1
    return dc.rate / every


# ------------------------------------------------------------------ recording

def rss_kb(pid: int) -> int | None:
    """Resident set size of a process, kB (None if it is gone)."""
    try:
        with open(f'/proc/{pid}/status', encoding='ascii') as fh:
            for line in fh:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


class SoakRecorder:
    """An rclpy node in this process: fingertips (serialised, into preallocated arrays
    that double when full) and the last status of every /diagnostics entry."""

    def __init__(self, domain_id: int, capacity: int, namespace: str = '/hand',
                 raw_forearm: bool = False) -> None:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        import rclpy
        from rclpy.experimental import EventsExecutor
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from sensor_msgs.msg import Imu
        from ..nodes.rawmsg import parse_imu, parse_pose_array, RawFormatError
        from ..nodes.runtime import output_qos, sensor_qos
        self._rclpy = rclpy
        from rclpy.signals import SignalHandlerOptions
        self.context = rclpy.context.Context()
        # no rclpy signal handlers: Ctrl-C / SIGTERM end the run through KeyboardInterrupt
        # (and the child processes are stopped), instead of silently shutting the context
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('soak_recorder', namespace=namespace,
                                      context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        cap = max(int(capacity), 1024)
        self.n = 0
        # filled (not zeros) so that the pages are resident from the start and the RSS
        # measured later shows growth, not the first touch of preallocated memory
        self.stamp = np.full(cap, -1, np.int64)
        self.recv = np.full(cap, -1, np.int64)
        self.pos = np.full((cap, 5, 3), np.nan)
        self.bad_messages = 0
        self.n_raw = 0
        self.raw_stamp = np.full(cap if raw_forearm else 0, -1, np.int64)
        self.diag: dict[str, dict[str, tuple[int, str, dict[str, str]]]] = {}
        self.levels: Counter = Counter()

        def on_tips(data: bytes) -> None:
            recv = time.perf_counter_ns()
            try:
                st, v = parse_pose_array(data)
            except RawFormatError:
                self.bad_messages += 1
                return
            if v.shape[0] != 5:
                self.bad_messages += 1
                return
            if self.n == len(self.stamp):
                self._grow()
            k = self.n
            self.stamp[k] = st
            self.recv[k] = recv
            self.pos[k] = v[:, :3]
            self.n = k + 1

        def on_diag(m) -> None:
            for s in m.status:
                node = s.name.split(':', 1)[0].strip() or '?'
                lvl = s.level[0] if isinstance(s.level, bytes) else int(s.level)
                self.diag.setdefault(node, {})[s.name] = (
                    lvl, s.message, {kv.key: kv.value for kv in s.values})
                self.levels[(s.name, lvl)] += 1

        def on_raw(data: bytes) -> None:
            try:
                st = parse_imu(data)[0]
            except RawFormatError:
                self.bad_messages += 1
                return
            if self.n_raw == len(self.raw_stamp):
                b = np.full(2 * len(self.raw_stamp), -1, np.int64)
                b[:self.n_raw] = self.raw_stamp
                self.raw_stamp = b
            self.raw_stamp[self.n_raw] = st
            self.n_raw += 1

        self.subs = [
            self.node.create_subscription(PoseArray, 'fingertips', on_tips, output_qos(100),
                                          raw=True),
            self.node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 50)]
        if raw_forearm:     # which frames the driver published (the first one the chain saw)
            self.subs.append(self.node.create_subscription(
                Imu, 'forearm/imu/data_raw', on_raw, sensor_qos('reliable', 100), raw=True))

    def _grow(self) -> None:
        cap = 2 * len(self.stamp)
        for name in ('stamp', 'recv', 'pos'):
            a = getattr(self, name)
            b = np.full((cap,) + a.shape[1:], -1, a.dtype)
            b[:len(a)] = a
            setattr(self, name, b)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(stamps ns, receive ns, positions (n, 5, 3), valid (n, 5))."""
        pos = self.pos[:self.n]
        return self.stamp[:self.n], self.recv[:self.n], pos, np.isfinite(pos[..., 0])

    def spin_for(self, seconds: float, until=None) -> bool:
        end = time.monotonic() + seconds
        was = gc.isenabled()
        gc.disable()
        try:
            while time.monotonic() < end:
                self.executor.spin_once(timeout_sec=0.02)
                if until is not None and until():
                    return True
        finally:
            if was:
                gc.enable()
        return until is None

    def wait_topics(self, topics: dict[str, tuple[int, int]], timeout: float) -> bool:
        ns = self.node.get_namespace().rstrip('/')

        def ready() -> bool:
            for t, (pubs, subs) in topics.items():
                full = t if t.startswith('/') else f'{ns}/{t}'
                if self.node.count_publishers(full) < pubs or \
                        self.node.count_subscribers(full) < subs:
                    return False
            return True
        return self.spin_for(timeout, ready)

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self.context)


# ------------------------------------------------------------------ running

def _node_argv(module: str, params: dict) -> list[str]:
    argv = [sys.executable, '-m', module, '--ros-args', '-r', '__ns:=/hand']
    for k, v in params.items():
        v = ('true' if v else 'false') if isinstance(v, bool) else v
        argv += ['-p', f'{k}:={v}']
    return argv


def _nodes(mode: str, link: Path, rate: float, mag_rate: float, method: str):
    if mode == 'separate':
        return [('imu_driver', 'handtrack_ros.nodes.driver_node',
                 {'port': str(link), 'reconnect_interval': 0.05, 'expected_rate': rate}),
                ('segment_fusion', 'handtrack_ros.nodes.fusion_node',
                 {'rate': rate, 'rate_from_stamps': False, 'mag_rate': mag_rate}),
                ('hand_solver', 'handtrack_ros.nodes.solver_node', {'method': method})]
    return [('hand_composed', 'handtrack_ros.nodes.composed',
             {'port': str(link), 'reconnect_interval': 0.05, 'rate': rate,
              'mag_rate': mag_rate, 'method': method})]


SELF = 'soak (this process)'


def _rss_all(chain: LiveChain) -> dict[str, int | None]:
    out = {n: (rss_kb(p.pid) if p.poll() is None else None) for n, p in chain.procs.items()}
    out[SELF] = rss_kb(os.getpid())
    return out


def _cpu_all(chain: LiveChain) -> dict[str, float | None]:
    """CPU seconds used so far by every process."""
    out: dict[str, float | None] = {}
    for n, p in chain.procs.items():
        try:
            out[n] = proc_cpu_seconds(p.pid) if p.poll() is None else None
        except (OSError, ValueError, IndexError):
            out[n] = None
    out[SELF] = time.process_time()
    return out


def run_mode(mode: str, dc: DeviceCounts, counts_path: Path, schedule_path: Path,
             opt: argparse.Namespace, work: Path) -> dict:
    """Play the session once through the chain of ``mode``; returns what was recorded
    (raw, see :func:`analyse`)."""
    duration = len(dc) / dc.rate
    link = work / f'tty_{mode}'
    send_log = work / f'send_{mode}.npz'
    if send_log.exists():
        send_log.unlink()
    out: dict = {'mode': mode}
    rec = None
    with LiveChain(opt.domain, work / f'logs_{mode}') as chain:
        try:
            rec = SoakRecorder(opt.domain, int(len(dc) * 1.1) + 1000,
                               raw_forearm=mode == 'separate')
            for name, module, params in _nodes(mode, link, dc.rate, mag_rate_of(dc),
                                               opt.method):
                chain.start(name, _node_argv(module, params))
            topics = {'fingertips': (1, 1)}
            if mode == 'separate':
                topics.update({'forearm/imu/data_raw': (1, 2), 'f5d/imu/data_raw': (1, 1),
                               'segment_orientations': (1, 1)})
            if not rec.wait_topics(topics, opt.startup_timeout):
                dead = {n: p.poll() for n, p in chain.procs.items() if p.poll() is not None}
                raise SoakError(f'{mode}: the chain did not come up within '
                                f'{opt.startup_timeout:g} s (exited: {dead or "none"}; '
                                f'logs in {work / ("logs_" + mode)})')
            chain.start(DEVICE, [sys.executable, '-m', 'handtrack_ros.tools.faults',
                                 '--counts', str(counts_path), '--schedule',
                                 str(schedule_path), '--link', str(link),
                                 '--send-log', str(send_log), '--hold', '1.0'])
            t0 = time.monotonic()
            warm = min(30.0, duration / 4.0)
            deadline = t0 + duration + opt.end_timeout
            rss_rows: list[tuple[float, str, int | None]] = []
            next_rss, next_progress = t0, t0 + 60.0
            timed_out = False
            while chain.alive(DEVICE):
                now = time.monotonic()
                if now > deadline:
                    timed_out = True
                    break
                rec.spin_for(0.25)
                now = time.monotonic()
                if now >= next_rss:
                    for name, kb in _rss_all(chain).items():
                        rss_rows.append((now - t0, name, kb))
                    next_rss += 5.0
                if 'rss_start' not in out and now - t0 >= warm:
                    out['rss_start'] = (now - t0, _rss_all(chain))
                    out['cpu_start'] = (now, _cpu_all(chain))
                if 'rss_end' not in out and now - t0 >= duration:
                    out['rss_end'] = (now - t0, _rss_all(chain))     # device still holding
                    out['cpu_end'] = (now, _cpu_all(chain))
                if now >= next_progress:
                    _, _, _, v = rec.arrays()
                    print(f'  [{mode}] {now - t0:6.0f} s: {rec.n} fingertip messages, '
                          f'{int(v.all(axis=1).sum())} all valid', flush=True)
                    next_progress += 60.0
            if 'rss_end' not in out:
                out['rss_end'] = (time.monotonic() - t0, _rss_all(chain))
                out['cpu_end'] = (time.monotonic(), _cpu_all(chain))
            out['device_timed_out'] = timed_out
            if timed_out:
                chain.stop(DEVICE)
            # the last frames through the chain and one more round of diagnostics
            rec.spin_for(2.5)
            out['exit'] = {n: p.poll() for n, p in chain.procs.items() if n != DEVICE}
            out['device_exit'] = chain.procs[DEVICE].poll()
            out['rss_rows'] = rss_rows
        finally:
            if rec is not None:
                rec.close()
    out['logs'] = work / f'logs_{mode}'
    if 'rss_start' not in out:
        out['rss_start'], out['cpu_start'] = out['rss_end'], out['cpu_end']
    st, recv, pos, val = rec.arrays()
    out['tips'] = (st.copy(), recv.copy(), pos.copy(), val.copy())
    np.savez(work / f'tips_{mode}.npz', stamp_ns=st, recv_ns=recv, position=pos)
    out['bad_messages'] = rec.bad_messages
    out['raw_stamps'] = rec.raw_stamp[:rec.n_raw].copy()
    out['diag'] = rec.diag
    out['levels'] = rec.levels
    try:
        with np.load(send_log) as z:
            out['send'] = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise SoakError(f'{mode}: no send log from the device ({exc}); see '
                        f'{work / ("logs_" + mode) / (DEVICE + ".log")}') from None
    with open(work / f'rss_{mode}.csv', 'w', encoding='utf-8') as fh:
        fh.write('t_s,process,rss_kb\n')
        for t, name, kb in out['rss_rows']:
            fh.write(f'{t:.1f},{name},{"" if kb is None else kb}\n')
    return out


# ------------------------------------------------------------------ analysis

def _stable_runs(ok: np.ndarray, r: np.ndarray, min_run: int, chunk: int,
                 max_change: float) -> np.ndarray:
    """``ok`` reduced to runs of at least ``min_run`` stamps in which the residual ``r``
    stays level (changes by less than ``max_change`` periods along each ``chunk``)."""
    out = np.zeros_like(ok)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a < min_run:
            continue
        starts = list(range(a, b, chunk))
        if len(starts) > 1 and b - starts[-1] < min_run:
            starts.pop()
        for i, c0 in enumerate(starts):
            c1 = starts[i + 1] if i + 1 < len(starts) else b
            j = np.arange(c1 - c0)
            slope = np.polyfit(j, r[c0:c1], 1)[0] if c1 - c0 > 1 else 0.0
            if abs(slope) * (c1 - c0) < max_change:
                out[c0:c1] = True
    return out


def map_frames(stamps: np.ndarray, deadline_wall_ns: np.ndarray, rate: float,
               tol: float = 0.15, min_run: int = 100, chunk: int = 1000,
               max_change: float = 0.06) -> tuple[np.ndarray, np.ndarray]:
    """(frame index, certain) of each of the sorted, distinct output ``stamps``.

    The driver stamps a frame from the device clock through its clock fit, i.e. at the
    frame's device time on the host clock plus the minimal latency; the device paces frame
    ``i`` at ``deadline_wall_ns[i]``. A stamp within ``tol`` periods of a deadline (after
    the median latency and a linear drift between the clocks) is mapped to it, and counts
    as certain when it lies in a run of at least ``min_run`` such stamps whose residual
    stays level. After a restart of the driver's clock fit (e.g. a read that came more than
    its reset threshold late) the stamps drift back to the device-clock line over seconds
    and, on the way, pass whole periods off it, where time alone cannot tell the frame:
    those stamps are given the frames after the last certain one in order and flagged
    uncertain; those that do not fit before the next certain frame get -1."""
    s = np.asarray(stamps, dtype=np.int64)
    n = len(s)
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, bool)
    x = (s - int(deadline_wall_ns[0])) * 1e-9 * rate
    c = float(np.median(x - np.rint(x)))
    k = np.rint(x - c)
    r = x - c - k
    ok = np.abs(r) < tol
    if ok.sum() > 10:
        a, b = np.polyfit(k[ok], (x - k)[ok], 1)
        k = np.rint((x - b) / (1.0 + a))
        r = x - b - (1.0 + a) * k
        ok = np.abs(r) < tol
    k = k.astype(np.int64)
    ok &= (k >= 0) & (k < len(deadline_wall_ns))
    # certain frames strictly increasing with the stamps
    last = -1
    for i in np.flatnonzero(ok):
        if k[i] <= last:
            ok[i] = False
        else:
            last = k[i]
    ok = _stable_runs(ok, r, min_run, chunk, max_change)
    idx = np.where(ok, k, -1)
    cert = np.flatnonzero(ok)
    if len(cert) == 0:
        return idx, ok
    # uncertain runs: consecutive frames after the previous certain one
    bounds = np.concatenate([[-1], cert, [n]])
    for a_, b_ in zip(bounds[:-1], bounds[1:]):
        if b_ - a_ <= 1:
            continue
        run = np.arange(a_ + 1, b_)
        if a_ >= 0:
            frames = k[a_] + 1 + np.arange(len(run))
        else:
            frames = k[b_] - len(run) + np.arange(len(run))
        hi = k[b_] if b_ < n else len(deadline_wall_ns)
        frames[(frames >= hi) | (frames < 0)] = -1
        idx[run] = frames
    return idx, ok


def _extent(f: Fault, rate: float) -> int:
    if f.kind == 'gap':
        return int(f.params['frames'])
    if f.kind == 'unplug':
        return int(round(float(f.params['seconds']) * rate))
    return 1


def analyse(run: dict, dc: DeviceCounts, faults: Sequence[Fault], method: str,
            after_s: float = 2.0) -> dict:
    """Figures of one run against the fault-free batch reference."""
    from ..core.model import load_subject
    from ..core.pipeline import run_batch
    rate = dc.rate
    log = run['send']
    n_frames = len(log['send_wall_ns'])
    st, recv, pos, val = run['tips']
    res: dict = {'played_total': n_frames, 'messages': len(st)}
    if len(st) == 0:
        res['error'] = 'no fingertips received'
        return res
    # one message per frame (count duplicates of a stamp)
    _, first = np.unique(st, return_index=True)
    first = np.sort(first)
    res['duplicates'] = len(st) - len(first)
    st, recv, pos, val = st[first], recv[first], pos[first], val[first]
    dl = log.get('deadline_wall_ns', log['send_wall_ns'])
    idx, certain = map_frames(st, dl, rate)
    ok = (idx >= 0) & (idx < n_frames)
    res['unmapped'] = int((~ok).sum())
    st, recv, pos, val, idx, certain = (st[ok], recv[ok], pos[ok], val[ok], idx[ok],
                                        certain[ok])
    res['uncertain'] = int((~certain).sum())
    res['on_withheld'] = int((log['status'][idx] & ST_WITHHELD != 0).sum())
    j0 = int(idx.min())
    raw = np.unique(run.get('raw_stamps', np.zeros(0, np.int64)))
    if len(raw):
        ridx = map_frames(raw, dl, rate)[0]
        ridx = ridx[ridx >= 0]
        res['driver_published'] = int(len(np.unique(ridx)))
        if len(ridx):
            j0 = min(j0, int(ridx.min()))
    res['first_frame'] = j0
    status = log['status'][j0:]
    res['played'] = n_frames - j0
    res['withheld'] = int((status & ST_WITHHELD != 0).sum())
    res['sent'] = res['played'] - res['withheld']
    res['truncated'] = int((status & ST_TRUNCATED != 0).sum())
    res['intact'] = res['sent'] - res['truncated']
    res['delivered'] = int(len(np.unique(idx)))
    res['all_valid'] = int(val.all(axis=1).sum())
    res['finger_valid'] = {f: int(val[:, k].sum()) for k, f in enumerate(FINGER_NAMES)}
    lat = (recv - log['send_mono_ns'][idx]) * 1e-6
    res['latency_ms'] = (float(np.percentile(lat, 50)), float(np.percentile(lat, 99)),
                         float(lat.max()))
    t_ref = time.monotonic()
    ref = run_batch(counts_to_si(dc, j0), load_subject(), methods=(method,))[method]
    res['reference_s'] = time.monotonic() - t_ref
    k = idx - j0
    rtips, rvalid = ref.fingertips[k], ref.valid[k]
    err = np.linalg.norm(pos - rtips, axis=-1)                      # (n, 5)
    both = val & rvalid & certain[:, None]
    e = err[both]
    res['compared'] = int(e.size)
    res['valid_ref_invalid'] = int((val & ~rvalid & certain[:, None]).sum())
    res['ref_valid_frames'] = int(ref.valid.all(axis=1).sum())
    if e.size:
        res['err_mm'] = (float(e.mean()) * 1e3, float(np.percentile(e, 99)) * 1e3,
                         float(e.max()) * 1e3)
        res['over_2cm'] = int((e > 0.02).sum())
        t_first = min((f.frame for f in faults), default=n_frames)
        pre = both & (idx < t_first)[:, None]
        res['err_before_faults_mm'] = (float(err[pre].max()) * 1e3 if pre.any() else 0.0,
                                       int(pre.sum()))
        res['over_2cm_by_finger'] = {f: int((err[:, i][both[:, i]] > 0.02).sum())
                                     for i, f in enumerate(FINGER_NAMES)}
    # all-five-valid share over the session (tenths) and the longest blank stretch
    allv = np.zeros(n_frames - j0, bool)
    allv[k] = val.all(axis=1)
    tenths = np.array_split(allv, 10)
    res['valid_by_tenth'] = [float(t.mean()) if t.size else float('nan') for t in tenths]
    first_valid = int(np.argmax(allv)) if allv.any() else len(allv)
    longest = run_len = 0
    for v in allv[first_valid:]:
        run_len = 0 if v else run_len + 1
        longest = max(longest, run_len)
    res['longest_invalid_s'] = longest / rate
    # per fault kind: what the 2 s after the fault's end look like
    errf = np.full((n_frames - j0, 5), np.nan)
    errf[k] = np.where(both, err, np.nan)
    delivered = np.zeros(n_frames - j0, bool)
    delivered[k] = True
    per: dict[str, dict] = {}
    w = int(round(after_s * rate))
    for f in faults:
        a = f.frame + _extent(f, rate) - j0
        if a < 0 or a >= len(allv):
            continue
        b = min(a + w, len(allv))
        d = per.setdefault(f.kind, {'n': 0, 'frames': 0, 'delivered': 0, 'valid': 0,
                                    'max_err': 0.0})
        d['n'] += 1
        d['frames'] += b - a
        d['delivered'] += int(delivered[a:b].sum())
        d['valid'] += int(allv[a:b].sum())
        seg = errf[a:b]
        if np.isfinite(seg).any():
            d['max_err'] = max(d['max_err'], float(np.nanmax(seg)))
    res['per_kind'] = per
    return res


# ------------------------------------------------------------------ printing

def schedule_summary(faults: Sequence[Fault]) -> list[str]:
    lines = []
    by: dict[str, list[Fault]] = {k: [] for k in FAULT_KINDS}
    for f in faults:
        by.setdefault(f.kind, []).append(f)
    for kind, fs in by.items():
        if not fs:
            lines.append(f'  {kind:9s}    0')
            continue
        p = [f.params for f in fs]
        if kind == 'gap':
            fr = np.array([q['frames'] for q in p])
            extra = (f'frames min {fr.min()} / median {np.median(fr):g} / max {fr.max()}, '
                     f'{fr.sum()} withheld')
        elif kind == 'spike':
            c = Counter(q['sensor'] for q in p)
            extra = ', '.join(f'{s} {c[s]}' for s in ('gyr', 'acc', 'mag') if c[s]) + \
                f'; |counts| {min(abs(q["counts"]) for q in p)}..' \
                f'{max(abs(q["counts"]) for q in p)}'
        elif kind == 'unplug':
            c = Counter(q['finger'] for q in p)
            sec = [q['seconds'] for q in p]
            extra = ', '.join(f'{f} {c[f]}' for f in FINGER_NAMES if c[f]) + \
                f'; {min(sec):.2f}..{max(sec):.2f} s'
        elif kind == 'garbage':
            b = np.array([q['bytes'] for q in p])
            extra = (f'bytes min {b.min()} / median {np.median(b):g} / max {b.max()}, '
                     f'{sum(1 for q in p if q.get("sync"))} with a sync pattern')
        else:
            fr = [q['fraction'] for q in p]
            extra = f'kept {min(fr):.0%}..{max(fr):.0%} of the frame'
        lines.append(f'  {kind:9s} {len(fs):4d}   {extra}')
    return lines


def _pct(a: int, b: int) -> str:
    return f'{100.0 * a / b:.1f} %' if b else 'n/a'


def report(mode: str, run: dict, res: dict) -> list[str]:
    L = [f'== {mode} ==']
    if 'error' in res:
        return L + [f'  {res["error"]}']
    L.append(f'  frames played {res["played"]} (from frame {res["first_frame"]}, the first '
             f'the chain saw), withheld {res["withheld"]}, sent {res["sent"]} '
             f'(of them truncated {res["truncated"]})')
    L.append(f'  delivered {res["delivered"]} ({_pct(res["delivered"], res["intact"])} of the '
             f'{res["intact"]} intact frames sent)'
             f', duplicates {res["duplicates"]}, unparsable {run["bad_messages"]}' +
             (f'; the driver published {res["driver_published"]} (forearm data_raw)'
              if 'driver_published' in res else ''))
    L.append(f'  frame of each message from its stamp: {res["delivered"] - res["uncertain"]} '
             f'certain, {res["uncertain"]} uncertain (stamps off the device clock line, e.g. '
             f'after a driver clock-fit reset; not compared), {res["unmapped"]} unmapped, '
             f'{res["on_withheld"]} on withheld frames')
    L.append(f'  valid (all five) {res["all_valid"]} ({_pct(res["all_valid"], res["delivered"])}'
             f' of delivered); reference (fault-free batch) all valid in '
             f'{res["ref_valid_frames"]} of {res["played"]} frames')
    L.append('  valid per finger: ' + ', '.join(
        f'{f} {v} ({_pct(v, res["delivered"])})' for f, v in res['finger_valid'].items()))
    L.append('  all-valid share by tenth of the session: ' +
             ' '.join(f'{v:.2f}' for v in res['valid_by_tenth']) +
             f'; longest stretch without all valid after the first: '
             f'{res["longest_invalid_s"]:.2f} s')
    if res.get('err_mm'):
        m, p99, mx = res['err_mm']
        L.append(f'  fingertip error of valid samples vs reference ({res["compared"]} finger '
                 f'samples): mean {m:.2f} mm, p99 {p99:.2f} mm, max {mx:.1f} mm; '
                 f'> 2 cm: {res["over_2cm"]} (' + ', '.join(
                     f'{f} {v}' for f, v in res['over_2cm_by_finger'].items()) + ')')
        mx0, n0 = res['err_before_faults_mm']
        L.append(f'  of them before the first fault: {n0} finger samples, max {mx0:.1f} mm')
    else:
        L.append('  fingertip error: no valid sample to compare')
    L.append(f'  valid where the reference is not: {res["valid_ref_invalid"]} finger samples')
    p50, p99, mx = res['latency_ms']
    L.append(f'  latency written -> received: p50 {p50:.2f} ms, p99 {p99:.2f} ms, '
             f'max {mx:.1f} ms')
    L.append('  after each fault ends (2 s): kind, faults, delivered, all valid, max error '
             'of a valid sample')
    for kind in FAULT_KINDS:
        d = res['per_kind'].get(kind)
        if not d:
            continue
        L.append(f'    {kind:9s} {d["n"]:4d}   {_pct(d["delivered"], d["frames"]):>7s}   '
                 f'{_pct(d["valid"], d["frames"]):>7s}   {d["max_err"] * 1e3:8.1f} mm')
    L.append('  processes at the end: ' + ', '.join(
        f'{n} {"running" if c is None else f"EXITED {c}"}' for n, c in run['exit'].items()) +
        (', device TIMED OUT' if run['device_timed_out'] else ''))
    L.append('  /diagnostics, last status of each entry per node (received after the session '
             'ended and the device closed the port; non-OK: how many reports had that level):')
    for node in sorted(run['diag']):
        L.append(f'    [{node}]')
        for name, (lvl, msg, kv) in sorted(run['diag'][node].items()):
            seen = {LEVELS.get(lv, str(lv)): c for (nm, lv), c in run['levels'].items()
                    if nm == name and lv}
            L.append(f'      {name} [{LEVELS.get(lvl, lvl)}] {msg}' +
                     (f'  (non-OK: {seen})' if seen else ''))
            items = [f'{k}={v}' for k, v in kv.items()]
            line = '        '
            for it in items:
                if len(line) + len(it) > 98 and line.strip():
                    L.append(line.rstrip())
                    line = '        '
                line += it + '  '
            if line.strip():
                L.append(line.rstrip())
    if not run['diag']:
        L.append('    (none received)')
    t_a, rss_a = run['rss_start']
    t_b, rss_b = run['rss_end']
    (m_a, cpu_a), (m_b, cpu_b) = run['cpu_start'], run['cpu_end']
    L.append(f'  RSS (MB) at {t_a:.0f} s -> at {t_b:.0f} s, difference; CPU in between '
             '(% of one core):')
    for name in rss_b:
        a, b = rss_a.get(name), rss_b.get(name)
        ca, cb = cpu_a.get(name), cpu_b.get(name)
        cpu = (f'{100.0 * (cb - ca) / (m_b - m_a):6.0f} %' if ca is not None and
               cb is not None and m_b > m_a else '')
        if a is None or b is None:
            L.append(f'    {name:22s} {"-" if a is None else f"{a / 1024:.1f}":>8s} -> '
                     f'{"-" if b is None else f"{b / 1024:.1f}":>8s}')
            continue
        L.append(f'    {name:22s} {a / 1024:8.1f} -> {b / 1024:8.1f}   '
                 f'{(b - a) / 1024:+7.1f}   {cpu}')
    return L


def _json_safe(res: dict) -> dict:
    return json.loads(json.dumps(res, default=lambda o: o.item() if hasattr(o, 'item')
                                 else str(o)))


# ------------------------------------------------------------------ main

def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='handtrack-soak', description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=1200.0,
                    help='seconds of session (default 1200 = 20 min)')
    ap.add_argument('--rate', type=float, default=100.0, help='frame rate, Hz (default 100)')
    ap.add_argument('--method', default='M2', help='tracking method of the solver (M2)')
    ap.add_argument('--seed', type=int, default=0, help='session and fault schedule seed')
    ap.add_argument('--fault-every', type=float, default=5.0,
                    help='mean seconds between faults (default 5)')
    ap.add_argument('--kinds', nargs='+', default=list(FAULT_KINDS), choices=FAULT_KINDS,
                    help='fault kinds to inject (default all)')
    ap.add_argument('--motion', choices=('auto', 'long', 'synthetic'), default='auto',
                    help='session: the simulator\'s long clinic session (>= 60 s) or the '
                    'short synthetic one (default: long from 60 s on)')
    ap.add_argument('--modes', nargs='+', default=['separate'],
                    choices=['separate', 'composed'],
                    help='separate: the three-process chain; composed: hand_composed')
    ap.add_argument('--domain', type=int,
                    default=int(os.environ.get('HANDTRACK_SOAK_DOMAIN', '70')),
                    help='ROS_DOMAIN_ID of the run (localhost discovery)')
    ap.add_argument('--workdir', default=None,
                    help='schedule, send logs, node logs, results, session cache')
    ap.add_argument('--startup-timeout', type=float, default=40.0,
                    help='seconds for the chain to come up')
    ap.add_argument('--end-timeout', type=float, default=30.0,
                    help='seconds past the session end before the device is stopped')
    return ap


def _on_sigterm(*_) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    opt = build_parser().parse_args(argv)
    if not (opt.duration > 0 and opt.rate > 0 and math.isfinite(opt.duration)):
        print('handtrack-soak: --duration and --rate must be > 0', file=sys.stderr)
        return 2
    motion = opt.motion if opt.motion != 'auto' else ('long' if opt.duration >= 60 else
                                                      'synthetic')
    if motion == 'long' and opt.duration < 60:
        print('handtrack-soak: --motion long needs --duration >= 60', file=sys.stderr)
        return 2
    work = Path(opt.workdir) if opt.workdir else Path(tempfile.mkdtemp(prefix='soak_'))
    work.mkdir(parents=True, exist_ok=True)
    old = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return _main(opt, motion, work)
    except KeyboardInterrupt:
        print('handtrack-soak: interrupted; child processes stopped', file=sys.stderr)
        return 130
    except SoakError as exc:
        print(f'handtrack-soak: {exc}', file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, old)


def _main(opt: argparse.Namespace, motion: str, work: Path) -> int:
    print(f'handtrack-soak: {opt.duration:g} s at {opt.rate:g} Hz, {opt.method}, seed '
          f'{opt.seed}, a fault every {opt.fault_every:g} s on average, modes '
          f'{" ".join(opt.modes)}, {os.cpu_count()} CPUs, ROS_DOMAIN_ID {opt.domain}, '
          f'workdir {work}', flush=True)
    dc, counts_path, rest_end, took = prepare_session(motion, opt.duration, opt.rate,
                                                      opt.seed, work)
    print(f'session: {motion}, {len(dc)} frames, still initial pose until {rest_end:g} s, '
          f'magnetometer {mag_rate_of(dc):g} Hz; prepared in {took:.1f} s '
          f'({counts_path.name})', flush=True)
    faults = make_schedule(len(dc), dc.rate, opt.fault_every, opt.seed, rest_end + 1.5,
                           kinds=opt.kinds)
    schedule_path = work / 'faults.json'
    save_schedule(faults, schedule_path, {'seed': opt.seed, 'rate': dc.rate,
                                          'frames': len(dc), 'fault_every': opt.fault_every,
                                          'first_possible_s': rest_end + 1.5})
    print(f'fault schedule: {len(faults)} faults ({schedule_path})')
    for line in schedule_summary(faults):
        print(line)
    results = {}
    for mode in opt.modes:
        print(f'running {mode} ...', flush=True)
        t0 = time.monotonic()
        run = run_mode(mode, dc, counts_path, schedule_path, opt, work)
        res = analyse(run, dc, faults, opt.method)
        res['wall_s'] = time.monotonic() - t0
        for line in report(mode, run, res):
            print(line)
        print(f'  ({res["wall_s"]:.0f} s wall, reference batch {res.get("reference_s", 0):.1f}'
              f' s; logs in {run["logs"]})', flush=True)
        res['exit'] = run['exit']
        res['diagnostics'] = {n: {k: {'level': lv, 'message': m, 'values': kv}
                                  for k, (lv, m, kv) in d.items()}
                              for n, d in run['diag'].items()}
        res['rss_start_kb'], res['rss_end_kb'] = run['rss_start'][1], run['rss_end'][1]
        results[mode] = _json_safe(res)
    (work / 'soak_result.json').write_text(json.dumps(results, indent=1) + '\n',
                                           encoding='utf-8')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
