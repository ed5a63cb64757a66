"""The page of the clinician's view: the hand model in 3D and a status panel (viser).

The hand is the subject's URDF (:func:`handtrack_ros.tools.urdf.hand_urdf`: capsules over
the bones, a box for the palm, spheres at the fingertips), parsed once by yourdfpy for its
geometry. The link poses are computed from the 23 joint angles with the package's own
forward kinematics (:class:`handtrack_ros.core.kinematics.Kinematics`, Eqs. (23)-(27)),
which the URDF reproduces exactly (test/test_urdf.py) and which is ~100x faster than
yourdfpy's scene graph (a 30 Hz view then costs well under a millisecond per frame).

Validity: a finger whose fingertip is flagged invalid (or whose angles are NaN) is drawn
grey at its last valid pose, and does not move until it is valid again; before it was ever
valid it stays grey at the neutral pose (all angles 0). The palm and forearm are grey while
the wrist angles are unknown. Nothing is ever drawn at a guessed pose in the live colour.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
import html
import io
import threading
import time
from typing import Callable, Sequence

import numpy as np

from ..core.constraints import JointConstraintTable, quat_from_euler_zxy
from ..core.kinematics import FINGER_LEVELS, JOINT_CHILD, Kinematics
from ..core.model import DOF_NAMES, FINGERS, HandModel, JOINTS, SEGMENTS
from ..core.quaternion import dq_translation_part
from ..tools.urdf import hand_urdf

__all__ = ['ViewFrame', 'PoseHold', 'LinkPoses', 'HandScene', 'ViewerPage', 'STRIPS',
           'COLOURS', 'part_of_link', 'frame_cap_html', 'FRAME_RATE',
           'RENDER_BUDGET', 'RENDER_SCALE']

STRIPS = ('forearm', 'hand') + FINGERS
# display colours (RGB 0-255): valid fingers blue, palm/forearm skin, fingertips red,
# anything not valid grey, reference fingertips green
COLOURS = {'finger': (40, 120, 230), 'palm': (222, 184, 160), 'tip': (230, 40, 30),
           'invalid': (150, 150, 150), 'reference': (20, 190, 60)}
# rad: a pose closer than this to the one on the page is not sent again (a still hand
# costs the browser nothing); 0.1 deg moves a fingertip by < 0.4 mm
ANGLE_DEADBAND = np.deg2rad(0.1)
AMBIENT_INTENSITY = 1.2     # with the two default directional lights, no environment map
# s: the status text is re-sent when only the sample's age (or replay time) changed at most
# this often; any other change (validity, method, alignment, strips ...) goes at once. The
# age changes at every refresh, and each text update costs the browser a re-layout and a
# repaint of the panel
STATUS_AGE_PERIOD = 0.5
# Hz: hand_viewer's default refresh and render cap. 10, not 30: a browser without a GPU
# renders in software at 50-90 ms of CPU per frame, and on a 2-core PC 30 frames a second
# of it slow the chain beyond noise (docs/viewer.md, Cost); with a GPU, 30 is cheap
FRAME_RATE = 10.0
# share of one core the page may spend drawing (see _FRAME_CAP_JS), and the 3D view's
# resolution as a fraction of the screen's: without a GPU a frame costs ~90 ms of CPU at a
# 1000 x 700 window and pixel ratio 1, ~50 at 0.5 (docs/viewer.md, Cost)
RENDER_BUDGET = 0.25
RENDER_SCALE = 0.5
REFERENCE_RADIUS = 0.011   # m: larger than a finger, so that it shows around the estimate
PARTS = ('wrist',) + FINGERS         # 0: the wrist (palm + forearm), 1 + f: finger f
_DOF_PART = np.array([0 if n.startswith('wrist') else 1 + int(n[1]) - 1 for n in DOF_NAMES])
_TABLE = JointConstraintTable()
_DISTAL = JOINT_CHILD[FINGER_LEVELS[2]]


def part_of_link(link: str) -> int:
    """Index in PARTS of a URDF link: 'forearm', 'hand' -> 0, 'f3m', 'f3_tip' -> 3."""
    if link[:1] == 'f' and link[1:2].isdigit():
        return int(link[1])
    return 0


@dataclass
class ViewFrame:
    """What the page shows at one refresh (all fields optional but ``angles``/``valid``)."""
    angles: np.ndarray | None = None           # (23,) rad, DOF_NAMES order, NaN unknown
    valid: np.ndarray = field(default_factory=lambda: np.zeros(len(FINGERS), bool))
    stamp: float | None = None                 # s, stamp of the newest sample
    age: float | None = None                   # s, now - stamp
    method: str | None = None
    alignment: str = 'unknown'                 # waiting | aligning | tracking | ...
    strips: dict[str, str] = field(default_factory=dict)    # strip -> present/absent/...
    rate_hz: float | None = None
    reference: np.ndarray | None = None        # (5, 3) reference fingertips in the WCS
    reference_label: str = ''
    note: str = ''


class PoseHold:
    """The joint angles to draw: per part (wrist, F1..F5), the newest valid ones; an
    invalid part keeps its last valid angles (frozen), or 0 (neutral) if never valid."""

    def __init__(self) -> None:
        self.angles = np.zeros(len(DOF_NAMES))
        self.live = np.zeros(len(PARTS), bool)

    def update(self, angles: np.ndarray | None, valid: np.ndarray) -> np.ndarray:
        """Take one sample; returns ``live`` (6,) bool: which parts are drawn as valid."""
        live = np.zeros(len(PARTS), bool)
        if angles is not None:
            a = np.asarray(angles, dtype=float)
            if a.shape == (len(DOF_NAMES),):
                fin = np.isfinite(a)
                for k in range(len(PARTS)):
                    sel = _DOF_PART == k
                    ok = bool(fin[sel].all()) and (k == 0 or bool(valid[k - 1]))
                    live[k] = ok
                    if ok:
                        self.angles[sel] = a[sel]
        self.live = live
        return live


class LinkPoses:
    """Joint angles -> the pose (wxyz, position) in the WCS of every visual URDF link."""

    def __init__(self, model: HandModel) -> None:
        self.kin = Kinematics(model)

    def __call__(self, angles: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        e = np.zeros(len(JOINTS) * 3)
        e[_TABLE.dof_index] = angles
        e = e.reshape(len(JOINTS), 3)
        rel = quat_from_euler_zxy(e[:, 0], e[:, 1], e[:, 2])
        poses = self.kin.forward(rel)                      # (17, 8)
        pos = dq_translation_part(poses)
        out = {}
        for i, seg in enumerate(SEGMENTS):
            out[seg.lower()] = (poses[i, :4], pos[i])
        for f, d in zip(FINGERS, _DISTAL):
            out[f.lower() + '_tip'] = (poses[d, :4], pos[d])
        return out


# Tessellation of the drawn primitives: a browser without a GPU (software WebGL) pays per
# vertex and per frame; these are the coarsest that still read as round at the default view
# (trimesh's defaults, which yourdfpy uses, give 49 k triangles for the hand; these 3.7 k)
SPHERE_SUBDIVISIONS = 1        # icosphere: 80 triangles
CYLINDER_SECTIONS = 12         # 48 triangles
FINE = (3, 32)                 # trimesh's defaults: 1280 and 128 triangles (before; studies)


def _primitive(geometry, subdivisions: int, sections: int):
    """A trimesh of one URDF visual geometry (box, cylinder or sphere)."""
    import trimesh
    if geometry.box is not None:
        return trimesh.creation.box(extents=geometry.box.size)
    if geometry.cylinder is not None:
        return trimesh.creation.cylinder(radius=geometry.cylinder.radius,
                                         height=geometry.cylinder.length, sections=sections)
    if geometry.sphere is not None:
        return trimesh.creation.icosphere(subdivisions=subdivisions,
                                          radius=geometry.sphere.radius)
    raise ValueError('hand URDF visual without a box, cylinder or sphere')


def _link_meshes(model: HandModel, fine: bool = False
                 ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The URDF's visuals merged per link: link -> (vertices in the link frame, faces),
    tessellated coarsely (:data:`SPHERE_SUBDIVISIONS`, :data:`CYLINDER_SECTIONS`; ``fine``:
    :data:`FINE`)."""
    subdivisions, sections = FINE if fine else (SPHERE_SUBDIVISIONS, CYLINDER_SECTIONS)
    import trimesh
    import yourdfpy
    robot = yourdfpy.URDF.load(io.StringIO(hand_urdf(model)), build_scene_graph=False,
                               load_meshes=False)
    out = {}
    for name, link in robot.link_map.items():
        ms = []
        for vis in link.visuals:
            m = _primitive(vis.geometry, subdivisions, sections)
            if vis.origin is not None:
                m.apply_transform(vis.origin)
            ms.append(m)
        if not ms:
            continue
        merged = trimesh.util.concatenate(ms)
        out[name] = (np.asarray(merged.vertices, dtype=np.float32),
                     np.asarray(merged.faces, dtype=np.uint32))
    return out


