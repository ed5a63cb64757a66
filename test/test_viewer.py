"""The view without a browser: what it draws (pose hold, link poses), what it reads from
/diagnostics, and the bag player's playback, method switch and reference."""
from __future__ import annotations

from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from handtrack_ros.core.model import DOF_NAMES, FINGERS, load_subject, SEG_INDEX, \
    subject_from_dict
from handtrack_ros.core.pipeline import run_batch
from handtrack_ros.tools.synthetic import synthetic_session
from handtrack_ros.tools.view import main, SessionPlayer, strip_states
from handtrack_ros.view.scene import LinkPoses, PoseHold, status_markdown, ViewFrame
from handtrack_ros.view.status import ChainStatus, status_namespace
from viewer_browser import free_port

F2 = np.array([n.startswith('f2_') for n in DOF_NAMES])


def test_pose_hold_freezes_invalid_fingers():
    hold = PoseHold()
    a = np.linspace(0.1, 0.5, len(DOF_NAMES))
    live = hold.update(a, np.ones(5, bool))
    assert live.all() and np.array_equal(hold.angles, a)
    b = a + 0.2                                    # every angle moves, F2 flagged invalid
    live = hold.update(b, np.array([1, 0, 1, 1, 1], bool))
    assert list(live) == [True, True, False, True, True, True]
    np.testing.assert_array_equal(hold.angles[F2], a[F2])       # F2 frozen
    np.testing.assert_array_equal(hold.angles[~F2], b[~F2])     # the rest follows
    c = b.copy()
    c[0] = np.nan                                  # wrist unknown: palm frozen
    live = hold.update(c, np.ones(5, bool))
    assert not live[0] and live[1:].all()
    assert hold.angles[0] == b[0] and hold.angles[1] == c[1]
    fresh = PoseHold()                             # never valid: neutral, not live
    live = fresh.update(b, np.zeros(5, bool))
    assert not live[1:].any() and not fresh.angles[2:].any()
    assert not fresh.update(None, np.ones(5, bool)).any()


@pytest.fixture(scope='module')
def session():
    return synthetic_session(7.0, 100.0, rest=3.5, seed=3, mag_every=2)


@pytest.fixture(scope='module')
def results(session):
    return run_batch(session.imu, subject_from_dict(session.subject),
                     methods=('B', 'M1', 'M2'))


def test_drawn_fingertips_are_the_published_ones(session, results):
    """The page's fingertip links, placed from joint_states alone, lie where the solver's
    fingertips topic puts them (the URDF visuals and the FES interface agree)."""
    poses = LinkPoses(subject_from_dict(session.subject))
    r = results['M2']
    frames = np.nonzero(r.valid.all(axis=1))[0]
    assert len(frames) > 100
    worst = 0.0
    for k in frames[::37]:
        links = poses(r.joint_angles[k])
        tips = np.array([links[f.lower() + '_tip'][1] for f in FINGERS])
        worst = max(worst, float(np.abs(tips - r.fingertips[k]).max()))
    assert worst < 1e-6, worst


def test_chain_status_from_diagnostics():
    st = ChainStatus()
    assert st.alignment_text().startswith('unknown')
    st.update('/hand/segment_fusion: strips', {'missing_strips_now': 'F3 F5'}, now=0.0)
    assert st.strips['F3'] == 'absent' and st.strips['F1'] == 'present'
    st.update('/hand/imu_driver: sensor strips', {'F3': 'partial', 'F5': 'absent'}, now=1.0)
    assert st.strips['F3'] == 'partial' and st.strips['hand'] == 'unknown'
    # the driver's strips win over segment_fusion's while the driver reports
    st.update('/hand/segment_fusion: strips', {'missing_strips_now': 'none'}, now=1.5)
    assert st.strips['F3'] == 'partial'
    st.update('/hand/segment_fusion: strips', {'missing_strips_now': 'none'}, now=9.0)
    assert st.strips['F3'] == 'present'                # the driver went quiet
    st.update('/hand/hand_solver: tracking', {'solver_rate_hz': '99.000', 'method': 'M3',
                                              'aligned': 'false'}, now=9.0)
    st.update('/hand/imu_driver: serial link', {'frame_rate_hz': '100.20'}, now=9.1)
    st.update('/hand/hand_solver: tracking', {'solver_rate_hz': '50.000'}, now=9.2)
    assert st.rate_hz == pytest.approx(100.2) and st.method == 'M3'
    st.update('/hand/segment_fusion: state', {'state': 'aligning'}, now=9.3)
    assert st.alignment_text() == ('aligning: hold the hand still in the neutral pose, '
                                   'not aligned')
    st2 = ChainStatus()
    st2.update('/hand/hand_composed: pipeline', {'frame_rate_hz': '1000.0', 'method': 'M1',
                                                 'state': 'tracking', 'aligned': 'true',
                                                 'missing_strips_now': 'F1'}, now=0.0)
    assert (st2.rate_hz, st2.method, st2.strips['F1'], st2.strips['F2']) == \
        (1000.0, 'M1', 'absent', 'present')
    assert st2.alignment_text() == 'tracking, aligned'


