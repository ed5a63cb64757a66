"""hand_viewer in a real headless browser (Debian's chromium driven by playwright).

The test process stands in for the chain in the namespace /vtest: it publishes the viewer's
copy of fingertips and joint_states (view/fingertips, view/joint_states, what hand_viewer
reads by default) and /diagnostics, serves start_alignment and is a 'hand_solver' with a
'method' parameter. hand_viewer runs as its own process; the page is opened in chromium and
checked on its screenshots (the 3D view without the panel) and its text:

* it loads with no console error and shows the newest sample's age, method and strips;
* open hand -> fist: the pixels that change are where the fingers are (blue / red in one of
  the two pictures), none on the palm or forearm;
* F2 flagged invalid (its joint_states set to an open finger, which must not be drawn):
  F2 turns grey where it was (frozen), the rest is unchanged;
* the alignment button calls the service; the method switch sets the solver's parameter.

Screenshots are kept in the test's tmp dir.
"""
from __future__ import annotations

import os
import threading

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
playwright_api = pytest.importorskip('playwright.sync_api')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import Pose, PoseArray  # noqa: E402
from rcl_interfaces.msg import SetParametersResult  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from driver_helpers import kill, spawn, wait_for  # noqa: E402
from handtrack_ros.core.model import DOF_NAMES, FINGERS  # noqa: E402
from handtrack_ros.nodes.runtime import output_qos  # noqa: E402
from handtrack_ros.nodes.viewer import _autogroup  # noqa: E402
from viewer_browser import (blue, changed, dilate, ensure_chromium, erode, free_port,  # noqa
                            green, grey, red, skin, stable_shot)

DOMAIN = 110
NS = '/vtest'
OPEN = np.zeros(len(DOF_NAMES))
FIST = np.array([1.3 if n[0] == 'f' and n.endswith('flexion') and not n.startswith('f1_cmc')
                 else 0.0 for n in DOF_NAMES])
ALIGN_REPLY = 'armed by the test'


class FakeChain:
    """The chain's side of the viewer's interface, spun in a thread."""

    def __init__(self) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN)
        self.node = rclpy.create_node('viewer_test_chain', namespace=NS, context=self.ctx)
        self.solver = rclpy.create_node('hand_solver', namespace=NS, context=self.ctx)
        self.solver.declare_parameter('method', 'M2')
        self.methods: list[str] = []
        self.solver.add_on_set_parameters_callback(self._on_params)
        self.align_calls = 0
        self.node.create_service(Trigger, 'start_alignment', self._on_align)
        q = output_qos()
        self.pub_tips = self.node.create_publisher(PoseArray, 'view/fingertips', q)
        self.pub_js = self.node.create_publisher(JointState, 'view/joint_states', q)
        self.pub_diag = self.node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.angles = OPEN.copy()
        self.valid = np.ones(len(FINGERS), bool)
        self.lock = threading.Lock()
        self.node.create_timer(0.02, self._publish)
        self.node.create_timer(0.5, self._diag)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.ex.add_node(self.solver)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.ctx.ok():
            try:
                self.ex.spin_once(timeout_sec=0.05)
            except Exception:       # the context is shut down by close()
                if self.ctx.ok():
                    raise

    def _on_params(self, params) -> SetParametersResult:
        for p in params:
            if p.name == 'method':
                self.methods.append(p.value)
        return SetParametersResult(successful=True)

    def _on_align(self, request, response):
        self.align_calls += 1
        response.success = True
        response.message = ALIGN_REPLY
        return response

    def set(self, angles: np.ndarray, valid: np.ndarray) -> None:
        with self.lock:
            self.angles = np.asarray(angles, dtype=float).copy()
            self.valid = np.asarray(valid, dtype=bool).copy()

    def _publish(self) -> None:
        with self.lock:
            angles, valid = self.angles.copy(), self.valid.copy()
        stamp = self.node.get_clock().now().to_msg()
        tips = PoseArray()
        tips.header.stamp = stamp
        tips.header.frame_id = 'wcs'
        for ok in valid:
            p = Pose()
            if ok:
                p.position.x, p.position.y, p.position.z = 0.0, 0.1, 0.0
                p.orientation.w = 1.0
            else:
                p.position.x = p.position.y = p.position.z = float('nan')
                p.orientation.w = 0.0
            tips.poses.append(p)
        js = JointState()
        js.header.stamp = stamp
        js.name = list(DOF_NAMES)
        js.position = [float(v) for v in angles]
        self.pub_tips.publish(tips)
        self.pub_js.publish(js)

    def _diag(self) -> None:
        def status(name, values):
            return DiagnosticStatus(name=name, values=[KeyValue(key=k, value=v)
                                                       for k, v in values.items()])
        strips = {s: 'present' for s in ('forearm', 'hand') + FINGERS}
        strips['F4'] = 'absent'
        arr = DiagnosticArray(status=[
            status('imu_driver: serial link', {'frame_rate_hz': '99.50'}),
            status('imu_driver: sensor strips', strips),
            status('segment_fusion: state', {'state': 'tracking'}),
            status('hand_solver: tracking', {'method': 'M2', 'aligned': 'true'})])
        arr.header.stamp = self.node.get_clock().now().to_msg()
        self.pub_diag.publish(arr)

    def close(self) -> None:
        self.ctx.try_shutdown()
        self.thread.join(5.0)
        self.node.destroy_node()
        self.solver.destroy_node()


