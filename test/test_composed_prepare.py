"""hand_composed's start-up work (no DDS traffic: a node in this process on an idle pty)."""
import os
import time
import tty

import numpy as np
import pytest
from rclpy.parameter import Parameter

from handtrack_ros.driver.stream import DriverStream
from handtrack_ros.driver.virtual_device import VirtualDevice
from handtrack_ros.tools.synthetic import synthetic_session

DOMAIN = 130 + os.getpid() % 10


def _node(ctx, **params):
    from handtrack_ros.nodes.composed import HandComposedNode
    master, slave = os.openpty()
    tty.setraw(slave)
    over = [Parameter('port', value=os.ttyname(slave))]
    over += [Parameter(k, value=v) for k, v in params.items()]
    return HandComposedNode(context=ctx, parameter_overrides=over), (master, slave)


def _close(node, fds):
    node._loop.stop()
    node.destroy_node()
    for fd in fds:
        os.close(fd)


@pytest.mark.parametrize('method', ['M2', 'M3', 'B'])
def test_rates_configured_the_fusion_stage_is_built_before_the_first_frame(ctx, method):
    node, fds = _node(ctx, rate=100.0, mag_rate=100.0, method=method)
    try:
        pre = node._prebuilt
        assert pre is not None and node.fusion is None
        assert node.out._raw_markers is not None          # the marker template, too
        dev = VirtualDevice(synthetic_session(0.2, 100.0, rest=1.0, seed=1).imu)
        ds = DriverStream()
        for k in range(len(dev)):
            for s in ds.feed(dev.frame(k), 1_000_000_000 + k * 10_000_000):
                node._on_sample(s)
        assert node.fusion is pre and node._prebuilt is None
        assert node.frames == len(dev)
    finally:
        _close(node, fds)


def test_rates_measured_the_fusion_stage_is_built_at_the_first_frames(ctx):
    node, fds = _node(ctx)
    try:
        assert node._prebuilt is None
        dev = VirtualDevice(synthetic_session(2.5, 100.0, rest=3.0, seed=1).imu)
        ds = DriverStream()
        for k in range(len(dev)):
            for s in ds.feed(dev.frame(k), 1_000_000_000 + k * 10_000_000):
                node._on_sample(s)
        assert node.fusion is not None
        assert np.isclose(node.fusion.rate, 100.0, rtol=0.02)
    finally:
        _close(node, fds)


def test_timing_log_written_at_shutdown_one_row_per_frame(ctx, tmp_path):
    """``timing_log``: at shutdown a .npy table, one row per processed frame (stamp, read,
    processing start, end), times rising within each row."""
    path = tmp_path / 'composed_timing.npy'
    node, fds = _node(ctx, rate=100.0, mag_rate=100.0, timing_log=str(path))
    dev = VirtualDevice(synthetic_session(0.2, 100.0, rest=1.0, seed=1).imu)
    ds = DriverStream()
    stamps = []
    try:
        for k in range(len(dev)):
            for s in ds.feed(dev.frame(k), 1_000_000_000 + k * 10_000_000):
                node._on_samples([s], time.perf_counter_ns())
                stamps.append(s.stamp_ns)
    finally:
        _close(node, fds)
    table = np.load(path)
    assert table.shape == (len(stamps), 4), table.shape
    assert np.array_equal(table[:, 0], stamps)
    assert np.all(np.diff(table[:, 1:], axis=1) >= 0)
