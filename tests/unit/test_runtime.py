"""The Reconstructor: posterior, robustness over long and broken input, behaviour
changes, no allocation per frame, and the evaluate command on real takes."""

import json

import numpy as np
import pytest

from gaitcast.cli import main as cli
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.learning.training import TrainConfig, prepare_take
from gaitcast.models.motion.samples import resolve_bvh, resolve_model
from gaitcast.models.runtime.reconstructor import Reconstructor, RuntimeConfig, phase_spread


@pytest.fixture(scope="module")
def default_model():
    return HierarchicalModel.load(resolve_model("default"))


@pytest.fixture(scope="module")
def walk_and_run(fixtures):
    walk = prepare_take(resolve_bvh("sample:walk"), 0, TrainConfig())
    run = prepare_take(str(fixtures / "bandai_run.bvh"), 1, TrainConfig())
    return walk, run


@pytest.mark.parametrize("config", [RuntimeConfig(window=5), RuntimeConfig(variant="window", window=5), RuntimeConfig(reactive=True, candidates="phase")],
                         ids=["online", "window", "reactive-phase"])
def test_posteriors_sum_to_one_and_poses_are_unit_quaternions(small_model, walk_and_run, config):
    model, _ = small_model
    rec = Reconstructor(model, config)
    for y in walk_and_run[0].y[:60]:
        pose = rec.step(y)
        assert rec._alpha.sum() == pytest.approx(1.0)
        assert pose.phase_posterior.sum() == pytest.approx(1.0)
        assert np.linalg.norm(pose.rotations, axis=1) == pytest.approx(np.ones(rec.num_joints))
        assert 0.0 <= pose.confidence <= 1.0 and np.all((pose.contacts >= 0) & (pose.contacts <= 1))


def test_the_regression_corrects_the_hips_and_legs_only_by_default(default_model, walk_and_run):
    """``regression_joints="legs"``: the hips, legs and root columns as with the
    regression on every joint, the other joints as with no regression at all."""
    groups = default_model.joint_groups()
    legs = np.concatenate([groups["legs"], [default_model.joint_index("hips")]])
    upper = np.concatenate([groups[g] for g in ("spine_head", "arms", "hands") if len(groups[g])])
    upper = upper[upper != default_model.joint_index("hips")]
    recs = {name: Reconstructor(default_model, RuntimeConfig(estimator="hmm", **kw)) for name, kw in {
        "legs": {}, "all": {"regression_joints": "all"}, "none": {"regression": False}}.items()}
    differs = 0.0
    for y in walk_and_run[0].y[:40]:
        poses = {name: rec.step(y) for name, rec in recs.items()}
        rot = {name: pose.rotations.copy() for name, pose in poses.items()}
        np.testing.assert_allclose(rot["legs"][legs], rot["all"][legs], atol=1e-9)
        np.testing.assert_allclose(rot["legs"][upper], rot["none"][upper], atol=1e-9)
        assert poses["legs"].root_height == pytest.approx(poses["all"].root_height, abs=1e-12)
        differs = max(differs, float(np.abs(rot["all"][upper] - rot["none"][upper]).max()))
    assert differs > 1e-3  # the regression does move the upper body when asked to
    with pytest.raises(ValueError, match="regression_joints"):
        RuntimeConfig(regression_joints="arms")


