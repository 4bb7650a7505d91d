"""Map a source skeleton's joints to the named body parts gaitcast needs.

A body part names the joint *at the proximal end* of that segment, the one whose
rotation moves it: ``right_lower_leg`` is the knee joint (its child is the ankle),
``right_foot`` the ankle joint, ``right_toes`` the toe joint, or the foot's end site
where a skeleton has no toe joint (the CMU DAZ clips).

Every part in :data:`PARTS` is required. The parts in :data:`OPTIONAL_PARTS` (the
chest, the neck, the clavicles) are in a map when the rig has them and absent when
it has none (a rig whose upper arms hang straight from the spine has no clavicles).

Detection, in order:

1. the canonical humanoid (VRM 1.0 bone names, ``hips``, ``leftUpperLeg``, ...,
   matched case-sensitively and first);
2. the known naming schemes (:data:`_SCHEMES`: Bandai-Namco, the CMU DAZ and 31-joint
   conversions, MotionBuilder), matched by their exact names;
3. any other rig, by names and topology together (:func:`_detect_by_topology`): the
   head, the feet and the hands are found by name, the hips are where the legs and
   the spine meet, the joints in between are found along the chains, preferring
   named joints and never a twist, roll or helper bone; sides come from the names, or
   when a rig has no side markers from its rest geometry. Families with a name of
   their own (``mixamo``, ``cc-base``, ``unreal``, ``rokoko``, ``xsens``) are reported
   as such, any other rig as ``generic``.

A namespace (anything before the last ``:`` or ``|``, such as ``mixamorig:``) is
ignored. A file can override the map (``--joint-map FILE``, JSON or TOML:
``{"right_lower_leg": "RightKnee", ...}``, a value ``"rFoot/end"`` meaning that joint's
end site); optional parts a file leaves out are found from the rig's topology.
"""

from __future__ import annotations

import json
import os
import re
import tomllib
from dataclasses import dataclass

import numpy as np

from gaitcast.errors import JointMapError
from gaitcast.models import quat
from gaitcast.models.motion.skeleton import Skeleton

SIDES = ("left", "right")
SIDED_PARTS = ("upper_leg", "lower_leg", "foot", "toes", "upper_arm", "forearm", "hand")
PARTS = ("hips", "spine", "head") + tuple(f"{s}_{p}" for s in SIDES for p in SIDED_PARTS)
"""The required body parts: every joint map has all of them."""
OPTIONAL_PARTS = ("chest", "neck", "left_shoulder", "right_shoulder")
"""Body parts a joint map has only when the rig has them."""
ALL_PARTS = PARTS + OPTIONAL_PARTS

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

# The project's canonical humanoid: VRM 1.0 humanoid bone names, case-sensitive.
_CANONICAL: dict[str, str] = {
    "hips": "hips", "spine": "spine", "chest": "chest", "neck": "neck", "head": "head",
    **{f"{s}_{part}": f"{s}{bone}" for s in SIDES for part, bone in (
        ("upper_leg", "UpperLeg"), ("lower_leg", "LowerLeg"), ("foot", "Foot"), ("toes", "Toes"),
        ("shoulder", "Shoulder"), ("upper_arm", "UpperArm"), ("forearm", "LowerArm"), ("hand", "Hand"))},
}

_RECIPE = (
    "pass a joint map file (--joint-map FILE): JSON {\"hips\": \"Hips\", \"right_lower_leg\": \"RightKnee\", "
    "\"right_toes\": \"rFoot/end\", ...} or TOML right_lower_leg = \"RightKnee\", one line per part; "
    "\"JOINT/end\" means that joint's end site; required parts: " + ", ".join(PARTS)
    + "; optional: " + ", ".join(OPTIONAL_PARTS)
)


