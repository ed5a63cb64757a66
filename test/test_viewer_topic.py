"""The viewer's own stream (view/fingertips, view/joint_states) and the viewer reading it.

* the decimator takes, by stamp, the first sample of each 1 / view_rate slot;
* hand_composed and hand_solver (nodes in this process, their publishers recorded, no DDS
  traffic) publish on the view topics exactly the controller's messages (the same bytes:
  stamps, poses, validity flags) at those samples, at the rate asked, the same on a second
  run; nothing when nobody subscribes or view_rate is 0;
* hand_viewer (in this process, DDS on domain 200-209) draws from the view topics by
  default, from the full-rate ones with input:=full, and says so on the page when only the
  full-rate ones are published.
"""
from __future__ import annotations

import os
import time
import tty

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PoseArray  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from handtrack_ros.core.model import DOF_NAMES, FINGERS, SEGMENTS  # noqa: E402
from handtrack_ros.driver.stream import DriverStream  # noqa: E402
from handtrack_ros.driver.virtual_device import VirtualDevice  # noqa: E402
from handtrack_ros.nodes.fusion_node import pose_array_template  # noqa: E402
from handtrack_ros.nodes.rawmsg import parse_pose_array  # noqa: E402
from handtrack_ros.nodes.view_out import ViewDecimator  # noqa: E402
from handtrack_ros.tools.synthetic import synthetic_session  # noqa: E402

DOMAIN = 200 + os.getpid() % 10
F2_SEGMENTS = [SEGMENTS.index(s) for s in ('F2p', 'F2m', 'F2d')]


def _first_of_each_slot(stamps: np.ndarray, rate: float) -> np.ndarray:
    """Stamps (increasing) whose 1 / rate slot differs from the previous stamp's."""
    slots = stamps // int(round(1e9 / rate))
    return stamps[np.r_[True, slots[1:] != slots[:-1]]]


def test_decimator_takes_the_first_sample_of_each_slot_by_stamp():
    rng = np.random.default_rng(3)
    stamps = 7_000_000_123 + np.cumsum(rng.integers(500_000, 1_500_000, 2000))  # ~1 kHz
    for rate in (30.0, 10.0, 7.0):
        d = ViewDecimator(rate)
        got = np.array([s for s in stamps if d.take(int(s))])
        np.testing.assert_array_equal(got, _first_of_each_slot(stamps, rate))
        span = (stamps[-1] - stamps[0]) * 1e-9
        assert abs(len(got) - span * rate) <= 1.0, (rate, len(got), span)
        assert np.diff(got).min() > 1e9 / rate - 1.5e6          # never two in one slot
    d = ViewDecimator(30.0)
    assert d.take(10_000_000_000) and not d.take(10_000_000_001)
    assert d.take(9_000_000_000)            # a stamp that steps back: another slot, sent
    off = ViewDecimator(0.0)
    assert not any(off.take(int(s)) for s in stamps[:100])


class Recorder:
    """Stands in for a publisher: records what is published."""

    def __init__(self, subscribers: int = 1) -> None:
        self.sent: list[bytes] = []
        self.subscribers = subscribers

    def publish(self, data: bytes) -> None:
        self.sent.append(bytes(data))

    def get_subscription_count(self) -> int:
        return self.subscribers


def _stamps(msgs: list[bytes]) -> np.ndarray:
    return np.array([parse_pose_array(b)[0] for b in msgs], dtype=np.int64)


def _js_stamp(data: bytes) -> int:
    from rclpy.serialization import deserialize_message
    h = deserialize_message(data, JointState).header.stamp
    return h.sec * 1_000_000_000 + h.nanosec


def _same_messages(a: list[bytes], b: list[bytes], kind: str) -> None:
    """The same messages by content (stamps and values, NaN where NaN): two nodes'
    serialised templates may differ in their CDR padding bytes."""
    from rclpy.serialization import deserialize_message
    assert len(a) == len(b)
    for x, y in zip(a, b):
        if kind == 'tips':
            (sx, vx), (sy, vy) = parse_pose_array(x), parse_pose_array(y)
        else:
            mx, my = deserialize_message(x, JointState), deserialize_message(y, JointState)
            sx, sy = _js_stamp(x), _js_stamp(y)
            vx, vy = np.array(mx.position), np.array(my.position)
            assert mx.name == my.name
        assert sx == sy
        np.testing.assert_array_equal(vx, vy)


