"""Frame format and streaming parser: round trips, resynchronisation, error counting."""
import struct

import numpy as np
import pytest

from handtrack_ros.driver.protocol import (
    ALL_MASK, bools_from_mask, crc16, crc32, CrcError, decode_frame, encode_frame,
    EncodeError, frame_length, frame_size, FrameHeaderError, FrameLengthError, FrameParser,
    FullScale, GRAVITY, HEADER_SIZE, mask_from_bools, MAX_FRAME_SIZE, MIN_LENGTH,
    ProtocolError, SyncError, TruncatedFrameError)


def random_frame(rng, seq, t_us=None, present=None, mag_mask=None):
    if present is None:
        present = int(rng.integers(0, ALL_MASK + 1))
    if mag_mask is None:
        mag_mask = present & int(rng.integers(0, ALL_MASK + 1))
    acc, gyr, mag = (rng.integers(-32768, 32768, (17, 3)) for _ in range(3))
    t_us = int(rng.integers(0, 2 ** 32)) if t_us is None else t_us
    return encode_frame(seq, t_us, acc, gyr, mag, present, mag_mask), (acc, gyr, mag)


def stream_of(n, rng, present=ALL_MASK, seq0=0):
    frames = []
    for i in range(n):
        data, _ = random_frame(rng, seq0 + i, 1000 * i, present, present if i % 2 else 0)
        frames.append(data)
    return frames


def garbage(rng, n):
    """Random bytes without the first sync byte, so they cannot contain a frame start."""
    g = rng.integers(0, 256, n, dtype=np.uint8)
    g[g == 0xA5] = 0x00
    return g.tobytes()


def test_crc_check_value():
    assert crc16(b'123456789') == 0x29B1
    assert crc32(b'123456789') == 0xCBF43926


@pytest.mark.parametrize('version', [1, 2])
def test_round_trip_randomised(version):
    rng = np.random.default_rng(1)
    parser = FrameParser()
    for k in range(300):
        present = int(rng.integers(0, ALL_MASK + 1))
        mag_mask = present & int(rng.integers(0, ALL_MASK + 1))
        seq = int(rng.integers(0, 70000))
        t_us = int(rng.integers(0, 2 ** 33))
        acc, gyr, mag = (rng.integers(-32768, 32768, (17, 3)) for _ in range(3))
        data = encode_frame(seq, t_us, acc, gyr, mag, present, mag_mask, version=version)
        assert len(data) == frame_length(present, mag_mask) + 4 + 2 * version
        assert len(data) == frame_size(frame_length(present, mag_mask), version)
        assert len(data) <= MAX_FRAME_SIZE and data[4] == version
        for f in (decode_frame(data), parser.feed(data)[0]):
            assert (f.seq, f.t_us) == (seq & 0xFFFF, t_us & 0xFFFFFFFF)
            assert (f.present, f.mag_mask) == (present, mag_mask)
            pb, mb = bools_from_mask(present), bools_from_mask(mag_mask)
            np.testing.assert_array_equal(f.acc[pb], acc[pb])
            np.testing.assert_array_equal(f.gyr[pb], gyr[pb])
            np.testing.assert_array_equal(f.mag[mb], mag[mb])
            assert not f.acc[~pb].any() and not f.mag[~mb].any()
    assert parser.stats.frames == 300 and parser.stats.errors == 0
    assert parser.stats.v1_frames == (300 if version == 1 else 0)


def test_mask_helpers_and_lengths():
    b = np.zeros(17, bool)
    b[[0, 5, 16]] = True
    m = mask_from_bools(b)
    assert m == (1 | 1 << 5 | 1 << 16)
    np.testing.assert_array_equal(bools_from_mask(m), b)
    assert frame_length(0, 0) == MIN_LENGTH == 16
    assert frame_size(frame_length(ALL_MASK, ALL_MASK), 1) == 328
    assert frame_size(frame_length(ALL_MASK, ALL_MASK), 2) == MAX_FRAME_SIZE == 330


