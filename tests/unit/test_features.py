import numpy as np
import pytest

from gaitcast.models import quat
from gaitcast.models.sensor.features import FRAME_RATE, ImuFeatureConfig, imu_features, pose_features
from gaitcast.models.sensor.virtual_imu import GRAVITY, synthesize_imu

Y = np.array([0.0, 1.0, 0.0])


def test_straight_walk_root_delta_in_heading_frame(motion_factory):
    # Facing +X (yaw +90 deg), moving along +X at 1.2 m/s: all forward.
    n = 60
    t = np.arange(n) / 30.0
    heading = quat.from_axis_angle(Y, np.full(n, np.pi / 2))
    hips = np.stack((1.2 * t, np.full(n, 0.9), np.zeros(n)), axis=1)
    pf = pose_features(motion_factory(n, 30.0, hips_position=hips, hips_rotation=heading))
    np.testing.assert_allclose(pf.root_delta, np.tile([1.2 / 30, 0.0, 0.0], (n, 1)), atol=1e-12)
    np.testing.assert_allclose(pf.heading, np.pi / 2, atol=1e-12)
    np.testing.assert_allclose(pf.yaw_delta, 0.0, atol=1e-12)
    np.testing.assert_allclose(pf.root_height, 0.9)
    # The hips' own rotation is all heading: heading-free it is the identity.
    np.testing.assert_allclose(pf.rotations[:, 0], np.tile(quat.IDENTITY, (n, 1)), atol=1e-12)


def test_sideways_step_is_lateral_left_positive(motion_factory):
    n = 10
    hips = np.stack((np.arange(n) * 0.01, np.full(n, 0.9), np.zeros(n)), axis=1)  # facing +Z, moving +X
    pf = pose_features(motion_factory(n, 30.0, hips_position=hips))
    np.testing.assert_allclose(pf.root_delta, np.tile([0.0, 0.01, 0.0], (n, 1)), atol=1e-12)


def test_turning_gives_yaw_delta_and_no_hips_rotation(motion_factory):
    n, w = 90, 0.6
    t = np.arange(n) / 30.0
    pf = pose_features(motion_factory(n, 30.0, hips_rotation=quat.from_axis_angle(Y, w * t)))
    np.testing.assert_allclose(pf.yaw_delta, w / 30.0, atol=1e-12)
    np.testing.assert_allclose(pf.heading, w * t, atol=1e-12)
    np.testing.assert_allclose(pf.angular_velocity[:, 0], 0.0, atol=1e-9)  # heading removed


def test_joint_angular_velocity_in_its_own_frame(motion_factory):
    n, w = 60, 2.0
    m = motion_factory(n, 30.0)
    knee = m.skeleton.index("LowerLeg_L")
    m.rotations[:, knee] = quat.from_axis_angle(np.array([1.0, 0, 0]), w * np.arange(n) / 30.0)
    pf = pose_features(m)
    np.testing.assert_allclose(pf.angular_velocity[:, knee], np.tile([w, 0, 0], (n, 1)), atol=1e-9)
    np.testing.assert_allclose(np.delete(pf.angular_velocity, knee, axis=1), 0.0, atol=1e-12)


def test_features_do_not_depend_on_where_the_take_faced(fixtures):
    from gaitcast.models.motion.bvh import read_bvh
    from gaitcast.models.motion.skeleton import Motion

    m = read_bvh(fixtures / "bandai_run.bvh")
    turn = quat.from_axis_angle(Y, np.radians(73.0))
    root = 0  # joint_Root, the tree root of the Bandai skeleton
    rot = m.rotations.copy()
    trans = m.translations.copy()
    rot[:, root] = quat.multiply(turn, rot[:, root])
    trans[:, root] = quat.rotate(turn, trans[:, root]) + [3.0, 0.0, -1.0]
    turned = Motion(m.skeleton, rot, trans, m.frame_time, "turned")
    a, b = pose_features(m).flat(), pose_features(turned).flat()
    np.testing.assert_allclose(a, b, atol=1e-9)
    ya, yb = imu_features(synthesize_imu(m))[1], imu_features(synthesize_imu(turned))[1]
    np.testing.assert_allclose(ya, yb, atol=1e-6)


def test_flat_layout(fixtures):
    from gaitcast.models.motion.bvh import read_bvh

    m = read_bvh(fixtures / "bandai_run.bvh")
    j = m.skeleton.num_joints
    assert pose_features(m).flat().shape == (m.num_frames, 7 * j + 5)


