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
import math
import os
import re
from pathlib import Path
import struct
import sys
import time
from typing import Any, Callable, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

__all__ = ['run_node', 'make_executor', 'declare', 'sensor_qos', 'output_qos', 'latched_qos',
           'diag_status', 'diag_array', 'diag_name', 'diag_hardware_id', 'StartupError',
           'DIAG_OK', 'DIAG_WARN', 'DIAG_ERROR',
           'EXIT_FAULT', 'check_parameter_keys', 'check_override', 'check_input_file',
           'check_output_file', 'declare_frame_prefix', 'ProcessTuning',
           'declare_process_tuning', 'set_process_realtime', 'GcMonitor', 'diag_array_cdr',
           'thread_names', 'dds_threads', 'dds_priority_in_force', 'check_dds_priority',
           'DdsPriorityError']

DIAG_OK = DiagnosticStatus.OK
DIAG_WARN = DiagnosticStatus.WARN
DIAG_ERROR = DiagnosticStatus.ERROR
EXIT_FAULT = 2          # a node stopped at run time by a fault it cannot recover from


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

    Returns a process exit code: 0 on a clean stop; 1 when the node could not start (a
    bad parameter, file or argument: one line through the logger of the node being built,
    i.e. on stderr, in the ROS log and on /rosout, see :func:`startup_error_text` and
    :func:`node_being_built`); 2 (``EXIT_FAULT``) when its supervisor
    (``node.supervisor``, :mod:`.supervisor`) asks it to stop because it cannot go on.
    An exception escaping a callback that has no guard is counted by the supervisor
    (stage ``executor``) and spinning goes on.
    """
    global _ARGV
    _ARGV = list(sys.argv if args is None else args)
    bad = params_file_problem(_ARGV)
    if bad:
        print(f'[handtrack_ros] cannot start: {bad}', file=sys.stderr, flush=True)
        return 1
    try:
        rclpy.init(args=args)
    except _rclpy.RCLError as exc:                # malformed --ros-args (rcl logs it too)
        print(f'[handtrack_ros] cannot start: {" ".join(str(exc).split())}',
              file=sys.stderr, flush=True)
        return 1
    node = None
    sup = None
    code = 0
    try:
        try:
            node = factory()
            check_parameter_keys(node)
        except _STARTUP_ERRORS as exc:
            built = _log_startup_error(node, exc)
            if node is None and built is not None:
                _destroy_half_built(built)
            code = 1
            return code
        ex = make_executor(executor)
        ex.add_node(node)
        sup = getattr(node, 'supervisor', None)
        # a callback that escapes the guards (a service, say) is counted as stage 'executor'
        k_executor = sup.stage_index('executor') if sup is not None else -1
        tuning = getattr(sup, 'process', None)
        if tuning is not None and executor != 'events':
            tuning.spin = 'event'                 # batch needs the EventsExecutor
        if tuning is not None:
            tuning.apply(node.get_logger())
        else:
            # everything allocated at start-up (modules, rclpy, the node) is long-lived:
            # keep it out of the collector's full passes, which otherwise stall a frame
            gc.freeze()
        idle_gc = tuning.idle_collector() if tuning is not None else None
        dds_refresh = tuning.dds_refresher() if tuning is not None else None
        if dds_refresh is not None:
            idle_gc = _both(idle_gc, dds_refresh)
        spin = _spinner(ex, executor, poll, tuning.spin if tuning is not None else 'event')
        while rclpy.ok():
            try:
                spin()
                if idle_gc is not None:
                    idle_gc()
            except (KeyboardInterrupt, ExternalShutdownException):
                raise
            except Exception as exc:              # noqa: B902 - a callback without a guard
                if sup is None or not rclpy.ok():
                    raise
                sup.record(k_executor, exc)       # counted like a guarded one, go on
            else:
                if sup is not None and sup.streak[k_executor]:
                    sup.streak[k_executor] = 0
            if sup is not None and sup.fatal_reason is not None:
                node.get_logger().fatal(f'{node.get_name()}: stopping: {sup.fatal_reason}')
                code = EXIT_FAULT
                break
            if until is not None and until(node):
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None and getattr(sup, 'process', None) is not None and code == 0:
            node.get_logger().info('process at exit: ' + ', '.join(
                f'{k} {v}' for k, v in sup.process.values().items()))
        if node is not None:
            if on_shutdown is not None:
                on_shutdown(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def _both(a: Callable[[], None] | None, b: Callable[[], None]) -> Callable[[], None]:
    """One call for the executor loop that makes ``a`` (if any) and ``b``."""
    if a is None:
        return b

    def both() -> None:
        a()
        b()
    return both


def _spinner(ex, kind: str, poll: float, mode: str) -> Callable[[], None]:
    """One turn of run_node's loop: ``event`` - ``spin_once`` (one event, then back to
    Python); ``batch`` (EventsExecutor only) - every event of ``poll`` seconds inside the
    executor's C++ loop (``spin_until_future_complete`` on a future that never completes),
    without a Python round trip and two ``rclpy.ok()`` per message."""
    if mode == 'batch' and kind == 'events':
        from rclpy.task import Future
        never = Future()
        return lambda: ex.spin_until_future_complete(never, timeout_sec=poll)
    return lambda: ex.spin_once(timeout_sec=poll)


def startup_error_text(exc: BaseException) -> str:
    """One line for an error raised while a node is built: a :class:`StartupError` says
    it itself; rclpy's parameter exceptions (a check that :func:`declare` did not make)
    and OS errors get their type and message."""
    if isinstance(exc, StartupError):
        text = str(exc)
    elif isinstance(exc, ParameterException):
        text = f'bad parameter: {exc}'
    else:
        text = f'cannot start: {type(exc).__name__}: {exc}'
    return ' '.join(text.split())


def node_being_built(exc: BaseException) -> Node | None:
    """The node whose constructor raised ``exc`` (the innermost ``self`` of the
    traceback that is a :class:`Node`), or None when it failed before ``Node.__init__``
    ran or outside a constructor."""
    found = None
    tb = exc.__traceback__
    while tb is not None:
        obj = tb.tb_frame.f_locals.get('self')
        if isinstance(obj, Node) and _has_handle(obj):
            found = obj
        tb = tb.tb_next
    return found


def _has_handle(node: Node) -> bool:
    """Did ``Node.__init__`` get as far as creating the rcl node?"""
    try:
        node.get_fully_qualified_name()
    except Exception:                          # noqa: B902 - no rcl node (yet)
        return False
    return True


def _log_startup_error(node: Node | None, exc: BaseException) -> Node | None:
    """One FATAL line through the logger of the node being built (stderr, the log file
    and ``/rosout``), or of a logger named after the node when no node exists yet (stderr
    and the log file). Returns the node whose logger was used, to be destroyed."""
    text = startup_error_text(exc)
    name = text.partition(': ')[0]
    node = node if node is not None else node_being_built(exc)
    if node is not None:
        log = node.get_logger()
    elif name.isidentifier():
        log = rclpy.logging.get_logger(name)
    else:
        log = rclpy.logging.get_logger('handtrack_ros')
    log.fatal(text)
    if node is not None:
        _let_rosout_deliver(node)
    return node


ROSOUT_WAIT_ENV = 'HANDTRACK_ROSOUT_WAIT'
ROSOUT_WAIT_S = 2.0         # how long a failing node looks for a /rosout subscriber
ROSOUT_FLUSH_S = 1.0        # and then lets the message reach it (the subscriber's side
#                             of the match can come later than the graph shows it)


def rosout_wait() -> float:
    """Seconds a node that cannot start waits for a ``/rosout`` subscriber: the
    environment's ``HANDTRACK_ROSOUT_WAIT`` (0: exit at once), else
    :data:`ROSOUT_WAIT_S`."""
    try:
        v = float(os.environ.get(ROSOUT_WAIT_ENV, ROSOUT_WAIT_S))
    except ValueError:
        return ROSOUT_WAIT_S
    return min(max(v, 0.0), 60.0) if math.isfinite(v) else ROSOUT_WAIT_S


def _let_rosout_deliver(node: Node) -> None:
    """The start-up error was published on ``/rosout`` (reliable, transient local) just
    after the node appeared, before discovery matched anyone (1-2 s on a loaded 2-core
    machine): when a subscriber (rqt_console, a log aggregator) shows up within
    :func:`rosout_wait`, stay :data:`ROSOUT_FLUSH_S` longer so that it receives the line
    before the node goes; with nobody listening the exit comes that much later."""
    wait = rosout_wait()
    if wait <= 0:
        return
    end = time.monotonic() + wait
    try:
        while node.count_subscribers('/rosout') == 0:
            if time.monotonic() >= end:
                return
            time.sleep(0.02)
    except Exception:                          # noqa: B902 - a half-built node: no wait
        return
    time.sleep(ROSOUT_FLUSH_S)


def _destroy_half_built(node: Node) -> None:
    """Destroy a node whose constructor raised: its own ``destroy_node`` may expect what
    was never made, rclpy's frees what was."""
    try:
        node.destroy_node()
    except Exception:                          # noqa: B902 - attributes never made
        Node.destroy_node(node)