@pytest.fixture(scope='session')
def chromium() -> str:
    return ensure_chromium()


@pytest.fixture(scope='module')
def browser(chromium):
    """Debian's chromium, headless, driven by playwright (its own browser download is not
    used)."""
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, args=['--no-sandbox'])
        yield b
        b.close()


def _body(page) -> str:
    """The page's text ('' while its main thread is busy, e.g. rendering in software: a
    check of what the page says is therefore always a wait_for, never one read)."""
    try:
        return page.inner_text('body', timeout=5000)
    except playwright_api.TimeoutError:
        return ''


def test_viewer_page_in_chromium(tmp_path, browser):
    port = free_port()
    chain = FakeChain()
    viewer = None
    errors: list[str] = []
    try:
        before_group = _autogroup('self')
        # in this process's session, as from the chain's terminal or launch file: the
        # viewer lowers its threads only, not the CPU group it shares (in a session of its
        # own it would lower its autogroup to nice 10, and a loaded machine's other groups
        # would starve it: test_viewer.py checks that case without a page)
        viewer = spawn('handtrack_ros.nodes.viewer',
                       ['--ros-args', '-r', f'__ns:={NS}', '-p', f'port:={port}'],
                       DOMAIN, tmp_path / 'viewer.log', own_session=False)
        page = browser.new_page(viewport={'width': 1000, 'height': 700})
        page.on('console', lambda m: errors.append(m.text) if m.type == 'error' else None)
        page.on('pageerror', lambda e: errors.append(str(e)))
        url = f'http://127.0.0.1:{port}'
        assert wait_for(lambda: viewer.poll() is None and _up(url), 40.0), \
            (tmp_path / 'viewer.log').read_text()
        # the viewer lowered every one of its threads (nice 10 by default): the chain first
        want = min(19, os.getpriority(os.PRIO_PROCESS, 0) + 10)
        nices = [os.getpriority(os.PRIO_PROCESS, int(t))
                 for t in os.listdir(f'/proc/{viewer.pid}/task')]
        assert len(nices) > 3 and min(nices) == want, nices
        page.goto(url + '/?fixedDpr=1')     # no adaptive resolution: stable pictures
        # live data and diagnostics shown
        assert wait_for(lambda: 'ms old' in _body(page) and 'F4 absent' in _body(page)
                        and '100 Hz' in _body(page), 30.0), _body(page)
        # the viewer is done with its start (it sends data) and left the CPU group it
        # shares alone (an autogroup shared with this process, or the kernel's default
        # group on a CI runner: '-' either way)
        log = (tmp_path / 'viewer.log').read_text()
        assert 'hand_viewer: http://' in log and 'autogroup nice -)' in log, log
        assert _autogroup('self') == before_group, (before_group, _autogroup('self'))
        text = ' '.join(_body(page).split())
        assert 'Method: M2' in text and 'Alignment: tracking, aligned' in text, text
        assert 'Fingers: F1 ok F2 ok F3 ok F4 ok F5 ok' in text, text
        _close_notice(page)
        panel_x = int(page.get_by_text('Newest sample').first.bounding_box()['x']) - 16
        crop = (700, panel_x)

        a = stable_shot(page, tmp_path / 'open.png', crop)
        chain.set(FIST, np.ones(5, bool))
        b = stable_shot(page, tmp_path / 'fist.png', crop)
        d = changed(a, b)
        fingers = dilate(blue(a) | red(a) | blue(b) | red(b), 3)
        palm = erode(skin(a) & skin(b), 3)
        assert d.sum() > 1500, f'fist changed only {d.sum()} pixels'
        assert blue(a).sum() > 1500 and palm.sum() > 1500
        assert (d & ~fingers).sum() <= 0.01 * d.sum(), \
            f'{(d & ~fingers).sum()} of {d.sum()} changed pixels are not on a finger'
        assert (d & palm).sum() == 0

        # F2 invalid; its angles say "open", which must not be drawn
        bad = FIST.copy()
        bad[[i for i, n in enumerate(DOF_NAMES) if n.startswith('f2_')]] = 0.0
        chain.set(bad, np.array([True, False, True, True, True]))
        assert wait_for(lambda: 'F2 invalid' in _body(page), 10.0), _body(page)
        c = stable_shot(page, tmp_path / 'f2_invalid.png', crop)
        d2 = changed(b, c)
        assert grey(c).sum() > grey(b).sum() + 300, (grey(b).sum(), grey(c).sum())
        assert blue(c).sum() < blue(b).sum() - 300
        # recoloured in place: every change lies on a finger of the fist picture
        assert (d2 & ~dilate(blue(b) | red(b), 3)).sum() <= 0.01 * max(d2.sum(), 1)
        assert (d2 & palm).sum() == 0

        # alignment button -> the service
        page.get_by_role('button', name='Start alignment').click()
        assert wait_for(lambda: chain.align_calls == 1, 10.0)
        assert wait_for(lambda: ALIGN_REPLY in _body(page), 10.0), _body(page)
        # method switch -> the solver's parameter
        _choose(page, 'M1')
        assert wait_for(lambda: chain.methods == ['M1'], 10.0), chain.methods
        assert wait_for(lambda: 'hand_solver: method M1' in _body(page), 10.0)
        page.close()
    finally:
        kill(viewer)
        chain.close()
    assert errors == [], errors


