"""Training: BVH takes -> segmented, registered phase segments -> the hierarchical
HMM (:mod:`gaitcast.models.hmm`).

Per take: 30 Hz pose features, the virtual shin IMU synthesised exactly as the
emulator would (native rate, low noise, seeded by the take) and decimated to the
same 30 Hz frames, and the gait segmentation. Segments are grouped by phase,
registered by DTW on heading-free joint positions (the IMU features ride along on
the same warp), and become the model's states. A validation split held out by take
chooses the transition setting and the emission width by the forward
log-likelihood of the held-out IMU features, then the number K of segments to
interpolate by the joint-rotation error of a simplified reconstruction
(:func:`interpolated_pose`) on held-out frames; grids, scores and choices are
recorded in the model.
"""

from __future__ import annotations

import hashlib
import os
import platform
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from gaitcast import __version__
from gaitcast.models import quat
from gaitcast.models.bvh import read_bvh
from gaitcast.models.contacts import ContactThresholds
from gaitcast.models.features import FRAME_RATE, ImuFeatureConfig, PoseFeatures, imu_features, pose_features, stream_yaw
from gaitcast.models.hmm import (
    PAPER_TRANSITIONS,
    HierarchicalModel,
    Transitions,
    conditional_gaussian,
    emission_update,
    forward_log_likelihood,
    forward_plan,
    forward_step,
)
from gaitcast.models.joint_map import JointMap, detect_joint_map
from gaitcast.models.progress import progress
from gaitcast.models.registration import heading_free_positions, register
from gaitcast.models.segmentation import PHASES, Segmentation, SegmentationConfig, segment_motion
from gaitcast.models.skeleton import Motion
from gaitcast.models.virtual_imu import NoiseModel, SensorPlacement, synthesize_imu

BEHAVIOURS = ("walk", "turn-left", "turn-right", "run", "stand", "jump", "hop")
K_GRID = (1, 2, 4, 8, 16)
TRANSITION_GRID = {
    "paper (equal)": PAPER_TRANSITIONS,
    "progress": Transitions(0.3, 0.6, 0.1, 0.8, 0.1, 0.1),
    "steady": Transitions(0.25, 0.65, 0.1, 0.94, 0.03, 0.03),
}
SIGMA_GRID = (0.25, 0.5, 1.0, 2.0)


@dataclass(frozen=True)
class TrainConfig:
    """What training does (recorded in the model)."""

    native_rate: float = 200.0
    noise: str = "low"
    misalign_deg: float = 6.0  # each take's sensor turned this far about its own random axis (mounting variety)
    features: ImuFeatureConfig = ImuFeatureConfig(gravity_direction=True)
    placement: SensorPlacement = SensorPlacement()
    segmentation: SegmentationConfig = SegmentationConfig()
    holdout: float = 0.1
    seed: int = 0
    validation_frames: int = 1500

    @classmethod
    def of_model(cls, model: HierarchicalModel) -> TrainConfig:
        """How a model's takes were synthesised and segmented, from its meta (what
        evaluating it must repeat); defaults for what an older model does not say."""
        meta, sensor = model.meta, model.meta["sensor"]
        stored = dict(meta.get("segmentation") or {})
        contacts = ContactThresholds(**stored.pop("contacts", {}))
        return cls(
            native_rate=float(sensor["native_rate_hz"]),
            noise=sensor.get("training_noise", "low"),
            misalign_deg=float(sensor.get("training_noise_parameters", {}).get("misalign_deg", 0.0)),
            features=ImuFeatureConfig(gravity_direction=bool(meta["imu_features"].get("gravity_direction", False))),
            placement=SensorPlacement(**{k: tuple(v) if isinstance(v, list) else v for k, v in sensor["placement"].items()}),
            segmentation=SegmentationConfig(contacts=contacts, **stored),
        )


@dataclass
class Take:
    """One take's training material (30 Hz)."""

    path: str
    x: np.ndarray  # (F, X) stored pose features
    y: np.ndarray  # (F, D) IMU features
    shape: np.ndarray  # (F, J, 3) heading-free joint positions
    scheme: str = ""  # the skeleton's joint-map scheme
    segments: list = field(default_factory=list)


def _licence(schemes: set[str]) -> str:
    """The licence a model inherits from its data (known by its skeleton)."""
    if "bandai-namco" in schemes:
        return ("CC BY-NC 4.0, non-commercial use only. Derived from Bandai-Namco-Research-Motiondataset-2 "
                "(c) Bandai Namco Research Inc., 2022; changed: features extracted, IMU synthesised, model trained.")
    return "inherited from the training data (see their licences)"


