"""handtrack-bench-view: what the clinician's view costs, and whether it slows the chain.

For each mode and rate (default: the separate chain at 100 Hz and hand_composed at 1 kHz)
the live chain of :mod:`handtrack_ros.tools.bench_live` runs ``--repeat`` times in each of
three variants, interleaved: ``none`` (no viewer), ``viewer`` (``hand_viewer`` in its own
process in the chain's namespace at its default ``frame_rate``, reading the chain's
``view/*`` copy, no page open) and ``page`` (the same with its page open in Debian's
chromium, headless, driven by playwright); ``--variants`` adds ``full``: the viewer on the
full-rate ``fingertips`` / ``joint_states`` (``input:=full``, no page), as every viewer
was before the view topics. To find what a viewer costs the chain, it also has stand-ins
that each bring one part of it (:data:`CHILDREN`, processes of their own at nice 10 like
the viewer): ``sleeper`` (a process that does nothing), ``participant`` (an rclpy node,
no endpoints of its own), ``diag`` (subscribed to /diagnostics), ``viewtopics``
(subscribed to the view topics), ``viser`` (the page's server and scene, no ROS); and
``oldprobe``: the viewer measured as this tool did before, its /diagnostics listener a
thread of this process. The viewer's figures come from a probe process of its own
(:func:`child_main` ``probe``): this process is the FES controller's stand-in, whose receive
times are the chain's latency, and a listener here competed with its fingertips callback
for the GIL. Reported
per run: the chain's fingertip latency p50 / p99 (serial frame written -> fingertips
received, bench_live's measurement), and with the viewer its view update rate (frames
drawn per second) and the CPU of the viewer process and of chromium in % of one core, over
the part of the run where fingertips arrive (the viewer's own ``hand_viewer: view``
diagnostics and /proc/<pid>/stat), the frames later than 2 ms, with the load average and
the machine's steal time beside each run (``--details``: bench_live's detail lines too).
A summary gives min / median / max over the repeats and, per variant, the difference of its
median p99
from the no-viewer median of the same invocation, against the noise: the spread (max - min)
of the no-viewer p99 over its repeats. "Within noise" means the difference of the medians
is no larger than that spread.

Priorities, as on a clinic PC: the viewer lowers its own (``-p nice:=``, default 10;
``--viewer-nice``); chromium is the clinician's browser, not the chain's: it is started at
``--browser-nice`` (default 10) and without CAP_SYS_NICE (``setpriv``), as an ordinary
user's browser is (run as root, chromium raises its GPU and compositor threads to nice -8,
above the chain; ``--browser-as-root`` keeps that). ``--chain-nice N`` runs the chain (and
this process, the FES controller's stand-in, and the virtual device) at nice N, as a
clinic PC would run the chain's service (e.g. ``Nice=-10``): the viewer and chromium are
started from this process, so their nice values are then N + theirs. Headless chromium
renders WebGL in software (SwiftShader): its CPU here is what a clinic PC with a GPU spends
on its GPU. Not a test: it prints a table.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from ..view.scene import FRAME_RATE, RENDER_BUDGET, RENDER_SCALE
from .bench_live import _sched_line, run_one
from .live_chain import proc_cpu_seconds

__all__ = ['main']

NS = '/hand'


class ViewProbe:
    """hand_viewer as its own process, and the record, at each of the viewer's reports on
    /diagnostics, of (time, frames drawn, messages received, viewer CPU seconds, chromium
    CPU seconds). ``inproc`` False (the default): the listener is a process of its own
    (:func:`probe_child`, nice 10, normal scheduling), so that nothing of the viewer's
    measurement runs in this process, which is the FES controller's stand-in whose receive
    times are the chain's latency; ``inproc`` True: the listener is a thread of this
    process, as this benchmark measured before (its rclpy executor and its /proc scans
    then compete for this process's GIL with the fingertips' receive callback, under the
    chain's SCHED_FIFO: ``oldprobe``)."""

    def __init__(self, domain: int, port: int, log: Path, frame_rate: float,
                 nice: int | None = None, cpus: str = '',
                 params: tuple[str, ...] = (), inproc: bool = False) -> None:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED='1')
        env['PYTHONPATH'] = _ROOT + os.pathsep + env.get('PYTHONPATH', '')
        self.fh = open(log, 'wb')
        pin = ['taskset', '-c', cpus] if cpus else []
        self.proc = subprocess.Popen(
            pin + [sys.executable, '-m', 'handtrack_ros.nodes.viewer', '--ros-args', '-r',
                   f'__ns:={NS}', '-p', f'port:={port}', '-p', f'frame_rate:={frame_rate}',
                   '-p', 'diagnostics_period:=0.5']
            + ([] if nice is None else ['-p', f'nice:={nice}'])
            + [a for p in params for a in ('-p', p)],
            env=env, stdout=self.fh, stderr=subprocess.STDOUT, start_new_session=True)
        self.url = f'http://127.0.0.1:{port}'
        self.samples: list[tuple[float, int, int, float, float]] = []
        self.child: Child | None = None
        self.ctx = None
        if inproc:
            self._start_inproc(domain)
        else:
            self.out = log.with_suffix('.probe')
            self.child = Child('probe', domain, log.with_suffix('.probe.log'), cpus,
                               ('--viewer-pid', str(self.proc.pid), '--root-pid',
                                str(os.getpid()), '--out', str(self.out)))

    def _start_inproc(self, domain: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node('bench_view_probe', context=self.ctx)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 20)
        self.ex = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.ctx.ok():
            try:
                self.ex.spin_once(timeout_sec=0.1)
            except Exception:          # shut down under our feet by close()
                if self.ctx.ok():
                    raise

    def _on_diag(self, msg) -> None:
        s = view_sample(msg, self.proc.pid, os.getpid())
        if s is not None:
            self.samples.append(s)

    def wait_up(self, timeout: float = 60.0) -> bool:
        import urllib.request
        end = time.monotonic() + timeout
        if self.child is not None and not self.child.wait_ready(timeout):
            return False
        while time.monotonic() < end and self.proc.poll() is None:
            try:
                with urllib.request.urlopen(self.url, timeout=1.0) as r:
                    if r.status == 200:
                        return True
            except OSError:
                time.sleep(0.3)
        return False

    def active(self) -> dict | None:
        """Rate and CPU over the reports between which fingertips kept arriving."""
        if self.child is not None:
            self.samples = read_samples(self.out)
        s = np.array(self.samples, dtype=float)
        if len(s) < 3:
            return None
        grew = np.nonzero(np.diff(s[:, 2]) > 0)[0]
        if len(grew) < 2:
            return None
        a, b = grew[0] + 1, grew[-1]          # reports inside the busy window
        if b <= a:
            return None
        dt = s[b, 0] - s[a, 0]
        return {'view_hz': (s[b, 1] - s[a, 1]) / dt, 'cpu': 100.0 * (s[b, 3] - s[a, 3]) / dt,
                'browser_cpu': 100.0 * (s[b, 4] - s[a, 4]) / dt,
                'msg_hz': (s[b, 2] - s[a, 2]) / dt, 'window': dt}

    def close(self) -> None:
        _stop_session(self.proc)
        self.fh.close()
        if self.child is not None:
            self.child.close()
        if self.ctx is not None:
            self.ctx.try_shutdown()
            self.thread.join(5.0)


