"""The learned estimator: numba kernels against numpy references and against
JAX's own forward pass, the model file, the runtime and evaluation with it."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from gaitcast.errors import ConfigError, ModelError
from gaitcast.models import quat
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.learning.network_training import NetworkConfig, Sequences, augment, build_functions, init_params, novelty_arrays, train_network, window_weights
from gaitcast.models.learning.training import TrainConfig, prepare_takes
from gaitcast.models.motion.samples import resolve_bvh
from gaitcast.models.runtime.network import LAYERS, Network, OutputLayout, familiarity, gru_step, head, member_prefix, members_of, rot6d_to_quat
from gaitcast.models.runtime.reconstructor import Reconstructor, RuntimeConfig, available_estimators


def gru_reference(y: np.ndarray, h: np.ndarray, w_i, w_h, b_i, b_h) -> np.ndarray:
    """One GRU step, written from the equations (gates r, z, n)."""
    n_h = len(h)
    gi, gh = w_i @ y + b_i, w_h @ h + b_h
    sig = lambda v: 1.0 / (1.0 + np.exp(-v))  # noqa: E731
    r = sig(gi[:n_h] + gh[:n_h])
    z = sig(gi[n_h : 2 * n_h] + gh[n_h : 2 * n_h])
    n = np.tanh(gi[2 * n_h :] + r * gh[2 * n_h :])
    return (1 - z) * n + z * h


def rot6d_reference(six: np.ndarray) -> np.ndarray:
    """(J, 6) -> (J, 3, 3) by Gram-Schmidt."""
    a, b = six[:, :3], six[:, 3:]
    x = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b - np.sum(x * b, axis=1, keepdims=True) * x
    y = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.stack((x, y, np.cross(x, y)), axis=-1)


def random_arrays(rng, inputs: int, joints: int, phases: int, config: NetworkConfig, members: int = 1) -> dict:
    """A network's model-file arrays with random weights (as training would lay them out), ``members`` of them."""
    layout = OutputLayout(joints, phases)
    arrays = {}
    for m in range(members):
        p = init_params(rng, inputs, layout.size, config)
        p["head"]["w2"] = p["head"]["w2"] * 10  # outputs of order one
        arrays.update({f"{member_prefix(m)}{layer}_{w}": p[layer][w] for layer in LAYERS for w in ("w_i", "w_h", "b_i", "b_h")})
        arrays.update({f"{member_prefix(m)}head_{k}": p["head"][k] for k in ("w1", "b1", "w2", "b2")})
    arrays.update({"net_y_mean": rng.normal(size=inputs).astype(np.float32), "net_y_std": rng.uniform(0.5, 2, inputs).astype(np.float32),
                   "net_out_mean": rng.normal(size=5).astype(np.float32), "net_out_std": rng.uniform(0.5, 2, 5).astype(np.float32)})
    return arrays


def test_gru_step_and_head_match_their_equations():
    rng = np.random.default_rng(1)
    d, n_h, w = 9, 16, 12
    w_i, w_h = rng.normal(size=(3 * n_h, d)).astype(np.float32), rng.normal(size=(3 * n_h, n_h)).astype(np.float32) * 0.3
    b_i, b_h = rng.normal(size=3 * n_h).astype(np.float32), rng.normal(size=3 * n_h).astype(np.float32)
    h = rng.normal(size=n_h)
    want = h.copy()
    gi, gh = np.zeros(3 * n_h), np.zeros(3 * n_h)
    for _ in range(5):
        y = rng.normal(size=d)
        want = gru_reference(y, want, w_i.astype(np.float64), w_h.astype(np.float64), b_i, b_h)
        gru_step(y, h, w_i, w_h, b_i, b_h, gi, gh)
        np.testing.assert_allclose(h, want, atol=1e-9)
    w1, b1 = rng.normal(size=(w, n_h)).astype(np.float32), rng.normal(size=w).astype(np.float32)
    w2, b2 = rng.normal(size=(7, w)).astype(np.float32), rng.normal(size=7).astype(np.float32)
    out, hidden = np.zeros(7), np.zeros(w)
    head(h, w1, b1, w2, b2, hidden, out)
    np.testing.assert_allclose(out, w2 @ np.maximum(w1 @ h + b1, 0) + b2, atol=1e-9)


