"""handtrack-capture: what a raw capture (``.htcap``) holds, and the capture as a bag.

``handtrack-capture CAPTURE`` prints its frames, bytes and the decoder's counters;
``--bag OUT`` also writes it as a session bag (``handtrack-evaluate``, ``read_session``,
``bag_play`` and the virtual device's ``--session`` read it). The capture is decoded as a
node replaying it (``port:=replay:CAPTURE``) would, with ``--calibration`` and the
full-scale ranges the node ran with. Errors are one line on stderr, exit code 1.
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys

from ..driver.calibration import CalibrationError, load_calibration
from ..driver.capture import capture_session, CaptureError
from ..driver.protocol import FullScale
from ..driver.transport import TransportError

__all__ = ['main']


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='handtrack-capture', description=__doc__.split('\n')[0])
    ap.add_argument('capture', type=Path, help='raw capture written with record_file')
    ap.add_argument('--bag', type=Path, default=None, help='write the session bag here')
    ap.add_argument('--storage', default='mcap', choices=('mcap', 'sqlite3'))
    ap.add_argument('--overwrite', action='store_true', help='replace an existing bag')
    ap.add_argument('--calibration', default=None, help='calibration YAML the node used')
    ap.add_argument('--subject', default=None, help='subject YAML stored in the bag '
                    '(default: the embedded default subject)')
    ap.add_argument('--acc-range-g', type=float, default=FullScale.acc_g)
    ap.add_argument('--gyr-range-dps', type=float, default=FullScale.gyr_dps)
    ap.add_argument('--mag-range-ut', type=float, default=FullScale.mag_ut)
    opt = ap.parse_args(argv)
    from ..core.model import load_subject, SubjectError
    from ..io.bag import BagError, write_session
    try:
        cal = load_calibration(opt.calibration) if opt.calibration else None
        fs = FullScale(opt.acc_range_g, opt.gyr_range_dps, opt.mag_range_ut)
        subject = load_subject(opt.subject).to_dict() if opt.subject else None
        session, rep = capture_session(opt.capture, cal, fs, subject)
        print(rep.line())
        print(f'  {len(session.imu)} samples, {session.imu.t[-1]:.3f} s by the '
              f'{rep.time_base} clock; counters: '
              + ', '.join(f'{k} {v}' for k, v in rep.counters.items() if v))
        if opt.bag is not None:
            out = write_session(session, opt.bag, opt.storage, overwrite=opt.overwrite)
            print(f'  wrote {out}')
    except (CaptureError, TransportError, CalibrationError, SubjectError, BagError,
            ValueError, OSError) as exc:
        print(f'handtrack-capture: {" ".join(str(exc).split())}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
