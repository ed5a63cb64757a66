"""Start-up errors: one line on stderr naming the parameter or file and the rule, exit code
1, no traceback, and nothing touched: the serial port is not opened (a pty whose terminal
settings the driver would change when opening it) and the capture file is not created.

One test per class of error (wrong type, out of range, not one of the choices, missing
file, unreadable file, a folder instead of a file, an output file in a missing folder,
unknown parameter from a params file and from the command line), for each node where it
applies. The line comes from the node's own logger, so /rosout carries it too (last test).
"""
from __future__ import annotations

import ctypes
import os
from pathlib import Path
import subprocess
import sys
import termios
import time

import pytest

from driver_helpers import env, ROOT
from handtrack_ros.core.pipeline import METHODS

DOMAIN = 50 + (os.getpid() % 10)
MODULES = {'imu_driver': 'handtrack_ros.nodes.driver_node',
           'segment_fusion': 'handtrack_ros.nodes.fusion_node',
           'hand_solver': 'handtrack_ros.nodes.solver_node',
           'hand_composed': 'handtrack_ros.nodes.composed'}
WITH_PORT = ('imu_driver', 'hand_composed')
ROOT_USER = os.geteuid() == 0


class Pty:
    """A pseudo-terminal: its terminal settings change when a serial driver opens it."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        self.path = os.ttyname(self.slave)
        self.attrs = termios.tcgetattr(self.slave)

    def touched(self) -> bool:
        return termios.tcgetattr(self.slave) != self.attrs

    def close(self) -> None:
        os.close(self.slave)
        os.close(self.master)


@pytest.fixture
def pty():
    p = Pty()
    yield p
    p.close()


def start(node: str, args: list[str], pty: Pty, tmp_path: Path, timeout: float = 30.0,
          unprivileged: bool = False):
    """Run ``node`` with ``args`` (after ``--ros-args``); for a node with a port, on the
    pty and (the driver) with a capture file; ``unprivileged``: as root, without the
    capabilities to read any file. Returns (code, stdout, stderr lines)."""
    extra = []
    if node in WITH_PORT:
        extra += ['-p', f'port:={pty.path}']
    if node == 'imu_driver':
        extra += ['-p', f'record_file:={tmp_path / "capture.htcap"}']
    p = subprocess.run([sys.executable, '-m', MODULES[node], '--ros-args', '-r',
                        '__ns:=/hand', *extra, *args], cwd=ROOT, env=env(DOMAIN),
                       capture_output=True, timeout=timeout,
                       preexec_fn=_without_file_override if unprivileged and ROOT_USER else None)
    err = [ln for ln in p.stderr.decode(errors='replace').splitlines() if ln.strip()]
    return p.returncode, p.stdout.decode(errors='replace'), err


def assert_one_line(node, args, pty, tmp_path, *says, unprivileged: bool = False):
    code, out, err = start(node, args, pty, tmp_path, unprivileged=unprivileged)
    text = '\n'.join(err) + out
    assert code == 1, text
    assert len(err) == 1, text
    assert 'Traceback' not in text, text
    assert err[0].startswith('[FATAL]') and f'{node}: ' in err[0], err[0]
    for s in says:
        assert s in err[0], err[0]
    assert not pty.touched(), 'the port was opened'
    assert not (tmp_path / 'capture.htcap').exists(), 'the capture file was created'
    return err[0]


def test_a_good_start_opens_the_port_and_creates_the_capture(tmp_path, pty):
    """The checks below could fail: with good parameters the driver opens the pty (its
    settings change) and creates the capture file."""
    p = subprocess.Popen([sys.executable, '-m', MODULES['imu_driver'], '--ros-args',
                          '-p', f'port:={pty.path}', '-p',
                          f'record_file:={tmp_path / "capture.htcap"}'],
                         cwd=ROOT, env=env(DOMAIN), stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)
    try:
        end = time.monotonic() + 20
        while time.monotonic() < end and not pty.touched():
            time.sleep(0.1)
    finally:
        p.terminate()
        p.wait(15)
    assert pty.touched()
    assert (tmp_path / 'capture.htcap').exists()


WRONG_TYPE = [('imu_driver', 'expected_rate'), ('segment_fusion', 'rate'),
              ('hand_solver', 'marker_rate'), ('hand_composed', 'rate')]


@pytest.mark.parametrize('node,param', WRONG_TYPE)
def test_wrong_type(tmp_path, pty, node, param):
    assert_one_line(node, ['-p', f'{param}:=fast'], pty, tmp_path,
                    f"parameter '{param}' = 'fast' has the wrong type: expected a number")


def test_wrong_type_integer_and_bool(tmp_path, pty):
    assert_one_line('hand_composed', ['-p', 'warmup_frames:=2.5'], pty, tmp_path,
                    "parameter 'warmup_frames' = 2.5 has the wrong type: expected an integer")
    assert_one_line('hand_solver', ['-p', 'subject_file:=12'], pty, tmp_path,
                    "parameter 'subject_file' = 12 has the wrong type: expected a string")


@pytest.mark.parametrize('node,arg,says', [
    ('imu_driver', 'expected_rate:=-5.0', "parameter 'expected_rate' = -5.0 is out of range "
                                          "[1.0, 2000.0]"),
    ('imu_driver', 'qos_depth:=0', "parameter 'qos_depth' = 0 is out of range [1, 1000]"),
    ('segment_fusion', 'rate:=-5.0', "parameter 'rate' = -5.0 is out of range [1.0, 5000.0]"),
    ('hand_solver', 'marker_rate:=-1.0', "parameter 'marker_rate' = -1.0 is out of range "
                                         "[0.0, 1000.0]"),
    ('hand_composed', 'baud:=5', "parameter 'baud' = 5 is out of range [9600, 12000000]"),
    ('hand_composed', 'initial_pose.duration:=.nan', "parameter 'initial_pose.duration' = nan "
                                                     "is out of range [0.1, 60.0]"),
])
def test_out_of_range(tmp_path, pty, node, arg, says):
    assert_one_line(node, ['-p', arg], pty, tmp_path, says)


def test_an_integer_for_a_number_is_taken(tmp_path, pty):
    """``-p rate:=200`` (an integer for a floating-point parameter) is not an error."""
    code, out, err = start('segment_fusion', ['-p', 'rate:=200', '-p', 'marker_rat:=1'],
                           pty, tmp_path)
    assert code == 1 and len(err) == 1 and 'unknown parameter marker_rat' in err[0], err


@pytest.mark.parametrize('node', ['hand_solver', 'hand_composed'])
def test_bad_method(tmp_path, pty, node):
    assert_one_line(node, ['-p', 'method:=M9'], pty, tmp_path,
                    f"parameter 'method' = 'M9' is not one of {', '.join(METHODS)}")


def test_bad_choice(tmp_path, pty):
    assert_one_line('segment_fusion', ['-p', 'sensor_qos:=fast'], pty, tmp_path,
                    "parameter 'sensor_qos' = 'fast' is not one of reliable, best_effort")


FILES = [('imu_driver', 'calibration_file', 'a calibration YAML file'),
         ('segment_fusion', 'subject_file', 'a subject YAML file'),
         ('hand_solver', 'subject_file', 'a subject YAML file'),
         ('hand_composed', 'subject_file', 'a subject YAML file'),
         ('hand_composed', 'calibration_file', 'a calibration YAML file')]


@pytest.mark.parametrize('node,param,what', FILES)
def test_missing_file(tmp_path, pty, node, param, what):
    f = tmp_path / 'nothing.yaml'
    assert_one_line(node, ['-p', f'{param}:={f}'], pty, tmp_path,
                    f"parameter '{param}' = '{f}' does not exist, expected {what}")


@pytest.mark.parametrize('node,param,what', FILES)
def test_folder_instead_of_a_file(tmp_path, pty, node, param, what):
    assert_one_line(node, ['-p', f'{param}:={tmp_path}'], pty, tmp_path,
                    f"parameter '{param}' = '{tmp_path}' is a directory, expected {what}")


PR_CAPBSET_DROP = 24                                   # <linux/prctl.h>
CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH = 1, 2           # <linux/capability.h>


def _without_file_override() -> None:
    """In the child before exec: drop the capabilities by which root reads any file from
    the bounding set, so that root's program after exec has them neither (mode bits then
    apply to root too, access(2) included)."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH):
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), f'prctl(PR_CAPBSET_DROP, {cap})')


