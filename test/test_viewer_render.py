"""What the page renders, in a real headless browser (Debian's chromium, playwright): the
page is the viewer's (:class:`ViewerPage`, no ROS), fed by the test at 30 Hz.

* a still hand whose status text (the sample's age) changes at every refresh: the page
  renders no 3D frame but viser's 1 Hz idle heartbeat;
* the hand moving: the page renders again, at most ``max_fps`` frames a second (the cap),
  whereas viser alone renders at the display rate while the scene changes;
* the render budget: frames made dear (a 30 ms busy wait in the first WebGL draw call of
  each) are rendered at most about budget / cost a second, far below the cap, and at the
  cap again once the budget is lifted;
* the render scale: a page opened without ``?fixedDpr=`` reloads itself with it and draws
  the 3D view at that fraction of the screen's pixels.

Frames are counted in the page: animation frames in which WebGL drew (the benchmark's
counter, handtrack_ros/tools/bench_view.py).
"""
from __future__ import annotations

import time

import numpy as np
import pytest

playwright_api = pytest.importorskip('playwright.sync_api')
pytest.importorskip('viser')

from handtrack_ros.core.model import DOF_NAMES, load_subject  # noqa: E402
from handtrack_ros.tools.bench_view import FRAME_COUNTER_JS  # noqa: E402
from handtrack_ros.view.scene import ViewerPage, ViewFrame  # noqa: E402
from viewer_browser import ensure_chromium, free_port  # noqa: E402

CAP = 5.0                   # fps: well below what software WebGL renders uncapped here
FLEX = np.array([n.endswith('flexion') and n[0] == 'f' for n in DOF_NAMES])


