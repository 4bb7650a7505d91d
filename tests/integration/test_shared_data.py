"""Every BVH file under the data folder reads, maps and synthesises (GAITCAST_DATA)."""

import numpy as np
import pytest

from gaitcast.models.motion.bvh import read_bvh, write_bvh
from gaitcast.models.motion.joint_map import detect_joint_map
from gaitcast.models.sensor.virtual_imu import synthesize_imu

pytestmark = pytest.mark.data

PFNN_FRAME_TIME = 1 / 60  # the header's 0.0667 is wrong (data/README.md)


def assert_round_trip(m, path, units):
    write_bvh(path, m, units=units)
    back = read_bvh(path, units=units, frame_time=m.frame_time)
    assert back.skeleton.names == m.skeleton.names and back.skeleton.channels == m.skeleton.channels
    np.testing.assert_allclose(back.translations, m.translations, atol=1e-4)
    assert np.all(np.abs(np.sum(back.rotations * m.rotations, axis=-1)) > 1 - 1e-8), f"{path}: rotations differ"


def test_every_bandai_take_reads(data_dir):
    files = sorted((data_dir / "bandai-namco-2" / "bvh").glob("*.bvh"))
    assert len(files) == 787
    names = None
    for path in files:
        m = read_bvh(path)
        assert m.frame_time == pytest.approx(1 / 30, rel=1e-4), path
        names = names or m.skeleton.names
        assert m.skeleton.names == names, f"{path}: skeleton differs"
        assert m.num_frames > 10
        jm = detect_joint_map(m.skeleton)
        assert jm.scheme == "bandai-namco" and 0.75 < jm.leg_length() < 0.85, path


@pytest.mark.parametrize("folder, joints, scheme", [("pfnn-60hz", 43, "cmu-daz"), ("bvh11-120hz", 31, "cmu-31"), ("fairmotion-120hz", 31, "motionbuilder")])
def test_every_cmu_clip_reads_maps_and_round_trips(data_dir, tmp_path, folder, joints, scheme):
    files = sorted((data_dir / "cmu" / folder).glob("*.bvh"))
    assert files
    for path in files:
        frame_time = PFNN_FRAME_TIME if folder == "pfnn-60hz" else None
        m = read_bvh(path, frame_time=frame_time)
        assert m.skeleton.num_joints == joints
        jm = detect_joint_map(m.skeleton)
        assert jm.scheme == scheme and 0.7 < jm.leg_length() < 1.0
        _, pos = m.forward_kinematics()
        assert 1.3 < pos[..., 1].max() < 2.0, f"{path}: height {pos[..., 1].max():.2f} m is not human"
        assert_round_trip(m, tmp_path / path.name, units="m")
        s = synthesize_imu(m)
        assert np.isfinite(s.accel).all() and np.isfinite(s.gyro).all()


def test_bandai_round_trip_one_take_per_content(data_dir, tmp_path):
    folder = data_dir / "bandai-namco-2" / "bvh"
    for content in ("walk", "run", "walk-turn-left", "walk-turn-right", "raise-up-both-hands", "wave-both-hands"):
        path = folder / f"dataset-2_{content}_normal_001.bvh"
        assert_round_trip(read_bvh(path), tmp_path / path.name, units="cm")  # like the source


def test_segmentation_yields_the_gait_phases_on_the_bandai_takes(data_dir):
    """Issue 4's yardstick: the share of cycles that yield every phase in order."""
    from gaitcast.models.learning.segmentation import segment_motion

    folder = data_dir / "bandai-namco-2" / "bvh"
    for content, behaviour, target, step in (("walk", "walk", 0.95, 1), ("run", "run", 0.9, 2)):
        cycles = complete = 0
        for path in sorted(folder.glob(f"dataset-2_{content}_*.bvh"))[::step]:
            d = segment_motion(read_bvh(path)).completeness().get(behaviour, {"cycles": 0, "complete": 0})
            cycles, complete = cycles + d["cycles"], complete + d["complete"]
        assert cycles > 200 and complete / cycles >= target, (content, complete, cycles)
    standing = segment_motion(read_bvh(folder / "dataset-2_wave-both-hands_normal_001.bvh"))
    assert {s.behaviour for s in standing.segments} == {"stand"}
    # Straight walks and runs have no jumps or hops: incomplete gait cycles and the
    # strides of a start or a stop must not turn into them. (Some "active" turns do
    # pivot on one foot, and are found as hops.)
    takes = [p for content in ("walk", "run") for p in sorted(folder.glob(f"dataset-2_{content}_*.bvh"))[::6]]
    with_hops = [p.name for p in takes if {s.behaviour for s in segment_motion(read_bvh(p)).segments} & {"jump", "hop"}]
    assert len(with_hops) <= 0.02 * len(takes), with_hops  # one energetic walk really skips once


