"""bag_record: the live raw IMU topics (and optionally the outputs) -> a rosbag2 bag.

What ``ros2 bag record`` does for this package's topics, without rosbag2: subscribes to the
34 raw topics ``<ns>/<seg>/imu/data_raw`` and ``<ns>/<seg>/imu/mag`` (plus, with
``--outputs``, fingertips, joint_states, segment_orientations(_6d, _m3) and
initial_pose_event),
and writes them with the rosbags Writer (mcap by default; the message definitions of the
standard Jazzy typestore go into the bag). The log time of a message is its receive time on
the node clock, as in rosbag2.

By default the subscriptions take the messages already serialised (CDR, as they came off the
wire) and write those bytes, like rosbag2 does: no deserialisation, no conversion, which is
what keeps up with 34 topics at several hundred Hz in Python. ``--convert`` instead
deserialises, converts each rclpy message to a rosbags dataclass (:mod:`.msgconv`) and
serialises it with rosbags' ``serialize_cdr`` (the same CDR, with zeroed padding bytes;
about 3x the CPU per message). Ctrl-C or SIGTERM stops the node and closes the bag, so it is
complete and readable by :func:`handtrack_ros.io.bag.read_session` (raw topics only: give it
the subject).

A recording survives a crash of the recorder (SIGKILL, power loss of the PC aside) with all
but the last ``--flush-period`` seconds (default 0.5 s) plus what DDS still had queued: the
writer (:class:`handtrack_ros.io.storage.BagWriter`) closes an MCAP chunk, with its CRC-32
and message index, or commits the sqlite3 transaction (WAL mode while recording) every
flush period. Such a bag has no ``metadata.yaml``; :func:`~handtrack_ros.io.bag.read_session`
and ``bag_play`` read it as it is (MCAP: the intact chunks; sqlite3: a snapshot of what was
committed). An output path that exists, or cannot be created, is one line on stderr and exit
code 1 before anything starts::

    python -m handtrack_ros.nodes.bag_record /tmp/run1 --namespace /hand --outputs
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys

from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.utilities import remove_ros_args
from rosbags.rosbag2 import StoragePlugin, WriterError
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Imu, JointState, MagneticField
from std_msgs.msg import Header

from ..core.model import SEGMENTS
from ..io.storage import BagWriter
from .msgconv import msgtype_of, to_rosbags
from .runtime import StartupError, latched_qos, output_qos, run_node, sensor_qos

__all__ = ['BagRecordNode', 'main', 'open_writer', 'record_topics', 'RecordError']

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
OUTPUTS = (('fingertips', PoseArray), ('joint_states', JointState),
           ('segment_orientations', PoseArray), ('segment_orientations_6d', PoseArray),
           ('segment_orientations_m3', PoseArray))


class RecordError(RuntimeError):
    """The output bag cannot be created; the message names the path and why."""


def open_writer(path: str | Path, storage: str = 'mcap') -> BagWriter:
    """A crash-safe writer on a new bag directory at ``path``; :class:`RecordError` if the
    path exists or cannot be created."""
    path = Path(path)
    if storage not in STORAGES:
        raise RecordError(f'{path}: storage {storage!r} (mcap, sqlite3)')
    if path.exists() or path.is_symlink():
        raise RecordError(f'{path}: exists; choose a new path')
    writer = BagWriter(path, version=9, storage_plugin=STORAGES[storage], crash_safe=True)
    try:
        writer.open()
    except (WriterError, OSError) as exc:
        raise RecordError(f'{path}: cannot create the bag: '
                          + ' '.join(str(exc).split())) from None
    return writer


def record_topics(namespace: str, outputs: bool) -> list[tuple[str, type, str]]:
    """(absolute topic, rclpy type, qos kind) of what is recorded."""
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    out = []
    for seg in SEGMENTS:
        s = seg.lower()
        out.append((f'{ns}/{s}/imu/data_raw', Imu, 'sensor'))
        out.append((f'{ns}/{s}/imu/mag', MagneticField, 'sensor'))
    if outputs:
        out += [(f'{ns}/{name}', t, 'output') for name, t in OUTPUTS]
        out.append((f'{ns}/initial_pose_event', Header, 'latched'))
    return out


class BagRecordNode(Node):

    def __init__(self, path: str, storage: str = 'mcap', namespace: str = '/hand',
                 outputs: bool = False, convert: bool = False, flush_period: float = 0.5,
                 writer: BagWriter | None = None, **kwargs) -> None:
        super().__init__('bag_record', **kwargs)
        self.path = Path(path)
        if not flush_period > 0:
            raise StartupError(f'bag_record: --flush-period must be > 0, got {flush_period}')
        self.ts = get_typestore(Stores.ROS2_JAZZY)
        if writer is None:
            try:
                writer = open_writer(self.path, storage)
            except RecordError as exc:
                raise StartupError(f'bag_record: {exc}') from None
        self.writer = writer
        self.counts: dict[str, int] = {}
        self.errors = 0
        self.subs = []
        self._closed = False
        qos = {'sensor': sensor_qos('reliable', 1000), 'output': output_qos(1000),
               'latched': latched_qos()}
        cb = self._on_msg if convert else self._on_raw
        for topic, cls, kind in record_topics(namespace, outputs):
            conn = self.writer.add_connection(topic, msgtype_of(cls), typestore=self.ts)
            self.counts[topic] = 0
            self.subs.append(self.create_subscription(
                cls, topic, lambda m, c=conn, t=topic: cb(m, c, t), qos[kind],
                raw=not convert))
        self.flush_timer = self.create_timer(flush_period, self._flush)
        self.get_logger().info(f'bag_record: recording {len(self.subs)} topics to '
                               f'{self.path} ({storage}, flushed every {flush_period:g} s)')

    def _write(self, conn, data, topic: str) -> None:
        try:
            self.writer.write(conn, self.get_clock().now().nanoseconds, data)
        except (OSError, ValueError) as exc:   # disk full, file gone: counted, logged
            self.errors += 1
            self.get_logger().error(f'bag_record: {topic}: write failed ({exc}); '
                                    f'{self.errors} messages lost so far',
                                    throttle_duration_sec=5.0)
            return
        self.counts[topic] += 1

    def _on_raw(self, data: bytes, conn, topic: str) -> None:
        if self._closed:
            return
        self._write(conn, data, topic)

    def _on_msg(self, msg, conn, topic: str) -> None:
        if self._closed:
            return
        rb = to_rosbags(msg, self.ts)
        self._write(conn, self.ts.serialize_cdr(rb, conn.msgtype), topic)

    def _flush(self) -> None:
        """Make what was recorded so far survive a crash of this process."""
        if self._closed:
            return
        try:
            self.writer.flush()
        except (OSError, ValueError) as exc:
            self.get_logger().error(f'bag_record: flushing {self.path} failed: {exc}',
                                    throttle_duration_sec=5.0)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.writer.close()
        n = sum(self.counts.values())
        self.get_logger().info(f'bag_record: closed {self.path} with {n} messages')


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='bag_record', description=__doc__.split('\n')[0])
    ap.add_argument('output', help='bag directory to create')
    ap.add_argument('--storage', choices=tuple(STORAGES), default='mcap')
    ap.add_argument('--namespace', default='/hand', help='namespace of the topics')
    ap.add_argument('--outputs', action='store_true',
                    help='also record fingertips, joint_states, orientations, the event')
    ap.add_argument('--convert', action='store_true',
                    help='convert to rosbags dataclasses and re-serialise (see above)')
    ap.add_argument('--flush-period', type=float, default=0.5, metavar='S',
                    help='seconds between flushes to disk: at most this much (plus what DDS '
                         'has queued) is lost if the recorder is killed (default 0.5)')
    return ap


def main(args=None) -> int:
    argv = sys.argv if args is None else args
    opt = build_parser().parse_args(remove_ros_args(argv)[1:])
    if not opt.flush_period > 0:
        print(f'bag_record: --flush-period must be > 0, got {opt.flush_period}',
              file=sys.stderr)
        return 1
    try:
        writer = open_writer(opt.output, opt.storage)   # before rclpy: errors are one line
    except RecordError as exc:
        print(f'bag_record: {exc}', file=sys.stderr)
        return 1

    def make() -> BagRecordNode:
        try:
            return BagRecordNode(opt.output, opt.storage, opt.namespace, opt.outputs,
                                 opt.convert, opt.flush_period, writer=writer)
        except BaseException:
            writer.close()
            raise

    return run_node(make, argv, on_shutdown=lambda n: n.close())


if __name__ == '__main__':
    raise SystemExit(main())
