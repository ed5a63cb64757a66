"""The supervisor in every node's hot path: a failing frame never stops the stream.

Each callback and per-frame step of a node runs through a *guard*
(:meth:`Supervisor.guard`): a ``try`` around the call and nothing else on the good path
(no allocation, no clock read). An exception in one call is

- logged once per kind (stage and exception type) with its traceback, then counted, with
  a throttled log line (every ``LOG_EVERY_S``) that gives the count;
- counted per stage and reported in ``/diagnostics`` (status ``<node>: supervisor``) at
  ERROR for ``ERROR_HOLD_S`` after the last one, with the count, the last exception's type,
  message, stage and time;
- and the next call (frame) is processed: the faulty frame publishes nothing (its
  outputs are absent, never flagged valid).

A node that cannot go on stops: a stage that fails on every call for
``supervisor.fail_exit_after`` seconds (and at least ``FAIL_EXIT_MIN_CALLS`` calls in a
row, so that one slow failure is not a run), or a worker thread that ends when it should
not (:meth:`Supervisor.fatal`), sets :attr:`Supervisor.fatal_reason`;
:func:`~handtrack_ros.nodes.runtime.run_node` sees it within one poll interval, logs the
one-line reason at FATAL and exits with :data:`EXIT_FAULT`.

The same status says ``no data for N s`` when the node's input stops advancing
(``progress()`` is polled at each diagnostics period, so the watchdog costs nothing per
frame): WARN after ``supervisor.no_data_warn`` seconds, ERROR after
``supervisor.no_data_error``.

A node with a serial port (``port=True``) also has ``supervisor.port_timeout``: a port
that cannot be opened (or reopened after it was lost) for that long stops the node; 0,
the default, retries for ever (a USB adapter may be plugged in later).
"""
from __future__ import annotations

from datetime import datetime, timezone
import time
import traceback
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from .runtime import (declare, declare_process_tuning, diag_array, DIAG_ERROR, diag_hardware_id,
                      diag_name, DIAG_OK, diag_status, DIAG_WARN, EXIT_FAULT)

__all__ = ['Supervisor', 'EXIT_FAULT', 'ERROR_HOLD_S', 'FAIL_EXIT_MIN_CALLS']

ERROR_HOLD_S = 10.0         # the status stays ERROR this long after the last exception
LOG_EVERY_S = 5.0           # throttled log of a repeating exception kind
FAIL_EXIT_MIN_CALLS = 20    # a run of failures shorter than this never stops the node


