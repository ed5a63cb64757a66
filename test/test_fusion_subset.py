"""The per-sample fusion with some segments absent (``SegmentFusion._update_subset``): the
same numbers and counters as batch, while segments come and go, are absent from the start,
or go missing after being tracked (bridged, then re-initialised)."""
import numpy as np

from handtrack_ros.core.fusion import SegmentFusion

NSEG = 17


def _session(n: int = 400, seed: int = 3):
    rng = np.random.default_rng(seed)
    gyr = rng.normal(0, 0.3, (n, NSEG, 3))
    acc = np.array([0, 0, 9.81]) + rng.normal(0, 0.2, (n, NSEG, 3))
    mag = np.tile([0, 20e-6, -44e-6], (n, NSEG, 1)) + rng.normal(0, 1e-6, (n, NSEG, 3))
    mag[1::2] = np.nan                            # magnetometer at half the rate
    present = np.ones((n, NSEG), dtype=bool)
    present[:, 5:] = False                        # 12 segments absent from the start
    present[100:, 7] = True                       # ... one appears
    present[150:170, 7] = False                   # ... and goes missing (bridged, reset)
    present[200:203, 2] = False                   # a tracked one: a short gap (bridged)
    present[250:, 12:] = True                     # several appear at once
    present[300:305, 3] = False
    gyr[~present] = np.nan                        # what an absent segment's row holds
    acc[~present] = np.nan
    mag[~present] = np.nan
    gyr[320, 0] = 1e3                             # a rejected sample among them
    return gyr, acc, mag, present


def test_subset_path_equals_batch():
    gyr, acc, mag, present = _session()
    stream = SegmentFusion(100.0, 50.0)
    out = [stream.update(gyr[k], acc[k], mag[k], present[k]) for k in range(len(gyr))]
    q6 = np.array([o[0] for o in out])
    q9 = np.array([o[1] for o in out])
    valid = np.array([o[2] for o in out])
    batch = SegmentFusion(100.0, 50.0)
    fb = batch.batch(gyr, acc, mag, present)
    np.testing.assert_array_equal(valid, fb.valid)
    np.testing.assert_array_equal(q6, fb.quat6d)
    np.testing.assert_array_equal(q9, fb.quat9d)
    for name in ('counts', 'held', 'missed', 'resets'):
        np.testing.assert_array_equal(getattr(stream, name), getattr(batch, name), name)
    # the events of the session happened: a bridged gap, a re-initialisation, a rejection
    assert stream.held[2] == 3 and stream.resets[7] == 1 and stream.counts[0].sum() == 1
    # segments never present were never valid, nor touched
    assert not valid[:, 5:7].any() and not valid[:250, 12:].any()
    assert valid[250:, 12:].all()


def test_absent_segment_filters_untouched():
    gyr, acc, mag, present = _session()
    f = SegmentFusion(100.0, 50.0)
    for k in range(100):
        f.update(gyr[k], acc[k], mag[k], present[k])
    fresh = SegmentFusion(100.0, 50.0)
    for s in range(5, NSEG):            # absent so far: still in their initial state
        np.testing.assert_array_equal(f.filters[s].getQuat6D(), fresh.filters[s].getQuat6D())
        np.testing.assert_array_equal(f.filters[s].getBiasEstimate()[0],
                                      fresh.filters[s].getBiasEstimate()[0])
    assert f.filters[0].getQuat6D()[0] != fresh.filters[0].getQuat6D()[0] or \
        f.filters[0].getQuat6D()[1] != fresh.filters[0].getQuat6D()[1]