def test_train_on_a_slice_of_the_bandai_set(data_dir, tmp_path):
    """Every tenth take (all behaviours): trains, validates, saves, loads."""
    from gaitcast.models.learning.hmm import HierarchicalModel
    from gaitcast.models.learning.training import TrainConfig, train

    paths = [str(p) for p in sorted((data_dir / "bandai-namco-2" / "bvh").glob("*.bvh"))[::10]]
    model, summary = train(paths, TrainConfig(holdout=0.2, validation_frames=300), show_progress=False)
    assert summary["validation_takes"] == round(0.2 * len(paths))
    assert {b for b, _ in model.meta["phases"]} >= {"walk", "turn-left", "turn-right", "run", "stand"}
    assert len(summary["validation"]["grid"]) >= 9 and summary["validation"]["chosen"] is not None
    assert summary["validation"]["k"]["chosen"]["k"] == model.meta["k_segments"]
    out = tmp_path / "slice.gcm"
    digest = model.save(str(out))
    back = HierarchicalModel.load(str(out))
    assert back.sha256 == digest and back.num_states == summary["states"]
    assert back.meta["provenance"]["validation_files"] and "CC BY-NC" in back.meta["licence"]


def test_train_on_two_corpora_rigs_and_rates_at_once(data_dir, fixtures):
    """Bandai (30 fps) and CMU (24 fps, DAZ rig) takes and a Mixamo-rig fixture in one
    model: the budget is shared by the corpus weights, provenance names each file's
    corpus, the licence is the stricter one, and the takes are found again below the data folder."""
    from gaitcast.models.evaluation.scoring import find_training_files
    from gaitcast.models.learning.training import TrainConfig, train

    bandai = [str(p) for p in sorted((data_dir / "bandai-namco-2" / "bvh").glob("dataset-2_walk_*.bvh"))[::12]]
    cmu = [str(p) for p in sorted((data_dir / "cmu-locomotion" / "locomotion").glob("*/*.bvh"))[::25]]
    config = TrainConfig(holdout=0.1, validation_frames=200, segment_frames=3000, corpus_weights=(("cmu", 2.0),))
    model, summary = train(bandai + cmu + [str(fixtures / "rigs" / "mixamo_walk.bvh")], config, show_progress=False)
    kept = summary["corpora"]
    assert set(kept) == {"bandai-namco-2", "cmu", "other"}
    assert sum(c["kept_frames"] for c in kept.values()) < 3300  # the budget binds
    # "other" (one small Mixamo take) keeps all it has; the rest is shared 1 : 2.
    assert kept["other"]["kept_frames"] == kept["other"]["frames"]
    ratio = kept["cmu"]["kept_frames"] / kept["bandai-namco-2"]["kept_frames"]
    assert 1.6 < ratio < 2.4, kept
    files = model.meta["provenance"]["train_files"] + model.meta["provenance"]["validation_files"]
    assert {f["corpus"] for f in files} == {"bandai-namco-2", "cmu", "other"}
    assert all(0.6 < f["leg_length_m"] < 1.0 for f in files)
    assert not model.meta["licence_terms"]["commercial_use"] and model.meta["skeleton"]["names"][1] == "leftUpperLeg"
    found = find_training_files(model, [str(data_dir), str(fixtures)])  # recursive: subject folders
    assert len(found) == len(model.meta["provenance"]["train_files"])


@pytest.mark.parametrize("corpus, pattern, step", [("bandai-namco-2", "bvh/*.bvh", 60), ("cmu-locomotion", "*/*/*.bvh", 60)])
def test_retargeted_takes_go_through_the_sources_joints(data_dir, corpus, pattern, step):
    """Every 60th take of each corpus: hips, knees, ankles, shoulders, elbows, wrists
    and head of the canonical body within 1 cm of the source's, in its proportions."""
    from gaitcast.models.motion import canonical
    from gaitcast.models.motion.retarget import retarget

    checked = ("hips", "leftLowerLeg", "rightLowerLeg", "leftFoot", "rightFoot", "leftUpperArm", "rightUpperArm",
               "leftLowerArm", "rightLowerArm", "leftHand", "rightHand", "head")
    paths = sorted((data_dir / corpus).glob(pattern))[::step]
    assert len(paths) >= 10
    for path in paths:
        motion = read_bvh(path)
        jm = detect_joint_map(motion.skeleton, str(path))
        _, got = retarget(motion, jm).motion.forward_kinematics()
        rot, pos = motion.forward_kinematics()
        for name in checked:
            err = np.linalg.norm(got[:, canonical.JOINTS.index(name)] - jm.positions(rot, pos, canonical.PART_OF[name]), axis=1).max()
            assert err < 0.01, (path.name, name, err)
