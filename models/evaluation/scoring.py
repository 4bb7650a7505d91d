"""Evaluation of a model on BVH takes, with baselines on the same frames.

For every take: the shin IMU is synthesised exactly as the emulator would stream
it (the model's sensor placement, the native rate, the chosen noise level and
misalignment, decimation to 30 Hz), the :class:`~gaitcast.models.runtime.reconstructor.Reconstructor`
runs frame by frame, and its output is scored against the take's own poses. The
model's own estimator is the report's ``overall``; every estimator the model has
and each runtime setting asked for (``EvalConfig.variants``) is scored beside it on
the same frames (``variants``). The
reconstructed root is anchored to the take's at frame 0 (position and heading) and
then integrated from the predicted root deltas, as a user re-anchors once.

Metrics (every one over the body's joints; joints above the hips, which the
features fold into the hips, are left out, and so are the hips themselves from
the position errors, where their error is zero by construction). Both poses are put through the same
forward kinematics, the take's own skeleton:

- ``mpjpe_cm``: mean per-joint position error, global root position removed;
- ``mpjpe_heading_cm``: the same in each pose's own heading frame (heading drift removed);
- ``angle_deg``: mean angle between the global joint rotations;
- ``jitter``: mean jerk of the root-relative joint positions, m/s^3 (the take's own
  is ``jitter_truth``);
- ``root_speed_error``: mean absolute error of the horizontal root speed, m/s;
- ``phase_agreement``: share of the frames with a gait phase in the take's own
  segmentation where the most probable phase is that phase; ``phase_agreement_1f``
  the same where it is the take's phase of this frame, the one before or the one
  after (a phase boundary placed one frame off: a walking phase lasts 3 to 5);
- ``confidence``: mean per-frame confidence; ``frames``.

``by_group`` splits ``mpjpe_cm`` by joint group (legs, spine and head, arms,
hands). Baselines (same frames, same metrics, same pipeline from pose features to
joints, without blending or foot clean-up):

- ``nearest_neighbour``: the training frame whose last-W IMU window (scaled by
  the model's emission widths) is nearest;
- ``knn_blend``: the K nearest such frames, weighted by inverse distance;
- ``mean_pose``: the training set's mean pose, walking at its mean speed.

The baselines' database is the model's own training takes (found by name and
checked by hash, in and below the given folders), less any take being scored; W and
K are chosen on the model's validation takes that are not scored, or, when all of
them are, on every tenth training take (left out of the database while choosing):
never on the frames they are scored on.
"""

from __future__ import annotations

import dataclasses
import os
import re
import zlib
from dataclasses import asdict, dataclass, field

import numpy as np

from gaitcast.errors import DataError, ModelError
from gaitcast.models import quat
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.learning.segmentation import PHASES, Segmentation
from gaitcast.models.learning.training import TrainConfig, file_sha256, take_signals
from gaitcast.models.motion import canonical
from gaitcast.models.motion.retarget import load_take
from gaitcast.models.motion.skeleton import Skeleton
from gaitcast.models.progress import progress
from gaitcast.models.runtime.reconstructor import PoseColumns, Reconstructor, RootMotion, RuntimeConfig, available_estimators, phase_names, resolve_estimator
from gaitcast.models.sensor.features import FRAME_RATE
from gaitcast.models.sensor.virtual_imu import NoiseModel

DEFAULT_LABEL = r"^(.*?)_?\d*$"
"""The file name (without extension) up to a trailing number."""
BASELINES = ("nearest_neighbour", "knn_blend", "mean_pose")
W_GRID = (1, 4, 8, 15)
K_GRID = (4, 8, 16)


@dataclass
class TakeData:
    """One take prepared for scoring (30 Hz)."""

    path: str
    label: str
    y: np.ndarray  # (F, D) IMU features
    yaw: np.ndarray  # (F,) the sensor's yaw, radians
    x: np.ndarray  # (F, X) pose features (from prepare_takes: the model's layout, rotations on its hemispheres)
    skeleton: Skeleton
    translations: np.ndarray  # (F, J, 3) the take's local translations
    truth_rot: np.ndarray  # (F, J, 4) global rotations
    truth_pos: np.ndarray  # (F, J, 3) global positions
    heading: np.ndarray  # (F,)
    phase_names: list = field(default_factory=list)  # per frame: "behaviour/phase" or None


