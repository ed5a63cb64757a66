"""The output contract with an FES controller, over real DDS (hand_composed on the virtual
base unit, a controller stand-in in this process).

* Subscribers asking {reliable, best effort} x {no deadline, a deadline of 2 sample
  periods} (with a liveliness lease of 1 s), and one with the default QoS, all receive
  ``fingertips`` (one asking a deadline shorter than the one offered
  is incompatible, DDS's rule, and is told so).
* When the data stops (the device is frozen) the deadline subscribers' deadline-missed
  event fires within 3 sample periods of the last sample; when the tracker process dies
  (SIGKILL, nothing is said on the wire) its liveliness is lost within the lease for the
  subscribers that request a lease (Fast DDS reports no liveliness change to a reader
  whose requested lease is infinite, the default).
"""
from __future__ import annotations

import os
import signal
import time

import pytest

from handtrack_ros.tools.live_chain import LiveChain, save_session_npz
from handtrack_ros.tools.synthetic import synthetic_session

RATE = 100.0
PERIOD = 1.0 / RATE
LEASE = 1.0


class Controller:
    """Five fingertips subscriptions with event callbacks; times on CLOCK_MONOTONIC."""

    def __init__(self, domain: int) -> None:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        import rclpy
        from rclpy.duration import Duration
        from rclpy.event_handler import SubscriptionEventCallbacks
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from geometry_msgs.msg import PoseArray
        self.rclpy = rclpy
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node('fes_controller', namespace='/hand', context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.recv: dict[str, list[float]] = {}
        self.deadline: dict[str, list[float]] = {}
        self.liveliness: dict[str, list[tuple[float, int]]] = {}
        self.incompatible: dict[str, int] = {}
        self.subs = []
        cases = {'default': (None, 0.0),
                 'reliable': (ReliabilityPolicy.RELIABLE, 0.0),
                 'best_effort': (ReliabilityPolicy.BEST_EFFORT, 0.0),
                 'reliable+deadline': (ReliabilityPolicy.RELIABLE, 2 * PERIOD),
                 'best_effort+deadline': (ReliabilityPolicy.BEST_EFFORT, 2 * PERIOD),
                 'too_short_deadline': (ReliabilityPolicy.RELIABLE, 1 * PERIOD)}
        for name, (rel, dl) in cases.items():
            q = QoSProfile(depth=10)
            if rel is not None:     # a controller that supervises the tracker
                q.reliability = rel
                q.liveliness_lease_duration = Duration(nanoseconds=int(LEASE * 1e9))
            if dl:
                q.deadline = Duration(nanoseconds=int(dl * 1e9))
            self.recv[name], self.deadline[name], self.liveliness[name] = [], [], []
            self.incompatible[name] = 0
            cb = SubscriptionEventCallbacks(
                deadline=lambda info, n=name: self.deadline[n].append(time.monotonic()),
                liveliness=lambda info, n=name: self.liveliness[n].append(
                    (time.monotonic(), info.alive_count)),
                incompatible_qos=lambda info, n=name: self.incompatible.__setitem__(
                    n, self.incompatible[n] + 1))
            self.subs.append(self.node.create_subscription(
                PoseArray, 'fingertips', lambda m, n=name: self.recv[n].append(time.monotonic()),
                q, event_callbacks=cb))

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.002)

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def _start(chain: LiveChain, mode: str, link):
    """The process that publishes fingertips."""
    contract = {'liveliness_lease': LEASE}
    if mode == 'composed':
        return chain.start_node('hand_composed', 'handtrack_ros.nodes.composed',
                                {'port': str(link), 'reconnect_interval': 0.05,
                                 'rate': RATE, **contract})
    chain.start_node('imu_driver', 'handtrack_ros.nodes.driver_node',
                     {'port': str(link), 'reconnect_interval': 0.05})
    chain.start_node('segment_fusion', 'handtrack_ros.nodes.fusion_node',
                     {'rate': RATE, 'rate_from_stamps': False, 'mag_rate': RATE / 2})
    return chain.start_node('hand_solver', 'handtrack_ros.nodes.solver_node',
                            {'nominal_rate': RATE, **contract})


@pytest.mark.parametrize('mode', ['composed', 'separate'])
def test_qos_matrix_deadline_and_liveliness(tmp_path, mode):
    domain = 100 + os.getpid() % 4 + (4 if mode == 'separate' else 0)
    session = synthetic_session(8.0, RATE, rest=4.0, seed=5, mag_every=2)
    npz = save_session_npz(session.imu, tmp_path / 'session.npz')
    link = tmp_path / 'ttyHAND'
    ctl = Controller(domain)
    try:
        with LiveChain(domain, tmp_path / 'logs') as chain:
            node = _start(chain, mode, link)
            pub = 'hand_composed' if mode == 'composed' else 'hand_solver'
            dev = chain.start_device(npz, link, extra=['--loop', '--run-time', '60'])
            end = time.monotonic() + 40.0
            names = [n for n in ctl.recv if n != 'too_short_deadline']
            while time.monotonic() < end and min(len(ctl.recv[n]) for n in names) < 300:
                ctl.spin(0.1)
                assert chain.alive(pub), chain.log(pub)[-3000:]
            for n in names:
                assert len(ctl.recv[n]) >= 300, (n, {k: len(v) for k, v in ctl.recv.items()},
                                                 chain.log(pub)[-3000:])
                assert ctl.incompatible[n] == 0, n
            # a subscriber asking less than the offered deadline does not match
            assert ctl.recv['too_short_deadline'] == []
            assert ctl.incompatible['too_short_deadline'] >= 1

            # 1. the data stops (device frozen): deadline missed within 3 periods
            before = {n: len(ctl.deadline[n]) for n in names}
            os.killpg(dev.pid, signal.SIGSTOP)
            ctl.spin(0.5)
            for n in ('reliable+deadline', 'best_effort+deadline'):
                last = ctl.recv[n][-1]
                missed = [t for t in ctl.deadline[n][before[n]:] if t > last]
                assert missed, f'{n}: no deadline-missed event after the data stopped'
                print(f'{n}: deadline missed {1e3 * (missed[0] - last):.1f} ms after the '
                      'last sample')
                assert missed[0] - last <= 3 * PERIOD, \
                    f'{n}: deadline missed {1e3 * (missed[0] - last):.1f} ms after the last ' \
                    'sample'
            for n in ('default', 'reliable', 'best_effort'):
                assert len(ctl.deadline[n]) == 0
            # the node is alive, only the data stopped: liveliness not lost
            for n in names:
                assert all(alive > 0 for _, alive in ctl.liveliness[n]), n

            # 2. the tracker dies without a word: liveliness lost within the lease
            t_kill = time.monotonic()
            os.killpg(node.pid, signal.SIGKILL)
            ctl.spin(LEASE + 1.5)
            for n in names[1:]:     # those asking for a lease
                lost = [t for t, alive in ctl.liveliness[n] if t > t_kill and alive == 0]
                assert lost, (f'{n}: liveliness never lost after SIGKILL', t_kill,
                              ctl.liveliness)
                print(f'{n}: liveliness lost {lost[0] - t_kill:.3f} s after SIGKILL')
                assert lost[0] - t_kill <= LEASE + 0.1, \
                    f'{n}: liveliness lost {lost[0] - t_kill:.2f} s after SIGKILL'
            os.killpg(dev.pid, signal.SIGCONT)
    finally:
        ctl.close()
