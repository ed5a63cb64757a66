"""ROS 2 node ``imu_driver``: the serial base unit of the 17 IMUs -> sensor_msgs.

A thin adapter around :class:`handtrack_ros.driver.stream.DriverStream`: a reader thread
takes bytes from the port, decodes, calibrates and time-stamps them and publishes, per
present segment, ``<seg>/imu/data_raw`` (sensor_msgs/Imu) and, when the frame carries a
magnetometer sample, ``<seg>/imu/mag`` (sensor_msgs/MagneticField, tesla). All names are
relative; the default namespace is ``/hand`` (``-r __ns:=/left_hand`` moves them).
``/diagnostics`` reports the link and the strips about once a second. A missing or
unplugged port is logged, shown in the diagnostics and reopened every
``reconnect_interval`` seconds; the node keeps running. The reader thread and the
publishing of each read run under the node's supervisor (:mod:`.supervisor`): an
exception drops that read only, a dead reader thread stops the node (exit code 2), and
``imu_driver: supervisor`` reports exceptions and a silent device (``no data for N s``).
All parameters and files are checked before the port is opened or the capture created.

Run::

    python -m handtrack_ros.nodes.driver_node --ros-args -r __ns:=/hand \\
        --params-file config/imu_driver.yaml -p port:=/dev/ttyUSB0
"""
from __future__ import annotations

import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, MagneticField

from handtrack_ros.core.model import SEGMENTS
from handtrack_ros.driver.calibration import CalibrationError, load_calibration
from handtrack_ros.driver.messages import imu_topic, mag_topic, MessageBuilder
from handtrack_ros.driver.protocol import FullScale
from handtrack_ros.driver.stream import DriverStream, strip_state, STRIPS
from handtrack_ros.driver.timesync import TimeSync
from handtrack_ros.nodes.contract import matched_counts
from handtrack_ros.nodes.portloop import PortLoop
from handtrack_ros.nodes.rawmsg import RawSampleMessages
from handtrack_ros.nodes.runtime import (check_input_file, check_output_file,
                                         check_override, check_parameter_keys,
                                         declare_frame_prefix, diag_name, run_node,
                                         StartupError)
from handtrack_ros.nodes.supervisor import Supervisor
from handtrack_ros.nodes.timing_log import COLUMNS, TimingLog
from handtrack_ros.driver.transport import open_transport, RecordingTransport, TransportError

OK, WARN, ERROR, STALE = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
                          DiagnosticStatus.STALE)


def _frange(lo: float, hi: float, step: float = 0.0) -> FloatingPointRange:
    return FloatingPointRange(from_value=float(lo), to_value=float(hi), step=float(step))


