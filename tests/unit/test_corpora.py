"""Corpora, licences, subjects and behaviours of training takes (models/motion/corpora.py)."""

from __future__ import annotations

import pytest

from gaitcast.models.motion.corpora import BANDAI, CMU, UNKNOWN, behaviour_of, corpus_of, frame_time_of, licence_of, subject_of


def test_a_take_belongs_to_the_corpus_its_folder_or_its_rig_names():
    assert corpus_of("/data/cmu-locomotion/locomotion/07/07_01.bvh") is CMU
    assert corpus_of("/data/bandai-namco-2/bvh/dataset-2_walk_normal_001.bvh") is BANDAI
    assert corpus_of("/elsewhere/walk.bvh", "bandai-namco") is BANDAI  # the bundled sample walk
    assert corpus_of("/elsewhere/walk.bvh", "mixamo") is UNKNOWN
    # Only exact corpus folder names count, and a disagreement takes the stricter licence.
    assert corpus_of("/home/cmu-lab/takes/dataset-2_walk_normal_001.bvh", "bandai-namco") is BANDAI
    assert corpus_of("/data/cmu/mine/dataset-2_walk_normal_001.bvh", "bandai-namco") is BANDAI
    assert corpus_of("/data/cmu_stuff/walk.bvh", "mixamo") is UNKNOWN


def test_known_wrong_frame_times_are_corrected_by_folder():
    assert frame_time_of("/d/cmu/pfnn-60hz/07_01_60fps.bvh") == pytest.approx(1 / 60)
    assert frame_time_of("/d/cmu/bvh11-120hz/131_01.bvh") is None


def test_a_model_is_commercial_only_if_every_corpus_is():
    cmu = licence_of({"cmu"})
    assert cmu["commercial_use"] and "mocap.cs.cmu.edu" in cmu["text"] and "NSF EIA-0196217" in cmu["text"]
    both = licence_of({"cmu", "bandai-namco-2"})
    assert not both["commercial_use"] and both["text"].startswith("CC BY-NC 4.0")
    assert {c["name"] for c in both["corpora"]} == {"cmu", "bandai-namco-2"}
    assert not licence_of({"cmu", "other"})["commercial_use"]


def test_subjects_are_cmu_folder_numbers():
    assert subject_of("/d/cmu-locomotion/locomotion/07/07_01.bvh") == "07"
    assert subject_of("/d/cmu-locomotion/locomotion_plus_other/104/104_05.bvh") == "104"
    assert subject_of("/d/bandai-namco-2/bvh/dataset-2_walk_normal_001.bvh") is None
    assert subject_of("/d/cmu-locomotion/locomotion/114/114_07.bvh") == "111"  # the same person (manifest)


def test_behaviours_come_from_the_corpus_manifest(tmp_path):
    (tmp_path / "locomotion" / "07").mkdir(parents=True)
    (tmp_path / "manifest.csv").write_text(
        "file,clip_id,description\n"
        "locomotion/07/07_01.bvh,07_01,walk\n"
        "locomotion/07/07_02.bvh,07_02,walk backwards and turn\n"
        "locomotion/07/07_03.bvh,07_03,run/jog\n"
        "locomotion/07/07_04.bvh,07_04,\"walk, 90-degree left turn\"\n"
        "locomotion/07/07_05.bvh,07_05,unknown [misc]\n"
    )
    names = [behaviour_of(str(tmp_path / "locomotion" / "07" / f"07_0{i}.bvh")) for i in range(1, 7)]
    assert names == ["walk", "backwards", "run", "turn", "other", None]
    assert behaviour_of("/nowhere/at/all.bvh") is None