def view_sample(msg, viewer_pid: int, root_pid: int
                ) -> tuple[float, int, int, float, float] | None:
    """(time, frames drawn, messages, viewer CPU s, chromium CPU s) at a /diagnostics
    message that carries the viewer's ``hand_viewer: view`` status (None: it does not)."""
    for st in msg.status:
        if st.name.endswith('/hand_viewer: view'):
            v = {kv.key: kv.value for kv in st.values}
            try:
                cpu = proc_cpu_seconds(viewer_pid)
            except OSError:
                return None
            return (time.monotonic(), int(v['frames_drawn']), int(v['messages_total']), cpu,
                    browser_cpu_seconds({viewer_pid}, root_pid))
    return None


def read_samples(path: Path) -> list[tuple[float, int, int, float, float]]:
    """The samples :func:`probe_child` wrote (one line each; a torn last line is left
    out)."""
    out = []
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return out
    for line in lines:
        f = line.split()
        if len(f) == 5:
            out.append((float(f[0]), int(f[1]), int(f[2]), float(f[3]), float(f[4])))
    return out


_ROOT = str(Path(__file__).resolve().parents[2])
# a diagnostic variant's stand-in process (--child KIND) -> what it is
CHILDREN = {
    'sleeper': 'a plain Python process that sleeps (no rclpy, no viser)',
    'participant': 'an rclpy node with no endpoints of its own, spinning',
    'diag': 'an rclpy node subscribed to /diagnostics only',
    'viewtopics': "an rclpy node subscribed to the view topics (the viewer's QoS, "
                  'raw), no viser',
    'viser': 'the viewer\'s viser server with the scene, refreshed at --frame-rate, no rclpy',
}