@dataclass
class Prediction:
    """A method's output for one take."""

    rotations: np.ndarray  # (F, J, 4) local, hips heading-free
    root: np.ndarray  # (F, 3) world hips position
    heading: np.ndarray  # (F,)
    phases: list | None = None  # per frame "behaviour/phase"
    confidence: np.ndarray | None = None  # (F,)
    posterior: np.ndarray | None = None  # (F, P)


def label_of(path: str, pattern: str = DEFAULT_LABEL) -> str:
    """The behaviour label of a file: the first group of ``pattern`` matched
    against its name without extension (the whole name if it does not match)."""
    stem = os.path.splitext(os.path.basename(path))[0]
    m = re.search(pattern, stem)
    return m.group(1) if m and m.groups() and m.group(1) else stem


def find_training_files(model: HierarchicalModel, search_dirs: list[str], which: str = "train_files",
                        hint: str = "the baselines need them: pass --train-dir, or --no-baselines") -> list[str]:
    """The model's training (or validation) takes on this machine, by name and hash,
    searched for in ``search_dirs`` and every folder below them (a corpus with a
    folder per subject); ``hint``: what the error for a missing take tells the user to do.

    Raises
    ------
    DataError
        A take is missing from every directory or its content differs.
    """
    by_name: dict[str, list[str]] = {}
    for d in search_dirs:
        for root, dirs, files in os.walk(d):
            dirs.sort()
            for f in sorted(files):
                by_name.setdefault(f, []).append(os.path.join(root, f))
    found = []
    for entry in model.meta.get("provenance", {}).get(which, []):
        candidates = by_name.get(entry["file"], [])
        if not candidates:
            raise DataError(f"{entry['file']}: one of the model's {which.replace('_', ' ')} is not in {', '.join(search_dirs) or 'any directory'} or below ({hint})")
        match = next((c for c in candidates if file_sha256(c) == entry["sha256"]), None)
        if match is None:
            raise DataError(f"{candidates[0]}: differs from the file the model was trained on (sha256 mismatch)")
        found.append(match)
    return found


def _model_layout(model: HierarchicalModel, x: np.ndarray) -> np.ndarray:
    """A take's pose features (:func:`pose_columns`) in the model's layout and
    hemispheres, (F, X)."""
    pf_meta = model.meta["pose_features"]
    x = x[:, : sum(v for k, v in pf_meta.items() if k != "order")]  # older models store fewer columns
    ref = model.arrays["rotation_reference"].astype(np.float64)
    n, n_rot = len(x), ref.size
    x[:, :n_rot] = quat.align_hemisphere(x[:, :n_rot].reshape(n, -1, 4), ref).reshape(n, n_rot)
    return x


def phase_labels(segmentation: Segmentation) -> list[str | None]:
    """Per 30 Hz frame of a take's segmentation its ``behaviour/phase``, or None
    outside a gait phase (standing included): what ``phase_agreement`` scores against."""
    behaviours, phase_idx = segmentation.phase_per_frame()
    return [f"{b}/{PHASES[b][p]}" if b not in (None, "stand") else None for b, p in zip(behaviours, phase_idx)]


def prepare(model: HierarchicalModel, path: str, *, label: str, frame_time: float | None, noise: str, misalign: float, seed: int, sensor: str = "realistic") -> TakeData:
    """Synthesise the IMU of one take as the emulator would and keep its truth
    (the take retargeted onto the canonical body, in its own proportions)."""
    motion = load_take(path, frame_time=frame_time).motion
    jm = canonical.joint_map(motion.skeleton)
    sig = take_signals(motion, jm, TrainConfig.of_model(model), NoiseModel.level(noise, misalign_deg=misalign, seed=seed, sensor=sensor))
    n = len(sig.y)
    names = (phase_labels(sig.segmentation) + [None] * n)[:n]
    motion30 = motion.resample(FRAME_RATE)
    rot_g, pos_g = motion30.forward_kinematics()
    return TakeData(path, label, sig.y, sig.yaw, sig.x, motion30.skeleton, motion30.translations[:n], rot_g[:n], pos_g[:n], sig.pose.heading[:n], names)


