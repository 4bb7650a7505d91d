"""BVH text from a gaitcast skeleton and pose frames (what ``gaitcast record`` writes).

Layout, chosen for Blender's and MotionBuilder's importers:

- **Units: centimetres** (``SCALE`` = 100 per metre), the usual BVH unit; both
  importers scale on import (Blender: "Scale" 0.01 for metres). Angles in degrees.
- **Hierarchy:** the meta's joint names (whitespace replaced by ``_``) and rest
  offsets, depth first from the one top-level joint. Leaf joints get an
  ``End Site`` along their own bone (half its length, 2 to 10 cm).
- **Channels:** the topmost joint ``Xposition Yposition Zposition Zrotation
  Xrotation Yrotation``, every other joint ``Zrotation Xrotation Yrotation``,
  i.e. R = Rz @ Rx @ Ry (intrinsic ZXY; scipy ``"ZXY"``). Each angle is unwrapped
  frame to frame (multiples of 360 degrees added) so curves do not jump at +-180.
- **Root motion:** gaitcast's forward kinematics puts the hips (meta ``root``) at
  ``root_position`` with world rotation ``yaw(heading) * local[hips]``; joints
  above the hips ("folded", e.g. ``joint_Root`` above ``Hips``) carry nothing. In
  the BVH the topmost joint carries the world transform: if it is the hips, its
  channels are ``root_position`` and ``yaw(heading) * local[hips]``; if it is an
  ancestor of the hips, it gets rotation ``yaw(heading)`` and position
  ``root_position - yaw(heading) * (sum of the rest offsets from it down to the
  hips)``, the folded joints between get identity, the hips ``local[hips]``. So
  the hips and every joint below them land exactly where gaitcast's FK puts them
  (the folded joints themselves become a ground-level "root" bone under the body,
  turning with it). Joints hanging off a folded joint outside the hips' chain
  (none in gaitcast's skeletons) keep their local rotations.

Only numpy is imported at module level; scipy is imported when angles are first
converted. No :mod:`gaitcast.models` import (clients depend on the protocol only).
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Sequence

import numpy as np

from gaitcast.errors import DataError

SCALE = 100.0
"""BVH units (centimetres) per metre."""
ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")
EULER_ORDER = "ZXY"
"""scipy's intrinsic order for ``Zrotation Xrotation Yrotation``."""
FRAMES_WIDTH = 12
"""Characters reserved for the number after ``Frames:`` in a patchable header."""

_UNSAFE = re.compile(r"[\s{}]+")


