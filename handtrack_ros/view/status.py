"""The chain's state as the view shows it, from /diagnostics statuses (ROS-free).

Statuses are taken as (name, {key: value}) pairs; the names are those of the nodes'
diagnostics (docs/nodes.md), ``<node fqn>: <what>``, matched by their suffix so that a
renamed node (``-r __node:=...``) is still understood. With a ``namespace`` only the
statuses of nodes in that namespace are used (a second hand's are left out); a name
without a namespace (not starting with ``/``) is used whatever the namespace.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import time

from ..core.model import FINGERS

__all__ = ['ChainStatus', 'status_namespace']

STRIP_NAMES = ('forearm', 'hand') + FINGERS


def _float(v: str | None) -> float | None:
    try:
        return None if v is None else float(v)
    except ValueError:
        return None


def status_namespace(name: str) -> str | None:
    """The namespace of the node that published a status named ``<node fqn>: <what>``
    (``/left/segment_fusion: gates`` -> ``/left``; ``/imu_driver: ...`` -> ``/``), None
    when the name does not start with a fully qualified node name."""
    node = name.partition(': ')[0]
    if not node.startswith('/'):
        return None
    return node.rsplit('/', 1)[0] or '/'


@dataclass
class ChainStatus:
    """The newest values seen per diagnostics source, with the wall time they came."""
    namespace: str | None = None           # only statuses of this namespace (None: all)
    strips: dict[str, str] = field(default_factory=dict)
    strips_source: str = ''
    rate_hz: float | None = None
    rate_source: str = ''
    method: str | None = None
    state: str | None = None               # segment_fusion / hand_composed: state
    aligned: bool | None = None            # hand_solver / hand_composed: aligned
    initial_pose_stamp: float | None = None
    received: float = 0.0                  # time.monotonic() of the last status used
    _rank: dict[str, tuple[int, float]] = field(default_factory=dict)

    # a better source of one quantity wins; a worse one is used only when the better one
    # has not reported for STALE seconds
    STALE = 3.0

    def _take(self, what: str, rank: int, now: float) -> bool:
        last = self._rank.get(what)
        if last is not None and rank > last[0] and now - last[1] < self.STALE:
            return False
        self._rank[what] = (rank, now)
        return True

    def update(self, name: str, values: dict[str, str], now: float | None = None) -> None:
        """Take one DiagnosticStatus (its name and key/value pairs)."""
        now = time.monotonic() if now is None else now
        if not self.accepts(name):
            return
        used = True
        if name.endswith(': sensor strips'):                       # imu_driver
            if self._take('strips', 0, now):
                self.strips = {s: values.get(s, 'unknown') for s in STRIP_NAMES}
                self.strips_source = name
        elif name.endswith(': serial link'):                       # imu_driver
            self._rate(name, values.get('frame_rate_hz'), 0, now)
        elif name.endswith(': pipeline'):                          # hand_composed
            self._rate(name, values.get('frame_rate_hz'), 0, now)
            self._missing(name, values.get('missing_strips_now'), 1, now)
            self._method(values.get('method'))
            self.state = values.get('state', self.state)
            self._aligned(values.get('aligned'))
        elif name.endswith(': strips'):                            # segment_fusion
            self._missing(name, values.get('missing_strips_now'), 1, now)
        elif name.endswith(': frames'):                            # segment_fusion
            self._rate(name, values.get('frame_rate_hz'), 1, now)
        elif name.endswith(': state'):                             # segment_fusion
            self.state = values.get('state', self.state)
        elif name.endswith(': tracking'):                          # hand_solver
            self._rate(name, values.get('solver_rate_hz'), 2, now)
            self._method(values.get('method'))
            self._aligned(values.get('aligned'))
        else:
            used = False
        if used:
            self.received = now

    def accepts(self, name: str) -> bool:
        """Is a status of this name one of our namespace's (see the module's doc)?"""
        if self.namespace is None:
            return True
        ns = status_namespace(name)
        return ns is None or ns == '/' + self.namespace.strip('/')

    def _rate(self, name: str, v: str | None, rank: int, now: float) -> None:
        r = _float(v)
        if r is not None and self._take('rate', rank, now):
            self.rate_hz = r
            self.rate_source = name

    def _missing(self, name: str, v: str | None, rank: int, now: float) -> None:
        if v is None or not self._take('strips', rank, now):
            return
        missing = set() if v == 'none' else set(v.split())
        self.strips = {s: 'absent' if s in missing else 'present' for s in STRIP_NAMES}
        self.strips_source = name

    def _method(self, v: str | None) -> None:
        if v:
            self.method = v

    def _aligned(self, v: str | None) -> None:
        if v in ('true', 'false'):
            self.aligned = v == 'true'

    def alignment_text(self) -> str:
        """'tracking', 'aligning (hold still in the neutral pose)', 'waiting ...'."""
        if self.state is None and self.aligned is None:
            return 'unknown (no diagnostics yet)'
        parts = []
        if self.state is not None:
            parts.append({'aligning': 'aligning: hold the hand still in the neutral pose',
                          'waiting': 'waiting for data'}.get(self.state, self.state))
        if self.aligned is not None:
            parts.append('aligned' if self.aligned else 'not aligned')
        if self.initial_pose_stamp is not None:
            parts.append(f'initial pose at t={self.initial_pose_stamp:.2f} s')
        return ', '.join(parts)
