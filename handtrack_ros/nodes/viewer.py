"""hand_viewer: the clinician's live view of one hand, a local web page (viser).

Run in the hand's namespace (``-r __ns:=/hand``). Reads ``view/fingertips`` and
``view/joint_states``, the chain's copy of what the controller gets at the chain's
``view_rate`` (30 Hz, chosen by sample stamp: :mod:`.view_out`), or with ``input:=full``
the full-rate ``fingertips`` and ``joint_states`` (a chain or bag without the view topics),
serialised, best effort, keep-last 1, without callbacks: their subscriptions belong to a
second node of this process that is never spun, and a timer at ``frame_rate`` takes the
newest message of each from its reader, decodes it and refreshes the page: no Python
work per message, and no back-pressure on the chain (a best effort reader is not waited
for). From the view topics DDS delivers the viewer 2 x 30 messages a second instead of
2 x the chain's rate (2000 at 1 kHz), each of which costs the chain's process work per
matched reader and wakes the viewer's receive threads. Also subscribes ``/diagnostics`` and
``initial_pose_event``. The page's method switch sets the
``method`` parameter of the solver (``hand_solver`` or ``hand_composed``, whichever is up;
``solver_node`` names another) through its ``set_parameters`` service; its alignment button
calls ``start_alignment`` (std_srvs/Trigger). The view reports itself on /diagnostics as
``hand_viewer: view`` (``view_rate_hz``, ``frames_drawn``, ``messages_total``: new
fingertips / joint_states messages found at the refreshes).

The viewer is no part of the control loop: at start it lowers the scheduling priority of
all its threads (``nice``, default 10; DDS's receive threads included, which still wake
for every message), and of its autogroup when it is alone in one (:func:`lower_autogroup`),
so that on a busy machine it waits for the chain, never the reverse.
"""
from __future__ import annotations

from collections import deque
import os
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
import numpy as np
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from ..core.model import DOF_NAMES, FINGERS, SubjectError, load_subject
from ..core.pipeline import METHODS
from ..view.scene import FRAME_RATE, RENDER_BUDGET, RENDER_SCALE, ViewerPage, ViewFrame
from ..view.status import ChainStatus
from .rawmsg import parse_pose_array, RawFormatError
from .runtime import (declare, diag_array, diag_name, DIAG_OK, diag_status, DIAG_WARN,
                      latched_qos,
                      run_node, StartupError)

__all__ = ['HandViewerNode', 'main', 'joint_angles', 'lower_autogroup', 'lower_priority',
           'tip_validity']

SOLVERS = ('hand_solver', 'hand_composed')
# input parameter -> (fingertips topic, joint_states topic)
INPUTS = {'view': ('view/fingertips', 'view/joint_states'),
          'full': ('fingertips', 'joint_states')}


