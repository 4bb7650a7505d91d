import dataclasses
import importlib.util
import json

import numpy as np
import pytest

from gaitcast.errors import JointMapError
from gaitcast.models.motion.bvh import read_bvh
from gaitcast.models.motion.joint_map import (
    ALL_PARTS,
    OPTIONAL_PARTS,
    PARTS,
    PartRef,
    detect_joint_map,
    load_joint_map,
    scheme_names,
)
from gaitcast.models.motion.skeleton import Skeleton


@pytest.mark.parametrize(
    "name, scheme, lower_leg, toes",
    [
        ("bandai_run.bvh", "bandai-namco", "LowerLeg_R", "Toes_R"),
        ("cmu_daz_walk.bvh", "cmu-daz", "rShin", "rFoot"),
        ("cmu31_walk_crlf.bvh", "cmu-31", "RightKnee", "RightToe"),
        ("cmu_mobu_01_01.bvh", "motionbuilder", "RightLeg", "RightToeBase"),
    ],
)
def test_detects_each_capture_set(fixtures, name, scheme, lower_leg, toes):
    m = read_bvh(fixtures / name)
    jm = detect_joint_map(m.skeleton)
    assert jm.scheme == scheme
    assert set(PARTS) <= set(jm.parts) <= set(ALL_PARTS)
    assert m.skeleton.names[jm.joint("right_lower_leg")] == lower_leg
    assert m.skeleton.names[jm.joint("right_toes")] == toes
    assert 0.7 < jm.leg_length() < 1.0, "leg length (hip to ankle) should be human in metres"


def test_daz_toes_are_the_foot_end_site(fixtures):
    jm = detect_joint_map(read_bvh(fixtures / "cmu_daz_walk.bvh").skeleton)
    assert jm.parts["right_toes"].end_site is not None


def test_namespace_prefix_is_ignored(rest_motion):
    sk = rest_motion.skeleton
    prefixed = Skeleton(tuple("rig:" + n for n in sk.names), sk.parents, sk.offsets, sk.channels, sk.end_parents, sk.end_offsets)
    assert detect_joint_map(prefixed).scheme == "bandai-namco"


def test_unknown_skeleton_names_what_each_scheme_lacked(rest_motion):
    sk = rest_motion.skeleton
    renamed = Skeleton(tuple(f"j{i}" for i in range(sk.num_joints)), sk.parents, sk.offsets, sk.channels)
    with pytest.raises(JointMapError) as info:
        detect_joint_map(renamed)
    message = str(info.value)
    assert "bandai-namco: no" in message and "cmu-daz: no" in message and "pass a joint map file" in message


def test_map_file_override(tmp_path, rest_motion):
    names = scheme_names("bandai-namco")
    path = tmp_path / "map.json"
    path.write_text(json.dumps(names))
    assert load_joint_map(path, rest_motion.skeleton).scheme == "file"
    toml = tmp_path / "map.toml"
    toml.write_text("\n".join(f'{k} = "{v}"' for k, v in names.items()))
    assert load_joint_map(toml, rest_motion.skeleton).joint("right_foot") == rest_motion.skeleton.index("Foot_R")


def test_map_file_errors(tmp_path, rest_motion):
    names = scheme_names("bandai-namco")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(dict(names, right_knee="x")))
    with pytest.raises(JointMapError, match="unknown body part 'right_knee'"):
        load_joint_map(bad, rest_motion.skeleton)
    swapped = dict(names, right_foot="LowerLeg_R", right_lower_leg="Foot_R")
    bad.write_text(json.dumps(swapped))
    with pytest.raises(JointMapError, match=r"bad.json: .*is not below"):
        load_joint_map(bad, rest_motion.skeleton)
    bad.write_text("{not json")
    with pytest.raises(JointMapError, match="cannot read joint map"):
        load_joint_map(bad, rest_motion.skeleton)


# --- optional parts, other rigs, the names+topology detector ---------------------------


def names_of(jm) -> dict[str, str]:
    """Part -> joint name ("JOINT/end" for an end site)."""
    return jm.describe()


def renamed(sk: Skeleton, names) -> Skeleton:
    return dataclasses.replace(sk, names=tuple(names))


