"""`colcon build` installs what `ros2 run handtrack_ros <exe>` looks up, and it runs."""
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT

def _console_scripts() -> list[str]:
    """Every console_scripts name of setup.py (so that a new executable is checked too)."""
    text = (ROOT / 'setup.py').read_text(encoding='utf-8')
    block = text[text.index("'console_scripts'"):]
    block = block[:block.index(']')]
    return re.findall(r"'([A-Za-z0-9_-]+)\s*=\s*handtrack_ros[.\w]*:\w+'", block)


EXES = _console_scripts()


def _colcon() -> str:
    exe = shutil.which('colcon') or str(Path(sys.executable).parent / 'colcon')
    if not Path(exe).exists():
        pytest.fail('colcon is not installed (it is part of the test extra)')
    return exe


@pytest.fixture(scope='module')
def install_base(tmp_path_factory):
    work = tmp_path_factory.mktemp('colcon')
    src = work / 'src' / 'handtrack_ros'
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        '.venv', 'build', 'install', 'log', '.git', '__pycache__', '*.egg-info', 'out'))
    r = subprocess.run([_colcon(), 'build', '--base-paths', str(work / 'src'),
                        '--build-base', str(work / 'build'),
                        '--install-base', str(work / 'install')],
                       cwd=work, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    return work / 'install'


def test_ament_index_resolves_every_executable(install_base):
    code = ('from ament_index_python.packages import get_package_prefix, '
            'get_package_share_directory\n'
            'print(get_package_prefix("handtrack_ros"))\n'
            'print(get_package_share_directory("handtrack_ros"))\n')
    env = dict(os.environ, AMENT_PREFIX_PATH=str(install_base / 'handtrack_ros'))
    r = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    prefix, share = r.stdout.split()
    for exe in EXES:
        p = Path(prefix) / 'lib' / 'handtrack_ros' / exe
        assert p.is_file() and os.access(p, os.X_OK), p
    assert (Path(share) / 'package.xml').is_file()
    assert (Path(share) / 'config' / 'subject_default.yaml').is_file()
    assert (Path(share) / 'urdf' / 'hand_default.urdf').is_file()
    assert (Path(share) / 'LICENSE').is_file()
    for f in ('launch/hand.launch.py', 'launch/hand_composed.launch.py', 'config/hand.yaml'):
        assert (Path(share) / f).is_file(), f
    assert {'imu_driver', 'hand_composed', 'handtrack-demo', 'handtrack-urdf'} <= set(EXES)


def test_installed_executable_runs(install_base):
    site = next((install_base / 'handtrack_ros' / 'lib').glob('python3*/site-packages'))
    env = dict(os.environ, PYTHONPATH=str(site),
               AMENT_PREFIX_PATH=str(install_base / 'handtrack_ros'))
    exe = install_base / 'handtrack_ros' / 'lib' / 'handtrack_ros' / 'handtrack-broad'
    r = subprocess.run([str(exe), '--help'], env=env, capture_output=True, text=True,
                       cwd='/')
    assert r.returncode == 0 and 'BROAD' in r.stdout, r.stdout + r.stderr
    # the installed package is the one that ran, not the source tree
    code = 'import handtrack_ros, sys; print(handtrack_ros.__file__)'
    r = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True,
                       cwd='/')
    assert str(site) in r.stdout


def test_installed_package_has_compiled_kernels(install_base):
    """colcon builds the optional C extension into the install space, and the installed
    package uses it (handtrack_ros.core.compiled)."""
    site = next((install_base / 'handtrack_ros' / 'lib').glob('python3*/site-packages'))
    assert list((site / 'handtrack_ros' / 'core').glob('_fastframe*.so'))
    env = dict(os.environ, PYTHONPATH=str(site))
    env.pop('HANDTRACK_PURE_PYTHON', None)
    code = ('from handtrack_ros.core import compiled\n'
            'print(compiled.kernels.__file__)\nprint(compiled.ACTIVE)\n')
    r = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True,
                       cwd='/')
    assert r.returncode == 0, r.stderr
    where, active = r.stdout.split('\n')[:2]
    assert where.startswith(str(site)) and active.startswith('compiled'), r.stdout
