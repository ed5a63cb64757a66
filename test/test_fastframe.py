"""The compiled per-frame kernels (handtrack_ros/core/_fastframe.c) give the numbers of the
pure-Python code they replace, which stays the reference: the frame solver within 1e-12
(same NaN pattern and flags), the fusion loop and M3's heading rotation bit for bit, M3's
sub-block measurements within 1e-12 (the whole M3 pipeline within 1e-10).

The extension is imported directly: where it was not built (no C compiler at install
time) these tests fail, they do not skip."""
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from handtrack_ros.core import _fastframe, compiled
from handtrack_ros.core import pipeline as P
from handtrack_ros.core.chain_corrector import ChainCorrector
from handtrack_ros.core.model import load_subject
from handtrack_ros.core.fusion import SegmentFusion
from handtrack_ros.core.pipeline import HandTracker, SolverStage, run_batch
from handtrack_ros.tools.bench_core import bench_input
from test_batch_stream import synthetic_imu
from test_fusion_subset import _session as subset_session

MODEL = load_subject()
TOL = 1e-12


def _same(a, b, what=''):
    """Equal NaN/inf pattern and flags, finite values within TOL (relative above 1)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype, what
    if a.dtype == bool:
        np.testing.assert_array_equal(a, b, err_msg=what)
        return
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=what)
    np.testing.assert_array_equal(np.isinf(a), np.isinf(b), err_msg=what)
    fin = np.isfinite(a)
    if fin.any():           # relative to the size (frames far from unit norm, method B)
        err = np.abs(a[fin] - b[fin]) / np.maximum(1.0, np.abs(b[fin]))
        assert err.max() <= TOL, (what, err.max())


def _solvers():
    st = SolverStage(MODEL)
    fast = P._FrameSolver(st.kin, st._tab, kernels=_fastframe)
    pure = P._FrameSolver(st.kin, st._tab, kernels=None)
    assert fast.kernel is not None and pure.kernel is None
    return fast, pure


def _random_frames(rng, n):
    """Unit quaternions, with absent segments (NaN rows), a missing forearm, NaN and inf
    components, and a few far from unit norm."""
    out = []
    for i in range(n):
        q = rng.normal(size=(17, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        if i % 3 == 0:
            q[rng.choice(17, size=rng.integers(1, 6), replace=False)] = np.nan
        if i % 5 == 1:
            q[rng.integers(17), rng.integers(4)] = np.inf
        if i % 5 == 2:
            q[rng.integers(17), rng.integers(4)] = -np.inf
        if i % 7 == 3:
            q[0] = np.nan                       # no forearm: the wrist is the identity
        if i % 11 == 4:
            q[1] = np.nan                       # no hand
        if i % 13 == 5:
            q *= rng.uniform(0.2, 3.0, (17, 1))
        out.append(q)
    return out


def _alignment(rng):
    w = rng.normal(size=4)
    return P.Alignment(rng.uniform(-np.pi, np.pi, 17), w / np.linalg.norm(w))


@pytest.mark.parametrize('method', list(P.METHODS))
@pytest.mark.filterwarnings('ignore:invalid value:RuntimeWarning')
def test_frame_solver_random_frames(method):
    fast, pure = _solvers()
    rng = np.random.default_rng(15)
    spec = P.METHODS[method]
    als = [_alignment(rng) for _ in range(3)]
    flagged = 0
    for i, q in enumerate(_random_frames(rng, 150)):
        al = als[i % 3] if spec.align else None
        a = fast.solve(q, al, spec)
        b = pure.solve(q, al, spec)
        for x, y, name in zip(a, b, ('tips', 'valid', 'angles', 'poses')):
            _same(x, y, f'{method} frame {i} {name}')
        flagged += int((~a[1]).sum())
    assert flagged > 0          # the frames did exercise invalid fingers


def test_frame_solver_absent_forearm_and_full_frame():
    fast, pure = _solvers()
    rng = np.random.default_rng(3)
    q = _random_frames(rng, 1)[0]
    q = np.nan_to_num(q, nan=0.5)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    spec = P.METHODS['M2']
    al = _alignment(rng)
    a = fast.solve(q, al, spec)
    assert a[1].all() and np.isfinite(a[2]).all() and np.isfinite(a[3]).all()
    q[0] = np.nan
    a, b = fast.solve(q, al, spec), pure.solve(q, al, spec)
    assert np.isnan(a[2][:2]).all() and np.isfinite(a[2][2:]).all()
    for x, y in zip(a, b):
        _same(x, y)
    # a non-contiguous input is taken as the numpy path takes it
    qf = np.asfortranarray(q)
    for x, y in zip(fast.solve(qf, al, spec), pure.solve(qf, al, spec)):
        _same(x, y)


@pytest.fixture(scope='module')
def runs():
    """The streaming pipeline on a recording with gaps and faults, compiled and pure."""
    imu = synthetic_imu()
    imu.gyr[500, 4, 0] = 1e6
    imu.gyr[520:523, 0, 1] = np.inf
    imu.gyr[600:700, 9] = np.nan
    imu.acc[700, 2, 1] = 1e3
    imu.mag[800, 12] = np.inf
    imu.present[650:720, 5:8] = False
    mp = pytest.MonkeyPatch()
    try:
        mp.setattr(compiled, 'kernels', None)
        pure = HandTracker(MODEL, imu.rate, mag_rate=imu.mag_rate)
    finally:
        mp.undo()
    mp.setattr(compiled, 'kernels', _fastframe)
    try:
        fast = HandTracker(MODEL, imu.rate, mag_rate=imu.mag_rate)
    finally:
        mp.undo()
    assert pure.solver.frame.kernel is None and pure.fusion.kernels is None
    assert pure.fusion.fusion.kernels is None
    assert fast.solver.frame.kernel is not None and fast.fusion.kernels is _fastframe
    assert fast.fusion.fusion.kernels is _fastframe
    methods = ('B', 'M1', 'M2', 'M3')
    out = []
    for k in range(len(imu)):
        args = (imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k])
        fq = fast.fusion.update(*args)
        pq = pure.fusion.update(*args)
        if fq[4] is not None:
            fast.solver.on_initial_pose(fq[4], fq[0], fq[1], fq[2])
            pure.solver.on_initial_pose(pq[4], pq[0], pq[1], pq[2])
        fr = {m: fast.solver.update(fq[0], fq[1], m, fq[2]) for m in methods}
        pr = {m: pure.solver.update(pq[0], pq[1], m, pq[2]) for m in methods}
        out.append((fq, pq, fr, pr))
    return out


def test_streaming_fusion_bit_identical(runs):
    m3_rows = 0
    for k, (fq, pq, _, _) in enumerate(runs):
        for i in (0, 1, 3):                     # q6, q9, valid
            np.testing.assert_array_equal(fq[i], pq[i], err_msg=f'sample {k} output {i}')
        assert (fq[2] is None) == (pq[2] is None)
        if fq[2] is not None:
            _same(fq[2], pq[2], f'sample {k} q_m3')
            m3_rows += int(np.isfinite(fq[2][:, 0]).sum())
    assert m3_rows > 1000


def test_streaming_methods_equal(runs):
    valid = {m: 0 for m in P.METHODS}
    for k, (_, _, fr, pr) in enumerate(runs):
        for m in fr:
            a, b = fr[m], pr[m]
            for name in ('fingertips', 'valid', 'joint_angles', 'poses'):
                _same(getattr(a, name), getattr(b, name), f'sample {k} {m} {name}')
            valid[m] += int(a.valid.sum())
    # every method produced valid fingertips, and some were flagged invalid
    assert all(v > 500 for v in valid.values()), valid
    assert min(valid.values()) < 5 * len(runs)


def test_rotate_heading_bit_identical():
    rng = np.random.default_rng(7)
    h = rng.uniform(-4, 4, 17)
    c, s = np.cos(0.5 * h)[:, None], np.sin(0.5 * h)[:, None]
    q = rng.normal(size=(17, 4))
    q[3] = np.nan
    q[5, 2] = np.inf
    out = np.empty((17, 4))
    _fastframe.rotate_heading(c, s, q, out, 17)
    with np.errstate(invalid='ignore'):
        np.testing.assert_array_equal(out, P.rotate_heading(c, s, q))


def test_heading_mounted_within_rounding():
    rng = np.random.default_rng(8)
    fs = P.FusionStage(MODEL, 100.0)
    w = rng.normal(size=(17, 4))
    fs.mount = w / np.linalg.norm(w, axis=1, keepdims=True)
    fs._mount_right = P._right_matrices(fs.mount)
    q6 = rng.normal(size=(17, 4))
    q6[4] = np.nan
    corr = rng.uniform(-0.3, 0.3, 16)
    fs.kernels = _fastframe
    a = fs._heading_mounted(corr, q6)
    fs.kernels = None
    fs._m3_key = b''
    b = fs._heading_mounted(corr, q6)
    _same(a, b)
    assert np.isnan(a[4]).all() and np.isfinite(a[np.arange(17) != 4]).all()


def test_bad_arguments_raise():
    fast, _ = _solvers()
    k = fast.kernel
    out = (np.empty((5, 3)), np.empty(5, dtype=bool), np.empty(23), np.empty((17, 8)))
    with pytest.raises(ValueError):
        k.solve(np.zeros((16, 4)), fast._t, True, *out)
    with pytest.raises(ValueError):             # valid must be bool
        k.solve(np.zeros((17, 4)), fast._t, True, out[0], np.empty(5), out[2], out[3])
    with pytest.raises(TypeError):              # read-only output
        ro = np.empty((5, 3))
        ro.flags.writeable = False
        k.solve(np.zeros((17, 4)), fast._t, True, ro, *out[1:])
    with pytest.raises(TypeError):
        k.solve(np.zeros((17, 4)))
    with pytest.raises(ValueError):
        _fastframe.rotate_heading(np.zeros(17), np.zeros(17), np.zeros((16, 4)),
                                  np.empty((17, 4)), 17)

    def boom(*_):
        raise RuntimeError('filter failed')
    with pytest.raises(RuntimeError, match='filter failed'):
        _fastframe.feed([(boom, None, None, None)], [boom], [boom], np.empty((1, 4)),
                        np.empty((1, 4)))


def _tracker(kernels, *args, **kw):
    """A HandTracker whose every stage was built with ``kernels`` (None: pure Python)."""
    mp = pytest.MonkeyPatch()
    mp.setattr(compiled, 'kernels', kernels)
    try:
        return HandTracker(*args, **kw)
    finally:
        mp.undo()


def _chain_blocks(imu, n, **kw):
    """M3's chain corrector and, per block measurement of a streaming M3 run (numpy path)
    over the first n samples, its arguments and the corrector's state then."""
    tr = _tracker(None, MODEL, imu.rate, method='M3', mag_rate=imu.mag_rate, **kw)
    assert tr.fusion.m3.kernels is None
    calls = []
    ref = ChainCorrector._measure_numpy

    def record(self, *a):
        calls.append((tuple(x.copy() if isinstance(x, np.ndarray) else x for x in a),
                      self.x.copy(), {c: e.copy() for c, e in self.enabled.items()},
                      self.ax_p.copy(), self.ax_c.copy()))
        return ref(self, *a)
    mp = pytest.MonkeyPatch()
    mp.setattr(ChainCorrector, '_measure_numpy', record)
    try:
        for k in range(n):
            tr.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k])
    finally:
        mp.undo()
    cc = tr.fusion.m3.chain
    assert calls and cc.kernels is None
    return cc, calls


