"""hand_composed: serial port -> fingertips in one process, for rates up to 1 kHz.

What ROS 2 component composition with intra-process communication gives a C++ pipeline:
driver, fusion and solver run in one process without serialising the 34 raw messages per
frame. A reader thread takes bytes from the port, decodes them with the driver's
:class:`~handtrack_ros.driver.stream.DriverStream`, and calls
:class:`~handtrack_ros.core.pipeline.FusionStage` and
:class:`~handtrack_ros.core.pipeline.SolverStage` directly per frame; only the outputs are
published: ``fingertips`` and ``joint_states`` every frame, ``markers`` at ``marker_rate``,
``initial_pose_event`` and ``/diagnostics``. Topics, frames and flags are those of
segment_fusion + hand_solver (docs/interface.md); the raw and
orientation topics are not published.

Supervision (:mod:`.supervisor`): each sample is tracked through a guard (stage
``frame``), so that an exception in fusion, solver or publishing drops that frame only
(nothing is published for it) and the next one is tracked; the reader thread is watched
(:class:`~.portloop.PortLoop`), and ``hand_composed: supervisor`` in ``/diagnostics``
reports exceptions and a silent device (``no data for N s``). All parameters and files are
checked before the port is opened.
"""
from __future__ import annotations

import dataclasses
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..core import compiled
from ..core.gates import GateDiagnostics, GateLimits, raw_from_matrices
from ..core.m3 import prepare as m3_prepare
from ..core.model import FINGERS, SEGMENTS, SubjectError, load_subject
from ..core.pipeline import METHODS, FusionStage, SolverStage, TrackResult
from ..driver.calibration import CalibrationError, load_calibration
from ..driver.protocol import FullScale
from ..driver.stream import DriverStream, Sample
from ..driver.transport import open_transport, RecordingTransport, TransportError
from .contract import declare_output_contract, LatencyMonitor
from .fusion_node import STRIPS, declare_initial_pose
from .portloop import PortLoop
from .runtime import (check_input_file, check_output_file, check_parameter_keys, declare,
                      declare_frame_prefix, diag_array_cdr, diag_name,
                      DIAG_ERROR, DIAG_OK, DIAG_WARN, latched_qos,
                      method_change, run_node, set_realtime, StartupError)
from .solver_node import TrackOutputs
from .supervisor import Supervisor
from .tf_out import TfOutput
from .timing_log import COLUMNS, TimingLog
from .view_out import ViewOutput

__all__ = ['HandComposedNode', 'main']

NSEG = len(SEGMENTS)
PROC_WINDOW = 2000      # frames behind processing_ms_p50 / _p99 in /diagnostics


