"""Shared plumbing of the handtrack_ros nodes: spinning, parameters, QoS, diagnostics.

Spinning: ``rclpy.experimental.EventsExecutor`` delivers 34 messages per frame without loss
up to 250 Hz on a 2-core machine where the SingleThreadedExecutor manages only 100 Hz. In
rclpy 7.1 its ``spin()`` without a timeout busy-waits and does not return on SIGTERM, so
:func:`run_node` spins with ``spin_once(timeout_sec=...)`` in a loop and checks
``rclpy.ok()``: rclpy's own SIGINT/SIGTERM handlers shut the context down, and the loop
ends within one ``poll`` interval with the usual clean-up (destroy_node, try_shutdown).
"""
from __future__ import annotations

import gc
import os
from typing import Any, Callable, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

__all__ = ['run_node', 'make_executor', 'declare', 'sensor_qos', 'output_qos', 'latched_qos',
           'diag_status', 'diag_array', 'StartupError', 'DIAG_OK', 'DIAG_WARN', 'DIAG_ERROR']

DIAG_OK = DiagnosticStatus.OK
DIAG_WARN = DiagnosticStatus.WARN
DIAG_ERROR = DiagnosticStatus.ERROR


def make_executor(kind: str = 'events'):
    """'events' (rclpy.experimental.EventsExecutor) or 'single' (SingleThreadedExecutor)."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    if kind == 'single':
        return SingleThreadedExecutor()
    raise ValueError(f'unknown executor {kind!r} (events, single)')


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None,
             executor: str = 'events', poll: float = 0.1,
             on_shutdown: Callable[[Node], None] | None = None,
             until: Callable[[Node], bool] | None = None) -> int:
    """The Jazzy main() of every node: init, spin until Ctrl-C/SIGTERM/shutdown (or
    ``until(node)`` is true), clean up.

    Returns a process exit code (0 on a clean stop, 1 when the node could not start).
    """
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = factory()
        check_parameter_keys(node)
        ex = make_executor(executor)
        ex.add_node(node)
        # everything allocated at start-up (modules, rclpy, the node) is long-lived: keep
        # it out of the collector's full passes, which otherwise stall a frame for ms
        gc.freeze()
        while rclpy.ok():
            ex.spin_once(timeout_sec=poll)
            if until is not None and until(node):
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except StartupError as exc:
        print(f'[handtrack_ros] {exc}', flush=True)
        code = 1
    finally:
        if node is not None:
            if on_shutdown is not None:
                on_shutdown(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def check_parameter_keys(node: Node) -> None:
    """A parameter given to the node (``--params-file``, ``-p``) that it does not declare
    is a typo or a key of another node: rclpy would ignore it silently and the node would
    run on its default. Refuse to start instead, naming the key and the known ones."""
    given = set(getattr(node, '_parameter_overrides', {}) or {})
    known = set(node._parameters)
    unknown = sorted(given - known)
    if unknown:
        raise StartupError(
            f'{node.get_name()}: unknown parameter{"s" if len(unknown) > 1 else ""} '
            f'{", ".join(unknown)} (known: {", ".join(sorted(known))})')


def set_realtime(priority: int, log=None) -> str:
    """Put the calling thread under SCHED_FIFO at ``priority`` (1-99; 0 leaves it alone).
    Returns the policy now in force ('fifo:N' or 'other'); a refusal (no CAP_SYS_NICE, no
    rtprio limit) is logged and the thread goes on under normal scheduling."""
    if priority <= 0:
        return 'other'
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (PermissionError, OSError, AttributeError) as exc:
        if log is not None:
            log.warning(f'realtime_priority {priority}: not allowed ({exc}); normal '
                        f'scheduling')
        return 'other'
    return f'fifo:{int(priority)}'


class StartupError(RuntimeError):
    """A node cannot start (bad subject file, bad parameter); the message says why."""


def method_change(params, known) -> tuple[str | None, str | None]:
    """The 'method' parameter among ``params`` (a set-parameters request): (new value in
    upper case or None if not set, reason to reject it or None)."""
    new = None
    for p in params:
        if p.name == 'method':
            v = p.value if isinstance(p.value, str) else None
            if v is None or v.upper() not in known:
                return None, f'method must be one of {", ".join(known)}, got {p.value!r}'
            new = v.upper()
    return new, None


def declare(node: Node, name: str, default: Any, description: str, read_only: bool = False,
            lo: float | None = None, hi: float | None = None,
            choices: Sequence[str] | None = None) -> Any:
    """Declare a parameter with a descriptor and return its value."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if choices:
        desc.additional_constraints = 'one of: ' + ', '.join(choices)
    if lo is not None and hi is not None:
        if isinstance(default, bool):
            pass
        elif isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        elif isinstance(default, float):
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                            to_value=float(hi), step=0.0)]
    return node.declare_parameter(name, default, desc).value


def sensor_qos(reliability: str = 'reliable', depth: int = 50) -> QoSProfile:
    """QoS for the raw IMU topics: keep-last ``depth``, volatile, reliable or best effort.

    A reliable subscription does not match a best-effort publisher; a best-effort one
    matches both (at the cost of possible loss)."""
    rel = {'reliable': ReliabilityPolicy.RELIABLE,
           'best_effort': ReliabilityPolicy.BEST_EFFORT}.get(reliability)
    if rel is None:
        raise StartupError(f'qos reliability {reliability!r}: expected reliable or best_effort')
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=rel,
                      durability=DurabilityPolicy.VOLATILE)


def output_qos(depth: int = 100) -> QoSProfile:
    """QoS of the streamed outputs (orientations, fingertips, joint states): reliable,
    volatile, keep-last ``depth``."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def latched_qos() -> QoSProfile:
    """Reliable, transient-local, depth 1: a late subscriber gets the last message."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def diag_status(name: str, hardware_id: str, level: int, message: str,
                values: dict[str, Any]) -> DiagnosticStatus:
    st = DiagnosticStatus()
    st.level = bytes([level]) if isinstance(level, int) else level
    st.name = name
    st.hardware_id = hardware_id
    st.message = message
    st.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    return st


def diag_array(node: Node, statuses: list[DiagnosticStatus]) -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.status = statuses
    return msg


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f'{v:.3f}'
    if isinstance(v, bool):
        return 'true' if v else 'false'
    return str(v)
