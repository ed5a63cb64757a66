"""Scoring of one session: Setting 1 (Eqs. (28)-(31)) and Setting 2 (Eq. (32)).

Rules (also in docs/evaluation.md):

* scored samples are those strictly after the end of the initial pose: ``session.initial_pose``
  when the session knows it, else the sample at which the aligned methods' initial pose was
  detected; without either (only unaligned methods, no known pose) every sample is scored;
* Setting 1 position reference: the optical reference when the session has one (Eq. (29) in
  the WCS, synchronised and resampled onto the IMU times), else the ground-truth fingertips
  (simulated, already in the WCS on the IMU clock);
* a sample counts for a method and finger only where both the reference and the method's
  estimate are finite;
* Setting 2: for every annotation, the annotated interval ``[t_start, t_end]`` (and after the
  initial pose), contact points from the method's segment poses.
"""
from __future__ import annotations

import re
from pathlib import Path
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..core.kinematics import Kinematics, contact_index
from ..core.model import (FINGER_SEGMENTS, FINGERS, SEG_INDEX, HandModel, SubjectError,
                          subject_from_dict)
from ..core.session import Session
from .errors import EvaluationError
from .optical import WristFit, optical_to_wcs, resample
from .stats import ErrorStats, window_rmse
from .timesync import SyncResult, estimate_offset, tip_speed

__all__ = ['DEFAULT_METHODS', 'EvaluationError', 'EvalOptions', 'DistanceScore',
           'PositionSeries', 'DistanceSeries', 'WindowScores', 'SessionEvaluation',
           'evaluate_session', 'evaluate_results', 'normalise_methods', 'experiment_finger']

DEFAULT_METHODS: tuple[str, ...] = ('B', 'M1', 'M2', 'M3')
OPTICAL_FINGERS: tuple[str, ...] = ('F1', 'F2', 'F3')
SYNC_MIN_CORRELATION = 0.8    # below this the found clock offset is reported as uncertain
_FINGER_IN_ID = re.compile(r'-(F[1-5])$')


@dataclass
class EvalOptions:
    """window: RMSE window length in s (None: no windows); sync_offset: known clock offset
    ``t_imu = t_opt + offset`` in s (None: estimate it); sync_search: offsets searched
    within ±this, s; sync_window: length of the IMU stretch used for the sync, s;
    sync_method: IMU method whose fingertip is used for the sync (None: M2, else M1, else
    the first method with a valid estimate)."""
    window: float | None = None
    sync_offset: float | None = None
    sync_search: float = 5.0
    sync_window: float = 20.0
    sync_method: str | None = None


@dataclass
class PositionSeries:
    """Time series behind the Setting-1 numbers (for plots): IMU times t (N,), reference
    (N, 5, 3) on those times (NaN where none), estimates and errors per method (NaN where
    not scored)."""
    t: np.ndarray
    reference: np.ndarray
    estimate: dict[str, np.ndarray]
    error: dict[str, np.ndarray]


@dataclass
class DistanceSeries:
    """Fingertip distance |p_T1 - p_T2| per method over the span of one annotation group."""
    kind: str
    pair: str
    target: float
    t: np.ndarray
    distance: dict[str, np.ndarray]
    intervals: list[tuple[float, float]]


@dataclass
class DistanceScore:
    """Eq. (32) statistics for one experiment kind and contact-point pair, pooled over the
    session's intervals of that kind (``trials`` holds the per-interval statistics)."""
    kind: str
    pair: str
    point_a: str
    point_b: str
    target: float
    stats: dict[str, ErrorStats]
    trials: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {'experiment': self.kind, 'pair': self.pair, 'point_a': self.point_a,
                'point_b': self.point_b, 'target_m': self.target,
                'methods': {m: s.to_dict() for m, s in self.stats.items()},
                'trials': [{'t_start': tr['t_start'], 't_end': tr['t_end'],
                            'methods': {m: s.to_dict() for m, s in tr['stats'].items()}}
                           for tr in self.trials]}


