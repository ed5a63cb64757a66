"""hand_solver: fused segment orientations -> fingertips, joint states, skeleton markers.

Subscribes ``segment_orientations`` and ``segment_orientations_6d`` (paired by stamp) and
``initial_pose_event``; runs :class:`handtrack_ros.core.pipeline.SolverStage` per frame
with the method of the ``method`` parameter (switchable while running). The contract is in
docs/interface.md.

Supervision (:mod:`.supervisor`): every subscription and timer callback runs through a
guard, and so does each frame (``_solve``, stage ``frame``): an exception drops that frame
only (no fingertips published for it); ``hand_solver: supervisor`` in ``/diagnostics``
reports exceptions and inputs that stopped (``no orientation messages for N s``).
"""
from __future__ import annotations

from collections import OrderedDict
import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point, Pose, PoseArray
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from ..core import compiled
from ..core.alignment import IpaEvent
from ..core.kinematics import FINGER_LEVELS, JOINT_CHILD
from ..core.model import DOF_NAMES, FINGERS, SEGMENTS, SubjectError, load_subject
from ..core.pipeline import METHODS, SolverStage, TrackResult
from ..core.quaternion import dq_translation_part, qrotate
from ..ros_conv import msg_to_quat, quat_to_msg_fields
from .fusion_node import pose_array_template
from .rawmsg import RawFormatError, RawLayout, RawTemplate, parse_pose_array
from .contract import declare_output_contract, LatencyMonitor, matched_counts
from .runtime import (check_input_file, check_output_file, check_parameter_keys, declare,
                      declare_frame_prefix, diag_array_cdr, diag_hardware_id, diag_name,
                      DIAG_OK, DIAG_WARN, latched_qos, method_change, output_qos,
                      run_node, StartupError)
from .supervisor import Supervisor
from .timing_log import COLUMNS, TimingLog
from .tf_out import TfOutput
from .view_out import ViewOutput

__all__ = ['HandSolverNode', 'main', 'poses_to_quats', 'TrackOutputs']

NSEG = len(SEGMENTS)
NAN = float('nan')
_XYZW = np.array([1, 2, 3, 0])
DISTAL = JOINT_CHILD[FINGER_LEVELS[2]]          # segment index of F1d..F5d


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def poses_to_quats(msg: PoseArray) -> np.ndarray:
    """(17, 4) [w, x, y, z] from a segment_orientations message; a zero or non-finite
    quaternion (missing segment) and a wrong pose count give NaN rows."""
    q = np.full((NSEG, 4), np.nan)
    for i, p in enumerate(msg.poses[:NSEG]):
        q[i] = msg_to_quat(p.orientation)
    return _normalise(q)


def _normalise(q: np.ndarray) -> np.ndarray:
    n = np.sqrt(np.sum(q * q, axis=1))
    bad = ~(np.isfinite(n) & (n > 0.5) & (n < 1.5))
    q[bad] = np.nan
    ok = ~bad
    q[ok] /= n[ok, None]
    return q


_WXYZ = np.array([6, 3, 4, 5])      # orientation w, x, y, z in a pose's 7 values


def pose_values_to_quats(vals: np.ndarray) -> np.ndarray:
    """:func:`poses_to_quats` of a serialised PoseArray's (n, 7) values."""
    q = np.full((NSEG, 4), np.nan)
    k = min(len(vals), NSEG)
    q[:k] = vals[:k, _WXYZ]
    return _normalise(q)


def _set_joint_positions(msg: JointState, values: np.ndarray) -> None:
    msg.position = [float(v) for v in values]


def _bones() -> np.ndarray:
    """(NBONES, 2) node indices of the skeleton's lines; nodes: 0 the WCS origin, 1 + s the
    origin of segment s, 18 + f the base of finger f on the hand (see skeleton)."""
    pairs = [(0, 1 + 1)]                                   # WCS origin -> hand
    for f in range(len(FINGERS)):
        chain = [18 + f] + [1 + s_ for s_ in (2 + 3 * f, 3 + 3 * f, 4 + 3 * f)]
        pairs.append((0, 18 + f))
        pairs += list(zip(chain[:-1], chain[1:]))
    return np.array(pairs)


_BONES = _bones()
_BONE_RGBA = np.array([0.2, 0.6, 1.0, 1.0])
_TIP_RGBA = np.array([1.0, 0.3, 0.2, 1.0])


