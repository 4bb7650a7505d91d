"""Sensor samples -> 30 Hz frames -> poses: the part of the daemon that does not
touch sockets (replay of a recording uses it too).

Each sample is pushed into the decimator on its own, so a frame knows exactly
which sample's arrival completed it: the host receive time of that sample is the
frame's capture time, the start of the latency the daemon reports. That sample
also carries its sensor time mapped onto the host's clock (the sensor-clock map,
:class:`gaitcast.daemon.sensor_clock.HostClockMap`), from which the frame's own
instant on the host's clock follows: what frames of different pedestrians are
aligned by, free of the host's scheduling delays.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gaitcast.daemon.sensor import ImuSample
from gaitcast.errors import ConfigError
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.runtime.reconstructor import Pose, Reconstructor, RuntimeConfig
from gaitcast.models.sensor.decimate import Decimator, Frames
from gaitcast.models.sensor.features import FRAME_RATE, ImuFeatureConfig, frame_row, sample_rows
from gaitcast.protocol.wire import FLAG_LOW_CONFIDENCE, FLAG_NO_SAMPLES, FLAG_RESET, LOW_CONFIDENCE

MAX_GAP_S = 0.5
"""A longer silence of the sensor restarts the frames and the reconstructor's
belief instead of filling the gap with empty frames (shorter ones are filled,
each empty frame flagged)."""


@dataclass
class Frame:
    """One reconstructed 30 Hz frame.

    Attributes
    ----------
    seq : int
        Frame number since the pipeline started (contiguous, no gaps).
    sensor_time : float
        The frame's label on the sensor's clock, seconds.
    capture_ns : int
        Host monotonic ns at which the sample that completed the frame was read.
    sample_ns : int
        The frame's instant (``sensor_time``) on the host's monotonic clock,
        through the sensor-clock map: the mapped time of the last sample before
        the completing one, less the sensor time between the label and it.
    samples : int
        Sensor samples averaged into the frame (0: none arrived in its bin).
    features : ndarray, shape (D,)
        The frame's IMU features (a view, valid until the next frame).
    pose : Pose
        The reconstruction (views into the reconstructor's buffers).
    flags : int
        ``FLAG_*`` bits of the wire protocol.
    epoch : int
        Resets so far, after the first frame (a sensor silence over 0.5 s, a
        heading reset, a model reload).
    inference_ns : int
        Time the reconstructor took for this frame.
    made_ns : int
        Host monotonic ns at which the pipeline began this frame (its samples
        decimated; the latency budget's end of decimation).
    """

    seq: int
    sensor_time: float
    capture_ns: int
    sample_ns: int
    samples: int
    features: np.ndarray
    pose: Pose
    flags: int
    epoch: int
    inference_ns: int
    made_ns: int = 0


Emit = Callable[[Frame], None]
"""Where a pipeline hands each frame as it is made (valid until it returns)."""


class Pipeline:
    """Decimation, features and reconstruction of one sensor's stream.

    Parameters
    ----------
    model : HierarchicalModel
    runtime : RuntimeConfig
    sample_rate : float
        The sensor's native rate, Hz: what the model's anti-alias filter (if it
        has one) is designed for.

    Raises
    ------
    ConfigError
        The model's anti-alias filter cannot run at ``sample_rate``.
    """

    def __init__(self, model: HierarchicalModel, runtime: RuntimeConfig | None = None, *, sample_rate: float) -> None:
        self.model = model
        self.features = ImuFeatureConfig.of_meta(model.meta)
        self.reconstructor = Reconstructor(model, runtime or RuntimeConfig())
        self._c = self.features.sample_channels
        # Decimated together: the feature channels, then the sensor's forward axis
        # (whose 30 Hz mean gives the yaw that keeps the heading from drifting).
        try:
            prefilter = self.features.prefilter(self._c + 3, sample_rate)
        except ValueError as e:
            raise ConfigError(f"the model's anti-alias filter: {e}") from None
        self.decimator = Decimator(self._c + 3, FRAME_RATE, max_gap=MAX_GAP_S, prefilter=prefilter)
        self._rows = np.empty((64, self._c + 3))  # a read's samples' channels (grown if a read brings more)
        self._y = np.full(self._c, np.nan)
        self._features = np.empty(self._c)  # a frame's features (frame_row writes them)
        self.seq = 0
        self.epoch = 0
        self._reset_pending = True
        self._discontinuities = 0
        self._mapped = (0.0, 0)  # the last pushed sample's sensor time (s) and its host time (ns) through the clock map
        self.empty_frames = 0
        """Frames whose bin held no sample."""

    def warm_up(self) -> None:
        """Compile or load the kernels before the first sample (see Reconstructor.warm_up)."""
        self.reconstructor.warm_up()
        frame_row(np.zeros(self._c + 3), self.features.gravity_direction, self._features)
        sample_rows(np.zeros((1, 10)), self.features.gravity_direction, self._rows)
        if self.decimator.prefilter is not None:
            self.decimator.prefilter.warm_up()

    def reset(self) -> None:
        """Forget the belief and re-anchor the root where it is now (the next
        frame carries ``FLAG_RESET`` and a new epoch)."""
        self.reconstructor.forget()
        self._reset_pending = True

    def re_anchor(self, position: np.ndarray | None = None, heading: float = 0.0) -> None:
        """Heading reset: the root at ``position`` facing ``heading`` from the next
        frame on (which carries ``FLAG_RESET`` and a new epoch); the gait belief stays."""
        self.reconstructor.re_anchor(position, heading)
        self._reset_pending = True

    def push(self, sample: ImuSample, emit: Emit) -> None:
        """Add one sample; ``emit`` each frame its arrival completes (usually none
        or one; more after a short gap, each of the empty ones flagged)."""
        self.push_many([sample], emit)

    def push_many(self, samples: list[ImuSample], emit: Emit) -> None:
        """Add samples in order; ``emit`` each frame their arrivals complete, with
        the receive time of the sample that completed it, as it is made: the same
        frames as pushing them one by one (the channels are computed for all at
        once, by one call of :func:`sample_rows`: a 200 Hz stream would pay a
        call's cost on every sample)."""
        if not samples:
            return
        if len(samples) > len(self._rows):
            self._rows = np.empty((2 * len(samples), self._c + 3))
        rows = self._rows
        sample_rows(np.array([(*s.accel, *s.gyro, *s.quat) for s in samples], dtype=np.float64), self.features.gravity_direction, rows)
        for i, sample in enumerate(samples):
            out = self.decimator.push_sample(sample.sensor_time, rows[i])
            # Bins closed by a discontinuity are from before the silence: stepped
            # first, then the belief is reset for the first frame after it.
            self._frames(out, sample.receive_ns, emit)
            self._mapped = (sample.sensor_time, sample.host_time_ns)
            if self.decimator.discontinuities != self._discontinuities:
                self._discontinuities = self.decimator.discontinuities
                self.reset()

    @property
    def next_frame_at(self) -> float | None:
        """The sensor time (s) from which a sample completes the open frame: the
        end of its bin (None before the first sample)."""
        return self.decimator.bin_end

    def flush(self, now_ns: int, emit: Emit) -> None:
        """Close the open bin now (the sensor went silent: its last frame should
        not wait for the next sample, which may never come); ``emit`` its frame."""
        self._frames(self.decimator.flush(), now_ns, emit)

    def _frames(self, out: Frames, capture_ns: int, emit: Emit) -> None:
        # Each frame's instant through the map of the sample before the one that
        # closed it: the last of its bin, or, for bins a discontinuity closed, the
        # last before the silence (not one of the new time base).
        # One at a time: a frame's pose is a view of the reconstructor's buffers,
        # which the next frame overwrites (a list of several, as after a short
        # gap, would all have carried the last one's pose).
        for i in range(len(out)):
            t = float(out.times[i])
            sample_ns = self._mapped[1] - int(round((self._mapped[0] - t) * 1e9))
            emit(self._frame(t, out.values[i], int(out.counts[i]), capture_ns, sample_ns))

    def _frame(self, t: float, values: np.ndarray, count: int, capture_ns: int, sample_ns: int) -> Frame:
        flags = 0
        if self._reset_pending:
            flags |= FLAG_RESET
            self.epoch += 1 if self.seq else 0
            self._reset_pending = False
        made_ns = time.monotonic_ns()
        started = time.perf_counter_ns()
        if count:
            y = self._features
            yaw = frame_row(values, self.features.gravity_direction, y)
        else:
            flags |= FLAG_NO_SAMPLES
            self.empty_frames += 1
            y, yaw = self._y, float("nan")
        pose = self.reconstructor.step(y, yaw)
        took = time.perf_counter_ns() - started
        if pose.confidence < LOW_CONFIDENCE:
            flags |= FLAG_LOW_CONFIDENCE
        frame = Frame(self.seq, float(t), capture_ns, sample_ns, count, y, pose, flags, self.epoch, took, made_ns)
        self.seq += 1
        return frame
