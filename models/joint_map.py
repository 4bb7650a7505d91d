"""Map a source skeleton's joints to the named body parts gaitcast needs.

A body part names the joint *at the proximal end* of that segment, the one whose
rotation moves it: ``right_lower_leg`` is the knee joint (its child is the ankle),
``right_foot`` the ankle joint, ``right_toes`` the toe joint, or the foot's end site
where a skeleton has no toe joint (the CMU DAZ clips).

Known naming schemes are detected automatically from the joint names (a namespace
prefix such as ``mixamorig:`` is ignored); a file can override the map
(``--joint-map FILE``, JSON or TOML: ``{"right_lower_leg": "RightKnee", ...}``, a value
``"rFoot/end"`` meaning that joint's end site).
"""

from __future__ import annotations

import json
import os
import tomllib
from dataclasses import dataclass

import numpy as np

from gaitcast.errors import JointMapError
from gaitcast.models import quat
from gaitcast.models.skeleton import Skeleton

SIDED_PARTS = ("upper_leg", "lower_leg", "foot", "toes", "upper_arm", "forearm", "hand")
PARTS = ("hips", "spine", "head") + tuple(f"{s}_{p}" for s in ("left", "right") for p in SIDED_PARTS)

# Each scheme: central parts, then sided parts as templates. In the templates "{s}"
# stands for the side in that scheme's spelling, given as (left, right).
_SCHEMES: dict[str, tuple[dict[str, str], tuple[str, str], dict[str, str]]] = {
    "bandai-namco": (
        {"hips": "Hips", "spine": "Spine", "head": "Head"},
        ("L", "R"),
        {"upper_leg": "UpperLeg_{s}", "lower_leg": "LowerLeg_{s}", "foot": "Foot_{s}", "toes": "Toes_{s}",
         "upper_arm": "UpperArm_{s}", "forearm": "LowerArm_{s}", "hand": "Hand_{s}"},
    ),
    "cmu-daz": (
        {"hips": "hip", "spine": "abdomen", "head": "head"},
        ("l", "r"),
        {"upper_leg": "{s}Thigh", "lower_leg": "{s}Shin", "foot": "{s}Foot", "toes": "{s}Foot/end",
         "upper_arm": "{s}Shldr", "forearm": "{s}ForeArm", "hand": "{s}Hand"},
    ),
    "cmu-31": (
        {"hips": "Hips", "spine": "lowerback", "head": "Head"},
        ("Left", "Right"),
        {"upper_leg": "{s}Hip", "lower_leg": "{s}Knee", "foot": "{s}Ankle", "toes": "{s}Toe",
         "upper_arm": "{s}Shoulder", "forearm": "{s}Elbow", "hand": "{s}Wrist"},
    ),
    # MotionBuilder / Mixamo style, as in the fairmotion CMU conversion.
    "motionbuilder": (
        {"hips": "Hips", "spine": "Spine", "head": "Head"},
        ("Left", "Right"),
        {"upper_leg": "{s}UpLeg", "lower_leg": "{s}Leg", "foot": "{s}Foot", "toes": "{s}ToeBase",
         "upper_arm": "{s}Arm", "forearm": "{s}ForeArm", "hand": "{s}Hand"},
    ),
}

# Each chain must descend in the skeleton, parent side first.
_CHAINS = [("hips", "spine", "head")] + [
    ("hips", f"{s}_upper_leg", f"{s}_lower_leg", f"{s}_foot", f"{s}_toes") for s in ("left", "right")
] + [("spine", f"{s}_upper_arm", f"{s}_forearm", f"{s}_hand") for s in ("left", "right")]


def scheme_names(scheme: str) -> dict[str, str]:
    """The part -> joint-name table of a known scheme."""
    central, sides, sided = _SCHEMES[scheme]
    names = dict(central)
    for side, spelling in zip(("left", "right"), sides):
        for part, template in sided.items():
            names[f"{side}_{part}"] = template.format(s=spelling)
    return names


@dataclass(frozen=True)
class PartRef:
    """Where a body part is: a joint, or one of that joint's end sites."""

    joint: int
    end_site: int | None = None


