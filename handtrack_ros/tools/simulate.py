"""handtrack-simulate: generate the simulated evaluation sessions as files.

    handtrack-simulate --out sim_sessions --suite lab,clinic,long --seed 0

writes one file per session: rosbag2 (MCAP) through ``handtrack_ros.io.bag.write_session``
when that module is available, otherwise ``.npz`` (``handtrack_ros.sim.save_npz``).
``--check`` also runs each session through the core pipeline and prints B/M1/M2 errors
against the ground truth.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

from ..sim.virtual_hand import SUITES, SimulationError, list_protocols, simulate_suite

__all__ = ['main', 'write_session_file']


def _bag_writer():
    try:
        mod = importlib.import_module('handtrack_ros.io.bag')
    except ImportError:
        return None
    return getattr(mod, 'write_session', None)


def write_session_file(session, out_dir: Path, fmt: str = 'auto') -> Path:
    """Write one session into ``out_dir``; 'auto' prefers rosbag2 (MCAP), else npz."""
    name = session.meta.get('name', 'session')
    writer = _bag_writer() if fmt in ('auto', 'bag') else None
    if fmt == 'bag' and writer is None:
        raise SimulationError('--format bag: handtrack_ros.io.bag.write_session is not available')
    if writer is not None:
        path = out_dir / name
        writer(session, path, storage='mcap')
        return path
    from ..sim.npz import save_npz
    return save_npz(session, out_dir / (name + '.npz'))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='handtrack-simulate', description=__doc__.split('\n')[0])
    p.add_argument('--out', default='sim_sessions', help='output folder (created)')
    p.add_argument('--suite', default='lab,clinic,long',
                   help='comma-separated subset of lab,clinic,long')
    p.add_argument('--seed', default='0', help='seed or comma-separated seeds')
    p.add_argument('--rate', type=float, default=100.0, help='gyro/acc rate in Hz (<= 2000)')
    p.add_argument('--long-minutes', type=float, default=20.0, help='length of the long session')
    p.add_argument('--side', choices=('left', 'right'), default='left')
    p.add_argument('--pose-sd', type=float, default=None, metavar='DEG',
                   help='how exactly the initial pose is held: N(0, DEG) per joint angle '
                   '(thumb CMC 2x, wrist 4/3x; default 0: exactly the nominal pose; 1.5 is '
                   'realistic for fingers flat on the table)')
    p.add_argument('--protocols', default=None,
                   help='comma-separated subset of the suite protocols (e.g. P1,P3)')
    p.add_argument('--format', choices=('auto', 'bag', 'npz'), default='auto')
    p.add_argument('--check', action='store_true',
                   help='run B/M1/M2 on each session and print errors against the truth')
    p.add_argument('--window', type=float, default=300.0,
                   help='window (s) of the per-window errors of long sessions with --check')
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        suites = [s.strip() for s in args.suite.split(',') if s.strip()]
        for s in suites:
            if s not in SUITES:
                raise SimulationError(f'--suite: unknown {s!r} (known: {", ".join(SUITES)})')
        try:
            seeds = [int(s) for s in str(args.seed).split(',')]
        except ValueError:
            raise SimulationError(f'--seed: expected integers, got {args.seed!r}') from None
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise SimulationError(f'--out: {out} exists and is not a folder')
        out.mkdir(parents=True, exist_ok=True)
        results = []
        for suite in suites:
            t0 = time.time()
            protos = None
            if args.protocols and suite != 'long':
                known = list_protocols(suite)
                protos = [p for p in args.protocols.split(',') if p in known]
                if not protos:
                    continue
            sessions = simulate_suite(suite, seeds, rate=args.rate, side=args.side,
                                      long_minutes=args.long_minutes, protocols=protos,
                                      pose_sd_deg=args.pose_sd)
            for s in sessions:
                path = write_session_file(s, out, args.format)
                print(f'{path}  ({len(s.imu)} samples, {s.imu.t[-1]:.1f} s)')
                if args.check:
                    from ..sim.check import check_session
                    results.append(check_session(s, args.window if suite == 'long' else None))
            print(f'suite {suite}: {len(sessions)} sessions in {time.time() - t0:.1f} s')
        if args.check:
            from ..sim.check import format_table
            print(format_table(results))
    except SimulationError as exc:
        print(f'handtrack-simulate: error: {exc}', file=sys.stderr)
        return 2
    except (OSError, _output_errors()) as exc:   # output folder or bag cannot be written
        where = f'{exc.filename}: ' if getattr(exc, 'filename', None) else ''
        text = ' '.join(str(getattr(exc, 'strerror', None) or exc).split())
        print(f'handtrack-simulate: error: {where}{text}', file=sys.stderr)
        return 1
    return 0


def _output_errors() -> type[BaseException]:
    """The bag writer's error class (a never-raised one when the bag module is absent)."""
    try:
        from ..io.bag import BagError
    except ImportError:
        return SimulationError
    return BagError


if __name__ == '__main__':
    sys.exit(main())
