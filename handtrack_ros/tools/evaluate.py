"""handtrack-evaluate: re-run the paper's evaluation (Section 3) on recorded sessions.

    handtrack-evaluate SESSION... [--methods B,M1,M2,M3] [--subject YAML] [--plots DIR]
                       [--json PATH] [--csv PATH] [--window S]

SESSION is a rosbag2 session (read by ``handtrack_ros.io.bag.read_session``) or a ``.npz``
session file. Every input is evaluated on its own: a bad input gets one line on stderr and
the others are still reported. The exit code is 0 when at least one input was evaluated,
1 when none was (or a requested output could not be written), 2 for a usage error.
See docs/evaluation.md, for the scoring rules and the output format.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from ..core.model import SubjectError, load_subject
from ..core.session import SessionError
from ..evaluation.errors import EvaluationError
from ..evaluation.progress import Progress
from ..evaluation.report import format_report, report_dict, write_csv, write_json
from ..evaluation.scoring import (DEFAULT_METHODS, EvalOptions, SessionEvaluation,
                                  evaluate_session, normalise_methods)
from ..evaluation.sessionfile import bag_errors, load_session

PROG = 'handtrack-evaluate'


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG, description="Evaluate recorded sessions as in the paper's Section 3: "
        'fingertip position error against an optical reference or ground truth (Setting 1) '
        'and fingertip distance error on annotated intervals (Setting 2).')
    p.add_argument('inputs', nargs='+', metavar='SESSION',
                   help='rosbag2 session (directory, .mcap or .db3) or .npz session file')
    p.add_argument('--methods', default=','.join(DEFAULT_METHODS),
                   help='comma-separated methods to evaluate (default: %(default)s)')
    p.add_argument('--subject', metavar='YAML',
                   help='subject YAML: the hand model to evaluate with (needed for raw-only '
                   'bags; overrides the subject stored in a session)')
    p.add_argument('--plots', metavar='DIR', help='write PNG figures into DIR')
    p.add_argument('--json', metavar='PATH', help='write the machine-readable report (JSON)')
    p.add_argument('--csv', metavar='PATH', help='write the table rows as CSV')
    p.add_argument('--window', type=float, metavar='S',
                   help='also report the RMSE per window of S seconds (long sessions)')
    p.add_argument('--sync-offset', type=float, metavar='S',
                   help='known optical clock offset t_imu = t_opt + S (skips estimation)')
    p.add_argument('--sync-search', type=float, default=5.0, metavar='S',
                   help='search the clock offset within ±S seconds (default: %(default)s)')
    p.add_argument('--sync-window', type=float, default=20.0, metavar='S',
                   help='seconds of IMU data after the initial pose used for the time '
                   'sync (default: %(default)s)')
    p.add_argument('--sync-method', metavar='M',
                   help='method whose fingertip is used for the time sync (default: M2)')
    p.add_argument('--all-fingers', action='store_true',
                   help='list every scored finger in the tables, not only the finger an '
                   'experiment ID such as A-F2 names')
    p.add_argument('--no-progress', action='store_true',
                   help='no progress bar (it is shown only when stderr is a terminal)')
    return p


def _say(msg: str) -> None:
    print(f'{PROG}: {msg}', file=sys.stderr)


def _evaluate_one(src: str, methods, model, subject_error: str | None, opts: EvalOptions,
                  progress: Progress, read_errors) -> tuple[SessionEvaluation | None, str]:
    """One input: (evaluation, '') or (None, one-line reason)."""
    if subject_error:
        return None, subject_error
    name = Path(src).name
    try:
        progress.show(f'{name}: reading')
        session = load_session(src, None if model is None else model.to_dict())
        progress.advance(f'{name}: tracking and scoring')
        ev = evaluate_session(session, methods, model, opts, source=src)
    except read_errors as exc:
        text = ' '.join(str(exc).split()) or type(exc).__name__
        # bag errors start with the path already: say it once
        return None, text[len(src) + 2:] if text.startswith(f'{src}: ') else text
    return ev, ''


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        methods = normalise_methods([m for m in args.methods.split(',') if m.strip()])
        if args.sync_method:
            args.sync_method = normalise_methods([args.sync_method])[0]
    except ValueError as exc:
        parser.error(str(exc))
    if args.window is not None and not args.window > 0:
        parser.error('--window must be a positive number of seconds')
    if not args.sync_search > 0 or not args.sync_window > 0:
        parser.error('--sync-search and --sync-window must be positive')
    opts = EvalOptions(window=args.window, sync_offset=args.sync_offset,
                       sync_search=args.sync_search, sync_window=args.sync_window,
                       sync_method=args.sync_method)

    model = None
    subject_error = None
    if args.subject:
        try:
            model = load_subject(args.subject)
        except SubjectError as exc:
            subject_error = f'subject: {exc}'
    read_errors = (SessionError, SubjectError, EvaluationError, OSError) + bag_errors()

    progress = Progress(2 * len(args.inputs) + (1 if args.plots else 0),
                        enabled=not args.no_progress and sys.stderr.isatty())
    evals: list[SessionEvaluation] = []
    failed: list[tuple[str, str]] = []
    for k, src in enumerate(args.inputs):
        ev, msg = _evaluate_one(src, methods, model, subject_error, opts, progress,
                                read_errors)
        progress.done_steps = 2 * (k + 1)
        if ev is not None and not ev.evaluated:
            ev, msg = None, ('nothing could be scored ('
                             + '; '.join(ev.messages or ['no samples']) + ')')
        if ev is None:
            failed.append((src, msg))
            progress.close()
            _say(f'{src}: {msg}')
        else:
            evals.append(ev)
    rc = 0 if evals else 1
    written: list[str] = []
    if args.plots and evals:
        from ..evaluation.plots import PlotsUnavailable, write_plots
        progress.show('plots')
        try:
            paths = write_plots(evals, methods, args.plots)
            written.append(f'{len(paths)} plot(s) in {args.plots}')
        except PlotsUnavailable as exc:     # matplotlib missing: plots are optional
            progress.close()
            _say(f'no plots: {exc}')
        except OSError as exc:
            progress.close()
            _say(f'plots: {exc}')
            rc = 1
        progress.advance('')
    progress.close()
    for flag, write in ((args.json, lambda p: write_json(p, report_dict(evals, methods,
                                                                        failed))),
                        (args.csv, lambda p: write_csv(p, evals, methods))):
        if flag:
            try:
                write(flag)
                written.append(str(flag))
            except OSError as exc:
                _say(f'cannot write {flag}: {exc.strerror or exc}')
                rc = 1
    sys.stdout.write(format_report(evals, methods, failed, all_fingers=args.all_fingers))
    if written:
        print('written: ' + ', '.join(written))
    return rc


if __name__ == '__main__':
    sys.exit(main())