def test_chain_status_takes_its_own_namespace_only():
    """Two hands publish on the one /diagnostics: a viewer in /left uses /left's statuses
    and not /right's; a name without a namespace is used by every viewer."""
    assert status_namespace('/left/segment_fusion: gates') == '/left'
    assert status_namespace('/a/b/hand_solver: tracking') == '/a/b'
    assert status_namespace('/imu_driver: serial link') == '/'
    assert status_namespace('imu_driver: serial link') is None
    left, top = ChainStatus(namespace='/left'), ChainStatus(namespace='/')
    for st in (left, top):
        st.update('/right/imu_driver: serial link', {'frame_rate_hz': '250.0'}, now=0.0)
        st.update('/left/imu_driver: serial link', {'frame_rate_hz': '100.0'}, now=0.0)
        st.update('/left/hand_solver: tracking', {'method': 'M1'}, now=0.0)
        st.update('/right/hand_solver: tracking', {'method': 'M2'}, now=0.0)
    assert (left.rate_hz, left.method, left.rate_source) == \
        (100.0, 'M1', '/left/imu_driver: serial link')
    assert (top.rate_hz, top.method) == (None, None)
    top.update('/imu_driver: serial link', {'frame_rate_hz': '50.0'}, now=0.0)
    left.update('segment_fusion: state', {'state': 'aligning'}, now=0.0)
    assert (top.rate_hz, left.state) == (50.0, 'aligning')
    assert ChainStatus().accepts('/right/imu_driver: serial link')


def test_status_text_names_invalid_fingers():
    live = np.array([True, True, False, True, True, True])
    text = status_markdown(ViewFrame(age=0.0123, method='M1', rate_hz=99.6,
                                     strips={'F2': 'absent'}), live)
    assert 'F2 **invalid**' in text and 'F1 ok' in text and '12 ms old' in text
    assert 'F2 absent' in text and '100 Hz' in text and 'M1' in text


def test_strip_states():
    p = np.ones(17, bool)
    p[SEG_INDEX['F2m']] = False
    p[[SEG_INDEX[s] for s in ('F4p', 'F4m', 'F4d')]] = False
    p[SEG_INDEX['forearm']] = False
    assert strip_states(p) == {'forearm': 'absent', 'hand': 'present', 'F1': 'present',
                               'F2': 'partial', 'F3': 'present', 'F4': 'absent',
                               'F5': 'present'}


def test_session_player(session, results):
    model = subject_from_dict(session.subject)
    player = SessionPlayer(session, model, methods=('B', 'M1', 'M2'), port=free_port(),
                           playing=False, loop=False)
    try:
        t = player.t
        f = player.frame()
        assert f.method == 'M2' and f.reference_label == 'truth'
        np.testing.assert_array_equal(f.angles, results['M2'].joint_angles[0])
        np.testing.assert_array_equal(f.reference, session.truth.fingertips[0])
        player.advance(1.0)                               # paused: no move
        assert player.index() == 0
        player._toggle(None)
        player.speed = 2.0
        player.advance(1.0)                               # 1 s of wall time at 2x
        k = player.index()
        assert t[k] <= t[0] + 2.0 < t[k] + 1.5 / player.rate
        assert player._set_method('B') == 'method B'
        f = player.frame()
        np.testing.assert_array_equal(f.angles, results['B'].joint_angles[k])
        np.testing.assert_array_equal(f.valid, results['B'].valid[k])
        assert 'not computed' in player._set_method('M3') and player.method == 'B'
        player.advance(100.0)                             # past the end, no loop: stops
        assert player.index() == len(t) - 1 and not player.playing
        player.tick(0.0)                                  # one page refresh
        assert player.frames_drawn == 1
        assert player.slider.value == pytest.approx(t[-1])
    finally:
        player.close()


