"""Running the live chain as separate processes and recording what comes out of it.

Used by the end-to-end tests, ``handtrack-bench-live`` and ``handtrack-demo``:
:class:`LiveChain` starts nodes and the virtual device as process groups on a private
ROS domain (localhost discovery), :class:`ChainRecorder` is the in-process stand-in for
the FES controller (fingertips, joint states, diagnostics, the initial-pose event, and
optionally the raw IMU topics), and :func:`frame_index` maps output stamps back to the
frames the virtual device sent.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import gc
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Sequence

import numpy as np

from ..core.model import SEGMENTS
from ..core.session import ImuStreams, Session
from ..io.npz import save_npz

__all__ = ['LiveChain', 'ChainRecorder', 'Recorded', 'load_send_log', 'frame_index', 'first_frame',
           'map_stamps', 'separate_chain_matched',
           'proc_cpu_seconds', 'ros_env', 'save_session_npz']

REPO = Path(__file__).resolve().parents[2]
NSEG = len(SEGMENTS)


def ros_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONPATH'] = str(REPO) + (os.pathsep + env['PYTHONPATH']
                                     if env.get('PYTHONPATH') else '')
    env['PYTHONUNBUFFERED'] = '1'
    return env


def save_session_npz(imu: ImuStreams, path: str | Path) -> Path:
    """Raw streams as a session file the virtual device plays (:mod:`handtrack_ros.io.npz`)."""
    return save_npz(Session(imu=imu, subject={}, meta={'name': Path(path).stem}), path)


def proc_cpu_seconds(pid: int) -> float:
    """utime + stime of a process from /proc/<pid>/stat, seconds."""
    with open(f'/proc/{pid}/stat', encoding='ascii') as fh:
        parts = fh.read().rsplit(')', 1)[1].split()
    ticks = os.sysconf('SC_CLK_TCK')
    return (int(parts[11]) + int(parts[12])) / ticks


class LiveChain:
    """Process groups of one live run; :meth:`stop` (also on ``with`` exit) ends them."""

    def __init__(self, domain_id: int, workdir: str | Path, namespace: str = '/hand') -> None:
        self.domain_id = domain_id
        self.env = ros_env(domain_id)
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.namespace = namespace
        self.procs: dict[str, subprocess.Popen] = {}
        self._cpu0: dict[str, tuple[float, float]] = {}

    def start(self, name: str, argv: Sequence[str]) -> subprocess.Popen:
        log = open(self.workdir / f'{name}.log', 'w', encoding='utf-8')
        p = subprocess.Popen(list(argv), env=self.env, cwd=str(REPO), stdout=log,
                             stderr=subprocess.STDOUT, start_new_session=True)
        log.close()
        self.procs[name] = p
        return p

    def start_node(self, name: str, module: str, params: dict | None = None,
                   params_file: str | Path | None = None) -> subprocess.Popen:
        argv = [sys.executable, '-m', module, '--ros-args', '-r', f'__ns:={self.namespace}']
        if params_file:
            argv += ['--params-file', str(params_file)]
        for k, v in (params or {}).items():
            if isinstance(v, bool):
                v = 'true' if v else 'false'
            argv += ['-p', f'{k}:={v}']
        return self.start(name, argv)

    def start_device(self, session_npz: str | Path, link: str | Path,
                     send_log: str | Path | None = None, extra: Sequence[str] = ()):
        argv = [sys.executable, '-m', 'handtrack_ros.nodes.virtual_device', '--session',
                str(session_npz), '--link', str(link)]
        if send_log:
            argv += ['--send-log', str(send_log)]
        return self.start('virtual_device', argv + list(extra))

    def cpu_mark(self) -> None:
        """Remember each process's CPU time now (start of a measurement window)."""
        t = time.monotonic()
        self._cpu0 = {n: (t, proc_cpu_seconds(p.pid)) for n, p in self.procs.items()
                      if p.poll() is None}
        self._cpu0['this process'] = (t, time.process_time())

    def cpu_share(self) -> dict[str, float]:
        """CPU use of each process since :meth:`cpu_mark`, in % of one core."""
        t = time.monotonic()
        out = {}
        for n, (t0, c0) in self._cpu0.items():
            if n == 'this process':
                out[n] = 100.0 * (time.process_time() - c0) / max(t - t0, 1e-9)
                continue
            p = self.procs[n]
            if p.poll() is None:
                out[n] = 100.0 * (proc_cpu_seconds(p.pid) - c0) / max(t - t0, 1e-9)
        return out

    def alive(self, name: str) -> bool:
        p = self.procs.get(name)
        return p is not None and p.poll() is None

    def log(self, name: str) -> str:
        try:
            return (self.workdir / f'{name}.log').read_text(encoding='utf-8')
        except FileNotFoundError:
            return ''

    def stop(self, name: str | None = None, timeout: float = 5.0) -> None:
        names = [name] if name else list(self.procs)
        for n in names:
            p = self.procs[n]
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        for n in names:
            p = self.procs[n]
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(timeout=timeout)

    def __enter__(self) -> 'LiveChain':
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


