import numpy as np
import pytest

from gaitcast.daemon.sensor_clock import U32, HostClockMap, SensorTimeline, sample_time


def test_unwraps_the_u32_microsecond_counter():
    tl = SensorTimeline(0.005)
    raw = (U32 - 10_000 + 5000 * np.arange(6)) % U32
    out = [tl.accept(int(r)) for r in raw]
    np.testing.assert_allclose(np.diff(out), 0.005)
    assert tl.wraps == 1 and tl.rejected == 0


def test_a_corrupted_timestamp_is_rejected_and_counted():
    tl = SensorTimeline(0.005)
    stamps = [0, 5000, 10000, 10000 + (0x40 << 24), 20000, 25000]  # a flipped high byte
    out = [tl.accept(s) for s in stamps]
    assert out[3] is None and tl.rejected == 1
    assert out[4] == 0.02 and tl.gaps == 1  # 15000 is missing


def test_backwards_timestamps_are_rejected_and_time_stays_monotonic():
    tl = SensorTimeline(0.005)
    out = [tl.accept(s) for s in (0, 5000, 10000, 2000, 15000)]
    assert out[3] is None and out[4] == 0.015


def test_a_real_clock_jump_re_anchors_after_confirmation():
    tl = SensorTimeline(0.005, confirm=3)
    before = [tl.accept(s) for s in (0, 5000, 10000)]
    after = [tl.accept(s) for s in (900_000_000, 900_005_000, 900_010_000, 900_015_000)]
    assert after[:2] == [None, None] and tl.reanchors == 1 and tl.rejected == 2
    assert after[2] > before[-1] and after[3] - after[2] == pytest.approx(0.005)


def test_restart_continues_after_the_gap():
    tl = SensorTimeline(0.005)
    tl.accept(1000)
    tl.accept(6000)
    tl.restart(3.0)  # reconnected after 3 s; the sensor's clock started again
    t = tl.accept(42)
    assert abs(t - (0.006 + 3.0)) < 1e-9 and tl.gaps == 599


def test_host_map_tracks_offset_and_drift():
    rng = np.random.default_rng(0)
    drift = 50e-6  # the sensor's clock runs 50 ppm slow: drift_ppm -50
    sensor_s = np.arange(0, 40, 0.005)
    true_host_ns = 1e12 + sensor_s * (1 + drift) * 1e9
    receive = true_host_ns + rng.exponential(2e6, len(sensor_s)) + 0.2e6  # 0.2 ms + queueing
    m = HostClockMap()
    mapped = np.array([m.update(s, int(r)) for s, r in zip(sensor_s, receive)])
    assert np.all(np.diff(mapped) > 0)
    assert np.all(mapped <= receive)
    tail = slice(-2000, None)
    assert np.abs(mapped[tail] - true_host_ns[tail]).max() < 0.5e6  # within 0.5 ms of the truth
    assert abs(m.drift_ppm + 50.0) < 10.0


def test_an_accepted_forward_jump_that_the_next_timestamps_contradict_is_undone():
    tl = SensorTimeline(0.005)
    # 10000 arrives as 10000 + 40 ms (a flipped second byte): plausible, so accepted;
    # the next ones contradict it.
    stamps = [0, 5000, 50000, 15000, 20000, 25000, 55000, 60000]
    out = [tl.accept(s) for s in stamps]
    assert tl.rejected == 1
    emitted = [t for t in out if t is not None]
    assert np.all(np.diff(emitted) > 0)
    # 15000..25000 lie behind the emitted 50000: dropped and counted as missing.
    assert out[3:6] == [None, None, None]
    assert out[6:] == [pytest.approx(0.055), pytest.approx(0.06)]
    received = len(emitted)
    assert received + tl.gaps == 13  # 0 .. 60000 in 5 ms steps


def test_restart_twice_before_a_sample_counts_the_whole_outage():
    tl = SensorTimeline(0.005)
    tl.accept(0)
    tl.restart(1.0)  # a session that configured but got no packet
    tl.restart(3.0)
    assert tl.accept(777) == pytest.approx(3.0) and tl.gaps == 599


