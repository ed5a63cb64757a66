"""The chain description and the chain heading corrector (docs/chain.md).

* the hand as a chain has M3's joints, types, axes, constraints and lever arms; a chain's
  YAML mapping gives it back; schema errors name the key;
* batch = streaming, bit for bit, also split at odd places and with decimation;
* the drift-rate state at rest: the heading is not extrapolated while the chain is held
  still (with a gyro bias ramp), but is without the rest flags;
* consistency gates: a joint declared a hinge that is not one is rejected, counted and
  switched off, its result no worse than plain 6D (declared a 2d joint, it is
  corrected); soft-tissue acceleration switches the joint-centre constraint off; a
  correct chain keeps every constraint;
* the initial headings from the constraints alone (no reference);
* the command on npz and CSV recordings.
"""
from __future__ import annotations

import functools
import json

import numpy as np
import pytest
import yaml

from handtrack_ros.core import m3
from handtrack_ros.core.chain import ChainError, chain_from_dict, hand_chain, load_chain
from handtrack_ros.core.chain_corrector import (ChainCorrector, ChainParams, apply_headings,
                                                fuse_6d, relative_heading_error)
from handtrack_ros.core.model import JOINTS, SEGMENTS, load_subject
from handtrack_ros.core.quaternion import qmul
from handtrack_ros.sim.chain import ChainSimParams, simulate_chain
from handtrack_ros.tools import chain_run

DEG = np.pi / 180.0


def test_hand_chain_matches_m3():
    model = load_subject()
    hc = hand_chain(model)
    assert hc.segments == SEGMENTS
    assert [j.name for j in hc.joints] == [j.name for j in JOINTS]
    assert np.array_equal([j.parent for j in hc.joints], m3.PARENT)
    assert np.array_equal([j.child for j in hc.joints], m3.CHILD)
    assert np.array_equal([j.kind == 'hinge' for j in hc.joints], m3.HINGE)
    assert np.array_equal([j.kind == '2d' for j in hc.joints], m3.TWO_DOF)
    assert [j.dof for j in hc.joints] == [len(j.axes) for j in JOINTS]
    hcorr = m3.HeadingCorrector(model, 100.0)
    # the constraints M3 uses per joint
    assert np.array_equal(['acc' in j.use for j in hc.joints], hcorr.accj)
    assert np.array_equal(['2d' in j.use for j in hc.joints], hcorr.rot2)
    assert np.array_equal(['hinge' in j.use for j in hc.joints], m3.HINGE)
    # axes: hinge and flexion axes the segments' z, abduction the child's x
    for j in hc.joints:
        if j.kind == 'hinge':
            assert np.array_equal(j.axis_parent, m3.EZ) and np.array_equal(j.axis_child, m3.EZ)
        elif j.kind == '2d':
            assert np.array_equal(j.axis_parent, m3.EZ) and np.array_equal(j.axis_child, m3.EX)
            assert j.axis_angle == pytest.approx(np.pi / 2)
        else:
            assert j.axis_parent is None and j.axis_child is None
    # lever arms: bit for bit M3's
    assert np.array_equal(np.array([j.lever_parent for j in hc.joints]), hcorr.r_par)
    assert np.array_equal(np.array([j.lever_child for j in hc.joints]), hcorr.r_chi)
    # the right hand mirrors the lever arms
    rc = hand_chain(load_subject(side='right'))
    assert np.allclose([j.lever_child for j in rc.joints],
                       -np.array([j.lever_child for j in hc.joints]))


def test_chain_yaml_round_trip_and_errors(tmp_path):
    hc = hand_chain(load_subject())
    p = tmp_path / 'hand.yaml'
    p.write_text(yaml.safe_dump(hc.to_dict(), sort_keys=False))
    back = load_chain(p)
    assert back.segments == hc.segments and back.parent == hc.parent
    for a, b in zip(back.joints, hc.joints):
        assert (a.name, a.parent, a.child, a.kind, a.use) == (b.name, b.parent, b.child,
                                                              b.kind, b.use)
        for k in ('axis_parent', 'axis_child', 'lever_parent', 'lever_child'):
            va, vb = getattr(a, k), getattr(b, k)
            assert (va is None and vb is None) or np.allclose(va, vb, atol=1e-12)
    base = {'name': 'c', 'segments': [
        {'name': 'a'},
        {'name': 'b', 'parent': 'a', 'joint': {'type': 'hinge', 'axis': [0, 0, 1]}}]}
    c = chain_from_dict(base)
    assert c.joints[0].use == ('hinge',) and c.roots == (0,)

    def bad(change, match):
        d = yaml.safe_load(yaml.safe_dump(base))
        change(d)
        with pytest.raises(ChainError, match=match):
            chain_from_dict(d)
    bad(lambda d: d['segments'][1]['joint'].update(typo=1), 'typo')
    bad(lambda d: d['segments'][1]['joint'].pop('axis'), 'needs axis')
    bad(lambda d: d['segments'][1].update(parent='zz'), 'not an earlier segment')
    bad(lambda d: d['segments'][1]['joint'].update(type='4d'), 'type')
    bad(lambda d: d['segments'][1]['joint'].update(constraints=['acc']), 'lever')
    bad(lambda d: d['segments'][1]['joint'].update(axis=[0, 0, 0]), 'non-zero')
    bad(lambda d: d['segments'][1]['joint'].update(lever_parent=[0, 0, 0.1]), 'both')
    with pytest.raises(ChainError, match='not found'):
        load_chain(tmp_path / 'none.yaml')


