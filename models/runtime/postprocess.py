"""Numba kernels that turn the interpolated pose into one fit to animate
(method.md section 8, post-processing): forward kinematics of a single frame,
velocity-based blending across jumps between unrelated segments, and two-bone IK
for the foot clean-up. They write into caller-owned buffers and never allocate.

Quaternions are w-first (:mod:`gaitcast.models.quat`). The tests compare the
forward kinematics with :meth:`gaitcast.models.motion.skeleton.Skeleton.forward_kinematics`,
the IK with the target it must reach, the blend with hand-worked angles.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _qmul(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    w = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    x = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    y = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    z = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]
    out[0], out[1], out[2], out[3] = w, x, y, z


@njit(cache=True, inline="always")
def _qmul_conj(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a * conj(b)."""
    w = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    x = -a[0] * b[1] + a[1] * b[0] - a[2] * b[3] + a[3] * b[2]
    y = -a[0] * b[2] + a[1] * b[3] + a[2] * b[0] - a[3] * b[1]
    z = -a[0] * b[3] - a[1] * b[2] + a[2] * b[1] + a[3] * b[0]
    out[0], out[1], out[2], out[3] = w, x, y, z


@njit(cache=True, inline="always")
def _conj_qmul(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = conj(a) * b."""
    w = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    x = a[0] * b[1] - a[1] * b[0] - a[2] * b[3] + a[3] * b[2]
    y = a[0] * b[2] + a[1] * b[3] - a[2] * b[0] - a[3] * b[1]
    z = a[0] * b[3] - a[1] * b[2] + a[2] * b[1] - a[3] * b[0]
    out[0], out[1], out[2], out[3] = w, x, y, z


@njit(cache=True, inline="always")
def _rotate(q: np.ndarray, v0: float, v1: float, v2: float, inverse: bool) -> tuple[float, float, float]:
    w, x, y, z = q[0], q[1], q[2], q[3]
    if inverse:
        x, y, z = -x, -y, -z
    # v + 2 w (u x v) + 2 u x (u x v), u the vector part.
    tx = 2.0 * (y * v2 - z * v1)
    ty = 2.0 * (z * v0 - x * v2)
    tz = 2.0 * (x * v1 - y * v0)
    return (v0 + w * tx + (y * tz - z * ty), v1 + w * ty + (z * tx - x * tz), v2 + w * tz + (x * ty - y * tx))


@njit(cache=True)
def forward_kinematics(
    local: np.ndarray,
    offsets: np.ndarray,
    parents: np.ndarray,
    hips: int,
    root_rotation: np.ndarray,
    root_position: np.ndarray,
    folded: np.ndarray,
    rot_g: np.ndarray,
    pos_g: np.ndarray,
) -> None:
    """Global rotations and positions of one frame.

    Parameters
    ----------
    local : (J, 4)
        Local rotations; the hips' is heading-free (pose features).
    offsets : (J, 3)
        Rest offsets, metres.
    parents : (J,) int64
    hips : int
    root_rotation : (4,)
        The heading rotation applied to the hips.
    root_position : (3,)
        The hips' world position, metres.
    folded : (J,) bool
        Joints above the hips (folded into them: identity at the hips' position).
    rot_g : (J, 4), pos_g : (J, 3)
        Written.
    """
    for j in range(local.shape[0]):
        if folded[j] or j == hips:
            if j == hips:
                _qmul(root_rotation, local[j], rot_g[j])
            else:
                rot_g[j, 0], rot_g[j, 1], rot_g[j, 2], rot_g[j, 3] = 1.0, 0.0, 0.0, 0.0
            pos_g[j, 0], pos_g[j, 1], pos_g[j, 2] = root_position[0], root_position[1], root_position[2]
            continue
        p = parents[j]
        _qmul(rot_g[p], local[j], rot_g[j])
        dx, dy, dz = _rotate(rot_g[p], offsets[j, 0], offsets[j, 1], offsets[j, 2], False)
        pos_g[j, 0] = pos_g[p, 0] + dx
        pos_g[j, 1] = pos_g[p, 1] + dy
        pos_g[j, 2] = pos_g[p, 2] + dz


@njit(cache=True, inline="always")
def _scale_angle(q: np.ndarray, factor: float) -> None:
    """q <- the rotation about q's axis by ``factor`` times its angle (in place)."""
    if q[0] < 0.0:
        for m in range(4):
            q[m] = -q[m]
    s = np.sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if s < 1e-12:
        q[0], q[1], q[2], q[3] = 1.0, 0.0, 0.0, 0.0
        return
    half = np.arctan2(s, q[0]) * factor
    k = np.sin(half) / s
    q[0] = np.cos(half)
    q[1] *= k
    q[2] *= k
    q[3] *= k


@njit(cache=True)
def blend(raw: np.ndarray, prev: np.ndarray, prev2: np.ndarray, offset: np.ndarray, unrelated: bool, threshold: float, decay: float, n_rot: int, out: np.ndarray, scratch: np.ndarray) -> bool:
    """Velocity-based blending (inertialization): carry the previous output's
    motion across a jump and let the difference die away.

    A jump is a frame whose leading candidate is ``unrelated`` to the last one and
    whose ``raw`` pose differs from where the output was heading (``prev`` moved on
    by its last velocity, ``prev - prev2``) by more than ``threshold`` on some
    joint. Then the offset becomes that difference; every frame, the jump frame
    included, the offset shrinks by ``decay`` (its rotation angle and its other
    values alike) and is applied on top of ``raw``.

    Parameters
    ----------
    raw, prev, prev2 : (X,)
        This frame's interpolated pose features, the last two outputs.
    offset : (X,)
        Blending state, updated in place (quaternion per joint, then values).
    unrelated : bool
    threshold : float
        cos(angle / 2) of the smallest joint jump that starts a blend.
    decay : float
        Share of the offset kept per frame, in [0, 1].
    n_rot : int
        Leading quaternion columns.
    out : (X,)
        Written.
    scratch : (8,)

    Returns
    -------
    bool
        Whether a blend started.
    """
    x_dim = raw.shape[0]
    vel = scratch[0:4]
    pred = scratch[4:8]
    restart = False
    if unrelated:
        for j in range(0, n_rot, 4):
            _qmul_conj(prev[j : j + 4], prev2[j : j + 4], vel)  # per-frame rotation, parent frame
            _qmul(vel, prev[j : j + 4], pred)
            if abs(pred[0] * raw[j] + pred[1] * raw[j + 1] + pred[2] * raw[j + 2] + pred[3] * raw[j + 3]) < threshold:
                restart = True
                break
    if restart:
        for j in range(0, n_rot, 4):
            _qmul_conj(prev[j : j + 4], prev2[j : j + 4], vel)
            _qmul(vel, prev[j : j + 4], pred)
            _qmul_conj(pred, raw[j : j + 4], offset[j : j + 4])
        for j in range(n_rot, x_dim):
            offset[j] = 2.0 * prev[j] - prev2[j] - raw[j]
    for j in range(0, n_rot, 4):
        _scale_angle(offset[j : j + 4], decay)
        _qmul(offset[j : j + 4], raw[j : j + 4], out[j : j + 4])
    for j in range(n_rot, x_dim):
        offset[j] *= decay
        out[j] = raw[j] + offset[j]
    return restart


@njit(cache=True)
def finish_pose(source: np.ndarray, n_rot: int, contacts_at: int, out: np.ndarray, local: np.ndarray, contacts: np.ndarray) -> None:
    """The frame's output pose features and their views in one call: ``out =
    source`` (X,), the joints' rotations ``local`` (J, 4) from its first ``n_rot =
    4 J`` values, the feet's ``contacts`` (2,) from ``contacts_at`` clipped to [0,
    1] (left as they are when ``contacts_at`` < 0). ``source`` may be ``out``."""
    for i in range(out.shape[0]):
        out[i] = source[i]
    for j in range(n_rot // 4):
        for k in range(4):
            local[j, k] = out[4 * j + k]
    if contacts_at >= 0:
        for k in range(2):
            v = out[contacts_at + k]
            contacts[k] = 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)  # NaN stays NaN, as np.clip leaves it


@njit(cache=True, inline="always")
def _acos(v: float) -> float:
    return np.arccos(min(1.0, max(-1.0, v)))


@njit(cache=True)
def two_bone_ik(local: np.ndarray, rot_g: np.ndarray, pos_g: np.ndarray, a: int, b: int, c: int, target: np.ndarray, scratch: np.ndarray) -> None:
    """Bend the chain a (hip) - b (knee) - c (ankle), b the child of a and c of b,
    so that c reaches ``target``, keeping c's global orientation. Only
    ``local[a]``, ``local[b]`` and ``local[c]`` change (rerun forward kinematics).

    The analytic solution of the triangle (law of cosines), as in D. Holden's
    "simple two-joint IK": the knee angle gives the hip-ankle distance asked for,
    then the leg swings about the hip onto the target. An out-of-reach target is
    clamped to just under the full reach.

    Parameters
    ----------
    local : (J, 4)
        Local rotations, updated.
    rot_g : (J, 4), pos_g : (J, 3)
        The current global rotations and positions (not updated).
    target : (3,)
        Where the ankle should be, metres.
    scratch : (20,)
    """
    ax, ay, az = pos_g[a, 0], pos_g[a, 1], pos_g[a, 2]
    abx, aby, abz = pos_g[b, 0] - ax, pos_g[b, 1] - ay, pos_g[b, 2] - az
    acx, acy, acz = pos_g[c, 0] - ax, pos_g[c, 1] - ay, pos_g[c, 2] - az
    atx, aty, atz = target[0] - ax, target[1] - ay, target[2] - az
    cbx, cby, cbz = pos_g[b, 0] - pos_g[c, 0], pos_g[b, 1] - pos_g[c, 1], pos_g[b, 2] - pos_g[c, 2]
    lab = np.sqrt(abx * abx + aby * aby + abz * abz)
    lcb = np.sqrt(cbx * cbx + cby * cby + cbz * cbz)
    lac = np.sqrt(acx * acx + acy * acy + acz * acz)
    lat = np.sqrt(atx * atx + aty * aty + atz * atz)
    if lab < 1e-9 or lcb < 1e-9 or lac < 1e-9 or lat < 1e-9:
        return
    lat_c = min(max(lat, 1e-4), (lab + lcb) * 0.9999)
    ac_ab_0 = _acos((acx * abx + acy * aby + acz * abz) / (lac * lab))
    ba_bc_0 = _acos((abx * cbx + aby * cby + abz * cbz) / (lab * lcb))  # (a-b).(c-b) = ab.cb
    ac_ab_1 = _acos((lcb * lcb - lab * lab - lat_c * lat_c) / (-2.0 * lab * lat_c))
    ba_bc_1 = _acos((lat_c * lat_c - lab * lab - lcb * lcb) / (-2.0 * lab * lcb))
    # Bend axis: the normal of the leg's plane (ac x ab); for a straight leg the
    # knee's own x axis (the hinge in most rigs) in the world.
    nx, ny, nz = acy * abz - acz * aby, acz * abx - acx * abz, acx * aby - acy * abx
    nn = np.sqrt(nx * nx + ny * ny + nz * nz)
    if nn < 1e-9:
        nx, ny, nz = _rotate(rot_g[b], 1.0, 0.0, 0.0, False)
        nn = np.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx / nn, ny / nn, nz / nn
    ra, rb, tmp, ga, keep_c = scratch[0:4], scratch[4:8], scratch[8:12], scratch[12:16], scratch[16:20]
    keep_c[:] = rot_g[c]
    ha = 0.5 * (ac_ab_1 - ac_ab_0)  # half-angles of the hip's and the knee's bend about n
    hb = 0.5 * (ba_bc_1 - ba_bc_0)
    # Where the ankle lands after the bend (world rotations about n at a and at b) ...
    ga[0], ga[1], ga[2], ga[3] = np.cos(hb), np.sin(hb) * nx, np.sin(hb) * ny, np.sin(hb) * nz
    vx, vy, vz = _rotate(ga, -cbx, -cby, -cbz, False)
    ga[0], ga[1], ga[2], ga[3] = np.cos(ha), np.sin(ha) * nx, np.sin(ha) * ny, np.sin(ha) * nz
    cx, cy, cz = _rotate(ga, abx + vx, aby + vy, abz + vz, False)
    # ... then the swing about a that turns it onto the target.
    sx, sy, sz = cy * atz - cz * aty, cz * atx - cx * atz, cx * aty - cy * atx
    sn = np.sqrt(sx * sx + sy * sy + sz * sz)
    lc = np.sqrt(cx * cx + cy * cy + cz * cz)
    # Local rotations: local[a] <- local[a] swing bend, both axes in a's old frame.
    lx, ly, lz = _rotate(rot_g[a], nx, ny, nz, True)
    ra[0], ra[1], ra[2], ra[3] = np.cos(ha), np.sin(ha) * lx, np.sin(ha) * ly, np.sin(ha) * lz
    if sn > 1e-12 and lc > 1e-9:
        mx, my, mz = _rotate(rot_g[a], sx / sn, sy / sn, sz / sn, True)
        h = 0.5 * _acos((cx * atx + cy * aty + cz * atz) / (lc * lat))
        tmp[0], tmp[1], tmp[2], tmp[3] = np.cos(h), np.sin(h) * mx, np.sin(h) * my, np.sin(h) * mz
        _qmul(tmp, ra, ga)
        ra[:] = ga
    lx, ly, lz = _rotate(rot_g[b], nx, ny, nz, True)
    rb[0], rb[1], rb[2], rb[3] = np.cos(hb), np.sin(hb) * lx, np.sin(hb) * ly, np.sin(hb) * lz
    _qmul(local[a], ra, tmp)
    local[a] = tmp
    _qmul(local[b], rb, tmp)
    local[b] = tmp
    # Ankle: its old global orientation under the new hip and knee.
    _qmul(rot_g[a], ra, ga)  # new global rotation of a
    _qmul(ga, local[b], tmp)  # new global rotation of b
    _conj_qmul(tmp, keep_c, ga)
    local[c] = ga


@njit(cache=True)
def clean_feet(
    local: np.ndarray,
    offsets: np.ndarray,
    parents: np.ndarray,
    hips: int,
    root_rotation: np.ndarray,
    root_position: np.ndarray,
    folded: np.ndarray,
    legs: np.ndarray,
    contacts: np.ndarray,
    ankle_floor: np.ndarray,
    locked: np.ndarray,
    lock: np.ndarray,
    rot_g: np.ndarray,
    pos_g: np.ndarray,
    target: np.ndarray,
    scratch: np.ndarray,
) -> None:
    """Foot clean-up of one frame, then its forward kinematics.

    A foot whose contact probability exceeds 0.5 is locked where its ankle was
    when it landed (raised to the floor) and held there by two-bone IK until it
    lifts or the lock leaves the leg's reach (then it is locked again where the
    ankle is on the next frame); a free
    ankle is kept at or above its standing height.

    Parameters
    ----------
    local : (J, 4)
        Local rotations, updated by the IK.
    offsets, parents, hips, root_rotation, root_position, folded
        As :func:`forward_kinematics`.
    legs : (L, 3) int64
        Hip, knee and ankle joint of each leg.
    contacts : (L,)
        Contact probability of each foot.
    ankle_floor : (L,)
        Lowest allowed ankle height, metres.
    locked : (L,) bool, lock : (L, 3)
        Lock state, updated.
    rot_g : (J, 4), pos_g : (J, 3)
        Written: the frame's global rotations and positions after clean-up.
    target : (3,), scratch : (20,)
    """
    forward_kinematics(local, offsets, parents, hips, root_rotation, root_position, folded, rot_g, pos_g)
    moved = False
    for side in range(legs.shape[0]):
        hip, knee, ankle = legs[side, 0], legs[side, 1], legs[side, 2]
        reach = 0.0
        d_reach = 0.0
        for m in range(3):
            reach += (pos_g[knee, m] - pos_g[hip, m]) ** 2
            d_reach += (pos_g[ankle, m] - pos_g[knee, m]) ** 2
        reach = np.sqrt(reach) + np.sqrt(d_reach)
        planted = contacts[side] > 0.5
        if planted and not locked[side]:
            lock[side] = pos_g[ankle]
            lock[side, 1] = max(lock[side, 1], ankle_floor[side])
            locked[side] = True
        elif not planted:
            locked[side] = False
        if locked[side]:
            dist = 0.0
            for m in range(3):
                dist += (lock[side, m] - pos_g[hip, m]) ** 2
            if np.sqrt(dist) > 0.999 * reach:
                locked[side] = False
        if locked[side]:
            target[:] = lock[side]
        elif pos_g[ankle, 1] < ankle_floor[side]:
            target[:] = pos_g[ankle]
            target[1] = ankle_floor[side]
        else:
            continue
        two_bone_ik(local, rot_g, pos_g, hip, knee, ankle, target, scratch)
        moved = True
    if moved:
        forward_kinematics(local, offsets, parents, hips, root_rotation, root_position, folded, rot_g, pos_g)
