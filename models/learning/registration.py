"""Registration of phase segments by dynamic time warping (method.md section 5).

Inside one phase (e.g. every walking IC-LR segment of the training set), a
reference segment is chosen and every segment is time-warped onto it, so that frame
``j`` of every registered segment is the same moment of the phase. The same warp is
applied to the IMU features, so pose and sensor stay in correspondence. Poses are
compared with the ground translation and the heading removed (Kovar & Gleicher):
joint positions less the hips' horizontal position, turned so the body faces +Z. The segment's
original length is kept: the speed of progression is information.

The reference is the segment of median length (ties: the first); choosing the
medoid by DTW cost would cost O(N^2) alignments for little gain on phase segments
a few frames long.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gaitcast.models import quat


def dtw(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """Dynamic time warping of two sequences with Euclidean frame distances.

    Steps (1, 0), (0, 1) and (1, 1); the path starts at (0, 0) and ends at
    (len(a) - 1, len(b) - 1).

    Parameters
    ----------
    a : ndarray, shape (n, d)
    b : ndarray, shape (m, d)

    Returns
    -------
    path : ndarray of int, shape (k, 2)
        Pairs (i, j), non-decreasing in both.
    cost : float
        Sum of the distances along the path.
    """
    a = np.asarray(a, dtype=np.float64).reshape(len(a), -1)
    b = np.asarray(b, dtype=np.float64).reshape(len(b), -1)
    n, m = len(a), len(b)
    if n == 0 or m == 0:
        raise ValueError("dtw needs two non-empty sequences")
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2))
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        row, prev = acc[i], acc[i - 1]
        for j in range(1, m + 1):
            row[j] = d[i - 1, j - 1] + min(prev[j - 1], prev[j], row[j - 1])
    path = [(n - 1, m - 1)]
    i, j = n, m
    while (i, j) != (1, 1):
        steps = ((acc[i - 1, j - 1], i - 1, j - 1), (acc[i - 1, j], i - 1, j), (acc[i, j - 1], i, j - 1))
        _, i, j = min(steps, key=lambda s: s[0])  # ties: the diagonal first
        path.append((i - 1, j - 1))
    return np.array(path[::-1], dtype=np.int64), float(acc[n, m])


def warp_onto(path: np.ndarray, values: np.ndarray, length: int) -> np.ndarray:
    """Resample ``values`` (the first sequence of a DTW path) onto the second's frames.

    Frame ``j`` of the result is the mean of the frames the path pairs with ``j``.

    Parameters
    ----------
    path : ndarray, shape (k, 2)
    values : ndarray, shape (n, ...)
    length : int
        Frames of the reference (``path[-1, 1] + 1``).
    """
    out = np.zeros((length,) + values.shape[1:])
    counts = np.zeros(length)
    np.add.at(out, path[:, 1], values[path[:, 0]])
    np.add.at(counts, path[:, 1], 1.0)
    return out / counts.reshape((length,) + (1,) * (values.ndim - 1))


def heading_free_positions(global_positions: np.ndarray, hips: int, heading: np.ndarray) -> np.ndarray:
    """Joint positions with the ground translation (the hips' x and z) and the
    heading removed: turned to face +Z. Heights stay, so a crouch still counts.

    Parameters
    ----------
    global_positions : ndarray, shape (F, J, 3)
    hips : int
        Joint index of the hips.
    heading : ndarray, shape (F,)
        Facing direction, radians (see :func:`gaitcast.models.sensor.features.heading_angle`).

    Returns
    -------
    ndarray, shape (F, J, 3)
    """
    ground = global_positions[:, hips : hips + 1] * np.array([1.0, 0.0, 1.0])
    relative = global_positions - ground
    return quat.turn_about_up(relative, -heading)


@dataclass
class Registration:
    """One phase's segments warped onto its reference.

    Attributes
    ----------
    reference : int
        Index of the reference segment.
    length : int
        Frames of the reference (and of every registered segment).
    poses : list of ndarray, each (length, ...)
        The registered pose features of each segment.
    imu : list of ndarray, each (length, D)
        The registered IMU features, warped with the same paths.
    original_lengths : ndarray of int, shape (N,)
        Frames of each segment before warping.
    costs : ndarray, shape (N,)
        DTW cost of each segment against the reference.
    """

    reference: int
    length: int
    poses: list[np.ndarray]
    imu: list[np.ndarray]
    original_lengths: np.ndarray
    costs: np.ndarray


def register(shapes: list[np.ndarray], poses: list[np.ndarray], imu: list[np.ndarray]) -> Registration:
    """Warp every segment of one phase onto the reference segment.

    Parameters
    ----------
    shapes : list of ndarray, each (n_i, J, 3) or (n_i, d)
        What DTW compares: heading-free joint positions of each segment.
    poses : list of ndarray, each (n_i, ...)
        Pose features to warp.
    imu : list of ndarray, each (n_i, D)
        IMU features to warp with the same paths.
    """
    if not (len(shapes) == len(poses) == len(imu)) or not shapes:
        raise ValueError("register needs the same, non-zero number of shapes, poses and IMU segments")
    lengths = np.array([len(s) for s in shapes])
    order = np.argsort(lengths, kind="stable")
    reference = int(order[(len(order) - 1) // 2])
    ref = shapes[reference].reshape(lengths[reference], -1)
    warped_poses, warped_imu, costs = [], [], []
    for s, p, y in zip(shapes, poses, imu):
        path, cost = dtw(s.reshape(len(s), -1), ref)
        warped_poses.append(warp_onto(path, p, len(ref)))
        warped_imu.append(warp_onto(path, y, len(ref)))
        costs.append(cost)
    return Registration(reference, len(ref), warped_poses, warped_imu, lengths, np.array(costs))
