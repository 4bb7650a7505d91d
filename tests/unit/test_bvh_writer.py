"""clients/bvh_writer.py: the BVH it writes, read back by our reader (known to be
correct) and by the PyPI parser, gives the same joint positions as gaitcast's own
forward kinematics of the stream's values."""

import numpy as np
import pytest
from bvh import Bvh

from gaitcast.clients.bvh_writer import JOINT_CHANNELS, ROOT_CHANNELS, BvhLayout, format_bvh, motion_header, yaw_quaternions
from gaitcast.errors import DataError
from gaitcast.models import quat
from gaitcast.models.motion.bvh import parse_bvh
from gaitcast.models.runtime import postprocess

# Like the daemon's: a folded joint_Root above the hips, whose rest offset is a
# stage position far from the root (a mocap take's), and a short second chain.
FOLDED = [
    ("joint_Root", -1, (0.0, 0.0, 0.0)),
    ("Hips", 0, (0.046, 0.915, -4.27)),
    ("Spine", 1, (0.0, 0.12, 0.01)),
    ("Head", 2, (0.0, 0.5, 0.02)),
    ("UpperArm_L", 2, (0.2, 0.4, 0.0)),
    ("Hand_L", 4, (0.0, -0.5, 0.0)),
    ("UpperLeg_L", 1, (0.1, 0.0, 0.0)),
    ("LowerLeg_L", 6, (0.0, -0.42, 0.0)),
    ("Foot_L", 7, (0.0, -0.4, 0.0)),
    ("Toes_L", 8, (0.0, -0.06, 0.12)),
    ("UpperLeg_R", 1, (-0.1, 0.0, 0.0)),
    ("LowerLeg_R", 10, (0.0, -0.42, 0.0)),
    ("Foot_R", 11, (0.0, -0.4, 0.0)),
]
HIPS = 1


def _skeleton(spec):
    names = [j[0] for j in spec]
    parents = np.array([j[1] for j in spec], dtype=np.int64)
    offsets = np.array([j[2] for j in spec], dtype=np.float64)
    return names, parents, offsets


