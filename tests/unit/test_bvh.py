import numpy as np
import pytest

from gaitcast.errors import BVHError, DataError
from gaitcast.models import quat
from gaitcast.models.motion.bvh import format_bvh, parse_bvh, read_bvh, write_bvh

SMALL = """HIERARCHY
ROOT Hips
{
  OFFSET 0 90 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Leg
  {
    OFFSET 0 -40 0
    CHANNELS 2 Xrotation Zrotation
    End Site
    {
      OFFSET 0 -40 0
    }
  }
  JOINT Slider
  {
    OFFSET 10 0 0
    CHANNELS 4 Yposition Yrotation Xrotation Zrotation
  }
}
MOTION
Frames: 3
Frame Time: 0.1
0 90 0 0 0 0 0 0 20 0 0 0
1 91 2 90 0 0 45 0 25 0 0 0
2 92 4 0 90 0 0 45 30 0 90 0
"""


def test_parses_hierarchy_channels_and_end_sites():
    m = parse_bvh(SMALL, units="cm")
    sk = m.skeleton
    assert sk.names == ("Hips", "Leg", "Slider")
    assert list(sk.parents) == [-1, 0, 0]
    assert sk.channels[1] == ("Xrotation", "Zrotation")
    np.testing.assert_allclose(sk.offsets[1], [0, -0.4, 0])
    np.testing.assert_allclose(sk.end_offsets, [[0, -0.4, 0]])
    assert m.num_frames == 3 and m.frame_time == 0.1
    np.testing.assert_allclose(m.translations[1, 0], [0.01, 0.91, 0.02])
    # Leg: "Xrotation Zrotation" = Rx(45) then Rz(0) on frame 1.
    expected = quat.from_axis_angle(np.array([1.0, 0, 0]), np.radians(45))
    np.testing.assert_allclose(quat.canonical(m.rotations[1, 1]), expected, atol=1e-12)
    # Position channels below the root are honoured: Slider's Y replaces its offset's Y.
    np.testing.assert_allclose(m.translations[:, 2], [[0.1, 0.2, 0], [0.1, 0.25, 0], [0.1, 0.3, 0]])


def test_rotation_channel_order_is_respected():
    # Frame 2 of Hips: Zrot 0, Xrot 90, Yrot 0 -> +Y maps to +Z.
    m = parse_bvh(SMALL, units="cm")
    np.testing.assert_allclose(quat.rotate(m.rotations[2, 0], np.array([0, 1.0, 0])), [0, 0, 1], atol=1e-12)


def test_crlf_and_frame_time_override_and_units():
    crlf = SMALL.replace("\n", "\r\n")
    m = parse_bvh(crlf, frame_time=1 / 60, units="m")
    assert m.frame_time == pytest.approx(1 / 60)
    np.testing.assert_allclose(m.skeleton.offsets[0], [0, 90, 0])
    auto = parse_bvh(SMALL)  # longest offset 90: centimetres
    np.testing.assert_allclose(auto.skeleton.offsets[0], [0, 0.9, 0])


def assert_round_trip(m, tmp_path, units="m", same_channels=True):
    """write -> read gives the same skeleton and motion (positions to 1e-4 m)."""
    path = tmp_path / "round_trip.bvh"
    write_bvh(path, m, units=units)
    back = read_bvh(path, units=units)
    assert back.skeleton.names == m.skeleton.names
    if same_channels:
        assert back.skeleton.channels == m.skeleton.channels
    assert back.frame_time == pytest.approx(m.frame_time, rel=1e-7)
    np.testing.assert_allclose(back.skeleton.offsets, m.skeleton.offsets, atol=1e-6)
    np.testing.assert_allclose(back.skeleton.end_offsets, m.skeleton.end_offsets, atol=1e-6)
    np.testing.assert_allclose(back.translations, m.translations, atol=1e-4)
    dot = np.abs(np.sum(back.rotations * m.rotations, axis=-1))
    assert np.all(dot > 1 - 1e-8), "rotations differ after write -> read"
    return back


def test_round_trip_small(tmp_path):
    m = parse_bvh(SMALL, units="cm")
    from gaitcast.models.motion.skeleton import Motion

    # Rotations beyond one axis per joint, so an Euler-convention mistake shows.
    rot = m.rotations.copy()
    rot[1, 0] = quat.from_euler(np.array([90.0, 90.0, 30.0]), "ZXY")
    # The writer adds the rotation axes the Leg lacks, so the channel lists differ.
    assert_round_trip(Motion(m.skeleton, rot, m.translations, m.frame_time), tmp_path, units="cm", same_channels=False)


@pytest.mark.parametrize("name", ["cmu_daz_walk.bvh", "cmu31_walk_crlf.bvh", "cmu_mobu_01_01.bvh", "bandai_run.bvh"])
def test_round_trip_real_fixtures(fixtures, tmp_path, name):
    assert_round_trip(read_bvh(fixtures / name), tmp_path)


