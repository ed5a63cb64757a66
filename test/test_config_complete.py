"""Every parameter a node declares is in its own config/<node>.yaml, so that the file a
clinician edits shows all there is to set (the reverse, that every key in the file is
declared, is test_node_params.py). Left out of the per-node files on purpose:
``process.*`` and ``supervisor.*`` (every node has them: config/hand.yaml's shared section,
checked here too, and docs/nodes.md), ``timing_log`` (a benchmark aid,
docs/performance.md) and rclpy's own parameters. Nodes built in this process on a private
domain; no DDS traffic between processes."""
import os

import pytest
import yaml
from rclpy.parameter import Parameter

from driver_helpers import ROOT

DOMAIN = 165 + os.getpid() % 5
RCLPY_OWN = {'use_sim_time', 'start_type_description_service'}
NOT_IN_FILE = {'timing_log'}
SHARED = ('process.', 'supervisor.')


def _flat(d, prefix=''):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, f'{prefix}{k}.')
        else:
            yield f'{prefix}{k}'


def _file_keys(name):
    doc = yaml.safe_load((ROOT / 'config' / f'{name}.yaml').read_text())
    return set(_flat(doc[f'/**/{name}']['ros__parameters']))


def _build(cls_path, ctx, over):
    mod, cls = cls_path.rsplit('.', 1)
    node_cls = getattr(__import__(mod, fromlist=[cls]), cls)
    return node_cls(context=ctx, parameter_overrides=over)


PORTLESS = [Parameter('port', value='/nonexistent/ttyHAND'),
            Parameter('reconnect_interval', value=5.0)]


@pytest.mark.parametrize('cls_path,name,over', [
    ('handtrack_ros.nodes.driver_node.ImuDriverNode', 'imu_driver', PORTLESS),
    ('handtrack_ros.nodes.fusion_node.SegmentFusionNode', 'segment_fusion', []),
    ('handtrack_ros.nodes.solver_node.HandSolverNode', 'hand_solver', []),
    ('handtrack_ros.nodes.composed.HandComposedNode', 'hand_composed', PORTLESS),
])
def test_every_declared_parameter_is_in_the_node_config_file(ctx, cls_path, name, over):
    node = _build(cls_path, ctx, over)
    try:
        assert node.get_name() == name
        declared = set(node._parameters) - RCLPY_OWN
    finally:
        node.destroy_node()
    assert 'method' in declared or name in ('imu_driver', 'segment_fusion')
    mine = {k for k in declared if not k.startswith(SHARED)} - NOT_IN_FILE
    missing = sorted(mine - _file_keys(name))
    assert not missing, f'config/{name}.yaml lacks {missing}'


@pytest.mark.parametrize('cls_path,over', [
    ('handtrack_ros.nodes.driver_node.ImuDriverNode', PORTLESS),
    ('handtrack_ros.nodes.solver_node.HandSolverNode', []),
])
def test_shared_file_has_every_process_and_supervisor_key(ctx, cls_path, over):
    """config/hand.yaml's shared section names every ``process.*`` and ``supervisor.*``
    parameter (imu_driver: also the port's ``supervisor.port_timeout``)."""
    node = _build(cls_path, ctx, over)
    try:
        proc = {k for k in node._parameters if k.startswith(SHARED)}
    finally:
        node.destroy_node()
    assert {'process.realtime_priority', 'supervisor.no_data_warn'} <= proc
    doc = yaml.safe_load((ROOT / 'config' / 'hand.yaml').read_text())
    shared = set(_flat(doc['/**']['ros__parameters']))
    assert not sorted(proc - shared), f'config/hand.yaml lacks {sorted(proc - shared)}'