@dataclass
class Recorded:
    """What a :class:`ChainRecorder` received; receive times on CLOCK_MONOTONIC (ns,
    the clock of the virtual device's send log)."""
    tips: list = field(default_factory=list)          # (stamp_ns, recv_ns, (5,3), valid)
    joints: list = field(default_factory=list)        # (stamp_ns, (23,))
    events: list = field(default_factory=list)        # stamp_ns
    diagnostics: list = field(default_factory=list)   # (recv_ns, name, level, msg, dict)
    raw: dict = field(default_factory=dict)           # stamp -> [gyr, acc, mag, present]
    raw_order: list = field(default_factory=list)     # forearm data_raw stamps in order

    def raw_streams(self, rate: float, stamps: Sequence[int] | None = None) -> ImuStreams:
        """The raw topics as ImuStreams, one row per stamp (all, or those given),
        t = row / rate."""
        stamps = sorted(self.raw) if stamps is None else sorted(stamps)
        n = len(stamps)
        gyr = np.full((n, NSEG, 3), np.nan)
        acc = np.full((n, NSEG, 3), np.nan)
        mag = np.full((n, NSEG, 3), np.nan)
        pres = np.zeros((n, NSEG), dtype=bool)
        for k, s in enumerate(stamps):
            g, a, m, p = self.raw[s]
            gyr[k], acc[k], mag[k], pres[k] = g, a, m, p
        return ImuStreams(np.arange(n) / rate, gyr, acc, mag, pres)

    def tip_arrays(self):
        st = np.array([t[0] for t in self.tips], dtype=np.int64)
        recv = np.array([t[1] for t in self.tips], dtype=np.int64)
        pos = np.array([t[2] for t in self.tips]).reshape(-1, 5, 3)
        val = np.array([t[3] for t in self.tips], dtype=bool).reshape(-1, 5)
        return st, recv, pos, val


