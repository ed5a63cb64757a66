"""Shared fixtures of the test suite."""
from __future__ import annotations

import os
from pathlib import Path
import shutil
import tempfile

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
_LOG_DIR_VAR = 'ROS_LOG_DIR'
_own_log_dir: list[str] = []


def pytest_configure(config) -> None:
    """ROS's log files (every rclpy context, in this process and in the nodes it starts)
    go to a folder of the run's own, removed at its end, unless ROS_LOG_DIR is set: by
    default they go to ~/.ros/log, and rclpy.init fails outright when HOME is unset or
    not writable (a CI runner's service account, env -i)."""
    if not os.environ.get(_LOG_DIR_VAR):
        d = tempfile.mkdtemp(prefix='handtrack-test-roslog-')
        os.environ[_LOG_DIR_VAR] = d
        _own_log_dir.append(d)


def pytest_unconfigure(config) -> None:
    for d in _own_log_dir:
        if os.environ.get(_LOG_DIR_VAR) == d:
            del os.environ[_LOG_DIR_VAR]
        shutil.rmtree(d, ignore_errors=True)
    _own_log_dir.clear()


@pytest.fixture
def ctx(request):
    """An rclpy context of its own on the test module's ``DOMAIN`` (its ROS domain id),
    for nodes built inside the test process; shut down after the test."""
    import rclpy
    c = rclpy.Context()
    rclpy.init(context=c, domain_id=request.module.DOMAIN)
    yield c
    rclpy.shutdown(context=c)


@pytest.fixture(scope='session')
def broad_dir() -> Path:
    """The BROAD subset (CC BY 4.0, see its README) kept with the tests, so that a clone
    anywhere has it; the same files as the workspace's shared/data/broad."""
    d = ROOT / 'test' / 'data' / 'broad'
    if not (d / '01_undisturbed_slow_rotation_A.npz').is_file():
        raise FileNotFoundError(f'BROAD test data expected at {d}')
    return d


def rz(a):
    """Rotation matrix about z (independent of the package's quaternion code)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
