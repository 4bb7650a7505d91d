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
    d.push(np.array([0.0, 0.01, 0.03]), np.ones((3, 1)))  # bins 0, 0, 1
    out = d.push(np.array([0.012, 0.04]), np.full((2, 1), 5.0))  # 0.012 lies in closed bin 0
    assert d.late == 1 and len(out) == 0
    f = d.flush()
    assert f.counts[0] == 2 and f.values[0, 0] == pytest.approx(3.0)


def test_time_jumps_restart_the_bins_with_contiguous_frame_numbers():
    d = Decimator(1, origin=0.0, max_gap=10.0)
    t = np.arange(0, 1, 0.005)
    first = d.push(t, np.ones((len(t), 1)))
    # The clock restarts at 0 (backwards), then a glitch an hour ahead, then normal.
    back = d.push(t[:100], np.ones((100, 1)))
    glitch = d.push(np.array([3600.0]), np.ones((1, 1)))
    after = d.push(np.array([0.6, 0.7]), np.ones((2, 1)))
    f = d.flush()
    index = np.concatenate([p.index for p in (first, back, glitch, after, f)])
    np.testing.assert_array_equal(np.diff(index), 1)
    assert d.discontinuities == 3 and d.late == 0
    assert len(index) < 80  # no hour of empty frames


def test_chunked_with_gap_and_late_equals_sample_by_sample():
    rng = np.random.default_rng(4)
    t = np.concatenate((np.arange(0, 1, 0.005), np.arange(1.5, 2.5, 0.005)))
    t = np.insert(t, 150, t[149] - 0.03)  # one late sample (an earlier, closed bin)
    x = rng.normal(size=(len(t), 2))
    whole = decimate(t, x)
    d = Decimator(2)
    cuts = np.sort(rng.choice(len(t), 40, replace=False))
    parts = [d.push(t[a:b], x[a:b]) for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(t)])] + [d.flush()]
    for name in ("index", "values", "counts"):
        np.testing.assert_allclose(np.concatenate([getattr(p, name) for p in parts]), getattr(whole, name), atol=1e-12)
    assert d.late == 1 and (whole.counts == 0).sum() == 14
