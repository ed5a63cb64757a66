"""rosbags is used through its public API only, so that the version range in setup.py holds.

Public means: a module of rosbags' API reference (docs/api/rosbags.rst of rosbags lists
rosbags.convert, .highlevel, .rosbag1, .rosbag2, .serde, .typesys and .typesys.stores) and a
name in that module's ``__all__``. Private modules such as ``rosbags.rosbag2.storage_mcap``
(the MCAP storage classes and helpers that this package once subclassed),
``rosbags.rosbag2.errors`` (its errors are re-exported by ``rosbags.rosbag2``) or
``rosbags.interfaces`` (not in the API reference) may change in any release.
"""
from __future__ import annotations

import ast
import importlib
from pathlib import Path
import re

import pytest

ROOT = Path(__file__).resolve().parents[1]
PUBLIC_MODULES = {'rosbags.convert', 'rosbags.highlevel', 'rosbags.rosbag1', 'rosbags.rosbag2',
                  'rosbags.serde', 'rosbags.typesys', 'rosbags.typesys.stores'}
# names of rosbags internals that code could reach without importing them (attributes of
# a Reader or Writer, class names compared as strings)
PRIVATE_TOKENS = ('storage_mcap', 'storage_sqlite3', 'McapReader', 'Sqlite3Writer',
                  'Sqlite3Reader', 'PendingChunk', 'STORAGE_PLUGINS')


def _sources() -> list[Path]:
    return sorted((ROOT / 'handtrack_ros').rglob('*.py')) + sorted((ROOT / 'test').glob('*.py'))


def _rosbags_imports(path: Path) -> list[tuple[int, str, str | None]]:
    """(line, module, name or None) of every import of rosbags in a source file."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                and node.module.split('.')[0] == 'rosbags':
            out += [(node.lineno, node.module, a.name) for a in node.names]
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name, None) for a in node.names
                    if a.name.split('.')[0] == 'rosbags']
    return out


def test_scanner_sees_private_imports(tmp_path):
    """The scan finds what it must refuse (so that the test below can fail)."""
    src = tmp_path / 'x.py'
    src.write_text('from rosbags.rosbag2.storage_mcap import McapWriter\n'
                   'import rosbags.interfaces\n'
                   'def f():\n    from rosbags.rosbag2 import Reader\n')
    assert _rosbags_imports(src) == [(1, 'rosbags.rosbag2.storage_mcap', 'McapWriter'),
                                     (2, 'rosbags.interfaces', None),
                                     (4, 'rosbags.rosbag2', 'Reader')]


def test_only_public_rosbags_names_are_imported():
    found = []
    bad = []
    for path in _sources():
        rel = path.relative_to(ROOT)
        for line, module, name in _rosbags_imports(path):
            found.append((rel, module, name))
            if module not in PUBLIC_MODULES:
                bad.append(f'{rel}:{line}: module {module} is not public')
                continue
            public = getattr(importlib.import_module(module), '__all__', ())
            if name is None or name not in public:
                bad.append(f'{rel}:{line}: {module}.{name} is not in its __all__')
    assert not bad, '\n'.join(bad)
    # the package does use rosbags (the scan is not looking at nothing)
    assert any(str(rel).startswith('handtrack_ros/io/') for rel, _, _ in found)


@pytest.mark.parametrize('token', PRIVATE_TOKENS)
def test_no_rosbags_internals_by_name(token):
    hits = [f'{p.relative_to(ROOT)}' for p in _sources()
            if p.name != Path(__file__).name and re.search(rf'\b{token}\b', p.read_text())]
    assert not hits, f'{token} used in ' + ', '.join(hits)


def test_setup_pins_a_range_that_holds_the_installed_version():
    from importlib.metadata import version
    text = (ROOT / 'setup.py').read_text()
    m = re.search(r"'rosbags>=([0-9.]+),<([0-9.]+)'", text)
    assert m, 'setup.py: rosbags requirement is not a range >=X,<Y'

    def key(v: str) -> tuple[int, ...]:
        return tuple(int(x) for x in v.split('.'))

    low, high = key(m.group(1)), key(m.group(2))
    assert low < high
    assert low <= key(version('rosbags')) < high
    assert f'rosbags>={m.group(1)},<{m.group(2)}' in (ROOT / 'package.xml').read_text()