def file_sha256(path: str) -> str:
    """Hex SHA-256 of a file's bytes (provenance)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class TakeSignals:
    """One take at 30 Hz as training and evaluation both see it."""

    pose: PoseFeatures
    y: np.ndarray  # (F, D) IMU features
    yaw: np.ndarray  # (F,) the sensor's yaw, radians
    segmentation: Segmentation
    x: np.ndarray  # (F, X) stored pose features (:func:`pose_columns`)


def take_signals(motion: Motion, joint_map: JointMap, config: TrainConfig, noise: NoiseModel) -> TakeSignals:
    """Pose features, the virtual shin IMU (synthesised at the native rate with
    ``noise``, decimated to 30 Hz), the sensor's yaw and the segmentation of a take."""
    pf = pose_features(motion, joint_map)
    n = len(pf.heading)
    stream = synthesize_imu(motion, joint_map=joint_map, placement=config.placement, noise=noise, rate=config.native_rate)
    _, y = imu_features(stream, config.features, n_frames=n)
    seg = segment_motion(motion, joint_map, config.segmentation)
    yaw = stream_yaw(stream, n)
    return TakeSignals(pf, y, yaw, seg, pose_columns(pf, seg.feet_down(n), yaw))


def prepare_take(path: str, index: int, config: TrainConfig) -> tuple[Take, object]:
    """Features, IMU and segmentation of one take; returns (take, skeleton)."""
    motion = read_bvh(path)
    jm = detect_joint_map(motion.skeleton, motion.source)
    noise = NoiseModel.level(config.noise, misalign_deg=config.misalign_deg, seed=config.seed * 100_003 + index)
    sig = take_signals(motion, jm, config, noise)
    n = len(sig.y)
    motion30 = motion.resample(FRAME_RATE)
    _, pos = motion30.forward_kinematics()
    shape = heading_free_positions(pos, jm.joint("hips"), sig.pose.heading)
    take = Take(path, sig.x, sig.y, shape, jm.scheme, [s for s in sig.segmentation.segments if s.stop <= n and len(s) >= 1])
    return take, motion.skeleton


