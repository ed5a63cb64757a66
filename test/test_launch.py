"""The launch files, checked with what can be checked without launch_ros (not on PyPI):
their generate_launch_description() runs against stand-ins of the launch API that record
what would be started; every executable is a console script of setup.py, every file they
name exists and is installed, every launch argument they read is declared, and every node
started with the shared parameter file and the launch file's overrides accepts them (the
node keeps running: no 'unknown parameter', no start-up error)."""
from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import time
import types

import pytest

from driver_helpers import env, ROOT

LAUNCH_FILES = sorted((ROOT / 'launch').glob('*.launch.py'))
MODULES = {'imu_driver': 'handtrack_ros.nodes.driver_node',
           'segment_fusion': 'handtrack_ros.nodes.fusion_node',
           'hand_solver': 'handtrack_ros.nodes.solver_node',
           'hand_composed': 'handtrack_ros.nodes.composed'}
DOMAIN = 105 + os.getpid() % 3


class _Rec:
    """A stand-in action/substitution that keeps its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class LaunchConfiguration(_Rec):
    pass


class DeclareLaunchArgument(_Rec):
    pass


class PathJoinSubstitution(_Rec):
    pass


class FindPackageShare(_Rec):
    pass


class Node(_Rec):
    pass


class ParameterValue(_Rec):
    pass


class LaunchDescription(_Rec):
    pass


def _load(path, monkeypatch):
    mods = {'launch': dict(LaunchDescription=LaunchDescription),
            'launch.actions': dict(DeclareLaunchArgument=DeclareLaunchArgument),
            'launch.substitutions': dict(LaunchConfiguration=LaunchConfiguration,
                                         PathJoinSubstitution=PathJoinSubstitution),
            'launch_ros': {}, 'launch_ros.actions': dict(Node=Node),
            'launch_ros.substitutions': dict(FindPackageShare=FindPackageShare),
            'launch_ros.parameter_descriptions': dict(ParameterValue=ParameterValue)}
    for name, attrs in mods.items():
        m = types.ModuleType(name)
        m.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, m)
    spec = importlib.util.spec_from_file_location(path.stem.replace('.', '_'), path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.generate_launch_description()


def _resolve(v, defaults):
    """A substitution with the launch arguments at their defaults, as a plain value."""
    if isinstance(v, LaunchConfiguration):
        return _resolve(defaults[v.args[0]], defaults)
    if isinstance(v, ParameterValue):
        return _resolve(v.args[0], defaults)
    if isinstance(v, PathJoinSubstitution):
        parts = [_resolve(p, defaults) for p in v.args[0]]
        return os.path.join(*parts)
    if isinstance(v, FindPackageShare):
        assert v.args == ('handtrack_ros',)
        return str(ROOT)                  # the share folder holds the repository's layout
    return v


def _console_scripts() -> set[str]:
    text = (ROOT / 'setup.py').read_text(encoding='utf-8')
    return set(re.findall(r"'([A-Za-z0-9_-]+) = handtrack_ros", text))


def _installed_globs() -> list[str]:
    text = (ROOT / 'setup.py').read_text(encoding='utf-8')
    return re.findall(r"glob\('([^']+)'\)", text)


def _nodes(path, monkeypatch):
    ld = _load(path, monkeypatch)
    actions = ld.args[0]
    declared = {a.args[0]: a.kwargs.get('default_value', '') for a in actions
                if isinstance(a, DeclareLaunchArgument)}
    nodes = [a for a in actions if isinstance(a, Node)]
    return declared, nodes


def test_there_are_launch_files():
    names = {p.name for p in LAUNCH_FILES}
    assert {'hand.launch.py', 'hand_composed.launch.py'} <= names


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_names_what_exists(path, monkeypatch):
    declared, nodes = _nodes(path, monkeypatch)
    assert nodes, 'no node started'
    assert {'namespace', 'port', 'method', 'params_file', 'record', 'frame_prefix'} <= set(declared)
    scripts = _console_scripts()
    import fnmatch
    installed = _installed_globs()
    assert any(fnmatch.fnmatch('launch/' + path.name, g) for g in installed), \
        'launch file not installed by setup.py'
    for n in nodes:
        kw = n.kwargs
        assert kw['package'] == 'handtrack_ros'
        assert kw['executable'] in scripts, kw['executable']
        assert kw['name'] == kw['executable']
        # every launch argument read is declared
        used = []

        def walk(v):
            if isinstance(v, LaunchConfiguration):
                used.append(v.args[0])
            for x in (v.args if isinstance(v, _Rec) else ()):
                walk(x)
            if isinstance(v, (list, tuple)):
                for x in v:
                    walk(x)
            if isinstance(v, dict):
                for x in v.values():
                    walk(x)
        walk(list(kw.values()))
        assert set(used) <= set(declared), set(used) - set(declared)
        for p in kw['parameters']:
            if not isinstance(p, dict):
                f = _resolve(p, declared)
                rel = os.path.relpath(f, ROOT)
                assert os.path.isfile(f), f
                assert any(fnmatch.fnmatch(rel, g) for g in installed), \
                    f'{rel} not installed by setup.py'


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_nodes_accept_the_shared_params_file_and_overrides(path, monkeypatch, tmp_path):
    declared, nodes = _nodes(path, monkeypatch)
    procs = []
    try:
        for n in nodes:
            kw = n.kwargs
            argv = [sys.executable, '-m', MODULES[kw['executable']], '--ros-args',
                    '-r', f'__ns:=/{_resolve(kw["namespace"], declared)}',
                    '-r', f'__node:={kw["name"]}']
            for p in kw['parameters']:
                if isinstance(p, dict):
                    for k, v in p.items():
                        v = _resolve(v, declared)
                        if k == 'port':
                            v = str(tmp_path / 'no_such_tty')    # waits for the port
                        argv += ['-p', f'{k}:={v}' if v != '' else f"{k}:=''"]
                else:
                    argv += ['--params-file', _resolve(p, declared)]
            log = open(tmp_path / f'{kw["name"]}.log', 'wb')
            procs.append((kw['name'], subprocess.Popen(argv, cwd=ROOT, env=env(DOMAIN),
                                                       stdout=log, stderr=subprocess.STDOUT)))
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            logs = {name: (tmp_path / f'{name}.log').read_text(errors='replace')
                    for name, _ in procs}
            if all(p.poll() is not None or 'hand' in logs[name] or 'port' in logs[name]
                   for name, p in procs) and time.monotonic() > deadline - 14.0:
                break
            time.sleep(0.5)
        time.sleep(2.0)
        for name, p in procs:
            text = (tmp_path / f'{name}.log').read_text(errors='replace')
            assert p.poll() is None, f'{name} stopped:\n{text}'
            assert 'unknown parameter' not in text, text
    finally:
        for _, p in procs:
            if p.poll() is None:
                p.terminate()
        for _, p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def test_shared_section_keys_of_other_nodes_are_ignored_own_typos_refused(tmp_path):
    """A '/**' key another node declares is ignored; the same typo under the node's own
    section stops it with a one-line message naming the key."""
    shared = tmp_path / 'shared.yaml'
    shared.write_text("/**:\n  ros__parameters:\n    port: '/dev/null'\n"
                      "    record_file: ''\n    marker_rate: 10.0\n", encoding='utf-8')
    own = tmp_path / 'own.yaml'
    own.write_text("/**/hand_solver:\n  ros__parameters:\n    port: '/dev/null'\n",
                   encoding='utf-8')
    base = [sys.executable, '-m', 'handtrack_ros.nodes.solver_node', '--ros-args',
            '-r', '__ns:=/hand']
    good = subprocess.Popen(base + ['--params-file', str(shared)], cwd=ROOT, env=env(DOMAIN),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    bad = subprocess.run(base + ['--params-file', str(own)], cwd=ROOT, env=env(DOMAIN),
                         capture_output=True, text=True, timeout=60)
    try:
        time.sleep(3.0)
        assert good.poll() is None, good.communicate(timeout=5)[0].decode(errors='replace')
    finally:
        good.terminate()
        out_good = good.communicate(timeout=15)[0].decode(errors='replace')
    assert 'unknown parameter' not in out_good
    assert bad.returncode == 1, bad.stdout + bad.stderr
    lines = [ln for ln in bad.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'unknown parameter port' in lines[0], bad.stderr
