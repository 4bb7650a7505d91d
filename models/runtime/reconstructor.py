"""Reconstruction at runtime: 30 Hz IMU features in, full-body poses out
(method.md sections 7 and 8).

One :class:`Reconstructor` per sensor. Every :meth:`Reconstructor.step`:

1. **Forward pass** over the hierarchical model (Eq. 14, scaled), one of two
   window variants (method.md section 8):

   - ``"online"`` (default): one forward filter that runs for ever; a recovery
     floor spreads a small share of the mass over every segment start each frame,
     so after a dropout or an unknown movement it re-enters within frames;
   - ``"window"``: the recursion re-run from the prior over the last ``window``
     frames at every step (bounded memory of the past; costs ``window`` times more).

   The emissions are the template Gaussians (Eq. 8-9) with widths per phase
   (``phase_widths``). States whose predicted mass falls below ``beam`` times the
   largest are pruned, and those other than segment starts below ``interior_beam``
   times it. By default the step visits the segment starts and the few
   other states holding mass only (``forward="sparse"``; ``"dense"``, every state,
   is the reference it equals).
2. **Phase posterior** (sum of mass per phase) and the **K segments** with the most
   mass, each at its most probable frame.
3. **Reactive interpolation** of those K candidates with the Gaussian regression
   from IMU to pose around each (Eq. 5-7, 10-13; by default for the hips, legs and
   root motion only, ``regression_joints``); rotations averaged on one hemisphere
   and renormalised.
4. **Velocity-based blending** when the leading candidate jumps to an unrelated
   segment (another take, or not the continuation of the last one): the previous
   motion is carried on and the difference decays with ``blend_half_life``.
5. **Root motion**: root delta and yaw delta integrated into a world position and
   heading (re-anchorable with :meth:`Reconstructor.reset`).
6. **Foot clean-up**: a foot the model says is on the ground is locked where it
   landed (two-bone IK of hip, knee, ankle) until it lifts or the lock leaves the
   leg's reach; no ankle goes below its standing height.

Buffers are allocated once in the constructor; a step allocates no arrays (the
returned :class:`Pose` holds views of them: copy what you keep).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gaitcast.errors import ModelError
from gaitcast.models.learning.hmm import ForwardPlan, HierarchicalModel, forward_plan
from gaitcast.models.runtime import kernels, postprocess
from gaitcast.models.runtime.network import Network, estimators_of, has_network
from gaitcast.models.sensor.features import FRAME_RATE

VARIANTS = ("online", "window")
FORWARDS = ("sparse", "dense")
"""How the HMM's forward pass is computed (:attr:`RuntimeConfig.forward`)."""
REGRESSION_JOINTS = ("legs", "all")
CANDIDATES = ("all", "phase")
ESTIMATORS = ("auto", "hmm", "learned")
"""``auto``: the learned estimator if the model carries one, else the HMM."""