def test_network_step_is_the_four_kernels_in_one_call():
    """``network_step`` (one dispatch a frame) against standardise, two GRU layers
    and the head called one by one for each of two ensemble members, and their
    mean: the same numbers, a dropout's NaN included."""
    from gaitcast.models.runtime.network import network_step, standardise

    rng = np.random.default_rng(2)
    d, n_h, w, o, members = 9, 16, 12, 7, 2
    f32 = lambda *shape: rng.normal(size=(members,) + shape).astype(np.float32) * 0.3  # noqa: E731
    layers = [(f32(3 * n_h, d), f32(3 * n_h, n_h), f32(3 * n_h), f32(3 * n_h)), (f32(3 * n_h, n_h), f32(3 * n_h, n_h), f32(3 * n_h), f32(3 * n_h))]
    top = (f32(w, n_h), f32(w), f32(o, w), f32(o))
    mean, std = rng.normal(size=d), rng.uniform(0.5, 2.0, d)
    h = np.zeros((members, 2, n_h))
    state = np.zeros((members, 2, n_h))
    scaled, scaled_f, gi, gh, hidden = np.zeros(d), np.zeros(d), np.zeros(3 * n_h), np.zeros(3 * n_h), np.zeros(w)
    out, outs_f, out_f = np.zeros((members, o)), np.zeros((members, o)), np.zeros(o)
    for t in range(6):
        y = rng.normal(size=d)
        if t == 3:
            y[2] = np.nan
        standardise(y, mean, std, scaled)
        for m in range(members):
            gru_step(scaled, h[m, 0], *(a[m] for a in layers[0]), gi, gh)
            gru_step(h[m, 0], h[m, 1], *(a[m] for a in layers[1]), gi, gh)
            head(h[m, 1], *(a[m] for a in top), hidden, out[m])
        network_step(y, mean, std, scaled_f, state, *layers[0], *layers[1], *top, gi, gh, hidden, outs_f, out_f)
        assert np.array_equal(outs_f, out) and np.array_equal(state, h)
        np.testing.assert_allclose(out_f, out.mean(axis=0), rtol=0, atol=1e-15)
    assert not np.allclose(out[0], out[1])  # two members that differ: the mean is a mean


def test_rot6d_to_quat_is_gram_schmidt():
    rng = np.random.default_rng(2)
    six = rng.normal(size=(200, 6))
    q = np.zeros((200, 4))
    rot6d_to_quat(six.ravel(), 200, q)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(quat.to_matrix(q), rot6d_reference(six), atol=1e-9)
    # A rotation matrix's own first two columns give its quaternion back.
    truth = quat.canonical(quat.normalize(rng.normal(size=(50, 4))))
    m = quat.to_matrix(truth)
    rot6d_to_quat(np.concatenate((m[:, :, 0], m[:, :, 1]), axis=1).ravel(), 50, q[:50])
    np.testing.assert_allclose(q[:50], truth, atol=1e-9)


def test_numba_network_equals_jax_forward_to_1e5():
    """The run-time network (numba, one frame at a time) against the training
    framework's forward pass over the whole sequence (JAX, float32): one network,
    and an ensemble of three against the mean of JAX's three outputs."""
    jax = pytest.importorskip("jax", reason="the train extra (JAX) is part of the test extra: pip install -e '.[test]'")
    rng = np.random.default_rng(3)
    joints, phases, inputs = 21, 30, 9
    arrays = random_arrays(rng, inputs, joints, phases, NetworkConfig(hidden=32, head=48), members=3)
    forward, _, _ = build_functions(jax, OutputLayout(joints, phases))
    y = rng.normal(size=(60, inputs)) * arrays["net_y_std"] + arrays["net_y_mean"]
    ys = ((y - arrays["net_y_mean"]) / arrays["net_y_std"]).astype(np.float32)[:, None]
    theirs = []
    for m in range(3):
        params = {layer: {w: arrays[f"{member_prefix(m)}{layer}_{w}"] for w in ("w_i", "w_h", "b_i", "b_h")} for layer in LAYERS}
        params["head"] = {k: arrays[f"{member_prefix(m)}head_{k}"] for k in ("w1", "b1", "w2", "b2")}
        theirs.append(np.asarray(forward(params, ys))[:, 0])
    for members, want in ((1, theirs[0]), (3, np.mean(theirs, axis=0))):
        net = Network(arrays, inputs, joints, phases, members=0 if members == 3 else 1)
        assert net.members == members
        ours = np.stack([net.step(frame).copy() for frame in y])
        assert np.abs(ours - want).max() < 1e-5
        net.reset()
        np.testing.assert_allclose(net.step(y[0]), ours[0], atol=1e-12)  # reset: the same start again
    assert np.abs(theirs[0] - theirs[1]).max() > 0.1  # the members differ