def scheme_names(scheme: str) -> dict[str, str]:
    """The part -> joint-name table of a known scheme.

    Parameters
    ----------
    scheme : str
        ``"canonical"`` or one of the exact-name schemes (``"bandai-namco"``,
        ``"cmu-daz"``, ``"cmu-31"``, ``"motionbuilder"``).

    Returns
    -------
    dict of str to str
        The required parts, and for ``"canonical"`` the optional ones too (the other
        schemes' optional parts are found from the rig's topology).
    """
    if scheme == "canonical":
        return dict(_CANONICAL)
    central, sides, sided = _SCHEMES[scheme]
    names = dict(central)
    for side, spelling in zip(SIDES, sides):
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
        The detected naming scheme (``"canonical"``, ``"bandai-namco"``, ``"cmu-daz"``,
        ``"cmu-31"``, ``"motionbuilder"``, ``"mixamo"``, ``"cc-base"``, ``"unreal"``,
        ``"rokoko"``, ``"xsens"``, ``"generic"``), or ``"file"`` for a map read from a file.
    parts : dict of str to PartRef
        Every name in :data:`PARTS`, and those of :data:`OPTIONAL_PARTS` the rig has.
    skeleton : Skeleton
    """

    scheme: str
    parts: dict[str, PartRef]
    skeleton: Skeleton

    def has(self, part: str) -> bool:
        """Whether the map has ``part`` (always true for :data:`PARTS`)."""
        return part in self.parts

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
        for side in SIDES:
            for child in (f"{side}_lower_leg", f"{side}_foot"):
                lengths.append(float(np.linalg.norm(self.skeleton.offsets[self.joint(child)])))
        return sum(lengths) / 2.0

    def describe(self) -> dict[str, str]:
        """Part -> joint name (``"JOINT/end"`` for an end site), as a joint-map file writes it."""
        return {p: _ref_name(self.skeleton, r) for p, r in self.parts.items()}


def _strip_namespace(name: str) -> str:
    return re.split(r"[:|]", name)[-1]


def _ref_name(sk: Skeleton, ref: PartRef) -> str:
    return sk.names[ref.joint] + ("/end" if ref.end_site is not None else "")


# --- chains and optional parts ---------------------------------------------------------


def _path_to(sk: Skeleton, top: int, bottom: int) -> list[int] | None:
    """Joints from ``top`` down to ``bottom`` (both included), or None if not below."""
    path = [bottom]
    for a in sk.ancestors(bottom):
        path.append(a)
        if a == top:
            return path[::-1]
    return [bottom] if top == bottom else None


def _lca(sk: Skeleton, joints: list[int]) -> int | None:
    """Lowest common ancestor (a joint counts as its own ancestor)."""
    common: list[int] | None = None
    for j in joints:
        line = [j] + sk.ancestors(j)
        common = line if common is None else [a for a in common if a in set(line)]
    return common[0] if common else None


def _optional_parts(sk: Skeleton, parts: dict[str, PartRef], words: list[_Words] | None = None) -> dict[str, PartRef]:
    """Chest, neck and clavicles from the required parts and the topology.

    The chest is the spine joint both arms hang from when it is above the ``spine``
    part; the neck the first neck-named joint between it and the head (or, when none
    is named, the chest's child toward the head); a clavicle is the joint between the
    spine chain and the upper arm (the collar-named one if there are several).
    """
    words = words or [_classify(n) for n in sk.names]
    hips, spine, head = (parts[p].joint for p in ("hips", "spine", "head"))
    trunk = _path_to(sk, hips, head)
    if trunk is None or spine not in trunk:
        return {}
    out: dict[str, PartRef] = {}
    uppers = [parts[f"{s}_upper_arm"].joint for s in SIDES]
    attach = _lca(sk, uppers)
    base = spine
    if attach is not None and attach in trunk and trunk.index(spine) < trunk.index(attach) < trunk.index(head):
        out["chest"] = PartRef(attach)
        base = attach
    between = trunk[trunk.index(base) + 1:trunk.index(head)]
    named = [j for j in between if words[j].kind == "neck"]
    if named:
        out["neck"] = PartRef(named[0])
    elif between and "chest" in out:
        out["neck"] = PartRef(between[0])
    for side, upper in zip(SIDES, uppers):
        chain = []
        for a in sk.ancestors(upper):
            if a in trunk:
                break
            chain.append(a)
        chain = [j for j in reversed(chain) if not words[j].helper]  # top first
        if not chain:
            continue
        collar = [j for j in chain if words[j].kind in ("clavicle", "shoulder")]
        out[f"{side}_shoulder"] = PartRef(collar[0] if collar else chain[0])
    return out


def _chains(parts: dict[str, PartRef]) -> list[tuple[str, ...]]:
    """Each chain that must descend in the skeleton, parent side first (present parts only)."""
    def present(*names: str) -> tuple[str, ...]:
        return tuple(n for n in names if n in parts)

    chains = [present("hips", "spine", "chest", "neck", "head")]
    chains += [("hips", f"{s}_upper_leg", f"{s}_lower_leg", f"{s}_foot", f"{s}_toes") for s in SIDES]
    chains += [present("spine", "chest", f"{s}_shoulder", f"{s}_upper_arm", f"{s}_forearm", f"{s}_hand") for s in SIDES]
    return chains


def _check_chains(jm: JointMap) -> None:
    sk = jm.skeleton
    for chain in _chains(jm.parts):
        for upper, lower in zip(chain, chain[1:]):
            a, b = jm.parts[upper], jm.parts[lower]
            # An end-site part hangs from its own joint, so that joint may be the upper one.
            below = a.joint in sk.ancestors(b.joint) or (b.end_site is not None and b.joint == a.joint)
            if not below:
                raise JointMapError(
                    f"joint map {jm.scheme!r}: {lower} ({sk.names[b.joint]}) is not below {upper} ({sk.names[a.joint]})"
                )


def _resolve(skeleton: Skeleton, names: dict[str, str], scheme: str, *, strict_optional: bool = True) -> JointMap:
    """The map of part -> joint-name table ``names``; optional parts it lacks are derived.

    ``strict_optional``: an optional part named in ``names`` whose joint is absent is an
    error (a file's map); otherwise (a scheme's table) it is derived instead.
    """
    lookup = {_strip_namespace(n): i for i, n in enumerate(skeleton.names)}
    parts: dict[str, PartRef] = {}
    missing = []
    for part in ALL_PARTS:
        if part not in names:
            if part in PARTS:
                missing.append(f"{part} (not in the map)")
            continue
        target = names[part]
        joint_name, _, end = target.partition("/")
        j = lookup.get(_strip_namespace(joint_name))
        if j is None:
            if part in PARTS or strict_optional:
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
    for part, ref in _optional_parts(skeleton, parts).items():
        parts.setdefault(part, ref)
    jm = JointMap(scheme, {p: parts[p] for p in ALL_PARTS if p in parts}, skeleton)
    _check_chains(jm)
    return jm


# --- names -----------------------------------------------------------------------------

_PREFIX = re.compile(r"^(?:cc_base_|bip0*1[ _]|def[-_.]|org[-_.]|mixamorig\d*_|sk_|b_|bn_|jnt_)", re.IGNORECASE)
_WORD = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")
_SIDE_WORDS = {"left": "left", "right": "right", "l": "left", "r": "right", "lf": "left", "rt": "right"}
_FILLER = {"joint", "jnt", "bone", "bn", "j", "b", "def", "deform", "org", "sk", "bind", "grp"}
# A joint with one of these words (or containing one of the long ones) is never a
# body part: twist/roll/helper bones, fingers, the face, IK and prop bones, end joints.
_HELPER_WORDS = {
    "ik", "fk", "pole", "target", "prop", "bust", "eye", "eyes", "jaw", "tooth", "brow", "lip", "lips", "cheek",
    "nose", "ear", "ears", "lid", "face", "facial", "hair", "mid", "ring", "little", "big", "nub", "end", "dummy",
    "socket", "attach", "gun", "ctrl", "ctl", "mch", "null", "tip", "mouth", "skirt", "cape", "tail", "ribs",
}
_HELPER_SUBSTRINGS = (
    "twist", "roll", "share", "bend", "helper", "corrective", "jiggle", "breast", "weapon", "finger", "thumb",
    "pinky", "index", "middle", "tongue", "teeth", "eyebrow", "eyelid", "eyeball", "carpal", "metatarsal", "sword",
)
_KINDS = {
    "head": {"head"},
    "hand": {"hand", "wrist"},
    "forearm": {"forearm", "lowerarm", "elbow", "lowarm"},
    "upper_arm": {"upperarm", "uparm", "arm", "shldr", "humerus"},
    "shoulder": {"shoulder"},  # the clavicle, or the upper arm below a collar (CMU-31): topology decides
    "clavicle": {"clavicle", "collar", "collarbone"},
    "foot": {"foot", "ankle"},
    "toes": {"toe", "toes", "toebase", "ball"},
    "lower_leg": {"calf", "shin", "knee", "lowerleg", "leg", "lowleg"},
    "upper_leg": {"thigh", "upleg", "upperleg", "hip"},  # "hip": only ever read on a leg chain (CMU-31 LeftHip)
}
_KIND_OF = {word: kind for kind, words in _KINDS.items() for word in words}


@dataclass(frozen=True)
class _Words:
    """What a joint's name says: its side, the body part it names, whether a helper."""

    side: str | None
    kind: str | None
    helper: bool


def _classify(name: str) -> _Words:
    base = _PREFIX.sub("", _strip_namespace(name).strip())
    words = [w for chunk in re.split(r"[^A-Za-z0-9]+", base) for w in _WORD.findall(chunk)]
    lower = [w.lower() for w in words]
    side = None
    for w in lower:
        if w in ("left", "right"):
            side = w
            break
    if side is None:
        for w in lower:
            if w in _SIDE_WORDS:
                side = _SIDE_WORDS[w]
                break
    core_words = [w for w in lower if w not in _SIDE_WORDS and w not in _FILLER and not w.isdigit()]
    core = "".join(core_words)
    helper = any(w in _HELPER_WORDS for w in core_words) or any(s in core for s in _HELPER_SUBSTRINGS)
    kind = "neck" if "neck" in core else _KIND_OF.get(core)
    return _Words(side, kind, helper)


# --- names + topology ------------------------------------------------------------------


class _Unresolved(Exception):
    """The detector could not decide; carries what it found and what it lacks."""

    def __init__(self, found: dict[str, PartRef], missing: list[str]) -> None:
        super().__init__(missing)
        self.found = found
        self.missing = missing


def _rest_positions(sk: Skeleton) -> np.ndarray:
    pos = np.zeros((sk.num_joints, 3))
    for j, p in enumerate(sk.parents):
        pos[j] = sk.offsets[j] + (pos[p] if p >= 0 else 0.0)
    return pos


def _proximal(sk: Skeleton, joints: list[int]) -> list[int]:
    """Those of ``joints`` with no other of them above."""
    chosen = set(joints)
    return [j for j in joints if not chosen.intersection(sk.ancestors(j))]


def _anchor_candidates(sk: Skeleton, words: list[_Words], kind: str, side: str | None, score_kinds: set[str]) -> list[int]:
    """Non-helper joints naming ``kind`` on ``side``, proximal ones, best first.

    Among unrelated candidates the one with more ancestors naming the chain's other
    parts (``score_kinds``) comes first: the one on the main chain.
    """
    cands = [j for j, w in enumerate(words) if w.kind == kind and not w.helper and w.side == side]
    cands = _proximal(sk, cands)
    return sorted(cands, key=lambda j: -sum(words[a].kind in score_kinds for a in sk.ancestors(j)))


def _pick_up(sk: Skeleton, words: list[_Words], below: int, stop: set[int], kinds: set[str]) -> int | None:
    """The nearest ancestor of ``below`` (above ``stop``'s joints excluded) naming one of
    ``kinds``, else the nearest non-helper ancestor; None if there is none."""
    chain = []
    for a in sk.ancestors(below):
        if a in stop:
            break
        chain.append(a)
    for a in chain:
        if words[a].kind in kinds and not words[a].helper:
            return a
    for a in chain:
        if not words[a].helper:
            return a
    return None


def _pick_toes(sk: Skeleton, words: list[_Words], foot: int) -> PartRef | None:
    """The toe joint below ``foot`` (named, else its only non-helper child), else its end site."""
    queue = sk.children(foot)
    seen = []
    while queue:
        j = queue.pop(0)
        seen.append(j)
        queue += sk.children(j)
    named = [j for j in seen if words[j].kind == "toes" and not words[j].helper]
    if named:
        return PartRef(named[0])
    plain = [j for j in sk.children(foot) if not words[j].helper and words[j].kind is None]
    if len(plain) == 1:
        return PartRef(plain[0])
    sites = np.flatnonzero(sk.end_parents == foot)
    if len(sites):
        return PartRef(foot, int(sites[0]))
    return None


def _leg(sk: Skeleton, words: list[_Words], foot: int, hips: int) -> dict[str, PartRef | None]:
    lower = _pick_up(sk, words, foot, {hips}, {"lower_leg"})
    upper = _pick_up(sk, words, lower, {hips}, {"upper_leg"}) if lower is not None else None
    toes = _pick_toes(sk, words, foot)
    return {"upper_leg": _ref(upper), "lower_leg": _ref(lower), "foot": PartRef(foot), "toes": toes}


def _arm(sk: Skeleton, words: list[_Words], hand: int, trunk: set[int]) -> dict[str, PartRef | None]:
    forearm = _pick_up(sk, words, hand, trunk, {"forearm"})
    upper = _pick_up(sk, words, forearm, trunk, {"upper_arm", "shoulder"}) if forearm is not None else None
    return {"upper_arm": _ref(upper), "forearm": _ref(forearm), "hand": PartRef(hand)}


def _ref(j: int | None) -> PartRef | None:
    return None if j is None else PartRef(j)


def _sides_by_geometry(
    sk: Skeleton, hips: int, legs: list[dict], arms: list[dict], trunk: list[int], unsided: list[str]
) -> tuple[list[dict], list[dict]]:
    """Order the two legs and/or arms whose names have no side (``unsided``: "feet",
    "hands") left first, by rest geometry.

    At rest the body faces where its toes point from its ankles; with Y up its left is
    ``up x forward`` (+X when it faces +Z).
    """
    pos = _rest_positions(sk)

    def at(ref: PartRef) -> np.ndarray:
        p = pos[ref.joint]
        return p if ref.end_site is None else p + sk.end_offsets[ref.end_site]

    forward = np.zeros(3)
    for leg in legs:
        d = at(leg["toes"]) - at(leg["foot"])
        d[1] = 0.0
        forward += d
    length = np.mean([np.linalg.norm(at(leg["toes"]) - at(leg["foot"])) for leg in legs])
    if not np.linalg.norm(forward) > 0.3 * length * len(legs):
        raise ValueError("the feet do not point forward at rest")
    left = np.cross([0.0, 1.0, 0.0], forward / np.linalg.norm(forward))

    def order(pair: list[dict], part: str, centre: np.ndarray) -> list[dict]:
        s = [float(np.dot(at(p[part]) - centre, left)) for p in pair]
        if not (s[0] * s[1] < 0):
            raise ValueError(f"the two {part.replace('_', ' ')}s are not on either side of the body")
        return pair if s[0] > 0 else pair[::-1]

    if "feet" in unsided:
        legs = order(legs, "upper_leg", pos[hips])
    if "hands" in unsided:
        arms = order(arms, "upper_arm", pos[trunk[-1]])
    return legs, arms


def _detect_by_topology(sk: Skeleton) -> dict[str, PartRef]:
    """Body parts of any humanoid rig whose head, feet and hands are named.

    Raises
    ------
    _Unresolved
        With the parts found and those missing.
    """
    words = [_classify(n) for n in sk.names]
    found: dict[str, PartRef] = {}
    missing: list[str] = []

    heads = _anchor_candidates(sk, words, "head", None, {"neck"})
    head = heads[0] if heads else None
    if head is None:
        missing.append("head (no joint named head)")
    else:
        found["head"] = PartRef(head)
    leg_kinds = {"lower_leg", "upper_leg"}
    arm_kinds = {"forearm", "upper_arm", "shoulder", "clavicle"}
    feet: list[int | None] = [(_anchor_candidates(sk, words, "foot", s, leg_kinds) or [None])[0] for s in SIDES]
    hands: list[int | None] = [(_anchor_candidates(sk, words, "hand", s, arm_kinds) or [None])[0] for s in SIDES]
    unsided = []
    if feet == [None, None]:
        pair = _anchor_candidates(sk, words, "foot", None, leg_kinds)
        if len(pair) == 2:
            feet = list(pair)
            unsided.append("feet")
    if hands == [None, None]:
        pair = _anchor_candidates(sk, words, "hand", None, arm_kinds)
        if len(pair) == 2:
            hands = list(pair)
            unsided.append("hands")
    for side, foot, hand in zip(SIDES, feet, hands):
        if foot is None:
            missing.append(f"{side}_foot (no {side} joint named foot or ankle)")
        if hand is None:
            missing.append(f"{side}_hand (no {side} joint named hand or wrist)")

    anchors = [j for j in (head, *feet) if j is not None]
    hips = _lca(sk, anchors) if head is not None and len(anchors) >= 2 else None
    if hips is None or hips in anchors:
        for side, foot, hand in zip(SIDES, feet, hands):
            for part, j in (("foot", foot), ("hand", hand)):
                if j is not None:
                    found[f"{side}_{part}"] = PartRef(j)
        raise _Unresolved(found, missing + ["hips (no joint above both the head and a foot)"])
    found["hips"] = PartRef(hips)
    trunk = _path_to(sk, hips, head) or [hips, head]
    if len(trunk) < 3:
        missing.append(f"spine (no joint between the hips {sk.names[hips]!r} and the head)")
    else:
        found["spine"] = PartRef(trunk[1])

    legs = [_leg(sk, words, foot, hips) if foot is not None else {} for foot in feet]
    arms = [_arm(sk, words, hand, set(trunk)) if hand is not None else {} for hand in hands]
    if unsided:
        complete = all(v is not None for limb in legs + arms for v in limb.values()) and all(legs) and all(arms)
        try:
            if not complete:
                raise ValueError("the limbs are incomplete")
            legs, arms = _sides_by_geometry(sk, hips, legs, arms, trunk, unsided)
        except ValueError as e:
            missing.append(f"sides (no left/right in the names of the {' and '.join(unsided)}, and {e})")
            legs, arms = [{}, {}], [{}, {}]
    for side, leg in zip(SIDES, legs):
        for part, ref in leg.items():
            if ref is not None:
                found[f"{side}_{part}"] = ref
            elif part == "toes":
                missing.append(f"{side}_toes (no toe joint and no end site below the foot)")
            else:
                missing.append(f"{side}_{part} (no joint for it between the hips and the foot)")
    for side, arm in zip(SIDES, arms):
        for part, ref in arm.items():
            if ref is not None:
                found[f"{side}_{part}"] = ref
            else:
                missing.append(f"{side}_{part} (no joint for it between the spine and the hand)")
    used = [r.joint for r in found.values() if r.end_site is None]
    if len(used) != len(set(used)):
        dup = sorted({sk.names[j] for j in used if used.count(j) > 1})
        missing.append(f"distinct joints (one joint found for two parts: {', '.join(dup)})")
    if missing:
        raise _Unresolved(found, missing)
    found.update(_optional_parts(sk, found, words))
    return found


def _family(sk: Skeleton) -> str:
    """The rig family a names+topology map reports, by its characteristic names."""
    names = {_strip_namespace(n) for n in sk.names}
    if any(ns.lower().startswith("mixamorig") for n in sk.names for ns in re.split(r"[:|]", n)[:-1]):
        return "mixamo"
    if any(n.startswith("CC_Base_") for n in names):
        return "cc-base"
    if {"pelvis", "thigh_l", "calf_l", "foot_l", "upperarm_l", "lowerarm_l", "hand_l"} <= names:
        return "unreal"
    if {"Pelvis", "L5", "L3", "T12", "T8", "RightUpperLeg", "RightLowerLeg", "RightUpperArm"} <= names:
        return "xsens"
    if {"Hips", "LeftThigh", "LeftShin", "LeftFoot", "LeftToe", "LeftArm", "LeftForeArm"} <= names:
        return "rokoko"
    return "generic"


def detect_joint_map(skeleton: Skeleton, source: str | None = None) -> JointMap:
    """The joint map of ``skeleton``, detected from its joint names and topology.

    The canonical names first (case-sensitive), then the exact-name schemes, then the
    names+topology detector (see the module docstring).

    Parameters
    ----------
    skeleton : Skeleton
    source : str, optional
        The file the skeleton came from, named in the error message.

    Raises
    ------
    JointMapError
        The parts cannot be decided; the message lists the parts found (with their
        joints), those missing and why, and how to write a joint-map file.
    """
    lookup = {_strip_namespace(n) for n in skeleton.names}
    canonical = dict(_CANONICAL)
    for side in SIDES:
        if canonical[f"{side}_toes"] not in lookup:
            canonical[f"{side}_toes"] = canonical[f"{side}_foot"] + "/end"
    required = [canonical[p].partition("/")[0] for p in PARTS]
    if all(n in lookup for n in required):
        return _resolve(skeleton, canonical, "canonical", strict_optional=False)
    reasons = []
    for scheme in _SCHEMES:
        names = scheme_names(scheme)
        absent = [n for n in names.values() if n.partition("/")[0] not in lookup]
        if absent:
            reasons.append(f"{scheme}: no {', '.join(sorted(set(absent))[:3])}")
            continue
        if scheme == "motionbuilder" and _family(skeleton) == "mixamo":
            scheme = "mixamo"
        return _resolve(skeleton, names, scheme)
    try:
        parts = _detect_by_topology(skeleton)
        jm = JointMap(_family(skeleton), {p: parts[p] for p in ALL_PARTS if p in parts}, skeleton)
        _check_chains(jm)
        return jm
    except _Unresolved as e:
        found, missing = e.found, e.missing
    except JointMapError as e:
        found, missing = {}, [str(e)]
    where = f"{source}: " if source else ""
    found_text = ", ".join(f"{p} = {_ref_name(skeleton, found[p])}" for p in ALL_PARTS if p in found) or "none"
    raise JointMapError(
        f"{where}cannot map the joints of this skeleton (root {skeleton.names[0]!r}, {skeleton.num_joints} joints) "
        f"to body parts. Found: {found_text}. Missing: {'; '.join(missing)}. "
        f"Known schemes: {'; '.join(reasons)}. To map it, {_RECIPE}"
    )


def load_joint_map(path: str | os.PathLike, skeleton: Skeleton) -> JointMap:
    """Read a part -> joint-name map from a JSON or TOML file and resolve it.

    Every part of :data:`PARTS` must be given; those of :data:`OPTIONAL_PARTS` may be,
    and the ones left out are found from the rig's topology.

    Raises
    ------
    JointMapError
        The file is unreadable, names an unknown part or an absent joint, or its
        parts do not descend along the body's chains.
    """
    source = os.fspath(path)
    try:
        with open(source, "rb") as f:
            raw = f.read()
        names = tomllib.loads(raw.decode()) if source.endswith(".toml") else json.loads(raw)
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise JointMapError(f"{source}: cannot read joint map: {e}") from None
    if not isinstance(names, dict) or not all(isinstance(v, str) for v in names.values()):
        raise JointMapError(f"{source}: a joint map is a table of part = \"joint name\"")
    unknown = sorted(set(names) - set(ALL_PARTS))
    if unknown:
        raise JointMapError(f"{source}: unknown body part {unknown[0]!r}; parts are {', '.join(ALL_PARTS)}")
    try:
        return _resolve(skeleton, names, "file")
    except JointMapError as e:
        raise JointMapError(f"{source}: {e}") from None