def test_undone_jump_across_the_wrap_counts_no_wrap():
    tl = SensorTimeline(0.005)
    for s in (U32 - 20000, U32 - 15000):
        tl.accept(s)
    tl.accept(30000)  # corrupt: jumps ahead across the wrap
    tl.accept(U32 - 10000)  # contradicts it
    assert tl.wraps == 0 and tl.rejected == 1
    tl.accept((U32 - 5000 + 10000) % U32)
    assert tl.wraps == 1


def test_filter_loop_quantised_stamps_are_neither_gaps_nor_corrupt():
    tl = SensorTimeline(0.005)
    due = np.arange(2000) * 5000
    stamps = (due // 4000) * 4000  # 5 ms streaming stamped by a 250 Hz filter loop
    out = [tl.accept(int(s)) for s in stamps]
    assert tl.gaps == 0 and tl.rejected == 0 and None not in out
    slow = (due // 5556) * 5556  # a 180 Hz filter: some samples repeat a stamp
    tl = SensorTimeline(0.005)
    for s in slow:
        tl.accept(int(s))
    assert tl.rejected == 0 and tl.duplicates > 0


def _emulated_line(seconds: float, drift_ppm: float, faults: bool, filter_rate: float | None, seed: int = 0, rate: float = 200.0):
    """A 3-Space's stream as the driver meets it: u32 microsecond timestamps of a
    clock ``drift_ppm`` fast, stamped at the last ``filter_rate`` tick (None: at
    the packet's own time, as the emulator does by default), arriving
    after a queueing delay with rare stalls, in order; with ``faults`` the
    emulator's fault line (a byte of 1 in 200 timestamps corrupted, 1 in 1000
    packets lost, 1 in 1000 duplicated, a backlog of 2 s read at once at connect).
    Yields (raw timestamp, receive ns, host ns of the stamped instant or None for
    a corrupted one)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    due = 5.0 + np.arange(n) / rate
    elapsed = due * (1 + drift_ppm * 1e-6)
    if filter_rate:
        elapsed = np.floor(elapsed * filter_rate + 1e-9) / filter_rate
    truth = elapsed / (1 + drift_ppm * 1e-6)
    raw = (123_456_789 + np.round(elapsed * 1e6).astype(np.int64)) % U32
    delay = 1e-4 + rng.exponential(5e-4, n)
    stalls = rng.random(n) < 0.002
    delay[stalls] += rng.uniform(0.005, 0.05, stalls.sum())
    receive = np.maximum.accumulate(due + delay)
    if faults:
        receive[:400] = receive[400]
    for i in range(n):
        if faults and rng.random() < 0.001:
            continue
        stamp, true_ns = int(raw[i]), int(truth[i] * 1e9)
        if faults and rng.random() < 0.005:
            stamp ^= int(rng.integers(1, 256)) << int(8 * rng.integers(0, 4))
            true_ns = None
        for _ in range(2 if faults and rng.random() < 0.001 else 1):
            yield stamp, int(receive[i] * 1e9), true_ns


@pytest.mark.parametrize("drift, faults, filter_rate, tolerance_ppm, settle_s", [
    (0.0, True, None, 20.0, 10.0), (80.0, False, None, 5.0, 10.0), (80.0, True, None, 5.0, 10.0),
    (80.0, True, 250.0, 5.0, 30.0), (0.0, True, 250.0, 20.0, 30.0),
])
def test_ten_minutes_of_a_faulty_line_keep_the_clock_true(drift, faults, filter_rate, tolerance_ppm, settle_s):
    """Ten emulated minutes at 200 Hz: the drift estimate within tolerance of the
    truth, and every good sample's mapped time within 1 ms of the host time of
    the instant it was stamped at, once settled (10 s; 30 s, the fit's history,
    with filter-tick stamps, whose sawtooth the line must have seen bottom out).
    A least-squares line through the windows' minima (before) drifted 140 ppm and
    mapped samples 270 ms off under the same faults."""
    tl, clock = SensorTimeline(1 / 200.0), HostClockMap()
    worst, start = 0.0, None
    for stamp, receive_ns, true_ns in _emulated_line(600.0, drift, faults, filter_rate):
        timed = sample_time(tl, clock, stamp, receive_ns)
        if timed is None:
            continue
        mapped = timed[1]
        assert mapped <= receive_ns + 1_000  # never after it arrived (1 ns a packet of a backlog read at once)
        start = receive_ns if start is None else start
        if true_ns is not None and receive_ns - start > settle_s * 1e9:
            worst = max(worst, abs(mapped - true_ns) / 1e6)
    assert abs(clock.drift_ppm - drift) <= tolerance_ppm, clock.drift_ppm
    assert worst < 1.0, worst
    assert clock.windows == 30 and clock.residual_us < 1000.0  # below a filter tick's sawtooth


def test_samples_found_corrupt_after_they_were_handed_out_leave_the_envelope():
    """A window holding k corrupt timestamps: three jumped ahead by 10-30 ms (each
    handed out, then contradicted by the next timestamp) and one by 1.5 ms (less
    than a sample interval: nothing contradicts it). Their k-th smallest offset is
    then the 1.5 ms one, below the true envelope by less than ``outlier_ms``, and
    the line pivots on it (so it did in a real run: 156 ppm for 80); with the
    contradicted ones taken back the k-th smallest is a good sample's. (The
    window sits just after the middle of the fit's span, where the line pivots.)"""
    rng = np.random.default_rng(1)
    due_us = 1_000_000 + 5000 * np.arange(40 * 200)
    delay_ns = 100_000 + rng.exponential(50_000, len(due_us))
    spoiled = {int(w) * 200 + j: jump for w in (26,) for j, jump in zip((20, 60, 100, 140), (10_000, 20_000, 30_000, 1_500))}

    def run(retract: bool) -> tuple[HostClockMap, SensorTimeline]:
        tl, clock = SensorTimeline(0.005), HostClockMap()
        if not retract:
            clock.retract = lambda: None
        for i, (due, delay) in enumerate(zip(due_us, delay_ns)):
            sample_time(tl, clock, int(due + spoiled.get(i, 0)), int(due * 1000 + delay))
        return clock, tl

    clock, tl = run(retract=True)
    assert tl.retracted == 3 and clock.retracted == 3
    assert abs(clock.drift_ppm) < 2.0 and clock.outliers == 0
    plain, _ = run(retract=False)
    assert abs(plain.drift_ppm) > 20.0  # what the test guards against


def test_a_reader_naps_until_just_before_the_frames_sample_unless_packets_beat_the_map():
    """ThreeSpaceSensor._nap: with a fitted map it sleeps until NAP_MARGIN_S before
    the frame-completing sample can arrive (never more than a frame); a packet that
    arrived earlier than the map allows (a clock that stepped) means the map is no
    bound, and it does not sleep at all."""
    import time

    from gaitcast.daemon.sensor import NAP_MARGIN_S, ThreeSpaceSensor

    sensor = ThreeSpaceSensor("/dev/null", rate=200.0)
    base = time.monotonic_ns() - 5_000_000_000  # sensor time 0 five seconds ago, 1 ms transport
    for i in range(800):
        sensor._clock.update(i / 200.0, base + int(i / 200.0 * 1e9) + 1_000_000)
    assert sensor._clock.earliest_ns(1.0) is not None
    now_s = (time.monotonic_ns() - base) / 1e9
    sensor._last_time = now_s
    due = now_s + 0.030  # the frame's sample: 30 ms from now
    started = time.monotonic()
    sensor._nap(due, base + int(now_s * 1e9) + 1_000_000, NAP_MARGIN_S * 1e9)
    slept = time.monotonic() - started
    assert 0.030 - NAP_MARGIN_S - 0.002 < slept < 0.030 - NAP_MARGIN_S + 0.030, slept  # (a loaded host oversleeps)
    started = time.monotonic()
    sensor._nap(due, base + int(now_s * 1e9) - 50_000_000, NAP_MARGIN_S * 1e9)  # 50 ms before the map's bound
    assert time.monotonic() - started < 0.012  # a nap would be 20 ms
    started = time.monotonic()
    sensor._nap(now_s + 5.0, base + int(now_s * 1e9) + 1_000_000, NAP_MARGIN_S * 1e9)  # never longer than a frame
    assert time.monotonic() - started < 1 / 30 + 0.030
