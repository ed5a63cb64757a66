"""The viewer's own stream: a decimated copy of the controller's fingertips and joint_states.

At 1 kHz every ``fingertips`` and ``joint_states`` message delivered to the viewer's process
costs the chain DDS work (per matched reader) and wakes the viewer's receive threads 2000
times a second, on the cores the chain runs on. So the chain (``hand_solver``,
``hand_composed``) also publishes ``view/fingertips`` and ``view/joint_states`` at
``view_rate`` (default 30 Hz, 0 = off), which ``hand_viewer`` reads instead.

The samples are chosen by their stamp, not by arrival or wall time: a sample is published
when its stamp falls in another slot of ``1 / view_rate`` seconds (``stamp // period``)
than the previously published one, so the same stamps give the same selection whatever the
load, and a stamp that steps back (a device clock fault) is published too (a different
slot). The bytes published are those the controller got for that sample: same stamp, same
poses, same validity flags. Nothing else is done per sample than one integer division and
one comparison; with no subscriber the publish is skipped (checked at the chosen samples
only, see :meth:`ViewOutput.offer`).
"""
from __future__ import annotations

from typing import Callable

from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from .runtime import declare

__all__ = ['VIEW_RATE', 'view_qos', 'ViewDecimator', 'ViewOutput']

VIEW_RATE = 30.0        # Hz: the highest refresh rate a viewer is advised to run at


def view_qos() -> QoSProfile:
    """Reliable, keep-last 1: a late viewer wants the newest sample only; a best effort
    reader (the viewer's) matches it."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE)


class ViewDecimator:
    """Which samples go to the viewer, by stamp: the first of each ``1 / rate`` slot."""

    def __init__(self, rate: float) -> None:
        self.period_ns = int(round(1e9 / rate)) if rate > 0 else 0
        self._slot: int | None = None

    def take(self, stamp_ns: int) -> bool:
        """True if the sample of ``stamp_ns`` is one of the viewer's."""
        if not self.period_ns:
            return False
        slot = stamp_ns // self.period_ns
        if slot == self._slot:
            return False
        self._slot = slot
        return True


class ViewOutput:
    """``view_rate`` parameter and the two publishers of the viewer's stream."""

    def __init__(self, node: Node) -> None:
        self.rate = declare(node, 'view_rate', VIEW_RATE, 'Rate of the viewer\'s copy of '
                            'fingertips and joint_states (view/fingertips, view/joint_states), '
                            'Hz, chosen by sample stamp (0: off)', read_only=True,
                            lo=0.0, hi=1000.0)
        self.decimator = ViewDecimator(self.rate)
        self.published = 0
        if self.rate > 0:
            q = view_qos()
            self.pub_tips = node.create_publisher(PoseArray, 'view/fingertips', q)
            self.pub_joints = node.create_publisher(JointState, 'view/joint_states', q)

    def offer(self, stamp_ns: int, tips: bytes, joints: bytes | Callable[[], bytes]) -> bool:
        """Publish this sample's serialised fingertips and joint_states (or a function that
        makes the latter, called only if needed) if the sample is one of the viewer's and
        someone listens. Returns True if published."""
        if not self.decimator.take(stamp_ns):
            return False
        sent = False
        if self.pub_tips.get_subscription_count() > 0:
            self.pub_tips.publish(tips)
            sent = True
        if self.pub_joints.get_subscription_count() > 0:
            self.pub_joints.publish(joints() if callable(joints) else joints)
            sent = True
        self.published += sent
        return sent
