"""handtrack-bench-capture: hand_composed's raw capture (``record_file``) at 1 kHz, checked.

Per run, the virtual device plays a synthetic session (17 IMUs, ``--rate`` Hz, default
1000) through a pseudo-terminal into hand_composed over real DDS, with ``record_file`` set,
and a subscriber here stands in for the FES controller. Then the capture is checked
against the device's send log:

* frames sent (by the device, from the first frame in the capture to its last one), not
  read (the device could not write them: the node's reader fell behind, as a UART would
  overrun), captured (intact frames in the capture), lost (written to the port but not in
  the capture, matched by device time), tail (written after the capture's last frame and
  still in the pseudo-terminal when the device closed it: nobody can read those), CRC and
  other parser errors, payload bytes;
* it replays (:mod:`handtrack_ros.driver.capture`: the ``port:=replay:PATH`` transport
  into the driver's decoder) to the same frames, converts to a bag
  (:func:`~handtrack_ros.io.bag.write_session`) that reads back with one row per frame,
  and the virtual device plays that bag (its ``--session BAG``: the frames it would send
  decode to the same count);
* fingertip latency p50 / p99 (serial frame written -> fingertips received) with capture,
  and in a run of the same length without it.

``--runs`` pairs (default 3) and their min / median / max. Not a test: it prints a table.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import shutil
import sys
import tempfile
import time

import numpy as np

from .live_chain import ChainRecorder, LiveChain, load_send_log, map_stamps, save_session_npz
from .synthetic import synthetic_session
from ..driver.capture import capture_session, device_times, read_capture_samples
from ..driver.protocol import FrameParser

__all__ = ['main', 'run_composed', 'check_capture']


def run_composed(rate: float, duration: float, domain: int, workdir: Path,
                 record: Path | None, tag: str, rest: float = 4.0, realtime: int = 0) -> dict:
    """One run of hand_composed on the virtual device; fingertip latency and, with
    ``record``, the capture written there. Returns the row (with the send log)."""
    mag_every = max(1, int(round(rate / 100.0)))
    session = synthetic_session(duration, rate, rest=rest, seed=1, mag_every=mag_every,
                                noise=True)
    npz = save_session_npz(session.imu, workdir / f'session_{int(rate)}.npz')
    link = workdir / f'tty_{tag}'
    send_log = workdir / f'send_{tag}.npz'
    row: dict = {'tag': tag, 'rate': rate}
    params = {'port': str(link), 'reconnect_interval': 0.05, 'rate': rate,
              'mag_rate': rate / mag_every, 'method': 'M2', 'realtime_priority': realtime}
    if record is not None:
        params['record_file'] = str(record)
    rec = None
    with LiveChain(domain, workdir / f'logs_{tag}') as chain:
        try:
            rec = ChainRecorder(domain, fes_only=True)
            chain.start_node('hand_composed', 'handtrack_ros.nodes.composed', params)
            if not rec.wait_graph({'fingertips': (1, 1)}, 30.0):
                row['error'] = 'graph did not come up: ' + chain.log('hand_composed')[-400:]
                return row
            chain.start_device(npz, link, send_log,
                               ['--loop', '--run-time', str(duration + 0.5)])
            deadline = time.monotonic() + duration + 15.0
            while chain.alive('virtual_device') and time.monotonic() < deadline:
                rec.spin_for(0.2)
            rec.spin_for(1.0)
        finally:
            if rec is not None:
                rec.close()
    # the capture is complete once the node has stopped (LiveChain's exit: SIGTERM)
    log = load_send_log(send_log)
    row['log'] = log
    st, recv, _, _ = rec.data.tip_arrays()
    row.update(p50=float('nan'), p99=float('nan'), delivered=0)
    if len(st) == 0:                   # not aligned yet (a session shorter than its rest)
        return row
    n = len(session.imu)
    idx = map_stamps(st, log['send_wall_ns'], rate)
    ok = idx < n
    lat = (recv[ok] - log['send_mono_ns'][idx[ok]]) * 1e-6
    row['delivered'] = len(np.unique(idx[ok]))
    row['missed'] = n - int(idx[ok].min()) - row['delivered']
    # the stamp -> frame mapping (live_chain.map_stamps) counts gap by gap: with frames
    # missing by the hundred (an overloaded machine) it slips, and so would the latency
    if row['missed'] <= 0.01 * n:
        row['p50'] = float(np.percentile(lat, 50))
        row['p99'] = float(np.percentile(lat, 99))
    return row


def check_capture(capture: Path, log: dict, workdir: Path) -> dict:
    """Frames sent / captured / lost, errors, bytes; replay, bag and virtual-device
    round trips of one capture (see the module's doc)."""
    samples, rep = read_capture_samples(capture)
    out = {'captured': rep.frames, 'bytes': rep.bytes, 'crc_errors': rep.crc_errors,
           'parser_errors': rep.errors, 'seq_lost': rep.lost_frames}
    taken = log['present_mask'] != -1                 # frames the port took
    dev_t = log['device_time_us']
    got = device_times(samples)
    if len(got) == 0:
        out.update(sent=len(dev_t), port_dropped=int((~taken).sum()), lost=int(taken.sum()),
                   extra=0, tail=0)
        return out
    # the window of the capture: from its first frame to its last one; frames still in the
    # pseudo-terminal when the device closed it at the end cannot be read by anyone (tail)
    k0 = int(np.flatnonzero(dev_t == got[0])[0]) if (dev_t == got[0]).any() else 0
    k1 = int(np.flatnonzero(dev_t == got[-1])[-1]) if (dev_t == got[-1]).any() \
        else len(dev_t) - 1
    win = slice(k0, k1 + 1)
    out['sent'] = k1 + 1 - k0
    out['port_dropped'] = int((~taken[win]).sum())   # the reader fell behind the device
    out['lost'] = int(np.count_nonzero(taken[win] & ~np.isin(dev_t[win], got)))
    out['extra'] = int(np.count_nonzero(~np.isin(got, dev_t[taken])))
    out['tail'] = int(taken[k1 + 1:].sum())
    # the bag, and the virtual device playing it
    session, _ = capture_session(capture)
    bag = workdir / f'{capture.stem}_bag'
    shutil.rmtree(bag, ignore_errors=True)
    from ..io.bag import read_session, write_session
    write_session(session, bag)
    back = read_session(bag)
    out['bag_rows'] = len(back.imu)
    out['bag_warnings'] = len(back.meta.get('warnings', []))
    out['replay_frames'] = len(read_capture_samples(capture)[0])
    out['device_frames'] = device_replay_frames(bag)
    return out


def device_replay_frames(session_source: Path) -> int:
    """How many intact frames the virtual device would send playing ``session_source``
    (its ``--session``), decoded by the driver's parser."""
    from ..driver.virtual_device import load_or_simulate_session, VirtualDevice
    dev = VirtualDevice(load_or_simulate_session(session_source))
    parser = FrameParser()
    return sum(len(parser.feed(dev.frame(i))) for i in range(len(dev)))


def _lat(row: dict) -> str:
    """p50 / p99 of a run, or why not (frames missed: the stamp mapping would slip)."""
    if np.isfinite(row.get('p99', np.nan)):
        return f"{row['p50']:6.2f} / {row['p99']:6.2f}"
    return f"n/a ({row.get('missed', 0)} missed)"


def _stats(values: list[float]) -> str:
    if not values:
        return '-'
    v = np.asarray(values, float)
    return f'{v.min():.2f} / {np.median(v):.2f} / {v.max():.2f}'


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='handtrack-bench-capture',
                                 description=__doc__.split('\n')[0])
    ap.add_argument('--rate', type=float, default=1000.0, help='sample rate, Hz (1000)')
    ap.add_argument('--duration', type=float, default=10.0,
                    help='seconds of session per run (default 10)')
    ap.add_argument('--runs', type=int, default=3, help='pairs of runs (default 3)')
    ap.add_argument('--domain', type=int,
                    default=int(os.environ.get('HANDTRACK_BENCH_DOMAIN', '135')))
    ap.add_argument('--realtime', type=int, default=0, metavar='PRIO',
                    help="the node's reader thread under SCHED_FIFO at PRIO (needs "
                    'CAP_SYS_NICE; 0: normal scheduling)')
    ap.add_argument('--no-baseline', action='store_true',
                    help='only the runs with capture (no latency comparison)')
    ap.add_argument('--workdir', default=None, help='keep captures, bags and logs here')
    opt = ap.parse_args(argv)
    work = Path(opt.workdir) if opt.workdir else Path(tempfile.mkdtemp(prefix='bench_cap_'))
    work.mkdir(parents=True, exist_ok=True)
    print(f'handtrack-bench-capture: hand_composed, 17 IMUs at {opt.rate:g} Hz, '
          f'{opt.duration:g} s per run, {opt.runs} runs, reader '
          f'{"SCHED_FIFO " + str(opt.realtime) if opt.realtime else "normal"}, '
          f'{os.cpu_count()} CPUs, '
          f'ROS_DOMAIN_ID {opt.domain}, files in {work}; load average '
          f'{" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    print(f"{'run':>3s} {'sent':>7s} {'not read':>8s} {'captured':>8s} {'lost':>5s} "
          f"{'tail':>5s} {'crc':>4s} {'errors':>6s} {'MB':>6s} {'replay':>7s} {'bag rows':>8s} "
          f"{'device':>7s}  p50/p99 ms capture  p50/p99 ms without")
    p99_rec, p99_base, p50_rec, p50_base, lost, rc = [], [], [], [], [], 0
    for k in range(opt.runs):
        cap = work / f'capture_{k}.htcap'
        r = run_composed(opt.rate, opt.duration, opt.domain, work, cap, f'rec{k}',
                         realtime=opt.realtime)
        if 'error' in r:
            print(f'{k:3d} error: {r["error"]}', flush=True)
            rc = 1
            continue
        c = check_capture(cap, r['log'], work)
        b = None
        if not opt.no_baseline:
            b = run_composed(opt.rate, opt.duration, opt.domain, work, None, f'base{k}',
                             realtime=opt.realtime)
            if 'error' in b:
                print(f'    baseline error: {b["error"]}')
                b = None
        if np.isfinite(r['p99']):
            p99_rec.append(r['p99'])
            p50_rec.append(r['p50'])
        if b is not None and np.isfinite(b['p99']):
            p99_base.append(b['p99'])
            p50_base.append(b['p50'])
        lost.append(c['lost'] + c['port_dropped'])
        if c['lost'] or c['port_dropped'] or c['crc_errors'] or c['extra'] or \
                c['replay_frames'] != c['captured'] or c['bag_rows'] != c['captured'] or \
                c['device_frames'] != c['captured']:
            rc = 1
        base = _lat(b) if b is not None else '-'
        print(f"{k:3d} {c['sent']:7d} {c['port_dropped']:8d} {c['captured']:8d} "
              f"{c['lost']:5d} {c['tail']:5d} {c['crc_errors']:4d} "
              f"{c['parser_errors']:6d} {c['bytes'] / 1e6:6.2f} {c['replay_frames']:7d} "
              f"{c['bag_rows']:8d} {c['device_frames']:7d}  {_lat(r)}    {base}", flush=True)
    print(f'fingertip latency p99 ms, min / median / max: with capture {_stats(p99_rec)}, '
          f'without {_stats(p99_base)}; p50: {_stats(p50_rec)} and {_stats(p50_base)}; '
          f'frames lost per run: {lost}')
    print(f'load average after: {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    return rc


if __name__ == '__main__':
    sys.exit(main())
