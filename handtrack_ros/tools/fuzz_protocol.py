"""Fuzz of the serial frame parser (a command, not a test): prints its figures.

Generates frames of random content (random present and magnetometer masks, random int16
values, consecutive sequence counters, random device times) in the format version given,
damages a known fraction of them (truncation, dropped bytes, inserted bytes, bit flips,
garbage bursts written over the frame), puts bursts of garbage between some intact
frames, streams all bytes through :class:`~handtrack_ros.driver.protocol.FrameParser` in
random chunk sizes and checks every accepted frame against what was sent:

* corrupt accepted: an accepted frame that is not, byte for byte, the frame sent with its
  sequence counter at that place in the stream (must be 0);
* intact lost: an undamaged frame that was not accepted (must be 0);
* every loss counted: the parser's ``lost_frames`` (by sequence counter) equals the frames
  not accepted (but those before the first and after the last accepted frame, which no
  counter can reveal), and every byte fed is in an accepted frame or in
  ``bytes_discarded``.

Usage: ``handtrack-fuzz --frames 1000000 [--version 2] [--damage 0.1] [--seed 0]``.
The exit status is 0 when all three checks hold.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass, field
import random
import struct
import sys
import time

import numpy as np

from handtrack_ros.driver.protocol import (ALL_MASK, crc16, crc32, encode_frame, Frame,
                                           frame_length, FrameParser, ParserStats, SYNC,
                                           VERSIONS)

__all__ = ['DAMAGE_KINDS', 'FuzzResult', 'build_frame', 'damage', 'run_fuzz', 'main']

DAMAGE_KINDS = ('truncate', 'drop', 'insert', 'bitflip', 'burst')
_HEAD = struct.Struct('<2sHBBHIII')
_POPS = [bin(i).count('1') for i in range(1 << 17)]


def build_frame(version: int, seq: int, t_us: int, present: int, mag_mask: int,
                payload: bytes) -> bytes:
    """A frame from the documented layout (independent of :func:`encode_frame`, which
    :func:`run_fuzz` checks against it). ``payload``: acc/gyr then mag, int16 LE."""
    length = 16 + len(payload)
    body = _HEAD.pack(SYNC, length, version, 0, seq & 0xFFFF, t_us & 0xFFFFFFFF, present,
                      mag_mask) + payload
    if version == 1:
        return body + struct.pack('<H', crc16(body[2:]))
    return body + struct.pack('<I', crc32(body))


def damage(frame: bytes, kind: str, rnd: random.Random) -> bytes:
    """One damage of ``kind`` (see :data:`DAMAGE_KINDS`) to ``frame``; always inside the
    frame (never only before or after it)."""
    n = len(frame)
    if kind == 'truncate':
        return frame[:rnd.randrange(1, n)]
    b = bytearray(frame)
    if kind == 'drop':
        for _ in range(rnd.randint(1, 8)):
            k = rnd.randrange(len(b))
            del b[k]
    elif kind == 'insert':
        for _ in range(rnd.randint(1, 8)):
            k = rnd.randrange(1, len(b))        # strictly inside
            b[k:k] = rnd.randbytes(1)
    elif kind == 'bitflip':
        for k in rnd.sample(range(n * 8), rnd.randint(1, 4)):
            b[k // 8] ^= 1 << (k % 8)
    elif kind == 'burst':
        m = rnd.randint(1, 32)
        k = rnd.randrange(0, n - 1)
        b[k:k + m] = rnd.randbytes(min(m, n - k))
    else:
        raise ValueError(f'unknown damage kind {kind!r}')
    return bytes(b)


@dataclass
class FuzzResult:
    version: int
    sent: int = 0
    intact: int = 0
    damaged: int = 0
    damaged_by_kind: dict[str, int] = field(default_factory=dict)
    garbage_bursts: int = 0
    garbage_bytes: int = 0
    bytes_sent: int = 0
    accepted: int = 0
    corrupt_accepted: int = 0
    intact_lost: int = 0
    damaged_accepted: int = 0           # a damaged frame whose bytes still decode to it
    accepted_bytes: int = 0
    unseen_lost: int = 0                # damaged frames before the first / after the
    #                                     last accepted one (no counter can reveal them)
    parse_s: float = 0.0                # wall time in FrameParser.feed / flush
    parse_cpu_s: float = 0.0            # CPU time of this process in it
    total_s: float = 0.0
    stats: ParserStats = field(default_factory=ParserStats)
    corrupt_examples: list[str] = field(default_factory=list)

    @property
    def not_accepted(self) -> int:
        return self.sent - self.accepted

    @property
    def losses_counted(self) -> bool:
        """Every frame not accepted is in lost_frames (but those before the first and
        after the last accepted frame, which no sequence counter can reveal), every byte
        is accounted for."""
        st = self.stats
        return (st.lost_frames + self.unseen_lost == self.not_accepted and
                st.seq_restarts == 0 and
                st.duplicates == 0 and st.bytes_in == self.bytes_sent and
                st.bytes_in == self.accepted_bytes + st.bytes_discarded)

    @property
    def ok(self) -> bool:
        return self.corrupt_accepted == 0 and self.intact_lost == 0 and self.losses_counted

    def report(self) -> str:
        st = self.stats
        kinds = ', '.join(f'{k} {v}' for k, v in self.damaged_by_kind.items())
        rate = self.bytes_sent / self.parse_s if self.parse_s > 0 else float('nan')
        lines = [
            f'protocol version {self.version}',
            f'frames sent       {self.sent}',
            f'  intact          {self.intact}',
            f'  damaged         {self.damaged} ({kinds})',
            f'  garbage between {self.garbage_bursts} bursts, {self.garbage_bytes} bytes',
            f'accepted          {self.accepted}',
            f'corrupt accepted  {self.corrupt_accepted}   (must be 0)',
            f'intact lost       {self.intact_lost}   (must be 0)',
            f'damaged accepted  {self.damaged_accepted}',
            f'every loss counted: {"yes" if self.losses_counted else "NO"} '
            f'(lost_frames {st.lost_frames} + before the first and after the last '
            f'accepted frame {self.unseen_lost} = sent - accepted {self.not_accepted}; '
            'bytes in '
            f'{st.bytes_in} = in accepted frames {self.accepted_bytes} + discarded '
            f'{st.bytes_discarded})',
            'rejected candidates: ' + ', '.join(
                f'{k} {getattr(st, k)}' for k in ('crc_errors', 'truncated_frames',
                                                  'header_errors', 'length_errors')),
            f'parser counters: {st.as_dict()}',
            f'throughput: {self.bytes_sent / 1e6:.1f} MB in {self.parse_s:.2f} s of parsing = '
            f'{rate / 1e6:.2f} MB/s, {self.sent / self.parse_s:.0f} frames/s, '
            f'{self.parse_s / self.sent * 1e6:.2f} us per frame; CPU time '
            f'{self.parse_cpu_s / self.sent * 1e6:.2f} us per frame (total run '
            f'{self.total_s:.1f} s)',
            'result: ' + ('PASS' if self.ok else 'FAIL'),
        ]
        lines += [f'  corrupt: {e}' for e in self.corrupt_examples]
        return '\n'.join(lines)


def _canonical(f: Frame) -> bytes:
    """Payload bytes of a decoded frame in frame order (to compare with what was sent)."""
    pb = f.present_bools
    parts = [np.concatenate([f.acc[pb], f.gyr[pb]], axis=1).astype('<i2').tobytes()]
    if f.mag_mask:
        parts.append(f.mag[f.mag_bools].astype('<i2').tobytes())
    return b''.join(parts)


def _self_check(version: int, rnd: random.Random) -> None:
    """The fuzz's own frame builder agrees with :func:`encode_frame`."""
    for _ in range(20):
        present = rnd.getrandbits(17)
        mag = present & rnd.getrandbits(17)
        acc, gyr, mg = (np.array([[rnd.randint(-32768, 32767) for _ in range(3)]
                                  for _ in range(17)]) for _ in range(3))
        pb = (present >> np.arange(17)) & 1 == 1
        mb = (mag >> np.arange(17)) & 1 == 1
        payload = np.concatenate([acc[pb], gyr[pb]], axis=1).astype('<i2').tobytes() + \
            (mg[mb].astype('<i2').tobytes() if mag else b'')
        seq, t_us = rnd.getrandbits(16), rnd.getrandbits(32)
        a = build_frame(version, seq, t_us, present, mag, payload)
        b = encode_frame(seq, t_us, acc, gyr, mg, present, mag, version=version)
        if a != b or len(payload) + 16 != frame_length(present, mag):
            raise AssertionError('fuzz frame builder disagrees with encode_frame')


