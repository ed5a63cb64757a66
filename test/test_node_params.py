"""Parameter files of the nodes: every key in config/<node>.yaml is a parameter the node
declares (it starts with the file), and a key it does not know stops it with a message
naming the key (rclpy alone would ignore it and run on the default)."""
import os
import subprocess
import sys
import time

import pytest

from driver_helpers import ROOT, env

NODES = [('handtrack_ros.nodes.driver_node', 'imu_driver'),
         ('handtrack_ros.nodes.fusion_node', 'segment_fusion'),
         ('handtrack_ros.nodes.solver_node', 'hand_solver'),
         ('handtrack_ros.nodes.composed', 'hand_composed')]
DOMAIN = 60 + (os.getpid() % 5)


def _start(module, extra):
    # a port that does not exist: the driver and the composed node wait for it (retrying)
    return subprocess.Popen([sys.executable, '-m', module, '--ros-args', '-r', '__ns:=/hand',
                             '--params-file', str(ROOT / 'config' / f'{module_name(module)}.yaml'),
                             *extra], cwd=ROOT, env=env(DOMAIN), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)


def module_name(module):
    return dict(NODES)[module]


@pytest.mark.parametrize('module,name', NODES)
def test_config_file_keys_are_declared_and_typos_refused(module, name):
    port = [] if name not in ('imu_driver', 'hand_composed') else [
        '-p', 'port:=/nonexistent/ttyHAND', '-p', 'reconnect_interval:=0.5']
    good = _start(module, port)
    bad = _start(module, port + ['-p', 'marker_rat:=10.0'])
    try:
        out_bad, _ = bad.communicate(timeout=30)
        time.sleep(2.0)                     # the good one is still running
        assert good.poll() is None, good.communicate(timeout=5)[0].decode(errors='replace')
    finally:
        if good.poll() is None:
            good.terminate()
        out_good, _ = good.communicate(timeout=15)
        if bad.poll() is None:
            bad.kill()
    text = out_bad.decode(errors='replace')
    assert bad.returncode == 1, text
    assert f'{name}: unknown parameter marker_rat' in text, text
    assert 'unknown parameter' not in out_good.decode(errors='replace')


@pytest.mark.parametrize('bad,says', [
    (['-p', 'calibration_file:=/nonexistent/cal.yaml'], '/nonexistent/cal.yaml'),
    (['-p', 'record_file:=/nonexistent/dir/x.htcap'], "'record_file'"),
])
def test_driver_configuration_error_stops_with_a_message(bad, says):
    p = _start('handtrack_ros.nodes.driver_node', ['-p', 'port:=/nonexistent/ttyHAND'] + bad)
    out, _ = p.communicate(timeout=30)
    text = out.decode(errors='replace')
    assert p.returncode == 1, text
    assert 'imu_driver: ' in text and says in text, text
