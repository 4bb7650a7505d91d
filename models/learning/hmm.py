"""The hierarchical multivariate HMM (method.md sections 6 and 7), built from
segmented, registered training takes, and its model file.

Structure:

- **Upper level: phase segments.** Every phase segment of the training set (one
  walking IC-LR, one running flight, one second of standing, ...) is a segment
  state; its phase belongs to a behaviour (walk, turn-left, turn-right, run,
  stand, jump, hop).
- **Lower level: frames.** A segment's frames, registered (DTW) onto its phase's
  reference so all segments of a phase have the same length, are left-to-right
  frame states. Each frame state keeps its training sample: the IMU features y_i
  (template emission N(y; y_i, sigma^2), Eq. 8-9) and the pose features x_i.
- **Transitions** (parameters; the paper's "equal probabilities" is one setting):
  inside a segment a frame goes to itself, the next frame or skips one
  (``frame_self/next/skip``); from a segment's last frames the mass that moves on
  goes to the first frame of every segment of the next phase (``segment_next``),
  back to its own segment's start (``segment_self``), or to the first frame of
  every segment of the other behaviours (``segment_exit``: a behaviour change in
  mid-stride), each split evenly among the targets. At run time a share of the
  next-phase mass may stay with the next phase's segments of the same training
  take (``take_continuity`` of :func:`forward_plan`, a runtime setting).
- **Joint Gaussian per aligned frame** of a phase (Eq. 1-7): the mean of
  [x; y] over the phase's segments at that registered frame, and the regression
  from y to x: ``gain = S_xy (S_yy + reg)^-1``, shrunk towards zero when a phase
  has few segments; conditional mean ``mu_x + gain (y - mu_y)`` and the diagonal
  of the conditional covariance ``S_xx - gain S_yx``.

Pose features stored per state are the rotations (4 J), root delta (3), yaw delta
and root height (see :mod:`gaitcast.models.sensor.features`), then whether each foot is
on the ground (2) and where the sensor's forward axis points relative to the
body's heading (cos, sin), which the runtime uses for foot clean-up and to keep
its heading from drifting; joint angular velocities are left out to keep models
small. The model's ``pose_features`` meta states the layout. The runtime
(:mod:`gaitcast.models.runtime.reconstructor`) reads these arrays through numba kernels.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # imported where used: the daemon never needs scipy
    import scipy.sparse

from gaitcast.errors import ModelError
from gaitcast.models.learning.model_file import ModelFile, load_model, save_model
from gaitcast.models.motion import canonical
from gaitcast.models.runtime.network import check_network, has_network

MODEL_KIND = "gaitcast-hierarchical-hmm"

FORWARD_TABLES = ("state_x", "state_y", "state_frame", "gauss_gain", "gauss_mu_x", "gauss_cond_var")
"""The arrays only the HMM's forward pass and its interpolation read (per state, per aligned frame)."""

# name -> (dtype, ndim): what a model file must hold, checked on load.
SCHEMA: dict[str, tuple[str, int]] = {
    "state_y": ("<f2", 2),
    "state_x": ("<f2", 2),
    "state_segment": ("<i4", 1),
    "state_frame": ("<i4", 1),
    "segment_start": ("<i4", 1),
    "segment_length": ("<i4", 1),
    "segment_phase": ("<i4", 1),
    "segment_take": ("<i4", 1),
    "segment_original_length": ("<i4", 1),
    "phase_behaviour": ("<i4", 1),
    "phase_index": ("<i4", 1),
    "phase_next": ("<i4", 1),
    "phase_frames": ("<i4", 1),
    "phase_gauss_start": ("<i4", 1),
    "gauss_mu_x": ("<f4", 2),
    "gauss_mu_y": ("<f4", 2),
    "gauss_gain": ("<f4", 3),
    "gauss_cond_var": ("<f4", 2),
    "gauss_count": ("<i4", 1),
    "emission_sigma": ("<f4", 1),
    "skeleton_parents": ("<i8", 1),
    "skeleton_offsets": ("<f8", 2),
    "rotation_reference": ("<f4", 2),
}
JOINT_GROUPS = ("legs", "spine_head", "arms", "hands")
"""Joint groups, in the order evaluation reports them (:meth:`HierarchicalModel.joint_groups`)."""
NETWORK_POSE_PARTS = ("rotations", "root_delta", "yaw_delta", "root_height", "contacts", "sensor_yaw")
"""The pose-feature parts the learned estimator writes (:func:`gaitcast.models.runtime.network.pose_features`)."""
REQUIRED_META = ("behaviours", "phases", "pose_features", "imu_features", "k_segments", "skeleton")


