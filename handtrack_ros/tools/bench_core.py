"""Benchmark of the numerical core (not a test): prints its figures.

* batch: the whole pipeline (fusion + initial pose + alignment + constraints + kinematics)
  on a 10-minute, 17-IMU, 100 Hz input, as a ratio to running VQF alone (17 filters,
  ``updateBatch``) on the same input, alternated with it in every repeat, and where each
  run's time goes, stage by stage;
* streaming: cost per frame (all 17 IMUs, ``HandTracker.update``) in microseconds, as a
  ratio to 17 plain VQF per-sample updates (``VQF.update`` + ``getQuat9D`` per IMU in a
  Python loop) timed in the same repeat; with 16 of the 17 segments absent, the fusion
  stage against one plain VQF (target 1.5x: absent segments cost nothing) and the whole
  frame against a full one; and where a frame's time goes, stage by stage.

Every streaming configuration is timed ``--repeat`` times (baseline first, in the same
repeat); min / median / max over the repeats and the load average are printed.

Usage: ``handtrack-bench-core [--minutes 10] [--repeat 5] [--frames 2000]
[--methods M2,M3,M1,B] [--skip-batch] [--skip-streaming] [--m3 KEY=VALUE]``
(``--m3 online_mcp_flexion=False``: an option of M3 for the streaming figures); which
per-frame kernels run (compiled or pure Python, ``HANDTRACK_PURE_PYTHON=1``) is printed
first. Also runs against
another tree's core (``PYTHONPATH=TREE python handtrack_ros/tools/bench_core.py``): the
per-step lines are left out where that tree has no such steps.
"""
from __future__ import annotations

import argparse
import ast
import gc
import os
import statistics
import sys
import time
from dataclasses import fields
from typing import Callable

import numpy as np
from vqf import VQF

from handtrack_ros.core.fusion import SegmentFusion
from handtrack_ros.core.m3 import M3Params
from handtrack_ros.core.model import SEG_INDEX, load_subject
from handtrack_ros.core.pipeline import HandTracker, run_batch
from handtrack_ros.core.session import ImuStreams

WARM = 500          # frames before the timed ones (the initial pose is at 3 s)
TARGET = {'M2': 2.5, 'M3': 3.0}
# 16 of 17 segments absent: the stage against one plain VQF (absent segments cost nothing)
ABSENT_STAGE, ABSENT_FRAME = 'fusion stage, 16 of 17 absent', 'frame M2, 16 of 17 absent'
TARGET_ABSENT = {ABSENT_STAGE: 1.5}
# M2 with M3's corrector running beside it: what the nodes run with m3_standby true
M2_STANDBY = 'M2 + M3 corrector (m3_standby)'


def bench_input(minutes: float, rate: float = 100.0, seed: int = 0) -> ImuStreams:
    """Random but plausible raw data: 4 s still (initial pose), then motion."""
    rng = np.random.default_rng(seed)
    n = int(minutes * 60 * rate)
    t = np.arange(n) / rate
    gyr = rng.normal(0, 0.01, (n, 17, 3))
    move = t > 4.0
    gyr[move] += 0.5 * np.sin(2 * np.pi * rng.uniform(0.1, 1, (17, 3)) * t[move, None, None])
    acc = np.array([0, 0, 9.81]) + rng.normal(0, 0.05, (n, 17, 3))
    mag = np.full((n, 17, 3), np.nan)
    mag[:] = np.array([0, 20e-6, -44e-6])
    return ImuStreams(t, gyr, acc, mag, np.ones((n, 17), dtype=bool))


def vqf_alone(imu: ImuStreams) -> float:
    t0 = time.perf_counter()
    ts = 1.0 / imu.rate
    for s in range(17):
        VQF(ts).updateBatch(np.ascontiguousarray(imu.gyr[:, s]),
                            np.ascontiguousarray(imu.acc[:, s]),
                            np.ascontiguousarray(imu.mag[:, s]))
    return time.perf_counter() - t0


CHUNK = 10          # frames per chunk (about 1 ms of work: shorter than a time slice)


