"""The diagnostics serialised without message objects are the messages of the object route
(the same length and layout; rclpy leaves its alignment padding uninitialised, so the
bytes are compared outside it and the messages field by field)."""
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message, serialize_message

from handtrack_ros.nodes.runtime import (diag_array_cdr, diag_status, DIAG_ERROR, DIAG_OK,
                                         DIAG_WARN)


def _objects(stamp_ns, statuses, frame_id=''):
    msg = DiagnosticArray()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.header.frame_id = frame_id
    msg.status = [diag_status(n, hw, lvl, text, vals) for n, hw, lvl, text, vals in statuses]
    return msg


def _level(lvl):
    return lvl[0] if isinstance(lvl, bytes) else int(lvl)


VALUES = {'port_state': 'open', 'frame_rate_hz': 999.87654, 'frames_total': 123456,
          'aligned': True, 'scheduling': 'fifo 50', 'missing_strips_now': 'none',
          'processing_ms_p99': 0.0, 'late': False, 'ünïcode': 'grad °', 'odd': 'abc',
          'e': ''}


def test_same_bytes_as_the_object_route():
    cases = [
        (1_734_000_123_456_789_012, [('/hand/hand_composed: pipeline', '/dev/pts/7',
                                      _level(DIAG_OK), 'M2: 1000 Hz', VALUES)]),
        (5, [('a', 'b', _level(DIAG_WARN), 'missing: F2, F3; latency up to 4.0 ms', {}),
             ('/left/x: supervisor', 'hw', DIAG_ERROR, 'port closed',
              {'k': 1.5, 'kk': 2, 'kkk': 'v' * 7})]),
        (0, []),
    ]
    for stamp, statuses in cases:
        for frame in ('', 'abc'):
            raw = diag_array_cdr(stamp, statuses, frame)
            msg = _objects(stamp, statuses, frame)
            ref = bytes(serialize_message(msg))
            assert len(raw) == len(ref)
            assert deserialize_message(raw, DiagnosticArray) == msg
            # every byte that is not padding (ours are zero) is rclpy's
            assert all(a == b for a, b in zip(raw, ref) if a != 0)


def test_decodes_to_the_values():
    raw = diag_array_cdr(2_000_000_003, [('n', 'hw', _level(DIAG_WARN), 'text', VALUES)])
    msg = deserialize_message(raw, DiagnosticArray)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (2, 3)
    st = msg.status[0]
    assert st.level == bytes([_level(DIAG_WARN)]) and st.name == 'n' and st.message == 'text'
    got = {kv.key: kv.value for kv in st.values}
    assert got['frame_rate_hz'] == '999.877' and got['aligned'] == 'true'
    assert got['frames_total'] == '123456' and got['ünïcode'] == 'grad °'
    assert list(got) == list(VALUES)


def _node_diagnostics(monkeypatch, module, cls, **params):
    """One diagnostics call of a node built in this process (no DDS traffic): the bytes it
    published and the statuses it serialised."""
    import os
    import rclpy
    from rclpy.parameter import Parameter
    seen, sent = [], []
    real = module.diag_array_cdr

    def record(stamp, statuses, *a):
        seen.append((stamp, statuses))
        return real(stamp, statuses, *a)

    monkeypatch.setattr(module, 'diag_array_cdr', record)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=180 + os.getpid() % 10)
    try:
        node = cls(context=ctx, parameter_overrides=[Parameter(k, value=v)
                                                     for k, v in params.items()])
        node.pub_diag.publish = sent.append
        node._on_diag()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    assert len(sent) == 1 and isinstance(sent[0], bytes) and len(seen) == 1
    return sent[0], seen[0]


def test_fusion_and_solver_nodes_publish_the_object_route_message(monkeypatch):
    """segment_fusion's and hand_solver's diagnostics: serialised directly, decoded they are
    the message diag_status / diag_array build of the same statuses."""
    from handtrack_ros.nodes import fusion_node, solver_node
    for module, cls, params, names in (
            (fusion_node, fusion_node.SegmentFusionNode, {'m3_standby': False},
             ('gates', 'frames', 'strips', 'state')),
            (solver_node, solver_node.HandSolverNode, {'method': 'M3'}, ('tracking',))):
        raw, (stamp, statuses) = _node_diagnostics(monkeypatch, module, cls, **params)
        msg = deserialize_message(raw, DiagnosticArray)
        assert msg == _objects(stamp, statuses)
        assert [s.name.rsplit(': ', 1)[1] for s in msg.status] == list(names)
        vals = {kv.key: kv.value for s in msg.status for kv in s.values}
        if module is fusion_node:
            assert vals['m3_standby'] == 'false' and vals['m3_state'] == 'waiting'
        else:
            assert vals['method'] == 'M3' and msg.status[0].level == bytes([_level(DIAG_WARN)])
