"""package.xml declares every ROS package the code imports (rosdep installs from it on a ROS
PC; a missing key is found only there, at run time)."""
from __future__ import annotations

import ast
from pathlib import Path
import xml.etree.ElementTree as ET

ROOT = Path(__file__).resolve().parents[1]
# top-level modules that are ROS packages (ament / rosidl), not PyPI ones
ROS_SUFFIXES = ('_msgs', '_srvs', '_interfaces')
ROS_NAMES = {'rclpy', 'ament_index_python'}


def _imported_top_modules() -> dict[str, str]:
    found = {}
    for path in sorted((ROOT / 'handtrack_ros').rglob('*.py')):
        tree = ast.parse(path.read_text(encoding='utf-8'), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for n in names:
                top = n.split('.')[0]
                found.setdefault(top, str(path.relative_to(ROOT)))
    return found


def test_every_imported_ros_package_is_declared():
    deps = {e.text.strip() for e in ET.parse(ROOT / 'package.xml').getroot()
            if e.tag in ('exec_depend', 'depend') and e.text}
    ros = {m: f for m, f in _imported_top_modules().items()
           if m in ROS_NAMES or m.endswith(ROS_SUFFIXES)}
    assert 'rclpy' in ros and 'sensor_msgs' in ros      # the scan sees the imports
    missing = {m: f for m, f in ros.items() if m not in deps}
    assert not missing, f'imported but not in package.xml: {missing}'


def test_license_file_matches_manifest():
    lic = ET.parse(ROOT / 'package.xml').getroot().find('license').text.strip()
    assert lic == 'Apache-2.0'
    text = (ROOT / 'LICENSE').read_text(encoding='utf-8')
    assert 'Apache License' in text and 'Version 2.0, January 2004' in text
