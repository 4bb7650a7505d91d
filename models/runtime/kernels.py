"""Numba kernels of the runtime forward pass (method.md sections 7 and 8).

Hand-written because they are the hot path: one call per 30 Hz frame, over every
state of the model (the dense step) or over the segment starts and the states
holding mass (the sparse step, the default). They see only flat contiguous arrays and write into buffers
the caller allocated once (:class:`gaitcast.models.runtime.reconstructor.Reconstructor`); none
allocates. Each has a pure-numpy reference (:func:`gaitcast.models.learning.hmm.forward_step`,
the others in ``tests/unit/test_kernels.py``) that the tests compare it with on random models.

- :func:`predict`: the transitions applied to the filtered mass, ``A^T alpha``, in
  O(S) (the rules of :func:`gaitcast.models.learning.hmm.forward_step`, take continuity
  included), plus the recovery floor: a share ``floor`` of the mass (in all)
  spread evenly over the segment starts, so a filter that lost track can always
  re-enter.
- :func:`update`: template emissions (Eq. 8-9; widths per aligned frame), multiplication and scaling (Eq. 14);
  states whose predicted mass is below ``beam`` times the largest are pruned
  (their emission is not computed and their mass is zero), and the states other
  than segment starts below ``interior_beam`` times it too (the starts carry the
  recovery floor, which a cut above its share would remove).
- :func:`summarise`: per segment its mass and most probable state, the K
  segments with most mass, the phase posterior.
- :func:`interpolate`: the reactive interpolation of the K segments (Eq. 10-11)
  with the Gaussian regression from IMU to pose (Eq. 5-7, 13), rotations
  renormalised.

The sparse forward step (``RuntimeConfig(forward="sparse")``, the default) gives
the result of :func:`predict`, :func:`update`, :func:`summarise` and
:func:`reinterpolate` (to rounding: some sums run in another order) without
visiting every state. Beam pruning leaves most states at zero mass; what holds
mass each frame is every segment start (the recovery floor, and the flows into
the next phase and to the other behaviours, put a share into every start each
frame) and the few states near the belief. So:

- its per-state arrays are in the *sparse order*
  (:class:`gaitcast.models.runtime.reconstructor.SparseLayout`): the start of
  segment ``g`` at index ``g``, then the segments' *interior* states (the others),
  segment after segment, each segment's in its order. The starts are visited
  every frame, in passes over ``[0, G)``: compact memory, read in order (in the
  model's order they sit on a different cache line each). Those passes are kept
  to straight-line code over compact columns (``start_columns``, ``alpha``,
  ``pred``, the tiled templates), and what only some segments need goes
  through lists: the segments mass leaves and the states the belief reaches
  (:func:`predict_sparse`, by ``bounds`` and ``segment_of``), the heaviest
  segments (:func:`summarise_sparse`). On the default model (12,096 starts, 64
  candidates) that took the instructions of a call (callgrind, one frame's
  state) from 1.46 to 0.96 million for the prediction, 1.56 to 1.26 for the
  update (1.01 since the starts' smallest energy is taken in their keep pass,
  over 1-D views) and 0.56 to 0.24 for the summary, against one branchy pass a kernel;
- the interior states are visited through ascending index lists in the caller's
  int64 buffers of length S, their lengths in ``counts`` (:data:`N_ACTIVE`,
  :data:`N_TOUCHED`). The *active* list: those :func:`update_sparse` kept (``z >=
  0``; ``alpha > 0`` unless it underflowed; ``alpha`` is 0 and ``z`` -1 at the
  others). The *touched* list: those :func:`predict_sparse` predicted above the
  interior states' cut (``max(beam, interior_beam)`` times the largest prediction
  so far, no more than the final one's: :func:`update_sparse` would prune the
  others; ``pred`` is 0 at them); it skips the successors of states too light
  to lift them above that cut (the starts' is ``beam``'s).

The kernels take the segments in order together with the listed states, which
come segment after segment too, and compute each value as the dense kernels do,
in their order: from the same filtered mass, the prediction and a segment's mass
and best state are the dense ones bit for bit. The scaling's sums (in
:func:`update_sparse` and :func:`reinterpolate_sparse`) and the phase
posterior's (a vectorised sum over each run of a phase's segments) run in
another order, so the filtered mass and the phase posterior differ from the
dense ones by rounding (a most probable phase can differ only where two phases
tie to the last bit). The table ``segments`` (G, 6) int64 has columns
:data:`SEG_INTERIOR` ... :data:`SEG_NEXT_GROUP`; the kernels read it only at the
segments mass leaves.

- :func:`uniform_prediction`, :func:`uniform_mass`: the prior as a prediction and
  as the filtered mass.
- :func:`predict_sparse`: :func:`predict` at the starts and the states the active ones reach.
- :func:`update_sparse`: :func:`update` over the starts and the touched states.
- :func:`carry_prediction`: ``alpha = pred`` (a frame with no data).
- :func:`summarise_sparse`, :func:`reinterpolate_sparse`: :func:`summarise` and
  :func:`reinterpolate` over the starts and the active list.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Columns of the sparse step's table of segments, (G, 6) int64: where the segment's
# interior states begin (sparse order), its length, phase, behaviour, (take, phase)
# group, and the group its within-take share goes to.
SEG_INTERIOR, SEG_LENGTH, SEG_PHASE, SEG_BEHAVIOUR, SEG_OWN_GROUP, SEG_NEXT_GROUP = 0, 1, 2, 3, 4, 5
# Entries of the sparse step's ``counts`` (2,) int64: the lengths of the active and the touched list.
N_ACTIVE, N_TOUCHED = 0, 1
# Rows of the sparse layout's ``start_columns`` (2, G) int32 and ``phase_table`` (3, P) int64.
START_PHASE, START_GROUP = 0, 1
PHASE_NEXT, PHASE_BEHAVIOUR, PHASE_SEGMENTS = 0, 1, 2


@njit(cache=True)
def predict(
    alpha: np.ndarray,
    prev1: np.ndarray,
    prev2: np.ndarray,
    last: np.ndarray,
    last2: np.ndarray,
    split: np.ndarray,
    phase_next: np.ndarray,
    segment_phase: np.ndarray,
    segment_behaviour: np.ndarray,
    segment_start: np.ndarray,
    per_phase: np.ndarray,
    per_behaviour: np.ndarray,
    own_group: np.ndarray,
    next_group: np.ndarray,
    per_group: np.ndarray,
    frame_self: float,
    frame_next: float,
    frame_skip: float,
    floor: float,
    out: np.ndarray,
    phase_flow: np.ndarray,
    behaviour_flow: np.ndarray,
    group_flow: np.ndarray,
) -> None:
    """``out = (1 - floor) A^T alpha + floor / G`` at every segment start.

    Parameters
    ----------
    alpha : (S,) float64
        Filtered mass of the previous frame (sums to one).
    prev1, prev2 : (S,) int64
        The state one and two frames earlier in the same segment, or -1.
    last, last2 : (G,) int64
        Each segment's last state and the one before it (-1 if none).
    split : (G, 4) float64
        Shares of a segment's leaving mass: next phase, next phase within its
        own take (take continuity), own start, exit.
    phase_next : (P,), segment_phase, segment_behaviour, segment_start : (G,)
    per_phase : (P,), per_behaviour : (B,)
        Segments per phase and per behaviour.
    own_group, next_group : (G,) int64, per_group : (N,) int64
        Each segment's (take, phase) group, the group its within-take share
        (``split[:, 1]``) goes to, and the segments per group.
    out : (S,) float64
        Written.
    phase_flow : (P,), behaviour_flow : (B,), group_flow : (N,) float64
        Scratch.
    """
    s = alpha.shape[0]
    g_count = last.shape[0]
    for i in range(s):
        v = frame_self * alpha[i]
        p = prev1[i]
        if p >= 0:
            v += frame_next * alpha[p]
        p = prev2[i]
        if p >= 0:
            v += frame_skip * alpha[p]
        out[i] = v
    phase_flow[:] = 0.0
    behaviour_flow[:] = 0.0
    group_flow[:] = 0.0
    for g in range(g_count):
        leave = (frame_next + frame_skip) * alpha[last[g]]
        if last2[g] >= 0:
            leave += frame_skip * alpha[last2[g]]
        phase_flow[phase_next[segment_phase[g]]] += leave * split[g, 0]
        group_flow[next_group[g]] += leave * split[g, 1]
        out[segment_start[g]] += leave * split[g, 2]
        behaviour_flow[segment_behaviour[g]] += leave * split[g, 3]
    total = 0.0
    for b in range(behaviour_flow.shape[0]):
        behaviour_flow[b] = behaviour_flow[b] / max(g_count - per_behaviour[b], 1)
        total += behaviour_flow[b]
    for g in range(g_count):
        ph = segment_phase[g]
        out[segment_start[g]] += phase_flow[ph] / max(per_phase[ph], 1) + group_flow[own_group[g]] / per_group[own_group[g]] + total - behaviour_flow[segment_behaviour[g]]
    if floor > 0.0:
        keep = 1.0 - floor
        for i in range(s):
            out[i] *= keep
        share = floor / g_count
        for g in range(g_count):
            out[segment_start[g]] += share


# exp(x) for x <= 0 (the emissions' weights): Cody-Waite reduction x = k ln 2 + r,
# |r| <= ln 2 / 2, a degree-12 Taylor polynomial for e^r (truncation below 1e-15),
# 2^k from a table. Inlined by the compiler where libm's exp is a call per value
# (numba's PyPI build has no SVML): 8 -> 1 ns a value alone, the sparse update
# on the default model 94 -> 89 us.
_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_POW2 = np.array([2.0 ** k for k in range(-1022, 2)])  # 2^k at index k + 1022
_EXP_TAYLOR = np.array([1.0 / math.factorial(n) for n in range(12, -1, -1)])  # highest power first


@njit(cache=True)  # no fastmath: it may assume no NaN and drop the test, or fold the reduction's two steps
def exp_nonpositive(x: float) -> float:
    """``exp(x)`` for ``x <= 0``, within 1e-13 of it (0 below -708, where ``exp``
    leaves the normal range, and for NaN; 1 above 0, which only rounding gives
    here: never an index off the table)."""
    if not x >= -708.0:
        return 0.0
    if x > 0.0:
        return 1.0
    k = np.floor(x * _LOG2E + 0.5)
    r = (x - k * _LN2_HI) - k * _LN2_LO
    p = _EXP_TAYLOR[0]
    for n in range(1, _EXP_TAYLOR.shape[0]):
        p = p * r + _EXP_TAYLOR[n]
    return p * _POW2[int(k) + 1022]


@njit(cache=True, fastmath=True)
def keep_state(i: int, templates: np.ndarray, y: np.ndarray, inv_sigma: np.ndarray, row: np.ndarray, log_det: np.ndarray, z: np.ndarray, alpha: np.ndarray) -> float:
    """A kept state's emission (see :func:`update`): ``z[i]``, its squared
    Mahalanobis distance to ``y``, written, and its energy ``e = z + 2 log_det``
    held in ``alpha[i]`` until the smallest is known (reading ``log_det[row[i]]``
    again for the weights made their pass 4x slower); returns ``e``."""
    r0 = row[i]
    acc = 0.0
    for k in range(templates.shape[1]):
        r = (y[k] - templates[i, k]) * inv_sigma[r0, k]
        acc += r * r
    z[i] = acc
    e = acc + 2.0 * log_det[r0]
    alpha[i] = e
    return e


@njit(cache=True)
def emission_weight(pred: float, e: float, emin: float) -> float:
    """A state's predicted mass times its emission, relative to the best's:
    ``pred exp(-(e - emin) / 2)`` with ``e = z + 2 log_det`` (see :func:`update`)."""
    return pred * exp_nonpositive(-0.5 * (e - emin))


@njit(cache=True, fastmath=True)
def update(
    pred: np.ndarray, templates: np.ndarray, y: np.ndarray, inv_sigma: np.ndarray, row: np.ndarray, log_det: np.ndarray, beam: float,
    interior_beam: float, is_start: np.ndarray, z: np.ndarray, alpha: np.ndarray,
) -> tuple[float, float, float]:
    """Template emissions (Eq. 8-9), product with the prediction and scaling (Eq. 14).

    State i's emission is ``N(y; templates[i], diag(sigma_r^2))`` with its own row
    ``r = row[i]`` of widths (the runtime gives each phase its own: a running
    phase's templates spread wider than a walking one's).

    Parameters
    ----------
    pred : (S,) float64
        Predicted mass.
    templates : (S, D) float32
        Each state's IMU features.
    y : (D,) float64
        This frame's IMU features.
    inv_sigma : (R, D) float64
        1 / emission standard deviation per width row and feature.
    row : (S,) int64
        Each state's width row.
    log_det : (R,) float64
        ``sum(log sigma_r)`` per row (minus the log of the Gaussians' normaliser,
        less ``D/2 log 2 pi``).
    beam : float
        States with ``pred <= beam * max(pred)`` are pruned (0: none by this cut).
    interior_beam : float
        States that are not segment starts are pruned at ``pred <= max(beam,
        interior_beam) * max(pred)`` (0: by ``beam`` alone).
    is_start : (S,) bool
        Whether each state is a segment's first.
    z : (S,) float64
        Written: squared Mahalanobis distance of ``y`` to each kept state (-1 if pruned).
    alpha : (S,) float64
        Written: filtered mass, sums to one.

    Returns
    -------
    log_scale : float
        ``log sum_i pred_i exp(-(e_i - emin) / 2)`` with ``e_i = z_i + 2 log_det[row[i]]``;
        adding ``-0.5 * emin - D/2 log 2 pi`` gives the frame's log-likelihood.
    emin : float
        The smallest ``e_i`` (the shift that keeps ``exp`` in range).
    zmean : float
        The posterior mean of ``z`` (how well the frame fits; see confidence).
    """
    s = templates.shape[0]
    top = 0.0
    for i in range(s):
        if pred[i] > top:
            top = pred[i]
    cut = beam * top
    cut_interior = max(beam, interior_beam) * top
    emin = 1e300  # finite sentinels: fastmath assumes no infinities
    for i in range(s):
        if pred[i] > (cut if is_start[i] else cut_interior) and pred[i] > 0.0:
            emin = min(emin, keep_state(i, templates, y, inv_sigma, row, log_det, z, alpha))
        else:
            z[i] = -1.0
    c = 0.0
    for i in range(s):
        if z[i] >= 0.0:
            v = emission_weight(pred[i], alpha[i], emin)
            alpha[i] = v
            c += v
        else:
            alpha[i] = 0.0
    zmean = 0.0
    if c > 0.0:
        inv = 1.0 / c
        for i in range(s):
            if alpha[i] > 0.0:
                alpha[i] *= inv
                zmean += alpha[i] * z[i]
    return np.log(c), emin, zmean


@njit(cache=True)
def summarise(
    alpha: np.ndarray,
    segment_start: np.ndarray,
    segment_length: np.ndarray,
    segment_phase: np.ndarray,
    segment_mass: np.ndarray,
    segment_best: np.ndarray,
    power: float,
    top: np.ndarray,
    weights: np.ndarray,
    candidates: np.ndarray,
    phase_posterior: np.ndarray,
    phase_only: bool = False,
) -> None:
    """Per segment its mass and most probable state; the ``len(top)`` heaviest
    segments, heaviest first, with their shares of the mass and most probable
    states; the phase posterior (sums of mass, not a max). With ``phase_only`` the
    heaviest segments are those of the most probable phase (the paper's "K
    segments of a phase state"), fewer if the phase has fewer.

    Parameters
    ----------
    alpha : (S,) float64
    segment_start, segment_length, segment_phase : (G,) int64
    segment_mass : (G,) float64, segment_best : (G,) int64
        Written.
    power : float
        Each top segment weighs ``mass ** power`` (1: its share of the mass).
    top : (K,) int64
        Written: segment indices (ties: the lower index first).
    weights : (K,) float64, candidates : (K,) int64
        Written: each top segment's weight (summing to one), its best state.
    phase_posterior : (P,) float64
        Written.
    """
    g_count = segment_start.shape[0]
    phase_posterior[:] = 0.0
    for g in range(g_count):
        first = segment_start[g]
        best = first
        m = 0.0
        for i in range(first, first + segment_length[g]):
            m += alpha[i]
            if alpha[i] > alpha[best]:
                best = i
        segment_mass[g] = m
        segment_best[g] = best
        phase_posterior[segment_phase[g]] += m
    filled = _rank_segments(segment_mass, segment_phase, phase_posterior, top, phase_only)
    _weigh_top(segment_mass, segment_best, filled, power, top, weights, candidates)


@njit(cache=True)
def _rank_segments(segment_mass: np.ndarray, segment_phase: np.ndarray, phase_posterior: np.ndarray, top: np.ndarray, phase_only: bool) -> int:
    """:func:`summarise`'s choice of the heaviest segments (into ``top``, as
    :func:`_offer_top` leaves it), from the segments' mass (arguments as
    there). Returns how many of ``top`` are filled."""
    best_phase = 0
    for p in range(phase_posterior.shape[0]):
        if phase_posterior[p] > phase_posterior[best_phase]:
            best_phase = p
    filled = 0
    lightest = -1.0  # the mass of top[k - 1] once the K are filled (kept here: one compare per segment)
    for g in range(segment_mass.shape[0]):
        m = segment_mass[g]
        if m > lightest and not (phase_only and segment_phase[g] != best_phase):
            filled, lightest = _offer_top(segment_mass, top, filled, g, m)
    return filled


@njit(cache=True)
def _lighter(segment_mass: np.ndarray, a: int, b: int) -> bool:
    """Whether segment ``a`` ranks below ``b``: less mass, or as much and a higher index."""
    return segment_mass[a] < segment_mass[b] or (segment_mass[a] == segment_mass[b] and a > b)


@njit(cache=True)
def _offer_top(segment_mass: np.ndarray, top: np.ndarray, filled: int, g: int, m: float) -> tuple[int, float]:
    """Offer segment ``g`` (mass ``m``; offered in ascending order, and once the
    K are filled only if heavier than the lightest of them) to ``top``, a heap
    of the heaviest so far with the lightest first (:func:`_weigh_top` sorts
    it). Returns how many of ``top`` are filled, and the mass a segment must
    exceed to enter (-1 until the K are filled). A heap: with no hint to cut
    the offers (the first frame, ``phase_only``, the dense summary) the default
    model's K = 64 made shifting a sorted list the summary's largest cost
    (615 offers a frame: 52 -> 32 us alone)."""
    k = top.shape[0]
    if filled < k:
        pos = filled
        while pos > 0 and _lighter(segment_mass, g, top[(pos - 1) // 2]):
            top[pos] = top[(pos - 1) // 2]
            pos = (pos - 1) // 2
        top[pos] = g
        filled += 1
    else:
        pos = 0
        while True:
            child = 2 * pos + 1
            if child >= k:
                break
            if child + 1 < k and _lighter(segment_mass, top[child + 1], top[child]):
                child += 1
            if not _lighter(segment_mass, top[child], g):
                break
            top[pos] = top[child]
            pos = child
        top[pos] = g
    return filled, segment_mass[top[0]] if filled == k else -1.0


@njit(cache=True)
def _weigh_top(segment_mass: np.ndarray, segment_best: np.ndarray, filled: int, power: float, top: np.ndarray, weights: np.ndarray, candidates: np.ndarray) -> None:
    """The weights (``mass ** power``, summing to one) and candidates of the
    ``filled`` heaviest segments in ``top`` (:func:`_offer_top`'s heap, sorted
    here: heaviest first, ties the lower index first); the unfilled slots repeat
    the first with weight 0."""
    k = top.shape[0]
    for j in range(1, filled):
        g = top[j]
        pos = j
        while pos > 0 and _lighter(segment_mass, top[pos - 1], g):
            top[pos] = top[pos - 1]
            pos -= 1
        top[pos] = g
    for j in range(filled, k):
        top[j] = top[0]
    total = 0.0
    for j in range(k):
        weights[j] = segment_mass[top[j]] ** power if j < filled else 0.0
        total += weights[j]
    for j in range(k):
        weights[j] = (weights[j] / total if total > 0.0 else 1.0 / filled) if j < filled else 0.0
        candidates[j] = segment_best[top[j]]


@njit(cache=True)
def interpolated_model(
    candidates: np.ndarray,
    weights: np.ndarray,
    state_frame: np.ndarray,
    state_segment: np.ndarray,
    segment_length: np.ndarray,
    templates: np.ndarray,
    inv_sigma: np.ndarray,
    row: np.ndarray,
    next_state: np.ndarray,
    mu: np.ndarray,
    inv_sigma_out: np.ndarray,
) -> float:
    """The interpolated observation model of the K candidates one frame ahead
    (Eq. 10-12): each candidate's next state (the next frame of its segment, or
    its last), ``mu = sum_k w_k y_next(k)``, ``Sigma = sum_k w_k^2 Sigma_next(k)``
    (diagonal). Returns ``sum(log sigma)``.

    Parameters
    ----------
    candidates : (K,) int64, weights : (K,) float64
        :func:`summarise`'s candidates; weight 0 marks an unfilled slot.
    state_frame, state_segment : (S,) int64, segment_length : (G,) int64
    templates : (S, D) float32, inv_sigma : (R, D) float64, row : (S,) int64
        As in :func:`update`.
    next_state : (K,) int64
        Written: each candidate's next state, -1 for an unfilled slot.
    mu, inv_sigma_out : (D,) float64
        Written.
    """
    d = templates.shape[1]
    for m in range(d):
        mu[m] = 0.0
        inv_sigma_out[m] = 0.0  # the variance first
    for k in range(candidates.shape[0]):
        w = weights[k]
        if w == 0.0:
            next_state[k] = -1
            continue
        c = candidates[k]
        n = c + 1 if state_frame[c] + 1 < segment_length[state_segment[c]] else c
        next_state[k] = n
        r0 = row[n]
        for m in range(d):
            mu[m] += w * templates[n, m]
            inv_sigma_out[m] += w * w / (inv_sigma[r0, m] * inv_sigma[r0, m])
    log_det = 0.0
    for m in range(d):
        sigma = np.sqrt(inv_sigma_out[m])
        log_det += np.log(sigma)
        inv_sigma_out[m] = 1.0 / sigma
    return log_det


@njit(cache=True)
def reinterpolate(
    alpha: np.ndarray, pred: np.ndarray, z: np.ndarray, y: np.ndarray, next_state: np.ndarray, mu: np.ndarray, inv_sigma: np.ndarray,
    mu_log_det: float, log_scale: float, emin: float, log_v: np.ndarray,
) -> tuple[float, float]:
    """Put the interpolated model (:func:`interpolated_model`) in the candidates'
    next states' emission after :func:`update` (the reactive loop, Eq. 14): their
    template emissions are replaced by ``N(y; mu, Sigma)`` and ``alpha`` (S,) is
    renormalised. The candidates' new mass is computed from the prediction
    ``pred`` in the log domain (``log_scale`` and ``emin`` are :func:`update`'s),
    so a candidate whose template mass underflowed still counts. ``z`` (S,) is
    :func:`update`'s (-1: pruned, stays at zero); the candidates' entries are
    rewritten with their new distances. ``log_v`` (K,) scratch.

    Returns
    -------
    log_factor : float
        Add to ``log_scale``: the frame's likelihood under the new emissions.
    zmean : float
        The posterior mean of ``z`` again.
    """
    d = y.shape[0]
    top = -np.inf
    has = False
    for k in range(next_state.shape[0]):
        i = next_state[k]
        log_v[k] = np.nan
        if i < 0 or z[i] < 0.0 or pred[i] <= 0.0:
            continue
        acc = 0.0
        for m in range(d):
            r = (y[m] - mu[m]) * inv_sigma[m]
            acc += r * r
        # In the units of update's normalised alpha: pred e^(-(e' - emin)/2) / c.
        log_v[k] = np.log(pred[i]) - 0.5 * (acc + 2.0 * mu_log_det - emin) - log_scale
        alpha[i] = 0.0
        z[i] = acc
        has = True
        if log_v[k] > top:
            top = log_v[k]
    zmean = 0.0
    if not has:
        for i in range(alpha.shape[0]):
            if alpha[i] > 0.0:
                zmean += alpha[i] * z[i]
        return 0.0, zmean
    kept = 0.0  # the mass that keeps its template emission (summed, not 1 - candidates: no cancellation)
    for i in range(alpha.shape[0]):
        kept += alpha[i]
    if kept > 0.0 and np.log(kept) > top:
        top = np.log(kept)
    c = kept * np.exp(-top)
    for k in range(next_state.shape[0]):
        if not np.isnan(log_v[k]):
            c += np.exp(log_v[k] - top)
    scale = np.exp(-top) / c
    for i in range(alpha.shape[0]):
        alpha[i] *= scale
    for k in range(next_state.shape[0]):
        if not np.isnan(log_v[k]):
            alpha[next_state[k]] = np.exp(log_v[k] - top) / c
    for i in range(alpha.shape[0]):
        if alpha[i] > 0.0:
            zmean += alpha[i] * z[i]
    return top + np.log(c), zmean


@njit(cache=True, fastmath=True)
def interpolate(
    weights: np.ndarray,
    cand_x: np.ndarray,
    cand_y: np.ndarray,
    cand_q: np.ndarray,
    gain: np.ndarray,
    y: np.ndarray,
    regress: np.ndarray,
    n_rot: int,
    out: np.ndarray,
    residual: np.ndarray,
    done: np.ndarray,
) -> None:
    """Reactive interpolation of K candidates with Gaussian regression.

    Each candidate k is a training frame state with pose ``cand_x[k]`` and IMU
    features ``cand_y[k]``; its estimate is the conditional mean around it,
    ``x_k + gain[q_k] (y - y_k)`` (Eq. 5-7 with the frame as the local mean) in the
    columns ``regress`` selects and ``x_k`` in the others, and the output is their
    weighted mean (Eq. 10-11, 13). (Centring on the aligned
    frame's pooled mean instead, ``mu_x[q] + gain[q] (y - mu_y[q])``, was measured
    on the validation style and was no better.) Stored rotations share one
    hemisphere per joint (the model's rotation reference), so the weighted mean
    followed by renormalisation is a proper quaternion average for nearby rotations.

    Parameters
    ----------
    weights : (K,) float64, summing to one
    cand_x : (K, X) float32, cand_y : (K, D) float32
    cand_q : (K,) int64
        Each candidate's aligned-frame Gaussian (row of ``gain``), or -1 for none.
    gain : (Q, X, D) float32
    y : (D,) float64
    regress : (X,) bool
        The pose columns the regression corrects.
    n_rot : int
        Leading columns that are quaternions (4 per joint).
    out : (X,) float64
        Written.
    residual : (D,) float64, done : (K,) bool
        Scratch.

    The regression terms are summed per Gaussian, ``sum_q gain[q] sum_{k: q_k = q}
    w_k (y - y_k)``: one product with each Gaussian's gain, however many of the K
    candidates share it (they come from few phases: 64 products a frame were most
    of a small model's step).
    """
    kk, x_dim = cand_x.shape
    d = cand_y.shape[1]
    out[:] = 0.0
    for k in range(kk):
        w = weights[k]
        if w != 0.0:
            for j in range(x_dim):
                out[j] += w * np.float64(cand_x[k, j])
    done[:] = False
    for k in range(kk):
        q = cand_q[k]
        if done[k] or q < 0 or weights[k] == 0.0:
            continue
        residual[:] = 0.0
        for k2 in range(k, kk):
            if not done[k2] and cand_q[k2] == q and weights[k2] != 0.0:
                done[k2] = True
                for m in range(d):
                    residual[m] += weights[k2] * (y[m] - cand_y[k2, m])
        for j in range(x_dim):
            if regress[j]:
                acc = 0.0
                for m in range(d):
                    acc += gain[q, j, m] * residual[m]
                out[j] += acc
    for j in range(0, n_rot, 4):
        norm = np.sqrt(out[j] ** 2 + out[j + 1] ** 2 + out[j + 2] ** 2 + out[j + 3] ** 2)
        if norm > 1e-12:
            for m in range(4):
                out[j + m] /= norm
        else:
            out[j] = 1.0
            out[j + 1] = out[j + 2] = out[j + 3] = 0.0


@njit(cache=True)
def gather(rows: np.ndarray, source: np.ndarray, out: np.ndarray) -> None:
    """``out[k] = source[rows[k]]`` for the uint16 bit patterns of float16 rows,
    converted to float32 (numba has no float16; IEEE half precision by hand, bit
    by bit: exact).

    Parameters
    ----------
    rows : (K,) int64
    source : (S, X) uint16
        A float16 array viewed as uint16.
    out : (K, X) float32
        Written (C-contiguous).
    """
    bits = out.view(np.uint32)
    for k in range(rows.shape[0]):
        r = rows[k]
        for j in range(source.shape[1]):
            h = np.uint32(source[r, j])
            sign = (h & 0x8000) << 16
            exponent = (h >> 10) & 0x1F
            mantissa = h & 0x3FF
            if exponent == 0:  # zero and subnormals: the value is mantissa * 2^-24
                v = mantissa * 5.960464477539063e-08
                out[k, j] = -v if sign else v
            elif exponent == 31:  # infinities and NaNs
                bits[k, j] = sign | np.uint32(0x7F800000) | (mantissa << 13)
            else:  # rebias the exponent (15 -> 127), widen the mantissa (10 -> 23 bits)
                bits[k, j] = sign | ((exponent + 112) << 23) | (mantissa << 13)


@njit(cache=True)
def survival(x: float, grid_step: float, table: np.ndarray) -> float:
    """Linear interpolation in ``table`` sampled every ``grid_step`` from 0 (clamped)."""
    pos = x / grid_step
    if pos <= 0.0:
        return table[0]
    i = int(pos)
    if i >= table.shape[0] - 1:
        return table[table.shape[0] - 1]
    f = pos - i
    return (1.0 - f) * table[i] + f * table[i + 1]


@njit(cache=True)
def push(history: np.ndarray, y: np.ndarray) -> None:
    """Shift ``history`` (L, D) up one row and put ``y`` last."""
    for r in range(history.shape[0] - 1):
        history[r] = history[r + 1]
    history[history.shape[0] - 1] = y



# --- the sparse forward step (see the module's docstring; states in the sparse order) ---


@njit(cache=True)
def uniform_prediction(pred: np.ndarray, touched: np.ndarray, counts: np.ndarray, g_count: int) -> float:
    """The prior as the prediction of a first frame: ``pred = 1 / S`` everywhere,
    every interior state touched. Returns the largest prediction, ``1 / S``.

    Parameters
    ----------
    pred : (S,) float64, touched : (S,) int64, counts : (2,) int64
        Written.
    g_count : int
        Segments (the starts are the first ``g_count`` states).
    """
    s = pred.shape[0]
    for i in range(s):
        pred[i] = 1.0 / s
    for q in range(s - g_count):
        touched[q] = g_count + q
    counts[N_TOUCHED] = s - g_count
    return 1.0 / s


@njit(cache=True)
def uniform_mass(alpha: np.ndarray, active: np.ndarray, counts: np.ndarray, g_count: int) -> None:
    """The prior as the filtered mass: ``alpha = 1 / S`` everywhere, every interior
    state active (what a reset leaves, should it be summarised before a frame is
    filtered). Arguments as in :func:`uniform_prediction`."""
    s = alpha.shape[0]
    for i in range(s):
        alpha[i] = 1.0 / s
    for q in range(s - g_count):
        active[q] = g_count + q
    counts[N_ACTIVE] = s - g_count


@njit(cache=True)
def _largest(x: np.ndarray, n: int) -> float:
    """``max(0, x[:n].max())``, in four chains (the compiler does not vectorise a max: one chain waits on each compare)."""
    m0 = m1 = m2 = m3 = 0.0
    for i in range(0, n - 3, 4):
        m0 = x[i] if x[i] > m0 else m0
        m1 = x[i + 1] if x[i + 1] > m1 else m1
        m2 = x[i + 2] if x[i + 2] > m2 else m2
        m3 = x[i + 3] if x[i + 3] > m3 else m3
    for i in range(n - n % 4, n):
        m0 = x[i] if x[i] > m0 else m0
    return max(max(m0, m1), max(m2, m3))


@njit(cache=True)
def predict_sparse(
    alpha: np.ndarray,
    active: np.ndarray,
    counts: np.ndarray,
    bounds: np.ndarray,
    segment_of: np.ndarray,
    short: np.ndarray,
    start_columns: np.ndarray,
    segments: np.ndarray,
    split: np.ndarray,
    phase_table: np.ndarray,
    per_behaviour: np.ndarray,
    per_group: np.ndarray,
    frame_self: float,
    frame_next: float,
    frame_skip: float,
    floor: float,
    beam: float,
    pred: np.ndarray,
    touched: np.ndarray,
    flows: np.ndarray,
    lists: np.ndarray,
) -> float:
    """:func:`predict` at every start and at the interior states the active ones reach.

    In steps, so that the passes over all the starts are straight-line code: the
    largest filtered mass; the segments whose last two states hold mass (a list:
    the short ones, whose start is one of them, and those of the active states
    there) give the flows between segments; every start gets its prediction
    (then the largest, and the starts heavy enough to lift their successors);
    then the segments with such a start or an active state are walked.

    An interior state is predicted if one of its within-segment sources (itself,
    the one and the two before it) is at least ``light = beam (1 - floor)
    frame_self max(alpha) / (frame_self + frame_next + frame_skip)`` heavy (less a
    margin for rounding): a state fed by lighter ones only gets less than
    ``beam`` times the largest prediction (the heaviest state keeps ``frame_self``
    of its mass), so :func:`update` would prune it. It is listed if its prediction
    is above ``beam`` times the largest so far: where the belief fans out most
    (a phase boundary of the bundled walk, on the default model) 3,306 of the
    5,036 interior states predicted are listed.

    Parameters
    ----------
    alpha : (S,) float64
        Filtered mass of the previous frame (sparse order), zero at the interior
        states off the active list.
    active : (S,) int64, counts : (2,) int64
        The active list and its length ``counts[N_ACTIVE]``; ``counts[N_TOUCHED]``
        (the last prediction's list, whose states are cleared here) is written.
    bounds : (G + 1,) int64, segment_of : (S,) int32, short : (n,) int64, start_columns : (2, G) int32, phase_table : (3, P) int64
        The :class:`gaitcast.models.runtime.reconstructor.SparseLayout`'s.
    segments : (G, 6) int64
        The table of segments (``SEG_*`` columns).
    split : (G, 4) float64, per_behaviour : (B,), per_group : (N,) int64
        As in :func:`predict`.
    frame_self, frame_next, frame_skip, floor : float
        As in :func:`predict`.
    beam : float
        :func:`update_sparse`'s cut of the interior states, ``max(beam,
        interior_beam)`` (0 for a frame with no data: it is not
        pruned, so no state may be skipped).
    pred : (S,) float64
        Zero at the interior states off the last touched list; written (sparse order).
    touched : (S,) int64
        Written: the touched list, ascending.
    flows : (2 P + B + N + G,) float64, lists : (2, G) int64
        Scratch (:meth:`gaitcast.models.runtime.reconstructor.SparseLayout.predict_scratch`;
        one buffer each, for fewer arguments: numba's dispatch allocates for each
        array). ``flows``' last ``G`` are zero on entry and left so.

    Returns
    -------
    float
        The largest prediction.
    """
    for q in range(counts[N_TOUCHED]):
        pred[touched[q]] = 0.0
    g_count = segments.shape[0]
    n_active = counts[N_ACTIVE]
    heaviest = _largest(alpha, g_count)
    for a in range(n_active):
        if alpha[active[a]] > heaviest:
            heaviest = alpha[active[a]]
    phase_next, phase_behaviour, per_phase = phase_table[PHASE_NEXT], phase_table[PHASE_BEHAVIOUR], phase_table[PHASE_SEGMENTS]
    start_phase, start_group = start_columns[START_PHASE], start_columns[START_GROUP]
    n_p, n_b, n_n = phase_table.shape[1], per_behaviour.shape[0], per_group.shape[0]
    phase_flow, phase_out = flows[:n_p], flows[n_p : 2 * n_p]  # the flow into each phase, its behaviour's flow out
    behaviour_flow, group_flow, self_in = flows[2 * n_p : 2 * n_p + n_b], flows[2 * n_p + n_b : 2 * n_p + n_b + n_n], flows[2 * n_p + n_b + n_n :]
    leaving, spread = lists[0], lists[1]  # the segments mass leaves, the starts heavy enough to lift their successors
    phase_flow[:] = 0.0
    behaviour_flow[:] = 0.0
    group_flow[:] = 0.0
    # The mass leaving each segment from its last two states, in the order of the
    # segments (as predict sums it; a zero share is not added: it changes no sum).
    n_leaving = 0
    n_short = short.shape[0]
    a = 0
    b = 0
    while True:
        from_active = g_count
        while a < n_active:
            k = segment_of[active[a]]
            if active[a] >= bounds[k + 1] - 2:
                from_active = k
                break
            a += 1
        from_short = short[b] if b < n_short else g_count
        g = min(from_active, from_short)
        if g == g_count:
            break
        while a < n_active and segment_of[active[a]] == g:
            a += 1
        if from_short == g:
            b += 1
        end = bounds[g + 1]  # past the segment's last state
        length = end - bounds[g] + 1
        m = alpha[g]
        leave = (frame_next + frame_skip) * (m if length == 1 else alpha[end - 1])
        if length >= 2:
            leave += frame_skip * (m if length == 2 else alpha[end - 2])
        if leave > 0.0:
            phase_flow[phase_next[segments[g, SEG_PHASE]]] += leave * split[g, 0]
            group_flow[segments[g, SEG_NEXT_GROUP]] += leave * split[g, 1]
            self_in[g] = leave * split[g, 2]
            behaviour_flow[segments[g, SEG_BEHAVIOUR]] += leave * split[g, 3]
            leaving[n_leaving] = g
            n_leaving += 1
    # Each phase's and group's share per segment (predict's quotients, once each).
    for k in range(group_flow.shape[0]):
        group_flow[k] = group_flow[k] / per_group[k]
    total = 0.0
    for b in range(behaviour_flow.shape[0]):
        behaviour_flow[b] = behaviour_flow[b] / max(g_count - per_behaviour[b], 1)
        total += behaviour_flow[b]
    for ph in range(phase_flow.shape[0]):
        phase_flow[ph] = phase_flow[ph] / max(per_phase[ph], 1)
        phase_out[ph] = behaviour_flow[phase_behaviour[ph]]
    keep = 1.0 - floor  # with no floor, v * 1 + 0: v
    share = floor / g_count
    light = 0.0
    if beam > 0.0:
        light = beam * (frame_self * heaviest * keep) / (frame_self + frame_next + frame_skip) * (1.0 - 1e-9)
    # Every start: predict's terms, in its order.
    for g in range(g_count):  # straight-line code (no branch to mispredict: self_in is 0 where no mass leaves)
        ph = start_phase[g]
        v = (frame_self * alpha[g] + self_in[g]) + (phase_flow[ph] + group_flow[start_group[g]] + total - phase_out[ph])
        pred[g] = v * keep + share
    for q in range(n_leaving):
        self_in[leaving[q]] = 0.0
    top = _largest(pred, g_count)
    n_spread = 0
    for g in range(g_count):
        if alpha[g] >= light and alpha[g] > 0.0:
            spread[n_spread] = g
            n_spread += 1
    # The interior states (positions 1 ... length - 1; position t at beg + t - 1)
    # the heavy sources of a segment reach: its start (position 0), then its
    # active states; each once (those up to position `done` are).
    n = 0
    p = 0
    w = 0
    while True:
        from_active = segment_of[active[p]] if p < n_active else g_count
        from_spread = spread[w] if w < n_spread else g_count
        g = min(from_active, from_spread)
        if g == g_count:
            break
        if from_spread == g:
            w += 1
        beg = bounds[g]
        length = bounds[g + 1] - beg + 1
        done = 0
        i = g
        t = 0
        while True:
            m = alpha[i]
            if m > 0.0 and m >= light:
                reach = min(t + 2, length - 1)
                for u in range(max(t, done + 1), reach + 1):
                    j = beg + u - 1
                    v = frame_self * alpha[j]
                    v += frame_next * alpha[j - 1 if u >= 2 else g]
                    if u >= 2:
                        v += frame_skip * alpha[j - 2 if u >= 3 else g]
                    v *= keep
                    if v > top:
                        top = v
                    if v > beam * top:  # else update_sparse prunes it (its cut is beam times the final largest, no smaller)
                        pred[j] = v
                        touched[n] = j
                        n += 1
                if reach > done:
                    done = reach
            if p < n_active and active[p] < beg + length - 1:
                i = active[p]
                t = i - beg + 1
                p += 1
            else:
                break
    counts[N_TOUCHED] = n
    return top


TILE = 256  # starts whose distances update_sparse sums feature by feature (2 kB of z: in L1)


def start_tiles(templates: np.ndarray, width: int = TILE) -> np.ndarray:
    """The starts' templates (G, D) as :func:`update_sparse` reads them: (T, D,
    width) float32, tile ``t`` holding starts ``t * width ...``, transposed, the
    last tile padded with zeros."""
    g, d = templates.shape
    tiles = np.zeros((-(-g // width) * width, d), dtype=np.float32)
    tiles[:g] = templates
    return np.ascontiguousarray(tiles.reshape(-1, width, d).transpose(0, 2, 1))


@njit(cache=True, fastmath=True)
def update_sparse(
    top: float,
    pred: np.ndarray,
    touched: np.ndarray,
    counts: np.ndarray,
    g_count: int,
    templates: np.ndarray,
    start_templates: np.ndarray,
    start_runs: np.ndarray,
    y: np.ndarray,
    inv_sigma: np.ndarray,
    row: np.ndarray,
    log_det: np.ndarray,
    beam: float,
    interior_beam: float,
    z: np.ndarray,
    alpha: np.ndarray,
    active: np.ndarray,
) -> tuple[float, float, float]:
    """:func:`update` on :func:`predict_sparse`'s prediction: the emissions of the
    starts above the beam's cut and of the touched states above the interior states' cut.

    Parameters
    ----------
    top : float
        The largest prediction (:func:`predict_sparse`'s or :func:`uniform_prediction`'s).
    pred : (S,) float64, touched : (S,) int64, counts : (2,) int64
        The prediction (sparse order) and its touched list.
    g_count : int
        Segments (the starts are the first ``g_count`` states).
    templates : (S, D) float32, row : (S,) int64
        In the sparse order (of ``templates`` the interior states' rows are
        read); ``y``, ``inv_sigma``, ``log_det``, ``beam``, ``interior_beam`` as in :func:`update`.
    start_templates : (T, D, W) float32
        The starts' templates in tiles of ``W`` starts, each tile transposed
        (:func:`start_tiles`): their distances are computed a tile at a time,
        feature by feature (vectorised: 3x faster than state by state on the
        default model), and a tile is one stretch of memory.
    start_runs : (R + 1,) int64
        Where each run of starts with one width row begins, and ``G`` last
        (:func:`gaitcast.models.runtime.reconstructor.runs_of` of ``row[:G]``).
    z : (S,) float64
        -1 at the interior states off the active list on entry; written as
        :func:`update` writes it (sparse order).
    alpha : (S,) float64
        Zero at the interior states off the active list on entry; written: the
        filtered mass (sparse order).
    active : (S,) int64
        The active list on entry; written: the interior states kept, ascending,
        ``counts[N_ACTIVE]`` their number.

    Returns
    -------
    log_scale, emin, zmean : float
        As :func:`update`'s.
    """
    for a in range(counts[N_ACTIVE]):
        alpha[active[a]] = 0.0
        z[active[a]] = -1.0
    cut = beam * top
    d = y.shape[0]
    width = start_templates.shape[2]
    emin = 1e300  # the smallest energy of the starts, then of all
    for r in range(start_runs.shape[0] - 1):
        r0 = row[start_runs[r]]
        begin = start_runs[r]
        while begin < start_runs[r + 1]:  # the run's pieces in each tile
            tile = begin // width
            end = min((tile + 1) * width, start_runs[r + 1])
            block = z[begin:end]  # 1-D views: with 2-D indexing the loop is not vectorised (8x slower)
            block[:] = 0.0
            for k in range(d):
                yk = y[k]
                ik = inv_sigma[r0, k]
                features = start_templates[tile, k, begin - tile * width : end - tile * width]
                for i in range(end - begin):
                    v = (yk - features[i]) * ik
                    block[i] += v * v
            e0 = 2.0 * log_det[r0]
            # Branch-free, so vectorised, with the smallest energy in the same pass
            # (the weights' pass zeroes alpha where z < 0), over 1-D views: indexed
            # from `begin`, or with the minimum in a pass of its own, the update was
            # slower (timed alone on the default model).
            energy, predicted = alpha[begin:end], pred[begin:end]
            for i in range(end - begin):
                kept_here = (predicted[i] > cut) & (predicted[i] > 0.0)
                e = block[i] + e0 if kept_here else 1e300  # keep_state's energy; finite sentinels: fastmath assumes no infinities
                energy[i] = e
                block[i] = block[i] if kept_here else -1.0
                emin = min(emin, e)
            begin = end
    kept = 0
    cut_interior = max(beam, interior_beam) * top
    for q in range(counts[N_TOUCHED]):
        i = touched[q]
        if pred[i] > cut_interior:
            emin = min(emin, keep_state(i, templates, y, inv_sigma, row, log_det, z, alpha))
            active[kept] = i
            kept += 1
    counts[N_ACTIVE] = kept
    c = 0.0
    for i in range(g_count):
        if z[i] >= 0.0:
            v = emission_weight(pred[i], alpha[i], emin)
            alpha[i] = v
            c += v
        else:
            alpha[i] = 0.0
    for a in range(kept):
        i = active[a]
        v = emission_weight(pred[i], alpha[i], emin)
        alpha[i] = v
        c += v
    zmean = 0.0
    if c > 0.0:
        inv = 1.0 / c
        for i in range(g_count):
            if alpha[i] > 0.0:
                alpha[i] *= inv
                zmean += alpha[i] * z[i]
        for a in range(kept):
            i = active[a]
            if alpha[i] > 0.0:
                alpha[i] *= inv
                zmean += alpha[i] * z[i]
    return np.log(c), emin, zmean


@njit(cache=True)
def carry_prediction(pred: np.ndarray, touched: np.ndarray, counts: np.ndarray, g_count: int, alpha: np.ndarray, z: np.ndarray, active: np.ndarray) -> None:
    """``alpha = pred`` for a frame with no data (nothing is pruned): the touched
    states become the active ones; ``z`` is -1 everywhere (no distances this
    frame). Arguments as in :func:`update_sparse`."""
    for a in range(counts[N_ACTIVE]):
        alpha[active[a]] = 0.0
        z[active[a]] = -1.0
    for i in range(g_count):
        alpha[i] = pred[i]
        z[i] = -1.0
    n = counts[N_TOUCHED]
    for q in range(n):
        i = touched[q]
        alpha[i] = pred[i]
        active[q] = i
    counts[N_ACTIVE] = n


@njit(cache=True)
def summarise_sparse(
    alpha: np.ndarray,
    active: np.ndarray,
    counts: np.ndarray,
    bounds: np.ndarray,
    segment_of: np.ndarray,
    segment_phase: np.ndarray,
    phase_runs: np.ndarray,
    order: np.ndarray,
    segment_mass: np.ndarray,
    segment_best: np.ndarray,
    power: float,
    top: np.ndarray,
    weights: np.ndarray,
    candidates: np.ndarray,
    phase_posterior: np.ndarray,
    phase_only: bool = False,
) -> None:
    """:func:`summarise` over the starts and the active list.

    Parameters
    ----------
    alpha : (S,) float64, active : (S,) int64, counts : (2,) int64
        As :func:`update_sparse` leaves them (sparse order).
    bounds : (G + 1,) int64, segment_of : (S,) int32, segment_phase : (G,) int
        The :class:`gaitcast.models.runtime.reconstructor.SparseLayout`'s
        ``bounds`` and ``segment_of``, each segment's phase.
    phase_runs : (R + 1,) int64
        Where each run of segments of one phase begins, and ``G`` last (the
        :class:`gaitcast.models.runtime.reconstructor.SparseLayout`'s for its phases).
    order : (S,) int64
        The model's state at each index of the sparse order.
    segment_mass : (G,) float64
        Written.
    segment_best : (G,) int64
        Written at the chosen segments (``top``): each one's most probable
        state, in the sparse order.
    power, weights, phase_posterior, phase_only
        As in :func:`summarise`.
    top : (K,) int64
        On entry the last summary's (a hint, any values); written as in :func:`summarise`.
    candidates : (K,) int64
        Written: as in :func:`summarise`, the model's states.
    """
    g_count = segment_phase.shape[0]
    # Most segments hold mass at their start only: all starts first, then the
    # active states added to their segments (in order: summarise's sums).
    for g in range(g_count):
        segment_mass[g] = alpha[g]
    for a in range(counts[N_ACTIVE]):
        segment_mass[segment_of[active[a]]] += alpha[active[a]]
    phase_posterior[:] = 0.0
    for r in range(phase_runs.shape[0] - 1):
        phase_posterior[segment_phase[phase_runs[r]]] += _sum(segment_mass, phase_runs[r], phase_runs[r + 1])
    if phase_only:
        filled = _rank_segments(segment_mass, segment_phase, phase_posterior, top, phase_only)
    else:
        # Only segments at least as heavy as the lightest of the last summary's
        # K are offered, if K of them are (then the K heaviest are among them):
        # over a walk on the default model 211 offers a frame at the median
        # instead of 484 (the last K's lightest is often light by now).
        k = top.shape[0]
        bound = np.inf
        for j in range(k):
            if not 0 <= top[j] < g_count:
                bound = -1.0
                break
            bound = min(bound, segment_mass[top[j]])
        heavy = 0
        for g in range(g_count):
            heavy += segment_mass[g] >= bound
        if heavy < k:
            bound = -1.0
        filled = 0
        lightest = -1.0
        for g in range(g_count):
            if segment_mass[g] >= bound and segment_mass[g] > lightest:
                filled, lightest = _offer_top(segment_mass, top, filled, g, segment_mass[g])
    # The chosen segments' most probable states (summarise's rule: the first of
    # the heaviest; the interior states off the active list hold no mass).
    for j in range(filled):
        g = top[j]
        best = g
        for i in range(bounds[g], bounds[g + 1]):
            if alpha[i] > alpha[best]:
                best = i
        segment_best[g] = best
    _weigh_top(segment_mass, segment_best, filled, power, top, weights, candidates)
    for j in range(candidates.shape[0]):
        candidates[j] = order[candidates[j]]


@njit(cache=True, fastmath=True)
def _sum(x: np.ndarray, begin: int, end: int) -> float:
    """``x[begin:end].sum()``, vectorised (fastmath: to rounding)."""
    total = 0.0
    for i in range(begin, end):
        total += x[i]
    return total


@njit(cache=True)
def reinterpolate_sparse(
    alpha: np.ndarray, active: np.ndarray, counts: np.ndarray, g_count: int, rank: np.ndarray, pred: np.ndarray, z: np.ndarray, y: np.ndarray,
    next_state: np.ndarray, mu: np.ndarray, inv_sigma: np.ndarray, mu_log_det: float, log_scale: float, emin: float, log_v: np.ndarray,
) -> tuple[float, float]:
    """:func:`reinterpolate` after :func:`update_sparse`, its sums over the starts
    and the active list (``alpha``, ``pred``, ``z`` (S,) in the sparse order,
    ``active``, ``counts``, ``g_count`` as there; ``rank`` (S,) int64: each model
    state's index in the sparse order). ``next_state`` (K,) holds the model's
    states; the other arguments and the returns as :func:`reinterpolate`'s. A
    next state counts only if it was kept (``z >= 0``): a start or on the list."""
    d = y.shape[0]
    n = counts[N_ACTIVE]
    top = -np.inf
    has = False
    for k in range(next_state.shape[0]):
        log_v[k] = np.nan
        if next_state[k] < 0:
            continue
        i = rank[next_state[k]]
        if z[i] < 0.0 or pred[i] <= 0.0:
            continue
        acc = 0.0
        for m in range(d):
            r = (y[m] - mu[m]) * inv_sigma[m]
            acc += r * r
        log_v[k] = np.log(pred[i]) - 0.5 * (acc + 2.0 * mu_log_det - emin) - log_scale
        alpha[i] = 0.0
        z[i] = acc
        has = True
        if log_v[k] > top:
            top = log_v[k]
    zmean = 0.0
    if not has:
        for i in range(g_count):
            if alpha[i] > 0.0:
                zmean += alpha[i] * z[i]
        for a in range(n):
            i = active[a]
            if alpha[i] > 0.0:
                zmean += alpha[i] * z[i]
        return 0.0, zmean
    kept = 0.0
    for i in range(g_count):
        kept += alpha[i]
    for a in range(n):
        kept += alpha[active[a]]
    if kept > 0.0 and np.log(kept) > top:
        top = np.log(kept)
    c = kept * np.exp(-top)
    for k in range(next_state.shape[0]):
        if not np.isnan(log_v[k]):
            c += np.exp(log_v[k] - top)
    scale = np.exp(-top) / c
    for i in range(g_count):
        alpha[i] *= scale
    for a in range(n):
        alpha[active[a]] *= scale
    for k in range(next_state.shape[0]):
        if not np.isnan(log_v[k]):
            alpha[rank[next_state[k]]] = np.exp(log_v[k] - top) / c
    for i in range(g_count):
        if alpha[i] > 0.0:
            zmean += alpha[i] * z[i]
    for a in range(n):
        i = active[a]
        if alpha[i] > 0.0:
            zmean += alpha[i] * z[i]
    return top + np.log(c), zmean
