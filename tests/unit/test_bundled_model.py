"""The bundled models: present, valid, on the canonical body, and saying where they came from."""

import os

import pytest

from gaitcast.models.learning.cmd_info import describe
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.motion import canonical
from gaitcast.models.motion.samples import BUNDLED_MODELS, resolve_model


@pytest.mark.parametrize("name", BUNDLED_MODELS)
def test_a_bundled_model_loads_on_the_canonical_body_and_states_its_provenance(name):
    model = HierarchicalModel.load(resolve_model(name))
    assert model.meta["skeleton"]["names"] == list(canonical.JOINTS) and model.meta["humanoid"]["bones"] == list(canonical.JOINTS)
    assert {b for b, _ in model.meta["phases"]} >= {"walk", "turn-left", "turn-right", "run", "stand"}
    provenance = model.meta["provenance"]
    assert provenance["command"].startswith("gaitcast train") and len(provenance["train_files"]) > 600
    assert all(len(f["sha256"]) == 64 and f["corpus"] for f in provenance["train_files"] + provenance["validation_files"])
    assert model.meta["validation"]["chosen"] is not None
    assert model.meta["validation"]["k"]["chosen"]["k"] == model.meta["k_segments"] in (1, 2, 4, 8, 16)
    assert model.num_states > 40_000
    assert os.path.getsize(resolve_model(name)) <= 16 * 2**20  # the project's limit for a tracked file


def test_the_default_model_may_ship_commercially_and_bandai_nc_may_not():
    default, nc = describe(resolve_model("default")), describe(resolve_model("bandai-nc"))
    assert default["commercial_use"] is True and default["corpora"] == {"cmu": 723}
    assert any("mocap.cs.cmu.edu" in c for c in default["credits"])
    assert nc["commercial_use"] is False and nc["licence"].startswith("CC BY-NC 4.0")
    assert set(nc["corpora"]) == {"cmu", "bandai-namco-2"} and "Bandai Namco Research Inc." in nc["licence"]


def test_other_model_paths_pass_through():
    assert resolve_model("/some/where.gcm") == "/some/where.gcm"


def test_the_default_model_runs_its_learned_estimator_and_bandai_nc_the_hmm():
    from gaitcast.models.learning.hmm import HierarchicalModel
    from gaitcast.models.runtime.reconstructor import available_estimators, resolve_estimator

    default = HierarchicalModel.load(resolve_model("default"))
    assert available_estimators(default) == ["hmm", "learned"] and resolve_estimator(default, "auto") == "learned"
    assert default.meta["learned_estimator"]["frames"] > 200_000  # every training take (validation ones excepted)
    nc = HierarchicalModel.load(resolve_model("bandai-nc"))
    assert resolve_estimator(nc, "auto") == "hmm"


def test_a_model_made_before_the_filter_and_the_local_floor_keeps_its_ways():
    """bandai-nc (2026-12-17) names neither an anti-alias filter nor a floor window:
    it runs and is evaluated as it was made (no filter, the whole take's floor level,
    the ideal sensor); the default of 2026-12-20 names all three (and no motion cutoff)."""
    from gaitcast.models.learning.hmm import HierarchicalModel
    from gaitcast.models.learning.training import TrainConfig

    nc = HierarchicalModel.load(resolve_model("bandai-nc"))
    assert "anti_alias_hz" not in nc.meta["imu_features"] and "floor_window" not in nc.meta["segmentation"]["contacts"]
    old = TrainConfig.of_model(nc)
    assert old.features.anti_alias_hz == 0.0 and old.features.prefilter(12, 200.0) is None
    assert old.segmentation.contacts.floor_window == 0.0 and old.sensor == "ideal" and old.motion_cutoff_hz == 0.0
    default = HierarchicalModel.load(resolve_model("default"))
    new = TrainConfig.of_model(default)
    assert "net_novelty_levels" in default.arrays and "net_novelty_levels" not in nc.arrays  # the familiarity: the default's confidence has it
    assert new.features.anti_alias_hz == 8.0 and new.segmentation.contacts.floor_window == 2.0 and new.sensor == "realistic" and new.motion_cutoff_hz == 0.0


def test_a_daemon_serving_the_learned_estimator_keeps_none_of_the_hmms_tables():
    """served_model drops the HMM's per-state tables for the learned estimator (the
    same poses, 13 MB less a daemon) and keeps them for the HMM; a reconstructor
    asked for the HMM on the slim model refuses with a ModelError."""
    import numpy as np

    from gaitcast.daemon.service import served_model
    from gaitcast.errors import ModelError
    from gaitcast.models.learning.hmm import FORWARD_TABLES
    from gaitcast.models.runtime.reconstructor import Reconstructor, RuntimeConfig

    full, slim = HierarchicalModel.load(resolve_model("default")), served_model("default", "auto")
    assert not set(FORWARD_TABLES) & set(slim.arrays) and sum(full.arrays[k].nbytes for k in FORWARD_TABLES) > 13e6
    assert "state_x" in served_model("default", "hmm").arrays
    y = np.random.default_rng(0).normal(size=(40, len(full.meta["imu_features"]["names"])))
    poses = []
    for model in (full, slim):
        r = Reconstructor(model)
        poses.append(np.array([r.step(row, 0.0).rotations.copy() for row in y]))
    np.testing.assert_array_equal(poses[0], poses[1])
    with pytest.raises(ModelError, match="without the HMM's tables"):
        Reconstructor(slim, RuntimeConfig(estimator="hmm"))