@pytest.fixture(scope='module')
def session():
    from handtrack_ros.sim.virtual_hand import simulate
    return simulate('F-F2', 'lab', seed=1)


def _variants(rng, a):
    """The recorded arguments, and the same with invalid samples, NaN rates d samples
    before, absent segments (NaN orientation, flagged or not), other moving times and
    another reference sample."""
    qa, gyr, acc, prev, valid, tau, ref = a
    n = qa.shape[0]
    yield a
    v = valid.copy()
    v[rng.random(v.shape) < 0.2] = False
    yield qa, gyr, acc, prev, v, tau, ref
    pv = prev.copy()
    pv[rng.random(pv.shape[:2]) < 0.3] = np.nan
    yield qa, gyr, acc, pv, valid, tau, ref
    q, v = qa.copy(), valid.copy()
    gone = rng.choice(17, size=4, replace=False)
    q[:, gone] = np.nan
    v[:, gone[:2]] = False
    q[n // 2:, 0] = np.nan                      # the forearm lost mid-block
    yield q, gyr, acc, prev, v, tau, ref
    yield qa, gyr, acc, prev, valid, rng.uniform(0.0, 1.0, tau.shape), qa[n // 2]


def _restore(cc, state):
    cc.x, cc.enabled, cc.ax_p, cc.ax_c = state


@pytest.mark.filterwarnings('ignore:invalid value:RuntimeWarning')
def test_chain_measure_real_blocks(session):
    """Compiled vs numpy block measurement of M3's chain corrector on the blocks of two
    tracker runs (the benchmark's input and a simulated session), at the corrector's
    state of each block, and on variants of them: within 1e-12, and the blocks did use
    each constraint."""
    rng = np.random.default_rng(21)
    used = np.zeros(3)
    runs = [_chain_blocks(bench_input(0.25), 1500),
            _chain_blocks(session.imu, len(session.imu), ipa_window=session.initial_pose)]
    for r, (cc, calls) in enumerate(runs):
        for i, (a, *state) in enumerate(calls):
            _restore(cc, state)
            for k, args in enumerate(_variants(rng, a)):
                x, ex = cc._measure_numpy(*args)
                y, ey = cc._measure_compiled(_fastframe, *args)
                for c in x:
                    for name, u, w in zip(('Y', 'y', 'r', 'n'), x[c], y[c]):
                        _same(w, u, f'run {r} block {i} variant {k} {c} {name}')
                if ex is not None:
                    _same(ey, ex, f'run {r} block {i} variant {k} ex')
                used += [x[c][0][:, 0, 0].sum() > 0 for c in ('hinge', '2d', 'acc')]
    assert (used > 10).all(), used
    cc, calls = runs[1]
    assert {c[0][0].shape[0] for c in calls} >= {cc.sub}


def _m3_fingertips(imu, kernels, n, ipa_window):
    batch = _tracker_batch(imu, kernels, ipa_window)
    tr = _tracker(kernels, MODEL, imu.rate, method='M3', mag_rate=imu.mag_rate,
                  ipa_window=ipa_window)
    assert (tr.fusion.m3.kernels is None) == (kernels is None)
    stream = np.array([tr.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k],
                                 imu.present[k]).fingertips for k in range(n)])
    return batch.fingertips[:n], stream, tr.fusion.m3


