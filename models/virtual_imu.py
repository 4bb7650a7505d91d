"""The virtual shin IMU: what a 3-Space strapped to the right lower leg would measure.

No data set here recorded a real IMU alongside full-body capture, so the training
signal is synthesised from the motion (method.md section 3):

1. Forward kinematics at the mocap rate gives the lower-leg segment's frame (the
   knee joint's global rotation) and the knee, ankle and toe positions.
2. The sensor frame is anatomical and rigid with the shin: +Y along the shin towards
   the knee, +Z anterior (out of the front of the shin), +X = Y x Z (towards the
   person's left). Its fixed rotation relative to the bone frame is the mean, over
   the take, of the frame built from knee, ankle and toe positions; a skeleton's
   bone axes are arbitrary (Bandai bones point along X, CMU along Y), this is not.
   ``SensorPlacement.mount_deg`` rotates the sensor further on the leg.
3. The sensor point sits ``along`` of the way from knee to ankle, ``forward`` metres
   in front of the bone.
4. Positions are upsampled to the native rate with a cubic spline, rotations with a
   rotation spline (scipy's ``RotationSpline``: piecewise slerp would make the gyro
   step at every mocap frame), then differentiated: specific force
   ``a = R^T (p'' - g)``, ``g = (0, -9.81, 0)``, and body-frame angular rate.
5. The noise model adds white noise, a random-walk gyro bias and a fixed mounting
   misalignment about a random axis; every parameter is recorded.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import RotationSpline

from gaitcast.models import quat
from gaitcast.models.joint_map import JointMap, detect_joint_map
from gaitcast.models.skeleton import Motion

GRAVITY = 9.81
"""m/s^2; also the factor from the sensor's g to m/s^2, so both paths agree."""

UP = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class SensorPlacement:
    """Where the sensor sits on the body.

    Attributes
    ----------
    part : str
        Body part carrying the sensor (its joint is the segment's proximal end).
    child : str
        The part at the segment's distal end (ankle for the lower leg).
    along : float
        Fraction of the way from the proximal to the distal joint.
    forward : float
        Metres in front of the bone axis (anterior).
    mount_deg : tuple of 3 float
        Extra mounting rotation of the sensor on the leg, intrinsic XYZ degrees.
    """

    part: str = "right_lower_leg"
    child: str = "right_foot"
    along: float = 0.4
    forward: float = 0.04
    mount_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class NoiseModel:
    """Sensor noise. All zero by default (the clean signal).

    Attributes
    ----------
    accel_sigma : float
        White noise on each accelerometer axis per sample, m/s^2.
    gyro_sigma : float
        White noise on each gyro axis per sample, rad/s.
    gyro_bias_sigma : float
        Standard deviation of the initial gyro bias, rad/s.
    gyro_bias_walk : float
        Random-walk intensity of the gyro bias, rad/s per sqrt(s).
    misalign_deg : float
        Mounting misalignment: a fixed rotation by this angle about a random axis.
    seed : int
        Seed of the noise generator (the same seed gives the same noise).
    """

    accel_sigma: float = 0.0
    gyro_sigma: float = 0.0
    gyro_bias_sigma: float = 0.0
    gyro_bias_walk: float = 0.0
    misalign_deg: float = 0.0
    seed: int = 0

    # Levels sized from 3-Space datasheet orders of magnitude (gyro noise ~0.03 deg/s
    # /sqrt(Hz), accelerometer ~0.02 m/s^2 rms) and a badly strapped, noisy "high".
    LEVELS = ("none", "low", "high")

    @classmethod
    def level(cls, name: str, *, misalign_deg: float = 0.0, seed: int = 0) -> NoiseModel:
        """A named noise level: ``"none"``, ``"low"`` or ``"high"``."""
        table = {
            "none": cls(),
            "low": cls(accel_sigma=0.05, gyro_sigma=0.005, gyro_bias_sigma=0.002, gyro_bias_walk=0.0005),
            "high": cls(accel_sigma=0.3, gyro_sigma=0.03, gyro_bias_sigma=0.02, gyro_bias_walk=0.003),
        }
        if name not in table:
            raise ValueError(f"unknown noise level {name!r}; use one of {', '.join(cls.LEVELS)}")
        base = table[name]
        return cls(base.accel_sigma, base.gyro_sigma, base.gyro_bias_sigma, base.gyro_bias_walk, misalign_deg, seed)


