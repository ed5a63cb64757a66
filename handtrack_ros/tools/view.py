"""handtrack-view: replay a session bag in the clinician's view (a local web page).

The bag is read with :func:`handtrack_ros.io.bag.read_session` and run through the offline
pipeline once (:func:`handtrack_ros.core.pipeline.run_batch`, every method), so that the
page can switch the method while playing, as the live chain's solver does. The page is the
one of the live node ``hand_viewer`` (:mod:`handtrack_ros.view.scene`) plus play/pause, the
speed and a time slider; it refreshes at ``--frame-rate`` whatever the session's rate.
Where the bag has a reference, it is drawn beside the estimate as green fingertips: the
simulator's truth (``truth/fingertips``), or the optical markers of F1-F3 put into the WCS
(Eqs. (28)-(29)) and onto the IMU clock (Section 3.1.2). Strip presence and the sample
rate come from the recording itself; the alignment state is the method's initial pose.
No ROS needed::

    handtrack-view session_bag --port 8080 --speed 1.0
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
import signal
import sys
import threading
import time

import numpy as np

from ..core.model import FINGER_SEGMENTS, FINGERS, HandModel, load_subject, SEG_INDEX, \
    subject_from_dict, SubjectError
from ..core.pipeline import METHODS, run_batch, TrackResult
from ..core.session import Session
from ..view.scene import RENDER_BUDGET, RENDER_SCALE, ViewerPage, ViewFrame

__all__ = ['Reference', 'SessionPlayer', 'reference_of', 'strip_states', 'main']

SPEEDS = ('0.25', '0.5', '1', '2', '4')


class ViewError(RuntimeError):
    """A bag that cannot be viewed (unreadable, no subject)."""


@dataclass
class Reference:
    """Reference fingertips on the session's clock: (N, 5, 3) in the WCS, NaN where none."""
    tips: np.ndarray
    label: str


def reference_of(session: Session, results: dict[str, TrackResult]) -> Reference | None:
    """The truth, else the optical reference (F1-F3) synchronised to the IMU clock."""
    n = len(session.imu.t)
    if session.truth is not None:
        return Reference(np.asarray(session.truth.fingertips, dtype=float), 'truth')
    if session.optical is None:
        return None
    from ..evaluation.errors import EvaluationError
    from ..evaluation.optical import optical_to_wcs, resample
    from ..evaluation.timesync import estimate_offset
    try:
        opt = optical_to_wcs(session.optical)
    except EvaluationError as exc:
        print(f'handtrack-view: optical reference not shown: {exc}', file=sys.stderr)
        return None
    t = session.imu.t
    est = next((results[m] for m in ('M2', 'M1', 'B') if m in results), None)
    offset, how = 0.0, 'clocks taken as equal'
    if est is not None:
        try:
            offset, _, _ = estimate_offset(t, est.fingertips[:, 1], opt.t, opt.tips[:, 1],
                                           float(t[0]))
            how = f'clock offset {offset:+.3f} s from F2'
        except EvaluationError as exc:
            how = f'clocks taken as equal ({exc})'
    tips = np.full((n, len(FINGERS), 3), np.nan)
    tips[:, :3] = resample(opt.t + offset, opt.tips, t)
    return Reference(tips, f'optical markers F1-F3, {how}')


def strip_states(present: np.ndarray) -> dict[str, str]:
    """Strip -> present / partial / absent from one sample's (17,) presence."""
    out = {'forearm': 'present' if present[SEG_INDEX['forearm']] else 'absent',
           'hand': 'present' if present[SEG_INDEX['hand']] else 'absent'}
    for f in FINGERS:
        k = int(sum(bool(present[SEG_INDEX[s]]) for s in FINGER_SEGMENTS[f]))
        out[f] = 'present' if k == 3 else 'partial' if k else 'absent'
    return out