def _tracker_batch(imu, kernels, ipa_window):
    mp = pytest.MonkeyPatch()
    mp.setattr(compiled, 'kernels', kernels)
    try:
        return run_batch(imu, MODEL, ('M3',), ipa_window=ipa_window)['M3']
    finally:
        mp.undo()


def test_m3_pipeline_compiled_equals_pure(session):
    """The whole M3 pipeline, batch and streaming, compiled vs pure Python: fingertips
    within 1e-10 (the corrector did correct), and batch = streaming on each."""
    imu = session.imu
    n = len(imu)
    fb, fs, fhc = _m3_fingertips(imu, _fastframe, n, session.initial_pose)
    pb, ps, phc = _m3_fingertips(imu, None, n, session.initial_pose)
    assert np.abs(fhc.delta).max() > 1e-3 and np.abs(fhc.beta).max() > 1e-3
    np.testing.assert_allclose(fhc.delta, phc.delta, rtol=0, atol=1e-10)
    ok = np.isfinite(pb)
    assert ok.mean() > 0.9
    for a, b in ((fb, pb), (fs, ps), (fs, fb), (ps, pb)):
        np.testing.assert_array_equal(np.isfinite(a), ok)
        np.testing.assert_allclose(a[ok], b[ok], rtol=0, atol=1e-10)


