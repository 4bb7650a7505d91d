"""The daemon's pipeline without sockets: samples -> 30 Hz frames -> poses, its
features equal training's, and gaps: short ones filled and flagged, long ones a
reset on the first frame after the silence."""

import dataclasses

import numpy as np
import pytest

from gaitcast.daemon.pipeline import Pipeline
from gaitcast.daemon.sensor import ImuSample
from gaitcast.models.learning.training import TrainConfig
from gaitcast.models.motion.bvh import read_bvh
from gaitcast.models.motion.samples import resolve_bvh
from gaitcast.models.sensor.features import imu_features
from gaitcast.models.sensor.virtual_imu import synthesize_imu
from gaitcast.protocol.wire import FLAG_NO_SAMPLES, FLAG_RESET


@pytest.fixture(scope="module")
def stream():
    return synthesize_imu(read_bvh(resolve_bvh("sample:walk")), rate=200.0)


def samples(stream, keep=None):
    for i, t in enumerate(stream.t):
        if keep is None or keep(t):
            yield ImuSample(float(t), 0, 1_000 + i, stream.accel[i], stream.gyro[i], stream.quat[i])


def keep(out):
    """An ``emit`` that keeps each frame with a copy of its features (a frame's
    features and pose are views, valid only while it is being emitted)."""
    return lambda frame: out.append(dataclasses.replace(frame, features=frame.features.copy()))


def run(pipe, source):
    """Every frame the samples complete (their scalars and features)."""
    out = []
    for s in source:
        pipe.push(s, keep(out))
    return out


def flushed(pipe, now_ns):
    out = []
    pipe.flush(now_ns, keep(out))
    return out


def test_frames_are_contiguous_and_their_features_are_trainings(small_model, stream):
    model, _ = small_model
    pipe = Pipeline(model, sample_rate=200.0)
    frames = run(pipe, samples(stream)) + flushed(pipe, 0)
    _, expected = imu_features(stream, TrainConfig.of_model(model).features, origin=float(stream.t[0]))
    assert [f.seq for f in frames] == list(range(len(frames))) and len(frames) == len(expected)
    got = np.array([f.features for f in run(Pipeline(model, sample_rate=200.0), samples(stream))] + [frames[-1].features])
    assert np.allclose(got, expected, atol=1e-9)
    assert frames[0].flags & FLAG_RESET and not any(f.flags & FLAG_RESET for f in frames[1:])
    assert all(f.samples > 0 and f.epoch == 0 for f in frames)


def test_a_short_gap_is_filled_with_flagged_empty_frames(small_model, stream):
    pipe = Pipeline(small_model[0], sample_rate=200.0)
    frames = run(pipe, samples(stream, keep=lambda t: not 3.0 <= t < 3.2))
    empty = [f for f in frames if f.flags & FLAG_NO_SAMPLES]
    assert len(empty) in (5, 6, 7) and all(f.samples == 0 and np.isnan(f.features).all() for f in empty)
    assert all(np.isfinite(f.pose.rotations).all() for f in frames)
    assert pipe.empty_frames == len(empty) and not any(f.flags & FLAG_RESET for f in frames[1:])


def test_a_long_silence_resets_on_the_first_frame_after_it(small_model, stream):
    pipe = Pipeline(small_model[0], sample_rate=200.0)
    frames = run(pipe, samples(stream, keep=lambda t: not 3.0 <= t < 4.0))
    resets = [i for i, f in enumerate(frames) if f.flags & FLAG_RESET]
    assert resets[0] == 0 and len(resets) == 2
    after = frames[resets[1]]
    assert after.sensor_time >= 4.0 and frames[resets[1] - 1].sensor_time <= 3.0
    assert after.epoch == 1 and frames[resets[1] - 1].epoch == 0
    assert [f.seq for f in frames] == list(range(len(frames)))  # seq counts frames, not time
    assert not any(f.flags & FLAG_NO_SAMPLES for f in frames)


def _frame_key(f):
    return (f.seq, f.sensor_time, f.capture_ns, f.sample_ns, f.samples, f.flags, f.epoch, f.features.tobytes(), f.pose.rotations.tobytes(), f.pose.root_position.tobytes())


