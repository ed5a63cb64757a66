"""Fault injection into the frame assembler alone (no DDS): gaps, a strip that leaves and
returns, a lagging topic, reordering, duplicates, stamps going back, bad stamps.

A synthetic stream of 17 segments at 100 Hz (magnetometers at 100 Hz, 50 Hz or none) is
delivered message by message at simulated arrival times, with ``poll`` between messages
as the node's timer does. Every run is checked for: frames in stamp order, each once; the
data of each frame is the data sent for its stamp; every segment present in the input is
present in the emitted frames again within 2 frames after it returns; and the drop
counters equal the faults injected.
"""
from __future__ import annotations

from dataclasses import dataclass
import random

import numpy as np
import pytest

from handtrack_ros.nodes.assembly import DROP_REASONS, FrameAssembler

NSEG = 17
P = 10_000_000                       # 100 Hz in ns
T0 = 1_000 * 1_000_000_000           # first stamp (device time), ns
# magnetometer every n frames (0: none): 100 Hz, 50 Hz, none; the last segment has none
MAG_EVERY = [1] * 6 + [2] * 6 + [0] * 5
F2 = (5, 6, 7)                       # a finger strip early in the publishing order
F5 = (14, 15, 16)                    # the last strip in the publishing order
TIMEOUT = 3.0                        # the node's default frame_timeout


@dataclass
class Msg:
    t: float          # arrival time, s (simulated wall clock)
    kind: str         # 'imu' | 'mag'
    seg: int
    stamp: int        # ns
    k: int            # frame index (device counter)


def stream(n: int, skip=lambda k, s: False, mag_every=MAG_EVERY, t0: int = T0) -> list[Msg]:
    """Frames 0..n-1 in the driver's order (per segment: IMU, then its magnetometer),
    message j of frame k arriving at k periods + j * 0.2 ms; ``skip(k, s)``: segment s
    sends nothing in frame k."""
    out = []
    for k in range(n):
        j = 0
        for s in range(NSEG):
            if skip(k, s):
                continue
            t = k * 0.01 + j * 2e-4
            out.append(Msg(t, 'imu', s, t0 + k * P, k))
            j += 1
            if mag_every[s] and k % mag_every[s] == 0:
                out.append(Msg(t + 1e-5, 'mag', s, t0 + k * P, k))
    return out


def gyr_of(k: int, s: int) -> tuple:
    return (float(k), float(s), 0.0)


