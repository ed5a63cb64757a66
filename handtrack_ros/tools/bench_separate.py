"""handtrack-bench-live's separate chain, split per hop and step, with the machine's stalls.

Runs imu_driver -> segment_fusion -> hand_solver as :func:`.bench_live.run_one` does
(same session, same recorder, same latency), with every node's ``timing_log`` on, and
joins the three per-frame tables with the virtual device's send log by stamp. Per run it
prints p50 / p99 of each hop (all CLOCK_MONOTONIC, ns):

* ``written->read``: the device wrote the frame -> imu_driver's reader had its bytes;
* ``decode``: read -> decoded (parser, TimeSync, calibration);
* ``imu publish``: decoded -> the last of the frame's ``Imu`` messages published (frames
  ahead in the same read included);
* ``mag publish``: -> the last ``MagneticField`` published;
* ``->fusion complete``: the driver done -> segment_fusion has the frame complete (the
  delivery of the last message and the intake of those before it);
* ``fuse`` and ``fusion publish``: FusionStage.update, the three orientation arrays;
* ``->solver``: fusion published -> the third orientation message in hand_solver;
* ``solve`` and ``solver publish``: SolverStage.update, fingertips and joint_states;
* ``->FES``: solver published -> fingertips received by the recorder.

A sampler thread reads ``/proc/stat`` (steal time, column 8 of the ``cpu`` line) and the
nodes' threads' ``schedstat`` (time spent runnable but waiting for a CPU) and
``nonvoluntary_ctxt_switches`` every ``--sample`` seconds. For each frame later than the
configuration's target p99 (10 ms at 100 Hz, 20 ms at 250 Hz; else 10 ms) it says which
hop took the largest share and whether the machine stole CPU or kept a node's thread
waiting in that frame's time: a machine-caused stall is told from ours.

Timing benchmark: run it under ``flock /tmp/bench.lock`` with ``uptime`` beside it.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import tempfile
import threading
import time

import numpy as np

from .bench_live import _fmt_row, _uptime, pty_floor, run_one, summarise

__all__ = ['hop_split', 'MachineSampler', 'main', 'tail_causes', 'HOPS']

HOPS = ('written->read', 'decode', 'imu publish', 'mag publish', '->fusion complete',
        'fuse', 'fusion publish', '->solver', 'solve', 'solver publish', '->FES')
TAIL_MS = {100.0: 10.0, 250.0: 20.0}
NODE_KEYS = {'handtrack_ros.nodes.driver_node': 'driver',
             'handtrack_ros.nodes.fusion_node': 'fusion',
             'handtrack_ros.nodes.solver_node': 'solver',
             'handtrack_ros.nodes.virtual_device': 'device'}


def _join(table: np.ndarray, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of a timing table (stamp first) for ``stamps``; (rows, found mask)."""
    if len(table) == 0:
        return np.zeros((len(stamps), 1), dtype=np.int64), np.zeros(len(stamps), bool)
    t = table[np.argsort(table[:, 0], kind='stable')]
    pos = np.clip(np.searchsorted(t[:, 0], stamps), 0, len(t) - 1)
    ok = t[pos, 0] == stamps
    return t[pos], ok


def hop_split(stamps: np.ndarray, sent: np.ndarray, recv: np.ndarray, driver: np.ndarray,
              fusion: np.ndarray, solver: np.ndarray) -> tuple[dict, np.ndarray]:
    """Per frame (``stamps`` with their send and receive times) the duration of each of
    :data:`HOPS` in ns: ({hop: (n,) array}, mask of frames found in all three tables).
    The hops add up to ``recv - sent``."""
    d, ok_d = _join(driver, stamps)
    f, ok_f = _join(fusion, stamps)
    s, ok_s = _join(solver, stamps)
    ok = ok_d & ok_f & ok_s
    if len(fusion):
        ok &= f[:, 1] > 0
    marks = [sent, d[:, 1], d[:, 2], d[:, 3], d[:, 4], f[:, 2], f[:, 3], f[:, 4], s[:, 2],
             s[:, 3], s[:, 4], recv] if ok.any() else [sent] * (len(HOPS) + 1)
    return {h: (marks[k + 1] - marks[k])[ok] for k, h in enumerate(HOPS)}, ok