def test_encode_rejects_bad_input():
    z = np.zeros((17, 3), int)
    with pytest.raises(EncodeError, match='subset'):
        encode_frame(0, 0, z, z, z, present=0b1, mag_mask=0b10)
    with pytest.raises(EncodeError, match='int16'):
        encode_frame(0, 0, z + 40000, z)
    with pytest.raises(EncodeError, match='shape'):
        encode_frame(0, 0, np.zeros((16, 3)), z)
    with pytest.raises(EncodeError, match='no magnetometer'):
        encode_frame(0, 0, z, z, None, ALL_MASK, 1)


def test_decode_typed_errors():
    rng = np.random.default_rng(2)
    data, _ = random_frame(rng, 7, 123, ALL_MASK, 0)
    with pytest.raises(SyncError):
        decode_frame(b'\x00' + data)
    with pytest.raises(TruncatedFrameError):
        decode_frame(data[:-1])
    with pytest.raises(TruncatedFrameError):
        decode_frame(data[:10])
    bad = bytearray(data)
    bad[30] ^= 0x10
    with pytest.raises(CrcError):
        decode_frame(bytes(bad))
    bad = bytearray(data)
    bad[4] = 3                                   # version
    with pytest.raises(FrameHeaderError):
        decode_frame(bytes(bad))
    bad = bytearray(data)
    struct.pack_into('<H', bad, 2, len(data) - 6 - 12)   # length disagrees with masks
    with pytest.raises(FrameLengthError):
        decode_frame(bytes(bad))
    struct.pack_into('<H', bad, 2, 1000)                  # oversize
    with pytest.raises(FrameLengthError, match='outside'):
        decode_frame(bytes(bad))
    assert issubclass(CrcError, ProtocolError) and issubclass(ProtocolError, ValueError)


def test_parser_arbitrary_chunking():
    rng = np.random.default_rng(3)
    frames = stream_of(60, rng)
    blob = b''.join(frames)
    for mode in ('bytewise', 'random'):
        p = FrameParser()
        out = []
        if mode == 'bytewise':
            for k in range(len(blob)):
                out += p.feed(blob[k:k + 1])
        else:
            cuts = np.sort(rng.integers(0, len(blob), 40))
            for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(blob)]):
                out += p.feed(blob[a:b])
        assert [f.seq for f in out] == list(range(60))
        assert p.stats.resyncs == 0 and p.stats.errors == 0 and p.pending == 0


def test_garbage_prefix_and_midstream():
    rng = np.random.default_rng(4)
    frames = stream_of(100, rng)
    bursts = {0: 57, 10: 3, 11: 200, 40: 1, 77: 500}
    parts = []
    for i, f in enumerate(frames):
        if i in bursts:
            parts.append(garbage(rng, bursts[i]))
        parts.append(f)
    p = FrameParser()
    out = p.feed(b''.join(parts))
    assert [f.seq for f in out] == list(range(100))
    assert p.stats.resyncs == len(bursts)
    assert p.stats.bytes_discarded == sum(bursts.values())
    assert p.stats.errors == 0 and p.stats.lost_frames == 0


def test_random_garbage_with_fake_syncs_never_loses_intact_frames():
    rng = np.random.default_rng(5)
    frames = stream_of(200, rng)
    parts = []
    for f in frames:
        if rng.random() < 0.3:
            g = bytearray(rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8))
            # plant fake sync patterns, some with a plausible header
            for _ in range(3):
                k = int(rng.integers(0, len(g)))
                g[k:k + 2] = b'\xa5\x5a'
            if rng.random() < 0.5:
                g += f[:HEADER_SIZE + int(rng.integers(0, 40))]   # a frame start, cut off
            parts.append(bytes(g))
        parts.append(f)
    blob = b''.join(parts)
    p = FrameParser()
    out = []
    pos = 0
    while pos < len(blob):
        n = int(rng.integers(1, 700))
        out += p.feed(blob[pos:pos + n])
        pos += n
    assert [f.seq for f in out] == list(range(200))
    assert p.stats.resyncs > 0 and p.stats.lost_frames == 0


def test_truncated_frames_counted_and_neighbours_kept():
    rng = np.random.default_rng(6)
    frames = stream_of(120, rng)
    cut = set(range(5, 115, 9))
    parts = [f[:int(rng.integers(1, len(f) - 1))] if i in cut else f
             for i, f in enumerate(frames)]
    p = FrameParser()
    out = p.feed(b''.join(parts))
    assert [f.seq for f in out] == [i for i in range(120) if i not in cut]
    assert p.stats.lost_frames == len(cut)
    assert p.stats.seq_gaps == len(cut)


