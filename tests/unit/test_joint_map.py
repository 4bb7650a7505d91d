import json

import pytest

from gaitcast.errors import JointMapError
from gaitcast.models.bvh import read_bvh
from gaitcast.models.joint_map import PARTS, detect_joint_map, load_joint_map, scheme_names
from gaitcast.models.skeleton import Skeleton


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
    assert set(jm.parts) == set(PARTS)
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