def test_chain_measure_bad_arguments_raise(session):
    cc, calls = _chain_blocks(session.imu, 700, ipa_window=session.initial_pose)
    a, *state = calls[-1]
    _restore(cc, state)
    qa, gyr, acc, prev, valid, tau, ref = a
    cc._measure_compiled(_fastframe, qa, gyr, acc, prev, valid, tau, ref)
    with pytest.raises(ValueError):             # rows of 16 segments
        cc._measure_compiled(_fastframe, qa[:, :16], gyr, acc, prev, valid, tau, ref)
    with pytest.raises(ValueError):
        cc._measure_compiled(_fastframe, qa, gyr, acc, prev, valid, tau[:, :15], ref)
    par0 = cc.par
    cc.par = cc.par.copy()
    cc.par[3] = 17
    with pytest.raises(ValueError, match='table'):
        cc._measure_compiled(_fastframe, qa, gyr, acc, prev, valid, tau, ref)
    cc.par = par0
    n, S, J, k = qa.shape[0], cc.S, cc.J, 4
    table = np.stack([cc.par, cc.chi, cc.enabled['hinge'], cc.enabled['2d'],
                      cc.enabled['acc']], -1).astype(float)
    c = np.ascontiguousarray
    args = [qa, gyr, acc, prev, valid, tau, c(cc.x), table, c(cc.ax_p), c(cc.ax_c),
            c(cc.n_imu), c(cc.cos2), c(cc.r_p), c(cc.r_c), c(ref)]
    par = (0.3, 0.2, 0.08, 0.08, 0.2, 0.3, 100.0, 1.0, 1.0)
    out = [np.empty((3, J, k, k)), np.empty((3, J, k)), np.empty((3, J)), np.empty((3, J)),
           np.empty(J)]
    _fastframe.chain_measure(*args, par, *out, n, (S, J))
    out[2].flags.writeable = False
    with pytest.raises(TypeError):              # read-only output
        _fastframe.chain_measure(*args, par, *out, n, (S, J))
    out[2] = np.empty((3, J))
    with pytest.raises(ValueError):             # valid must be bool
        _fastframe.chain_measure(*args[:4], valid * 1.0, *args[5:], par, *out, n, (S, J))
    with pytest.raises(ValueError):             # outputs sized for the mounting headings
        _fastframe.chain_measure(*args, par[:8] + (0.0,), *out, n, (S, J))
    with pytest.raises(TypeError):
        _fastframe.chain_measure(*args, par[:6], *out, n, (S, J))
    with pytest.raises(TypeError):
        _fastframe.chain_measure(*args, ('x',) * 9, *out, n, (S, J))
    with pytest.raises(ValueError):
        _fastframe.chain_measure(*args, par, *out, 0, (S, J))
    with pytest.raises(ValueError):             # n must match the arrays
        _fastframe.chain_measure(*args, par, *out, n + 1, (S, J))
    with pytest.raises(ValueError):
        _fastframe.chain_measure(*args, par, *out, n, (S, 0))
    with pytest.raises(TypeError):
        _fastframe.chain_measure(*args)


