"""Simulated recordings of a kinematic chain of IMUs (an arm-like 5-segment chain).

The chain (:func:`arm_chain_truth`): a root segment that moves freely (turns about the
vertical, tilts, translates a few cm), a 3-DoF joint, then three hinges about different
axes (z, x and a diagonal one). Segment frames lie at the proximal joint centre with the
bone along +y. Phases alternate between the root lying flat (the first hinge's axis then
points within ~30 deg of vertical: the hinge constraint sees little) and tilted, and every
``rest_every`` seconds the whole chain is held still for ``rest_duration`` s.

Every motion is a sum of sinusoids (0.03-0.6 Hz; joints within their ranges), warped in
time so that the rests begin and end smoothly; it is evaluated analytically at any time,
so the accelerometers take central differences at 1 ms (as :mod:`.sensors`).

Sensors (:func:`simulate_chain`): each IMU sits at a fixed offset and mounting rotation in
its segment; with ``soft`` the IMU moves relative to the segment (band-limited 0.5-4 Hz,
``soft_mm`` mm and ``soft_deg`` deg RMS per axis while the chain moves, still at rest:
skin, tape, straps). Gyroscopes: mean
rate over each interval + a bias that ramps linearly between two random vectors of norm
``bias_min``..``bias_max`` (0.1-0.5 deg/s, the residual bias of real MEMS gyros) + white
noise; accelerometers: specific force + bias + white noise (densities of :mod:`.sensors`).
The chain description handed to the corrector (:meth:`ChainTruth.chain`) has its axes and
lever arms in the IMU frames of the nominal mounting (a calibrated chain).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.chain import Chain, chain_from_dict
from ..core.quaternion import qconj, qfrom_axis_angle, qmul, qrotate, qx, qy, qz
from .sensors import SensorParams, gyro_from_quats, random_misalignment, specific_force

__all__ = ['ChainSimParams', 'ChainTruth', 'ChainRecording', 'arm_chain_truth',
           'simulate_chain']

DEG = np.pi / 180.0


@dataclass(frozen=True)
class ChainSimParams:
    duration: float = 1200.0        # s
    rate: float = 100.0             # Hz
    seed: int = 0
    soft: bool = False              # soft attachment of the IMUs
    soft_mm: float = 3.0            # mm RMS per axis of the IMU relative to its segment
    soft_deg: float = 2.0           # deg RMS per axis
    bias_min: float = 0.1 * DEG     # rad/s, norm of the gyro bias at either end of the ramp
    bias_max: float = 0.5 * DEG
    rest_every: float = 240.0       # s, the chain is held still this often ...
    rest_duration: float = 20.0     # ... for this long (and at the start for start_rest)
    start_rest: float = 5.0
    mount_deg: tuple[float, float] = (5.0, 30.0)   # IMU mounting rotation in the segment
    # the kind of the last joint (a wrongly declared hinge: the chain says hinge, the
    # joint also abducts by up to this many degrees)
    tip_abduction_deg: float = 0.0


def _smooth(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def _smooth_int(u):
    """Integral of the smoothstep from 0 to u (u in [0, 1]; 0.5 at 1)."""
    u = np.clip(u, 0.0, 1.0)
    return u ** 4 * (2.5 + u * (-3.0 + u))


class _Sines:
    """k channels of n sinusoids each, times (N,) -> (N, k): ``mean + sum_n a sin(2 pi f t
    + phase)``, each channel with the RMS ``rms``."""

    def __init__(self, rng, k: int, n: int, f_lo: float, f_hi: float, rms, mean=0.0):
        self.f = rng.uniform(f_lo, f_hi, (k, n))
        self.ph = rng.uniform(0.0, 2 * np.pi, (k, n))
        a = rng.uniform(0.5, 1.0, (k, n))
        self.a = a * (np.asarray(rms, dtype=float).reshape(-1, 1) * np.sqrt(2.0)
                      / np.sqrt(np.sum(a * a, axis=1, keepdims=True)))
        self.mean = np.broadcast_to(np.asarray(mean, dtype=float), (k,)).copy()

    def __call__(self, t):
        t = np.asarray(t, dtype=float)[..., None, None]
        return self.mean + np.sum(self.a * np.sin(2 * np.pi * self.f * t + self.ph), axis=-1)


@dataclass
class ChainTruth:
    """The true chain and its motion: ``pose(t)`` gives segment orientations (n, S, 4) and
    the positions of the segment origins (n, S, 3); ``imu_pose(t)`` those of the IMUs."""
    p: ChainSimParams
    names: tuple[str, ...]
    parent: tuple[int, ...]
    length: np.ndarray            # (S,) m, bone length (to the child's joint centre)
    kinds: tuple[str, ...]        # per segment: 'root', 'hinge', '3d' (the true joints)
    axes: np.ndarray              # (S, 3) hinge axis in the parent (= child) frame
    imu_pos: np.ndarray           # (S, 3) IMU position in the segment frame
    imu_rot: np.ndarray           # (S, 4) IMU mounting rotation (segment -> IMU)
    rests: np.ndarray             # (R, 2) start and end of each rest

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.p.seed + 1000)
        S = len(self.names)
        self._root_ang = _Sines(rng, 3, 6, 0.01, 0.08, [1.5, 0.0, 0.0])  # yaw wanders
        self._root_tilt = _Sines(rng, 2, 5, 0.05, 0.4, [0.25, 0.25])
        self._root_pos = _Sines(rng, 3, 5, 0.05, 0.5, [0.05, 0.05, 0.03])
        self._phase = _Sines(rng, 1, 3, 0.004, 0.012, [1.0])       # flat <-> tilted
        self._ball = _Sines(rng, 3, 6, 0.05, 0.6, [0.45, 0.3, 0.4])
        self._hinge = _Sines(rng, S, 6, 0.05, 0.6, [0.55] * S, [0.6] * S)
        self._abd = _Sines(rng, 1, 6, 0.1, 0.6, [self.p.tip_abduction_deg * DEG / 1.2])
        self._soft_r = _Sines(rng, 3 * S, 10, 0.5, 4.0, [self.p.soft_deg * DEG] * (3 * S))
        self._soft_t = _Sines(rng, 3 * S, 10, 0.5, 4.0, [self.p.soft_mm * 1e-3] * (3 * S))

    # ------------------------------------------------------------------ time warp
    def warp(self, t: np.ndarray) -> np.ndarray:
        """Motion time: stands still during each rest, with 2 s smooth stops and starts."""
        t = np.asarray(t, dtype=float)
        tau = t.copy()
        tr = 2.0
        for a, b in self.rests:
            d = max(b - a - 2 * tr, 0.0)
            u1 = (t - a) / tr
            u2 = (t - a - tr - d) / tr
            tau = tau - (tr * _smooth_int(u1) + np.clip(t - a - tr, 0.0, d)
                         + tr * (np.clip(u2, 0.0, 1.0) - _smooth_int(u2)))
        return tau

    def speed(self, t: np.ndarray) -> np.ndarray:
        """d warp / dt in [0, 1]: 0 during a rest."""
        t = np.asarray(t, dtype=float)
        v = np.ones(t.shape)
        tr = 2.0
        for a, b in self.rests:
            d = max(b - a - 2 * tr, 0.0)
            v = v - (_smooth((t - a) / tr) - _smooth((t - a - tr - d) / tr))
        return v

    def resting(self, t: np.ndarray) -> np.ndarray:
        """True inside a rest (after its stop, before its start)."""
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape, dtype=bool)
        for a, b in self.rests:
            out |= (t >= a + 2.0) & (t <= b - 2.0)
        return out

    # ------------------------------------------------------------------ poses
    def joint_quats(self, t: np.ndarray) -> np.ndarray:
        """(n, S, 4): the root's orientation in ENU, every other segment's relative to its
        parent."""
        s = self.warp(t)
        n, S = s.shape[0], len(self.names)
        q = np.zeros((n, S, 4))
        ang = self._root_ang(s)
        tilt = self._root_tilt(s)
        flat = _smooth(0.5 + 2.0 * self._phase(s)[:, 0])     # 0: flat, 1: tilted
        pitch = flat * (1.1 + tilt[:, 0]) + (1 - flat) * 0.15 * tilt[:, 0]
        roll = flat * tilt[:, 1] + (1 - flat) * 0.15 * tilt[:, 1]
        q[:, 0] = qmul(qmul(qz(ang[:, 0]), qx(pitch)), qy(roll))
        ball = self._ball(s)
        hinge = self._hinge(s)
        for i in range(1, S):
            if self.kinds[i] == '3d':
                q[:, i] = qmul(qmul(qz(ball[:, 0]), qx(ball[:, 1])), qy(ball[:, 2]))
            else:
                q[:, i] = qfrom_axis_angle(self.axes[i], hinge[:, i])
                if i == S - 1 and self.p.tip_abduction_deg > 0:
                    ab = self.tip_abduction_axis()
                    q[:, i] = qmul(q[:, i], qfrom_axis_angle(ab, self._abd(s)[:, 0]))
        return q

    def pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rel = self.joint_quats(t)
        n, S = rel.shape[:2]
        q = np.zeros_like(rel)
        pos = np.zeros((n, S, 3))
        q[:, 0] = rel[:, 0]
        pos[:, 0] = self._root_pos(self.warp(t))
        for i in range(1, S):
            p = self.parent[i]
            q[:, i] = qmul(q[:, p], rel[:, i])
            pos[:, i] = pos[:, p] + qrotate(q[:, p], np.array([0.0, self.length[p], 0.0]))
        return q, pos

    def imu_pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """IMU orientations and positions in ENU (with the soft attachment's motion)."""
        q, pos = self.pose(t)
        S = q.shape[1]
        off = np.broadcast_to(self.imu_pos, q.shape[:2] + (3,))
        rot = np.broadcast_to(self.imu_rot, q.shape)
        if self.p.soft:
            t = np.asarray(t, dtype=float)
            act = self.speed(t)[:, None, None]        # the tissue is still at rest
            rv = act * self._soft_r(t).reshape(-1, S, 3)
            ang = np.linalg.norm(rv, axis=-1)
            ax = rv / np.maximum(ang, 1e-12)[..., None]
            rot = qmul(qfrom_axis_angle(ax, ang), rot)
            off = off + act * self._soft_t(t).reshape(-1, S, 3)
        return qmul(q, rot), pos + qrotate(q, off)

    # ------------------------------------------------------------------ description
    def tip_abduction_axis(self) -> np.ndarray:
        """The last joint's second axis (child frame; used with ``tip_abduction_deg``)."""
        ab = np.cross(self.axes[-1], [0.0, 1.0, 0.0])
        return ab / np.linalg.norm(ab)

    def chain(self, declare_tip: str = 'hinge') -> Chain:
        """The chain as a calibrated setup would know it: axes and lever arms in the IMU
        frames of the nominal mounting (without the soft attachment's motion). The last
        joint is declared ``declare_tip``: a hinge, or ``2d`` (its hinge axis, then the
        abduction axis of ``tip_abduction_deg``)."""
        segs = []
        for i, name in enumerate(self.names):
            d: dict = {'name': name}
            p = self.parent[i]
            if p >= 0:
                lp = qrotate(qconj(self.imu_rot[p]),
                             np.array([0.0, self.length[p], 0.0]) - self.imu_pos[p])
                lc = qrotate(qconj(self.imu_rot[i]), -self.imu_pos[i])
                j: dict = {'name': f'j{i}_{name}', 'lever_parent': lp.tolist(),
                           'lever_child': lc.tolist()}
                if self.kinds[i] == '3d':
                    j['type'] = '3d'
                else:
                    j['type'] = 'hinge'
                    j['axis_parent'] = qrotate(qconj(self.imu_rot[p]), self.axes[i]).tolist()
                    j['axis_child'] = qrotate(qconj(self.imu_rot[i]), self.axes[i]).tolist()
                    j['constraints'] = ['hinge']
                    if i == len(self.names) - 1 and declare_tip == '2d':
                        j['type'] = '2d'
                        j['axis_child'] = qrotate(qconj(self.imu_rot[i]),
                                                  self.tip_abduction_axis()).tolist()
                        j['constraints'] = ['2d']
                d['parent'] = self.names[p]
                d['joint'] = j
            segs.append(d)
        return chain_from_dict({'name': 'arm5', 'segments': segs})


def arm_chain_truth(p: ChainSimParams | None = None) -> ChainTruth:
    """The arm-like chain: root, 3-DoF joint, hinges about z, x and a diagonal axis."""
    p = p or ChainSimParams()
    rng = np.random.default_rng(p.seed)
    names = ('base', 'upper', 'fore', 'hand', 'tip')
    parent = (-1, 0, 1, 2, 3)
    length = np.array([0.15, 0.30, 0.26, 0.10, 0.06])
    kinds = ('root', '3d', 'hinge', 'hinge', 'hinge')
    axes = np.zeros((5, 3))
    axes[2] = [0.0, 0.0, 1.0]        # vertical when the root lies flat and the ball is near 0
    axes[3] = [1.0, 0.0, 0.0]
    axes[4] = np.array([1.0, 0.3, 1.0]) / np.linalg.norm([1.0, 0.3, 1.0])
    imu_pos = np.array([[0.03, 0.5 * L, 0.0] for L in length])
    imu_rot = random_misalignment(rng, 5, p.mount_deg)
    rests = []
    t = p.start_rest
    rests.append((-10.0, p.start_rest))
    while t + p.rest_every < p.duration - 1.0:
        t += p.rest_every
        rests.append((t, t + p.rest_duration))
    return ChainTruth(p, names, parent, length, kinds, axes, imu_pos, imu_rot,
                      np.array(rests))


@dataclass
class ChainRecording:
    """What the IMUs measured (IMU frames) and the truth (IMU orientations in ENU)."""
    t: np.ndarray          # (N,) s
    gyr: np.ndarray        # (N, S, 3) rad/s
    acc: np.ndarray        # (N, S, 3) m/s^2
    quat: np.ndarray       # (N, S, 4) true IMU orientations
    bias: np.ndarray       # (N, S, 3) true gyro bias
    rest: np.ndarray       # (N,) the chain is held still (truth)
    truth: ChainTruth
    chain: Chain


def simulate_chain(p: ChainSimParams | None = None, sensors: SensorParams | None = None,
                   block: float = 60.0) -> ChainRecording:
    """Sample the chain's IMUs at ``p.rate`` for ``p.duration`` s (see the module doc)."""
    p = p or ChainSimParams()
    sp = sensors or SensorParams()
    truth = arm_chain_truth(p)
    rng = np.random.default_rng(p.seed + 7)
    n = int(round(p.duration * p.rate))
    ts = 1.0 / p.rate
    t = np.arange(n) * ts
    S = len(truth.names)
    gyr = np.zeros((n, S, 3))
    acc = np.zeros((n, S, 3))
    quat = np.zeros((n, S, 4))
    h = min(1e-3, 0.25 * ts)
    step = max(1, int(block * p.rate))
    for a in range(0, n, step):
        b = min(n, a + step)
        tt = t[a:b]
        qe, _ = truth.imu_pose(np.concatenate([[tt[0] - ts], tt]))
        gyr[a:b] = gyro_from_quats(qe, ts)
        quat[a:b] = qe[1:]
        _, pm = truth.imu_pose(tt - h)
        _, p0 = truth.imu_pose(tt)
        _, pp = truth.imu_pose(tt + h)
        acc[a:b] = specific_force(qe[1:], pm, p0, pp, h)

    def rand_bias():
        v = rng.normal(size=(S, 3))
        v /= np.linalg.norm(v, axis=-1, keepdims=True)
        return v * rng.uniform(p.bias_min, p.bias_max, (S, 1))
    b0, b1 = rand_bias(), rand_bias()
    bias = b0 + (b1 - b0) * (t / max(p.duration, ts))[:, None, None]
    gyr += bias + rng.normal(size=gyr.shape) * sp.gyr_noise_density * np.sqrt(p.rate / 2)
    acc += (rng.uniform(-1, 1, (S, 3)) * sp.acc_bias_max
            + rng.normal(size=acc.shape) * sp.acc_noise_density * np.sqrt(p.rate / 2))
    return ChainRecording(t, gyr, acc, quat, bias, truth.resting(t), truth,
                          truth.chain())
