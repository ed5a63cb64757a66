"""Fault injection into the separate chain over real DDS: ``segment_fusion`` and
``hand_solver`` as their own processes, the 34 raw topics published from this process
(rclpy, serialised messages paced on a monotonic schedule at 100 Hz) from a synthetic
session that starts with a 6 s still initial pose.

One run of the chain carries every fault, each far enough from the next (>= 0.5 s of clean
data) to be judged on its own: gaps of all segments of 1, 3, 5 frames; frames whose
messages are interleaved with the next frame's; every message of a window sent twice, some
again 3 frames later; then the long faults, which re-initialise the segments they concern
(more than hold_time, 50 ms, of missing samples): the F2 strip out for 1 s and back, gaps
of 30 frames and 1 s. The session has its initial pose at the start only, so a segment
re-initialised stays invalid to the end (nothing re-anchors it). The tests then check
which fingertip frames came out and which were invalid, that every fingertip is valid again
within 2 frames after the data of a short fault returns and invalid from the return of a
long one on, that the fingertips equal the offline batch pipeline run on the data that was
sent (the same frames and time stamps, the strip absent), that every fingertip flagged
valid stays within 2 cm of the fault-free run, and the drop counters in /diagnostics.
"""
from __future__ import annotations

import os
import shutil
import time

import numpy as np
import pytest

from handtrack_ros.core.model import FINGERS, SEGMENTS, load_subject
from handtrack_ros.core.pipeline import run_batch
from handtrack_ros.core.session import ImuStreams
from handtrack_ros.tools.live_chain import ChainRecorder, LiveChain
from handtrack_ros.tools.synthetic import synthetic_session

RATE = 100.0
P = 10_000_000
T0 = 5_000 * 1_000_000_000                  # stamp of frame 0, ns
DURATION = 21.0
NSEG = len(SEGMENTS)
REST = 6.0                                  # s of still initial pose (3 s needed, margin
#                                             for a frame cut under load, which restarts it)
GAPS = [(800, 1), (900, 3), (1000, 5), (1650, 30), (1800, 100)]   # (first frame, frames)
SHORT = 3                                   # GAPS[:SHORT] are bridged (<= hold, 5 frames)
STRIP = ('F2', 1450, 1550)                  # strip, first frame out, first frame back
STRIP_SEGS = tuple(SEGMENTS.index(f'F2{x}') for x in 'pmd')
REORDER = (1100, 1200)                      # frame k's second half after frame k+1's first
DUPS = (1250, 1350)                         # every message twice; k % 10 == 0 also at k+3
LONG_BACK = GAPS[SHORT][0] + GAPS[SHORT][1]  # from here on every segment is re-initialised
TRACKING_FROM = 700                         # well after the initial pose
# the fusion's frame_timeout, periods (its default); this process being held up under load
# in the middle of a frame for longer than half of it may cut that frame (see Run.stalled)
FRAME_TIMEOUT = 3.0
STALL = 0.5 * FRAME_TIMEOUT / RATE
# The chain runs in real time (a 100 Hz stream, the fusion's frame timeout in wall time):
# on a loaded machine each process's fair share (a fifth of a core at load 10 on two cores)
# is less than the fusion needs, and whole frames were cut or lost. So the two nodes and
# this process, while it sends, run under SCHED_FIFO at this priority (process.realtime_
# priority, as on a clinic PC) where allowed (root or an rtprio limit); where refused,
# under normal scheduling, as before (logged, and in the failure messages).
RT_PRIORITY = 10


def _realtime_while_sending(priority: int) -> str:
    """Every thread of this process under SCHED_FIFO at ``priority`` ('fifo:N'), or
    'other' if refused."""
    from handtrack_ros.nodes.runtime import set_process_realtime
    return set_process_realtime(priority)