def _active(env_value):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop(compiled.PURE_ENV, None)
    if env_value is not None:
        env[compiled.PURE_ENV] = env_value
    code = ('from handtrack_ros.core import compiled\n'
            'from handtrack_ros.core.model import load_subject\n'
            'from handtrack_ros.core.pipeline import HandTracker\n'
            'tr = HandTracker(load_subject(), 100.0)\n'
            'print(compiled.kernels is None, tr.solver.frame.kernel is None,\n'
            '      tr.fusion.kernels is None, tr.fusion.fusion.kernels is None,\n'
            '      tr.fusion.m3.kernels is None)\n'
            'print(compiled.ACTIVE)\n')
    r = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                       text=True, cwd=str(ROOT), timeout=60)
    assert r.returncode == 0, r.stderr
    flags, active = r.stdout.strip().split('\n')
    return flags.split(), active


def test_environment_variable_forces_pure_python():
    flags, active = _active('1')
    assert flags == ['True'] * 5
    assert active.startswith('pure Python') and compiled.PURE_ENV in active
    flags, active = _active(None)
    assert flags == ['False'] * 5 and active.startswith('compiled')
    flags, _ = _active('0')
    assert flags == ['False'] * 5


# ---------------------------------------------------------------- the fusion's clean sample
def _fusion(kernels, **kw):
    """A SegmentFusion built with ``kernels`` (None: pure Python)."""
    mp = pytest.MonkeyPatch()
    mp.setattr(compiled, 'kernels', kernels)
    try:
        return SegmentFusion(100.0, 50.0, **kw)
    finally:
        mp.undo()


