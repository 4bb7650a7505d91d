import numpy as np
import pytest

from gaitcast.models import quat
from gaitcast.models.virtual_imu import GRAVITY, NoiseModel, SensorPlacement, synthesize_imu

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
    assert 0.2 < residual.std() < 0.4, "white accelerometer noise at the 'high' level (0.3 m/s^2)"
    assert a.meta["noise"]["misalign_deg"] == 10.0 and a.meta["noise"]["seed"] == 7


def test_unknown_noise_level():
    with pytest.raises(ValueError, match="unknown noise level 'loud'"):
        NoiseModel.level("loud")


def test_real_walk_looks_like_gait(fixtures):
    from gaitcast.models.bvh import read_bvh

    s = synthesize_imu(read_bvh(fixtures / "bandai_run.bvh"))
    # Running: the shin swings (large mediolateral rate) and impacts exceed 2 g.
    assert np.abs(s.gyro[:, 0]).max() > 5.0
    assert np.linalg.norm(s.accel, axis=1).max() > 2 * GRAVITY