@functools.lru_cache(maxsize=None)
def _run(duration: float, soft: bool = False, tip_abduction: float = 0.0, seed: int = 0,
         rest_every: float = 240.0, rest_duration: float = 20.0):
    r = simulate_chain(ChainSimParams(duration=duration, soft=soft, seed=seed,
                                      tip_abduction_deg=tip_abduction,
                                      rest_every=rest_every, rest_duration=rest_duration))
    q6, rest, _ = fuse_6d(r.gyr, r.acc, 100.0)
    e = qmul(r.quat[0], q6[0] * np.array([1.0, -1.0, -1.0, -1.0]))
    h0 = 2.0 * np.arctan2(e[..., 3], e[..., 0])
    return r, q6, rest, h0


def _score(r, q6, h, h0):
    e6 = relative_heading_error(apply_headings(q6, np.tile(h0, (len(q6), 1))), r.quat,
                                r.chain)
    ec = relative_heading_error(apply_headings(q6, h), r.quat, r.chain)
    return (np.degrees(np.sqrt(np.mean(e6 ** 2, 0))), np.degrees(np.sqrt(np.mean(ec ** 2, 0))),
            e6, ec)


def test_batch_equals_streaming():
    r, q6, rest, h0 = _run(40.0, soft=True)
    valid = np.ones(rest.shape, dtype=bool)
    valid[1500:1530, 2] = False                 # a dropout of one IMU
    q6 = q6.copy()
    q6[2500:2520, 3] = np.nan                   # and no orientation for another
    valid[2500:2520, 3] = False
    p = ChainParams(measure_rate=50.0)          # every second sample measured
    a = ChainCorrector(r.chain, 100.0, p, initial_heading=h0)
    hb = a.batch(q6, r.gyr, r.acc, rest, valid)
    b = ChainCorrector(r.chain, 100.0, p, initial_heading=h0)
    hs = np.array([b.update(q6[i], r.gyr[i], r.acc[i], rest[i], valid[i])
                   for i in range(len(q6))])
    c = ChainCorrector(r.chain, 100.0, p, initial_heading=h0)
    cut1, cut2 = 1234, 2345
    hm = np.concatenate([
        c.batch(q6[:cut1], r.gyr[:cut1], r.acc[:cut1], rest[:cut1], valid[:cut1]),
        np.array([c.update(q6[i], r.gyr[i], r.acc[i], rest[i], valid[i])
                  for i in range(cut1, cut2)]),
        c.batch(q6[cut2:], r.gyr[cut2:], r.acc[cut2:], rest[cut2:], valid[cut2:])])
    assert np.isfinite(hb).all()
    assert np.array_equal(hb, hs)
    assert np.array_equal(hb, hm)
    assert np.ptp(hb, axis=0)[1:].max() > 1e-3          # it did correct something
    for k in a.counts:
        for key in a.counts[k]:
            assert np.array_equal(a.counts[k][key], b.counts[k][key])
            assert np.array_equal(a.counts[k][key], c.counts[k][key])
    assert np.array_equal(a.x, b.x) and np.array_equal(a.P, c.P)
    # the soft attachment switched the joint-centre constraint off in the 40 s
    assert a.summary()['j1_upper']['acc']['disabled'] == 1


