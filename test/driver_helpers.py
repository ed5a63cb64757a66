"""Shared helpers of the driver tests (subprocesses, calibration, expected values)."""
from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np

from handtrack_ros.core.quaternion import qnormalize
from handtrack_ros.driver.calibration import Calibration, SensorCalibration, SENSORS

ROOT = Path(__file__).resolve().parents[1]


def nonidentity_calibration(seed: int = 0) -> Calibration:
    """A plausible calibration (biases, gains, small non-orthogonality, small alignment
    rotations), so tests see that the device inverts and the driver applies it."""
    rng = np.random.default_rng(seed)
    sensors = {}
    for k, s in enumerate(SENSORS):
        unit = (0.2, 0.02, 5e-6)[k]
        mis = np.tile(np.eye(3), (17, 1, 1))
        mis[:, 1, 0] = rng.normal(0, 0.01, 17)
        mis[:, 2, :2] = rng.normal(0, 0.01, (17, 2))
        q = np.zeros((17, 4))
        q[:, 0] = 1.0
        q[:, 1:] = rng.normal(0, 0.02, (17, 3))
        sensors[s] = SensorCalibration(rng.normal(0, unit, (17, 3)),
                                       rng.uniform(0.95, 1.05, (17, 3)), mis, qnormalize(q))
    return Calibration(sensors)


def env(domain: int | None = None) -> dict[str, str]:
    e = dict(os.environ)
    e['PYTHONPATH'] = str(ROOT) + os.pathsep + e.get('PYTHONPATH', '')
    e['PYTHONUNBUFFERED'] = '1'
    e['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    # a node that cannot start exits at once instead of waiting up to 2 s for a /rosout
    # subscriber (runtime.rosout_wait; test_faults_startup's /rosout test sets its own)
    e.setdefault('HANDTRACK_ROSOUT_WAIT', '0')
    if domain is not None:
        e['ROS_DOMAIN_ID'] = str(domain)
    return e


def spawn(module: str, args: list[str], domain: int | None, log: Path,
          own_session: bool = True) -> subprocess.Popen:
    """``python -m module args`` in its own process group, output to ``log``; in a session
    of its own (``own_session``, as a node started by a launch tool of its own) or in the
    test runner's session (and so, under the kernel's autogroup scheduling, its CPU group:
    as a node started from the chain's terminal or launch file)."""
    fh = open(log, 'wb')
    if own_session:
        group = {'start_new_session': True}
    elif sys.version_info >= (3, 11):
        group = {'process_group': 0}
    else:                                   # Python 3.10: no process_group
        group = {'preexec_fn': os.setpgrp}
    return subprocess.Popen([sys.executable, '-m', module, *args], cwd=ROOT, env=env(domain),
                            stdout=fh, stderr=subprocess.STDOUT, **group)


def kill(proc: subprocess.Popen | None, timeout: float = 5.0) -> None:
    """SIGINT the process group, then SIGKILL if it does not end."""
    if proc is None or proc.poll() is not None:
        return
    for sig in (signal.SIGINT, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout)
            return
        except subprocess.TimeoutExpired:
            continue


def wait_for(pred, timeout: float, step: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())