@dataclass
class WindowScores:
    """RMSE per window (Eq. (31) over each window) and finger, per method."""
    window: float
    starts: np.ndarray
    ends: np.ndarray
    rmse: dict[str, np.ndarray]      # method -> (K, 5), m
    n: dict[str, np.ndarray]         # method -> (K, 5)

    def to_dict(self, fingers: Sequence[str]) -> dict[str, Any]:
        idx = [FINGERS.index(f) for f in fingers]
        return {'window_s': self.window, 'starts_s': self.starts.tolist(),
                'ends_s': self.ends.tolist(),
                'rmse_m': {m: {FINGERS[i]: _json_list(r[:, i]) for i in idx}
                           for m, r in self.rmse.items()},
                'n': {m: {FINGERS[i]: c[:, i].tolist() for i in idx}
                      for m, c in self.n.items()}}


def _json_list(a: np.ndarray) -> list:
    return [None if not np.isfinite(v) else float(v) for v in a]


@dataclass
class SessionEvaluation:
    """Everything evaluated for one session.

    positions[method][finger]: Setting-1 statistics against ``reference`` ('optical' or
    'truth', None when the session has neither); ``fingers``: the fingers with a reference;
    ``focus``: the fingers the report tables show (the finger an experiment ID such as
    'A-F2' names, else all); distances: Setting-2 statistics; messages: one line per
    problem that left a finger, method or annotation unscored.
    """
    source: str
    name: str
    experiment: str
    methods: list[str]
    scoring_start: float
    reference: str | None = None
    sync: SyncResult | None = None
    wrist: WristFit | None = None
    positions: dict[str, dict[str, ErrorStats]] = field(default_factory=dict)
    fingers: list[str] = field(default_factory=list)
    focus: list[str] = field(default_factory=list)
    distances: list[DistanceScore] = field(default_factory=list)
    windows: WindowScores | None = None
    messages: list[str] = field(default_factory=list)
    series: PositionSeries | None = None
    distance_series: list[DistanceSeries] = field(default_factory=list)

    @property
    def evaluated(self) -> bool:
        """True when at least one figure could be computed."""
        return (any(s.ok for per in self.positions.values() for s in per.values())
                or any(s.ok for d in self.distances for s in d.stats.values()))

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            'input': self.source, 'name': self.name, 'experiment': self.experiment,
            'methods': list(self.methods), 'scoring_start_s': self.scoring_start,
            'reference': self.reference,
            'sync': None if self.sync is None else self.sync.to_dict(),
            'wrist_centre_m': None if self.wrist is None else self.wrist.centre.tolist(),
            'wrist_fit_rms_m': None if self.wrist is None else self.wrist.rms_residual,
            'fingers': list(self.fingers), 'focus': list(self.focus),
            'positions': [{'finger': f, 'method': m, **self.positions[m][f].to_dict()}
                          for f in self.fingers for m in self.methods
                          if f in self.positions.get(m, {})],
            'distances': [ds.to_dict() for ds in self.distances],
            'windows': None if self.windows is None else self.windows.to_dict(self.fingers),
            'messages': list(self.messages),
        }
        return d


def normalise_methods(names: Sequence[str]) -> list[str]:
    """Canonical method names as the pipeline knows them; ValueError for unknown ones.

    Uses the pipeline's own method table, so methods added there (e.g. M3) are accepted
    without a change here."""
    from ..core.pipeline import method_spec
    out: list[str] = []
    for n in names:
        name = method_spec(n.strip()).name
        if name not in out:
            out.append(name)
    if not out:
        raise ValueError('no methods given')
    return out


def experiment_finger(experiment: str) -> str | None:
    """The finger a Setting-1 experiment ID names ('AF-F3' -> 'F3'), else None."""
    m = _FINGER_IN_ID.search(experiment or '')
    return m.group(1) if m else None


