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

With an imperfect pose (``--pose-sd``) two more rows: ``floor``, the fingertip error that
the unobservable part of the drawn pose deviation implies (``pose_floor``: hinge flexions,
the thumb CMC's twist, the wrist's flexion; no estimator can see it, see
``core.m3.unobservable_pose_part`` and ``simulate(twin=True)``), and ``nominal``, the same
for the whole deviation; the summary gives each method's excess over the floor. The short
trials get the floor per row.

M3's computational cost is reported by ``handtrack-bench-core``.

``--acc-bias M_S2`` simulates accelerometer biases within ±M_S2 per axis (default the
simulator's 0.05) and ``--lever-error M`` puts every lever arm of M3's joint-centre
acceleration constraint M metres off in a random direction: the robustness the constraint
needs.

``--rest-tilt LO,HI`` lets the hand (with the forearm) rest LO-HI degrees from flat in a
random direction (``simulate(rest_tilt_deg=...)``), ``--misalign LO,HI`` draws the IMUs'
mounting misalignments within LO-HI degrees (default the simulator's 5-10), ``--methods``
picks the rows (``M3-nc`` included), ``--m3 NAME=VALUE`` sets an ``M3Params`` field (e.g.
``--m3 hand_tilt=flat --m3 pose_sd=0`` for the calibration that takes the pose as exact
and the hand as flat, ``--m3 flat_prior=0 --m3 exact_pose_prior=0`` for the priors without
the flat-hand and exact-pose hypotheses). ``--short`` runs the short trials instead (the
lab and clinic suites with the same imperfections): per session and finger the fingertip RMSE (the
evaluation's, against the optical reference in the lab and the truth in the clinic) and per
contact pair the distance error of Eq. (32), M2 against M3.

Usage: ``python -m handtrack_ros.tools.m3_study [--seeds 0,1,2,3] [--minutes 20]
[--window 300] [--cache DIR] [--pose-sd DEG] [--acc-bias M_S2] [--lever-error M]
[--rest-tilt LO,HI] [--misalign LO,HI] [--methods B,M1,M2,M3,M3-nc] [--m3 NAME=VALUE]
[--offsets] [--short]``

``--offsets`` (long sessions with ``--pose-sd``) adds per seed M3's online MCP flexion
offsets at each window's end against their truth from the simulator (the flexion left in
the calibrated frames at the initial pose) and the flexion held there.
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


def _sensors(acc_bias: float | None, misalign: tuple[float, float] | None):
    from ..sim.sensors import SensorParams
    kw = {}
    if acc_bias is not None:
        kw['acc_bias_max'] = acc_bias
    if misalign is not None:
        kw['misalignment_deg'] = tuple(misalign)
    return SensorParams(**kw) if kw else None


def _tag(pose_sd: float, acc_bias: float | None, tilt: tuple[float, float] | None,
         misalign: tuple[float, float] | None) -> str:
    tag = f'_pose{pose_sd:g}' if pose_sd else ''
    tag += f'_accb{acc_bias:g}' if acc_bias is not None else ''
    tag += f'_tilt{tilt[0]:g}-{tilt[1]:g}' if tilt is not None and tilt[1] > 0 else ''
    tag += f'_mis{misalign[0]:g}-{misalign[1]:g}' if misalign is not None else ''
    return tag


def _session(seed: int, minutes: float, cache: Path | None, pose_sd: float = 0.0,
             acc_bias: float | None = None, tilt: tuple[float, float] | None = None,
             misalign: tuple[float, float] | None = None) -> Session:
    from ..io.npz import load_npz, save_npz
    from ..sim.virtual_hand import simulate
    if cache is not None:
        p = cache / f'long_{minutes:g}min_s{seed}{_tag(pose_sd, acc_bias, tilt, misalign)}.npz'
        if p.exists():
            return load_npz(p)
    s = simulate('LONG', seed=seed, duration=minutes * 60.0, pose_sd_deg=pose_sd,
                 sensors=_sensors(acc_bias, misalign),
                 rest_tilt_deg=(0.0, 0.0) if tilt is None else tilt)
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        save_npz(s, p)
    return s


def _short_sessions(seed: int, cache: Path | None, pose_sd: float, acc_bias: float | None,
                    tilt: tuple[float, float] | None,
                    misalign: tuple[float, float] | None) -> list[Session]:
    """The lab and clinic suites of one seed with the given imperfections (cached)."""
    from ..io.npz import load_npz, save_npz
    from ..sim.virtual_hand import simulate_suite
    tag = _tag(pose_sd, acc_bias, tilt, misalign)
    d = None if cache is None else cache / f'short_s{seed}{tag}'
    if d is not None and d.is_dir() and any(d.glob('*.npz')):
        return [load_npz(p) for p in sorted(d.glob('*.npz'))]
    out = []
    for kind in ('lab', 'clinic'):
        out += simulate_suite(kind, (seed,), sensors=_sensors(acc_bias, misalign),
                              pose_sd_deg=pose_sd,
                              rest_tilt_deg=(0.0, 0.0) if tilt is None else tilt)
    if d is not None:
        d.mkdir(parents=True, exist_ok=True)
        for s in out:
            save_npz(s, d / f'{s.meta["name"]}.npz')
    return out


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float('nan')


def _run(session: Session, rows, m3: dict) -> dict:
    model = subject_from_dict(session.subject)
    methods = tuple(m for m in METHODS if m in rows)
    res = run_batch(session.imu, model, methods, ipa_window=session.initial_pose,
                    m3_params=M3Params(**m3))
    if 'M3-nc' in rows:
        res['M3-nc'] = run_batch(session.imu, model, ('M3',), ipa_window=session.initial_pose,
                                 m3_params=M3Params(**{**m3, 'mounting_calibration': False})
                                 )['M3']
    return res


def _floor_relative(session: Session, whole: bool = False):
    """(model, truth relative orientations (n, 16, 4), the same with the unobservable part
    of the initial-pose deviation taken out; ``whole``: the whole deviation, i.e. the joint
    angles minus it), or None without the deviation in the meta."""
    from ..core.constraints import quat_from_euler_zxy
    from ..core.model import DOF_NAMES, JOINTS
    from ..core.m3 import unobservable_pose_part
    from ..core.quaternion import qconj, qmul
    dev = (session.meta or {}).get('initial_pose_deviation_deg')
    ang = session.truth.joint_angles if session.truth is not None else None
    if not dev or ang is None:
        return None
    model = subject_from_dict(session.subject)
    dev = np.radians([dev[n] for n in DOF_NAMES])
    left, right = unobservable_pose_part(dev, model.thumb_initial_pose)
    cols = [3 * j + 'zxy'.index(a) for j, jt in enumerate(JOINTS) for a in jt.axes]

    def relative(a: np.ndarray) -> np.ndarray:
        e = np.zeros(a.shape[:-1] + (len(JOINTS) * 3,))
        e[..., cols] = a
        e = e.reshape(a.shape[:-1] + (len(JOINTS), 3))
        return quat_from_euler_zxy(e[..., 0], e[..., 1], e[..., 2])
    rel = relative(ang)
    if whole:
        return model, rel, relative(ang - dev)
    return model, rel, qmul(qmul(qconj(left), rel), qconj(right))


def pose_floor(session: Session, whole: bool = False) -> np.ndarray | None:
    """Fingertip error (n, 5) m that the unobservable part of the session's initial-pose
    deviation (``meta['initial_pose_deviation_deg']``, see ``unobservable_pose_part``)
    implies: the fingertips of the truth's joint angles with that part taken out, against
    the truth's. The two poses give the same IMU orientations, rates and gravity (they
    differ only by lever-arm accelerations), so an estimator that takes that part of the
    pose as given has this error, and any causal estimator, which gives the same output
    for both, has at least half of it on one of the two. None without the deviation.
    ``whole``: the whole deviation taken out instead (row "nominal": what taking the
    initial pose as exactly nominal costs with everything else exact; the part above the
    floor is observable in principle, from motion, but not estimated online by M3)."""
    from ..core.kinematics import Kinematics
    got = _floor_relative(session, whole)
    if got is None:
        return None
    model, rel, alt = got
    kin = Kinematics(model)
    out = np.empty(rel.shape[:-2] + (5,))
    for a in range(0, len(rel), 20000):       # in blocks (memory of a long session)
        b = slice(a, a + 20000)
        out[b] = np.linalg.norm(Kinematics.fingertips(kin.forward(alt[b]))
                                - Kinematics.fingertips(kin.forward(rel[b])), axis=-1)
    return out


class _FloorResult:
    """The floor's pose as a method's result, for the evaluation."""

    def __init__(self, poses: np.ndarray) -> None:
        from ..core.kinematics import Kinematics
        self.poses = poses
        self.fingertips = Kinematics.fingertips(poses)
        self.valid = np.ones(len(poses), dtype=bool)
        self.aligned = self.valid


def study(session: Session, window: float, lever_error: float = 0.0, rows=ROWS,
          m3: dict | None = None) -> dict:
    res = _run(session, rows, {**(m3 or {}), 'lever_arm_error': lever_error})
    t = session.imu.t
    truth = session.truth.fingertips
    out = {'windows': {}, 'rests': {}}
    for name, whole in (('nominal', True), ('floor', False)):
        floor = pose_floor(session, whole)
        if floor is not None and np.nanmax(floor) > 0.0:
            out['windows'][name] = [
                [_rms(floor[(t >= a) & (t < a + window), f]) for f in range(5)]
                for a in np.arange(0.0, t[-1], window)]
    for m in rows:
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


def short_study(session: Session, m3: dict | None = None
                ) -> list[tuple[str, float, float, float]]:
    """(row, M2, M3, floor) per finger (fingertip RMSE of the evaluation) and per contact
    pair (RMSE of the Eq. (32) distance error), metres; floor: the same score of the pose
    with the unobservable part of the initial-pose deviation taken out (see pose_floor;
    the lab's optical time offset as M3's; NaN without the deviation in the meta)."""
    from ..core.kinematics import Kinematics
    from ..evaluation.scoring import EvalOptions, evaluate_results
    model = subject_from_dict(session.subject)
    res = _run(session, ('M2', 'M3'), m3 or {})
    ev = evaluate_results(session, res, model, ['M2', 'M3'])
    got = _floor_relative(session)
    fl = None
    if got is not None:
        opts = EvalOptions(sync_offset=ev.sync.offset) if ev.sync is not None else None
        fl = evaluate_results(session, {'floor': _FloorResult(Kinematics(model).forward(
            got[2]))}, model, ['floor'], opts)
    nan = float('nan')
    out = []
    for f in ev.focus or ev.fingers:
        a, b = ev.positions.get('M2', {}).get(f), ev.positions.get('M3', {}).get(f)
        c = None if fl is None else fl.positions.get('floor', {}).get(f)
        if a is not None and b is not None and a.ok and b.ok:
            out.append((f'{f} position', a.rmse, b.rmse,
                        c.rmse if c is not None and c.ok else nan))
    for i, d in enumerate(ev.distances):
        a, b = d.stats.get('M2'), d.stats.get('M3')
        c = None if fl is None else fl.distances[i].stats.get('floor')
        if a is not None and b is not None and a.ok and b.ok:
            out.append((f'{d.kind} {d.pair} distance', a.rmse, b.rmse,
                        c.rmse if c is not None and c.ok else nan))
    return out


def _pair(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    v = [float(x) for x in text.split(',')]
    return (v[0], v[0]) if len(v) == 1 else (v[0], v[1])


def offsets_vs_truth(session: Session, window: float, m3: dict,
                     nwin: int) -> dict | None:
    """M3's online MCP flexion offsets (F2-F5, deg) at the end of each window against
    their truth: the flexion left in the calibrated frames at the initial pose (the
    rotation of the proximal phalanx relative to the hand, calibrated against true, about
    the offset's axis) and the flexion held there (``meta['initial_pose_deviation_deg']``).
    None without the offsets."""
    from ..core.model import JOINTS, SEG_INDEX
    from ..core.m3 import rotvec
    from ..core.pipeline import FusionStage
    from ..core.quaternion import qconj, qmul
    fs = FusionStage(subject_from_dict(session.subject), session.imu.rate,
                     ipa_window=session.initial_pose, m3_params=M3Params(**m3))
    hc = fs.m3
    if hc is None:
        return None
    seen: dict = {'eps': []}
    start, window_end = hc.on_initial_pose, hc._chain_window

    def on_pose(qa, wcs, mount=None, p_pose=1.0):
        seen['seg'] = qmul(qa, mount) if mount is not None else qa
        start(qa, wcs, mount, p_pose)

    def on_window():
        window_end()
        if hc.chain is not None:
            seen['eps'].append((hc.chain.windows_done, hc.chain.offsets.copy()))

    hc.on_initial_pose, hc._chain_window = on_pose, on_window
    out = fs.batch(session.imu)
    if 'seg' not in seen or not hc.chain.off_j.size:
        return None
    k = out.events[0].index
    names = [j.name for j in JOINTS]
    mcp = [names.index(f'F{f}_mcp') for f in (2, 3, 4, 5)]
    seg, pose = seen['seg'], session.truth.seg_quat[k]
    h = SEG_INDEX['hand']
    truth = []
    for f in (2, 3, 4, 5):
        p = SEG_INDEX[f'F{f}p']
        err = rotvec(qmul(qconj(qmul(qconj(seg[h]), seg[p])), qmul(qconj(pose[h]), pose[p])))
        truth.append(float(np.degrees(err @ hc.off_axis[p])))
    dev = session.meta.get('initial_pose_deviation_deg', {})
    held = [float(dev.get(f'f{f}_mcp_flexion', 0.0)) for f in (2, 3, 4, 5)]
    span = hc.chain.span / session.imu.rate
    ends = []
    for i in range(1, nwin + 1):
        got = [e for n, e in seen['eps'] if n * span <= i * window]
        if got:
            ends.append(np.degrees(got[-1][mcp]))
    return {'windows': ends, 'truth': truth, 'held': held}


def _m3_kw(items: list[str]) -> dict:
    import dataclasses
    fields = {f.name: f for f in dataclasses.fields(M3Params)}
    out = {}
    for it in items:
        k, _, v = it.partition('=')
        if k not in fields:
            raise SystemExit(f'--m3: unknown M3Params field {k!r}')
        cur = getattr(M3Params(), k)
        out[k] = (v.lower() in ('1', 'true', 'yes') if isinstance(cur, bool)
                  else type(cur)(v) if isinstance(cur, (int, float)) else v)
    return out


def main_short(args, seeds, m3: dict) -> int:
    worse = []
    rows_all = []
    for seed in seeds:
        for s in _short_sessions(seed, args.cache, args.pose_sd, args.acc_bias,
                                 _pair(args.rest_tilt), _pair(args.misalign)):
            for row, a, b, c in short_study(s, m3):
                name = f'{s.meta["name"]} {row}'
                print(f'  {name:44s}  M2 {100 * a:5.2f}  M3 {100 * b:5.2f}  '
                      f'M3-M2 {100 * (b - a):+5.2f}  floor {100 * c:5.2f} cm')
                rows_all.append((a, b, c))
                if b > a + 1e-3:
                    worse.append(name)
            sys.stdout.flush()
    if rows_all:
        a, b, c = np.array(rows_all).T
        print(f'\n{len(rows_all)} rows; M3 worse than M2 by more than 0.1 cm in {len(worse)}; '
              f'largest M3-M2 {100 * np.max(b - a):+.2f} cm; mean M2 {100 * a.mean():.2f}, '
              f'M3 {100 * b.mean():.2f} cm')
        if np.isfinite(c).any():
            k = np.isfinite(c)
            print(f'floor: mean {100 * np.mean(c[k]):.2f} cm; M2 below the floor minus 0.1 cm '
                  f'in {np.sum(a[k] < c[k] - 1e-3)} of {k.sum()} rows, M3 in '
                  f'{np.sum(b[k] < c[k] - 1e-3)}; M3 - floor at most '
                  f'{100 * np.max(b[k] - c[k]):+.2f} cm, mean {100 * np.mean(b[k] - c[k]):+.2f}')
        for w in worse:
            print(f'  worse: {w}')
    return 0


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
    ap.add_argument('--rest-tilt', default=None, metavar='LO,HI',
                    help='the hand rests LO-HI degrees from flat, random direction (default 0)')
    ap.add_argument('--misalign', default=None, metavar='LO,HI',
                    help='IMU mounting misalignment within LO-HI degrees (default: the '
                    'simulator\'s 5-10)')
    ap.add_argument('--methods', default=','.join(ROWS),
                    help='rows to run, of B,M1,M2,M3,M3-nc (default all)')
    ap.add_argument('--m3', action='append', default=[], metavar='NAME=VALUE',
                    help='set an M3Params field (repeatable)')
    ap.add_argument('--offsets', action='store_true',
                    help="long sessions: M3's online MCP flexion offsets per window against "
                    'their truth (one more M3 run per seed)')
    ap.add_argument('--short', action='store_true',
                    help='the lab and clinic short trials instead of the long session')
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(',') if s.strip()]
    m3 = _m3_kw(args.m3)
    rows = tuple(m for m in ROWS if m in args.methods.split(','))
    if args.short:
        print(f'short trials, M2 vs M3: initial pose within {args.pose_sd:g} deg; rest tilt '
              f'{args.rest_tilt or 0} deg; accelerometer bias {args.acc_bias}; misalignment '
              f'{args.misalign or "5,10"} deg; M3Params {m3}')
        return main_short(args, seeds, m3)
    print(f'fingertip RMSE vs truth per {args.window:g} s window, cm (F1/F2/F3/F4/F5); '
          f'initial pose held within {args.pose_sd:g} deg'
          + (f'; accelerometer bias within +-{args.acc_bias:g} m/s^2 per axis'
             if args.acc_bias is not None else '')
          + (f'; M3 lever arms off by {100 * args.lever_error:g} cm'
             if args.lever_error else '')
          + (f'; rest tilt {args.rest_tilt} deg' if args.rest_tilt else '')
          + (f'; misalignment {args.misalign} deg' if args.misalign else '')
          + (f'; M3Params {m3}' if m3 else ''))
    drift = []
    worst = {m: [] for m in rows}
    for seed in seeds:
        s = _session(seed, args.minutes, args.cache, args.pose_sd, args.acc_bias,
                     _pair(args.rest_tilt), _pair(args.misalign))
        r = study(s, args.window, args.lever_error, rows, m3)
        print(f'\nseed {seed} ({s.meta.get("name", "")}, {len(s.imu) / s.imu.rate / 60:.1f} min)')
        nwin = len(r['windows'][rows[0]])
        span = len(s.imu) / s.imu.rate
        head = '  '.join(f'{int(i * args.window / 60):>7d}-'
                         f'{int(min((i + 1) * args.window, span) / 60):<3d}min'
                         for i in range(nwin))
        print(f'  method  {head}')
        for m in rows + tuple(k for k in ('nominal', 'floor') if k in r['windows']):
            cells = '  '.join('/'.join(f'{100 * v:.1f}' for v in w) for w in r['windows'][m])
            print(f'  {m:7s} {cells}')
            worst.setdefault(m, []).append(np.array(r['windows'][m]))
        if args.offsets:
            o = offsets_vs_truth(s, args.window, m3, nwin)
            if o is not None:
                print('  M3 MCP flexion offsets F2/F3/F4/F5, deg, at each window end: '
                      + '  '.join('/'.join(f'{v:+.1f}' for v in w) for w in o['windows']))
                print('    truth (left in the calibrated frames) '
                      + '/'.join(f'{v:+.1f}' for v in o['truth'])
                      + '; held ' + '/'.join(f'{v:+.1f}' for v in o['held']))
        for kind, per in r['rests'].items():
            dur = next(iter(per.values()))[1]
            print(f'  drift during {kind} ({dur:.0f} s), cm: '
                  + '  '.join(f'{m} {100 * v[0]:.2f}' for m, v in per.items()))
            drift.append((kind, {m: v[0] for m, v in per.items()}))
    print('\nover all seeds and windows, F1-F5: worst window / windows <= 1.0 cm / mean')
    for m in worst:
        w = np.concatenate(worst[m]) * 100
        print(f'  {m:7s} {np.nanmax(w):.1f} cm / {np.sum(w <= 1.0)} of {w.size} / '
              f'{np.nanmean(w):.2f} cm')
    if 'floor' in worst and len(worst['floor']) == len(seeds):
        fl = np.concatenate(worst['floor']) * 100
        print(f'\nfloor (the unobservable part of the pose deviation, see pose_floor): over '
              f'1.0 cm in {np.sum(fl > 1.0)} of {fl.size} windows; method minus floor, '
              'worst / mean / windows within +0.5 cm of it:')
        for m in rows:
            d = np.concatenate(worst[m]) * 100 - fl
            print(f'  {m:6s}  {np.nanmax(d):+.1f} / {np.nanmean(d):+.2f} cm / '
                  f'{np.sum(d <= 0.5)} of {d.size}')
    if drift and 'M2' in rows and 'M3' in rows:
        print('\nrests: M3 drifted no more than M2 (+0.1 mm tolerance) in '
              f'{sum(d["M3"] <= d["M2"] + 1e-4 for _, d in drift)} of {len(drift)} rests; '
              f'M3 - M2 ranges {100 * min(d["M3"] - d["M2"] for _, d in drift):+.2f} .. '
              f'{100 * max(d["M3"] - d["M2"] for _, d in drift):+.2f} cm')
    return 0


if __name__ == '__main__':
    sys.exit(main())