class ChainRecorder:
    """An rclpy node in this process that records the chain's outputs.

    ``raw``: also record all 34 raw IMU topics (for the offline twin), else only the
    forearm ``data_raw`` stamps (frame order); ``raw_stamps``: record those at all.
    ``fes_only``: subscribe to ``fingertips`` only, taking the serialised message
    (:func:`~handtrack_ros.nodes.rawmsg.parse_pose_array`), as a lean FES controller would:
    what the latency benchmark measures is then the chain, not this recorder's Python
    deserialisation of joint_states and diagnostics.
    """

    def __init__(self, domain_id: int, namespace: str = '/hand', raw: bool = False,
                 raw_stamps: bool = True, fes_only: bool = False) -> None:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        import rclpy
        from rclpy.experimental import EventsExecutor
        self._rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('fes_controller_standin', namespace=namespace,
                                      context=self.context)
        self.namespace = self.node.get_namespace()     # also after close()
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.data = Recorded()
        if fes_only:
            self._subscribe_fes()
        else:
            self._subscribe(raw, raw_stamps)

    def _subscribe_fes(self) -> None:
        from geometry_msgs.msg import PoseArray
        from ..nodes.rawmsg import parse_pose_array
        from ..nodes.runtime import output_qos
        tips = self.data.tips

        def on_tips(data):
            recv = time.perf_counter_ns()
            st, v = parse_pose_array(data)
            tips.append((st, recv, v[:, :3], np.isfinite(v[:, 0])))
        self.subs = [self.node.create_subscription(PoseArray, 'fingertips', on_tips,
                                                   output_qos(100), raw=True)]
        from diagnostic_msgs.msg import DiagnosticArray
        diag = self.data.diagnostics

        def on_diag(m):
            # the supervisors' statuses only (collector counters, one a second per node)
            now = time.perf_counter_ns()
            for s in m.status:
                if s.name.endswith(': supervisor'):
                    diag.append((now, s.name, s.level[0] if isinstance(s.level, bytes)
                                 else int(s.level), s.message,
                                 {kv.key: kv.value for kv in s.values}))
        self.subs.append(self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                                       on_diag, 50))

    def _subscribe(self, raw: bool, raw_stamps: bool) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from sensor_msgs.msg import Imu, JointState, MagneticField
        from std_msgs.msg import Header
        from ..nodes.runtime import latched_qos, output_qos, sensor_qos
        n = self.node
        d = self.data
        # deep reader queues: this recorder shares the CPU with the chain it records and
        # may stall for a second on a loaded machine; what it has not taken yet must not
        # be dropped by its own keep-last history (the tests judge the chain's losses)
        q = output_qos(1000)

        def on_tips(m):
            st = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            pos = [(p.position.x, p.position.y, p.position.z) for p in m.poses]
            val = [np.isfinite(p.position.x) for p in m.poses]
            d.tips.append((st, time.perf_counter_ns(), pos, val))

        def on_joints(m):
            st = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            d.joints.append((st, np.array(m.position)))

        def on_event(m):
            d.events.append(m.stamp.sec * 1_000_000_000 + m.stamp.nanosec)

        def on_diag(m):
            now = time.perf_counter_ns()
            for s in m.status:
                d.diagnostics.append((now, s.name, s.level[0] if isinstance(s.level, bytes)
                                      else int(s.level), s.message,
                                      {kv.key: kv.value for kv in s.values}))

        self.subs = [n.create_subscription(PoseArray, 'fingertips', on_tips, q),
                     n.create_subscription(JointState, 'joint_states', on_joints, q),
                     n.create_subscription(Header, 'initial_pose_event', on_event,
                                           latched_qos()),
                     n.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 50)]
        if not (raw or raw_stamps):
            return
        sq = sensor_qos('reliable', 1000)
        for i, seg in enumerate(SEGMENTS):
            if not raw and i > 0:
                break

            def on_imu(m, i=i):
                st = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                if i == 0:
                    d.raw_order.append(st)
                if not raw:
                    return
                r = d.raw.get(st)
                if r is None:
                    r = d.raw[st] = [np.full((NSEG, 3), np.nan), np.full((NSEG, 3), np.nan),
                                     np.full((NSEG, 3), np.nan), np.zeros(NSEG, bool)]
                w, a = m.angular_velocity, m.linear_acceleration
                r[0][i] = (w.x, w.y, w.z)
                r[1][i] = (a.x, a.y, a.z)
                r[3][i] = True

            def on_mag(m, i=i):
                st = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                r = d.raw.get(st)
                if r is None:
                    r = d.raw[st] = [np.full((NSEG, 3), np.nan), np.full((NSEG, 3), np.nan),
                                     np.full((NSEG, 3), np.nan), np.zeros(NSEG, bool)]
                f = m.magnetic_field
                r[2][i] = (f.x, f.y, f.z)

            seg_l = seg.lower()
            self.subs.append(n.create_subscription(Imu, f'{seg_l}/imu/data_raw', on_imu, sq))
            if raw:
                self.subs.append(n.create_subscription(MagneticField, f'{seg_l}/imu/mag',
                                                       on_mag, sq))

    def spin_for(self, seconds: float, until=None) -> bool:
        """Spin ``seconds`` or until ``until()`` is true; returns whether it became true.

        The cyclic garbage collector is paused meanwhile: the recorded tuples form no
        cycles, and its full passes over the growing record would otherwise delay the
        callbacks (and so the receive times) by milliseconds."""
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

    def wait_graph(self, topics: dict[str, tuple[int, int]], timeout: float = 20.0,
                   settle: float = 0.5) -> bool:
        """Wait until each topic (relative to the namespace) has at least (publishers,
        subscribers) endpoints, then ``settle`` seconds more: this participant seeing every
        endpoint does not mean the others have matched each other yet (the driver's
        writers and the fusion node's readers discover each other on their own), and a
        message published before its reader matched is not delivered (volatile)."""
        ns = self.node.get_namespace().rstrip('/')

        def ready():
            for t, (np_, ns_) in topics.items():
                full = t if t.startswith('/') else f'{ns}/{t}'
                if self.node.count_publishers(full) < np_:
                    return False
                if self.node.count_subscribers(full) < ns_:
                    return False
            return True
        ok = self.spin_for(timeout, ready)
        if ok and settle > 0:
            self.spin_for(settle)
        return ok

    def wait_matched(self, want: dict[str, dict[str, int]],
                     timeout: float = 30.0) -> tuple[bool, str]:
        """Wait until the chain's writers and readers have matched each other, as the
        nodes themselves report it: the newest status ``<node>: <what>`` of each key of
        ``want`` has at least the given matched counts (``subscribers_min``,
        ``subscribers_max``, ``publishers_min``: nodes/contract.py ``matched_counts``), and
        each of this recorder's readers has matched a writer. Seeing every endpoint from
        here (:meth:`wait_graph`) does not say that the driver's writers have matched the
        fusion node's readers: what is published before is lost on the way (volatile), on
        a loaded machine the first seconds of a session. Returns (ok, the counts seen)."""
        ns = self.node.get_namespace().rstrip('/')
        seen: dict[str, dict[str, str]] = {}

        def ready() -> bool:
            for d in self.data.diagnostics[-200:]:
                if d[1].startswith(ns + '/'):
                    seen[d[1][len(ns) + 1:]] = d[4]
            for name, counts in want.items():
                v = seen.get(name, {})
                if any(int(v.get(k, -1)) < n for k, n in counts.items()):
                    return False
            return all(s.get_publisher_count() > 0 for s in self.subs)
        ok = self.spin_for(timeout, ready)
        unmatched = [s.topic_name for s in self.subs if s.get_publisher_count() == 0]
        return ok, '; '.join(
            [f'{n}: ' + ', '.join(f'{k} {seen.get(n, {}).get(k, "none")}' for k in c)
             for n, c in want.items()] + [f'unmatched here: {unmatched}'])

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def separate_chain_matched(raw: bool) -> dict[str, dict[str, int]]:
    """The matched counts of imu_driver -> segment_fusion -> hand_solver -> a
    :class:`ChainRecorder` (``raw``: it reads all raw IMU topics, else the forearm's) for
    :meth:`ChainRecorder.wait_matched`."""
    return {'imu_driver: serial link': {'subscribers_min': 1 + raw, 'subscribers_max': 2},
            'segment_fusion: frames': {'subscribers_min': 1, 'publishers_min': 1},
            'hand_solver: tracking': {'subscribers_min': 1, 'publishers_min': 1}}