def run_model(rec: Reconstructor, take: TakeData) -> Prediction:
    """The reconstructor over one take, reset and anchored to the take's first frame."""
    hips = rec.hips
    rec.reset(take.truth_pos[0, hips], float(take.heading[0]))
    n = len(take.y)
    rot = np.empty((n, rec.num_joints, 4))
    root, heading, conf = np.empty((n, 3)), np.empty(n), np.empty(n)
    post = np.empty((n, len(rec.phases)))
    phases, names = [], rec.phases
    for t in range(n):
        pose = rec.step(take.y[t], take.yaw[t])
        rot[t], root[t], heading[t], conf[t], post[t] = pose.rotations, pose.root_position, pose.heading, pose.confidence, pose.phase_posterior
        phases.append(names[pose.phase])
    return Prediction(rot, root, heading, phases, conf, post)


def integrate(x: np.ndarray, columns: PoseColumns, start: np.ndarray, heading0: float, yaw: np.ndarray, config: RuntimeConfig) -> Prediction:
    """A pose-feature sequence (F, X) to local rotations and a root integrated as
    the runtime integrates it (:class:`RootMotion`, the sensor's yaw ``yaw`` (F,))."""
    n = len(x)
    rot = quat.normalize(x[:, : columns.root_delta].reshape(n, -1, 4))
    motion = RootMotion(columns, config.heading_gain)
    motion.reset(start, heading0)
    root, heading = np.empty((n, 3)), np.empty(n)
    for t in range(n):
        motion.step(x[t], yaw[t])
        root[t], heading[t] = motion.position, motion.heading
    return Prediction(rot, root, heading)


def _global(take: TakeData, pred: Prediction, hips: int) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics of a prediction with the take's skeleton."""
    sk = take.skeleton
    local = pred.rotations.copy()
    heading_q = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), pred.heading)
    local[:, hips] = quat.multiply(heading_q, local[:, hips])
    trans = take.translations.copy()
    trans[:, hips] = pred.root
    folded = sk.ancestors(hips)
    local[:, folded] = quat.IDENTITY
    trans[:, folded] = 0.0
    return sk.forward_kinematics(local, trans)


def score(take: TakeData, pred: Prediction, groups: dict[str, np.ndarray], hips: int) -> dict:
    """Per-frame sums of every metric for one take (see the module docstring)."""
    rot_g, pos_g = _global(take, pred, hips)
    joints = np.concatenate(list(groups.values()))
    body = joints[joints != hips]  # positions: the hips' root-relative error is zero by construction
    rel_p = pos_g[:, body] - pos_g[:, hips : hips + 1]
    rel_t = take.truth_pos[:, body] - take.truth_pos[:, hips : hips + 1]
    err = np.linalg.norm(rel_p - rel_t, axis=2)  # (F, Jb) metres
    err_h = np.linalg.norm(quat.turn_about_up(rel_p, -pred.heading) - quat.turn_about_up(rel_t, -take.heading), axis=2)
    dot = np.abs(np.sum(rot_g[:, joints] * take.truth_rot[:, joints], axis=2)).clip(0.0, 1.0)
    angle = np.degrees(2 * np.arccos(dot))
    n = len(err)
    jerk = lambda p: np.linalg.norm(np.diff(p, n=3, axis=0), axis=2).mean(axis=1) * FRAME_RATE**3 if n > 3 else np.zeros(0)  # noqa: E731
    speed = lambda r: np.linalg.norm(np.diff(r[:, [0, 2]], axis=0), axis=1) * FRAME_RATE  # noqa: E731
    col = {int(j): i for i, j in enumerate(body)}
    sums = {
        "frames": n,
        "mpjpe_cm": 100 * err.mean(axis=1).sum(),
        "mpjpe_heading_cm": 100 * err_h.mean(axis=1).sum(),
        "angle_deg": angle.mean(axis=1).sum(),
        "jitter": (jerk(rel_p).sum(), max(n - 3, 0)),
        "jitter_truth": (jerk(rel_t).sum(), max(n - 3, 0)),
        "root_speed_error": (np.abs(speed(pred.root) - speed(take.truth_pos[:, hips])).sum(), max(n - 1, 0)),
        "by_group": {g: 100 * err[:, [col[int(j)] for j in idx if int(j) in col]].mean(axis=1).sum() for g, idx in groups.items()},
    }
    if pred.phases is not None:
        sums.update(phase_sums(take.phase_names, pred.phases))
    if pred.confidence is not None:
        sums["confidence"] = float(pred.confidence.sum())
    return sums