@dataclass(frozen=True)
class JointMap:
    """Body part -> joint of one skeleton.

    Attributes
    ----------
    scheme : str
        The detected naming scheme, or ``"file"`` for a map read from a file.
    parts : dict of str to PartRef
        Every name in :data:`PARTS`.
    skeleton : Skeleton
    """

    scheme: str
    parts: dict[str, PartRef]
    skeleton: Skeleton

    def joint(self, part: str) -> int:
        """Joint index of ``part`` (the parent joint for an end-site part)."""
        return self.parts[part].joint

    def positions(self, global_rotations: np.ndarray, global_positions: np.ndarray, part: str) -> np.ndarray:
        """World positions of ``part``, shape (F, 3), from forward kinematics output."""
        ref = self.parts[part]
        pos = global_positions[:, ref.joint]
        if ref.end_site is None:
            return pos
        offset = self.skeleton.end_offsets[ref.end_site]
        return pos + quat.rotate(global_rotations[:, ref.joint], offset)

    def leg_length(self) -> float:
        """Mean rest length hip -> knee -> ankle of both legs, metres."""
        lengths = []
        for side in ("left", "right"):
            for child in (f"{side}_lower_leg", f"{side}_foot"):
                lengths.append(float(np.linalg.norm(self.skeleton.offsets[self.joint(child)])))
        return sum(lengths) / 2.0


def _strip_namespace(name: str) -> str:
    return name.rsplit(":", 1)[-1]


def _resolve(skeleton: Skeleton, names: dict[str, str], scheme: str) -> JointMap:
    lookup = {_strip_namespace(n): i for i, n in enumerate(skeleton.names)}
    parts: dict[str, PartRef] = {}
    missing = []
    for part in PARTS:
        if part not in names:
            missing.append(f"{part} (not in the map)")
            continue
        target = names[part]
        joint_name, _, end = target.partition("/")
        j = lookup.get(_strip_namespace(joint_name))
        if j is None:
            missing.append(f"{part} -> {joint_name!r}")
            continue
        if end:
            if end != "end":
                raise JointMapError(f"{part}: {target!r}: only '/end' may follow a joint name")
            sites = np.flatnonzero(skeleton.end_parents == j)
            if len(sites) == 0:
                missing.append(f"{part} -> end site of {joint_name!r}")
                continue
            parts[part] = PartRef(j, int(sites[0]))
        else:
            parts[part] = PartRef(j)
    if missing:
        raise JointMapError(f"joint map {scheme!r}: missing {', '.join(missing)}")
    jm = JointMap(scheme, parts, skeleton)
    _check_chains(jm)
    return jm


def _check_chains(jm: JointMap) -> None:
    sk = jm.skeleton
    for chain in _CHAINS:
        for upper, lower in zip(chain, chain[1:]):
            a, b = jm.parts[upper], jm.parts[lower]
            # An end-site part hangs from its own joint, so that joint may be the upper one.
            below = a.joint in sk.ancestors(b.joint) or (b.end_site is not None and b.joint == a.joint)
            if not below:
                raise JointMapError(
                    f"joint map {jm.scheme!r}: {lower} ({sk.names[b.joint]}) is not below {upper} ({sk.names[a.joint]})"
                )


def detect_joint_map(skeleton: Skeleton, source: str | None = None) -> JointMap:
    """The joint map of the first known scheme whose names all occur in ``skeleton``.

    ``source`` (the file the skeleton came from) is named in the error message.

    Raises
    ------
    JointMapError
        No scheme fits; the message lists what each scheme lacked.
    """
    lookup = {_strip_namespace(n) for n in skeleton.names}
    reasons = []
    for scheme in _SCHEMES:
        names = scheme_names(scheme)
        absent = [n for n in names.values() if n.partition("/")[0] not in lookup]
        if absent:
            reasons.append(f"{scheme}: no {', '.join(sorted(set(absent))[:3])}")
            continue
        return _resolve(skeleton, names, scheme)
    where = f"{source}: " if source else ""
    raise JointMapError(
        f"{where}cannot map the joints of this skeleton (root {skeleton.names[0]!r}, {skeleton.num_joints} joints) to body parts "
        f"({'; '.join(reasons)}); pass a joint map file"
    )


def load_joint_map(path: str | os.PathLike, skeleton: Skeleton) -> JointMap:
    """Read a part -> joint-name map from a JSON or TOML file and resolve it."""
    source = os.fspath(path)
    try:
        with open(source, "rb") as f:
            raw = f.read()
        names = tomllib.loads(raw.decode()) if source.endswith(".toml") else json.loads(raw)
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise JointMapError(f"{source}: cannot read joint map: {e}") from None
    if not isinstance(names, dict) or not all(isinstance(v, str) for v in names.values()):
        raise JointMapError(f"{source}: a joint map is a table of part = \"joint name\"")
    unknown = sorted(set(names) - set(PARTS))
    if unknown:
        raise JointMapError(f"{source}: unknown body part {unknown[0]!r}; parts are {', '.join(PARTS)}")
    try:
        return _resolve(skeleton, names, "file")
    except JointMapError as e:
        raise JointMapError(f"{source}: {e}") from None
