"""The daemon's pipeline without sockets: samples -> 30 Hz frames -> poses, its
features equal training's, and gaps: short ones filled and flagged, long ones a
reset on the first frame after the silence."""

import numpy as np
import pytest

from gaitcast.daemon.pipeline import Pipeline
from gaitcast.daemon.sensor import ImuSample
from gaitcast.models.bvh import read_bvh
from gaitcast.models.features import imu_features
from gaitcast.models.samples import resolve_bvh
from gaitcast.models.training import TrainConfig
from gaitcast.models.virtual_imu import synthesize_imu
from gaitcast.protocol.wire import FLAG_NO_SAMPLES, FLAG_RESET


@pytest.fixture(scope="module")
def stream():
    return synthesize_imu(read_bvh(resolve_bvh("sample:walk")), rate=200.0)


def samples(stream, keep=None):
    for i, t in enumerate(stream.t):
        if keep is None or keep(t):
            yield ImuSample(float(t), 0, 1_000 + i, stream.accel[i], stream.gyro[i], stream.quat[i])


def run(pipe, source):
    return [f for s in source for f in pipe.push(s)]


def test_frames_are_contiguous_and_their_features_are_trainings(small_model, stream):
    model, _ = small_model
    pipe = Pipeline(model)
    frames = run(pipe, samples(stream)) + pipe.flush(0)
    _, expected = imu_features(stream, TrainConfig.of_model(model).features, origin=float(stream.t[0]))
    assert [f.seq for f in frames] == list(range(len(frames))) and len(frames) == len(expected)
    got = np.array([f.features for f in run(Pipeline(model), samples(stream))] + [frames[-1].features])
    assert np.allclose(got, expected, atol=1e-9)
    assert frames[0].flags & FLAG_RESET and not any(f.flags & FLAG_RESET for f in frames[1:])
    assert all(f.samples > 0 and f.epoch == 0 for f in frames)


def test_a_short_gap_is_filled_with_flagged_empty_frames(small_model, stream):
    pipe = Pipeline(small_model[0])
    frames = run(pipe, samples(stream, keep=lambda t: not 3.0 <= t < 3.2))
    empty = [f for f in frames if f.flags & FLAG_NO_SAMPLES]
    assert len(empty) in (5, 6, 7) and all(f.samples == 0 and np.isnan(f.features).all() for f in empty)
    assert all(np.isfinite(f.pose.rotations).all() for f in frames)
    assert pipe.empty_frames == len(empty) and not any(f.flags & FLAG_RESET for f in frames[1:])


def test_a_long_silence_resets_on_the_first_frame_after_it(small_model, stream):
    pipe = Pipeline(small_model[0])
    frames = run(pipe, samples(stream, keep=lambda t: not 3.0 <= t < 4.0))
    resets = [i for i, f in enumerate(frames) if f.flags & FLAG_RESET]
    assert resets[0] == 0 and len(resets) == 2
    after = frames[resets[1]]
    assert after.sensor_time >= 4.0 and frames[resets[1] - 1].sensor_time <= 3.0
    assert after.epoch == 1 and frames[resets[1] - 1].epoch == 0
    assert [f.seq for f in frames] == list(range(len(frames)))  # seq counts frames, not time
    assert not any(f.flags & FLAG_NO_SAMPLES for f in frames)
