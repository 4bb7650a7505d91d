"""The canonical humanoid: the one body every model is trained on and every daemon streams.

Its joints carry the names of VRM 1.0's humanoid bones (``hips``, ``leftUpperLeg``,
...), which map one to one onto Unity's ``HumanBodyBones`` (the same name with a
capital first letter, :func:`unity_name`) and onto Unreal's mannequin by a fixed
table (:data:`UNREAL_NAMES`). Twenty-one joints, parents first:

- the hips (the root, carrying the world translation);
- per leg: upper leg (hip joint), lower leg (knee), foot (ankle), toes (ball);
- the spine, chest, neck and head;
- per arm: shoulder (clavicle), upper arm, lower arm (elbow), hand (wrist).

The rest pose is a T-pose facing +Z (the body's left at +X), every rotation the
identity: legs straight down, the foot pointing forward and down to the ball, the
spine straight up, the arms out along +-X. A bone whose parent has one child
points along :data:`REST_DIRECTION` at rest; the children of a joint with several
(the hips: the spine and the hip joints; the chest: the neck and the clavicles)
keep the source rig's geometry (:mod:`gaitcast.models.motion.retarget`). Bone lengths are
the subject's: each take's canonical skeleton has its own person's proportions,
and a model streams the mean of its training takes'.
"""

from __future__ import annotations

import numpy as np

from gaitcast.models.motion.joint_map import JointMap, PartRef
from gaitcast.models.motion.skeleton import POSITION_CHANNELS, Skeleton

SIDES = ("left", "right")

JOINTS: tuple[str, ...] = (
    "hips",
    "leftUpperLeg", "leftLowerLeg", "leftFoot", "leftToes",
    "rightUpperLeg", "rightLowerLeg", "rightFoot", "rightToes",
    "spine", "chest", "neck", "head",
    "leftShoulder", "leftUpperArm", "leftLowerArm", "leftHand",
    "rightShoulder", "rightUpperArm", "rightLowerArm", "rightHand",
)
"""Canonical joint names (VRM 1.0 humanoid bones), parents before children."""

_PARENT_NAMES = {
    "leftUpperLeg": "hips", "leftLowerLeg": "leftUpperLeg", "leftFoot": "leftLowerLeg", "leftToes": "leftFoot",
    "rightUpperLeg": "hips", "rightLowerLeg": "rightUpperLeg", "rightFoot": "rightLowerLeg", "rightToes": "rightFoot",
    "spine": "hips", "chest": "spine", "neck": "chest", "head": "neck",
    "leftShoulder": "chest", "leftUpperArm": "leftShoulder", "leftLowerArm": "leftUpperArm", "leftHand": "leftLowerArm",
    "rightShoulder": "chest", "rightUpperArm": "rightShoulder", "rightLowerArm": "rightUpperArm", "rightHand": "rightLowerArm",
}
PARENTS = np.array([-1] + [JOINTS.index(_PARENT_NAMES[n]) for n in JOINTS[1:]], dtype=np.int64)
"""Parent index of each canonical joint, -1 for the hips."""

PART_OF: dict[str, str] = {
    "hips": "hips", "spine": "spine", "chest": "chest", "neck": "neck", "head": "head",
    **{f"{s}{bone}": f"{s}_{part}" for s in SIDES for bone, part in (
        ("UpperLeg", "upper_leg"), ("LowerLeg", "lower_leg"), ("Foot", "foot"), ("Toes", "toes"),
        ("Shoulder", "shoulder"), ("UpperArm", "upper_arm"), ("LowerArm", "forearm"), ("Hand", "hand"))},
}
"""Canonical joint -> the joint-map body part it is (:mod:`gaitcast.models.motion.joint_map`)."""

CANONICAL_PARTS: dict[str, str] = {part: name for name, part in PART_OF.items()}
"""Joint-map body part -> canonical joint name (the joint map of a canonical skeleton)."""

_FOOT_FORWARD = np.array([0.0, -0.45, 1.0]) / np.linalg.norm([0.0, -0.45, 1.0])
REST_DIRECTION: dict[str, np.ndarray] = {
    **{f"{s}{b}": np.array([0.0, -1.0, 0.0]) for s in SIDES for b in ("LowerLeg", "Foot")},
    **{f"{s}Toes": _FOOT_FORWARD for s in SIDES},
    "chest": np.array([0.0, 1.0, 0.0]), "head": np.array([0.0, 1.0, 0.0]),
    **{f"{s}{b}": np.array([1.0 if s == "left" else -1.0, 0.0, 0.0]) for s in SIDES for b in ("UpperArm", "LowerArm", "Hand")},
}
"""Rest direction (unit, parent frame) of each bone whose parent has one child; the
others (spine, upper legs, neck, shoulders) keep the source rig's geometry."""