class HandScene:
    """The hand's meshes in a viser scene, moved and coloured per :class:`PoseHold`."""

    def __init__(self, server, model: HandModel, root: str = '/hand',
                 fine: bool = False) -> None:
        self.server = server
        self.poses = LinkPoses(model)
        self.hold = PoseHold()
        self.handles = {}
        self._colour: dict[str, tuple] = {}
        for link, (v, f) in _link_meshes(model, fine).items():
            self.handles[link] = server.scene.add_mesh_simple(
                f'{root}/{link}', v, f, color=COLOURS['invalid'], cast_shadow=False,
                receive_shadow=False)
            self._colour[link] = COLOURS['invalid']
        self.reference = [server.scene.add_icosphere(
            f'{root}/reference/{f.lower()}', radius=REFERENCE_RADIUS,
            color=COLOURS['reference'], opacity=0.6, visible=False) for f in FINGERS]
        self._drawn: np.ndarray | None = None
        self._live = np.zeros(len(PARTS), bool)

    def forget(self) -> None:
        """Drop the held pose (a replay jumped back in time: the last valid pose seen is
        then not the last one before the new play position)."""
        self.hold = PoseHold()

    @staticmethod
    def colour(link: str, live: bool) -> tuple:
        if not live:
            return COLOURS['invalid']
        if link.endswith('_tip'):
            return COLOURS['tip']
        return COLOURS['palm'] if part_of_link(link) == 0 else COLOURS['finger']

    def show(self, angles: np.ndarray | None, valid: np.ndarray,
             reference: np.ndarray | None = None) -> np.ndarray:
        """Draw one sample; returns which parts are live (wrist, F1..F5)."""
        live = self.hold.update(angles, np.asarray(valid, dtype=bool))
        drawn = self.hold.angles
        if self._drawn is None or np.abs(drawn - self._drawn).max() > ANGLE_DEADBAND:
            for link, (wxyz, pos) in self.poses(drawn).items():
                h = self.handles.get(link)
                if h is not None:
                    h.wxyz = wxyz
                    h.position = pos
            self._drawn = drawn.copy()
        for link, h in self.handles.items():
            c = self.colour(link, bool(live[part_of_link(link)]))
            if c != self._colour[link]:
                h.color = c
                self._colour[link] = c
        for i, h in enumerate(self.reference):
            p = None if reference is None else np.asarray(reference[i], dtype=float)
            ok = p is not None and bool(np.isfinite(p).all())
            if ok:
                h.position = p
            if h.visible != ok:
                h.visible = ok
        self._live = live
        return live


