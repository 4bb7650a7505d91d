"""The hierarchical HMM: Gaussian conditioning, transitions, forward pass, model files."""

import dataclasses
import json

import numpy as np
import pytest

from gaitcast.errors import ModelError
from gaitcast.models.learning.hmm import (
    SCHEMA,
    HierarchicalModel,
    Transitions,
    conditional_gaussian,
    forward_log_likelihood,
    forward_plan,
    forward_step,
    transition_matrix,
)
from gaitcast.models.learning.model_file import load_model, save_model
from gaitcast.models.motion import canonical


def test_conditional_gaussian_matches_the_direct_formula():
    rng = np.random.default_rng(7)
    z = rng.multivariate_normal(np.zeros(5), np.cov(rng.normal(size=(5, 50))), size=400)
    x, y = z[:, :3], z[:, 3:]
    mu_x, mu_y, gain, cond_var = conditional_gaussian(x, y, reg=0.0, shrink=0.0)
    s = np.cov(z.T)
    direct_gain = s[:3, 3:] @ np.linalg.inv(s[3:, 3:])
    np.testing.assert_allclose(gain, direct_gain, rtol=1e-9)
    np.testing.assert_allclose(cond_var, np.diag(s[:3, :3] - direct_gain @ s[3:, :3]), rtol=1e-9)
    y0 = np.array([0.3, -1.0])
    np.testing.assert_allclose(mu_x + gain @ (y0 - mu_y), x.mean(0) + direct_gain @ (y0 - y.mean(0)))
    _, _, shrunk, _ = conditional_gaussian(x[:5], y[:5], shrink=10.0)
    _, _, plain, _ = conditional_gaussian(x[:5], y[:5], shrink=0.0)
    np.testing.assert_allclose(shrunk, plain * 5 / 15, rtol=1e-6)  # few samples: little regression


def test_trained_model_has_walk_and_run_phases_and_the_licence(small_model):
    model, summary = small_model
    names = [tuple(p) for p in model.meta["phases"]]
    assert ("walk", "IC-LR") in names and ("run", "flight-1") in names
    assert summary["segments_per_phase"]["walk/IC-LR"] == 7
    assert model.meta["licence"].startswith("CC BY-NC 4.0") and not model.meta["licence_terms"]["commercial_use"]
    assert model.meta["skeleton"]["names"] == list(canonical.JOINTS) and model.meta["humanoid"]["bones"] == list(canonical.JOINTS)
    assert model.inconsistency() is None


def test_the_same_takes_give_the_same_model_wherever_they_live(fixtures, tmp_path):
    """A take's place in the training order seeds its sensor noise and the holdout
    split, so the order must not follow the directories (a wheel install and a
    checkout put the bundled walk before or after the test fixtures)."""
    import shutil

    from gaitcast.models.learning.training import TrainConfig, train
    from gaitcast.models.motion.samples import resolve_bvh

    takes = {"walk.bvh": resolve_bvh("sample:walk"), "bandai_run.bvh": str(fixtures / "bandai_run.bvh")}
    models = []
    for layout in (("a", "b"), ("b", "a")):
        paths = []
        for (name, source), folder in zip(takes.items(), layout):
            (tmp_path / "-".join(layout) / folder).mkdir(parents=True, exist_ok=True)
            paths.append(shutil.copy(source, tmp_path / "-".join(layout) / folder / name))
        models.append(train([str(p) for p in paths], TrainConfig(holdout=0.0), show_progress=False)[0])
    for name in SCHEMA:
        np.testing.assert_array_equal(models[0].arrays[name], models[1].arrays[name], err_msg=name)


def split_takes(model):
    """The model with each take split in two (alternate segments): the small
    model's two takes are one per behaviour, so a take's next phase has no
    segments of other takes to tell take continuity apart."""
    take = model.arrays["segment_take"]
    return dataclasses.replace(model, arrays=dict(model.arrays, segment_take=(take * 2 + np.arange(len(take)) % 2).astype(np.int32)))


