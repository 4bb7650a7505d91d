"""The virtual shin IMU: what a 3-Space strapped to the right lower leg would measure.

No data set here recorded a real IMU alongside full-body capture, so the training
signal is synthesised from the motion (method.md section 3):

1. Forward kinematics at the mocap rate gives the lower-leg segment's frame (the
   knee joint's global rotation) and the knee and ankle positions.
2. The sensor frame is anatomical and rigid with the shin: +Y along the shin towards
   the knee, +Z anterior (out of the front of the shin), +X = Y x Z (towards the
   person's left). A skeleton's bone axes are arbitrary (Bandai bones point along
   X, CMU along Y), so the fixed rotation from the bone frame to this frame is
   derived from the skeleton (:func:`segment_mount`): +Y is the bone's own axis, +X
   the knee's hinge axis. Both are fixed in the bone, so every take of a skeleton
   gets the same mount (to half a degree on the Bandai set).
   ``SensorPlacement.mount_deg`` rotates the sensor further on the leg.
3. The sensor point sits ``along`` of the way from knee to ankle, ``forward`` metres
   in front of the bone.
4. Positions are upsampled to the native rate with a cubic spline, rotations with a
   rotation spline (scipy's ``RotationSpline``: piecewise slerp would make the gyro
   step at every mocap frame), then differentiated: specific force
   ``a = R^T (p'' - g)``, ``g = (0, -9.81, 0)``, and body-frame angular rate.
5. The noise model adds white noise (given as a density, so the 30 Hz features see
   the same noise at any native rate), a random-walk gyro bias and a fixed mounting
   misalignment about a random axis; every parameter, the derived mount and the
   drawn misalignment axis are recorded in ``ImuStream.meta``.
6. The **realistic sensor** (``NoiseModel.level(..., sensor="realistic")``) also
   moves the strap along and about the shin per take, draws an accelerometer bias
   and scale error and a larger gyro bias per take, and reports the orientation
   that an on-board AHRS filter (x-io's Fusion, the ``imufusion`` package) estimates
   from the noisy, biased gyro and accelerometer, not the true one: the gravity
   direction and the heading then carry a real filter's tilt errors, lag and drift
   (``gaitcast synth-imu --sensor realistic --plot``). The ideal sensor (the
   default still) reports the true orientation.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from gaitcast.errors import DataError
from gaitcast.models import quat
from gaitcast.models.motion.joint_map import JointMap, detect_joint_map
from gaitcast.models.motion.skeleton import Motion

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
    accel_density : float
        Accelerometer white noise density, m/s^2 per sqrt(Hz), each axis.
    gyro_density : float
        Gyro white noise density, rad/s per sqrt(Hz), each axis.
    gyro_bias_sigma : float
        Standard deviation of the initial gyro bias, rad/s.
    gyro_bias_walk : float
        Random-walk intensity of the gyro bias, rad/s per sqrt(s).
    misalign_deg : float
        Mounting misalignment: a fixed rotation by this angle about a random axis.
    seed : int
        Seed of the noise generator (the same seed gives the same noise).
    accel_bias_sigma : float
        Standard deviation of the accelerometer's constant bias, m/s^2, each axis.
    accel_scale_sigma : float
        Standard deviation of the accelerometer's scale error (a fraction), each axis.
    placement_spread : bool
        Move the strap by a draw of :data:`PLACEMENT_SPREAD`.
    orientation : {"ideal", "ahrs"}
        The reported orientation: the true one, or the on-board filter's
        (:func:`ahrs_orientation`).
    """

    accel_density: float = 0.0
    gyro_density: float = 0.0
    gyro_bias_sigma: float = 0.0
    gyro_bias_walk: float = 0.0
    misalign_deg: float = 0.0
    seed: int = 0
    accel_bias_sigma: float = 0.0
    accel_scale_sigma: float = 0.0
    placement_spread: bool = False
    orientation: str = "ideal"

    LEVELS = ("none", "low", "high")
    SENSORS = ("ideal", "realistic")

    @classmethod
    def level(cls, name: str, *, misalign_deg: float = 0.0, seed: int = 0, sensor: str = "ideal") -> NoiseModel:
        """A named noise level: ``"none"``, ``"low"`` or ``"high"``, on an ``"ideal"``
        or a ``"realistic"`` sensor.

        "low" is of the order of a 3-Space datasheet (gyro ~0.03 deg/s/sqrt(Hz),
        accelerometer ~0.004 m/s^2/sqrt(Hz)) with a little bias; "high" is a badly
        strapped, vibrating sensor: ten times the white noise and a drifting bias.
        The realistic sensor adds what a strapped-on MEMS unit brings beyond white
        noise (:data:`REALISTIC`): an accelerometer bias and scale error drawn per
        take, a larger gyro bias, the strap somewhere else on the shin each take
        (:func:`spread_placement`), and the orientation the sensor's own filter
        estimates from its gyro and accelerometer (:func:`ahrs_orientation`)
        instead of the true one.
        """
        table = {
            "none": cls(),
            "low": cls(accel_density=0.004, gyro_density=0.0005, gyro_bias_sigma=0.002, gyro_bias_walk=0.0005),
            "high": cls(accel_density=0.04, gyro_density=0.005, gyro_bias_sigma=0.02, gyro_bias_walk=0.003),
        }
        if name not in table:
            raise ValueError(f"unknown noise level {name!r}; use one of {', '.join(cls.LEVELS)}")
        if sensor not in cls.SENSORS:
            raise ValueError(f"unknown sensor model {sensor!r}; use one of {', '.join(cls.SENSORS)}")
        model = replace(table[name], misalign_deg=misalign_deg, seed=seed)
        if sensor == "realistic":
            model = replace(model, gyro_bias_sigma=max(model.gyro_bias_sigma, REALISTIC["gyro_bias_sigma"]), **{k: v for k, v in REALISTIC.items() if k != "gyro_bias_sigma"})
        return model