@dataclass
class Result:
    asm: FrameAssembler
    frames: list
    emit_t: list          # simulated time at which each frame came out

    def keys(self) -> list[int]:
        return [(f.stamp - T0) // P for f in self.frames]

    def stamps(self) -> list[int]:
        return [f.stamp for f in self.frames]

    def by_k(self) -> dict:
        return {(f.stamp - T0) // P: f for f in self.frames}


def run(msgs: list[Msg], timeout: float = TIMEOUT, timer: bool = False, **kw) -> Result:
    """Deliver the messages in arrival order (stable), polling before each (``timer``
    false) or, as the fusion node does, from a 5 ms timer that skips a poll when a message
    arrived since the previous one (then timeouts come in batches); then poll past the end
    and flush."""
    asm = FrameAssembler(NSEG, 100.0, timeout=timeout, **kw)
    out: list = []
    ts: list = []
    t_poll = 0.0
    rx = False

    def take(frames, t):
        out.extend(frames)
        ts.extend([t] * len(frames))
    for m in sorted(msgs, key=lambda m: m.t):
        if not timer:
            take(asm.poll(m.t), m.t)
        while timer and t_poll <= m.t:
            if not rx:
                take(asm.poll(t_poll), t_poll)
            rx = False
            t_poll += 0.005
        rx = True
        if m.kind == 'imu':
            take(asm.add_imu(m.seg, m.stamp, gyr_of(m.k, m.seg), (0.0, 0.0, 9.81), m.t), m.t)
        else:
            take(asm.add_mag(m.seg, m.stamp, (1e-6 * m.k, 1e-6 * m.seg, 0.0), m.t), m.t)
    end = max(m.t for m in msgs) if msgs else 0.0
    take(asm.poll(end + 1.0), end + 1.0)
    take(asm.flush(), end + 1.0)
    return Result(asm, out, ts)


def sent(msgs: list[Msg], kind: str = 'imu') -> dict[int, set]:
    """Frame index -> segments that sent a message of this kind for it."""
    d: dict[int, set] = {}
    for m in msgs:
        if m.kind == kind:
            d.setdefault(m.k, set()).add(m.seg)
    return d


def check_frames(res: Result, msgs: list[Msg], slack: int = 2) -> None:
    """Stamp order, one frame per stamp, data from its own stamp; a segment that sends is
    present again at the latest ``slack`` frames after it returns (and a returning whole
    stream gives complete frames at once)."""
    st = res.stamps()
    assert st == sorted(set(st)), 'frames out of order or repeated'
    inp = sent(msgs)
    for f in res.frames:
        k = (f.stamp - T0) // P
        pres = set(np.flatnonzero(f.present).tolist())
        assert pres <= inp.get(k, set()), f'frame {k}: data of segments that sent none'
        for s in pres:
            assert tuple(f.gyr[s]) == gyr_of(k, s), f'frame {k} segment {s}: wrong data'
        assert np.isnan(f.gyr[~f.present]).all()
    got = res.by_k()
    for s in range(NSEG):
        ks = sorted(k for k, segs in inp.items() if s in segs)
        run_start = None
        prev = None
        for k in ks:
            if prev is None or k != prev + 1:
                run_start = k          # s returns (or starts) here
            prev = k
            if k - run_start < slack or k not in got:
                continue
            assert got[k].present[s], f'segment {s} absent from frame {k} ' \
                f'(returned at {run_start})'


@pytest.fixture(params=[False, True], ids=['poll_each', 'timer'])
def timer(request) -> bool:
    return request.param


def drops(asm: FrameAssembler, **expected) -> None:
    want = {r: 0 for r in DROP_REASONS}
    want.update(expected)
    assert asm.drops() == want


def test_fault_free_stream_is_complete_and_carries_the_magnetometers():
    msgs = stream(300)
    res = run(msgs)
    assert res.stamps() == [T0 + k * P for k in range(300)]
    assert all(f.present.all() and f.reason == 'complete' for f in res.frames)
    for f in res.frames:
        k = (f.stamp - T0) // P
        for s in range(NSEG):
            has = bool(MAG_EVERY[s]) and k % MAG_EVERY[s] == 0
            if has:
                assert tuple(f.mag[s]) == (1e-6 * k, 1e-6 * s, 0.0)
            elif k > 2:
                assert np.isnan(f.mag[s]).all()
    drops(res.asm)
    assert res.asm.incomplete == 0 and res.asm.dropped_total() == 0 and res.asm.skipped == 0


@pytest.mark.parametrize('gap', [1, 3, 5, 30, 100])
def test_gap_of_all_segments_gives_complete_frames_right_after(gap, timer):
    a = 50
    msgs = stream(a + gap + 100, skip=lambda k, s: a <= k < a + gap)
    res = run(msgs, timer=timer)
    want = [k for k in range(a + gap + 100) if not a <= k < a + gap]
    assert res.stamps() == [T0 + k * P for k in want]
    # every frame, also the first one after the gap, has all 17 segments
    assert all(f.present.all() for f in res.frames), \
        [(f.stamp - T0) // P for f in res.frames if not f.present.all()]
    drops(res.asm)
    assert res.asm.skipped == gap
    check_frames(res, msgs, slack=0)


def test_gaps_in_one_stream(timer):
    gaps = [(40, 1), (80, 3), (120, 5), (160, 30), (240, 100)]
    missing = {k for a, g in gaps for k in range(a, a + g)}
    msgs = stream(400, skip=lambda k, s: k in missing)
    res = run(msgs, timer=timer)
    assert res.stamps() == [T0 + k * P for k in range(400) if k not in missing]
    assert all(f.present.all() for f in res.frames)
    drops(res.asm)
    assert res.asm.incomplete == 0 and res.asm.skipped == len(missing)


@pytest.mark.parametrize('strip', [F2, F5])
def test_strip_out_for_one_second_and_back(strip, timer):
    a, b = 100, 200
    msgs = stream(350, skip=lambda k, s: a <= k < b and s in strip)
    res = run(msgs, timer=timer)
    assert res.stamps() == [T0 + k * P for k in range(350)]
    got = res.by_k()
    others = [s for s in range(NSEG) if s not in strip]
    for k, f in got.items():
        assert f.present[others].all()
        if a <= k < b:
            assert not f.present[list(strip)].any()
    check_frames(res, msgs)
    # the strip is present again in the frame it returns with, or (when it is the last
    # strip published, so that the frame is complete without it) the next one
    back = b if strip == F2 else b + 1
    assert all(got[k].present.all() for k in range(back, 350))
    # frames waited for the strip during `recent` frames after it left, then no longer
    assert all(got[k].reason == 'complete' for k in range(a + 4, b))
    if strip == F2:
        drops(res.asm)
    else:
        # its three IMU samples of frame b came after that frame was complete
        assert not got[b].present[list(strip)].any()
        drops(res.asm, late=3)


def test_single_segment_and_forearm_only_outages(timer):
    """The forearm (published first) out for 30 frames, the hand out for 1 frame."""
    out = {0: range(50, 80), 1: range(120, 121)}
    msgs = stream(200, skip=lambda k, s: k in out.get(s, ()))
    res = run(msgs, timer=timer)
    assert len(res.frames) == 200
    check_frames(res, msgs, slack=1)
    drops(res.asm)


@pytest.mark.parametrize('lag', [1, 2])
def test_topic_lagging_within_the_wait_joins_every_frame(lag, timer):
    j = 4
    msgs = stream(200)
    for m in msgs:
        if m.seg == j and m.k >= 50:
            m.t += lag * 0.01
    res = run(msgs, timer=timer)
    assert len(res.frames) == 200
    assert all(f.present.all() for f in res.frames)
    drops(res.asm)


@pytest.mark.parametrize('seg, lag', [(4, 5), (16, 8)])
def test_topic_lagging_steadily_is_waited_for_after_its_first_late_message(seg, lag, timer):
    msgs = stream(300)
    for m in msgs:
        if m.seg == seg and m.k >= 50:
            m.t += lag * 0.01
    res = run(msgs, timer=timer)
    assert len(res.frames) == 300
    missing = [(f.stamp - T0) // P for f in res.frames if not f.present[seg]]
    # frames emitted before its first late sample arrived cannot have it; after that at
    # most 2 more, then every frame waits for it (its late samples are counted)
    assert missing and missing == list(range(missing[0], missing[-1] + 1)), missing
    t_late = next(m.t for m in msgs if m.seg == seg and m.k == missing[0])
    after = [k for k, t in zip(res.keys(), res.emit_t) if t > t_late and k in missing]
    assert len(after) <= 2, (missing, after)
    assert all(f.present[[s for s in range(NSEG) if s != seg]].all() for f in res.frames)
    # its magnetometer samples of those frames are queued for the next frame, which uses its
    # own newer one
    mags = len(missing) if MAG_EVERY[seg] == 1 else 0
    drops(res.asm, late=len(missing), mag_superseded=mags)
    assert res.asm.wait_periods >= lag


def test_topic_stalled_then_backlog_is_counted_late_and_rejoins_at_once(timer):
    j, a, b = 9, 100, 130
    msgs = stream(300)
    for m in msgs:
        if m.seg == j and a <= m.k < b:
            m.t = b * 0.01 + m.k * 1e-6          # held back, all delivered at frame b
    res = run(msgs, timer=timer)
    assert len(res.frames) == 300
    missing = [(f.stamp - T0) // P for f in res.frames if not f.present[j]]
    assert missing == list(range(a, b))
    imu_late = b - a
    # the backlog's magnetometer samples (50 Hz) are queued for the next frame, which
    # uses its own (newer) sample: they are counted superseded
    mags = sum(1 for k in range(a, b) if k % MAG_EVERY[j] == 0)
    drops(res.asm, late=imu_late, mag_superseded=mags)
    assert all(f.present.all() for f in res.frames if not a <= (f.stamp - T0) // P < b)


@pytest.mark.parametrize('frames', [5, 20])
def test_backlog_taken_one_topic_at_a_time(frames, timer):
    """The node held up for ``frames`` periods, then (as rclpy's EventsExecutor does) all
    queued messages of one topic before those of the next, within a few ms."""
    a = 100
    msgs = stream(300)
    topics = sorted({(m.seg, m.kind) for m in msgs})
    t_resume = (a + frames) * 0.01
    for m in msgs:
        if a <= m.k < a + frames:
            m.t = t_resume + 1e-5 * topics.index((m.seg, m.kind)) + 1e-7 * m.k
        elif a + frames <= m.k < a + frames + 2:
            m.t += 0.005                      # the next frames after the backlog
    res = run(msgs, timer=timer)
    assert res.stamps() == [T0 + k * P for k in range(300)]
    assert all(f.present.all() for f in res.frames)
    drops(res.asm)


def test_messages_reordered_within_and_across_frames(timer):
    rng = random.Random(7)
    msgs = stream(300)
    for m in msgs:
        if m.k < 100:
            m.t = m.k * 0.01 + rng.uniform(0, 0.0099)      # any order within its frame
        elif m.k < 200:
            m.t = m.k * 0.01 + rng.uniform(0, 0.018)       # into the next frame
    # each topic stays in order (reliable DDS): reassign each topic's times in stamp order
    for key in {(m.kind, m.seg) for m in msgs}:
        mine = [m for m in msgs if (m.kind, m.seg) == key]
        for m, t in zip(sorted(mine, key=lambda m: m.k), sorted(m.t for m in mine)):
            m.t = t
    res = run(msgs, timer=timer)
    assert res.stamps() == [T0 + k * P for k in range(300)]
    assert all(f.present.all() for f in res.frames)
    d = res.asm.drops()
    assert {r: n for r, n in d.items() if not r.startswith('mag')} == \
        {r: 0 for r in DROP_REASONS if not r.startswith('mag')}
    # a magnetometer sample that came after its segment's next IMU sample joins the next
    # frame (never lost: at most superseded by that frame's own sample)
    assert d['mag_duplicate'] == d['mag_too_old'] == d['mag_bad_stamp'] == 0
    used = sum(int(np.isfinite(f.mag[:, 0]).sum()) for f in res.frames)
    assert used + d['mag_superseded'] == sum(1 for m in msgs if m.kind == 'mag')


def test_one_topic_delivering_two_stamps_out_of_order():
    """The last segment sends frame 51 before frame 50: frame 50 is complete without it
    (a later stamp means this one will not come), the old sample is counted late."""
    msgs = stream(100)
    a = next(m for m in msgs if m.seg == 16 and m.k == 50 and m.kind == 'imu')
    b = next(m for m in msgs if m.seg == 16 and m.k == 51 and m.kind == 'imu')
    b.t, a.t = a.t, a.t + 1e-6      # frame 51's sample just before frame 50's
    res = run(msgs)
    got = res.by_k()
    assert len(res.frames) == 100
    assert not got[50].present[16] and got[51].present.all()
    drops(res.asm, late=1)


def test_duplicates_are_dropped_and_counted(timer):
    msgs = stream(200)
    dup = []
    for m in msgs:
        if m.k % 10 == 3 and m.seg in (0, 7, 16):
            # an immediate copy and one re-sent 5 frames later
            dup.append(Msg(m.t + 1e-6, m.kind, m.seg, m.stamp, m.k))
            dup.append(Msg(m.t + 0.05, m.kind, m.seg, m.stamp, m.k))
    imu_dups = sum(1 for m in dup if m.kind == 'imu')
    res = run(msgs + dup, timer=timer)
    assert res.stamps() == [T0 + k * P for k in range(200)]
    assert all(f.present.all() for f in res.frames)
    check_frames(res, msgs, slack=0)
    d = res.asm.drops()
    assert d['duplicate'] == imu_dups == 2 * 20 * 3
    mags = [m for m in dup if m.kind == 'mag']
    assert d['mag_duplicate'] == len(mags) == 2 * 20
    assert res.asm.dropped_total() == d['duplicate'] + d['mag_duplicate']


def test_copy_of_a_late_message_is_a_duplicate(timer):
    """The F5 strip comes back in the middle of frame 200 (late for it), each of its
    messages sent twice: 3 late, 3 duplicates (not 6 late)."""
    msgs = stream(300, skip=lambda k, s: 100 <= k < 200 and s in F5)
    dup = [Msg(m.t + 1e-6, m.kind, m.seg, m.stamp, m.k) for m in msgs
           if m.k == 200 and m.seg in F5]
    res = run(msgs + dup, timer=timer)
    assert len(res.frames) == 300
    drops(res.asm, late=3, duplicate=3)
    assert all(f.present.all() for f in res.frames[201:])


def test_stamps_going_back_for_one_message_and_for_the_whole_stream(timer):
    msgs = stream(100)
    # one garbled sample 10 s in the past, one 0.3 s in the past (an emitted stamp)
    msgs.append(Msg(0.5 + 1e-6, 'imu', 3, T0 - 10 * 1_000_000_000, 0))
    msgs.append(Msg(0.6 + 1e-6, 'imu', 3, T0 + 30 * P, 30))
    # then the device clock restarts 100 s earlier and goes on from there
    back = stream(100, t0=T0 - 100 * 1_000_000_000)
    for m in back:
        m.t += 1.0
    res = run(msgs + back, timer=timer)
    # the first 2 frames of the new clock (34 IMU samples) are dropped as too old, then the
    # assembler restarts at the new stamps
    d = res.asm.drops()
    assert d['too_old'] == 1 + 2 * NSEG and res.asm.resyncs == 1
    assert d['late'] == 1 and d['duplicate'] == 0
    mags2 = sum(1 for m in back if m.kind == 'mag' and m.k < 2)
    assert d['mag_too_old'] == mags2
    t_new = T0 - 100 * 1_000_000_000
    st = res.stamps()
    assert st == [T0 + k * P for k in range(100)] + [t_new + k * P for k in range(2, 100)]
    assert all(f.present.all() for f in res.frames)


def test_bad_stamps_and_segments_are_counted():
    msgs = stream(50)
    res_asm = FrameAssembler(NSEG, 100.0, timeout=TIMEOUT)
    out = []
    for m in msgs:
        if m.kind == 'imu':
            out += res_asm.add_imu(m.seg, m.stamp, gyr_of(m.k, m.seg), (0, 0, 9.81), m.t)
        else:
            out += res_asm.add_mag(m.seg, m.stamp, (0, 0, 0), m.t)
        if m.k == 20 and m.seg == 2 and m.kind == 'imu':
            out += res_asm.add_imu(2, -5, (0, 0, 0), (0, 0, 0), m.t)
            out += res_asm.add_imu(2, float('nan'), (0, 0, 0), (0, 0, 0), m.t)
            out += res_asm.add_imu(2, float('inf'), (0, 0, 0), (0, 0, 0), m.t)
            out += res_asm.add_imu(17, m.stamp, (0, 0, 0), (0, 0, 0), m.t)
            out += res_asm.add_imu(-1, m.stamp, (0, 0, 0), (0, 0, 0), m.t)
            out += res_asm.add_mag(2, float('nan'), (0, 0, 0), m.t)
            out += res_asm.add_mag(2, -1, (0, 0, 0), m.t)
    out += res_asm.flush()
    assert len(out) == 50 and all(f.present.all() for f in out)
    drops(res_asm, bad_stamp=3, bad_segment=2, mag_bad_stamp=2)


def test_magnetometer_without_imu_data_is_bounded_and_counted():
    """The IMU topics stop while the magnetometers go on: no frame, so the waiting samples
    are bounded (64 per segment), the older ones counted superseded; then the newest joins
    the next frame."""
    msgs = [m for m in stream(300) if m.kind == 'mag' or m.k < 100 or m.k >= 200]
    res = run(msgs)
    assert res.stamps() == [T0 + k * P for k in list(range(100)) + list(range(200, 300))]
    waiting = {s: sum(1 for k in range(100, 201) if k % MAG_EVERY[s] == 0)
               for s in range(NSEG) if MAG_EVERY[s]}
    f200 = res.by_k()[200]
    for s in waiting:
        assert tuple(f200.mag[s]) == (1e-6 * 200, 1e-6 * s, 0.0)
    drops(res.asm, mag_superseded=sum(n - 1 for n in waiting.values()))
    assert all(len(q) == 0 for q in res.asm._mag_queue)


def test_numpy_integer_stamps_are_accepted():
    asm = FrameAssembler(2, 100.0)
    out = []
    for k in range(5):
        for s in range(2):
            out += asm.add_imu(s, np.int64(T0 + k * P), (0, 0, 0), (0, 0, 9.81), 0.01 * k)
    assert [f.stamp for f in out] == [T0 + k * P for k in range(5)]
    assert all(isinstance(f.stamp, int) for f in out) and asm.dropped_total() == 0
