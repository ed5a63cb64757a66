"""A plain description of a kinematic tree for the heading corrector (docs/chain.md).

A chain is a list of segments, each with one IMU, in an order where every parent comes
before its children; every segment but the roots has one joint to its parent:

* ``hinge`` (1 DoF): one axis, fixed in both segments (``axis_parent`` in the parent's
  frame, ``axis_child`` in the child's; the same vector when both are given as ``axis``);
* ``2d`` (2 DoF, e.g. flexion then abduction): the first axis fixed in the parent
  (``axis_parent``), the second in the child (``axis_child``) at a constant angle to the
  first (``axis_angle``, 90 deg for a universal joint): the joint has no axial rotation;
* ``3d`` (3 DoF, a ball joint): no axis; only the joint centre, seen from both IMUs.

``lever_parent`` / ``lever_child`` are the vectors from the parent's / child's IMU to the
joint centre in that segment's frame (m), when known; ``constraints`` lists what the
corrector may use of the joint: ``hinge``, ``2d`` (each for its type only) and ``acc``
(the joint-centre acceleration, which needs both lever arms). By default a hinge uses
``hinge``, a 2D joint ``2d``, a 3D joint ``acc`` when its lever arms are known.

Segment frames are the frames the axes and lever arms are written in; the corrector takes
the IMU orientations and an optional fixed rotation from each IMU to its segment frame.

The hand (:func:`hand_chain`) is one instance: the 17 segments and 16 joints of
:mod:`.model`, with the axes, constraints and lever arms that method M3 uses.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ['ChainError', 'ChainJoint', 'Chain', 'KINDS', 'CONSTRAINTS', 'chain_from_dict',
           'load_chain', 'hand_chain']

KINDS = ('hinge', '2d', '3d')
CONSTRAINTS = ('hinge', '2d', 'acc')
_DEFAULT_USE = {'hinge': ('hinge',), '2d': ('2d',), '3d': ('acc',)}


class ChainError(ValueError):
    """A chain description is inconsistent or has a key the schema does not know."""


def _unit(v: Any, where: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ChainError(f'{where}: expected [x, y, z], got {v!r}') from None
    n = float(np.linalg.norm(a)) if a.shape == (3,) else 0.0
    if a.shape != (3,) or not np.isfinite(a).all() or n < 1e-9:
        raise ChainError(f'{where}: expected a non-zero [x, y, z], got {v!r}')
    return a / n


def _vec(v: Any, where: str, limit: float = 5.0) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ChainError(f'{where}: expected [x, y, z] in metres, got {v!r}') from None
    if a.shape != (3,) or not np.isfinite(a).all() or np.linalg.norm(a) > limit:
        raise ChainError(f'{where}: expected [x, y, z] in metres (|r| <= {limit}), got {v!r}')
    return a


@dataclass(frozen=True)
class ChainJoint:
    """The joint between a segment (``child``) and its ``parent`` (indices into the chain's
    segments); vectors in the segments' frames, see the module docstring."""
    name: str
    parent: int
    child: int
    kind: str
    axis_parent: np.ndarray | None = None
    axis_child: np.ndarray | None = None
    axis_angle: float = np.pi / 2          # rad, 2d: angle between the two axes
    lever_parent: np.ndarray | None = None
    lever_child: np.ndarray | None = None
    use: tuple[str, ...] = ()

    @property
    def dof(self) -> int:
        return KINDS.index(self.kind) + 1


@dataclass(frozen=True)
class Chain:
    """Segments (names, parent index or -1) and one joint per non-root segment."""
    name: str
    segments: tuple[str, ...]
    parent: tuple[int, ...]
    joints: tuple[ChainJoint, ...]
    extra: dict = field(default_factory=dict)

    @property
    def n_segments(self) -> int:
        return len(self.segments)

    def index(self, segment: str) -> int:
        try:
            return self.segments.index(segment)
        except ValueError:
            raise ChainError(f'{self.name}: no segment {segment!r}') from None

    def joint(self, name: str) -> ChainJoint:
        for j in self.joints:
            if j.name == name:
                return j
        raise ChainError(f'{self.name}: no joint {name!r}')

    @property
    def roots(self) -> tuple[int, ...]:
        return tuple(i for i, p in enumerate(self.parent) if p < 0)

    def to_dict(self) -> dict:
        """The YAML mapping of this chain (``chain_from_dict(c.to_dict())`` gives it back)."""
        by_child = {j.child: j for j in self.joints}
        segs = []
        for i, s in enumerate(self.segments):
            d: dict[str, Any] = {'name': s}
            if self.parent[i] >= 0:
                j = by_child[i]
                jd: dict[str, Any] = {'name': j.name, 'type': j.kind}
                for k in ('axis_parent', 'axis_child', 'lever_parent', 'lever_child'):
                    v = getattr(j, k)
                    if v is not None:
                        jd[k] = [float(x) for x in v]
                if j.kind == '2d':
                    jd['axis_angle_deg'] = float(np.degrees(j.axis_angle))
                jd['constraints'] = list(j.use)
                d['parent'] = self.segments[self.parent[i]]
                d['joint'] = jd
            segs.append(d)
        return {'chain': {'name': self.name, 'segments': segs}}