def test_an_ensemble_member_that_does_not_fit_is_refused():
    rng = np.random.default_rng(4)
    arrays = random_arrays(rng, 9, 21, 30, NetworkConfig(hidden=32, head=48), members=2)
    bad = dict(arrays, net1_gru1_w_h=arrays["net1_gru1_w_h"][:, :-1])
    with pytest.raises(ModelError, match="net1_gru1_w_h"):
        Network(bad, 9, 21, 30)
    missing = {k: v for k, v in arrays.items() if k != "net1_head_b1"}
    with pytest.raises(ModelError, match="member 1 is incomplete"):
        Network(missing, 9, 21, 30)
    with pytest.raises(ModelError, match="3 ensemble members"):
        Network(arrays, 9, 21, 30, members=3)


def test_the_losss_forward_kinematics_matches_the_skeletons():
    """The training loss's forward kinematics (JAX, rotation matrices) against the
    skeleton's own (quaternions), hips at the origin: the positions training
    compares are the truth's."""
    jax = pytest.importorskip("jax", reason="the train extra (JAX) is part of the test extra: pip install -e '.[test]'")
    from gaitcast.models.motion import canonical
    rng = np.random.default_rng(4)
    offsets = rng.normal(size=(21, 3)) * 0.2
    q = quat.normalize(rng.normal(size=(5, 21, 4)))
    trans = np.broadcast_to(offsets, (5, 21, 3)).copy()
    trans[:, 0] = 0.0
    _, want = canonical.skeleton(offsets).forward_kinematics(q, trans)
    _, _, fk = build_functions(jax, OutputLayout(21, 1))
    got = np.asarray(fk(quat.to_matrix(q).astype(np.float32), np.broadcast_to(offsets, (5, 21, 3)).astype(np.float32)))
    np.testing.assert_allclose(got, want, atol=1e-5)


@pytest.fixture(scope="module")
def walk_and_run(fixtures):
    """The small model's two training takes, prepared."""
    return prepare_takes([resolve_bvh("sample:walk"), str(fixtures / "bandai_run.bvh")], TrainConfig(holdout=0.0), show_progress=False)


@pytest.fixture(scope="module")
def learned_model(small_model, walk_and_run):
    """The small model with a learned estimator trained for a few steps."""
    pytest.importorskip("jax", reason="the train extra (JAX) is part of the test extra: pip install -e '.[test]'")
    model = copy.deepcopy(small_model[0])
    arrays, summary = train_network(walk_and_run, model, NetworkConfig(hidden=128, head=48, steps=60, batch=8), show_progress=False)
    model.arrays.update(arrays)
    return model, summary


def test_training_lowers_the_loss_and_the_file_keeps_the_network(learned_model, tmp_path):
    model, summary = learned_model
    assert summary["last"]["loss"] < summary["first"]["loss"]
    path = tmp_path / "learned.gcm"
    model.save(str(path))
    loaded = HierarchicalModel.load(str(path))
    assert available_estimators(loaded) == ["hmm", "learned"]
    for name in ("net_gru0_w_i", "net_head_w2"):
        np.testing.assert_array_equal(loaded.arrays[name], model.arrays[name])
    broken = copy.deepcopy(model)
    broken.arrays["net_gru1_w_h"] = broken.arrays["net_gru1_w_h"][:, :-1].copy()
    broken.save(str(tmp_path / "broken.gcm"))
    with pytest.raises(ModelError, match="net_gru1_w_h|gru1_w_h"):
        HierarchicalModel.load(str(tmp_path / "broken.gcm"))


