"""bag_play: replay a rosbag2 bag into the live graph (what ``ros2 bag play`` does).

Opens the bag with :class:`handtrack_ros.io.bag.BagMessages` (the session reader's opening:
a cut-off or damaged MCAP file is recovered with its damaged chunks skipped, an unclosed
sqlite3 recording is read from a snapshot; a bag that cannot be read is one line on stderr
and exit code 1 before anything else starts), checks that every message decodes with the
package's typestore (the ROS 2 Jazzy types plus handtrack_ros' own) and publishes its
recorded CDR bytes as they are (a serialised publish, as ``ros2 bag play`` does: no
conversion to an rclpy object on the way, which is what keeps a replay of 17 IMUs at
``--rate 2`` on schedule in Python) on its original topic at the original pace
(``--rate 2.0``: twice as fast), message by message in log-time order. Header stamps are
left as recorded. With ``--clock`` the bag's log time is published on ``/clock``
(rosgraph_msgs/Clock, every ``--clock-period`` seconds of bag time and before each message),
so that nodes run with ``use_sim_time:=true`` follow the bag.

Message types are resolved only for the message packages this package depends on
(:data:`PLAYABLE_PACKAGES`, see package.xml): a type named by a bag is never imported
otherwise, so a bag cannot make the player run a module of its choosing. A topic of any
other type (e.g. handtrack_ros session metadata) is skipped with a one-line warning; a
message that does not decode is skipped and counted. ``--topics`` restricts the replay to
the topics given (as named in the bag); ``--wait-for REGEX`` holds the start until those
topics have subscribers::

    python -m handtrack_ros.nodes.bag_play session_bag --rate 1.0 --clock
"""
from __future__ import annotations

import argparse
from pathlib import Path
import re
import sys
import time

from rclpy.node import Node
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from ..io.bag import BagError, BagMessages
from ..io.msgs import typestore
from .msgconv import ConversionError, rclpy_class
from .runtime import StartupError, latched_qos, output_qos, run_node

__all__ = ['BagPlayNode', 'PLAYABLE_PACKAGES', 'main', 'message_class']

# The message packages of package.xml (and their common dependency builtin_interfaces):
# the only packages whose rclpy classes the player looks up.
PLAYABLE_PACKAGES = frozenset({'std_msgs', 'sensor_msgs', 'geometry_msgs', 'diagnostic_msgs',
                               'visualization_msgs', 'rosgraph_msgs', 'builtin_interfaces'})
# Publisher history per topic: a replay is not latency-critical, and a subscriber that
# stalls for a moment (a loaded machine) must not make reliable keep-last drop messages.
PLAY_DEPTH = 1000
_MSGTYPE = re.compile(r'^(?P<pkg>[a-z][a-z0-9_]*)/msg/[A-Z][A-Za-z0-9]*$')


def message_class(msgtype: str) -> type:
    """The rclpy class of ``msgtype`` if it belongs to :data:`PLAYABLE_PACKAGES`;
    :class:`ConversionError` (nothing imported) for any other name."""
    m = _MSGTYPE.match(msgtype)
    if m is None or m.group('pkg') not in PLAYABLE_PACKAGES:
        raise ConversionError(f'{msgtype}: not a message type of '
                              + ', '.join(sorted(PLAYABLE_PACKAGES)))
    return rclpy_class(msgtype)


def open_bag(path: str | Path) -> BagMessages:
    """The bag to play; :class:`BagError` (one line, naming the file) when unreadable."""
    return BagMessages(path)


