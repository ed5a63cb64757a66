"""Per-frame timings of the separate nodes (``timing_log`` parameter), for the live
benchmark's split of the latency per hop.

A :class:`TimingLog` is a preallocated int64 table (one row per frame: the stamp, then
CLOCK_MONOTONIC times in ns from ``time.perf_counter_ns``, the clock of the virtual
device's send log); a row costs one array write, nothing is allocated per frame. It is
written as a ``.npy`` file when the node shuts down. Rows past ``capacity`` are counted in
``overflow`` and not kept.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ['TimingLog', 'COLUMNS']

# the columns of each node's table (after the stamp), in the order they are written
COLUMNS = {
    'imu_driver': ('read', 'decoded', 'imu_published', 'mag_published'),
    'segment_fusion': ('first_received', 'complete', 'fused', 'published'),
    'hand_solver': ('first_received', 'all_received', 'solved', 'published'),
    'hand_composed': ('read', 'start', 'end'),
}


class TimingLog:
    """``ncols`` int64 columns per row; ``path`` '' makes a disabled log (no table)."""

    def __init__(self, path: str, ncols: int, capacity: int = 1_000_000) -> None:
        self.path = path
        self.enabled = bool(path)
        self.rows = np.zeros((capacity if self.enabled else 0, ncols), dtype=np.int64)
        self.n = 0
        self.overflow = 0

    def add(self, *values: int) -> None:
        k = self.n
        if k < len(self.rows):
            self.rows[k] = values
            self.n = k + 1
        else:
            self.overflow += 1

    def table(self) -> np.ndarray:
        return self.rows[:self.n]

    def save(self) -> None:
        """Write the rows kept so far (raises OSError when the file cannot be written)."""
        if self.enabled:
            np.save(Path(self.path), self.table())

    def save_logged(self, logger) -> None:
        """:meth:`save` at a node's shutdown: a file that cannot be written is logged as an
        error on ``logger`` (the node still shuts down)."""
        try:
            self.save()
        except OSError as exc:
            logger.error(f'timing_log {self.path}: {exc}')