def _timed(step: Callable[[int], object], n: int) -> tuple[float, float]:
    """(mean, best chunk) µs per frame of ``step(k)`` for frames WARM .. WARM + n - 1: the
    mean over all frames, and that of the fastest chunk of CHUNK frames (every chunk does
    the same work; on a shared machine the fastest one is the least disturbed)."""
    gc.collect()
    clock = time.perf_counter
    best = float('inf')
    t0 = clock()
    for c in range(WARM, WARM + n, CHUNK):
        tc = clock()
        for k in range(c, min(c + CHUNK, WARM + n)):
            step(k)
        best = min(best, (clock() - tc) / min(CHUNK, WARM + n - c))
    return (clock() - t0) / n * 1e6, best * 1e6


def load() -> str:
    return 'load %.2f %.2f %.2f' % os.getloadavg()


# ---------------------------------------------------------------- streaming baselines
def plain_vqf(imu: ImuStreams, n: int, segments=range(17), kind: str = '9d'
              ) -> tuple[float, float]:
    """(mean, best chunk) µs per frame of plain per-sample VQF for ``segments``:
    ``update(gyr, acc, mag)`` + ``getQuat9D`` ('9d'), ``update(gyr, acc)`` + ``getQuat6D``
    ('6d'), or ``update(gyr, acc, mag)`` + both getters ('both', what the fusion calls)."""
    ts = 1.0 / imu.rate
    fs = [(s, VQF(ts, ts, 1.0 / imu.mag_rate)) for s in segments]
    g, a, m = imu.gyr, imu.acc, imu.mag

    def step9(k: int) -> None:
        gk, ak, mk = g[k], a[k], m[k]
        for s, f in fs:
            f.update(gk[s], ak[s], mk[s])
            f.getQuat9D()

    def step6(k: int) -> None:
        gk, ak = g[k], a[k]
        for s, f in fs:
            f.update(gk[s], ak[s])
            f.getQuat6D()

    def step_both(k: int) -> None:
        gk, ak, mk = g[k], a[k], m[k]
        for s, f in fs:
            f.update(gk[s], ak[s], mk[s])
            f.getQuat6D()
            f.getQuat9D()
    return _timed({'9d': step9, '6d': step6, 'both': step_both}[kind], n)


def m3_options(items: list[str]) -> M3Params | None:
    """M3Params from ``key=value`` items (``--m3``; values as Python literals)."""
    if not items:
        return None
    known = {f.name for f in fields(M3Params)}
    kw = {}
    for it in items:
        key, sep, val = it.partition('=')
        if not sep or key not in known:
            raise SystemExit(f'--m3 {it!r}: expected key=value, key one of M3Params')
        kw[key] = ast.literal_eval(val)
    return M3Params(**kw)


# M3's options of the streaming trackers (--m3; None: the defaults)
M3_OPTIONS: M3Params | None = None


def _tracker(model, imu: ImuStreams, method: str, m3: bool) -> HandTracker:
    tr = HandTracker(model, imu.rate, method=method, mag_rate=imu.mag_rate, m3=m3,
                     m3_params=M3_OPTIONS)
    for k in range(WARM):
        tr.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k])
    return tr


def streaming(model, imu: ImuStreams, method: str, m3: bool, n: int,
              stage_only: bool = False) -> tuple[float, float]:
    """(mean, best chunk) µs per frame of ``HandTracker.update`` (or of its fusion stage)
    after the initial pose."""
    tr = _tracker(model, imu, method, m3)
    up = tr.fusion.update if stage_only else tr.update
    t, g, a, m, p = imu.t, imu.gyr, imu.acc, imu.mag, imu.present
    return _timed(lambda k: up(t[k], g[k], a[k], m[k], p[k]), n)


def absent_input(imu: ImuStreams, keep: int) -> ImuStreams:
    """The same session with every segment but ``keep`` absent (NaN, not present)."""
    return subset_input(imu, [keep])


def subset_input(imu: ImuStreams, keep: list[int]) -> ImuStreams:
    """The same session with only the segments ``keep`` present."""
    gone = np.ones(17, dtype=bool)
    gone[keep] = False
    g, a, m = imu.gyr.copy(), imu.acc.copy(), imu.mag.copy()
    for v in (g, a, m):
        v[:, gone] = np.nan
    p = np.zeros_like(imu.present)
    p[:, keep] = True
    return ImuStreams(imu.t, g, a, m, p)


PRESENT_COUNTS = (1, 2, 4, 8, 12, 17)