# name: (default, description, read_only, range)
PARAMETERS = {
    'port': ('/dev/ttyUSB0', 'serial device of the base unit, or replay:PATH to replay a '
             'raw capture', True, None),
    'baud': (921600, 'serial baud rate (17 IMUs at 100 Hz with magnetometer need about '
             '330 kbit/s)', True, IntegerRange(from_value=9600, to_value=12000000, step=0)),
    'calibration_file': ('', "calibration YAML (docs/driver.md); '' = "
                         "the package's identity calibration", True, None),
    'acc_range_g': (16.0, 'accelerometer full-scale range configured in the base unit, +-g',
                    True, _frange(1.0, 64.0)),
    'gyr_range_dps': (2000.0, 'gyroscope full-scale range, +-deg/s', True,
                      _frange(100.0, 8000.0)),
    'mag_range_ut': (1300.0, 'magnetometer full-scale range, +-microtesla', True,
                     _frange(10.0, 10000.0)),
    'angular_velocity_variance': (1.2e-5, 'diagonal of angular_velocity_covariance, '
                                  '(rad/s)^2', False, _frange(0.0, 1.0)),
    'linear_acceleration_variance': (4.0e-4, 'diagonal of linear_acceleration_covariance, '
                                     '(m/s^2)^2', False, _frange(0.0, 100.0)),
    'magnetic_field_variance': (4.0e-14, 'diagonal of magnetic_field_covariance, T^2',
                                False, _frange(0.0, 1e-6)),
    'publish_mag': (True, 'publish <seg>/imu/mag when a frame carries a magnetometer sample',
                    False, None),
    'expected_rate': (100.0, 'nominal frame rate, Hz; diagnostics warn below 90 % of it',
                      False, _frange(1.0, 2000.0)),
    'reconnect_interval': (1.0, 'seconds between attempts to (re)open the port', False,
                           _frange(0.05, 60.0)),
    'read_timeout': (0.05, 'serial read timeout, s', True, _frange(0.001, 1.0)),
    'timesync_window': (20.0, 'length of the device-clock fit window, s', True,
                        _frange(2.0, 600.0)),
    'timesync_reset_threshold': (0.5, 'device/host clock disagreement that restarts the '
                                 'time mapping (device restart), s', True,
                                 _frange(0.01, 60.0)),
    'fixed_delay': (0.0, 'known minimal transport latency subtracted from the stamps, s',
                    True, _frange(0.0, 1.0)),
    'diagnostics_period': (1.0, 'period of /diagnostics, s', True, _frange(0.1, 60.0)),
    'qos_depth': (20, 'history depth of the data publishers (reliable)', True,
                  IntegerRange(from_value=1, to_value=1000, step=0)),
    'record_file': ('', 'if set, write every byte read to this raw capture (.htcap) for '
                    'replay with port:=replay:PATH', True, None),
    'timing_log': ('', 'write per-frame timings (stamp, bytes read, decoded, last Imu and '
                   'last MagneticField published; ns, CLOCK_MONOTONIC) to this .npy file '
                   "at shutdown ('': off)", True, None),
}