def _scoring_start(session: Session, results: Mapping[str, Any]) -> tuple[float, str]:
    t = session.imu.t
    if session.initial_pose is not None:
        return float(session.initial_pose[1]), 'initial pose of the session'
    ks = [int(np.argmax(r.aligned)) for r in results.values()
          if len(r.aligned) and not r.aligned[0] and r.aligned.any()]
    if ks:
        return float(t[min(ks)]), 'detected initial pose'
    return -np.inf, 'none'


def _missing_segments(session: Session) -> dict[str, list[str]]:
    """Fingers whose chain has a segment without any sample -> the missing segments."""
    have = session.imu.present.any(axis=0)
    out = {}
    for f in FINGERS:
        chain = ('forearm', 'hand') + FINGER_SEGMENTS[f]
        miss = [s for s in chain if not have[SEG_INDEX[s]]]
        if miss:
            out[f] = miss
    return out


def evaluate_session(session: Session, methods: Sequence[str] = DEFAULT_METHODS,
                     model: HandModel | None = None, options: EvalOptions | None = None,
                     runner: Callable[..., Mapping[str, Any]] | None = None,
                     source: str = '') -> SessionEvaluation:
    """Run the pipeline on ``session`` and score every method.

    model: hand model (default: from ``session.subject``; SubjectError when it is wrong);
    runner: ``run_batch``-compatible callable ``(imu, model, methods=..., ipa_window=...)``
    returning {method: TrackResult} (default: :func:`handtrack_ros.core.pipeline.run_batch`).
    Raises EvaluationError when the session has nothing to score against.
    """
    methods = normalise_methods(methods)
    if session.optical is None and session.truth is None and not session.annotations:
        raise EvaluationError('nothing to score: the session has no optical reference, no '
                              'ground truth and no annotations')
    if model is None:
        if not session.subject:
            raise SubjectError('the session carries no subject: give the subject YAML '
                               '(--subject)')
        model = subject_from_dict(session.subject, where='session subject')
    if runner is None:
        from ..core.pipeline import run_batch as runner
    results = runner(session.imu, model, methods=tuple(methods),
                     ipa_window=session.initial_pose)
    return evaluate_results(session, results, model, methods, options, source)


def evaluate_results(session: Session, results: Mapping[str, Any], model: HandModel,
                     methods: Sequence[str] | None = None,
                     options: EvalOptions | None = None,
                     source: str = '') -> SessionEvaluation:
    """Score given pipeline results ({method: TrackResult}) of ``session``."""
    opts = options or EvalOptions()
    methods = list(methods or results.keys())
    meta = session.meta or {}
    experiment = str(meta.get('experiment', '') or '')
    name = str(meta.get('name', '') or (Path(source).stem if source else 'session'))
    t0, how = _scoring_start(session, results)
    ev = SessionEvaluation(source=source, name=name, experiment=experiment,
                           methods=methods, scoring_start=t0)
    if how == 'none':
        ev.messages.append('initial pose unknown: every sample is scored')
    for f, segs in _missing_segments(session).items():
        ev.messages.append(f'{f}: no data from segment(s) {", ".join(segs)}; '
                           f'{f} cannot be estimated')
    if session.optical is not None or session.truth is not None:
        try:
            _score_positions(ev, session, results, opts)
        except EvaluationError as exc:
            # optical geometry or time sync unusable: positions are not scored, the
            # annotations may still be
            ev.messages.append(f'position reference unusable: {exc}')
    if session.annotations:
        _score_distances(ev, session, results, model)
    return ev


# ---------------------------------------------------------------- Setting 1

def _estimates(results: Mapping[str, Any], methods: Sequence[str]) -> dict[str, np.ndarray]:
    out = {}
    for m in methods:
        r = results[m]
        tips = np.array(r.fingertips, dtype=float)
        tips[~np.asarray(r.valid, dtype=bool)] = np.nan
        out[m] = tips
    return out