@dataclass
class ImuStream:
    """IMU samples at the native rate.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Sample times, seconds from the start of the take.
    accel : ndarray, shape (N, 3)
        Specific force in the sensor frame, m/s^2 (gravity included: at rest and
        level it reads +9.81 on +Y).
    gyro : ndarray, shape (N, 3)
        Angular rate in the sensor frame, rad/s.
    quat : ndarray, shape (N, 4)
        Sensor orientation (sensor frame -> world, Y-up), w-first.
    rate : float
        Native rate, Hz.
    meta : dict
        Provenance: source, placement, noise, rate.
    """

    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    quat: np.ndarray
    rate: float
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def shin_mount(global_rot: np.ndarray, proximal: np.ndarray, distal: np.ndarray, toes: np.ndarray, bone: int) -> np.ndarray:
    """Fixed rotation from the bone frame to the anatomical shin frame, shape (4,).

    Parameters
    ----------
    global_rot : ndarray, shape (F, J, 4)
    proximal, distal, toes : ndarray, shape (F, 3)
        Knee, ankle and toe positions, metres.
    bone : int
        Joint index of the segment (the knee joint).
    """
    y = _normalize(proximal - distal)
    foot = toes - distal
    z = _normalize(foot - np.sum(foot * y, axis=-1, keepdims=True) * y)
    x = np.cross(y, z)
    anatomical = quat.from_matrix(np.stack((x, y, z), axis=-1))
    per_frame = quat.multiply(quat.conjugate(global_rot[:, bone]), anatomical)
    per_frame = quat.align_hemisphere(per_frame, per_frame[0])
    return quat.normalize(per_frame.mean(axis=0))


def synthesize_imu(
    motion: Motion,
    *,
    joint_map: JointMap | None = None,
    placement: SensorPlacement = SensorPlacement(),
    noise: NoiseModel = NoiseModel(),
    rate: float = 200.0,
) -> ImuStream:
    """Synthesise the native-rate IMU stream of a sensor on the body.

    Parameters
    ----------
    motion : Motion
        Any rate; at least 4 frames.
    joint_map : JointMap, optional
        Detected from the skeleton when omitted.
    placement, noise : see :class:`SensorPlacement`, :class:`NoiseModel`.
    rate : float
        Native sample rate, Hz (the 3-Space default in gaitcast is 200 Hz).

    Returns
    -------
    ImuStream
        Samples at ``k / rate`` for every ``k`` inside the take's time span.
    """
    if motion.num_frames < 4:
        raise ValueError(f"{motion.source}: need at least 4 frames to synthesise an IMU, got {motion.num_frames}")
    jm = joint_map or detect_joint_map(motion.skeleton)
    rot_g, pos_g = motion.forward_kinematics()
    bone = jm.joint(placement.part)
    proximal = jm.positions(rot_g, pos_g, placement.part)
    distal = jm.positions(rot_g, pos_g, placement.child)
    toes_part = placement.child.replace("foot", "toes")
    toes = jm.positions(rot_g, pos_g, toes_part)

    anatomical = quat.multiply(rot_g[:, bone], shin_mount(rot_g, proximal, distal, toes, bone))
    point = proximal + placement.along * (distal - proximal)
    point = point + placement.forward * quat.rotate(anatomical, np.array([0.0, 0.0, 1.0]))
    mount = quat.from_euler(np.array(placement.mount_deg), "XYZ")
    rng = np.random.default_rng(noise.seed)
    if noise.misalign_deg:
        axis = _normalize(rng.normal(size=3))
        mount = quat.multiply(mount, quat.from_axis_angle(axis, np.radians(noise.misalign_deg)))
    sensor = quat.multiply(anatomical, mount)

    times = motion.times
    n = int(np.floor(motion.duration * rate + 1e-9)) + 1
    t = np.arange(n) / rate
    accel_world = CubicSpline(times, point, axis=0)(t, 2)
    spline = RotationSpline(times, quat.to_scipy(sensor))
    q = quat.canonical(quat.from_scipy(spline(t)))
    gyro = spline(t, 1)
    accel = quat.rotate(quat.conjugate(q), accel_world + GRAVITY * UP)

    if noise.accel_sigma:
        accel = accel + rng.normal(scale=noise.accel_sigma, size=accel.shape)
    if noise.gyro_sigma:
        gyro = gyro + rng.normal(scale=noise.gyro_sigma, size=gyro.shape)
    if noise.gyro_bias_sigma or noise.gyro_bias_walk:
        bias0 = rng.normal(scale=noise.gyro_bias_sigma, size=3)
        steps = rng.normal(scale=noise.gyro_bias_walk * np.sqrt(1.0 / rate), size=gyro.shape)
        gyro = gyro + bias0 + np.cumsum(steps, axis=0)

    meta = {
        "source": motion.source,
        "rate": rate,
        "placement": asdict(placement),
        "noise": asdict(noise),
        "joint_map": jm.scheme,
    }
    return ImuStream(t, accel, gyro, q, float(rate), meta)