def test_view_command_errors(tmp_path, capsys):
    assert main([str(tmp_path / 'nothing')]) == 2
    (tmp_path / 'junk').write_bytes(b'12345678')
    assert main([str(tmp_path / 'junk'), '--port', str(free_port())]) == 1
    err = capsys.readouterr().err
    assert 'handtrack-view:' in err and 'Traceback' not in err
    for bad in (['--render-budget', '1.5'], ['--render-scale', '-1']):
        assert main([str(tmp_path / 'junk')] + bad) == 2
        assert '--render-budget in [0, 1]' in capsys.readouterr().err


def test_page_moves_only_live_fingers_beyond_the_deadband():
    from handtrack_ros.view.scene import ANGLE_DEADBAND, COLOURS, ViewerPage
    page = ViewerPage(load_subject(), ('M2',), port=free_port())
    try:
        sc = page.scene
        a = np.zeros(len(DOF_NAMES))
        page.show(ViewFrame(angles=a, valid=np.ones(5, bool), method='M2'))
        tip = np.array(sc.handles['f2_tip'].position)
        assert tuple(sc.handles['f2d'].color) == COLOURS['finger']
        b = a + 0.5 * ANGLE_DEADBAND                 # below the deadband: not re-sent
        page.show(ViewFrame(angles=b, valid=np.ones(5, bool)))
        np.testing.assert_array_equal(sc.handles['f2_tip'].position, tip)
        c = a.copy()
        c[F2] = 0.8                                  # F2 flexes, but is flagged invalid
        page.show(ViewFrame(angles=c, valid=np.array([1, 0, 1, 1, 1], bool)))
        np.testing.assert_array_equal(sc.handles['f2_tip'].position, tip)
        assert tuple(sc.handles['f2d'].color) == COLOURS['invalid']
        assert tuple(sc.handles['f3d'].color) == COLOURS['finger']
        page.show(ViewFrame(angles=c, valid=np.ones(5, bool)))      # valid again: moves
        assert np.linalg.norm(np.array(sc.handles['f2_tip'].position) - tip) > 0.01
        assert tuple(sc.handles['f2d'].color) == COLOURS['finger']
    finally:
        page.stop()


def test_lower_priority_renices_every_thread():
    """hand_viewer's ``nice``: threads started before (DDS's) are lowered too, and threads
    started after inherit it (Linux nice is per thread). In a child process, so that the
    test runner keeps its own priority."""
    code = '''if True:
        import os, threading
        from handtrack_ros.nodes.viewer import lower_priority
        base = os.getpriority(os.PRIO_PROCESS, 0)
        stop = threading.Event()
        tids = []
        def worker():
            tids.append(threading.get_native_id())
            stop.wait()
        early = threading.Thread(target=worker)
        early.start()
        while not tids:
            pass
        now = lower_priority(4)
        late = threading.Thread(target=worker)
        late.start()
        while len(tids) < 2:
            pass
        seen = [os.getpriority(os.PRIO_PROCESS, t) for t in tids]
        stop.set()
        print(base, now, *seen)
    '''
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60, check=True).stdout.split()
    base, now, early, late = (int(x) for x in out)
    want = min(19, base + 4)
    assert (now, early, late) == (want, want, want), out


