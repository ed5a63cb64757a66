"""handtrack-bench-hotpath: every step of hand_composed's frame is timed, and the steps are
inside the whole frame (a short run in a subprocess, its own ROS domain)."""
import re
import subprocess
import sys

from driver_helpers import env, ROOT

DOMAIN = 232


def test_bench_hotpath_prints_every_step():
    e = env(DOMAIN)
    r = subprocess.run([sys.executable, '-m', 'handtrack_ros.tools.bench_hotpath', '--rate',
                        '250', '--seconds', '0.4',
                        '--read-seconds', '0.3'], cwd=ROOT, env=e, capture_output=True,
                       timeout=120)
    out = r.stdout.decode()
    assert r.returncode == 0, out + r.stderr.decode()[-3000:]
    assert re.search(r'hand_composed, 250 Hz, M2, 100 frames', out), out
    rows = {m.group(1).strip(): [float(x) for x in m.group(2, 3, 4)] for m in re.finditer(
        r'^(\S.{39}) +([\d.]+) +([\d.]+) +([\d.]+)$', out, re.M)}
    from handtrack_ros.tools.bench_hotpath import STEPS
    assert set(rows) == {'frame'} | {s[2] for s in STEPS}, out
    assert all(v[0] > 0 for v in rows.values()), out
    # the frame's mean holds its steps' means (each is timed inside it)
    assert sum(v[1] for k, v in rows.items() if k != 'frame') <= rows['frame'][1], out
    reads = re.findall(r'^serial read, (.+): ([\d.]+) us CPU per read \((\d+) reads\)$', out,
                       re.M)
    assert [r[0] for r in reads] == ['SerialTransport.read',
                                     'pyserial read(1) + in_waiting + read(n)'], out
    assert all(float(r[1]) > 0 and int(r[2]) > 10 for r in reads), out
