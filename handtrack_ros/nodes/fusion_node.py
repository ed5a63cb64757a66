"""segment_fusion: 17 raw IMU streams -> fused segment orientations (live FusionStage).

Subscribes ``<seg>/imu/data_raw`` (sensor_msgs/Imu) and ``<seg>/imu/mag``
(sensor_msgs/MagneticField) of all segments, assembles frames by header stamp
(:mod:`.assembly`), runs :class:`handtrack_ros.core.pipeline.FusionStage` per frame and
publishes ``segment_orientations`` (9D) and ``segment_orientations_6d`` (6D) as
geometry_msgs/PoseArray in SEGMENTS order, plus ``initial_pose_event`` when the initial
pose completes. The contract is in docs/interface.md.

Supervision (:mod:`.supervisor`): every subscription and timer callback runs through a
guard, and so does each frame (``_process``, stage ``frame``): an exception drops that
frame only (nothing published for it); ``segment_fusion: supervisor`` in ``/diagnostics``
reports exceptions and inputs that stopped (``no IMU messages for N s``).
"""
from __future__ import annotations

from functools import partial
import math
import struct
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Pose, PoseArray
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu, MagneticField
from builtin_interfaces.msg import Time
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from ..core import compiled
from ..core.alignment import AlignmentParams
from ..core.gates import GateDiagnostics
from ..core.model import FINGERS, SEGMENTS, SubjectError, load_subject
from ..core.pipeline import FusionStage
from ..ros_conv import quat_to_msg_fields
from .assembly import AssembledFrame, FrameAssembler
from .contract import matched_counts
from .rawmsg import RawFormatError, RawTemplate, parse_imu, parse_mag
from .runtime import (check_input_file, check_output_file, check_parameter_keys,
                      declare_frame_prefix,
                      DIAG_OK, DIAG_WARN,
                      StartupError, declare, diag_array_cdr, diag_hardware_id, diag_name,
                      latched_qos,
                      output_qos, run_node, sensor_qos)
from .supervisor import Supervisor
from .timing_log import COLUMNS, TimingLog

__all__ = ['SegmentFusionNode', 'main', 'STRIPS', 'topic_name', 'declare_initial_pose',
           'fill_pose_array']

NSEG = len(SEGMENTS)
NAN = float('nan')
# Hardware strips: forearm and hand IMUs are single, each finger is one strip of three.
STRIPS: dict[str, tuple[int, ...]] = {'forearm': (0,), 'hand': (1,)}
STRIPS.update({f: tuple(2 + 3 * i + k for k in range(3)) for i, f in enumerate(FINGERS)})


def topic_name(seg: str, leaf: str) -> str:
    """Relative topic of a segment: ``f2p/imu/data_raw`` (REP 145 under a segment ns)."""
    return f'{seg.lower()}/imu/{leaf}'


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def fill_pose_array(msg: PoseArray, q: np.ndarray) -> None:
    """Write orientations (17, 4) [w, x, y, z] into the preallocated poses; a NaN row
    becomes orientation (0, 0, 0, 0) with position NaN (segment missing)."""
    for pose, qs in zip(msg.poses, q):
        if math.isfinite(qs[0]):
            quat_to_msg_fields(qs, pose.orientation)
            pose.position.x = pose.position.y = pose.position.z = 0.0
        else:
            o = pose.orientation
            o.x = o.y = o.z = o.w = 0.0
            pose.position.x = pose.position.y = pose.position.z = NAN


_XYZW = np.array([1, 2, 3, 0])


def pose_array_values(q: np.ndarray) -> np.ndarray:
    """The (17, 7) float block (position, orientation x y z w per pose) that
    :func:`fill_pose_array` writes, for a serialised PoseArray."""
    ok = np.isfinite(q[:, :1])
    vals = np.empty((len(q), 7))
    vals[:, :3] = np.where(ok, 0.0, np.nan)
    vals[:, 3:] = np.where(ok, q[:, _XYZW], 0.0)
    return vals


_NO_POSES = pose_array_values(np.full((NSEG, 4), np.nan))     # every segment missing


def _set_pose_block(msg: PoseArray, values: np.ndarray) -> None:
    for pose, v in zip(msg.poses, values.reshape(-1, 7)):
        pose.position.x, pose.position.y, pose.position.z = (float(x) for x in v[:3])
        o = pose.orientation
        o.x, o.y, o.z, o.w = (float(x) for x in v[3:])


