"""clients/cmd_record.py without a network: the recorder fed PoseFrames by hand
(gap filling, session and skeleton changes, limits), the crash-safe .partial file
and its recovery, and the option checks."""

import os
from array import array

import numpy as np
import pytest
from bvh import Bvh

from gaitcast.clients import cmd_record
from gaitcast.clients.cmd_record import PartialFile, Recorder, build_parser, recover
from gaitcast.clients.subscriber import PoseFrame, Skeleton
from gaitcast.errors import ConfigError, DataError
from gaitcast.models.motion.bvh import parse_bvh, read_bvh

JOINTS = ["joint_Root", "Hips", "Spine", "Leg", "Foot"]
PARENTS = [-1, 0, 1, 1, 3]
OFFSETS = [[0, 0, 0], [0, 0.9, -2.0], [0, 0.2, 0], [0.1, -0.05, 0], [0, -0.8, 0]]


def _skeleton(offsets=OFFSETS):
    meta = {"joints": JOINTS, "parents": PARENTS, "offsets": offsets, "root": 1, "rate_hz": 30.0, "phases": ["a"]}
    return Skeleton(list(JOINTS), list(PARENTS), [list(o) for o in offsets], 1, ["a"], meta)


def _frame(seq, skeleton=None, session="s1", subject="ped01", missed=0, x=0.0):
    rot = np.tile([1.0, 0.0, 0.0, 0.0], len(JOINTS))
    rot[8:12] = [np.cos(0.1 * seq), np.sin(0.1 * seq), 0, 0]  # the spine nods
    fields = {"root_position": [x, 0.9, 0.04 * seq], "heading": 0.01 * seq, "seq": seq}
    return PoseFrame(subject, session, seq, skeleton or _skeleton(), array("f", rot), array("f"), fields, 0, missed)


def _recorder(tmp_path, **opts):
    out = str(tmp_path / "take.bvh")
    args = build_parser().parse_args(["-o", out])
    vars(args).update(opts)
    return Recorder(args, PartialFile(out + ".partial", force=False)), out


def _motion_lines(path):
    lines = open(path).read().splitlines()
    return lines[lines.index("MOTION") + 3:]


def test_gaps_in_seq_repeat_the_last_pose(tmp_path):
    rec, out = _recorder(tmp_path)
    sk = _skeleton()
    for seq, missed in ((0, 0), (1, 0), (4, 2), (5, 0)):
        assert rec.add(_frame(seq, sk, missed=missed))
    rec.partial.finish(out)
    lines = _motion_lines(out)
    assert len(lines) == 6
    assert lines[2] == lines[1] and lines[3] == lines[1] and lines[4] != lines[1]
    s = rec.summary()
    assert (s["frames"], s["received"], s["gaps"], s["gaps_filled"]) == (6, 4, 1, 2)
    assert s["duration_s"] == pytest.approx(0.2)
    assert not os.path.exists(out + ".partial")
    motion = read_bvh(out)
    assert motion.num_frames == 6
    # The hips follow root_position (z = 0.04 * seq), the gap holding the last pose.
    _, pos = motion.forward_kinematics()
    np.testing.assert_allclose(pos[:, 1, 2], [0, 0.04, 0.04, 0.04, 0.16, 0.2], atol=1e-6)


@pytest.mark.parametrize("change", ["session", "skeleton"])
def test_a_new_session_or_skeleton_ends_the_recording(tmp_path, change):
    rec, out = _recorder(tmp_path)
    for seq in range(3):
        assert rec.add(_frame(seq))
    if change == "session":
        nxt = _frame(0, session="s2")
    else:
        nxt = _frame(3, skeleton=_skeleton([o if i != 4 else [0, -0.7, 0] for i, o in enumerate(OFFSETS)]))
    assert not rec.add(nxt)
    assert ("restarted" if change == "session" else "skeleton changed") in rec.summary()["reason"]
    rec.partial.finish(out)
    assert read_bvh(out).num_frames == 3


def test_a_repeated_meta_is_not_a_new_skeleton(tmp_path):
    rec, _ = _recorder(tmp_path)
    for seq in range(3):
        assert rec.add(_frame(seq, skeleton=_skeleton()))  # a new Skeleton object per meta
    assert rec.partial.frames == 3


def test_other_subjects_are_ignored_and_named(tmp_path):
    rec, _ = _recorder(tmp_path)
    assert rec.add(_frame(0, subject="ped01"))
    assert rec.add(_frame(0, subject="ped02"))
    assert rec.add(_frame(1, subject="ped01"))
    s = rec.summary()
    assert s["subject"] == "ped01" and s["frames"] == 2 and s["ignored_subjects"] == ["ped02"]


def test_chosen_subject_waits_for_its_own_frames(tmp_path):
    rec, _ = _recorder(tmp_path, subject="ped02")
    assert rec.add(_frame(0, subject="ped01"))
    assert rec.partial.frames == 0
    assert rec.add(_frame(0, subject="ped02"))
    assert rec.summary()["subject"] == "ped02"