def _fmt_age(age: float | None) -> str:
    if age is None or not np.isfinite(age):
        return 'no sample yet'
    if abs(age) < 1.0:
        return f'{age * 1e3:.0f} ms'
    return f'{age:.1f} s'


def status_markdown(frame: ViewFrame, live: np.ndarray) -> str:
    """The status panel's text for one frame."""
    fingers = ' '.join(f'{f} {"ok" if live[1 + i] else "**invalid**"}'
                       for i, f in enumerate(FINGERS))
    rate = '?' if frame.rate_hz is None else f'{frame.rate_hz:.0f} Hz'
    strips = ' '.join(f'{s} {frame.strips.get(s, "unknown")}' for s in STRIPS)
    if frame.age is None and frame.stamp is not None:     # replay: no wall-clock age
        head = f'**Sample:** t = {frame.stamp:.2f} s'
    else:
        head = f'**Newest sample:** {_fmt_age(frame.age)} old'
    lines = [head,
             f'**Method:** {frame.method or "?"}',
             f'**Alignment:** {frame.alignment}',
             f'**Fingers:** {fingers}',
             f'**Wrist:** {"ok" if live[0] else "**unknown**"}',
             f'**Sample rate:** {rate}',
             f'**Strips:** {strips}']
    if frame.reference_label:
        lines.append(f'**Reference (green):** {frame.reference_label}')
    if frame.note:
        lines.append(frame.note)
    return '  \n'.join(lines)