def _pick_sync(ev: SessionEvaluation, est: dict[str, np.ndarray], opt_t: np.ndarray,
               opt_tips: np.ndarray, opts: EvalOptions,
               scored: np.ndarray) -> tuple[int, str]:
    """Finger (index into F1-F3) and method for the time sync."""
    named = experiment_finger(ev.experiment)
    if named in OPTICAL_FINGERS:
        f = OPTICAL_FINGERS.index(named)
    else:
        # the finger whose marker moves most at the start (the characteristic motion)
        span = opt_t <= opt_t[0] + opts.sync_window + 2 * opts.sync_search
        var = []
        for i in range(3):
            v = tip_speed(opt_t, opt_tips[:, i], opt_t[span], 0.05)
            v = v[np.isfinite(v)]
            var.append(float(np.var(v)) if v.size > 1 else -1.0)
        f = int(np.argmax(var))
    order = ([opts.sync_method] if opts.sync_method else []) + ['M2', 'M1'] + list(est)
    for m in order:
        if m in est and np.isfinite(est[m][scored, f]).all(axis=-1).sum() >= 10:
            return f, m
    raise EvaluationError(f'time sync: no method has a valid {OPTICAL_FINGERS[f]} estimate')


def _score_positions(ev: SessionEvaluation, session: Session, results: Mapping[str, Any],
                     opts: EvalOptions) -> None:
    t = session.imu.t
    n = len(t)
    scored = t > ev.scoring_start
    est = _estimates(results, ev.methods)
    ref = np.full((n, len(FINGERS), 3), np.nan)
    if session.optical is not None:
        ev.reference = 'optical'
        opt = optical_to_wcs(session.optical)
        ev.wrist = opt.wrist
        if opts.sync_offset is not None:
            ev.sync = SyncResult(float(opts.sync_offset), np.nan, '', '', estimated=False)
        else:
            f, m = _pick_sync(ev, est, opt.t, opt.tips, opts, scored)
            start = t[scored][0] if scored.any() else t[0]
            off, corr, lim = estimate_offset(t, est[m][:, f], opt.t, opt.tips[:, f], start,
                                             opts.sync_window, opts.sync_search)
            ev.sync = SyncResult(off, corr, OPTICAL_FINGERS[f], m, True, lim)
            if lim:
                ev.messages.append(f'time sync: the offset {off:+.3f} s lies at the edge of '
                                   f'the search range ±{opts.sync_search:g} s')
            if not corr >= SYNC_MIN_CORRELATION:
                ev.messages.append(f'time sync uncertain: speed correlation {corr:.2f} at '
                                   f'{off:+.3f} s (check --sync-search or give --sync-offset)')
        ref[:, :3] = resample(opt.t + ev.sync.offset, opt.tips, t)
    else:
        ev.reference = 'truth'
        tips = np.asarray(session.truth.fingertips, dtype=float)
        if tips.shape != (n, len(FINGERS), 3):
            raise EvaluationError(f'truth fingertips: expected shape ({n}, 5, 3), '
                                  f'got {tips.shape}')
        ref[:] = tips
    ref_ok = np.isfinite(ref).all(axis=-1) & scored[:, None]
    ref[~ref_ok] = np.nan
    ev.fingers = [f for i, f in enumerate(FINGERS) if ref_ok[:, i].any()]
    if not ev.fingers:
        ev.messages.append('no reference sample after the initial pose')
    named = experiment_finger(ev.experiment)
    ev.focus = [named] if named in ev.fingers else list(ev.fingers)
    errors = {}
    for m in ev.methods:
        e = np.linalg.norm(est[m] - ref, axis=-1)              # Eq. (30), NaN if unscored
        errors[m] = e
        ev.positions[m] = {}
        for f in ev.fingers:
            i = FINGERS.index(f)
            st = ErrorStats.from_errors(e[:, i], int(ref_ok[:, i].sum()))
            ev.positions[m][f] = st
            if not st.ok:
                ev.messages.append(f'{m}: no valid {f} estimate where the reference is valid')
    ev.series = PositionSeries(t, ref, est, errors)
    if opts.window:
        start = ev.scoring_start if np.isfinite(ev.scoring_start) else float(t[0])
        rm, cn = {}, {}
        starts = ends = np.zeros(0)
        for m in ev.methods:
            starts, ends, rm[m], cn[m] = window_rmse(t, errors[m], start, opts.window)
        ev.windows = WindowScores(float(opts.window), starts, ends, rm, cn)