def _close_notice(page) -> None:
    """Close the 'software WebGL' notice of headless chromium if it is shown (it sits over
    the view's corner)."""
    notice = page.locator('.mantine-Notification-root button')
    try:
        if notice.count():
            notice.first.click(timeout=3000)
    except playwright_api.TimeoutError:
        pass


def _up(url: str) -> bool:
    import urllib.request
    try:
        with urllib.request.urlopen(url, timeout=1.0) as r:
            return r.status == 200
    except OSError:
        return False


def _choose(page, value: str) -> None:
    """Pick ``value`` in the page's Method dropdown (a native select or Mantine's)."""
    sel = page.locator('select')
    if sel.count():
        sel.first.select_option(value)
        return
    page.get_by_label('Method').click()
    page.get_by_role('option', name=value).click()


def test_bag_replay_in_chromium(tmp_path, browser):
    """handtrack-view on a session bag with truth: the truth is drawn (green) beside the
    estimate, Play moves the hand, and the page has no console error."""
    from handtrack_ros.io.bag import write_session
    from handtrack_ros.tools.synthetic import synthetic_session
    bag = write_session(synthetic_session(6.0, 100.0, rest=3.2, seed=5, mag_every=2),
                        tmp_path / 'session_bag')
    port = free_port()
    errors: list[str] = []
    proc = spawn('handtrack_ros.tools.view',
                 [str(bag), '--port', str(port), '--paused', '--once'], None,
                 tmp_path / 'view.log')
    try:
        url = f'http://127.0.0.1:{port}'
        assert wait_for(lambda: proc.poll() is None and _up(url), 60.0), \
            (tmp_path / 'view.log').read_text()
        page = browser.new_page(viewport={'width': 1000, 'height': 700})
        page.on('console', lambda m: errors.append(m.text) if m.type == 'error' else None)
        page.on('pageerror', lambda e: errors.append(str(e)))
        page.goto(url + '/?fixedDpr=1')
        assert wait_for(lambda: 'Reference (green): truth' in _body(page), 30.0), \
            _body(page)
        assert wait_for(lambda: 'paused' in _body(page), 30.0), _body(page)
        _close_notice(page)
        panel_x = int(page.get_by_text('Reference (green)').first.bounding_box()['x']) - 16
        crop = (700, panel_x)
        still = stable_shot(page, tmp_path / 'replay_start.png', crop)
        # the start is the neutral rest before the initial pose: not aligned, grey
        assert wait_for(lambda: 'not aligned yet' in _body(page), 30.0), _body(page)
        assert green(still).sum() > 100, 'no reference fingertips drawn'
        page.get_by_role('button', name='Play').click()
        assert wait_for(lambda: 'playing at 1x' in _body(page), 10.0), _body(page)
        assert wait_for(lambda: 'aligned (initial pose found)' in _body(page), 20.0)
        # --once: the replay stops (paused) at the last sample
        assert wait_for(lambda: 'paused' in _body(page), 20.0), _body(page)
        assert wait_for(lambda: 'aligned (initial pose found)' in _body(page), 30.0), _body(page)
        moved = stable_shot(page, tmp_path / 'replay.png', crop)
        assert blue(moved).sum() > 1500, 'the aligned hand is not drawn in colour'
        assert changed(still, moved).sum() > 1000
        page.close()
    finally:
        kill(proc)
    assert errors == [], errors