def run_fuzz(frames: int = 1_000_000, version: int = 2, damage_rate: float = 0.1,
             garbage_rate: float = 0.02, seed: int = 0, max_chunk: int = 2048,
             block: int = 20_000) -> FuzzResult:
    """Generate, damage, stream and check ``frames`` frames (see the module docstring)."""
    if version not in VERSIONS:
        raise ValueError(f'version {version} (known: {VERSIONS})')
    t_start = time.perf_counter()
    rnd = random.Random(seed)
    _self_check(version, rnd)
    res = FuzzResult(version, damaged_by_kind={k: 0 for k in DAMAGE_KINDS})
    parser = FrameParser()
    expect_idx = 0                       # index of the next frame that may be accepted
    sent_payload: dict[int, tuple[int, int, int, bytes]] = {}
    intact_idx: set[int] = set()
    done = 0
    carry = b''
    while done < frames:
        n = min(block, frames - done)
        parts = []
        placed = []                      # (index, offset in the block, frame, damage)
        off = 0
        for i in range(done, done + n):
            present = ALL_MASK if rnd.random() < 0.5 else rnd.getrandbits(17)
            mag = 0 if rnd.random() < 0.5 else present & rnd.getrandbits(17)
            payload = rnd.randbytes(12 * _POPS[present] + 6 * _POPS[mag])
            t_us = rnd.getrandbits(32)
            f = build_frame(version, i, t_us, present, mag, payload)
            sent_payload[i] = (t_us, present, mag, payload)
            if rnd.random() < garbage_rate:
                g = rnd.randbytes(rnd.randint(1, 64))
                res.garbage_bursts += 1
                res.garbage_bytes += len(g)
                parts.append(g)
                off += len(g)
            kind = None
            d = f
            if rnd.random() < damage_rate:
                kind = DAMAGE_KINDS[rnd.randrange(len(DAMAGE_KINDS))]
                d = damage(f, kind, rnd)
            placed.append((i, off, f, kind))
            parts.append(d)
            off += len(d)
        block_bytes = b''.join(parts)
        # A frame is intact when its exact bytes are in the stream, not overlapping the
        # intact frame before it. So a damage that the next bytes happen to repair (the
        # last byte dropped and the next frame's first byte equal to it) leaves that frame
        # intact and spoils the next one ('neighbour'); one byte inserted before an equal
        # last byte leaves it intact with garbage after it.
        prev_end = 0
        for i, o, f, kind in placed:
            intact = o >= prev_end and (kind is None or block_bytes[o:o + len(f)] == f)
            if intact:
                prev_end = o + len(f)
                res.intact += 1
                intact_idx.add(i)
            else:
                k = kind if kind is not None else 'neighbour'
                res.damaged += 1
                res.damaged_by_kind[k] = res.damaged_by_kind.get(k, 0) + 1
        res.sent += n
        done += n
        blob = carry + block_bytes
        res.bytes_sent += len(blob) - len(carry)
        # random chunks; the tail of the block is carried into the next block's first chunk
        pos = 0
        chunks = []
        while len(blob) - pos > max_chunk or (done >= frames and pos < len(blob)):
            k = rnd.randint(1, max_chunk) if rnd.random() < 0.9 else rnd.randint(1, 16)
            chunks.append(blob[pos:pos + k])
            pos += k
        carry = blob[pos:]
        t0, c0 = time.perf_counter(), time.process_time()
        out = []
        for c in chunks:
            out += parser.feed(c)
        if done >= frames:
            parser.flush()
        res.parse_s += time.perf_counter() - t0
        res.parse_cpu_s += time.process_time() - c0
        for fr in out:
            res.accepted += 1
            idx = expect_idx + ((fr.seq - expect_idx) & 0xFFFF)
            sent = sent_payload.get(idx)
            ok = sent is not None and (fr.t_us, fr.present, fr.mag_mask) == sent[:3] and \
                _canonical(fr) == sent[3]
            if not ok:
                res.corrupt_accepted += 1
                if len(res.corrupt_examples) < 5:
                    res.corrupt_examples.append(
                        f'seq {fr.seq}, present 0x{fr.present:05x}, mag 0x{fr.mag_mask:05x}'
                        f', t_us {fr.t_us}, |acc| max count {int(np.abs(fr.acc).max())}')
                continue
            res.accepted_bytes += 16 + len(sent[3]) + (6 if version == 1 else 8)
            if idx in intact_idx:
                intact_idx.discard(idx)
            else:
                res.damaged_accepted += 1
            if res.accepted == 1 + res.corrupt_accepted:      # the first good frame
                res.unseen_lost = idx
            for j in range(expect_idx, idx + 1):
                sent_payload.pop(j, None)
            expect_idx = idx + 1
        # frames older than the last accepted one can no longer be accepted
        res.intact_lost += sum(1 for j in intact_idx if j < expect_idx)
        intact_idx = {j for j in intact_idx if j >= expect_idx}
    res.intact_lost += len(intact_idx)
    res.unseen_lost += frames - expect_idx
    res.stats = parser.stats
    res.total_s = time.perf_counter() - t_start
    return res