class SessionPlayer:
    """The view of a whole session: play/pause, speed, time slider, method switch."""

    def __init__(self, session: Session, model: HandModel, methods=tuple(METHODS),
                 method: str = 'M2', host: str = '127.0.0.1', port: int = 8080,
                 frame_rate: float = 30.0, speed: float = 1.0, playing: bool = True,
                 title: str = 'handtrack_ros replay', loop: bool = True,
                 render_budget: float = RENDER_BUDGET,
                 render_scale: float = RENDER_SCALE) -> None:
        self.session = session
        self.t = np.asarray(session.imu.t, dtype=float)
        if len(self.t) == 0:
            raise ViewError('the session has no samples')
        self.results = run_batch(session.imu, model, methods=tuple(methods))
        self.reference = reference_of(session, self.results)
        self.method = method if method in self.results else tuple(self.results)[0]
        self.rate = float(session.imu.rate)
        self.frame_rate = float(frame_rate)
        self.speed = float(speed)
        self.playing = playing
        self.loop = loop
        self.pos = float(self.t[0])
        self.frames_drawn = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.page = ViewerPage(model, tuple(self.results), host=host, port=port, title=title,
                               on_method=self._set_method, on_align=None,
                               max_fps=self.frame_rate, render_budget=render_budget,
                               render_scale=render_scale)
        gui = self.page.server.gui
        self.play = gui.add_button('Pause' if playing else 'Play')
        self.speed_box = gui.add_dropdown('Speed', SPEEDS, initial_value=_speed_text(speed))
        self.slider = gui.add_slider('Time (s)', min=float(self.t[0]), max=float(self.t[-1]),
                                     step=max(1.0 / self.rate, 0.001),
                                     initial_value=float(self.t[0]))
        self._slider_sent = float(self.t[0])
        self.play.on_click(self._toggle)
        self.speed_box.on_update(self._speed)
        self.slider.on_update(self._seek)

    @property
    def port(self) -> int:
        return self.page.port

    # ---------------------------------------------------------------- controls
    def _set_method(self, method: str) -> str:
        with self._lock:
            if method not in self.results:
                return f'method {method}: not computed'
            self.method = method
        return f'method {method}'

    def _toggle(self, _event) -> None:
        with self._lock:
            self.playing = not self.playing
            if self.playing and self.pos >= self.t[-1]:
                self.pos = float(self.t[0])
                self.page.scene.forget()
        self.play.label = 'Pause' if self.playing else 'Play'

    def _speed(self, _event) -> None:
        with self._lock:
            self.speed = float(self.speed_box.value)

    def _seek(self, _event) -> None:
        v = float(self.slider.value)
        if abs(v - self._slider_sent) < 1e-9:      # our own update of the slider
            return
        with self._lock:
            if v < self.pos:
                self.page.scene.forget()
            self.pos = min(max(v, float(self.t[0])), float(self.t[-1]))

    # ---------------------------------------------------------------- playback
    def index(self, pos: float | None = None) -> int:
        """The sample shown at session time ``pos``: the newest one at or before it."""
        p = self.pos if pos is None else pos
        return int(np.clip(np.searchsorted(self.t, p, side='right') - 1, 0, len(self.t) - 1))

    def advance(self, dt: float) -> None:
        """Move the play head by ``dt`` seconds of wall time."""
        with self._lock:
            if not self.playing:
                return
            self.pos += dt * self.speed
            if self.pos > self.t[-1]:
                if self.loop:
                    self.pos = float(self.t[0])
                    self.page.scene.forget()
                else:
                    self.pos = float(self.t[-1])
                    self.playing = False
                    self.play.label = 'Play'

    def frame(self) -> ViewFrame:
        with self._lock:
            k = self.index()
            r = self.results[self.method]
            method = self.method
        aligned = bool(r.aligned[k])
        f = ViewFrame(angles=r.joint_angles[k], valid=np.asarray(r.valid[k], dtype=bool),
                      stamp=float(self.t[k]), method=method,
                      alignment=('aligned (initial pose found)' if aligned else
                                 'not aligned yet' if method != 'B' else 'not needed (B)'),
                      strips=strip_states(self.session.imu.present[k]), rate_hz=self.rate)
        if self.reference is not None:
            f.reference = self.reference.tips[k]
            f.reference_label = self.reference.label
        f.note = (f'**Replay:** t = {self.t[k] - self.t[0]:.2f} s of '
                  f'{self.t[-1] - self.t[0]:.2f} s, {"playing" if self.playing else "paused"}'
                  f' at {self.speed:g}x')
        return f

    def tick(self, dt: float) -> None:
        self.advance(dt)
        self.page.show(self.frame())
        self.frames_drawn += 1
        pos = float(self.t[self.index()])
        if abs(pos - self._slider_sent) > 0.5 / self.rate:
            self._slider_sent = pos
            self.slider.value = pos

    def run(self, duration: float | None = None) -> None:
        """Refresh at the frame rate until :meth:`stop` (or ``duration`` s)."""
        period = 1.0 / self.frame_rate
        start = last = time.monotonic()
        nxt = start
        while not self._stop.is_set():
            now = time.monotonic()
            self.tick(now - last)
            last = now
            if duration is not None and now - start >= duration:
                break
            nxt += period
            delay = nxt - time.monotonic()
            if delay < 0:                      # late: do not try to catch up
                nxt = time.monotonic()
                delay = 0.0
            self._stop.wait(delay)

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        self.page.stop()