def presence_scaling(model, imu: ImuStreams, n: int, repeat: int,
                     counts: tuple[int, ...] = PRESENT_COUNTS) -> list[str]:
    """The fusion stage's cost against the number of present segments: a line fit
    ``cost = fixed + per_segment * k`` over the fastest chunks (best of ``repeat``), and
    ``per_segment`` against one plain VQF (update + both getters, the fusion's calls) timed
    in the same repeats. Absent segments cost nothing when the fit's slope is one VQF's
    cost: what remains is the frame's fixed cost, whatever is absent."""
    hand = SEG_INDEX['hand']
    order = [hand] + [s for s in range(17) if s != hand]
    best = {k: float('inf') for k in counts}
    one = float('inf')
    for _ in range(repeat):
        one = min(one, plain_vqf(imu, n, segments=[hand], kind='both')[1])
        for k in counts:
            data = subset_input(imu, order[:k])
            best[k] = min(best[k], streaming(model, data, 'M2', False, n, stage_only=True)[1])
    ks = np.array(counts, dtype=float)
    cost = np.array([best[k] for k in counts])
    slope, fixed = np.polyfit(ks, cost, 1)
    lines = [f'  {k:2d} present: {best[k]:6.1f} us' for k in counts]
    lines.append(f'  fit: {fixed:.1f} us per frame + {slope:.2f} us per present segment '
                 f'(1 plain VQF, update + both gets: {one:.2f} us; per segment / VQF '
                 f'{slope / one:.2f}); an absent segment costs what the fit leaves of it: '
                 f'{best[1] - (fixed + slope):+.1f} us at 16 absent')
    return lines


# ---------------------------------------------------------------- where the time goes
class _Timers:
    """Wraps bound methods of objects with perf_counter_ns accumulators (instance
    attributes shadow the class's methods; nothing of this runs in a normal frame)."""

    def __init__(self) -> None:
        self.ns: dict[str, int] = {}

    def wrap(self, obj, attr: str, key: str) -> bool:
        fn = getattr(obj, attr, None) if obj is not None else None
        if fn is None:
            return False
        self.ns.setdefault(key, 0)
        clock = time.perf_counter_ns
        acc = self.ns

        def timed(*args, **kw):
            t0 = clock()
            try:
                return fn(*args, **kw)
            finally:
                acc[key] += clock() - t0
        setattr(obj, attr, timed)
        return True


SOLVER_STEPS = (('relative', 'alignment + relative orientations, Eq. (19)'),
                ('euler', 'Euler angles, Eqs. (20)-(22)'),
                ('constrain', 'joint constraints (clamp, rebuild)'),
                ('chain', 'kinematics, Eqs. (23)-(26)'),
                ('output', 'poses, fingertips, angles (Eq. (27))'))
COMPILED_STEPS = (('solve', 'compiled frame, Eqs. (19)-(27)'),)


def kernels_line() -> str:
    """Which per-frame kernels run (another tree's core may have no such module)."""
    try:
        from handtrack_ros.core import compiled
    except ImportError:
        return 'kernels: pure Python (no handtrack_ros.core.compiled in this tree)'
    return f'kernels: {compiled.ACTIVE}'