def test_pose_features_resample_to_30hz(fixtures):
    from gaitcast.models.motion.bvh import read_bvh

    m = read_bvh(fixtures / "cmu31_walk_crlf.bvh")  # 120 Hz, 120 frames
    pf = pose_features(m)
    assert pf.rotations.shape[0] == int(np.floor(m.duration * FRAME_RATE + 1e-9)) + 1


def test_pose_and_imu_frame_counts_agree(fixtures):
    from gaitcast.models.motion.bvh import read_bvh

    for name in ("cmu31_walk_crlf.bvh", "bandai_run.bvh"):
        m = read_bvh(fixtures / name)
        n = len(pose_features(m).heading)
        frames, y = imu_features(synthesize_imu(m), n_frames=n)
        assert len(frames) == len(y) == n
        np.testing.assert_allclose(frames.times, np.arange(n) / 30.0, atol=1e-9)


def test_imu_features_frames_align_with_mocap_frames(rest_motion):
    frames, y = imu_features(synthesize_imu(rest_motion, rate=200.0), n_frames=rest_motion.num_frames)
    assert len(frames) == rest_motion.num_frames
    np.testing.assert_allclose(frames.times, rest_motion.times, atol=1e-12)
    np.testing.assert_allclose(y, np.tile([0, GRAVITY, 0, 0, 0, 0], (len(y), 1)), atol=1e-9)


def test_gravity_direction_feature(rest_motion):
    config = ImuFeatureConfig(gravity_direction=True)
    _, y = imu_features(synthesize_imu(rest_motion), config)
    assert y.shape[1] == 9 and config.names[-3:] == ["up_x", "up_y", "up_z"]
    np.testing.assert_allclose(y[:, 6:], np.tile([0.0, 1.0, 0.0], (len(y), 1)), atol=1e-9)


@pytest.mark.parametrize("gravity_direction", [True, False])
def test_the_daemons_sample_rows_equal_the_numpy_channels_and_forward_axis(gravity_direction):
    """``sample_rows`` (one numba call per read) against the numpy functions the
    training path uses, on random orientations, rows past the batch untouched."""
    from gaitcast.models.sensor.features import imu_sample_channels, sample_rows, sensor_forward

    rng = np.random.default_rng(4)
    n = 37
    q, accel, gyro = quat.normalize(rng.normal(size=(n, 4))), rng.normal(0, 9.81, (n, 3)), rng.normal(0, 3, (n, 3))
    config = ImuFeatureConfig(gravity_direction=gravity_direction)
    want = np.concatenate([imu_sample_channels(accel, gyro, q, config), sensor_forward(q)], axis=1)
    out = np.full((n + 5, want.shape[1]), 7.0)
    sample_rows(np.concatenate([accel, gyro, q], axis=1), gravity_direction, out)
    np.testing.assert_allclose(out[:n], want, rtol=0, atol=1e-12)
    assert np.all(out[n:] == 7.0)
    with pytest.raises(ValueError, match="must be"):  # a sample of the wrong length: an error, never a read past it
        sample_rows(np.zeros((2, 9)), gravity_direction, out)


@pytest.mark.parametrize("gravity_direction", [True, False])
def test_the_daemons_frame_row_equals_the_numpy_features_and_yaw(gravity_direction):
    """``frame_row`` (one numba call per frame) against :func:`imu_frame_features` and
    :func:`sensor_yaw`, on random decimated rows, a zero gravity direction among them
    (features 0 there, as the numpy path's)."""
    from gaitcast.models.sensor.features import frame_row, imu_frame_features, sensor_yaw

    rng = np.random.default_rng(5)
    config = ImuFeatureConfig(gravity_direction=gravity_direction)
    c = config.sample_channels
    rows = rng.normal(size=(40, c + 3))
    if gravity_direction:
        rows[3, 6:9] = 0.0
    want_y = imu_frame_features(rows[:, :c], config)
    want_yaw = sensor_yaw(rows[:, c:])
    y = np.empty(c)
    for i, row in enumerate(rows):
        yaw = frame_row(row, gravity_direction, y)
        np.testing.assert_allclose(y, want_y[i], rtol=0, atol=1e-15)
        assert yaw == pytest.approx(want_yaw[i], abs=1e-15)
    if gravity_direction:
        assert np.all(want_y[3, 6:9] == 0.0)
    with pytest.raises(ValueError, match="must be"):  # a row of the other layout: an error, never a write past y
        frame_row(np.zeros(c + 2), gravity_direction, y)
