"""Foot contacts from poses: heel and toe of each foot on the floor or not.

A point is in contact when it is near the floor and nearly still. Thresholds are
fractions of the skeleton's leg length, so they carry over between capture sets:
near means within ``height`` leg lengths of that point's own lowest level nearby
(its 2nd percentile height within ``floor_window`` seconds around the frame: an
ankle joint never gets closer to the floor than the ankle's height), still means
slower than ``speed`` leg lengths per second. The level is local because capture
floors are not flat to a centimetre: in the CMU corpus a walking heel's lowest
point per step drifts by 2 to 4 cm across one take, three times the heel's
threshold, and a take-wide level lost most of its steps (labelled "hop" or no
phase at all).
Segmentation into gait phases builds on these.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import percentile_filter

from gaitcast.models.motion.joint_map import JointMap, detect_joint_map
from gaitcast.models.motion.skeleton import Motion

POINTS = ("left_heel", "left_toe", "right_heel", "right_toe")
_PARTS = {"left_heel": "left_foot", "left_toe": "left_toes", "right_heel": "right_foot", "right_toe": "right_toes"}


@dataclass(frozen=True)
class ContactThresholds:
    """Contact thresholds, in leg lengths (hip to ankle) and leg lengths per second.

    The heel's height threshold is tighter than the toe's: the heel rises slowly at
    the start of terminal stance, and at 30 Hz a loose threshold would hold it "down"
    until the other foot strikes, hiding the phase in between. Chosen by looking at
    the Bandai walks (docs/segmentation-*.png and ``gaitcast segment --json``).
    """

    heel_height: float = 0.012
    toe_height: float = 0.03
    heel_speed: float = 0.8
    # The toe joint is the ball of the foot: it speeds up while the foot rolls over it
    # at push-off, well before the toes leave the floor.
    toe_speed: float = 1.5
    # Seconds around each frame in which a point's lowest level is taken: a stride
    # lasts about a second, so two hold a stance of each foot; 0 for the whole take
    # (models made before it).
    floor_window: float = 2.0


@dataclass
class FootContacts:
    """Contacts per frame.

    Attributes
    ----------
    contacts : dict of str to ndarray of bool, shape (F,)
        One array per name in :data:`POINTS`.
    heights : dict of str to ndarray, shape (F,)
        Height of each point above its lowest level, metres.
    speeds : dict of str to ndarray, shape (F,)
        Speed of each point, m/s.
    times : ndarray, shape (F,)
        Seconds.
    """

    contacts: dict[str, np.ndarray]
    heights: dict[str, np.ndarray]
    speeds: dict[str, np.ndarray]
    times: np.ndarray


def floor_level(height: np.ndarray, frame_time: float, window: float) -> np.ndarray:
    """A point's lowest level around each frame, (F,): the 2nd percentile of its
    ``height`` (F,) within ``window`` seconds centred on the frame (the whole take
    when ``window`` is 0 or longer than it)."""
    size = int(round(window / frame_time)) | 1 if window > 0 else len(height)  # odd: centred on the frame
    if size >= len(height):
        return np.full(len(height), np.percentile(height, 2.0))
    return percentile_filter(height, 2.0, size=size, mode="nearest")


def foot_contacts(
    motion: Motion, joint_map: JointMap | None = None, thresholds: ContactThresholds = ContactThresholds()
) -> FootContacts:
    """Heel and toe contacts of both feet at every frame of ``motion``."""
    jm = joint_map or detect_joint_map(motion.skeleton, motion.source)
    rot_g, pos_g = motion.forward_kinematics()
    leg = jm.leg_length()
    contacts, heights, speeds = {}, {}, {}
    for name in POINTS:
        p = jm.positions(rot_g, pos_g, _PARTS[name])
        h = p[:, 1] - floor_level(p[:, 1], motion.frame_time, thresholds.floor_window)
        v = np.gradient(p, motion.frame_time, axis=0) if motion.num_frames > 1 else np.zeros_like(p)
        speed = np.linalg.norm(v, axis=1)
        heights[name], speeds[name] = h, speed
        heel = name.endswith("heel")
        height_limit = thresholds.heel_height if heel else thresholds.toe_height
        speed_limit = thresholds.heel_speed if heel else thresholds.toe_speed
        contacts[name] = (h < height_limit * leg) & (speed < speed_limit * leg)
    return FootContacts(contacts, heights, speeds, motion.times)
