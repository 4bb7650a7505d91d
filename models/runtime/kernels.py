"""Numba kernels of the runtime forward pass (method.md sections 7 and 8).

Hand-written because they are the hot path: one call per 30 Hz frame over every
state of the model. They see only flat contiguous arrays and write into buffers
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
  (their emission is not computed and their mass is zero).
- :func:`summarise`: per segment its mass and most probable state, the K
  segments with most mass, the phase posterior.
- :func:`interpolate`: the reactive interpolation of the K segments (Eq. 10-11)
  with the Gaussian regression from IMU to pose (Eq. 5-7, 13), rotations
  renormalised.
"""

from __future__ import annotations

import numpy as np
from numba import njit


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


@njit(cache=True, fastmath=True)
def update(
    pred: np.ndarray, templates: np.ndarray, y: np.ndarray, inv_sigma: np.ndarray, row: np.ndarray, log_det: np.ndarray, beam: float, z: np.ndarray, alpha: np.ndarray,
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
        States with ``pred < beam * max(pred)`` are pruned (0: none).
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
    s, d = templates.shape
    top = 0.0
    for i in range(s):
        if pred[i] > top:
            top = pred[i]
    cut = beam * top
    emin = 1e300  # finite sentinels: fastmath assumes no infinities
    for i in range(s):
        if pred[i] > cut and pred[i] > 0.0:
            r0 = row[i]
            acc = 0.0
            for k in range(d):
                r = (y[k] - templates[i, k]) * inv_sigma[r0, k]
                acc += r * r
            z[i] = acc
            e = acc + 2.0 * log_det[r0]
            if e < emin:
                emin = e
        else:
            z[i] = -1.0
    c = 0.0
    for i in range(s):
        if z[i] >= 0.0:
            v = pred[i] * np.exp(-0.5 * (z[i] + 2.0 * log_det[row[i]] - emin))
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
    k = top.shape[0]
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
    best_phase = 0
    for p in range(phase_posterior.shape[0]):
        if phase_posterior[p] > phase_posterior[best_phase]:
            best_phase = p
    filled = 0
    for g in range(g_count):
        m = segment_mass[g]
        if phase_only and segment_phase[g] != best_phase:
            continue
        if filled == k and m <= segment_mass[top[k - 1]]:
            continue
        pos = filled if filled < k else k - 1
        while pos > 0 and segment_mass[top[pos - 1]] < m:
            top[pos] = top[pos - 1]
            pos -= 1
        top[pos] = g
        if filled < k:
            filled += 1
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
    """
    kk, x_dim = cand_x.shape
    d = cand_y.shape[1]
    out[:] = 0.0
    for k in range(kk):
        w = weights[k]
        if w == 0.0:
            continue
        q = cand_q[k]
        for j in range(x_dim):
            v = np.float64(cand_x[k, j])
            if q >= 0 and regress[j]:
                for m in range(d):
                    v += gain[q, j, m] * (y[m] - cand_y[k, m])
            out[j] += w * v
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
    converted to float32 (numba has no float16; IEEE half precision by hand).

    Parameters
    ----------
    rows : (K,) int64
    source : (S, X) uint16
        A float16 array viewed as uint16.
    out : (K, X) float32
        Written.
    """
    for k in range(rows.shape[0]):
        r = rows[k]
        for j in range(source.shape[1]):
            h = np.int64(source[r, j])
            sign = -1.0 if h & 0x8000 else 1.0
            exponent = (h >> 10) & 0x1F
            mantissa = h & 0x3FF
            if exponent == 0:
                v = mantissa * 5.960464477539063e-08  # 2^-24: subnormal
            elif exponent == 31:
                v = np.inf if mantissa == 0 else np.nan
            else:
                v = (1.0 + mantissa / 1024.0) * 2.0 ** (exponent - 15)
            out[k, j] = sign * v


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