def pose_columns(pf: PoseFeatures, feet_down: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """The stored pose features of a take (F, X), in the order the model's
    ``pose_features`` meta states.

    Parameters
    ----------
    pf : PoseFeatures
    feet_down : ndarray, shape (F, 2)
    yaw : ndarray, shape (F,)
        The sensor's yaw (:func:`gaitcast.models.features.stream_yaw`); stored
        relative to the body's heading as (cos, sin).
    """
    n = len(pf.heading)
    rel = yaw[:n] - pf.heading
    return np.concatenate((pf.rotations.reshape(n, -1), pf.root_delta, pf.yaw_delta[:, None], pf.root_height[:, None], feet_down, np.cos(rel)[:, None], np.sin(rel)[:, None]), axis=1)


def rotation_reference(takes: list[Take], n_joints: int) -> np.ndarray:
    """Per joint, the average orientation over the training set (Markley's
    eigenvector mean), shape (J, 4): the hemisphere every stored rotation is put on.

    Features keep w >= 0, which flips a joint held near 180 degrees from one frame to
    the next; averaging across such a flip cancels the rotation out.
    """
    q = np.concatenate([t.x[::5, : 4 * n_joints].reshape(-1, n_joints, 4) for t in takes]).astype(np.float64)
    ref = np.empty((n_joints, 4))
    for j in range(n_joints):
        _, vectors = np.linalg.eigh(q[:, j].T @ q[:, j])
        ref[j] = vectors[:, -1] if vectors[0, -1] >= 0 else -vectors[:, -1]
    return ref


def _align(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``x`` with its rotations on the hemispheres of ``ref``."""
    out = x.copy()
    n_rot = ref.size
    out[..., :n_rot] = quat.align_hemisphere(x[..., :n_rot].reshape(x.shape[:-1] + ref.shape), ref).reshape(x.shape[:-1] + (n_rot,))
    return out


def build_model(takes: list[Take], skeleton, config: TrainConfig, transitions: Transitions = PAPER_TRANSITIONS) -> HierarchicalModel:
    """Register the takes' phase segments and assemble the model arrays."""
    jm = detect_joint_map(skeleton)
    joint_map_scheme = jm.scheme
    joint_map_parts = {part: skeleton.names[ref.joint] + ("/end" if ref.end_site is not None else "") for part, ref in jm.parts.items()}
    phases = sorted({(s.behaviour, s.phase) for t in takes for s in t.segments}, key=lambda bp: (BEHAVIOURS.index(bp[0]), bp[1]))
    phase_id = {bp: i for i, bp in enumerate(phases)}
    n_rot = 4 * skeleton.num_joints
    reference = rotation_reference(takes, skeleton.num_joints)
    aligned = [_align(t.x, reference) for t in takes]
    state_y, state_x, state_segment, state_frame = [], [], [], []
    seg_start, seg_length, seg_phase, seg_take, seg_orig = [], [], [], [], []
    phase_frames, gauss_start = [], []
    mu_x, mu_y, gains, cond_var, counts = [], [], [], [], []
    for bp in phases:
        members = [(ti, s) for ti, t in enumerate(takes) for s in t.segments if (s.behaviour, s.phase) == bp]
        reg = register(
            [takes[ti].shape[s.start : s.stop] for ti, s in members],
            [aligned[ti][s.start : s.stop] for ti, s in members],
            [takes[ti].y[s.start : s.stop] for ti, s in members],
        )
        xs = _renormalise(np.stack(reg.poses), n_rot)  # (N, L, X)
        ys = np.stack(reg.imu)
        phase_frames.append(reg.length)
        gauss_start.append(len(mu_x))
        # One segment says nothing about spread: borrow the phase's pooled variance.
        pooled = xs.reshape(-1, xs.shape[-1]).var(axis=0)
        for k in range(reg.length):
            m_x, m_y, g, v = conditional_gaussian(xs[:, k], ys[:, k])
            if len(members) < 2:
                v = pooled
            mu_x.append(_renormalise(m_x[None], n_rot)[0])
            mu_y.append(m_y)
            gains.append(g)
            cond_var.append(v)
            counts.append(len(members))
        for (ti, s), px, py, orig in zip(members, xs, ys, reg.original_lengths):
            seg_start.append(len(state_segment))
            seg_length.append(reg.length)
            seg_phase.append(phase_id[bp])
            seg_take.append(ti)
            seg_orig.append(int(orig))
            g = len(seg_start) - 1
            state_segment += [g] * reg.length
            state_frame += list(range(reg.length))
            state_x.append(px)
            state_y.append(py)
    state_y_arr = np.concatenate(state_y).astype(np.float32)
    # Template emission width: the spread of y around its phase-frame mean.
    q_index = np.array(gauss_start)[np.array(seg_phase)[np.array(state_segment)]] + np.array(state_frame)
    residual = state_y_arr - np.array(mu_y, dtype=np.float32)[q_index]
    sigma = np.maximum(residual.std(axis=0), 1e-3).astype(np.float32)
    next_of = [phase_id.get((b, (p + 1) % len(PHASES[b])), phase_id[(b, p)]) for b, p in phases]
    arrays = {
        "state_y": state_y_arr.astype(np.float16),
        "state_x": np.concatenate(state_x).astype(np.float16),
        "state_segment": np.array(state_segment, dtype=np.int32),
        "state_frame": np.array(state_frame, dtype=np.int32),
        "segment_start": np.array(seg_start, dtype=np.int32),
        "segment_length": np.array(seg_length, dtype=np.int32),
        "segment_phase": np.array(seg_phase, dtype=np.int32),
        "segment_take": np.array(seg_take, dtype=np.int32),
        "segment_original_length": np.array(seg_orig, dtype=np.int32),
        "phase_behaviour": np.array([BEHAVIOURS.index(b) for b, _ in phases], dtype=np.int32),
        "phase_index": np.array([p for _, p in phases], dtype=np.int32),
        "phase_next": np.array(next_of, dtype=np.int32),
        "phase_frames": np.array(phase_frames, dtype=np.int32),
        "phase_gauss_start": np.array(gauss_start, dtype=np.int32),
        "gauss_mu_x": np.array(mu_x, dtype=np.float32),
        "gauss_mu_y": np.array(mu_y, dtype=np.float32),
        "gauss_gain": np.array(gains, dtype=np.float32),
        "gauss_cond_var": np.array(cond_var, dtype=np.float32),
        "gauss_count": np.array(counts, dtype=np.int32),
        "emission_sigma": sigma,
        "skeleton_parents": np.asarray(skeleton.parents, dtype=np.int64),
        "skeleton_offsets": np.asarray(skeleton.offsets, dtype=np.float64),
        "rotation_reference": reference.astype(np.float32),
    }
    meta = {
        "behaviours": list(BEHAVIOURS),
        "phases": [[b, PHASES[b][p]] for b, p in phases],
        "skeleton": {"names": list(skeleton.names), "channels": [list(c) for c in skeleton.channels]},
        "pose_features": {"rotations": n_rot, "root_delta": 3, "yaw_delta": 1, "root_height": 1, "contacts": 2, "sensor_yaw": 2, "order": "rotations (w,x,y,z per joint), root_delta (forward, left, up; m), yaw_delta (rad), root_height (m), contacts (left, right foot on the ground: 0 or 1), sensor_yaw (cos, sin of the sensor's forward axis' yaw relative to the body heading)"},
        "imu_features": {"names": config.features.names, "rate_hz": FRAME_RATE, **asdict(config.features)},
        "sensor": {
            "placement": asdict(config.placement),
            "native_rate_hz": config.native_rate,
            "training_noise": config.noise,
            "training_noise_parameters": asdict(NoiseModel.level(config.noise, misalign_deg=config.misalign_deg)),
        },
        "joint_map": {"scheme": joint_map_scheme, "parts": joint_map_parts},
        "segmentation": asdict(config.segmentation),
        "k_segments": K_GRID[-2],
    }
    return HierarchicalModel(arrays, transitions, meta)


def _renormalise(x: np.ndarray, n_rot: int) -> np.ndarray:
    """Unit quaternions again in the rotation part of pose features (..., X)."""
    out = x.copy()
    out[..., :n_rot] = quat.normalize(x[..., :n_rot].reshape(x.shape[:-1] + (-1, 4))).reshape(x.shape[:-1] + (n_rot,))
    return out


def split_takes(paths: list[str], fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """Training and validation takes, held out by take (seeded, reproducible)."""
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"holdout fraction {fraction} must be in [0, 1)")
    order = np.random.default_rng(seed).permutation(len(paths))
    n_val = int(round(fraction * len(paths)))
    val = set(order[:n_val].tolist())
    return [p for i, p in enumerate(paths) if i not in val], [p for i, p in enumerate(paths) if i in val]


def _validation_chunks(validation: list[Take], frames: int) -> list[np.ndarray]:
    """About ``frames`` IMU frames spread over every validation take (each take's
    middle), so every held-out behaviour has its say."""
    per_take = max(30, frames // max(1, len(validation)))
    chunks = []
    for t in validation:
        start = max(0, (len(t.y) - per_take) // 2)
        chunks.append(t.y[start : start + per_take])
    return chunks


def choose_parameters(model: HierarchicalModel, validation: list[Take], frames: int) -> dict:
    """Pick the transitions and emission width with the best held-out log-likelihood."""
    chunks = _validation_chunks(validation, frames)
    base_sigma = model.arrays["emission_sigma"].copy()
    scores = []
    for name, tr in TRANSITION_GRID.items():
        model.transitions = tr
        plan = forward_plan(model)
        for factor in SIGMA_GRID:
            model.arrays["emission_sigma"] = (base_sigma * factor).astype(np.float32)
            ll = sum(forward_log_likelihood(model, y, plan) for y in chunks)
            scores.append({"transitions": name, "sigma_factor": factor, "log_likelihood_per_frame": ll / max(1, sum(map(len, chunks)))})
    best = max(scores, key=lambda s: s["log_likelihood_per_frame"])
    model.transitions = TRANSITION_GRID[best["transitions"]]
    model.arrays["emission_sigma"] = (base_sigma * best["sigma_factor"]).astype(np.float32)
    return {"grid": scores, "chosen": best, "frames": sum(map(len, chunks))}


def interpolated_pose(model: HierarchicalModel, alpha: np.ndarray, k: int) -> np.ndarray:
    """Local rotations (J, 4) from the K segments with the most forward mass (Eq. 10-11):
    each segment's most probable frame state, its pose weighted by the segment's
    share of the mass, rotations hemisphere-aligned and renormalised.

    A simplified reconstruction for choosing K on the validation split; the runtime
    (conditional means, blending, foot clean-up) builds on the same selection.
    """
    a = model.arrays
    mass = np.bincount(a["state_segment"], weights=alpha, minlength=len(a["segment_start"]))
    top = np.argsort(mass)[::-1][:k]
    n_rot = model.meta["pose_features"]["rotations"]
    rotations = []
    for g in top:
        first, n = int(a["segment_start"][g]), int(a["segment_length"][g])
        state = first + int(np.argmax(alpha[first : first + n]))
        rotations.append(quat.normalize(a["state_x"][state, :n_rot].astype(np.float64).reshape(-1, 4)))  # stored as float16
    rot = np.stack(rotations)
    rot = quat.align_hemisphere(rot, rot[:1])
    return quat.normalize(np.tensordot(mass[top] / max(mass[top].sum(), 1e-300), rot, axes=1))


def choose_k(model: HierarchicalModel, validation: list[Take], frames: int) -> dict:
    """Pick K by the mean joint-rotation error (degrees) on held-out frames."""
    plan = forward_plan(model)
    templates = model.arrays["state_y"].astype(np.float64)
    sigma = model.arrays["emission_sigma"].astype(np.float64)
    n_rot = model.meta["pose_features"]["rotations"]
    errors = {k: [] for k in K_GRID}
    per_take = max(30, frames // max(1, len(validation)))
    for take in validation:
        alpha = np.full(model.num_states, 1.0 / model.num_states)
        start = max(0, (len(take.y) - per_take) // 2)
        for t in range(start, min(len(take.y), start + per_take)):
            alpha, _ = emission_update(forward_step(model, plan, alpha) if t > start else alpha, templates, take.y[t], sigma)
            truth = take.x[t, :n_rot].reshape(-1, 4)  # angle error is sign-free: no alignment needed
            for k in K_GRID:
                estimate = interpolated_pose(model, alpha, k)
                dot = np.abs(np.sum(estimate * truth, axis=1)).clip(0.0, 1.0)
                errors[k].append(float(np.degrees(2 * np.arccos(dot)).mean()))
    scores = [{"k": k, "rotation_error_deg": float(np.mean(v)) if v else None} for k, v in errors.items()]
    best = min((s for s in scores if s["rotation_error_deg"] is not None), key=lambda s: s["rotation_error_deg"], default=None)
    if best is not None:
        model.meta["k_segments"] = best["k"]
    return {"grid": scores, "chosen": best}


def train(paths: list[str], config: TrainConfig = TrainConfig(), command: str = "", show_progress: bool = True) -> tuple[HierarchicalModel, dict]:
    """Train a model from BVH takes; returns the model (unsaved) and a summary."""
    started = time.perf_counter()
    # Ordered by file name, not full path: a take's index seeds its sensor noise and
    # the holdout split, so the same takes must give the same model wherever they live.
    paths = sorted(set(paths), key=lambda p: (os.path.basename(p), p))
    train_paths, val_paths = split_takes(paths, config.holdout, config.seed)
    takes, val_takes, skeleton = [], [], None
    for i, path in enumerate(progress(paths, desc="preparing takes", unit="take", enabled=show_progress)):
        take, sk = prepare_take(path, i, config)
        if skeleton is None:
            skeleton = sk
        elif sk.names != skeleton.names:
            raise ValueError(f"{path}: a different skeleton from the first take; train one skeleton per model")
        (val_takes if path in val_paths else takes).append(take)
    if not takes or not any(t.segments for t in takes):
        raise ValueError("no phase segments in the training takes: nothing to learn")
    model = build_model(takes, skeleton, config)
    validation = choose_parameters(model, val_takes, config.validation_frames) if val_takes else {"grid": [], "chosen": None, "frames": 0}
    validation["k"] = choose_k(model, val_takes, config.validation_frames // 3) if val_takes else {"grid": [], "chosen": None}
    per_phase = np.bincount(model.arrays["segment_phase"], minlength=len(model.meta["phases"]))
    segments_per_phase = {f"{b}/{name}": int(n) for (b, name), n in zip(model.meta["phases"], per_phase)}
    summary = {
        "takes": len(takes),
        "validation_takes": len(val_takes),
        "frames": int(sum(len(t.y) for t in takes)),
        "phases": len(model.meta["phases"]),
        "segments": int(len(model.arrays["segment_start"])),
        "segments_per_phase": segments_per_phase,
        "states": model.num_states,
        "transitions": asdict(model.transitions),
        "validation": validation,
        "seconds": round(time.perf_counter() - started, 1),
    }
    model.meta.update(
        {
            "licence": _licence({t.scheme for t in takes + val_takes}),
            "provenance": {
                "command": command,
                "gaitcast_version": __version__,
                "python": platform.python_version(),
                "train_files": [{"file": os.path.basename(p), "sha256": file_sha256(p)} for p in train_paths],
                "validation_files": [{"file": os.path.basename(p), "sha256": file_sha256(p)} for p in val_paths],
                "holdout": config.holdout,
                "seed": config.seed,
            },
            "validation": validation,
            "summary": {k: v for k, v in summary.items() if k != "validation"},
        }
    )
    return model, summary
