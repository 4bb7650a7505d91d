"""The bundled default model: present, valid, and saying where it came from."""

from gaitcast.models.hmm import HierarchicalModel
from gaitcast.models.samples import resolve_model


def test_default_model_loads_and_states_its_licence_and_provenance():
    model = HierarchicalModel.load(resolve_model("default"))
    assert model.meta["licence"].startswith("CC BY-NC 4.0") and "Bandai Namco Research Inc." in model.meta["licence"]
    assert {b for b, _ in model.meta["phases"]} >= {"walk", "turn-left", "turn-right", "run", "stand"}
    provenance = model.meta["provenance"]
    assert provenance["command"].startswith("gaitcast train") and len(provenance["train_files"]) > 600
    assert all(len(f["sha256"]) == 64 for f in provenance["train_files"] + provenance["validation_files"])
    assert model.meta["joint_map"]["scheme"] == "bandai-namco"
    assert model.meta["validation"]["chosen"] is not None
    assert model.meta["validation"]["k"]["chosen"]["k"] == model.meta["k_segments"] in (1, 2, 4, 8, 16)
    assert model.num_states > 50_000


def test_default_model_is_small_enough_to_bundle():
    import os

    assert os.path.getsize(resolve_model("default")) <= 20 * 2**20


def test_other_model_paths_pass_through():
    assert resolve_model("/some/where.gcm") == "/some/where.gcm"