def params_file_problem(argv: Sequence[str]) -> str | None:
    """What is wrong with a ``--params-file`` of the command line (missing, a folder,
    unreadable), checked before rcl parses it (rcl's own message is several lines)."""
    argv = list(argv)
    for i, a in enumerate(argv[:-1]):
        if a == '--params-file':
            p = Path(argv[i + 1])
            if p.is_dir():
                return f'--params-file {str(p)!r} is a directory, expected a YAML file'
            if not p.is_file():
                return f'--params-file {str(p)!r} does not exist'
            if not os.access(p, os.R_OK):
                return f'--params-file {str(p)!r} is not readable'
    return None


_ARGV: list[str] = []      # the command line of this process's node (set by run_node)


def _section_names_node(key: str, node: Node) -> bool:
    """Does a params-file section key name this node itself (``hand_solver``,
    ``/**/hand_solver``, ``/hand/hand_solver``), rather than every node through a wildcard
    (``/**``, ``/hand/*``)?"""
    last = str(key).rstrip('/').split('/')[-1]
    return last == node.get_name()


def shared_only_keys(node: Node, argv: Sequence[str] | None = None) -> set[str]:
    """Parameters given to the node only through a wildcard section (``/**:``) of a
    ``--params-file``: the section every node of one shared file reads, so a key there
    that this node does not declare belongs to another node, not a typo. Keys under a
    section naming the node, and ``-p`` on the command line, are the node's own."""
    import yaml
    argv = list(_ARGV if argv is None else argv)
    shared: set[str] = set()
    own: set[str] = set()
    for i, a in enumerate(argv[:-1]):
        if a == '-p' and ':=' in argv[i + 1]:
            own.add(argv[i + 1].split(':=', 1)[0])
        if a != '--params-file':
            continue
        try:
            doc = yaml.safe_load(Path(argv[i + 1]).read_text(encoding='utf-8')) or {}
        except (OSError, yaml.YAMLError):
            continue                         # rcl has parsed it already or refused it
        if not isinstance(doc, dict):
            continue
        for key, section in doc.items():
            params = (section or {}).get('ros__parameters') if isinstance(section, dict) \
                else None
            if not isinstance(params, dict):
                continue
            names = set(_flatten(params))
            (own if _section_names_node(key, node) else shared).update(names)
    return shared - own