class HandComposedNode(Node):

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault('namespace', 'hand')     # as every node; -r __ns:=... moves it
        super().__init__('hand_composed', **kwargs)
        port = declare(self, 'port', '/dev/ttyUSB0', 'Serial device of the base unit (or '
                       'replay:PATH)', read_only=True)
        baud = declare(self, 'baud', 921600, 'Serial baud rate', read_only=True,
                       lo=9600, hi=12000000)
        cal_file = declare(self, 'calibration_file', '', 'Calibration YAML (empty: '
                           'identity)', read_only=True)
        fs = FullScale(
            declare(self, 'acc_range_g', 16.0, 'Accelerometer range, +-g', read_only=True,
                    lo=1.0, hi=64.0),
            declare(self, 'gyr_range_dps', 2000.0, 'Gyroscope range, +-deg/s',
                    read_only=True, lo=100.0, hi=8000.0),
            declare(self, 'mag_range_ut', 1300.0, 'Magnetometer range, +-uT', read_only=True,
                    lo=10.0, hi=10000.0))
        self.rate = declare(self, 'rate', 0.0, 'Sample rate, Hz (0: measure it from the '
                            'device timestamps of the first warmup_frames frames)',
                            read_only=True, lo=0.0, hi=5000.0)
        self.mag_rate = declare(self, 'mag_rate', 0.0, 'Magnetometer rate, Hz (0: measure)',
                                read_only=True, lo=0.0, hi=5000.0)
        self.warmup = declare(self, 'warmup_frames', 20, 'Frames used to measure the rates',
                              read_only=True, lo=2, hi=10000)
        self.subject_file = declare(self, 'subject_file', '', 'Subject YAML (empty: the '
                                    'embedded default subject)', read_only=True)
        self.method = declare(self, 'method', 'M2', 'Tracking method; can be changed while '
                              'running', choices=tuple(METHODS)).upper()
        self.m3_standby = declare(self, 'm3_standby', False, "Run M3's heading corrector "
                                  'whatever the method, so that a switch to M3 continues '
                                  'it from the initial pose (false: only while the method '
                                  'is M3; a switch to M3 starts it at that frame)',
                                  read_only=True)
        self.ip_params, self.neutral_check = declare_initial_pose(self)
        self.marker_rate = declare(self, 'marker_rate', 30.0, 'Skeleton marker rate, Hz '
                                   '(0: off)', read_only=True, lo=0.0, hi=1000.0)
        self.publish_joints = declare(self, 'publish_joint_states', True, 'Publish '
                                      'joint_states every frame', read_only=True)
        self.reconnect = declare(self, 'reconnect_interval', 1.0, 'Seconds between attempts '
                                 'to (re)open the port', read_only=True, lo=0.01, hi=60.0)
        diag_period = declare(self, 'diagnostics_period', 1.0, 'Diagnostics interval, s',
                              read_only=True, lo=0.05, hi=60.0)
        self.record_file = declare(self, 'record_file', '', 'Write every byte read to this '
                                   'raw capture (.htcap, as imu_driver writes it; replayable '
                                   'with port:=replay:PATH and the virtual device)',
                                   read_only=True)
        self.timing_file = declare(self, 'timing_log', '', 'Write per-frame timings (stamp, '
                                   'bytes read, processing start and end; ns, '
                                   'CLOCK_MONOTONIC) to this .npy file at shutdown (empty: '
                                   'off)', read_only=True)
        self.rt_priority = declare(self, 'realtime_priority', 0, 'SCHED_FIFO priority of '
                                   'the reader thread (port -> fingertips), 1-99; 0: normal '
                                   'scheduling. Needs CAP_SYS_NICE or an rtprio limit',
                                   read_only=True, lo=0, hi=99)
        self.contract = declare_output_contract(self)
        if self.rate:       # the deadline follows the configured sample rate
            self.contract = dataclasses.replace(self.contract, nominal_rate=self.rate)
        self.latency = LatencyMonitor()
        self.supervisor = Supervisor(self, diag_period,
                                     progress=lambda: self.stream.stats.frames,
                                     what='data from the device', port=True)
        # everything is declared: check names, values and files before any port or file
        # is touched
        self.frame_prefix = declare_frame_prefix(self)
        self.tf = TfOutput(self, self.frame_prefix)
        self.view = ViewOutput(self)         # view/fingertips, view/joint_states
        check_parameter_keys(self)
        if self.method not in METHODS:
            raise StartupError(f'hand_composed: unknown method {self.method!r} '
                               f'(known: {", ".join(METHODS)})')
        check_input_file(self, 'subject_file', self.subject_file, 'a subject YAML file')
        check_input_file(self, 'calibration_file', cal_file, 'a calibration YAML file')
        check_output_file(self, 'timing_log', self.timing_file, 'a .npy file to write')
        check_output_file(self, 'record_file', self.record_file, 'a capture file to write')
        try:
            self.model = load_subject(self.subject_file or None)
            cal = load_calibration(cal_file or None)
        except (SubjectError, CalibrationError) as exc:
            raise StartupError(f'hand_composed: {exc}') from None
        self.stream = DriverStream(cal, fs)
        # plausibility gates from the configured ranges, checked on uncalibrated values
        self.gate_limits = GateLimits.from_full_scale(
            fs.acc_g, fs.gyr_dps, fs.mag_ut,
            raw=raw_from_matrices({k: (c.matrix, c.bias) for k, c in cal.sensors.items()}))
        self._gate_diag = GateDiagnostics()
        self.transport = open_transport(port, baud, 0.05)
        self.hardware_id = self.transport.name      # the device in every diagnostics status
        if self.record_file:
            try:
                self.transport = RecordingTransport(self.transport, self.record_file)
            except (TransportError, ValueError) as exc:     # capture file not writable
                raise StartupError(f'hand_composed: {exc}') from None
        self.fusion: FusionStage | None = None
        self.solver = SolverStage(self.model, self.method)
        self.out = TrackOutputs(self.model, self.frame_prefix)
        self._held: list[Sample] = []
        self._align_requested = False
        self._lock = threading.Lock()
        self.frames = 0
        self.incomplete = 0
        self.events = 0
        self.last_present = np.ones(NSEG, dtype=bool)
        self.last_valid = np.zeros(5, dtype=bool)
        # processing times of the last PROC_WINDOW frames (a ring), for /diagnostics
        self.proc_ns = np.zeros(PROC_WINDOW, dtype=np.int64)
        self._n_proc = 0
        self.scheduling = 'other'
        self._timing = TimingLog(self.timing_file, 1 + len(COLUMNS['hand_composed']))
        self._t_read = 0
        self._last_marker = 0
        self._win = (time.monotonic(), 0)
        self._prepare()

        q = self.contract.qos()
        self.pub_tips = self.create_publisher(PoseArray, 'fingertips', q)
        self.pub_joints = self.create_publisher(JointState, 'joint_states', q)
        self.pub_markers = self.create_publisher(MarkerArray, 'markers', 5)
        self.pub_event = self.create_publisher(Header, 'initial_pose_event', latched_qos())
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.tf.open()
        self.srv = self.create_service(Trigger, 'start_alignment', self._on_start_alignment)
        self.add_on_set_parameters_callback(self._on_params)
        self._diag_name = diag_name(self, 'pipeline')
        sup = self.supervisor
        self.create_timer(diag_period, sup.guard(self._on_diag, 'diagnostics'))
        # per sample: an exception drops this frame only (bound method replaced by its guard)
        self._on_sample = sup.guard(self._on_sample, 'frame')
        self._loop = PortLoop(self, self.transport, self.stream, self.reconnect,
                              self._on_samples, on_start=self._set_scheduling,
                              supervisor=sup)
        self._loop.start()
        self.get_logger().info(f'hand_composed: port {port}, method {self.method}, subject '
                               f'{self.model.subject_id} ({self.model.side}); per-frame '
                               f'kernels: {compiled.ACTIVE}')

    # ---------------------------------------------------------------- parameters/services
    def _on_params(self, params: list[Parameter]) -> SetParametersResult:
        method, reason = method_change(params, METHODS)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        if method is not None:
            with self._lock:
                self.method = method
                self.solver.set_method(method)
                fu = self.fusion or self._prebuilt
                if fu is not None and not self.m3_standby:  # M3 runs only while chosen
                    if method == 'M3':
                        fu.start_m3()
                    else:
                        fu.stop_m3()
        return SetParametersResult(successful=True)

    def _on_start_alignment(self, request, response):
        with self._lock:
            if self.fusion is None:
                self._align_requested = True
            else:
                self.fusion.request_alignment()
        response.success = True
        response.message = (f'initial-pose detection armed: hold the hand still in the neutral '
                            f'pose for {self.ip_params.duration:g} s')
        return response

    # ---------------------------------------------------------------- hot path
    def _set_scheduling(self) -> None:
        self.scheduling = set_realtime(self.rt_priority, self.get_logger())

    def _on_samples(self, samples, t_read_ns: int) -> None:
        """The samples of one read (PortLoop, reader thread)."""
        self._t_read = t_read_ns
        for s in samples:
            self._on_sample(s)

    def _start(self) -> None:
        # rates from the driver's period estimate and the stamps, which a stuck or
        # jumping device clock does not bend (raw device times could give a zero step)
        rate = self.rate or self.stream.sample_rate_hz
        mag_rate = self.mag_rate
        if not mag_rate:
            st = np.array([s.stamp_ns for s in self._held if s.mag_present.any()], np.int64)
            step = float(np.median(np.diff(st))) if len(st) >= 2 else 0.0
            mag_rate = min(1e9 / step, rate) if step > 0 else rate
        if self._prebuilt is not None:          # both rates configured: built at start-up
            self.fusion, self._prebuilt = self._prebuilt, None
        else:
            self.fusion = self._fusion_stage(rate, mag_rate)
        if self._align_requested:
            self.fusion.request_alignment()
        self.get_logger().info(f'hand_composed: tracking at {rate:.2f} Hz (magnetometer '
                               f'{mag_rate:.2f} Hz); hold the hand still in the neutral pose')

    def _fusion_stage(self, rate: float, mag_rate: float) -> FusionStage:
        m3_now = self.m3_standby or self.method == 'M3'
        return FusionStage(self.model, rate, mag_rate, self.ip_params,
                           neutral_check=self.neutral_check, gate_limits=self.gate_limits,
                           m3_from=0 if m3_now else None)

    def _prepare(self) -> None:
        """Start-up work that would otherwise fall on the reader thread's first frames
        (the rates all configured: the fusion stage; always: the model's part of the
        mounting calibration, the marker template), so that neither the first frame nor
        the one that aligns stalls the stream behind it (docs/performance.md)."""
        self._prebuilt = (self._fusion_stage(self.rate, self.mag_rate)
                          if self.rate and self.mag_rate else None)
        m3_prepare(self.model.initial_pose_relative())
        # the marker template is built on the first call: one with an invalid frame
        self.out.markers_raw(0, TrackResult(
            np.full((5, 3), np.nan), np.zeros(5, dtype=bool), np.full(23, np.nan),
            np.full((NSEG, 8), np.nan), np.bool_(False), self.method))

    def _on_sample(self, s: Sample) -> None:
        with self._lock:
            if self.fusion is None:
                self._held.append(s)
                if len(self._held) < (self.warmup if not self.rate else 1):
                    return
                # a device clock stuck from the start: wait (up to 10 warm-ups) for the
                # period from device time steps; then the host's time per frame will do
                if not self.rate and len(self._held) < 10 * self.warmup and \
                        self.stream.timesync.period_source != 'device':
                    return
                if len(self._held) > 12 * self.warmup:    # start-up keeps failing
                    del self._held[:-self.warmup]
                self._start()
                held, self._held = self._held, []
                for h in held:
                    self._track(h)
                return
            self._track(s)

    def _track(self, s: Sample) -> None:
        t0 = time.perf_counter_ns()
        q6, q9, q3, valid, ev = self.fusion.update(s.stamp_ns * 1e-9, s.gyr, s.acc, s.mag,
                                                   s.present)
        stamp = self.out.tips.header.stamp
        stamp.sec, stamp.nanosec = divmod(s.stamp_ns, 1_000_000_000)
        if ev is not None:
            self.solver.on_initial_pose(ev, q6, q9, q3)
            self.events += 1
            h = Header()
            h.stamp = stamp
            h.frame_id = f'{self.frame_prefix}enu'
            self.pub_event.publish(h)
        if self.fusion.m3_late is not None:     # M3 started now, after the initial pose
            self.solver.on_m3_start(*self.fusion.m3_late)
        r = self.solver.update(q6, q9, q3=q3)
        tips = self.out.fingertips_raw(s.stamp_ns, r)
        self.pub_tips.publish(tips)
        joints = self.out.joint_states_raw(s.stamp_ns, r) if self.publish_joints else None
        if joints is not None:
            self.pub_joints.publish(joints)
        if self.view.rate:
            self.view.offer(s.stamp_ns, tips, joints or
                            (lambda: self.out.joint_states_raw(s.stamp_ns, r)))
        self.latency.add(self.get_clock().now().nanoseconds, s.stamp_ns,
                         self.contract.max_latency)
        if self.marker_rate > 0 and bool(r.aligned) and \
                s.stamp_ns - self._last_marker >= 1e9 / self.marker_rate:
            self._last_marker = s.stamp_ns
            self.pub_markers.publish(self.out.markers_raw(s.stamp_ns, r))
        self.tf.update(s.stamp_ns, r)
        self.frames += 1
        self.last_present = s.present
        self.last_valid = r.valid
        if not s.present.all():
            self.incomplete += 1
        self.proc_ns[self._n_proc % PROC_WINDOW] = time.perf_counter_ns() - t0
        self._n_proc += 1
        if self._timing.enabled:
            # perf_counter is CLOCK_MONOTONIC on Linux, like the virtual device's send log
            self._timing.add(s.stamp_ns, self._t_read, t0, time.perf_counter_ns())

    # ---------------------------------------------------------------- diagnostics
    def _on_diag(self) -> None:
        now = time.monotonic()
        t0, f0 = self._win
        self._win = (now, self.frames)
        rate = (self.frames - f0) / max(now - t0, 1e-9)
        st = self.stream.stats
        missing = [n for n, idx in STRIPS.items() if not self.last_present[list(idx)].all()]
        proc = self.proc_ns[:min(self._n_proc, PROC_WINDOW)] * 1e-6
        p50, p99 = np.percentile(proc, (50, 99)) if len(proc) else (0.0, 0.0)
        with self._lock:
            state = ('waiting' if self.fusion is None else
                     'aligning' if self.fusion.aligning else 'tracking')
            lat = self.latency.window()
            fu = self.fusion
            m3_state = _m3_state(fu, self.method, self.m3_standby)
            m3_ready = self.method != 'M3' or self.solver.aligned
            gate_values, gate_msg = self._gate_diag(
                *((fu.gate_counts.copy(), fu.resets.copy(), fu.pending.copy(),
                   fu.missed.copy()) if fu else
                  (np.zeros((NSEG, 9), dtype=np.int64), np.zeros(NSEG), np.zeros(NSEG, bool),
                   np.zeros(NSEG))))
        values = {'port_state': self._loop.state, 'frame_rate_hz': rate,
                  'frames_total': self.frames, 'lost_frames': st.lost_frames,
                  'crc_errors': st.crc_errors, 'incomplete_frames_total': self.incomplete,
                  'missing_strips_now': ' '.join(missing) or 'none', 'state': state,
                  'method': self.method, 'aligned': self.solver.aligned,
                  'm3_standby': self.m3_standby, 'm3_state': m3_state,
                  'scheduling': self.scheduling,
                  'fingers_valid_now': ' '.join(f for f, v in zip(FINGERS, self.last_valid)
                                                if v) or 'none',
                  'processing_ms_p50': float(p50), 'processing_ms_p99': float(p99)}
        values.update(lat or {})
        values['late_samples_total'] = self.latency.total_late
        values.update(_link_values(self.stream))
        new_clock = values['clock_faults'] != getattr(self, '_clock_faults_seen', 0)
        self._clock_faults_seen = values['clock_faults']
        if self._loop.state != 'open':
            level, text = DIAG_ERROR, f'port {self._loop.state}'
        elif missing:
            level, text = DIAG_WARN, 'missing: ' + ', '.join(missing)
        elif new_clock:
            level, text = DIAG_WARN, f'device clock fault ({self._clock_text(values)})'
        elif state != 'tracking':
            level, text = DIAG_WARN, state
        elif not m3_ready:      # no fingertip is valid until M3 has its initial pose
            level, text = DIAG_WARN, f'M3: {m3_state}'
        else:
            level, text = DIAG_OK, f'{self.method}: {rate:.0f} Hz'
        if lat and lat['latency_ms_max'] > self.contract.max_latency * 1e3 > 0:
            level = max(level, DIAG_WARN)
            text += (f'; latency up to {lat["latency_ms_max"]:.1f} ms (limit '
                     f'{self.contract.max_latency * 1e3:.1f} ms)')
        values.update(gate_values)          # plausibility gates (core/gates.py)
        if gate_msg:                        # at least WARN, naming the segments
            text = gate_msg if level == DIAG_OK else f'{text}; {gate_msg}'
            level = DIAG_WARN if level == DIAG_OK else level
        # serialised directly: no message objects to build and convert (diag_array_cdr)
        self.pub_diag.publish(diag_array_cdr(self.get_clock().now().nanoseconds, [
            (self._diag_name, self.hardware_id, level, text, values)]))

    @staticmethod
    def _clock_text(values: dict) -> str:
        keys = ('clock_stuck', 'clock_back', 'clock_ahead', 'clock_restarts')
        return ', '.join(f'{k} {values[k]}' for k in keys)

    def destroy_node(self) -> None:
        if hasattr(self, '_loop'):
            self._loop.stop()
            if isinstance(self.transport, RecordingTransport):
                self.transport.finish()         # the port and the capture file
            else:
                self.transport.close()
        if getattr(self, '_timing', None) is not None:
            self._timing.save_logged(self.get_logger())
        super().destroy_node()


