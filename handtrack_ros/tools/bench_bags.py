"""Benchmark of bag writing, reading and recovery (not a test): prints its figures.

* io: ``write_session`` and ``read_session`` (mcap) of a ``--minutes`` long 17-IMU 100 Hz
  session with truth, ``--runs`` times; with ``--baseline DIR`` (another checkout of this
  package, e.g. ``git worktree add /tmp/base main``) the same session is written and read
  by that code in the same runs, alternating, each in its own process, and the ratio
  current / baseline is printed;
* recover: the same session's bag cut off at 70 % (a killed recording) and with three
  damaged chunks; :func:`handtrack_ros.io.mcap_recover.recover_mcap` against a recovery
  built on the ``mcap`` library's ``StreamReader`` (if installed), same files, same runs;
  both must return the same messages.

Usage: ``python -m handtrack_ros.tools.bench_bags [--minutes 10] [--runs 3]
[--baseline DIR] [--parts io,recover] [--workdir DIR]``
"""
from __future__ import annotations

import argparse
from io import BytesIO
import json
import os
from pathlib import Path
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any
import zlib

ROOT = Path(__file__).resolve().parents[2]


# ---------------------------------------------------------------------- worker (any code)
def _session(minutes: float, root: Path) -> Any:
    """Random 17-IMU 100 Hz session with truth and mag at 50 Hz (the content does not
    matter for the speed of uncompressed bags)."""
    import numpy as np
    import yaml
    from handtrack_ros.core.session import GroundTruth, ImuStreams, Session
    rng = np.random.default_rng(0)
    n = int(minutes * 60 * 100)
    s = 17
    mag = rng.normal(0, 40e-6, (n, s, 3))
    mag[1::2] = np.nan

    def unit(q: Any) -> Any:
        return q / np.linalg.norm(q, axis=-1, keepdims=True)

    gt = GroundTruth(seg_quat=unit(rng.normal(size=(n, s, 4))),
                     seg_pos=rng.normal(0, 0.1, (n, s, 3)),
                     fingertips=rng.normal(0, 0.1, (n, 5, 3)),
                     contacts=rng.normal(0, 0.1, (n, 5, 5, 3)),
                     joint_angles=rng.uniform(-1, 1, (n, 23)),
                     wcs_quat=unit(rng.normal(size=(n, 4))), wcs_pos=rng.normal(0, 1, (n, 3)))
    with open(root / 'config' / 'subject_default.yaml', encoding='utf-8') as fh:
        subject = yaml.safe_load(fh)['subject']
    imu = ImuStreams(t=np.arange(n) / 100.0, gyr=rng.normal(0, 1, (n, s, 3)),
                     acc=rng.normal(0, 9.81, (n, s, 3)), mag=mag,
                     present=np.ones((n, s), dtype=bool))
    return Session(imu=imu, subject=subject, truth=gt, initial_pose=(0.0, 0.4),
                   meta={'name': 'bench', 'start_time_ns': 1_700_000_000_000_000_000})


def _worker_io(out: Path, minutes: float, keep: bool) -> dict[str, Any]:
    from handtrack_ros.io import read_session, write_session
    code = Path(sys.modules['handtrack_ros'].__file__).resolve().parents[1]
    session = _session(minutes, code)
    t0 = time.perf_counter()
    write_session(session, out)
    t1 = time.perf_counter()
    back = read_session(out)
    t2 = time.perf_counter()
    size = sum(p.stat().st_size for p in out.iterdir())
    ok = len(back.imu) == len(session.imu) and not back.meta['warnings']
    if not keep:
        shutil.rmtree(out)
    return {'write_s': t1 - t0, 'read_s': t2 - t1, 'bytes': size, 'rows': len(back.imu),
            'ok': bool(ok), 'code': str(code)}