@pytest.mark.parametrize("which", ["default", "small"])
def test_phase_spread_is_each_phases_residual_spread_over_the_models(which, default_model, small_model):
    model = default_model if which == "default" else small_model[0]
    a = model.arrays
    phase = a["segment_phase"][a["state_segment"]]
    residual = a["state_y"].astype(np.float64) - a["gauss_mu_y"][a["phase_gauss_start"][phase] + a["state_frame"]]
    total = np.maximum(residual.std(axis=0), 1e-3)
    got = phase_spread(model)
    assert got.shape == (len(a["phase_next"]), a["state_y"].shape[1])
    segments = np.bincount(a["segment_phase"], minlength=len(got))
    for p in range(len(got)):
        rows = residual[phase == p]
        want = np.maximum(rows.std(axis=0), 1e-3) / total if segments[p] >= 3 else np.ones(len(total))
        np.testing.assert_allclose(got[p], want, rtol=1e-4, err_msg=model.meta["phases"][p])
    if which == "small":  # two takes: some phases have fewer than 3 segments, and they get 1
        assert np.any(segments < 3) and np.all(got[segments < 3] == 1.0)
    else:
        behaviour = np.array([b for b, _ in model.meta["phases"]])
        assert got[behaviour == "run", :3].mean() > 1.3 * got[behaviour == "walk", :3].mean()  # a running shin's accelerations spread wider


def test_emission_widths_differ_by_phase_and_respect_the_mount_tolerance(default_model):
    names = default_model.meta["imu_features"]["names"]
    up = [i for i, name in enumerate(names) if name.startswith("up_")]
    widths = 1.0 / Reconstructor(default_model, RuntimeConfig(estimator="hmm", mount_tolerance_deg=6.0))._inv_sigma  # (Q, D)
    assert widths[:, up].min() >= np.sin(np.radians(6.0)) - 1e-12
    assert widths[:, 0].max() > 1.3 * widths[:, 0].min()  # phases differ (phase_widths 0.5)
    single = 1.0 / Reconstructor(default_model, RuntimeConfig(estimator="hmm", phase_widths=0.0))._inv_sigma
    np.testing.assert_allclose(single, np.broadcast_to(single[0], single.shape))  # 0: one width for all


def test_an_hour_of_input_with_dropouts_stays_finite_and_recovers(small_model, walk_and_run):
    """108,000 frames (an hour at 30 Hz) of real features with noise, runs of zeros
    (a sensor that reads nothing) and NaN frames (no data)."""
    model, _ = small_model
    seed = 11
    rng = np.random.default_rng(seed)
    walk = walk_and_run[0].y
    rec = Reconstructor(model)
    n = 108_000
    bad = 0
    for t in range(n):
        y = walk[t % len(walk)] + 0.2 * rng.normal(size=walk.shape[1])
        if t % 9000 < 90:
            y = np.zeros_like(y)  # a 3 s dropout every 5 minutes
        elif t % 7919 == 0:
            y = np.full_like(y, np.nan)
        pose = rec.step(y)
        if not (np.isfinite(pose.rotations).all() and np.isfinite(pose.root_position).all() and np.isfinite(rec._alpha).all()):
            bad += 1
    assert bad == 0, f"seed {seed}"
    # After the hour, 4 s of clean walking (the take's first second is before its
    # first modelled cycle) are followed again: the hour is forgotten, pose and
    # confidence are a fresh reconstructor's. (How confident that is depends on the
    # model and on the take's simulated mounting, which is not this test's subject.)
    fresh = Reconstructor(model)
    for y in walk[60:180]:
        pose, expected = rec.step(y), fresh.step(y)
    assert np.abs(np.abs((pose.rotations * expected.rotations).sum(axis=1)) - 1.0).max() < 1e-6
    assert pose.confidence == pytest.approx(expected.confidence, abs=1e-4)  # its 0.3 s smoothing keeps ~1e-6 of the start


def test_a_dropout_is_survived_and_followed_by_recovery(default_model, walk_and_run):
    """The HMM's confidence drops for a sensor reading zeros (no gravity: nothing
    like its templates). The learned estimator's own confidence does not (README:
    a shortfall); for missing frames (NaN) both decay (test_network)."""
    walk = walk_and_run[0].y
    rec = Reconstructor(default_model, RuntimeConfig(estimator="hmm"))
    for y in walk[:60]:
        rec.step(y)
    before = rec.step(walk[60]).confidence
    for _ in range(90):
        pose = rec.step(np.zeros(walk.shape[1]))
        assert np.isfinite(pose.rotations).all()
    dropped = pose.confidence
    for y in walk[61:121]:
        pose = rec.step(y)
    assert dropped < 0.5 * before and pose.confidence > 0.7 * before  # 2 s of the walk again: most of it back