def latest_qos() -> QoSProfile:
    """Best effort, keep-last 1: matches the chain's reliable publishers, never back-pressures
    them, and keeps only the newest message."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.BEST_EFFORT)


def lower_priority(increment: int) -> int:
    """Add ``increment`` to the nice value of every thread of this process (Linux nice is
    per thread: threads started before, such as DDS's, keep theirs unless reniced; threads
    started after inherit their creator's). Returns the main thread's nice value now."""
    if increment > 0:
        try:
            tids = [int(t) for t in os.listdir('/proc/self/task')]
        except OSError:
            tids = [0]
        for tid in tids:
            try:
                now = os.getpriority(os.PRIO_PROCESS, tid)
                os.setpriority(os.PRIO_PROCESS, tid, min(19, now + increment))
            except OSError:          # the thread ended meanwhile
                continue
    return os.getpriority(os.PRIO_PROCESS, 0)


AUTOGROUP_SWITCH = '/proc/sys/kernel/sched_autogroup_enabled'


def _autogroup(pid: int | str) -> tuple[str, int] | None:
    """(name, nice) of a process's autogroup, from /proc/<pid>/autogroup ('/autogroup-12
    nice 0'); None if it cannot be read."""
    try:
        with open(f'/proc/{pid}/autogroup', encoding='ascii') as fh:
            name, _, nice = fh.read().split()
        return name, int(nice)
    except (OSError, ValueError):
        return None


def lower_autogroup(increment: int) -> int | None:
    """With the kernel's autogroup scheduling on (Linux's default on desktops: every
    session, e.g. each terminal or each process started with setsid, is one group), the CPU
    is shared between the groups first and a thread's nice counts only inside its group:
    a viewer in a session of its own would weigh as much as each of the chain's groups
    whatever its threads' nice. So its autogroup is lowered by ``increment`` too, but only
    if no other process is in it (a viewer launched in the chain's session leaves the
    chain's group alone; there the threads' nice does the work). Returns the group's nice
    value now, or None (autogroup off, unreadable, or shared)."""
    try:
        with open(AUTOGROUP_SWITCH, encoding='ascii') as fh:
            if fh.read().strip() != '1':
                return None
    except OSError:
        return None
    mine = _autogroup('self')
    if mine is None:
        return None
    me = os.getpid()
    for d in os.listdir('/proc'):
        if d.isdigit() and int(d) != me:
            other = _autogroup(d)
            if other is not None and other[0] == mine[0]:
                return None
    for _ in range(3 if increment > 0 else 0):
        try:
            with open('/proc/self/autogroup', 'w', encoding='ascii') as fh:
                fh.write(str(min(19, mine[1] + increment)))
            break
        except BlockingIOError:      # without CAP_SYS_ADMIN: once per 0.1 s, system-wide
            time.sleep(0.15)
        except OSError:
            break
    now = _autogroup('self')
    return None if now is None else now[1]


def tip_validity(vals: np.ndarray) -> np.ndarray:
    """(5,) bool from a fingertips message's (n, 7) values: a finite position is valid (the
    flag of the FES interface: NaN position, zero orientation = invalid)."""
    ok = np.zeros(len(FINGERS), bool)
    k = min(len(vals), len(FINGERS))
    ok[:k] = np.isfinite(vals[:k, :3]).all(axis=1) & (np.abs(vals[:k, 3:]).sum(axis=1) > 0.5)
    return ok


def joint_angles(msg: JointState) -> np.ndarray:
    """(23,) rad in DOF_NAMES order from a joint_states message (NaN for absent names)."""
    out = np.full(len(DOF_NAMES), np.nan)
    index = {n: i for i, n in enumerate(DOF_NAMES)}
    for name, v in zip(msg.name, msg.position):
        i = index.get(name)
        if i is not None:
            out[i] = v
    return out


class HandViewerNode(Node):
    """The viewer. ``own_process``: the process is the viewer's own (its :func:`main`), so
    ``nice`` lowers it (every thread, and its autogroup when alone in it). A viewer built
    inside another process (a test, a container of several nodes) leaves that process's
    priority alone: nice is per thread and lowering would take every thread of its host
    with it, and the threads the host starts later inherit it."""

    def __init__(self, own_process: bool = False, **kwargs) -> None:
        # no parameter services unless asked (parameter_services): 12 endpoints fewer for
        # every participant of the graph to discover and match (the chain's among them,
        # in its DDS threads) when the viewer joins; its parameters are read-only anyway
        kwargs.setdefault('start_parameter_services', False)
        super().__init__('hand_viewer', **kwargs)
        if declare(self, 'parameter_services', False, "Serve the viewer's parameter "
                   'services (ros2 param list/get on it); off: 12 DDS endpoints fewer for '
                   'the graph to match when the viewer joins', read_only=True):
            from rclpy.parameter_service import ParameterService
            self._parameter_service = ParameterService(self)
        port = declare(self, 'port', 8080, 'Port of the web page (taken: the next free '
                       'one; 0: any free port)', read_only=True, lo=0, hi=65535)
        host = declare(self, 'host', '127.0.0.1', 'Address the page is served on '
                       '(0.0.0.0: every interface)', read_only=True)
        self.frame_rate = declare(self, 'frame_rate', FRAME_RATE, 'View refresh rate, Hz; '
                                  'the page renders at most as many frames a second',
                                  read_only=True, lo=1.0, hi=120.0)
        self.render_budget = declare(
            self, 'render_budget', RENDER_BUDGET, "Share of one core the page may spend "
            'drawing (it measures its frames and lowers its frame rate below frame_rate '
            'when they are dear; 0: no limit but frame_rate)', read_only=True, lo=0.0, hi=1.0)
        self.render_scale = declare(
            self, 'render_scale', RENDER_SCALE, "Resolution of the page's 3D view, fraction "
            "of the screen's pixel ratio (0: the browser's, adaptive)", read_only=True,
            lo=0.0, hi=4.0)
        subject_file = declare(self, 'subject_file', '', 'Subject YAML (empty: the embedded '
                               'default subject)', read_only=True)
        self.solver_node = declare(self, 'solver_node', '', "Node whose 'method' the page "
                                   'switches (empty: hand_solver or hand_composed, whichever '
                                   'is up)', read_only=True)
        diag_period = declare(self, 'diagnostics_period', 1.0, 'Diagnostics interval, s',
                              read_only=True, lo=0.05, hi=60.0)
        self.input = declare(
            self, 'input', 'view', "What the view is drawn from: 'view' (view/fingertips, "
            "view/joint_states: the chain's copy at its view_rate) or 'full' (fingertips, "
            'joint_states at the full rate: chains or bags without the view topics)',
            read_only=True, choices=tuple(INPUTS)).lower()
        increment = declare(
            self, 'nice', 10, 'Added to the nice value of every thread of the viewer (0: '
            "leave the priority alone) and of its autogroup if it has one of its own: the "
            'chain goes first (hand_viewer as its own process only)', read_only=True, lo=0,
            hi=19)
        if own_process:
            self.nice = lower_priority(increment)
            self.autogroup_nice = lower_autogroup(increment)
        else:
            self.nice = os.getpriority(os.PRIO_PROCESS, 0)
            self.autogroup_nice = None
        try:
            model = load_subject(subject_file or None)
        except SubjectError as exc:
            raise StartupError(f'hand_viewer: {exc}') from None
        self.status = ChainStatus(namespace=self.get_namespace())   # this hand's only
        self._tips: bytes | None = None
        self._joints: bytes | None = None
        self._angles: np.ndarray | None = None
        self._angles_stamp: int | None = None
        self._requests: deque = deque()
        self.messages = 0
        self.frames_drawn = 0
        self._win = (time.monotonic(), 0)
        self._method_until = 0.0
        self._method_set: str | None = None
        q = latest_qos()
        # not spun: the timer takes the newest message itself (no callback per message);
        # without services (never spun, it could not answer them) nor /rosout (it logs
        # nothing): its two subscriptions are its only endpoints but parameter events
        self.reader = rclpy.create_node(
            'hand_viewer_reader', namespace=self.get_namespace(), context=self.context,
            start_parameter_services=False, enable_rosout=False,
            parameter_overrides=[rclpy.Parameter('start_type_description_service',
                                                 value=False)])
        tips_topic, joints_topic = INPUTS[self.input]
        self.sub_tips = self.reader.create_subscription(PoseArray, tips_topic, _unused, q,
                                                        raw=True)
        self.sub_joints = self.reader.create_subscription(JointState, joints_topic,
                                                          _unused, q, raw=True)
        self._input_note = ''
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 20)
        self.create_subscription(Header, 'initial_pose_event', self._on_event, latched_qos())
        self.align_client = self.create_client(Trigger, 'start_alignment')
        names = (self.solver_node,) if self.solver_node else SOLVERS
        self.param_clients = {n: self.create_client(SetParameters, f'{n}/set_parameters')
                              for n in names}
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        try:
            self.page = ViewerPage(model, tuple(METHODS), host=host, port=port,
                                   title=f'handtrack_ros {self.get_namespace()}',
                                   on_method=self._ask_method, on_align=self._ask_align,
                                   max_fps=self.frame_rate,
                                   render_budget=self.render_budget,
                                   render_scale=self.render_scale)
        except OSError as exc:
            raise StartupError(f'hand_viewer: cannot serve on {host}:{port}: {exc}') from None
        self.create_timer(1.0 / self.frame_rate, self._on_frame)
        self.create_timer(diag_period, self._on_own_diag)
        self.get_logger().info(f'hand_viewer: http://{host}:{self.page.port} '
                               f'(namespace {self.get_namespace()}, {self.frame_rate:g} Hz, '
                               f'nice {self.nice}, autogroup nice '
                               f"{'-' if self.autogroup_nice is None else self.autogroup_nice})")

    # ---------------------------------------------------------------- input
    @staticmethod
    def _newest(sub) -> bytes | None:
        """The newest serialised message waiting in ``sub``'s reader (keep-last 1), or
        None."""
        data = None
        with sub.handle:
            while True:
                got = sub.handle.take_message(sub.msg_type, sub.raw)
                if got is None:
                    return data
                data = got[0]

    def _take(self) -> None:
        tips = self._newest(self.sub_tips)
        if tips is not None:
            self._tips = tips
            self.messages += 1
        joints = self._newest(self.sub_joints)
        if joints is not None:
            self._joints = joints
            self.messages += 1

    def _on_diag(self, msg: DiagnosticArray) -> None:
        own = diag_name(self, '')              # this viewer's statuses: not the chain's
        for st in msg.status:
            if st.name.startswith(own):
                continue
            self.status.update(st.name, {kv.key: kv.value for kv in st.values})

    def _on_event(self, msg: Header) -> None:
        self.status.initial_pose_stamp = msg.stamp.sec + msg.stamp.nanosec * 1e-9

    # ---------------------------------------------------------------- page actions
    # called from the page's threads: queued, run on the executor's thread
    def _ask_method(self, method: str) -> str:
        self._requests.append(('method', method))
        return f'switching the method to {method} ...'

    def _ask_align(self) -> str:
        self._requests.append(('align', None))
        return 'calling start_alignment ...'

    def _run_requests(self) -> None:
        while self._requests:
            kind, arg = self._requests.popleft()
            if kind == 'align':
                self._call_align()
            else:
                self._call_method(arg)

    def _call_align(self) -> None:
        if not self.align_client.service_is_ready():
            self.page.set_reply('start_alignment: no such service in '
                                f'{self.get_namespace()} (segment_fusion or hand_composed)')
            return
        fut = self.align_client.call_async(Trigger.Request())

        def done(f) -> None:
            r = f.result()
            self.page.set_reply(f'start_alignment: {r.message}' if r is not None and
                                r.success else 'start_alignment failed')
        fut.add_done_callback(done)

    def _call_method(self, method: str) -> None:
        ready = [n for n, c in self.param_clients.items() if c.service_is_ready()]
        if not ready:
            self.page.set_reply('method: no ' + ' or '.join(self.param_clients) +
                                f' in {self.get_namespace()}')
            return
        name = ready[0]
        req = SetParameters.Request()
        req.parameters = [ParameterMsg(name='method', value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value=method))]
        fut = self.param_clients[name].call_async(req)

        def done(f) -> None:
            r = f.result()
            res = r.results[0] if r is not None and r.results else None
            if res is not None and res.successful:
                self._method_set = method
                self._method_until = time.monotonic() + 3.0
                self.page.set_reply(f'{name}: method {method}')
            else:
                self.page.set_reply(f'{name}: method {method} refused'
                                    + (f' ({res.reason})' if res is not None else ''))
        fut.add_done_callback(done)

    # ---------------------------------------------------------------- refresh
    def _frame(self) -> ViewFrame:
        frame = ViewFrame()
        st = self.status
        if self._tips is not None:
            try:
                stamp, vals = parse_pose_array(self._tips)
            except RawFormatError:
                stamp, vals = None, None
            if vals is not None:
                frame.valid = tip_validity(vals)
                frame.stamp = stamp * 1e-9
                now = self.get_clock().now().nanoseconds * 1e-9
                frame.age = now - frame.stamp
        if self._joints is not None:
            js = deserialize_message(self._joints, JointState)
            self._joints = None
            self._angles = joint_angles(js)
        frame.angles = self._angles
        if self._angles is None:
            frame.valid = np.zeros(len(FINGERS), bool)
            if self._tips is not None:
                frame.note = ('**No joint_states**: the hand cannot be drawn (hand_composed '
                              'with publish_joint_states false?)')
        method = st.method
        if self._method_set is not None and time.monotonic() < self._method_until:
            method = self._method_set
        frame.method = method
        frame.alignment = st.alignment_text()
        frame.strips = dict(st.strips)
        frame.rate_hz = st.rate_hz
        frame.note += self._input_note
        if st.received and time.monotonic() - st.received > 5.0:
            frame.note += (f'**No diagnostics for {time.monotonic() - st.received:.0f} s** '
                           '(strips, rate and alignment may be out of date)')
        return frame

    def _on_frame(self) -> None:
        self._take()
        self._run_requests()
        self.page.show(self._frame())
        self.frames_drawn += 1

    def _check_input(self) -> None:
        """A page note when nothing publishes the view topics but the full-rate ones are
        (a chain with view_rate 0 or older, ``ros2 bag play`` of a bag without them): the
        graph is asked, nothing is subscribed."""
        self._input_note = ''
        if self.input != 'view' or self.sub_tips.get_publisher_count() > 0:
            return
        full = self.reader.get_publishers_info_by_topic(
            self.reader.resolve_topic_name(INPUTS['full'][0]))
        if full:
            self._input_note = ('**Nothing publishes view/fingertips** but fingertips is '
                                "published: the chain's view_rate is 0 or the source has no "
                                'view topics; start the viewer with -p input:=full')

    def _on_own_diag(self) -> None:
        self._check_input()
        t0, n0 = self._win
        now = time.monotonic()
        rate = (self.frames_drawn - n0) / max(now - t0, 1e-9)
        self._win = (now, self.frames_drawn)
        low = rate < 0.8 * self.frame_rate
        self.pub_diag.publish(diag_array(self, [diag_status(
            diag_name(self, 'view'), f'http://localhost:{self.page.port}',
            DIAG_WARN if low else DIAG_OK,
            f'{rate:.1f} Hz' + (' (below the frame rate)' if low else ''),
            {'view_rate_hz': rate, 'frames_drawn': self.frames_drawn,
             'messages_total': self.messages, 'input': self.input,
             'frame_rate': self.frame_rate, 'nice': self.nice,
             'autogroup_nice': '-' if self.autogroup_nice is None else self.autogroup_nice,
             'render_budget': self.render_budget, 'render_scale': self.render_scale})]))

    def destroy_node(self) -> None:
        page = getattr(self, 'page', None)
        if page is not None:
            page.stop()
        reader = getattr(self, 'reader', None)
        if reader is not None:
            reader.destroy_node()
        super().destroy_node()


def _unused(_msg) -> None:
    """Callback of the reader node's subscriptions, which are never spun."""


def main(args=None) -> int:
    return run_node(lambda: HandViewerNode(own_process=True), args)


if __name__ == '__main__':
    raise SystemExit(main())