@pytest.mark.parametrize(
    "name, chest, neck, left, right",
    [
        ("bandai_run.bvh", "Chest", "Neck", "Shoulder_L", "Shoulder_R"),
        ("cmu_daz_walk.bvh", "chest", "neck", "lCollar", "rCollar"),
        ("cmu31_walk_crlf.bvh", "Chest2", "lowerneck", "LeftCollar", "RightCollar"),
        ("cmu_mobu_01_01.bvh", "Spine1", "Neck", "LeftShoulder", "RightShoulder"),
    ],
)
def test_known_schemes_keep_their_parts_and_gain_the_optional_ones(fixtures, name, chest, neck, left, right):
    jm = detect_joint_map(read_bvh(fixtures / name).skeleton)
    got = names_of(jm)
    assert {p: got[p] for p in PARTS} == scheme_names(jm.scheme), "the required parts must not change"
    assert {p: got[p] for p in OPTIONAL_PARTS} == {"chest": chest, "neck": neck, "left_shoulder": left, "right_shoulder": right}
    assert all(jm.has(p) for p in ALL_PARTS)


def _rig(side: str, names: dict[str, str]) -> dict[str, str]:
    return {f"{side}_{k}": v for k, v in names.items()}


RIGS = {
    "mixamo_walk.bvh": ("mixamo", {
        "hips": "mixamorig:Hips", "spine": "mixamorig:Spine", "chest": "mixamorig:Spine2", "neck": "mixamorig:Neck",
        "head": "mixamorig:Head",
        **{f"{s}_{p}": f"mixamorig:{S}{n}" for s, S in (("left", "Left"), ("right", "Right")) for p, n in (
            ("upper_leg", "UpLeg"), ("lower_leg", "Leg"), ("foot", "Foot"), ("toes", "ToeBase"),
            ("shoulder", "Shoulder"), ("upper_arm", "Arm"), ("forearm", "ForeArm"), ("hand", "Hand"))},
    }),
    "ccbase_walk.bvh": ("cc-base", {
        "hips": "CC_Base_Hip", "spine": "CC_Base_Waist", "chest": "CC_Base_Spine02", "neck": "CC_Base_NeckTwist01",
        "head": "CC_Base_Head",
        **{f"{s}_{p}": f"CC_Base_{S}_{n}" for s, S in (("left", "L"), ("right", "R")) for p, n in (
            ("upper_leg", "Thigh"), ("lower_leg", "Calf"), ("foot", "Foot"), ("toes", "ToeBase"),
            ("shoulder", "Clavicle"), ("upper_arm", "Upperarm"), ("forearm", "Forearm"), ("hand", "Hand"))},
    }),
    "unreal_walk.bvh": ("unreal", {
        "hips": "pelvis", "spine": "spine_01", "chest": "spine_03", "neck": "neck_01", "head": "head",
        **{f"{s}_{p}": f"{n}_{s[0]}" for s in ("left", "right") for p, n in (
            ("upper_leg", "thigh"), ("lower_leg", "calf"), ("foot", "foot"), ("toes", "ball"),
            ("shoulder", "clavicle"), ("upper_arm", "upperarm"), ("forearm", "lowerarm"), ("hand", "hand"))},
    }),
    "rokoko_walk.bvh": ("rokoko", {
        "hips": "Hips", "spine": "Spine1", "chest": "Spine4", "neck": "Neck", "head": "Head",
        **{f"{s}_{p}": f"{S}{n}" for s, S in (("left", "Left"), ("right", "Right")) for p, n in (
            ("upper_leg", "Thigh"), ("lower_leg", "Shin"), ("foot", "Foot"), ("toes", "Toe"),
            ("shoulder", "Shoulder"), ("upper_arm", "Arm"), ("forearm", "ForeArm"), ("hand", "Hand"))},
    }),
    "xsens_walk.bvh": ("xsens", {
        "hips": "Pelvis", "spine": "L5", "chest": "T8", "neck": "Neck", "head": "Head",
        **{f"{s}_{p}": f"{S}{n}" for s, S in (("left", "Left"), ("right", "Right")) for p, n in (
            ("upper_leg", "UpperLeg"), ("lower_leg", "LowerLeg"), ("foot", "Foot"), ("toes", "Toe"),
            ("shoulder", "Shoulder"), ("upper_arm", "UpperArm"), ("forearm", "ForeArm"), ("hand", "Hand"))},
    }),
    "canonical_walk.bvh": ("canonical", scheme_names("canonical")),
}


