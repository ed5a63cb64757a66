"""Run 6D fusion (VQF) and the chain heading corrector on a recording of any chain.

Inputs (layouts in docs/chain.md): a recording (``.npz`` with ``gyr`` (N, S, 3) rad/s,
``acc`` (N, S, 3) m/s^2, ``rate`` or ``t``, optional ``segments``, ``valid``,
``quat_ref`` (N, S, 4) reference orientations; or a ``.csv`` with a column ``t`` and
``<segment>_gx .. _gz``, ``<segment>_ax .. _az``, optional ``<segment>_qw .. _qz``) and
the chain YAML (docs/chain.md). With a reference, every segment's initial heading is taken
from it at ``--align`` and each joint's relative heading RMSE is printed for plain 6D and
the corrector; without one, the initial headings come from the constraints over the
first ``--search`` seconds (:func:`~handtrack_ros.core.chain_corrector.initial_headings`).

``--simulate DIR`` first writes a simulated recording of the 5-segment arm chain
(:mod:`handtrack_ros.sim.chain`) to DIR/recording.npz and DIR/chain.yaml, then runs on it.

Usage: ``handtrack-chain REC --chain CHAIN.yaml [--out OUT.npz] [--json OUT.json]``,
``handtrack-chain --simulate DIR [--duration S] [--soft] [--seed N] [--tip-abduction DEG]
[--tip-declared hinge|2d]``
"""
from __future__ import annotations

import argparse
from dataclasses import replace
import json
from pathlib import Path
import sys

import numpy as np

from ..core.chain import Chain, ChainError, load_chain
from ..core.chain_corrector import (ChainCorrector, ChainParams, apply_headings, fuse_6d,
                                    initial_headings, relative_heading_error)
from ..core.quaternion import qmul

DEG = np.pi / 180.0


class RecordingError(ValueError):
    """A recording does not have the layout of docs/chain.md."""


def time_grid(t: np.ndarray) -> tuple[float, np.ndarray]:
    """(rate, row of each sample on the regular grid of the median step) from sample times
    ``t`` (s). Samples that never came (a step of 1.5 periods or more) leave rows without a
    sample, which :func:`load_recording` fills as invalid. Repeated or decreasing times,
    non-finite times and two samples in one period are a :class:`RecordingError` naming the
    first sample concerned."""
    t = np.asarray(t, dtype=float).ravel()
    if t.size < 2:
        raise RecordingError('t: need at least two samples')
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise RecordingError(f't: sample {bad[0]} is {t[bad[0]]}')
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)
    if back.size:
        i = int(back[0]) + 1
        raise RecordingError(f't must increase: sample {i} at {t[i]:.6f} s after '
                             f'{t[i - 1]:.6f} s (a stuck or repeated clock?)')
    step = float(np.median(dt))
    row = np.rint((t - t[0]) / step).astype(np.int64)
    same = np.flatnonzero(np.diff(row) < 1)
    if same.size:
        i = int(same[0]) + 1
        raise RecordingError(f't: samples {i - 1} and {i} fall into one period of the '
                             f'median step {step:.6g} s (not a regular sample clock)')
    return 1.0 / step, row


MAX_BRIDGE_S = 0.5       # longest gap the fusion integrates an interpolated rate through


def _on_grid(out: dict, row: np.ndarray) -> dict:
    """The recording's arrays on the full time grid: rows without a sample are NaN and
    invalid (``missing`` counts them). ``bridge`` holds, for the rows of a gap up to
    :data:`MAX_BRIDGE_S` long, the gyroscope rate interpolated linearly between the samples
    either side: what the 6D fusion integrates through the gap so that the orientation
    does not stand still while the chain moves (the rows stay invalid: no constraint, no
    score uses them). A longer gap is not bridged (a rate made up over seconds would be a
    guess): the fusion holds the orientation and ``long_gaps`` counts it."""
    n = int(row[-1]) + 1
    gyr = out['gyr']
    bridge = np.full((n,) + gyr.shape[1:], np.nan)
    grid = np.arange(n)
    for s in range(gyr.shape[1]):
        for c in range(3):
            ok = np.isfinite(gyr[:, s, c])
            if ok.any():
                bridge[:, s, c] = np.interp(grid, row[ok], gyr[ok, s, c])
    for k in ('gyr', 'acc', 'quat_ref'):
        a = out[k]
        if a is not None:
            full = np.full((n,) + a.shape[1:], np.nan)
            full[row] = a
            out[k] = full
    if out['valid'] is not None:
        v = np.zeros((n,) + out['valid'].shape[1:], dtype=bool)
        v[row] = out['valid']
        out['valid'] = v
    gap = np.ones(n, dtype=bool)
    gap[row] = False
    steps = np.diff(row)
    long_ = np.flatnonzero(steps - 1 > MAX_BRIDGE_S * out['rate'])
    for i in long_:                            # rows row[i]+1 .. row[i+1]-1
        gap[row[i] + 1:row[i + 1]] = False
    out['long_gaps'] = len(long_)
    out['bridge'] = np.where(gap[:, None, None], bridge, np.nan)
    out['missing'] = n - len(row)
    out['gaps'] = int(np.count_nonzero(np.diff(row) > 1))
    return out