def _speed_text(speed: float) -> str:
    for s in SPEEDS:
        if float(s) == speed:
            return s
    return '1'


def load(path: str, subject: str | None, namespace: str | None) -> tuple[Session, HandModel]:
    from ..io.bag import BagError, read_session
    try:
        session = read_session(path, subject=subject, namespace=namespace)
    except BagError as exc:
        raise ViewError(str(exc)) from None
    try:
        model = (subject_from_dict(session.subject) if session.subject and subject is None
                 else load_subject(subject))
    except SubjectError as exc:
        raise ViewError(f'subject: {exc}') from None
    return session, model


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='handtrack-view', description=__doc__.split('\n')[0])
    ap.add_argument('bag', help='session bag (folder with metadata.yaml, or its .mcap/.db3)')
    ap.add_argument('--subject', default=None,
                    help='subject YAML (needed when the bag has no session/subject)')
    ap.add_argument('--namespace', default=None, help='device namespace in the bag')
    ap.add_argument('--method', default='M2', choices=tuple(METHODS), help='first method shown')
    ap.add_argument('--port', type=int, default=8080)
    ap.add_argument('--host', default='127.0.0.1',
                    help='address to serve on (default: this computer only)')
    ap.add_argument('--frame-rate', type=float, default=30.0, help='view refresh, Hz')
    ap.add_argument('--render-budget', type=float, default=RENDER_BUDGET,
                    help='share of one core the page may spend drawing (default %(default)g; '
                    '0: no limit but --frame-rate)')
    ap.add_argument('--render-scale', type=float, default=RENDER_SCALE,
                    help="the 3D view's resolution, fraction of the screen's pixel ratio "
                    "(default %(default)g; 0: the browser's)")
    ap.add_argument('--speed', type=float, default=1.0, help='play speed (1: real time)')
    ap.add_argument('--paused', action='store_true', help='start paused')
    ap.add_argument('--once', action='store_true', help='stop at the end instead of looping')
    ap.add_argument('--duration', type=float, default=None,
                    help='serve for this many seconds, then exit (default: until Ctrl-C)')
    opt = ap.parse_args(argv)
    if not Path(opt.bag).exists():
        print(f'handtrack-view: {opt.bag}: no such file or folder', file=sys.stderr)
        return 2
    if not (0 < opt.frame_rate <= 120 and opt.speed > 0 and 0 <= opt.render_budget <= 1
            and 0 <= opt.render_scale <= 4):
        print('handtrack-view: --frame-rate must be in (0, 120], --speed > 0, '
              '--render-budget in [0, 1] and --render-scale in [0, 4]', file=sys.stderr)
        return 2
    try:
        session, model = load(opt.bag, opt.subject, opt.namespace)
        player = SessionPlayer(session, model, method=opt.method, host=opt.host,
                               port=opt.port, frame_rate=opt.frame_rate, speed=opt.speed,
                               playing=not opt.paused, loop=not opt.once,
                               render_budget=opt.render_budget,
                               render_scale=opt.render_scale,
                               title=f'handtrack_ros {Path(opt.bag).name}')
    except ViewError as exc:
        print(f'handtrack-view: {exc}', file=sys.stderr)
        return 1
    print(f'handtrack-view: {opt.bag}: {len(player.t)} samples at {player.rate:g} Hz, '
          f'reference: {player.reference.label if player.reference else "none"}; '
          f'open http://{"localhost" if opt.host == "127.0.0.1" else opt.host}:{player.port}'
          ' (Ctrl-C to stop)', flush=True)
    signal.signal(signal.SIGTERM, lambda *_: player.stop())
    try:
        player.run(opt.duration)
    except KeyboardInterrupt:
        pass
    finally:
        player.close()
    return 0


if __name__ == '__main__':
    sys.exit(main())