@pytest.mark.parametrize("name", sorted(RIGS))
def test_each_rig_fixture_maps_every_part(fixtures, name):
    scheme, expected = RIGS[name]
    m = read_bvh(fixtures / "rigs" / name)
    jm = detect_joint_map(m.skeleton, m.source)
    assert jm.scheme == scheme
    assert names_of(jm) == expected
    assert 0.7 < jm.leg_length() < 1.0, "units or legs wrong"
    _, pos = m.forward_kinematics()
    assert 1.4 < pos[..., 1].max() < 2.0, "the body should be human-sized in metres"


def test_rig_fixtures_carry_the_same_motion(fixtures):
    """Renamed and extended, not altered: the right ankle moves the same in every rig."""
    tracks = []
    for name in sorted(RIGS):
        m = read_bvh(fixtures / "rigs" / name)
        rot, pos = m.forward_kinematics()
        tracks.append(detect_joint_map(m.skeleton).positions(rot, pos, "right_foot"))
    for t in tracks[1:]:
        np.testing.assert_allclose(t, tracks[0], atol=1e-4)


def test_canonical_table_matches_the_canonical_module():
    canonical = pytest.importorskip("gaitcast.models.motion.canonical")
    assert scheme_names("canonical") == canonical.CANONICAL_PARTS


def test_canonical_names_are_matched_case_sensitively_and_first(fixtures):
    sk = read_bvh(fixtures / "rigs" / "canonical_walk.bvh").skeleton
    assert detect_joint_map(sk).scheme == "canonical"
    # The same rig spelled with capitals is no longer canonical, but still maps.
    capital = renamed(sk, [n[0].upper() + n[1:] for n in sk.names])
    jm = detect_joint_map(capital)
    assert jm.scheme == "generic" and names_of(jm)["left_forearm"] == "LeftLowerArm" and names_of(jm)["hips"] == "Hips"
    # Without the toes (VRM's toes are optional) the foot's end site stands in.
    drop = [sk.index("leftToes"), sk.index("rightToes")]
    keep = [j for j in range(sk.num_joints) if j not in drop]
    remap = {old: new for new, old in enumerate(keep)}
    no_toes = Skeleton(
        tuple(sk.names[j] for j in keep), np.array([remap.get(int(sk.parents[j]), -1) for j in keep]),
        sk.offsets[keep], tuple(sk.channels[j] for j in keep),
        end_parents=np.array([remap[int(sk.parents[p])] if p in drop else remap[int(p)] for p in sk.end_parents]),
        end_offsets=sk.end_offsets,
    )
    jm = detect_joint_map(no_toes)
    assert jm.scheme == "canonical" and names_of(jm)["left_toes"] == "leftFoot/end"


@pytest.mark.parametrize("name", ["ccbase_walk.bvh", "unreal_walk.bvh"])
def test_twist_share_and_ik_bones_are_never_chosen(fixtures, name):
    jm = detect_joint_map(read_bvh(fixtures / "rigs" / name).skeleton)
    for part, joint in names_of(jm).items():
        if part == "neck":
            continue  # CC's neck bone is called NeckTwist01: the only joint the neck has
        assert not any(w in joint.lower() for w in ("twist", "share", "ik_", "index", "thumb")), (part, joint)


def _simple(names: dict[str, str], sk: Skeleton) -> Skeleton:
    """The conftest rig (Bandai names) renamed by ``names`` (old -> new)."""
    return renamed(sk, [names.get(n, n) for n in sk.names])