def _realtime_prefix(priority: int) -> list[str]:
    """``chrt -f N`` to start a program (bag_play, which has no process.* parameters) under
    SCHED_FIFO, if this process may use it; else nothing (normal scheduling)."""
    chrt = shutil.which('chrt')
    if chrt is None:
        return []
    try:
        old = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        os.sched_setscheduler(0, old[0], old[1])
    except OSError:
        return []
    return [chrt, '-f', str(priority)]


def _normal_scheduling() -> None:
    """Every thread of this process back under SCHED_OTHER."""
    for tid in os.listdir('/proc/self/task'):
        try:
            os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
        except OSError:                 # a thread that ended meanwhile
            pass


def _gap_frames() -> set:
    return {k for a, g in GAPS for k in range(a, a + g)}


def _plan(session) -> tuple[list, dict]:
    """Per 10 ms slot, the (segment, kind, frame) messages to publish; and the counts of
    duplicates injected."""
    imu = session.imu
    n = len(imu)
    gap = _gap_frames()
    strip_out = set(range(STRIP[1], STRIP[2]))

    def frame_msgs(k):
        out = []
        for s in range(NSEG):
            if k in strip_out and s in STRIP_SEGS:
                continue
            out.append((s, 'imu', k))
            if np.isfinite(imu.mag[k, s, 0]):
                out.append((s, 'mag', k))
        return out
    slots: list = [[] for _ in range(n)]
    dups = {'imu': 0, 'mag': 0}
    for k in range(n):
        if k in gap:
            continue
        msgs = frame_msgs(k)
        if REORDER[0] <= k < REORDER[1] and k % 2 == 0:
            half = len(msgs) // 2
            slots[k] += msgs[:half]
            slots[k + 1] += [('hold', k, msgs[half:])]
            continue
        if DUPS[0] <= k < DUPS[1]:
            doubled = []
            for m in msgs:
                doubled += [m, m]
                dups[m[1]] += 1
            msgs = doubled
            if k % 10 == 0:
                slots[k + 3] += [('late_copy', k, frame_msgs(k))]
                for m in frame_msgs(k):
                    dups[m[1]] += 1
        slots[k] += msgs
    # expand: a held second half goes after the first half of the next frame's messages
    out = []
    for k, sl in enumerate(slots):
        held = [x for x in sl if x[0] == 'hold']
        late = [x for x in sl if x[0] == 'late_copy']
        own = [x for x in sl if x[0] not in ('hold', 'late_copy')]
        if held:
            half = len(own) // 2
            own = own[:half] + held[0][2] + own[half:]
        for x in late:
            own += x[2]
        out.append(own)
    return out, dups