def test_an_ensemble_is_trained_stored_in_float16_and_can_be_run_in_part(learned_model, walk_and_run):
    model, summary = learned_model
    assert members_of(model.arrays) == NetworkConfig.members == 3 and len(summary["last_per_member"]) == 3
    assert model.arrays["net_head_w2"].dtype == np.float16 and model.arrays["net_y_std"].dtype == np.float32
    assert not np.array_equal(model.arrays["net_head_w2"], model.arrays["net1_head_w2"])  # their own random starts
    y = walk_and_run[0].y[:30]
    poses = {}
    for members in (0, 1, 3):
        rec = Reconstructor(model, RuntimeConfig(members=members))
        poses[members] = np.stack([rec.step(frame).rotations.copy() for frame in y])
    np.testing.assert_array_equal(poses[0], poses[3])  # 0: all of them
    assert not np.allclose(poses[1], poses[3])
    with pytest.raises(ModelError, match="4 ensemble members"):
        Reconstructor(model, RuntimeConfig(members=4))


def test_the_learned_estimator_runs_in_the_reconstructor(learned_model, small_model, walk_and_run):
    model, _ = learned_model
    rec = Reconstructor(model, RuntimeConfig())
    assert rec.estimator == "learned"  # auto: the model has one
    assert Reconstructor(model, RuntimeConfig(estimator="hmm")).estimator == "hmm"
    with pytest.raises(ModelError, match="no learned estimator"):
        Reconstructor(small_model[0], RuntimeConfig(estimator="learned"))
    y = walk_and_run[0].y
    for t in range(40):
        pose = rec.step(y[t], 0.0)
    assert np.allclose(np.linalg.norm(pose.rotations, axis=1), 1.0)
    assert abs(pose.phase_posterior.sum() - 1.0) < 1e-9 and 0.0 <= pose.confidence <= 1.0
    assert np.all((pose.contacts >= 0) & (pose.contacts <= 1))
    assert np.isfinite(pose.root_position).all()
    before = pose.confidence
    for _ in range(30):
        pose = rec.step(np.full_like(y[0], np.nan), 0.0)  # a dropout: a pose all the same, the confidence decaying
    assert np.isfinite(pose.rotations).all() and pose.confidence < 0.5 * before


def test_a_learned_step_allocates_no_arrays(learned_model, walk_and_run, step_allocation_peak):
    """As the HMM's step (test_runtime): the peak allocated over 100 steps is numba's
    dispatch of each kernel call (measured 1.35 kB, the same at 32 and 128 units;
    on the bundled default 1.30 kB, and 1.66 kB since the network's kernels are one
    dispatch of 22 arrays, network_step), below the smallest array a mistake could
    make per step (a layer's gates, 3 kB)."""
    peak = step_allocation_peak(Reconstructor(learned_model[0], RuntimeConfig(estimator="learned")), walk_and_run[0].y)
    assert peak < 2048, f"{peak} bytes allocated at the peak of a step"


def familiarity_reference(h: np.ndarray, mean: np.ndarray, whiten: np.ndarray, levels: np.ndarray, share: float) -> float:
    """The familiarity from its definition: the share of calibration frames whose
    squared distance exceeds this one's (levels are their quantiles), over ``share``, at most 1."""
    d2 = float(np.sum((whiten @ (h - mean)) ** 2))
    further = 1.0 - float(np.interp(d2, levels, np.linspace(0.0, 1.0, len(levels))))
    return min(1.0, further / share)


def test_familiarity_is_the_share_of_calibration_frames_further_out():
    rng = np.random.default_rng(4)
    n_h = 16
    mean, whiten = rng.normal(size=n_h), rng.normal(size=(n_h, n_h)) / 4
    calib = rng.normal(size=(5000, n_h)) + mean
    levels = np.quantile(np.sum(((calib - mean) @ whiten.T) ** 2, axis=1), np.linspace(0, 1, 201))
    scratch = np.zeros(n_h)
    for scale in (0.1, 1.0, 1.5, 2.0, 10.0):
        for _ in range(20):
            h = mean + scale * rng.normal(size=n_h)
            assert familiarity(h, mean, whiten, levels, 0.05, scratch) == pytest.approx(familiarity_reference(h, mean, whiten, levels, 0.05), abs=1e-9)
    assert familiarity(mean, mean, whiten, levels, 0.05, scratch) == 1.0
    assert familiarity(mean + 100.0, mean, whiten, levels, 0.05, scratch) == 0.0
    inside = [familiarity(c, mean, whiten, levels, 0.05, scratch) for c in calib[:1000]]
    assert abs(np.mean(np.array(inside) < 1.0) - 0.05) < 0.02  # the outer 5 % of known frames, and only they, lose confidence


