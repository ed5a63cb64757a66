"""``python -m handtrack_ros.io BAG [BAG ...]``: what a bag holds and how it reads back.

``python -m handtrack_ros.io --recover OUT BAG`` rewrites a cut-off, damaged or unclosed bag
(a killed recorder's) as a complete bag at OUT (:func:`handtrack_ros.io.recover.recover_bag`).
Errors are one line on stderr each, naming the file; the exit code is 1 if any bag failed.
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys

from .bag import bag_info, BagError, read_session
from ..core.model import SEGMENTS, SubjectError


def main(argv: list[str] | None = None) -> int:
    """``python -m handtrack_ros.io BAG [BAG ...]``: print what a bag holds."""
    parser = argparse.ArgumentParser(description='Show the topics of handtrack_ros bags and '
                                                 'whether they read back as a session.')
    parser.add_argument('bags', nargs='+', type=Path)
    parser.add_argument('--subject', help='subject YAML for bags without session/subject')
    parser.add_argument('--recover', metavar='OUT', type=Path,
                        help='write the readable messages of the one BAG to a new complete '
                             'bag OUT (for a killed recording: no metadata.yaml, cut off)')
    args = parser.parse_args(argv)
    if args.recover is not None:
        if len(args.bags) != 1:
            parser.error('--recover takes exactly one BAG')
        return _recover(args.bags[0], args.recover)
    rc = 0
    for p in args.bags:
        try:
            info = bag_info(p)
            span = f', {info["duration_s"]:.3f} s' if 'duration_s' in info else ''
            print(f'{p} ({info["storage"]}, {info["message_count"]} messages{span})')
            for w in info['warnings']:
                print(f'  note: {w}')
            for name, (msgtype, count) in info['topics'].items():
                print(f'  {name:32s} {msgtype:40s} {count:9d}')
            session = read_session(p, args.subject)
            imu = session.imu
            print(f'  session: {len(imu)} rows, segments present: '
                  + ' '.join(s for j, s in enumerate(SEGMENTS) if imu.present[:, j].any())
                  + f', truth: {"yes" if session.truth is not None else "no"}')
            for w in session.meta['warnings']:
                print(f'  warning: {w}')
        except (BagError, SubjectError) as exc:
            print(f'error: {exc}', file=sys.stderr)
            rc = 1
    return rc


def _recover(bag: Path, out: Path) -> int:
    from .recover import recover_bag
    try:
        rep = recover_bag(bag, out)
    except BagError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    for w in rep['warnings']:
        print(f'  note: {w}')
    for topic, why in rep['skipped_topics'].items():
        print(f'  skipped {topic}: {why}')
    print(f'{out}: {sum(rep["messages"].values())} messages on {len(rep["messages"])} topics '
          f'recovered from {bag}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