REALISTIC = {"accel_bias_sigma": 0.05, "accel_scale_sigma": 0.01, "gyro_bias_sigma": 0.005, "placement_spread": True, "orientation": "ahrs"}
"""The realistic sensor's additions (:meth:`NoiseModel.level`): accelerometer bias
0.05 m/s^2 (5 mg) and scale error 1 % per axis, gyro bias 0.005 rad/s (0.3 deg/s,
what is left after a start-up gyro calibration), per take; the placement spread;
the on-board filter's orientation. Orders of magnitude of consumer MEMS IMUs
after factory calibration, not one datasheet's figures."""

PLACEMENT_SPREAD = {"along": 0.1, "forward_m": 0.015, "twist_deg": 10.0}
"""How far a realistic sensor's strap wanders from take to take (uniform, +-):
along the shin (fraction of knee to ankle), out from the bone (metres), turned
about the shin's own axis (degrees)."""

AHRS_SETTINGS = {"gain": 0.5, "acceleration_rejection_deg": 10.0, "rejection_timeout_s": 5.0}
"""x-io's Fusion AHRS (the ``imufusion`` package) as the sensor's on-board filter:
its default gain, accelerometer readings more than 10 degrees off the estimated
gravity ignored for up to 5 s (a swinging shin's specific force is not gravity)."""


def spread_placement(placement: SensorPlacement, rng: np.random.Generator) -> SensorPlacement:
    """``placement`` moved by a draw of :data:`PLACEMENT_SPREAD` (one strap-on)."""
    spread = PLACEMENT_SPREAD
    along = float(np.clip(placement.along + rng.uniform(-spread["along"], spread["along"]), 0.1, 0.9))
    forward = placement.forward + rng.uniform(-spread["forward_m"], spread["forward_m"])
    mx, my, mz = placement.mount_deg
    return replace(placement, along=along, forward=forward, mount_deg=(mx, my + rng.uniform(-spread["twist_deg"], spread["twist_deg"]), mz))


# World (Y up, +Z forward, +X left) from the AHRS's earth frame (NWU: x north, y west, z up): w = (e_y, e_z, e_x).
_EARTH_TO_WORLD = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def ahrs_orientation(gyro: np.ndarray, accel: np.ndarray, rate: float, start: np.ndarray) -> np.ndarray:
    """The orientation a sensor's own filter estimates, (N, 4) sensor -> world, w-first.

    x-io's Fusion AHRS (``imufusion``, :data:`AHRS_SETTINGS`, no magnetometer: indoors
    one is rarely trusted) runs over the samples from the true orientation
    ``start`` (4,) (the sensor has been on for a while), so the estimate carries a
    real filter's errors: tilt pulled by the shin's own accelerations, lag, and
    a heading that drifts with the gyro bias.

    Parameters
    ----------
    gyro : ndarray, shape (N, 3)
        rad/s, sensor frame.
    accel : ndarray, shape (N, 3)
        Specific force, m/s^2, sensor frame.
    rate : float
        Hz.
    start : ndarray, shape (4,)
    """
    import imufusion

    ahrs = imufusion.Ahrs()
    settings = imufusion.AhrsSettings()
    settings.convention = imufusion.CONVENTION_NWU
    settings.gain = AHRS_SETTINGS["gain"]
    settings.acceleration_rejection = AHRS_SETTINGS["acceleration_rejection_deg"]
    settings.magnetic_rejection = 0.0
    settings.rejection_timeout = AHRS_SETTINGS["rejection_timeout_s"]  # seconds (imufusion 1.3)
    settings.sample_rate = float(rate)
    ahrs.set_settings(settings)
    to_world = quat.from_matrix(_EARTH_TO_WORLD)
    ahrs.set_quaternion(quat.multiply(quat.conjugate(to_world), start))
    ahrs.skip_startup()
    gyro_deg = np.degrees(gyro)
    accel_g = accel / GRAVITY
    out = np.empty((len(gyro), 4))
    for i in range(len(gyro)):
        ahrs.update_no_magnetometer(gyro_deg[i], accel_g[i])
        out[i] = ahrs.get_quaternion()
    return quat.canonical(quat.multiply(to_world, out))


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