def test_rate_state_not_extrapolated_at_rest():
    """The chain held still for 40 s (gyro biases ramping all along): the corrector's
    headings do not move during the rest, so the corrected relative headings move
    exactly as plain 6D's; without the rest flags the learnt rate would extrapolate."""
    r, q6, rest, h0 = _run(200.0, rest_every=100.0, rest_duration=40.0)
    c = ChainCorrector(r.chain, 100.0, initial_heading=h0)
    h = c.batch(q6, r.gyr, r.acc, rest)
    both = rest.all(axis=1)
    i = np.flatnonzero(both[9000:]) + 9000
    assert len(i) > 2500                       # VQF saw the rest (105 .. 145 s)
    assert np.all(np.diff(i) == 1)
    r6, rc, e6, ec = _score(r, q6, h, h0)
    assert np.ptp(h[i], axis=0).max() == 0.0
    assert np.allclose(ec[i] - ec[i[0]], e6[i] - e6[i[0]], atol=1e-9)
    # a rate was learnt before the rest (the simulated biases are 0.1-0.5 deg/s) ...
    c2 = ChainCorrector(r.chain, 100.0, initial_heading=h0)
    c2.batch(q6[:i[0]], r.gyr[:i[0]], r.acc[:i[0]], rest[:i[0]])
    assert np.abs(c2.rate_estimate).max() > 0.02 * DEG
    # ... which, without the rest flags, would have turned the headings during the rest
    c3 = ChainCorrector(r.chain, 100.0, initial_heading=h0)
    h3 = c3.batch(q6, r.gyr, r.acc, np.zeros_like(rest))
    assert np.ptp(h3[i], axis=0).max() > 0.5 * DEG
    # and the result over the 200 s: hinges within 3 deg, no joint worse than 6D
    hinge = np.array([j.kind == 'hinge' for j in r.chain.joints])
    assert rc[hinge].max() <= 3.0
    assert np.all(rc <= r6 + 0.05)


def test_wrongly_declared_hinge_is_rejected():
    """The last joint also abducts by up to 30 deg but is declared a hinge: its windows
    are rejected and counted, the constraint is switched off, the joint's result is no
    worse than plain 6D; the true hinges keep theirs. Declared correctly, nothing is
    switched off."""
    r, q6, rest, h0 = _run(150.0, tip_abduction=30.0)
    c = ChainCorrector(r.chain, 100.0, initial_heading=h0)
    h = c.batch(q6, r.gyr, r.acc, rest)
    s = c.summary()
    tip = s['j4_tip']['hinge']
    assert tip['rejected_residual'] + tip['rejected_innovation'] > 0
    assert tip['disabled'] == 1 and not tip['enabled']
    r6, rc, _, _ = _score(r, q6, h, h0)
    assert rc[3] <= r6[3] + 0.1
    assert rc[1:3].max() <= 3.0
    assert all(s[j]['hinge']['enabled'] for j in ('j2_fore', 'j3_hand'))
    # without gates the wrong hinge keeps being used
    c0 = ChainCorrector(r.chain, 100.0, ChainParams(gates=False), initial_heading=h0)
    c0.batch(q6, r.gyr, r.acc, rest)
    assert c0.summary()['j4_tip']['hinge']['used'] > 10 * tip['used']
    # the same joint declared a 2d joint (its hinge axis, then its abduction axis): the
    # no-axial-rotation constraint fits and corrects it
    c2 = ChainCorrector(r.truth.chain('2d'), 100.0, initial_heading=h0)
    h2 = c2.batch(q6, r.gyr, r.acc, rest)
    s2 = c2.summary()['j4_tip']['2d']
    assert s2['enabled'] and s2['used'] > 100 and s2['rejected_residual'] == 0
    _, rc2, _, _ = _score(r, q6, h2, h0)
    assert rc2[3] <= 3.0 and rc2[3] < 0.5 * r6[3]
    # a correct chain: every constraint stays on
    r, q6, rest, h0 = _run(150.0)
    c = ChainCorrector(r.chain, 100.0, initial_heading=h0)
    h = c.batch(q6, r.gyr, r.acc, rest)
    assert all(v['enabled'] and v['disabled'] == 0
               for j in c.summary().values() for v in j.values())
    r6, rc, _, _ = _score(r, q6, h, h0)
    assert np.all(rc < r6) and rc[1:].max() <= 3.0