def _run_composed(ctx, subscribers: int = 1, **params) -> dict[str, list[bytes]]:
    """hand_composed on an idle pty, fed 5 s of a 200 Hz session sample by sample (F2's
    strip absent from 4 s on); what it publishes on the four topics."""
    from handtrack_ros.nodes.composed import HandComposedNode
    master, slave = os.openpty()
    tty.setraw(slave)
    over = [Parameter('port', value=os.ttyname(slave)), Parameter('rate', value=200.0),
            Parameter('mag_rate', value=200.0), Parameter('initial_pose.duration', value=0.5)]
    over += [Parameter(k, value=v) for k, v in params.items()]
    node = HandComposedNode(context=ctx, parameter_overrides=over)
    try:
        rec = {'tips': Recorder(), 'joints': Recorder()}
        node.pub_tips, node.pub_joints = rec['tips'], rec['joints']
        if node.view.rate:
            rec['view_tips'] = node.view.pub_tips = Recorder(subscribers)
            rec['view_joints'] = node.view.pub_joints = Recorder(subscribers)
        dev = VirtualDevice(synthetic_session(5.0, 200.0, rest=2.5, seed=1).imu)
        ds = DriverStream()
        for k in range(len(dev)):
            for s in ds.feed(dev.frame(k), 1_000_000_000 + k * 5_000_000):
                if k >= 800:
                    s.present[F2_SEGMENTS] = False
                node._on_sample(s)
        return {k: r.sent for k, r in rec.items()}
    finally:
        node._loop.stop()
        node.destroy_node()
        os.close(master)
        os.close(slave)


def _check_view_copy(out: dict[str, list[bytes]], rate: float, seconds: float) -> None:
    tips, view = out['tips'], out['view_tips']
    st = _stamps(tips)
    want = _first_of_each_slot(st, rate)
    np.testing.assert_array_equal(_stamps(view), want)
    by_stamp = dict(zip(st.tolist(), tips))
    assert view == [by_stamp[s] for s in want.tolist()]       # the controller's bytes
    assert abs(len(view) - seconds * rate) <= 1.5, len(view)
    joints = out['joints']
    by_stamp = {_js_stamp(b): b for b in joints}
    assert out['view_joints'] == [by_stamp[s] for s in want.tolist()]
    # not vacuous: the copy carries valid, invalid and partly invalid samples
    valid = np.array([np.isfinite(parse_pose_array(b)[1][:, 0]) for b in view])
    assert (~valid).all(axis=1).any() and valid.all(axis=1).any()
    partly = valid.any(axis=1) & ~valid[:, FINGERS.index('F2')]
    assert partly.any()


def test_composed_view_topics_carry_the_controllers_messages(ctx):
    first = _run_composed(ctx)
    _check_view_copy(first, 30.0, 5.0)
    again = _run_composed(ctx, view_rate=10.0)
    _check_view_copy(again, 10.0, 5.0)
    # deterministic: the 10 Hz selection is every third sample of the 30 Hz one here
    # (slot boundaries of 100 ms are 30 Hz ones), and a second run gives the same bytes
    assert set(_stamps(again['view_tips'])) <= set(_stamps(first['view_tips']))
    _same_messages(_run_composed(ctx, view_rate=10.0)['view_tips'], again['view_tips'],
                   'tips')


def test_composed_without_joint_states_still_feeds_the_view(ctx):
    full = _run_composed(ctx)
    no_js = _run_composed(ctx, publish_joint_states=False)
    assert no_js['joints'] == []
    _same_messages(no_js['view_tips'], full['view_tips'], 'tips')
    _same_messages(no_js['view_joints'], full['view_joints'], 'joints')


def test_composed_view_copy_costs_no_publish_without_a_subscriber(ctx):
    out = _run_composed(ctx, subscribers=0)
    assert len(out['tips']) == 1000
    assert out['view_tips'] == [] and out['view_joints'] == []
    out = _run_composed(ctx, view_rate=0.0)
    assert len(out['tips']) == 1000 and 'view_tips' not in out


def test_solver_view_topics_carry_the_controllers_messages(ctx):
    from handtrack_ros.nodes.solver_node import HandSolverNode
    node = HandSolverNode(context=ctx)
    try:
        rec = {k: Recorder() for k in ('tips', 'joints', 'view_tips', 'view_joints')}
        node.pub_tips, node.pub_joints = rec['tips'], rec['joints']
        node.view.pub_tips, node.view.pub_joints = rec['view_tips'], rec['view_joints']
        tpl = pose_array_template('wcs', len(SEGMENTS))
        vals = np.zeros((len(SEGMENTS), 7))
        vals[:, 6] = 1.0                                          # identity, w last
        rng = np.random.default_rng(5)
        st = 2_000_000_000 + np.cumsum(rng.integers(800_000, 1_200_000, 1500))
        for k, s in enumerate(st.tolist()):
            v = vals.copy()
            v[:, 3] = 0.05 * np.sin(k * 0.01)                      # a moving hand
            if k >= 1000:
                v[F2_SEGMENTS, 3:] = np.nan                        # F2 lost
            for kind in (0, 1, 2):
                node._on_orient(tpl.encode(s, v), kind)
            if k == 300:
                h = Header()
                h.stamp.sec, h.stamp.nanosec = divmod(s, 1_000_000_000)
                node._on_event(h)
        out = {k: r.sent for k, r in rec.items()}
        assert len(out['tips']) == len(st)
        _check_view_copy(out, 30.0, (st[-1] - st[0]) * 1e-9)
    finally:
        node.destroy_node()