@pytest.mark.parametrize('node,param,what', FILES[:2])
def test_unreadable_file(tmp_path, pty, node, param, what):
    """A file of mode 0. Root reads any file (a CI runner runs as root): there the node
    runs without the capabilities that allow it, as any other user would."""
    f = tmp_path / 'locked.yaml'
    f.write_text('{}\n')
    f.chmod(0)
    code = (f'import os; os.open({str(f)!r}, os.O_RDONLY)')
    probe = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                           timeout=30, preexec_fn=_without_file_override if ROOT_USER else None)
    assert probe.returncode != 0 and 'PermissionError' in probe.stderr, probe.stderr
    assert_one_line(node, ['-p', f'{param}:={f}'], pty, tmp_path,
                    f"parameter '{param}' = '{f}' is not readable, expected {what}",
                    unprivileged=True)


def test_bad_yaml_content(tmp_path, pty):
    f = tmp_path / 'subject.yaml'
    f.write_text('- just\n- a list\n')
    assert_one_line('hand_composed', ['-p', f'subject_file:={f}'], pty, tmp_path,
                    str(f), 'expected a mapping')


@pytest.mark.parametrize('param,value,says', [
    ('record_file', '{tmp}/no/such/dir/c.htcap', "folder '{tmp}/no/such/dir' does not exist"),
    ('record_file', '{tmp}', "is a directory, expected a capture file to write"),
])
def test_driver_output_file(tmp_path, pty, param, value, says):
    v = value.format(tmp=tmp_path)
    code, out, err = start('imu_driver', ['-p', f'{param}:={v}'], pty, tmp_path)
    assert code == 1 and len(err) == 1, err
    assert f"parameter '{param}' = '{v}'" in err[0] and says.format(tmp=tmp_path) in err[0]
    assert not pty.touched()