def phase_sums(truth: list, predicted: list) -> dict:
    """``phase_agreement`` and ``phase_agreement_1f`` (module docstring) as
    (frames agreeing, frames with a phase) of one take: ``truth`` per frame the
    take's phase or None, ``predicted`` the most probable phase."""
    gait = [t for t, a in enumerate(truth) if a is not None]
    return {"phase_agreement": (sum(truth[t] == predicted[t] for t in gait), len(gait)),
            "phase_agreement_1f": (sum(predicted[t] in truth[max(t - 1, 0) : t + 2] for t in gait), len(gait))}


def merge(parts: list[dict]) -> dict:
    """Means over frames of per-take sums."""
    frames = sum(p["frames"] for p in parts)
    out: dict = {"frames": frames}
    if not frames:
        return out
    for key in ("mpjpe_cm", "mpjpe_heading_cm", "angle_deg", "confidence"):
        if all(key in p for p in parts):
            out[key] = round(sum(p[key] for p in parts) / frames, 3)
    for key in ("jitter", "jitter_truth", "root_speed_error", "phase_agreement", "phase_agreement_1f"):
        if all(key in p for p in parts):
            num, den = sum(p[key][0] for p in parts), sum(p[key][1] for p in parts)
            out[key] = round(num / den, 4) if den else None
    out["by_group"] = {g: round(sum(p["by_group"][g] for p in parts) / frames, 3) for g in parts[0]["by_group"]}
    return out