def _marker_array_template(ns: str, frame: str = 'wcs') -> MarkerArray:
    out = MarkerArray()
    for mid, kind, scale in ((0, Marker.LINE_LIST, (0.004, 0.0, 0.0)),
                             (1, Marker.SPHERE_LIST, (0.01, 0.01, 0.01))):
        m = Marker()
        m.header.frame_id = frame
        m.ns = ns
        m.id = mid
        m.type = kind
        m.action = Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x, m.scale.y, m.scale.z = scale
        rgba = _BONE_RGBA if mid == 0 else _TIP_RGBA
        m.color.r, m.color.g, m.color.b, m.color.a = (float(np.float32(c)) for c in rgba)
        out.markers.append(m)
    return out


def _set_points(m: Marker, v: np.ndarray) -> None:
    v = np.asarray(v, dtype=float).reshape(-1, 3)
    m.points = [Point(x=float(a), y=float(b), z=float(c)) for a, b, c in v]


def _set_colors(m: Marker, v: np.ndarray) -> None:
    v = np.asarray(v, dtype=np.float32).reshape(-1, 4)
    m.colors = [ColorRGBA(r=float(a), g=float(b), b=float(c), a=float(d))
                for a, b, c, d in v]


class TrackOutputs:
    """Conversion of a TrackResult into the output messages (reused message objects);
    shared by the solver node and the composed node."""

    def __init__(self, model, frame_prefix: str = '') -> None:
        from ..core.kinematics import Kinematics
        self.kin = Kinematics(model)
        self.frame = f'{frame_prefix}wcs'          # the WCS, frame of every output
        self.tips = PoseArray()
        self.tips.header.frame_id = self.frame
        self.tips.poses = [Pose() for _ in FINGERS]
        self.joints = JointState()
        self.joints.name = list(DOF_NAMES)
        self.marker_ns = 'hand'
        # the same messages serialised directly (publish(bytes)): see .rawmsg
        self._raw_tips = pose_array_template(self.frame, len(FINGERS))
        js = JointState()
        js.name = list(DOF_NAMES)
        self._raw_joints = RawTemplate(js, len(DOF_NAMES), _set_joint_positions)
        self._tip_vals = np.empty((len(FINGERS), 7))
        self._raw_markers: RawLayout | None = None

    def fingertips_raw(self, stamp_ns: int, r: TrackResult) -> bytes:
        """The serialised :meth:`fingertips` message."""
        v = self._tip_vals
        ok = r.valid[:, None]
        v[:, :3] = np.where(ok, r.fingertips, np.nan)
        v[:, 3:] = np.where(ok, r.poses[DISTAL, :4][:, _XYZW], 0.0)
        return self._raw_tips.encode(stamp_ns, v)

    def joint_states_raw(self, stamp_ns: int, r: TrackResult) -> bytes:
        """The serialised :meth:`joint_states` message."""
        return self._raw_joints.encode(stamp_ns, r.joint_angles)

    def fingertips(self, stamp, r: TrackResult) -> PoseArray:
        msg = self.tips
        msg.header.stamp = stamp
        for i, pose in enumerate(msg.poses):
            if r.valid[i]:
                p = r.fingertips[i]
                pose.position.x, pose.position.y, pose.position.z = \
                    float(p[0]), float(p[1]), float(p[2])
                quat_to_msg_fields(r.poses[DISTAL[i], :4], pose.orientation)
            else:
                pose.position.x = pose.position.y = pose.position.z = NAN
                o = pose.orientation
                o.x = o.y = o.z = o.w = 0.0
        return msg

    def joint_states(self, stamp, r: TrackResult) -> JointState:
        msg = self.joints
        msg.header.stamp = stamp
        msg.position = [float(v) for v in r.joint_angles]
        return msg

    def skeleton(self, r: TrackResult):
        """The skeleton's geometry: bone end points (2 * NBONES, 3) in pairs, their
        visibility (2 * NBONES,), fingertips (5, 3) and theirs (5,). Invisible parts (an
        invalid finger, a non-finite pose) are at the origin; the layout never changes, so
        that markers can be serialised from a fixed template."""
        poses = r.poses
        org = dq_translation_part(poses)                        # (17, 3) segment origins
        hand = poses[1]
        bases = dq_translation_part(hand)[None] + qrotate(hand[:4], self.kin.base)
        nodes = np.concatenate([np.zeros((1, 3)), org, bases])  # 0, segments 1.., bases 18..
        pts = nodes[_BONES].reshape(-1, 3)
        valid = np.asarray(r.valid, dtype=bool)
        ok = np.isfinite(nodes[_BONES]).all(axis=(1, 2)) & np.concatenate(
            [[True], np.repeat(valid, 4)])                      # an invalid finger: hidden
        ok = np.repeat(ok, 2)
        pts = np.where(ok[:, None], pts, 0.0)
        tip_ok = valid & np.isfinite(r.fingertips).all(-1)
        tips = np.where(tip_ok[:, None], r.fingertips, 0.0)
        return pts, ok, tips, tip_ok

    def markers(self, stamp, r: TrackResult) -> MarkerArray:
        """Skeleton: bones as a LINE_LIST (id 0), fingertips as a SPHERE_LIST (id 1), frame
        'wcs', per-point colours; a part that is not valid has alpha 0 (same point
        count always)."""
        pts, ok, tips, tip_ok = self.skeleton(r)
        out = _marker_array_template(self.marker_ns, self.frame)
        bones, tip = out.markers
        bones.header.stamp = stamp
        tip.header.stamp = stamp
        _set_points(bones, pts.reshape(-1))
        _set_colors(bones, np.where(ok[:, None], _BONE_RGBA, 0.0).reshape(-1))
        _set_points(tip, tips.reshape(-1))
        _set_colors(tip, np.where(tip_ok[:, None], _TIP_RGBA, 0.0).reshape(-1))
        return out

    def markers_raw(self, stamp_ns: int, r: TrackResult) -> bytes:
        """The serialised :meth:`markers` message (from a fixed template)."""
        if self._raw_markers is None:
            ma = _marker_array_template(self.marker_ns, self.frame)
            b, t = ma.markers
            self._raw_markers = RawLayout(ma, [b.header.stamp, t.header.stamp], [
                (lambda m, v: _set_points(m.markers[0], v), 3 * len(_BONES) * 2, np.float64),
                (lambda m, v: _set_colors(m.markers[0], v), 4 * len(_BONES) * 2, np.float32),
                (lambda m, v: _set_points(m.markers[1], v), 3 * len(FINGERS), np.float64),
                (lambda m, v: _set_colors(m.markers[1], v), 4 * len(FINGERS), np.float32)])
        pts, ok, tips, tip_ok = self.skeleton(r)
        return self._raw_markers.encode(
            stamp_ns, pts, np.where(ok[:, None], _BONE_RGBA, 0.0),
            tips, np.where(tip_ok[:, None], _TIP_RGBA, 0.0))