@dataclass(frozen=True)
class Transitions:
    """Transition probabilities (each triple sums to one)."""

    frame_self: float = 1 / 3
    frame_next: float = 1 / 3
    frame_skip: float = 1 / 3
    segment_next: float = 1 / 3
    segment_self: float = 1 / 3
    segment_exit: float = 1 / 3

    def __post_init__(self) -> None:
        for triple in ((self.frame_self, self.frame_next, self.frame_skip), (self.segment_next, self.segment_self, self.segment_exit)):
            if min(triple) < 0 or abs(sum(triple) - 1.0) > 1e-9:
                raise ValueError(f"transition probabilities {triple} must be >= 0 and sum to 1")


PAPER_TRANSITIONS = Transitions()
"""The paper's setting: equal probabilities at each transition state."""


@dataclass
class HierarchicalModel:
    """A trained model: the arrays of :data:`SCHEMA`, the transitions and the meta.

    Attributes
    ----------
    arrays : dict of str to ndarray
        Shapes: S states, G segments, P phases, Q aligned frames (all phases), D IMU
        features, X pose features, J joints.
    transitions : Transitions
    meta : dict
        Skeleton names, behaviours, feature configuration, sensor placement and
        noise, segmentation parameters, provenance, licence.
    sha256 : str
        Content hash once saved or loaded.
    """

    arrays: dict[str, np.ndarray]
    transitions: Transitions
    meta: dict = field(default_factory=dict)
    sha256: str = ""

    @property
    def num_states(self) -> int:
        return len(self.arrays["state_segment"])

    def without_forward_tables(self) -> HierarchicalModel:
        """This model without :data:`FORWARD_TABLES`: what the learned estimator
        needs, not the HMM (a daemon running the learned estimator on the bundled
        default keeps 13 of its 15 MB less, when the model was read into memory)."""
        return replace(self, arrays={k: v for k, v in self.arrays.items() if k not in FORWARD_TABLES})

    @property
    def behaviours(self) -> list[str]:
        return list(self.meta["behaviours"])

    def joint_index(self, part: str) -> int:
        """Skeleton index of a joint-map part (``"hips"``, ``"left_foot"``, ...)."""
        return list(self.meta["skeleton"]["names"]).index(self.meta["joint_map"]["parts"][part].split("/")[0])

    def aligned_frames(self) -> np.ndarray:
        """Each state's aligned frame: its row of the phase Gaussians (``gauss_*``), (S,) int64."""
        a = self.arrays
        return a["phase_gauss_start"][a["segment_phase"][a["state_segment"]]].astype(np.int64) + a["state_frame"]

    def joint_groups(self) -> dict[str, np.ndarray]:
        """Joint indices (int64) of each group of :data:`JOINT_GROUPS`, from the
        joint map: the leg chains below the hips, the hands, the arms from the
        shoulders, and the rest (hips, spine, neck, head)."""
        names = list(self.meta["skeleton"]["names"])
        parents = self.arrays["skeleton_parents"]
        joint = self.joint_index

        def subtree(root: int) -> set[int]:
            out = {root}
            for j in range(root + 1, len(names)):
                if parents[j] in out:
                    out.add(j)
            return out

        hips = joint("hips")
        body = subtree(hips)
        legs = subtree(joint("left_upper_leg")) | subtree(joint("right_upper_leg"))
        hands = subtree(joint("left_hand")) | subtree(joint("right_hand"))
        arms = set()
        for side in ("left", "right"):
            upper = joint(f"{side}_upper_arm")
            arms |= subtree(int(parents[upper]) if parents[upper] > hips else upper)
        arms -= hands
        spine = body - legs - hands - arms
        return {g: np.array(sorted(s), dtype=np.int64) for g, s in zip(JOINT_GROUPS, (legs, spine, arms, hands))}

    def tiled(self, copies: int) -> HierarchicalModel:
        """The model with its segments repeated ``copies`` times (same phases and
        Gaussians): a bigger model of real data, for benchmarks."""
        a = self.arrays
        s, g = self.num_states, len(a["segment_start"])
        takes = int(a["segment_take"].max()) + 1
        rep = lambda k, step=0: np.concatenate([a[k] + np.asarray(i * step, dtype=a[k].dtype) for i in range(copies)])  # noqa: E731
        arrays = dict(a)
        arrays.update(
            state_y=np.tile(a["state_y"], (copies, 1)), state_x=np.tile(a["state_x"], (copies, 1)),
            state_segment=rep("state_segment", g), state_frame=rep("state_frame"),
            segment_start=rep("segment_start", s), segment_length=rep("segment_length"), segment_phase=rep("segment_phase"),
            segment_take=rep("segment_take", takes), segment_original_length=rep("segment_original_length"),
        )
        meta = dict(self.meta)
        if "summary" in meta:
            meta["summary"] = dict(meta["summary"], frames=meta["summary"].get("frames", 0) * copies)
        return HierarchicalModel(arrays, self.transitions, meta)

    def save(self, path: str) -> str:
        """Write the model file; returns (and records) its content hash."""
        meta = dict(self.meta, kind=MODEL_KIND, transitions=asdict(self.transitions))
        self.sha256 = save_model(path, self.arrays, meta)
        return self.sha256

    @classmethod
    def load(cls, path: str, use_mmap: bool = True) -> HierarchicalModel:
        """Read and validate a model file (raises ModelError naming the problem).
        ``use_mmap=False`` copies it into memory: a long-running process must not
        map a file an operator may overwrite in place (``cp new.gcm model.gcm``
        would change, or truncate, the pages under it)."""

        mf: ModelFile = load_model(path, required=SCHEMA, use_mmap=use_mmap)
        if mf.meta.get("kind") != MODEL_KIND:
            raise ModelError(f"{path}: not a gaitcast HMM model (kind {mf.meta.get('kind')!r})")
        try:
            transitions = Transitions(**mf.meta["transitions"])
        except (KeyError, TypeError, ValueError) as e:
            raise ModelError(f"{path}: bad transition parameters: {e}") from None
        names = tuple(mf.meta.get("skeleton", {}).get("names", ()))
        if names != canonical.JOINTS:
            raise ModelError(
                f"{path}: trained on a {len(names)}-joint source rig, before gaitcast's canonical body: "
                f"this version reconstructs and streams the canonical humanoid only. Rebuild it from its takes with "
                f"`gaitcast train --bvh TAKES... -o {os.path.basename(str(path))}` (its takes: `gaitcast info --model {path}`)"
            )
        model = cls(mf.arrays, transitions, mf.meta, mf.sha256)
        problem = model.inconsistency()
        if problem:
            raise ModelError(f"{path}: inconsistent model: {problem}")
        return model

    def inconsistency(self) -> str | None:
        """What is wrong with the arrays' shapes and indices, or None."""
        a, m = self.arrays, self.meta
        s, g, p = len(a["state_segment"]), len(a["segment_start"]), len(a["phase_next"])
        q = len(a["gauss_mu_x"])
        # Each check runs only if the ones before it passed (they guard its indexing).
        checks = [
            (lambda: all(k in m for k in REQUIRED_META), f"meta lacks one of {', '.join(REQUIRED_META)}"),
            (lambda: a["state_y"].shape[0] == s and a["state_x"].shape[0] == s and len(a["state_frame"]) == s, "state arrays differ in length"),
            (lambda: all(len(a[k]) == g for k in ("segment_length", "segment_phase", "segment_take", "segment_original_length")), "segment arrays differ in length"),
            (lambda: all(len(a[k]) == p for k in ("phase_behaviour", "phase_index", "phase_frames", "phase_gauss_start")), "phase arrays differ in length"),
            (lambda: s > 0 and g > 0 and p > 0, "the model has no states"),
            (lambda: a["segment_length"].min() >= 1 and a["segment_start"].min() >= 0 and int((a["segment_start"].astype(np.int64) + a["segment_length"]).max()) <= s, "segment outside the states"),
            (lambda: a["state_segment"].min() >= 0 and a["state_segment"].max() < g, "state segment index out of range"),
            (lambda: np.all(a["state_frame"] >= 0) and np.all(a["state_frame"] < a["segment_length"][a["state_segment"]]), "state frame index out of range"),
            (lambda: min(a["segment_phase"].min(), a["phase_next"].min()) >= 0 and max(a["segment_phase"].max(), a["phase_next"].max()) < p, "phase index out of range"),
            (lambda: a["phase_behaviour"].min() >= 0 and a["phase_behaviour"].max() < len(m["behaviours"]), "behaviour index out of range"),
            (lambda: a["gauss_gain"].shape[0] == q == a["gauss_mu_y"].shape[0] == len(a["gauss_cond_var"]) and int((a["phase_gauss_start"].astype(np.int64) + a["phase_frames"]).max()) <= q, "Gaussian arrays differ in length"),
            (lambda: a["emission_sigma"].shape == (a["state_y"].shape[1],) and np.all(a["emission_sigma"] > 0), "emission sigma does not match the IMU features or is not positive"),
        ]
        for ok, message in checks:
            if not ok():
                return message
        if has_network(a):
            missing = [part for part in NETWORK_POSE_PARTS if part not in m["pose_features"]]
            if missing:
                return f"the learned estimator needs the pose features {', '.join(missing)}, which the model lacks"
            try:
                check_network(a, a["state_y"].shape[1], int(m["pose_features"]["rotations"]) // 4, p)
            except ModelError as e:
                return str(e)
        return None


def conditional_gaussian(x: np.ndarray, y: np.ndarray, reg: float = 1e-3, shrink: float = 10.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean and regression of x given y from paired samples (Eq. 5-7).

    Parameters
    ----------
    x : ndarray, shape (n, X)
    y : ndarray, shape (n, D)
    reg : float
        Added to the diagonal of S_yy, relative to its mean variance.
    shrink : float
        The gain is scaled by n / (n + shrink): few samples, little regression.

    Returns
    -------
    mu_x : (X,), mu_y : (D,), gain : (X, D), cond_var : (X,)
        ``E[x | y] = mu_x + gain (y - mu_y)``; ``cond_var`` the diagonal of
        ``S_xx - gain S_yx``.
    """
    n = len(x)
    mu_x, mu_y = x.mean(axis=0), y.mean(axis=0)
    if n < 2:
        return mu_x, mu_y, np.zeros((x.shape[1], y.shape[1])), np.zeros(x.shape[1])
    dx, dy = x - mu_x, y - mu_y
    s_xy = dx.T @ dy / (n - 1)
    s_yy = dy.T @ dy / (n - 1)
    s_yy = s_yy + np.eye(len(s_yy)) * (reg * max(np.trace(s_yy) / len(s_yy), 1e-12))
    gain = np.linalg.solve(s_yy, s_xy.T).T * (n / (n + shrink))
    cond_var = np.maximum((dx**2).sum(axis=0) / (n - 1) - np.sum(gain * s_xy, axis=1), 0.0)
    return mu_x, mu_y, gain, cond_var


def _take_groups(model: HierarchicalModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(take, phase) groups of segments, numbered densely.

    Returns
    -------
    own : (G,) int64
        Each segment's group.
    next_group : (G,) int64
        The group of its take's next phase, or -1 where its take has no segment of it.
    per_group : (N,) int64
        Segments per group.
    """
    a = model.arrays
    takes, phases, n_phases = a["segment_take"].astype(np.int64), a["segment_phase"].astype(np.int64), len(a["phase_next"])
    keys, own = np.unique(takes * n_phases + phases, return_inverse=True)
    wanted = takes * n_phases + a["phase_next"][phases]
    next_group = np.where(np.isin(wanted, keys), np.searchsorted(keys, wanted), -1)
    return own, next_group, np.bincount(own, minlength=len(keys))


def _leave_split(model: HierarchicalModel, take_continuity: float = 0.0, next_group: np.ndarray | None = None) -> np.ndarray:
    """Per segment: the share of leaving mass sent (next phase, next phase within
    its own take, own start, exit), renormalised over the targets that exist.
    Shape (G, 4). ``next_group``: :func:`_take_groups`'s, if already computed."""
    a, t = model.arrays, model.transitions
    phases = a["segment_phase"]
    behaviour = a["phase_behaviour"][phases]
    counts_per_phase = np.bincount(phases, minlength=len(a["phase_next"]))
    has_next = counts_per_phase[a["phase_next"][phases]] > 0
    has_other = np.array([np.any(behaviour != b) for b in behaviour]) if len(behaviour) else np.zeros(0, bool)
    next_group = _take_groups(model)[1] if next_group is None else next_group
    to_next = np.where(has_next, t.segment_next, 0.0)
    kept = np.where(next_group >= 0, float(take_continuity), 0.0)
    split = np.stack((to_next * (1.0 - kept), to_next * kept, np.full(len(phases), t.segment_self), np.where(has_other, t.segment_exit, 0.0)), axis=1)
    return split / split.sum(axis=1, keepdims=True)


def transition_matrix(model: HierarchicalModel, take_continuity: float = 0.0) -> scipy.sparse.csr_matrix:
    """The state transition matrix A (S x S, rows sum to one), sparse.

    Only for small models (tests, checks): exits connect every segment end to every
    other behaviour's segment starts. :func:`forward_step` applies the same rules
    in O(S) without it (``take_continuity``: see :func:`forward_plan`).
    """
    import scipy.sparse as sp

    a, t = model.arrays, model.transitions
    starts, lengths, phases = a["segment_start"], a["segment_length"], a["segment_phase"]
    behaviour = a["phase_behaviour"][phases]
    split = _leave_split(model, take_continuity)
    rows, cols, vals = [], [], []
    for g in range(len(starts)):
        first, n = int(starts[g]), int(lengths[g])
        in_next = phases == a["phase_next"][phases[g]]
        nxt = starts[in_next]
        same_take = starts[in_next & (a["segment_take"] == a["segment_take"][g])]
        others = starts[behaviour != behaviour[g]]
        for k in range(n):
            i = first + k
            moves = [(i, t.frame_self)]
            leave = 0.0
            for step, p in ((1, t.frame_next), (2, t.frame_skip)):
                if k + step < n:
                    moves.append((i + step, p))
                else:
                    leave += p
            if leave:
                for dest, share in ((nxt, split[g, 0]), (same_take, split[g, 1]), (np.array([first]), split[g, 2]), (others, split[g, 3])):
                    moves += [(int(d), leave * share / len(dest)) for d in dest] if share else []
            for j, p in moves:
                rows.append(i)
                cols.append(j)
                vals.append(p)
    s = model.num_states
    return sp.csr_matrix((vals, (rows, cols)), shape=(s, s))


@dataclass
class ForwardPlan:
    """Index arrays for :func:`forward_step` (computed once per model)."""

    prev1: np.ndarray  # (S,) state i-1 in the same segment, or -1
    prev2: np.ndarray  # (S,) state i-2 in the same segment, or -1
    last: np.ndarray  # (G,) last state of each segment
    last2: np.ndarray  # (G,) the one before it, or -1 for one-frame segments
    split: np.ndarray  # (G, 4) next phase / next phase within the take / self / exit shares
    phase_next: np.ndarray  # (P,)
    segment_phase: np.ndarray  # (G,)
    segment_behaviour: np.ndarray  # (G,)
    segment_start: np.ndarray  # (G,)
    per_phase: np.ndarray  # (P,) segments in each phase
    per_behaviour: np.ndarray  # (B,) segments in each behaviour
    own_group: np.ndarray  # (G,) the segment's (take, phase) group
    next_group: np.ndarray  # (G,) the (take, next phase) group its within-take share goes to (its own where it has none)
    per_group: np.ndarray  # (N,) segments in each (take, phase) group

    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """The arrays :func:`gaitcast.models.runtime.kernels.predict` takes, in its order,
        contiguous (int64 indices, float64 shares)."""
        i64 = lambda v: np.ascontiguousarray(v, dtype=np.int64)  # noqa: E731
        return (
            i64(self.prev1), i64(self.prev2), i64(self.last), i64(self.last2), np.ascontiguousarray(self.split, dtype=np.float64),
            i64(self.phase_next), i64(self.segment_phase), i64(self.segment_behaviour), i64(self.segment_start),
            i64(self.per_phase), i64(self.per_behaviour),
            i64(self.own_group), i64(self.next_group), i64(self.per_group),
        )


def forward_plan(model: HierarchicalModel, take_continuity: float = 0.0) -> ForwardPlan:
    """The index arrays of the transitions (:func:`forward_step`, the runtime's predict kernel).

    Parameters
    ----------
    model : HierarchicalModel
    take_continuity : float
        Share, in [0, 1], of a segment's next-phase mass that goes to the next
        phase's segments of its own training take; the rest goes to every segment
        of the next phase (the paper's rule, 0). A segment whose take has no
        segment of the next phase sends all of it to every segment.
    """
    a = model.arrays
    s = model.num_states
    frame = a["state_frame"]
    idx = np.arange(s)
    starts, lengths, phases = a["segment_start"].astype(np.int64), a["segment_length"].astype(np.int64), a["segment_phase"].astype(np.int64)
    behaviour = a["phase_behaviour"][phases]
    own, next_group, per_group = _take_groups(model)
    return ForwardPlan(
        prev1=np.where(frame >= 1, idx - 1, -1),
        prev2=np.where(frame >= 2, idx - 2, -1),
        last=starts + lengths - 1,
        last2=np.where(lengths >= 2, starts + lengths - 2, -1),
        split=_leave_split(model, take_continuity, next_group),
        phase_next=a["phase_next"],
        segment_phase=phases,
        segment_behaviour=behaviour,
        segment_start=starts,
        per_phase=np.bincount(phases, minlength=len(a["phase_next"])),
        per_behaviour=np.bincount(behaviour, minlength=int(behaviour.max(initial=-1)) + 1),
        own_group=own,
        next_group=np.where(next_group >= 0, next_group, own),
        per_group=per_group,
    )


def forward_step(model: HierarchicalModel, plan: ForwardPlan, alpha: np.ndarray) -> np.ndarray:
    """One application of the transitions, A^T alpha, in O(S) (numpy reference)."""
    t = model.transitions
    out = t.frame_self * alpha
    ok1, ok2 = plan.prev1 >= 0, plan.prev2 >= 0
    out[ok1] += t.frame_next * alpha[plan.prev1[ok1]]
    out[ok2] += t.frame_skip * alpha[plan.prev2[ok2]]
    # Mass leaving each segment: next from the last frame, skip from the last two.
    before_last = np.where(plan.last2 >= 0, alpha[np.maximum(plan.last2, 0)], 0.0)
    leave = (t.frame_next + t.frame_skip) * alpha[plan.last] + t.frame_skip * before_last
    to_next, to_take, to_self, to_exit = (leave[:, None] * plan.split).T
    incoming = to_self.copy()
    # Next phase: each phase's outflow spread over the segments of its next phase,
    # and the within-take share over the next phase's segments of the same take.
    flow = np.bincount(plan.phase_next[plan.segment_phase], weights=to_next, minlength=len(plan.per_phase))
    incoming += flow[plan.segment_phase] / np.maximum(plan.per_phase[plan.segment_phase], 1)
    group_flow = np.bincount(plan.next_group, weights=to_take, minlength=len(plan.per_group))
    incoming += group_flow[plan.own_group] / plan.per_group[plan.own_group]
    # Exit: each behaviour's outflow spread over every segment of the other behaviours.
    n = len(plan.segment_start)
    out_b = np.bincount(plan.segment_behaviour, weights=to_exit, minlength=len(plan.per_behaviour))
    share = out_b / np.maximum(n - plan.per_behaviour, 1)
    incoming += share.sum() - share[plan.segment_behaviour]
    np.add.at(out, plan.segment_start, incoming)
    return out


def forward_log_likelihood(model: HierarchicalModel, y: np.ndarray, plan: ForwardPlan | None = None) -> float:
    """log p(y_1..T) under the model, by the scaled forward recursion (Eq. 14).

    The numpy reference the runtime kernels will be tested against; here it lets
    training compare transition settings on held-out takes.

    Parameters
    ----------
    y : ndarray, shape (T, D)
        IMU features of one take.
    """
    plan = plan or forward_plan(model)
    templates = model.arrays["state_y"].astype(np.float64)
    sigma = model.arrays["emission_sigma"].astype(np.float64)
    log_norm = -np.sum(np.log(sigma)) - 0.5 * len(sigma) * np.log(2 * np.pi)
    alpha = np.full(model.num_states, 1.0 / model.num_states)
    total = 0.0
    for t, yt in enumerate(y):
        alpha, log_c = emission_update(forward_step(model, plan, alpha) if t else alpha, templates, yt, sigma)
        total += log_c + log_norm
    return float(total)


def emission_update(pred: np.ndarray, templates: np.ndarray, y: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, float]:
    """Template emissions times the predicted mass, scaled (Eq. 14, numpy).

    Returns the filtered mass (S,) and ``log sum_i pred_i exp(-z_i / 2)`` (without
    the Gaussian's normaliser), shifted by the nearest reachable state so that
    neither the exponentials nor the sum under- or overflow.
    """
    z = (((templates - y) / sigma) ** 2).sum(axis=1)
    reachable = pred > 0
    shift = z[reachable].min()
    alpha = np.where(reachable, pred * np.exp(-0.5 * (np.where(reachable, z, shift) - shift)), 0.0)
    c = alpha.sum()
    return alpha / c, float(np.log(c) - 0.5 * shift)
