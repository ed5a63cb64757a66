"""Motions of the virtual hand: joint-angle and forearm (WCS) trajectories on one clock.

A :class:`Motion` holds three :class:`~handtrack_ros.sim.trajectory.Track` objects:

* ``fingers`` (23): all joint angles in DOF_NAMES order (the wrist entries stay zero);
* ``wrist`` (2): wrist flexion and deviation, added to the wrist entries;
* ``wcs`` (6): WCS origin (wrist centre) in ENU, m, and yaw, pitch, roll in rad with
  ``G_q_WCS = qz(yaw) qx(pitch) qy(roll) q_flat``; ``q_flat`` is the WCS of a hand lying
  flat, palm down, fingers pointing north (left: x up, y north, z west; right: x down,
  y south, z west -- the ISB frames of Section 2.2.2). So yaw turns the forearm about the
  vertical, pitch raises the fingers, roll pro-/supinates about the north axis.
  ``Motion.tilt`` adds a constant pitch and roll (a hand resting tilted, not flat).

:class:`MotionBuilder` appends pieces to the three tracks with a common clock and limits
every transition so that no joint (and no forearm angle) turns faster than ``max_rate``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.model import DOF_NAMES
from ..core.quaternion import qfrom_matrix, qmul, qx, qy, qz
from ..core.session import Annotation
from .hand import DOF, ContactTarget, GraspFamily, VirtualHand
from .trajectory import Track, TrackError

__all__ = ['Motion', 'MotionBuilder', 'flat_quat', 'WRIST_DOF', 'MAX_RATE']

WRIST_DOF = (DOF['wrist_flexion'], DOF['wrist_deviation'])
MAX_RATE = 1.6            # rad/s, design limit for every joint and forearm angle (< 2 rad/s)
MIN_MOVE = 1.0            # s, shortest transition (keeps content below ~2 Hz)


def flat_quat(side: str) -> np.ndarray:
    """Orientation of the WCS (relative to ENU) for a flat hand pointing north."""
    if side == 'left':
        m = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    else:
        m = np.array([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]])
    return qfrom_matrix(m)


@dataclass
class Motion:
    name: str
    side: str
    fingers: Track
    wrist: Track
    wcs: Track
    initial_pose: tuple[float, float]
    annotations: list[Annotation] = field(default_factory=list)
    description: str = ''
    sync_event: float | None = None          # time of the characteristic sync motion
    extra: dict = field(default_factory=dict)   # protocol facts for the session meta
    # rad, (pitch, roll) added to the forearm's throughout: a hand (and forearm) that
    # rests tilted instead of flat (``simulate(rest_tilt_deg=...)``)
    tilt: tuple[float, float] = (0.0, 0.0)

    @property
    def duration(self) -> float:
        return max(self.fingers.duration, self.wrist.duration, self.wcs.duration)

    def angles(self, t: np.ndarray) -> np.ndarray:
        """Joint angles (n, 23), rad, DOF_NAMES order."""
        a = self.fingers(t)
        a[:, list(WRIST_DOF)] += self.wrist(t)
        return a

    def wcs_pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(G_q_WCS (n, 4), WCS origin (n, 3)) in ENU."""
        w = self.wcs(t)
        q = qmul(qmul(qmul(qz(w[:, 3]), qx(w[:, 4] + self.tilt[0])), qy(w[:, 5] + self.tilt[1])),
                 flat_quat(self.side))
        return q, w[:, :3].copy()