def breakdown(model, imu: ImuStreams, method: str, m3: bool, n: int,
              plain_both: float) -> list[str]:
    """Lines: µs per frame per stage and step (one instrumented run)."""
    tr = _tracker(model, imu, method, m3)
    tm = _Timers()
    fs = tr.fusion
    tm.wrap(fs.fusion, 'update', 'seg')
    kern = tm.wrap(fs.fusion, '_sample', 'kern')        # compiled clean sample (if any)
    tm.wrap(fs.detector, 'update', 'detector')
    if fs.m3 is not None:
        tm.wrap(fs.m3, 'update', 'm3')
        tm.wrap(fs.m3, 'track', 'm3')
    tm.wrap(fs, 'update', 'stage')
    tm.wrap(tr.solver, 'update', 'solver')
    frame = getattr(tr.solver, 'frame', None)
    if getattr(frame, 'kernel', None) is not None:      # compiled: one call per frame
        steps = [s for s, _ in COMPILED_STEPS if tm.wrap(frame, s, s)]
        labels = COMPILED_STEPS
    else:
        steps = [s for s, _ in SOLVER_STEPS if tm.wrap(frame, s, s)]
        labels = SOLVER_STEPS
    t, g, a, m, p = imu.t, imu.gyr, imu.acc, imu.mag, imu.present
    gc.collect()
    clock = time.perf_counter_ns
    best = None                  # (total ns, step ns) of the fastest chunk of CHUNK frames
    for c in range(WARM, WARM + n, CHUNK):
        before = dict(tm.ns)
        tc = clock()
        for k in range(c, c + CHUNK):
            tr.update(t[k], g[k], a[k], m[k], p[k])
        dt = clock() - tc
        if best is None or dt < best[0]:
            best = (dt, {key: v - before[key] for key, v in tm.ns.items()})
    total = best[0] / CHUNK / 1e3
    us = {key: v / CHUNK / 1e3 for key, v in best[1].items()}
    lines = [f'  {method}{" (M3 corrector on)" if m3 and method != "M3" else ""}: '
             f'{total:6.1f} us per frame instrumented (fastest chunk of {CHUNK} frames)']
    seg = us['seg']
    lines.append(f'    fusion: {"gates + 17 VQF (SegmentFusion.update)":40s} {seg:6.1f}  '
                 f'(VQF calls alone, best chunk: {plain_both:.1f})')
    if kern:
        lines.append(f'    fusion: {"  of which the compiled sample":40s} {us["kern"]:6.1f}  '
                     f'(FusionKernel.sample: gates, tracking, VQF calls)')
    if 'm3' in us:
        lines.append(f'    fusion: {"M3 corrector (m3.update / track)":40s} {us["m3"]:6.1f}  '
                     f'(mean over all frames, its window blocks included: '
                     f'{tm.ns["m3"] / n / 1e3:.1f})')
    lines.append(f'    fusion: {"initial-pose detector (update)":40s} {us["detector"]:6.1f}')
    rest = us['stage'] - seg - us.get('m3', 0.0) - us['detector']
    lines.append(f'    fusion: {"stage bookkeeping, M3 rotations":40s} {rest:6.1f}')
    for s, label in labels:
        if s in steps:
            lines.append(f'    solver: {label:40s} {us[s]:6.1f}')
    srest = us['solver'] - sum(us[s] for s in steps)
    lines.append(f'    solver: {"(whole)" if not steps else "dispatch, result":40s} {srest:6.1f}')
    lines.append(f'    {"HandTracker.update around the stages":48s} '
                 f'{total - us["stage"] - us["solver"]:6.1f}')
    return lines