# The page's render-rate cap. viser's client renders on demand, but for 250 ms after every
# scene update: at 4 updates/s or more it renders at the browser's display rate (60 Hz)
# whatever the update rate, and with software WebGL (no GPU) as fast as the CPU allows.
# This script, run once in the page, lets requestAnimationFrame callbacks (the 3D render
# loop's, and the panel's few animations) run at most ``fps`` times a second; it is put in
# the panel as an <img> whose onerror handler runs it (viser renders the panel's HTML as
# given; <script> elements set that way are not run). Idempotent: a second copy only sets
# the rates. window.__handtrackFrameCap holds the rates and counts the batches run.
#
# The render budget (``budget``, a share of one core; 0: none): after each batch of
# callbacks that drew with WebGL, a 1-pixel readPixels waits until the browser has drawn the
# frame (in software, the GPU process's rasterisation), and the time from the batch's start
# to then is the frame's cost; the next batch then waits at least cost / budget, so that
# drawing takes at most ``budget`` of the time whatever the window, the machine or its load
# (a loaded machine draws slower, so the page backs off), but never more than 1 s (viser's
# own idle rate: the view never looks stalled because of the budget). The cost is smoothed
# over the last frames (weight 0.3 for the newest, which counts at most 4x the estimate);
# the first two frames (shader compilation) are not counted. It leaves out the compositor's
# work after the frame: chromium's CPU per frame was 0.9-1.5x the measured cost here.
#
# The render scale (``scale`` > 0): the 3D view is drawn at that fraction of the screen's
# pixel ratio, with viser's own ``?fixedDpr=`` URL parameter (software rendering costs per
# pixel; the panel's text stays sharp): a page opened without it is reloaded once with it.
# A URL that gives fixedDpr itself is left alone.
#
# The callbacks' ids are the cap's own, from 2^30 up: the browser's count from 1, and the
# page's components still hold ids the browser gave them before the cap was installed, which
# they cancel later (the panel's resize observer does); those are passed on to the browser.
# Ids from a common range made such a cancel drop a pending callback of the cap's, e.g. the
# 3D render loop's, which then never ran again: no frame, and no server message applied
# (viser applies them in that loop). A callback that throws does not keep the rest of its
# batch from running; its error is thrown again outside the batch (the page reports it).
_FRAME_CAP_JS = """(function () {
  var fps = %FPS%, budget = %BUDGET%, scale = %SCALE%;
  var q = new URLSearchParams(window.location.search);
  if (scale > 0 && !q.has('fixedDpr')) {
    q.set('fixedDpr', String(Math.round(scale * (window.devicePixelRatio || 1) * 100) / 100));
    window.location.replace(window.location.pathname + '?' + q.toString() +
                            window.location.hash);
    return;
  }
  var st = window.__handtrackFrameCap;
  if (st) { st.fps = fps; st.budget = budget; return; }
  var raf = window.requestAnimationFrame.bind(window);
  var cancel = window.cancelAnimationFrame.bind(window);
  var OWN = 1073741824;
  st = {fps: fps, budget: budget, last: -1e9, pending: new Map(), id: OWN, timer: null,
        raf: null, frames: 0, drawn: 0, cost: 0, gl: null, drew: false, px: new Uint8Array(4)};
  window.__handtrackFrameCap = st;
  [window.WebGL2RenderingContext, window.WebGLRenderingContext].forEach(function (C) {
    if (!C) return;
    ['drawElements', 'drawArrays', 'drawElementsInstanced', 'drawArraysInstanced']
      .forEach(function (f) {
        var orig = C.prototype[f];
        if (!orig) return;
        C.prototype[f] = function () { st.gl = this; st.drew = true;
                                       return orig.apply(this, arguments); };
      });
  });
  function interval() {
    var dt = 1000 / st.fps;
    return st.budget > 0 ? Math.max(dt, Math.min(1000, st.cost / st.budget)) : dt;
  }
  function run(t) {
    var t0 = performance.now();
    st.raf = null; st.last = t0; st.frames += 1; st.drew = false;
    var batch = st.pending; st.pending = new Map();
    batch.forEach(function (cb) {
      try { cb(t); } catch (e) { setTimeout(function () { throw e; }, 0); }
    });
    if (st.drew && st.gl && st.budget > 0) {
      var gl = st.gl;
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, st.px);
      var c = performance.now() - t0;
      if (st.drawn >= 2) st.cost = st.cost > 0 ? 0.7 * st.cost + 0.3 * Math.min(c, 4 * st.cost)
                                                 : c;
    }
    if (st.drew) st.drawn += 1;
    schedule();
  }
  function schedule() {
    if (st.timer !== null || st.raf !== null || st.pending.size === 0) return;
    var wait = st.last + interval() - performance.now();
    if (wait <= 4) { st.raf = raf(run); return; }
    st.timer = setTimeout(function () { st.timer = null; st.raf = raf(run); }, wait - 4);
  }
  window.requestAnimationFrame = function (cb) {
    st.id += 1; st.pending.set(st.id, cb); schedule(); return st.id;
  };
  window.cancelAnimationFrame = function (id) {
    if (id >= OWN) st.pending.delete(id); else cancel(id);
  };
})();"""


