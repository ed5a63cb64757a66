"""The output contract with an FES controller: QoS of ``fingertips`` / ``joint_states`` and
the latency supervision of the newest sample.

A stimulation loop acts on what we publish, so a stall must be visible to the controller
through DDS itself, not only through a watchdog it writes:

* **deadline** ``deadline_periods`` sample periods (``nominal_rate``): the publisher offers
  it, so a subscriber that requests a deadline of that length or longer matches and gets
  its requested-deadline-missed event when no sample arrives in time (a subscriber with a
  shorter deadline than the one offered is incompatible, DDS's rule: offered <= requested);
* **liveliness** AUTOMATIC with a lease of ``liveliness_lease`` s: a subscriber sees the
  publisher's liveliness lost within the lease when the process dies or hangs in DDS;
* reliable, volatile, keep-last ``output_depth`` (small: the controller wants the freshest
  sample). Reliable offered matches subscribers asking reliable or best effort; a
  subscriber's default QoS (no deadline, automatic liveliness with infinite lease)
  matches as well.

The latency monitor measures the age of each sample at publication (node clock minus the
sample stamp, i.e. driver + fusion + solver delay) and the diagnostics report it, WARN
above ``max_latency``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)

from .runtime import declare

__all__ = ['OutputContract', 'controller_qos', 'declare_output_contract', 'LatencyMonitor',
           'matched_counts']


def matched_counts(publishers, subscriptions) -> dict[str, int]:
    """Diagnostics values of a node's per-frame data topics as DDS matched them:
    ``subscribers_min`` / ``subscribers_max``, the least and most readers matched by one of
    its ``publishers``, and ``publishers_min``, the least writers matched by one of its
    ``subscriptions`` (omitted without any). A message on a volatile topic reaches the
    readers matched when it is published only: a reader that another process sees, and a
    writer that has not matched it yet, miss what comes before (start-up discovery on a
    loaded machine takes seconds)."""
    out = {}
    subs = [p.get_subscription_count() for p in publishers]
    if subs:
        out.update(subscribers_min=min(subs), subscribers_max=max(subs))
    pubs = [s.get_publisher_count() for s in subscriptions]
    if pubs:
        out['publishers_min'] = min(pubs)
    return out


def _duration(seconds: float) -> Duration:
    return Duration(nanoseconds=int(round(seconds * 1e9)))


def controller_qos(deadline_s: float, lease_s: float, depth: int = 5) -> QoSProfile:
    """QoS offered on the topics a controller acts on. ``deadline_s`` 0 = no deadline
    offered (then a subscriber requesting one does not match)."""
    q = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                   reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.VOLATILE,
                   liveliness=LivelinessPolicy.AUTOMATIC)
    if deadline_s > 0:
        q.deadline = _duration(deadline_s)
    if lease_s > 0:
        q.liveliness_lease_duration = _duration(lease_s)
    return q


@dataclass(frozen=True)
class OutputContract:
    nominal_rate: float         # Hz
    deadline_periods: float
    lease: float                # s
    depth: int
    max_latency: float          # s

    @property
    def deadline(self) -> float:
        return self.deadline_periods / self.nominal_rate if self.deadline_periods > 0 else 0.0

    def qos(self) -> QoSProfile:
        return controller_qos(self.deadline, self.lease, self.depth)


def declare_output_contract(node: Node, nominal_rate: float = 100.0) -> OutputContract:
    """The parameters of the contract (read-only: QoS is fixed when the publisher is made)."""
    rate = declare(node, 'nominal_rate', nominal_rate, 'Nominal sample rate of the outputs, '
                   'Hz: the QoS deadline is deadline_periods of its periods', read_only=True,
                   lo=1.0, hi=5000.0)
    periods = declare(node, 'deadline_periods', 2.0, 'QoS deadline offered on fingertips '
                      'and joint_states, in sample periods (0: none offered)',
                      read_only=True, lo=0.0, hi=1000.0)
    lease = declare(node, 'liveliness_lease', 1.0, 'Lease of the automatic liveliness '
                    'offered on fingertips and joint_states, s (0: infinite)',
                    read_only=True, lo=0.0, hi=3600.0)
    depth = declare(node, 'output_depth', 5, 'History depth (keep-last) of fingertips and '
                    'joint_states', read_only=True, lo=1, hi=10000)
    max_lat = declare(node, 'max_latency', 0.03, 'Diagnostics WARN when a sample is older '
                      'than this at publication, s', read_only=True, lo=0.0, hi=60.0)
    return OutputContract(float(rate), float(periods), float(lease), int(depth),
                          float(max_lat))


class LatencyMonitor:
    """Age of each published sample (ns on the node clock minus the sample stamp), kept
    for the current diagnostics window in a fixed ring (no allocation per sample)."""

    def __init__(self, size: int = 4096) -> None:
        self._ages = np.zeros(size)
        self._n = 0
        self.total_late = 0

    def add(self, now_ns: int, stamp_ns: int, limit: float) -> None:
        age = (now_ns - stamp_ns) * 1e-9
        self._ages[self._n % self._ages.size] = age
        self._n += 1
        if age > limit > 0:
            self.total_late += 1

    def window(self) -> dict[str, float] | None:
        """p50 / p99 / max age of the window in ms and its count (None without samples);
        starts a new window."""
        n = min(self._n, self._ages.size)
        if n == 0:
            return None
        a = self._ages[:n] * 1e3
        out = {'latency_ms_p50': float(np.percentile(a, 50)),
               'latency_ms_p99': float(np.percentile(a, 99)),
               'latency_ms_max': float(a.max())}
        self._n = 0
        return out