def _stream(n_joints, frames=60, seed=0):
    """Random-ish local rotations (float32, like the wire's), a walking root, and
    a heading that turns past +-pi twice."""
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(frames, n_joints, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angles = rng.uniform(0, 2.5, size=(frames, n_joints))
    rot = quat.from_axis_angle(axes, angles).astype(np.float32)
    t = np.arange(frames) / 30.0
    position = np.stack([0.3 * np.sin(t), 0.9 + 0.03 * np.sin(6 * t), 1.2 * t], axis=1)
    heading = np.linspace(-1.0, 4 * np.pi, frames)
    return rot, position, heading


def _gaitcast_fk(rot, offsets, parents, hips, position, heading):
    """Positions (F, J, 3) from the models' forward kinematics (the daemon's convention)."""
    folded = np.zeros(len(parents), dtype=bool)
    j = parents[hips]
    while j >= 0:
        folded[j] = True
        j = parents[j]
    out_r, out_p = np.zeros((len(rot), len(parents), 4)), np.zeros((len(rot), len(parents), 3))
    for f in range(len(rot)):
        local = rot[f].astype(np.float64)
        local /= np.linalg.norm(local, axis=1, keepdims=True)
        postprocess.forward_kinematics(local, offsets, parents, hips, yaw_quaternions(heading[f]), position[f], folded, out_r[f], out_p[f])
    return out_r, out_p, folded


def _roundtrip(spec, hips, **stream):
    names, parents, offsets = _skeleton(spec)
    rot, position, heading = _stream(len(names), **stream)
    text = format_bvh(names, parents, offsets, hips, rot, position, heading, 1 / 30)
    motion = parse_bvh(text, units="cm")
    return text, motion, _gaitcast_fk(rot, offsets, parents, hips, position, heading)


def test_folded_root_roundtrip_matches_gaitcast_fk():
    text, motion, (want_r, want_p, folded) = _roundtrip(FOLDED, HIPS)
    assert motion.skeleton.names == tuple(j[0] for j in FOLDED)
    assert motion.num_frames == 60 and motion.frame_time == pytest.approx(1 / 30, abs=1e-8)
    got_r, got_p = motion.forward_kinematics()
    body = ~folded
    assert np.abs(got_p[:, body] - want_p[:, body]).max() < 1e-4
    # Rotations too (up to the quaternion's sign).
    dots = np.abs(np.sum(got_r[:, body] * want_r[:, body], axis=-1))
    assert dots.min() > 1 - 1e-8
    # The hips land exactly at root_position although their rest offset is 4 m away.
    _, position, heading = _stream(len(FOLDED))
    assert np.abs(got_p[:, HIPS] - position).max() < 1e-5
    # The folded joint carries the heading: its +Z is the body's facing direction.
    facing = quat.rotate(got_r[:, 0], np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(facing, np.stack([np.sin(heading), 0 * heading, np.cos(heading)], axis=1), atol=1e-6)


def test_hips_as_top_joint_roundtrip():
    spec = [(n, p - 1 if p > 0 else -1, o) for n, p, o in FOLDED[1:]]
    spec[0] = ("Hips", -1, (0.0, 0.95, 0.0))
    _, motion, (_, want_p, folded) = _roundtrip(spec, 0, seed=3)
    assert not folded.any()
    _, got_p = motion.forward_kinematics()
    assert np.abs(got_p - want_p).max() < 1e-4


def test_channel_layout_and_end_sites():
    names, parents, offsets = _skeleton(FOLDED)
    rot, position, heading = _stream(len(names), frames=5)
    text = format_bvh(names, parents, offsets, HIPS, rot, position, heading, 1 / 30)
    motion = parse_bvh(text, units="cm")
    sk = motion.skeleton
    assert sk.channels[0] == ROOT_CHANNELS
    assert all(c == JOINT_CHANNELS for c in sk.channels[1:])
    # Offsets are written in centimetres.
    assert "OFFSET 4.600000 91.500000 -427.000000" in text
    # One End Site per leaf joint, along the leaf's own bone, 2 to 10 cm long.
    leaves = [j for j in range(len(names)) if j not in set(parents)]
    assert sorted(sk.end_parents.tolist()) == leaves
    for p, end in zip(sk.end_parents, sk.end_offsets):
        direction = offsets[p] / np.linalg.norm(offsets[p])
        assert 0.02 - 1e-7 <= np.linalg.norm(end) <= 0.10 + 1e-7
        np.testing.assert_allclose(end / np.linalg.norm(end), direction, atol=1e-6)
    # The independent PyPI parser agrees.
    b = Bvh(text)
    assert b.get_joints_names() == names
    assert b.nframes == 5 and b.frame_time == pytest.approx(1 / 30, abs=1e-7)
    assert len(b.frames) == 5 and all(len(row) == 6 + 3 * (len(names) - 1) for row in b.frames)
    assert b.joint_channels("joint_Root") == list(ROOT_CHANNELS)
    assert len(b.search("End", "Site")) == len(leaves)


def test_euler_convention_is_intrinsic_zxy():
    """Channels Zrotation Xrotation Yrotation mean R = Rz @ Rx @ Ry (checked
    against our reader), and each angle stays continuous across +-180 degrees."""
    names, parents, offsets = ["Hips", "Leg"], [-1, 0], [[0, 0.9, 0], [0, -0.4, 0]]
    frames = 200
    # The leg turns about a tilted axis through several full turns.
    axis = np.array([0.3, 0.9, 0.2]) / np.linalg.norm([0.3, 0.9, 0.2])
    leg = quat.from_axis_angle(np.broadcast_to(axis, (frames, 3)), np.linspace(0, 6 * np.pi, frames))
    rot = np.stack([quat.identity((frames,)), leg], axis=1)
    layout = BvhLayout(names, parents, offsets, 0)
    values = layout.channel_values(rot, np.zeros((frames, 3)), np.zeros(frames))
    assert values.shape == (frames, 9)
    np.testing.assert_allclose(quat.canonical(quat.from_euler(values[:, 6:9], "ZXY")), quat.canonical(leg), atol=1e-9)
    assert np.abs(np.diff(values[:, 6:9], axis=0)).max() < 30.0  # no wrap-around jumps
    motion = parse_bvh(format_bvh(names, parents, offsets, 0, rot, np.zeros((frames, 3)), np.zeros(frames), 1 / 30), units="cm")
    np.testing.assert_allclose(quat.canonical(motion.rotations[:, 1]), quat.canonical(leg), atol=1e-6)


def test_gimbal_lock_and_degenerate_quaternions():
    names, parents, offsets = ["Hips", "Leg"], [-1, 0], [[0, 0.9, 0], [0, -0.4, 0]]
    lock = quat.from_euler(np.array([[30.0, 90.0, 10.0], [0.0, -90.0, 45.0]]), "ZXY")
    rot = np.stack([quat.identity((2,)), lock], axis=1)
    motion = parse_bvh(format_bvh(names, parents, offsets, 0, rot, np.zeros((2, 3)), np.zeros(2), 1 / 30), units="cm")
    np.testing.assert_allclose(np.abs(np.sum(motion.rotations[:, 1] * lock, axis=-1)), 1.0, atol=1e-8)
    # A zero quaternion (a corrupt value) becomes the identity, not NaN.
    bad = np.zeros((1, 2, 4))
    line = BvhLayout(names, parents, offsets, 0).motion_lines(bad, [0, 0.9, 0], 0.0)[0]
    assert "nan" not in line and len(line.split()) == 9


def test_names_are_made_safe_and_unique():
    layout = BvhLayout(["Left Hip", "Left{Hip}", "Knee"], [-1, 0, 1], np.zeros((3, 3)), 0)
    assert layout.names == ["Left_Hip", "Left_Hip_2", "Knee"]
    assert "ROOT Left_Hip\n" in layout.hierarchy()


def test_depth_first_order_when_parents_are_not():
    # Joints listed breadth first: the hierarchy (and the motion columns) go depth first.
    names, parents = ["Hips", "LegL", "LegR", "FootL", "FootR"], [-1, 0, 0, 1, 2]
    offsets = np.array([[0, 0.9, 0], [0.1, 0, 0], [-0.1, 0, 0], [0, -0.8, 0], [0, -0.8, 0]])
    rng = np.random.default_rng(1)
    rot = quat.normalize(rng.normal(size=(4, 5, 4)))
    pos, heading = rng.normal(size=(4, 3)), rng.normal(size=4)
    motion = parse_bvh(format_bvh(names, parents, offsets, 0, rot, pos, heading, 0.05), units="cm")
    assert motion.skeleton.names == ("Hips", "LegL", "FootL", "LegR", "FootR")
    _, want_p, _ = _gaitcast_fk(rot, offsets, np.array(parents), 0, pos, heading)
    _, got_p = motion.forward_kinematics()
    order = [0, 1, 3, 2, 4]  # file order -> meta order
    assert np.abs(got_p - want_p[:, order]).max() < 1e-4


def test_rejects_skeletons_bvh_cannot_hold():
    with pytest.raises(DataError, match="exactly one ROOT"):
        BvhLayout(["A", "B"], [-1, -1], np.zeros((2, 3)), 0)
    with pytest.raises(DataError, match="earlier joint"):
        BvhLayout(["A", "B"], [-1, 5], np.zeros((2, 3)), 0)


def test_motion_header_fixed_width():
    assert motion_header(7, 1 / 30) == "MOTION\nFrames: 7\nFrame Time: 0.03333333\n"
    padded = motion_header(7, 1 / 30, width=12)
    assert padded.splitlines()[1] == "Frames: 7" + " " * 11
    assert len(padded) == len(motion_header(123456, 1 / 30, width=12))
