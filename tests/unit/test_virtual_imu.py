import numpy as np
import pytest

from gaitcast.models import quat
from gaitcast.models.sensor.virtual_imu import GRAVITY, NoiseModel, SensorPlacement, synthesize_imu

Y = np.array([0.0, 1.0, 0.0])


def test_at_rest_and_level_reads_gravity_up_and_no_rotation(rest_motion):
    s = synthesize_imu(rest_motion, rate=200.0)
    assert s.rate == 200.0
    assert len(s) == int(rest_motion.duration * 200) + 1
    np.testing.assert_allclose(s.accel, np.tile([0.0, GRAVITY, 0.0], (len(s), 1)), atol=1e-9)
    np.testing.assert_allclose(s.gyro, 0.0, atol=1e-9)
    np.testing.assert_allclose(np.abs(s.quat[:, 0]), 1.0, atol=1e-9)  # sensor frame = world frame


def test_constant_rotation_reads_its_rate(motion_factory):
    w = 1.7  # rad/s about the vertical: the sensor's +Y stays vertical, so gyro = (0, w, 0)
    t = np.arange(90) / 30.0
    m = motion_factory(90, 30.0, hips_rotation=quat.from_axis_angle(Y, w * t))
    s = synthesize_imu(m, rate=200.0)
    np.testing.assert_allclose(s.gyro, np.tile([0.0, w, 0.0], (len(s), 1)), atol=1e-6)
    np.testing.assert_allclose(s.accel[:, 1], GRAVITY, atol=1e-6)


def test_constant_rotation_about_a_sensor_axis(motion_factory):
    # Rotate the whole body about its forward axis (+Z) at w: the shin's +Z is
    # anterior, so the sensor's gyro reads (0, 0, w).
    w = 0.9
    t = np.arange(60) / 30.0
    m = motion_factory(60, 30.0, hips_rotation=quat.from_axis_angle(np.array([0.0, 0, 1]), w * t))
    s = synthesize_imu(m, rate=120.0)
    np.testing.assert_allclose(s.gyro, np.tile([0.0, 0.0, w], (len(s), 1)), atol=1e-6)


def test_tilted_spin_is_measured_in_the_sensor_frame(motion_factory):
    # Spin at w about the world vertical while tilted 30 deg about the body's X: the
    # body-frame rate is Rx(30)^T (0, w, 0) = (0, w cos 30, -w sin 30).
    w = 1.3
    t = np.arange(90) / 30.0
    tilt = quat.from_axis_angle(np.array([1.0, 0, 0]), np.radians(30.0))
    spin = quat.from_axis_angle(Y, w * t)
    m = motion_factory(90, 30.0, hips_rotation=quat.multiply(spin, tilt))
    s = synthesize_imu(m, rate=200.0)
    expected = [0.0, w * np.cos(np.radians(30)), -w * np.sin(np.radians(30))]
    np.testing.assert_allclose(s.gyro, np.tile(expected, (len(s), 1)), atol=1e-6)


def test_mount_is_the_same_for_every_take_of_a_skeleton(fixtures):
    from gaitcast.models.motion.bvh import read_bvh

    m = read_bvh(fixtures / "bandai_run.bvh")
    a = np.array(synthesize_imu(m).meta["segment_mount"])
    b = np.array(synthesize_imu(m.slice(5, 30)).meta["segment_mount"])
    angle = np.degrees(np.linalg.norm(quat.log(quat.multiply(quat.conjugate(a), b))))
    assert angle < 1.0


def test_sensor_axes_are_anatomical_on_real_takes(fixtures):
    # +Z anterior (along the walking direction) and +X to the left, while +Y is up the shin.
    from gaitcast.models.motion.bvh import read_bvh
    from gaitcast.models.sensor.features import pose_features

    for name in ("bandai_run.bvh", "cmu31_walk_crlf.bvh", "cmu_daz_walk.bvh"):
        m = read_bvh(fixtures / name, frame_time=1 / 60 if "daz" in name else None)
        s = synthesize_imu(m, rate=m.rate)  # one sample per mocap frame
        h = np.interp(s.t, np.arange(len(pose_features(m).heading)) / 30.0, pose_features(m).heading)
        left = np.stack((np.cos(h), 0 * h, -np.sin(h)), axis=1)
        x_axis = quat.rotate(s.quat, np.array([1.0, 0, 0]))
        assert np.mean(np.sum(x_axis * left, axis=1)) > 0.8, name