def main(args: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='handtrack-fuzz', description=__doc__.split('\n')[0])
    ap.add_argument('--frames', type=int, default=1_000_000)
    ap.add_argument('--version', type=int, default=2, choices=VERSIONS,
                    help='frame format version to fuzz (default 2)')
    ap.add_argument('--damage', type=float, default=0.1,
                    help='fraction of frames damaged (default 0.1)')
    ap.add_argument('--garbage', type=float, default=0.02,
                    help='fraction of frames preceded by a garbage burst (default 0.02)')
    ap.add_argument('--max-chunk', type=int, default=2048,
                    help='largest chunk fed to the parser, bytes (default 2048)')
    ap.add_argument('--seed', type=int, default=0)
    opt = ap.parse_args(args)
    if opt.frames < 1 or not 0 <= opt.damage <= 1 or not 0 <= opt.garbage <= 1 or \
            opt.max_chunk < 1:
        print('handtrack-fuzz: need --frames >= 1, --damage and --garbage in [0, 1], '
              '--max-chunk >= 1', file=sys.stderr)
        return 2
    res = run_fuzz(opt.frames, opt.version, opt.damage, opt.garbage, opt.seed, opt.max_chunk)
    print(res.report())
    return 0 if res.ok else 1


if __name__ == '__main__':
    sys.exit(main())