class MachineSampler:
    """A thread reading the machine's steal time and the scheduling of the chain's
    threads every ``period`` s: rows of (time ns, steal ticks of all CPUs, runqueue wait
    ns summed over the nodes' hot threads, their involuntary context switches summed), and per
    process key the same two counters."""

    def __init__(self, period: float = 0.02) -> None:
        self.period = period
        self.rows: list[tuple] = []
        self.per_node: dict[str, list] = {}
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True, name='machine_sampler')
        self._pids: dict[int, str] = {}
        self._hot: dict[int, list[str]] = {}
        self._next_scan = 0.0

    def start(self) -> 'MachineSampler':
        self._th.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._th.join(timeout=2.0)

    @staticmethod
    def steal_ticks() -> int:
        with open('/proc/stat', encoding='ascii') as fh:
            parts = fh.readline().split()
        return int(parts[8]) if len(parts) > 8 else 0

    def _scan(self) -> None:
        """The chain's processes (children of this process, by their module) and their
        hot threads: the main thread (the executor) and a serial reader thread."""
        me = os.getpid()
        kids: set[int] = set()
        try:
            for tid in os.listdir(f'/proc/{me}/task'):
                with open(f'/proc/{me}/task/{tid}/children', encoding='ascii') as fh:
                    kids.update(int(p) for p in fh.read().split())
        except OSError:
            return
        for pid in kids:
            key = self._pids.get(pid)
            if key is None:
                try:
                    with open(f'/proc/{pid}/cmdline', 'rb') as fh:
                        argv = fh.read().decode(errors='replace').split('\0')
                except OSError:
                    continue
                key = next((k for mod, k in NODE_KEYS.items() if mod in argv), None)
                if key is None:
                    continue
                self._pids[pid] = key
            hot = []
            try:
                for tid in os.listdir(f'/proc/{pid}/task'):
                    with open(f'/proc/{pid}/task/{tid}/comm', encoding='ascii') as fh:
                        if int(tid) == pid or 'read' in fh.read():
                            hot.append(f'/proc/{pid}/task/{tid}')
            except OSError:
                continue
            self._hot[pid] = hot

    def _threads(self, pid: int) -> tuple[int, int]:
        """(runqueue wait ns, involuntary context switches) of the process's hot
        threads (two small reads each: the sampler must not load the machine it
        watches)."""
        wait = invol = 0
        for base in self._hot.get(pid, ()):
            try:
                with open(f'{base}/schedstat', encoding='ascii') as fh:
                    wait += int(fh.read().split()[1])
                with open(f'{base}/status', encoding='ascii') as fh:
                    for line in fh:
                        if line.startswith('nonvoluntary_ctxt_switches'):
                            invol += int(line.split()[1])
            except (OSError, IndexError, ValueError):
                continue
        return wait, invol

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= self._next_scan:
                self._scan()
                self._next_scan = now + 1.0
            t = time.perf_counter_ns()
            wait = invol = 0
            for pid, key in list(self._pids.items()):
                w, c = self._threads(pid)
                wait += w
                invol += c
                self.per_node.setdefault(key, []).append((t, w, c))
            try:
                self.rows.append((t, self.steal_ticks(), wait, invol))
            except OSError:
                pass
            self._stop.wait(self.period)

    def table(self) -> np.ndarray:
        return np.array(self.rows, dtype=np.int64).reshape(-1, 4)

    def node_table(self, key: str) -> np.ndarray:
        return np.array(self.per_node.get(key, []), dtype=np.int64).reshape(-1, 3)