def test_constant_linear_acceleration_reads_it_plus_gravity(motion_factory):
    a = np.array([1.0, 0.5, -2.0])
    t = np.arange(60) / 30.0
    hips = np.array([0.0, 0.9, 0.0]) + 0.5 * a * t[:, None] ** 2
    s = synthesize_imu(motion_factory(60, 30.0, hips_position=hips), rate=200.0)
    np.testing.assert_allclose(s.accel, np.tile(a + [0.0, GRAVITY, 0.0], (len(s), 1)), atol=1e-6)
    np.testing.assert_allclose(s.gyro, 0.0, atol=1e-9)


def test_any_mocap_rate_and_native_rate(motion_factory):
    m = motion_factory(241, 120.0)
    s = synthesize_imu(m, rate=117.0)
    assert len(s) == int(np.floor(2.0 * 117.0)) + 1
    np.testing.assert_allclose(np.diff(s.t), 1 / 117.0)


def test_mounting_rotation_rotates_the_reading(rest_motion):
    # Mounted rolled 90 deg about the sensor's X: gravity now reads along -Z... i.e. the
    # world's up expressed in the rotated frame.
    s = synthesize_imu(rest_motion, placement=SensorPlacement(mount_deg=(90.0, 0.0, 0.0)))
    np.testing.assert_allclose(s.accel[0], [0.0, 0.0, -GRAVITY], atol=1e-9)


def test_noise_is_seeded_and_misalignment_has_the_stated_angle(rest_motion):
    noisy = NoiseModel.level("high", misalign_deg=10.0, seed=7)
    a = synthesize_imu(rest_motion, noise=noisy)
    b = synthesize_imu(rest_motion, noise=noisy)
    np.testing.assert_array_equal(a.accel, b.accel)
    c = synthesize_imu(rest_motion, noise=NoiseModel.level("high", misalign_deg=10.0, seed=8))
    assert not np.allclose(a.accel, c.accel)
    clean = synthesize_imu(rest_motion)
    angle = np.degrees(np.linalg.norm(quat.log(quat.multiply(quat.conjugate(clean.quat), a.quat)), axis=1))
    np.testing.assert_allclose(angle, 10.0, atol=1e-6)
    residual = a.accel - quat.rotate(quat.conjugate(a.quat), np.array([0.0, GRAVITY, 0.0]))
    expected = noisy.accel_density * np.sqrt(200.0 / 2)  # 0.4 m/s^2 at 200 Hz
    assert abs(residual.std() / expected - 1) < 0.1
    assert a.meta["noise"]["misalign_deg"] == 10.0 and a.meta["noise"]["seed"] == 7
    assert a.meta["misalign_axis"] is not None


def test_noise_in_30hz_features_does_not_depend_on_the_native_rate(rest_motion):
    from gaitcast.models.sensor.features import imu_features

    spread = []
    for rate in (100.0, 1000.0):
        s = synthesize_imu(rest_motion, noise=NoiseModel(accel_density=0.05, seed=1), rate=rate)
        _, y = imu_features(s, n_frames=rest_motion.num_frames)
        spread.append(y[1:-1, 0].std())  # inner frames: full bins
    assert abs(spread[1] / spread[0] - 1) < 0.3


def test_misalignment_does_not_change_the_noise_drawn(rest_motion):
    a = synthesize_imu(rest_motion, noise=NoiseModel(gyro_density=0.01, seed=2))
    b = synthesize_imu(rest_motion, noise=NoiseModel(gyro_density=0.01, seed=2, misalign_deg=5.0))
    # At rest the gyro reads only noise; misaligned, the same noise in a rotated frame.
    np.testing.assert_allclose(np.linalg.norm(a.gyro, axis=1), np.linalg.norm(b.gyro, axis=1), atol=1e-12)


def test_unknown_noise_level():
    with pytest.raises(ValueError, match="unknown noise level 'loud'"):
        NoiseModel.level("loud")


def test_real_walk_looks_like_gait(fixtures):
    from gaitcast.models.motion.bvh import read_bvh

    s = synthesize_imu(read_bvh(fixtures / "bandai_run.bvh"))
    # Running: the shin swings (large mediolateral rate) and impacts exceed 2 g.
    assert np.abs(s.gyro[:, 0]).max() > 5.0
    assert np.linalg.norm(s.accel, axis=1).max() > 2 * GRAVITY