def _flatten(d: dict, prefix: str = ''):
    """Parameter names of a ros__parameters mapping (nested mappings are dotted names)."""
    for k, v in d.items():
        name = f'{prefix}{k}'
        if isinstance(v, dict):
            yield from _flatten(v, name + '.')
        else:
            yield name


def check_parameter_keys(node: Node) -> None:
    """A parameter given to the node (``--params-file``, ``-p``) that it does not declare
    is a typo or a key of another node: rclpy would ignore it silently and the node would
    run on its default. Refuse to start instead, naming the key and the known ones. Keys
    that come only from a wildcard section (``/**:``) of a params file shared by every
    node are another node's and are ignored (debug line), see :func:`shared_only_keys`.

    Nodes call it themselves once all their parameters are declared and before they
    open a port or create a file; :func:`run_node` calls it again after construction."""
    given = set(getattr(node, '_parameter_overrides', {}) or {})
    known = set(node._parameters)
    unknown = given - known
    other = unknown & shared_only_keys(node)
    if other:
        node.get_logger().debug(f'ignoring parameters of other nodes from a shared /** '
                                f'section: {", ".join(sorted(other))}')
    unknown = sorted(unknown - other)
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


def _thread_ids() -> list[int]:
    try:
        return [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:                           # not Linux: the calling thread only
        return [0]


def set_process_realtime(priority: int, log=None) -> str:
    """Every thread of this process (the executor's, the reader thread, the DDS threads;
    threads they start later inherit it) under SCHED_FIFO at ``priority`` (1-99; 0 leaves
    them alone). Returns 'fifo:N' or 'other'; a refusal (no CAP_SYS_NICE and no rtprio
    limit in /etc/security/limits.conf) is logged once and the process runs on under
    normal scheduling."""
    if priority <= 0:
        return 'other'
    try:
        for tid in _thread_ids():
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(priority)))
            except ProcessLookupError:        # a thread that ended meanwhile
                pass
    except (PermissionError, OSError, AttributeError) as exc:
        if log is not None:
            log.warning(f'process.realtime_priority {priority}: not allowed ({exc}); '
                        'normal scheduling')
        return 'other'
    return f'fifo:{int(priority)}'