# ---------------------------------------------------------------- the viewer, over DDS
def _tips_msg(stamp_ns: int, invalid: tuple[str, ...] = ()) -> PoseArray:
    msg = PoseArray()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    from geometry_msgs.msg import Pose
    for f in FINGERS:
        p = Pose()
        if f in invalid:
            p.position.x = p.position.y = p.position.z = float('nan')
            p.orientation.w = 0.0
        else:
            p.position.x, p.orientation.w = 0.1, 1.0
        msg.poses.append(p)
    return msg


def _js_msg(stamp_ns: int, value: float) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.name = list(DOF_NAMES)
    msg.position = [value] * len(DOF_NAMES)
    return msg


def _viewer_frame(ctx, topics: dict, **params):
    """A hand_viewer in this process and a chain stand-in publishing ``topics`` ({name:
    message}); the viewer's frame once it took a message of each, and its page note."""
    from handtrack_ros.nodes.view_out import view_qos
    from handtrack_ros.nodes.viewer import HandViewerNode
    ns = f'/vt{os.getpid()}'
    chain = rclpy.create_node('chain', namespace=ns, context=ctx)
    pubs = {n: (chain.create_publisher(type(m), n, view_qos()), m) for n, m in topics.items()}
    over = [Parameter('port', value=0)] + [Parameter(k, value=v) for k, v in params.items()]
    viewer = HandViewerNode(context=ctx, namespace=ns, parameter_overrides=over)
    try:
        end = time.monotonic() + 20.0
        while time.monotonic() < end:
            for pub, msg in pubs.values():
                pub.publish(msg)
            time.sleep(0.05)
            viewer._take()
            if viewer._tips is not None and viewer._joints is not None:
                break
        viewer._check_input()
        return viewer._frame(), viewer._input_note
    finally:
        viewer.destroy_node()
        chain.destroy_node()


def test_viewer_draws_from_the_view_topics_by_default(ctx):
    view_st, full_st = 5_000_000_000, 6_000_000_000
    topics = {'view/fingertips': _tips_msg(view_st, ('F2',)),
              'view/joint_states': _js_msg(view_st, 0.3),
              'fingertips': _tips_msg(full_st), 'joint_states': _js_msg(full_st, -0.2)}
    frame, note = _viewer_frame(ctx, topics)
    assert frame.stamp == pytest.approx(view_st * 1e-9)
    assert frame.age == pytest.approx(time.time() - view_st * 1e-9, abs=30.0)
    np.testing.assert_array_equal(frame.valid, [f != 'F2' for f in FINGERS])
    np.testing.assert_allclose(frame.angles, 0.3)
    assert note == ''
    frame, note = _viewer_frame(ctx, topics, input='full')
    assert frame.stamp == pytest.approx(full_st * 1e-9)
    assert frame.valid.all()
    np.testing.assert_allclose(frame.angles, -0.2)


def test_viewer_says_when_only_the_full_rate_topics_are_published(ctx):
    topics = {'fingertips': _tips_msg(6_000_000_000), 'joint_states': _js_msg(0, 0.0)}
    from handtrack_ros.nodes.view_out import view_qos
    from handtrack_ros.nodes.viewer import HandViewerNode
    ns = f'/vn{os.getpid()}'
    chain = rclpy.create_node('chain', namespace=ns, context=ctx)
    pubs = [chain.create_publisher(type(m), n, view_qos()) for n, m in topics.items()]
    viewer = HandViewerNode(context=ctx, namespace=ns,
                            parameter_overrides=[Parameter('port', value=0)])
    try:
        end = time.monotonic() + 20.0
        while time.monotonic() < end and not viewer._input_note:
            time.sleep(0.1)
            viewer._check_input()
        assert 'input:=full' in viewer._input_note
        assert 'input:=full' in viewer._frame().note
        viewer._take()
        assert viewer._tips is None                    # the full-rate topics are not read
    finally:
        del pubs
        viewer.destroy_node()
        chain.destroy_node()