class HandSolverNode(Node):

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault('namespace', 'hand')     # as every node; -r __ns:=... moves it
        super().__init__('hand_solver', **kwargs)
        self.method = declare(self, 'method', 'M2', 'Tracking method; can be changed while '
                              'running', choices=tuple(METHODS)).upper()
        if self.method not in METHODS:
            raise StartupError(f'hand_solver: unknown method {self.method!r} '
                               f'(known: {", ".join(METHODS)})')
        self.subject_file = declare(self, 'subject_file', '', 'Subject YAML (empty: the '
                                    'embedded default subject)', read_only=True)
        self.marker_rate = declare(self, 'marker_rate', 30.0, 'Skeleton marker rate, Hz '
                                   '(0: off)', read_only=True, lo=0.0, hi=1000.0)
        self.buffer_len = declare(self, 'buffer_frames', 200, 'Orientation frames kept to '
                                  'serve a late initial-pose event', read_only=True,
                                  lo=2, hi=100000)
        diag_period = declare(self, 'diagnostics_period', 1.0, 'Diagnostics interval, s',
                              read_only=True, lo=0.05, hi=60.0)
        timing = declare(self, 'timing_log', '', 'Write per-frame timings (stamp, first '
                         'and last orientation message received, solved, published; ns, '
                         "CLOCK_MONOTONIC) to this .npy file at shutdown ('': off)",
                         read_only=True)
        self.contract = declare_output_contract(self)
        self.latency = LatencyMonitor()
        self.supervisor = sup = Supervisor(self, diag_period, what='orientation messages')
        self.frame_prefix = declare_frame_prefix(self)
        self.tf = TfOutput(self, self.frame_prefix)
        self.view = ViewOutput(self)         # view/fingertips, view/joint_states
        check_parameter_keys(self)
        check_input_file(self, 'subject_file', self.subject_file, 'a subject YAML file')
        check_output_file(self, 'timing_log', timing, 'a .npy file to write')
        self._timing = TimingLog(timing, 1 + len(COLUMNS['hand_solver']))
        self._t_first: dict[int, int] = {}      # stamp -> first message received (timing)
        self._t_all = 0
        try:
            self.model = load_subject(self.subject_file or None)
        except SubjectError as exc:
            raise StartupError(f'hand_solver: {exc}') from None
        # per frame: an exception drops this frame only (bound method replaced by its guard)
        self._solve = sup.guard(self._solve, 'frame')
        self.solver = SolverStage(self.model, self.method)
        self.out = TrackOutputs(self.model, self.frame_prefix)

        self._half: dict[int, list] = {}      # stamp -> [q6, q9, q3] waiting to be complete
        self._ring: OrderedDict[int, tuple] = OrderedDict()   # stamp -> (q6, q9, q3)
        self._event_pending: int | None = None
        self.aligned_stamp: int | None = None
        self._last_marker = -math.inf
        self.frames = 0
        self.unpaired = 0
        self._win_frames = 0
        self._win_valid = np.zeros(5)
        self._last_valid = np.zeros(5, dtype=bool)
        self._no_m3 = False                 # the last frame's M3 orientations all invalid

        out = output_qos()
        ctl = self.contract.qos()
        self.pub_tips = self.create_publisher(PoseArray, 'fingertips', ctl)
        self.pub_joints = self.create_publisher(JointState, 'joint_states', ctl)
        self.pub_markers = self.create_publisher(MarkerArray, 'markers', 5)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.tf.open()
        # raw=True: serialised messages, read with numpy (see .rawmsg)
        on_orient = sup.guard(self._on_orient, 'orientations', data=True)
        self.sub9 = self.create_subscription(PoseArray, 'segment_orientations',
                                             lambda m: on_orient(m, 1), out, raw=True)
        self.sub6 = self.create_subscription(PoseArray, 'segment_orientations_6d',
                                             lambda m: on_orient(m, 0), out, raw=True)
        self.sub3 = self.create_subscription(PoseArray, 'segment_orientations_m3',
                                             lambda m: on_orient(m, 2), out, raw=True)
        self.bad_messages = 0
        self.sub_ev = self.create_subscription(Header, 'initial_pose_event',
                                               sup.guard(self._on_event, 'event'),
                                               latched_qos())
        self.add_on_set_parameters_callback(self._on_params)
        self.diag_timer = self.create_timer(diag_period, sup.guard(self._on_diag,
                                                                   'diagnostics'))
        self._win_start = self._now()
        self.get_logger().info(f'hand_solver: method {self.method}, subject '
                               f'{self.model.subject_id} ({self.model.side}); per-frame '
                               f'kernels: {compiled.ACTIVE}')

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # ---------------------------------------------------------------- parameters
    def _on_params(self, params: list[Parameter]) -> SetParametersResult:
        method, reason = method_change(params, METHODS)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        if method is not None:
            self.method = method
            self.solver.set_method(method)
            self.get_logger().info(f'hand_solver: method {method}')
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------- input
    def _on_event(self, msg: Header) -> None:
        st = stamp_ns(msg.stamp)
        self.get_logger().info(f'initial-pose event at t={st * 1e-9:.3f} s')
        if not self._align(st):
            self._event_pending = st

    def _align(self, st: int) -> bool:
        frame = self._ring.get(st)
        if frame is None:
            return False
        q6, q9, q3 = frame
        segs = np.isfinite(q6[:, 0]) & np.isfinite(q9[:, 0])
        ev = IpaEvent(index=0, start=0, bias=np.full((NSEG, 3), np.nan), segments=segs,
                      t=st * 1e-9)
        self.solver.on_initial_pose(ev, q6, q9, q3 if np.isfinite(q3[:, 0]).any() else None)
        self.aligned_stamp = st
        self._event_pending = None
        return True

    def _on_orient(self, data: bytes, kind: int) -> None:
        t_rx = time.perf_counter_ns() if self._timing.enabled else 0
        try:
            st, vals = parse_pose_array(data)
        except RawFormatError:
            self.bad_messages += 1
            return
        pair = self._half.get(st)
        if pair is None:
            pair = self._half[st] = [None, None, None]
            if t_rx:
                self._t_first[st] = t_rx
        pair[kind] = pose_values_to_quats(vals)
        if pair[0] is None or pair[1] is None or pair[2] is None:
            if len(self._half) > 8:          # a partner that never came
                for k in sorted(self._half)[:-8]:
                    del self._half[k]
                    self._t_first.pop(k, None)
                    self.unpaired += 1
            return
        del self._half[st]
        self._t_all = t_rx
        q6, q9, q3 = pair
        self._ring[st] = (q6, q9, q3)
        while len(self._ring) > self.buffer_len:
            self._ring.popitem(last=False)
        if self._event_pending is not None:
            self._align(self._event_pending)
        self._solve(st, q6, q9, q3)

    def _solve(self, st: int, q6: np.ndarray, q9: np.ndarray, q3: np.ndarray) -> None:
        self._no_m3 = not np.isfinite(q3[:, 0]).any()   # segment_fusion runs without M3
        r = self.solver.update(q6, q9, q3=None if self._no_m3 else q3)
        t_solved = time.perf_counter_ns() if self._timing.enabled else 0
        tips = self.out.fingertips_raw(st, r)
        self.pub_tips.publish(tips)
        joints = self.out.joint_states_raw(st, r)
        self.pub_joints.publish(joints)
        if self.view.rate:
            self.view.offer(st, tips, joints)
        if t_solved:
            self._timing.add(st, self._t_first.pop(st, 0), self._t_all, t_solved,
                             time.perf_counter_ns())
        self.latency.add(self.get_clock().now().nanoseconds, st, self.contract.max_latency)
        self.tf.update(st, r)
        self.frames += 1
        self._win_frames += 1
        self._win_valid += r.valid
        self._last_valid = r.valid
        if self.marker_rate > 0:
            now = self._now()
            if now - self._last_marker >= 1.0 / self.marker_rate and bool(r.aligned):
                self._last_marker = now
                self.pub_markers.publish(self.out.markers_raw(st, r))

    # ---------------------------------------------------------------- diagnostics
    def _on_diag(self) -> None:
        now = self._now()
        dt = max(now - self._win_start, 1e-9)
        n = max(self._win_frames, 1)
        aligned = self.solver.aligned
        values = {'solver_rate_hz': self._win_frames / dt, 'frames_total': self.frames,
                  'method': self.method, 'aligned': aligned,
                  'initial_pose_stamp': ('none' if self.aligned_stamp is None
                                         else f'{self.aligned_stamp * 1e-9:.6f}'),
                  'unpaired_frames_total': self.unpaired,
                  'bad_messages_total': self.bad_messages,
                  'fingers_valid_now': ' '.join(f for f, v in zip(FINGERS, self._last_valid)
                                                if v) or 'none'}
        for f, v in zip(FINGERS, self._win_valid):
            values[f'valid_fraction.{f}'] = float(v / n)
        lat = self.latency.window()
        values.update(lat or {})
        values['late_samples_total'] = self.latency.total_late
        values.update(matched_counts((self.pub_tips, self.pub_joints),
                                     (self.sub9, self.sub6, self.sub3)))
        invalid = [f for f, v in zip(FINGERS, self._last_valid) if not v]
        if self._win_frames == 0:
            level, text = DIAG_WARN, 'no orientation frames'
        elif self.method == 'M3' and self._no_m3:
            level, text = DIAG_WARN, ('M3: no M3 orientations (segment_fusion runs '
                                      'without M3: m3_standby false)')
        elif not aligned:
            level, text = DIAG_WARN, f'{self.method}: waiting for the initial pose'
        elif invalid:
            level, text = DIAG_WARN, f'{self.method}: invalid fingers ' + ', '.join(invalid)
        else:
            level, text = DIAG_OK, f'{self.method}: tracking'
        if lat and lat['latency_ms_max'] > self.contract.max_latency * 1e3 > 0:
            level = max(level, DIAG_WARN)
            text += (f'; latency up to {lat["latency_ms_max"]:.1f} ms (limit '
                     f'{self.contract.max_latency * 1e3:.1f} ms)')
        # serialised directly: no message objects to build and convert (diag_array_cdr)
        self.pub_diag.publish(diag_array_cdr(self.get_clock().now().nanoseconds, [
            (diag_name(self, 'tracking'), diag_hardware_id(self), level, text, values)]))
        self._win_frames = 0
        self._win_valid[:] = 0
        self._win_start = now

    def destroy_node(self) -> None:
        if hasattr(self, '_timing'):
            self._timing.save_logged(self.get_logger())
        super().destroy_node()


def main(args=None) -> int:
    return run_node(HandSolverNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
