import subprocess
import sys

import numpy as np
import pytest
from scipy.signal import butter, sosfilt, sosfilt_zi

from gaitcast.models.sensor.decimate import Decimator, LowPass, butter_lowpass_sos, decimate, sos_steady_state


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


@pytest.mark.parametrize("order", range(1, 9))
@pytest.mark.parametrize(("cutoff", "rate"), [(8.0, 200.0), (8.0, 100.0), (40.0, 200.0), (1.0, 1000.0), (14.0, 30.0)])
def test_the_butterworth_design_is_scipys(order, cutoff, rate):
    """Our design (the daemon does not import scipy.signal) against scipy's: the same
    impulse response, the same sections for order 2, and the steady state of a unit
    step as sosfilt_zi gives it for our sections."""
    ours, theirs = butter_lowpass_sos(order, cutoff, rate), butter(order, cutoff, fs=rate, output="sos")
    impulse = np.zeros(400)
    impulse[0] = 1.0
    np.testing.assert_allclose(sosfilt(ours, impulse), sosfilt(theirs, impulse), rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(sos_steady_state(ours), sosfilt_zi(ours), rtol=1e-9, atol=1e-14)
    assert ours.shape == theirs.shape and np.all(ours[:, 3] == 1.0)
    if order == 2:
        np.testing.assert_allclose(ours, theirs, rtol=1e-10)


def test_the_daemons_imports_leave_scipy_out():
    """Importing the daemon imports none of scipy's subpackages (scipy.signal alone
    costs a daemon 40 MB of private memory; numba imports scipy's top level)."""
    code = "import sys, gaitcast.daemon.cmd_run, gaitcast.daemon.service; print(' '.join(sorted(sys.modules)))"
    modules = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert "gaitcast.daemon.service" in modules
    assert [m for m in modules if m.startswith("scipy.") and not m.split(".")[1].startswith("_") and m != "scipy.version"] == []


@pytest.mark.parametrize("order", [2, 4])
def test_low_pass_is_scipys_sosfilt_from_the_first_samples_steady_state(order):
    """The numba sections against scipy's own, started where scipy's sosfilt_zi
    says a step of the first sample settles; in chunks as in one piece."""
    rng = np.random.default_rng(order)
    x = rng.normal(size=(500, 5)) + np.array([0.0, 9.81, -3.0, 0.1, 0.0])
    f = LowPass(5, 200.0, 8.0, order)
    zi = f._steady * x[0]
    expected, _ = sosfilt(f.sos, x, axis=0, zi=zi)
    whole = f.apply(x.copy())
    np.testing.assert_allclose(whole, expected, atol=1e-12)
    g, parts, cuts = LowPass(5, 200.0, 8.0, order), [], [0, 1, 7, 8, 250, 499, 500]
    for a, b in zip(cuts[:-1], cuts[1:]):
        parts.append(g.apply(x[a:b].copy()))
    np.testing.assert_allclose(np.concatenate(parts), expected, atol=1e-12)


def test_low_pass_passes_a_constant_and_stops_what_a_bin_mean_would_alias():
    t = np.arange(2000) / 200.0
    gravity = np.full((len(t), 1), 9.81)
    np.testing.assert_allclose(LowPass(1, 200.0, 8.0).apply(gravity.copy()), 9.81, atol=1e-12)  # no start-up transient
    tone = np.sin(2 * np.pi * 40.0 * t)[:, None]  # above the 15 Hz Nyquist of 30 Hz frames
    plain = decimate(t, tone).values[30:-1, 0]
    filtered = decimate(t, tone, prefilter=LowPass(1, 200.0, 8.0)).values[30:-1, 0]
    assert np.abs(plain).max() > 0.15  # a bin mean lets 40 Hz through as a 10 Hz alias
    assert np.abs(filtered).max() < 0.1 * np.abs(plain).max()
    slow = np.sin(2 * np.pi * 1.0 * t)[:, None]  # a stride's fundamental passes
    assert np.abs(decimate(t, slow, prefilter=LowPass(1, 200.0, 8.0)).values[30:-1, 0]).max() > 0.95


def test_low_pass_needs_a_rate_above_twice_its_cutoff():
    with pytest.raises(ValueError, match="above 16 Hz"):
        LowPass(3, 15.0, 8.0)


def test_filtered_decimation_chunked_equals_sample_by_sample_and_restarts_at_jumps():
    """With the prefilter, as without it: chunks, gaps, a late sample and a clock
    jump give the frames of one sample at a time (through ``push`` and through the
    daemon's ``push_sample``); after the jump the filter starts afresh (as a new
    take would)."""
    rng = np.random.default_rng(5)
    # After the jump, 190 Hz: no sample falls exactly on a bin edge, where the two
    # ways of placing the bins could round differently.
    t = np.concatenate((np.arange(0, 1, 0.005), np.arange(1.5, 2.5, 0.005), 100 + np.arange(190) / 190))
    t = np.insert(t, 150, t[149] - 0.03)
    x = rng.normal(size=(len(t), 3)) + 5.0
    whole = decimate(t, x, prefilter=LowPass(3, 200.0, 8.0))
    d = Decimator(3, prefilter=LowPass(3, 200.0, 8.0))
    one = [d.push(t[i : i + 1], x[i : i + 1]) for i in range(len(t))] + [d.flush()]
    d = Decimator(3, prefilter=LowPass(3, 200.0, 8.0))
    sampled = [d.push_sample(float(t[i]), x[i]) for i in range(len(t))] + [d.flush()]
    assert d.discontinuities == 1 and d.late == 1
    d = Decimator(3, prefilter=LowPass(3, 200.0, 8.0))
    cuts = np.sort(rng.choice(len(t), 60, replace=False))
    chunked = [d.push(t[a:b], x[a:b]) for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(t)])] + [d.flush()]
    for parts in (one, sampled, chunked):
        for name in ("index", "values", "counts"):
            np.testing.assert_allclose(np.concatenate([getattr(p, name) for p in parts]), getattr(whole, name), atol=1e-12)
    assert d.discontinuities == 1 and d.late == 1
    jump = np.flatnonzero(t >= 100)[0]
    fresh = decimate(t[jump:], x[jump:], prefilter=LowPass(3, 200.0, 8.0))
    np.testing.assert_allclose(whole.values[-len(fresh):], fresh.values, atol=1e-12)


def test_a_prefilter_of_other_channels_is_refused():
    with pytest.raises(ValueError, match="3 channels for 4"):
        Decimator(4, prefilter=LowPass(3, 200.0, 8.0))
