"""What hand_viewer puts on the DDS graph: the endpoints every other participant (the
chain's among them) has to discover and match when the viewer joins.

* by default neither of its two nodes serves parameter services, and its reader node
  (never spun) serves nothing and has no /rosout publisher: the viewer's endpoints are its
  subscriptions, the /diagnostics publisher, the alignment and set_parameters clients, and
  rclpy's /rosout, /parameter_events and type description service;
* ``parameter_services:=true`` brings the main node's parameter services back (ros2 param
  works on it), and the viewer still reads its view topics either way;
* a wrong value of ``parameter_services`` stops the viewer at start with a one-line error
  that names it (exit code 1).

DDS on domains 155-159 (in this process; the startup error in a process of its own).
"""
from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402

DOMAIN = 155 + os.getpid() % 5
ROOT = Path(__file__).resolve().parents[1]


def _graph(ctx, ns: str, **params) -> tuple[dict, dict, dict, dict]:
    """Services of the viewer's main node, publishers of its reader node and of its main
    node, services of its reader node, as another node of the graph sees them (names ->
    types)."""
    from handtrack_ros.nodes.viewer import HandViewerNode
    over = [Parameter('port', value=0)] + [Parameter(k, value=v) for k, v in params.items()]
    viewer = HandViewerNode(context=ctx, namespace=ns, parameter_overrides=over)
    other = rclpy.create_node('observer', namespace=ns, context=ctx)
    try:
        got = ({}, {}, {}, {})
        end = time.monotonic() + 20.0
        while time.monotonic() < end:
            try:
                got = (dict(other.get_service_names_and_types_by_node('hand_viewer', ns)),
                       dict(other.get_publisher_names_and_types_by_node(
                           'hand_viewer_reader', ns)),
                       dict(other.get_publisher_names_and_types_by_node('hand_viewer', ns)),
                       dict(other.get_service_names_and_types_by_node('hand_viewer_reader',
                                                                      ns)))
            except rclpy.node.NodeNameNonExistentError:
                got = ({}, {}, {}, {})
            if got[1] and '/diagnostics' in got[2]:
                break
            time.sleep(0.1)
        return got
    finally:
        other.destroy_node()
        viewer.destroy_node()


def test_viewer_serves_no_parameter_services_and_its_reader_no_rosout(ctx):
    ns = f'/ve{os.getpid()}'
    services, reader_pubs, main_pubs, reader_services = _graph(ctx, ns)
    assert '/diagnostics' in main_pubs and '/rosout' in main_pubs, main_pubs
    assert not any('parameters' in s for s in services), services
    assert reader_services == {}, reader_services
    assert '/parameter_events' in reader_pubs, reader_pubs      # rclpy's, always there
    assert '/rosout' not in reader_pubs, reader_pubs


def test_parameter_services_on_brings_them_back(ctx):
    ns = f'/vp{os.getpid()}'
    services, reader_pubs, _, reader_services = _graph(ctx, ns, parameter_services=True)
    for srv in ('get_parameters', 'set_parameters', 'list_parameters'):
        assert f'{ns}/hand_viewer/{srv}' in services, services
    assert '/rosout' not in reader_pubs and reader_services == {}, reader_services


def test_wrong_parameter_services_value_is_a_startup_error():
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    p = subprocess.run([sys.executable, '-m', 'handtrack_ros.nodes.viewer', '--ros-args',
                        '-p', 'port:=0', '-p', 'parameter_services:=maybe'],
                       env=env, capture_output=True, text=True, timeout=60)
    text = p.stdout + p.stderr
    assert p.returncode == 1, text
    assert 'parameter_services' in text, text
    assert 'Traceback' not in text, text