def _rest_forward_axis(joint_map: JointMap, placement: SensorPlacement, y: np.ndarray) -> np.ndarray:
    """The body's forward direction in the rest pose, in the bone frame (which is the
    world frame at rest), orthogonal to ``y``: the fallback for a still joint."""
    sk = joint_map.skeleton
    rot, pos = sk.forward_kinematics(quat.identity((1, sk.num_joints)), sk.offsets[None].copy())
    at = {p: joint_map.positions(rot, pos, p)[0] for p in ("hips", "head", "left_upper_leg", "right_upper_leg")}
    forward = np.cross(at["left_upper_leg"] - at["right_upper_leg"], at["head"] - at["hips"])
    z = forward - np.dot(forward, y) * y
    if np.linalg.norm(z) < 0.1 * np.linalg.norm(forward):
        raise DataError(f"{placement.part}: the segment points forward in the rest pose and its joint never bends: cannot tell its front")
    return z / np.linalg.norm(z)


def segment_mount(motion: Motion, joint_map: JointMap, placement: SensorPlacement) -> np.ndarray:
    """Fixed rotation from a segment's bone frame to its anatomical frame, shape (4,).

    +Y is the segment's axis (distal -> proximal joint, fixed in the bone frame).
    +X is the flexion axis of the segment's proximal joint (the knee's hinge): the
    principal axis of the joint's rotations over the take relative to its first
    frame, signed to point to the body's left. +Z = X x Y, anterior. The hinge axis
    is a property of the skeleton, not of the motion: over every Bandai take the
    derived mount varies by about half a degree, standing takes included. A joint
    that does not move at all (under 0.25 degrees RMS) has no measurable hinge; the
    body's forward direction in the rest pose is used instead (right for skeletons
    whose rest pose faces forward, such as the CMU ones and synthetic test bodies).

    Raises
    ------
    DataError
        Neither the hinge nor the rest pose defines the segment's front.
    """
    sk = motion.skeleton
    joint, child = joint_map.joint(placement.part), joint_map.joint(placement.child)
    y = -sk.offsets[child] / np.linalg.norm(sk.offsets[child])
    q = motion.rotations[:, joint]
    bend = quat.log(quat.multiply(quat.conjugate(q[:1]), q))
    _, sv, vt = np.linalg.svd(bend, full_matrices=False)
    if sv[0] / np.sqrt(len(bend)) >= np.radians(0.25):
        axis = vt[0] - np.dot(vt[0], y) * y
        rot_g, pos_g = motion.forward_kinematics()
        left = joint_map.positions(rot_g, pos_g, "left_upper_leg") - joint_map.positions(rot_g, pos_g, "right_upper_leg")
        if np.mean(np.sum(quat.rotate(rot_g[:, joint], axis) * left, axis=1)) < 0:
            axis = -axis
        x = axis / np.linalg.norm(axis)
        z = np.cross(x, y)
    else:
        z = _rest_forward_axis(joint_map, placement, y)
        x = np.cross(y, z)
    return quat.from_matrix(np.stack((x, y, z), axis=-1))