# ---------------------------------------------------------------- Setting 2

def _contact_distance(kin: Kinematics, poses: np.ndarray, ia: tuple[int, int],
                      ib: tuple[int, int], chunk: int = 20000) -> np.ndarray:
    """|p_a - p_b| (N,) of two contact points from segment poses (N, 17, 8), in chunks
    so that long sessions do not hold all 25 contact points of every sample at once."""
    out = np.empty(len(poses))
    for s in range(0, len(poses), chunk):
        c = kin.contacts(poses[s:s + chunk])
        out[s:s + chunk] = np.linalg.norm(c[:, ia[0], ia[1]] - c[:, ib[0], ib[1]], axis=-1)
    return out


def _score_distances(ev: SessionEvaluation, session: Session, results: Mapping[str, Any],
                     model: HandModel) -> None:
    t = session.imu.t
    kin = Kinematics(model)
    groups: dict[tuple[str, str, str, str, float], list] = {}
    for an in session.annotations:
        try:
            ia = contact_index(an.point_a)
            ib = contact_index(an.point_b)
        except ValueError:
            ev.messages.append(f'annotation {an.kind}: unknown contact point '
                               f'{an.point_a!r} or {an.point_b!r} (e.g. F1.tipb)')
            continue
        sel = np.flatnonzero((t >= an.t_start) & (t <= an.t_end) & (t > ev.scoring_start))
        if len(sel) == 0:
            ev.messages.append(f'annotation {an.kind} {an.point_a}-{an.point_b} '
                               f'[{an.t_start:g}, {an.t_end:g}] s: no sample after the '
                               'initial pose')
            continue
        key = (an.kind, an.point_a, an.point_b, float(an.distance))
        groups.setdefault(key, []).append((an, sel, ia, ib))
    for (kind, pa, pb, d), items in groups.items():
        pair = f'{pa.split(".")[0]}-{pb.split(".")[0]}'
        idx = np.unique(np.concatenate([sel for _, sel, _, _ in items]))
        lo, hi = int(idx[0]), int(idx[-1]) + 1
        ia, ib = items[0][2], items[0][3]
        span_t = t[lo:hi]
        dist: dict[str, np.ndarray] = {}
        for m in ev.methods:
            dist[m] = _contact_distance(kin, np.asarray(results[m].poses)[lo:hi], ia, ib)
        err = {m: np.abs(v - d) for m, v in dist.items()}             # Eq. (32)
        stats = {m: ErrorStats.from_errors(e[idx - lo]) for m, e in err.items()}
        trials = [{'t_start': an.t_start, 't_end': an.t_end,
                   'stats': {m: ErrorStats.from_errors(e[sel - lo]) for m, e in err.items()}}
                  for an, sel, _, _ in items]
        ev.distances.append(DistanceScore(kind, pair, pa, pb, d, stats, trials))
        for m, st in stats.items():
            if not st.ok:
                ev.messages.append(f'{m}: no valid contact points for {kind} {pair}')
        ev.distance_series.append(DistanceSeries(kind, pair, d, span_t, dist,
                                                 [(an.t_start, an.t_end)
                                                  for an, _, _, _ in items]))