def pose_array_template(frame_id: str, n: int) -> RawTemplate:
    msg = PoseArray()
    msg.header.frame_id = frame_id
    msg.poses = [Pose() for _ in range(n)]
    return RawTemplate(msg, 7 * n, _set_pose_block)


def declare_initial_pose(node: Node) -> tuple[AlignmentParams, bool]:
    """The initial-pose parameters (read-only) shared by segment_fusion and hand_composed."""
    ip = AlignmentParams()
    params = AlignmentParams(
        duration=declare(node, 'initial_pose.duration', ip.duration, 'Length of the still '
                         'initial pose, s', read_only=True, lo=0.1, hi=60.0),
        gyr_threshold=declare(node, 'initial_pose.gyr_threshold', ip.gyr_threshold,
                              'Max angular rate norm when still, rad/s', read_only=True,
                              lo=0.0, hi=10.0),
        acc_threshold=declare(node, 'initial_pose.acc_threshold', ip.acc_threshold,
                              'Max | |acc| - g | when still, m/s^2', read_only=True,
                              lo=0.0, hi=20.0),
        neutral_threshold=declare(node, 'initial_pose.neutral_threshold',
                                  ip.neutral_threshold, 'Max angle between measured and '
                                  'expected gravity direction in the neutral pose, rad',
                                  read_only=True, lo=0.0, hi=math.pi),
        bias_sigma=ip.bias_sigma, min_fraction=ip.min_fraction)
    neutral = declare(node, 'initial_pose.neutral_check', True, 'Require the neutral pose '
                      '(not only stillness)', read_only=True)
    return params, neutral