def test_the_realistic_sensor_carries_an_ahrs_a_strap_and_biases():
    """The realistic sensor's orientation is its own filter's: near the truth of the
    same strap (a real filter's few degrees of tilt on a swinging shin) but not
    equal to it; the strap and the biases move from take to take, seeded."""
    import dataclasses

    from gaitcast.models.motion import canonical
    from gaitcast.models.motion.retarget import load_take
    from gaitcast.models.motion.samples import resolve_bvh
    from gaitcast.models.sensor.virtual_imu import NoiseModel, synthesize_imu

    motion = load_take(resolve_bvh("sample:walk")).motion
    jm = canonical.joint_map(motion.skeleton)
    realistic = NoiseModel.level("low", seed=4, sensor="realistic")
    assert realistic.orientation == "ahrs" and realistic.placement_spread and realistic.accel_bias_sigma > 0
    real = synthesize_imu(motion, joint_map=jm, noise=realistic)
    truth = synthesize_imu(motion, joint_map=jm, noise=dataclasses.replace(realistic, orientation="ideal"))
    ideal = synthesize_imu(motion, joint_map=jm, noise=NoiseModel.level("low", seed=4))
    up_t = quat.rotate(quat.conjugate(truth.quat), np.array([0.0, 1.0, 0.0]))
    up_r = quat.rotate(quat.conjugate(real.quat), np.array([0.0, 1.0, 0.0]))
    tilt = np.degrees(np.arccos(np.clip(np.sum(up_t * up_r, axis=1), -1, 1)))
    assert tilt[0] < 0.1 and 0.2 < tilt.mean() < 5.0 and tilt.max() < 10.0
    np.testing.assert_array_equal(real.accel, truth.accel)  # the orientation filter changes only the orientation
    assert np.abs(real.accel - ideal.accel).mean() > 0.05  # bias, scale and the strap elsewhere
    assert real.meta["placement"] != ideal.meta["placement"]
    again = synthesize_imu(motion, joint_map=jm, noise=realistic)
    np.testing.assert_array_equal(again.quat, real.quat)
    other = synthesize_imu(motion, joint_map=jm, noise=NoiseModel.level("low", seed=5, sensor="realistic"))
    assert other.meta["placement"] != real.meta["placement"]
    with pytest.raises(ValueError, match="sensor model"):
        NoiseModel.level("low", sensor="perfect")


def test_the_smoothed_path_keeps_gait_and_drops_jitter_without_lag():
    """smooth_path at 6 Hz, 30 fps: a 1 Hz stride passes within 2 % and in phase,
    10 Hz marker jitter is cut more than tenfold; orientations stay unit and a
    quaternion's sign flips (the same rotation) change nothing."""
    from gaitcast.models.sensor.virtual_imu import smooth_path

    t = np.arange(300) / 30.0
    stride = np.stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t), 0 * t], axis=1)
    jitter = 0.01 * np.stack([np.sin(2 * np.pi * 10 * t)] * 3, axis=1)
    angle = 0.5 * np.sin(2 * np.pi * t) + 0.02 * np.sin(2 * np.pi * 10 * t)
    frames = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), angle)
    flipped = frames * np.where(np.arange(300) % 7 == 3, -1.0, 1.0)[:, None]
    point, q = smooth_path(stride + jitter, flipped, 6.0, 30.0)
    inner = slice(30, -30)  # away from the ends' padding
    np.testing.assert_allclose(point[inner] - stride[inner], 0.0, atol=0.02 * 1.0)
    assert np.abs(point[inner] - stride[inner]).max() < 0.1 * np.abs(jitter).max()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    got = 2 * np.arctan2(q[:, 1], q[:, 0])
    np.testing.assert_allclose(got[inner], 0.5 * np.sin(2 * np.pi * t[inner]), atol=0.01)


def test_the_motion_cutoff_changes_only_the_sensor_and_is_off_by_default(fixtures):
    from gaitcast.models.motion.retarget import load_take

    motion = load_take(str(fixtures / "bandai_run.bvh")).motion
    plain = synthesize_imu(motion)
    smooth = synthesize_imu(motion, motion_cutoff_hz=6.0)
    assert len(plain.accel) == len(smooth.accel)
    assert smooth.accel.std(axis=0).sum() < plain.accel.std(axis=0).sum()  # jitter and impacts above 6 Hz gone
    np.testing.assert_allclose(smooth.accel.mean(axis=0), plain.accel.mean(axis=0), atol=0.5)  # gravity stays
    np.testing.assert_array_equal(synthesize_imu(motion, motion_cutoff_hz=0.0).accel, plain.accel)
    np.testing.assert_array_equal(synthesize_imu(motion, motion_cutoff_hz=50.0).accel, plain.accel)  # above Nyquist: nothing to cut
