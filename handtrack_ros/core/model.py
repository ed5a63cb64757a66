"""Biomechanical hand model of Section 2.2: segments, joints, frames and lengths.

Segments S (Section 2.2.2) in the fixed order used by every array in this package::

    forearm, hand, F1p, F1m, F1d, F2p, F2m, F2d, ..., F5p, F5m, F5d

For the thumb, ``F1p`` is the metacarpal, ``F1m`` the proximal and ``F1d`` the distal
phalanx (one IMU each, as on the other strips).

Frames follow the ISB recommendation quoted in Section 2.2.2: for the left hand x points
dorsally, y distally along the bone, z = x × y (ulnar); for the right hand x points
palmarly, y proximally, z = x × y (radial). Each segment frame has the orientation of its
IMU and lies at the segment's distal centre of rotation (the fingertip for the distal
phalanges). The hand (palm) frame lies at the MCP joint of F3; the forearm frame lies at
the wrist centre c, where the wrist coordinate system (WCS) also has its origin.

With these frames a positive z-angle is flexion and a positive x-angle is ulnar
deviation/abduction for both hands, and every translation of the right-hand model is the
negative of the left-hand one (the ISB right-hand frame is the left-hand one mirrored),
which is how the right hand is built here.

Values that the paper leaves open and their sources are listed in ``PALM_DEFAULTS`` and in
docs/hand_model.md.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = [
    'SEGMENTS', 'SEG_INDEX', 'FINGERS', 'FINGER_SEGMENTS', 'JOINTS', 'Joint', 'DOF_NAMES',
    'CONTACT_POINTS', 'LENGTH_RATIOS', 'SOFT_TISSUE', 'PALM_DEFAULTS', 'SubjectError',
    'HandModel', 'load_subject', 'read_subject_yaml', 'subject_from_dict',
    'default_subject_path',
]

SEGMENTS: tuple[str, ...] = (
    'forearm', 'hand',
    'F1p', 'F1m', 'F1d', 'F2p', 'F2m', 'F2d', 'F3p', 'F3m', 'F3d',
    'F4p', 'F4m', 'F4d', 'F5p', 'F5m', 'F5d',
)
SEG_INDEX: dict[str, int] = {s: i for i, s in enumerate(SEGMENTS)}
FINGERS: tuple[str, ...] = ('F1', 'F2', 'F3', 'F4', 'F5')
FINGER_SEGMENTS: dict[str, tuple[str, str, str]] = {
    f: (f + 'p', f + 'm', f + 'd') for f in FINGERS
}

# Table 2: functional length ratios (Hamilton et al. F2-F5, Buchholz/Buryanov F1).
LENGTH_RATIOS: dict[str, dict[str, float]] = {
    'F1': {'lp_ld': 0.98},
    'F2': {'lp_lm': 1.86, 'lm_ld': 1.24},
    'F3': {'lp_lm': 1.72, 'lm_ld': 1.36},
    'F4': {'lp_lm': 1.70, 'lm_ld': 1.29},
    'F5': {'lp_lm': 1.91, 'lm_ld': 1.06},
}
# Table 3: soft tissue at the fingertip, metres (Buryanov et al.).
SOFT_TISSUE: dict[str, float] = {
    'F1': 5.67e-3, 'F2': 3.84e-3, 'F3': 3.95e-3, 'F4': 3.95e-3, 'F5': 3.73e-3,
}

# Palm geometry that the paper describes only as "constant ratios and angles" (Fig. 3).
# All offsets are for the LEFT hand in the hand frame (x dorsal, y distal, z ulnar), as
# fractions of the palm length lh (wrist centre to F3 MCP) or palm width (MCP2-MCP5
# breadth). Sources: the thumb angle alpha = 58 deg is the paper's (Fig. 3); the thumb
# metacarpal ratio follows Buchholz et al. 1992 (thumb metacarpal 0.251 hand length vs.
# palm ~0.45 hand length); MCP spacing of a quarter palm width and the proximal stagger of
# the MCP arch (index 5 %, ring 7 %, little 17 % of lh) and the palmar depth of the CMC
# (10 % of lh) are typical adult anthropometry (e.g. Buchholz et al. 1992; Pitarch 2005
# hand model). Every value can be overridden per subject in the YAML (key ``palm``).
PALM_DEFAULTS: dict[str, Any] = {
    'thumb_alpha_deg': 58.0,          # angle at the wrist between wrist->MCP3 and wrist->CMC
    'cmc_distance_ratio': 0.32,       # |wrist->CMC| / lh
    'cmc_palmar_ratio': 0.10,         # palmar depth of CMC / lh
    'thumb_metacarpal_ratio': 0.50,   # thumb metacarpal functional length / lh
    'mcp_spacing_ratio': 0.25,        # lateral MCP spacing / palm width
    'mcp_stagger_ratio': {'F2': 0.05, 'F3': 0.0, 'F4': 0.07, 'F5': 0.17},
}

# Contact points of Fig. 10, in the distal segment frame (left hand): see HandModel.
CONTACT_POINTS: tuple[str, ...] = ('tipl', 'tipr', 'tipt', 'tipb', 'tipd')
CONTACT_SETBACK = 0.01   # tipl/tipr/tipt/tipb lie 1 cm proximal of the skin tip (Fig. 10)

DEG = np.pi / 180.0


@dataclass(frozen=True)
class Joint:
    """A joint between two segments (parent -> child) and its rotational DoF.

    ``axes`` lists which of the intrinsic z-x-y Euler angles (Eqs. (20)-(22)) are degrees
    of freedom; the others are discarded by the joint constraints (Section 2.4.3).
    ``limits`` are (low, high) in rad per kept axis, or None when not clamped.
    """
    name: str
    parent: str
    child: str
    axes: tuple[str, ...]
    limits: dict[str, tuple[float, float]] = field(default_factory=dict)

    @property
    def kind(self) -> str:
        return {1: 'hinge', 2: '2dof', 3: '3dof'}[len(self.axes)]


def _build_joints() -> tuple[Joint, ...]:
    joints = [Joint('wrist', 'forearm', 'hand', ('z', 'x'))]
    joints += [
        Joint('F1_cmc', 'hand', 'F1p', ('z', 'x', 'y')),
        Joint('F1_mcp', 'F1p', 'F1m', ('z',)),
        Joint('F1_ip', 'F1m', 'F1d', ('z',), {'z': (-20 * DEG, 100 * DEG)}),
    ]
    for f in FINGERS[1:]:
        p, m, d = FINGER_SEGMENTS[f]
        joints += [
            Joint(f + '_mcp', 'hand', p, ('z', 'x')),
            Joint(f + '_pip', p, m, ('z',), {'z': (-20 * DEG, 120 * DEG)}),
            Joint(f + '_dip', m, d, ('z',), {'z': (-20 * DEG, 100 * DEG)}),
        ]
    return tuple(joints)


JOINTS: tuple[Joint, ...] = _build_joints()
_AXIS_WORD = {'z': 'flexion', 'x': 'abduction', 'y': 'rotation'}
_WRIST_WORD = {'z': 'flexion', 'x': 'deviation'}
# The 23 rotational DoF (Section 2.2), in JointState order: joint by joint, axes z, x, y.
DOF_NAMES: tuple[str, ...] = tuple(
    (j.name.lower() + '_' + (_WRIST_WORD if j.name == 'wrist' else _AXIS_WORD)[a])
    for j in JOINTS for a in j.axes
)
assert len(DOF_NAMES) == 23


class SubjectError(ValueError):
    """A subject description is incomplete or has a key the model does not know."""


_SUBJECT_KEYS = {
    'id': False, 'side': True, 'palm_length': True, 'palm_width': True,
    'finger_length': True, 'finger_width': True, 'finger_thickness': True,
    'palm': False, 'thumb_initial_pose_deg': False, 'imu': False, 'notes': False,
}
_PER_FINGER = ('finger_length', 'finger_width', 'finger_thickness')
_IMU_KEYS = {'dorsal_height': False}


def _check_keys(d: Mapping[str, Any], allowed: Mapping[str, bool], where: str) -> None:
    if not isinstance(d, Mapping):
        raise SubjectError(f'{where}: expected a mapping, got {type(d).__name__}')
    for k in d:
        if k not in allowed:
            raise SubjectError(f'{where}: unknown key {k!r} (known: {", ".join(sorted(allowed))})')
    for k, required in allowed.items():
        if required and k not in d:
            raise SubjectError(f'{where}: missing key {k!r}')


def _positive(value: Any, where: str, lo: float = 1e-3, hi: float = 0.5) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise SubjectError(f'{where}: expected a length in metres, got {value!r}') from None
    if not np.isfinite(v) or not (lo <= v <= hi):
        raise SubjectError(f'{where}: {v!r} m is outside the plausible range [{lo}, {hi}] m')
    return v


@dataclass
class HandModel:
    """Geometry of one subject's hand: functional lengths, joint centres, contact points.

    All vectors are in metres, in the frame of the segment named, for this model's side.
    """
    side: str
    subject_id: str
    palm_length: float
    palm_width: float
    finger_length: dict[str, float]
    finger_width: dict[str, float]
    finger_thickness: dict[str, float]
    palm: dict[str, Any]
    thumb_initial_pose: np.ndarray   # CMC Euler angles (z, x, y) in rad in the initial pose
    dorsal_height: dict[str, float]
    lengths: dict[str, float] = field(init=False)      # functional length per segment
    base_offset: dict[str, np.ndarray] = field(init=False)   # MCP/CMC centre in hand frame
    contact: dict[str, dict[str, np.ndarray]] = field(init=False)
    imu_offset: dict[str, np.ndarray] = field(init=False)    # IMU position in segment frame

    def __post_init__(self) -> None:
        if self.side not in ('left', 'right'):
            raise SubjectError(f'side: expected "left" or "right", got {self.side!r}')
        s = 1.0 if self.side == 'left' else -1.0
        self.sign = s
        lh = self.palm_length
        lengths: dict[str, float] = {'forearm': 0.0, 'hand': lh}
        for f in FINGERS:
            net = self.finger_length[f] - SOFT_TISSUE[f]
            p, m, d = FINGER_SEGMENTS[f]
            if f == 'F1':
                ld = net / (1.0 + LENGTH_RATIOS['F1']['lp_ld'])
                lengths[d] = ld
                lengths[m] = net - ld
                lengths[p] = self.palm['thumb_metacarpal_ratio'] * lh
            else:
                r1 = LENGTH_RATIOS[f]['lp_lm']
                r2 = LENGTH_RATIOS[f]['lm_ld']
                ld = net / (1.0 + r2 + r1 * r2)
                lengths[d] = ld
                lengths[m] = r2 * ld
                lengths[p] = r1 * r2 * ld
        self.lengths = lengths
        w = self.palm_width
        spacing = self.palm['mcp_spacing_ratio'] * w
        stagger = self.palm['mcp_stagger_ratio']
        base = {}
        for k, f in enumerate(FINGERS[1:]):
            # F2 radial (z < 0 on the left hand), F5 ulnar.
            base[f] = np.array([0.0, -stagger[f] * lh, (k - 1) * spacing])
        alpha = self.palm['thumb_alpha_deg'] * DEG
        dc = self.palm['cmc_distance_ratio'] * lh
        base['F1'] = np.array([-self.palm['cmc_palmar_ratio'] * lh,
                               -lh + dc * np.cos(alpha), -dc * np.sin(alpha)])
        self.base_offset = {f: s * v for f, v in base.items()}
        contact = {}
        for f in FINGERS:
            tissue = SOFT_TISSUE[f]
            back = tissue - CONTACT_SETBACK      # along y from the bone tip, left hand
            hw = 0.5 * self.finger_width[f]
            ht = 0.5 * self.finger_thickness[f]
            pts = {
                'tipl': np.array([0.0, back, hw]),     # ulnar side (left in a dorsal view)
                'tipr': np.array([0.0, back, -hw]),    # radial side
                'tipt': np.array([ht, back, 0.0]),     # dorsal (top)
                'tipb': np.array([-ht, back, 0.0]),    # palmar (bottom)
                'tipd': np.array([0.0, tissue, 0.0]),  # distal skin tip
            }
            contact[f] = {k: s * v for k, v in pts.items()}
        self.contact = contact
        imu = {'forearm': np.array([0.02, -0.08, 0.0]),
               'hand': np.array([self.dorsal_height['hand'], -0.5 * lh, 0.0])}
        for f in FINGERS:
            for seg in FINGER_SEGMENTS[f]:
                imu[seg] = np.array([self.dorsal_height['finger'] + 0.5 *
                                     self.finger_thickness[f], -0.5 * lengths[seg], 0.0])
        self.imu_offset = {k: s * v for k, v in imu.items()}

    # ---------------------------------------------------------------- arrays
    def segment_translation(self, seg: str) -> np.ndarray:
        """Translation from the proximal joint centre to this segment's frame origin,
        in the segment frame (the constant ``Q_t`` of Eqs. (23)-(24))."""
        return np.array([0.0, self.sign * self.lengths[seg], 0.0])

    def contact_array(self) -> np.ndarray:
        """Contact points (5 fingers, 5 points, 3) in the distal segment frames."""
        return np.array([[self.contact[f][c] for c in CONTACT_POINTS] for f in FINGERS])

    def imu_offset_array(self) -> np.ndarray:
        return np.array([self.imu_offset[s] for s in SEGMENTS])

    def thumb_initial_quat(self) -> np.ndarray:
        """Orientation of the thumb segments relative to the hand in the initial pose."""
        from .constraints import quat_from_euler_zxy
        z, x, y = self.thumb_initial_pose
        return quat_from_euler_zxy(np.array(z), np.array(x), np.array(y))

    def initial_pose_relative(self) -> np.ndarray:
        """(17, 4) orientation of each segment relative to the hand in the initial pose:
        fingers straight, thumb straight at its known CMC angles (Section 2.4.2)."""
        q = np.zeros((len(SEGMENTS), 4))
        q[:, 0] = 1.0
        qt = self.thumb_initial_quat()
        for seg in FINGER_SEGMENTS['F1']:
            q[SEG_INDEX[seg]] = qt
        return q

    def to_dict(self) -> dict[str, Any]:
        return {
            'id': self.subject_id, 'side': self.side, 'palm_length': self.palm_length,
            'palm_width': self.palm_width, 'finger_length': dict(self.finger_length),
            'finger_width': dict(self.finger_width),
            'finger_thickness': dict(self.finger_thickness),
            'palm': {k: (dict(v) if isinstance(v, dict) else v) for k, v in self.palm.items()},
            'thumb_initial_pose_deg': [float(v / DEG) for v in self.thumb_initial_pose],
            'imu': {'dorsal_height': dict(self.dorsal_height)},
        }


def subject_from_dict(d: Mapping[str, Any], where: str = 'subject') -> HandModel:
    """Build a :class:`HandModel` from a mapping; every wrong or missing key is a
    :class:`SubjectError` that names it."""
    if 'subject' in d and len(d) == 1:
        d = d['subject']
        where = where + '.subject'
    _check_keys(d, _SUBJECT_KEYS, where)
    per: dict[str, dict[str, float]] = {}
    for key in _PER_FINGER:
        m = d[key]
        _check_keys(m, {f: True for f in FINGERS}, f'{where}.{key}')
        hi = 0.15 if key == 'finger_length' else 0.04
        per[key] = {f: _positive(m[f], f'{where}.{key}.{f}', 1e-3, hi) for f in FINGERS}
        if key == 'finger_length':
            for f in FINGERS:
                if per[key][f] <= SOFT_TISSUE[f] + 0.01:
                    raise SubjectError(f'{where}.{key}.{f}: {per[key][f]} m is shorter than '
                                       'the fingertip soft tissue plus 1 cm')
    palm = {k: (dict(v) if isinstance(v, dict) else v) for k, v in PALM_DEFAULTS.items()}
    if 'palm' in d and d['palm'] is not None:
        _check_keys(d['palm'], {k: False for k in PALM_DEFAULTS}, f'{where}.palm')
        for k, v in d['palm'].items():
            if k == 'mcp_stagger_ratio':
                _check_keys(v, {f: False for f in FINGERS[1:]}, f'{where}.palm.{k}')
                palm[k].update({f: float(x) for f, x in v.items()})
            else:
                try:
                    palm[k] = float(v)
                except (TypeError, ValueError):
                    raise SubjectError(f'{where}.palm.{k}: expected a number, got {v!r}') from None
    thumb = d.get('thumb_initial_pose_deg', [0.0, -30.0, 0.0])
    try:
        thumb_arr = np.asarray(thumb, dtype=float) * DEG
    except (TypeError, ValueError):
        raise SubjectError(f'{where}.thumb_initial_pose_deg: expected [z, x, y] in '
                           'degrees') from None
    if thumb_arr.shape != (3,) or not np.all(np.isfinite(thumb_arr)):
        raise SubjectError(f'{where}.thumb_initial_pose_deg: expected [z, x, y] in degrees, '
                           f'got {thumb!r}')
    dh = {'hand': 0.015, 'finger': 0.003}
    if 'imu' in d and d['imu'] is not None:
        _check_keys(d['imu'], _IMU_KEYS, f'{where}.imu')
        if 'dorsal_height' in d['imu']:
            _check_keys(d['imu']['dorsal_height'], {'hand': False, 'finger': False},
                        f'{where}.imu.dorsal_height')
            dh.update({k: float(v) for k, v in d['imu']['dorsal_height'].items()})
    return HandModel(
        side=str(d['side']), subject_id=str(d.get('id', 'subject')),
        palm_length=_positive(d['palm_length'], f'{where}.palm_length', 0.03, 0.2),
        palm_width=_positive(d['palm_width'], f'{where}.palm_width', 0.03, 0.2),
        finger_length=per['finger_length'], finger_width=per['finger_width'],
        finger_thickness=per['finger_thickness'], palm=palm,
        thumb_initial_pose=thumb_arr, dorsal_height=dh,
    )


def default_subject_path() -> Path:
    """The embedded default subject (config/subject_default.yaml)."""
    here = Path(__file__).resolve().parents[2] / 'config' / 'subject_default.yaml'
    if here.exists():
        return here
    try:  # installed: share/handtrack_ros/config
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('handtrack_ros'))
        return share / 'config' / 'subject_default.yaml'
    except (ImportError, LookupError, ValueError, OSError):   # no ament index here
        return here


def read_subject_yaml(path: str | Path) -> dict[str, Any]:
    """The mapping of a subject YAML file; SubjectError when missing or not a mapping."""
    import yaml
    p = Path(path)
    try:
        with open(p, encoding='utf-8') as fh:
            d = yaml.safe_load(fh)
    except FileNotFoundError:
        raise SubjectError(f'subject file not found: {p}') from None
    except yaml.YAMLError as exc:
        raise SubjectError(f'{p}: not valid YAML ({exc})') from None
    if not isinstance(d, dict):
        raise SubjectError(f'{p}: expected a mapping at the top level')
    return d


def load_subject(path: str | Path | None = None, side: str | None = None) -> HandModel:
    """Load a subject YAML; ``side`` overrides the side given in the file."""
    p = Path(path) if path is not None else default_subject_path()
    d = read_subject_yaml(p)
    if side is not None:
        d = dict(d.get('subject', d))
        d['side'] = side
    return subject_from_dict(d, where=str(p))