@pytest.mark.parametrize("name", ["bandai-nc", "default"])
def test_a_walk_to_run_change_mid_stride_is_followed_within_half_a_second(name, walk_and_run):
    """On the bundled Bandai walk and run. ``bandai-nc`` knows that session and holds
    the run; ``default`` (CMU only, little running in it) never saw this person or
    session: it leaves walking in time but spreads the run over run, jump and hop."""
    model = HierarchicalModel.load(resolve_model(name))
    walk, run = walk_and_run
    # Cut the walk mid-stride (between two right heel strikes) and splice a run in.
    strides = [s for s in walk.segments if s.behaviour == "walk" and s.phase == 4]
    cut = strides[len(strides) // 2].start
    y = np.concatenate((walk.y[:cut], run.y[5:]))  # the run fixture is 40 frames (1.3 s)
    rec = Reconstructor(model, RuntimeConfig(estimator="hmm"))
    behaviours = model.meta["behaviours"]
    phase_beh = [behaviours[b] for b in model.arrays["phase_behaviour"]]
    leading = []
    for t, yt in enumerate(y):
        post = rec.step(yt).phase_posterior
        mass = {}
        for p, b in zip(post, phase_beh):
            mass[b] = mass.get(b, 0.0) + p
        leading.append(max(mass, key=mass.get))
    # Walking before the cut, straight or turning: to a shin sensor a gentle turn
    # is much like a straight stride, and with take continuity the belief may stay
    # with one turning take's strides (README, "Reconstruction at runtime").
    assert sum(b in ("walk", "turn-left", "turn-right") for b in leading[cut - 5 : cut]) >= 4
    first_run = next(t for t in range(cut, len(y)) if leading[t] == "run")
    assert first_run - cut <= 15, f"run recognised {first_run - cut} frames after the change"
    # The fixture's complete running cycles end at its last run segment; after it the take slows.
    end = cut + max(seg.stop for seg in run.segments if seg.behaviour == "run") - 5
    settled = leading[cut + 15 : end]  # from half a second after the change
    assert len(settled) >= 5, leading[cut:]
    if name == "bandai-nc":
        assert settled.count("run") >= 0.8 * len(settled), f"after the change: {leading[cut:]}"
    else:
        assert not any(b in ("walk", "turn-left", "turn-right", "stand") for b in settled), f"after the change: {leading[cut:]}"


@pytest.mark.parametrize("config", [RuntimeConfig(estimator="hmm"), RuntimeConfig(estimator="hmm", foot_cleanup=True, blend_half_life=0.1),
                                    RuntimeConfig(estimator="hmm", variant="window", window=5), RuntimeConfig(estimator="hmm", reactive=True, candidates="phase")],
                         ids=["online", "cleanup-blend", "window", "reactive-phase"])
def test_a_step_allocates_no_arrays(default_model, walk_and_run, config, step_allocation_peak):
    """The peak of everything allocated during 100 steps, above what was live
    before: a Pose object and a few floats each step, and numba's dispatch of
    each kernel call (about 50-80 bytes per array argument: measured in a plain
    process 1.5 kB online, 1.6 kB for the window variant), no array buffers (the smallest per-step one a
    mistake could copy, the K candidates' IMU features, is 2.3 kB; their poses 26 kB)."""
    peak = step_allocation_peak(Reconstructor(default_model, config), walk_and_run[0].y)
    assert peak < 2048, f"{peak} bytes allocated at the peak of a step"


def test_evaluate_reports_model_and_baselines_on_the_same_frames(small_model, fixtures, tmp_path, capsys):
    """A model of the walk and the run, evaluated on them: the JSON shape, the
    metric keys and the joint groups; the baselines find the training takes."""
    model, _ = small_model
    path = tmp_path / "small.gcm"
    model.save(str(path))
    walk = resolve_bvh("sample:walk")
    run = str(fixtures / "bandai_run.bvh")
    # Its training takes are not beside the evaluated file: a clear error.
    assert cli(["evaluate", "--model", str(path), "--bvh", walk, "--json"]) != 0
    assert "the baselines need them" in capsys.readouterr().err
    code = cli(["evaluate", "--model", str(path), "--bvh", walk, run, "--json", "--no-baselines", "--label", r"^(\w+?)_", "--plot", str(tmp_path / "plots")])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["frames"] == report["overall"]["frames"] > 100
    for key in ("mpjpe_cm", "mpjpe_heading_cm", "angle_deg", "jitter", "root_speed_error", "phase_agreement", "phase_agreement_1f", "confidence", "by_group"):
        assert key in report["overall"], key
    assert report["overall"]["phase_agreement_1f"] >= report["overall"]["phase_agreement"]
    assert set(report["overall"]["by_group"]) == {"legs", "spine_head", "arms", "hands"}
    assert sum(v["frames"] for v in report["by_label"].values()) == report["frames"]
    assert 0 < report["overall"]["mpjpe_cm"] < 30
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [f"{label}.png" for label in sorted(report["by_label"])]


def test_evaluate_with_baselines(fixtures, tmp_path, capsys):
    """Train with a validation take so the baselines can be chosen, then evaluate."""
    src = fixtures / "bandai_run.bvh"
    walk = resolve_bvh("sample:walk")
    for name in ("run_a_001.bvh", "run_b_002.bvh"):
        (tmp_path / name).write_bytes(src.read_bytes())
    (tmp_path / "walk_003.bvh").write_bytes(open(walk, "rb").read())
    model_path = tmp_path / "m.gcm"
    assert cli(["train", "--bvh", *[str(tmp_path / n) for n in ("run_a_001.bvh", "run_b_002.bvh", "walk_003.bvh")], "-o", str(model_path), "--holdout", "0.34", "--json"]) == 0
    capsys.readouterr()
    assert cli(["evaluate", "--model", str(model_path), "--bvh", str(tmp_path / "walk_003.bvh"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["baselines"]) == {"nearest_neighbour", "knn_blend", "mean_pose"}
    for b in report["baselines"].values():
        assert b["overall"]["frames"] == report["frames"]
        assert b["overall"]["mpjpe_cm"] > 0
    assert report["baseline_choice"]["nearest_neighbour"]["k"] == 1


def test_evaluate_refuses_a_bad_label_and_a_missing_file(capsys):
    assert cli(["evaluate", "--bvh", "x.bvh", "--label", "(", "--no-baselines"]) == 78
    assert "not a regular expression" in capsys.readouterr().err
    assert cli(["evaluate", "--bvh", "/nonexistent/take.bvh", "--no-baselines"]) != 0
    assert "take.bvh" in capsys.readouterr().err


def test_heading_filter_removes_the_drift_of_biased_yaw_deltas():
    """A body turning at 0.5 rad/s, its predicted yaw deltas 10 % too small; the
    sensor's yaw says the truth (plus an unknown offset the filter learns)."""
    from gaitcast.models.runtime.reconstructor import HeadingFilter

    truth = 0.5 / 30 * np.arange(600)
    sensor = truth + 1.234  # the sensor's world has another zero
    rel = np.zeros(600)  # the shin points where the body does
    integrate_only, fused = HeadingFilter(gain=0.0), HeadingFilter(gain=0.15)
    for f in (integrate_only, fused):
        f.reset(truth[0])
        for t in range(600):
            h = f.step(0.9 * 0.5 / 30, sensor[t], np.cos(rel[t]), np.sin(rel[t]))
        f.final = h
    assert abs(integrate_only.final - truth[-1]) > 0.9  # 10 % of 20 s at 0.5 rad/s: 1 rad
    assert abs(fused.final - truth[-1]) < 0.05


def test_a_tiled_model_is_consistent_and_behaves_like_the_original(small_model, walk_and_run):
    model, _ = small_model
    big = model.tiled(3)
    assert big.inconsistency() is None and big.num_states == 3 * model.num_states
    a, b = Reconstructor(model), Reconstructor(big)
    for y in walk_and_run[0].y[:40]:
        pa, pb = a.step(y), b.step(y)
    # Three identical copies split the mass evenly: the same phase posterior, to the
    # rounding of sums taken over three times the states (1e-9 to 1e-8 after 40 frames).
    np.testing.assert_allclose(pa.phase_posterior, pb.phase_posterior, atol=1e-8)


@pytest.mark.parametrize("dof", [1, 2, 3, 8, 9, 12])
def test_chi2_survival_matches_scipy(dof):
    from scipy.stats import chi2

    from gaitcast.models.runtime.reconstructor import chi2_survival

    x = np.linspace(0.0, 40.0 * dof, 2001)
    assert np.abs(chi2_survival(x, dof) - chi2.sf(x, dof)).max() < 1e-12


def test_take_continuity_reaches_the_forward_pass(default_model, walk_and_run):
    """The setting reaches the plan and changes which segments carry the mass,
    so the pose (the bundled model has many takes per phase)."""
    walk = walk_and_run[0].y[:60]
    poses = {}
    for c in (0.0, 0.95):
        rec = Reconstructor(default_model, RuntimeConfig(estimator="hmm", take_continuity=c))
        for y in walk:
            poses[c] = rec.step(y).rotations.copy()
        split = rec._plan[4]  # the plan's shares of leaving mass: next phase, next phase within the take, ...
        within = split[:, 1] > 0  # segments whose take has a segment of the next phase (short clips' last ones do not)
        assert within.mean() > 0.5 if c else not within.any()
        np.testing.assert_allclose(split[within, 1], c * (split[within, 0] + split[within, 1]))
    assert np.abs(poses[0.0] - poses[0.95]).max() > 1e-3
    with pytest.raises(ValueError, match="take_continuity"):
        RuntimeConfig(take_continuity=1.5)


def test_root_delta_integrates_to_root_position_exactly(default_model, walk_and_run):
    """The wire's root_delta is the change of root_position in the last frame's
    heading frame, the vertical part included (it used to be the model's predicted
    rise, which drifted from root_position.y by centimetres), also across a
    re-anchor, where it is the change from the anchor."""
    rec = Reconstructor(default_model)
    walk = np.concatenate([walk_and_run[0].y, walk_and_run[1].y])
    position, heading = rec.root_position.copy(), rec.heading
    worst = 0.0
    for i, y in enumerate(walk[:300]):
        if i == 150:
            rec.re_anchor(np.array([2.0, 0.5, -1.0]), 1.0)
            position, heading = np.array([2.0, 0.5, -1.0]), 1.0
        pose = rec.step(y)
        f, left, up = pose.root_delta
        s, c = np.sin(heading), np.cos(heading)
        position = position + np.array([f * s + left * c, up, f * c - left * s])
        heading += pose.yaw_delta
        worst = max(worst, float(np.abs(position - pose.root_position).max()))
        assert heading == pytest.approx(pose.heading, abs=1e-12)
    assert worst < 1e-9
    assert np.abs(rec.root_position[[0, 2]] - [2.0, -1.0]).max() > 0.1  # it walked away from the anchor


def test_the_default_models_hmm_names_the_demo_walks_phases(default_model, walk_and_run):
    """The bundled walk (another corpus, a person the model never saw) through the
    default model's HMM: walking phases among those it reports (the demo's take)."""
    rec = Reconstructor(default_model, RuntimeConfig(estimator="hmm"))
    seen = {rec.phases[rec.step(y, 0.0).phase] for y in walk_and_run[0].y[:180]}
    assert sum(p.startswith(("walk/", "turn-")) for p in seen) >= 3, seen


def test_settings_that_would_do_nothing_or_the_wrong_thing_are_refused():
    from gaitcast.errors import ConfigError
    from gaitcast.models.evaluation.cmd_evaluate import parse_variant

    with pytest.raises(ValueError, match="online variant only"):
        RuntimeConfig(reactive=True, variant="window")
    with pytest.raises(ValueError, match="candidates"):
        RuntimeConfig(candidates="best")
    base = RuntimeConfig()
    assert parse_variant("p:reactive=true,k=8,emission_factor=none,estimator=hmm", base)[1] == RuntimeConfig(reactive=True, k=8, emission_factor=None, estimator="hmm")
    for bad, why in (("p:reactive=maybe", "not true or false"), ("p:k=2.5", "not an integer"), ("p:heading_gain=fast", "not a number"),
                     ("hmm:k=8", "names a run"), ("knn_blend:k=8", "names a run"), ("p:nope=1", "KEY=VALUE"), ("p:reactive=true,variant=window", "online variant")):
        with pytest.raises(ConfigError, match=why):
            parse_variant(bad, base)


def test_train_records_its_anti_alias_filter_and_floor_window(tmp_path, capsys):
    """--anti-alias 0 and --floor-window 0 make a model of before 2026-12-20's kind
    (and say so in the file); a cutoff the 200 Hz virtual sensor cannot carry is refused."""
    out = tmp_path / "old-kind.gcm"
    assert cli(["train", "--bvh", "sample:walk", "--holdout", "0", "--anti-alias", "0", "--floor-window", "0", "--motion-cutoff", "6", "-o", str(out), "--json"]) == 0
    config = TrainConfig.of_model(HierarchicalModel.load(str(out)))
    assert config.features.anti_alias_hz == 0.0 and config.segmentation.contacts.floor_window == 0.0 and config.motion_cutoff_hz == 6.0  # not the default: recorded
    assert config.sensor == "realistic"  # the default since then
    assert cli(["train", "--bvh", "sample:walk", "--anti-alias", "150", "-o", str(tmp_path / "x.gcm")]) == 78
    assert "below 100 Hz" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:  # a window holding no stance would take every still frame for the floor
        cli(["train", "--bvh", "sample:walk", "--floor-window", "0.1", "-o", str(tmp_path / "x.gcm")])
    assert e.value.code == 2 and "at least 0.5 s" in capsys.readouterr().err
    for flag, value in (("--only-folds", "1"), ("--hold-out-behaviour", "run")):
        assert cli(["evaluate", "--bvh", "sample:walk", flag, value, "--no-baselines"]) == 78
        assert f"{flag}: only with --cross-validate" in capsys.readouterr().err


def test_phase_agreement_within_a_frame_forgives_a_boundary_one_frame_off():
    from gaitcast.models.evaluation.scoring import phase_sums

    truth = [None, None] + ["walk/IC-LR"] * 3 + ["walk/LR-MST"] * 4 + ["walk/MST-TST"] * 4 + [None]
    late = truth[:2] + ["stand/stand"] + truth[2:-1]  # every boundary one frame late
    assert phase_sums(truth, truth) == {"phase_agreement": (11, 11), "phase_agreement_1f": (11, 11)}
    one = phase_sums(truth, late)
    assert one["phase_agreement"] == (8, 11) and one["phase_agreement_1f"] == (10, 11)  # the wrong behaviour at the start counts
    two = phase_sums(truth, truth[:2] + ["stand/stand"] * 2 + truth[2:-2])
    assert two["phase_agreement_1f"][0] < 10