_SEG_KEYS = {'name', 'parent', 'joint'}
_JOINT_KEYS = {'name', 'type', 'axis', 'axis_parent', 'axis_child', 'axis_angle_deg',
               'lever_parent', 'lever_child', 'constraints'}


def _joint(d: Mapping[str, Any], parent: int, child: int, seg: str, where: str) -> ChainJoint:
    if not isinstance(d, Mapping):
        raise ChainError(f'{where}: expected a mapping')
    for k in d:
        if k not in _JOINT_KEYS:
            known = ', '.join(sorted(_JOINT_KEYS))
            raise ChainError(f'{where}: unknown key {k!r} (known: {known})')
    kind = str(d.get('type', ''))
    if kind not in KINDS:
        raise ChainError(f'{where}.type: expected one of {", ".join(KINDS)}, got {kind!r}')
    ap = ac = None
    if kind == 'hinge':
        if 'axis' in d and ('axis_parent' in d or 'axis_child' in d):
            raise ChainError(f'{where}: give either axis or axis_parent and axis_child')
        if 'axis' in d:
            ap = ac = _unit(d['axis'], f'{where}.axis')
        else:
            if 'axis_parent' not in d or 'axis_child' not in d:
                raise ChainError(f'{where}: a hinge needs axis (or axis_parent and axis_child)')
            ap = _unit(d['axis_parent'], f'{where}.axis_parent')
            ac = _unit(d['axis_child'], f'{where}.axis_child')
    elif kind == '2d':
        if 'axis' in d or 'axis_parent' not in d or 'axis_child' not in d:
            raise ChainError(f'{where}: a 2d joint needs axis_parent and axis_child')
        ap = _unit(d['axis_parent'], f'{where}.axis_parent')
        ac = _unit(d['axis_child'], f'{where}.axis_child')
    elif any(k in d for k in ('axis', 'axis_parent', 'axis_child', 'axis_angle_deg')):
        raise ChainError(f'{where}: a 3d joint has no axes')
    angle = np.pi / 2
    if 'axis_angle_deg' in d:
        if kind != '2d':
            raise ChainError(f'{where}.axis_angle_deg: only for a 2d joint')
        angle = float(np.radians(float(d['axis_angle_deg'])))
        if not (0.0 < angle < np.pi):
            raise ChainError(f'{where}.axis_angle_deg: expected 0 < angle < 180')
    lp = _vec(d['lever_parent'], f'{where}.lever_parent') if 'lever_parent' in d else None
    lc = _vec(d['lever_child'], f'{where}.lever_child') if 'lever_child' in d else None
    if (lp is None) != (lc is None):
        raise ChainError(f'{where}: give both lever_parent and lever_child, or neither')
    if 'constraints' in d:
        use = tuple(str(c) for c in (d['constraints'] or ()))
    else:
        use = tuple(c for c in _DEFAULT_USE[kind] if c != 'acc' or lp is not None)
    for c in use:
        if c not in CONSTRAINTS:
            known = ', '.join(CONSTRAINTS)
            raise ChainError(f'{where}.constraints: unknown {c!r} (known: {known})')
        if c in ('hinge', '2d') and c != kind:
            raise ChainError(f'{where}.constraints: {c!r} is not a constraint of a {kind} joint')
        if c == 'acc' and lp is None:
            raise ChainError(f'{where}.constraints: acc needs lever_parent and lever_child')
    name = str(d.get('name', seg))
    return ChainJoint(name, parent, child, kind, ap, ac, angle, lp, lc, use)


