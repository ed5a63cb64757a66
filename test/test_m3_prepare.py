"""M3's start at the initial pose: what m3.prepare builds ahead is what the aligning frame
uses (no new work then), and the cached structure gives the numbers built afresh."""
import numpy as np

from handtrack_ros.core import m3
from handtrack_ros.core.model import load_subject
from handtrack_ros.core.pipeline import FusionStage
from handtrack_ros.tools.synthetic import synthetic_session


def _run(model, rate=100.0):
    imu = synthetic_session(4.0, rate, rest=3.5, seed=3, noise=True).imu
    fu = FusionStage(model, rate, rate)
    out, events = [], 0
    for k in range(len(imu.t)):
        q6, q9, q3, valid, ev = fu.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k],
                                          imu.present[k])
        events += ev is not None
        out.append(q3)
    return np.array(out), fu.mount.copy(), events


def test_prepare_covers_the_aligning_frame_and_keeps_the_numbers():
    model = load_subject()
    m3._POSE_STRUCT.clear()
    cold = _run(model)                       # built at the aligning frame
    assert cold[2] == 1 and len(m3._POSE_STRUCT) == 1
    m3._POSE_STRUCT.clear()
    m3.prepare(model.initial_pose_relative())
    assert len(m3._POSE_STRUCT) == 1
    warm = _run(model)                       # taken from the cache
    assert len(m3._POSE_STRUCT) == 1         # the aligning frame found it: nothing new
    assert np.array_equal(cold[0], warm[0], equal_nan=True)
    assert np.array_equal(cold[1], warm[1])
    assert np.isfinite(warm[0][-1]).all()     # M3 is running after the pose


def test_prepare_does_nothing_without_the_pose_prior():
    m3._POSE_STRUCT.clear()
    m3.prepare(load_subject().initial_pose_relative(), m3.M3Params(pose_sd=0.0))
    assert len(m3._POSE_STRUCT) == 0


def test_cached_structure_is_read_only():
    m3._POSE_STRUCT.clear()
    m3.prepare(load_subject().initial_pose_relative())
    seg_i, ax_i, S, G = next(iter(m3._POSE_STRUCT.values()))
    for arr in (seg_i, ax_i, S, G):
        assert not arr.flags.writeable