class SegmentFusionNode(Node):

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault('namespace', 'hand')     # as every node; -r __ns:=... moves it
        super().__init__('segment_fusion', **kwargs)
        self.rate_hint = declare(self, 'rate', 100.0, 'Sample rate hint in Hz (VQF sample '
                                 'time when rate_from_stamps is false; frame timeout before '
                                 'the rate is measured)', read_only=True, lo=1.0, hi=5000.0)
        self.rate_from_stamps = declare(
            self, 'rate_from_stamps', True, 'Measure the sample rate from the median stamp '
            'interval of the first warmup_frames frames (held back until then)',
            read_only=True)
        self.warmup = declare(self, 'warmup_frames', 20, 'Frames used to measure the rate',
                              read_only=True, lo=2, hi=1000)
        self.mag_rate = declare(self, 'mag_rate', 0.0, 'Magnetometer rate in Hz (0: measure '
                                'from the stamps, else the sample rate)', read_only=True,
                                lo=0.0, hi=5000.0)
        self.subject_file = declare(self, 'subject_file', '', 'Subject YAML (empty: the '
                                    'embedded default subject)', read_only=True)
        self.m3_standby = declare(self, 'm3_standby', True, "Run M3's heading corrector "
                                  '(segment_orientations_m3; false: not run, published '
                                  "invalid, so hand_solver's M3 gives invalid fingertips: "
                                  'this node does not know the method)', read_only=True)
        self.ip_params, self.neutral_check = declare_initial_pose(self)
        self.publish_imu_data = declare(self, 'publish_imu_data', False, 'Also publish '
                                        '<seg>/imu/data (Imu with 9D orientation, imu_tools '
                                        'interop); can be switched while running')
        qos_name = declare(self, 'sensor_qos', 'reliable', 'Reliability of the raw IMU '
                           'subscriptions', read_only=True, choices=('reliable', 'best_effort'))
        timeout = declare(self, 'frame_timeout', 3.0, 'A frame is emitted incomplete after '
                          'this many sample periods', read_only=True, lo=0.5, hi=20.0)
        recent = declare(self, 'expected_window', 3.0, 'A segment silent for this many '
                         'frames is no longer waited for (counted in frames: after a gap '
                         'of all segments every one is still waited for)', read_only=True,
                         lo=1.0, hi=1000.0)
        diag_period = declare(self, 'diagnostics_period', 1.0, 'Diagnostics interval, s',
                              read_only=True, lo=0.05, hi=60.0)
        timing = declare(self, 'timing_log', '', 'Write per-frame timings (stamp, first '
                         'message of the frame received, frame complete, fused, published; '
                         "ns, CLOCK_MONOTONIC) to this .npy file at shutdown ('': off)",
                         read_only=True)
        self.supervisor = sup = Supervisor(self, diag_period, what='IMU messages')
        self.frame_prefix = declare_frame_prefix(self)
        self.world = f'{self.frame_prefix}enu'
        check_parameter_keys(self)
        check_input_file(self, 'subject_file', self.subject_file, 'a subject YAML file')
        check_output_file(self, 'timing_log', timing, 'a .npy file to write')
        self._timing = TimingLog(timing, 1 + len(COLUMNS['segment_fusion']))
        self._t_first: dict[int, int] = {}      # stamp -> first message received (timing)

        try:
            self.model = load_subject(self.subject_file or None)
        except SubjectError as exc:
            raise StartupError(f'segment_fusion: {exc}') from None
        # per frame: an exception drops this frame only (bound method replaced by its guard)
        self._process = sup.guard(self._process, 'frame')

        self.assembler = FrameAssembler(NSEG, self.rate_hint, timeout, recent)
        self._rx = False                    # a raw message arrived since the last poll
        self.stage: FusionStage | None = None
        self._gate_diag = GateDiagnostics()     # gates: rejected samples per period
        self._held: list[AssembledFrame] = []
        self._mag_stamps: list[int] = []
        self._align_requested = False
        self.events = 0
        self.last_event_stamp = None

        out = output_qos()
        self.pub9 = self.create_publisher(PoseArray, 'segment_orientations', out)
        self.pub6 = self.create_publisher(PoseArray, 'segment_orientations_6d', out)
        self.pub3 = self.create_publisher(PoseArray, 'segment_orientations_m3', out)
        self.pub_event = self.create_publisher(Header, 'initial_pose_event', latched_qos())
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.pub_imu: list = []
        self._raw_poses = pose_array_template(self.world, NSEG)
        self.bad_messages = 0
        if self.publish_imu_data:
            self._make_imu_publishers()

        qos = sensor_qos(qos_name)
        self.subs = []
        # raw=True: the callbacks get the serialised message (no Python message objects)
        for i, seg in enumerate(SEGMENTS):
            self.subs.append(self.create_subscription(
                Imu, topic_name(seg, 'data_raw'),
                sup.guard(self._imu_callback(i), 'imu', data=True), qos, raw=True))
            self.subs.append(self.create_subscription(
                MagneticField, topic_name(seg, 'mag'),
                sup.guard(partial(self._on_mag, i), 'mag', data=True), qos, raw=True))
        self.srv = self.create_service(Trigger, 'start_alignment', self._on_start_alignment)
        self.add_on_set_parameters_callback(self._on_params)
        self._poll_period = max(0.002, 0.5 / self.rate_hint)
        self._last_poll = self._now()
        self.poll_timer = self.create_timer(self._poll_period,
                                            sup.guard(self._on_poll, 'poll'))
        self.diag_timer = self.create_timer(diag_period, sup.guard(self._on_diag,
                                                                   'diagnostics'))

        # diagnostics window
        self._win_frames = 0
        self._win_incomplete = 0
        self._win_missing = {k: 0 for k in STRIPS}
        self._missing_now = np.zeros(NSEG, dtype=bool)
        self._win_start = self._now()
        self.get_logger().info(
            f'segment_fusion: subject {self.model.subject_id} ({self.model.side}), '
            f'rate hint {self.rate_hint:g} Hz, waiting for {NSEG} segments; per-frame '
            f'kernels: {compiled.ACTIVE}')

    # ---------------------------------------------------------------- helpers
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _make_imu_publishers(self) -> None:
        if not self.pub_imu:
            qos = output_qos()
            self.pub_imu = [self.create_publisher(Imu, topic_name(s, 'data'), qos)
                            for s in SEGMENTS]

    def _drop_imu_publishers(self) -> None:
        for p in self.pub_imu:
            self.destroy_publisher(p)
        self.pub_imu = []

    # ---------------------------------------------------------------- callbacks
    def _on_imu(self, seg: int, data: bytes) -> None:
        self._imu_callback(seg)(data)

    def _imu_callback(self, seg: int):
        """The callback of one segment's ``Imu`` topic: the hot path (17 calls a frame),
        with what it uses bound once."""
        add, parse, process = self.assembler.add_imu, parse_imu, self._process
        now, timing = self._now, self._timing

        def on_imu(data: bytes) -> None:
            try:
                st, w, a = parse(data)
            except (RawFormatError, struct.error):
                self.bad_messages += 1
                return
            self._rx = True
            if timing.enabled:
                self._first_received(st)
            for f in add(seg, st, w, a, now):
                process(f)
        return on_imu

    def _on_mag(self, seg: int, data: bytes) -> None:
        try:
            st, m = parse_mag(data)
        except (RawFormatError, struct.error):
            self.bad_messages += 1
            return
        if self.stage is None and len(self._mag_stamps) < 4 * self.warmup:
            self._mag_stamps.append(st)
        self._rx = True
        if self._timing.enabled:
            self._first_received(st)
        for f in self.assembler.add_mag(seg, st, m, self._now):
            self._process(f)

    def _first_received(self, st: int) -> None:
        t = self._t_first
        if st not in t:
            if len(t) > 1000:                   # stamps that never made a frame
                t.clear()
            t[st] = time.perf_counter_ns()

    def _on_poll(self) -> None:
        # a frame times out only after a poll interval without any message, in which this
        # process ran: after it was held up, the timer can run before the messages that
        # were queued meanwhile
        now = self._now()
        held_up = now - self._last_poll > 3.0 * self._poll_period
        self._last_poll = now
        if self._rx or held_up:
            self._rx = False
            return
        for f in self.assembler.poll(now):
            self._process(f)

    def _on_start_alignment(self, request, response):
        if self.stage is None:
            self._align_requested = True
        else:
            self.stage.request_alignment()
        response.success = True
        response.message = (f'initial-pose detection armed: hold the hand still in the neutral '
                            f'pose for {self.ip_params.duration:g} s')
        self.get_logger().info(response.message)
        return response

    def _on_params(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name == 'publish_imu_data':
                if p.type_ != Parameter.Type.BOOL:
                    return SetParametersResult(successful=False,
                                               reason='publish_imu_data must be a bool')
        for p in params:
            if p.name == 'publish_imu_data':
                self.publish_imu_data = bool(p.value)
                if self.publish_imu_data:
                    self._make_imu_publishers()
                else:
                    self._drop_imu_publishers()
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------- per frame
    def _start_stage(self) -> None:
        stamps = np.array([f.stamp for f in self._held], dtype=np.int64)
        rate = self.rate_hint
        if self.rate_from_stamps and len(stamps) >= 2:
            rate = 1e9 / float(np.median(np.diff(stamps)))
        mag_rate = self.mag_rate or None
        if mag_rate is None:
            ms = np.unique(np.array(self._mag_stamps, dtype=np.int64))
            mag_rate = 1e9 / float(np.median(np.diff(ms))) if len(ms) >= 2 else rate
        self.stage = FusionStage(self.model, rate, mag_rate, self.ip_params,
                                 neutral_check=self.neutral_check,
                                 m3_from=0 if self.m3_standby else None)
        if self._align_requested:
            self.stage.request_alignment()
        self.get_logger().info(f'segment_fusion: tracking at {rate:.2f} Hz '
                               f'(magnetometer {mag_rate:.2f} Hz); aligning: hold the hand '
                               'still in the neutral pose')

    def _process(self, frame: AssembledFrame) -> None:
        self._account(frame)
        if self.stage is None:
            self._held.append(frame)
            if len(self._held) < (self.warmup if self.rate_from_stamps else 1):
                return
            self._start_stage()
            held, self._held = self._held, []
            for f in held:
                self._fuse(f)
            return
        self._fuse(frame)

    def _fuse(self, f: AssembledFrame) -> None:
        t_complete = time.perf_counter_ns()
        q6, q9, q3, valid, ev = self.stage.update(f.t, f.gyr, f.acc, f.mag, f.present)
        t_fused = time.perf_counter_ns()
        stamp = Time(sec=f.stamp // 1_000_000_000, nanosec=f.stamp % 1_000_000_000)
        if ev is not None:
            self.events += 1
            self.last_event_stamp = f.stamp
            h = Header()
            h.stamp = stamp
            h.frame_id = self.world
            self.pub_event.publish(h)
            self.get_logger().info(f'initial pose complete at t={f.t:.3f} s '
                                   f'({int(ev.segments.sum())} segments with a bias)')
        raw = self._raw_poses
        self.pub9.publish(raw.encode(f.stamp, pose_array_values(q9)))
        self.pub6.publish(raw.encode(f.stamp, pose_array_values(q6)))
        self.pub3.publish(raw.encode(f.stamp, _NO_POSES if q3 is None
                                     else pose_array_values(q3)))
        if self._timing.enabled:
            self._timing.add(f.stamp, self._t_first.pop(f.stamp, 0), t_complete, t_fused,
                             time.perf_counter_ns())
        if self.pub_imu:
            self._publish_imu(f, q9, stamp)

    def _publish_imu(self, f: AssembledFrame, q9: np.ndarray, stamp) -> None:
        for s, pub in enumerate(self.pub_imu):
            if not f.present[s]:
                continue
            m = Imu()
            m.header.stamp = stamp
            m.header.frame_id = f'{self.frame_prefix}{SEGMENTS[s].lower()}_imu'
            if math.isfinite(q9[s, 0]):
                quat_to_msg_fields(q9[s], m.orientation)
            else:
                m.orientation_covariance[0] = -1.0
            g, a = f.gyr[s], f.acc[s]
            m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = map(float, g)
            m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = \
                map(float, a)
            pub.publish(m)

    # ---------------------------------------------------------------- diagnostics
    def _account(self, f: AssembledFrame) -> None:
        self._win_frames += 1
        missing = ~f.present
        self._missing_now = missing
        if missing.any():
            self._win_incomplete += 1
            for name, idx in STRIPS.items():
                if missing[list(idx)].any():
                    self._win_missing[name] += 1

    def _on_diag(self) -> None:
        now = self._now()
        dt = max(now - self._win_start, 1e-9)
        a = self.assembler
        rate = self._win_frames / dt
        missing_strips = [n for n, idx in STRIPS.items()
                          if self._missing_now[list(idx)].any()]
        values = {'frame_rate_hz': rate, 'frames_total': a.frames,
                  'incomplete_frames_window': self._win_incomplete,
                  'incomplete_frames_total': a.incomplete, 'late_messages_total': a.late,
                  'timeouts_total': a.reasons['timeout'],
                  'bad_messages_total': self.bad_messages,
                  'missing_segments_now': ' '.join(
                      SEGMENTS[i] for i in np.flatnonzero(self._missing_now)) or 'none'}
        # frame assembly: every raw message not used, by reason (nodes/assembly.py)
        values.update({f'dropped_{r}_total': n for r, n in a.drops().items()})
        values.update(dropped_messages_total=a.dropped_total(), resyncs_total=a.resyncs,
                      stale_frames_total=a.reasons['stale'],
                      overflow_frames_total=a.reasons['overflow'],
                      skipped_frames_total=a.skipped, frame_wait_periods=a.wait_periods)
        values.update(matched_counts((self.pub9, self.pub6, self.pub3), self.subs))
        level = DIAG_OK
        msg = f'{rate:.1f} Hz'
        if a.frames == 0:
            level, msg = DIAG_WARN, 'no IMU data'
        elif missing_strips:
            level, msg = DIAG_WARN, 'missing: ' + ', '.join(missing_strips)
        strips = {f'missing_frames_window.{n}': v for n, v in self._win_missing.items()}
        strips['missing_strips_now'] = ' '.join(missing_strips) or 'none'
        st = self.stage
        state = 'waiting' if st is None else ('aligning' if st.aligning else 'tracking')
        fusion = {'state': state, 'initial_pose_events': self.events,
                  'last_initial_pose_stamp': ('none' if self.last_event_stamp is None
                                              else f'{self.last_event_stamp * 1e-9:.6f}'),
                  'rate_hz': (st.rate if st else self.rate_hint),
                  'publish_imu_data': self.publish_imu_data,
                  'm3_standby': self.m3_standby,
                  'm3_state': ('waiting' if st is None else 'off' if not st.m3_running
                               else 'running' if st.m3.active
                               else 'waiting for the initial pose')}
        hw = diag_hardware_id(self)               # no device of its own: the node's name
        gate_values, gate_msg = self._gate_diag(
            *((st.gate_counts, st.resets, st.pending, st.missed) if st else
              (np.zeros((NSEG, 9), dtype=np.int64), np.zeros(NSEG), np.zeros(NSEG, bool),
               np.zeros(NSEG))))
        # serialised directly: no message objects to build and convert (diag_array_cdr)
        self.pub_diag.publish(diag_array_cdr(self.get_clock().now().nanoseconds, [
            (diag_name(self, 'gates'), hw, DIAG_WARN if gate_msg else DIAG_OK,
             gate_msg or 'no rejected samples', gate_values),
            (diag_name(self, 'frames'), hw, level, msg, values),
            (diag_name(self, 'strips'), hw, DIAG_WARN if missing_strips else DIAG_OK,
             'missing: ' + ', '.join(missing_strips) if missing_strips
             else 'all strips present', strips),
            (diag_name(self, 'state'), hw, DIAG_OK, state, fusion),
        ]))
        self._win_frames = 0
        self._win_incomplete = 0
        self._win_missing = {k: 0 for k in STRIPS}
        self._win_start = now

    def destroy_node(self) -> None:
        if hasattr(self, '_timing'):
            self._timing.save_logged(self.get_logger())
        super().destroy_node()


def main(args=None) -> int:
    return run_node(SegmentFusionNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