END_SITES = {"head": (0.0, 0.2, 0.0), "leftHand": (0.09, 0.0, 0.0), "rightHand": (-0.09, 0.0, 0.0),
             "leftToes": (0.0, 0.0, 0.06), "rightToes": (0.0, 0.0, 0.06)}
"""End sites (the head's top, the finger tips, the toe tips) of a body whose legs
are :data:`REFERENCE_LEG_M` long, metres; scaled with the leg."""
REFERENCE_LEG_M = 0.85
_ROTATION_ORDER = ("Zrotation", "Xrotation", "Yrotation")  # the BVH channel order a canonical take is written in

UNREAL_NAMES: dict[str, str] = {
    "hips": "pelvis", "spine": "spine_01", "chest": "spine_03", "neck": "neck_01", "head": "head",
    **{f"{s}{b}": f"{u}_{s[0]}" for s in SIDES for b, u in (
        ("UpperLeg", "thigh"), ("LowerLeg", "calf"), ("Foot", "foot"), ("Toes", "ball"),
        ("Shoulder", "clavicle"), ("UpperArm", "upperarm"), ("LowerArm", "lowerarm"), ("Hand", "hand"))},
}
"""Canonical joint -> the Unreal Engine mannequin's bone (UE4 and UE5 share these)."""


def unity_name(joint: str) -> str:
    """Unity's ``HumanBodyBones`` member for a canonical joint (``leftUpperLeg`` -> ``LeftUpperLeg``)."""
    if joint not in PART_OF:
        raise KeyError(f"{joint!r} is not a canonical joint")
    return joint[0].upper() + joint[1:]


def children(joint: int) -> list[int]:
    """Indices of a canonical joint's children."""
    return [int(c) for c in np.flatnonzero(PARENTS == joint)]


def is_canonical(skeleton: Skeleton) -> bool:
    """Whether ``skeleton`` is the canonical body (names and hierarchy)."""
    return tuple(skeleton.names) == JOINTS and np.array_equal(skeleton.parents, PARENTS)


def skeleton(offsets: np.ndarray, leg_length: float | None = None) -> Skeleton:
    """The canonical skeleton with these rest offsets.

    Parameters
    ----------
    offsets : ndarray, shape (21, 3)
        Rest offset of each joint from its parent, metres, parent frame (the hips'
        is its rest position: over the origin at standing height).
    leg_length : float, optional
        Hip to ankle, metres, which scales the end sites; measured from ``offsets``
        when omitted.
    """
    offsets = np.asarray(offsets, dtype=np.float64)
    if offsets.shape != (len(JOINTS), 3):
        raise ValueError(f"canonical offsets must be ({len(JOINTS)}, 3), not {offsets.shape}")
    if leg_length is None:
        leg_length = leg_length_of(offsets)
    scale = leg_length / REFERENCE_LEG_M
    channels = tuple(POSITION_CHANNELS + _ROTATION_ORDER if j == 0 else _ROTATION_ORDER for j in range(len(JOINTS)))
    return Skeleton(
        JOINTS, PARENTS.copy(), offsets.copy(), channels,
        end_parents=np.array([JOINTS.index(n) for n in END_SITES], dtype=np.int64),
        end_offsets=np.array(list(END_SITES.values())) * scale,
    )


def leg_length_of(offsets: np.ndarray) -> float:
    """Mean hip -> knee -> ankle rest length of both legs, metres, from canonical offsets (21, 3)."""
    parts = [f"{s}{b}" for s in SIDES for b in ("LowerLeg", "Foot")]
    return float(sum(np.linalg.norm(offsets[JOINTS.index(n)]) for n in parts) / 2.0)


def joint_map(body: Skeleton) -> JointMap:
    """The joint map of a canonical skeleton (every body part is its own joint)."""
    if not is_canonical(body):
        raise ValueError("not a canonical skeleton")
    return JointMap("canonical", {part: PartRef(JOINTS.index(name)) for part, name in CANONICAL_PARTS.items()}, body)