# ---------------------------------------------------------------------- mcap StreamReader
def stream_reader_recover(path: Path
                          ) -> tuple[dict[int, str], list[tuple[int, int, bytes]], int]:
    """What :func:`recover_mcap` does, on the ``mcap`` library's ``StreamReader``: top-level
    records up to the first one that does not read; a chunk whose records do not decompress,
    fail their CRC-32 or do not parse is skipped. Returns (channel id -> topic, messages
    (channel, log time, data) sorted by time within each chunk, damaged chunk count)."""
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import StreamReader
    channels: dict[int, str] = {}
    messages: list[tuple[int, int, bytes]] = []
    damaged = 0

    def take(records: Any, into: list) -> None:
        for r in records:
            if isinstance(r, Message):
                into.append((r.channel_id, r.log_time, r.data))
            elif isinstance(r, Channel):
                channels[r.id] = r.topic

    with open(path, 'rb') as fh:
        top = StreamReader(fh, emit_chunks=True, record_size_limit=1 << 31).records
        while True:
            try:
                rec = next(top)
            except StopIteration:
                break
            except Exception:  # noqa: B902 - cut off or damaged: stop here
                break
            if isinstance(rec, Chunk):
                found: list = []
                try:
                    raw = rec.data
                    if rec.compression != '' or len(raw) != rec.uncompressed_size:
                        raise ValueError('not an intact uncompressed chunk')
                    if rec.uncompressed_crc and zlib.crc32(raw) != rec.uncompressed_crc:
                        raise ValueError('crc')
                    inner = StreamReader(BytesIO(raw), skip_magic=True).records
                    stream = inner
                    while True:
                        try:
                            take([next(stream)], found)
                        except StopIteration:
                            break
                        except Exception as exc:  # noqa: B902
                            if type(exc).__name__ == 'EndOfFile':
                                break        # the end of the chunk's records
                            raise
                except Exception:  # noqa: B902 - a damaged chunk: skip it
                    damaged += 1
                    continue
                messages += sorted(found, key=lambda m: m[1])
            else:
                take([rec], messages)
    return channels, messages, damaged


# ---------------------------------------------------------------------- driver
def _stats(xs: list[float]) -> str:
    return f'{min(xs):6.2f} {statistics.median(xs):6.2f} {max(xs):6.2f}'


def _run_worker(code: Path, out: Path, minutes: float, keep: bool = False) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(code))
    r = subprocess.run([sys.executable, str(Path(__file__).resolve()), '--worker', str(out),
                        '--minutes', str(minutes)] + (['--keep'] if keep else []),
                       env=env, capture_output=True, text=True, cwd=str(code))
    if r.returncode != 0:
        raise SystemExit(f'worker ({code}) failed:\n{r.stderr}')
    return json.loads(r.stdout.strip().splitlines()[-1])


def bench_io(minutes: float, runs: int, baseline: Path | None, work: Path) -> None:
    codes = [('current', ROOT)] + ([('baseline', baseline)] if baseline else [])
    res: dict[str, list[dict[str, Any]]] = {k: [] for k, _ in codes}
    for i in range(runs):
        for label, code in (codes if i % 2 == 0 else codes[::-1]):
            res[label].append(_run_worker(code, work / f'io_{label}', minutes))
    first = res['current'][0]
    print(f'io: {minutes:g} min session, {first["rows"]} rows x 17 IMUs + mag + truth, '
          f'{first["bytes"] / 1e6:.0f} MB mcap; {runs} runs, seconds min / median / max')
    for label, _ in codes:
        r = res[label]
        assert all(x['ok'] for x in r), r
        print(f'  {label:8s} write {_stats([x["write_s"] for x in r])}   '
              f'read {_stats([x["read_s"] for x in r])}   ({r[0]["code"]})')
    if baseline:
        for what in ('write_s', 'read_s'):
            cur = statistics.median(x[what] for x in res['current'])
            base = statistics.median(x[what] for x in res['baseline'])
            print(f'  {what[:-2]}: current / baseline = {cur / base:.2f} (medians)')