def test_batches_of_samples_give_the_frames_of_one_by_one(small_model, stream):
    """The daemon pushes each read's samples at once (uneven batches, a silence
    and a gap among them): the same frames, bit for bit, each with the receive
    time of the sample that completed it, as pushing them one by one (replay)."""
    model, _ = small_model
    source = list(samples(stream, keep=lambda t: not (3.0 < t < 3.2 or 6.0 < t < 7.5)))
    one = Pipeline(model, sample_rate=200.0)
    expected, got = [], []
    for s in source:
        one.push(s, lambda f: expected.append(_frame_key(f)))
    batched, i = Pipeline(model, sample_rate=200.0), 0
    rng = np.random.default_rng(1)
    while i < len(source):
        n = int(rng.integers(1, 15))
        batched.push_many(source[i : i + n], lambda f: got.append(_frame_key(f)))
        i += n
    assert got == expected and len(got) > 200
    # A short gap's empty frames each carry their own pose (a list of frames
    # made before any was used would all have shown the last one's).
    gap = [k for k in expected[85:100]]
    assert len({k[8] for k in gap}) == len(gap)


def test_next_frame_at_is_where_the_open_bin_ends(small_model, stream):
    model, _ = small_model
    pipe = Pipeline(model, sample_rate=200.0)
    assert pipe.next_frame_at is None
    src = list(samples(stream))
    assert run(pipe, src[:1]) == []
    end = pipe.next_frame_at
    assert end == pytest.approx(src[0].sensor_time + 0.5 / 30)
    before = [s for s in src[1:] if s.sensor_time < end]
    assert run(pipe, before) == []  # samples of the open bin complete nothing
    first_after = src[1 + len(before)]
    assert first_after.sensor_time >= end and len(run(pipe, [first_after])) == 1


def test_read_wakes_on_the_sample_that_completes_a_frame():
    """``read(wake_at=T)`` sleeps through the samples before T and returns with
    the first at or after it (the reader thread notifies only then)."""
    import threading
    import time

    from gaitcast.daemon.sensor import ThreeSpaceSensor

    sensor = ThreeSpaceSensor("/dev/null", rate=1000.0)
    stop = threading.Event()

    def feed() -> None:  # the reader thread's side: 1 kHz packets
        for i in range(2000):
            if stop.is_set():
                return
            sensor._on_packet(1000 * i, (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0), time.monotonic_ns())
            time.sleep(0.001)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        first = sensor.read(timeout=2.0)
        assert first
        wake_at = first[-1].sensor_time + 0.05
        got = sensor.read(timeout=2.0, wake_at=wake_at)
        times = [s.sensor_time for s in got]
        assert times[-1] >= wake_at - 1e-9 and len(times) >= 30  # it slept through ~50 samples
        assert sum(t >= wake_at - 1e-9 for t in times) <= 10  # and woke at the first after T (a busy machine: a few ms late, not the 2 s timeout)
        assert sensor.read(timeout=0.05, wake_at=1e9) != []  # the time is up: what arrived
    finally:
        stop.set()
        feeder.join(2)


def test_the_models_anti_alias_filter_runs_in_the_daemon_at_the_sensors_rate(small_model):
    """Models trained today low-pass before the bins (the features test above holds
    with it on); a sensor rate the filter cannot run at is a configuration error."""
    from gaitcast.errors import ConfigError

    model, _ = small_model
    features = TrainConfig.of_model(model).features
    assert features.anti_alias_hz == 8.0 and Pipeline(model, sample_rate=200.0).decimator.prefilter is not None
    with pytest.raises(ConfigError, match="above 16 Hz"):
        Pipeline(model, sample_rate=15.0)


def test_a_frames_sample_time_is_its_instant_through_the_clock_map_not_its_arrival(small_model, stream):
    """Receive times delayed by up to 40 ms at random (a loaded host) move each
    frame's capture time with them; its sample time is the frame's label on the
    host's clock through the samples' mapped times (here: 2 s + sensor time,
    exactly), whatever the delays."""
    rng = np.random.default_rng(3)
    delays = rng.uniform(0.0, 40e6, size=len(stream.t)).astype(np.int64)
    source = (ImuSample(float(t), int(2e9 + t * 1e9), int(2e9 + t * 1e9) + int(delays[i]), stream.accel[i], stream.gyro[i], stream.quat[i])
              for i, t in enumerate(stream.t))
    frames = run(Pipeline(small_model[0], sample_rate=200.0), source)
    label_ns = np.array([2e9 + f.sensor_time * 1e9 for f in frames])
    assert np.abs(np.array([f.sample_ns for f in frames]) - label_ns).max() <= 1.0
    late = np.array([f.capture_ns for f in frames]) - label_ns
    assert late.min() > 0 and np.ptp(late) > 20e6  # arrivals: after the label, and scattered