def _serialise(session):
    """Serialised Imu / MagneticField messages per (segment, kind, frame)."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Imu, MagneticField
    imu = session.imu
    msg_i, msg_m = Imu(), MagneticField()
    msg_i.orientation_covariance[0] = -1.0
    cache: dict = {}

    def get(s, kind, k):
        key = (s, kind, k)
        b = cache.get(key)
        if b is None:
            st = T0 + k * P
            m = msg_i if kind == 'imu' else msg_m
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(st, 1_000_000_000)
            m.header.frame_id = SEGMENTS[s].lower() + '_imu'
            if kind == 'imu':
                g, a = imu.gyr[k, s], imu.acc[k, s]
                w, la = m.angular_velocity, m.linear_acceleration
                w.x, w.y, w.z = (float(x) for x in g)
                la.x, la.y, la.z = (float(x) for x in a)
            else:
                f = m.magnetic_field
                f.x, f.y, f.z = (float(x) for x in imu.mag[k, s])
            b = cache[key] = serialize_message(m)
        return b
    return get


class Run:
    """What one chain run produced."""

    def __init__(self, session, tips: dict, diag: list, dups: dict, logs: str,
                 late_slots: int, stalled: list, seg_present: dict) -> None:
        self.session = session
        self.seg_present = seg_present     # frame -> (17,) segments in the fusion's frame
        self.tips = tips              # frame -> (pos (5, 3), valid (5,))
        self.diag = diag
        self.dups = dups
        self.logs = logs
        self.late_slots = late_slots  # slots published > 20 ms behind schedule
        # slots whose messages took longer than STALL to publish (this process held up in
        # the middle of a frame: the fusion may time that frame out, a fault of its own)
        self.stalled = stalled

    def lost(self) -> set:
        """Frames sent that never came out (under heavy load DDS may drop a whole frame
        when a reader's queue overflows; the fusion counts it in skipped_frames_total)."""
        return set(range(len(self.session.imu))) - _gap_frames() - set(self.tips)

    def cut(self) -> set:
        """Frames in which the fusion lacked a segment that was sent (outside the strip's
        absence): none on an idle machine; under load a frame cut by a stall of this
        process or a message lost on the way (each counted, see the diagnostics test).
        Judged from the segments' orientations, so only where they are valid: not for the
        strip from its unplugging on, nor for any segment after the 30-frame gap."""
        out = set()
        for k in set(range(len(self.session.imu))) - _gap_frames():
            if k >= LONG_BACK:
                continue
            p = self.seg_present.get(k)
            if p is None:
                out.add(k)
                continue
            want = np.ones(NSEG, bool)
            if k >= STRIP[1]:
                want[list(STRIP_SEGS)] = False
            if (want & ~p).any():
                out.add(k)
        return out

    def disturbed(self) -> set:
        """Frames a stall of this process may have cut (with the frame held over from the
        previous slot), frames lost or cut, and the 2 frames after each."""
        return ({k for i in self.stalled for k in range(i - 1, i + 3)}
                | {k for i in self.lost() | self.cut() for k in range(i, i + 3)})

    def last_status(self, name: str) -> dict:
        st = [d for d in self.diag if d[1] == name]
        assert st, f'no {name!r} diagnostics; logs:\n{self.logs}'
        return st[-1][4]


@pytest.fixture(scope='module')
def chain_run(tmp_path_factory) -> Run:
    tmp = tmp_path_factory.mktemp('faults_chain')
    domain = 40 + (os.getpid() % 5) * 2
    session = synthetic_session(DURATION, RATE, rest=REST, seed=3, mag_every=2)
    plan, dups = _plan(session)
    get = _serialise(session)
    payload = [[(s, kind, get(s, kind, k)) for s, kind, k in sl] for sl in plan]
    rec = None
    with LiveChain(domain, tmp / 'logs') as chain:
        try:
            rec = ChainRecorder(domain, raw=False, raw_stamps=False)
            from sensor_msgs.msg import Imu, MagneticField
            from handtrack_ros.nodes.runtime import sensor_qos
            q = sensor_qos('reliable', 100)
            from geometry_msgs.msg import PoseArray
            from handtrack_ros.nodes.rawmsg import parse_pose_array
            from handtrack_ros.nodes.runtime import output_qos
            seg_present = {}

            def on_orientations(data):
                st, v = parse_pose_array(data)
                seg_present[(st - T0) // P] = np.isfinite(v[:, 0])
            rec.node.create_subscription(PoseArray, 'segment_orientations', on_orientations,
                                         output_qos(100), raw=True)
            pubs = {}
            for s, seg in enumerate(SEGMENTS):
                pubs[s, 'imu'] = rec.node.create_publisher(Imu, f'{seg.lower()}/imu/data_raw',
                                                           q)
                pubs[s, 'mag'] = rec.node.create_publisher(MagneticField,
                                                           f'{seg.lower()}/imu/mag', q)
            chain.start_node('segment_fusion', 'handtrack_ros.nodes.fusion_node',
                             {'rate': RATE, 'rate_from_stamps': False,
                              'mag_rate': RATE / 2, 'diagnostics_period': 0.5,
                              'frame_timeout': FRAME_TIMEOUT,
                              'process.realtime_priority': RT_PRIORITY})
            chain.start_node('hand_solver', 'handtrack_ros.nodes.solver_node',
                             {'method': 'M2', 'diagnostics_period': 0.5,
                              'process.realtime_priority': RT_PRIORITY})
            topics = {f'{seg.lower()}/imu/{leaf}': (1, 1) for seg in SEGMENTS
                      for leaf in ('data_raw', 'mag')}
            topics.update({'segment_orientations': (1, 1), 'fingertips': (1, 1)})
            assert rec.wait_graph(topics, 60.0), 'graph did not come up:\n' + \
                chain.log('segment_fusion')[-2000:] + chain.log('hand_solver')[-2000:]
            rec.spin_for(0.5)
            late_slots = 0
            stalled = []
            sched = _realtime_while_sending(RT_PRIORITY)
            try:
                start = time.monotonic() + 0.1
                chain.cpu_mark()
                for i, sl in enumerate(payload):
                    target = start + i / RATE
                    while (now := time.monotonic()) < target:
                        rec.executor.spin_once(timeout_sec=target - now)
                    if now - target > 0.02:
                        late_slots += 1
                    for s, kind, data in sl:
                        pubs[s, kind].publish(data)
                    if time.monotonic() - now > STALL:
                        stalled.append(i)
                cpu = chain.cpu_share()
            finally:
                _normal_scheduling()
            rec.spin_for(3.0)
            logs = chain.log('segment_fusion')[-3000:] + chain.log('hand_solver')[-3000:]
            # what each process got of a core while the session was sent (a failure under
            # load shows whether the chain had the CPU to run in real time)
            cpu_line = ('CPU while sending, % of a core: '
                        + ', '.join(f'{k} {v:.0f}' for k, v in cpu.items())
                        + f'; late slots {late_slots}, stalled {len(stalled)}; this '
                        f'process {sched}')
            print(cpu_line)
            logs += '\n' + cpu_line
        finally:
            if rec is not None:
                rec.close()
    tips = {}
    for st, _, pos, val in rec.data.tips:
        k = (st - T0) // P
        assert k not in tips, f'frame {k} came out twice'
        tips[k] = (np.asarray(pos, dtype=float), np.asarray(val, dtype=bool))
    return Run(session, tips, rec.data.diagnostics, dups, logs, late_slots, stalled,
               seg_present)


def _sent_streams(session) -> tuple[ImuStreams, np.ndarray]:
    """The data the chain was given, as the batch pipeline takes it: the frames sent (gaps
    left out, their time stamps jump), the strip absent while unplugged; and their frame
    numbers."""
    imu = session.imu
    k = np.array([i for i in range(len(imu)) if i not in _gap_frames()])
    pres = imu.present[k].copy()
    out = (k >= STRIP[1]) & (k < STRIP[2])
    pres[np.ix_(out, STRIP_SEGS)] = False
    return ImuStreams(k / RATE, imu.gyr[k], imu.acc[k], imu.mag[k], pres), k


@pytest.fixture(scope='module')
def batch_refs(chain_run):
    model = load_subject()
    sent, k = _sent_streams(chain_run.session)
    same = run_batch(sent, model, methods=('M2',))['M2']
    clean = run_batch(chain_run.session.imu, model, methods=('M2',))['M2']
    return same, k, clean


def _returns() -> list[tuple[int, tuple[int, ...]]]:
    """(first frame the data is back, fingers concerned) of every short fault."""
    return [(a + g, tuple(range(5))) for a, g in GAPS[:SHORT]]


def _long_invalid() -> set:
    """(frame, finger) invalid from the return of a long fault on (never re-anchored): F2
    from its unplugging, every finger from the 30-frame gap."""
    n = int(round(DURATION * RATE))
    f2 = FINGERS.index(STRIP[0])
    return ({(k, f2) for k in range(STRIP[1], n)}
            | {(k, f) for k in range(LONG_BACK, n) for f in range(5)})


def test_every_frame_sent_comes_out_once_and_gap_frames_do_not(chain_run):
    n = len(chain_run.session.imu)
    got = set(chain_run.tips)
    sent = set(range(n)) - _gap_frames()
    assert not (got & _gap_frames()), sorted(got & _gap_frames())
    missing = sorted(k for k in sent - got if k >= TRACKING_FROM)
    # none lost, or (heavy load: a reader's queue overflowing) few
    assert len(missing) <= 0.05 * len(sent), (missing[:20], chain_run.logs)


def test_invalid_fingertips_are_the_long_faults_and_short_ones_return_within_2_frames(
        chain_run):
    tips = chain_run.tips
    f2 = FINGERS.index(STRIP[0])
    back_slack = set()
    for k0, fingers in _returns():
        back_slack |= {(k, f) for k in (k0, k0 + 1) for f in fingers}
    bad = sorted((k, f) for k, (_, v) in tips.items() if k >= TRACKING_FROM
                 for f in range(5) if not v[f])
    back_slack |= {(k, f) for k in chain_run.disturbed() for f in range(5)}
    unplugged = {x for x in _long_invalid() if x[0] in tips}
    # every frame from the strip's unplugging on has F2 invalid (also after it is back:
    # re-initialised, never re-anchored), every frame from the 30-frame gap on has every
    # finger invalid, and nothing else is invalid except (at most) the 2 frames after the
    # data of a short fault returns
    assert unplugged <= set(bad), sorted(unplugged - set(bad))[:20]
    extra = [x for x in bad if x not in unplugged and x not in back_slack]
    assert not extra, (extra[:20], chain_run.stalled)
    # from the third frame after each short fault's return on, every fingertip is valid
    # for 0.5 s
    for k0, fingers in _returns():
        for k in range(k0 + 2, k0 + 50):
            assert k in tips and (tips[k][1].all() or k in chain_run.disturbed()), (k0, k)
    # and the other fingers stayed valid while the strip was out and after it, up to the
    # 30-frame gap
    others = [f for f in range(5) if f != f2]
    for k in range(STRIP[1], GAPS[SHORT][0]):
        assert k in chain_run.disturbed() or tips[k][1][others].all(), k


def test_the_fusion_got_every_segment_sent_unless_the_machine_got_in_the_way(chain_run):
    """Frames in which the fusion lacked a sent segment: none when this process published
    every frame in one go, nothing was lost and no message came late; else few."""
    cut = chain_run.cut()
    v = chain_run.last_status('/hand/segment_fusion: frames')
    if not chain_run.stalled and not chain_run.lost() and v['dropped_late_total'] == '0':
        assert not cut, sorted(cut)[:20]
    assert len(cut) <= 0.05 * len(chain_run.session.imu), (sorted(cut)[:20], chain_run.stalled)


def test_fingertips_equal_the_batch_pipeline_on_the_data_sent(chain_run, batch_refs):
    same, k_sent, _ = batch_refs
    tips = chain_run.tips
    rows = [i for i, k in enumerate(k_sent) if k >= TRACKING_FROM and k in tips
            and k not in chain_run.disturbed()]
    live = np.array([tips[k_sent[i]][0] for i in rows])
    lval = np.array([tips[k_sent[i]][1] for i in rows])
    ref, rval = same.fingertips[rows], same.valid[rows]
    # validity differs at most in the 2 frames after data returns
    diff = np.argwhere(lval != rval)
    assert len(diff) <= 2 * (len(GAPS) * 5 + 1), diff[:20]
    both = lval & rval
    err = np.linalg.norm(live - ref, axis=-1)[both]
    assert both.sum() > 0.9 * rval.sum()
    assert err.max() < 0.02, f'live vs batch of the same data: max {err.max() * 100:.2f} cm'
    if not chain_run.cut():
        # the data went through unchanged (the e2e test's bound for a fault-free chain);
        # a frame cut under load changes the filters' states a little from then on
        assert np.median(err) < 1e-3


def _valid_error_vs_clean(chain_run, batch_refs, frames) -> np.ndarray:
    clean = batch_refs[2]
    tips = chain_run.tips
    errs = []
    for k in frames:
        if k not in tips:
            continue
        pos, val = tips[k]
        e = np.linalg.norm(pos - clean.fingertips[k], axis=-1)
        errs += list(e[val & clean.valid[k]])
    return np.asarray(errs)


def test_valid_fingertips_within_2cm_of_the_fault_free_run_for_short_faults(chain_run,
                                                                             batch_refs):
    """Up to the strip's unplugging: short gaps, reordering and duplicates."""
    frames = range(TRACKING_FROM, STRIP[1])
    err = _valid_error_vs_clean(chain_run, batch_refs, frames)
    assert len(err) > 0.9 * 5 * len(frames)
    assert err.max() < 0.02, f'max {err.max() * 100:.2f} cm'


def test_valid_fingertips_within_2cm_of_the_fault_free_run_after_long_faults(chain_run,
                                                                             batch_refs):
    """From the strip's unplugging on: the strip out for 1 s, the gaps of 30 frames and 1 s
    re-initialise the segments they concern, invalid from then on (nothing re-anchors them
    in this session); the fingertips still flagged valid (the other fingers, up to the
    30-frame gap) stay close."""
    frames = range(STRIP[1], len(chain_run.session.imu))
    err = _valid_error_vs_clean(chain_run, batch_refs, frames)
    assert len(err) > 0.8 * 4 * (GAPS[SHORT][0] - STRIP[1])
    assert err.max() < 0.02, f'max {err.max() * 100:.2f} cm'
    tips = chain_run.tips
    assert not any(tips[k][1][f] for k, f in _long_invalid() if k in tips)


def test_reordered_and_duplicated_messages_lose_no_frame(chain_run):
    tips = chain_run.tips
    for lo, hi in (REORDER, DUPS):
        for k in range(lo, hi + 3):
            assert k in tips and (tips[k][1].all() or k in chain_run.disturbed()), k


def test_diagnostics_count_the_dropped_messages(chain_run):
    v = chain_run.last_status('/hand/segment_fusion: frames')
    dups = chain_run.dups
    assert int(v['dropped_duplicate_total']) == dups['imu'] > 0
    assert int(v['dropped_mag_duplicate_total']) == dups['mag'] > 0
    for r in ('too_old', 'bad_stamp', 'bad_segment', 'mag_too_old', 'mag_bad_stamp'):
        assert v[f'dropped_{r}_total'] == '0', (r, v)
    # late and superseded: none by design here (the strip returns early in the frame's
    # order; interleaved frames keep each topic in order); a stall of this process or the
    # fusion under load could add some, each counted
    late = int(v['dropped_late_total'])
    assert late == int(v['late_messages_total'])
    assert late <= NSEG * len(chain_run.stalled), (late, chain_run.stalled)
    total = sum(int(v[f'dropped_{r}_total']) for r in
                ('late', 'duplicate', 'too_old', 'bad_stamp', 'bad_segment', 'mag_duplicate',
                 'mag_too_old', 'mag_bad_stamp', 'mag_superseded'))
    assert int(v['dropped_messages_total']) == total
    assert v['resyncs_total'] == '0'
    # frames without the strip are the only incomplete ones
    assert int(v['incomplete_frames_total']) >= STRIP[2] - STRIP[1]
    assert int(v['incomplete_frames_total']) <= STRIP[2] - STRIP[1] + len(chain_run.stalled)
    # every frame came out of the fusion or is counted as skipped: the gaps, and any lost
    # under load before the fusion (those lost after it are missing at the output too)
    n = len(chain_run.session.imu)
    skipped = int(v['skipped_frames_total'])
    assert int(v['frames_total']) + skipped == n
    assert len(_gap_frames()) <= skipped <= len(_gap_frames()) + len(chain_run.lost())
    assert v['overflow_frames_total'] == '0'


def test_bag_play_of_a_bag_with_a_50ms_dropout_recovers(tmp_path):
    """bag_play (its own process, publishing each message at its log time) of a recorded
    session with 5 frames missing: the frames after the dropout carry the hand again (the
    former assembler blanked every one of them for good). bag_play may lag on a loaded
    machine, so a few later frames may be cut; each is counted."""
    import dataclasses
    import sys
    from handtrack_ros.io.bag import write_session
    domain = 41 + (os.getpid() % 5) * 2
    s = synthetic_session(10.0, RATE, rest=REST, seed=5, mag_every=2)
    n = len(s.imu)
    a, g = 750, 5
    keep = np.r_[0:a, a + g:n]
    imu = s.imu
    sub = ImuStreams(imu.t[keep], imu.gyr[keep], imu.acc[keep], imu.mag[keep],
                     imu.present[keep])
    start = 1_700_000_000_000_000_000
    bag = write_session(dataclasses.replace(s, imu=sub, truth=None,
                                            meta=dict(s.meta, start_time_ns=start)),
                        tmp_path / 'bag')
    rec = None
    seg_present = {}
    with LiveChain(domain, tmp_path / 'logs') as chain:
        try:
            rec = ChainRecorder(domain, raw=False, raw_stamps=False)
            from geometry_msgs.msg import PoseArray
            from handtrack_ros.nodes.rawmsg import parse_pose_array
            from handtrack_ros.nodes.runtime import output_qos

            def on_orientations(data):
                st, v = parse_pose_array(data)
                seg_present[int(round((st - start) * 1e-9 * RATE))] = np.isfinite(v[:, 0])
            rec.node.create_subscription(PoseArray, 'segment_orientations', on_orientations,
                                         output_qos(100), raw=True)
            chain.start_node('segment_fusion', 'handtrack_ros.nodes.fusion_node',
                             {'rate': RATE, 'rate_from_stamps': False, 'mag_rate': RATE / 2,
                              'diagnostics_period': 0.5,
                              'process.realtime_priority': RT_PRIORITY})
            chain.start_node('hand_solver', 'handtrack_ros.nodes.solver_node',
                             {'method': 'M2', 'process.realtime_priority': RT_PRIORITY})
            assert rec.wait_graph({'forearm/imu/data_raw': (0, 1), 'f5d/imu/mag': (0, 1),
                                   'fingertips': (1, 1)}, 60.0), chain.log('segment_fusion')
            chain.start('bag_play', [*_realtime_prefix(RT_PRIORITY),
                                     sys.executable, '-m', 'handtrack_ros.nodes.bag_play',
                                     str(bag), '--wait-for', '/imu/',
                                     '--ros-args', '-r', '__ns:=/hand'])
            last = start + (n - 1) * P
            rec.spin_for(60.0, lambda: bool(rec.data.tips) and rec.data.tips[-1][0] >= last)
            rec.spin_for(1.0)
        finally:
            if rec is not None:
                rec.close()
    # the fusion's frames after the dropout hold every segment again (on an idle machine
    # all frames come out; bag_play lagging under load publishes in bursts that can cut a
    # frame or overflow a reader's queue: those are not judged here)
    ks = sorted(x for x in seg_present if x >= a + g)
    assert len(ks) >= 0.3 * (n - a - g), sorted(set(range(a + g, n)) - set(ks))[:20]
    full = np.array([seg_present[x].all() for x in ks])
    assert full.mean() > 0.8, f'{int((~full).sum())} of {len(full)} frames after the dropout'
    assert full[:3].any(), (ks[:3], full[:3])       # back within 2 frames of the return
    v = [d for d in rec.data.diagnostics if d[1] == '/hand/segment_fusion: frames'][-1][4]
    assert int(v['skipped_frames_total']) >= g
    # and so do the fingertips, once the chain is aligned (under load a frame cut in the
    # initial pose can restart it until the motion begins: then nothing is valid)
    st, _, _, val = rec.data.tip_arrays()
    k = np.rint((st - start) * 1e-9 * RATE).astype(int)
    after = k >= a + g
    if rec.data.events and min(rec.data.events) < start + a * P:
        tips_ok = val[after].all(axis=1)
        assert tips_ok.mean() > 0.8, f'{int((~tips_ok).sum())} of {len(tips_ok)} frames'
