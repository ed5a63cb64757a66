"""A gyroscope spike through the live three-process chain over real DDS (virtual device ->
imu_driver -> segment_fusion -> hand_solver): the frame format clips it at full scale, the
gates reject it as saturated, the finger on that segment is invalid in exactly that frame,
and segment_fusion's /diagnostics name the segment (WARN) and count it."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

from handtrack_ros.core.model import FINGERS, SEGMENTS
from handtrack_ros.tools.live_chain import (ChainRecorder, LiveChain, frame_index,
                                            load_send_log, save_session_npz)
from handtrack_ros.tools.synthetic import synthetic_session

from test_live_e2e import _incomplete_frames, _session_frames, _start_chain, MAG_EVERY, RATE, \
    TAIL

SPIKE = 600                 # frame index of the spike (6 s; tracking from 4 s)


@pytest.fixture
def domain():
    return 90 + (os.getpid() % 5) * 2


def test_gyro_spike_through_the_chain(tmp_path, domain):
    duration = 9.0
    session = synthetic_session(duration, RATE, rest=4.0, seed=3, mag_every=MAG_EVERY)
    seg = SEGMENTS.index('F2d')
    session.imu.gyr[SPIKE, seg, 0] = 1e6          # clipped to +32767 counts by the device
    npz = save_session_npz(session.imu, tmp_path / 'session.npz')
    link = tmp_path / 'ttyHAND'
    send_log = tmp_path / 'send.csv'
    rec = None
    with LiveChain(domain, tmp_path / 'logs') as chain:
        try:
            rec = ChainRecorder(domain, raw=False)
            _start_chain(chain, link, 0.25)
            topics = {'forearm/imu/data_raw': (1, 2), 'segment_orientations': (1, 1),
                      'fingertips': (1, 1), 'initial_pose_event': (1, 1)}
            assert rec.wait_graph(topics, 30.0), 'graph did not come up: ' + \
                chain.log('segment_fusion')[-2000:]
            chain.start_device(npz, link, send_log, ['--loop', '--run-time',
                                                     str(duration + TAIL)])
            deadline = time.monotonic() + duration + 15.0
            while time.monotonic() < deadline:
                rec.spin_for(0.2)
                if not chain.alive('virtual_device'):
                    break
            rec.spin_for(1.0)
            chain.stop('virtual_device')
            data, log = rec.data, load_send_log(send_log)
        finally:
            if rec is not None:
                rec.close()
    n = len(session.imu)
    j0, stamps = _session_frames(log, data, n)
    st, _, _, valid = data.tip_arrays()
    keep = np.isin(st, stamps)
    st, valid = st[keep], valid[keep]
    idx = frame_index(st, stamps, RATE) + j0
    order = np.argsort(idx)
    idx, valid = idx[order], valid[order]
    tracking = idx > 4.0 * RATE + 5
    f2 = FINGERS.index('F2')
    spike = idx == SPIKE
    assert spike.sum() == 1
    assert not valid[spike, f2].any() and valid[spike][:, [0, 2, 3, 4]].all()
    # every other tracking frame valid; on a loaded machine a frame may be assembled
    # incomplete (a message later than the frame timeout): flagged and counted, never valid
    # on a guess, and not what this test judges — but never more of them than counted
    others = tracking & ~spike
    bad = int((others & ~valid.all(axis=1)).sum())
    incomplete = _incomplete_frames(data)
    assert bad <= incomplete and bad <= 0.05 * others.sum(), (bad, incomplete)
    gates = [d for d in data.diagnostics if d[1] == '/hand/segment_fusion: gates']
    assert gates and gates[-1][4]['rejected.F2d'] == 'gyr_saturated=1', gates[-1:]
    assert gates[-1][4]['rejected_samples_total'] == '1'
    warned = [d for d in gates if d[2] == 1]
    assert warned and all('F2d (gyr_saturated 1)' in d[3] for d in warned)
    assert gates[0][2] == 0 and gates[-1][2] == 0        # OK before and after the period