def test_frame_and_duration_limits_count_filled_frames(tmp_path):
    rec, _ = _recorder(tmp_path, frames=4)
    assert rec.add(_frame(0)) and rec.add(_frame(1))
    assert not rec.add(_frame(10, missed=8))  # the fill reaches the limit first
    assert rec.partial.frames == 4 and rec.summary()["stopped"] == "frames"
    (tmp_path / "b").mkdir()
    rec2, _ = _recorder(tmp_path / "b", duration=0.1)  # 3 frames at 30 Hz
    results = [rec2.add(_frame(seq)) for seq in range(3)]
    assert results == [True, True, False] and rec2.partial.frames == 3 and rec2.summary()["stopped"] == "duration"


def test_a_huge_seq_jump_is_not_filled(tmp_path):
    rec, _ = _recorder(tmp_path)
    assert rec.add(_frame(0))
    assert not rec.add(_frame(10**6, missed=10**6 - 1))
    assert "seq jumped" in rec.summary()["reason"] and rec.partial.frames == 1


def test_partial_is_a_bvh_after_every_frame(tmp_path):
    rec, out = _recorder(tmp_path)
    partial = out + ".partial"
    for seq in range(5):
        rec.add(_frame(seq))
        text = open(partial).read()
        assert parse_bvh(text, units="cm").num_frames == seq + 1
        assert Bvh(text).nframes == seq + 1
    rec.partial.close()


def test_recover_keeps_complete_frames_and_drops_a_torn_line(tmp_path):
    rec, out = _recorder(tmp_path)
    for seq in range(7):
        rec.add(_frame(seq))
    rec.partial.close()  # the recorder "dies" here
    partial = out + ".partial"
    full = _motion_lines(partial)
    with open(partial, "a") as f:
        f.write("1.0 2.0 3")  # a torn write after a power cut
    result = recover(partial, out)
    assert result["frames"] == 7 and result["torn_lines_dropped"] == 1
    assert _motion_lines(out) == [line.rstrip() for line in full]
    assert read_bvh(out).num_frames == 7 and Bvh(open(out).read()).nframes == 7
    with pytest.raises(ConfigError, match="exists"):
        recover(partial, out)
    # Through the command line: the output defaults to the name without .partial.
    os.unlink(out)
    assert cmd_record.main(["--recover", partial]) == 0
    assert read_bvh(out).num_frames == 7


def test_recover_rejects_what_is_not_a_recording(tmp_path):
    path = tmp_path / "x.partial"
    path.write_text("HIERARCHY\nROOT A\n{\n")
    with pytest.raises(DataError, match="no MOTION"):
        recover(str(path), str(tmp_path / "x.bvh"))
    with pytest.raises(ConfigError, match="cannot read"):
        recover(str(tmp_path / "missing.partial"), str(tmp_path / "y.bvh"))
    path.write_text("HIERARCHY\nROOT A\n{\n  CHANNELS six Xposition\n}\nMOTION\nFrames: 1\nFrame Time: 0.0333\n")
    with pytest.raises(DataError, match=r"x.partial:4: bad CHANNELS"):
        recover(str(path), str(tmp_path / "x.bvh"))
    path.write_text("HIERARCHY\nROOT A\n{\n  CHANNELS 1 Xposition\n}\nMOTION\nFrames: 1\nFrame Time:\n")
    with pytest.raises(DataError, match=r"x.partial:8: bad Frame Time"):
        recover(str(path), str(tmp_path / "x.bvh"))


def test_left_over_partial_is_not_overwritten(tmp_path):
    (tmp_path / "take.bvh.partial").write_text("precious")
    with pytest.raises(ConfigError, match="--recover"):
        PartialFile(str(tmp_path / "take.bvh.partial"), force=False)
    assert (tmp_path / "take.bvh.partial").read_text() == "precious"
    PartialFile(str(tmp_path / "take.bvh.partial"), force=True).discard()


@pytest.mark.parametrize("argv, match", [
    ([], "-o/--output"),
    (["-o", "/nonexistent-folder/take.bvh"], "does not exist"),
    (["--recover", "x.partial", "--frames", "3"], "--recover takes only"),
])
def test_option_errors(argv, match, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match=match):
        cmd_record.main(argv)


def test_existing_output_needs_force(tmp_path):
    (tmp_path / "take.bvh").write_text("old take")
    with pytest.raises(ConfigError, match="--force"):
        cmd_record.main(["-o", str(tmp_path / "take.bvh")])
    with pytest.raises(ConfigError, match="is a directory"):
        cmd_record.main(["-o", str(tmp_path)])


def test_a_bad_subject_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as e:
        cmd_record.main(["-o", "t.bvh", "--subject", "bad subject"])
    assert e.value.code == 2 and "subject id" in capsys.readouterr().err