DDS_THREAD_PREFIX = 'dds.'     # Fast DDS names its threads dds.ev.N, dds.rx.PORT, dds.shm...


def thread_names(task_dir: str = '/proc/self/task') -> dict[int, str]:
    """Thread id -> name (``comm``) of the threads under ``task_dir`` (threads that end
    while they are read are left out; empty when the folder cannot be read)."""
    out: dict[int, str] = {}
    try:
        tids = os.listdir(task_dir)
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f'{task_dir}/{tid}/comm', encoding='utf-8', errors='replace') as fh:
                out[int(tid)] = fh.read().strip()
        except (OSError, ValueError):
            continue
    return out


def dds_threads(names: dict[int, str], prefix: str = DDS_THREAD_PREFIX) -> list[int]:
    """The thread ids among ``names`` (:func:`thread_names`) that are the middleware's own
    (name starting with ``prefix``), in id order."""
    return sorted(t for t, n in names.items() if n.startswith(prefix))


def dds_priority_in_force(realtime_priority: int, dds_priority: int) -> int:
    """The SCHED_FIFO priority of the DDS threads for the ``process.*`` values (checked
    by :func:`check_dds_priority`): 0 when the process runs under normal scheduling,
    ``realtime_priority`` + 1 (at most 99) for ``dds_priority`` -1 (auto), the process's
    own for 0, else ``dds_priority``."""
    if realtime_priority <= 0:
        return 0
    if dds_priority < 0:
        return min(realtime_priority + 1, 99)
    return dds_priority or realtime_priority


class DdsPriorityError(ValueError):
    """process.dds_priority does not fit process.realtime_priority."""


def check_dds_priority(realtime_priority: int, dds_priority: int) -> None:
    """An explicit ``dds_priority`` (1-99) needs the process under SCHED_FIFO and may not
    be below its priority (the DDS threads would then wait behind the threads whose
    publishes wait for them); -1 (auto) and 0 (same) always fit."""
    if dds_priority <= 0:
        return
    if realtime_priority <= 0:
        raise DdsPriorityError(f'process.dds_priority {dds_priority} needs '
                               'process.realtime_priority 1-99 (it is 0: normal scheduling)')
    if dds_priority < realtime_priority:
        raise DdsPriorityError(f'process.dds_priority {dds_priority} is below '
                               f'process.realtime_priority {realtime_priority}: the DDS '
                               'threads must not run below the threads that wait for them '
                               '(0: the same, -1: one above)')


def set_threads_fifo(tids: Sequence[int], priority: int) -> list[int]:
    """The threads ``tids`` under SCHED_FIFO at ``priority``; returns those set (threads
    that ended meanwhile are skipped). A refusal (PermissionError, OSError) propagates."""
    done = []
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(priority)))
        except ProcessLookupError:
            continue
        done.append(tid)
    return done


# seconds after start-up at which the DDS threads are looked for again (discovery and the
# first matches may start threads after the node is built), then every DDS_REFRESH_MAX_S
DDS_REFRESH_FIRST_S = 0.5
DDS_REFRESH_MAX_S = 30.0