def test_command_npz_and_csv(tmp_path, capsys):
    out = tmp_path / 'sim'
    assert chain_run.main(['--simulate', str(out), '--duration', '30', '--json',
                           str(tmp_path / 's.json')]) == 0
    text = capsys.readouterr().out
    assert '| j2_fore | hinge | hinge |' in text
    js = json.loads((tmp_path / 's.json').read_text())
    assert set(js['rmse_deg']) == {'j1_upper', 'j2_fore', 'j3_hand', 'j4_tip'}
    chain = load_chain(out / 'chain.yaml')
    with np.load(out / 'recording.npz') as z:
        t, gyr, acc, ref = z['t'], z['gyr'], z['acc'], z['quat_ref']
    cols = ['t']
    data = [t[:, None]]
    for k, s in enumerate(chain.segments):
        cols += [f'{s}_{c}'
                 for c in ('gx', 'gy', 'gz', 'ax', 'ay', 'az', 'qw', 'qx', 'qy', 'qz')]
        data += [gyr[:, k], acc[:, k], ref[:, k]]
    csv = tmp_path / 'rec.csv'
    np.savetxt(csv, np.concatenate(data, axis=1), delimiter=',', header=','.join(cols),
               comments='', fmt='%.17g')
    assert chain_run.main([str(csv), '--chain', str(out / 'chain.yaml'), '--json',
                           str(tmp_path / 'c.json')]) == 0
    jc = json.loads((tmp_path / 'c.json').read_text())
    for k, v in js['rmse_deg'].items():
        assert jc['rmse_deg'][k] == pytest.approx(v, abs=1e-9)
    # errors: a clear message and exit status 2
    assert chain_run.main([str(csv), '--chain', str(tmp_path / 'none.yaml')]) == 2
    assert 'not found' in capsys.readouterr().err


def test_initial_headings_without_reference():
    """Without a reference the constraints over the first 20 s give each joint's relative
    heading within a few degrees of the reference's."""
    from handtrack_ros.core.chain_corrector import initial_headings
    r, q6, rest, h0 = _run(40.0)
    h = initial_headings(r.chain, q6[:2000], r.gyr[:2000], r.acc[:2000], 100.0)
    par = np.array([j.parent for j in r.chain.joints])
    chi = np.array([j.child for j in r.chain.joints])

    def rel(x):
        return (x[chi] - x[par] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(rel(h0)).max() > 5 * DEG               # the 6D headings are far apart
    assert np.abs((rel(h) - rel(h0) + np.pi) % (2 * np.pi) - np.pi).max() < 3 * DEG


def _centre_residual(r):
    """Per joint: RMS of the global joint-centre acceleration from the parent's IMU minus
    the child's (m/s^2) and the largest angle between the hinge axis seen from both (deg),
    from the simulator's truth orientations and its measurements."""
    from handtrack_ros.core.quaternion import cross, qrotate
    q, g, a = r.quat, r.gyr, r.acc
    dg = np.zeros_like(g)
    dg[1:] = (g[1:] - g[:-1]) * 100.0
    out = []
    for j in r.chain.joints:
        def centre(s, lever):
            return qrotate(q[:, s], a[:, s] + cross(dg[:, s], lever)
                           + cross(g[:, s], cross(g[:, s], lever)))
        d = centre(j.parent, j.lever_parent) - centre(j.child, j.lever_child)
        rms = float(np.sqrt(np.mean(np.sum(d[1:] ** 2, -1))))
        ang = 0.0
        if j.kind == 'hinge':
            cos = np.sum(qrotate(q[:, j.parent], j.axis_parent)
                         * qrotate(q[:, j.child], j.axis_child), -1)
            ang = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max())
        out.append((rms, ang))
    return np.array(out)


def test_chain_simulator_consistent():
    """Clean sensors, rigid: the chain YAML's lever arms and axes fit the simulated
    measurements (joint centres agree within the finite difference of dω/dt, hinge axes
    within 1e-4 deg, gravity at rest exactly); soft attachment: centre accelerations off
    by ~1 m/s^2 and hinge axes by a few degrees, as docs/chain.md says."""
    from handtrack_ros.core.quaternion import qconj, qrotate
    from handtrack_ros.sim.sensors import SensorParams
    p = ChainSimParams(duration=30.0, bias_min=0.0, bias_max=0.0)
    r = simulate_chain(p, sensors=SensorParams.clean())
    res = _centre_residual(r)
    assert res[:, 0].max() < 0.06 and res[:, 1].max() < 1e-4
    rs = r.rest
    assert rs.sum() > 200
    grav = qrotate(qconj(r.quat[rs]), np.array([0.0, 0.0, 9.81]))
    assert np.abs(r.acc[rs] - grav).max() < 1e-5
    soft = simulate_chain(ChainSimParams(duration=30.0, bias_min=0.0, bias_max=0.0,
                                         soft=True), sensors=SensorParams.clean())
    rs_ = _centre_residual(soft)
    assert rs_[:, 0].min() > 0.5
    assert 1.0 < rs_[1:, 1].min() and rs_[1:, 1].max() < 15.0
    # at rest the tissue is still: the soft IMUs measure gravity only
    grav = qrotate(qconj(soft.quat[rs]), np.array([0.0, 0.0, 9.81]))
    assert np.abs(soft.acc[rs] - grav).max() < 1e-5