class WindowIndex:
    """Training frames searchable by their last-W IMU window (the baselines).

    Parameters
    ----------
    takes : list of TakeData
    window : int
    scale : ndarray, shape (D,)
        Feature scales (the model's emission widths).
    """

    def __init__(self, takes: list[TakeData], window: int, scale: np.ndarray) -> None:
        self.window, self.scale = window, scale
        self.keys = np.concatenate([windows(t.y, window, scale) for t in takes]).astype(np.float32)
        self.x = np.concatenate([t.x for t in takes])
        self._norms = np.sum(self.keys.astype(np.float64) ** 2, axis=1).astype(np.float32)

    def nearest(self, y: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Indices (F, k) of the k nearest training frames, nearest first, and
        their distances (F, k)."""
        idx, d2 = nearest_rows(self.keys, self._norms, windows(y, self.window, self.scale).astype(np.float32), k)
        return idx, np.sqrt(np.maximum(d2, 0.0)).astype(np.float64)


def nearest_rows(keys: np.ndarray, norms: np.ndarray, queries: np.ndarray, k: int, chunk: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` rows of ``keys`` nearest each query (Euclidean), by chunked brute force (BLAS).

    Parameters
    ----------
    keys : ndarray, shape (N, E), float32
    norms : ndarray, shape (N,), float32
        The keys' squared norms.
    queries : ndarray, shape (Q, E), float32
    k : int
        At most N.

    Returns
    -------
    idx : ndarray, shape (Q, k), int64
        Nearest first.
    d2 : ndarray, shape (Q, k), float32
        Their squared distances.
    """
    idx = np.empty((len(queries), k), dtype=np.int64)
    dist = np.empty((len(queries), k), dtype=np.float32)
    for a in range(0, len(queries), chunk):
        q = queries[a : a + chunk]
        d2 = norms[None, :] - 2.0 * (q @ keys.T) + np.sum(q**2, axis=1)[:, None]
        part = np.argpartition(d2, k - 1, axis=1)[:, :k] if k < d2.shape[1] else np.tile(np.arange(d2.shape[1]), (len(q), 1))
        pd = np.take_along_axis(d2, part, axis=1)
        order = np.argsort(pd, axis=1)
        idx[a : a + len(q)] = np.take_along_axis(part, order, axis=1)
        dist[a : a + len(q)] = np.take_along_axis(pd, order, axis=1)
    return idx, dist


def windows(y: np.ndarray, w: int, scale: np.ndarray) -> np.ndarray:
    """Each frame's last ``w`` feature vectors, scaled and flattened, (F, w D);
    frames before the first repeat it."""
    n = len(y)
    padded = np.concatenate((np.repeat(y[:1], w - 1, axis=0), y)) / scale
    return np.stack([padded[i : i + n] for i in range(w)], axis=1).reshape(n, -1)


def knn_features(index: WindowIndex, y: np.ndarray, k: int, n_rot: int, found: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Inverse-distance weighted mean of the K nearest training frames' pose
    features, (F, X); rotations share the model's hemispheres, renormalised.
    ``found``: the result of ``index.nearest(y, k2)`` for some k2 >= k, to reuse."""
    idx, dist = index.nearest(y, k) if found is None else (found[0][:, :k], found[1][:, :k])
    w = 1.0 / (dist + 1e-6)
    w /= w.sum(axis=1, keepdims=True)
    x = np.einsum("fk,fkx->fx", w, index.x[idx])
    n = len(x)
    x[:, :n_rot] = quat.normalize(x[:, :n_rot].reshape(n, -1, 4)).reshape(n, n_rot)
    return x


def mean_features(train: list[TakeData], n_rot: int) -> np.ndarray:
    """The training set's mean pose features (X,): rotations averaged on their
    shared hemispheres and renormalised, mean root motion."""
    x = np.concatenate([t.x for t in train]).mean(axis=0)
    x[:n_rot] = quat.normalize(x[:n_rot].reshape(-1, 4)).ravel()
    return x


@dataclass
class EvalConfig:
    """What :func:`evaluate` does.

    Attributes
    ----------
    label : str
        Regular expression whose first group names a file's behaviour.
    frame_time : float or None
        Override of the BVH files' frame time, seconds.
    noise : str
        Sensor noise level of the evaluated takes (none, low, high).
    misalign : float
        Mounting misalignment, degrees.
    sensor : {"ideal", "realistic"}
        The evaluated takes' sensor model (:meth:`NoiseModel.level`).
    runtime : RuntimeConfig
        The model's run (its estimator resolved on the model: ``auto`` is the
        learned one if the model has it). Every estimator the model has is scored
        too, on the same frames (report ``variants``, by estimator name).
    variants : dict of str to RuntimeConfig
        More runtime settings scored on the same frames, by name (a setting's
        effect measured on the protocol: report ``variants``).
    baselines : bool
    train_dirs : list of str
        Where to look for the model's training and validation takes (baselines).
    """

    label: str = DEFAULT_LABEL
    frame_time: float | None = None
    noise: str = "low"
    misalign: float = 0.0
    sensor: str = "realistic"
    runtime: RuntimeConfig = RuntimeConfig()
    variants: dict = field(default_factory=dict)
    baselines: bool = True
    train_dirs: list = field(default_factory=list)


def take_seed(path: str, seed0: int) -> int:
    """The noise seed of a take: ``seed0`` plus a number from its file name, so a
    take draws the same sensor noise in every list it is part of (cross-validation folds)."""
    return seed0 + zlib.crc32(os.path.basename(path).encode()) % 1_000_000


def prepare_takes(model: HierarchicalModel, paths: list[str], config: EvalConfig, desc: str, seed0: int, noise: str, misalign: float, sensor: str, show: bool, cache: dict | None = None) -> list[TakeData]:
    """:func:`prepare` for each of ``paths`` (seeded by :func:`take_seed`), in the
    model's layout, with a progress bar if ``show``.

    ``cache`` (a dict the caller keeps) holds prepared takes between calls for
    models trained with the same :class:`TrainConfig` (cross-validation folds):
    each take is synthesised once per noise setting."""
    out = []
    for p in progress(paths, desc=desc, unit="take", enabled=show):
        key = (p, config.frame_time, config.label, noise, misalign, sensor, seed0, repr(TrainConfig.of_model(model)))
        take = cache.get(key) if cache is not None else None
        if take is None:
            take = prepare(model, p, label=label_of(p, config.label), frame_time=config.frame_time, noise=noise, misalign=misalign, seed=take_seed(p, seed0), sensor=sensor)
            if cache is not None:
                cache[key] = take
        out.append(dataclasses.replace(take, x=_model_layout(model, take.x.copy())))
    return out


def _report(parts: list[tuple[str, dict]]) -> dict:
    labels = sorted({label for label, _ in parts})
    return {"overall": merge([p for _, p in parts]), "by_label": {lab: merge([p for l2, p in parts if l2 == lab]) for lab in labels}}


def _choose_baselines(train: list[TakeData], val: list[TakeData], groups: dict, hips: int, columns: PoseColumns, scale: np.ndarray, runtime: RuntimeConfig) -> dict:
    """W for the nearest neighbour, (W, K) for the blend, by mpjpe_cm on validation takes."""
    n_rot = columns.root_delta
    grid = []
    for w in W_GRID:
        index = WindowIndex(train, w, scale)
        found = [index.nearest(t.y, max(K_GRID)) for t in val]  # one search per take serves every K (nearest first)
        for k in (1,) + K_GRID:
            parts = [score(t, integrate(knn_features(index, t.y, k, n_rot, f) if k > 1 else index.x[f[0][:, 0]], columns, t.truth_pos[0, hips], float(t.heading[0]), t.yaw, runtime), groups, hips) for t, f in zip(val, found)]
            grid.append({"window": w, "k": k, "mpjpe_cm": merge(parts)["mpjpe_cm"]})
    nn = min((g for g in grid if g["k"] == 1), key=lambda g: g["mpjpe_cm"])
    blend = min((g for g in grid if g["k"] > 1), key=lambda g: g["mpjpe_cm"])
    return {"grid": grid, "nearest_neighbour": nn, "knn_blend": blend}


def evaluate(model: HierarchicalModel, paths: list[str], config: EvalConfig = EvalConfig(), model_name: str = "", show_progress: bool = False, plot_dir: str | None = None, cache: dict | None = None, keep_parts: bool = False) -> dict:
    """Score the model (and the baselines) on ``paths``; the JSON-shaped report.

    The baselines' database is the model's training takes; their window and K are
    chosen on the model's validation takes that are not scored here (or, when all
    of them are, on every tenth training take, left out of the database while
    choosing), so the baselines are never tuned on the frames they are scored on.
    ``cache``: see :func:`prepare_takes`. ``keep_parts`` adds ``parts``: per take
    path its per-frame sums (:func:`score`), for :func:`merge` over other groupings.
    """
    if not paths:
        raise DataError("no takes to evaluate")
    groups = model.joint_groups()
    names = list(model.meta["skeleton"]["names"])
    hips = model.joint_index("hips")
    columns = PoseColumns.of(model)
    n_rot = columns.root_delta
    chosen = resolve_estimator(model, config.runtime.estimator)
    runs = {name: dataclasses.replace(config.runtime, estimator=name) for name in sorted(available_estimators(model), key=lambda e: e != chosen)}
    runs.update(config.variants)  # the chosen estimator first, then the others, then the variants asked for
    for runtime in config.variants.values():
        resolve_estimator(model, runtime.estimator)  # a variant the model cannot run: said now, not after hours
    takes = prepare_takes(model, paths, config, "preparing takes", 10_000, config.noise, config.misalign, config.sensor, show_progress, cache)
    variants = {}
    for name, runtime in runs.items():
        parts, predicted = [], {}
        rec = Reconstructor(model, runtime)  # built once: reset per take
        for take in progress(takes, desc=f"reconstructing ({name})", unit="take", enabled=show_progress):
            pred = run_model(rec, take)
            predicted[take.path] = pred
            parts.append((take.label, score(take, pred, groups, hips)))
        variants[name] = _report(parts)
        variants[name]["parts"] = {t.path: p for t, (_, p) in zip(takes, parts)}
        if name == chosen:
            predictions = predicted
    report = {"model": model_name, "sha256": model.sha256, "estimator": chosen, "frames": sum(len(t.y) for t in takes),
              **{k: v for k, v in variants[chosen].items() if k != "parts"}}
    report["variants"] = {name: {k: v for k, v in r.items() if k != "parts"} for name, r in variants.items()}
    report["settings"] = {"noise": config.noise, "misalign_deg": config.misalign, "sensor": config.sensor, "runtime": asdict(config.runtime),
                          "variants": {name: asdict(r) for name, r in config.variants.items()}}
    if keep_parts:
        report["parts"] = variants[chosen]["parts"]
        report["variant_parts"] = {name: r["parts"] for name, r in variants.items()}
    if config.baselines:
        dirs = config.train_dirs or sorted({os.path.dirname(os.path.abspath(p)) for p in paths})
        train_paths = find_training_files(model, dirs, "train_files")
        val_paths = find_training_files(model, dirs, "validation_files")
        if not train_paths:
            raise ModelError("the model records no training takes: the baselines cannot be built (--no-baselines)")
        trained = TrainConfig.of_model(model)  # the database as training saw it: noise level, mount variety
        train = prepare_takes(model, train_paths, config, "baseline database", 0, trained.noise, trained.misalign_deg, trained.sensor, show_progress, cache)
        scored = {os.path.realpath(p) for p in paths}
        tune = [t for t in prepare_takes(model, val_paths, config, "baseline validation", 0, trained.noise, trained.misalign_deg, trained.sensor, show_progress, cache) if os.path.realpath(t.path) not in scored]
        train = [t for t in train if os.path.realpath(t.path) not in scored]  # never find a scored frame itself
        database = train
        if tune:
            chosen_on = f"{len(tune)} validation takes of the model, none of them scored"
        else:
            tune, database = database[::10], [t for i, t in enumerate(database) if i % 10]
            chosen_on = f"{len(tune)} training takes of the model (every tenth), left out of the database while choosing; none of them scored"
        if not tune or not database:
            raise ModelError("the model's training takes are all scored here: the baselines cannot be tuned on other takes (--no-baselines)")
        scale = model.arrays["emission_sigma"].astype(np.float64)
        chosen = _choose_baselines(database, tune, groups, hips, columns, scale, config.runtime)
        mean_x = mean_features(train, n_rot)
        baselines = {}
        for name in BASELINES:
            bparts = []
            if name != "mean_pose":
                w, k = chosen[name]["window"], chosen[name]["k"]
                index = WindowIndex(train, w, scale)
            for take in takes:
                if name == "mean_pose":
                    x = np.repeat(mean_x[None], len(take.y), axis=0)
                elif k == 1:
                    x = index.x[index.nearest(take.y, 1)[0][:, 0]]
                else:
                    x = knn_features(index, take.y, k, n_rot)
                bparts.append((take.label, score(take, integrate(x, columns, take.truth_pos[0, hips], float(take.heading[0]), take.yaw, config.runtime), groups, hips)))
            baselines[name] = _report(bparts)
            if keep_parts:
                baselines[name]["parts"] = {t.path: p for t, (_, p) in zip(takes, bparts)}
        report["baselines"] = baselines
        report["baseline_choice"] = {"nearest_neighbour": chosen["nearest_neighbour"], "knn_blend": chosen["knn_blend"], "chosen_on": chosen_on}
    if plot_dir:
        from gaitcast.models.plots import plot_evaluation

        os.makedirs(plot_dir, exist_ok=True)
        first = {}
        for take in takes:
            first.setdefault(take.label, take)
        for label, take in first.items():
            pred = predictions[take.path]
            rot_g, pos_g = _global(take, pred, hips)
            plot_evaluation(os.path.join(plot_dir, f"{re.sub(r'[^A-Za-z0-9_.-]+', '_', label)}.png"), take, pred, pos_g, names, phase_names(model), hips)
    return report
