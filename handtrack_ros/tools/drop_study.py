"""What a frame dropped by the supervisor costs the fingertips flagged valid.

When a frame raises in the fusion stage, the supervisor (:mod:`handtrack_ros.nodes.supervisor`)
drops it: the filters never see its samples, as for a gap in the data. This study runs the
streaming pipeline (FusionStage + SolverStage, as hand_composed does) on a synthetic
session with and without frames ``k0 .. k0 + n - 1`` skipped and prints, per method, the
largest and the median distance of every fingertip flagged valid after the drop from the
fault-free run, and the valid fraction after the drop::

    python -m handtrack_ros.tools.drop_study --drops 800:1 800:10 800:50 1200:10
"""
from __future__ import annotations

import argparse
from typing import Sequence

import numpy as np

from ..core.model import HandModel, load_subject
from ..core.pipeline import FusionStage, SolverStage
from ..core.session import ImuStreams
from .synthetic import synthetic_session

__all__ = ['stream_with_drops', 'drop_error', 'main']


def stream_with_drops(imu: ImuStreams, model: HandModel, drop: set[int], method: str,
                      rate: float, mag_rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Fingertips (N, 5, 3) and valid flags (N, 5) of the streaming pipeline, the frames
    in ``drop`` skipped (NaN, invalid)."""
    fus = FusionStage(model, rate, mag_rate)
    sol = SolverStage(model, method)
    tips = np.full((len(imu), 5, 3), np.nan)
    valid = np.zeros((len(imu), 5), dtype=bool)
    for k in range(len(imu)):
        if k in drop:
            continue
        q6, q9, q3, _, ev = fus.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k],
                                       imu.present[k])
        if ev is not None:
            sol.on_initial_pose(ev, q6, q9, q3)
        r = sol.update(q6, q9, q3=q3)
        tips[k], valid[k] = r.fingertips, r.valid
    return tips, valid


def drop_error(imu: ImuStreams, model: HandModel, k0: int, n: int, method: str,
               rate: float, mag_rate: float, ref=None) -> tuple[float, float, float]:
    """(max, median distance in m of the valid fingertips after the drop from the
    fault-free run, valid fraction after the drop)."""
    if ref is None:
        ref = stream_with_drops(imu, model, set(), method, rate, mag_rate)
    rtips, rvalid = ref
    tips, valid = stream_with_drops(imu, model, set(range(k0, k0 + n)), method, rate,
                                    mag_rate)
    both = valid[k0 + n:] & rvalid[k0 + n:]
    err = np.linalg.norm(tips[k0 + n:] - rtips[k0 + n:], axis=-1)[both]
    if not len(err):
        return float('nan'), float('nan'), float(valid[k0 + n:].mean())
    return float(err.max()), float(np.median(err)), float(valid[k0 + n:].mean())


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='drop_study', description=__doc__.split('\n')[0])
    ap.add_argument('--drops', nargs='+', default=['800:1', '800:10', '800:50', '1200:10'],
                    metavar='K0:N', help='first dropped frame and how many')
    ap.add_argument('--methods', nargs='+', default=['M1', 'M2', 'M3'])
    ap.add_argument('--duration', type=float, default=20.0)
    ap.add_argument('--seed', type=int, default=3)
    opt = ap.parse_args(argv)
    rate, mag_every = 100.0, 2
    model = load_subject()
    imu = synthetic_session(opt.duration, rate, rest=4.0, seed=opt.seed,
                            mag_every=mag_every).imu
    for method in opt.methods:
        ref = stream_with_drops(imu, model, set(), method, rate, rate / mag_every)
        for d in opt.drops:
            k0, n = (int(x) for x in d.split(':'))
            mx, med, vf = drop_error(imu, model, k0, n, method, rate, rate / mag_every, ref)
            print(f'{method} frames {k0}..{k0 + n - 1} dropped: valid fingertips after it '
                  f'max {mx * 100:.2f} cm, median {med * 100:.3f} cm from the fault-free '
                  f'run; valid fraction after it {vf:.3f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