def _switching_session():
    """Segments absent from the start, appearing, going missing after being tracked (short
    gaps bridged, a long one re-initialising), NaN and inf rows on absent segments, NaN
    magnetometer rows on present ones, rejected samples and a few inputs of another
    dtype, in that order of samples."""
    gyr, acc, mag, present = subset_session(n=420)
    gyr[30, 9] = np.inf                     # absent segments' rows are not looked at
    acc[40, 10, 1] = -np.inf
    mag[50, 11] = 1e9
    mag[60, 2, 0] = np.nan                  # one NaN component: the whole row is no sample
    acc[330, 4, 2] = 1e3                    # a rejected acc, a rejected mag
    mag[340, 1] = np.inf
    return gyr, acc, mag, present


def _state(f):
    """The counters and tracking state after a sample (what the fault paths look at)."""
    names = ('counts', 'held', 'missed', 'resets', 'reset_now', '_has_last', '_last', '_run')
    rej, miss = f.rejected, f.absent_now
    return ([getattr(f, n).copy() for n in names]
            + [None if rej is None else np.array(rej), None if miss is None else miss.copy()])


def test_fusion_sample_compiled_equals_pure():
    gyr, acc, mag, present = _switching_session()
    fast, pure = _fusion(_fastframe), _fusion(None)
    assert fast._sample is not None and pure._sample is None
    taken = np.full(len(gyr), -2)           # -2: not called (a run of rejected samples)
    sample = fast._sample
    now = [0]

    def counted(*a):
        taken[now[0]] = r = sample(*a)
        return r
    fast._sample = counted
    for k in range(len(gyr)):
        now[0] = k
        args = (gyr[k], acc[k], mag[k], present[k])
        if k in (80, 81, 260):              # float32 rows: the Python path converts them
            args = tuple(v.astype(np.float32) for v in args[:3]) + args[3:]
        fo, po = fast.update(*args), pure.update(*args)
        for i in range(3):
            np.testing.assert_array_equal(fo[i], po[i], err_msg=f'sample {k} output {i}')
        for i, (a, b) in enumerate(zip(_state(fast), _state(pure))):
            assert (a is None) == (b is None), (k, i)
            if a is not None:
                np.testing.assert_array_equal(a, b, err_msg=f'sample {k} state {i}')
    # the compiled sample ran for most samples, fed exactly the present segments when it
    # did, and left the others (faults, missing tracked segments, float32) to Python
    fed = taken >= 0
    assert fed.sum() > 0.8 * len(gyr) and (taken == -1).sum() >= 6 and (taken == -2).any()
    np.testing.assert_array_equal(taken[fed], present[fed].sum(1))
    assert (taken[[80, 81, 260, 320, 330, 340]] == -1).all()
    assert pure.held[2] == 3 and pure.resets[7] == 1 and pure.counts.sum() >= 3


def test_fusion_sample_absent_segments_cost_nothing():
    """16 of 17 absent from the start, NaN rows: the compiled sample does everything (the
    Python paths are never entered) and the absent filters are never touched."""
    gyr, acc, mag, present = subset_session()
    gyr[320, 0] = 0.1                       # no rejection: clean samples only
    present[:] = False
    present[:, 1] = True
    for v in (gyr, acc, mag):
        v[:, 2:] = np.nan
        v[:, 0] = np.nan
    fast, fresh = _fusion(_fastframe), _fusion(None)

    def boom(*_):
        raise AssertionError('the Python path ran')
    fast._update_subset = fast._update_checked = boom
    pure = _fusion(None)
    for k in range(len(gyr)):
        fo = fast.update(gyr[k], acc[k], mag[k], present[k])
        po = pure.update(gyr[k], acc[k], mag[k], present[k])
        for i in range(3):
            np.testing.assert_array_equal(fo[i], po[i], err_msg=f'sample {k} output {i}')
        assert np.isnan(fo[0][present[k] == 0]).all() and np.isfinite(fo[0][1]).all()
    for s in [0] + list(range(2, 17)):
        np.testing.assert_array_equal(fast.filters[s].getQuat6D(),
                                      fresh.filters[s].getQuat6D())
    assert not fast.counts.any() and not fast.missed.any()
    assert fast._has_last.tolist() == [s == 1 for s in range(17)]