def set_process_affinity(cpus: str, log=None) -> str:
    """Every thread of this process on the CPUs of ``cpus`` ('1', '0,1', '0-1'; '' leaves
    them alone). Returns the CPU list in force ('all' when untouched or refused)."""
    if not cpus.strip():
        return 'all'
    try:
        want = set()
        for part in cpus.split(','):
            lo, _, hi = part.strip().partition('-')
            want.update(range(int(lo), int(hi or lo) + 1))
        for tid in _thread_ids():
            try:
                os.sched_setaffinity(tid, want)
            except ProcessLookupError:
                pass
    except (ValueError, OSError, AttributeError) as exc:
        if log is not None:
            log.warning(f'process.cpu_affinity {cpus!r}: not applied ({exc}); all CPUs')
        return 'all'
    return ','.join(str(c) for c in sorted(want))


class GcMonitor:
    """Counts the cyclic collector's passes of this process and their pauses
    (``gc.callbacks``: two calls per pass, a clock read each)."""

    def __init__(self) -> None:
        self.collections = 0
        self.pause_max_ms = 0.0
        self.pause_total_ms = 0.0
        self._t0 = 0
        self._clock = time.perf_counter_ns

    def __call__(self, phase: str, info: dict) -> None:
        if phase == 'start':
            self._t0 = self._clock()
            return
        ms = (self._clock() - self._t0) * 1e-6
        self.collections += 1
        self.pause_total_ms += ms
        if ms > self.pause_max_ms:
            self.pause_max_ms = ms


GC_MODES = ('freeze', 'idle', 'default')


