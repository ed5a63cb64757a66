"""The serial read loop shared by imu_driver and hand_composed.

A thread (re)opens the port, reads, decodes with a
:class:`~handtrack_ros.driver.stream.DriverStream` and hands the samples to the node. No
problem of the port leaves the loop as an exception: it becomes the ``state`` ('closed',
'waiting' for a port that cannot be opened, 'open', 'lost' after a read error, 'ended'
when a replay is exhausted), a log line and a retry every ``reconnect_interval`` seconds.
Samples decoded while the node clock reads 0 (``use_sim_time`` before the first /clock
message) are counted in ``skipped_zero_clock`` and not handed on.

Supervision (:mod:`.supervisor`): decoding and handing on the samples of one read is the
stage ``read``; an exception there is counted, the read's bytes are dropped and the loop
reads on (the stream is reset, so that a half-decoded frame cannot be glued to the next
bytes). An exception anywhere else in an iteration (stage ``port``) closes the port and
reopens it after ``reconnect_interval``. Either stage failing on every call for
``supervisor.fail_exit_after`` stops the node. If the thread itself ends while the node
runs (anything but :meth:`stop` or the end of a replay), it asks the supervisor to stop
the node: never a live node with a dead reader. A port that cannot be (re)opened for
``supervisor.port_timeout`` seconds (if > 0) stops the node as well.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from ..driver.stream import DriverStream, Sample
from ..driver.transport import Transport, TransportEOF, TransportError
from .supervisor import Supervisor

__all__ = ['PortLoop']


class PortLoop:
    """``on_samples(samples, t_read_ns)`` gets the samples decoded from one read and the
    CLOCK_MONOTONIC time (``time.perf_counter_ns``) at which its bytes were read;
    ``on_start()``, if given, runs first in the reader thread (e.g. to set its scheduling)."""

    def __init__(self, node: Node, transport: Transport, stream: DriverStream,
                 reconnect_interval: float,
                 on_samples: Callable[[list[Sample], int], None],
                 on_start: Callable[[], None] | None = None,
                 supervisor: Supervisor | None = None) -> None:
        self.node = node
        self.transport = transport
        self.stream = stream
        self.reconnect_interval = float(reconnect_interval)
        self.on_samples = on_samples
        self.on_start = on_start            # called first, in the reader thread
        self.supervisor = supervisor
        self.state = 'closed'
        self.last_error = ''
        self.reconnects = 0
        self.skipped_zero_clock = 0
        self._down_since: float | None = None   # monotonic time the port went away
        self._stop = threading.Event()
        if supervisor is not None:
            self._handle = supervisor.guard(self._handle, 'read')
            self._step = supervisor.guard(self._step, 'port')
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f'{node.get_name()}_reader')

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        reason = 'ended'
        try:
            if self.on_start is not None:
                self.on_start()
            port = None if self.supervisor is None else self.supervisor.stages.index('port')
            while not self._stop.is_set():
                if self._step() is False:
                    break
                if port is not None and self.supervisor.streak[port]:
                    self._stop.wait(0.05)      # an iteration failed: do not spin on it
        except BaseException as exc:          # noqa: B902 - reported, then the node stops
            reason = f'died: {type(exc).__name__}: {exc}'
            raise
        finally:
            if not self._stop.is_set() and self.state != 'ended' and \
                    self.node.context.ok():
                self.state = 'dead'
                if self.supervisor is not None:
                    self.supervisor.fatal(f'the reader thread of {self.transport.name} '
                                          f'{reason}')

    def _step(self) -> bool | None:
        """One iteration: (re)open, read, decode and hand on; False ends the loop."""
        tr = self.transport
        log = self.node.get_logger()
        if not tr.is_open:
            try:
                tr.open()
            except TransportError as exc:
                if self.state != 'waiting':
                    log.warning(f'cannot open {tr.name}: {exc}; retrying every '
                                f'{self.reconnect_interval:g} s')
                self.state = 'waiting'
                self.last_error = str(exc)
                if self._gone_for_good():
                    return False
                self._stop.wait(self.reconnect_interval)
                return None
            self._down_since = None
            self.stream.reset()
            if self.state in ('waiting', 'lost'):
                self.reconnects += 1
            self.state = 'open'
            low = getattr(tr, 'low_latency', None)     # a serial port's latency timer
            log.info(f'opened {tr.name}' + ('' if low is None else
                                            f' (low-latency mode {"on" if low else "refused"})'))
        try:
            data = tr.read()
        except TransportEOF as exc:
            log.info(f'{exc}; no more data')
            self.state = 'ended'
            return False
        except TransportError as exc:
            self._lost(str(exc))
            return None
        except Exception:                      # noqa: B902 - counted by the 'port' guard
            self._lost('unexpected error while reading')
            raise
        if data:
            return self._handle(data)
        return None

    def _gone_for_good(self) -> bool:
        """The port has not been open for ``supervisor.port_timeout`` (if set): ask the
        supervisor to stop the node."""
        now = time.monotonic()
        if self._down_since is None:
            self._down_since = now
        limit = self.supervisor.port_timeout if self.supervisor is not None else 0.0
        if limit > 0 and now - self._down_since >= limit:
            self.supervisor.fatal(f'port {self.transport.name} not open for '
                                  f'{now - self._down_since:.1f} s '
                                  f'(supervisor.port_timeout): {self.last_error}')
            return True
        return False

    def _lost(self, why: str) -> None:
        self.node.get_logger().error(f'port lost: {why}; reconnecting')
        self.state = 'lost'
        self.last_error = why
        try:
            self.transport.close()
        finally:
            self._stop.wait(self.reconnect_interval)

    def _handle(self, data: bytes) -> bool | None:
        """Decode the bytes of one read and hand the samples on (stage ``read``)."""
        t_read = time.perf_counter_ns()
        host_ns = self.node.get_clock().now().nanoseconds
        try:
            samples = self.stream.feed(data, host_ns)
        except Exception:                 # noqa: B902 - counted by the 'read' guard
            self.stream.reset()           # no half frame glued to the next bytes
            raise
        if host_ns == 0:
            self.skipped_zero_clock += len(samples)
            return None
        try:
            self.on_samples(samples, t_read)
        except _rclpy.RCLError as exc:
            if not self.node.context.ok():
                return False              # shutting down (e.g. SIGINT): stop quietly
            self.node.get_logger().error(f'publishing failed: {exc}',
                                         throttle_duration_sec=5.0)
        return None