def load_recording(path: Path, chain: Chain) -> dict:
    """gyr, acc (N, S, 3), rate, valid (N, S), quat_ref (N, S, 4) or None, in the chain's
    segment order."""
    names = list(chain.segments)
    if path.suffix == '.npz':
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        for k in ('gyr', 'acc'):
            if k not in d:
                raise RecordingError(f'{path}: no array {k!r}')
        gyr = np.asarray(d['gyr'], dtype=float)
        acc = np.asarray(d['acc'], dtype=float)
        if gyr.ndim != 3 or gyr.shape[2] != 3 or acc.shape != gyr.shape:
            raise RecordingError(f'{path}: gyr and acc must both be (N, S, 3)')
        order = list(range(gyr.shape[1]))
        if 'segments' in d:
            seg = [str(s) for s in d['segments']]
            missing = [n for n in names if n not in seg]
            if missing:
                raise RecordingError(f'{path}: no data for segments {missing}')
            order = [seg.index(n) for n in names]
        elif gyr.shape[1] != len(names):
            raise RecordingError(f'{path}: {gyr.shape[1]} segments, the chain has '
                                 f'{len(names)} (add "segments" to map them)')
        row = None
        if 'rate' in d:
            rate = float(d['rate'])
            if not (np.isfinite(rate) and rate > 0):
                raise RecordingError(f'{path}: rate must be > 0 Hz, got {rate}')
        elif 't' in d:
            try:
                rate, row = time_grid(d['t'])
            except RecordingError as exc:
                raise RecordingError(f'{path}: {exc}') from None
            if len(row) != gyr.shape[0]:
                raise RecordingError(f'{path}: {len(row)} times for {gyr.shape[0]} samples')
        else:
            raise RecordingError(f'{path}: give "rate" or "t"')
        ref = d.get('quat_ref')
        valid = d.get('valid')
        out = {'gyr': gyr[:, order], 'acc': acc[:, order], 'rate': rate,
               'quat_ref': None if ref is None else np.asarray(ref, float)[:, order],
               'valid': None if valid is None else np.asarray(valid, bool)[:, order]}
    elif path.suffix == '.csv':
        with open(path, encoding='utf-8') as fh:
            head = fh.readline().strip().split(',')
        data = np.loadtxt(path, delimiter=',', skiprows=1, ndmin=2)
        col = {h.strip(): i for i, h in enumerate(head)}
        if 't' not in col:
            raise RecordingError(f'{path}: no column "t"')

        def cols(seg: str, keys: str, req: bool) -> np.ndarray | None:
            idx = [col.get(f'{seg}_{k}') for k in keys.split()]
            if any(i is None for i in idx):
                if req:
                    raise RecordingError(f'{path}: missing columns {seg}_{keys.split()}')
                return None
            return data[:, idx]
        gyr = np.stack([cols(n, 'gx gy gz', True) for n in names], 1)
        acc = np.stack([cols(n, 'ax ay az', True) for n in names], 1)
        refs = [cols(n, 'qw qx qy qz', False) for n in names]
        try:
            rate, row = time_grid(data[:, col['t']])
        except RecordingError as exc:
            raise RecordingError(f'{path}: {exc}') from None
        out = {'gyr': gyr, 'acc': acc, 'rate': rate,
               'quat_ref': np.stack(refs, 1) if all(r is not None for r in refs) else None,
               'valid': None}
    else:
        raise RecordingError(f'{path}: expected a .npz or .csv recording')
    if out['valid'] is None:
        out['valid'] = np.isfinite(out['gyr']).all(-1) & np.isfinite(out['acc']).all(-1)
    out['valid'] = out['valid'] & np.isfinite(out['gyr']).all(-1) & \
        np.isfinite(out['acc']).all(-1)
    if row is None:
        out['missing'] = out['gaps'] = out['long_gaps'] = 0
        return out
    return _on_grid(out, row)


def _headings_from_ref(q6: np.ndarray, ref: np.ndarray) -> np.ndarray:
    e = qmul(ref, q6 * np.array([1.0, -1.0, -1.0, -1.0]))
    return 2.0 * np.arctan2(e[..., 3], e[..., 0])