def test_bench_view_summary_judges_p99_against_the_no_viewer_spread():
    from handtrack_ros.tools.bench_view import noise_verdict, summary_lines
    base = [10.0, 12.0, 11.0, 15.0, 9.0]                 # spread 6, median 11
    assert noise_verdict(base, [14.0, 16.0, 17.0]) == (5.0, 6.0, True)
    assert noise_verdict(base, [30.0, 31.0, 29.0]) == (19.0, 6.0, False)
    assert noise_verdict(base, [6.0, 7.0, 8.0]) == (-4.0, 6.0, True)      # both ways
    empty = {'p50': [1.0], 'hz': [], 'cpu': [], 'bcpu': [], 'load': [1.0]}
    summary = {('composed', 1000.0, 'none'): dict(empty, p99=base),
               ('composed', 1000.0, 'page'): dict(empty, p99=[30.0, 31.0, 29.0])}
    lines = summary_lines(summary)
    assert 'spread 6.0' in lines[1]
    assert '+19.0 (6.0) OUTSIDE, 3/3 above' in lines[2]
    summary[('composed', 1000.0, 'page')]['p99'] = [10.0, 11.5, 12.0, 30.0]
    assert 'within, 3/4 above' in summary_lines(summary)[2]


def test_bench_view_probe_file_late_frames_and_node_params(tmp_path):
    """The probe process's samples are read back (a torn last line left out); late frames
    are counted from bench_live's latency file; --node-param takes NAME:=VALUE only; every
    stand-in is a variant."""
    from handtrack_ros.tools.bench_view import (_node_param, CHILDREN, late_frames,
                                                read_samples, VARIANTS)
    f = tmp_path / 'viewer.probe'
    f.write_text('12.5 10 20 0.25 1.5\n13.0 15 30 0.3 1.75\n13.5 2')
    assert read_samples(f) == [(12.5, 10, 20, 0.25, 1.5), (13.0, 15, 30, 0.3, 1.75)]
    assert read_samples(tmp_path / 'absent') == []
    np.savez(tmp_path / 'lat.npz', latency_ms=np.array([0.5, 2.5, 1.9, 7.0, 2.0]))
    assert late_frames(tmp_path / 'lat.npz') == 2
    assert late_frames(tmp_path / 'lat.npz', 1.0) == 4
    assert late_frames(tmp_path / 'none.npz') is None
    assert _node_param('process.dds_priority:=60') == ('process.dds_priority', '60')
    with pytest.raises(SystemExit, match='NAME:=VALUE'):
        _node_param('process.dds_priority=60')
    assert set(CHILDREN) <= set(VARIANTS)
    assert VARIANTS['oldprobe'][3] and not VARIANTS['viewer'][3]


def test_bench_view_cpu_lists_and_pinned_browser_launcher(tmp_path):
    """--chain-cpus / --view-cpus take taskset lists; the browser launcher pins chromium
    with them and keeps it without CAP_SYS_NICE."""
    from handtrack_ros.tools.bench_view import browser_launcher, cpu_list
    assert cpu_list('1') == {1}
    assert cpu_list('0-2') == {0, 1, 2}
    assert cpu_list('0, 3-4') == {0, 3, 4}
    with pytest.raises(ValueError):
        cpu_list('one')
    text = browser_launcher(tmp_path, 10, False, '0').read_text()
    assert 'taskset -c 0 setpriv' in text and 'nice -n 10' in text
    assert 'taskset' not in browser_launcher(tmp_path, 10, False).read_text()


def test_bench_view_browser_launcher_lowers_its_own_autogroup_only(tmp_path):
    """The browser launcher, leading a session of its own (as playwright starts chromium),
    lowers that session's autogroup to its nice; started in the caller's session it leaves
    the caller's group alone."""
    from handtrack_ros.tools.bench_view import browser_launcher, CHROMIUM
    from handtrack_ros.nodes.viewer import AUTOGROUP_SWITCH
    if not Path(AUTOGROUP_SWITCH).exists() or Path(AUTOGROUP_SWITCH).read_text().strip() != '1':
        pytest.skip('no autogroup scheduling on this kernel')
    path = browser_launcher(tmp_path, 7, True)
    path.write_text(path.read_text().replace(f'{CHROMIUM} "$@"', 'cat /proc/self/autogroup'))
    own = subprocess.run([str(path)], capture_output=True, text=True, timeout=30,
                         start_new_session=True, check=True).stdout.split()
    shared = subprocess.run([str(path)], capture_output=True, text=True, timeout=30,
                            check=True).stdout.split()
    assert own[-1] == '7', own
    # in the caller's session the child reads the caller's group, untouched; that read is
    # empty when the caller is in the kernel's default group (not an autogroup, e.g. a
    # service started by init), as on a CI runner
    assert shared == Path('/proc/self/autogroup').read_text().split(), shared