def test_bit_flips_in_data_counted_exactly():
    rng = np.random.default_rng(7)
    frames = stream_of(150, rng)
    flipped = set(range(3, 147, 4))
    parts = []
    for i, f in enumerate(frames):
        if i in flipped:
            b = bytearray(f)
            k = int(rng.integers(HEADER_SIZE * 8, len(b) * 8))   # data or CRC bit
            b[k // 8] ^= 1 << (k % 8)
            f = bytes(b)
        parts.append(f)
    p = FrameParser()
    out = p.feed(b''.join(parts))
    assert [f.seq for f in out] == [i for i in range(150) if i not in flipped]
    assert p.stats.crc_errors == len(flipped)
    # each bad frame is searched byte by byte from after its sync (one run of skipped
    # bytes each) and thrown away whole
    assert p.stats.resyncs == len(flipped)
    assert p.stats.bytes_discarded == sum(len(frames[i]) for i in flipped)
    assert p.stats.lost_frames == len(flipped)


def test_bit_flips_anywhere_keep_intact_frames():
    rng = np.random.default_rng(8)
    frames = stream_of(300, rng)
    flipped = set(int(i) for i in rng.choice(np.arange(1, 299), 60, replace=False))
    parts = []
    for i, f in enumerate(frames):
        if i in flipped:
            b = bytearray(f)
            k = int(rng.integers(0, len(b) * 8))
            b[k // 8] ^= 1 << (k % 8)
            f = bytes(b)
        parts.append(f)
    p = FrameParser()
    out = p.feed(b''.join(parts))
    assert [f.seq for f in out] == [i for i in range(300) if i not in flipped]
    assert p.stats.lost_frames == len(flipped)
    assert p.stats.errors + p.stats.resyncs >= len(flipped) / 2


def test_sequence_gaps_wrap_and_restart():
    rng = np.random.default_rng(9)
    seqs = [65533, 65534, 65535, 0, 1, 4, 5, 9, 10, 2, 3]
    p = FrameParser()
    out = []
    for s in seqs:
        data, _ = random_frame(rng, s, 0, ALL_MASK, 0)
        out += p.feed(data)
    assert [f.seq for f in out] == seqs
    assert p.stats.seq_gaps == 2            # 1 -> 4 and 5 -> 9
    assert p.stats.lost_frames == 2 + 3
    assert p.stats.seq_restarts == 1        # 10 -> 2


def test_oversize_length_then_recovery():
    rng = np.random.default_rng(10)
    good = stream_of(3, rng)
    bogus = bytearray(good[0])
    struct.pack_into('<H', bogus, 2, 5000)
    p = FrameParser()
    out = p.feed(bytes(bogus) + good[1] + good[2])
    assert [f.seq for f in out] == [1, 2]
    assert p.stats.length_errors == 1


def test_parser_survives_large_random_input():
    rng = np.random.default_rng(11)
    p = FrameParser()
    errors = []
    p2 = FrameParser(on_error=errors.append)
    noise = rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes()
    tail = b''.join(stream_of(5, rng))
    for parser in (p, p2):
        out = []
        for k in range(0, len(noise), 4096):
            out += parser.feed(noise[k:k + 4096])
        out += parser.feed(tail)
        assert [f.seq for f in out][-5:] == [0, 1, 2, 3, 4]
        assert parser.pending < MAX_FRAME_SIZE
    assert all(isinstance(e, ProtocolError) for e in errors)
    assert len(errors) == p2.stats.errors


def test_full_scale_conversion():
    fs = FullScale()
    assert fs.acc_lsb == pytest.approx(16 * GRAVITY / 32768)
    assert fs.gyr_lsb == pytest.approx(np.radians(2000) / 32768)
    assert fs.mag_lsb == pytest.approx(1300e-6 / 32768)
    c = fs.to_counts('acc', np.array([1e9, -1e9, 9.80665, np.nan]))
    assert c.tolist() == [32767, -32768, 2048, 0]
    with pytest.raises(ValueError):
        FullScale(acc_g=-1)
    with pytest.raises(ValueError):
        fs.lsb('baro')