def run(rec: dict, chain: Chain, params: ChainParams, align: int = 0,
        search: float = 20.0) -> dict:
    """6D fusion, the corrector (batch), and the scores when there is a reference."""
    rate = rec['rate']
    gyr = np.where(rec['valid'][..., None], rec['gyr'], 0.0)
    bridge = rec.get('bridge')
    if bridge is not None:                      # samples that never came (time stamps)
        gyr = np.where(np.isfinite(bridge), bridge, gyr)
    acc = np.where(rec['valid'][..., None], rec['acc'], 0.0)
    q6, rest, _ = fuse_6d(gyr, acc, rate)
    ref = rec['quat_ref']
    n = q6.shape[0]
    if not (0 <= align < n):
        raise RecordingError(f'--align {align}: outside the recording (0..{n - 1})')
    if ref is not None:
        h0 = _headings_from_ref(q6[align], ref[align])
        if not np.isfinite(h0).all():
            raise RecordingError(f'no reference at sample {align} (--align)')
    else:
        m = min(n, max(1, int(search * rate)))
        h0 = initial_headings(chain, q6[:m], gyr[:m], acc[:m], rate, params)
        # the search's headings are good to a few degrees, not to the reference's 2
        params = replace(params, heading_prior=max(params.heading_prior, 10.0 * DEG))
    corr = ChainCorrector(chain, rate, params, initial_heading=h0)
    h = corr.batch(q6, gyr, acc, rest, rec['valid'])
    q_corr = apply_headings(q6, h)
    out = {'quat6d': q6, 'rest': rest, 'heading': h, 'quat': q_corr,
           'summary': corr.summary(), 'rate_estimate': corr.rate_estimate,
           'initial_heading': h0}
    if ref is not None:
        ok = np.isfinite(ref).all(-1).all(-1)
        e6 = relative_heading_error(apply_headings(q6, np.tile(h0, (n, 1))), ref, chain, align)
        ec = relative_heading_error(q_corr, ref, chain, align)
        out['rmse_6d'] = np.sqrt(np.nanmean(e6[ok] ** 2, 0))
        out['rmse'] = np.sqrt(np.nanmean(ec[ok] ** 2, 0))
    return out


def table(chain: Chain, res: dict) -> str:
    """The per-joint table: kind, constraints, RMSE (6D, corrected), windows used /
    rejected, switched off."""
    lines = ['| joint | type | constraints | 6D RMSE (deg) | corrected RMSE (deg) | '
             'windows used / rejected / down-weighted | switched off |',
             '|---|---|---|---|---|---|---|']
    for k, j in enumerate(chain.joints):
        s = res['summary'][j.name]
        used = sum(v['used'] for v in s.values())
        rej = sum(v['rejected_residual'] + v['rejected_innovation'] for v in s.values())
        down = sum(v['downweighted'] for v in s.values())
        off = ', '.join(c for c, v in s.items() if not v['enabled']) or '-'
        r6 = f'{res["rmse_6d"][k] / DEG:.2f}' if 'rmse' in res else '-'
        rc = f'{res["rmse"][k] / DEG:.2f}' if 'rmse' in res else '-'
        lines.append(f'| {j.name} | {j.kind} | {", ".join(j.use) or "-"} | {r6} | {rc} | '
                     f'{used} / {rej} / {down} | {off} |')
    return '\n'.join(lines)


