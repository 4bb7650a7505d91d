"""Training: BVH takes -> segmented, registered phase segments -> the hierarchical
HMM (:mod:`gaitcast.models.learning.hmm`).

Takes on any rig and at any frame rate are retargeted onto the canonical body
(:mod:`gaitcast.models.motion.retarget`) and assigned a corpus (:mod:`gaitcast.models.motion.corpora`);
a segment budget shared by corpus weights (:func:`select_segments`) bounds the
model's size, and the model inherits the most restrictive licence of its corpora.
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

import dataclasses
import hashlib
import os
import platform
import time
import zlib
from dataclasses import asdict, dataclass, field

import numpy as np

from gaitcast import __version__
from gaitcast.errors import ConfigError, DataError
from gaitcast.models import quat
from gaitcast.models.learning.contacts import ContactThresholds
from gaitcast.models.learning.hmm import (
    PAPER_TRANSITIONS,
    HierarchicalModel,
    Transitions,
    conditional_gaussian,
    emission_update,
    forward_log_likelihood,
    forward_plan,
    forward_step,
)
from gaitcast.models.learning.network_training import NetworkConfig
from gaitcast.models.learning.registration import heading_free_positions, register
from gaitcast.models.learning.segmentation import PHASES, Segmentation, SegmentationConfig, segment_motion
from gaitcast.models.motion import canonical
from gaitcast.models.motion.corpora import corpus_of, licence_of
from gaitcast.models.motion.joint_map import JointMap
from gaitcast.models.motion.retarget import load_take
from gaitcast.models.motion.skeleton import Motion
from gaitcast.models.progress import progress
from gaitcast.models.sensor.features import FRAME_RATE, ImuFeatureConfig, PoseFeatures, imu_features, pose_features, stream_yaw
from gaitcast.models.sensor.virtual_imu import NoiseModel, SensorPlacement, synthesize_imu

BEHAVIOURS = ("walk", "turn-left", "turn-right", "run", "stand", "jump", "hop")
K_GRID = (1, 2, 4, 8, 16)
TRANSITION_GRID = {
    "paper (equal)": PAPER_TRANSITIONS,
    "progress": Transitions(0.3, 0.6, 0.1, 0.8, 0.1, 0.1),
    "steady": Transitions(0.25, 0.65, 0.1, 0.94, 0.03, 0.03),
}
SIGMA_GRID = (0.25, 0.5, 1.0, 2.0)
ANTI_ALIAS_HZ = 8.0
"""The anti-alias cutoff of new models, Hz: below the Nyquist frequency of the
slowest corpus (12 Hz at CMU's 24 fps), so that every source and a real 200 Hz
sensor give the model the same band; order 2 keeps its delay under a frame
(28 ms). Fixed from the corpora's rates, not fitted to any result."""
MOTION_CUTOFF_HZ = 0.0
"""The low-pass of the sensor's path before synthesis, Hz (0: none;
:func:`gaitcast.models.sensor.virtual_imu.smooth_path`). 6 Hz (biomechanics' cutoff
for walking kinematics) was measured on 2026-12-20: no better on CMU people held
out (7.60 against 7.63 cm, smoother), worse on Bandai (7.80 against 7.56; running
10.1 against 9.5): off by default, ``gaitcast train --motion-cutoff`` to use it."""


@dataclass(frozen=True)
class TrainConfig:
    """What training does (recorded in the model)."""

    native_rate: float = 200.0
    noise: str = "low"
    sensor: str = "realistic"  # the virtual sensor: "realistic", or "ideal" (NoiseModel.level)
    misalign_deg: float = 6.0  # each take's sensor turned this far about its own random axis (mounting variety)
    motion_cutoff_hz: float = MOTION_CUTOFF_HZ  # the sensor's path low-passed before synthesis (0: not)
    features: ImuFeatureConfig = ImuFeatureConfig(gravity_direction=True, anti_alias_hz=ANTI_ALIAS_HZ)
    placement: SensorPlacement = SensorPlacement()
    segmentation: SegmentationConfig = SegmentationConfig()
    holdout: float = 0.1
    seed: int = 0
    validation_frames: int = 1500
    segment_frames: int = 75_000  # the budget of 30 Hz phase-segment frames; registration makes about 0.65 states of each (~300 bytes a state: the default model is about 15 MB of the 16 allowed)
    corpus_weights: tuple = ()  # ((corpus, weight), ...): each corpus' share of the budget; unnamed ones weigh 1
    network: NetworkConfig | None = None  # train the learned estimator too (the ``train`` extra)

    @classmethod
    def of_model(cls, model: HierarchicalModel) -> TrainConfig:
        """How a model's takes were synthesised and segmented, from its meta (what
        evaluating it must repeat); defaults for what an older model does not say."""
        meta, sensor = model.meta, model.meta["sensor"]
        stored = dict(meta.get("segmentation") or {})
        # A model that does not name its floor window took the whole take's level.
        contacts = ContactThresholds(**{"floor_window": 0.0, **stored.pop("contacts", {})})
        return cls(
            native_rate=float(sensor["native_rate_hz"]),
            noise=sensor.get("training_noise", "low"),
            sensor=sensor.get("training_sensor", "ideal"),
            misalign_deg=float(sensor.get("training_noise_parameters", {}).get("misalign_deg", 0.0)),
            motion_cutoff_hz=float(sensor.get("motion_cutoff_hz", 0.0)),
            features=ImuFeatureConfig.of_meta(meta),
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
    scheme: str = ""  # the source rig's joint-map scheme
    segments: list = field(default_factory=list)
    corpus: str = ""  # :func:`gaitcast.models.motion.corpora.corpus_of`
    offsets: np.ndarray | None = None  # (J, 3) the subject's canonical rest offsets, metres


def _file_entry(take: Take) -> dict:
    """A training file in the model's provenance: name, hash, corpus, rig and the subject's leg length."""
    return {"file": os.path.basename(take.path), "sha256": file_sha256(take.path), "corpus": take.corpus,
            "rig": take.scheme, "leg_length_m": round(canonical.leg_length_of(take.offsets), 4)}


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
    stream = synthesize_imu(motion, joint_map=joint_map, placement=config.placement, noise=noise, rate=config.native_rate, motion_cutoff_hz=config.motion_cutoff_hz)
    _, y = imu_features(stream, config.features, n_frames=n)
    seg = segment_motion(motion, joint_map, config.segmentation)
    yaw = stream_yaw(stream, n, config=config.features)
    return TakeSignals(pf, y, yaw, seg, pose_columns(pf, seg.feet_down(n), yaw))


def prepare_take(path: str, index: int, config: TrainConfig) -> Take:
    """Features, IMU and segmentation of one take, retargeted onto the canonical body."""
    body = load_take(path)
    motion = body.motion
    jm = canonical.joint_map(motion.skeleton)
    noise = NoiseModel.level(config.noise, misalign_deg=config.misalign_deg, seed=config.seed * 100_003 + index, sensor=config.sensor)
    sig = take_signals(motion, jm, config, noise)
    n = len(sig.y)
    motion30 = motion.resample(FRAME_RATE)
    _, pos = motion30.forward_kinematics()
    shape = heading_free_positions(pos, jm.joint("hips"), sig.pose.heading)
    segments = [s for s in sig.segmentation.segments if s.stop <= n and len(s) >= 1]
    return Take(path, sig.x, sig.y, shape, body.scheme, segments, corpus_of(path, body.scheme).name, motion.skeleton.offsets)


def pose_columns(pf: PoseFeatures, feet_down: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """The stored pose features of a take (F, X), in the order the model's
    ``pose_features`` meta states.

    Parameters
    ----------
    pf : PoseFeatures
    feet_down : ndarray, shape (F, 2)
    yaw : ndarray, shape (F,)
        The sensor's yaw (:func:`gaitcast.models.sensor.features.stream_yaw`); stored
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
    return np.stack([quat.mean(q[:, j]) for j in range(n_joints)])


def _align(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``x`` with its rotations on the hemispheres of ``ref``."""
    out = x.copy()
    n_rot = ref.size
    out[..., :n_rot] = quat.align_hemisphere(x[..., :n_rot].reshape(x.shape[:-1] + ref.shape), ref).reshape(x.shape[:-1] + (n_rot,))
    return out


def build_model(takes: list[Take], config: TrainConfig, transitions: Transitions = PAPER_TRANSITIONS) -> HierarchicalModel:
    """Register the takes' phase segments and assemble the model arrays.

    The model's skeleton is the canonical body with the mean of the takes'
    proportions (what the daemon streams)."""
    skeleton = canonical.skeleton(np.mean([t.offsets for t in takes], axis=0))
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
            "training_sensor": config.sensor,
            "motion_cutoff_hz": config.motion_cutoff_hz,
            "training_noise_parameters": asdict(NoiseModel.level(config.noise, misalign_deg=config.misalign_deg, sensor=config.sensor)),
        },
        "joint_map": {"scheme": "canonical", "parts": dict(canonical.CANONICAL_PARTS)},
        "humanoid": {"standard": "VRM 1.0 humanoid bones", "bones": list(canonical.JOINTS)},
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
        raise ConfigError(f"holdout fraction {fraction} must be in [0, 1)")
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


def select_segments(takes: list[Take], segment_frames: int, weights: dict[str, float], seed: int) -> tuple[list[Take], dict]:
    """Keep about ``segment_frames`` 30 Hz frames of phase segments, shared between the corpora
    by ``weights`` (name -> weight; a corpus not named weighs 1), so that one big
    corpus does not drown a small one. A corpus with fewer frames than its share
    keeps them all and the rest goes to the others. Within a corpus every phase
    keeps the same fraction of its segments (at least one), drawn at random
    (``seed``); a corpus of weight 0 keeps none (:func:`fit` leaves such a corpus out altogether). Returns the takes with the kept segments (new objects) and what was kept.
    """
    frames: dict[str, int] = {}
    for t in takes:
        frames[t.corpus] = frames.get(t.corpus, 0) + sum(len(s) for s in t.segments)
    share = {c: max(0.0, float(weights.get(c, 1.0))) for c in frames}
    budget, left = {}, dict(frames)
    room = float(segment_frames)
    while left:  # water-filling: corpora under their share keep everything
        total_w = sum(share[c] for c in left) or 1.0
        small = {c: n for c, n in left.items() if n <= room * share[c] / total_w}
        if not small:
            budget.update({c: room * share[c] / total_w for c in left})
            break
        for c, n in small.items():
            budget[c] = n
            room -= n
            del left[c]
    kept, out = {}, list(takes)
    for corpus, n in frames.items():
        # One stream per corpus: changing one corpus' takes leaves another's draw alone.
        rng = np.random.default_rng([seed, zlib.crc32(corpus.encode())])
        fraction = min(1.0, budget[corpus] / max(n, 1))
        groups: dict[tuple, list] = {}
        for ti, t in enumerate(takes):
            if t.corpus == corpus:
                for si, seg in enumerate(t.segments):
                    groups.setdefault((seg.behaviour, seg.phase), []).append((ti, si))
        keep = set()
        for members in groups.values():
            k = max(1, int(round(fraction * len(members)))) if share[corpus] > 0 else 0
            keep.update(members[i] for i in rng.permutation(len(members))[:k])
        for ti, t in enumerate(takes):
            if t.corpus == corpus:
                out[ti] = dataclasses.replace(t, segments=[seg for si, seg in enumerate(t.segments) if (ti, si) in keep])
        kept[corpus] = {"frames": n, "kept_frames": int(sum(len(s) for t in out if t.corpus == corpus for s in t.segments)), "weight": share[corpus]}
    return out, kept


def prepare_takes(paths: list[str], config: TrainConfig, show_progress: bool = True) -> list[Take]:
    """:func:`prepare_take` for each path, in the order given (a take's index seeds
    its sensor noise), with a progress bar."""
    return [prepare_take(p, i, config) for i, p in enumerate(progress(paths, desc="preparing takes", unit="take", enabled=show_progress))]


def order_paths(paths: list[str]) -> list[str]:
    """Takes ordered by file name, not full path: a take's index seeds its sensor
    noise and the holdout split, so the same takes give the same model wherever they live."""
    return sorted(set(paths), key=lambda p: (os.path.basename(p), p))


def train(paths: list[str], config: TrainConfig = TrainConfig(), command: str = "", show_progress: bool = True) -> tuple[HierarchicalModel, dict]:
    """Train a model from BVH takes on any supported rigs; returns the model (unsaved) and a summary."""
    paths = order_paths(paths)
    return fit(prepare_takes(paths, config, show_progress), config, command, show_progress)


def fit(prepared: list[Take], config: TrainConfig, command: str = "", show_progress: bool = False) -> tuple[HierarchicalModel, dict]:
    """The model of prepared takes (:func:`prepare_takes`): the validation split held
    out by take, the segment budget, the model and its choices, and the learned
    estimator if ``config.network`` asks for it (on every training take, validation
    ones excepted); returns (model, summary)."""
    started = time.perf_counter()
    weights = dict(config.corpus_weights)
    prepared = [t for t in prepared if weights.get(t.corpus, 1.0) > 0]  # weight 0: not trained, not validated on
    _, val_paths = split_takes([t.path for t in prepared], config.holdout, config.seed)
    val_set = set(val_paths)
    takes = [t for t in prepared if t.path not in val_set]
    val_takes = [t for t in prepared if t.path in val_set]
    if not takes or not any(t.segments for t in takes):
        raise DataError("no phase segments in the training takes: nothing to learn")
    all_takes = takes
    takes, budget = select_segments(takes, config.segment_frames, weights, config.seed)
    model = build_model(takes, config)
    validation = choose_parameters(model, val_takes, config.validation_frames) if val_takes else {"grid": [], "chosen": None, "frames": 0}
    validation["k"] = choose_k(model, val_takes, config.validation_frames // 3) if val_takes else {"grid": [], "chosen": None}
    licence = licence_of({t.corpus for t in prepared})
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
        "corpora": budget,
        "validation": validation,
    }
    if config.network is not None:
        from gaitcast.models.learning.network_training import train_network

        net_arrays, summary["learned_estimator"] = train_network(all_takes, model, config.network, show_progress, calibration=val_takes)
        model.arrays.update(net_arrays)
        model.meta["learned_estimator"] = summary["learned_estimator"]
    summary["seconds"] = round(time.perf_counter() - started, 1)
    model.meta.update(
        {
            "licence": licence["text"],
            "licence_terms": licence,
            "provenance": {
                "command": command,
                "gaitcast_version": __version__,
                "python": platform.python_version(),
                "train_files": [_file_entry(t) for t in takes],
                "validation_files": [_file_entry(t) for t in val_takes],
                "corpus_weights": dict(config.corpus_weights),
                "segment_frames": config.segment_frames,
                "holdout": config.holdout,
                "seed": config.seed,
            },
            "validation": validation,
            "summary": {k: v for k, v in summary.items() if k != "validation"},
        }
    )
    return model, summary