def test_round_trip_of_a_skeleton_not_in_depth_first_order(tmp_path):
    from gaitcast.models.motion.skeleton import Motion, Skeleton

    # root, a, b, a_child: a_child is listed after b although it hangs from a.
    sk = Skeleton(("root", "a", "b", "a_child"), np.array([-1, 0, 0, 1]), np.eye(4, 3) * 0.1 + 0.05,
                  (("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),) + (("Zrotation", "Xrotation", "Yrotation"),) * 3)
    rng = np.random.default_rng(0)
    rot = quat.normalize(rng.normal(size=(5, 4, 4)))
    trans = np.broadcast_to(sk.offsets, (5, 4, 3)).copy()
    text = format_bvh(Motion(sk, rot, trans, 0.02))
    back = parse_bvh(text, units="cm")
    assert back.skeleton.names == ("root", "a", "a_child", "b")
    order = [0, 1, 3, 2]
    assert np.all(np.abs(np.sum(back.rotations * rot[:, order], axis=-1)) > 1 - 1e-8)


def test_two_axis_rotation_matches_the_hand_product():
    text = SMALL.replace("2 92 4 0 90 0 0 45 30 0 90 0", "2 92 4 90 90 0 0 45 30 0 90 0")
    m = parse_bvh(text, units="cm")
    z, x = np.array([0, 0, 1.0]), np.array([1.0, 0, 0])
    expected = quat.multiply(quat.from_axis_angle(z, np.pi / 2), quat.from_axis_angle(x, np.pi / 2))
    np.testing.assert_allclose(quat.canonical(m.rotations[2, 0]), quat.canonical(expected), atol=1e-12)
    # Rz(90) Rx(90) takes +Y to +Z... then about Z: +Y -> +Z stays +Z; +X -> +Y.
    np.testing.assert_allclose(quat.rotate(m.rotations[2, 0], np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(quat.rotate(m.rotations[2, 0], np.array([0, 1.0, 0])), [0, 0, 1], atol=1e-12)


def _broken(text: str, tmp_path, name="broken.bvh"):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(BVHError) as info:
        read_bvh(path)
    message = str(info.value)
    assert str(path) in message
    return message, info.value


def test_error_truncated_motion(tmp_path):
    lines = SMALL.splitlines()
    message, err = _broken("\n".join(lines[:-2]) + "\n", tmp_path)
    assert "truncated motion" in message and "'Frames: 3' but only 1 frames" in message


def test_error_truncated_mid_line(tmp_path):
    message, err = _broken(SMALL[: SMALL.rindex(" 90 0")] + "\n", tmp_path)
    assert "frame 2 has 10 values" in message and "12 channels" in message
    assert err.line == len(SMALL.splitlines())


def test_error_wrong_channel_count(tmp_path):
    message, err = _broken(SMALL.replace("CHANNELS 2 Xrotation Zrotation", "CHANNELS 3 Xrotation Zrotation"), tmp_path)
    assert "CHANNELS says 3 channels but lists 2" in message and err.line == 9


def test_error_non_numeric_value(tmp_path):
    message, err = _broken(SMALL.replace("1 91 2 90", "1 91 abc 90"), tmp_path)
    assert "'abc' is not a finite number" in message and "frame 1, value 3" in message and err.line == 25


def test_error_non_numeric_offset(tmp_path):
    message, err = _broken(SMALL.replace("OFFSET 10 0 0", "OFFSET 10 x 0"), tmp_path)
    assert "OFFSET has a non-numeric value" in message and err.line == 17


def test_error_unknown_channel_and_unbalanced(tmp_path):
    message, _ = _broken(SMALL.replace("Yposition Yrotation", "Wposition Yrotation"), tmp_path)
    assert "unknown channel 'Wposition'" in message
    unclosed = SMALL.replace("  }\n}\nMOTION", "  }\nMOTION")
    message, err = _broken(unclosed, tmp_path, "unclosed.bvh")
    assert "unexpected 'MOTION' in joint 'Hips'" in message and err.line == 20


def test_error_not_bvh_not_text_missing(tmp_path):
    message, _ = _broken("hello\n", tmp_path)
    assert "expected 'HIERARCHY'" in message
    binary = tmp_path / "binary.bvh"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(BVHError, match="not a text file"):
        read_bvh(binary)
    with pytest.raises(BVHError, match="No such file"):
        read_bvh(tmp_path / "missing.bvh")


def test_error_is_a_data_error_and_value_error(tmp_path):
    with pytest.raises(DataError):
        parse_bvh("HIERARCHY\n")
    with pytest.raises(ValueError):
        parse_bvh("HIERARCHY\n")


def test_header_one_frame_too_many_is_tolerated_with_a_warning(caplog):
    text = SMALL.replace("Frames: 3", "Frames: 4")
    m = parse_bvh(text, source="offbyone.bvh")
    assert m.num_frames == 3
    assert "header says 4 frames" in caplog.text


def test_utf8_bom_and_zero_frames(tmp_path):
    bom = tmp_path / "bom.bvh"
    bom.write_bytes(b"\xef\xbb\xbf" + SMALL.encode())
    assert read_bvh(bom).num_frames == 3
    empty = SMALL.split("Frames: 3")[0] + "Frames: 0\nFrame Time: 0.1\n"
    assert parse_bvh(empty).num_frames == 0


def test_error_second_channels_line_and_non_finite_and_frame_time(tmp_path):
    message, err = _broken(SMALL.replace("    CHANNELS 2 Xrotation Zrotation\n", "    CHANNELS 2 Xrotation Zrotation\n    CHANNELS 1 Xrotation\n"), tmp_path)
    assert "second CHANNELS line" in message and err.line == 10
    message, err = _broken(SMALL.replace("1 91 2 90", "1 91 nan 90"), tmp_path, "nan.bvh")
    assert "'nan' is not a finite number" in message and err.line == 25
    message, err = _broken(SMALL.replace("1 91 2 90", "1 91 2_0 90"), tmp_path, "underscore.bvh")
    assert "'2_0' is not a finite number" in message
    text = SMALL.replace("Frames: 3\n", "Frames: 3\n\n").replace("Frame Time: 0.1", "Frame Time: 0")
    message, err = _broken(text, tmp_path, "ft.bvh")
    assert "frame time must be positive" in message and err.line == 24


def test_format_adds_rotation_channels_when_needed():
    m = parse_bvh(SMALL, units="cm")
    text = format_bvh(m)
    assert "CHANNELS 3 Xrotation Zrotation Yrotation" in text  # Leg gains its missing axis