def test_the_confidence_falls_on_motion_unlike_the_training_takes(learned_model, walk_and_run, tmp_path):
    """The familiarity (novelty statistics from training) leaves the confidence on
    the training takes nearly as it is and takes it down on a sensor stream unlike
    any of them (the same walk, its sensor turned upside down and shaken)."""
    model, summary = learned_model
    assert summary["novelty_calibration_takes"] == 2 and summary["novelty_calibrated_on"].startswith("training takes")  # no validation takes here
    assert np.all(np.diff(model.arrays["net_novelty_levels"]) >= 0)
    net = Network(model.arrays, walk_and_run[0].y.shape[1], int(model.meta["pose_features"]["rotations"]) // 4, len(model.meta["phases"]))
    on_run = novelty_arrays(net, walk_and_run, walk_and_run[1:])  # calibrated on one take: the same states, other levels
    np.testing.assert_allclose(on_run["net_novelty_mean"], model.arrays["net_novelty_mean"], atol=1e-6)
    assert not np.allclose(on_run["net_novelty_levels"], model.arrays["net_novelty_levels"])
    y = walk_and_run[0].y
    strange = y.copy()
    strange[:, :3] = -3.0 * y[:, [1, 2, 0]]
    strange[:, 3:6] = 4.0 * y[:, 3:6]

    def mean_confidence(frames, novelty):
        rec = Reconstructor(model, RuntimeConfig(novelty=novelty))
        return np.mean([rec.step(f, 0.0).confidence for f in frames])

    known, odd = (mean_confidence(y, True), mean_confidence(y, False)), (mean_confidence(strange, True), mean_confidence(strange, False))
    assert known[0] > 0.85 * known[1]
    assert odd[0] < 0.5 * odd[1]
    broken = copy.deepcopy(model)
    del broken.arrays["net_novelty_whiten"]
    broken.save(str(tmp_path / "broken.gcm"))
    with pytest.raises(ModelError, match="novelty statistics are incomplete"):
        HierarchicalModel.load(str(tmp_path / "broken.gcm"))


def test_train_learned_writes_a_model_that_info_and_evaluate_use(tmp_path, fixtures):
    """The commands as a user runs them: train --learned, info, evaluate with a
    --compare variant; bad settings are configuration errors (exit 78)."""
    import json
    import subprocess
    import sys

    run = lambda *a: subprocess.run([sys.executable, "-m", "gaitcast", *a], capture_output=True, text=True, timeout=600)  # noqa: E731
    out = tmp_path / "learned.gcm"
    takes = ["sample:walk", str(fixtures / "bandai_run.bvh")]
    trained = run("train", "--bvh", *takes, "--holdout", "0", "--learned", "--network-steps", "20", "--network-members", "2", "-o", str(out), "--json")
    assert trained.returncode == 0, trained.stderr
    summary = json.loads(trained.stdout)
    assert summary["learned_estimator"]["config"]["steps"] == 20
    info = json.loads(run("info", "--model", str(out), "--json").stdout)
    assert info["estimators"] == ["hmm", "learned"] and info["learned_estimator"]["frames"] > 0
    report = run("evaluate", "--model", str(out), "--bvh", "sample:walk", "--no-baselines", "--compare", "paper:estimator=hmm,reactive=true,candidates=phase", "--json")
    assert report.returncode == 0, report.stderr
    r = json.loads(report.stdout)
    assert r["estimator"] == "learned" and set(r["variants"]) == {"learned", "hmm", "paper"}
    assert r["overall"] == r["variants"]["learned"]["overall"]
    assert r["variants"]["paper"]["overall"]["frames"] == r["overall"]["frames"]
    for bad in (["--compare", "x:reactive=maybe,foo=1"], ["--compare", "nocolon"], ["--estimator", "learned", "--model", "bandai-nc"]):
        args = ["evaluate", "--bvh", "sample:walk", "--no-baselines"] + bad
        if "--model" not in bad:
            args += ["--model", str(out)]
        failed = run(*args)
        assert failed.returncode == 78 and "Traceback" not in failed.stderr, (bad, failed.stderr)
    assert run("train", "--bvh", *takes, "--learned", "--network-steps", "0", "-o", str(tmp_path / "x.gcm")).returncode == 78
    assert run("train", "--bvh", *takes, "--learned", "--network-members", "0", "-o", str(tmp_path / "x.gcm")).returncode == 78
    assert members_of(HierarchicalModel.load(str(out)).arrays) == 2


def test_the_axial_sign_augmentation_flips_only_the_rate_about_the_shin():
    rng = np.random.default_rng(5)
    y = rng.normal(size=(20, 64, 9)).astype(np.float32)
    plain = NetworkConfig(misalign_deg=0.0, gyro_bias=0.0, accel_scale=0.0)
    np.testing.assert_array_equal(augment(y, np.random.default_rng(0), plain), y)
    out = augment(y, np.random.default_rng(0), NetworkConfig(misalign_deg=0.0, gyro_bias=0.0, accel_scale=0.0, axial_sign=True))
    np.testing.assert_array_equal(np.delete(out, 4, axis=2), np.delete(y, 4, axis=2))
    sign = out[:, :, 4] / y[:, :, 4]
    np.testing.assert_allclose(np.abs(sign), 1.0)
    assert np.all(sign == sign[:1]) and 0 < np.mean(sign[0] > 0) < 1  # one sign per window, both drawn


def _two_takes(long: int, short: int, window: int, phase: np.ndarray) -> Sequences:
    """Sequences' bookkeeping (no features) of a ``long``-frame take then a ``short`` one."""
    end = np.concatenate([np.full(long, long), np.full(short, long + short)])
    take = np.concatenate([np.zeros(long, np.int64), np.ones(short, np.int64)])
    starts = np.concatenate([np.arange(0, max(long - window + 1, 1)), np.arange(long, long + max(short - window + 1, 1))])
    return Sequences(*(None,) * 6, phase=phase, take=take, offsets=None, end=end, starts=starts)


def test_windows_give_every_take_s_frames_the_same_weight():
    # A take shorter than the window has one start: drawn like every other start,
    # its 6 frames would weigh 1/10 of a long take's.
    window, data = 10, _two_takes(400, 6, 10, np.full(406, -1, np.int32))
    assert window_weights(data, [("walk", "IC-LR")], window, 0.0, "starts") is None  # every start alike, as before
    live = np.minimum(window, data.end[data.starts] - data.starts)
    for draw, short_share in (("frames", 6 / 406), ("starts", 6 / (391 * 10 + 6))):
        p = window_weights(data, [("walk", "IC-LR")], window, 0.0, draw)
        p = np.full(len(live), 1 / len(live)) if p is None else p
        frames_drawn = np.bincount(data.take[data.starts], weights=p * live)  # expected live frames per take
        assert frames_drawn[1] / frames_drawn.sum() == pytest.approx(short_share)
    with pytest.raises(ConfigError, match="draw 'take'"):
        window_weights(data, [("walk", "IC-LR")], window, 0.0, "take")


def test_balanced_windows_draw_each_behaviour_as_often():
    # A take of 280 frames of walking phases, 20 in no segment and 60 of running,
    # then a 6-frame take of running: one behaviour across takes of unlike weights.
    phases = [("walk", "IC-LR"), ("walk", "LR-MST"), ("run", "flight-1")]
    phase = np.concatenate([np.arange(280) % 2, np.full(20, -1), np.full(60, 2), np.full(6, 2)]).astype(np.int32)
    data = _two_takes(360, 6, 10, phase)
    starts, end = data.starts, data.end
    label = np.array([0, 0, 1, 2])[phase[np.minimum(starts + 5, end[starts] - 1)]]
    for draw in ("frames", "starts"):
        base = window_weights(data, phases, 10, 0.0, draw)
        base = np.full(len(starts), 1 / len(starts)) if base is None else base
        n = np.bincount(label, weights=base, minlength=3)
        for balance, shares in ((1.0, [1 / 3] * 3), (0.5, np.sqrt(n) / np.sqrt(n).sum())):
            p = window_weights(data, phases, 10, balance, draw)
            assert p.shape == starts.shape and abs(p.sum() - 1.0) < 1e-12
            np.testing.assert_allclose(np.bincount(label, weights=p, minlength=3), shares)
