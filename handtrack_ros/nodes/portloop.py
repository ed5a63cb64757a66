"""The serial read loop shared by imu_driver and hand_composed.

A thread (re)opens the port, reads, decodes with a
:class:`~handtrack_ros.driver.stream.DriverStream` and hands the samples to the node. No
problem of the port leaves the loop as an exception: it becomes the ``state`` ('closed',
'waiting' for a port that cannot be opened, 'open', 'lost' after a read error, 'ended'
when a replay is exhausted), a log line and a retry every ``reconnect_interval`` seconds.
Samples decoded while the node clock reads 0 (``use_sim_time`` before the first /clock
message) are counted in ``skipped_zero_clock`` and not handed on.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from ..driver.stream import DriverStream, Sample
from ..driver.transport import Transport, TransportEOF, TransportError

__all__ = ['PortLoop']


class PortLoop:
    """``on_samples(samples, t_read_ns)`` gets the samples decoded from one read and the
    CLOCK_MONOTONIC time (``time.perf_counter_ns``) at which its bytes were read;
    ``on_start()``, if given, runs first in the reader thread (e.g. to set its scheduling)."""

    def __init__(self, node: Node, transport: Transport, stream: DriverStream,
                 reconnect_interval: float,
                 on_samples: Callable[[list[Sample], int], None],
                 on_start: Callable[[], None] | None = None) -> None:
        self.node = node
        self.transport = transport
        self.stream = stream
        self.reconnect_interval = float(reconnect_interval)
        self.on_samples = on_samples
        self.on_start = on_start            # called first, in the reader thread
        self.state = 'closed'
        self.last_error = ''
        self.reconnects = 0
        self.skipped_zero_clock = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f'{node.get_name()}_reader')

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout)

    def _run(self) -> None:
        log = self.node.get_logger()
        tr = self.transport
        clock = self.node.get_clock()
        if self.on_start is not None:
            self.on_start()
        while not self._stop.is_set():
            if not tr.is_open:
                try:
                    tr.open()
                except TransportError as exc:
                    if self.state != 'waiting':
                        log.warning(f'cannot open {tr.name}: {exc}; retrying every '
                                    f'{self.reconnect_interval:g} s')
                    self.state = 'waiting'
                    self.last_error = str(exc)
                    self._stop.wait(self.reconnect_interval)
                    continue
                self.stream.reset()
                if self.state in ('waiting', 'lost'):
                    self.reconnects += 1
                self.state = 'open'
                log.info(f'opened {tr.name}')
            try:
                data = tr.read()
            except TransportEOF as exc:
                log.info(f'{exc}; no more data')
                self.state = 'ended'
                break
            except TransportError as exc:
                log.error(f'port lost: {exc}; reconnecting')
                self.state = 'lost'
                self.last_error = str(exc)
                tr.close()
                self._stop.wait(self.reconnect_interval)
                continue
            if not data:
                continue
            t_read = time.perf_counter_ns()
            try:
                host_ns = clock.now().nanoseconds
                samples = self.stream.feed(data, host_ns)
                if host_ns == 0:
                    self.skipped_zero_clock += len(samples)
                    continue
                self.on_samples(samples, t_read)
            except _rclpy.RCLError as exc:
                if not self.node.context.ok():
                    break                 # shutting down (e.g. SIGINT): stop quietly
                log.error(f'publishing failed: {exc}', throttle_duration_sec=5.0)