def test_composed_timing_log_in_a_missing_folder(tmp_path, pty):
    f = tmp_path / 'no' / 'timing.npy'
    assert_one_line('hand_composed', ['-p', f'timing_log:={f}'], pty, tmp_path,
                    f"parameter 'timing_log' = '{f}': folder")


@pytest.mark.parametrize('node', list(MODULES))
def test_unknown_parameter_on_the_command_line(tmp_path, pty, node):
    assert_one_line(node, ['-p', 'marker_rat:=10.0'], pty, tmp_path,
                    'unknown parameter marker_rat (known: ')


@pytest.mark.parametrize('node', list(MODULES))
def test_unknown_parameter_in_a_params_file(tmp_path, pty, node):
    f = tmp_path / 'params.yaml'
    f.write_text(f'/**/{node}:\n  ros__parameters:\n    diagnostics_period: 1.0\n'
                 f'    reconect_interval: 0.5\n')
    assert_one_line(node, ['--params-file', str(f)], pty, tmp_path,
                    'unknown parameter reconect_interval (known: ')


@pytest.mark.parametrize('make,says', [
    (lambda d: d / 'none.yaml', 'does not exist'),
    (lambda d: d, 'is a directory, expected a YAML file'),
])
def test_params_file_missing_or_a_folder(tmp_path, pty, make, says):
    """Checked before rcl parses the arguments (rcl's own error is several lines)."""
    f = make(tmp_path)
    code, out, err = start('hand_solver', ['--params-file', str(f)], pty, tmp_path)
    assert code == 1 and len(err) == 1, err
    assert f"--params-file '{f}' {says}" in err[0], err[0]


@pytest.mark.parametrize('node,arg,says', [
    ('hand_solver', 'method:=M9', "parameter 'method' = 'M9' is not one of"),
    ('segment_fusion', 'rate:=fast', "parameter 'rate' = 'fast' has the wrong type"),
])
def test_start_up_error_reaches_rosout_and_stderr(tmp_path, node, arg, says):
    """The node's own logger says it (``hand.<node>``, as the node is named in /hand): one
    FATAL line on stderr and the same message on /rosout, where rqt_console or a log
    aggregator listening at the time receives it; exit code 1 all the same. The node
    waits for the listener to be discovered (``HANDTRACK_ROSOUT_WAIT``, here long enough
    for a loaded machine) and exits 1 s after it appeared."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    import rclpy
    from rcl_interfaces.msg import Log
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    domain = 132 + os.getpid() % 2
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain)
    listener = rclpy.create_node('rosout_listener', context=ctx, enable_rosout=False)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(listener)
    logs: list = []
    listener.create_subscription(Log, '/rosout', logs.append, QoSProfile(
        depth=1000, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    try:
        e = env(domain)
        e['HANDTRACK_ROSOUT_WAIT'] = '20'      # discovery under load: up to 2 s seen
        p = subprocess.Popen([sys.executable, '-m', MODULES[node], '--ros-args', '-r',
                              '__ns:=/hand', '-p', arg], cwd=ROOT, env=e,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        end = time.monotonic() + 40.0
        while p.poll() is None and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
        out, err = p.communicate(timeout=10)
        for _ in range(25):                       # anything still in flight
            ex.spin_once(timeout_sec=0.02)
    finally:
        listener.destroy_node()
        rclpy.try_shutdown(context=ctx)
    lines = [ln for ln in err.decode(errors='replace').splitlines() if ln.strip()]
    assert p.returncode == 1, (out, lines)
    assert len(lines) == 1 and lines[0].startswith('[FATAL]'), lines
    assert f'[hand.{node}]: {node}: ' in lines[0] and says in lines[0], lines[0]
    fatal = [m for m in logs if m.name == f'hand.{node}' and m.level == Log.FATAL]
    assert len(fatal) == 1, [(m.name, m.level, m.msg) for m in logs]
    assert fatal[0].msg.startswith(f'{node}: ') and says in fatal[0].msg, fatal[0].msg
    assert fatal[0].msg in lines[0]