def _mmm(v: list[float], fmt: str = '7.1f') -> str:
    return (f'min {min(v):{fmt}}  median {statistics.median(v):{fmt}}  '
            f'max {max(v):{fmt}}')


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description='core benchmark')
    ap.add_argument('--minutes', type=float, default=10.0, help='batch input length')
    ap.add_argument('--repeat', type=int, default=5)
    ap.add_argument('--frames', type=int, default=2000, help='streaming frames to time')
    ap.add_argument('--methods', default='M2,M3,M1,B')
    ap.add_argument('--skip-batch', action='store_true', help='streaming figures only')
    ap.add_argument('--skip-streaming', action='store_true', help='batch figures only')
    ap.add_argument('--m3', action='append', default=[], metavar='KEY=VALUE',
                    help="M3's option of the streaming figures (repeatable), e.g. "
                         "online_mcp_flexion=False")
    args = ap.parse_args(argv)
    global M3_OPTIONS
    M3_OPTIONS = m3_options(args.m3)
    methods = [m.strip().upper() for m in args.methods.split(',') if m.strip()]
    model = load_subject()
    print(f'start: {load()}')
    print(kernels_line())
    if not args.skip_batch:
        batch(model, args, methods)
    if args.skip_streaming:
        return 0
    n = args.frames
    imu = bench_input((WARM + n) / 100.0 / 60.0 + 0.01)
    hand = SEG_INDEX['hand']
    lone = absent_input(imu, hand)
    # configurations: (label, method, m3, input, fusion stage only)
    configs: list[tuple[str, str, bool, ImuStreams, bool]] = []
    for m in methods:
        configs.append((m, m, m == 'M3', imu, False))
        if m == 'M2':
            configs.append((M2_STANDBY, 'M2', True, imu, False))
    configs.append((ABSENT_STAGE, 'M2', False, lone, True))
    configs.append((ABSENT_FRAME, 'M2', False, lone, False))
    res: dict[str, list[tuple[float, float]]] = {c[0]: [] for c in configs}
    base: dict[str, list[tuple[float, float]]] = {'9d': [], '6d': [], 'both': [], 'one': [],
                                                  'one both': []}
    ratio: dict[str, list[tuple[float, float]]] = {c[0]: [] for c in configs}
    loads = []
    print(f'\nstreaming: {n} frames per timing after {WARM} warm-up frames, '
          f'{args.repeat} repeats; plain VQF = 17 x (VQF.update + getQuat9D) per frame, '
          f'timed in the same repeat; per repeat: mean over the frames / mean of the '
          f'fastest chunk of {CHUNK} frames')
    for r in range(args.repeat):
        loads.append(load())
        for kind in ('9d', '6d', 'both'):
            base[kind].append(plain_vqf(imu, n, kind=kind))
        base['one'].append(plain_vqf(imu, n, segments=[hand]))
        base['one both'].append(plain_vqf(imu, n, segments=[hand], kind='both'))
        for label, m, m3, data, stage in configs:
            us = streaming(model, data, m, m3, n, stage_only=stage)
            res[label].append(us)
            ref = base['one'][-1] if data is lone else base['9d'][-1]
            ratio[label].append((us[0] / ref[0], us[1] / ref[1]))
    print(f'repeats at: {"; ".join(loads)}; end: {load()}')

    def show(label: str, v: list, fmt: str = '7.1f', tail: str = '') -> None:
        print(f'{label:36s} mean {_mmm([x[0] for x in v], fmt)}')
        print(f'{"":36s} best {_mmm([x[1] for x in v], fmt)}{tail}')
    show('plain VQF, 17 x (update + getQuat9D)', base['9d'])
    show('plain VQF, 17 x (update 6D + get6D)', base['6d'])
    show('plain VQF, 17 x (update + both gets)', base['both'])
    show('plain VQF, 1 IMU (update + get9D)', base['one'])
    show('plain VQF, 1 IMU (update + both gets)', base['one both'])
    for label, m, _, data, _ in configs:
        tgt = TARGET.get(label) if data is not lone else TARGET_ABSENT.get(label)
        ref = '1 plain VQF' if data is lone else '17 plain VQF'
        show(f'{label} us/frame', res[label])
        show(f'  ratio to {ref}', ratio[label], '6.2f',
             f'   target <= {tgt:g}x' if tgt else '')
        # the least disturbed figures of all repeats against each other (on a loaded
        # machine a repeat's baseline can be disturbed while its configuration is not)
        low = min(x[1] for x in res[label]) / min(
            x[1] for x in base['one' if data is lone else '9d'])
        print(f'{"":36s} fastest chunk of all repeats / that of the baseline: {low:.2f}')
    if 'M2' in res:             # the absent segments' share of a whole frame
        full = [x[1] for x in res['M2']]
        part = [x[1] for x in res[ABSENT_FRAME]]
        print(f'{"  " + ABSENT_FRAME + " / frame M2":36s} best '
              f'{_mmm([p / f for p, f in zip(part, full)], "6.2f")}   (far below 1: '
              f'the 16 absent segments cost nothing)')
    print(f'\nfusion stage against the number of present segments (best chunk of '
          f'{args.repeat} repeats; {load()}):')
    for line in presence_scaling(model, imu, n, args.repeat):
        print(line)
    print(f'\nwhere a streaming frame spends its time (us per frame; one instrumented run of '
          f'{n} frames, its fastest chunk; {load()}):')
    both = statistics.median(x[1] for x in base['both'])
    for label, m, m3, data, stage in configs:
        if data is imu:
            for line in breakdown(model, data, m, m3, n, both):
                print(line)
    one = statistics.median(x[1] for x in base['one both'])
    for line in breakdown(model, lone, 'M2', False, n, one):
        line = line.replace('17 VQF (SegmentFusion.update) ', '1 VQF (SegmentFusion.update)  ')
        print(line.replace('M2:', 'M2, 16 of 17 absent:'))
    print(f'\nM3 corrector sub-blocks (the frames that pay for a window\'s measurements; '
          f'{load()}):')
    for line in m3_blocks(model, imu, n):
        print(line)
    if 'M2' in methods:
        print(f'\nM2 per frame as the nodes run it, M3 in standby or not (m3_standby; '
              f'{load()}):')
        for line in standby_frames(model, imu, n):
            print(line)
    return 0


