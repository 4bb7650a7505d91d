import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gaitcast.models import quat

RNG_SEED = 1234


def random_quats(n: int, seed: int = RNG_SEED) -> np.ndarray:
    return quat.from_scipy(Rotation.random(n, random_state=seed))


def test_multiply_and_rotate_agree_with_scipy():
    a, b = random_quats(50, 1), random_quats(50, 2)
    v = np.random.default_rng(3).normal(size=(50, 3))
    ab = quat.multiply(a, b)
    expected = (quat.to_scipy(a) * quat.to_scipy(b)).apply(v)
    np.testing.assert_allclose(quat.rotate(ab, v), expected, atol=1e-12)
    np.testing.assert_allclose(quat.rotate(a, v), quat.to_scipy(a).apply(v), atol=1e-12)


def test_w_first_convention():
    # 90 degrees about +Z: w = cos 45, z = sin 45; rotates +X onto +Y.
    q = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(quat.rotate(q, np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-12)


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_euler_is_intrinsic_in_channel_order(order):
    angles = np.array([30.0, -50.0, 70.0])
    q = quat.from_euler(angles, order)
    axes = {"X": [1, 0, 0], "Y": [0, 1, 0], "Z": [0, 0, 1]}
    product = quat.IDENTITY
    for axis, a in zip(order, angles):
        product = quat.multiply(product, quat.from_axis_angle(np.array(axes[axis], float), np.radians(a)))
    np.testing.assert_allclose(quat.canonical(q), quat.canonical(product), atol=1e-12)
    back = quat.from_euler(quat.to_euler(q, order), order)
    np.testing.assert_allclose(quat.canonical(back), quat.canonical(q), atol=1e-12)


def test_log_exp_round_trip_and_small_angles():
    v = np.random.default_rng(5).normal(size=(100, 3))
    v *= (np.pi * 0.99 / np.linalg.norm(v, axis=1, keepdims=True)) * np.random.default_rng(6).random((100, 1))
    np.testing.assert_allclose(quat.log(quat.exp(v)), v, atol=1e-10)
    tiny = np.array([1e-14, 0.0, 0.0])
    np.testing.assert_allclose(quat.log(quat.exp(tiny)), tiny, atol=1e-20)


def test_slerp_halfway_and_shortest_path():
    q0 = quat.identity()
    q1 = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(80.0))
    mid = quat.slerp(q0, -q1, 0.5)  # -q1 is the same rotation: must still take 40 deg
    np.testing.assert_allclose(np.degrees(np.linalg.norm(quat.log(mid))), 40.0, atol=1e-9)


def test_yaw_of_heading_rotation():
    q = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.array([0.3, -2.0]))
    np.testing.assert_allclose(quat.yaw(q), [0.3, -2.0], atol=1e-12)


def test_turn_about_up_turns_each_frame_by_its_own_angle():
    angles = np.array([0.0, np.pi / 2, -np.pi / 2])
    v = np.tile(np.array([0.0, 0.5, 1.0]), (3, 2, 1))  # (F, J, 3): forward (+Z) and up
    got = quat.turn_about_up(v, angles)
    np.testing.assert_allclose(got[:, 0], [[0.0, 0.5, 1.0], [1.0, 0.5, 0.0], [-1.0, 0.5, 0.0]], atol=1e-12)  # +90 deg: +Z -> +X (to the left)
    np.testing.assert_allclose(quat.turn_about_up(v[:, 0], angles), got[:, 0], atol=1e-12)  # (F, 3) as well
