"""handtrack-urdf: a URDF of one subject's 23-DoF hand model (Section 2.2).

The URDF reproduces :class:`handtrack_ros.core.kinematics.Kinematics` exactly, so that
``robot_state_publisher`` fed with the URDF and the solver's ``joint_states`` gives the TF
frames of the segments where the package computes them:

* the root link ``wcs`` is the wrist coordinate system (origin at the wrist centre); the
  ``forearm`` link coincides with it (the forearm frame is the WCS, ``Kinematics.forward``);
* one link per segment (``hand``, ``f1p`` ... ``f5d``), its frame the segment's ISB frame at
  the segment's distal centre of rotation (left hand: x dorsal, y distal; right hand: x palmar,
  y proximal, every translation mirrored), and ``f1_tip`` ... ``f5_tip`` at the fingertips of
  Eq. (27) (the origins of the distal frames);
* one revolute joint per DoF, named as in ``joint_states`` (:data:`DOF_NAMES`). An anatomical
  joint with two or three DoF is a chain of revolute joints about z, x, y in this order (the
  intrinsic z-x-y Euler angles of Eqs. (20)-(22): ``q = qz ⊗ qx ⊗ qy``) through small
  massless links named after the child segment and the axis turned so far (``<seg>_z``,
  ``<seg>_x``). The first joint of a chain sits at the joint centre (the MCP/CMC offset on
  the palm, else the parent's frame origin); the last one's child ``<seg>_joint`` has the
  segment's orientation at its proximal joint centre, and a fixed joint ``<seg>_fixed``
  moves along the bone axis by the functional length to the segment frame (the
  dual-quaternion factors ``Q_t(base) Q_r(rel) Q_t(l y)`` of Eqs. (23)-(26));
* limits: the clamping ranges of Section 2.4.3 where the model has them (PIP, DIP, thumb IP),
  elsewhere the range of the Euler angle itself (z and y: [-pi, pi], x: [-pi/2, pi/2]), so
  every value the solver publishes lies inside them;
* visuals: capsules (cylinder and two spheres) over each bone with the finger's width, a box
  for the palm, a capsule stub for the forearm, a small sphere at each fingertip. Kinematic
  model only: no inertia, no collision geometry.

``--prefix`` (e.g. ``left/``) is put in front of every link name, verbatim, as the nodes'
``frame_prefix`` is; joint names stay the ``joint_states`` names, because each hand's
``robot_state_publisher`` runs in that hand's namespace with its own ``joint_states``.
"""
from __future__ import annotations

import argparse
from pathlib import Path
import re
import sys
from typing import Sequence
import xml.etree.ElementTree as ET

import numpy as np

from ..core.model import (DOF_NAMES, FINGER_SEGMENTS, FINGERS, JOINTS, HandModel,
                          SubjectError, load_subject)

__all__ = ['UrdfError', 'hand_urdf', 'dof_limits', 'segment_link', 'tip_link', 'main']

_AXIS = {'x': '1 0 0', 'y': '0 1 0', 'z': '0 0 1'}
# range of each intrinsic z-x-y Euler angle (euler_zxy: arctan2, arcsin, arctan2)
_EULER_RANGE = {'z': (-np.pi, np.pi), 'x': (-0.5 * np.pi, 0.5 * np.pi), 'y': (-np.pi, np.pi)}
_PREFIX_RE = re.compile(r'^(?:[A-Za-z0-9_]+/)*[A-Za-z0-9_]*$')

# visual proportions that the model does not define (display only)
FOREARM_VISUAL_LENGTH = 2.0    # forearm stub length / palm length
FOREARM_VISUAL_RADIUS = 0.3    # / palm width
PALM_THICKNESS = 0.3           # palm box thickness / palm width
TIP_RADIUS = 0.004             # m, the sphere marking a fingertip link

_MATERIALS = {'bone': '0.85 0.72 0.62 1', 'palm': '0.75 0.62 0.55 1',
              'tip': '0.9 0.1 0.1 1'}


class UrdfError(ValueError):
    """A prefix that would not give valid TF frame names."""