class BagPlayNode(Node):

    def __init__(self, path: str | Path | BagMessages, rate: float = 1.0, clock: bool = False,
                 topics: list[str] | None = None, clock_period: float = 0.01,
                 start_delay: float = 0.5, wait_for: str | None = None,
                 wait_timeout: float = 10.0, **kwargs) -> None:
        super().__init__('bag_play', **kwargs)
        if not rate > 0:
            raise StartupError(f'bag_play: --rate must be > 0, got {rate}')
        self.rate = float(rate)
        self.clock = clock
        self.clock_period_ns = int(clock_period * 1e9)
        if isinstance(path, BagMessages):
            self.reader = path
        else:
            try:
                self.reader = open_bag(path)
            except BagError as exc:
                raise StartupError(f'bag_play: {exc}') from None
        path = self.reader.path
        log = self.get_logger()
        for w in self.reader.warnings:
            log.warning(f'bag_play: {w}')
        self.reader.on_warning = lambda w: log.warning(f'bag_play: {w}')
        self.ts = typestore()
        wanted = set(topics) if topics else None
        self.types: dict[str, str] = {}
        self.pubs = {}
        self.skipped_types: dict[str, str] = {}
        self.undecodable = 0
        for topic, (msgtype, _) in sorted(self.reader.topics.items()):
            if wanted is not None and topic not in wanted:
                continue
            try:
                cls = message_class(msgtype)
                if msgtype not in self.ts.types:
                    raise ConversionError(f'{msgtype}: not in the typestore')
            except ConversionError as exc:
                self.skipped_types[topic] = msgtype
                log.warning(f'bag_play: skipping {topic}: {exc}')
                continue
            qos = latched_qos() if self.reader.latched(topic) else output_qos(PLAY_DEPTH)
            self.pubs[topic] = self.create_publisher(cls, topic, qos)
            self.types[topic] = msgtype
        if wanted:
            for t in sorted(wanted - set(self.types)):
                log.warning(f'bag_play: topic {t} not in the bag (or skipped)')
        self.pub_clock = self.create_publisher(Clock, '/clock', 10) if clock else None
        self._iter = self.reader.messages(set(self.types))
        self._t0_bag = None
        self._t0_wall = None
        self._last_clock = None
        self._pending = None
        self.published = 0
        self.finished = False
        self.failed = False
        self._start_at = time.monotonic() + start_delay
        pattern = re.compile(wait_for) if wait_for else None
        pubs = dict(self.pubs)
        if self.pub_clock is not None:
            pubs['/clock'] = self.pub_clock
        self._wait = [p for t, p in pubs.items() if pattern and pattern.search(t)]
        self._wait_until = time.monotonic() + wait_timeout
        counts = self.reader.topics
        log.info(f'bag_play: {path}: {len(self.pubs)} topics, '
                 f'{sum(counts[t][1] for t in self.types)} messages, '
                 f'rate {self.rate:g}' + (', /clock' if clock else ''))
        self.timer = self.create_timer(0.001, self._step)

    def _publish_clock(self, t_ns: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self.pub_clock.publish(msg)
        self._last_clock = t_ns

    def _step(self) -> None:
        """Publish every message that is due; runs from a 1 ms timer."""
        if self.finished or time.monotonic() < self._start_at:
            return
        if self._wait:
            if time.monotonic() < self._wait_until and \
                    not all(p.get_subscription_count() > 0 for p in self._wait):
                return
            if not all(p.get_subscription_count() > 0 for p in self._wait):
                self.get_logger().warning('bag_play: not every --wait-for topic has a '
                                          'subscriber; playing anyway')
            self._wait = []
        while True:
            if self._pending is None:
                try:
                    self._pending = next(self._iter)
                except BagError as exc:
                    self.get_logger().error(f'bag_play: {exc}; stopped after '
                                            f'{self.published} messages')
                    self.failed = True
                    self._pending = None
                    self.finished = True
                    self.timer.cancel()
                    return
                except StopIteration:
                    self.finished = True
                    self.timer.cancel()
                    self.get_logger().info(
                        f'bag_play: done, {self.published} messages'
                        + (f', {self.undecodable} did not decode (skipped)'
                           if self.undecodable else ''))
                    return
            topic, t_ns, raw = self._pending
            if self._t0_bag is None:
                self._t0_bag, self._t0_wall = t_ns, time.monotonic()
            due = self._t0_wall + (t_ns - self._t0_bag) * 1e-9 / self.rate
            now = time.monotonic()
            if self.pub_clock is not None:
                bag_now = self._t0_bag + int((now - self._t0_wall) * self.rate * 1e9)
                if self._last_clock is None or bag_now - self._last_clock >= \
                        self.clock_period_ns:
                    self._publish_clock(min(bag_now, t_ns))
            if due > now:
                return
            msgtype = self.types[topic]
            try:
                # decoding is the check that the bytes are a whole message of their type;
                # what goes out is the recorded CDR itself
                self.ts.deserialize_cdr(raw, msgtype)
            except Exception as exc:  # noqa: B902 - any bad message is skipped and counted
                self.undecodable += 1
                self.get_logger().warning(
                    f'bag_play: {topic}: a message does not decode as {msgtype} '
                    f'({type(exc).__name__}: {exc}); skipped ({self.undecodable} so far)',
                    throttle_duration_sec=5.0)
            else:
                if self.pub_clock is not None and (self._last_clock is None or
                                                   t_ns > self._last_clock):
                    self._publish_clock(t_ns)
                self.pubs[topic].publish(bytes(raw))
                self.published += 1
            self._pending = None

    def close(self) -> None:
        """Give reliable subscribers up to 2 s to acknowledge what is still queued, then
        close the bag."""
        from rclpy.duration import Duration
        for pub in self.pubs.values():
            pub.wait_for_all_acked(Duration(seconds=2.0))
        self.reader.close()


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='bag_play', description=__doc__.split('\n')[0])
    ap.add_argument('bag', help='rosbag2 directory (mcap or sqlite3)')
    ap.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1.0)')
    ap.add_argument('--clock', action='store_true', help='publish /clock from the bag time')
    ap.add_argument('--clock-period', type=float, default=0.01,
                    help='bag-time interval of /clock messages, s (default 0.01)')
    ap.add_argument('--topics', nargs='+', default=None, help='only these topics')
    ap.add_argument('--start-delay', type=float, default=0.5,
                    help='seconds to wait before the first message (discovery)')
    ap.add_argument('--wait-for', default=None, metavar='REGEX',
                    help='before playing, wait (up to --wait-timeout s) until every topic '
                         'matching REGEX has a subscriber')
    ap.add_argument('--wait-timeout', type=float, default=10.0)
    ap.add_argument('--exit', action='store_true', help='exit when the bag has been played')
    return ap


def main(args=None) -> int:
    argv = sys.argv if args is None else args
    opt = build_parser().parse_args(remove_ros_args(argv)[1:])
    if not opt.rate > 0:
        print(f'bag_play: --rate must be > 0, got {opt.rate}', file=sys.stderr)
        return 1
    try:
        bag = open_bag(opt.bag)     # before rclpy starts: an unreadable bag is one line
    except BagError as exc:
        print(f'bag_play: {exc}', file=sys.stderr)
        return 1
    made: list[BagPlayNode] = []

    def make() -> BagPlayNode:
        made.append(BagPlayNode(bag, opt.rate, opt.clock, opt.topics, opt.clock_period,
                                opt.start_delay, opt.wait_for, opt.wait_timeout))
        return made[0]

    code = run_node(make, argv, poll=0.001, on_shutdown=lambda n: n.close(),
                    until=(lambda n: n.finished) if opt.exit else None)
    if code == 0 and made and made[0].failed:
        return 1    # the bag became unreadable while playing (logged as an error)
    return code


if __name__ == '__main__':
    raise SystemExit(main())