def frame_cap_html(fps: float, budget: float = 0.0, scale: float = 0.0) -> str:
    """The panel element that caps the page's render rate at ``fps``, with ``budget`` > 0
    its drawing at that share of one core and with ``scale`` > 0 draws the 3D view at that
    fraction of the screen's pixel ratio (see above)."""
    if not fps > 0:
        raise ValueError(f'frame cap must be > 0 fps, not {fps}')
    if not 0.0 <= budget <= 1.0:
        raise ValueError(f'render budget must be in [0, 1] (share of a core), not {budget}')
    if not 0.0 <= scale <= 4.0:
        raise ValueError(f'render scale must be in [0, 4], not {scale}')
    js = (_FRAME_CAP_JS.replace('%FPS%', repr(float(fps)))
          .replace('%BUDGET%', repr(float(budget))).replace('%SCALE%', repr(float(scale))))
    return (f'<img alt="" src="data:," style="display:none" '
            f'onerror="{html.escape(js, quote=True)}">')


class ViewerPage:
    """One viser server: the hand scene plus the status panel, the method switch and the
    alignment button. ``on_method(name)`` and ``on_align()`` are called from viser's
    threads; they return a short text shown under the controls. ``max_fps``: the page
    renders at most this many frames a second (None: at the browser's rate while the scene
    changes); ``render_budget`` (with ``max_fps``): the share of one core the page may
    spend drawing, lowering its frame rate below ``max_fps`` when frames are dear (0:
    none); ``render_scale`` (with ``max_fps``): the 3D view's resolution as a fraction of
    the screen's pixel ratio (0: viser's own choice). The scene is lit cheaply (no
    environment map, no shadows: see :meth:`_light`) and its meshes are coarse;
    ``viser_lighting`` and ``fine_meshes`` give viser's default lighting and trimesh's
    default tessellation instead (for the cost study of ``handtrack-bench-view
    --page-only``)."""

    def __init__(self, model: HandModel, methods: Sequence[str], host: str = '127.0.0.1',
                 port: int = 8080, title: str = 'handtrack_ros',
                 on_method: Callable[[str], str] | None = None,
                 on_align: Callable[[], str] | None = None,
                 max_fps: float | None = None, viser_lighting: bool = False,
                 fine_meshes: bool = False, render_budget: float = 0.0,
                 render_scale: float = 0.0) -> None:
        import viser
        self.server = viser.ViserServer(host=host, port=port, label=title, verbose=False)
        if not viser_lighting:
            self._light()
        self.server.gui.configure_theme(control_width='medium', show_logo=False,
                                        show_share_button=False)
        self.server.gui.main_panel.dock_right()      # the panel beside the view, not over it
        self._frame_camera(model)
        self.scene = HandScene(self.server, model, fine=fine_meshes)
        self._lock = threading.Lock()
        gui = self.server.gui
        self.status = gui.add_markdown('**Newest sample:** no sample yet')
        self.method = gui.add_dropdown('Method', tuple(methods),
                                       initial_value=tuple(methods)[0])
        self.align = gui.add_button('Start alignment', disabled=on_align is None)
        self.reply = gui.add_markdown(' ')
        self.max_fps = max_fps
        self.render_budget = render_budget
        self.render_scale = render_scale
        if max_fps is not None:
            gui.add_html(frame_cap_html(max_fps, render_budget, render_scale))
        self._on_method = on_method
        self._on_align = on_align
        self._method_shown: str | None = None
        self._method_user = False
        self.method.on_update(self._method_changed)
        self.align.on_click(self._align_clicked)
        self._text = ''
        self._text_key = ''
        self._text_sent = -1e9
        self.clock: Callable[[], float] = time.monotonic    # of the status's age period

    def _light(self) -> None:
        """Lighting at the least cost per rendered frame: without a GPU the browser renders
        in software, where viser's default image-based lighting (an environment map) makes
        each frame ~3x and its shadow cascades ~1.4x as dear (docs/viewer.md, Cost). The two
        default directional lights stay, without shadows, plus an ambient light for the
        sides they do not reach."""
        scene = self.server.scene
        scene.configure_environment_map(None)
        scene.configure_default_lights(True, cast_shadow=False)
        scene.add_light_ambient('/ambient', intensity=AMBIENT_INTENSITY)

    def _frame_camera(self, model: HandModel) -> None:
        """A fixed first view: from above the back of the hand, on the radial side and a
        little proximal, dorsal up, so that each finger and its flexion can be seen."""
        s = model.sign
        dorsal = np.array([s, 0.0, 0.0])
        centre = np.array([-0.015 * s, 0.11 * s, 0.0])
        cam = self.server.initial_camera
        cam.up = tuple(dorsal)
        cam.look_at = tuple(centre)
        cam.position = tuple(centre + np.array([0.20 * s, -0.03 * s, -0.14 * s]))

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    def _method_changed(self, _event) -> None:
        value = self.method.value
        if value == self._method_shown or self._on_method is None:
            return
        self._method_user = True
        self.reply.content = self._on_method(value)

    def _align_clicked(self, _event) -> None:
        if self._on_align is not None:
            self.reply.content = self._on_align()

    def set_reply(self, text: str) -> None:
        self.reply.content = text

    def show(self, frame: ViewFrame) -> np.ndarray:
        """Refresh the page with one frame (call at the view's frame rate)."""
        with self._lock, self.server.atomic():
            live = self.scene.show(frame.angles, frame.valid, frame.reference)
            self._status(frame, live)
            if frame.method and frame.method != self._method_shown:
                self._method_shown = frame.method
                if frame.method in self.method.options:
                    self.method.value = frame.method
        return live

    def _status(self, frame: ViewFrame, live: np.ndarray) -> None:
        """Re-send the status text when it changed: at once when more than the age (or
        the replay time) did, else every :data:`STATUS_AGE_PERIOD` s."""
        text = status_markdown(frame, live)
        if text == self._text:
            return
        key = status_markdown(replace(frame, age=None, stamp=None), live)
        now = self.clock()
        if key == self._text_key and now - self._text_sent < STATUS_AGE_PERIOD:
            return
        self.status.content = text
        self._text, self._text_key, self._text_sent = text, key, now

    def stop(self) -> None:
        self.server.stop()
