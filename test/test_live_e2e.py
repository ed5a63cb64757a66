"""End to end over real DDS: virtual device -> imu_driver -> segment_fusion -> hand_solver
-> a subscriber standing in for the FES controller, each node its own process.

The fingertips must equal the offline batch pipeline run on the raw topics as the driver
published them (i.e. quantised through the frame format), and no frame may be lost at
100 Hz with 17 IMUs. The second test unplugs a finger strip in the virtual device.
"""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

from handtrack_ros.core.model import FINGERS, SEGMENTS, load_subject
from handtrack_ros.core.pipeline import run_batch
from handtrack_ros.tools.live_chain import (ChainRecorder, LiveChain, first_frame,
                                            frame_index, load_send_log, save_session_npz,
                                            separate_chain_matched)
from handtrack_ros.tools.synthetic import synthetic_session

RATE = 100.0
MAG_EVERY = 2
OUTPUT_DEPTH = 500                      # 5 s of fingertips and joint_states


def _start_chain(chain: LiveChain, link, diag_period: float = 1.0):
    chain.start_node('imu_driver', 'handtrack_ros.nodes.driver_node',
                     {'port': str(link), 'reconnect_interval': 0.05,
                      'diagnostics_period': diag_period})
    chain.start_node('segment_fusion', 'handtrack_ros.nodes.fusion_node',
                     {'rate': RATE, 'rate_from_stamps': False, 'mag_rate': RATE / MAG_EVERY,
                      'diagnostics_period': diag_period})
    # output_depth: the recorder (this process, on a loaded machine) may stall for a second;
    # fingertips' keep-last 5 of the FES contract would drop what it has not taken yet
    # (seen: 20 frames lost between 7.6 and 8.2 s), and the test judges the chain's losses
    chain.start_node('hand_solver', 'handtrack_ros.nodes.solver_node',
                     {'method': 'M2', 'diagnostics_period': diag_period,
                      'output_depth': OUTPUT_DEPTH})


# s played past the session (a second lap), so that closing the port at the end of
# playback cannot take frames of the session with it
TAIL = 0.5


def _session_frames(log, data, n: int):
    """(j0, stamps of frames j0..n-1): j0 is the first frame the driver received (frames
    the device wrote before the driver had opened the port are not part of the chain; a
    real device streams all the time). Asserts that no frame in between is missing."""
    order = np.asarray(data.raw_order)
    assert len(order) > 0, 'no raw IMU data received'
    j0 = first_frame(order, log['send_wall_ns'])
    # the driver polls for the port every 0.05 s (a few frames idle, up to ~0.5 s on a
    # loaded machine); the rest that remains must still cover the initial pose (3 s of 4 s)
    assert j0 <= 80, f'driver started {j0} frames late'
    # consecutive stamps, one per frame: a lost frame would leave a gap of two periods
    gaps = np.flatnonzero(np.diff(order) >= 1.5e9 / RATE)
    assert len(gaps) == 0, ('a frame is missing in the raw stamps', len(order),
                            [(int(i), int(order[i + 1] - order[i])) for i in gaps[:10]])
    assert len(order) >= n - j0, f'{n - j0 - len(order)} session frames never arrived'
    return j0, order[:n - j0]


def _incomplete_frames(data) -> int:
    """The fusion node's count of frames assembled with a segment missing (its last
    diagnostics)."""
    return max([int(d[4]['incomplete_frames_total']) for d in data.diagnostics
                if d[1].startswith('/hand/segment_fusion')
                and 'incomplete_frames_total' in d[4]], default=0)


def _drained(data, t_end: int) -> bool:
    """The driver's frame count reported after ``t_end`` (ns, perf_counter) is in the
    raw stamps received, and the newest of them in the fingertips."""
    link = [d for d in data.diagnostics[-100:]
            if d[1] == '/hand/imu_driver: serial link' and d[0] > t_end]
    return bool(link and data.tips and data.raw_order) and \
        len(data.raw_order) >= int(link[-1][4]['frames']) and \
        data.tips[-1][0] >= data.raw_order[-1]


