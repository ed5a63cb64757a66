"""The drift study of method M3 (not a test): long simulated clinic sessions, B/M1/M2/M3.

For each seed it simulates (or loads from ``--cache``) a long session with gyroscope bias
random walk, warm-up drift and clinic magnetic disturbances, runs all methods offline and
prints, against the simulator's truth:

* fingertip RMSE per window (default 5 min) per finger F1-F5 and method;
* the drift during the session's long rest and its rest with tremor: how far the
  estimate wandered relative to the truth, |mean error vector over the last 10 s − mean
  error vector over the first 10 s| per fingertip (mean over F1-F5). (The change of the
  error's magnitude would depend on the error the rest starts with.)

Row ``M3-nc`` is M3 without the mounting calibration of the initial pose
(``M3Params(mounting_calibration=False)``), to separate its effect from the heading
correction's. ``--pose-sd DEG`` simulates a subject who holds the initial pose only within
N(0, DEG) per joint angle (see ``sim.virtual_hand.initial_pose_deviation``).

M3's computational cost is reported by ``handtrack-bench-core``.

``--acc-bias M_S2`` simulates accelerometer biases within ±M_S2 per axis (default the
simulator's 0.05) and ``--lever-error M`` puts every lever arm of M3's joint-centre
acceleration constraint M metres off in a random direction: the robustness the constraint
needs.

Usage: ``python -m handtrack_ros.tools.m3_study [--seeds 0,1,2,3] [--minutes 20]
[--window 300] [--cache DIR] [--pose-sd DEG] [--acc-bias M_S2] [--lever-error M]``
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ..core.model import subject_from_dict
from ..core.m3 import M3Params
from ..core.pipeline import run_batch
from ..core.session import Session

METHODS = ('B', 'M1', 'M2', 'M3')
ROWS = METHODS + ('M3-nc',)


def _session(seed: int, minutes: float, cache: Path | None, pose_sd: float = 0.0,
             acc_bias: float | None = None) -> Session:
    from ..io.npz import load_npz, save_npz
    from ..sim.sensors import SensorParams
    from ..sim.virtual_hand import simulate
    if cache is not None:
        tag = f'_pose{pose_sd:g}' if pose_sd else ''
        tag += f'_accb{acc_bias:g}' if acc_bias is not None else ''
        p = cache / f'long_{minutes:g}min_s{seed}{tag}.npz'
        if p.exists():
            return load_npz(p)
    sensors = None if acc_bias is None else SensorParams(acc_bias_max=acc_bias)
    s = simulate('LONG', seed=seed, duration=minutes * 60.0, pose_sd_deg=pose_sd,
                 sensors=sensors)
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        save_npz(s, p)
    return s


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float('nan')


def study(session: Session, window: float, lever_error: float = 0.0) -> dict:
    model = subject_from_dict(session.subject)
    kw = dict(lever_arm_error=lever_error)
    res = run_batch(session.imu, model, METHODS, ipa_window=session.initial_pose,
                    m3_params=M3Params(**kw))
    res['M3-nc'] = run_batch(session.imu, model, ('M3',), ipa_window=session.initial_pose,
                             m3_params=M3Params(mounting_calibration=False, **kw))['M3']
    t = session.imu.t
    truth = session.truth.fingertips
    out = {'windows': {}, 'rests': {}}
    for m in ROWS:
        r = res[m]
        ev = r.fingertips - truth
        ev[~np.asarray(r.aligned, dtype=bool)] = np.nan
        e = np.linalg.norm(ev, axis=-1)
        rows = []
        for a in np.arange(0.0, t[-1], window):
            sel = (t >= a) & (t < a + window)
            rows.append([_rms(e[sel, f]) for f in range(5)])
        out['windows'][m] = rows
        for rest in session.meta.get('rests', []):
            if rest['t_end'] - rest['t_start'] < 60.0:
                continue
            kind = 'rest+tremor' if rest.get('tremor') else 'rest'
            first = (t >= rest['t_start']) & (t < rest['t_start'] + 10.0)
            last = (t > rest['t_end'] - 10.0) & (t <= rest['t_end'])
            d = float(np.mean(np.linalg.norm(np.nanmean(ev[last], axis=0)
                                             - np.nanmean(ev[first], axis=0), axis=-1)))
            out['rests'].setdefault(kind, {})[m] = (d, rest['t_end'] - rest['t_start'])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description='M3 drift study on long simulated sessions')
    ap.add_argument('--seeds', default='0,1,2,3')
    ap.add_argument('--minutes', type=float, default=20.0)
    ap.add_argument('--window', type=float, default=300.0)
    ap.add_argument('--cache', type=Path, default=None,
                    help='folder to keep/reuse the simulated sessions (.npz)')
    ap.add_argument('--pose-sd', type=float, default=0.0, metavar='DEG',
                    help='initial pose held within N(0, DEG) per joint angle (default 0)')
    ap.add_argument('--acc-bias', type=float, default=None, metavar='M_S2',
                    help='accelerometer bias per axis uniform within +-M_S2 (default: the '
                    'simulator\'s 0.05)')
    ap.add_argument('--lever-error', type=float, default=0.0, metavar='M',
                    help='M3\'s lever arms to the joint centres off by M metres each, in '
                    'random directions (robustness; default 0)')
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(',') if s.strip()]
    print(f'fingertip RMSE vs truth per {args.window:g} s window, cm (F1/F2/F3/F4/F5); '
          f'initial pose held within {args.pose_sd:g} deg'
          + (f'; accelerometer bias within +-{args.acc_bias:g} m/s^2 per axis'
             if args.acc_bias is not None else '')
          + (f'; M3 lever arms off by {100 * args.lever_error:g} cm'
             if args.lever_error else ''))
    drift = []
    worst = {m: [] for m in ROWS}
    for seed in seeds:
        s = _session(seed, args.minutes, args.cache, args.pose_sd, args.acc_bias)
        r = study(s, args.window, args.lever_error)
        print(f'\nseed {seed} ({s.meta.get("name", "")}, {len(s.imu) / s.imu.rate / 60:.1f} min)')
        nwin = len(r['windows']['M2'])
        span = len(s.imu) / s.imu.rate
        head = '  '.join(f'{int(i * args.window / 60):>7d}-'
                         f'{int(min((i + 1) * args.window, span) / 60):<3d}min'
                         for i in range(nwin))
        print(f'  method  {head}')
        for m in ROWS:
            cells = '  '.join('/'.join(f'{100 * v:.1f}' for v in w) for w in r['windows'][m])
            print(f'  {m:6s}  {cells}')
            worst[m].append(np.array(r['windows'][m]))
        for kind, per in r['rests'].items():
            dur = next(iter(per.values()))[1]
            print(f'  drift during {kind} ({dur:.0f} s), cm: '
                  + '  '.join(f'{m} {100 * v[0]:.2f}' for m, v in per.items()))
            drift.append((kind, {m: v[0] for m, v in per.items()}))
    print('\nover all seeds and windows, F1-F5: worst window / windows <= 1.0 cm / mean')
    for m in ROWS:
        w = np.concatenate(worst[m]) * 100
        print(f'  {m:6s}  {np.nanmax(w):.1f} cm / {np.sum(w <= 1.0)} of {w.size} / '
              f'{np.nanmean(w):.2f} cm')
    if drift:
        print('\nrests: M3 drifted no more than M2 (+0.1 mm tolerance) in '
              f'{sum(d["M3"] <= d["M2"] + 1e-4 for _, d in drift)} of {len(drift)} rests; '
              f'M3 - M2 ranges {100 * min(d["M3"] - d["M2"] for _, d in drift):+.2f} .. '
              f'{100 * max(d["M3"] - d["M2"] for _, d in drift):+.2f} cm')
    return 0


if __name__ == '__main__':
    sys.exit(main())
