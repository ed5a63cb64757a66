"""The virtual hand: joint angles -> segment poses, contact points, and grasp inverse
kinematics (contact distances of Table 5 held exactly).

Joint angles are the 23 DoF of :data:`handtrack_ros.core.model.DOF_NAMES` (intrinsic
z-x-y Euler angles per joint, Eqs. (20)-(22); axes that are no DoF of a joint are zero),
turned into relative orientations with :func:`quat_from_euler_zxy` and chained by
:class:`handtrack_ros.core.kinematics.Kinematics`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import least_squares

from ..core.constraints import JointConstraintTable, quat_from_euler_zxy
from ..core.kinematics import Kinematics, contact_index
from ..core.model import DOF_NAMES, JOINTS, HandModel

__all__ = ['DOF', 'VirtualHand', 'ContactTarget', 'GraspFamily', 'IkError', 'DOF_BOUNDS']

DOF: dict[str, int] = {n: i for i, n in enumerate(DOF_NAMES)}
_TABLE = JointConstraintTable()
DEG = np.pi / 180.0


def _bounds() -> tuple[np.ndarray, np.ndarray]:
    """Physiological ranges used by the IK (rad); generous, from hand ROM literature."""
    lo = np.full(len(DOF_NAMES), -0.5)
    hi = np.full(len(DOF_NAMES), 0.5)
    for name, i in DOF.items():
        if name.startswith('wrist'):
            lo[i], hi[i] = (-70 * DEG, 70 * DEG) if 'flexion' in name else (-20 * DEG, 30 * DEG)
        elif name.startswith('f1_cmc'):
            lo[i], hi[i] = -60 * DEG, 60 * DEG
        elif name.endswith('mcp_flexion'):
            lo[i], hi[i] = -20 * DEG, 90 * DEG
        elif name.endswith('mcp_abduction'):
            lo[i], hi[i] = -25 * DEG, 25 * DEG
        elif name.endswith('pip_flexion'):
            lo[i], hi[i] = 0.0, 110 * DEG
        elif name.endswith(('dip_flexion', 'ip_flexion')):
            lo[i], hi[i] = -10 * DEG, 90 * DEG
    return lo, hi


DOF_BOUNDS = _bounds()


class IkError(RuntimeError):
    """The grasp inverse kinematics could not reach the contact distances."""


@dataclass(frozen=True)
class ContactTarget:
    """Two contact points ('F1.tipb') that must be ``distance`` metres apart."""
    point_a: str
    point_b: str
    distance: float


class VirtualHand:
    """Forward kinematics of the virtual hand in joint-angle space."""

    def __init__(self, model: HandModel, initial_deviation: np.ndarray | None = None) -> None:
        self.model = model
        self.kin = Kinematics(model)
        # how far the subject's initial pose is from the nominal one (23,) rad: a motion
        # starts (and holds its initial pose) at initial_angles() + initial_deviation
        self.initial_deviation = (np.zeros(len(DOF_NAMES)) if initial_deviation is None
                                  else np.asarray(initial_deviation, dtype=float))

    # ---------------------------------------------------------------- poses
    def initial_angles(self) -> np.ndarray:
        """Joint angles (23,) of the initial pose: fingers straight, thumb at its known
        CMC angles, wrist neutral (Section 2.4.2)."""
        a = np.zeros(len(DOF_NAMES))
        z, x, y = self.model.thumb_initial_pose
        a[DOF['f1_cmc_flexion']] = z
        a[DOF['f1_cmc_abduction']] = x
        a[DOF['f1_cmc_rotation']] = y
        return a

    @staticmethod
    def relative(angles: np.ndarray) -> np.ndarray:
        """Relative orientations (..., 16, 4) of the joints from angles (..., 23)."""
        angles = np.asarray(angles, dtype=float)
        e = np.zeros(angles.shape[:-1] + (len(JOINTS) * 3,))
        e[..., _TABLE.dof_index] = angles
        e = e.reshape(angles.shape[:-1] + (len(JOINTS), 3))
        return quat_from_euler_zxy(e[..., 0], e[..., 1], e[..., 2])

    def poses(self, angles: np.ndarray) -> np.ndarray:
        """Segment poses in the WCS (..., 17, 8)."""
        return self.kin.forward(self.relative(angles))

    def contacts(self, angles: np.ndarray) -> np.ndarray:
        return self.kin.contacts(self.poses(angles))

    def distance(self, angles: np.ndarray, a: str, b: str) -> np.ndarray:
        c = self.contacts(angles)
        fa, ca = contact_index(a)
        fb, cb = contact_index(b)
        return np.linalg.norm(c[..., fa, ca, :] - c[..., fb, cb, :], axis=-1)

    # ---------------------------------------------------------------- inverse kinematics
    def solve(self, pref: np.ndarray, free: list[str], targets: list[ContactTarget],
              x0: np.ndarray | None = None, sigma: float = 0.5,
              tol: float = 2e-5) -> np.ndarray:
        """Joint angles near ``pref`` that satisfy the contact distances.

        Only the DoF named in ``free`` change; the others keep their value in ``pref``.
        Least squares on the distance residuals (weight 1e4 per metre) plus a weak pull to
        ``pref`` (``sigma`` rad). Raises :class:`IkError` when a distance misses by more
        than ``tol`` metres.
        """
        pref = np.asarray(pref, dtype=float)
        idx = np.array([DOF[n] for n in free])
        pts = [(contact_index(t.point_a), contact_index(t.point_b), t.distance)
               for t in targets]
        lo, hi = DOF_BOUNDS[0][idx], DOF_BOUNDS[1][idx]
        start = np.clip((x0 if x0 is not None else pref)[idx], lo + 1e-9, hi - 1e-9)

        def full(x):
            a = pref.copy()
            a[idx] = x
            return a

        def resid(x):
            c = self.contacts(full(x))
            r = []
            for (fa, ca), (fb, cb), d in pts:
                v = c[fa, ca] - c[fb, cb]
                # contact (d = 0): the difference vector itself (the norm is not smooth there)
                r.append(1e4 * v if d == 0.0 else [1e4 * (np.linalg.norm(v) - d)])
            return np.concatenate(r + [(x - pref[idx]) / sigma])

        sol = least_squares(resid, start, bounds=(lo, hi), xtol=1e-12, ftol=1e-12,
                            gtol=1e-12, max_nfev=2000)
        a = full(sol.x)
        err = self.contact_errors(a, targets)
        if np.max(np.abs(err)) > tol:
            raise IkError(f'IK missed the contact distances by {np.max(np.abs(err)) * 1e3:.2f} mm'
                          f' ({", ".join(t.point_a + "-" + t.point_b for t in targets)})')
        return a

    def contact_errors(self, angles: np.ndarray, targets: list[ContactTarget]) -> np.ndarray:
        """Distance minus target (..., len(targets)), metres."""
        return np.stack([self.distance(angles, t.point_a, t.point_b) - t.distance
                         for t in targets], axis=-1)


class GraspFamily:
    """A one-parameter family of grasp poses that all keep the contact distances.

    The preferred pose moves linearly from ``pref_a`` (s = 0) to ``pref_b`` (s = 1); at
    ``knots`` values of s the IK is solved (warm-started along s) and the solutions are
    joined by a cubic spline, so ``family(s)`` is smooth in s and keeps the distances to
    well below a millimetre in between (checked on a fine grid at construction).
    """

    def __init__(self, hand: VirtualHand, pref_a: np.ndarray, pref_b: np.ndarray,
                 free: list[str], targets: list[ContactTarget], knots: int = 9,
                 check_tol: float = 2e-4) -> None:
        self.targets = list(targets)
        s = np.linspace(0.0, 1.0, knots)
        sols = []
        x0 = None
        for si in s:
            pref = (1.0 - si) * pref_a + si * pref_b
            a = hand.solve(pref, free, targets, x0=x0)
            sols.append(a)
            x0 = a
        self.knots = np.array(sols)
        self.spline = CubicSpline(s, self.knots, axis=0, bc_type='clamped')
        fine = self(np.linspace(0.0, 1.0, 201))
        err = np.max(np.abs(hand.contact_errors(fine, targets)))
        if err > check_tol:
            raise IkError(f'grasp family leaves the contact distances by {err * 1e3:.2f} mm')
        self.max_error = float(err)

    def __call__(self, s: np.ndarray) -> np.ndarray:
        s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
        out = self.spline(s)
        # exact knot values at the ends (the track checks fn(0) == current value)
        out = np.where((s == 0.0)[..., None], self.knots[0], out)
        return np.where((s == 1.0)[..., None], self.knots[-1], out)

    def reversed(self) -> 'GraspFamily':
        r = object.__new__(GraspFamily)
        r.targets = self.targets
        r.knots = self.knots[::-1].copy()
        r.spline = CubicSpline(np.linspace(0, 1, len(r.knots)), r.knots, axis=0,
                               bc_type='clamped')
        r.max_error = self.max_error
        return r
