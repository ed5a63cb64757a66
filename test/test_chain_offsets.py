"""M3's online MCP flexion: the offset states' window sums (the 2d constraint's slopes on
them and the constraint 'off', ChainCorrector._with_offsets) by the compiled kernel
``chain_offsets`` equal numpy's (the reference, within 1e-12 of the largest entry), on the
windows of a benchmark-input run and variants of them (invalid samples, absent segments,
other moving times); the kernel checks its arguments. The whole M3 pipeline compiled vs
pure is test_fastframe.py's."""
import numpy as np
import pytest

from handtrack_ros.core import _fastframe, compiled
from handtrack_ros.core.chain_corrector import ChainCorrector
from handtrack_ros.core.model import load_subject
from handtrack_ros.core.pipeline import HandTracker
from handtrack_ros.tools.bench_core import bench_input

MODEL = load_subject()
TOL = 1e-12


def _windows(n: int):
    """M3's chain corrector (pure Python) and, per window of a streaming run, the
    arguments of _with_offsets and the corrector's state then."""
    imu = bench_input(n / 100.0 / 60.0 + 0.01)
    mp = pytest.MonkeyPatch()
    mp.setattr(compiled, 'kernels', None)
    try:
        tr = HandTracker(MODEL, imu.rate, method='M3', mag_rate=imu.mag_rate)
    finally:
        mp.undo()
    calls = []
    ref = ChainCorrector._with_offsets

    def record(self, out, *a):
        calls.append((tuple(x.copy() for x in a), self.x.copy(),
                      {c: e.copy() for c, e in self.enabled.items()}, self.ax_p.copy(),
                      self.ax_c.copy(), self._own_imu.copy(),
                      [t.copy() for t in self._tilt_imu]))
        return ref(self, out, *a)
    mp.setattr(ChainCorrector, '_with_offsets', record)
    try:
        for k in range(n):
            tr.update(imu.t[k], imu.gyr[k], imu.acc[k], imu.mag[k], imu.present[k])
    finally:
        mp.undo()
    cc = tr.fusion.m3.chain
    assert cc.kernels is None and cc.E == 6 and cc.n_tilt == 2, (cc.E, cc.n_tilt)
    return cc, calls


def _restore(cc, state):
    cc.x, cc.enabled, cc.ax_p, cc.ax_c, cc._own_imu, cc._tilt_imu = state


def _variants(rng, a):
    qa, gyr, valid, tau = a
    yield a
    v = valid.copy()
    v[rng.random(v.shape) < 0.2] = False
    yield qa, gyr, v, tau
    q, v = qa.copy(), valid.copy()
    gone = rng.choice(17, size=4, replace=False)
    q[:, gone] = np.nan
    v[:, gone[:2]] = False
    yield q, gyr, v, tau
    yield qa, gyr, valid, rng.uniform(0.0, 1.0, tau.shape)


def _js(cc):
    js = np.flatnonzero(cc.uses['2d']) if cc.n_tilt else cc.off_j
    return js[cc.enabled['2d'][js]]


@pytest.fixture(scope='module')
def run():
    return _windows(1500)


@pytest.mark.filterwarnings('ignore:invalid value:RuntimeWarning')
def test_offset_sums_compiled_equal_numpy(run):
    cc, calls = run
    rng = np.random.default_rng(5)
    used = np.zeros(2)
    assert len(calls) >= 8
    for i, (a, *state) in enumerate(calls):
        _restore(cc, state)
        js = _js(cc)
        for k, args in enumerate(_variants(rng, a)):
            ref = cc._offset_sums_numpy(js, *args)
            got = cc._offset_sums_compiled(_fastframe, js, *args)
            for name, u, w in zip(('Ye', 'ye', 'Yo', 'yo', 'ro', 'no'), ref, got):
                what = f'window {i} variant {k} {name}'
                assert u.shape == w.shape and u.dtype == w.dtype, what
                assert np.isfinite(w).all(), what
                scale = max(1.0, np.abs(u).max())
                assert np.abs(u - w).max() <= TOL * scale, (what, np.abs(u - w).max())
            used += [np.abs(ref[0]).max() > 0, ref[5].sum() > 0]
    assert (used > 5).all(), used          # both sums were exercised


def test_chain_offsets_bad_arguments_raise(run):
    cc, calls = run
    a, *state = calls[-1]
    _restore(cc, state)
    js = _js(cc)
    qa, gyr, valid, tau = a
    cc._offset_sums_compiled(_fastframe, js, qa, gyr, valid, tau)
    with pytest.raises(ValueError):             # rows of 16 segments
        cc._offset_sums_compiled(_fastframe, js, qa[:, :16], gyr, valid, tau)
    with pytest.raises(ValueError):             # moving times of 15 joints
        cc._offset_sums_compiled(_fastframe, js, qa, gyr, valid, tau[:, :15])
    slot0 = cc.slot
    cc.slot = cc.slot.copy()
    cc.slot[js[0]] = cc.off_j.size              # no such own offset
    with pytest.raises(ValueError, match='table'):
        cc._offset_sums_compiled(_fastframe, js, qa, gyr, valid, tau)
    cc.slot = slot0
    with pytest.raises(TypeError):
        _fastframe.chain_offsets(qa)