class ProcessTuning:
    """The ``process.*`` parameters of a node (declared by its :class:`~.supervisor.
    Supervisor`, applied by :func:`run_node` once the node is built) and what they put
    in force, reported in ``<node>: supervisor``:

    * ``process.gc``: ``freeze`` (default) - the start-up objects are frozen out of the
      collector's passes (``gc.freeze()``), automatic collection stays on; ``idle`` -
      frozen, automatic collection off, one full pass every ``process.gc_period`` s from
      the executor loop (the only pauses are those, at a known rate); ``default`` -
      Python's own behaviour;
    * ``process.realtime_priority``: SCHED_FIFO for every thread of the process (0: off;
      :func:`set_process_realtime`, falls back to normal scheduling when refused);
    * ``process.dds_priority``: SCHED_FIFO priority of the process's Fast DDS threads
      (named ``dds.*``: the timed events of deadlines, heartbeats and announcements,
      receive and flow-controller threads) under ``process.realtime_priority``: 0
      (default) the process's, -1 one above it, 1-99 that one (not below the process's);
      set at start-up and again, for threads that appeared since, from the executor loop
      (:meth:`dds_refresher`). Raised, ``dds.ev`` (woken by every write: the deadline
      timer) preempts the publishing thread on its CPU; measured in docs/performance.md
      ("Fast DDS threads and the 1 kHz burst"): no gain there, more CPU;
    * ``process.cpu_affinity``: the CPUs of the process (:func:`set_process_affinity`);
    * ``process.spin``: ``batch`` (default) - the executor handles every event of one poll
      interval in the EventsExecutor's own loop; ``event`` - it returns to Python after
      each event (:func:`_spinner`).
    """

    def __init__(self, gc_mode: str, gc_period: float, realtime_priority: int,
                 cpu_affinity: str, spin: str = 'batch', dds_priority: int = 0) -> None:
        check_dds_priority(realtime_priority, dds_priority)
        self.spin = spin
        self.dds_priority = dds_priority
        self.dds_scheduling = 'other'
        self.dds_threads: set[int] = set()      # DDS threads set to their priority
        self._log = None
        self.gc_mode = gc_mode
        self.gc_period = gc_period
        self.realtime_priority = realtime_priority
        self.cpu_affinity = cpu_affinity
        self.scheduling = 'other'
        self.cpus = 'all'
        self.gc_stats = GcMonitor()

    def apply(self, log=None) -> None:
        if self.gc_mode != 'default':
            gc.freeze()
        if self.gc_mode == 'idle':
            gc.disable()
        gc.callbacks.append(self.gc_stats)
        self.scheduling = set_process_realtime(self.realtime_priority, log)
        self._log = log
        if self.scheduling != 'other':
            self.refresh_dds()
        self.cpus = set_process_affinity(self.cpu_affinity, log)
        if log is not None:
            log.info(f'process: gc {self.gc_mode}, spin {self.spin}, scheduling '
                     f'{self.scheduling}, dds threads {self.dds_scheduling} '
                     f'({len(self.dds_threads)}), cpus {self.cpus}')

    def dds_target(self) -> int:
        """The DDS threads' priority in force (0: none, the process is not under FIFO)."""
        if self.scheduling == 'other':
            return 0
        return dds_priority_in_force(self.realtime_priority, self.dds_priority)

    def refresh_dds(self, names: dict[int, str] | None = None) -> int:
        """Put the DDS threads not yet seen (``names``: :func:`thread_names` of this
        process by default) at :meth:`dds_target` when it differs from the process's
        priority; returns how many were set. A refusal is logged once and the DDS threads
        stay at the process's priority."""
        target = self.dds_target()
        if target <= 0 or target == self.realtime_priority:
            self.dds_scheduling = self.scheduling
            return 0
        names = thread_names() if names is None else names
        new = [t for t in dds_threads(names) if t not in self.dds_threads]
        if not new:
            return 0
        try:
            done = set_threads_fifo(new, target)
        except (PermissionError, OSError) as exc:
            if self._log is not None and self.dds_scheduling != 'refused':
                self._log.warning(f'process.dds_priority {target}: not allowed ({exc}); '
                                  f'DDS threads at {self.scheduling}')
            self.dds_scheduling = 'refused'
            return 0
        self.dds_threads.update(done)
        self.dds_scheduling = f'fifo:{target}'
        return len(done)

    def dds_refresher(self) -> Callable[[], None] | None:
        """For a process whose DDS threads get their own priority: a call for the executor
        loop that looks for new DDS threads :data:`DDS_REFRESH_FIRST_S` s after start-up,
        then at doubling intervals up to every :data:`DDS_REFRESH_MAX_S` s (else None)."""
        target = self.dds_target()
        if target <= 0 or target == self.realtime_priority:
            return None
        clock = time.monotonic
        state = [clock() + DDS_REFRESH_FIRST_S, DDS_REFRESH_FIRST_S]

        def refresh() -> None:
            now = clock()
            if now >= state[0]:
                state[1] = min(state[1] * 2.0, DDS_REFRESH_MAX_S)
                state[0] = now + state[1]
                self.refresh_dds()
        return refresh

    def idle_collector(self) -> Callable[[], None] | None:
        """For ``idle``: a call for the executor loop that runs a full pass when
        ``gc_period`` has passed since the last one (else None)."""
        if self.gc_mode != 'idle':
            return None
        clock = time.monotonic
        period = self.gc_period
        state = [clock() + period]

        def collect() -> None:
            now = clock()
            if now >= state[0]:
                state[0] = now + period
                gc.collect()
        return collect

    def values(self) -> dict[str, Any]:
        g = self.gc_stats
        return {'process.gc': self.gc_mode, 'process.spin': self.spin,
                'process.scheduling': self.scheduling,
                'process.dds_scheduling': self.dds_scheduling,
                'process.dds_threads': len(self.dds_threads),
                'process.cpus': self.cpus, 'gc_collections_total': g.collections,
                'gc_pause_ms_max': round(g.pause_max_ms, 3),
                'gc_pause_ms_total': round(g.pause_total_ms, 1)}


def declare_process_tuning(node: Node) -> ProcessTuning:
    """The ``process.*`` parameters (read-only), see :class:`ProcessTuning`."""
    mode = declare(node, 'process.gc', 'freeze', "Python's cyclic garbage collector: freeze "
                   '(start-up objects frozen, automatic passes), idle (frozen, one pass '
                   'every process.gc_period s from the executor loop) or default',
                   read_only=True, choices=GC_MODES).lower()
    period = declare(node, 'process.gc_period', 1.0, 'Seconds between the collector passes '
                     'of process.gc idle', read_only=True, lo=0.01, hi=3600.0)
    prio = declare(node, 'process.realtime_priority', 0, 'SCHED_FIFO priority of every '
                   'thread of the process, 1-99 (0: normal scheduling). Needs CAP_SYS_NICE '
                   'or an rtprio limit; refused: a warning and normal scheduling',
                   read_only=True, lo=0, hi=99)
    cpus = declare(node, 'process.cpu_affinity', '', "CPUs of the process, e.g. '1' or "
                   "'0-1' ('': all)", read_only=True)
    spin = declare(node, 'process.spin', 'batch', 'Executor loop: batch (all events of a '
                   "poll interval in the EventsExecutor's own loop; nodes with another "
                   'executor: event) or event (back to Python after each event)',
                   read_only=True, choices=('batch', 'event')).lower()
    dds = declare(node, 'process.dds_priority', 0, 'SCHED_FIFO priority of the Fast DDS '
                  'threads (dds.*) under process.realtime_priority: -1 one above it, 0 the '
                  'same, 1-99 that one (not below process.realtime_priority)',
                  read_only=True, lo=-1, hi=99)
    try:
        return ProcessTuning(mode, float(period), int(prio), cpus, spin, int(dds))
    except DdsPriorityError as exc:
        raise StartupError(f'{node.get_name()}: {exc}') from None


