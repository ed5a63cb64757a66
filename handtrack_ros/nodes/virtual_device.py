"""Command line of the virtual base unit (no ROS needed).

Opens a pseudo-terminal, tells its path, and plays a session on it as the real base unit
would::

    python -m handtrack_ros.nodes.virtual_device --print-port --link /tmp/ttyHAND \\
        --loop --unplug F2:10:15 --send-log /tmp/send.csv

then ``python -m handtrack_ros.nodes.driver_node --ros-args -p port:=/tmp/ttyHAND``.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading

from handtrack_ros.driver.calibration import CalibrationError, load_calibration
from handtrack_ros.driver.protocol import FullScale, VERSION, VERSIONS
from handtrack_ros.driver.virtual_device import (load_or_simulate_session,
                                                 parse_clock_fault, parse_unplug, play,
                                                 PtyPort, SendLog, VirtualDevice)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='virtual_device', description=__doc__.split('\n')[0])
    ap.add_argument('--session', default='builtin',
                    help="'builtin' (default) or a .npz with t, gyr, acc, mag, present")
    ap.add_argument('--duration', type=float, default=20.0,
                    help='length of the built-in session, s (default 20)')
    ap.add_argument('--rate', type=float, default=100.0, help='built-in sample rate, Hz')
    ap.add_argument('--mag-rate', type=float, default=50.0,
                    help='built-in magnetometer rate, Hz (<= rate)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--loop', action='store_true', help='play the session over and over')
    ap.add_argument('--speed', type=float, default=1.0, help='playback speed factor')
    ap.add_argument('--run-time', type=float, default=None,
                    help='stop after this much device time, s')
    ap.add_argument('--link', default=None, help='create a symlink to the port here')
    ap.add_argument('--print-port', action='store_true',
                    help='print the port path on stdout (first line)')
    ap.add_argument('--unplug', action='append', default=[], metavar='NAME:START:END',
                    help='unplug a finger strip (F1..F5) or a segment for a device-time '
                         'window, e.g. F2:10.0:15.0; repeatable')
    ap.add_argument('--garbage-rate', type=float, default=0.0,
                    help='probability per frame of a garbage burst or a bit flip')
    ap.add_argument('--calibration', default=None,
                    help='calibration YAML to invert (default: identity)')
    ap.add_argument('--acc-range-g', type=float, default=FullScale.acc_g)
    ap.add_argument('--gyr-range-dps', type=float, default=FullScale.gyr_dps)
    ap.add_argument('--mag-range-ut', type=float, default=FullScale.mag_ut)
    ap.add_argument('--device-time-start', type=int, default=0,
                    help='device timestamp of the first frame, us (uint32, wraps)')
    ap.add_argument('--seq-start', type=int, default=0)
    ap.add_argument('--clock-fault', action='append', default=[],
                    metavar='KIND:START[:VALUE]',
                    help='device clock fault: stuck:START:DURATION, back:START:SECONDS, '
                         'ahead:START:SECONDS or restart:START (s of playback); repeatable')
    ap.add_argument('--protocol-version', type=int, default=VERSION, choices=VERSIONS,
                    help=f'frame format version (default {VERSION}; 1: CRC-16 frames of '
                         'older base units)')
    ap.add_argument('--send-log', default=None,
                    help='write (index, seq, device time, row, send times) per frame '
                         '(.csv or .npz)')
    return ap


def main(args: list[str] | None = None) -> int:
    opt = build_parser().parse_args(args)
    try:
        unplug = [parse_unplug(s) for s in opt.unplug]
        clock = [parse_clock_fault(s) for s in opt.clock_fault]
        cal = load_calibration(opt.calibration) if opt.calibration else None
        fs = FullScale(opt.acc_range_g, opt.gyr_range_dps, opt.mag_range_ut)
        session = load_or_simulate_session(opt.session, opt.duration, opt.rate,
                                           opt.mag_rate, opt.seed)
        device = VirtualDevice(session, cal, fs, unplug, loop=opt.loop,
                               device_time_start_us=opt.device_time_start,
                               seq_start=opt.seq_start, garbage_rate=opt.garbage_rate,
                               seed=opt.seed, protocol_version=opt.protocol_version,
                               clock_faults=clock)
    except (ValueError, CalibrationError, OSError) as exc:
        print(f'virtual_device: {exc}', file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):       # also when started with SIGINT ignored
        signal.signal(sig, lambda *_: stop.set())
    log = SendLog() if opt.send_log else None
    port = PtyPort(opt.link)
    stats = None
    try:
        if opt.print_port:
            print(port.path, flush=True)
        print(f'virtual_device: {port.path}' + (f' -> {opt.link}' if opt.link else '') +
              f', {device.rate:.0f} Hz, {len(device)} samples' +
              (' (loop)' if opt.loop else ''), file=sys.stderr, flush=True)
        stats = play(device, port.write, opt.speed, opt.run_time, stop, log)
    except KeyboardInterrupt:
        pass
    finally:
        port.close()
        if log is not None:
            log.save(opt.send_log)
    if stats is not None:
        print(f'virtual_device: {stats}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
