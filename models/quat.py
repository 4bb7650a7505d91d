"""Quaternion utilities, vectorised over leading axes.

Conventions used everywhere in gaitcast:

- Quaternions are **w-first**: ``q[..., 0]`` is the scalar part, ``q[..., 1:]`` the
  vector part (x, y, z). scipy uses x, y, z, w; convert at the boundary with
  :func:`to_scipy` / :func:`from_scipy`.
- Hamilton product, active rotations: ``rotate(q, v) = q v q*``. A joint's local
  rotation maps vectors from the joint's frame to its parent's frame, so global
  rotations compose as ``parent_global * local``.
- Euler orders are written the way BVH lists its channels, e.g. ``"ZXY"`` for
  ``Zrotation Xrotation Yrotation``: intrinsic rotations applied in that order,
  i.e. ``R = Rz @ Rx @ Ry``. Angles are in degrees.

Hand-written here: the products and the rotation of vectors (tiny, and on every path).
Euler conversions go through scipy.spatial.transform, which handles every order and
gimbal lock properly.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # scipy is imported where it is used: the daemon never needs it
    from scipy.spatial.transform import Rotation

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def identity(shape: tuple[int, ...] = ()) -> np.ndarray:
    """Identity quaternions of shape ``shape + (4,)``."""
    q = np.zeros(shape + (4,))
    q[..., 0] = 1.0
    return q


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b``; shapes ``(..., 4)`` broadcast."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        axis=-1,
    )


def conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion), shape ``(..., 4)``."""
    out = np.array(q, dtype=np.float64, copy=True)
    out[..., 1:] *= -1.0
    return out


def normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternions, shape ``(..., 4)``."""
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # By components: np.cross costs ~30 us of axis handling per call, which the
    # daemon pays on every sample.
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``; shapes broadcast."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation turning the direction of ``a`` into that of ``b``, (..., 4).

    ``a`` and ``b`` are vectors (..., 3), any length; where either is zero the
    identity; where they are opposite, a half turn about an axis orthogonal to ``a``.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = np.broadcast_arrays(a, b)
    na, nb = np.linalg.norm(a, axis=-1, keepdims=True), np.linalg.norm(b, axis=-1, keepdims=True)
    ok = (na > 1e-12) & (nb > 1e-12)
    ua, ub = a / np.where(ok, na, 1.0), b / np.where(ok, nb, 1.0)
    dot = np.sum(ua * ub, axis=-1, keepdims=True)
    q = np.concatenate((1.0 + dot, _cross(ua, ub)), axis=-1)
    opposite = (dot[..., 0] < -1.0 + 1e-9) & ok[..., 0]
    if np.any(opposite):
        # Any axis orthogonal to a: cross with the coordinate axis it is least along.
        pick = np.eye(3)[np.argmin(np.abs(ua[opposite]), axis=-1)]
        axis = _cross(ua[opposite], pick)
        q[opposite] = np.concatenate((np.zeros(axis.shape[:-1] + (1,)), axis), axis=-1)
    q = np.where(ok, q, IDENTITY)
    return normalize(q)


def mean(q: np.ndarray) -> np.ndarray:
    """The average of rotations ``(N, 4)``, shape (4,), w >= 0: Markley's eigenvector
    mean, which does not care on which hemisphere each one is."""
    q = np.asarray(q, dtype=np.float64)
    _, vectors = np.linalg.eigh(q.T @ q)
    top = vectors[:, -1]
    return top if top[0] >= 0 else -top


def canonical(q: np.ndarray) -> np.ndarray:
    """The same rotations on the hemisphere ``w >= 0``."""
    return np.where(q[..., :1] < 0.0, -q, q)


def align_hemisphere(q: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Flip each quaternion onto the hemisphere of ``reference`` (dot product >= 0)."""
    dot = np.sum(q * reference, axis=-1, keepdims=True)
    return np.where(dot < 0.0, -q, q)


def to_scipy(q: np.ndarray) -> Rotation:
    """scipy Rotation from w-first quaternions ``(..., 4)`` (flattened to a stack)."""
    from scipy.spatial.transform import Rotation
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    return Rotation.from_quat(q[:, [1, 2, 3, 0]])