def _insert(sk: Skeleton, name: str, parent: str, before: str | None = None, offset=(0.0, 0.0, 0.0), *, split: float = 0.5) -> Skeleton:
    """Add joint ``name`` under ``parent``; with ``before`` it goes between ``parent`` and
    that child (taking ``split`` of the child's offset), else it is a leaf."""
    names = list(sk.names)
    p = names.index(parent)
    offsets = sk.offsets.copy()
    parents = sk.parents.copy()
    if before is not None:
        c = names.index(before)
        offset = offsets[c] * split
        offsets[c] = offsets[c] * (1 - split)
    # Append, then reorder so parents precede children.
    names.append(name)
    parents = np.append(parents, p)
    offsets = np.vstack([offsets, offset])
    if before is not None:
        parents[names.index(before)] = len(names) - 1
    order: list[int] = []

    def visit(j: int) -> None:
        order.append(j)
        for k in [int(x) for x in np.flatnonzero(parents == j)]:
            visit(k)

    visit(0)
    new = {old: i for i, old in enumerate(order)}
    return Skeleton(
        tuple(names[j] for j in order), np.array([new[int(parents[j])] if parents[j] >= 0 else -1 for j in order]),
        offsets[order], tuple(("Zrotation", "Xrotation", "Yrotation") for _ in order),
        end_parents=np.array([new[int(e)] for e in sk.end_parents], dtype=np.int64), end_offsets=sk.end_offsets,
    )


UE_NAMES = {"Hips": "pelvis", "Spine": "spine_01", "Head": "head",
            **{f"{a}_{S}": f"{b}_{S.lower()}" for S in "LR" for a, b in (
                ("UpperLeg", "thigh"), ("LowerLeg", "calf"), ("Foot", "foot"), ("Toes", "ball"),
                ("UpperArm", "upperarm"), ("LowerArm", "lowerarm"), ("Hand", "hand"))}}


def test_a_twist_bone_in_series_or_listed_first_is_skipped(rest_motion):
    sk = _simple(UE_NAMES, rest_motion.skeleton)
    sk = _insert(sk, "thigh_twist_01_l", "thigh_l", before="calf_l")  # in series: calf hangs from it
    sk = _insert(sk, "upperarm_twist_01_r", "upperarm_r", offset=(-0.1, 0.0, 0.0))  # a leaf before the forearm
    sk = _insert(sk, "CalfRoll_R", "calf_r", before="foot_r")
    jm = detect_joint_map(sk)
    got = names_of(jm)
    assert jm.scheme == "unreal"
    assert got["left_upper_leg"] == "thigh_l" and got["left_lower_leg"] == "calf_l"
    assert got["right_lower_leg"] == "calf_r" and got["right_foot"] == "foot_r"
    assert got["right_upper_arm"] == "upperarm_r" and got["right_forearm"] == "lowerarm_r"


def test_two_candidates_the_one_on_the_main_chain_wins(rest_motion):
    sk = _simple(UE_NAMES, rest_motion.skeleton)
    # A prop called like a foot, hanging from the spine, and a second head-named joint below the head.
    sk = _insert(sk, "foot_l_prop", "spine_01", offset=(0.3, 0.0, 0.3))
    sk = _insert(sk, "head_top", "head", offset=(0.0, 0.1, 0.0))
    got = names_of(detect_joint_map(sk))
    assert got["left_foot"] == "foot_l" and got["head"] == "head" and got["hips"] == "pelvis"


@pytest.mark.parametrize(
    "style",
    [
        lambda part, s: f"{part}.{s}",  # Blender
        lambda part, s: f"{s}_{part}",  # CC without the prefix
        lambda part, s: f"{s.lower()}{part}",  # DAZ
        lambda part, s: f"Bip01 {s} {part}",  # 3ds Max biped
        lambda part, s: f"rig|{'Left' if s == 'L' else 'Right'}_{part}",  # a '|' namespace, words
    ],
)
def test_side_marker_styles(rest_motion, style):
    words = {"UpperLeg": "Thigh", "LowerLeg": "Calf", "Foot": "Foot", "Toes": "Toe",
             "UpperArm": "UpperArm", "LowerArm": "ForeArm", "Hand": "Hand"}
    table = {f"{a}_{s}": style(b, s) for s in "LR" for a, b in words.items()}
    jm = detect_joint_map(_simple(table, rest_motion.skeleton))
    got = names_of(jm)
    assert got["left_lower_leg"] == style("Calf", "L") and got["right_hand"] == style("Hand", "R")
    assert got["left_toes"] == style("Toe", "L") and got["hips"] == "Hips"


def test_a_rig_whose_arms_hang_from_the_spine_has_no_chest_or_clavicles(rest_motion):
    jm = detect_joint_map(rest_motion.skeleton)
    assert set(jm.parts) == set(PARTS)
    assert not jm.has("chest") and not jm.has("neck") and not jm.has("left_shoulder") and jm.has("left_foot")


