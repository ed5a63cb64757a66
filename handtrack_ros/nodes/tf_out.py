"""Segment poses as TF (``publish_tf``) for hand_solver and hand_composed.

Each published frame is a segment link of the URDF (``handtrack-urdf``, tools/urdf.py):
``<prefix>hand``, ``<prefix>f1p`` ... ``<prefix>f5d``, every one a child of the URDF's root
``<prefix>wcs`` (the wrist coordinate system, the frame of ``fingertips``), at the
segment's frame (its distal centre of rotation, ISB axes: the translation and rotation of
the solver's dual quaternion, Eq. (27)). The tree is flat (wcs -> segment) where
robot_state_publisher's follows the URDF's joint chain: run one or the other for a hand,
not both (two publishers of one child frame with different parents break tf2 lookups).

Only what the solver vouches for is sent: nothing before the initial pose, and no frame of
an invalid finger (its three segments) or with a non-finite pose. ``tf_rate`` (Hz, default
30; the rate of the markers) limits the messages; 0 sends every frame.

TFMessage is in tf2_msgs, which is part of every ROS install (``ros-jazzy-tf2-msgs``) but
has no wheel on PyPI: without it the node logs one warning that TF is unavailable and runs
on (the robot_state_publisher alternative needs only ``joint_states`` and the URDF).
"""
from __future__ import annotations

from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.model import FINGER_SEGMENTS, FINGERS, SEG_INDEX, SEGMENTS
from ..core.quaternion import dq_translation_part
from .runtime import declare

__all__ = ['TfOutput', 'segment_frames', 'make_transforms', 'fill_transforms', 'TF_SEGMENTS',
           'tf_message_type']

# every segment but the forearm, whose frame is the WCS itself (the URDF's fixed joint)
TF_SEGMENTS = tuple(s for s in SEGMENTS if s != 'forearm')
_TF_INDEX = np.array([SEG_INDEX[s] for s in TF_SEGMENTS])
# the finger (0..4) of each TF segment, -1 for the hand
_FINGER_OF = np.array([next((k for k, f in enumerate(FINGERS) if s in FINGER_SEGMENTS[f]), -1)
                       for s in TF_SEGMENTS])


def tf_message_type() -> Any | None:
    """``tf2_msgs.msg.TFMessage``, or None where tf2_msgs is not installed."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


def segment_frames(poses: np.ndarray, valid: np.ndarray, aligned: bool
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which TF segments to send and their transforms: (index into :data:`TF_SEGMENTS`,
    translations (k, 3) in m, rotations (k, 4) as [x, y, z, w]) from the solver's poses
    (17, 8) in the WCS and finger validity (5,). None sent before the initial pose."""
    if not aligned:
        return np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 4))
    dq = poses[_TF_INDEX]
    ok = np.isfinite(dq).all(axis=1)
    fingers = np.asarray(valid, bool)
    ok &= np.where(_FINGER_OF >= 0, fingers[np.maximum(_FINGER_OF, 0)], True)
    idx = np.flatnonzero(ok)
    q = dq[idx, :4]
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return idx, dq_translation_part(dq[idx]), q[:, [1, 2, 3, 0]]


def make_transforms(frame_prefix: str = '') -> list:
    """One geometry_msgs TransformStamped per :data:`TF_SEGMENTS` entry, parent
    ``<prefix>wcs``, child ``<prefix><segment>`` (the URDF's link names)."""
    from geometry_msgs.msg import TransformStamped
    out = []
    for s in TF_SEGMENTS:
        t = TransformStamped()
        t.header.frame_id = f'{frame_prefix}wcs'
        t.child_frame_id = f'{frame_prefix}{s.lower()}'
        out.append(t)
    return out


def fill_transforms(ts: list, stamp_ns: int, poses: np.ndarray, valid: np.ndarray,
                    aligned: bool) -> list:
    """The transforms of ``ts`` (from :func:`make_transforms`, reused) to send for one
    solver result, stamped ``stamp_ns`` (:func:`segment_frames` chooses them)."""
    idx, xyz, quat = segment_frames(poses, valid, aligned)
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    out = []
    for i, p, q in zip(idx.tolist(), xyz.tolist(), quat.tolist()):
        t = ts[i]
        t.header.stamp.sec, t.header.stamp.nanosec = sec, nsec
        tr, ro = t.transform.translation, t.transform.rotation
        tr.x, tr.y, tr.z = p
        ro.x, ro.y, ro.z, ro.w = q
        out.append(t)
    return out


class TfOutput:
    """``publish_tf`` / ``tf_rate`` parameters (declared here) and the ``/tf`` publisher of
    one node (made by :meth:`open`)."""

    def __init__(self, node: Node, frame_prefix: str) -> None:
        self.node = node
        self.enabled = declare(node, 'publish_tf', False, 'Publish the segment poses on /tf '
                               '(needs tf2_msgs; use either this or robot_state_publisher)',
                               read_only=True)
        self.rate = declare(node, 'tf_rate', 30.0, 'TF message rate, Hz (0: every frame)',
                            read_only=True, lo=0.0, hi=2000.0)
        self.prefix = frame_prefix
        self.pub = None
        self.sent = 0
        self._last = -np.inf

    def open(self) -> None:
        """Create the publisher (or say why not); after the node's parameter checks."""
        node = self.node
        if not self.enabled:
            return
        tf_type = tf_message_type()
        if tf_type is None:
            node.get_logger().warning(
                f'{node.get_name()}: publish_tf is set but tf2_msgs is not installed: no TF '
                f'(install ros-jazzy-tf2-msgs, or run robot_state_publisher with the URDF '
                f'and joint_states)')
            self.enabled = False
            return
        self._tf_type = tf_type
        self._ts = make_transforms(self.prefix)
        # tf2's dynamic broadcaster QoS (reliable, volatile, keep-last 100) on /tf
        self.pub = node.create_publisher(tf_type, '/tf', QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE))

    def message(self, stamp_ns: int, poses: np.ndarray, valid: np.ndarray, aligned: bool):
        """The TFMessage for one solver result (None when nothing is to be sent)."""
        out = fill_transforms(self._ts, stamp_ns, poses, valid, aligned)
        return self._tf_type(transforms=out) if out else None

    def update(self, stamp_ns: int, r) -> None:
        """After each solver update: publish at ``tf_rate`` (``r`` a TrackResult)."""
        if self.pub is None:
            return
        # (a stamp before the last one sent, after a device clock restart, starts over)
        if self.rate > 0 and 0 <= stamp_ns - self._last < 1e9 / self.rate:
            return
        msg = self.message(stamp_ns, r.poses, r.valid, bool(r.aligned))
        if msg is not None:
            self._last = stamp_ns
            self.pub.publish(msg)
            self.sent += 1
