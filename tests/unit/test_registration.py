import numpy as np
import pytest

from gaitcast.models import quat
from gaitcast.models.learning.registration import dtw, heading_free_positions, register, warp_onto


def test_identical_sequences_align_on_the_diagonal_at_no_cost():
    a = np.random.default_rng(0).normal(size=(7, 3))
    path, cost = dtw(a, a)
    np.testing.assert_array_equal(path, np.stack([np.arange(7)] * 2, axis=1))
    assert cost == 0.0


def test_a_held_frame_is_absorbed_at_no_cost():
    a = np.array([[0.0], [1.0], [2.0], [3.0]])
    b = np.array([[0.0], [1.0], [1.0], [1.0], [2.0], [3.0]])
    path, cost = dtw(a, b)
    assert cost == 0.0
    assert path.tolist() == [[0, 0], [1, 1], [1, 2], [1, 3], [2, 4], [3, 5]]


def test_known_cost_by_hand():
    # a = 0 2 4, b = 0 4: best path (0,0) (1,0 or 1,1) (2,1): |2-0| or |2-4| = 2.
    path, cost = dtw(np.array([[0.0], [2.0], [4.0]]), np.array([[0.0], [4.0]]))
    assert cost == pytest.approx(2.0)
    assert path[0].tolist() == [0, 0] and path[-1].tolist() == [2, 1]
    assert np.all(np.diff(path, axis=0) >= 0) and np.all(np.diff(path, axis=0).sum(axis=1) >= 1)


def test_warp_onto_averages_what_maps_to_one_reference_frame():
    path = np.array([[0, 0], [1, 0], [2, 1], [3, 2]])
    values = np.array([1.0, 3.0, 5.0, 7.0])
    np.testing.assert_allclose(warp_onto(path, values, 3), [2.0, 5.0, 7.0])


def test_register_warps_pose_and_imu_with_the_same_path():
    t = np.linspace(0, 1, 10)
    slow = np.sin(np.pi * np.linspace(0, 1, 15))[:, None]
    ref = np.sin(np.pi * t)[:, None]
    fast = np.sin(np.pi * np.linspace(0, 1, 6))[:, None]
    shapes = [slow, ref, fast]
    reg = register(shapes, [s * 2 for s in shapes], [s * 3 for s in shapes])
    assert reg.reference == 1 and reg.length == 10
    assert reg.original_lengths.tolist() == [15, 10, 6]
    for p, y in zip(reg.poses, reg.imu):
        assert p.shape == (10, 1)
        np.testing.assert_allclose(p * 1.5, y)  # the same warp on both
    np.testing.assert_allclose(reg.poses[0][:, 0], 2 * ref[:, 0], atol=0.25)


def test_heading_free_positions_remove_translation_and_heading():
    rng = np.random.default_rng(1)
    pos = rng.normal(size=(4, 5, 3))
    turn = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.full(4, 0.8))
    moved = quat.rotate(turn[:, None, :], pos) + np.array([3.0, 0.0, -2.0])
    a = heading_free_positions(pos, 0, np.zeros(4))
    b = heading_free_positions(moved, 0, np.full(4, 0.8))
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_training_aligns_quaternion_hemispheres_before_averaging():
    from gaitcast.models.learning.training import Take, _align, rotation_reference

    # A joint held near 180 degrees: w >= 0 features flip sign between frames.
    angles = np.radians(np.array([178.0, 182.0, 179.0, 181.0]))
    q = quat.canonical(quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), angles))
    assert (q[:, 3] > 0).any() and (q[:, 3] < 0).any()  # the flips are there
    take = Take("t", np.concatenate((q, np.zeros((4, 5))), axis=1), np.zeros((4, 6)), np.zeros((4, 1, 3)))
    ref = rotation_reference([take, take, take, take, take], 1)
    aligned = _align(take.x, ref)[:, :4]
    mean = quat.normalize(aligned.mean(axis=0))
    angle = np.degrees(np.linalg.norm(quat.log(mean)))
    assert abs(angle - 180.0) < 1.0  # not cancelled out to a random rotation
    naive = q.mean(axis=0)
    assert np.linalg.norm(naive) < 0.1  # what averaging without alignment does