def _sideless(sk: Skeleton) -> Skeleton:
    """Side markers removed: the first limb of each pair gets 1, the second 2."""
    out = []
    for n in sk.names:
        base, _, side = n.partition("_")
        out.append(base + ("1" if side == "L" else "2" if side == "R" else ""))
    return renamed(sk, out)


def test_a_rig_without_side_markers_resolves_by_rest_geometry(rest_motion):
    sk = _sideless(rest_motion.skeleton)  # UpperLeg1 is the left leg (+X, facing +Z)
    got = names_of(detect_joint_map(sk))
    assert got["left_foot"] == "Foot1" and got["right_foot"] == "Foot2"
    assert got["left_hand"] == "Hand1" and got["right_upper_arm"] == "UpperArm2"
    # Turned to face -Z (toes point -Z, the "1" limbs at -X): they are still its left.
    turned = dataclasses.replace(sk, offsets=sk.offsets * [-1, 1, -1], end_offsets=sk.end_offsets * [-1, 1, -1])
    got = names_of(detect_joint_map(turned))
    assert got["left_foot"] == "Foot1" and got["left_hand"] == "Hand1" and got["right_toes"] == "Toes2"
    # Mirrored (the "1" limbs at -X, still facing +Z): now they are on the right.
    mirrored = dataclasses.replace(sk, offsets=sk.offsets * [-1, 1, 1], end_offsets=sk.end_offsets * [-1, 1, 1])
    got = names_of(detect_joint_map(mirrored))
    assert got["left_foot"] == "Foot2" and got["left_hand"] == "Hand2" and got["right_toes"] == "Toes1"


def test_without_side_markers_and_without_a_facing_it_says_so(rest_motion):
    sk = _sideless(rest_motion.skeleton)
    flat_feet = sk.offsets.copy()
    for toe in ("Toes1", "Toes2"):
        flat_feet[sk.index(toe)] = (0.0, -0.06, 0.0)  # toes straight below the ankle: no forward
    with pytest.raises(JointMapError, match=r"sides \(no left/right in the names.*do not point forward"):
        detect_joint_map(dataclasses.replace(sk, offsets=flat_feet))


def test_a_rig_missing_a_foot_gives_one_clear_error(fixtures):
    sk = read_bvh(fixtures / "rigs" / "unreal_walk.bvh").skeleton
    broken = renamed(sk, ["segment_17" if n == "foot_l" else n for n in sk.names])
    with pytest.raises(JointMapError) as info:
        detect_joint_map(broken, "unreal_broken.bvh")
    message = str(info.value)
    assert message.startswith("unreal_broken.bvh: cannot map the joints")
    assert "Found: hips = pelvis, spine = spine_01, head = head" in message and "right_foot = foot_r" in message
    assert "Missing: left_foot (no left joint named foot or ankle)" in message
    assert "--joint-map FILE" in message and '"right_lower_leg": "RightKnee"' in message and "rFoot/end" in message
    assert "optional: chest, neck, left_shoulder, right_shoulder" in message


def test_no_toe_joint_and_no_end_site_is_an_error(rest_motion):
    sk = rest_motion.skeleton
    keep = [j for j in range(sk.num_joints) if sk.names[j] not in ("Toes_L", "Toes_R")]
    remap = {old: new for new, old in enumerate(keep)}
    ends = [i for i, p in enumerate(sk.end_parents) if int(p) in remap]
    no_toes = Skeleton(
        tuple(sk.names[j] for j in keep), np.array([remap.get(int(sk.parents[j]), -1) for j in keep]),
        sk.offsets[keep], tuple(sk.channels[j] for j in keep),
        end_parents=np.array([remap[int(sk.end_parents[i])] for i in ends]), end_offsets=sk.end_offsets[ends],
    )
    generic = _simple({"Hips": "Pelvis"}, no_toes)  # not Bandai any more: the detector's path
    with pytest.raises(JointMapError, match=r"left_toes \(no toe joint and no end site below the foot\)"):
        detect_joint_map(generic)
    with_site = dataclasses.replace(generic, end_parents=np.append(generic.end_parents, generic.index("Foot_L")),
                                    end_offsets=np.vstack([generic.end_offsets, [0, 0, 0.1]]))
    with pytest.raises(JointMapError, match="right_toes") as info:
        detect_joint_map(with_site)
    assert "left_toes = Foot_L/end" in str(info.value)


