"""Two hands on one DDS domain (two virtual base units, two namespaces, two frame
prefixes): each controller-side subscriber gets its own hand, in its own frames, and
nothing crosses. hand_composed per hand (the cheapest complete chain). Their diagnostics
are told apart by name (``<node fqn>: <what>``) and hardware_id (the device, or the node's
name for a node without one)."""
from __future__ import annotations

import os
import time

import numpy as np

from handtrack_ros.tools.live_chain import LiveChain, save_session_npz
from handtrack_ros.tools.synthetic import synthetic_session

RATE = 100.0
HANDS = {'left': 11, 'right': 12}          # namespace -> session seed


def test_two_hands_in_one_domain_do_not_cross(tmp_path):
    domain = 108 + os.getpid() % 2
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray
    from handtrack_ros.nodes.runtime import output_qos
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('two_controllers', context=ctx)
    from rclpy.executors import SingleThreadedExecutor
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    got: dict[str, list] = {h: [] for h in HANDS}
    subs = [node.create_subscription(
        PoseArray, f'/{h}/fingertips',
        lambda m, h=h: got[h].append((m.header.frame_id,
                                      m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                      np.array([[p.position.x, p.position.y, p.position.z]
                                                for p in m.poses]))),
        output_qos(100)) for h in HANDS]
    diags: set[tuple[str, str]] = set()
    subs.append(node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: diags.update((s.name, s.hardware_id) for s in m.status), 50))
    links = {h: str(tmp_path / f'tty_{h}') for h in HANDS}
    try:
        with LiveChain(domain, tmp_path / 'logs') as chain:
            starts = {}
            for h, seed in HANDS.items():
                session = synthetic_session(10.0, RATE, rest=4.0, seed=seed, mag_every=2)
                npz = save_session_npz(session.imu, tmp_path / f'{h}.npz')
                link = links[h]
                chain.namespace = f'/{h}'
                chain.start_node(f'hand_composed_{h}', 'handtrack_ros.nodes.composed',
                                 {'port': str(link), 'reconnect_interval': 0.05,
                                  'rate': RATE, 'frame_prefix': f'{h}/'})
                argv_dev = ['--loop', '--run-time', '30',
                            # the right hand's device clock starts 1000 s later: its stamps
                            # cannot be mistaken for the left hand's
                            '--device-time-start', str(0 if h == 'left' else 1_000_000_000)]
                p = chain.start_device(npz, link, extra=argv_dev)
                chain.procs[f'virtual_device_{h}'] = chain.procs.pop('virtual_device')
                starts[h] = p
            end = time.monotonic() + 40.0
            while time.monotonic() < end and min(len(v) for v in got.values()) < 400:
                ex.spin_once(timeout_sec=0.05)
                for h in HANDS:
                    assert chain.alive(f'hand_composed_{h}'), chain.log(f'hand_composed_{h}')
        for h, msgs in got.items():
            assert len(msgs) >= 400, {k: len(v) for k, v in got.items()}
            frames = {f for f, _, _ in msgs}
            assert frames == {f'{h}/wcs'}, (h, frames)
        # the two streams are different hands: their fingertips differ once both move
        left = {st: v for _, st, v in got['left']}
        right = {st: v for _, st, v in got['right']}
        assert not set(left) & set(right), 'the same stamps on both hands'
        lv = np.array([v for v in left.values() if np.isfinite(v).all()])
        rv = np.array([v for v in right.values() if np.isfinite(v).all()])
        if len(lv) and len(rv):
            assert not np.allclose(lv[-1], rv[-1])
        # each hand's statuses carry its namespace and its own device; none is shared
        for h in HANDS:
            mine = {n: hw for n, hw in diags if n.startswith(f'/{h}/hand_composed: ')}
            assert {f'/{h}/hand_composed: pipeline', f'/{h}/hand_composed: supervisor'} \
                <= set(mine), (h, sorted(diags))
            assert set(mine.values()) == {links[h]}, (h, mine)
        assert all(n.startswith(('/left/', '/right/')) for n, _ in diags
                   if 'hand_composed' in n), sorted(diags)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_a_bad_frame_prefix_is_one_line_at_start_up():
    import subprocess
    import sys
    from driver_helpers import env, ROOT
    for bad in ('/left', 'left//', 'le ft'):
        r = subprocess.run([sys.executable, '-m', 'handtrack_ros.nodes.solver_node',
                            '--ros-args', '-p', f'frame_prefix:={bad}'], cwd=ROOT,
                           env=env(109), capture_output=True, text=True, timeout=60)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 1, r.stdout + r.stderr
        assert len(lines) == 1 and "'frame_prefix'" in lines[0], r.stderr


def test_two_hands_diagnostics_of_nodes_without_a_device(tmp_path):
    """segment_fusion and hand_solver (no device of their own) in /left and /right: every
    status is named ``/<hand>/<node>: <what>`` with the node's fully qualified name as
    hardware_id, so the two hands' statuses never share a name or a hardware_id."""
    domain = 130 + os.getpid() % 2
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('two_diagnostics', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    seen: dict[str, set[str]] = {}
    node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: [
        seen.setdefault(s.name, set()).add(s.hardware_id) for s in m.status], 50)
    nodes = {'segment_fusion': 'fusion_node', 'hand_solver': 'solver_node'}
    want = {f'/{h}/{n}: {what}': f'/{h}/{n}'
            for h in HANDS for n, whats in (
                ('segment_fusion', ('gates', 'frames', 'strips', 'state', 'supervisor')),
                ('hand_solver', ('tracking', 'supervisor'))) for what in whats}
    try:
        with LiveChain(domain, tmp_path / 'logs') as chain:
            for h in HANDS:
                chain.namespace = f'/{h}'
                for n, module in nodes.items():
                    chain.start_node(f'{n}_{h}', f'handtrack_ros.nodes.{module}',
                                     {'frame_prefix': f'{h}/', 'diagnostics_period': 0.2})
            end = time.monotonic() + 40.0
            while time.monotonic() < end and not set(want) <= set(seen):
                ex.spin_once(timeout_sec=0.05)
            logs = {n: chain.log(n)[-800:] for n in chain.procs}
        assert set(want) <= set(seen), (sorted(set(want) - set(seen)), logs)
        for name, hw in want.items():
            assert seen[name] == {hw}, (name, seen[name])
        ours = {n for n in seen if 'segment_fusion' in n or 'hand_solver' in n}
        assert ours == set(want), sorted(ours - set(want))
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