class _Handle:
    """A scene handle that records every attribute the scene sets (what viser would send)."""

    def __init__(self, sent: list, name: str, **props) -> None:
        object.__setattr__(self, '_sent', sent)
        object.__setattr__(self, '_name', name)
        for k, v in props.items():
            object.__setattr__(self, k, v)

    def __setattr__(self, key, value) -> None:
        self._sent.append((self._name, key))
        object.__setattr__(self, key, value)


class _Scene:
    def __init__(self) -> None:
        self.sent: list[tuple[str, str]] = []

    def add_mesh_simple(self, name, vertices, faces, color, **_kw):
        return _Handle(self.sent, name, color=color, visible=True)

    def add_icosphere(self, name, radius, color, opacity, visible):
        return _Handle(self.sent, name, color=color, visible=visible)


def test_still_hand_sends_nothing_and_moving_hand_resumes():
    """The scene is sent only what changed: nothing while the hand is still (below the
    deadband), every link's pose when it moves, one colour when a finger turns invalid."""
    from handtrack_ros.view.scene import ANGLE_DEADBAND, HandScene
    server = type('Server', (), {})()
    server.scene = _Scene()
    scene = HandScene(server, load_subject())
    sent = server.scene.sent
    assert sent == []
    a = np.linspace(0.0, 0.3, len(DOF_NAMES))
    scene.show(a, np.ones(5, bool))
    first = len(sent)
    assert first >= 2 * 22                         # every link's pose, the new colours
    rng = np.random.default_rng(1)
    for _ in range(30):                            # still, with sensor-like jitter
        scene.show(a + rng.uniform(-0.9, 0.9, a.shape) * ANGLE_DEADBAND, np.ones(5, bool))
    assert len(sent) == first, sent[first:]
    scene.show(a + 3 * ANGLE_DEADBAND, np.ones(5, bool))   # moves: poses resume
    moved = {n for n, k in sent[first:] if k in ('wxyz', 'position')}
    assert len(moved) == 22, sorted(moved)
    n = len(sent)
    scene.show(a + 3 * ANGLE_DEADBAND, np.array([1, 0, 1, 1, 1], bool))
    assert {k for _, k in sent[n:]} == {'color'}
    recoloured = {name.rsplit('/', 1)[1] for name, _ in sent[n:]}
    assert recoloured == {'f2p', 'f2m', 'f2d', 'f2_tip'}


def test_status_age_is_resent_at_most_every_period():
    """The sample's age alone re-sends the status text every STATUS_AGE_PERIOD s, not at
    every refresh; any other change goes at once."""
    from handtrack_ros.view.scene import STATUS_AGE_PERIOD, ViewerPage
    page = ViewerPage(load_subject(), ('M2',), port=free_port())
    try:
        now = [100.0]
        page.clock = lambda: now[0]
        a = np.zeros(len(DOF_NAMES))
        page.show(ViewFrame(angles=a, valid=np.ones(5, bool), age=0.010, method='M2'))
        assert '10 ms old' in page.status.content
        now[0] += 0.1 * STATUS_AGE_PERIOD
        page.show(ViewFrame(angles=a, valid=np.ones(5, bool), age=0.020, method='M2'))
        assert '10 ms old' in page.status.content         # only the age: held back
        now[0] += 0.1 * STATUS_AGE_PERIOD
        page.show(ViewFrame(angles=a, valid=np.array([1, 0, 1, 1, 1], bool), age=0.030,
                            method='M2'))
        assert 'F2 **invalid**' in page.status.content     # a finger: at once
        assert '30 ms old' in page.status.content
        now[0] += STATUS_AGE_PERIOD
        page.show(ViewFrame(angles=a, valid=np.array([1, 0, 1, 1, 1], bool), age=0.040,
                            method='M2'))
        assert '40 ms old' in page.status.content          # the period passed
    finally:
        page.stop()


