"""The soak benchmark tool (handtrack-soak) and its fault injection.

The first tests check, without ROS, that the fault schedule has every kind asked for and
that the faulty base unit writes exactly what the schedule says (withheld frames, spike
counts, cleared present bits, garbage before a frame, truncated frames). The last one runs
the tool for 20 s of session through the three-process chain with a fixed seed and checks
that its report and result file are well formed. It asserts nothing about the chain's
tracking quality beyond frames being sent and delivered (the tool reports it).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
import re
import subprocess
import sys

import numpy as np
import pytest

from handtrack_ros.core.model import FINGER_SEGMENTS, SEG_INDEX
from handtrack_ros.driver.protocol import decode_frame, FrameParser
from handtrack_ros.tools.faults import (counts_to_si, DeviceCounts, FAULT_KINDS, FaultyDevice,
                                        load_schedule, make_schedule, save_schedule,
                                        ST_GARBAGE, ST_SPIKE, ST_TRUNCATED, ST_UNPLUG,
                                        ST_WITHHELD)
from handtrack_ros.tools.soak import map_frames
from handtrack_ros.tools.synthetic import synthetic_session

ROOT = Path(__file__).resolve().parents[1]
RATE = 100.0


@pytest.fixture(scope='module')
def counts() -> DeviceCounts:
    s = synthetic_session(20.0, RATE, rest=4.0, seed=5, mag_every=2)
    return DeviceCounts.from_streams(s.imu)


def test_schedule_has_every_kind_and_round_trips(tmp_path, counts):
    faults = make_schedule(len(counts), RATE, 1.0, seed=7, start=5.5)
    kinds = [f.kind for f in faults]
    assert set(kinds) == set(FAULT_KINDS)
    assert all(5.5 <= f.t < len(counts) / RATE - 2.0 for f in faults)
    assert [f.frame for f in faults] == sorted(f.frame for f in faults)
    by = {k: [f.params for f in faults if f.kind == k] for k in FAULT_KINDS}
    assert all(1 <= p['frames'] <= 100 for p in by['gap'])
    assert all(10 <= p['bytes'] <= 500 for p in by['garbage'])
    assert all(0.5 <= p['seconds'] <= 3.0 for p in by['unplug'])
    # implausible spike values: at least 35 rad/s (or the full scale) for a gyroscope
    fs = counts.full_scale
    for p in by['spike']:
        lo = {'gyr': min(35.0 / fs.gyr_lsb, 32767), 'acc': 12 * 9.80665 / fs.acc_lsb,
              'mag': 500e-6 / fs.mag_lsb}[p['sensor']]
        assert lo - 1 <= abs(p['counts']) <= 32768
    save_schedule(faults, tmp_path / 's.json')
    assert load_schedule(tmp_path / 's.json') == faults
    # the same seed gives the same schedule, another seed another one
    assert make_schedule(len(counts), RATE, 1.0, seed=7, start=5.5) == faults
    assert make_schedule(len(counts), RATE, 1.0, seed=8, start=5.5) != faults


def test_faulty_device_writes_what_the_schedule_says(counts):
    faults = make_schedule(len(counts), RATE, 0.7, seed=2, start=5.0)
    dev = FaultyDevice(counts, faults)
    # the same frames with only the faults that change what they carry (absent strips)
    plain = FaultyDevice(counts, [f for f in faults if f.kind == 'unplug'])
    seen = set()
    stream = bytearray()
    for i in range(len(dev)):
        data, status = dev.frame_bytes(i)
        intact, st0 = plain.frame_bytes(i)
        assert st0 == status & ST_UNPLUG
        stream += data
        if status & ST_WITHHELD:
            assert data == b''
            seen.add('gap')
            continue
        if status & ST_GARBAGE:
            prefix = [f for f in faults if f.frame == i and f.kind == 'garbage']
            n = sum(f.params['bytes'] for f in prefix)
            assert len(data) > n
            data = data[n:]
            seen.add('garbage')
        if status & ST_TRUNCATED:
            assert 0 < len(data) < len(intact)
            assert intact.startswith(data)
            seen.add('truncate')
            continue
        fr = decode_frame(data)
        assert fr.seq == i
        if status & ST_UNPLUG:
            seen.add('unplug')
            gone = [f for f in faults if f.kind == 'unplug' and
                    f.frame <= i < f.frame + round(f.params['seconds'] * RATE)]
            assert gone
            for f in gone:
                for s in FINGER_SEGMENTS[f.params['finger']]:
                    assert not fr.present_bools[SEG_INDEX[s]]
        else:
            assert fr.present_bools.all()
        if status & ST_SPIKE:
            seen.add('spike')
            (f,) = [f for f in faults if f.frame == i and f.kind == 'spike']
            s, ax = SEG_INDEX[f.params['segment']], f.params['axis']
            vals = {'gyr': fr.gyr, 'acc': fr.acc, 'mag': fr.mag}
            sensor = f.params['sensor'] if f.params['sensor'] != 'mag' or \
                fr.mag_bools[s] else 'gyr'
            assert vals[sensor][s, ax] == f.params['counts']
            assert vals[sensor][s, ax] != {'gyr': counts.gyr, 'acc': counts.acc,
                                           'mag': counts.mag}[sensor][i, s, ax]
        else:
            assert data == intact
    assert seen == set(FAULT_KINDS)
    # the driver's parser finds no more frames than were written whole
    parser = FrameParser()
    got = parser.feed(bytes(stream))
    whole = sum(1 for i in range(len(dev))
                if not dev.frame_bytes(i)[1] & (ST_WITHHELD | ST_TRUNCATED))
    assert 0 < len(got) <= whole


def test_reference_streams_are_the_quantised_session(counts):
    imu = counts_to_si(counts, 100)
    assert len(imu) == len(counts) - 100
    fs = counts.full_scale
    np.testing.assert_array_equal(imu.gyr, counts.gyr[100:] * fs.gyr_lsb)
    np.testing.assert_array_equal(np.isnan(imu.mag).any(axis=2), ~counts.mag_valid[100:])
    assert 0 < counts.mag_valid.mean() < 1


def test_frames_of_stamps_survive_gaps_drift_and_a_clock_fit_reset():
    rate = 100.0
    n = 3000
    deadline = 1_700_000_000_000_000_000 + (np.arange(n) * 1e9 / rate).astype(np.int64)
    frames = np.setdiff1d(np.arange(3, n), np.r_[500:530, 1200:1201])     # gaps, late start
    # 0.3 ms latency, 20 ppm drift between the clocks, 0.2 ms jitter
    rng = np.random.default_rng(0)
    stamps = deadline[frames] + 300_000 + (frames * 1e7 / rate * 20e-6).astype(np.int64) + \
        rng.integers(-200_000, 200_000, len(frames))
    # a clock-fit restart: 300 frames stamped up to 0.4 s late, the lateness decaying,
    # then 300 frames whose lateness goes slowly from 1.5 periods to none
    bad = (frames >= 2000) & (frames < 2600)
    j = frames[bad] - 2000
    late = np.where(j < 300, 0.4e9 * np.exp(-j / 60.0) + 15e6, 15e6 * (600 - j) / 300)
    stamps[bad] += late.astype(np.int64)
    stamps = np.maximum.accumulate(stamps)
    idx, certain = map_frames(stamps, deadline, rate)
    assert (idx[certain] == frames[certain]).all()
    assert certain[~bad].all()
    assert not certain[bad].all()
    # the uncertain ones get the frames in order after the last certain one
    u = ~certain & (idx >= 0)
    assert (idx[u] == frames[u]).all()


def _numbers(line: str) -> list[float]:
    return [float(x) for x in re.findall(r'-?\d+(?:\.\d+)?', line)]


def test_soak_tool_runs_and_reports(tmp_path):
    domain = 70 + os.getpid() % 10
    env = dict(os.environ)
    env['PYTHONPATH'] = str(ROOT) + (os.pathsep + env['PYTHONPATH']
                                     if env.get('PYTHONPATH') else '')
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    work = tmp_path / 'soak'
    cmd = [sys.executable, '-m', 'handtrack_ros.tools.soak', '--duration', '20', '--seed', '3',
           '--fault-every', '1.0', '--domain', str(domain), '--workdir', str(work),
           '--modes', 'separate']
    p = subprocess.run(cmd, env=env, cwd=str(ROOT), capture_output=True, text=True,
                       timeout=180)
    out = p.stdout
    assert p.returncode == 0, out[-3000:] + p.stderr[-3000:]
    # the schedule on disk has every kind, the printout a line per kind
    doc = json.loads((work / 'faults.json').read_text())
    kinds = {f['kind'] for f in doc['faults']}
    assert kinds == set(FAULT_KINDS)
    for k in FAULT_KINDS:
        n = sum(1 for f in doc['faults'] if f['kind'] == k)
        assert re.search(rf'^  {k}\s+{n}\b', out, re.M), out
    # frames sent and delivered
    played = re.search(r'frames played (\d+) .* withheld (\d+), sent (\d+)', out)
    assert played, out
    n_played, n_withheld, n_sent = map(int, played.groups())
    withheld = sum(f['params']['frames'] for f in doc['faults'] if f['kind'] == 'gap')
    assert n_sent > 0 and n_played == n_sent + n_withheld and n_withheld <= withheld
    deliv = re.search(r'delivered (\d+) ', out)
    assert deliv and 0 < int(deliv.group(1)) <= n_sent
    assert re.search(r'the driver published \d+ \(forearm data_raw\)', out), out
    for key in ('valid (all five)', 'valid per finger: F1', 'fingertip error',
                'latency written -> received', 'after each fault ends'):
        assert key in out, out
    # every node's diagnostics and every process's RSS at start and end
    for node in ('imu_driver', 'segment_fusion', 'hand_solver'):
        assert f'[/hand/{node}]' in out, out     # statuses grouped by node (fqn)
        rss = [ln for ln in out.splitlines() if ln.strip().startswith(node + ' ')
               and '->' in ln]
        assert rss and len(_numbers(rss[0])) == 4, out      # start, end, difference, CPU
    assert 'lost_frames=' in out
    res = json.loads((work / 'soak_result.json').read_text())['separate']
    assert res['sent'] == n_sent and res['delivered'] == int(deliv.group(1))
    assert set(res['finger_valid']) == {'F1', 'F2', 'F3', 'F4', 'F5'}
    assert set(res['rss_end_kb']) >= {'imu_driver', 'segment_fusion', 'hand_solver'}
    assert {'/hand/imu_driver', '/hand/segment_fusion', '/hand/hand_solver'} <= \
        set(res['diagnostics'])
    assert all(code is None for code in res['exit'].values()), res['exit']
    assert (work / 'send_separate.npz').exists() and (work / 'rss_separate.csv').exists()
