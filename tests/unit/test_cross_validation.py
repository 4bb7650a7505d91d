"""Cross-subject folds (models/evaluation/cross_validation.py)."""

from __future__ import annotations

import pytest

from gaitcast.errors import ConfigError, DataError
from gaitcast.models.evaluation.cross_validation import group_of, make_folds


def test_folds_keep_each_person_whole_and_are_about_equal():
    groups = {f"s{i:02d}": [f"s{i:02d}_{k}.bvh" for k in range(n)] for i, n in enumerate((40, 30, 12, 11, 10, 9, 5, 3, 2, 1))}
    folds = make_folds(groups, 3)
    assert sorted(g for f in folds for g in f) == sorted(groups)  # every person in exactly one fold
    sizes = [sum(len(groups[g]) for g in f) for f in folds]
    assert max(sizes) - min(sizes) <= 10 and sum(sizes) == 123
    assert make_folds(groups, 3) == folds  # deterministic


def test_too_few_people_for_the_folds_is_an_error():
    with pytest.raises(DataError, match="cannot make 4 folds"):
        make_folds({"a": ["1"], "b": ["2"], "c": ["3"]}, 4)
    with pytest.raises(ConfigError, match="at least 2"):
        make_folds({"a": ["1"], "b": ["2"]}, 1)


def test_groups_are_subjects_styles_or_corpora():
    assert group_of("/d/cmu-locomotion/locomotion/35/35_01.bvh", "subjects") == "35"
    assert group_of("/d/bandai-namco-2/bvh/dataset-2_walk-turn-left_elderly_003.bvh", "styles") == "elderly"
    assert group_of("/d/bandai-namco-2/bvh/dataset-2_run_normal_001.bvh", "corpora") == "bandai-namco-2"
    assert group_of("/d/cmu-locomotion/locomotion/35/35_01.bvh", "corpora") == "cmu"
    assert group_of("/d/elsewhere/take.bvh", "subjects") is None
