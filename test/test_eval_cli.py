"""handtrack-evaluate end to end: exit codes, one-line messages, outputs, plots."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eval_support import model, optical_session, static_imu, truth_from_tips

from handtrack_ros.core.pipeline import run_batch
from handtrack_ros.core.session import Annotation, Session
from handtrack_ros.evaluation import load_session_npz, save_session_npz
from handtrack_ros.tools.evaluate import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def good(tmp_path_factory):
    """A static session whose truth is what M2 estimates (so M2 scores exactly 0)."""
    d = tmp_path_factory.mktemp('sessions')
    m = model()
    imu = static_imu(400, 50.0)
    tips = run_batch(imu, m, methods=('M2',), ipa_window=(0.0, 1.0))['M2'].fingertips
    s = Session(imu=imu, subject=m.to_dict(), truth=truth_from_tips(tips),
                initial_pose=(0.0, 1.0), meta={'name': 'rest1', 'experiment': 'rest'},
                annotations=[Annotation('P3', 'F1.tipd', 'F2.tipd', 0.0, 2.0, 6.0)])
    return save_session_npz(s, d / 'rest1.npz'), s


def _run(capsys, *argv):
    rc = main(list(argv) + ['--no-progress'])
    out, err = capsys.readouterr()
    return rc, out, err


def test_npz_round_trip(good, tmp_path):
    path, s = good
    back = load_session_npz(path)
    np.testing.assert_array_equal(back.imu.gyr, s.imu.gyr)
    np.testing.assert_array_equal(back.truth.fingertips, s.truth.fingertips)
    assert back.annotations == s.annotations and back.meta == s.meta
    assert back.initial_pose == (0.0, 1.0) and back.optical is None
    o, *_ = optical_session(duration=3.0)
    back = load_session_npz(save_session_npz(o, tmp_path / 'o.npz'))
    np.testing.assert_array_equal(back.optical.markers, o.optical.markers)
    assert back.optical.fixture_frame == o.optical.fixture_frame


def test_good_session_report_json_csv(good, tmp_path, capsys):
    path, _ = good
    rc, out, err = _run(capsys, str(path), '--json', str(tmp_path / 'r.json'),
                        '--csv', str(tmp_path / 'r.csv'), '--window', '3')
    assert rc == 0, err
    assert err == ''
    assert 'vs the ground truth' in out and 'Setting 2' in out
    row = [x for x in out.splitlines() if x.startswith('rest') and ' F2 ' in x][0]
    # columns: experiment, finger, session, then Mean ± Std RMSE of B, M1, M2, M3
    assert row.split()[3 + 2 * 4:3 + 3 * 4] == ['0.00', '±', '0.00', '0.00']   # M2 == truth
    d = json.loads((tmp_path / 'r.json').read_text())
    m2 = [r for r in d['sessions'][0]['positions'] if r['method'] == 'M2']
    assert len(m2) == 5 and all(r['rmse_m'] == 0.0 for r in m2)
    assert d['sessions'][0]['windows']['window_s'] == 3.0
    assert (tmp_path / 'r.csv').read_text().startswith('table,reference,experiment')


def test_bad_inputs_one_line_each_and_partial_result(good, tmp_path, capsys):
    path, s = good
    broken = tmp_path / 'broken.npz'
    broken.write_bytes(b'not a zip file at all')
    bag = tmp_path / 'broken.mcap'
    bag.write_bytes(b'\x89MCAP0\r\n garbage')
    s2 = Session(imu=s.imu.slice(slice(None)), subject=s.subject, truth=s.truth,
                 initial_pose=s.initial_pose, meta={'name': 'noF3'})
    s2.imu.present = s2.imu.present.copy()
    s2.imu.present[:, 10] = False                          # segment F3d missing
    nof3 = save_session_npz(s2, tmp_path / 'noF3.npz')
    wrong = dict(s.subject)
    wrong['palm_lenght'] = wrong.pop('palm_length')
    s3 = Session(imu=s.imu, subject=wrong, truth=s.truth, initial_pose=s.initial_pose)
    badsubj = save_session_npz(s3, tmp_path / 'badsubj.npz')
    missing = tmp_path / 'missing.npz'
    rc, out, err = _run(capsys, str(missing), str(broken), str(bag), str(path), str(nof3),
                        str(badsubj))
    assert rc == 0
    lines = err.strip().splitlines()
    assert len(lines) == 4, err
    assert 'Traceback' not in err
    assert lines[0] == f'handtrack-evaluate: {missing}: no such file or directory'
    assert str(broken) in lines[1] and 'not a session .npz file' in lines[1]
    assert str(bag) in lines[2]
    assert str(badsubj) in lines[3] and "'palm_lenght'" in lines[3]
    assert 'note: F3: no data from segment(s) F3d' in out
    assert 'not evaluated (4):' in out
    noF3_rows = [x.split() for x in out.splitlines() if ' noF3 ' in f' {x} ']
    fingers = {r[1] for r in noF3_rows if len(r) > 2 and r[0] == '-'}
    assert 'F2' in fingers and 'F3' in fingers
    f3 = [r for r in noF3_rows if r[1] == 'F3'][0]
    assert f3[3:] == ['n/a'] * 4              # F3 could not be scored (B, M1, M2, M3)


def test_nothing_evaluated_exits_nonzero(tmp_path, capsys):
    rc, out, err = _run(capsys, str(tmp_path / 'a.npz'), str(tmp_path / 'b'))
    assert rc == 1
    assert len(err.strip().splitlines()) == 2


def test_subject_yaml_with_wrong_key(good, tmp_path, capsys):
    path, _ = good
    y = tmp_path / 'subj.yaml'
    y.write_text('subject:\n  side: left\n  palm_lenght: 0.09\n')
    rc, out, err = _run(capsys, str(path), '--subject', str(y))
    assert rc == 1
    assert err.count('\n') == 1 and "'palm_lenght'" in err and str(path) in err
    assert 'Traceback' not in err


def test_subject_yaml_overrides_session_subject(good, tmp_path, capsys):
    path, _ = good
    y = tmp_path / 'subj.yaml'
    y.write_text((ROOT / 'config' / 'subject_default.yaml').read_text()
                 .replace('F2: 0.076', 'F2: 0.086'))
    rc, out, err = _run(capsys, str(path), '--subject', str(y), '--methods', 'M2')
    assert rc == 0, err
    row = [x for x in out.splitlines() if x.startswith('rest') and ' F2 ' in x][0]
    assert float(row.split()[-1]) > 0.5            # a longer index finger: F2 moves away


def test_unknown_method_is_a_usage_error(good, capsys):
    path, _ = good
    with pytest.raises(SystemExit) as exc:
        main([str(path), '--methods', 'B,M9'])
    assert exc.value.code == 2
    assert "unknown method 'M9'" in capsys.readouterr().err


def test_plots_written(good, tmp_path, capsys):
    pytest.importorskip('matplotlib')
    path, _ = good
    rc, out, err = _run(capsys, str(path), '--plots', str(tmp_path / 'p'), '--window', '2')
    assert rc == 0, err
    names = sorted(p.name for p in (tmp_path / 'p').glob('*.png'))
    assert 'errors_boxplot_truth.png' in names
    assert 'rest1_position_F2.png' in names
    assert 'rest1_distance_P3_F1-F2.png' in names
    assert 'rest1_window_rmse.png' in names
    assert all((tmp_path / 'p' / n).stat().st_size > 5000 for n in names)
    assert (tmp_path / 'p' / names[0]).read_bytes()[:4] == b'\x89PNG'


def test_python_m_entry_and_progress_bar(good):
    path, _ = good
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, '-m', 'handtrack_ros.tools.evaluate', str(path),
                        '--methods', 'M2'], capture_output=True, text=True, env=env,
                       cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert 'rest1' in r.stdout


def test_progress_bar_text():
    from handtrack_ros.evaluation.progress import Progress
    buf = __import__('io').StringIO()
    p = Progress(4, enabled=True, stream=buf, width=8)
    p.show('a: reading')
    p.advance('a: scoring')
    p.advance('b')
    p.close()
    text = buf.getvalue()
    assert '[--------] 0/4' in text and '[####----] 2/4' in text and text.endswith('\r')
    quiet = __import__('io').StringIO()
    Progress(3, enabled=False, stream=quiet).advance('x')
    assert quiet.getvalue() == ''