@pytest.mark.parametrize("continuity", [0.0, 0.8, 1.0])
@pytest.mark.parametrize("transitions", [Transitions(), Transitions(0.2, 0.7, 0.1, 0.9, 0.05, 0.05), Transitions(0.5, 0.5, 0.0, 1.0, 0.0, 0.0)])
def test_transition_rows_sum_to_one_and_the_fast_step_equals_the_matrix(small_model, transitions, continuity):
    model = dataclasses.replace(split_takes(small_model[0]), transitions=transitions)
    A = transition_matrix(model, continuity)
    np.testing.assert_allclose(np.asarray(A.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    alpha = np.random.default_rng(3).random(model.num_states)
    np.testing.assert_allclose(forward_step(model, forward_plan(model, continuity), alpha), A.T @ alpha, atol=1e-12)


def test_take_continuity_keeps_the_next_phase_mass_in_the_take(small_model):
    """With continuity 1 and no exits, the mass leaving a segment's last frame
    arrives only at the next phase's segments of the same take (where the take
    has one); with 0 it is spread over the next phase's segments of every take."""
    model = dataclasses.replace(split_takes(small_model[0]), transitions=Transitions(0.0, 1.0, 0.0, 1.0, 0.0, 0.0))
    a = model.arrays
    takes, phases, starts = a["segment_take"], a["segment_phase"], a["segment_start"]
    checked = {"kept": 0, "none in the take": 0}
    for g in range(len(starts)):
        nxt = phases == a["phase_next"][phases[g]]
        same = nxt & (takes == takes[g])
        if same.sum() == nxt.sum() > 0:
            continue  # every next-phase segment is the take's own: nothing to tell apart
        alpha = np.zeros(model.num_states)
        alpha[starts[g] + a["segment_length"][g] - 1] = 1.0
        kept = forward_step(model, forward_plan(model, 1.0), alpha)
        spread = forward_step(model, forward_plan(model, 0.0), alpha)
        np.testing.assert_allclose(spread[starts[nxt]], 1.0 / nxt.sum())
        if same.any():
            np.testing.assert_allclose(kept[starts[same]], 1.0 / same.sum())
            assert kept.sum() == pytest.approx(1.0) and kept[starts[nxt & ~same]].sum() == 0.0
            checked["kept"] += 1
        else:  # the take has no segment of the next phase: spread as without continuity
            np.testing.assert_allclose(kept, spread, atol=1e-15)
            checked["none in the take"] += 1
    assert min(checked.values()) >= 1, checked


def test_forward_log_likelihood_equals_the_direct_recursion(small_model):
    model = dataclasses.replace(small_model[0], transitions=Transitions())
    mu, sigma = model.arrays["state_y"].astype(np.float64), model.arrays["emission_sigma"].astype(np.float64)
    y = mu[:12] + 0.1 * sigma  # near the templates: the direct recursion must not underflow
    A = transition_matrix(model).toarray()
    b = np.exp(-0.5 * (((mu[None] - y[:, None]) / sigma) ** 2).sum(-1)) / np.prod(sigma * np.sqrt(2 * np.pi))
    alpha = np.full(model.num_states, 1 / model.num_states) * b[0]
    for t in range(1, len(y)):
        alpha = (A.T @ alpha) * b[t]
    assert forward_log_likelihood(model, y) == pytest.approx(np.log(alpha.sum()), rel=1e-9)


def test_model_round_trip(small_model, tmp_path):
    model, _ = small_model
    path = str(tmp_path / "m.gcm")
    digest = model.save(path)
    back = HierarchicalModel.load(path)
    assert back.sha256 == digest and back.transitions == model.transitions
    for name in SCHEMA:
        np.testing.assert_array_equal(back.arrays[name], model.arrays[name])
    assert json.dumps(back.meta["phases"]) == json.dumps(model.meta["phases"])


def test_malformed_models_get_clear_errors(small_model, tmp_path):
    model, _ = small_model
    arrays = dict(model.arrays)
    meta = dict(model.meta, kind="gaitcast-hierarchical-hmm", transitions={"frame_self": 0.5})
    partial = {k: v for k, v in arrays.items() if k != "gauss_gain"}
    save_model(tmp_path / "missing.gcm", partial, meta)
    with pytest.raises(ModelError, match="missing array 'gauss_gain'"):
        HierarchicalModel.load(str(tmp_path / "missing.gcm"))
    save_model(tmp_path / "kind.gcm", arrays, dict(meta, kind="something-else"))
    with pytest.raises(ModelError, match="not a gaitcast HMM model"):
        HierarchicalModel.load(str(tmp_path / "kind.gcm"))
    save_model(tmp_path / "trans.gcm", arrays, meta)
    with pytest.raises(ModelError, match="bad transition parameters"):
        HierarchicalModel.load(str(tmp_path / "trans.gcm"))
    bad = dict(arrays, segment_start=arrays["segment_start"] + 10_000)
    good_meta = dict(meta, transitions={"frame_self": 1 / 3, "frame_next": 1 / 3, "frame_skip": 1 / 3, "segment_next": 1 / 3, "segment_self": 1 / 3, "segment_exit": 1 / 3})
    save_model(tmp_path / "bad.gcm", bad, good_meta)
    with pytest.raises(ModelError, match="inconsistent model: segment outside the states"):
        HierarchicalModel.load(str(tmp_path / "bad.gcm"))
    assert load_model(tmp_path / "bad.gcm").meta["kind"] == "gaitcast-hierarchical-hmm"


def test_transitions_must_be_probabilities():
    with pytest.raises(ValueError, match="must be >= 0 and sum to 1"):
        Transitions(0.5, 0.5, 0.5)


def test_interpolated_pose_follows_the_mass(small_model):
    from gaitcast.models import quat
    from gaitcast.models.learning.training import interpolated_pose

    model, _ = small_model
    n_rot = model.meta["pose_features"]["rotations"]
    alpha = np.zeros(model.num_states)
    alpha[17] = 1.0
    expected = quat.normalize(model.arrays["state_x"][17, :n_rot].astype(np.float64).reshape(-1, 4))
    for k in (1, 4):
        np.testing.assert_allclose(interpolated_pose(model, alpha, k), expected, atol=1e-12)
    # Two segments sharing the mass evenly: the estimate lies between their poses.
    a, b = 0, int(model.arrays["segment_start"][-1])
    alpha[:] = 0.0
    alpha[a] = alpha[b] = 0.5
    est = interpolated_pose(model, alpha, 2)
    qa = quat.normalize(model.arrays["state_x"][a, :n_rot].astype(np.float64).reshape(-1, 4))
    qb = quat.align_hemisphere(quat.normalize(model.arrays["state_x"][b, :n_rot].astype(np.float64).reshape(-1, 4)), qa)
    np.testing.assert_allclose(est, quat.normalize(qa + qb), atol=1e-12)


def test_a_model_from_before_the_canonical_body_fails_naming_the_rebuild(small_model, tmp_path):
    model, _ = small_model
    old = HierarchicalModel(dict(model.arrays), model.transitions, dict(model.meta, skeleton={"names": ["joint_Root", "Hips"] + [f"J{i}" for i in range(19)]}))
    path = tmp_path / "old.gcm"
    old.save(str(path))
    with pytest.raises(ModelError, match=r"before gaitcast's canonical body.*gaitcast train --bvh .* -o old\.gcm.*gaitcast info"):
        HierarchicalModel.load(str(path))
    from gaitcast.models.learning.cmd_info import describe

    assert "before the canonical body" in describe(str(path))["body"]  # info still reads it
