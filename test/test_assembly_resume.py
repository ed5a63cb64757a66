"""The frame assembler's completeness check resumes where it stopped (nodes/assembly.py,
``FrameAssembler._complete``): it must give the frames of a full pass over the 17
segments at every message, in every order and under every fault."""
from __future__ import annotations

import random

import numpy as np
import pytest

from handtrack_ros.nodes.assembly import FrameAssembler

NSEG = 17
P = 4_000_000                        # 250 Hz, ns
T0 = 7_000_000_000


class FullPass(FrameAssembler):
    """The reference: every check a full pass from segment 0."""

    def _complete(self, p) -> bool:
        if p.ndone < self._nexp:
            return False
        return self._waiting_segment(p, 0, self.nseg) < 0


def messages(rng: random.Random, n: int) -> list[tuple]:
    """(arrival s, kind, segment, stamp) of n frames: per frame each segment's IMU and,
    every mag_every[s] frames, its magnetometer; faults: a segment missing now and then,
    a strip gone for a while, a lagging segment, shuffled order inside a frame, a
    magnetometer sample one frame late."""
    mag_every = [rng.choice([1, 1, 2, 0]) for _ in range(NSEG)]
    gone = set(range(rng.randrange(NSEG - 3), NSEG)) if rng.random() < 0.5 else set()
    gone_k = (rng.randrange(n), rng.randrange(n))
    lag = rng.randrange(NSEG)
    out = []
    for k in range(n):
        st = T0 + k * P
        t = k * P * 1e-9
        frame = []
        for s in range(NSEG):
            if rng.random() < 0.03 or (s in gone and min(gone_k) <= k <= max(gone_k)):
                continue
            dt = 3 * P * 1e-9 if s == lag and rng.random() < 0.1 else 0.0
            frame.append((t + dt, 'imu', s, st))
            if mag_every[s] and k % mag_every[s] == 0:
                late = P * 1e-9 if rng.random() < 0.05 else 0.0
                frame.append((t + dt + late, 'mag', s, st))
        if rng.random() < 0.3:
            rng.shuffle(frame)
        out += [(t + 1e-5 * j if m[0] == t else m[0], *m[1:]) for j, m in enumerate(frame)]
    return sorted(out, key=lambda m: m[0])


def play(asm: FrameAssembler, msgs: list[tuple]) -> list[tuple]:
    out = []
    for t, kind, s, st in msgs:
        out += asm.poll(t) if kind == 'imu' and s == 0 else []
        if kind == 'imu':
            out += asm.add_imu(s, st, (float(s), st * 1e-9, 0.0), (0.0, 0.0, 9.81), t)
        else:
            out += asm.add_mag(s, st, (1e-6 * s, 0.0, 0.0), t)
    out += asm.poll(1e9)
    out += asm.flush()
    return [(f.stamp, f.reason, f.present.tobytes(), np.nan_to_num(f.mag, nan=-1.0).tobytes(),
             np.nan_to_num(f.gyr, nan=-1.0).tobytes()) for f in out]


@pytest.mark.parametrize('seed', range(12))
def test_resumed_check_gives_the_frames_of_a_full_pass(seed):
    rng = random.Random(seed)
    msgs = messages(rng, 300)
    ref, fast = FullPass(NSEG, 250.0), FrameAssembler(NSEG, 250.0)
    a, b = play(ref, msgs), play(fast, msgs)
    assert len(a) > 250
    assert a == b
    assert ref.drops() == fast.drops() and ref.reasons == fast.reasons
    # the streams hold complete and incomplete frames both, so both answers were checked
    assert fast.reasons['complete'] > 100
    assert fast.incomplete > 0


def test_a_frame_waits_for_its_last_magnetometer_sample():
    asm = FrameAssembler(3, 100.0)
    st = [T0 + k * 10_000_000 for k in range(3)]
    out = []
    for k in range(2):                       # learn the magnetometer period
        for s in range(3):
            out += asm.add_imu(s, st[k], (0.0, 0.0, 0.0), (0.0, 0.0, 9.81), 0.0)
            out += asm.add_mag(s, st[k], (1.0, 0.0, 0.0), 0.0)
    n = len(out)
    for s in range(3):
        assert asm.add_imu(s, st[2], (0.0, 0.0, 0.0), (0.0, 0.0, 9.81), 0.0) == []
    assert asm.add_mag(0, st[2], (1.0, 0.0, 0.0), 0.0) == []
    assert asm.add_mag(2, st[2], (1.0, 0.0, 0.0), 0.0) == []     # out of segment order
    last = asm.add_mag(1, st[2], (1.0, 0.0, 0.0), 0.0)
    assert [f.stamp for f in last] == [st[2]] and last[0].reason == 'complete'
    assert np.isfinite(last[0].mag).all() and n == 2