def chi2_survival(x: np.ndarray, dof: int) -> np.ndarray:
    """P(X > x) for X chi-square with an integer ``dof``, (n,) from (n,).

    The closed forms of the regularised upper incomplete gamma function Q(dof/2,
    x/2) for integer and half-integer shapes (stdlib ``erfc`` for the latter): what
    ``scipy.stats.chi2.sf`` gives, without importing scipy.stats (70 MB of resident
    memory in every daemon).
    """
    h = np.asarray(x, dtype=np.float64) / 2.0
    term = np.exp(-h)
    if dof % 2 == 0:
        total, k = term.copy(), 1
        while k < dof // 2:
            term = term * h / k
            total += term
            k += 1
        return np.clip(total, 0.0, 1.0)
    total = np.array([math.erfc(math.sqrt(v)) for v in h])
    term = term * np.sqrt(h) / math.gamma(1.5)  # k = 1: h^(1/2) e^-h / Gamma(3/2)
    for k in range(1, (dof - 1) // 2 + 1):
        if k > 1:
            term = term * h / (k - 0.5)
        total += term
    return np.clip(total, 0.0, 1.0)


def _i64(values: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=np.int64)


def resolve_estimator(model: HierarchicalModel, estimator: str) -> str:
    """``"hmm"`` or ``"learned"``: what ``estimator`` (:data:`ESTIMATORS`) runs on ``model``.

    Raises
    ------
    ModelError
        ``learned`` asked of a model without a learned estimator.
    """
    if estimator == "auto":
        return "learned" if has_network(model.arrays) else "hmm"
    if estimator == "learned" and not has_network(model.arrays):
        raise ModelError("the model carries no learned estimator (train one with `gaitcast train --learned`), or use the estimator `hmm`")
    return estimator


def available_estimators(model: HierarchicalModel) -> list[str]:
    """The estimators ``model`` can run: ``hmm``, and ``learned`` if it carries one."""
    return estimators_of(model.arrays)


def phase_names(model: HierarchicalModel) -> list[str]:
    """The model's phases as ``behaviour/phase``, in its order."""
    return [f"{b}/{p}" for b, p in model.meta["phases"]]


@dataclass(frozen=True)
class PoseColumns:
    """Where each part of a stored pose-feature vector starts (from the model's
    ``pose_features`` meta, in its order); -1 for parts an older model lacks."""

    rotations: int
    root_delta: int
    yaw_delta: int
    root_height: int
    contacts: int
    sensor_yaw: int
    width: int = 0
    """All the parts' columns together (X)."""

    @classmethod
    def of(cls, model: HierarchicalModel) -> PoseColumns:
        pf = model.meta["pose_features"]
        start, found = 0, {}
        for part in ("rotations", "root_delta", "yaw_delta", "root_height", "contacts", "sensor_yaw"):
            if part in pf:
                found[part] = start
                start += int(pf[part])
        found["width"] = start
        return cls(**{f: found.get(f, -1) for f in cls.__dataclass_fields__})


def emission_sigma(model: HierarchicalModel, factor: float | None) -> np.ndarray:
    """Emission standard deviations (D,): ``factor`` times the residual spread the
    model's widths were derived from (training stores that spread times its own
    chosen factor), or the model's widths as they are if ``factor`` is None."""
    sigma = model.arrays["emission_sigma"].astype(np.float64)
    if factor is None:
        return sigma
    chosen = (model.meta.get("validation", {}).get("chosen") or {}).get("sigma_factor", 1.0)
    return sigma / float(chosen) * factor


def phase_spread(model: HierarchicalModel) -> np.ndarray:
    """Each phase's spread of IMU features around its aligned-frame means,
    relative to the whole model's, (P, D).

    Training's emission widths come from the whole model's spread (the residuals
    of every state's features around its aligned frame's mean); a running phase's
    templates spread about twice as wide as a walking one's. Phases of fewer than
    3 segments get 1 (too few to say: one segment is its own mean).
    """
    a = model.arrays
    phase = a["segment_phase"][a["state_segment"]].astype(np.int64)
    residual = a["state_y"].astype(np.float32) - a["gauss_mu_y"][model.aligned_frames()]
    total = np.maximum(residual.std(axis=0), 1e-3)
    p = len(a["phase_next"])
    count = np.bincount(phase, minlength=p).astype(np.float64)
    out = np.ones((p, residual.shape[1]))
    known = np.bincount(a["segment_phase"], minlength=p) >= 3
    for d in range(residual.shape[1]):
        col = residual[:, d].astype(np.float64)
        mean = np.bincount(phase, weights=col, minlength=p)[known] / count[known]
        var = np.bincount(phase, weights=col * col, minlength=p)[known] / count[known] - mean * mean
        out[known, d] = np.maximum(np.sqrt(np.maximum(var, 0.0)), 1e-3) / total[d]
    return out


@dataclass(frozen=True)
class SparseLayout:
    """The sparse forward step's order of the states and its table of segments
    (:mod:`gaitcast.models.runtime.kernels`, "the sparse forward step").

    The sparse order puts the start of segment ``g`` at index ``g`` and then the
    other (interior) states, segment after segment, each segment's in its order.

    Attributes
    ----------
    order : (S,) int64
        The model's state at each index of the sparse order.
    rank : (S,) int64
        Each model state's index in the sparse order (``rank[order] = arange(S)``).
    segments : (G, 6) int64
        Per segment (columns ``kernels.SEG_*``): where its interior states begin,
        its length, phase, behaviour, (take, phase) group, and the group its
        within-take share goes to.
    bounds : (G + 1,) int64
        Where each segment's interior states begin, and ``S`` last: segment
        ``g``'s are ``[bounds[g], bounds[g + 1])``.
    segment_of : (S,) int32
        The segment of each interior state (-1 at the starts).
    short : (n,) int64
        The segments of one or two states, ascending (their start is one of the
        last two states, from which mass leaves a segment).
    start_columns : (2, G) int32
        Each segment's phase and (take, phase) group (rows ``kernels.START_*``):
        the columns of ``segments`` the pass over all the starts reads, compact.
    phase_runs : (R + 1,) int64
        Where each run of segments of one phase begins, and ``G`` last (:func:`runs_of`).
    split : (G, 4) float64, per_behaviour : (B,), per_group : (N,) int64
        The :class:`gaitcast.models.learning.hmm.ForwardPlan`'s.
    phase_table : (3, P) int64
        Per phase (rows ``kernels.PHASE_*``): the next phase, its behaviour, its segments.
    """

    order: np.ndarray
    rank: np.ndarray
    segments: np.ndarray
    bounds: np.ndarray
    segment_of: np.ndarray
    short: np.ndarray
    start_columns: np.ndarray
    phase_runs: np.ndarray
    split: np.ndarray
    phase_table: np.ndarray
    per_behaviour: np.ndarray
    per_group: np.ndarray

    def predict_args(self) -> tuple[np.ndarray, ...]:
        """The arrays :func:`gaitcast.models.runtime.kernels.predict_sparse` takes after ``counts``, in its order."""
        return self.bounds, self.segment_of, self.short, self.start_columns, self.segments, self.split, self.phase_table, self.per_behaviour, self.per_group

    def predict_scratch(self) -> tuple[np.ndarray, np.ndarray]:
        """New scratch buffers for :func:`gaitcast.models.runtime.kernels.predict_sparse` (its last two arguments)."""
        g = len(self.segments)
        return np.zeros(2 * self.phase_table.shape[1] + len(self.per_behaviour) + len(self.per_group) + g), np.empty((2, g), dtype=np.int64)

    @property
    def start_phase(self) -> np.ndarray:
        """Each segment's phase, (G,) int32 (a view)."""
        return self.start_columns[kernels.START_PHASE]


def sparse_layout(plan: ForwardPlan) -> SparseLayout:
    """The sparse forward step's layout of the transitions ``plan``
    (:func:`gaitcast.models.learning.hmm.forward_plan`)."""
    k = kernels
    starts = _i64(plan.segment_start)
    lengths = _i64(plan.last) - starts + 1
    g, s = len(starts), int(lengths.sum())
    interior = g + np.cumsum(lengths - 1) - (lengths - 1)  # where each segment's interior states begin
    segment_of_interior = np.repeat(np.arange(g), lengths - 1)
    order = np.empty(s, dtype=np.int64)
    order[:g] = starts
    order[g:] = starts[segment_of_interior] + 1 + (np.arange(s - g) - (interior[segment_of_interior] - g))
    rank = np.empty(s, dtype=np.int64)
    rank[order] = np.arange(s)
    segments = np.empty((g, 6), dtype=np.int64)
    segments[:, k.SEG_INTERIOR], segments[:, k.SEG_LENGTH] = interior, lengths
    segments[:, k.SEG_PHASE], segments[:, k.SEG_BEHAVIOUR] = plan.segment_phase, plan.segment_behaviour
    segments[:, k.SEG_OWN_GROUP], segments[:, k.SEG_NEXT_GROUP] = plan.own_group, plan.next_group
    phase_behaviour = np.zeros(len(plan.per_phase), dtype=np.int64)
    phase_behaviour[plan.segment_phase] = plan.segment_behaviour
    if not np.array_equal(phase_behaviour[plan.segment_phase], plan.segment_behaviour):
        raise ValueError("a phase's segments belong to different behaviours")
    segment_of = np.full(s, -1, dtype=np.int32)
    segment_of[g:] = segment_of_interior
    start_columns = np.empty((2, g), dtype=np.int32)
    start_columns[k.START_PHASE], start_columns[k.START_GROUP] = plan.segment_phase, plan.own_group
    phase_table = np.empty((3, len(plan.per_phase)), dtype=np.int64)
    phase_table[k.PHASE_NEXT], phase_table[k.PHASE_BEHAVIOUR], phase_table[k.PHASE_SEGMENTS] = plan.phase_next, phase_behaviour, plan.per_phase
    return SparseLayout(
        order=order, rank=rank, segments=segments, bounds=np.append(interior, s).astype(np.int64), segment_of=segment_of,
        short=np.flatnonzero(lengths <= 2).astype(np.int64), start_columns=start_columns, phase_runs=runs_of(plan.segment_phase),
        split=np.ascontiguousarray(plan.split, dtype=np.float64), phase_table=phase_table, per_behaviour=_i64(plan.per_behaviour), per_group=_i64(plan.per_group),
    )


def runs_of(values: np.ndarray) -> np.ndarray:
    """Where each run of equal consecutive ``values`` (n,) begins, and ``n`` last,
    (R + 1,) int64 (a trained model's segments of a phase are one run, and so
    are its starts of one width row)."""
    change = np.flatnonzero(np.diff(values)) + 1
    return np.concatenate(([0], change, [len(values)])).astype(np.int64)


class HeadingFilter:
    """The body's heading: predicted yaw deltas integrated, pulled towards the
    heading the sensor's own yaw implies.

    The model predicts, besides the yaw delta, where the sensor's forward axis
    points relative to the body (it swings with the gait, so it is a pose
    feature). The sensor's yaw minus that is a drift-free but noisy heading, up to
    the unknown zero of the sensor's world (magnetic north, or wherever its
    filter started): the offset is learnt over the first ``settle`` frames after
    a reset, while the integrated heading is still true; afterwards every frame
    moves the heading ``gain`` of the way towards the sensor's.

    Parameters
    ----------
    gain : float
        Share of the disagreement corrected per frame (0: integrate only).
    settle : int
        Frames used to learn the sensor's yaw offset.
    """

    def __init__(self, gain: float = 0.15, settle: int = 30) -> None:
        self.gain, self.settle = gain, settle
        self.reset(0.0)

    def reset(self, heading: float) -> None:
        self.heading = float(heading)
        self.innovation = 0.0
        """The last disagreement between the sensor's heading and the model's, radians."""
        self._frames = 0
        self._seen = 0
        self._c = self._s = 0.0
        self._offset = 0.0

    def step(self, yaw_delta: float, sensor_yaw: float, rel_cos: float, rel_sin: float) -> float:
        """The heading of this frame, radians."""
        if self._frames:
            self.heading += yaw_delta
        self._frames += 1
        # math, not numpy: these are scalars (numpy's per-call cost was 7-9 us of a step).
        if self.gain <= 0 or not math.isfinite(sensor_yaw) or rel_cos * rel_cos + rel_sin * rel_sin < 0.01:
            return self.heading
        estimate = sensor_yaw - math.atan2(rel_sin, rel_cos)
        if self._seen < self.settle:
            d = self.heading - estimate
            self._c += math.cos(d)
            self._s += math.sin(d)
            self._offset = math.atan2(self._s, self._c)
        else:
            error = estimate + self._offset - self.heading
            self.innovation = math.atan2(math.sin(error), math.cos(error))
            self.heading += self.gain * self.innovation
        self._seen += 1
        return self.heading


class RootMotion:
    """The root's world position and heading, integrated frame by frame from
    predicted pose features (root delta in the last frame's heading frame, yaw
    delta, root height), the heading through a :class:`HeadingFilter`. The
    runtime and the evaluation's baselines share it.

    Parameters
    ----------
    columns : PoseColumns
    heading_gain : float
    """

    def __init__(self, columns: PoseColumns, heading_gain: float) -> None:
        self.columns = columns
        self.heading_filter = HeadingFilter(heading_gain)
        self.position = np.zeros(3)
        self.delta = np.zeros(3)
        """The last step's displacement (forward, left, up), metres, in the heading
        before it; from the anchor on the first step after :meth:`reset`."""
        self.reset(None, 0.0)

    def reset(self, position: np.ndarray | None, heading: float) -> None:
        """Anchor: the root at ``position`` (metres, world; None: the origin) facing ``heading``."""
        self.position[:] = 0.0 if position is None else position
        self.heading = float(heading)
        self.yaw_delta = 0.0
        self._first = True
        self.heading_filter.reset(heading)

    def step(self, x: np.ndarray, sensor_yaw: float) -> None:
        """Advance by one frame's pose features ``x`` (X,) and the sensor's yaw (NaN: none)."""
        col = self.columns
        s, c = math.sin(self.heading), math.cos(self.heading)
        x0, y0, z0 = self.position.tolist()
        if not self._first:
            forward, left = float(x[col.root_delta]), float(x[col.root_delta + 1])
            self.position[0] += s * forward + c * left
            self.position[2] += c * forward - s * left
        self._first = False
        k = col.sensor_yaw
        before = self.heading
        if k >= 0:
            self.heading = self.heading_filter.step(float(x[col.yaw_delta]), sensor_yaw, float(x[k]), float(x[k + 1]))
        else:
            self.heading = self.heading_filter.step(float(x[col.yaw_delta]), float("nan"), 0.0, 0.0)
        self.yaw_delta = self.heading - before
        self.position[1] = x[col.root_height]
        # The displacement actually made, so that integrating the deltas gives
        # root_position exactly (the predicted vertical delta and the predicted
        # height disagree by millimetres a frame).
        dx, dz = self.position[0] - x0, self.position[2] - z0
        self.delta[0] = s * dx + c * dz
        self.delta[1] = c * dx - s * dz
        self.delta[2] = self.position[1] - y0


@dataclass(frozen=True)
class RuntimeConfig:
    """How the runtime reconstructs.

    The defaults were chosen on a validation style never trained on nor reported
    (``youthful`` of the Bandai set, with a model trained on four other styles):
    see the README's "Reconstruction at runtime".

    Attributes
    ----------
    variant : {"online", "window"}
    window : int
        Frames re-run by the ``"window"`` variant.
    floor : float
        Share of the mass spread over segment starts per frame (``"online"``).
    beam : float
        Relative mass below which states are pruned (0: keep all).
    interior_beam : float
        Relative mass below which states other than segment starts are pruned
        (0: ``beam``'s). The starts keep the recovery floor's share (1e-3 over
        12,096 starts on the default: 8e-8 each), which a cut ``beam *
        max(pred)`` above it would remove (on the default's 72 validation takes,
        HMM: 7.46 cm at ``beam`` 1e-7, 8.98 at 1e-6); inside the segments a cut of 1e-5 costs 7.46 -> 7.48 cm
        there and cuts the step's p99 by a third (side by side).
    k : int
        Segments interpolated; 0: the model's own choice (made in training on
        held-out takes of its own styles: 8 for the bundled model). 64 was chosen
        on the validation style: a broader average generalises better to a new gait.
    regression : bool
        Apply the Gaussian regression around each candidate (Eq. 5-7).
    regression_joints : {"legs", "all"}
        Which rotations the regression corrects: ``"legs"``, the hips and the leg
        chains (the shin's sensor measures them; the root motion, height and
        contacts are always corrected), or ``"all"``, every joint. On the
        validation style the regression made the arms and hands worse (it passes
        sensor noise on to joints the shin only constrains through the phase).
    blend_half_life : float
        Seconds for a blending offset to halve (0, the default: no blending; on
        the validation style it cost accuracy at every setting tried, see the README).
    blend_threshold_deg : float
        Smallest jump of a joint (beyond the motion carried on) that starts a blend.
    foot_cleanup : bool
        Lock planted feet by two-bone IK, keep ankles above the floor (off by
        default: on the validation style it cost accuracy, 0.13 cm).
    confidence_smoothing : float
        Seconds of the confidence's exponential smoothing.
    heading_tolerance_deg : float
        How far the sensor's heading may disagree with the model's before the
        confidence drops (a turn the model cannot explain shows up there).
    heading_gain : float
        How fast the sensor's yaw corrects the heading (:class:`HeadingFilter`).
    emission_factor : float or None
        Emission widths as this factor times the training residual spread of the
        IMU features (:func:`emission_sigma`); None: the model's own factor (chosen
        in training by held-out log-likelihood, not by pose error).
    phase_widths : float
        How far each phase's emission widths follow its own spread of IMU
        features (:func:`phase_spread`), as a power of it: 0, one width for every
        phase (the paper's template emission); 1, each phase fully its own.
    weight_power : float
        Candidates are weighted by their segment's mass to this power (1: in
        proportion; smaller: more evenly, a broader average).
    mount_tolerance_deg : float
        The smallest width, as an angle, of the gravity-direction emissions: how
        far a strapped-on sensor may sit off the training mount before the
        templates stop matching (their spread in training is about one degree).
    take_continuity : float
        Share of a segment's next-phase mass that stays with the next phase's
        segments of its own training take (:func:`gaitcast.models.learning.hmm.forward_plan`);
        the rest goes to every segment of the next phase, the paper's rule (0).
        The belief then remembers whose gait it is following across strides,
        not only the phase.
    candidates : {"all", "phase"}
        Where the K interpolated segments come from: the heaviest of all segments
        (``all``), or of the most probable phase only (``phase``: the paper's "K
        segments of a phase state", fewer when that phase has fewer).
    reactive : bool
        Close the paper's reactive loop (method.md section 7): the interpolated
        model of the K candidates (Eq. 10-12, ``Sigma = sum w_k^2 Sigma_k``), one
        frame ahead, is the emission of their next states in the next forward
        step (:func:`gaitcast.models.runtime.kernels.reinterpolate`); the ``online``
        variant only.
    estimator : {"auto", "hmm", "learned"}
        What turns IMU features into pose features: the HMM (the forward pass and
        the interpolation of its K best segments) or the learned estimator
        (:mod:`gaitcast.models.runtime.network`) the model file may carry; ``auto``, the
        learned one when the model has it. The settings above that name the
        forward pass, the segments or the regression apply to the HMM only.
    forward : {"sparse", "dense"}
        How the HMM's forward pass is computed: ``sparse`` (the kernels' "sparse
        forward step") visits the segment starts, which the floor and the flows
        between segments reach every frame, and the few other states holding mass
        and their successors; ``dense`` visits every state (the reference). They
        agree to rounding (tested: filtered mass within 1e-9 absolute, the same K
        segments and candidates, every pose value within 1e-9).
    novelty : bool
        The learned estimator's confidence also falls when its state is unlike
        those of known motion (:func:`gaitcast.models.runtime.network.familiarity`;
        model files that carry the statistics).
    members : int
        The learned estimator's ensemble members run, the first so many (0: all
        the model file holds). Each costs about a network step of CPU (see "How
        fast"); fewer is less accurate ("How good").

    """

    variant: str = "online"
    window: int = 15
    floor: float = 1e-3
    beam: float = 1e-7
    interior_beam: float = 1e-5
    k: int = 64
    regression: bool = True
    regression_joints: str = "legs"
    blend_half_life: float = 0.0
    blend_threshold_deg: float = 15.0
    foot_cleanup: bool = False
    confidence_smoothing: float = 0.3
    heading_tolerance_deg: float = 10.0
    heading_gain: float = 0.15
    emission_factor: float | None = 0.6
    phase_widths: float = 0.5
    weight_power: float = 0.5
    mount_tolerance_deg: float = 6.0
    take_continuity: float = 0.95
    candidates: str = "all"
    reactive: bool = False
    estimator: str = "auto"
    forward: str = "sparse"
    novelty: bool = True
    members: int = 0

    def __post_init__(self) -> None:
        if self.forward not in FORWARDS:
            raise ValueError(f"forward {self.forward!r}: one of {', '.join(FORWARDS)}")
        if self.reactive and self.variant != "online":
            raise ValueError("reactive: the online variant only (the window variant re-runs from the prior)")
        if self.candidates not in CANDIDATES:
            raise ValueError(f"candidates {self.candidates!r}: one of {', '.join(CANDIDATES)}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator {self.estimator!r}: one of {', '.join(ESTIMATORS)}")
        if self.variant not in VARIANTS:
            raise ValueError(f"variant {self.variant!r}: one of {', '.join(VARIANTS)}")
        if self.window < 1 or not 0.0 <= self.floor < 1.0 or not 0.0 <= self.beam < 1.0 or not 0.0 <= self.interior_beam < 1.0:
            raise ValueError("window must be >= 1, floor, beam and interior_beam in [0, 1)")
        if self.k < 0:
            raise ValueError("k must be >= 0 (0: the model's own choice)")
        if self.members < 0:
            raise ValueError("members must be >= 0 (0: all the model file holds)")
        if self.regression_joints not in REGRESSION_JOINTS:
            raise ValueError(f"regression_joints {self.regression_joints!r}: one of {', '.join(REGRESSION_JOINTS)}")
        if not 0.0 <= self.phase_widths <= 1.0:
            raise ValueError("phase_widths must be in [0, 1]")
        if not 0.0 <= self.take_continuity <= 1.0:
            raise ValueError("take_continuity must be in [0, 1]")
        if self.emission_factor is not None and not self.emission_factor > 0:
            raise ValueError("emission_factor must be positive")


RECORDED_BEFORE = {"phase_widths": 0.0, "regression_joints": "all", "k": 0, "take_continuity": 0.0, "estimator": "hmm", "candidates": "all", "reactive": False,
                   "interior_beam": 0.0}
"""What a runtime setting an older recording's header lacks did then (before it
existed, or before its default changed from "the model's"), so that a replay
reproduces the live run."""


@dataclass
class Pose:
    """One reconstructed frame. Arrays are views of the reconstructor's buffers,
    valid until the next step.

    Attributes
    ----------
    rotations : ndarray, shape (J, 4)
        Local joint rotations, w-first; the hips' is heading-free (add ``heading``).
    root_delta : ndarray, shape (3,)
        Hips displacement since the last frame in the last frame's heading frame
        (forward, left, up), metres: exactly the change of ``root_position``
        (after a reset, the change from the anchor).
    yaw_delta : float
        Heading change since the last frame, radians, positive turning left: the
        model's, plus the correction from the sensor's yaw (so that integrating
        it gives ``heading``).
    root_height : float
        Hips height above the floor, metres.
    root_position : ndarray, shape (3,)
        Integrated hips position, metres, world frame.
    heading : float
        Integrated heading, radians.
    phase : int
        Most probable phase (index into the model's phases).
    phase_posterior : ndarray, shape (P,)
    confidence : float
        In [0, 1], smoothed: how well the recent IMU frames fit the model (the
        HMM: the chi-square survival of the posterior-mean distance to its
        templates; the learned estimator: its own estimate of ``exp(-e / 5 cm)``,
        ``e`` its pose's mean joint distance from the truth) times how well its turning agrees with the sensor's
        own yaw.
    contacts : ndarray, shape (2,)
        Probability that the left and right foot are on the ground.
    log_likelihood : float
        log p(y_t | y_1..t-1) under the HMM (0 with the learned estimator).
    """

    rotations: np.ndarray
    root_delta: np.ndarray
    yaw_delta: float
    root_height: float
    root_position: np.ndarray
    heading: float
    phase: int
    phase_posterior: np.ndarray
    confidence: float
    contacts: np.ndarray
    log_likelihood: float


class Reconstructor:
    """Turns 30 Hz IMU feature vectors into poses with one model.

    Parameters
    ----------
    model : HierarchicalModel
    config : RuntimeConfig
    """

    def __init__(self, model: HierarchicalModel, config: RuntimeConfig = RuntimeConfig()) -> None:
        self.model = model
        self.config = config
        self.estimator = resolve_estimator(model, config.estimator)
        """The estimator running: ``"hmm"`` or ``"learned"``."""
        a = model.arrays
        self._segment_phase = _i64(a["segment_phase"])
        self._segment_take = _i64(a["segment_take"])
        self._phase_next = _i64(a["phase_next"])
        pf = model.meta["pose_features"]
        self.n_rot = int(pf["rotations"])
        self.columns = PoseColumns.of(model)
        self._root = RootMotion(self.columns, config.heading_gain)
        g, p = len(a["segment_start"]), len(self._phase_next)
        d, x_dim = len(model.meta["imu_features"]["names"]), self.columns.width
        self.num_joints = self.n_rot // 4
        self.k = int(config.k or model.meta.get("k_segments", 8))
        self.k = max(1, min(self.k, g))
        # Buffers (allocated once).
        self._top = np.zeros(self.k, dtype=np.int64)
        self._phase_posterior = np.zeros(p)
        self._y = np.empty(d)
        self._raw = np.empty(x_dim)
        self._out = np.empty(x_dim)
        self._prev = np.empty(x_dim)
        self._prev2 = np.empty(x_dim)
        self._offset = np.zeros(x_dim)
        self._offset[0 : self.n_rot : 4] = 1.0
        self._scratch = np.zeros(20)
        self._blend_scratch = np.zeros(8)
        # Skeleton for root motion and foot clean-up.
        self._parents = _i64(a["skeleton_parents"])
        self._offsets = np.ascontiguousarray(a["skeleton_offsets"], dtype=np.float64)
        names = list(model.meta["skeleton"]["names"])
        joint = model.joint_index
        self.hips = joint("hips")
        """Index of the hips joint (the root the pose's root motion moves)."""
        self._folded = np.zeros(len(names), dtype=bool)
        j = int(self._parents[self.hips])
        while j >= 0:
            self._folded[j] = True
            j = int(self._parents[j])
        self._legs = np.array([[joint(f"{side}_upper_leg"), joint(f"{side}_lower_leg"), joint(f"{side}_foot")] for side in ("left", "right")], dtype=np.int64)
        self._local = np.zeros((len(names), 4))
        self._rot_g = np.zeros((len(names), 4))
        self._pos_g = np.zeros((len(names), 3))
        self._root_rot = np.zeros(4)
        self._root_delta = np.zeros(3)
        self._contacts = np.zeros(2)
        self._locked = np.zeros(2, dtype=bool)
        self._lock = np.zeros((2, 3))
        self._target = np.zeros(3)
        self._ankle_floor = self._standing_ankle_heights()
        self._blend_cos = float(np.cos(np.radians(config.blend_threshold_deg) / 2))
        self.blends = 0
        """Blends started since construction (velocity-based blending)."""
        self._decay = 0.5 ** (1.0 / (FRAME_RATE * config.blend_half_life)) if config.blend_half_life > 0 else 0.0
        self._heading_tolerance = float(np.radians(config.heading_tolerance_deg))
        self._conf_alpha = 1.0 - np.exp(-1.0 / (FRAME_RATE * max(config.confidence_smoothing, 1e-6)))
        # The learned estimator never runs the forward pass: none of its tables
        # (the per-state arrays are most of a model file).
        self._sparse = False
        if self.estimator == "hmm":
            self._init_forward_pass(model, config, d, x_dim)
        else:
            self._net = Network(a, d, self.num_joints, p, novelty=config.novelty, members=config.members)
            self._reference = np.ascontiguousarray(a["rotation_reference"], dtype=np.float64)
        self.reset()

    def _init_forward_pass(self, model: HierarchicalModel, config: RuntimeConfig, d: int, x_dim: int) -> None:
        """The HMM estimator's tables and buffers (the forward pass, the K segments' interpolation)."""
        a = model.arrays
        if "state_x" not in a:
            raise ModelError("this model was loaded without the HMM's tables (for the learned estimator only): load it whole for the estimator `hmm`")
        plan = forward_plan(model, config.take_continuity)
        self._plan = plan.kernel_args()
        t = model.transitions
        self._frame_moves = (float(t.frame_self), float(t.frame_next), float(t.frame_skip))
        self._templates = np.ascontiguousarray(a["state_y"], dtype=np.float32)
        # float16 rows as their bit patterns: kernels.gather converts the K it needs.
        self._state_x = np.ascontiguousarray(a["state_x"], dtype=np.float16).view(np.uint16)
        self._state_y = np.ascontiguousarray(a["state_y"], dtype=np.float16).view(np.uint16)
        widths = emission_sigma(model, config.emission_factor)[None, :] * phase_spread(model) ** config.phase_widths  # (P, D)
        up = [i for i, name in enumerate(model.meta["imu_features"]["names"]) if name.startswith("up_")]
        widths[:, up] = np.maximum(widths[:, up], np.sin(np.radians(config.mount_tolerance_deg)))
        # One row per aligned frame (each phase's row repeated): the states' rows
        # are then _state_q, which the regression needs anyway, not a new (S,) array.
        q_phase = np.zeros(len(a["gauss_mu_y"]), dtype=np.int64)
        for p_, (start, n) in enumerate(zip(a["phase_gauss_start"], a["phase_frames"])):
            q_phase[start : start + n] = p_
        widths = widths[q_phase]  # (Q, D)
        self._inv_sigma = 1.0 / widths
        self._log_det = np.log(widths).sum(axis=1)
        self._log_norm = float(-0.5 * widths.shape[1] * np.log(2 * np.pi))
        self._gain = np.ascontiguousarray(a["gauss_gain"], dtype=np.float32)
        self._state_q = model.aligned_frames()
        self._segment_start = _i64(a["segment_start"])
        self._segment_length = _i64(a["segment_length"])
        s, g, p = model.num_states, len(self._segment_start), len(self._phase_next)
        self._alpha = np.full(s, 1.0 / s)
        self._pred = np.zeros(s)
        self._z = np.full(s, -1.0)
        self._segment_mass = np.empty(g)
        self._segment_best = np.empty(g, dtype=np.int64)
        self._sparse = config.forward == "sparse"
        if self._sparse:
            # The sparse step's arrays are in its order of the states (starts
            # first: SparseLayout), _alpha, _pred, _z and _segment_best included;
            # its lists (the kernels' module docstring): the interior states the
            # last update kept and those the last prediction reached, and their lengths.
            layout = sparse_layout(plan)
            self._sparse_plan = layout.predict_args()
            self._sparse_scratch = layout.predict_scratch()
            self._bounds, self._segment_of, self._start_phase, self._phase_runs = layout.bounds, layout.segment_of, layout.start_phase, layout.phase_runs
            self._segments, self._order, self._rank = layout.segments, layout.order, layout.rank
            self._sparse_templates = self._templates[layout.order]
            self._sparse_row = self._state_q[layout.order]
            self._start_templates = kernels.start_tiles(self._sparse_templates[:g])
            self._start_runs = runs_of(self._sparse_row[:g])
            if not config.reactive:
                self._templates = np.empty((0, d), dtype=np.float32)  # model-order templates only for the reactive loop's interpolated model (a slice would keep them)
            self._active = np.zeros(s, dtype=np.int64)
            self._touched = np.zeros(s, dtype=np.int64)
            self._counts = np.zeros(2, dtype=np.int64)
        else:
            self._is_start = np.zeros(s, dtype=np.bool_)
            self._is_start[self._segment_start] = True
            self._phase_flow = np.empty(p)  # kernels.predict's scratch (the sparse step's is in predict_scratch)
            self._behaviour_flow = np.empty(len(plan.per_behaviour))
            self._group_flow = np.zeros(len(plan.per_group))
        self._weights = np.empty(self.k)
        self._cand_state = np.empty(self.k, dtype=np.int64)
        self._cand_q = np.empty(self.k, dtype=np.int64)
        self._cand_x = np.empty((self.k, x_dim), dtype=np.float32)
        self._cand_y = np.empty((self.k, d), dtype=np.float32)
        self._regress_residual = np.empty(d)  # kernels.interpolate's scratch
        self._regress_done = np.empty(self.k, dtype=np.bool_)
        # The reactive loop: the candidates' interpolated model one frame ahead
        # (the per-state arrays only when it is on: 0.8 MB a daemon on the default model).
        self._state_frame = _i64(a["state_frame"]) if config.reactive else np.zeros(0, dtype=np.int64)
        self._state_segment = _i64(a["state_segment"]) if config.reactive else np.zeros(0, dtype=np.int64)
        self._next_state = np.full(self.k, -1, dtype=np.int64)
        self._react_mu = np.zeros(d)
        self._react_inv_sigma = np.ones(d)
        self._react_log_v = np.zeros(self.k)
        self._react_log_det = 0.0
        self._regress = self._regressed_columns(model, x_dim)
        self._history = np.zeros((config.window, d))  # "window": the last informative frames, newest last
        self._chi2_step = 40.0 * d / 4095
        self._chi2_sf = chi2_survival(np.arange(4096) * self._chi2_step, d)

    # --- public ---

    @property
    def phases(self) -> list[str]:
        """Phase names, ``behaviour/phase``, in the model's order."""
        return phase_names(self.model)

    def reset(self, position: np.ndarray | None = None, heading: float = 0.0) -> None:
        """Forget the past: the prior again, root at ``position`` facing ``heading``."""
        if self.estimator == "hmm":
            if self._sparse:
                kernels.uniform_mass(self._alpha, self._active, self._counts, len(self._segments))
            else:
                self._alpha[:] = 1.0 / len(self._alpha)
            self._next_state[:] = -1  # no interpolated model before the first frame
        else:
            self._net.reset()
        self._frames = 0
        self._informative = 0
        self._root.reset(position, heading)
        self._confidence = 1.0
        self._leader = -1
        self._locked[:] = False
        self._offset[:] = 0.0
        self._offset[0 : self.n_rot : 4] = 1.0

    def re_anchor(self, position: np.ndarray | None = None, heading: float = 0.0) -> None:
        """Put the root at ``position`` (metres, world; None: the origin) facing
        ``heading`` (radians), keeping the belief about the gait (a heading reset:
        the sensor's yaw offset is learnt again)."""
        self._root.reset(position, heading)
        self._locked[:] = False  # planted-foot locks were in the old frame

    def forget(self) -> None:
        """Forget the belief (the prior again) but keep the root where it is
        (after the sensor went silent: the gait is unknown, the place is not)."""
        self.reset(self._root.position.copy(), self._root.heading)

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the kernels this configuration
        uses, by three steps on the model's own mean features (and, for the HMM,
        one with no data: the sparse step has a kernel of its own for it), then
        reset to the anchor the reconstructor had."""
        position, heading = self._root.position.copy(), self._root.heading
        y = np.asarray(self.model.arrays["gauss_mu_y"][0], dtype=np.float64)
        for _ in range(3):  # blending starts on the third frame
            self.step(y, 0.0)
        if self.estimator == "hmm":
            self.step(np.full_like(y, np.nan))
        self.reset(position, heading)

    def step(self, y: np.ndarray, sensor_yaw: float = float("nan")) -> Pose:
        """Reconstruct the pose of one 30 Hz frame.

        Parameters
        ----------
        y : ndarray, shape (D,)
            The frame's IMU features (:func:`gaitcast.models.sensor.features.imu_frame_features`).
            Non-finite values (a dropout) are treated as a frame that says nothing.
        sensor_yaw : float, optional
            The sensor's yaw this frame (:func:`gaitcast.models.sensor.features.sensor_yaw`),
            radians: keeps the heading from drifting (NaN: integrate only).
        """
        cfg = self.config
        self._y[:] = y
        informative = math.isfinite(self._y.sum())
        if informative:
            self._informative += 1
        else:
            self._y[:] = 0.0
        if self.estimator == "learned":
            self._net.step(y)
            fit = self._net.pose(self._reference, self._raw, self.columns.root_delta, self.columns.contacts, self.columns.sensor_yaw, self._phase_posterior)
            log_c = emin = 0.0
        elif cfg.variant == "online":
            log_c, emin, zmean = self._filter_step(self._y, informative, first=self._frames == 0)
        else:
            # Re-run from the prior over the last `window` informative frames (a
            # dropout adds none: its output repeats the last one's).
            if informative:
                kernels.push(self._history, self._y)
            n = min(self._informative, cfg.window)
            log_c = emin = zmean = 0.0
            for i in range(cfg.window - n, cfg.window):
                log_c, emin, zmean = self._filter_step(self._history[i], True, first=i == cfg.window - n)
        if self.estimator == "hmm":
            if self._sparse:
                kernels.summarise_sparse(
                    self._alpha, self._active, self._counts, self._bounds, self._segment_of, self._start_phase, self._phase_runs, self._order,
                    self._segment_mass, self._segment_best, cfg.weight_power, self._top, self._weights, self._cand_state, self._phase_posterior,
                    cfg.candidates == "phase",
                )
            else:
                kernels.summarise(
                    self._alpha, self._segment_start, self._segment_length, self._segment_phase,
                    self._segment_mass, self._segment_best, cfg.weight_power, self._top, self._weights, self._cand_state, self._phase_posterior,
                    cfg.candidates == "phase",
                )
            self._interpolate(informative)
            if cfg.reactive:
                self._react_log_det = kernels.interpolated_model(
                    self._cand_state, self._weights, self._state_frame, self._state_segment, self._segment_length,
                    self._templates, self._inv_sigma, self._state_q, self._next_state, self._react_mu, self._react_inv_sigma,
                )
            fit = kernels.survival(zmean, self._chi2_step, self._chi2_sf)  # how well the frame fits the templates
        self._blend()
        self._root_motion(sensor_yaw if informative else float("nan"))
        if cfg.foot_cleanup:
            self._clean_feet()
        else:
            self._forward_kinematics()
        if informative:
            # How well the frame fits the model, times how well the model's
            # turning agrees with the sensor's.
            agree = self._root.heading_filter.innovation / self._heading_tolerance
            fit *= math.exp(-0.5 * agree * agree)
            self._confidence += self._conf_alpha * (fit - self._confidence)
        else:
            self._confidence *= 1.0 - self._conf_alpha
        self._frames += 1
        return Pose(
            rotations=self._local,
            root_delta=self._root_delta,
            yaw_delta=self._root.yaw_delta,
            root_height=float(self._out[self.columns.root_height]),
            root_position=self._root.position,
            heading=self._root.heading,
            phase=int(self._phase_posterior.argmax()),
            phase_posterior=self._phase_posterior,
            confidence=self._confidence,
            contacts=self._contacts,
            log_likelihood=(log_c - 0.5 * emin + self._log_norm) if informative and self.estimator == "hmm" else 0.0,
        )

    @property
    def root_position(self) -> np.ndarray:
        """The root's world position now, (3,) metres (a view)."""
        return self._root.position

    @property
    def heading(self) -> float:
        """The body's heading now, radians."""
        return self._root.heading

    @property
    def global_positions(self) -> np.ndarray:
        """World joint positions of the last step, (J, 3) metres (a view)."""
        return self._pos_g

    @property
    def global_rotations(self) -> np.ndarray:
        """World joint rotations of the last step, (J, 4) (a view)."""
        return self._rot_g

    @property
    def active_states(self) -> int:
        """States holding mass after the last step (the HMM's; counted over all S
        states: for benchmarks and tests, not per frame; 0 for the learned estimator)."""
        return int(np.count_nonzero(self._alpha)) if self.estimator == "hmm" else 0

    # --- the steps ---

    def _filter_step(self, y: np.ndarray, informative: bool, first: bool) -> tuple[float, float, float]:
        """One forward step of ``self._alpha`` on the IMU features ``y`` (D,)."""
        if self._sparse:
            return self._sparse_filter_step(y, informative, first)
        cfg = self.config
        alpha = self._alpha
        if first:
            self._pred[:] = 1.0 / len(self._pred)
        else:
            floor = cfg.floor if cfg.variant == "online" else 0.0
            kernels.predict(alpha, *self._plan, *self._frame_moves, floor, self._pred, self._phase_flow, self._behaviour_flow, self._group_flow)
        if not informative:
            alpha[:] = self._pred
            return 0.0, 0.0, 0.0
        log_c, emin, zmean = kernels.update(self._pred, self._templates, y, self._inv_sigma, self._state_q, self._log_det, cfg.beam, cfg.interior_beam,
                                            self._is_start, self._z, alpha)
        if cfg.reactive and not first:
            log_f, zmean = kernels.reinterpolate(alpha, self._pred, self._z, y, self._next_state, self._react_mu, self._react_inv_sigma,
                                                 self._react_log_det, log_c, emin, self._react_log_v)
            log_c += log_f
        return log_c, emin, zmean

    def _sparse_filter_step(self, y: np.ndarray, informative: bool, first: bool) -> tuple[float, float, float]:
        """:meth:`_filter_step` by the sparse kernels (``forward="sparse"``)."""
        cfg = self.config
        alpha, pred, counts, g = self._alpha, self._pred, self._counts, len(self._segments)
        if first:
            top = kernels.uniform_prediction(pred, self._touched, counts, g)
        else:
            floor = cfg.floor if cfg.variant == "online" else 0.0
            beam = max(cfg.beam, cfg.interior_beam) if informative else 0.0  # a frame with no data is not pruned: all of its prediction is kept
            top = kernels.predict_sparse(alpha, self._active, counts, *self._sparse_plan, *self._frame_moves, floor, beam,
                                         pred, self._touched, *self._sparse_scratch)
        if not informative:
            kernels.carry_prediction(pred, self._touched, counts, g, alpha, self._z, self._active)
            return 0.0, 0.0, 0.0
        log_c, emin, zmean = kernels.update_sparse(top, pred, self._touched, counts, g, self._sparse_templates, self._start_templates, self._start_runs, y, self._inv_sigma,
                                                   self._sparse_row, self._log_det, cfg.beam, cfg.interior_beam, self._z, alpha, self._active)
        if cfg.reactive and not first:
            log_f, zmean = kernels.reinterpolate_sparse(alpha, self._active, counts, g, self._rank, pred, self._z, y, self._next_state, self._react_mu,
                                                        self._react_inv_sigma, self._react_log_det, log_c, emin, self._react_log_v)
            log_c += log_f
        return log_c, emin, zmean

    def _interpolate(self, informative: bool) -> None:
        kernels.gather(self._cand_state, self._state_x, self._cand_x)
        kernels.gather(self._cand_state, self._state_y, self._cand_y)
        if self.config.regression and informative:
            np.take(self._state_q, self._cand_state, out=self._cand_q, mode="clip")  # "clip": no temporary
        else:
            self._cand_q[:] = -1  # a dropout says nothing to regress on
        kernels.interpolate(self._weights, self._cand_x, self._cand_y, self._cand_q, self._gain, self._y, self._regress, self.n_rot, self._raw,
                            self._regress_residual, self._regress_done)

    def _regressed_columns(self, model: HierarchicalModel, x_dim: int) -> np.ndarray:
        """(X,) bool: the pose columns the regression corrects (``regression_joints``)."""
        mask = np.ones(x_dim, dtype=np.bool_)
        if self.config.regression_joints == "legs":
            groups = model.joint_groups()
            kept = set(groups["legs"].tolist()) | {model.joint_index("hips")}
            for j in range(self.n_rot // 4):
                if j not in kept:
                    mask[4 * j : 4 * j + 4] = False
        return mask

    def _related(self, before: int, now: int) -> bool:
        """Whether segment ``now`` continues segment ``before`` (same take, the same
        segment or its next phase)."""
        if before < 0 or now == before:
            return True
        return bool(self._segment_take[now] == self._segment_take[before] and self._segment_phase[now] == self._phase_next[self._segment_phase[before]])

    def _blend(self) -> None:
        if self._decay == 0:  # no blending (the default): the raw pose, and no history to keep
            postprocess.finish_pose(self._raw, self.n_rot, self.columns.contacts, self._out, self._local, self._contacts)
            return
        leader = int(self._top[0])
        unrelated = not self._related(self._leader, leader)
        self._leader = leader
        if self._frames < 2:
            self._out[:] = self._raw
        elif postprocess.blend(self._raw, self._prev, self._prev2, self._offset, unrelated, self._blend_cos, self._decay, self.n_rot, self._out, self._blend_scratch):
            self.blends += 1
        self._prev2[:] = self._prev if self._frames else self._out
        self._prev[:] = self._out
        postprocess.finish_pose(self._out, self.n_rot, self.columns.contacts, self._out, self._local, self._contacts)

    def _root_motion(self, sensor_yaw: float) -> None:
        self._root.step(self._out, sensor_yaw)
        self._root_delta[:] = self._root.delta
        half = 0.5 * self._root.heading
        self._root_rot[0], self._root_rot[2] = math.cos(half), math.sin(half)  # about +Y

    def _forward_kinematics(self) -> None:
        postprocess.forward_kinematics(self._local, self._offsets, self._parents, self.hips, self._root_rot, self._root.position, self._folded, self._rot_g, self._pos_g)

    def _standing_ankle_heights(self) -> np.ndarray:
        """Each ankle's height above its toes in the rest pose: the lowest it can go."""
        local = np.zeros((len(self._parents), 4))
        local[:, 0] = 1.0
        rot_g, pos_g = np.zeros_like(local), np.zeros((len(self._parents), 3))
        postprocess.forward_kinematics(local, self._offsets, self._parents, self.hips, np.array([1.0, 0, 0, 0]), np.zeros(3), self._folded, rot_g, pos_g)
        lowest = pos_g[~self._folded, 1].min()
        return np.array([pos_g[foot, 1] - lowest for _, _, foot in self._legs])

    def _clean_feet(self) -> None:
        postprocess.clean_feet(
            self._local, self._offsets, self._parents, self.hips, self._root_rot, self._root.position, self._folded,
            self._legs, self._contacts, self._ankle_floor, self._locked, self._lock, self._rot_g, self._pos_g, self._target, self._scratch,
        )
