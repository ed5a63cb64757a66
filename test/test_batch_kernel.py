"""The compiled batch solver (``FrameKernel.solve_batch``) against the numpy batch steps of
``SolverStage._solve`` (the reference): equal NaN / inf patterns and flags, values within
1e-12 (relative above 1), for all four methods, several alignments, absent segments, a
missing forearm or hand, NaN and inf components and non-unit quaternions; and the whole
batch solver stage (pieces between initial poses) compiled against pure Python."""
from __future__ import annotations

import numpy as np
import pytest

from handtrack_ros.core import _fastframe
from handtrack_ros.core import pipeline as P
from handtrack_ros.core.alignment import IpaEvent
from handtrack_ros.core.model import load_subject
from handtrack_ros.core.pipeline import SolverStage
from test_batch_stream import synthetic_imu
from test_fastframe import _alignment, _random_frames, _same

MODEL = load_subject()


def _stages():
    fast = SolverStage(MODEL)
    fast.frame = P._FrameSolver(fast.kin, fast._tab, kernels=_fastframe)
    pure = SolverStage(MODEL)
    pure.frame = P._FrameSolver(pure.kin, pure._tab, kernels=None)
    assert fast._batch_kernel is not None and pure._batch_kernel is None
    return fast, pure


def _outputs(n):
    return (np.full((n, 5, 3), 7.0), np.zeros((n, 5), dtype=bool), np.full((n, 23), 7.0),
            np.full((n, 17, 8), 7.0))


@pytest.mark.parametrize('method', list(P.METHODS))
@pytest.mark.filterwarnings('ignore:invalid value:RuntimeWarning')
def test_solve_batch_random_frames(method):
    fast, pure = _stages()
    rng = np.random.default_rng(21)
    spec = P.METHODS[method]
    q = np.array(_random_frames(rng, 300))            # (300, 17, 4), n > _SMALL_N
    flagged = nan_wrist = 0
    for al in ([_alignment(rng) for _ in range(3)] if spec.align else [None]):
        a = _outputs(len(q))
        fast._solve_compiled(q, al, spec, a)
        b = pure._solve(q, al, spec)
        for x, y, name in zip(a, b, ('tips', 'valid', 'angles', 'poses')):
            _same(x, y, f'{method} {name}')
        flagged += int((~a[1]).sum())
        nan_wrist += int(np.isnan(a[2][:, 0]).sum())
        assert np.isfinite(a[0]).any() and a[1].any()
    assert flagged > 0 and nan_wrist > 0     # invalid fingers and missing forearms were met


def test_solve_batch_clean_frames_all_valid():
    fast, pure = _stages()
    rng = np.random.default_rng(5)
    q = rng.normal(size=(64, 17, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    spec = P.METHODS['M2']
    al = _alignment(rng)
    a = _outputs(len(q))
    fast._solve_compiled(q, al, spec, a)
    assert a[1].all() and np.isfinite(a[2]).all() and np.isfinite(a[3]).all()
    for x, y in zip(a, pure._solve(q, al, spec)):
        _same(x, y)
    # the joint limits hold for the constrained methods
    t = fast._tab
    lo = t.lo[t.dof_from_slots, 0]
    hi = t.hi[t.dof_from_slots, 0]
    assert (a[2] >= lo).all() and (a[2] <= hi).all()
    # B is not constrained: some angle leaves its limits on random frames
    b = _outputs(len(q))
    fast._solve_compiled(q, None, P.METHODS['B'], b)
    assert ((b[2] < lo) | (b[2] > hi)).any()


@pytest.mark.filterwarnings('ignore:invalid value:RuntimeWarning')
def test_batch_stage_compiled_equals_pure():
    """SolverStage.batch on a fused recording (faults, an unplugged strip, M3 on) with a
    second initial pose later on: compiled and numpy alike piece by piece, the rows before
    the first initial pose invalid for the aligned methods."""
    imu = synthetic_imu()
    imu.gyr[600:700, 9] = np.nan                  # re-initialised, pending
    fs = P.FusionStage(MODEL, imu.rate, imu.mag_rate, m3=True, ipa_window=(0.0, 3.0))
    fb = fs.batch(imu)
    assert len(fb.events) == 1
    ev = fb.events[0]
    fb.events.append(IpaEvent(index=1100, start=1000, bias=ev.bias,
                              segments=np.ones(17, dtype=bool)))
    fast, pure = _stages()
    for m in P.METHODS:
        a, b = fast.batch(fb, m), pure.batch(fb, m)
        for name in ('fingertips', 'valid', 'joint_angles', 'poses', 'aligned'):
            _same(getattr(a, name), getattr(b, name), f'{m} {name}')
        assert a.valid[ev.index:].any() and not a.valid[650:700].all()
        if P.METHODS[m].align:
            assert not a.valid[:ev.index].any() and np.isnan(a.poses[:ev.index]).all()
            # the second piece is aligned afresh: it differs from one alignment throughout
            one = P.FusionBatch(fb.out, fb.events[:1], fb.quat_m3)
            c = fast.batch(one, m)
            _same(c.fingertips[:1100], a.fingertips[:1100])
            assert np.nanmax(np.abs(c.fingertips[1100:] - a.fingertips[1100:])) > 1e-6


def test_solve_batch_bad_arguments_raise():
    fast, _ = _stages()
    kern = fast._batch_kernel
    q = np.zeros((3, 17, 4))
    tips, valid, angles, poses = _outputs(3)
    with pytest.raises(ValueError):
        kern.solve_batch(q, None, True, False, tips, valid, angles, poses, 4)     # n
    with pytest.raises(ValueError):
        kern.solve_batch(q, np.zeros(49), True, False, tips, valid, angles, poses, 3)
    with pytest.raises(ValueError):
        kern.solve_batch(q, None, False, True, tips, valid, angles, poses, 3)     # hinge
    with pytest.raises(TypeError):
        kern.solve_batch(q[:, :, ::2], None, True, False, tips, valid, angles, poses, 3)
    with pytest.raises(ValueError):
        kern.solve_batch(q, None, True, False, tips, valid.astype(float), angles, poses, 3)
    with pytest.raises(TypeError):
        kern.solve_batch(q, None, True, False, tips, valid, angles, poses)
    kern.solve_batch(q[:0], None, True, False, tips[:0], valid[:0], angles[:0], poses[:0], 0)


def test_bench_batch_stages_add_up_and_unwrap():
    """handtrack-bench-core's batch split: the stages of one run add up to its time, the
    filters' calls are counted, and the wrapped methods are the classes' own afterwards."""
    from handtrack_ros.core import fusion as F
    from handtrack_ros.tools import bench_core as B
    imu = B.bench_input(0.2)
    before = (F.SegmentFusion.__dict__['batch'], P.SolverStage.__dict__['batch'],
              P.detect_batch)
    with B._BatchTimers() as tm:
        t0 = B.time.perf_counter()
        res = P.run_batch(imu, MODEL, ('M3',))
        total = B.time.perf_counter() - t0
    st = tm.stages(total)
    assert (F.SegmentFusion.__dict__['batch'], P.SolverStage.__dict__['batch'],
            P.detect_batch) == before
    assert not isinstance(P.FusionStage(MODEL, 100.0).fusion.filters[0], B._TimedFilter)
    assert res['M3'].valid.any()
    assert st['vqf'] > 0 and st['solver'] > 0 and st['m3'] > 0 and st['plan'] > 0
    assert all(v >= 0 for k, v in st.items() if k not in ('stage', 'rest')), st
    assert abs(sum(st.values()) - total) < 1e-9