def standby_frames(model, imu: ImuStreams, n: int) -> list[str]:
    """Lines: the per-frame time of M2 (HandTracker.update) with M3's corrector running
    in standby (``m3_standby`` true) and not (false: ``FusionStage(m3_from=None)``),
    alternated frame by frame on the same frames: median, p99, max, and the frames that
    end one of M3's windows (its Kalman step)."""
    on = _tracker(model, imu, 'M2', True)
    off = HandTracker(model, imu.rate, method='M2', mag_rate=imu.mag_rate,
                      m3_params=M3_OPTIONS, m3_from=None)
    for k in range(WARM):
        off.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k])
    hc = on.fusion.m3.chain
    t, g, a, m, p = imu.t, imu.gyr, imu.acc, imu.mag, imu.present
    clock = time.perf_counter_ns
    us = {'on': [], 'off': []}
    ends = []
    gc.collect()
    for k in range(WARM, WARM + n):
        for key, tr in (('on', on), ('off', off)) if k % 2 else (('off', off), ('on', on)):
            w0 = hc.windows_done
            t0 = clock()
            tr.update(t[k], g[k], a[k], m[k], p[k])
            us[key].append((clock() - t0) / 1e3)
            if key == 'on':
                ends.append(hc.windows_done > w0)
    end = np.array(ends)
    lines = []
    for key, label in (('off', 'M3 not running (m3_standby false)'),
                       ('on', 'M3 in standby (m3_standby true)')):
        v = np.array(us[key])
        lines.append(f'  M2, {label:34s} median {np.median(v):6.0f} us, p99 '
                     f'{np.percentile(v, 99):6.0f} us, max {v.max():6.0f} us')
        if end.any():
            what = f'the {int(end.sum())} frames ending an M3 window'
            lines.append(f'  {"":4s}{what:34s} median {np.median(v[end]):6.0f} us, '
                         f'max {v[end].max():6.0f} us')
    return lines


# the steps of a frame that ends one of M3's windows (ChainCorrector), in the order
# printed: (method, label); a step another tree does not have is left out
M3_END_STEPS = (('_measure', 'the last sub-block (_measure)'),
                ('_extra_sums', "its offsets' / tilt's sums (_extra_sums)"),
                ('_extras', "offsets' / tilt's window sums (_extras)"),
                ('_window', 'the window step (_window)'),
                ('_gates_at_once', '  of which the gates at once (_gates_at_once)'),
                ('_gates_in_turn', '  of which the gates in turn (_gates_in_turn)'),
                ('_history', '    of which the histories (_history)'),
                ('_update_full', '  of which the update (_update_full)'),
                ('_update', '  of which the update (_update)'),
                ('_axes', '    of which axes, levers (_axes)'),
                ('_predict_full', '  of which the prediction (_predict_full)'),
                ('_predict', '  of which the prediction (_predict)'))


