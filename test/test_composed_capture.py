"""hand_composed's raw capture (``record_file``) is complete and replayable: a short run on
the virtual device over DDS, then every frame the device wrote to the port inside the
capture's span is in it (matched by device time), none is damaged, and the capture replays
(the ``replay:`` transport into the driver's decoder), converts to a bag with one row per
frame and plays on the virtual device from that bag. Counts only; the 1 kHz figures come
from ``python -m handtrack_ros.tools.bench_capture`` (docs/performance.md)."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from driver_helpers import env, ROOT

from handtrack_ros.driver.capture import capture_session, read_capture_samples
from handtrack_ros.tools.bench_capture import check_capture, run_composed

RATE = 250.0


def test_composed_capture_is_complete_and_replayable(tmp_path):
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    domain = 136 + os.getpid() % 2
    cap = tmp_path / 'composed.htcap'
    row = run_composed(RATE, 2.0, domain, tmp_path, cap, 'test', rest=1.0)
    assert 'error' not in row, row['error']
    assert cap.is_file() and cap.stat().st_size > 0
    c = check_capture(cap, row['log'], tmp_path)
    assert c['captured'] > 0 and c['captured'] >= 0.5 * c['sent'], c
    assert c['lost'] == 0 and c['extra'] == 0, c           # nothing read is missing
    assert c['crc_errors'] == 0 and c['parser_errors'] == 0, c
    # frames the device could not write (the reader fell behind) are the gaps by sequence
    assert c['seq_lost'] == c['port_dropped'], c
    assert c['captured'] + c['port_dropped'] == c['sent'], c
    assert c['replay_frames'] == c['captured'] == c['bag_rows'] == c['device_frames'], c
    # the session holds the captured samples at the device's sample clock
    session, rep = capture_session(cap)
    samples, _ = read_capture_samples(cap)
    assert rep.time_base == 'device' and len(session.imu) == len(samples)
    steps = np.round(np.diff(session.imu.t) * RATE).astype(int)
    assert steps.min() >= 1 and steps.sum() == c['captured'] + c['port_dropped'] - 1
    # handtrack-capture writes the same bag from the command line
    bag = tmp_path / 'cli_bag'
    r = subprocess.run([sys.executable, '-m', 'handtrack_ros.tools.capture', str(cap), '--bag',
                        str(bag)], cwd=ROOT, env=env(), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and f"{c['captured']} frames" in r.stdout, r.stdout + r.stderr
    from handtrack_ros.io.bag import read_session
    assert len(read_session(bag).imu) == c['captured']


def test_capture_tool_one_line_for_a_bad_capture(tmp_path):
    junk = tmp_path / 'junk.htcap'
    junk.write_bytes(b'HTCAP01\n' + bytes(100))
    for bad in (tmp_path / 'missing.htcap', junk):
        r = subprocess.run([sys.executable, '-m', 'handtrack_ros.tools.capture', str(bad)],
                           cwd=ROOT, env=env(), capture_output=True, text=True, timeout=60)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 1 and len(lines) == 1 and str(bad.name) in lines[0], r.stderr