def _m3_state(fu: FusionStage | None, method: str, standby: bool) -> str:
    """M3's corrector for /diagnostics: off (not running), standby (running for a switch
    to M3), running, or waiting for the initial pose (started, nothing to start from)."""
    if fu is None:
        return 'waiting for the device'
    if not fu.m3_running:
        return 'off'
    if not fu.m3.active:
        return 'waiting for the initial pose'
    return 'running' if method == 'M3' else 'standby'


def _link_values(stream: DriverStream) -> dict:
    """Protocol and device clock counters of the driver stream for /diagnostics."""
    st, ck = stream.stats, stream.clock
    return {'truncated_frames': st.truncated_frames, 'header_errors': st.header_errors,
            'length_errors': st.length_errors, 'duplicates': st.duplicates,
            'bytes_discarded': st.bytes_discarded,
            'protocol_version': stream.parser.last_version or 0,
            'sample_rate_hz': round(ck.rate_hz, 3), 'clock_faults': ck.clock_faults,
            'clock_stuck': ck.clock_stuck, 'clock_stuck_frames': ck.clock_stuck_frames,
            'clock_back': ck.clock_back, 'clock_ahead': ck.clock_ahead,
            'clock_restarts': ck.clock_restarts, 'timesync_resets': ck.resets}


def main(args=None) -> int:
    return run_node(HandComposedNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