def test_map_file_with_optional_parts(tmp_path, fixtures):
    sk = read_bvh(fixtures / "cmu_daz_walk.bvh").skeleton
    names = scheme_names("cmu-daz")
    path = tmp_path / "map.json"
    path.write_text(json.dumps(names))
    jm = load_joint_map(path, sk)
    assert jm.scheme == "file" and names_of(jm)["chest"] == "chest" and names_of(jm)["left_shoulder"] == "lCollar"
    path.write_text(json.dumps(dict(names, chest="abdomen", neck="neck")))
    with pytest.raises(JointMapError, match=r"chest \(abdomen\) is not below spine \(abdomen\)"):
        load_joint_map(path, sk)
    path.write_text(json.dumps(dict(names, left_shoulder="lBicep")))
    with pytest.raises(JointMapError, match="left_shoulder -> 'lBicep'"):
        load_joint_map(path, sk)
    path.write_text(json.dumps(dict(names, chest="head")))
    with pytest.raises(JointMapError, match="is not below"):
        load_joint_map(path, sk)


def test_detected_map_round_trips_through_a_map_file(tmp_path, fixtures):
    sk = read_bvh(fixtures / "rigs" / "ccbase_walk.bvh").skeleton
    jm = detect_joint_map(sk)
    path = tmp_path / "cc.toml"
    path.write_text("\n".join(f'{k} = "{v}"' for k, v in jm.describe().items()))
    assert load_joint_map(path, sk).parts == jm.parts


def _make_rigs(project_root):
    spec = importlib.util.spec_from_file_location("make_rigs", project_root / "tests" / "fixtures" / "rigs" / "make_rigs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.data
def test_rigs_built_from_other_real_walks_map(data_dir, project_root):
    """The rig builders applied to three more CMU walks (other people): exact motion, right parts."""
    folder = data_dir / "cmu-locomotion" / "locomotion"
    if not folder.is_dir():
        pytest.skip(reason=f"{folder} not found (set GAITCAST_DATA)")
    make = _make_rigs(project_root)
    for clip in ("07/07_01.bvh", "45/45_01.bvh", "02/02_01.bvh"):
        src = read_bvh(folder / clip)
        assert detect_joint_map(src.skeleton).scheme == "cmu-daz"
        for name, build in make.RIGS.items():
            rig = build(src)
            motion = rig.motion(frames=min(48, src.num_frames))
            assert make.check_exact(rig, motion) < 1e-9
            scheme, expected = RIGS[f"{name}.bvh"]
            jm = detect_joint_map(motion.skeleton)
            assert (jm.scheme, names_of(jm)) == (scheme, expected), (clip, name)


@pytest.mark.data
def test_the_detector_agrees_with_the_known_schemes_on_real_data(data_dir):
    """Without its table (names behind a namespace the tables do not know), each CMU
    skeleton maps to the same joints by names and topology (MotionBuilder's ``spine`` aside:
    its table says Spine, the first joint above the hips is LowerBack)."""
    from gaitcast.models.motion.joint_map import _detect_by_topology

    clips = [data_dir / "cmu" / "pfnn-60hz" / "07_01_60fps.bvh", data_dir / "cmu" / "bvh11-120hz" / "131_01.bvh",
             data_dir / "cmu" / "fairmotion-120hz" / "01_01.bvh"]
    for path in clips:
        if not path.is_file():
            pytest.skip(reason=f"{path} not found (set GAITCAST_DATA)")
        sk = read_bvh(path).skeleton
        jm = detect_joint_map(sk)
        parts = _detect_by_topology(sk)
        got = {p: PartRef(r.joint, r.end_site) for p, r in parts.items()}
        if jm.scheme == "motionbuilder":
            assert sk.names[got.pop("spine").joint] == "LowerBack"
            assert sk.names[jm.joint("spine")] == "Spine"
            assert got == {p: r for p, r in jm.parts.items() if p != "spine"}
        else:
            assert got == jm.parts, path
