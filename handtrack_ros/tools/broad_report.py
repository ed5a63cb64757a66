"""Report the 6D and 9D fusion stage on the BROAD trials against the reference figures.

Usage: ``handtrack-broad [DATA_DIR]`` (default: ``../shared/data/broad`` beside the
project, else the copy in test/data/broad). Each trial runs through :class:`handtrack_ros.core.fusion.SegmentFusion` exactly
as a segment's IMU does in the pipeline, at the trial's own rate.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from handtrack_ros.core.fusion import SegmentFusion
from handtrack_ros.core.orientation_error import score_orientation

# Reference figures of shared/data/broad/README.md (total RMS error, degrees).
REFERENCE = {
    '01': (4.59, 1.99), '06': (0.88, 4.03), '10': (1.06, 1.80), '21': (4.22, 4.08),
    '24': (0.84, 1.55), '28': (3.67, 4.04), '32': (2.09, 7.67),
}


def default_data_dir() -> Path:
    """``shared/data/broad`` beside the project when the workspace has it, else the copy
    kept with the tests of a source checkout (test/data/broad)."""
    root = Path(__file__).resolve().parents[2]
    beside = root.parent / 'shared' / 'data' / 'broad'
    return beside if beside.is_dir() else root / 'test' / 'data' / 'broad'


def fuse_trial(path: Path) -> dict[str, float]:
    """Run one trial through the fusion stage; returns total RMS errors (deg) 6D and 9D."""
    d = np.load(path)
    rate = float(d['rate'])
    n = len(d['gyr'])
    # one IMU in the 'forearm' column of the 17-segment layout; the others absent
    shape = (n, 17, 3)
    gyr = np.zeros(shape)
    acc = np.zeros(shape)
    mag = np.full(shape, np.nan)
    present = np.zeros((n, 17), dtype=bool)
    gyr[:, 0], acc[:, 0], mag[:, 0] = d['gyr'], d['acc'], d['mag']
    present[:, 0] = True
    out = SegmentFusion(rate).batch(gyr, acc, mag, present)
    scored = d['movement'].astype(bool)
    s6 = score_orientation(out.quat6d[:, 0], d['quat'], scored, remove_heading=True)
    s9 = score_orientation(out.quat9d[:, 0], d['quat'], scored, remove_heading=False)
    return {'6D': s6.total_deg, '9D': s9.total_deg,
            '6D_incl': s6.inclination_deg, '9D_heading': s9.heading_deg}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('data_dir', nargs='?', type=Path, default=default_data_dir())
    args = ap.parse_args(argv)
    files = sorted(args.data_dir.glob('*.npz'))
    if not files:
        print(f'no BROAD trials (*.npz) in {args.data_dir}', file=sys.stderr)
        return 1
    print(f'{"trial":40s} {"6D":>6s} {"ref":>6s} {"9D":>6s} {"ref":>6s}   max |diff|')
    worst = 0.0
    for f in files:
        r = fuse_trial(f)
        ref = REFERENCE.get(f.name[:2])
        diff = max(abs(r['6D'] - ref[0]), abs(r['9D'] - ref[1])) if ref else float('nan')
        worst = max(worst, diff) if ref else worst
        rs = (f'{ref[0]:6.2f}', f'{ref[1]:6.2f}') if ref else ('     -', '     -')
        print(f'{f.stem:40s} {r["6D"]:6.2f} {rs[0]} {r["9D"]:6.2f} {rs[1]}   {diff:.3f}')
    print(f'largest difference to the reference figures: {worst:.3f} deg (tolerance 0.05)')
    return 0 if worst <= 0.05 else 2


if __name__ == '__main__':
    sys.exit(main())
