"""``python -m handtrack_ros.io BAG [BAG ...]``: what a bag holds and how it reads back."""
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
    args = parser.parse_args(argv)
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


if __name__ == '__main__':
    raise SystemExit(main())