class Child:
    """A stand-in process (``python -m handtrack_ros.tools.bench_view --child KIND``) at
    nice 10, its autogroup too, like hand_viewer; it prints ``ready`` once set up."""

    def __init__(self, kind: str, domain: int, log: Path, cpus: str = '',
                 extra: tuple[str, ...] = (), frame_rate: float = FRAME_RATE) -> None:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED='1')
        env['PYTHONPATH'] = _ROOT + os.pathsep + env.get('PYTHONPATH', '')
        self.log = log
        self.fh = open(log, 'wb')
        pin = ['taskset', '-c', cpus] if cpus else []
        self.proc = subprocess.Popen(
            pin + [sys.executable, '-m', 'handtrack_ros.tools.bench_view', '--child', kind,
                   '--domain', str(domain), '--frame-rate', str(frame_rate)] + list(extra),
            env=env, stdout=self.fh, stderr=subprocess.STDOUT, start_new_session=True)

    def wait_ready(self, timeout: float = 60.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end and self.proc.poll() is None:
            if b'ready' in self.log.read_bytes():
                return True
            time.sleep(0.1)
        return False

    def close(self) -> None:
        _stop_session(self.proc)
        self.fh.close()


def _stop_session(proc: subprocess.Popen) -> None:
    """SIGINT to the process group of ``proc`` (started in a session of its own), SIGKILL
    after 10 s."""
    if proc.poll() is None:
        os.killpg(proc.pid, 2)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, 9)


def _lower_self(increment: int = 10) -> None:
    """nice + ``increment`` for every thread of this process and for its autogroup (it
    leads a session of its own), as hand_viewer lowers itself."""
    for tid in os.listdir('/proc/self/task'):
        try:
            os.setpriority(os.PRIO_PROCESS, int(tid), increment)
        except OSError:
            continue
    try:
        with open('/proc/self/autogroup', 'w', encoding='ascii') as fh:
            fh.write(str(increment))
    except OSError:
        pass


def child_main(kind: str, opt) -> int:
    """One stand-in of a diagnostic variant, until SIGINT (see :data:`CHILDREN`), or the
    out-of-process viewer probe (``probe``)."""
    import signal
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    _lower_self(10)
    if kind == 'sleeper':
        print('ready', flush=True)
        stop.wait()
        return 0
    if kind == 'viser':
        from ..core.model import DOF_NAMES, load_subject
        from ..core.pipeline import METHODS
        from ..view.scene import ViewerPage, ViewFrame
        page = ViewerPage(load_subject(None), tuple(METHODS), port=_free_port(),
                          max_fps=opt.frame_rate, render_budget=RENDER_BUDGET,
                          render_scale=RENDER_SCALE)
        print('ready', flush=True)
        t0 = time.monotonic()
        while not stop.wait(1.0 / opt.frame_rate):
            page.show(ViewFrame(angles=np.zeros(len(DOF_NAMES)), valid=np.ones(5, bool),
                                stamp=time.monotonic() - t0, age=0.005, method='M2'))
        page.stop()
        return 0
    return _ros_child(kind, opt, stop)


def _ros_child(kind: str, opt, stop: threading.Event) -> int:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray
    from sensor_msgs.msg import JointState
    from ..nodes.viewer import INPUTS, latest_qos
    rclpy.init(domain_id=opt.domain)
    node = rclpy.create_node(f'bench_view_{kind}', namespace=NS)
    fh = None
    if kind == 'diag':
        node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: None, 20)
    elif kind == 'viewtopics':
        tips, joints = INPUTS['view']
        node.create_subscription(PoseArray, tips, lambda m: None, latest_qos(), raw=True)
        node.create_subscription(JointState, joints, lambda m: None, latest_qos(), raw=True)
    elif kind == 'probe':
        fh = open(opt.out, 'w', encoding='ascii')

        def on_diag(msg) -> None:
            s = view_sample(msg, opt.viewer_pid, opt.root_pid)
            if s is not None:
                fh.write(' '.join(str(x) for x in s) + '\n')
                fh.flush()
        node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 20)
    print('ready', flush=True)
    try:
        while not stop.is_set() and rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
    finally:
        if fh is not None:
            fh.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


LATE_MS = 2.0


def late_frames(path: Path, limit_ms: float = LATE_MS) -> int | None:
    """Frames of a run (bench_live's latency file) whose latency exceeds ``limit_ms``: a
    count that moves with the tail of the distribution, less noisy than its p99."""
    try:
        with np.load(path) as z:
            return int((z['latency_ms'] > limit_ms).sum())
    except (OSError, KeyError, ValueError):
        return None


