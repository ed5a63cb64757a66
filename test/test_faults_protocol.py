"""Serial protocol faults: version 2 (CRC-32) against damage that version 1 lets through,
resynchronisation that keeps every intact frame, and a short fuzz run."""
import struct

import numpy as np
import pytest

from handtrack_ros.driver.protocol import (ALL_MASK, crc16, decode_frame, encode_frame,
                                           frame_length, FrameLengthError, FrameParser,
                                           HEADER_SIZE, TruncatedFrameError)
from handtrack_ros.tools.fuzz_protocol import damage, DAMAGE_KINDS, run_fuzz


def _frame(rng, seq, version, present=ALL_MASK, mag_mask=0, t_us=None):
    acc, gyr, mag = (rng.integers(-32768, 32768, (17, 3)) for _ in range(3))
    t = 1000 * seq if t_us is None else t_us
    return encode_frame(seq, t, acc, gyr, mag, present, mag_mask, version=version)


def _truncation_fooling_crc16(rng, version):
    """Frame A (seq 0) cut short and followed by an intact frame B (seq 1) whose data
    happen to hold, where A's claimed CRC lies, the CRC-16 of A's claimed span (1 in
    65 536 truncations do so by chance; here one data value of B is chosen to)."""
    acc, gyr = (rng.integers(-32768, 32768, (17, 3)) for _ in range(2))
    a = encode_frame(0, 0, acc, gyr, version=version)     # L = 220
    cut = 100
    crc_at = len(a) - cut - (2 if version == 1 else 4)   # B's offset of A's claimed CRC
    off = crc_at - HEADER_SIZE
    assert off % 2 == 0 and off // 2 < 17 * 6
    imu, comp = divmod(off // 2, 6)
    b_acc, b_gyr = (rng.integers(-32768, 32768, (17, 3)) for _ in range(2))
    b = encode_frame(1, 10_000, b_acc, b_gyr, version=version)
    c = crc16((a[:cut] + b[:crc_at])[2:])
    (b_acc if comp < 3 else b_gyr)[imu, comp % 3] = np.array([c], np.uint16).view(np.int16)[0]
    b = encode_frame(1, 10_000, b_acc, b_gyr, version=version)
    assert struct.unpack_from('<H', b, crc_at)[0] == c
    return a, a[:cut], b


def test_truncated_frame_passing_crc16_accepted_by_v1_rejected_by_v2():
    # version 1: the truncated frame is taken as data, it swallows the intact frame, and
    # no counter shows it
    a, head, b = _truncation_fooling_crc16(np.random.default_rng(20), 1)
    p1 = FrameParser()
    out1 = p1.feed(head + b)
    assert [f.seq for f in out1] == [0]
    assert not np.array_equal(out1[0].acc, decode_frame(a).acc)      # wrong data
    assert p1.stats.errors == 0
    # version 2, the same cut with the same planted value: rejected by the CRC-32, the
    # intact frame after it is returned, the truncation is counted
    a, head, b = _truncation_fooling_crc16(np.random.default_rng(20), 2)
    p2 = FrameParser()
    out2 = p2.feed(head + b)
    assert [f.seq for f in out2] == [1]
    np.testing.assert_array_equal(out2[0].acc, decode_frame(b).acc)
    assert p2.stats.truncated_frames == 1 and p2.stats.bytes_discarded == len(head)


@pytest.mark.parametrize('version', [1, 2])
def test_intact_frame_right_after_truncated_one_is_returned(version):
    """The old parser skipped a whole claimed length when the next sync followed it: a
    frame with magnetometer (L = 322) cut to 102 bytes, then a frame without (226/228
    bytes), then another: the middle frame lay inside the claim and was lost."""
    rng = np.random.default_rng(23)
    f0 = _frame(rng, 0, version, ALL_MASK, ALL_MASK)
    f1 = _frame(rng, 1, version, ALL_MASK, 0)
    f2 = _frame(rng, 2, version, ALL_MASK, ALL_MASK)
    cut = len(f0) - len(f1)                             # f2's sync at f0's claimed end
    p = FrameParser()
    out = p.feed(f0[:cut] + f1 + f2)
    assert [f.seq for f in out] == [1, 2]
    assert p.stats.truncated_frames == 1 and p.stats.crc_errors == 0
    assert p.stats.lost_frames == 0                      # seq 0 was the first one seen
    assert p.stats.bytes_discarded == cut


def test_frame_after_truncated_one_not_held_back():
    """The intact frame is returned as soon as it is complete, not only once the
    truncated one's claimed length has arrived."""
    rng = np.random.default_rng(24)
    f0 = _frame(rng, 0, 2, ALL_MASK, ALL_MASK)          # 330 bytes claimed
    f1 = _frame(rng, 1, 2, 0b11, 0)                      # a short frame
    p = FrameParser()
    out = p.feed(f0[:50] + f1)                           # 50 + 48 bytes < 330
    assert [f.seq for f in out] == [1]
    assert p.stats.truncated_frames == 1 and p.pending == 0


def test_length_mask_mismatch_rejected():
    rng = np.random.default_rng(25)
    good = _frame(rng, 5, 2, ALL_MASK, 0)
    bad = bytearray(good)
    struct.pack_into('<I', bad, 12, ALL_MASK >> 1)       # one IMU fewer than L says
    with pytest.raises(FrameLengthError, match='masks need'):
        decode_frame(bytes(bad))
    after = _frame(rng, 6, 2)
    p = FrameParser()
    out = p.feed(bytes(bad) + after)
    assert [f.seq for f in out] == [6]
    assert p.stats.length_errors == 1


def test_sequence_gap_counted_and_duplicate_dropped():
    rng = np.random.default_rng(26)
    frames = {s: _frame(rng, s, 2) for s in range(10)}
    p = FrameParser()
    out = p.feed(b''.join(frames[s] for s in (0, 1, 2, 6, 7, 7, 8)))
    assert [f.seq for f in out] == [0, 1, 2, 6, 7, 8]
    assert p.stats.seq_gaps == 1 and p.stats.lost_frames == 3
    assert p.stats.duplicates == 1
    assert p.stats.bytes_discarded == len(frames[7])


def test_v1_and_v2_mixed_and_end_of_stream_counted():
    rng = np.random.default_rng(27)
    parts = [_frame(rng, s, 1 + s % 2) for s in range(6)]
    p = FrameParser()
    out = p.feed(b''.join(parts) + parts[0][:HEADER_SIZE + 5])
    assert [f.seq for f in out] == list(range(6))
    assert p.stats.v1_frames == 3 and p.pending == HEADER_SIZE + 5
    p.flush()
    assert p.pending == 0 and p.stats.truncated_frames == 1
    assert p.stats.bytes_in == sum(map(len, parts)) + p.stats.bytes_discarded
    with pytest.raises(TruncatedFrameError):
        decode_frame(parts[1][:-1])


@pytest.mark.parametrize('kind', DAMAGE_KINDS)
def test_each_damage_kind_loses_only_the_damaged_frame(kind):
    import random
    rnd = random.Random(28)
    rng = np.random.default_rng(28)
    for trial in range(40):
        frames = [_frame(rng, s, 2, int(rng.integers(0, ALL_MASK + 1)), 0) for s in range(3)]
        d = damage(frames[1], kind, rnd)
        if d == frames[1]:
            continue
        p = FrameParser()
        out = []
        blob = frames[0] + d + frames[2]
        for k in range(0, len(blob), 7):
            out += p.feed(blob[k:k + 7])
        p.flush()
        assert [f.seq for f in out] == [0, 2], (kind, trial)
        assert p.stats.lost_frames == 1
        assert p.stats.bytes_discarded == len(d)
        assert frame_length(out[1].present, 0) + 8 == len(frames[2])


def test_short_fuzz_v2_nothing_corrupt_nothing_intact_lost():
    res = run_fuzz(frames=20_000, version=2, damage_rate=0.1, garbage_rate=0.02, seed=1)
    assert res.sent == 20_000 and res.damaged > 1500 and res.intact > 17_000
    assert all(res.damaged_by_kind[k] > 200 for k in DAMAGE_KINDS)
    assert res.corrupt_accepted == 0
    assert res.intact_lost == 0
    assert res.accepted == res.intact
    assert res.losses_counted
    assert res.stats.lost_frames == res.damaged
    assert res.stats.truncated_frames > 0 and res.stats.crc_errors > 0