def m3_blocks(model, imu: ImuStreams, n: int) -> list[str]:
    """Lines: per-frame time of M2 with the M3 corrector (m3_standby), frames that
    measure a sub-block of M3's window against the others, where the frames that end a
    window spend their time (per step: the last sub-block, the offsets' sums, the window
    step and its parts, the rest of the frame), and the cost of one sub-block measurement
    by its size (the per-call overhead is what a frame pays at once)."""
    tr = _tracker(model, imu, 'M2', True)
    hc = tr.fusion.m3.chain                 # M3's chain corrector: its blocks and windows
    measure = hc._measure
    tm = _Timers()
    steps = [(s, label) for s, label in M3_END_STEPS if tm.wrap(hc, s, s)]
    t, g, a, m, p = imu.t, imu.gyr, imu.acc, imu.mag, imu.present
    clock = time.perf_counter_ns
    us, block, ends, per = [], [], [], []
    gc.collect()
    for k in range(WARM, WARM + n):
        before = dict(tm.ns)
        w0 = hc.windows_done
        t0 = clock()
        tr.update(t[k], g[k], a[k], m[k], p[k])
        us.append((clock() - t0) / 1e3)
        d = {key: (v - before[key]) / 1e3 for key, v in tm.ns.items()}
        block.append(d.get('_measure', 0.0) > 0)
        ends.append(hc.windows_done > w0)
        per.append(d)
    for s, _ in steps:
        delattr(hc, s)          # the class's methods again
    us_a, bl, en = np.array(us), np.array(block), np.array(ends)
    lines = [f'  {bl.sum()} of {n} frames measure a sub-block of {hc.sub} samples '
             f'(window {hc.W} measured samples, every {hc.d} frame(s)): median '
             f'{np.median(us_a[bl]):.0f} us, max {us_a[bl].max():.0f} us; the other frames: '
             f'median {np.median(us_a[~bl]):.0f} us, p99 {np.percentile(us_a[~bl], 99):.0f} us']
    mid, end = bl & ~en, bl & en
    if mid.any() and end.any():
        lines.append(f'  of these, {mid.sum()} within a window: median '
                     f'{np.median(us_a[mid]):.0f} us; {end.sum()} ending one (its Kalman step, '
                     f'_window): median {np.median(us_a[end]):.0f} us')
    if en.any():
        idx = np.flatnonzero(en)
        lines.append(f'  the {idx.size} frames ending a window, per step (median over them, '
                     f'us; mean per frame over all {n} frames in brackets):')
        top = [s for s in ('_measure', '_extra_sums', '_extras', '_window') if s in tm.ns]
        for s, label in steps:
            v = [per[i][s] for i in idx]
            if not any(v):          # not called here (e.g. _update without the betas)
                continue
            lines.append(f'    {label:44s} {np.median(v):7.0f}  '
                         f'({sum(x[s] for x in per) / n:5.1f})')
        rest = [us[i] - sum(per[i][s] for s in top) for i in idx]
        lines.append(f'    {"the rest of the frame":44s} {np.median(rest):7.0f}')
        lines.append(f'    {"the whole frame":44s} {np.median(us_a[en]):7.0f}  '
                     f'({us_a[en].sum() / n:5.1f} of the mean {us_a.mean():.1f})')
    cost = []
    for size in (1, 10, hc.sub):
        reps = max(5, 200 // size)
        t0 = clock()
        for _ in range(reps):
            bq, bg, ba, bp, bv, bt = hc._buf
            measure(bq[:size], bg[:size], ba[:size], bp[:size], bv[:size], bt[:size], bq[0])
        cost.append(f'{size} samples {(clock() - t0) / reps / 1e3:.0f} us')
    lines.append('  one sub-block measurement (_measure) of ' + ', '.join(cost))
    return lines


# ---------------------------------------------------------------- batch
BATCH_TARGET = {'B': 1.5, 'M1': 1.5, 'M2': 1.5}
# the batch stages, in the order printed: (key, label)
BATCH_STAGES = (
    ('plan', 'gates (SegmentFusion.plan)'),
    ('vqf', 'fusion: VQF updateBatch calls'),
    ('fusion', 'fusion: blocks, copies, outputs'),
    ('detect', 'initial-pose detector (detect_batch)'),
    ('m3', 'M3 corrector (HeadingCorrector.batch)'),
    ('stage', 'stage: events, invalid rows, M3 rotations'),
    ('solver', 'solver (SolverStage.batch)'),
    ('rest', 'run_batch around the stages'))


class _TimedFilter:
    """A VQF filter whose ``updateBatch`` calls add their time to ``acc['vqf']`` (every
    other attribute is the filter's own)."""

    def __init__(self, f: VQF, acc: dict[str, float]) -> None:
        self._f = f
        self._acc = acc

    def updateBatch(self, *args):
        t0 = time.perf_counter()
        try:
            return self._f.updateBatch(*args)
        finally:
            self._acc['vqf'] += time.perf_counter() - t0

    def __getattr__(self, name: str):
        return getattr(self._f, name)


class _BatchTimers:
    """Times the stages of ``run_batch`` (class methods wrapped while in a ``with``; a few
    hundred wrapped calls per run, microseconds in all): seconds per stage key of
    :data:`BATCH_STAGES`, exclusive (a stage's time without the stages inside it)."""

    def __init__(self) -> None:
        from handtrack_ros.core import fusion as F
        from handtrack_ros.core import m3 as M3
        from handtrack_ros.core import pipeline as P
        self.acc: dict[str, float] = {}
        self._targets = [(F.SegmentFusion, 'plan', 'plan'), (F.SegmentFusion, 'batch', 'fus'),
                         (P, 'detect_batch', 'detect'), (M3.HeadingCorrector, 'batch', 'm3'),
                         (P.FusionStage, 'batch', 'stg'), (P.SolverStage, 'batch', 'solver')]
        self._reset = (F.SegmentFusion, 'reset')
        self._saved: list = []

    def _wrap(self, owner, name: str, key: str) -> None:
        fn = owner.__dict__[name]
        acc = self.acc

        def timed(*args, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kw)
            finally:
                acc[key] += time.perf_counter() - t0
        self._saved.append((owner, name, fn))
        setattr(owner, name, timed)

    def __enter__(self) -> '_BatchTimers':
        self.acc.update({k: 0.0 for k in ('plan', 'fus', 'vqf', 'detect', 'm3', 'stg',
                                          'solver')})
        for owner, name, key in self._targets:
            self._wrap(owner, name, key)
        owner, name = self._reset
        reset = owner.__dict__[name]
        acc = self.acc

        def timed_reset(fusion) -> None:
            reset(fusion)
            fusion.filters = [_TimedFilter(f, acc) for f in fusion.filters]
        self._saved.append((owner, name, reset))
        setattr(owner, name, timed_reset)
        return self

    def __exit__(self, *exc) -> None:
        for owner, name, fn in reversed(self._saved):
            setattr(owner, name, fn)
        self._saved.clear()

    def stages(self, total: float) -> dict[str, float]:
        a = self.acc
        out = {'plan': a['plan'], 'vqf': a['vqf'], 'fusion': a['fus'] - a['vqf'],
               'detect': a['detect'], 'm3': a['m3'],
               'stage': a['stg'] - a['plan'] - a['fus'] - a['detect'] - a['m3'],
               'solver': a['solver']}
        out['rest'] = total - a['stg'] - a['solver']
        return out


def batch(model, args, methods: list[str]) -> None:
    """VQF alone and run_batch per method, alternated in every repeat (ratio per repeat
    to the VQF alone of the same repeat), and each run's time per stage."""
    imu = bench_input(args.minutes)
    print(f'input: {args.minutes:g} min, 17 IMUs, {imu.rate:g} Hz = {len(imu)} frames; '
          f'{args.repeat} repeats, each: VQF alone, then every method once')
    base: list[float] = []
    tot: dict[str, list[float]] = {m: [] for m in methods}
    ratio: dict[str, list[float]] = {m: [] for m in methods}
    stages: dict[str, list[dict[str, float]]] = {m: [] for m in methods}
    for _ in range(args.repeat):
        base.append(vqf_alone(imu))
        for m in methods:
            gc.collect()
            with _BatchTimers() as tm:
                t0 = time.perf_counter()
                run_batch(imu, model, (m,))
                dt = time.perf_counter() - t0
            tot[m].append(dt)
            ratio[m].append(dt / base[-1])
            stages[m].append(tm.stages(dt))
    print(f'VQF alone (17 x updateBatch, 9D), s   {_mmm(base, "7.3f")}')
    for m in methods:
        tgt = BATCH_TARGET.get(m)
        print(f'batch {m:3s}, s                        {_mmm(tot[m], "7.3f")}')
        print(f'  ratio to VQF alone, same repeat    {_mmm(ratio[m], "7.2f")}'
              f'{f"   target <= {tgt:g}" if tgt else ""}')
        print(f'  ratio of the fastest runs          {min(tot[m]) / min(base):7.2f}')
    print('where the batch time goes (s; min / median / max over the repeats; the VQF '
          'calls are the baseline\'s own updateBatch(gyr, acc, mag), in blocks of '
          f'{SegmentFusion.BLOCK} samples):')
    print(f'  {"stage":44s}' + ''.join(f'{m:>22s}' for m in methods))
    for key, label in BATCH_STAGES:
        vals = {m: [st[key] for st in stages[m]] for m in methods}
        if all(max(v) == 0.0 for v in vals.values()):
            continue
        print(f'  {label:44s}' + ''.join(
            f'  {min(v):6.3f} {statistics.median(v):6.3f} {max(v):6.3f}'
            for v in vals.values()))
    print(f'  {"VQF calls / VQF alone (same repeat)":44s}' + ''.join(
        f'  {_mmm_short([st["vqf"] / b for st, b in zip(stages[m], base)])}'
        for m in methods))
    if 'M3' in tot and 'M2' in tot:
        secs = len(imu) / imu.rate
        print(f'M3 heading correction (batch M3 - batch M2, fastest runs): '
              f'{(min(tot["M3"]) - min(tot["M2"])) / secs * 1e3:.2f} ms per second of data')
    print(f'batch done: {load()}')


def _mmm_short(v: list[float]) -> str:
    return f'{min(v):6.2f} {statistics.median(v):6.2f} {max(v):6.2f}'


if __name__ == '__main__':
    sys.exit(main())
