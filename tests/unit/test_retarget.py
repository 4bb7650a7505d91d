"""Retargeting any rig onto the canonical body (models/motion/retarget.py, models/motion/canonical.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gaitcast.models import quat
from gaitcast.models.motion import canonical
from gaitcast.models.motion.bvh import read_bvh
from gaitcast.models.motion.joint_map import detect_joint_map
from gaitcast.models.motion.retarget import load_take, retarget
from gaitcast.models.motion.samples import resolve_bvh

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"

# Canonical joint -> the joint-map part it must land on, for the acceptance joints.
CHECKED = ("hips", "leftUpperLeg", "rightUpperLeg", "leftLowerLeg", "rightLowerLeg", "leftFoot", "rightFoot",
           "leftUpperArm", "rightUpperArm", "leftLowerArm", "rightLowerArm", "leftHand", "rightHand", "head")


def _position_errors(path: str, **kwargs) -> dict[str, float]:
    """Per checked joint, the largest distance (m) between the retargeted body and the source."""
    motion = read_bvh(path, **kwargs)
    jm = detect_joint_map(motion.skeleton, path)
    body = retarget(motion, jm)
    _, got = body.motion.forward_kinematics()
    rot, pos = motion.forward_kinematics()
    return {n: float(np.linalg.norm(got[:, canonical.JOINTS.index(n)] - jm.positions(rot, pos, canonical.PART_OF[n]), axis=1).max()) for n in CHECKED}


@pytest.mark.parametrize("path", [resolve_bvh("sample:walk"), str(FIXTURES / "bandai_run.bvh"), str(FIXTURES / "cmu_daz_walk.bvh")])
def test_retargeted_joints_are_where_the_source_has_them(path):
    # Bandai (a rest pose lying along X) and the CMU DAZ rig: within 1 cm, in the subject's proportions.
    errors = _position_errors(path, frame_time=1 / 60 if "cmu_daz" in path else None)
    assert max(errors.values()) < 0.01, errors


def test_the_canonical_body_retargets_onto_itself_unchanged():
    first = load_take(resolve_bvh("sample:walk")).motion
    again = retarget(first, canonical.joint_map(first.skeleton)).motion
    dot = np.abs(np.sum(first.rotations * again.rotations, axis=-1))
    assert np.all(dot > 1 - 1e-12)
    assert np.allclose(first.translations, again.translations, atol=1e-12)
    assert np.allclose(first.skeleton.offsets, again.skeleton.offsets, atol=1e-12)


def test_one_motion_on_six_rigs_gives_one_canonical_motion():
    # tests/fixtures/rigs: the same CMU walk renamed and re-jointed as Mixamo, CC_Base,
    # Unreal, Rokoko, Xsens and canonical rigs (see the fixtures' README).
    rigs = sorted((FIXTURES / "rigs").glob("*.bvh"))
    assert len(rigs) >= 6
    positions = {}
    for path in rigs:
        _, pos = load_take(str(path)).motion.forward_kinematics()
        positions[path.name] = pos
    reference = positions.pop("canonical_walk.bvh")
    others = [i for i, n in enumerate(canonical.JOINTS) if n != "chest"]  # where along its spine a rig puts its chest is its own
    for name, pos in positions.items():
        err = np.linalg.norm(pos[:, others] - reference[:, others], axis=2)
        assert pos.shape == reference.shape and err.max() < 0.02, (name, err.max(axis=0).round(3))


def test_the_rest_pose_is_a_t_pose_facing_forward_with_the_subjects_proportions():
    body = load_take(resolve_bvh("sample:walk"))
    sk = body.motion.skeleton
    assert canonical.is_canonical(sk)
    _, rest = sk.forward_kinematics(quat.identity((1, sk.num_joints)), sk.offsets[None].copy())
    at = {n: rest[0, i] for i, n in enumerate(canonical.JOINTS)}
    assert at["leftUpperLeg"][0] > at["rightUpperLeg"][0]  # left at +X
    assert at["head"][1] > at["chest"][1] > at["hips"][1] > at["leftLowerLeg"][1] > at["leftFoot"][1]
    assert at["leftHand"][0] > at["leftLowerArm"][0] > at["leftUpperArm"][0] > at["leftShoulder"][0] > 0
    assert at["leftToes"][2] > at["leftFoot"][2]  # feet point forward (+Z)
    assert abs(at["hips"][0]) < 1e-9 and abs(at["hips"][2]) < 1e-9 and 0.7 < at["hips"][1] < 1.1
    assert body.leg_length == pytest.approx(detect_joint_map(read_bvh(resolve_bvh("sample:walk")).skeleton).leg_length(), rel=1e-6)


def test_a_missing_optional_joint_is_put_between_its_neighbours():
    # The CMU 31-joint rig without its collar joints: the clavicle sits between chest and upper arm.
    motion = read_bvh(FIXTURES / "cmu31_walk_crlf.bvh")
    jm = detect_joint_map(motion.skeleton)
    parts = {k: v for k, v in jm.parts.items() if k not in ("left_shoulder", "right_shoulder", "neck")}
    body = retarget(motion, type(jm)(jm.scheme, parts, jm.skeleton))
    assert body.source_joints["leftShoulder"].startswith("between ")
    assert body.source_joints["neck"].startswith("between ")
    _, pos = body.motion.forward_kinematics()
    rot, src = motion.forward_kinematics()
    for name in ("leftHand", "rightHand", "head", "leftFoot"):
        err = np.linalg.norm(pos[:, canonical.JOINTS.index(name)] - jm.positions(rot, src, canonical.PART_OF[name]), axis=1)
        assert err.max() < 0.03, (name, err.max())


def test_humanoid_names_map_to_unity_and_unreal():
    assert len(canonical.JOINTS) == 21 and canonical.JOINTS[0] == "hips"
    assert canonical.unity_name("leftUpperLeg") == "LeftUpperLeg" and canonical.unity_name("hips") == "Hips"
    assert set(canonical.UNREAL_NAMES) == set(canonical.JOINTS)
    assert canonical.UNREAL_NAMES["rightLowerLeg"] == "calf_r" and canonical.UNREAL_NAMES["leftToes"] == "ball_l"
    assert all(p < i for i, p in enumerate(canonical.PARENTS))
    with pytest.raises(KeyError):
        canonical.unity_name("Hips")


@pytest.mark.parametrize("rig", ["ccbase_walk.bvh", "mixamo_walk.bvh", "unreal_walk.bvh", "rokoko_walk.bvh", "xsens_walk.bvh"])
def test_synth_imu_runs_unchanged_on_other_rigs(rig, capsys):
    """``gaitcast synth-imu --bvh`` on a Character Creator, Mixamo, Unreal, Rokoko or
    Xsens rig: the same walk's shin IMU as on the canonical rig it was made from."""
    from gaitcast.models.sensor.cmd_synth_imu import main as synth

    def features(name: str) -> tuple[str, np.ndarray]:
        assert synth(["--bvh", str(FIXTURES / "rigs" / name), "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        return out["joint_map"], np.array(out["features"])

    scheme, got = features(rig)
    _, reference = features("canonical_walk.bvh")
    assert scheme == rig.split("_")[0].replace("ccbase", "cc-base")
    assert got.shape == reference.shape and np.abs(got - reference).max() < 1e-3
    accel = got[:, 0:3]
    assert 7.0 < np.linalg.norm(accel, axis=1).mean() < 13.0  # about 1 g on average while walking