def from_scipy(r: Rotation) -> np.ndarray:
    """w-first quaternions ``(N, 4)`` (or ``(4,)``) from a scipy Rotation."""
    xyzw = r.as_quat()
    return xyzw[..., [3, 0, 1, 2]]


def from_euler(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """Quaternions from BVH-style intrinsic Euler angles.

    Parameters
    ----------
    angles_deg : ndarray, shape (..., len(order))
        Angles in degrees, in the order the axes are listed.
    order : str
        One to three axis letters, e.g. ``"ZXY"`` meaning ``R = Rz @ Rx @ Ry``.

    Returns
    -------
    ndarray, shape (..., 4)
        Unit quaternions, w-first.
    """
    angles_deg = np.asarray(angles_deg, dtype=np.float64)
    lead = angles_deg.shape[:-1]
    flat = angles_deg.reshape(-1, len(order))
    from scipy.spatial.transform import Rotation

    q = from_scipy(Rotation.from_euler(order.upper(), flat, degrees=True))
    return q.reshape(lead + (4,))


def to_euler(q: np.ndarray, order: str) -> np.ndarray:
    """BVH-style intrinsic Euler angles in degrees, shape ``(..., 3)``, from ``(..., 4)``.

    ``order`` must name three distinct axes (a BVH joint with fewer rotation channels
    is written with the missing axes set to zero by the caller).
    """
    lead = q.shape[:-1]
    r = to_scipy(q)
    with warnings.catch_warnings():
        # At gimbal lock scipy warns and sets the third angle to zero; the rotation
        # is still represented exactly, which is all a BVH file needs.
        warnings.simplefilter("ignore", UserWarning)
        e = r.as_euler(order.upper(), degrees=True)
    return e.reshape(lead + (3,))


def from_axis_angle(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Quaternions for rotations of ``angle_rad (...)`` about unit ``axis (..., 3)``."""
    axis = np.asarray(axis, dtype=np.float64)
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)[..., None]
    return np.concatenate((np.cos(half), np.sin(half) * axis), axis=-1)


def turn_about_up(v: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Vectors ``v (F, ..., 3)`` turned about +Y (up), each frame's by its own
    ``angle_rad (F,)`` (positive: to the left); ``-heading`` gives them in each
    frame's heading frame."""
    q = from_axis_angle(np.array([0.0, 1.0, 0.0]), angle_rad)
    return rotate(q.reshape(q.shape[:1] + (1,) * (np.ndim(v) - 2) + (4,)), v)


def log(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (axis * angle, radians), shape ``(..., 3)``, of unit quaternions.

    Takes the short way round (angle in [0, pi]).
    """
    q = canonical(q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    # angle / s -> 2 as s -> 0; the series keeps small rotations exact.
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0)
    return v * scale


def exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternions, shape ``(..., 4)``, from rotation vectors ``(..., 3)`` in radians."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    scale = np.where(angle > 1e-12, np.sin(half) / np.maximum(angle, 1e-300), 0.5)
    return np.concatenate((np.cos(half), rotvec * scale), axis=-1)


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation, shortest path; ``t`` broadcasts as ``(...)``."""
    q1 = align_hemisphere(q1, q0)
    t = np.asarray(t, dtype=np.float64)[..., None]
    delta = log(multiply(conjugate(q0), q1))
    return multiply(q0, exp(delta * t))


def yaw(q: np.ndarray, forward: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """Heading angle (radians, about +Y) of the vector ``forward`` rotated by ``q``.

    Zero when the rotated vector points along +Z; positive towards +X.
    """
    f = rotate(q, forward)
    return np.arctan2(f[..., 0], f[..., 2])


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from unit quaternions ``(..., 4)``."""
    lead = q.shape[:-1]
    return to_scipy(q).as_matrix().reshape(lead + (3, 3))


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` from rotation matrices ``(..., 3, 3)``."""
    lead = m.shape[:-2]
    from scipy.spatial.transform import Rotation

    return from_scipy(Rotation.from_matrix(m.reshape(-1, 3, 3))).reshape(lead + (4,))