class StartupError(RuntimeError):
    """A node cannot start (bad subject file, bad parameter); the message says why."""


_STARTUP_ERRORS = (StartupError, ParameterException, OSError)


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
    """Declare a parameter with a descriptor and return its value.

    The value given on the command line or in a params file is checked first
    (:func:`check_override`), so that a wrong type, a value out of ``[lo, hi]`` or not
    among ``choices`` stops the node with a one-line :class:`StartupError` (rclpy would
    raise a multi-line exception at declare time)."""
    check_override(node, name, default, lo, hi, choices)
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


_TYPE_NAMES = {bool: 'a bool (true/false)', int: 'an integer', float: 'a number',
               str: 'a string'}


def check_override(node: Node, name: str, default: Any, lo: float | None = None,
                   hi: float | None = None, choices: Sequence[str] | None = None) -> None:
    """Check the value given for parameter ``name`` (if any) against the type of
    ``default``, the range ``[lo, hi]`` and ``choices`` (case-insensitive); raise a
    one-line :class:`StartupError` naming the parameter, its value and the rule.

    An integer given for a floating-point parameter (``-p rate:=200``) is taken as that
    number (rclpy alone refuses it: the override's type must match the default's)."""
    overrides = getattr(node, '_parameter_overrides', None)
    if not overrides or name not in overrides:
        return
    given = overrides[name]
    value = given.value
    where = f"{node.get_name()}: parameter '{name}' = {value!r}"
    want = type(default)
    if want is float and type(value) is int:
        value = float(value)
        overrides[name] = Parameter(name, Parameter.Type.DOUBLE, value)
    if type(value) is not want:
        raise StartupError(f'{where} has the wrong type: expected '
                           f'{_TYPE_NAMES.get(want, want.__name__)}')
    if want in (int, float) and lo is not None and hi is not None:
        if not (math.isfinite(value) and lo <= value <= hi):
            raise StartupError(f'{where} is out of range [{want(lo)!r}, {want(hi)!r}]')
    if choices and isinstance(value, str) and \
            value.upper() not in {c.upper() for c in choices}:
        raise StartupError(f'{where} is not one of {", ".join(choices)}')


def check_input_file(node: Node, name: str, path: str, what: str) -> None:
    """A file parameter that must name a readable file (``''``: the default, not
    checked); a one-line :class:`StartupError` otherwise."""
    if not path:
        return
    where = f"{node.get_name()}: parameter '{name}' = {path!r}"
    p = Path(path)
    if p.is_dir():
        raise StartupError(f'{where} is a directory, expected {what}')
    if not p.exists():
        raise StartupError(f'{where} does not exist, expected {what}')
    if not p.is_file():
        raise StartupError(f'{where} is not a regular file, expected {what}')
    if not os.access(p, os.R_OK):
        raise StartupError(f'{where} is not readable, expected {what}')


def check_output_file(node: Node, name: str, path: str, what: str) -> None:
    """A file parameter the node will write (``''``: off): its folder must exist and be
    writable, and the path must not be a folder. Nothing is created here."""
    if not path:
        return
    where = f"{node.get_name()}: parameter '{name}' = {path!r}"
    p = Path(path)
    if p.is_dir():
        raise StartupError(f'{where} is a directory, expected {what}')
    parent = p.parent if str(p.parent) else Path('.')
    if not parent.is_dir():
        raise StartupError(f'{where}: folder {str(parent)!r} does not exist, expected {what}')
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise StartupError(f'{where} is not writable, expected {what}')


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


