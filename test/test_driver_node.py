"""End to end with real rclpy + DDS: virtual device on a pty -> imu_driver subprocess ->
subscribers in this process."""
import threading

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import ExternalShutdownException  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from sensor_msgs.msg import Imu, MagneticField  # noqa: E402

from driver_helpers import kill, nonidentity_calibration, ROOT, spawn, wait_for  # noqa: E402
from handtrack_ros.core.model import FINGER_SEGMENTS, SEG_INDEX, SEGMENTS  # noqa: E402
from handtrack_ros.driver.protocol import FullScale  # noqa: E402
from handtrack_ros.driver.stream import DriverStream  # noqa: E402
from handtrack_ros.driver.virtual_device import builtin_session, VirtualDevice  # noqa: E402

PARAMS = str(ROOT / 'config' / 'imu_driver.yaml')


# History depths. The listener takes 19 topics at 100 Hz in Python; on a loaded machine it
# falls seconds behind. Its readers keep 50 s of frames (what it has not taken yet is not
# lost), and the driver's reliable keep-last writers 10 s (the most qos_depth allows; the
# default, 0.2 s, would drop a sample lost on the way before the reader asks for it again).
DEPTH = 1000
READER_DEPTH = 5000
# s of the device's session: it still streams (port open) while a lagging listener catches
# up with the unplug at 11-13 s
DEVICE_TIME = 30.0


def _unused(_msg) -> None:
    """Callback of the readers that ``Listener._take`` empties itself."""


class Received:
    """The messages of one topic in arrival order, kept serialised as taken and
    deserialised when read."""

    def __init__(self, kind) -> None:
        self.kind = kind
        self.raw: list[bytes] = []
        self._msgs: list = []

    def append(self, data: bytes) -> None:
        self.raw.append(data)

    def __len__(self) -> int:
        return len(self.raw)

    def __getitem__(self, i):
        n = len(self.raw)
        self._msgs += [deserialize_message(b, self.kind) for b in self.raw[len(self._msgs):n]]
        return self._msgs[:n][i]

    def __iter__(self):
        return iter(self[:])


class Listener:
    """Subscribes to all 17 Imu topics, two mag topics and /diagnostics. The data topics
    (1900 messages a second) are taken by a thread of their own straight from their
    readers, serialised (an executor's round per message costs several times more: on a
    loaded machine the listener fell so far behind that the writers' history ran out);
    /diagnostics is spun by an executor in another thread."""

    def __init__(self, domain: int, ns: str = '/hand') -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node('driver_test_listener', context=self.ctx)
        self.data_node = rclpy.create_node('driver_test_data', context=self.ctx)  # not spun
        qos = QoSProfile(depth=READER_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        self.imu = {s: Received(Imu) for s in SEGMENTS}
        self.mag = {s: Received(MagneticField) for s in ('hand', 'F3p')}
        self.diag = []
        self._data = [(self.data_node.create_subscription(
            Imu, f'{ns}/{s.lower()}/imu/data_raw', _unused, qos, raw=True), self.imu[s])
            for s in SEGMENTS]
        self._data += [(self.data_node.create_subscription(
            MagneticField, f'{ns}/{s.lower()}/imu/mag', _unused, qos, raw=True), self.mag[s])
            for s in self.mag]
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      lambda m: self.diag.append(m), 50)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self.taker = threading.Thread(target=self._take, daemon=True)
        self.taker.start()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _take(self) -> None:
        """Every message waiting in the data readers, in each reader's order; a 2 ms nap
        when none was."""
        while not self._stop.is_set():
            took = False
            for sub, into in self._data:
                with sub.handle:
                    while (got := sub.handle.take_message(sub.msg_type, True)) is not None:
                        into.append(got[0])
                        took = True
            if not took:
                self._stop.wait(0.002)

    def _spin(self) -> None:
        try:
            while self.ctx.ok():
                self.ex.spin_once(timeout_sec=0.05)
        except ExternalShutdownException:
            pass                       # close() shut the context down

    def close(self) -> None:
        self._stop.set()
        self.taker.join(3)
        self.ctx.try_shutdown()
        self.thread.join(3)
        self.ex.shutdown()
        self.data_node.destroy_node()
        self.node.destroy_node()

    def statuses(self, which: str) -> list:
        """(level, message, values) of every status whose name ends with ``which``, in the
        order received."""
        return [(int.from_bytes(st.level, 'little'), st.message,
                 {kv.key: kv.value for kv in st.values})
                for arr in list(self.diag) for st in arr.status if st.name.endswith(which)]

    def reports(self) -> list[dict]:
        """Per /diagnostics message received with both of the driver's statuses, in order:
        {'serial link': (level, message, values), 'sensor strips': (...)}."""
        out = []
        for arr in list(self.diag):
            r = {}
            for st in arr.status:
                for which in ('serial link', 'sensor strips'):
                    if st.name.endswith(which):
                        r[which] = (int.from_bytes(st.level, 'little'), st.message,
                                    {kv.key: kv.value for kv in st.values})
            if len(r) == 2:
                out.append(r)
        return out

    def status(self, which: str):
        """Latest (level, message, values) of the status whose name ends with ``which``."""
        found = self.statuses(which)
        return found[-1] if found else None


