import numpy as np
import pytest

from gaitcast.models.decimate import Decimator, decimate


def test_known_signal_bin_means():
    # 200 Hz samples of x(t) = t over 1 s; frame k is centred on k/30.
    t = np.arange(201) / 200.0
    f = decimate(t, t[:, None], rate=30.0, origin=0.0)
    assert len(f) == 31  # frames 0..30: the last bin holds the sample at t = 1.0
    for k in range(31):
        lo, hi = (k - 0.5) / 30, (k + 0.5) / 30
        inside = t[(t >= lo) & (t < hi)]
        assert f.counts[k] == len(inside)
        assert f.values[k, 0] == pytest.approx(inside.mean())
    np.testing.assert_allclose(f.times, np.arange(31) / 30.0)
    assert set(f.counts[1:-1]) <= {6, 7}  # 200/30 = 6.67 samples per bin


@pytest.mark.parametrize("rate", [200.0, 117.0, 1000.0, 30.0])
def test_streaming_sample_by_sample_equals_batch(rate):
    rng = np.random.default_rng(0)
    t = np.arange(int(3 * rate)) / rate + 0.0123
    x = rng.normal(size=(len(t), 4))
    batch = decimate(t, x)
    d = Decimator(4)
    parts = [d.push(t[i : i + 1], x[i : i + 1]) for i in range(len(t))] + [d.flush()]
    values = np.concatenate([p.values for p in parts])
    index = np.concatenate([p.index for p in parts])
    np.testing.assert_array_equal(index, batch.index)
    np.testing.assert_allclose(values, batch.values, atol=1e-12)
    assert abs(len(batch) - 3 * 30) <= 1


def test_gap_gives_empty_frames_that_hold_the_last_value():
    t = np.concatenate((np.arange(0, 0.2, 0.005), np.arange(0.5, 0.6, 0.005)))
    x = np.where(t < 0.3, 1.0, 2.0)[:, None]
    f = decimate(t, x, origin=0.0)
    empty = f.counts == 0
    assert empty.sum() == 8  # frames 6..13 (0.2 s .. 0.45 s) saw no sample
    np.testing.assert_array_equal(f.values[empty, 0], 1.0)
    assert f.values[-1, 0] == 2.0
    np.testing.assert_array_equal(np.diff(f.index), 1)


def test_late_samples_are_dropped_and_counted():
    d = Decimator(1, origin=0.0)
    d.push(np.array([0.0, 0.01, 0.1]), np.ones((3, 1)))
    out = d.push(np.array([0.02, 0.11]), np.full((2, 1), 5.0))  # 0.02 lies in a closed bin
    assert d.late == 1 and len(out) == 0
    f = d.flush()
    assert f.counts[0] == 2 and f.values[0, 0] == pytest.approx(3.0)