def _window_delta(table: np.ndarray, col: int, t0: np.ndarray, t1: np.ndarray,
                  pad_ns: int) -> np.ndarray:
    """Increase of counter ``col`` of a sampler table between the samples bracketing
    [t0 - pad, t1 + pad] (a counter is monotonic, so the bracketing samples bound it)."""
    if len(table) < 2:
        return np.zeros(len(t0))
    ts = table[:, 0]
    a = np.clip(np.searchsorted(ts, t0 - pad_ns, side='right') - 1, 0, len(ts) - 1)
    b = np.clip(np.searchsorted(ts, t1 + pad_ns, side='left'), 0, len(ts) - 1)
    return (table[b, col] - table[a, col]).astype(float)


def tail_causes(hops: dict, sent: np.ndarray, recv: np.ndarray, machine: np.ndarray,
                limit_ms: float, reader: np.ndarray | None = None) -> dict:
    """Frames later than ``limit_ms``: how many, the hop with the largest share of each
    (counted per hop), how many of them saw steal time or a runqueue wait of the nodes'
    hot threads above 1 ms within their time, and of those whose largest hop is
    ``written->read``, how many had imu_driver's reader waiting for a CPU (``reader``:
    the sampler's driver table) - the others got their bytes late from the kernel."""
    lat = (recv - sent) * 1e-6
    late = np.flatnonzero(lat > limit_ms)
    out = {'late': int(len(late)), 'by_hop': {}, 'with_steal': 0, 'with_wait': 0,
           'read_late': 0, 'reader_waited': 0}
    if len(late) == 0:
        return out
    arr = np.stack([hops[h][late] for h in HOPS])
    top = np.argmax(arr, axis=0)
    for k in top:
        out['by_hop'][HOPS[k]] = out['by_hop'].get(HOPS[k], 0) + 1
    if len(machine) >= 2:
        steal = _window_delta(machine, 1, sent[late], recv[late], 10_000_000)
        wait = _window_delta(machine, 2, sent[late], recv[late], 0)
        out['with_steal'] = int((steal > 0).sum())
        out['with_wait'] = int((wait > 1e6).sum())
        out['wait_ms_max'] = float(wait.max() * 1e-6)
    rd = late[top == 0]
    out['read_late'] = int(len(rd))
    if reader is not None and len(reader) >= 2 and len(rd):
        t_read = sent[rd] + hops['written->read'][rd]
        w = _window_delta(reader, 1, sent[rd], t_read, 0)
        out['reader_waited'] = int((w > 1e6).sum())
    return out


def _fmt_ms(v: np.ndarray) -> str:
    if len(v) == 0:
        return '-'
    return f'{np.percentile(v, 50) * 1e-6:.2f} / {np.percentile(v, 99) * 1e-6:.2f}'


def _load(path: Path) -> np.ndarray:
    try:
        return np.load(path)
    except (OSError, ValueError):
        return np.zeros((0, 5), dtype=np.int64)


def run_split(rate: float, duration: float, domain: int, work: Path, realtime: int,
              tag: str, sample: float, extra: dict | None = None) -> dict:
    """One separate run with timing logs and the sampler; the row of bench_live plus
    ``hops`` (p50, p99 ms per hop), ``tail`` (:func:`tail_causes`) and the machine's
    steal and the nodes' involuntary switches over the run."""
    files = {k: work / f'tl_{k}_{int(rate)}{tag}.npy' for k in ('driver', 'fusion', 'solver')}
    params = {k: {'timing_log': str(p)} for k, p in files.items()}
    for node, pp in (extra or {}).items():
        params.setdefault(node, {}).update(pp)
    sampler = MachineSampler(sample).start()
    steal0 = MachineSampler.steal_ticks()
    t0 = time.monotonic()
    try:
        row = run_one('separate', rate, duration, domain, work, realtime=realtime,
                      params=params, tag=tag)
    finally:
        sampler.stop()
    ticks = os.sysconf('SC_CLK_TCK')
    row['steal_pct'] = 100.0 * (MachineSampler.steal_ticks() - steal0) / ticks / max(
        (time.monotonic() - t0) * (os.cpu_count() or 1), 1e-9)
    lat_file = work / f'latency_separate_{int(rate)}{tag}.npz'
    if 'error' in row or not lat_file.exists():
        return row
    with np.load(lat_file) as z:
        stamps, sent, recv = z['stamp_ns'], z['send_mono_ns'], z['recv_ns']
    tables = [_load(files[k]) for k in ('driver', 'fusion', 'solver')]
    hops, ok = hop_split(stamps, sent, recv, *tables)
    row['joined'] = int(ok.sum())
    row['hops'] = {h: v for h, v in hops.items()}
    row['tail'] = tail_causes(hops, sent[ok], recv[ok], sampler.table(),
                              TAIL_MS.get(rate, 10.0), sampler.node_table('driver'))
    row['invol'] = {}
    for key in ('driver', 'fusion', 'solver'):
        t = sampler.node_table(key)
        if len(t) >= 2:         # increases only: a thread that ends lowers the sum
            row['invol'][key] = int(np.maximum(np.diff(t[:, 2]), 0).sum())
    return row


