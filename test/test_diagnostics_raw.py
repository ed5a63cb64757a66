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