def test_command_time_stamps_gaps_and_faults(tmp_path, capsys):
    """Sample times with a gap: the missing samples become invalid rows on the time grid
    (counted, never interpolated), and the rows after the gap keep their times; a stuck
    (repeated) time, a time going back, NaN, or two samples in one period: exit 2 with the
    sample named."""
    out = tmp_path / 'sim'
    assert chain_run.main(['--simulate', str(out), '--duration', '20', '--json',
                           str(tmp_path / 'full.json')]) == 0
    capsys.readouterr()
    chain = load_chain(out / 'chain.yaml')
    with np.load(out / 'recording.npz') as z:
        d = {k: z[k] for k in z.files}
    keep = np.r_[0:500, 512:len(d['t'])]               # 12 samples never came
    gap = dict(d, t=d['t'][keep], gyr=d['gyr'][keep], acc=d['acc'][keep],
               quat_ref=d['quat_ref'][keep])
    np.savez(tmp_path / 'gap.npz', **gap)
    rec = chain_run.load_recording(tmp_path / 'gap.npz', chain)
    assert rec['gyr'].shape[0] == len(d['t']) and rec['missing'] == 12 and rec['gaps'] == 1
    assert not rec['valid'][500:512].any() and rec['valid'][512:].all()
    np.testing.assert_array_equal(rec['gyr'][512:], d['gyr'][512:])
    assert chain_run.main([str(tmp_path / 'gap.npz'), '--chain', str(out / 'chain.yaml'),
                           '--json', str(tmp_path / 'gap.json')]) == 0
    assert '12 samples missing in 1 gaps' in capsys.readouterr().out
    js = json.loads((tmp_path / 'gap.json').read_text())
    assert js['missing_samples'] == 12 and js['samples'] == len(d['t'])
    full = json.loads((tmp_path / 'full.json').read_text())
    for k, v in full['rmse_deg'].items():          # a 0.12 s gap costs little
        assert js['rmse_deg'][k] < v + 1.0, (k, js['rmse_deg'][k], v)
    # a 2 s gap: not bridged (no rate is made up over seconds), counted, said; the rows
    # after it are the recording's again and the corrector goes on
    rate = 1.0 / float(np.median(np.diff(d['t'])))
    cut = np.r_[0:500, 500 + int(2 * rate):len(d['t'])]
    np.savez(tmp_path / 'long.npz', **dict(d, t=d['t'][cut], gyr=d['gyr'][cut],
                                           acc=d['acc'][cut], quat_ref=d['quat_ref'][cut]))
    rec = chain_run.load_recording(tmp_path / 'long.npz', chain)
    assert rec['long_gaps'] == 1 and rec['missing'] == int(2 * rate)
    assert np.isnan(rec['bridge']).all() and not rec['valid'][500:500 + int(2 * rate)].any()
    assert rec['valid'][500 + int(2 * rate):].all()
    assert chain_run.main([str(tmp_path / 'long.npz'), '--chain', str(out / 'chain.yaml'),
                           '--json', str(tmp_path / 'long.json'),
                           '--out', str(tmp_path / 'long_out.npz')]) == 0
    assert '1 gaps longer than 0.5 s not bridged' in capsys.readouterr().out
    assert json.loads((tmp_path / 'long.json').read_text())['long_gaps'] == 1
    with np.load(tmp_path / 'long_out.npz') as z:
        np.testing.assert_array_equal(z['valid'], rec['valid'])
        assert np.isfinite(z['heading']).all()
    t = d['t']
    for name, bad, what in (('stuck', np.r_[t[:300], t[299], t[301:]], 'sample 300'),
                            ('back', np.r_[t[:300], t[298], t[301:]], 'sample 300'),
                            ('nan', np.r_[t[:300], np.nan, t[301:]], 'sample 300'),
                            ('twice', np.r_[t[:300], t[299] + 0.3 * (t[1] - t[0]), t[301:]],
                             'samples 299 and 300')):
        np.savez(tmp_path / f'{name}.npz', **dict(d, t=bad))
        assert chain_run.main([str(tmp_path / f'{name}.npz'), '--chain',
                               str(out / 'chain.yaml')]) == 2, name
        err = capsys.readouterr().err
        assert err.startswith('handtrack-chain: ') and what in err, (name, err)