def yaw_quaternions(heading: np.ndarray) -> np.ndarray:
    """(..., 4) w-first quaternions of rotations by ``heading`` radians about +Y."""
    h = 0.5 * np.asarray(heading, dtype=np.float64)
    q = np.zeros(h.shape + (4,))
    q[..., 0], q[..., 2] = np.cos(h), np.sin(h)
    return q


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors ``v (..., 3)`` rotated by unit quaternions ``q (..., 4)``."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _to_euler_deg(q: np.ndarray) -> np.ndarray:
    """(N, 4) w-first quaternions -> (N, 3) intrinsic ZXY degrees (Z, X, Y)."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    bad = ~(norm[:, 0] > 1e-9) | ~np.isfinite(q).all(axis=1)
    q = np.where(bad[:, None], [1.0, 0.0, 0.0, 0.0], q / np.where(norm > 1e-9, norm, 1.0))
    with warnings.catch_warnings():
        # At gimbal lock scipy warns and sets the third angle to zero; the rotation
        # is still represented exactly.
        warnings.simplefilter("ignore", UserWarning)
        return Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler(EULER_ORDER, degrees=True)


def bvh_name(name: str, taken: set[str]) -> str:
    """``name`` made safe for BVH (no whitespace or braces) and unique in ``taken``."""
    base = _UNSAFE.sub("_", str(name)).strip("_") or "joint"
    out, k = base, 2
    while out in taken:
        out, k = f"{base}_{k}", k + 1
    taken.add(out)
    return out


class BvhLayout:
    """How one skeleton is written: hierarchy text and per-frame channel values.

    Parameters
    ----------
    joints : sequence of str
    parents : sequence of int
        Parent per joint (-1 for the top); parents come before children.
    offsets : (J, 3)
        Rest offsets from the parent, metres.
    root : int
        The hips: the joint ``root_position`` and ``heading`` move.

    Raises
    ------
    DataError
        The skeleton is not one tree (BVH has a single ROOT) or is inconsistent.
    """

    def __init__(self, joints: Sequence[str], parents: Sequence[int], offsets, root: int) -> None:
        self.joints = list(joints)
        self.parents = [int(p) for p in parents]
        self.offsets = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)
        self.root = int(root)
        n = len(self.joints)
        if not n or len(self.parents) != n or len(self.offsets) != n:
            raise DataError(f"skeleton of {n} joints with {len(self.parents)} parents and {len(self.offsets)} offsets")
        if any(not -1 <= p < j for j, p in enumerate(self.parents)):
            raise DataError("skeleton: a parent index is not an earlier joint")
        tops = [j for j, p in enumerate(self.parents) if p < 0]
        if len(tops) != 1:
            raise DataError(f"skeleton has {len(tops)} top-level joints; BVH needs exactly one ROOT")
        if not 0 <= self.root < n:
            raise DataError(f"skeleton root {self.root} out of range")
        self.top = tops[0]
        self.children: list[list[int]] = [[] for _ in range(n)]
        for j, p in enumerate(self.parents):
            if p >= 0:
                self.children[p].append(j)
        # The chain top -> ... -> hips; the joints on it above the hips are folded.
        chain = [self.root]
        while self.parents[chain[-1]] >= 0:
            chain.append(self.parents[chain[-1]])
        chain.reverse()
        self.folded = chain[:-1]
        """Joints above the hips, topmost first (empty when the hips are the top)."""
        self._chain_offset = self.offsets[chain[1:]].sum(axis=0) if len(chain) > 1 else np.zeros(3)
        self.order: list[int] = []
        """Joints in the order the hierarchy lists them (the motion columns' order)."""
        stack = [self.top]
        while stack:
            j = stack.pop()
            self.order.append(j)
            stack.extend(reversed(self.children[j]))
        taken: set[str] = set()
        self.names = [bvh_name(name, taken) for name in self.joints]
        self.n_channels = len(ROOT_CHANNELS) + 3 * (n - 1)
        self._previous: np.ndarray | None = None

    # --- hierarchy ---

    def end_site(self, j: int) -> np.ndarray:
        """End Site offset (metres) of leaf joint ``j``: along its own bone, half its
        length clamped to 2-10 cm; straight up 5 cm for a zero-length bone."""
        v = self.offsets[j]
        length = float(np.linalg.norm(v))
        if length < 1e-6 or self.parents[j] < 0:
            return np.array([0.0, 0.05, 0.0])
        return v / length * min(max(0.5 * length, 0.02), 0.10)

    def hierarchy(self) -> str:
        """The ``HIERARCHY`` section (ends with a newline)."""
        out = ["HIERARCHY"]

        def vec(v: np.ndarray) -> str:
            return " ".join(f"{x * SCALE:.6f}" for x in v)

        def emit(j: int, depth: int) -> None:
            pad = "\t" * depth
            if j == self.top:
                out.append(f"ROOT {self.names[j]}")
                channels = ROOT_CHANNELS
            else:
                out.append(f"{pad}JOINT {self.names[j]}")
                channels = JOINT_CHANNELS
            out.append(f"{pad}{{")
            # The ROOT's position channels carry its whole place: a zero OFFSET means
            # the same to readers that add it and to those it replaces.
            out.append(f"{pad}\tOFFSET {vec(self.offsets[j] if j != self.top else np.zeros(3))}")
            out.append(f"{pad}\tCHANNELS {len(channels)} {' '.join(channels)}")
            for c in self.children[j]:
                emit(c, depth + 1)
            if not self.children[j]:
                out.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {vec(self.end_site(j))}", f"{pad}\t}}"])
            out.append(f"{pad}}}")

        emit(self.top, 0)
        return "\n".join(out) + "\n"

    # --- motion ---

    def channel_values(self, rotations, root_position, heading) -> np.ndarray:
        """Channel values of frames, (F, n_channels): centimetres and degrees.

        Parameters
        ----------
        rotations : (F, J, 4) or (J, 4) or flat (F, 4J)
            Local rotations, w-first (a pose's ``rot``).
        root_position : (F, 3) or (3,)
            The hips' world position, metres.
        heading : (F,) or scalar
            Radians about +Y.

        Angles continue from the last frame this layout converted (unwrapped);
        :meth:`reset_continuity` starts afresh.
        """
        n = len(self.joints)
        rot = np.asarray(rotations, dtype=np.float64).reshape(-1, n, 4).copy()
        frames = rot.shape[0]
        pos = np.asarray(root_position, dtype=np.float64).reshape(-1, 3)
        yaw = yaw_quaternions(np.asarray(heading, dtype=np.float64).reshape(-1))
        if len(pos) != frames or len(yaw) != frames:
            raise ValueError(f"{frames} frames of rotations, {len(pos)} root positions, {len(yaw)} headings")
        if self.folded:
            rot[:, self.folded] = [1.0, 0.0, 0.0, 0.0]
            rot[:, self.top] = yaw
            top_pos = pos - _rotate(yaw, np.broadcast_to(self._chain_offset, pos.shape))
        else:
            rot[:, self.top] = _qmul(yaw, rot[:, self.top])
            top_pos = pos
        order = np.asarray(self.order)
        euler = _to_euler_deg(rot[:, order].reshape(-1, 4)).reshape(frames, n, 3)
        # Unwrap each angle against the previous frame (same rotation, no jumps).
        prev = self._previous
        for f in range(frames):
            if prev is not None:
                euler[f] -= 360.0 * np.round((euler[f] - prev) / 360.0)
            prev = euler[f]
        self._previous = None if prev is None else prev.copy()
        return np.concatenate([top_pos * SCALE, euler.reshape(frames, -1)], axis=1)

    def reset_continuity(self) -> None:
        self._previous = None

    def motion_lines(self, rotations, root_position, heading, precision: int = 5) -> list[str]:
        """One text line per frame (no newline), see :meth:`channel_values`."""
        values = np.round(self.channel_values(rotations, root_position, heading), precision) + 0.0  # no "-0.00000"
        return [" ".join(f"{v:.{precision}f}" for v in row) for row in values]


def motion_header(frames: int, frame_time: float, width: int | None = None) -> str:
    """``MOTION`` / ``Frames: N`` / ``Frame Time: T`` lines (ending with a newline).

    With ``width``, the count is left-aligned in that many characters (padded with
    trailing spaces) so it can be rewritten in place as frames are appended.
    """
    count = str(int(frames)) if width is None else f"{int(frames):<{width}d}"
    return f"MOTION\nFrames: {count}\nFrame Time: {frame_time:.8f}\n"


def format_bvh(joints, parents, offsets, root, rotations, root_position, heading, frame_time: float) -> str:
    """A whole BVH file's text; see :class:`BvhLayout` for the parameters."""
    layout = BvhLayout(joints, parents, offsets, root)
    lines = layout.motion_lines(rotations, root_position, heading)
    return layout.hierarchy() + motion_header(len(lines), frame_time) + "".join(line + "\n" for line in lines)


__all__ = [
    "EULER_ORDER", "FRAMES_WIDTH", "JOINT_CHANNELS", "ROOT_CHANNELS", "SCALE", "BvhLayout", "bvh_name", "format_bvh",
    "motion_header", "yaw_quaternions",
]