def smooth_path(point: np.ndarray, frame: np.ndarray, cutoff_hz: float, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """A sensor's path low-passed, zero phase (second-order Butterworth run forwards
    and backwards): positions ``point`` (F, 3) metres and orientations ``frame``
    (F, 4) w-first, at ``rate`` Hz. The quaternions are filtered on one hemisphere
    and renormalised (rotations this close together average like vectors)."""
    from scipy.signal import butter, sosfiltfilt

    sos = butter(2, cutoff_hz, fs=rate, output="sos")
    if len(point) <= 3 * (2 * len(sos) + 1):  # too short for filtfilt's padding
        return point, frame
    q = frame.copy()
    for t in range(1, len(q)):
        if np.dot(q[t], q[t - 1]) < 0.0:
            q[t] = -q[t]
    return sosfiltfilt(sos, point, axis=0), quat.normalize(sosfiltfilt(sos, q, axis=0))


def synthesize_imu(
    motion: Motion,
    *,
    joint_map: JointMap | None = None,
    placement: SensorPlacement = SensorPlacement(),
    noise: NoiseModel = NoiseModel(),
    rate: float = 200.0,
    motion_cutoff_hz: float = 0.0,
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
    motion_cutoff_hz : float
        Low-pass the sensor's path (its point and frame) at this cutoff, zero
        phase, at the mocap rate before differentiating (0: not; at or above the
        take's Nyquist frequency: not either). Optical capture's marker jitter, and
        down-sampling without an anti-alias filter (as some corpora were), become
        acceleration twice differentiated; biomechanics filters gait kinematics at
        about 6 Hz for the same reason (Winter, *Biomechanics and Motor Control of
        Human Movement*, 4th ed., 2009, ch. 2).

    Returns
    -------
    ImuStream
        Samples at ``k / rate`` for every ``k`` inside the take's time span.
    """
    if motion.num_frames < 4:
        raise DataError(f"{motion.source}: need at least 4 frames to synthesise an IMU, got {motion.num_frames}")
    jm = joint_map or detect_joint_map(motion.skeleton, motion.source)
    if noise.placement_spread:
        placement = spread_placement(placement, np.random.default_rng([noise.seed, 2]))
    rot_g, pos_g = motion.forward_kinematics()
    bone = jm.joint(placement.part)
    proximal = jm.positions(rot_g, pos_g, placement.part)
    distal = jm.positions(rot_g, pos_g, placement.child)

    anatomical_mount = segment_mount(motion, jm, placement)
    anatomical = quat.multiply(rot_g[:, bone], anatomical_mount)
    point = proximal + placement.along * (distal - proximal)
    point = point + placement.forward * quat.rotate(anatomical, np.array([0.0, 0.0, 1.0]))
    mount = quat.from_euler(np.array(placement.mount_deg), "XYZ")
    # Separate generators: switching misalignment on must not change the noise drawn.
    noise_rng = np.random.default_rng([noise.seed, 0])
    axis = quat.normalize(np.random.default_rng([noise.seed, 1]).normal(size=3))
    if noise.misalign_deg:
        mount = quat.multiply(mount, quat.from_axis_angle(axis, np.radians(noise.misalign_deg)))
    sensor = quat.multiply(anatomical, mount)
    if 0.0 < motion_cutoff_hz < 0.5 / motion.frame_time:
        point, sensor = smooth_path(point, sensor, motion_cutoff_hz, 1.0 / motion.frame_time)

    times = motion.times
    n = int(np.floor(motion.duration * rate + 1e-9)) + 1
    t = np.arange(n) / rate
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import RotationSpline

    accel_world = CubicSpline(times, point, axis=0)(t, 2)
    spline = RotationSpline(times, quat.to_scipy(sensor))
    q = quat.canonical(quat.from_scipy(spline(t)))
    gyro = spline(t, 1)
    accel = quat.rotate(quat.conjugate(q), accel_world + GRAVITY * UP)

    # White noise of density N (per sqrt(Hz)) sampled at `rate` has sigma N sqrt(rate / 2).
    bandwidth = np.sqrt(rate / 2.0)
    if noise.accel_density:
        accel = accel + noise_rng.normal(scale=noise.accel_density * bandwidth, size=accel.shape)
    if noise.gyro_density:
        gyro = gyro + noise_rng.normal(scale=noise.gyro_density * bandwidth, size=gyro.shape)
    if noise.gyro_bias_sigma or noise.gyro_bias_walk:
        bias0 = noise_rng.normal(scale=noise.gyro_bias_sigma, size=3)
        steps = noise_rng.normal(scale=noise.gyro_bias_walk * np.sqrt(1.0 / rate), size=gyro.shape)
        gyro = gyro + bias0 + np.cumsum(steps, axis=0)
    if noise.accel_bias_sigma or noise.accel_scale_sigma:
        draw = np.random.default_rng([noise.seed, 3])
        accel = accel * (1.0 + draw.normal(scale=noise.accel_scale_sigma, size=3)) + draw.normal(scale=noise.accel_bias_sigma, size=3)
    if noise.orientation == "ahrs":
        q = ahrs_orientation(gyro, accel, rate, q[0])

    meta = {
        "source": motion.source,
        "rate": rate,
        "placement": asdict(placement),
        "noise": asdict(noise),
        "joint_map": jm.scheme,
        "segment_mount": anatomical_mount.round(12).tolist(),
        "misalign_axis": axis.round(12).tolist() if noise.misalign_deg else None,
    }
    return ImuStream(t, accel, gyro, q, float(rate), meta)