def _run(tmp_path, domain, duration, unplug=(), diag_period=1.0, raw=True):
    session = synthetic_session(duration, RATE, rest=4.0, seed=3, mag_every=MAG_EVERY)
    npz = save_session_npz(session.imu, tmp_path / 'session.npz')
    link = tmp_path / 'ttyHAND'
    send_log = tmp_path / 'send.csv'
    rec = None
    with LiveChain(domain, tmp_path / 'logs') as chain:
        try:
            rec = ChainRecorder(domain, raw=raw)
            _start_chain(chain, link, diag_period)
            topics = {'forearm/imu/data_raw': (1, 2), 'f5d/imu/mag': (1, 1 + raw),
                      'segment_orientations': (1, 1), 'segment_orientations_6d': (1, 1),
                      'segment_orientations_m3': (1, 1),
                      'fingertips': (1, 1), 'initial_pose_event': (1, 1)}
            assert rec.wait_graph(topics, 30.0), 'graph did not come up: ' + \
                chain.log('segment_fusion')[-2000:] + chain.log('hand_solver')[-2000:]
            # and every writer has matched its readers: else the first frames are lost in
            # DDS discovery (seen under load: the first 40-110 frames, at any link)
            ok, seen = rec.wait_matched(separate_chain_matched(raw), 60.0)
            assert ok, 'the chain did not match up: ' + seen
            extra = ['--loop', '--run-time', str(duration + TAIL)]
            for u in unplug:
                extra += ['--unplug', u]
            chain.start_device(npz, link, send_log, extra)
            deadline = time.monotonic() + duration + 15.0
            while time.monotonic() < deadline:
                rec.spin_for(0.2)
                if not chain.alive('virtual_device'):
                    break
            # until what the driver received has come out of the solver (a loaded chain
            # and this recorder lag): its frame count after the device ended, as many raw
            # stamps here, and a fingertip of the newest
            t_end = time.perf_counter_ns()
            rec.spin_for(30.0, lambda: _drained(rec.data, t_end))
            rec.spin_for(0.2)
            chain.stop('virtual_device')
            return session, rec.data, load_send_log(send_log), chain
        finally:
            if rec is not None:
                rec.close()


@pytest.fixture
def domain():
    return 20 + (os.getpid() % 5) * 2


def test_live_chain_equals_batch_and_loses_nothing(tmp_path, domain):
    session, data, log, chain = _run(tmp_path, domain, 10.0)
    n = len(session.imu)
    assert len(log['seq']) >= n
    j0, stamps = _session_frames(log, data, n)
    n_sent = n - j0
    # every session frame sent since the driver opened the port reached the driver's topics,
    # the fusion and the solver
    assert all(s in data.raw for s in stamps.tolist()), chain.log('imu_driver')[-2000:]
    link = [d for d in data.diagnostics if d[1] == '/hand/imu_driver: serial link']
    assert link and link[-1][4]['lost_frames'] == '0'
    st, _, tips, valid = data.tip_arrays()
    keep = np.isin(st, stamps)
    st, tips, valid = st[keep], tips[keep], valid[keep]
    assert len(st) == n_sent, f'{n_sent - len(st)} frames lost between driver and solver'
    idx = frame_index(st, stamps, RATE)
    assert (idx >= 0).all() and len(set(idx.tolist())) == n_sent
    # the initial pose was detected live at the same sample as offline
    assert len(data.events) >= 1
    imu = data.raw_streams(RATE, stamps)
    assert imu.present.all()
    ref = run_batch(imu, load_subject(), methods=('M2',))['M2']
    ev_k = int(idx[np.flatnonzero(st == data.events[0])[0]])
    assert all(e not in stamps for e in data.events[1:])    # later laps only
    assert ev_k == int(np.argmax(ref.valid.all(axis=1)))
    live_tips = np.full((n_sent, 5, 3), np.nan)
    live_valid = np.zeros((n_sent, 5), bool)
    live_tips[idx] = tips
    live_valid[idx] = valid
    both = live_valid & ref.valid
    # validity may differ only for the frames between the event and its arrival
    assert np.count_nonzero(live_valid != ref.valid) <= 5 * 3
    assert both.sum() > 0.5 * both.size
    err = np.linalg.norm(live_tips - ref.fingertips, axis=-1)[both]
    assert err.max() < 1e-3, f'live vs batch: max {err.max() * 1e3:.3f} mm'
    # and the tracking itself is sound against the synthetic truth (a few mm)
    truth = session.truth.fingertips[j0:]
    terr = np.linalg.norm(live_tips - truth, axis=-1)[both]
    assert np.median(terr) < 5e-3
    # diagnostics of both nodes arrived and say tracking
    names = {d[1] for d in data.diagnostics}
    assert {'/hand/segment_fusion: frames', '/hand/segment_fusion: state',
            '/hand/hand_solver: tracking'} <= names
    last_state = [d for d in data.diagnostics if d[1] == '/hand/segment_fusion: state'][-1]
    assert last_state[4]['state'] == 'tracking'


