"""Cross-subject evaluation on real CMU takes: folds never score a person the fold's model saw."""

from __future__ import annotations

import json

import pytest

from gaitcast.errors import ConfigError, DataError
from gaitcast.models.evaluation.cross_validation import cross_validate
from gaitcast.models.evaluation.scoring import EvalConfig
from gaitcast.models.learning.network_training import NetworkConfig
from gaitcast.models.learning.training import TrainConfig
from gaitcast.models.runtime.reconstructor import RuntimeConfig

pytestmark = pytest.mark.data
SUBJECTS = ("02", "03", "05", "06", "12")


@pytest.fixture(scope="module")
def report(data_dir):
    root = data_dir / "cmu-locomotion" / "locomotion"
    paths = [str(p) for s in SUBJECTS for p in sorted((root / s).glob("*.bvh"))]
    network = NetworkConfig(hidden=32, head=48, steps=40, batch=8)  # a few steps: the path, not the accuracy
    variants = {"hmm-reactive": RuntimeConfig(estimator="hmm", reactive=True, candidates="phase")}
    return cross_validate(paths, "subjects", 2, TrainConfig(segment_frames=20_000, network=network), EvalConfig(variants=variants))


def test_one_fold_run_alone_is_that_fold_of_the_whole(report, data_dir):
    """--only-folds: the same split, the same fold's people and, for the HMM (trained
    the same way, without a network here), the same scores as in the whole run."""
    root = data_dir / "cmu-locomotion" / "locomotion"
    paths = [str(p) for s in SUBJECTS for p in sorted((root / s).glob("*.bvh"))]
    part = cross_validate(paths, "subjects", 2, TrainConfig(segment_frames=20_000), EvalConfig(baselines=False), only_folds=(2,))
    (fold,) = part["folds"]
    whole = report["folds"][1]
    assert fold["fold"] == 2 and fold["held_out"] == whole["held_out"] and part["settings"]["folds_run"] == [2]
    assert set(part["by_person"]) == set(whole["held_out"])
    assert fold["model"]["mpjpe_cm"] == pytest.approx(whole["variants"]["hmm"]["mpjpe_cm"], abs=1e-9)
    with pytest.raises(ConfigError, match="folds 1 to 2"):
        cross_validate(paths, "subjects", 2, only_folds=(3,))


def test_a_behaviour_held_out_of_training_is_scored_and_its_confidence_compared(data_dir):
    """--hold-out-behaviour: no fold's model is trained on it, the unseen people's
    takes of it are scored, and the report sets its confidence beside the known
    behaviours' on the same people."""
    root = data_dir / "cmu-locomotion" / "locomotion"
    paths = [str(p) for s in SUBJECTS for p in sorted((root / s).glob("*.bvh"))]
    rep = cross_validate(paths, "subjects", 2, TrainConfig(segment_frames=20_000), EvalConfig(baselines=False), hold_out_behaviour="uneven ground")
    assert all("uneven ground" not in f["behaviours_trained_on"] and "walk" in f["behaviours_trained_on"] for f in rep["folds"])
    h = rep["held_out_behaviour"]
    assert h["novel"]["frames"] == rep["by_behaviour"]["uneven ground"]["model"]["frames"] > 0
    assert h["novel"]["frames"] + h["known"]["frames"] == rep["overall"]["model"]["frames"]
    assert 0.0 <= h["novel"]["confidence"] <= 1.0 and h["confidence_lower_on_novel"] == (h["novel"]["confidence"] < h["known"]["confidence"])
    assert rep["settings"]["hold_out_behaviour"] == "uneven ground" and "hmm" in h["variants"]
    with pytest.raises(DataError, match="no take has it"):
        cross_validate(paths, "subjects", 2, hold_out_behaviour="moonwalk")


def test_each_fold_scores_only_people_its_model_never_saw(report):
    assert len(report["folds"]) == 2
    for fold in report["folds"]:
        assert fold["held_out"] and set(fold["held_out"]).isdisjoint(fold["trained_on"])
        assert "none of them scored" in fold["baseline_choice"]["chosen_on"]
    held = [g for f in report["folds"] for g in f["held_out"]]
    assert sorted(held) == sorted(SUBJECTS)


def test_the_report_has_every_person_and_behaviour_with_the_baselines_on_the_same_frames(report):
    assert set(report["by_person"]) == set(SUBJECTS)
    overall = report["overall"]
    assert overall["model"]["frames"] == overall["knn_blend"]["frames"] == overall["mean_pose"]["frames"] > 0
    assert sum(m["model"]["frames"] for m in report["by_person"].values()) == overall["model"]["frames"]
    assert "walk" in report["by_behaviour"]
    for method in ("model", "hmm", "learned", "hmm-reactive", "nearest_neighbour", "knn_blend", "mean_pose"):
        assert overall[method]["frames"] == overall["model"]["frames"]
        assert 0 < overall[method]["mpjpe_cm"] < 30 and overall[method]["jitter"] > 0
    assert overall["model"] == overall["learned"]  # auto: the folds' models carry a learned estimator
    assert all(f["estimator"] == "learned" and set(f["variants"]) == {"learned", "hmm", "hmm-reactive"} for f in report["folds"])
    json.dumps(report)  # the --json report
