"""Skeletons, motions and forward kinematics.

Units are metres and seconds; the world is Y-up and right-handed. Rotations are
w-first unit quaternions (see :mod:`gaitcast.models.quat`). Joints are stored in an
order where every parent precedes its children (the order a BVH file lists them),
which is what lets forward kinematics run as one pass over the joints, vectorised
over frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gaitcast.models import quat

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")


@dataclass(frozen=True)
class Skeleton:
    """A joint hierarchy with rest offsets.

    Attributes
    ----------
    names : tuple of str, length J
        Joint names, parents before children.
    parents : ndarray of int, shape (J,)
        Parent index of each joint, ``-1`` for the root.
    offsets : ndarray, shape (J, 3)
        Rest offset of each joint from its parent, metres, in the parent's frame.
    channels : tuple of tuple of str, length J
        The BVH channels of each joint, in file order (kept so a written file has the
        same layout as the one read).
    end_parents : ndarray of int, shape (E,)
        Joint index each BVH end site hangs from.
    end_offsets : ndarray, shape (E, 3)
        End-site offsets, metres.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_parents: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    end_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        n = len(self.names)
        if self.parents.shape != (n,) or self.offsets.shape != (n, 3) or len(self.channels) != n:
            raise ValueError("skeleton arrays disagree on the number of joints")
        for j, p in enumerate(self.parents):
            if p >= j:
                raise ValueError(f"joint {self.names[j]!r}: parent must precede it")

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of the joint called ``name`` (``KeyError`` naming it if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint named {name!r}") from None

    def children(self, j: int) -> list[int]:
        """Indices of the direct children of joint ``j``."""
        return [int(c) for c in np.flatnonzero(self.parents == j)]

    def ancestors(self, j: int) -> list[int]:
        """Indices from joint ``j``'s parent up to the root, nearest first."""
        out = []
        p = int(self.parents[j])
        while p >= 0:
            out.append(p)
            p = int(self.parents[p])
        return out

    def forward_kinematics(
        self, rotations: np.ndarray, translations: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Global rotations and positions of every joint.

        Parameters
        ----------
        rotations : ndarray, shape (F, J, 4)
            Local rotations (w-first).
        translations : ndarray, shape (F, J, 3)
            Local translations from the parent, metres, in the parent's frame.

        Returns
        -------
        global_rotations : ndarray, shape (F, J, 4)
        global_positions : ndarray, shape (F, J, 3)
            Metres, world frame.
        """
        rot_g = np.empty_like(rotations, dtype=np.float64)
        pos_g = np.empty_like(translations, dtype=np.float64)
        for j, p in enumerate(self.parents):
            if p < 0:
                rot_g[:, j] = rotations[:, j]
                pos_g[:, j] = translations[:, j]
            else:
                rot_g[:, j] = quat.multiply(rot_g[:, p], rotations[:, j])
                pos_g[:, j] = pos_g[:, p] + quat.rotate(rot_g[:, p], translations[:, j])
        return rot_g, pos_g


@dataclass(frozen=True)
class Motion:
    """A skeleton animated over frames at a fixed rate.

    Attributes
    ----------
    skeleton : Skeleton
    rotations : ndarray, shape (F, J, 4)
        Local joint rotations, w-first unit quaternions.
    translations : ndarray, shape (F, J, 3)
        Local joint translations, metres: the rest offset, or the position channels
        where the joint has them (position channels replace the offset, as in BVH).
    frame_time : float
        Seconds between frames.
    source : str
        Where the motion came from (file path), for messages and provenance.
    """

    skeleton: Skeleton
    rotations: np.ndarray
    translations: np.ndarray
    frame_time: float
    source: str = "<memory>"

    def __post_init__(self) -> None:
        f, j = self.rotations.shape[:2]
        if self.rotations.shape != (f, j, 4) or self.translations.shape != (f, j, 3):
            raise ValueError("rotations must be (F, J, 4) and translations (F, J, 3)")
        if j != self.skeleton.num_joints:
            raise ValueError("motion and skeleton disagree on the number of joints")
        if not self.frame_time > 0:
            raise ValueError("frame_time must be positive")

    @property
    def num_frames(self) -> int:
        return self.rotations.shape[0]

    @property
    def rate(self) -> float:
        """Frames per second."""
        return 1.0 / self.frame_time

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) * self.frame_time

    @property
    def times(self) -> np.ndarray:
        """Frame times in seconds, shape (F,), starting at 0."""
        return np.arange(self.num_frames) * self.frame_time

    def forward_kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """Global rotations ``(F, J, 4)`` and positions ``(F, J, 3)`` (metres)."""
        return self.skeleton.forward_kinematics(self.rotations, self.translations)

    def slice(self, start: int, stop: int) -> Motion:
        """Frames ``start:stop`` as a new motion."""
        return Motion(
            self.skeleton,
            self.rotations[start:stop].copy(),
            self.translations[start:stop].copy(),
            self.frame_time,
            self.source,
        )

    def resample(self, rate: float) -> Motion:
        """The motion at ``rate`` frames per second over the same time span.

        Rotations are slerped and translations linearly interpolated between the two
        neighbouring frames; a motion already at ``rate`` (to 1e-4, as header frame
        times are rounded: 0.0333333) is returned unchanged.
        """
        if abs(rate * self.frame_time - 1.0) < 1e-4:
            return self
        # Header frame times are rounded (0.0333333): allow that much, or the take's
        # last frame would be lost.
        n_out = int(np.floor(self.duration * rate * (1 + 1e-5))) + 1
        t = np.minimum(np.arange(n_out) / rate / self.frame_time, self.num_frames - 1)  # in input frames
        i0 = np.minimum(np.floor(t).astype(np.int64), self.num_frames - 1)
        i1 = np.minimum(i0 + 1, self.num_frames - 1)
        w = (t - i0)[:, None]
        rot = quat.slerp(self.rotations[i0], self.rotations[i1], np.broadcast_to(w, i0.shape + (self.skeleton.num_joints,)))
        trans = self.translations[i0] * (1.0 - w[..., None]) + self.translations[i1] * w[..., None]
        return Motion(self.skeleton, quat.normalize(rot), trans, 1.0 / rate, self.source)
