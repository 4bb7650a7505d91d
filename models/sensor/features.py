"""Features at 30 Hz (method.md section 2), written once for training and runtime.

Y, the IMU features of frame k: the mean specific force (m/s^2) and angular rate
(rad/s) of the samples in the frame's bin, in the sensor frame; optionally the
gravity direction in the sensor frame (heading-free; from the sensor's orientation).
Training computes them through :func:`imu_features` (:func:`imu_sample_channels`,
decimation, :func:`imu_frame_features`); the daemon does the same in numba, a read's
samples at a time (:func:`sample_rows`) and a frame at a time (:func:`frame_row`),
tested equal to those.

X, the pose features of frame k (skeleton-specific):

- ``rotations`` (J, 4): local joint rotations, w >= 0. The hips carry their global
  rotation with the heading removed; joints above the hips (a static ``joint_Root``)
  are folded into the hips: identity.
- ``angular_velocity`` (J, 3): ``log(q_{k-1}^-1 q_k) / dt``, rad/s, in the joint frame.
- ``root_delta`` (3,): hips displacement since frame k-1 in the heading frame of
  k-1: (forward, lateral to the left, up), metres.
- ``yaw_delta``: heading change since k-1, radians, positive turning left (about +Y).
- ``root_height``: hips height above y = 0, metres.

The heading is the direction the pelvis faces: the horizontal normal of the line
from the right to the left hip joint. Frame 0's differences copy frame 1's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from gaitcast.errors import DataError
from gaitcast.models import quat
from gaitcast.models.motion.joint_map import JointMap, detect_joint_map
from gaitcast.models.motion.skeleton import Motion
from gaitcast.models.sensor.decimate import Frames, LowPass, decimate
from gaitcast.models.sensor.virtual_imu import UP, ImuStream

FRAME_RATE = 30.0
"""Hz: the rate of every feature, model and published frame."""


@dataclass(frozen=True)
class ImuFeatureConfig:
    """Which IMU features a model uses.

    Attributes
    ----------
    gravity_direction : bool
        Append the unit gravity-opposing ("up") direction in the sensor frame.
    anti_alias_hz : float
        Cutoff of the causal Butterworth low-pass every sample channel passes
        through at the native rate before the 30 Hz bins
        (:class:`gaitcast.models.sensor.decimate.LowPass`), Hz; 0 for none (models made
        before it).
    anti_alias_order : int
        That filter's order.
    """

    gravity_direction: bool = False
    anti_alias_hz: float = 0.0
    anti_alias_order: int = 2

    @classmethod
    def of_meta(cls, meta: dict) -> ImuFeatureConfig:
        """The features a model was trained on, from its meta (defaults for what an older model does not say)."""
        stored = meta["imu_features"]
        return cls(
            gravity_direction=bool(stored.get("gravity_direction", False)),
            anti_alias_hz=float(stored.get("anti_alias_hz", 0.0)),
            anti_alias_order=int(stored.get("anti_alias_order", 2)),
        )

    def prefilter(self, channels: int, rate: float) -> LowPass | None:
        """The anti-alias filter for ``channels`` values sampled at ``rate`` Hz
        (None when the model has none)."""
        if not self.anti_alias_hz:
            return None
        return LowPass(channels, rate, self.anti_alias_hz, self.anti_alias_order)

    @property
    def sample_channels(self) -> int:
        return 9 if self.gravity_direction else 6

    @property
    def names(self) -> list[str]:
        """Names of the feature columns, in order."""
        names = ["accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z"]
        if self.gravity_direction:
            names += ["up_x", "up_y", "up_z"]
        return names


def imu_sample_channels(accel: np.ndarray, gyro: np.ndarray, orientation: np.ndarray, config: ImuFeatureConfig) -> np.ndarray:
    """Per-sample values to decimate, shape (n, config.sample_channels).

    Parameters
    ----------
    accel : ndarray, shape (n, 3)
        m/s^2, sensor frame.
    gyro : ndarray, shape (n, 3)
        rad/s, sensor frame.
    orientation : ndarray, shape (n, 4)
        Sensor -> world, w-first (only used for the gravity direction).
    """
    parts = [accel, gyro]
    if config.gravity_direction:
        parts.append(quat.rotate(quat.conjugate(orientation), UP))
    return np.concatenate(parts, axis=1)


@njit(cache=True)
def sample_rows(raw: np.ndarray, gravity_direction: bool, out: np.ndarray) -> None:
    """:func:`imu_sample_channels` and :func:`sensor_forward` of a batch of raw
    samples in one call (the daemon's path: numpy's cost is per call, and a
    200 Hz stream would pay a dozen calls a read).

    Parameters
    ----------
    raw : (n, 10) float64
        Per sample: accel (3, m/s^2), gyro (3, rad/s), orientation (4, sensor ->
        world, w-first, unit), sensor frame.
    gravity_direction : bool
        As :attr:`ImuFeatureConfig.gravity_direction`.
    out : (m, C + 3) float64, m >= n
        Its first n rows written: the C sample channels, then the sensor's
        forward axis in the world (the rows of :func:`imu_sample_channels` and
        :func:`sensor_forward`).
    """
    c = 9 if gravity_direction else 6
    if raw.shape[1] != 10 or out.shape[0] < raw.shape[0] or out.shape[1] != c + 3:
        raise ValueError("sample_rows: raw must be (n, 10) and out (>= n, C + 3)")
    for i in range(raw.shape[0]):
        for k in range(6):
            out[i, k] = raw[i, k]
        w, x, y, z = raw[i, 6], raw[i, 7], raw[i, 8], raw[i, 9]
        if gravity_direction:  # the world's up in the sensor frame: the conjugate's rotation of +Y
            out[i, 6] = 2.0 * (x * y + w * z)
            out[i, 7] = 1.0 - 2.0 * (x * x + z * z)
            out[i, 8] = 2.0 * (y * z - w * x)
        out[i, c] = 2.0 * (x * z + w * y)  # the sensor's +Z in the world
        out[i, c + 1] = 2.0 * (y * z - w * x)
        out[i, c + 2] = 1.0 - 2.0 * (x * x + y * y)


def imu_frame_features(values: np.ndarray, config: ImuFeatureConfig) -> np.ndarray:
    """Feature vectors from decimated sample channels, shape (M, D)."""
    y = np.array(values, dtype=np.float64, copy=True)
    if config.gravity_direction:
        up = y[:, 6:9]
        norm = np.linalg.norm(up, axis=1, keepdims=True)
        y[:, 6:9] = np.where(norm > 1e-9, up / np.maximum(norm, 1e-9), 0.0)
    return y


@njit(cache=True)
def frame_row(values: np.ndarray, gravity_direction: bool, y: np.ndarray) -> float:
    """:func:`imu_frame_features` and :func:`sensor_yaw` of one decimated row in one
    call (the daemon's path: a frame's handful of numpy calls cost 50-90 us on a
    core that slept since the last frame).

    Parameters
    ----------
    values : (C + 3,) float64
        A row of the daemon's decimator: the C sample channels (9 with the
        gravity direction, else 6), then the sensor's forward axis in the world.
    gravity_direction : bool
        As :attr:`ImuFeatureConfig.gravity_direction`.
    y : (C,) float64
        Written: the frame's features.

    Returns
    -------
    float
        The sensor's yaw, radians.
    """
    c = 9 if gravity_direction else 6
    if values.shape[0] != c + 3 or y.shape[0] != c:
        raise ValueError("frame_row: values must be (C + 3,) and y (C,)")
    for k in range(c):
        y[k] = values[k]
    if gravity_direction:
        norm = np.sqrt(values[6] * values[6] + values[7] * values[7] + values[8] * values[8])
        for k in range(6, 9):
            y[k] = values[k] / norm if norm > 1e-9 else 0.0
    return np.arctan2(values[c], values[c + 2])


def imu_features(
    stream: ImuStream, config: ImuFeatureConfig = ImuFeatureConfig(), origin: float = 0.0, n_frames: int | None = None
) -> tuple[Frames, np.ndarray]:
    """30 Hz IMU features of a whole stream.

    Parameters
    ----------
    stream : ImuStream
    config : ImuFeatureConfig
    origin : float
        Time of frame 0, seconds (0: aligned with the take's first mocap frame).
    n_frames : int, optional
        Keep exactly this many frames (the pose features' count: the last IMU bin
        can reach half a frame past the take's last mocap frame).

    Returns
    -------
    frames : Frames
        The decimation (times, sample counts per frame). The first and last frames
        average fewer samples (their bins hang over the take's ends).
    features : ndarray, shape (M, D)

    Raises
    ------
    DataError
        The stream is shorter than ``n_frames`` frames.
    """
    channels = imu_sample_channels(stream.accel, stream.gyro, stream.quat, config)
    frames = decimate(stream.t, channels, FRAME_RATE, origin, prefilter=config.prefilter(channels.shape[1], stream.rate))
    if n_frames is not None:
        if len(frames) < n_frames:
            raise DataError(f"{stream.meta.get('source', 'IMU stream')}: {len(frames)} IMU frames, {n_frames} needed")
        frames = Frames(*(getattr(frames, a)[:n_frames] for a in ("index", "times", "values", "counts")))
    return frames, imu_frame_features(frames.values, config)


FORWARD = np.array([0.0, 0.0, 1.0])
"""The sensor's +Z axis: out of the front of the shin."""


def sensor_forward(orientation: np.ndarray) -> np.ndarray:
    """The sensor's forward axis in the world, (n, 3), from its orientation
    (n, 4) (sensor -> world, w-first): the per-sample channels whose 30 Hz mean
    gives :func:`sensor_yaw`."""
    return quat.rotate(orientation, FORWARD)


def sensor_yaw(forward: np.ndarray) -> np.ndarray:
    """Heading of the sensor's forward axis about +Y, radians, (M,), from
    decimated forward axes (M, 3) (zero along +Z, positive towards +X, as
    :func:`heading_angle`). Not a model feature (it depends on where the world's
    zero is); the runtime uses it to keep its heading from drifting."""
    return np.arctan2(forward[:, 0], forward[:, 2])


def stream_yaw(stream: ImuStream, n_frames: int, origin: float = 0.0, config: ImuFeatureConfig = ImuFeatureConfig()) -> np.ndarray:
    """:func:`sensor_yaw` of a whole stream at 30 Hz, (n_frames,), unwrapped
    (through ``config``'s anti-alias filter, as the daemon's)."""
    frames = decimate(stream.t, sensor_forward(stream.quat), FRAME_RATE, origin, prefilter=config.prefilter(3, stream.rate))
    return np.unwrap(sensor_yaw(frames.values[:n_frames]))


@dataclass
class PoseFeatures:
    """Pose features of a motion at 30 Hz (see the module docstring).

    Attributes
    ----------
    rotations : ndarray, shape (F, J, 4)
    angular_velocity : ndarray, shape (F, J, 3)
    root_delta : ndarray, shape (F, 3)
    yaw_delta : ndarray, shape (F,)
    root_height : ndarray, shape (F,)
    heading : ndarray, shape (F,)
        Absolute heading, radians (not a feature: the take's own, for evaluation).
    root_position : ndarray, shape (F, 3)
        Absolute hips position, metres (not a feature).
    """

    rotations: np.ndarray
    angular_velocity: np.ndarray
    root_delta: np.ndarray
    yaw_delta: np.ndarray
    root_height: np.ndarray
    heading: np.ndarray
    root_position: np.ndarray

    def flat(self) -> np.ndarray:
        """The feature vector of every frame, shape (F, 7 J + 5):
        rotations, angular velocities, root delta, yaw delta, root height."""
        f = self.rotations.shape[0]
        return np.concatenate(
            (
                self.rotations.reshape(f, -1),
                self.angular_velocity.reshape(f, -1),
                self.root_delta,
                self.yaw_delta[:, None],
                self.root_height[:, None],
            ),
            axis=1,
        )


def heading_angle(left_hip: np.ndarray, right_hip: np.ndarray) -> np.ndarray:
    """Facing direction about +Y, radians, from the hip joints' positions (F, 3).

    Zero facing +Z, positive towards +X (a left turn for a Y-up right-handed body).
    """
    lateral = left_hip - right_hip
    forward = np.cross(lateral, UP)
    return np.arctan2(forward[:, 0], forward[:, 2])


def body_heading(joint_map: JointMap, global_positions: np.ndarray) -> np.ndarray:
    """Unwrapped facing direction of every frame, radians, shape (F,), from forward
    kinematics positions (F, J, 3) (see :func:`heading_angle`)."""
    left = global_positions[:, joint_map.joint("left_upper_leg")]
    right = global_positions[:, joint_map.joint("right_upper_leg")]
    return np.unwrap(heading_angle(left, right))


def pose_features(motion: Motion, joint_map: JointMap | None = None) -> PoseFeatures:
    """30 Hz pose features of ``motion`` (resampled to 30 Hz first when needed)."""
    motion = motion.resample(FRAME_RATE)
    jm = joint_map or detect_joint_map(motion.skeleton, motion.source)
    rot_g, pos_g = motion.forward_kinematics()
    hips = jm.joint("hips")
    heading = body_heading(jm, pos_g)
    heading_q = quat.from_axis_angle(UP, heading)

    rotations = motion.rotations.copy()
    rotations[:, hips] = quat.multiply(quat.conjugate(heading_q), rot_g[:, hips])
    rotations[:, motion.skeleton.ancestors(hips)] = quat.IDENTITY
    rotations = quat.canonical(rotations)

    n = motion.num_frames
    root = pos_g[:, hips]
    angvel = np.zeros(rotations.shape[:2] + (3,))
    root_delta = np.zeros((n, 3))
    yaw_delta = np.zeros(n)
    if n > 1:
        angvel[1:] = quat.log(quat.multiply(quat.conjugate(rotations[:-1]), rotations[1:])) / motion.frame_time
        step = root[1:] - root[:-1]
        c, s = np.cos(heading[:-1]), np.sin(heading[:-1])
        # Heading frame of frame k-1: forward (s, 0, c), left (c, 0, -s), up.
        root_delta[1:] = np.stack((s * step[:, 0] + c * step[:, 2], c * step[:, 0] - s * step[:, 2], step[:, 1]), axis=1)
        yaw_delta[1:] = np.diff(heading)
        angvel[0], root_delta[0], yaw_delta[0] = angvel[1], root_delta[1], yaw_delta[1]
    return PoseFeatures(
        rotations=rotations,
        angular_velocity=angvel,
        root_delta=root_delta,
        yaw_delta=yaw_delta,
        root_height=root[:, 1].copy(),
        heading=heading,
        root_position=root.copy(),
    )