def _descendants(root: int) -> list[int]:
    """Pids of every process below ``root`` (from /proc/<pid>/stat)."""
    children: dict[int, list[int]] = {}
    for d in os.listdir('/proc'):
        if not d.isdigit():
            continue
        try:
            with open(f'/proc/{d}/stat', encoding='ascii', errors='replace') as fh:
                ppid = int(fh.read().rsplit(')', 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(d))
    out, todo = [], [root]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def browser_cpu_seconds(exclude: set[int], root: int | None = None) -> float:
    """CPU seconds of the chromium descendants of process ``root`` (default: this one):
    the page's renderer, GPU process in software, ..."""
    total = 0.0
    for pid in _descendants(os.getpid() if root is None else root):
        if pid in exclude:
            continue
        try:
            with open(f'/proc/{pid}/comm', encoding='ascii', errors='replace') as fh:
                if 'chrom' not in fh.read():
                    continue
            total += proc_cpu_seconds(pid)
        except OSError:
            continue
    return total


CHROMIUM = '/usr/bin/chromium'


def browser_launcher(work: Path, nice: int, as_root: bool, cpus: str = '') -> Path:
    """A script that starts chromium at ``nice`` and, unless ``as_root``, without
    CAP_SYS_NICE (so that it cannot raise any of its threads above that, like a user's
    browser), its autogroup at ``nice`` too when it has one of its own; with ``cpus`` (a
    taskset list) on those CPUs only."""
    path = work / f'chromium_nice{nice}{"_root" if as_root else ""}{"_cpus" if cpus else ""}.sh'
    drop = '' if as_root else 'setpriv --bounding-set -sys_nice --inh-caps -sys_nice '
    pin = f'taskset -c {cpus} ' if cpus else ''
    # chromium is started in a session of its own (playwright): under autogroup scheduling
    # that session's group weighs as much as the chain whatever the nice of its threads,
    # so the group is lowered too (only when the script leads its session: never the
    # caller's group)
    group = (f'sid=$(cut -d")" -f2 /proc/$$/stat | cut -d" " -f5)\n'
             f'[ "$sid" = "$$" ] && echo {int(nice)} > /proc/$$/autogroup 2>/dev/null\n'
             if nice > 0 else '')
    path.write_text(f'#!/bin/sh\n{group}exec {pin}{drop}nice -n {int(nice)} {CHROMIUM} "$@"\n')
    path.chmod(0o755)
    return path


# run in the page before its own scripts: counts the animation frames in which WebGL drew
# (the frames the page rendered), whatever caps or schedules them
FRAME_COUNTER_JS = """(() => {
  let draws = 0;
  window.__benchFrames = 0;
  for (const C of [window.WebGL2RenderingContext, window.WebGLRenderingContext]) {
    if (!C) continue;
    for (const f of ['drawElements', 'drawArrays', 'drawElementsInstanced',
                     'drawArraysInstanced']) {
      const orig = C.prototype[f];
      if (!orig) continue;
      C.prototype[f] = function (...a) { draws += 1; return orig.apply(this, a); };
    }
  }
  const raf = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (cb) => raf((t) => {
    const d = draws; cb(t); if (draws > d) window.__benchFrames += 1;
  });
})();"""


class BrowserError(RuntimeError):
    """The page could not be opened in chromium (e.g. starved on a loaded machine)."""


class Browser:
    """A headless Debian chromium with the page open (playwright), at a 1000 x 700 window
    and device pixel ratio 1 (a common clinic screen's, and no adaptive resolution)."""

    def __init__(self, url: str, launcher: Path | str = CHROMIUM,
                 window: tuple[int, int] = (1000, 700), dpr: float | None = None,
                 capped: bool = True) -> None:
        from playwright.sync_api import sync_playwright
        self._pw = sync_playwright().start()
        self.browser = self._pw.chromium.launch(executable_path=str(launcher),
                                                args=['--no-sandbox'])
        self.page = self.browser.new_page(viewport={'width': window[0],
                                                    'height': window[1]})
        self.page.add_init_script(FRAME_COUNTER_JS)
        try:
            # dpr None: as a clinician opens it (the page sets its own resolution)
            self.page.goto(url + ('/' if dpr is None else f'/?fixedDpr={dpr:g}'))
            if capped:      # the cap runs (after the page's one reload for its resolution)
                self.page.wait_for_function('window.__handtrackFrameCap !== undefined',
                                            timeout=60000)
        except Exception as exc:    # playwright's errors: a starved browser, no page
            self.close()
            raise BrowserError(f'the page did not load: {type(exc).__name__}') from None

    def frames(self) -> int | None:
        """Frames the page has rendered so far (None: not known)."""
        try:
            n = self.page.evaluate('window.__benchFrames')
        except Exception:             # the page is busy or gone: no figure, not a crash
            return None
        return None if n is None else int(n)

    def cost(self) -> float | None:
        """The page's own measure of a frame's cost, ms (render budget on; None: not
        known)."""
        try:
            c = self.page.evaluate('window.__handtrackFrameCap && window.__handtrackFrameCap.cost')
        except Exception:
            return None
        return float(c) if c else None

    def close(self) -> None:
        self.browser.close()
        self._pw.stop()


def cpu_list(text: str) -> set[int]:
    """The CPUs of a taskset-style list ('1', '0,2', '0-1')."""
    cpus: set[int] = set()
    for part in text.split(','):
        lo, _, hi = part.strip().partition('-')
        cpus.update(range(int(lo), int(hi or lo) + 1))
    return cpus


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


# variant -> (what runs beside the chain: 'viewer', a CHILDREN kind or None, page open,
# viewer parameters, the viewer's probe inside this process)
VARIANTS = {'none': (None, False, (), False), 'viewer': ('viewer', False, (), False),
            'page': ('viewer', True, (), False),
            'full': ('viewer', False, ('input:=full',), False),
            'oldprobe': ('viewer', False, (), True),
            **{k: (k, False, (), False) for k in CHILDREN}}
VARIANT_TEXT = {'none': 'no viewer', 'viewer': 'viewer, no page open',
                'page': 'viewer + page in chromium',
                'full': 'viewer on the full-rate topics, no page open',
                'oldprobe': "viewer, no page, its probe in this process (the FES "
                            "controller stand-in's), as measured before",
                **CHILDREN}
DEFAULT_VARIANTS = ['none', 'viewer', 'page']


def one(mode: str, rate: float, duration: float, domain: int, work: Path, what: str | None,
        browser: bool, frame_rate: float, viewer_nice: int | None = None,
        launcher: Path | str = CHROMIUM, view_cpus: str = '',
        params: tuple[str, ...] = (), realtime: int = 0, inproc: bool = False,
        chain_params: dict[str, dict] | None = None, tag: str = '') -> dict:
    probe = page = child = None
    started = time.monotonic_ns()       # the stand-in's start: phase of its DDS traffic
    try:
        if what == 'viewer':
            probe = ViewProbe(domain, _free_port(), work / f'viewer_{mode}_{int(rate)}.log',
                              frame_rate, viewer_nice, view_cpus, params, inproc)
            if not probe.wait_up():
                return {'mode': mode, 'rate': rate, 'error': 'the viewer did not come up'}
            if browser:
                try:
                    page = Browser(probe.url, launcher)
                except BrowserError as exc:     # one run lost, not the invocation
                    return {'mode': mode, 'rate': rate, 'error': str(exc)}
        elif what is not None:
            child = Child(what, domain, work / f'{what}_{mode}_{int(rate)}.log', view_cpus,
                          frame_rate=frame_rate)
            if not child.wait_ready():
                return {'mode': mode, 'rate': rate, 'error': f'{what} did not come up'}
        f0, t0 = (page.frames(), time.monotonic()) if page is not None else (None, 0.0)
        row = run_one(mode, rate, duration, domain, work, realtime=realtime,
                      params=chain_params, tag=tag)
        row['load'] = os.getloadavg()[0]
        row['late'] = late_frames(work / f'latency_{mode}_{int(rate)}{tag}.npz')
        if what is not None:
            (work / f'started_{mode}_{int(rate)}{tag}.txt').write_text(f'{started}\n')
        if probe is not None:
            row['view'] = probe.active()
        if page is not None and row.get('view') and f0 is not None:
            f1 = page.frames()
            if f1 is not None:
                row['view']['page_fps'] = (f1 - f0) / (time.monotonic() - t0)
        return row
    finally:
        if page is not None:
            page.close()
        if probe is not None:
            probe.close()
        if child is not None:
            child.close()


def page_study(opt, launcher: Path) -> int:
    """--page-only: the page alone (no chain, no ROS), fed by this process at --frame-rate
    with the fingers flexing at 0.5 Hz (or --still); prints the frames the page renders and
    chromium's CPU, per second and per rendered frame."""
    from ..core.model import DOF_NAMES, load_subject
    from ..view.scene import ViewerPage, ViewFrame
    cap = opt.frame_rate if opt.max_fps is None else (opt.max_fps or None)
    w, _, h = opt.window.partition('x')
    page = ViewerPage(load_subject(None), ('M2',), port=_free_port(), max_fps=cap,
                      viser_lighting=opt.viser_lighting, fine_meshes=opt.fine_meshes,
                      render_budget=opt.render_budget if cap else 0.0,
                      render_scale=opt.render_scale)
    flex = np.array([n.endswith('flexion') and n[0] == 'f' for n in DOF_NAMES])
    t0 = time.monotonic()

    def feed(seconds: float) -> int:
        n, start = 0, time.monotonic()
        while time.monotonic() - start < seconds:
            t = time.monotonic() - t0
            a = np.zeros(len(DOF_NAMES))
            if not opt.still:
                a[flex] = 0.6 + 0.6 * np.sin(np.pi * t)
            page.show(ViewFrame(angles=a, valid=np.ones(5, bool), stamp=t,
                                age=0.005 + 0.01 * (t % 3), method='M2'))
            n += 1
            time.sleep(max(0.0, start + n / opt.frame_rate - time.monotonic()))
        return n

    browser = None
    try:
        browser = Browser(f'http://127.0.0.1:{page.port}', launcher, (int(w), int(h)),
                          opt.dpr, capped=bool(cap))
        print(f'page only: window {w}x{h} at pixel ratio '
              f"{'the page' if opt.dpr is None else opt.dpr}'s (render scale "
              f'{opt.render_scale:g}), updates '
              f'{opt.frame_rate:g} Hz, render budget {opt.render_budget:g} of a core '
              f"{'(still)' if opt.still else '(moving)'}, cap {cap or 'none'}, "
              f"{'viser' if opt.viser_lighting else 'plain'} lighting, "
              f"{'fine' if opt.fine_meshes else 'coarse'} meshes; load {_load()}")
        for _ in range(opt.repeat):
            feed(5.0)                                  # first scene, shaders, settle
            f0, c0, s0 = browser.frames(), browser_cpu_seconds(set()), time.monotonic()
            n = feed(opt.duration)
            dt = time.monotonic() - s0
            fps = ((browser.frames() or 0) - (f0 or 0)) / dt
            cpu = 100.0 * (browser_cpu_seconds(set()) - c0) / dt
            per = f'{10.0 * cpu / fps:.0f} ms' if fps > 0 else '-'
            cost = browser.cost()
            own = f', the page measures {cost:.0f} ms' if cost else ''
            print(f'  updates {n / dt:5.1f} Hz  page {fps:5.1f} fps  chromium {cpu:5.1f} % '
                  f'({per} of CPU per rendered frame{own})  load {_load()}', flush=True)
    finally:
        if browser is not None:
            browser.close()
        page.stop()
    return 0


def _fmt(r: dict, variant: str, details: bool = False) -> str:
    head = f"{r['mode']:9s} {r['rate']:6.0f} {variant:7s}"
    if 'error' in r:
        return f'{head} {r["error"]}'
    out = (f"{head} {r['delivered']:6d}/{r['sent']:<6d} {r['p50']:7.2f} {r['p99']:7.2f}")
    v = r.get('view')
    if VARIANTS[variant][0] == 'viewer':
        out += ('   (no view figures)' if v is None else
                f"   {v['view_hz']:5.1f} Hz  {v['cpu']:5.1f} %  {v['browser_cpu']:6.1f} %"
                f"  ({v['msg_hz']:.0f} msg/s in, {v['window']:.0f} s)"
                + (f"  page {v['page_fps']:.1f} fps" if 'page_fps' in v else ''))
    return (out + f"   late {r.get('late')}  load {r['load']:.2f} "
            f"steal {r.get('steal_pct', float('nan')):.1f} %"
            + (_detail_lines(r) if details else ''))


def _detail_lines(r: dict) -> str:
    """bench_live's detail lines of a run: where the latency goes (hand_composed's
    timing_log), steal, slow frames, late clusters."""
    parts = ('' if 'parts' not in r else '\n' + ' ' * 13 + 'p50 / p99 ms: ' +
             ', '.join(f'{k} {a:.2f} / {b:.2f}' for k, (a, b) in r['parts'].items()))
    return parts + _sched_line(r)


def _mmm(xs: list[float], fmt: str = '.1f') -> str:
    if not xs:
        return '-'
    return (f'{min(xs):{fmt}} / {float(np.median(xs)):{fmt}} / {max(xs):{fmt}}')


def noise_verdict(base: list[float], other: list[float]) -> tuple[float, float, bool]:
    """(difference of the medians, spread max - min of ``base``, whether the difference is
    within that spread): the no-viewer p99 over the repeats of the same invocation is the
    noise."""
    diff = float(np.median(other) - np.median(base))
    spread = float(max(base) - min(base))
    return diff, spread, abs(diff) <= spread


def summary_lines(summary: dict[tuple, dict[str, list[float]]]) -> list[str]:
    """The min / median / max table, one line per case and variant, with the p99 against
    the same case's no-viewer runs and how many of its runs' p99 exceed their median."""
    out = [f"{'case':14s} {'variant':7s} {'n':>2s} {'p50 ms':>17s} {'p99 ms':>19s} "
           f"{'p99 vs none (noise), runs above its median':>44s} {'view Hz':>17s} "
           f"{'viewer CPU %':>17s} {'chromium CPU %':>17s} {'page fps':>17s} {'load':>14s} "
           f"{'steal %':>14s} {'frames > 2 ms':>17s}"]
    for (mode, rate_f, variant), s in summary.items():
        base = summary.get((mode, rate_f, 'none'), {}).get('p99', [])
        vs = ''
        if variant != 'none' and len(base) >= 2 and s['p99']:
            diff, spread, inside = noise_verdict(base, s['p99'])
            above = sum(x > float(np.median(base)) for x in s['p99'])
            vs = (f"{diff:+.1f} ({spread:.1f}) {'within' if inside else 'OUTSIDE'}, "
                  f"{above}/{len(s['p99'])} above")
        elif variant == 'none' and len(s['p99']) >= 2:
            vs = f"(spread {max(s['p99']) - min(s['p99']):.1f})"
        out.append(f"{mode + ' ' + format(rate_f, '.0f'):14s} {variant:7s} "
                   f"{len(s['p99']):2d} {_mmm(s['p50']):>17s} {_mmm(s['p99']):>19s} "
                   f"{vs:>44s} {_mmm(s['hz']):>17s} {_mmm(s['cpu']):>17s} "
                   f"{_mmm(s['bcpu'], '.0f'):>17s} {_mmm(s.get('fps', [])):>17s} "
                   f"{_mmm(s['load'], '.2f'):>14s} {_mmm(s.get('steal', [])):>14s} "
                   f"{_mmm(s.get('late', []), '.0f'):>17s}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='handtrack-bench-view', description=__doc__.split('\n')[0])
    ap.add_argument('--cases', nargs='+', default=['separate:100', 'composed:1000'],
                    help='MODE:RATE pairs (default separate:100 composed:1000)')
    ap.add_argument('--repeat', type=int, default=5)
    ap.add_argument('--duration', type=float, default=10.0, help='s of session per run')
    ap.add_argument('--frame-rate', type=float, default=FRAME_RATE,
                    help="the viewer's frame rate (default: hand_viewer's, %(default)g Hz)")
    ap.add_argument('--variants', nargs='+', default=DEFAULT_VARIANTS, choices=list(VARIANTS),
                    help='none: no viewer; viewer: hand_viewer, no page open; page: hand_viewer '
                    'and its page open in chromium; full: hand_viewer on the full-rate topics '
                    "(input:=full), no page; oldprobe: viewer with this benchmark's probe in "
                    'its own process, as before; diagnostic stand-ins of the viewer: '
                    + '; '.join(f'{k}: {v}' for k, v in CHILDREN.items())
                    + ' (default: none viewer page)')
    ap.add_argument('--node-param', action='append', default=[], metavar='NAME:=VALUE',
                    help="a parameter of the chain's nodes (every node; repeatable), e.g. "
                    'a priority setting under test')
    ap.add_argument('--details', action='store_true',
                    help="per run, bench_live's detail lines too (steal, slow frames, "
                    'late clusters)')
    ap.add_argument('--child', choices=list(CHILDREN) + ['probe'], help=argparse.SUPPRESS)
    ap.add_argument('--viewer-pid', type=int, help=argparse.SUPPRESS)
    ap.add_argument('--root-pid', type=int, help=argparse.SUPPRESS)
    ap.add_argument('--out', help=argparse.SUPPRESS)
    ap.add_argument('--viewer-nice', type=int, default=None,
                    help="the viewer's nice parameter (default: the node's default, 10)")
    ap.add_argument('--browser-nice', type=int, default=10,
                    help='nice value chromium is started at (default 10)')
    ap.add_argument('--browser-as-root', action='store_true',
                    help='leave chromium its CAP_SYS_NICE (as root it raises its GPU and '
                    'compositor threads to nice -8)')
    ap.add_argument('--chain-nice', type=int, default=0,
                    help='nice value of the chain, the device and this process (negative '
                    'needs CAP_SYS_NICE; default 0)')
    ap.add_argument('--realtime', type=int, default=0, metavar='PRIO',
                    help='the chain (every node, the virtual device, the recorder) under '
                    'SCHED_FIFO at PRIO, as handtrack-bench-live --realtime (needs '
                    'CAP_SYS_NICE; the viewer and chromium stay at normal scheduling)')
    ap.add_argument('--chain-cpus', default='',
                    help='CPUs (taskset list, e.g. 1) of the chain, the device and this '
                    "process (default: all); see --view-cpus")
    ap.add_argument('--view-cpus', default='',
                    help='CPUs (taskset list, e.g. 0) of the viewer and chromium (default: '
                    'all): with --chain-cpus, the view cannot take the chain\'s CPU')
    ap.add_argument('--page-only', action='store_true',
                    help='no chain: the page alone, fed at --frame-rate, and what chromium '
                    'spends on it (--repeat runs of --duration s)')
    ap.add_argument('--max-fps', type=float, default=None,
                    help="--page-only: the page's frame cap (default: --frame-rate, as "
                    'hand_viewer; 0: none)')
    ap.add_argument('--viser-lighting', action='store_true',
                    help="--page-only: viser's default lighting (environment map, shadows)")
    ap.add_argument('--fine-meshes', action='store_true',
                    help="--page-only: trimesh's default tessellation (49 k triangles)")
    ap.add_argument('--render-budget', type=float, default=RENDER_BUDGET,
                    help="share of one core the page may spend drawing (default: "
                    "hand_viewer's, %(default)g; 0: none)")
    ap.add_argument('--render-scale', type=float, default=RENDER_SCALE,
                    help="the 3D view's resolution, fraction of the screen's "
                    "(default: hand_viewer's, %(default)g; 0: viser's own)")
    ap.add_argument('--dpr', type=float, default=None,
                    help="--page-only: open the page at this pixel ratio (viser's ?fixedDpr=, "
                    'which overrides the render scale; default: the page chooses)')
    ap.add_argument('--still', action='store_true', help='--page-only: the hand does not move')
    ap.add_argument('--window', default='1000x700', help='--page-only: browser window, WxH')
    ap.add_argument('--domain', type=int, default=int(os.environ.get('HANDTRACK_BENCH_DOMAIN',
                                                                     '37')))
    ap.add_argument('--workdir', default=None)
    opt = ap.parse_args(argv)
    if opt.child:
        return child_main(opt.child, opt)
    chain_params = {'nodes': dict(_node_param(a) for a in opt.node_param)}
    if opt.chain_nice:
        os.setpriority(os.PRIO_PROCESS, 0, opt.chain_nice)   # inherited by all started here
    if opt.chain_cpus:
        os.sched_setaffinity(0, cpu_list(opt.chain_cpus))     # inherited the same way
    work = Path(opt.workdir) if opt.workdir else Path(tempfile.mkdtemp(prefix='bench_view_'))
    work.mkdir(parents=True, exist_ok=True)
    launcher = browser_launcher(work, opt.browser_nice, opt.browser_as_root, opt.view_cpus)
    if opt.page_only:
        return page_study(opt, launcher)
    vnice = 'default' if opt.viewer_nice is None else opt.viewer_nice
    rt = f'SCHED_FIFO {opt.realtime}' if opt.realtime else 'normal scheduling'
    print(f'handtrack-bench-view: {opt.duration:g} s per run, {opt.repeat} repeats, chain at '
          f'nice {os.getpriority(os.PRIO_PROCESS, 0)} ({rt}), viewer at {opt.frame_rate:g} Hz '
          f'nice +{vnice}, render budget {opt.render_budget:g}, render scale '
          f'{opt.render_scale:g}, chromium nice +{opt.browser_nice}'
          f"{' as root' if opt.browser_as_root else ' without CAP_SYS_NICE'}, "
          f'{os.cpu_count()} CPUs (chain on {opt.chain_cpus or "all"}, view on '
          f'{opt.view_cpus or "all"}), ROS_DOMAIN_ID {opt.domain}, logs in {work}; variants: '
          + '; '.join(f'{v}: {VARIANT_TEXT[v]}' for v in opt.variants))
    print(f'load average at start: {_load()}')
    print(f"{'mode':9s} {'rate':>6s} {'variant':7s} {'frames':>13s} {'p50 ms':>7s} "
          f"{'p99 ms':>7s}   view rate, viewer CPU, chromium CPU (% of one core)")
    summary: dict[tuple, dict[str, list[float]]] = {}
    for case in opt.cases:
        mode, rate = case.split(':')
        rate_f = float(rate)
        for variant in opt.variants:
            summary[(mode, rate_f, variant)] = {k: [] for k in
                                                ('p50', 'p99', 'hz', 'cpu', 'bcpu', 'fps',
                                                 'load', 'steal', 'late')}
        for i in range(opt.repeat):
            for variant in opt.variants:      # interleaved: drifting load hits all alike
                what, browser, extra, inproc = VARIANTS[variant]
                r = one(mode, rate_f, opt.duration, opt.domain, work, what, browser,
                        opt.frame_rate, opt.viewer_nice, launcher, opt.view_cpus,
                        (f'render_budget:={opt.render_budget}',
                         f'render_scale:={opt.render_scale}') + extra, opt.realtime, inproc,
                        chain_params, f'_{variant}_{i}')
                print(_fmt(r, variant, opt.details), flush=True)
                if 'error' in r:
                    continue
                s = summary[(mode, rate_f, variant)]
                s['p50'].append(r['p50'])
                s['p99'].append(r['p99'])
                s['load'].append(r['load'])
                if 'steal_pct' in r:
                    s['steal'].append(r['steal_pct'])
                if r.get('late') is not None:
                    s['late'].append(r['late'])
                if r.get('view'):
                    s['hz'].append(r['view']['view_hz'])
                    s['cpu'].append(r['view']['cpu'])
                    s['bcpu'].append(r['view']['browser_cpu'])
                    if 'page_fps' in r['view']:
                        s['fps'].append(r['view']['page_fps'])
    print(f'\nmin / median / max over the repeats (load average at the end: {_load()}); '
          'p99 vs none: difference of the medians (spread of the no-viewer p99), within = '
          'the difference no larger than the spread')
    for line in summary_lines(summary):
        print(line)
    return 0


def _node_param(text: str) -> tuple[str, str]:
    """'name:=value' -> (name, value), passed on as ``-p name:=value``."""
    name, sep, value = text.partition(':=')
    if not sep or not name:
        raise SystemExit(f'--node-param {text!r}: expected NAME:=VALUE')
    return name, value


def _load() -> str:
    return ' '.join(f'{x:.2f}' for x in os.getloadavg())


if __name__ == '__main__':
    raise SystemExit(main())