def segment_link(seg: str, prefix: str = '') -> str:
    """Link name of a segment ('F2p' -> 'left/f2p' with prefix 'left/')."""
    return prefix + seg.lower()


def tip_link(finger: str, prefix: str = '') -> str:
    """Link name of a fingertip ('F2' -> 'left/f2_tip')."""
    return prefix + finger.lower() + '_tip'


def dof_limits() -> dict[str, tuple[float, float]]:
    """(lower, upper) in rad per DoF name: the model's clamping range where it has one, else
    the range of the Euler angle (Eqs. (20)-(22))."""
    out = {}
    names = iter(DOF_NAMES)
    for joint in JOINTS:
        for axis in joint.axes:
            out[next(names)] = joint.limits.get(axis, _EULER_RANGE[axis])
    return out


def _num(v: float) -> str:
    """Shortest text that reads back as the same float (exact limits and offsets)."""
    return repr(float(v) + 0.0)            # + 0.0: no '-0.0'


def _vec(v: Sequence[float]) -> str:
    return ' '.join(_num(x) for x in v)


def _comment_safe(text: str) -> str:
    """Text for the header comment: no '--' (ends an XML comment), no ': ' or ' #' (the
    file must stay one YAML string for ``-p robot_description:="$(cat FILE)"``)."""
    return re.sub(r'[^A-Za-z0-9_.-]', '_', text).replace('--', '-_')


def _check_prefix(prefix: str) -> None:
    if not _PREFIX_RE.match(prefix):
        raise UrdfError(f'prefix {prefix!r}: expected letters, digits, "_" and "/" separators '
                        '(e.g. "left/"), not starting with "/"')


class _Builder:
    def __init__(self, model: HandModel, prefix: str) -> None:
        self.model = model
        self.prefix = prefix
        self.robot = ET.Element('robot', name=f'handtrack_{model.side}_hand')
        for name, rgba in _MATERIALS.items():
            m = ET.SubElement(self.robot, 'material', name=f'handtrack_{name}')
            ET.SubElement(m, 'color', rgba=rgba)

    # ---------------------------------------------------------------- elements
    def link(self, name: str) -> ET.Element:
        return ET.SubElement(self.robot, 'link', name=self.prefix + name)

    def joint(self, name: str, kind: str, parent: str, child: str,
              xyz: Sequence[float] = (0.0, 0.0, 0.0)) -> ET.Element:
        j = ET.SubElement(self.robot, 'joint', name=name, type=kind)
        ET.SubElement(j, 'parent', link=self.prefix + parent)
        ET.SubElement(j, 'child', link=self.prefix + child)
        ET.SubElement(j, 'origin', xyz=_vec(xyz), rpy='0 0 0')
        return j

    @staticmethod
    def visual(link: ET.Element, material: str, xyz: Sequence[float], rpy: Sequence[float],
               shape: str, **dims: float) -> None:
        v = ET.SubElement(link, 'visual')
        ET.SubElement(v, 'origin', xyz=_vec(xyz), rpy=_vec(rpy))
        g = ET.SubElement(v, 'geometry')
        ET.SubElement(g, shape, **{k: (_vec(d) if k == 'size' else _num(d))
                                   for k, d in dims.items()})
        ET.SubElement(v, 'material', name=f'handtrack_{material}')

    def capsule(self, link: ET.Element, y0: float, y1: float, radius: float) -> None:
        """A capsule along the link's y axis from y0 to y1 (cylinder about z turned onto y)."""
        self.visual(link, 'bone', (0.0, 0.5 * (y0 + y1), 0.0), (0.5 * np.pi, 0.0, 0.0),
                    'cylinder', radius=radius, length=abs(y1 - y0))
        for y in (y0, y1):
            self.visual(link, 'bone', (0.0, y, 0.0), (0.0, 0.0, 0.0), 'sphere', radius=radius)

    # ---------------------------------------------------------------- model
    def build(self) -> ET.Element:
        m = self.model
        s = m.sign
        self.link('wcs')
        forearm = self.link('forearm')
        self.joint('forearm_fixed', 'fixed', 'wcs', 'forearm')
        self.capsule(forearm, -s * FOREARM_VISUAL_LENGTH * m.palm_length, 0.0,
                     FOREARM_VISUAL_RADIUS * m.palm_width)
        limits = dof_limits()
        names = iter(DOF_NAMES)
        for joint in JOINTS:
            seg = segment_link(joint.child)
            base = np.zeros(3)
            for f in FINGERS:
                if joint.child == FINGER_SEGMENTS[f][0]:
                    base = m.base_offset[f]      # the MCP / CMC centre on the palm
            parent = segment_link(joint.parent)
            for k, axis in enumerate(joint.axes):
                last = k == len(joint.axes) - 1
                child = seg + ('_joint' if last else '_' + axis)
                self.link(child)
                name = next(names)
                j = self.joint(name, 'revolute', parent, child, base if k == 0 else (0, 0, 0))
                ET.SubElement(j, 'axis', xyz=_AXIS[axis])
                lo, hi = limits[name]
                ET.SubElement(j, 'limit', lower=_num(lo), upper=_num(hi), effort='0',
                              velocity='0')
                parent = child
            link = self.link(seg)
            self.joint(seg + '_fixed', 'fixed', parent, seg, m.segment_translation(joint.child))
            self._segment_visual(joint.child, link)
        for f in FINGERS:
            tip = self.link(tip_link(f))
            self.joint(tip_link(f) + '_fixed', 'fixed', segment_link(FINGER_SEGMENTS[f][2]),
                       tip_link(f))
            self.visual(tip, 'tip', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 'sphere',
                        radius=TIP_RADIUS)
        return self.robot

    def _segment_visual(self, seg: str, link: ET.Element) -> None:
        m = self.model
        s = m.sign
        if seg == 'hand':   # palm: from the wrist to the MCP row, across the four MCPs
            spacing = m.palm['mcp_spacing_ratio'] * m.palm_width
            self.visual(link, 'palm', (0.0, -0.5 * s * m.palm_length, 0.5 * s * spacing),
                        (0.0, 0.0, 0.0), 'box',
                        size=(PALM_THICKNESS * m.palm_width, m.palm_length, m.palm_width))
            return
        finger = seg[:2]
        self.capsule(link, -s * m.lengths[seg], 0.0, 0.5 * m.finger_width[finger])


