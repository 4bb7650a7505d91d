"""Any rig -> the canonical humanoid (:mod:`gaitcast.models.motion.canonical`).

Each canonical joint is *anchored* on the source: the source joint its body part
maps to (:mod:`gaitcast.models.motion.joint_map`), that joint's end site (a rig without
toe joints), or, for an optional part the rig lacks (chest, neck, clavicles), a
point on the line between its neighbours. The retarget then makes the canonical
body go through the anchors:

1. **Rest alignment.** A constant rotation ``Q_j`` per canonical joint takes its
   frame to its source joint's frame. It is found from the take, not from the
   rig's rest pose (which need not be a T-pose: Bandai's lies along X): the
   children's positions seen from the source joint, averaged over the take, give
   the rest geometry; ``Q_j`` turns the canonical rest direction of the joint's
   bone onto the source's bone.
2. **Bone directions matched.** Per frame, the canonical joint's global rotation
   starts as the source joint's times ``Q_j``, which keeps the twist about the
   bone the source has, then swings by the smallest rotation that points its bone
   at the child's anchor, with its constant twist chosen so that on average it
   does not twist against its parent (exact for a hinge such as the knee). A
   joint with several children (the hips, the chest) keeps its source joint's
   rotation; its frame is up the spine and left across the hips or clavicles.
   Leaves (head, hands, toes) keep the source's rotation, on average level with
   their parent.
3. **The subject's proportions.** The canonical bone lengths, and the rest
   geometry of the hips and the chest, are measured on the source, so forward
   kinematics of the result reproduces the source's joint positions: exactly
   where the source's chain between two anchors is rigid (the Bandai and CMU
   locomotion rigs), within a centimetre or two where the rig has joints the
   canonical body folds and that move (the 31-joint CMU rig's two-joint neck).

Retargeting a take that this module made onto the canonical body gives it back
unchanged. A hand-made rig with canonical names but another rest pose (a tilted
spine, bent legs) is retargeted like any other rig.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from gaitcast.errors import DataError
from gaitcast.models import quat
from gaitcast.models.motion import canonical
from gaitcast.models.motion.bvh import read_bvh
from gaitcast.models.motion.corpora import frame_time_of
from gaitcast.models.motion.joint_map import JointMap, detect_joint_map, load_joint_map
from gaitcast.models.motion.skeleton import Motion

_SPINE_CHAIN = ("spine", "chest", "neck", "head")
_Terms = tuple[tuple[float, int, tuple[float, float, float]], ...]
"""An anchor: a weighted sum of points fixed in source joints, (weight, joint, local offset)."""


@dataclass(frozen=True)
class Retargeted:
    """A take on the canonical body.

    Attributes
    ----------
    motion : Motion
        The canonical motion, in the subject's proportions.
    scheme : str
        The source rig's joint-map scheme.
    source_joints : dict of str to str
        Canonical joint -> where it was anchored on the source (a joint name,
        ``"name/end"``, or ``"between A and B"`` for an interpolated joint).
    leg_length : float
        The subject's hip-to-ankle length, metres.
    """

    motion: Motion
    scheme: str
    source_joints: dict
    leg_length: float


def _anchors(jm: JointMap) -> tuple[list[_Terms], list[int], dict]:
    """Per canonical joint: its anchor terms, the source joint whose rotation it
    starts from, and a description of where it sits on the source."""
    sk = jm.skeleton
    terms: dict[str, _Terms] = {}
    described: dict[str, str] = {}
    for name, part in canonical.PART_OF.items():
        if part in jm.parts:
            ref = jm.parts[part]
            offset = tuple(sk.end_offsets[ref.end_site]) if ref.end_site is not None else (0.0, 0.0, 0.0)
            terms[name] = ((1.0, ref.joint, offset),)
            described[name] = sk.names[ref.joint] + ("/end" if ref.end_site is not None else "")

    def between(a: _Terms, b: _Terms, f: float) -> _Terms:
        return tuple((w * (1.0 - f), j, o) for w, j, o in a) + tuple((w * f, j, o) for w, j, o in b)

    present = [i for i, n in enumerate(_SPINE_CHAIN) if n in terms]
    for i, name in enumerate(_SPINE_CHAIN):
        if name not in terms:  # spine and head are required: a missing one lies between two present ones
            lo, hi = max(p for p in present if p < i), min(p for p in present if p > i)
            terms[name] = between(terms[_SPINE_CHAIN[lo]], terms[_SPINE_CHAIN[hi]], (i - lo) / (hi - lo))
            described[name] = f"between {described[_SPINE_CHAIN[lo]]} and {described[_SPINE_CHAIN[hi]]}"
    for side in canonical.SIDES:
        name = f"{side}Shoulder"
        if name not in terms:
            terms[name] = between(terms["chest"], terms[f"{side}UpperArm"], 0.5)
            described[name] = f"between {described['chest']} and {described[f'{side}UpperArm']}"
    rot_source: list[int] = []
    for j, name in enumerate(canonical.JOINTS):
        part = canonical.PART_OF[name]
        rot_source.append(jm.parts[part].joint if part in jm.parts else rot_source[canonical.PARENTS[j]])
    return [terms[n] for n in canonical.JOINTS], rot_source, described


def _positions(terms: _Terms, rot_g: np.ndarray, pos_g: np.ndarray) -> np.ndarray:
    """An anchor's world positions (F, 3) from the source's forward kinematics."""
    out = np.zeros((rot_g.shape[0], 3))
    for w, j, offset in terms:
        p = pos_g[:, j] if not any(offset) else pos_g[:, j] + quat.rotate(rot_g[:, j], np.asarray(offset))
        out += w * p
    return out


def _frame(up: np.ndarray, left: np.ndarray, what: str, source: str) -> np.ndarray:
    """The rotation (4,) whose +Y is ``up`` and whose +X is ``left`` made orthogonal to it."""
    if np.linalg.norm(up) < 1e-9:
        raise DataError(f"{source}: the {what}'s spine joints coincide with it: cannot tell its up")
    y = up / np.linalg.norm(up)
    x = left - np.dot(left, y) * y
    if np.linalg.norm(x) < 1e-3 * np.linalg.norm(left) or np.linalg.norm(left) < 1e-9:
        raise DataError(f"{source}: the {what}'s left and right children lie on its up axis: cannot tell its front")
    x /= np.linalg.norm(x)
    return quat.from_matrix(np.stack((x, y, np.cross(x, y)), axis=-1))


def retarget(motion: Motion, joint_map: JointMap | None = None) -> Retargeted:
    """``motion`` on the canonical humanoid, in its subject's proportions (see the module docstring).

    Parameters
    ----------
    motion : Motion
        A take on any rig the joint map can map, Y-up.
    joint_map : JointMap, optional
        Detected from the skeleton when omitted.

    Raises
    ------
    JointMapError
        The rig's body parts cannot be found.
    DataError
        The hips or the chest have no left-right axis.
    """
    jm = joint_map or detect_joint_map(motion.skeleton, motion.source)
    terms, rot_source, described = _anchors(jm)
    rot_g, pos_g = motion.forward_kinematics()
    at = np.stack([_positions(t, rot_g, pos_g) for t in terms], axis=1)  # (F, 21, 3) anchors, world
    n, frames = len(canonical.JOINTS), motion.num_frames
    kids = [canonical.children(j) for j in range(n)]
    src = rot_g[:, rot_source]  # (F, 21, 4) the source rotation each canonical joint starts from
    # Each child anchor as seen from its parent's source joint, averaged over the take
    # (constant where the source chain between them is rigid): the rest geometry,
    # without trusting the rig's rest pose (Bandai's lies along X).
    def seen_from(j: int, k: int) -> np.ndarray:
        return quat.rotate(quat.conjugate(src[:, j]), at[:, k] - at[:, j]).mean(axis=0)

    seen = np.zeros((n, 3))
    for j in range(1, n):
        seen[j] = seen_from(canonical.PARENTS[j], j)
    align = np.empty((n, 4))  # Q_j: canonical joint frame -> its source joint's frame
    offsets = np.zeros((n, 3))
    glob = np.empty((frames, n, 4))
    for j in range(n):
        name, p = canonical.JOINTS[j], canonical.PARENTS[j]
        if p >= 0:
            offsets[j] = quat.rotate(quat.conjugate(align[p]), seen[j])
        if len(kids[j]) > 1:  # the hips, the chest: +Y up the spine, +X from the right child to the left
            # Each axis from the nearest joints at least 3 cm away: CMU's 31-joint rig
            # puts its lower back on the hips and its clavicles on the chest.
            chain = _SPINE_CHAIN[_SPINE_CHAIN.index("spine" if j == 0 else "neck"):]
            limbs = ("UpperLeg", "LowerLeg") if j == 0 else ("Shoulder", "UpperArm", "LowerArm")
            up = next((u for u in chain if np.linalg.norm(seen_from(j, canonical.JOINTS.index(u))) > 0.03), chain[-1])
            side = next((b for b in limbs if np.linalg.norm(seen_from(j, canonical.JOINTS.index("left" + b)) - seen_from(j, canonical.JOINTS.index("right" + b))) > 0.03), limbs[-1])
            keys = [canonical.JOINTS.index(k) for k in (up, "left" + side, "right" + side)]
            vectors = [seen_from(j, k) for k in keys]
            align[j] = _frame(vectors[0], vectors[1] - vectors[2], name, motion.source)
            glob[:, j] = quat.multiply(src[:, j], align[j])
            continue
        parent_g = glob[:, p]
        if not kids[j]:  # a leaf: on average where its parent's frame is
            align[j] = quat.mean(quat.multiply(quat.conjugate(src[:, j]), parent_g))
            glob[:, j] = quat.multiply(src[:, j], align[j])
            continue
        c = kids[j][0]
        d = canonical.REST_DIRECTION[canonical.JOINTS[c]]
        bone = at[:, c] - at[:, j]
        # The twist about the bone is the source's; its constant part is chosen so
        # that on average the joint does not twist against its parent (exact for a
        # hinge such as the knee), then the canonical bone is put on the source's.
        untwisted = quat.multiply(quat.between(quat.rotate(parent_g, d), bone), parent_g)
        q = quat.mean(quat.multiply(quat.conjugate(src[:, j]), untwisted))
        align[j] = quat.multiply(quat.between(quat.rotate(q, d), seen[c]), q)
        start = quat.multiply(src[:, j], align[j])
        glob[:, j] = quat.multiply(quat.between(quat.rotate(start, d), bone), start)
    # A single child's offset is along its rest direction with the source's length.
    for j in range(1, n):
        if len(kids[canonical.PARENTS[j]]) == 1:
            offsets[j] = canonical.REST_DIRECTION[canonical.JOINTS[j]] * np.linalg.norm(seen[j])
    offsets[0] = (0.0, float(np.median(at[:, 0, 1])), 0.0)  # the rest pose stands over the origin
    local = np.empty_like(glob)
    local[:, 0] = glob[:, 0]
    local[:, 1:] = quat.multiply(quat.conjugate(glob[:, canonical.PARENTS[1:]]), glob[:, 1:])
    translations = np.repeat(offsets[None], frames, axis=0)
    translations[:, 0] = at[:, 0]
    leg = canonical.leg_length_of(offsets)
    out = Motion(canonical.skeleton(offsets, leg), quat.normalize(quat.canonical(local)), translations, motion.frame_time, motion.source)
    return Retargeted(out, jm.scheme, described, leg)


def load_take(path: str | os.PathLike, *, frame_time: float | None = None, units: str | float = "auto", joint_map: str | None = None) -> Retargeted:
    """Read a BVH take on any rig and retarget it onto the canonical body.

    Parameters
    ----------
    path : path
    frame_time : float, optional
        Seconds per frame, overriding the header (and the known wrong headers of
        :data:`gaitcast.models.motion.corpora.FRAME_TIMES`).
    units : str or float
        As :func:`gaitcast.models.motion.bvh.read_bvh`.
    joint_map : path, optional
        A joint-map file (JSON or TOML) instead of detection.
    """
    motion = read_bvh(path, frame_time=frame_time or frame_time_of(os.fspath(path)), units=units)
    jm = load_joint_map(joint_map, motion.skeleton) if joint_map else detect_joint_map(motion.skeleton, motion.source)
    return retarget(motion, jm)