def stamp_ns(m) -> int:
    return m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec


class RowMatcher:
    """Finds the session row of a received message from the exactly expected values."""

    def __init__(self, expected: np.ndarray) -> None:
        self.e = expected              # (N, 17, 6): gyr, acc as the driver computes them
        self.next = {}

    def row(self, seg: str, m) -> int:
        i = SEG_INDEX[seg]
        v = np.array([m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z,
                      m.linear_acceleration.x, m.linear_acceleration.y,
                      m.linear_acceleration.z])
        k = self.next.get(seg)
        if k is not None and k < len(self.e) and np.abs(self.e[k, i] - v).max() < 1e-9:
            r = k
        else:
            d = np.abs(self.e[:, i] - v).max(axis=1)
            r = int(np.argmin(d))
            assert d[r] < 1e-9, f'{seg}: message matches no session row'
        self.next[seg] = r + 1
        return r


@pytest.fixture
def calibration_file(tmp_path):
    cal = nonidentity_calibration(7)
    p = tmp_path / 'cal.yaml'
    cal.save(p)
    return cal, p


def test_end_to_end_all_segments_unplug_replug(tmp_path, calibration_file):
    cal, cal_path = calibration_file
    fs = FullScale()
    session = builtin_session(DEVICE_TIME)
    dev = VirtualDevice(session, cal, fs)
    exp = DriverStream(cal, fs).feed(b''.join(dev.frame(i) for i in range(len(dev))), 1)
    expected = np.concatenate([np.stack([s.gyr for s in exp]),
                               np.stack([s.acc for s in exp])], axis=2)
    match = RowMatcher(expected)
    link = tmp_path / 'ttyHAND'
    # the shipped parameter file, keyed by the node name, with one value changed
    params = yaml.safe_load(open(PARAMS))
    assert set(params) == {'/**/imu_driver'}
    params['/**/imu_driver']['ros__parameters']['angular_velocity_variance'] = 2.5e-5
    params_file = tmp_path / 'params.yaml'
    params_file.write_text(yaml.safe_dump(params))
    driver = device = listener = None
    try:
        listener = Listener(11)
        driver = spawn('handtrack_ros.nodes.driver_node', [
            '--ros-args', '-r', '__ns:=/hand', '--params-file', str(params_file),
            '-p', f'port:={link}', '-p', f'calibration_file:={cal_path}',
            '-p', 'reconnect_interval:=0.1', '-p', 'diagnostics_period:=0.5',
            '-p', f'qos_depth:={DEPTH}'],
            11, tmp_path / 'driver.log')
        assert wait_for(lambda: listener.status('serial link') is not None, 20), \
            'no diagnostics from the driver: ' + (tmp_path / 'driver.log').read_text()
        level, msg, vals = listener.status('serial link')
        assert level == 2 and vals['port_state'] == 'waiting'          # ERROR, no port yet
        device = spawn('handtrack_ros.nodes.virtual_device', [
            '--link', str(link), '--duration', str(DEVICE_TIME), '--unplug', 'F2:11.0:13.0',
            '--calibration', str(cal_path)], None, tmp_path / 'device.log')
        assert wait_for(lambda: all(listener.imu[s] for s in SEGMENTS), 15), \
            'not all segments arrive: ' + (tmp_path / 'driver.log').read_text()

        # ---- 3 s of data (300 frames): every segment, every frame, correct values and
        # fields. Counted in frames, not wall time: this listener (19 Python callbacks at
        # 100 Hz) may lag on a loaded machine, and what it has not taken yet is not lost.
        start = {s: len(listener.imu[s]) for s in SEGMENTS}
        assert wait_for(lambda: all(len(listener.imu[s]) - start[s] >= 300
                                    for s in SEGMENTS), 60), \
            {s: len(listener.imu[s]) - start[s] for s in SEGMENTS}
        window = {s: listener.imu[s][start[s]:start[s] + 300] for s in SEGMENTS}
        tol = {k: 0.5 * fs.lsb(k) * np.abs(cal._m[k]).sum(axis=2).max() * 1.01
               for k in ('gyr', 'acc', 'mag')}
        stamp_row = {}
        for s in SEGMENTS:
            msgs = window[s]
            rows = np.array([match.row(s, m) for m in msgs])
            assert np.all(np.diff(rows) == 1), f'{s}: frames lost or reordered'
            assert rows[-1] < 1100, 'collection ran into the unplug window'
            i = SEG_INDEX[s]
            got = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z,
                             m.linear_acceleration.x, m.linear_acceleration.y,
                             m.linear_acceleration.z] for m in msgs])
            assert np.abs(got[:, :3] - session.imu.gyr[rows, i]).max() <= tol['gyr']
            assert np.abs(got[:, 3:] - session.imu.acc[rows, i]).max() <= tol['acc']
            assert all(m.orientation_covariance[0] == -1.0 for m in msgs)
            assert {m.header.frame_id for m in msgs} == {f'{s.lower()}_imu'}
            assert msgs[0].angular_velocity_covariance[0] == pytest.approx(2.5e-5)
            assert msgs[0].angular_velocity_covariance[1] == 0.0
            st = np.array([stamp_ns(m) for m in msgs])
            assert np.all(np.diff(st) > 0)
            assert np.median(np.diff(st)) * 1e-9 == pytest.approx(0.01, abs=1e-3)
            if s == 'hand':
                stamp_row = dict(zip(st.tolist(), rows.tolist()))
        # all segments of one frame carry the same stamp (the fusion node syncs on it)
        assert stamp_ns(window['F5d'][10]) in stamp_row
        mags = [m for m in listener.mag['hand'] if stamp_ns(m) in stamp_row]
        assert len(mags) >= 130
        mrows = [stamp_row[stamp_ns(m)] for m in mags]
        assert all(np.isfinite(session.imu.mag[r, 1, 0]) for r in mrows)
        gm = np.array([[m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z]
                       for m in mags])
        assert np.abs(gm - session.imu.mag[mrows, 1]).max() <= tol['mag']
        assert 20e-6 < np.linalg.norm(gm, axis=1).mean() < 80e-6           # tesla

        # ---- unplug F2 from 11 s to 13 s, replug. Waited for on every segment (the
        # listener takes the topics in no fixed order and may lag by seconds), and the
        # strip's state from every diagnostics message received, not only the newest
        def last_rows():
            return [match.row(s, listener.imu[s][-1]) for s in SEGMENTS]

        def absent():
            return [st for st in listener.statuses('sensor strips') if st[2].get('F2') == 'absent']
        assert wait_for(lambda: min(last_rows()) >= 1400, 60), \
            f'device time did not reach 14 s: {dict(zip(SEGMENTS, last_rows()))}'
        saw_absent = absent()
        assert saw_absent and saw_absent[-1][0] == 1 and 'F2' in saw_absent[-1][1]
        for s in FINGER_SEGMENTS['F2']:
            rows = np.array([match.row(s, m) for m in listener.imu[s][start[s]:]])
            assert not np.any((rows >= 1100) & (rows < 1300)), f'{s} during unplug'
            assert np.any(rows >= 1300) and np.any(rows == 1099), s
            later = rows[rows >= 1300]
            assert np.all(np.diff(later) == 1)
        rows = np.array([match.row('F3p', m) for m in listener.imu['F3p'][start['F3p']:]])
        assert np.all(np.diff(rows) == 1)                 # other strips unaffected
        # the driver reports the strip back, the port still open and no CRC error (in its
        # first report after the absent ones: the newest may be from after the device's
        # end, the listener's diagnostics being ahead of its data)

        def back():
            reports = listener.reports()
            f2 = [r['sensor strips'][2].get('F2') for r in reports]
            if 'absent' not in f2:
                return None
            after = len(f2) - f2[::-1].index('absent')
            return next((r for r, x in zip(reports[after:], f2[after:]) if x == 'present'),
                        None)
        assert wait_for(back, 10), [r['sensor strips'][2].get('F2') for r in listener.reports()]
        vals = back()['serial link'][2]
        assert vals['port_state'] == 'open' and vals['crc_errors'] == '0', vals
        assert listener.status('serial link')[2]['crc_errors'] == '0'
        assert driver.poll() is None
    finally:
        kill(device)
        kill(driver)
        if listener is not None:
            listener.close()