class Supervisor:
    """Guards of one node, its ``<node>: supervisor`` diagnostics and its stop request.

    ``progress``: a counter of the node's input (frames decoded, messages received);
    by default the number of calls of the guards made with ``data=True``."""

    def __init__(self, node: Node, period: float = 1.0,
                 progress: Callable[[], int] | None = None, what: str = 'data',
                 port: bool = False) -> None:
        self.node = node
        self.log = node.get_logger()
        self.what = what
        self.no_data_warn = declare(node, 'supervisor.no_data_warn', 1.0, 'Diagnostics warn '
                                    'when no input arrived for this long, s', read_only=True,
                                    lo=0.05, hi=3600.0)
        self.no_data_error = declare(node, 'supervisor.no_data_error', 5.0, 'Diagnostics '
                                     'report ERROR when no input arrived for this long, s',
                                     read_only=True, lo=0.05, hi=3600.0)
        self.fail_exit_after = declare(node, 'supervisor.fail_exit_after', 5.0, 'A stage '
                                       'failing on every call for this long stops the node '
                                       '(exit code 2), s', read_only=True, lo=0.1, hi=3600.0)
        # a node with a serial port: how long the port may stay unopenable
        self.port_timeout = declare(node, 'supervisor.port_timeout', 0.0, 'A port that '
                                    'cannot be (re)opened for this long stops the node '
                                    '(exit code 2), s; 0: retry for ever', read_only=True,
                                    lo=0.0, hi=1e6) if port else 0.0
        # process.* (garbage collector, scheduling): applied by run_node, reported here
        self.process = declare_process_tuning(node)
        self.inputs = 0                       # calls of the data guards
        self.progress = progress or (lambda: self.inputs)
        self.stages: list[str] = []
        self.errors: list[int] = []           # per stage
        self.streak: list[int] = []           # consecutive failures per stage (0: healthy)
        self._streak_t0: list[float] = []
        self.total = 0
        self.last_kind = ''
        self.last_text = 'none'
        self.last_stage = 'none'
        self.last_mono = -1.0
        self.last_wall = 'none'
        self._seen: dict[tuple[str, str], list] = {}   # kind -> [count, last log time]
        self.fatal_reason: str | None = None
        self._t_progress = time.monotonic()
        self._last_progress: int | None = None
        self.pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.timer = node.create_timer(period, self.guard(self.publish, 'diagnostics'))

    # ------------------------------------------------------------ guards
    def stage_index(self, stage: str) -> int:
        """The index of ``stage`` in the counters (created on first use)."""
        return self._stage(stage)

    def _stage(self, stage: str) -> int:
        if stage in self.stages:
            return self.stages.index(stage)
        self.stages.append(stage)
        self.errors.append(0)
        self.streak.append(0)
        self._streak_t0.append(0.0)
        return len(self.stages) - 1

    def guard(self, fn: Callable, stage: str, data: bool = False) -> Callable:
        """``fn`` wrapped: an exception is recorded (:meth:`record`) and the call returns
        None; ``data``: the call counts as input for the no-data watchdog."""
        k = self._stage(stage)
        streak = self.streak
        record = self.record
        if data:
            def guarded(*args):
                self.inputs += 1
                try:
                    r = fn(*args)
                except Exception as exc:          # noqa: B902 - the supervisor's purpose
                    record(k, exc)
                    return None
                if streak[k]:
                    streak[k] = 0
                return r
        else:
            def guarded(*args):
                try:
                    r = fn(*args)
                except Exception as exc:          # noqa: B902 - the supervisor's purpose
                    record(k, exc)
                    return None
                if streak[k]:
                    streak[k] = 0
                return r
        guarded.__wrapped__ = fn
        guarded.__name__ = getattr(fn, '__name__', stage)
        return guarded

    def record(self, k: int, exc: BaseException) -> None:
        """An exception of stage ``k``: count, log (once per kind, then throttled), and
        stop the node if the stage has failed on every call for too long."""
        if not self.node.context.ok():
            return                                # shutting down: not a fault
        now = time.monotonic()
        stage = self.stages[k]
        self.errors[k] += 1
        self.total += 1
        if self.streak[k] == 0:
            self._streak_t0[k] = now
        self.streak[k] += 1
        kind = type(exc).__name__
        self.last_kind = kind
        self.last_text = f'{kind}: {exc}'
        self.last_stage = stage
        self.last_mono = now
        self.last_wall = datetime.now(timezone.utc).isoformat(timespec='milliseconds')
        seen = self._seen.get((stage, kind))
        if seen is None:
            self._seen[(stage, kind)] = [1, now]
            tb = ''.join(traceback.format_exception(type(exc), exc, exc.__traceback__))
            self.log.error(f'{stage}: {self.last_text}; this call (frame) is dropped and '
                           f'the node goes on (traceback logged once per kind; counted in '
                           f'/diagnostics)\n{tb}')
        else:
            seen[0] += 1
            if now - seen[1] >= LOG_EVERY_S:
                seen[1] = now
                self.log.error(f'{stage}: {self.last_text} ({seen[0]} times so far)')
        if self.streak[k] >= FAIL_EXIT_MIN_CALLS and \
                now - self._streak_t0[k] >= self.fail_exit_after:
            self.fatal(f'{stage} failed on every call for {now - self._streak_t0[k]:.1f} s '
                       f'({self.streak[k]} calls in a row), last {self.last_text}')

    def fatal(self, reason: str) -> None:
        """Ask the node to stop with :data:`EXIT_FAULT` (the first reason wins)."""
        if self.fatal_reason is None:
            self.fatal_reason = ' '.join(reason.split())      # one line

    # ------------------------------------------------------------ diagnostics
    def data_age(self, now: float) -> float:
        """Seconds since ``progress()`` last advanced (measured at the diagnostics ticks)."""
        p = self.progress()
        if self._last_progress is None:           # first look: silent since start-up
            self._last_progress = p
        elif p != self._last_progress:
            self._last_progress = p
            self._t_progress = now
        return now - self._t_progress

    def status(self, now: float | None = None) -> tuple[int, str, dict]:
        """(level, message, values) of the ``<node>: supervisor`` status at ``now``
        (time.monotonic)."""
        now = time.monotonic() if now is None else now
        age = round(self.data_age(now), 3)          # as reported: level and value agree
        since = round(now - self.last_mono, 3) if self.total else float('inf')
        failing = [s for s, n in zip(self.stages, self.streak) if n]
        values = {'exceptions_total': self.total,
                  'last_exception': self.last_text, 'last_exception_stage': self.last_stage,
                  'last_exception_time': self.last_wall,
                  'last_exception_age_s': since if self.total else 'none',
                  'failing_now': ' '.join(failing) or 'none',
                  'data_age_s': age}
        for s, n in zip(self.stages, self.errors):
            values[f'exceptions.{s}'] = n
        values.update(self.process.values())
        level, text = DIAG_OK, 'ok'
        if age >= self.no_data_warn:
            level = DIAG_ERROR if age >= self.no_data_error else DIAG_WARN
            text = f'no {self.what} for {age:.1f} s'
        if since < ERROR_HOLD_S:
            level = DIAG_ERROR
            err = (f'{self.total} exception{"s" if self.total > 1 else ""}, last '
                   f'{self.last_kind} in {self.last_stage} {since:.1f} s ago')
            text = err if text == 'ok' else f'{err}; {text}'
        elif self.total and text == 'ok':
            text = f'ok ({self.total} exceptions, the last {since:.0f} s ago)'
        return level, text, values

    def publish(self) -> None:
        level, text, values = self.status()
        self.pub.publish(diag_array(self.node, [
            diag_status(diag_name(self.node, 'supervisor'), diag_hardware_id(self.node),
                        level, text, values)]))