def test_fusion_kernel_bad_arguments_raise():
    f = _fusion(_fastframe)
    good = (f._buf, np.ascontiguousarray(f._fast), f._has_last, f._last, f._feeds, f._get6,
            f._get9)
    with pytest.raises(ValueError):                 # has_last must be bool
        _fastframe.FusionKernel(*good[:2], np.zeros(17), *good[3:])
    with pytest.raises(ValueError):
        _fastframe.FusionKernel(np.zeros((2, 17, 3)), *good[1:])
    with pytest.raises(TypeError):
        _fastframe.FusionKernel(*good[:4], good[4][:16], *good[5:])
    k = _fastframe.FusionKernel(*good)
    z3, pres, out = np.zeros((17, 3)), np.ones(17, dtype=bool), np.empty((17, 4))
    with pytest.raises(TypeError):
        k.sample(z3, z3, z3, pres)
    ro = np.empty((17, 4))
    ro.flags.writeable = False
    acc = np.tile([0.0, 0.0, 9.81], (17, 1))
    with pytest.raises(TypeError):                  # read-only output
        k.sample(z3, acc, z3, pres, ro, out)
    # what the Python path takes (no error): a list, another dtype, another size
    assert k.sample(z3.tolist(), acc, z3, pres, out, out) == -1
    assert k.sample(z3, acc, z3, pres.astype(np.int8), out, out) == -1
    assert k.sample(z3[:16], acc, z3, pres, out, out) == -1
    assert k.sample(z3, acc, z3, pres, out, out.copy()) == 17

    def boom(*_):
        raise RuntimeError('filter failed')
    feeds = [(boom,) + t[1:] for t in f._feeds]
    k = _fastframe.FusionKernel(*good[:4], feeds, *good[5:])
    with pytest.raises(RuntimeError, match='filter failed'):
        k.sample(z3, acc, z3, pres, out, out.copy())


def test_fusion_with_an_older_extension_takes_the_python_paths():
    """An extension built from an older source (``feed`` but no ``FusionKernel``): the
    fusion still runs, with the same numbers."""
    class Older:
        feed = staticmethod(_fastframe.feed)
    gyr, acc, mag, present = _switching_session()
    old, pure = _fusion(Older), _fusion(None)
    assert old._sample is None and old.kernels is Older
    for k in range(0, 200):
        args = (gyr[k], acc[k], mag[k], present[k])
        for a, b in zip(old.update(*args), pure.update(*args)):
            np.testing.assert_array_equal(a, b, err_msg=f'sample {k}')


def test_bench_presence_scaling_fits_the_stage_cost():
    """bench_core's scaling section: the subset input has exactly the named segments
    present, and the fit sees 17 present segments cost more than 1 (about 6x the work)."""
    from handtrack_ros.tools.bench_core import presence_scaling, subset_input
    imu = bench_input(0.13)     # minutes: the 500 warm-up frames and 200 timed
    sub = subset_input(imu, [0, 5])
    assert sub.present[:, [0, 5]].all() and sub.present.sum() == 2 * len(imu.t)
    assert np.isnan(sub.gyr[:, 1]).all() and np.isfinite(sub.gyr[:, 5]).all()
    lines = presence_scaling(load_subject(), imu, 200, 1, counts=(1, 17))
    assert len(lines) == 3 and lines[-1].lstrip().startswith('fit:')
    one = float(lines[0].split(':')[1].split()[0])
    full = float(lines[1].split(':')[1].split()[0])
    assert full > 2 * one