def diag_name(node: Node, what: str) -> str:
    """A DiagnosticStatus name as diagnostic_updater makes them: ``<node fqn>: <what>``
    (``/left/segment_fusion: gates``), so two hands' statuses differ by their namespace
    and a renamed node (``-r __node:=...``) keeps its own."""
    return f'{node.get_fully_qualified_name()}: {what}'


def diag_hardware_id(node: Node) -> str:
    """The device behind a node's statuses: its ``hardware_id`` attribute where it has one
    (the serial port, the virtual device's pseudo-terminal, ``replay:<capture>``), else
    the node's fully qualified name (a node without a device of its own)."""
    hw = getattr(node, 'hardware_id', None)
    return hw if isinstance(hw, str) and hw else node.get_fully_qualified_name()


def diag_status(name: str, hardware_id: str, level: int, message: str,
                values: dict[str, Any]) -> DiagnosticStatus:
    """One status; ``name`` from :func:`diag_name`, ``hardware_id`` from
    :func:`diag_hardware_id`."""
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


def diag_array_cdr(stamp_ns: int, statuses: Sequence[tuple[str, str, int, str, dict]],
                   frame_id: str = '') -> bytes:
    """A ``diagnostic_msgs/DiagnosticArray`` serialised (little-endian CDR, the bytes
    rclpy's ``serialize_message`` gives for the message :func:`diag_array` and
    :func:`diag_status` build; test/test_diagnostics_raw.py) without building its Python
    objects: rclpy converts a message object field by field when it publishes it, which
    for ~60 KeyValues is most of a status's cost, in the executor thread, holding the
    interpreter lock the serial reader needs. ``statuses``: (name, hardware_id, level,
    message, values) each (level an int or DIAG_OK / DIAG_WARN / DIAG_ERROR), values
    formatted as :func:`diag_status` does. Publish with
    ``publisher.publish(bytes)``."""
    parts = [b'\x00\x01\x00\x00', _I_I.pack(*divmod(int(stamp_ns), 1_000_000_000))]
    pos = _cdr_strings(parts, 8, (frame_id,))      # pos: offset in the body (after 4 bytes)
    parts.append(_PAD[-pos % 4] + _U32.pack(len(statuses)))
    pos += -pos % 4 + 4
    for name, hardware_id, level, message, values in statuses:
        parts.append(bytes([level[0] if isinstance(level, bytes) else int(level) & 0xFF]))
        pos = _cdr_strings(parts, pos + 1, (name, message, hardware_id))
        parts.append(_PAD[-pos % 4] + _U32.pack(len(values)))
        pos += -pos % 4 + 4
        flat = []
        for k, v in values.items():
            flat.append(str(k))
            flat.append(_fmt(v))
        pos = _cdr_strings(parts, pos, flat)
    return b''.join(parts)


_I_I = struct.Struct('<iI')
_U32 = struct.Struct('<I')
_PAD = (b'', b'\x00', b'\x00\x00', b'\x00\x00\x00')


def _cdr_strings(parts: list, pos: int, texts) -> int:
    """Append CDR strings (4-aligned length with the NUL, UTF-8, NUL) at body offset pos;
    returns the offset after them."""
    pack = _U32.pack
    for text in texts:
        b = text.encode('utf-8')
        pad = -pos % 4
        n = len(b) + 1
        parts.append(_PAD[pad] + pack(n) + b + b'\x00')
        pos += pad + 4 + n
    return pos


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f'{v:.3f}'
    if isinstance(v, bool):
        return 'true' if v else 'false'
    return str(v)


_FRAME_PREFIX = re.compile(r'^(?:[A-Za-z0-9_]+/)*[A-Za-z0-9_]*$')


def declare_frame_prefix(node: Node) -> str:
    """The ``frame_prefix`` parameter (e.g. ``left/``), put in front of every frame id the
    node publishes, so that two hands run side by side (REP 105 frames in one tf tree);
    checked like every start-up parameter (one line naming the rule)."""
    prefix = declare(node, 'frame_prefix', '', 'Prefix of every frame id published (e.g. '
                     'left/ for a second hand; the same for every node of one hand)',
                     read_only=True)
    if not _FRAME_PREFIX.match(prefix):
        raise StartupError(f'{node.get_name()}: parameter \'frame_prefix\' = {prefix!r}: '
                           'expected letters, digits, _ and / (not leading, not doubled), '
                           'e.g. left/')
    return prefix
