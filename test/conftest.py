"""Shared fixtures of the test suite."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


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