def simulate_to(folder: Path, duration: float, soft: bool, seed: int,
                tip_abduction: float = 0.0, tip_declared: str = 'hinge',
                soft_mm: float = 3.0, soft_deg: float = 2.0) -> tuple[Path, Path]:
    """Write a simulated arm-chain recording and its chain YAML; returns their paths."""
    import yaml

    from ..sim.chain import ChainSimParams, simulate_chain
    r = simulate_chain(ChainSimParams(duration=duration, soft=soft, seed=seed,
                                      tip_abduction_deg=tip_abduction, soft_mm=soft_mm,
                                      soft_deg=soft_deg))
    folder.mkdir(parents=True, exist_ok=True)
    rec = folder / 'recording.npz'
    np.savez_compressed(rec, gyr=r.gyr, acc=r.acc, t=r.t, quat_ref=r.quat,
                        segments=np.array(r.chain.segments))
    yml = folder / 'chain.yaml'
    with open(yml, 'w', encoding='utf-8') as fh:
        yaml.safe_dump(r.truth.chain(tip_declared).to_dict(), fh, sort_keys=False,
                       default_flow_style=None)
    return rec, yml


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description='6D fusion + chain heading corrector on a '
                                 'recording of any kinematic chain (docs/chain.md)')
    ap.add_argument('recording', nargs='?', type=Path, help='.npz or .csv recording')
    ap.add_argument('--chain', type=Path, help='chain YAML (docs/chain.md)')
    ap.add_argument('--simulate', type=Path, metavar='DIR',
                    help='write a simulated arm-chain recording to DIR and run on it')
    ap.add_argument('--duration', type=float, default=1200.0, help='--simulate: seconds')
    ap.add_argument('--soft', action='store_true', help='--simulate: soft attachment')
    ap.add_argument('--soft-mm', type=float, default=3.0, metavar='MM',
                    help='--simulate --soft: IMU motion relative to the segment, mm RMS per '
                    'axis (default 3)')
    ap.add_argument('--soft-deg', type=float, default=2.0, metavar='DEG',
                    help='--simulate --soft: IMU rotation relative to the segment, deg RMS '
                    'per axis (default 2)')
    ap.add_argument('--seed', type=int, default=0, help='--simulate: seed')
    ap.add_argument('--tip-abduction', type=float, default=0.0, metavar='DEG',
                    help='--simulate: the last hinge also abducts by up to DEG (a wrongly '
                    'declared hinge)')
    ap.add_argument('--tip-declared', choices=('hinge', '2d'), default='hinge',
                    help='--simulate: how DIR/chain.yaml declares the last joint')
    ap.add_argument('--window', type=float, default=1.0, help='s, accumulation window')
    ap.add_argument('--bias-stability', type=float, default=0.5, metavar='DEG_S',
                    help='deg/s, std of each gyro\'s residual bias about the vertical')
    ap.add_argument('--no-rate-state', action='store_true',
                    help='random-walk heading only (no drift-rate state)')
    ap.add_argument('--no-gates', action='store_true', help='no consistency gates')
    ap.add_argument('--align', type=int, default=0,
                    help='sample where the reference sets the initial headings')
    ap.add_argument('--search', type=float, default=20.0,
                    help='s, without a reference: initial headings from this much data')
    ap.add_argument('--out', type=Path, help='write headings and orientations (.npz)')
    ap.add_argument('--json', type=Path, help='write the summary (.json)')
    args = ap.parse_args(argv)
    try:
        rec_path, chain_path = args.recording, args.chain
        if args.simulate is not None:
            rec_path, yml = simulate_to(args.simulate, args.duration, args.soft, args.seed,
                                        args.tip_abduction, args.tip_declared,
                                        args.soft_mm, args.soft_deg)
            chain_path = chain_path or yml
        if rec_path is None or chain_path is None:
            ap.error('give a recording and --chain, or --simulate DIR')
        chain = load_chain(chain_path)
        rec = load_recording(rec_path, chain)
        params = ChainParams(window=args.window, bias_stability=args.bias_stability * DEG,
                             rate_state=not args.no_rate_state, gates=not args.no_gates)
        res = run(rec, chain, params, args.align, args.search)
    except (ChainError, RecordingError, OSError) as exc:
        print(f'handtrack-chain: {exc}', file=sys.stderr)
        return 2
    n = res['heading'].shape[0]
    print(f'{chain.name}: {chain.n_segments} segments, {n} samples at {rec["rate"]:g} Hz '
          f'({n / rec["rate"] / 60:.1f} min)')
    if rec['missing']:
        print(f'time stamps: {rec["missing"]} samples missing in {rec["gaps"]} gaps (rows '
              'without data: invalid; the fusion integrates the interpolated gyro rate)')
    if rec['long_gaps']:
        print(f'time stamps: {rec["long_gaps"]} gaps longer than {MAX_BRIDGE_S:g} s not '
              'bridged: the orientation is held through them, so the headings after them '
              'carry what the chain turned meanwhile until the constraints take it up')
    print(table(chain, res))
    if args.out is not None:
        np.savez_compressed(args.out, heading=res['heading'], quat=res['quat'],
                            quat6d=res['quat6d'], rest=res['rest'], valid=rec['valid'],
                            segments=np.array(chain.segments))
    if args.json is not None:
        js = {'chain': chain.name, 'samples': int(n), 'rate': rec['rate'],
              'missing_samples': int(rec['missing']), 'gaps': int(rec['gaps']),
              'long_gaps': int(rec['long_gaps']),
              'joints': res['summary'],
              'rate_estimate_deg_s': [float(v / DEG) for v in res['rate_estimate']]}
        if 'rmse' in res:
            js['rmse_deg'] = {j.name: float(res['rmse'][k] / DEG)
                              for k, j in enumerate(chain.joints)}
            js['rmse_6d_deg'] = {j.name: float(res['rmse_6d'][k] / DEG)
                                 for k, j in enumerate(chain.joints)}
        args.json.write_text(json.dumps(js, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