def test_frame_cap_html():
    from handtrack_ros.view.scene import frame_cap_html
    text = frame_cap_html(12.5)
    assert text.startswith('<img ') and 'onerror="' in text
    assert 'var fps = 12.5,' in text and '"' not in text.split('onerror="', 1)[1][:-2]
    for bad in (0, -1, float('nan')):
        with pytest.raises(ValueError):
            frame_cap_html(bad)
    text = frame_cap_html(10.0, 0.25, 0.5)
    assert 'budget = 0.25' in text and 'scale = 0.5;' in text
    for budget, scale in ((-0.1, 0.5), (1.5, 0.5), (float('nan'), 0.5), (0.2, -1.0),
                          (0.2, 5.0)):
        with pytest.raises(ValueError):
            frame_cap_html(10.0, budget, scale)


def _autogroup_child(new_session: bool) -> list[str]:
    """(group nice before, lower_autogroup(4), group nice after) in a child process, in a
    session of its own or in the test runner's."""
    code = '''if True:
        from handtrack_ros.nodes.viewer import _autogroup, lower_autogroup
        before = _autogroup('self')
        now = lower_autogroup(4)
        after = _autogroup('self')
        print('-' if before is None else before[1], '-' if now is None else now,
              '-' if after is None else after[1])
    '''
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60, check=True, start_new_session=new_session).stdout.split()


def test_lower_autogroup_lowers_only_a_group_of_its_own():
    """Under autogroup scheduling a process in a session of its own has a group of its
    own, which its threads' nice does not lower against the chain's groups: hand_viewer
    lowers the group too. A group shared with others (here the test runner's) is left
    alone. Without autogroup nothing is done."""
    from handtrack_ros.nodes.viewer import AUTOGROUP_SWITCH
    try:
        on = Path(AUTOGROUP_SWITCH).read_text().strip() == '1'
    except OSError:
        on = False
    own, shared = _autogroup_child(True), _autogroup_child(False)
    if not on:
        assert own[1] == '-' and shared[1] == '-', (own, shared)
        return
    before, now, after = own
    assert now == after == str(min(19, int(before) + 4)), own
    before, now, after = shared
    assert now == '-' and after == before, shared


def _viewer_in_process(own_process: bool) -> list[str]:
    """A child process that builds a HandViewerNode inside itself (as a test or a container
    of nodes would) with a thread of its own started before, and prints the nice values of
    its main thread and that thread and its autogroup's, before and after."""
    code = f'''if True:
        import os, threading
        import rclpy
        from rclpy.context import Context
        from handtrack_ros.nodes.viewer import _autogroup, HandViewerNode
        stop = threading.Event()
        tid = []
        t = threading.Thread(target=lambda: (tid.append(threading.get_native_id()),
                                             stop.wait()), daemon=True)
        t.start()
        while not tid:
            pass
        def state():
            g = _autogroup('self')
            return [os.getpriority(os.PRIO_PROCESS, 0), os.getpriority(os.PRIO_PROCESS, tid[0]),
                    '-' if g is None else g[1]]
        before = state()
        ctx = Context()
        rclpy.init(context=ctx, domain_id=120)
        node = HandViewerNode(own_process={own_process!r}, context=ctx,
                              parameter_overrides=[rclpy.Parameter('port', value=0)])
        after = state()
        node.destroy_node()
        ctx.try_shutdown()
        stop.set()
        print('NICE', *before, *after, node.nice)
    '''
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120, check=True, start_new_session=True).stdout
    return [ln for ln in out.splitlines() if ln.startswith('NICE ')][-1].split()[1:]


def test_viewer_built_inside_another_process_leaves_its_priority_alone():
    """hand_viewer's main lowers its own process (threads, and its autogroup when alone in
    it); a HandViewerNode built inside another process must not lower that host (every
    thread of a test runner or a container, and whatever they start later, inherited)."""
    out = _viewer_in_process(False)
    assert out[:3] == out[3:6], out
    assert out[6] == out[0], out
    out = _viewer_in_process(True)
    main, thread, group = (int(out[3]), int(out[4]), out[5])
    assert main == thread == min(19, int(out[0]) + 10), out
    assert out[6] == str(main), out
    assert group == '-' or int(group) == min(19, int(out[2]) + 10), out