def _feed(page: ViewerPage, seconds: float, moving: bool, t0: float) -> None:
    """30 Hz refreshes; the age changes at each; the fingers flex at 0.5 Hz if moving."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t = time.monotonic() - t0
        a = np.zeros(len(DOF_NAMES))
        if moving:
            a[FLEX] = 0.6 + 0.6 * np.sin(np.pi * t)
        page.show(ViewFrame(angles=a, valid=np.ones(5, bool), stamp=t,
                            age=0.005 + 0.01 * (t % 3), method='M2'))
        time.sleep(1 / 30)


def test_page_renders_nothing_while_still_and_at_most_the_cap_while_moving():
    chromium = ensure_chromium()
    page = ViewerPage(load_subject(), ('M2',), port=free_port(), max_fps=CAP)
    errors: list[str] = []
    try:
        with playwright_api.sync_playwright() as p:
            b = p.chromium.launch(executable_path=chromium, args=['--no-sandbox'])
            tab = b.new_page(viewport={'width': 800, 'height': 560})
            tab.on('console', lambda m: errors.append(m.text) if m.type == 'error' else None)
            tab.on('pageerror', lambda e: errors.append(str(e)))
            tab.add_init_script(FRAME_COUNTER_JS)
            t0 = time.monotonic()
            page.show(ViewFrame(angles=np.zeros(len(DOF_NAMES)), valid=np.ones(5, bool)))
            tab.goto(f'http://127.0.0.1:{page.port}/?fixedDpr=1')
            tab.wait_for_function('window.__handtrackFrameCap !== undefined', timeout=30000)
            assert tab.evaluate('window.__handtrackFrameCap.fps') == CAP
            _feed(page, 4.0, False, t0)           # settle: the first scene, the shaders

            def frames_per_s(seconds: float, moving: bool) -> float:
                f0, s0 = tab.evaluate('window.__benchFrames'), time.monotonic()
                _feed(page, seconds, moving, t0)
                return (tab.evaluate('window.__benchFrames') - f0) / (time.monotonic() - s0)

            still = frames_per_s(4.0, False)
            moving = frames_per_s(4.0, True)
            still_again = frames_per_s(4.0, False)
            b.close()
    finally:
        page.stop()
    assert errors == [], errors
    # still: viser's heartbeat (1 Hz) and the settle after the last move only
    assert still <= 1.6, f'{still:.1f} frames/s rendered while the hand is still'
    assert still_again <= 1.6 + 1.0 / 4.0 * CAP, still_again
    assert 0.4 * CAP <= moving <= 1.2 * CAP, f'{moving:.1f} frames/s with a {CAP} fps cap'


# test only: each rendered frame's first WebGL draw call busy-waits SLOW_MS (the frame is
# dear, as software WebGL on a slow or loaded PC makes it)
SLOW_MS = 30.0
SLOW_FRAMES_JS = """(() => {
  let last = -1e9;
  for (const C of [window.WebGL2RenderingContext, window.WebGLRenderingContext]) {
    if (!C) continue;
    for (const f of ['drawElements', 'drawArrays']) {
      const orig = C.prototype[f];
      C.prototype[f] = function (...a) {
        const now = performance.now();
        if (now - last > 10) { while (performance.now() - now < %SLOW%) {} }
        last = performance.now();
        return orig.apply(this, a);
      };
    }
  }
})();""".replace('%SLOW%', repr(SLOW_MS))


def _open(p, page: ViewerPage, errors: list[str], init: tuple[str, ...], query: str):
    b = p.chromium.launch(executable_path=ensure_chromium(), args=['--no-sandbox'])
    tab = b.new_page(viewport={'width': 800, 'height': 560})
    tab.on('console', lambda m: errors.append(m.text) if m.type == 'error' else None)
    tab.on('pageerror', lambda e: errors.append(str(e)))
    for js in init:
        tab.add_init_script(js)
    tab.goto(f'http://127.0.0.1:{page.port}/{query}')
    tab.wait_for_function('window.__handtrackFrameCap !== undefined', timeout=30000)
    return b, tab


def test_render_budget_lowers_the_frame_rate_when_frames_are_dear():
    cap, budget = 10.0, 0.1
    page = ViewerPage(load_subject(), ('M2',), port=free_port(), max_fps=cap,
                      render_budget=budget)
    errors: list[str] = []
    try:
        with playwright_api.sync_playwright() as p:
            b, tab = _open(p, page, errors, (SLOW_FRAMES_JS, FRAME_COUNTER_JS),
                           '?fixedDpr=1')
            t0 = time.monotonic()
            _feed(page, 4.0, True, t0)            # settle: the first scene, the shaders

            def frames_per_s(seconds: float) -> float:
                f0, s0 = tab.evaluate('window.__benchFrames'), time.monotonic()
                _feed(page, seconds, True, t0)
                return (tab.evaluate('window.__benchFrames') - f0) / (time.monotonic() - s0)

            budgeted = frames_per_s(5.0)
            cost = tab.evaluate('window.__handtrackFrameCap.cost')
            tab.evaluate('window.__handtrackFrameCap.budget = 0')
            _feed(page, 1.5, True, t0)
            free = frames_per_s(4.0)
            b.close()
    finally:
        page.stop()
    assert errors == [], errors
    assert cost >= SLOW_MS, f'the page measured {cost:.1f} ms per frame'
    # at most budget / cost frames a second (and at least viser's 1 s floor)
    assert budgeted <= 1.3 * max(1.0, budget * 1000.0 / cost) + 0.2, (budgeted, cost)
    assert budgeted <= 0.45 * cap, budgeted
    assert free >= 1.5 * budgeted, (free, budgeted)      # the budget, not the cap, held it


def test_render_scale_reloads_the_page_at_a_lower_pixel_ratio():
    page = ViewerPage(load_subject(), ('M2',), port=free_port(), max_fps=CAP,
                      render_scale=0.5)
    errors: list[str] = []
    try:
        page.show(ViewFrame(angles=np.zeros(len(DOF_NAMES)), valid=np.ones(5, bool)))
        with playwright_api.sync_playwright() as p:
            b, tab = _open(p, page, errors, (), '')
            url = tab.url
            view = """[...document.querySelectorAll('canvas')].filter(
                e => e.clientWidth > 100 && e.width > 0)[0]"""
            tab.wait_for_function(f'{view} !== undefined', timeout=30000)
            size = tab.evaluate(f"""() => {{ const c = {view};
                return [c.width, c.clientWidth, c.height, c.clientHeight]; }}""")
            b.close()
    finally:
        page.stop()
    assert errors == [], errors
    assert 'fixedDpr=0.5' in url, url
    w, cw, h, ch = size
    assert abs(w - 0.5 * cw) <= 2 and abs(h - 0.5 * ch) <= 2, size


# test only, run before the page's scripts (so before the cap is installed): requests that
# many animation frames from the browser itself and keeps their ids, as the page's
# components do before the cap exists (viser's panel keeps such an id and cancels it at
# its next resize, after the cap is in place)
STALE_IDS = 3000
STALE_JS = """(() => {
  window.__staleFrameIds = [];
  for (let i = 0; i < %N%; i++) window.__staleFrameIds.push(requestAnimationFrame(() => {}));
})();""".replace('%N%', str(STALE_IDS))


def test_cancelling_a_frame_requested_before_the_cap_leaves_the_render_loop_running():
    """A frame id that the browser gave out before the cap was installed, cancelled after
    (the panel's resize observer does that): the cap must leave its own pending callbacks
    alone. Its ids used to count from 1 like the browser's, so such a cancel could drop the
    3D render loop's pending frame, and the page then stopped for good (no frame, no
    message applied: the replay test stuck at one sample)."""
    page = ViewerPage(load_subject(), ('M2',), port=free_port(), max_fps=10.0,
                      render_budget=0.25)
    errors: list[str] = []
    try:
        with playwright_api.sync_playwright() as p:
            b, tab = _open(p, page, errors, (STALE_JS, FRAME_COUNTER_JS), '?fixedDpr=1')
            t0 = time.monotonic()
            _feed(page, 3.0, True, t0)            # settle: the first scene, the shaders
            stale = tab.evaluate('window.__staleFrameIds')
            hit = tab.evaluate("""(ids) => { const st = window.__handtrackFrameCap;
                const pend = [...st.pending.keys()];
                ids.forEach((id) => cancelAnimationFrame(id));
                return pend.filter((id) => ids.includes(id)).length; }""", stale)
            f0 = tab.evaluate('window.__benchFrames')
            _feed(page, 4.0, True, t0)
            frames = tab.evaluate('window.__benchFrames') - f0
            b.close()
    finally:
        page.stop()
    assert errors == [], errors
    assert len(set(stale)) == STALE_IDS, 'the browser gave out repeated frame ids'
    assert frames >= 3, (f'{frames} frames in 4 s after the cancels of stale ids '
                         f'({hit} pending callbacks had one of those ids)')