def link_state(listener: Listener) -> tuple[int | None, str | None]:
    """(level, port_state) of the newest 'serial link' status; (None, None) before the
    first (waited for, not indexed: none may have arrived yet on a loaded machine)."""
    st = listener.status('serial link')
    return (None, None) if st is None else (st[0], st[2].get('port_state'))


def test_port_loss_and_reconnect(tmp_path):
    link = tmp_path / 'ttyR'
    driver = device = listener = None
    try:
        listener = Listener(12)
        driver = spawn('handtrack_ros.nodes.driver_node', [   # default namespace: /hand
            '--ros-args', '-p', f'port:={link}',
            '-p', 'reconnect_interval:=0.1', '-p', 'diagnostics_period:=0.3'],
            12, tmp_path / 'driver.log')
        for attempt in range(2):
            device = spawn('handtrack_ros.nodes.virtual_device',
                           ['--link', str(link), '--loop'], None,
                           tmp_path / f'device{attempt}.log')
            n0 = len(listener.imu['hand'])
            assert wait_for(lambda: len(listener.imu['hand']) > n0 + 50, 20), \
                (tmp_path / 'driver.log').read_text()
            assert wait_for(lambda: link_state(listener)[0] == 0, 20), link_state(listener)
            kill(device)                                 # the port disappears
            assert wait_for(lambda: link_state(listener) in ((2, 'lost'), (2, 'waiting')),
                            20), link_state(listener)
            assert driver.poll() is None
        assert int(listener.status('serial link')[2]['reconnects']) >= 1
        assert 'reconnecting' in (tmp_path / 'driver.log').read_text()
    finally:
        kill(device)
        kill(driver)
        if listener is not None:
            listener.close()