def _damage(src: Path, dst: Path, n: int = 3) -> None:
    """Copy of ``src`` with bytes flipped in the middle of ``n`` chunks spread over it."""
    from handtrack_ros.io.mcap_io import read_index
    data = bytearray(src.read_bytes())
    with open(src, 'rb') as fh:
        chunks = read_index(fh).chunks
    for k in range(1, n + 1):
        c = chunks[k * len(chunks) // (n + 1)]
        mid = c.chunk_start_offset + c.chunk_length // 2
        for off in range(mid, mid + 64, 8):
            data[off] ^= 0x5A
    dst.write_bytes(bytes(data))


def bench_recover(minutes: float, runs: int, work: Path) -> None:
    from handtrack_ros.io.mcap_recover import recover_mcap
    bag = work / 'rec_src'
    _run_worker(ROOT, bag, minutes, keep=True)
    mcap = bag / 'rec_src.mcap'
    cut = work / 'cut.mcap'
    cut.write_bytes(mcap.read_bytes()[:int(mcap.stat().st_size * 0.7)])
    bad = work / 'damaged.mcap'
    _damage(mcap, bad)
    shutil.rmtree(bag)
    try:
        import mcap  # noqa: F401
        have_mcap = True
    except ImportError:
        have_mcap = False
    print(f'recover: {runs} runs, seconds min / median / max'
          + ('' if have_mcap else ' (mcap library not installed: ours only)'))
    for f in (cut, bad):
        ours: list[float] = []
        lib: list[float] = []
        for _ in range(runs):
            t0 = time.perf_counter()
            rec = recover_mcap(f)
            ours.append(time.perf_counter() - t0)
            n_ours = len(rec.messages)
            n_damaged = len(rec.damaged)
            if have_mcap:
                t0 = time.perf_counter()
                chans, msgs, damaged = stream_reader_recover(f)
                lib.append(time.perf_counter() - t0)
                same = ([(m[0], m[1], bytes(m[2])) for m in rec.messages]
                        == [(m[0], m[1], bytes(m[2])) for m in msgs])
            del rec
        line = (f'  {f.name:13s} {f.stat().st_size / 1e6:5.0f} MB  recover_mcap '
                f'{_stats(ours)} ({n_ours} msgs, {n_damaged} damaged chunks)')
        if have_mcap:
            line += (f'\n  {"":13s} {"":8s}  StreamReader {_stats(lib)} ({len(msgs)} msgs, '
                     f'{damaged} damaged chunks, same messages: {same}); StreamReader / ours '
                     f'= {statistics.median(lib) / statistics.median(ours):.2f}')
        print(line)
    cut.unlink()
    bad.unlink()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--minutes', type=float, default=10.0)
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--baseline', type=Path, help='another checkout of this package')
    ap.add_argument('--parts', default='io,recover')
    ap.add_argument('--workdir', type=Path, help='where the bags go (default: a temp dir)')
    ap.add_argument('--worker', type=Path, help=argparse.SUPPRESS)
    ap.add_argument('--keep', action='store_true', help=argparse.SUPPRESS)
    opt = ap.parse_args(argv)
    if opt.worker:
        print(json.dumps(_worker_io(opt.worker, opt.minutes, opt.keep)))
        return 0
    print(f'load average before: {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    with tempfile.TemporaryDirectory(prefix='bench_bags_', dir=opt.workdir) as tmp:
        parts = set(opt.parts.split(','))
        if 'io' in parts:
            bench_io(opt.minutes, opt.runs, opt.baseline, Path(tmp))
        if 'recover' in parts:
            bench_recover(opt.minutes, opt.runs, Path(tmp))
    print(f'load average after: {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    return 0


if __name__ == '__main__':
    if '--worker' in sys.argv:
        sys.path[:] = [p for p in sys.path if Path(p or '.').resolve() != Path(__file__).parent]
    sys.exit(main())
