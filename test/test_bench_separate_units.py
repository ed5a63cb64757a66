"""The separate chain's split per hop (tools/bench_separate): joining the nodes' timing
logs by stamp, and telling which hop made a late frame late."""
from __future__ import annotations

import numpy as np

from handtrack_ros.tools.bench_separate import HOPS, hop_split, tail_causes


def _tables(n: int, rng, slow_read: int | None = None):
    stamps = 1_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    sent = stamps - 300_000
    steps = rng.integers(50_000, 400_000, size=(n, len(HOPS))).astype(np.int64)
    if slow_read is not None:
        steps[slow_read, 0] = 30_000_000          # 30 ms from written to read
    marks = sent[:, None] + np.cumsum(steps, axis=1)
    driver = np.column_stack([stamps, marks[:, 0:4]])
    fusion = np.column_stack([stamps, marks[:, 3] + 1000, marks[:, 4:7]])
    solver = np.column_stack([stamps, marks[:, 6] + 1000, marks[:, 7:10]])
    recv = marks[:, 10]
    return stamps, sent, recv, driver, fusion, solver, steps


def test_hops_add_up_and_tables_are_joined_by_stamp():
    rng = np.random.default_rng(1)
    stamps, sent, recv, d, f, s, steps = _tables(200, rng)
    order = rng.permutation(200)
    # the tables in another order, a frame missing in the solver's
    hops, ok = hop_split(stamps, sent, recv, d[order], f[::-1], np.delete(s, 17, axis=0))
    assert ok.sum() == 199 and not ok[17]
    total = sum(hops[h] for h in HOPS)
    np.testing.assert_array_equal(total, (recv - sent)[ok])
    np.testing.assert_array_equal(hops['fuse'], np.delete(steps[:, 5], 17))
    np.testing.assert_array_equal(hops['->FES'], np.delete(steps[:, 10], 17))


def test_a_late_frame_is_put_on_its_largest_hop_and_on_the_reader():
    rng = np.random.default_rng(2)
    stamps, sent, recv, d, f, s, _ = _tables(100, rng, slow_read=40)
    hops, ok = hop_split(stamps, sent, recv, d, f, s)
    t0 = int(sent[0]) - 10_000_000
    times = t0 + np.arange(0, 2_000_000_000, 10_000_000, dtype=np.int64)
    # the machine: no steal, no wait; the reader: waiting 5 ms around frame 40
    machine = np.column_stack([times, np.zeros_like(times), np.zeros_like(times),
                               np.zeros_like(times)])
    got = tail_causes(hops, sent, recv, machine, 10.0,
                      np.column_stack([times, np.zeros_like(times), np.zeros_like(times)]))
    assert got['late'] == 1 and got['by_hop'] == {'written->read': 1}
    assert got['with_steal'] == 0 and got['read_late'] == 1 and got['reader_waited'] == 0
    waited = np.where(times > sent[40], 5_000_000, 0)
    reader = np.column_stack([times, waited, np.zeros_like(times)])
    machine[:, 1] = np.where(times > sent[40], 3, 0)          # 3 ticks stolen meanwhile
    got = tail_causes(hops, sent, recv, machine, 10.0, reader)
    assert got['reader_waited'] == 1 and got['with_steal'] == 1
    assert tail_causes(hops, sent, recv, machine, 100.0)['late'] == 0