def load_send_log(path: str | Path) -> dict[str, np.ndarray]:
    """The virtual device's send log (.npz or .csv) as column arrays."""
    p = Path(path)
    if p.suffix == '.npz':
        with np.load(p) as z:
            return {k: z[k] for k in z.files}
    arr = np.loadtxt(p, delimiter=',', skiprows=1, dtype=np.int64, ndmin=2)
    cols = p.read_text(encoding='utf-8').splitlines()[0].split(',')
    return {c: arr[:, k] for k, c in enumerate(cols)}


def first_frame(order: Sequence[int], send_wall_ns: np.ndarray, max_skip: int = 50) -> int:
    """Index in the send log of the frame whose stamp is ``order[0]``.

    ``order`` are the stamps of consecutive frames (no gaps). The driver's stamps follow
    the host wall clock at the send instant plus the minimal transport latency, so the
    right alignment is the one whose median stamp - send time is smallest in magnitude (a
    shift by one frame moves it by a whole sample period)."""
    order = np.asarray(order, dtype=np.int64)
    best, best_j = None, 0
    for j in range(0, min(max_skip, len(send_wall_ns)) + 1):
        m = min(len(order), len(send_wall_ns) - j)
        if m <= 0:
            break
        off = abs(float(np.median(order[:m] - send_wall_ns[j:j + m])))
        if best is None or off < best:
            best, best_j = off, j
    return best_j


def map_stamps(stamps: np.ndarray, send_wall_ns: np.ndarray, rate: float,
               max_skip: int = 500) -> np.ndarray:
    """Send-log index of each output stamp, also when frames were lost.

    The driver's stamps follow the device time through its running clock fit, so the gap
    between consecutive stamps, in sample periods, is the number of frames between them
    (1, or more where frames were lost); counting from gap to gap (rather than from the
    first stamp, where the fit's slow changes of rate would add up to a frame over
    thousands) gives each stamp's frame number. The remaining shift is the one that puts
    the stamps closest to the wall-clock send times (stamps run a fraction of a period,
    the minimal latency, after them). Returned in the order of ``stamps``."""
    s = np.asarray(stamps, dtype=np.int64)
    if len(s) == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(s, kind='stable')
    gaps = np.maximum(np.rint(np.diff(s[order]) * 1e-9 * rate), 1).astype(np.int64)
    rel = np.empty(len(s), dtype=np.int64)
    rel[order] = np.concatenate([[0], np.cumsum(gaps)])
    n = len(send_wall_ns)
    best, best_j = None, 0
    for j in range(0, min(max_skip, n) + 1):
        ok = j + rel < n
        if not ok.any():
            break
        off = abs(float(np.median(s[ok] - send_wall_ns[j + rel[ok]])))
        if best is None or off < best:
            best, best_j = off, j
    return best_j + rel


def frame_index(stamps: np.ndarray, order: Sequence[int] | None, rate: float) -> np.ndarray:
    """Frame index (0 = first frame sent) of output stamps.

    With ``order`` (the raw stamps of one always-present segment in arrival order, one per
    frame) the index is the rank of the stamp there (exact; -1 if unknown). Without it,
    the index is rounded from the stamp difference to the first stamp times the rate.
    """
    stamps = np.asarray(stamps, dtype=np.int64)
    if order is not None and len(order):
        lut = {int(s): k for k, s in enumerate(order)}
        return np.array([lut.get(int(s), -1) for s in stamps], dtype=np.int64)
    if len(stamps) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.rint((stamps - stamps.min()) * 1e-9 * rate).astype(np.int64)