def hand_urdf(model: HandModel, prefix: str = '') -> str:
    """The URDF (XML text) of ``model``; ``prefix`` goes in front of every link name."""
    _check_prefix(prefix)
    robot = _Builder(model, prefix).build()
    ET.indent(robot, space='  ')
    subject = _comment_safe(model.subject_id)
    head = (f'<!-- handtrack_ros hand model of subject {subject!r}, {model.side} hand, '
            f'link prefix {prefix!r}.\n'
            '     Generated by handtrack-urdf (handtrack_ros/tools/urdf.py), do not edit.\n'
            '     Joints are the 23 joint_states names of hand_solver, links the segment\n'
            '     frames (ISB, at each distal centre of rotation) under the root '
            f'{prefix}wcs. -->')
    return ('<?xml version="1.0"?>\n' + head + '\n'
            + ET.tostring(robot, encoding='unicode') + '\n')


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='handtrack-urdf', description=__doc__.split('\n')[0])
    ap.add_argument('subject', nargs='?', default=None,
                    help='subject YAML (default: the embedded config/subject_default.yaml)')
    ap.add_argument('--side', choices=('left', 'right'), default=None,
                    help="override the subject file's side")
    ap.add_argument('--prefix', default='',
                    help='link name prefix, verbatim (e.g. "left/"); joint names stay the '
                         'joint_states names')
    ap.add_argument('-o', '--output', default=None, help='write here (default: stdout)')
    opt = ap.parse_args(argv)
    try:
        text = hand_urdf(load_subject(opt.subject, side=opt.side), prefix=opt.prefix)
    except (SubjectError, UrdfError) as exc:
        print(f'handtrack-urdf: {exc}', file=sys.stderr)
        return 2
    if opt.output is None:
        sys.stdout.write(text)
        return 0
    try:
        Path(opt.output).write_text(text, encoding='utf-8')
    except OSError as exc:
        print(f'handtrack-urdf: cannot write {opt.output}: {exc}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