class MotionBuilder:
    """Builds a :class:`Motion` forward in time on a common clock."""

    def __init__(self, hand: VirtualHand, wcs0, max_rate: float = MAX_RATE,
                 max_speed: float = 0.6) -> None:
        self.hand = hand
        start = hand.initial_angles() + hand.initial_deviation     # the held initial pose
        self.wrist = Track(start[list(WRIST_DOF)].copy())
        start[list(WRIST_DOF)] = 0.0
        self.fingers = Track(start)
        self.wcs = Track(np.asarray(wcs0, dtype=float))
        self.max_rate = max_rate
        self.max_speed = max_speed
        self.annotations: list[Annotation] = []

    @property
    def now(self) -> float:
        return max(self.fingers.t, self.wrist.t, self.wcs.t)

    def sync(self) -> float:
        t = self.now
        for tr in (self.fingers, self.wrist, self.wcs):
            tr.hold_until(t)
        return t

    def hold(self, duration: float) -> float:
        t = self.sync() + duration
        for tr in (self.fingers, self.wrist, self.wcs):
            tr.hold_until(t)
        return t

    def _dur(self, delta: np.ndarray, duration: float, limit: np.ndarray | float) -> float:
        need = 1.875 * np.max(np.abs(delta) / limit) if np.size(delta) else 0.0
        return float(max(duration, need, MIN_MOVE))

    # ---------------------------------------------------------------- pieces
    def fingers_to(self, target: np.ndarray, duration: float) -> float:
        target = np.asarray(target, dtype=float).copy()
        target[list(WRIST_DOF)] = 0.0
        d = self._dur(target - self.fingers.value, duration, self.max_rate)
        self.fingers.move(target, d)
        return d

    def fingers_path(self, family: GraspFamily, s0: float, s1: float, duration: float) -> float:
        """Follow a grasp family from phase s0 to s1 (the contact distances hold)."""
        grid = np.linspace(min(s0, s1), max(s0, s1), 101)
        vals = family(grid)
        vals[:, list(WRIST_DOF)] = 0.0
        dads = np.max(np.abs(np.diff(vals, axis=0)), axis=0) / max(grid[1] - grid[0], 1e-12)
        span = abs(s1 - s0)
        d = float(max(duration, 1.875 * span * np.max(dads) / self.max_rate, MIN_MOVE))

        def fn(s, _a=s0, _b=s1):
            v = family(_a + (_b - _a) * s)
            v[..., list(WRIST_DOF)] = 0.0
            return v
        self.fingers.path(fn, d)
        return d

    def wrist_to(self, flexion: float, deviation: float, duration: float) -> float:
        target = np.array([flexion, deviation])
        d = self._dur(target - self.wrist.value, duration, self.max_rate)
        self.wrist.move(target, d)
        return d

    def wcs_to(self, target, duration: float) -> float:
        target = np.asarray(target, dtype=float)
        delta = target - self.wcs.value
        lim = np.array([self.max_speed] * 3 + [self.max_rate] * 3)
        d = self._dur(delta, duration, lim)
        self.wcs.move(target, d)
        return d

    def tremor(self, t0: float, t1: float, rng: np.random.Generator,
               freq: float | None = None, amp_deg: float = 1.0) -> dict:
        """Rest tremor (4-6 Hz) of the wrist and fingers on [t0, t1]."""
        f = float(rng.uniform(4.0, 6.0)) if freq is None else float(freq)
        amp_w = np.array([amp_deg, 0.4 * amp_deg]) * np.pi / 180.0
        self.wrist.oscillation(t0, t1, amp_w, f, rng.uniform(0, 2 * np.pi, 2))
        amp_f = np.zeros(len(DOF_NAMES))
        for n in DOF_NAMES:
            if n.endswith(('mcp_flexion', 'pip_flexion')) or n == 'f1_cmc_abduction':
                amp_f[DOF[n]] = 0.6 * amp_deg * np.pi / 180.0
        self.fingers.oscillation(t0, t1, amp_f, f, rng.uniform(0, 2 * np.pi, len(DOF_NAMES)))
        return {'t_start': t0, 't_end': t1, 'frequency_hz': f, 'wrist_amplitude_deg': amp_deg}

    def annotate(self, kind: str, targets: list[ContactTarget], t0: float, t1: float) -> None:
        for tg in targets:
            self.annotations.append(Annotation(kind, tg.point_a, tg.point_b, tg.distance,
                                               float(t0), float(t1)))

    def build(self, name: str, side: str, initial_pose: tuple[float, float],
              description: str = '', sync_event: float | None = None) -> Motion:
        self.sync()
        if initial_pose[1] - initial_pose[0] < 3.0 - 1e-9:
            raise TrackError('the initial pose must last at least 3 s (Section 2.4.2)')
        return Motion(name, side, self.fingers, self.wrist, self.wcs, initial_pose,
                      list(self.annotations), description, sync_event)