def chain_from_dict(d: Mapping[str, Any], where: str = 'chain') -> Chain:
    """Build a :class:`Chain` from its YAML mapping (schema: docs/chain.md)."""
    if isinstance(d, Mapping) and 'chain' in d and len(d) == 1:
        d = d['chain']
        where = where + '.chain'
    if not isinstance(d, Mapping) or not isinstance(d.get('segments'), Sequence):
        raise ChainError(f'{where}: expected a mapping with a list "segments"')
    for k in d:
        if k not in ('name', 'segments'):
            raise ChainError(f'{where}: unknown key {k!r} (known: name, segments)')
    names: list[str] = []
    parent: list[int] = []
    joints: list[ChainJoint] = []
    for i, s in enumerate(d['segments']):
        w = f'{where}.segments[{i}]'
        if not isinstance(s, Mapping) or 'name' not in s:
            raise ChainError(f'{w}: expected a mapping with a name')
        for k in s:
            if k not in _SEG_KEYS:
                raise ChainError(f'{w}: unknown key {k!r} (known: joint, name, parent)')
        n = str(s['name'])
        if n in names:
            raise ChainError(f'{w}: segment {n!r} named twice')
        if s.get('parent') is None:
            if 'joint' in s:
                raise ChainError(f'{w}: a root segment has no joint')
            parent.append(-1)
        else:
            p = str(s['parent'])
            if p not in names:
                raise ChainError(f'{w}: parent {p!r} is not an earlier segment')
            if 'joint' not in s:
                raise ChainError(f'{w}: a segment with a parent needs a joint')
            parent.append(names.index(p))
            joints.append(_joint(s['joint'], names.index(p), i, n, f'{w}.joint'))
        names.append(n)
    if not names:
        raise ChainError(f'{where}: no segments')
    jn = [j.name for j in joints]
    if len(set(jn)) != len(jn):
        raise ChainError(f'{where}: joint names must be unique')
    return Chain(str(d.get('name', 'chain')), tuple(names), tuple(parent), tuple(joints))


def load_chain(path: str | Path) -> Chain:
    """Read a chain YAML file (docs/chain.md); ChainError when missing or invalid."""
    import yaml
    p = Path(path)
    try:
        with open(p, encoding='utf-8') as fh:
            d = yaml.safe_load(fh)
    except FileNotFoundError:
        raise ChainError(f'chain file not found: {p}') from None
    except yaml.YAMLError as exc:
        raise ChainError(f'{p}: not valid YAML ({exc})') from None
    return chain_from_dict(d, where=str(p))


# ---------------------------------------------------------------------- the hand
HAND_ACC_JOINTS = ('wrist', 'F1_cmc')
HAND_TWO_DOF_JOINTS = ('wrist', 'F2_mcp', 'F3_mcp', 'F4_mcp', 'F5_mcp')


def hand_lever_arms(model) -> tuple[np.ndarray, np.ndarray]:
    """(16, 3) lever arms from the parent's and the child's IMU to each joint centre, in
    the segment frames (JOINTS order): the proximal end of the child; on the hand, the MCP
    / CMC centre; a phalanx's frame sits at its distal end, the forearm's at the wrist."""
    from .model import JOINTS
    imu = model.imu_offset
    r_par = np.zeros((len(JOINTS), 3))
    r_chi = np.zeros((len(JOINTS), 3))
    for j, jt in enumerate(JOINTS):
        centre_child = -model.segment_translation(jt.child)
        centre_parent = model.base_offset[jt.child[:2]] if jt.parent == 'hand' else np.zeros(3)
        r_par[j] = centre_parent - imu[jt.parent]
        r_chi[j] = centre_child - imu[jt.child]
    return r_par, r_chi


def hand_chain(model, acc_joints: Sequence[str] = HAND_ACC_JOINTS,
               two_dof_joints: Sequence[str] = HAND_TWO_DOF_JOINTS) -> Chain:
    """The 23-DoF hand of :mod:`.model` as a chain (segment frames of the model).

    Hinges (PIP, DIP, thumb MCP and IP) turn about the segments' z axes; the 2-DoF joints
    flex about the parent's z and abduct about the child's x (perpendicular); the thumb CMC
    is the 3-DoF joint. As in M3 (``M3Params``), only ``two_dof_joints`` use the
    no-axial-rotation constraint and only ``acc_joints`` the joint-centre acceleration;
    every joint carries its lever arms. The wrist's parent is the forearm segment (M3 puts
    the WCS-aligned forearm there; the WCS constant is a matter of the caller's frames)."""
    from .model import JOINTS, SEG_INDEX, SEGMENTS
    r_par, r_chi = hand_lever_arms(model)
    ez = np.array([0.0, 0.0, 1.0])
    ex = np.array([1.0, 0.0, 0.0])
    joints = []
    for k, jt in enumerate(JOINTS):
        kind = {1: 'hinge', 2: '2d', 3: '3d'}[len(jt.axes)]
        use: list[str] = []
        if kind == 'hinge':
            use.append('hinge')
        if kind == '2d' and jt.name in two_dof_joints:
            use.append('2d')
        if jt.name in acc_joints:
            use.append('acc')
        ap = ez if kind != '3d' else None
        ac = (ez if kind == 'hinge' else ex) if kind != '3d' else None
        joints.append(ChainJoint(jt.name, SEG_INDEX[jt.parent], SEG_INDEX[jt.child], kind,
                                 ap, ac, np.pi / 2, r_par[k].copy(), r_chi[k].copy(),
                                 tuple(use)))
    parent = [-1] * len(SEGMENTS)
    for j in joints:
        parent[j.child] = j.parent
    return Chain('hand_' + model.side, tuple(SEGMENTS), tuple(parent), tuple(joints))