def test_unplugged_strip_is_flagged_and_resumes(tmp_path, domain):
    start, end = 6.0, 8.0
    session, data, log, chain = _run(tmp_path, domain + 1, 11.0, unplug=[f'F2:{start}:{end}'],
                                     diag_period=0.25, raw=False)
    n = len(session.imu)
    j0, stamps = _session_frames(log, data, n)
    st, recv, tips, valid = data.tip_arrays()
    keep = np.isin(st, stamps)
    st, recv, valid = st[keep], recv[keep], valid[keep]
    miss = np.flatnonzero(~np.isin(stamps, st))
    assert len(st) == n - j0, (len(st), n - j0, 'missing frames', miss[:5].tolist(),
                               miss[-5:].tolist(), len(data.tips))
    idx = frame_index(st, stamps, RATE) + j0
    assert (idx >= j0).all()
    order = np.argsort(idx)
    idx, recv, valid = idx[order], recv[order], valid[order]
    f2_bits = sum(1 << SEGMENTS.index(s) for s in ('F2p', 'F2m', 'F2d'))
    unplugged = (log['present_mask'][idx] & f2_bits) == 0
    assert unplugged.sum() == int(round((end - start) * RATE))
    tracking = idx > 4.0 * RATE + 5
    f2 = FINGERS.index('F2')
    others = [i for i in range(5) if i != f2]
    # flagged in the very first frame without the strip, for every such frame
    assert not valid[unplugged, f2].any(), idx[unplugged & valid[:, f2]]
    # the other fingers go on (on a loaded machine a frame may be assembled incomplete, a
    # message later than the frame timeout: flagged and counted, never valid on a guess;
    # such frames beyond the unplugged ones are allowed, never more than were counted)
    excess = _incomplete_frames(data) - int(unplugged.sum())
    late = tracking & ~valid[:, others].all(axis=1)
    late |= tracking & (idx < start * RATE) & ~valid.all(axis=1)
    assert late.sum() <= max(excess, 0) and late.sum() <= 0.05 * tracking.sum(), \
        (int(late.sum()), excess)
    # plugged back after more than hold_time (50 ms): the strip's filters were
    # re-initialised, so the finger stays invalid until the next initial pose re-anchors
    # it (this session has its initial pose at the start only); the others go on
    back = ~unplugged & tracking & (idx > end * RATE)
    assert back.sum() > 100
    assert not valid[back, f2].any()
    # the diagnostics said so while it was out, and not after. Judged by their order, not
    # by receive-time windows: a loaded chain's statuses describe frames a second old
    # (a status received 0.3 s into the unplug said 'all strips present'); causality
    # bounds them: none can say the strip is out before the device unplugged it, or back
    # before it was plugged back
    t_send = dict(zip(log['index'].tolist(), log['send_mono_ns'].tolist()))
    t0, t1 = t_send[int(start * RATE)], t_send[int(end * RATE) - 1]
    strips = [d for d in data.diagnostics if d[1] == '/hand/segment_fusion: strips']
    out = [k for k, d in enumerate(strips) if 'F2' in d[4]['missing_strips_now']]
    assert out, [d[4]['missing_strips_now'] for d in strips]
    k0, k1 = out[0], out[-1]
    assert strips[k0][0] > t0
    assert all('F2' in d[3] and d[4]['missing_strips_now'] == 'F2'
               for d in strips[k0:k1 + 1]), [d[4]['missing_strips_now'] for d in strips]
    after = strips[k1 + 1:]
    assert after and all(d[4]['missing_strips_now'] == 'none' for d in after)
    t_back = after[0][0]
    assert t_back > t1
    gates = [d for d in data.diagnostics if d[1] == '/hand/segment_fusion: gates'
             and d[0] > t_back]
    assert gates and all(d[4]['awaiting_initial_pose'] == 'F2p F2m F2d'
                         and d[4]['filter_resets_total'] == '3' for d in gates)
    # hand_solver: from its first status naming F2 (after the unplug) until the strip is
    # plugged back, every status names it (frames of the unplug, in order)
    solver = [d for d in data.diagnostics if d[1] == '/hand/hand_solver: tracking']
    named = [k for k, d in enumerate(solver) if 'F2' in d[3]]
    assert named and solver[named[0]][0] > t0
    assert all('F2' in d[3] for d in solver[named[0]:] if d[0] < t1), \
        [d[3] for d in solver]