def _print_split(r: dict) -> None:
    if 'hops' not in r:
        return
    print(' ' * 13 + f"hops p50 / p99 ms ({r['joined']} frames joined):")
    print(' ' * 15 + ', '.join(f'{h} {_fmt_ms(v)}' for h, v in r['hops'].items()))
    t = r['tail']
    print(' ' * 13 + f"late frames (> {TAIL_MS.get(r['rate'], 10.0):g} ms): {t['late']}"
          + ('' if not t['late'] else
             f"; largest hop: {', '.join(f'{k} {n}' for k, n in t['by_hop'].items())}; "
             f"with steal {t['with_steal']}, with a hot thread waiting > 1 ms for a CPU "
             f"{t['with_wait']} (max {t.get('wait_ms_max', 0.0):.1f} ms); of the "
             f"{t['read_late']} late at written->read, the reader waited for a CPU in "
             f"{t['reader_waited']}"))
    print(' ' * 13 + f"steal {r['steal_pct']:.2f} % of the CPUs; involuntary switches of "
          'the hot threads ' + ', '.join(f'{k} {v}' for k, v in r['invol'].items()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='bench_separate', description=__doc__.split('\n')[0])
    ap.add_argument('--rates', type=float, nargs='+', default=[100.0, 250.0])
    ap.add_argument('--runs', type=int, default=5)
    ap.add_argument('--duration', type=float, default=8.0)
    ap.add_argument('--realtime', type=int, default=0, metavar='PRIO')
    ap.add_argument('--domain', type=int, default=int(os.environ.get('HANDTRACK_BENCH_DOMAIN',
                                                                     '36')))
    ap.add_argument('--sample', type=float, default=0.02,
                    help='period of the machine sampler, s (default 0.02)')
    ap.add_argument('--floor', type=float, default=2.0,
                    help='seconds of a bare pty before each run (0: off)')
    ap.add_argument('--param', action='append', default=[], metavar='NODE.NAME:=VALUE',
                    help='extra node parameter (driver, fusion, solver); repeatable')
    ap.add_argument('--workdir', default=None)
    opt = ap.parse_args(argv)
    extra: dict = {}
    for item in opt.param:
        lhs, _, val = item.partition(':=')
        node, _, name = lhs.partition('.')
        extra.setdefault(node, {})[name] = val
    work = Path(opt.workdir) if opt.workdir else Path(tempfile.mkdtemp(prefix='bench_sep_'))
    work.mkdir(parents=True, exist_ok=True)
    print(f'bench_separate: {opt.duration:g} s per run, {opt.runs} runs, realtime '
          f'{opt.realtime}, logs in {work}')
    print('uptime:', _uptime(), flush=True)
    rows = []
    for run in range(opt.runs):
        for rate in opt.rates:
            floor = pty_floor(rate, opt.floor, priority=opt.realtime) if opt.floor else {}
            r = run_split(rate, opt.duration, opt.domain, work, opt.realtime,
                          f'_split{run}', opt.sample, extra)
            r.update(floor)
            r['variant'] = ''
            rows.append(r)
            print(_fmt_row(r), flush=True)
            _print_split(r)
    print('uptime:', _uptime())
    print('\n'.join(summarise(rows)))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