class ImuDriverNode(Node):
    """``imu_driver``: reads the base unit and publishes REP 145 raw IMU topics."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault('namespace', 'hand')     # -r __ns:=... moves it
        super().__init__('imu_driver', **kwargs)
        for name, (default, desc, ro, rng) in PARAMETERS.items():
            d = ParameterDescriptor(description=desc, read_only=ro)
            if isinstance(rng, FloatingPointRange):
                d.floating_point_range = [rng]
            elif isinstance(rng, IntegerRange):
                d.integer_range = [rng]
            bounds = (rng.from_value, rng.to_value) if rng is not None else (None, None)
            check_override(self, name, default, *bounds)
            self.declare_parameter(name, default, d)
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        self._p = p
        self.frame_prefix = declare_frame_prefix(self)
        self.supervisor = Supervisor(self, p['diagnostics_period'],
                                     progress=lambda: self._stream.stats.frames,
                                     what='data from the device', port=True)
        # everything is declared: check names, values and files before any port or file
        # is touched
        check_parameter_keys(self)
        check_input_file(self, 'calibration_file', p['calibration_file'],
                         'a calibration YAML file')
        check_output_file(self, 'record_file', p['record_file'], 'a capture file to write')
        check_output_file(self, 'timing_log', p['timing_log'], 'a .npy file to write')
        self._timing = TimingLog(p['timing_log'], 1 + len(COLUMNS['imu_driver']))
        try:
            cal = load_calibration(p['calibration_file'] or None)
            fs = FullScale(p['acc_range_g'], p['gyr_range_dps'], p['mag_range_ut'])
            ts = TimeSync(window_s=p['timesync_window'],
                          reset_threshold_s=p['timesync_reset_threshold'],
                          fixed_delay_s=p['fixed_delay'])
        except (CalibrationError, ValueError) as exc:
            # configuration errors: nothing to retry, say what is wrong and stop
            raise StartupError(f'imu_driver: {exc}') from None
        self._stream = DriverStream(cal, fs, ts)
        self._builder = MessageBuilder(p['angular_velocity_variance'],
                                       p['linear_acceleration_variance'],
                                       p['magnetic_field_variance'], self.frame_prefix)
        # the messages are published serialised (nodes/rawmsg.py): the builder's objects,
        # serialised once per segment, with stamp and vectors written per frame
        self._raw = RawSampleMessages(self._builder)
        self._lock = threading.Lock()
        qos = QoSProfile(depth=p['qos_depth'], history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE)
        self._pub_imu = [self.create_publisher(Imu, imu_topic(s), qos) for s in SEGMENTS]
        self._pub_mag = [self.create_publisher(MagneticField, mag_topic(s), qos)
                         for s in SEGMENTS]
        self._send_imu = [p.publish for p in self._pub_imu]
        self._send_mag = [p.publish for p in self._pub_mag]
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.add_on_set_parameters_callback(self._on_parameters)

        transport = open_transport(p['port'], p['baud'], p['read_timeout'])
        try:
            self._transport = (RecordingTransport(transport, p['record_file'])
                               if p['record_file'] else transport)
        except (TransportError, ValueError) as exc:     # capture file not writable
            raise StartupError(f'imu_driver: {exc}') from None
        self.hardware_id = transport.name       # the device in every diagnostics status
        self._last_present = None
        self._diag_prev = (time.monotonic(), 0, 0, 0)
        self.create_timer(p['diagnostics_period'],
                          self.supervisor.guard(self._publish_diagnostics, 'diagnostics'))
        self._loop = PortLoop(self, self._transport, self._stream, p['reconnect_interval'],
                              self._handle, supervisor=self.supervisor)
        self._loop.start()
        self.get_logger().info(
            f'imu_driver: port {p["port"]} at {p["baud"]} Bd, ranges +-{fs.acc_g:g} g, '
            f'+-{fs.gyr_dps:g} dps, +-{fs.mag_ut:g} uT, publishing in '
            f'"{self.get_namespace()}"')

    # ------------------------------------------------------------ parameters
    def _on_parameters(self, params) -> SetParametersResult:
        new = {}
        for prm in params:
            if prm.name in PARAMETERS and PARAMETERS[prm.name][2]:
                return SetParametersResult(successful=False,
                                           reason=f'{prm.name} is read-only')
            new[prm.name] = prm.value
        with self._lock:
            self._p.update({k: v for k, v in new.items() if k in PARAMETERS})
            if any(k.endswith('_variance') for k in new):
                self._builder.set_covariances(self._p['angular_velocity_variance'],
                                              self._p['linear_acceleration_variance'],
                                              self._p['magnetic_field_variance'])
                self._raw.refresh()
            if 'reconnect_interval' in new:
                self._loop.reconnect_interval = float(new['reconnect_interval'])
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------ hot path
    def _handle(self, samples, t_read_ns: int) -> None:
        """Publish the samples of one read (PortLoop, reader thread): per sample the
        present IMUs' ``Imu`` messages, then their ``MagneticField`` messages."""
        t_decoded = time.perf_counter_ns()
        tl = self._timing
        send_imu, send_mag, raw = self._send_imu, self._send_mag, self._raw
        with self._lock:
            with_mag = self._p['publish_mag']
            for s in samples:
                # each message is published as soon as it is made: the first leaves at
                # once and segment_fusion takes it while the others follow
                for i, m in raw.imu(s):
                    send_imu[i](m)
                t_imu = time.perf_counter_ns() if tl.enabled else 0
                if with_mag:
                    for i, m in raw.mag(s):
                        send_mag[i](m)
                if tl.enabled:
                    tl.add(s.stamp_ns, t_read_ns, t_decoded, t_imu, time.perf_counter_ns())
        if samples:
            self._last_present = samples[-1].present

    # ------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        st = self._stream.stats
        now = time.monotonic()
        t_prev, f_prev, lost_prev, err_prev = self._diag_prev
        dt = max(now - t_prev, 1e-6)
        rate = (st.frames - f_prev) / dt
        new_lost = st.lost_frames - lost_prev
        new_err = st.errors - err_prev
        self._diag_prev = (now, st.frames, st.lost_frames, st.errors)
        ts = self._stream.timesync.state
        port = self._transport.name
        link = DiagnosticStatus(name=diag_name(self, 'serial link'), hardware_id=port)
        if self._loop.state != 'open':
            link.level, link.message = ERROR, f'port {self._loop.state}'
        elif st.frames == f_prev:
            link.level, link.message = ERROR, 'no data'
        elif rate < 0.9 * self._p['expected_rate'] or new_lost or new_err:
            link.level = WARN
            link.message = (f'{rate:.1f} Hz, {new_lost} frames lost, {new_err} bad frames '
                            'in the last period')
        elif ts.clock_faults != getattr(self, '_clock_faults_seen', 0):
            link.level = WARN
            link.message = (f'{rate:.1f} Hz, device clock fault: stuck {ts.clock_stuck}, '
                            f'back {ts.clock_back}, ahead {ts.clock_ahead}, restarts '
                            f'{ts.clock_restarts}')
        else:
            link.level, link.message = OK, f'{rate:.1f} Hz'
        values = {
            'port': port, 'port_state': self._loop.state, 'frame_rate_hz': f'{rate:.2f}',
            'frames': st.frames, 'lost_frames': st.lost_frames, 'seq_gaps': st.seq_gaps,
            'seq_restarts': st.seq_restarts, 'crc_errors': st.crc_errors,
            'header_errors': st.header_errors, 'length_errors': st.length_errors,
            'resyncs': st.resyncs, 'bytes_discarded': st.bytes_discarded,
            'reconnects': self._loop.reconnects, 'timesync_resets': ts.resets,
            'clock_skew_ppm': f'{ts.skew_ppm:.1f}', 'timesync_locked': ts.locked,
            'last_error': self._loop.last_error,
            'truncated_frames': st.truncated_frames, 'duplicates': st.duplicates,
            'protocol_version': self._stream.parser.last_version or 0,
            'sample_rate_hz': f'{ts.rate_hz:.3f}', 'clock_stuck': ts.clock_stuck,
            'clock_stuck_frames': ts.clock_stuck_frames, 'clock_back': ts.clock_back,
            'clock_ahead': ts.clock_ahead, 'clock_restarts': ts.clock_restarts,
            # readers matched by the IMU topics' writers (least, most): what a message
            # published now reaches (a volatile topic's reader matched later misses it)
            **matched_counts(self._pub_imu + self._pub_mag, ()),
        }
        link.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        self._clock_faults_seen = ts.clock_faults
        strips = DiagnosticStatus(name=diag_name(self, 'sensor strips'), hardware_id=port)
        pres = self._last_present
        if pres is None or link.message == 'no data' or self._loop.state != 'open':
            strips.level, strips.message = STALE, 'no data'
            state = {k: 'unknown' for k in STRIPS}
            n_present = 0
        else:
            state = strip_state(pres)
            n_present = int(pres.sum())
            missing = [k for k, v in state.items() if v != 'present']
            if missing:
                strips.level = WARN
                strips.message = 'not present: ' + ', '.join(missing)
            else:
                strips.level, strips.message = OK, 'all 17 IMUs present'
        strips.values = [KeyValue(key=k, value=v) for k, v in state.items()]
        strips.values.append(KeyValue(key='imus_present', value=str(n_present)))
        arr = DiagnosticArray(status=[link, strips])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(arr)

    def destroy_node(self) -> None:
        if hasattr(self, '_loop'):
            self._loop.stop()
            if isinstance(self._transport, RecordingTransport):
                self._transport.finish()
            else:
                self._transport.close()
        if hasattr(self, '_timing'):
            self._timing.save_logged(self.get_logger())
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    # the single-threaded executor: the reader thread publishes, the executor serves the
    # diagnostics timer and parameter services
    return run_node(ImuDriverNode, args, executor='single')


if __name__ == '__main__':
    import sys
    sys.exit(main())
