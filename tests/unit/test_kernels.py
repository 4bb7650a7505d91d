"""The numba kernels against their numpy references, on random models (seeded;
the seed is in each test's id, so a failure names it)."""

import dataclasses

import numpy as np
import pytest

from gaitcast.models import quat
from gaitcast.models.learning.hmm import HierarchicalModel, Transitions, forward_plan, forward_step
from gaitcast.models.motion.skeleton import Skeleton
from gaitcast.models.runtime import kernels, postprocess
from gaitcast.models.runtime.reconstructor import runs_of, sparse_layout

SEEDS = [0, 1, 2, 3, 4]


# --- numpy references of the kernels ---


def update_reference(
    pred: np.ndarray, templates: np.ndarray, y: np.ndarray, inv_sigma: np.ndarray, row: np.ndarray, log_det: np.ndarray, beam: float,
    interior_beam: float = 0.0, is_start: np.ndarray | None = None,
) -> tuple[np.ndarray, float, float, float]:
    """:func:`kernels.update` in numpy: returns (alpha, log_scale, emin, zmean)."""
    cut = np.where(is_start if is_start is not None else True, beam, max(beam, interior_beam)) * pred.max()
    keep = (pred > cut) & (pred > 0)
    z = (((y - templates.astype(np.float64)) * inv_sigma[row]) ** 2).sum(axis=1)
    e = z + 2.0 * log_det[row]
    emin = e[keep].min()
    alpha = np.where(keep, pred * np.exp(-0.5 * (np.where(keep, e, emin) - emin)), 0.0)
    c = alpha.sum()
    alpha /= c
    return alpha, float(np.log(c)), float(emin), float(np.sum(alpha[keep] * z[keep]))


def summarise_reference(alpha: np.ndarray, segment_start: np.ndarray, segment_length: np.ndarray, segment_phase: np.ndarray, k: int, n_phases: int, power: float = 1.0, phase_only: bool = False) -> tuple[np.ndarray, ...]:
    """:func:`kernels.summarise` in numpy: returns (segment_mass, segment_best, top,
    weights, candidates, phase_posterior) for ``k <=`` the segments eligible
    (with ``phase_only``, those of the most probable phase)."""
    seg = np.repeat(np.arange(len(segment_start)), segment_length)
    mass = np.bincount(seg, weights=alpha, minlength=len(segment_start))
    best = np.array([s + int(np.argmax(alpha[s : s + n])) for s, n in zip(segment_start, segment_length)])
    posterior = np.bincount(segment_phase, weights=mass, minlength=n_phases)
    eligible = segment_phase == int(np.argmax(posterior)) if phase_only else np.ones(len(mass), dtype=bool)
    order = np.argsort(-mass, kind="stable")
    top = order[eligible[order]][:k]
    w = mass[top] ** power
    return mass, best, top, w / w.sum(), best[top], posterior


def interpolate_reference(weights: np.ndarray, cand_x: np.ndarray, cand_y: np.ndarray, cand_q: np.ndarray, gain: np.ndarray, y: np.ndarray, regress: np.ndarray, n_rot: int) -> np.ndarray:
    """:func:`kernels.interpolate` in numpy."""
    est = cand_x.astype(np.float64).copy()
    for k, q in enumerate(cand_q):
        if q >= 0:
            est[k] += np.where(regress, gain[q].astype(np.float64) @ (y - cand_y[k]), 0.0)
    out = weights @ est
    rot = out[:n_rot].reshape(-1, 4)
    out[:n_rot] = (rot / np.linalg.norm(rot, axis=1, keepdims=True)).ravel()
    return out



def random_model(seed: int, d: int = 4, x_dim: int = 9) -> HierarchicalModel:
    """A valid model with random structure and values: 2-4 behaviours, a few
    phases each, segments of 1-6 frames (one-frame segments included)."""
    rng = np.random.default_rng(seed)
    n_beh = int(rng.integers(2, 5))
    phase_behaviour, phase_next = [], []
    for b in range(n_beh):
        n_ph = int(rng.integers(1, 4))
        first = len(phase_behaviour)
        for p in range(n_ph):
            phase_behaviour.append(b)
            phase_next.append(first + (p + 1) % n_ph)
    n_phases = len(phase_behaviour)
    phase_frames = rng.integers(1, 7, size=n_phases)
    seg_phase = np.concatenate([np.full(int(rng.integers(1, 5)), p) for p in range(n_phases)])
    seg_length = phase_frames[seg_phase]
    seg_start = np.concatenate(([0], np.cumsum(seg_length)[:-1]))
    s = int(seg_length.sum())
    state_segment = np.repeat(np.arange(len(seg_phase)), seg_length)
    state_frame = np.concatenate([np.arange(n) for n in seg_length])
    gauss_start = np.concatenate(([0], np.cumsum(phase_frames)[:-1]))
    q = int(phase_frames.sum())
    arrays = {
        "state_y": rng.normal(size=(s, d)).astype(np.float16),
        "state_x": rng.normal(size=(s, x_dim)).astype(np.float16),
        "state_segment": state_segment.astype(np.int32),
        "state_frame": state_frame.astype(np.int32),
        "segment_start": seg_start.astype(np.int32),
        "segment_length": seg_length.astype(np.int32),
        "segment_phase": seg_phase.astype(np.int32),
        "segment_take": rng.integers(0, 3, size=len(seg_phase)).astype(np.int32),
        "segment_original_length": seg_length.astype(np.int32),
        "phase_behaviour": np.array(phase_behaviour, dtype=np.int32),
        "phase_index": np.zeros(n_phases, dtype=np.int32),
        "phase_next": np.array(phase_next, dtype=np.int32),
        "phase_frames": phase_frames.astype(np.int32),
        "phase_gauss_start": gauss_start.astype(np.int32),
        "gauss_mu_x": rng.normal(size=(q, x_dim)).astype(np.float32),
        "gauss_mu_y": rng.normal(size=(q, d)).astype(np.float32),
        "gauss_gain": (0.1 * rng.normal(size=(q, x_dim, d))).astype(np.float32),
        "gauss_cond_var": np.ones((q, x_dim), dtype=np.float32),
        "gauss_count": np.ones(q, dtype=np.int32),
        "emission_sigma": rng.uniform(0.5, 2.0, size=d).astype(np.float32),
    }
    trans = rng.dirichlet(np.ones(3), size=2)
    t = Transitions(*trans[0], *trans[1])
    meta = {"behaviours": [f"b{i}" for i in range(n_beh)], "phases": [[f"b{b}", "p"] for b in phase_behaviour]}
    model = HierarchicalModel(arrays, t, meta)
    return model


def plan_arrays(model, continuity=0.0):
    plan = forward_plan(model, continuity)
    return plan, plan.kernel_args()


def scratch(plan):
    """The predict kernel's scratch buffers for ``plan``."""
    return np.empty(len(plan.per_phase)), np.empty(len(plan.per_behaviour)), np.empty(len(plan.per_group))


@pytest.mark.parametrize("n", range(10))
def test_the_four_chain_maximum_equals_numpy(n):
    """:func:`kernels._largest` over the first n of a longer array (every tail
    length after the chains of four)."""
    x = np.random.default_rng(n).random(12) * 10 - 2
    assert kernels._largest(x, n) == max(0.0, x[:n].max(initial=0.0))


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("floor", [0.0, 0.01])
@pytest.mark.parametrize("continuity", [0.0, 0.7, 1.0])
def test_predict_equals_the_numpy_step(seed, floor, continuity):
    model = random_model(seed)
    plan, arrays = plan_arrays(model, continuity)
    rng = np.random.default_rng(100 + seed)
    alpha = rng.dirichlet(np.ones(model.num_states))
    expected = forward_step(model, plan, alpha)
    g = len(plan.segment_start)
    if floor:
        expected = (1 - floor) * expected
        np.add.at(expected, plan.segment_start, floor / g)
    out = np.empty(model.num_states)
    t = model.transitions
    kernels.predict(alpha, *arrays, t.frame_self, t.frame_next, t.frame_skip, floor, out, *scratch(plan))
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-15, err_msg=f"seed {seed}")
    assert out.sum() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("beam", [0.0, 0.2])
@pytest.mark.parametrize("interior_beam", [0.0, 0.4])
def test_update_equals_the_numpy_reference(seed, beam, interior_beam):
    model = random_model(seed)
    rng = np.random.default_rng(200 + seed)
    pred = rng.dirichlet(np.ones(model.num_states))
    templates = model.arrays["state_y"].astype(np.float32)
    y = rng.normal(size=templates.shape[1])
    rows = 3  # width rows (aligned frames), each state on one of them
    sigma = model.arrays["emission_sigma"].astype(np.float64) * rng.uniform(0.5, 2.0, size=(rows, templates.shape[1]))
    row = rng.integers(0, rows, size=model.num_states)
    log_det = np.log(sigma).sum(axis=1)
    is_start = np.zeros(model.num_states, dtype=bool)
    is_start[model.arrays["segment_start"]] = True
    alpha = np.empty(model.num_states)
    log_c, emin, zmean = kernels.update(pred, templates, y, 1.0 / sigma, row, log_det, beam, interior_beam, is_start, np.empty(model.num_states), alpha)
    ref_alpha, ref_c, ref_emin, ref_zmean = update_reference(pred, templates, y, 1.0 / sigma, row, log_det, beam, interior_beam, is_start)
    np.testing.assert_allclose(alpha, ref_alpha, rtol=1e-9, atol=1e-15, err_msg=f"seed {seed}")
    assert (log_c, emin, zmean) == pytest.approx((ref_c, ref_emin, ref_zmean), rel=1e-9)
    assert alpha.sum() == pytest.approx(1.0)
    if beam:
        assert np.all(alpha[pred <= beam * pred.max()] == 0.0)
    if interior_beam > beam:  # the interior's own cut prunes interior states the beam keeps, never a start
        between = (pred > beam * pred.max()) & (pred <= interior_beam * pred.max())
        assert np.any(between & ~is_start) and np.all(alpha[between & ~is_start] == 0.0)
        assert np.all(alpha[between & is_start] > 0.0)


def summary_case(model, rng: np.random.Generator, case: str, where: str = "everywhere") -> tuple[np.ndarray, int]:
    """A filtered mass (S,) and K for the summary tests: K of 3 (or G), K above G
    (unfilled slots), or every segment's mass the same (ties: on the starts only)."""
    a = model.arrays
    g = len(a["segment_start"])
    if case == "ties":
        alpha = np.zeros(model.num_states)
        alpha[a["segment_start"]] = 1.0 / g
        return alpha, min(3, g)
    return sparse_mass(rng, model.num_states, where), (g + 2 if case == "k-above-g" else min(3, g))


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("power", [1.0, 0.5])
@pytest.mark.parametrize("phase_only", [False, True], ids=["all", "phase"])
@pytest.mark.parametrize("case", ["k3", "k-above-g", "ties"])
def test_summarise_equals_the_numpy_reference(seed, power, phase_only, case):
    model = random_model(seed)
    a = model.arrays
    rng = np.random.default_rng(300 + seed)
    alpha, k = summary_case(model, rng, case)
    g, p = len(a["segment_start"]), len(a["phase_next"])
    mass, best, top, w, cand, post = np.empty(g), np.empty(g, np.int64), np.empty(k, np.int64), np.empty(k), np.empty(k, np.int64), np.empty(p)
    i64 = lambda v: v.astype(np.int64)  # noqa: E731
    kernels.summarise(alpha, i64(a["segment_start"]), i64(a["segment_length"]), i64(a["segment_phase"]), mass, best, power, top, w, cand, post, phase_only)
    ref = summarise_reference(alpha, a["segment_start"], a["segment_length"], a["segment_phase"], k, p, power, phase_only)
    n = len(ref[2])  # with phase_only, the phase may have fewer than k segments
    for got, want in zip((mass, best, top[:n], w[:n], cand[:n], post), ref):
        np.testing.assert_allclose(got, want, rtol=1e-12, err_msg=f"seed {seed}")
    assert np.all(w[n:] == 0.0) and post.sum() == pytest.approx(1.0)
    if phase_only:
        assert np.all(a["segment_phase"][top[:n]] == np.argmax(post))


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("beam", [0.0, 0.2])
@pytest.mark.parametrize("forward", ["dense", "sparse"])
def test_the_reactive_loop_equals_emissions_replaced_from_scratch(seed, beam, forward):
    """update + reinterpolate (or their sparse kernels) against the filter written
    out directly: every state's template emission, except the candidates' next
    states, which get the interpolated model N(y; sum w_k y_k', sum w_k^2 Sigma_k')
    (Eq. 10-12, 14)."""
    model = random_model(seed)
    a = model.arrays
    rng = np.random.default_rng(500 + seed)
    s, d = a["state_y"].shape
    templates = a["state_y"].astype(np.float32)
    rows = 3
    sigma = a["emission_sigma"].astype(np.float64) * rng.uniform(0.5, 2.0, size=(rows, d))
    row = rng.integers(0, rows, size=s)
    log_det = np.log(sigma).sum(axis=1)
    k = min(3, len(a["segment_start"]))
    cand = rng.choice(s, size=k, replace=False).astype(np.int64)
    weights = rng.dirichlet(np.ones(k))
    if k > 1:
        weights[-1] = 0.0  # an unfilled slot
        weights /= weights.sum()
    seg_len = a["segment_length"].astype(np.int64)
    nxt, mu, inv = np.empty(k, np.int64), np.empty(d), np.empty(d)
    mu_log_det = kernels.interpolated_model(cand, weights, a["state_frame"].astype(np.int64), a["state_segment"].astype(np.int64), seg_len,
                                            templates, 1.0 / sigma, row, nxt, mu, inv)
    # The reference: next states and the interpolated Gaussian, then the filter.
    last = a["state_frame"][cand] + 1 >= seg_len[a["state_segment"][cand]]
    want_next = np.where(last, cand, cand + 1)
    live = weights > 0
    np.testing.assert_array_equal(nxt[live], want_next[live])
    assert np.all(nxt[~live] == -1)
    var = (weights[live, None] ** 2 * sigma[row[want_next[live]]] ** 2).sum(axis=0)
    np.testing.assert_allclose(mu, weights[live] @ templates[want_next[live]].astype(np.float64), rtol=1e-12)
    np.testing.assert_allclose(1.0 / inv, np.sqrt(var), rtol=1e-12)
    assert mu_log_det == pytest.approx(0.5 * np.log(var).sum(), rel=1e-12)
    for y in (rng.normal(size=d), mu + 0.01 * rng.normal(size=d), 30 * rng.normal(size=d)):  # typical, a close fit, far off
        pred = rng.dirichlet(np.ones(s))
        pred[want_next[live]] *= 5.0
        pred /= pred.sum()
        if forward == "dense":
            alpha, z = np.empty(s), np.empty(s)
            log_c, emin, _ = kernels.update(pred, templates, y, 1.0 / sigma, row, log_det, beam, 0.0, np.zeros(s, dtype=bool), z, alpha)
            log_f, zmean = kernels.reinterpolate(alpha, pred, z, y, nxt, mu, inv, mu_log_det, log_c, emin, np.empty(k))
        else:
            sp = SparseState(sparse_layout(forward_plan(model)))
            sp.predicted(pred)
            log_c, emin, _ = sp.update(templates, y, 1.0 / sigma, row, log_det, beam)
            log_f, zmean = kernels.reinterpolate_sparse(sp.alpha, sp.active, sp.counts, sp.g, sp.layout.rank, sp.pred, sp.z, y, nxt, mu, inv,
                                                        mu_log_det, log_c, emin, np.empty(k))
            alpha = sp.alpha[sp.layout.rank]
        log_e = -0.5 * ((((y - templates) / sigma[row]) ** 2).sum(axis=1) + 2 * log_det[row])
        z_ref = (((y - templates) / sigma[row]) ** 2).sum(axis=1)
        z_react = (((y - mu) * inv) ** 2).sum()
        log_e[want_next[live]] = -0.5 * (z_react + 2 * mu_log_det)
        z_ref[want_next[live]] = z_react
        keep = (pred > beam * pred.max()) & (pred > 0)
        log_v = np.where(keep, np.log(pred) + log_e, -np.inf)
        top = log_v.max()
        ref = np.exp(log_v - top)
        total = ref.sum()
        ref /= total
        np.testing.assert_allclose(alpha, ref, rtol=1e-9, atol=1e-300, err_msg=f"seed {seed}")
        assert log_c + log_f - 0.5 * emin == pytest.approx(top + np.log(total), rel=1e-9, abs=1e-9)  # the frame's likelihood (less 2 pi)
        assert zmean == pytest.approx(float(np.sum(ref * z_ref)), rel=1e-9)


class SparseState:
    """The sparse forward step's buffers for one model (as the Reconstructor
    keeps them), in its order of the states (``layout``), starting from no mass."""

    def __init__(self, layout) -> None:
        self.layout = layout
        s, self.g = len(layout.order), len(layout.segments)
        self.alpha, self.pred, self.z = np.zeros(s), np.zeros(s), np.full(s, -1.0)
        self.active, self.touched = np.zeros(s, np.int64), np.zeros(s, np.int64)
        self.counts = np.zeros(2, np.int64)
        self.scratch = layout.predict_scratch()
        self.top = 0.0

    def filtered(self, alpha: np.ndarray) -> None:
        """Set the filtered mass (S,), in the model's order (its states with mass active)."""
        self.alpha[:] = alpha[self.layout.order]
        kept = np.flatnonzero(self.alpha[self.g :] > 0) + self.g
        self.active[: len(kept)] = kept
        self.counts[kernels.N_ACTIVE] = len(kept)
        self.z[:] = -1.0

    def predicted(self, pred: np.ndarray) -> None:
        """Set a prediction (S,), in the model's order, every interior state touched."""
        self.pred[:] = pred[self.layout.order]
        kept = np.flatnonzero(self.pred[self.g :] > 0) + self.g
        self.touched[: len(kept)] = kept
        self.counts[kernels.N_TOUCHED] = len(kept)
        self.top = float(pred.max())

    def predict(self, model, floor: float, beam: float) -> float:
        t = model.transitions
        self.top = kernels.predict_sparse(self.alpha, self.active, self.counts, *self.layout.predict_args(), t.frame_self, t.frame_next, t.frame_skip,
                                          floor, beam, self.pred, self.touched, *self.scratch)
        return self.top

    def update(self, templates, y, inv_sigma, row, log_det, beam, interior_beam=0.0) -> tuple[float, float, float]:
        """:func:`kernels.update_sparse` with model-order ``templates`` (S, D) and ``row`` (S,)."""
        order, g = self.layout.order, self.g
        return kernels.update_sparse(self.top, self.pred, self.touched, self.counts, g, np.ascontiguousarray(templates[order]),
                                     kernels.start_tiles(templates[order[:g]], 4), runs_of(row[order[:g]]), y, inv_sigma,
                                     np.ascontiguousarray(row[order]), log_det, beam, interior_beam, self.z, self.alpha, self.active)

    def listed(self, which: str) -> np.ndarray:
        return (self.active if which == "active" else self.touched)[: self.counts[kernels.N_ACTIVE if which == "active" else kernels.N_TOUCHED]]


def sparse_mass(rng: np.random.Generator, s: int, where: str) -> np.ndarray:
    """A filtered mass (S,): on every state, on about a third of them, or nearly
    all on one state (the rest a millionth: light states whose successors the
    sparse prediction skips)."""
    alpha = rng.dirichlet(np.ones(s))
    if where == "some":
        alpha[rng.random(s) < 0.7] = 0.0
        alpha[rng.integers(s)] += 0.1  # never empty
    elif where == "peaked":
        alpha *= 1e-6
        alpha[rng.integers(s)] += 1.0
    return alpha / alpha.sum()


@pytest.mark.parametrize("seed", SEEDS)
def test_the_sparse_layout_puts_the_starts_first_and_keeps_each_segment_in_order(seed):
    model = random_model(seed)
    a = model.arrays
    layout = sparse_layout(forward_plan(model))
    g, s = len(a["segment_start"]), model.num_states
    assert np.array_equal(np.sort(layout.order), np.arange(s)) and np.array_equal(layout.order[layout.rank], np.arange(s))
    assert np.array_equal(layout.order[:g], a["segment_start"])
    seg = layout.segments
    np.testing.assert_array_equal(seg[:, kernels.SEG_LENGTH], a["segment_length"])
    for k in range(g):  # a segment's interior states follow each other, in its order
        first, n, beg = a["segment_start"][k], a["segment_length"][k], seg[k, kernels.SEG_INTERIOR]
        np.testing.assert_array_equal(layout.order[beg : beg + n - 1], np.arange(first + 1, first + n))
    assert np.all(np.diff(seg[:, kernels.SEG_INTERIOR]) == seg[:-1, kernels.SEG_LENGTH] - 1)
    # The compact columns the passes over the starts and the lists read.
    np.testing.assert_array_equal(layout.bounds, np.append(seg[:, kernels.SEG_INTERIOR], s))
    interior = np.arange(g, s)
    assert np.all(layout.segment_of[:g] == -1)
    assert np.all((layout.bounds[layout.segment_of[interior]] <= interior) & (interior < layout.bounds[layout.segment_of[interior] + 1]))
    np.testing.assert_array_equal(layout.short, np.flatnonzero(a["segment_length"] <= 2))
    np.testing.assert_array_equal(layout.start_columns[kernels.START_PHASE], a["segment_phase"])
    np.testing.assert_array_equal(layout.start_columns[kernels.START_GROUP], seg[:, kernels.SEG_OWN_GROUP])
    np.testing.assert_array_equal(layout.phase_table[kernels.PHASE_NEXT], a["phase_next"])
    np.testing.assert_array_equal(layout.phase_table[kernels.PHASE_BEHAVIOUR], a["phase_behaviour"])
    np.testing.assert_array_equal(layout.phase_table[kernels.PHASE_SEGMENTS], np.bincount(a["segment_phase"], minlength=len(a["phase_next"])))
    runs = layout.phase_runs
    assert runs[0] == 0 and runs[-1] == g and all(len(set(a["segment_phase"][b:e])) == 1 for b, e in zip(runs[:-1], runs[1:]))


def test_the_sparse_layout_refuses_a_phase_of_two_behaviours():
    plan = forward_plan(random_model(0))
    behaviour = plan.segment_behaviour.copy()
    behaviour[np.flatnonzero(plan.segment_phase == plan.segment_phase[0])[0]] += 1
    with pytest.raises(ValueError, match="different behaviours"):
        sparse_layout(dataclasses.replace(plan, segment_behaviour=behaviour))


def test_the_top_k_heap_ranks_as_a_stable_sort():
    """:func:`kernels._offer_top` and :func:`kernels._weigh_top` over 500
    segments with many ties and K = 64 (the default's; sifts several levels
    deep), offered as the summaries offer them: the heaviest first, ties the lower index."""
    rng = np.random.default_rng(5)
    for trial in range(20):
        mass = rng.integers(0, 40, size=500).astype(np.float64) / 40.0  # ties
        k = 64
        top, filled, lightest = np.zeros(k, np.int64), 0, -1.0
        for g in range(len(mass)):
            if mass[g] > lightest:
                filled, lightest = kernels._offer_top(mass, top, filled, g, mass[g])
        weights, cand = np.empty(k), np.empty(k, np.int64)
        kernels._weigh_top(mass, np.arange(len(mass)), filled, 1.0, top, weights, cand)
        want = np.argsort(-mass, kind="stable")[:k]
        np.testing.assert_array_equal(top, want, err_msg=f"trial {trial}")
        np.testing.assert_allclose(weights, mass[want] / mass[want].sum(), rtol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("floor", [0.0, 0.01])
@pytest.mark.parametrize("continuity", [0.0, 0.7])
@pytest.mark.parametrize("beam", [0.0, 0.2])
@pytest.mark.parametrize("where", ["everywhere", "some", "peaked"])
def test_the_sparse_predict_equals_the_dense_kernel_and_the_numpy_step(seed, floor, continuity, beam, where):
    """At every start and touched state the prediction is :func:`kernels.predict`'s
    bit for bit (and the numpy step's to rounding); the states left out are zero
    or below the beam cut, so :func:`kernels.update` prunes them anyway."""
    model = random_model(seed)
    plan, arrays = plan_arrays(model, continuity)
    rng = np.random.default_rng(600 + seed)
    s = model.num_states
    alpha = sparse_mass(rng, s, where)
    expected = forward_step(model, plan, alpha)
    if floor:
        expected = (1 - floor) * expected
        np.add.at(expected, plan.segment_start, floor / len(plan.segment_start))
    t = model.transitions
    dense = np.empty(s)
    kernels.predict(alpha, *arrays, t.frame_self, t.frame_next, t.frame_skip, floor, dense, *scratch(plan))
    sp = SparseState(sparse_layout(plan))
    sp.filtered(sparse_mass(rng, s, "everywhere"))
    sp.predict(model, floor, beam)  # a frame before, on the same scratch (which must be left clean)
    sp.filtered(alpha)
    sp.pred[:] = rng.random(s) * (np.arange(s) < sp.g)  # the kernel overwrites the starts and clears its last touched list
    top = sp.predict(model, floor, beam)
    order, touched = sp.layout.order, sp.listed("touched")
    assert np.all(np.diff(touched) > 0) and np.all(touched >= sp.g)
    computed = np.concatenate((np.arange(sp.g), touched))
    np.testing.assert_array_equal(sp.pred[computed], dense[order[computed]], err_msg=f"seed {seed}")
    np.testing.assert_allclose(sp.pred[computed], expected[order[computed]], rtol=1e-12, atol=1e-15, err_msg=f"seed {seed}")
    assert top == dense.max()
    left_out = np.setdiff1d(np.arange(sp.g, s), touched)
    assert np.all(sp.pred[left_out] == 0.0)
    assert np.all(dense[order[left_out]] <= beam * top), f"seed {seed}: a state left out would have been kept"
    # Listed only above the cut of the largest prediction so far, no less than the starts' largest.
    assert np.all(sp.pred[touched] > beam * sp.pred[: sp.g].max()), f"seed {seed}: a state listed below the cut"
    if beam == 0.0:
        assert np.all(dense[order[left_out]] == 0.0)
    elif where == "peaked":
        assert len(left_out) > 0  # the skipping is exercised


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("beam", [0.0, 0.2, 0.6])
@pytest.mark.parametrize("where", ["everywhere", "some", "peaked"])
@pytest.mark.parametrize("interior_beam", [0.0, 0.4])
def test_the_sparse_update_equals_the_numpy_reference(seed, beam, where, interior_beam):
    """After the sparse prediction (which leaves some states out, by the interior
    states' cut, as the Reconstructor calls it), the emissions, the scaling and
    the kept states are the numpy reference's on the full prediction."""
    model = random_model(seed)
    plan = forward_plan(model, 0.7)
    rng = np.random.default_rng(700 + seed)
    s = model.num_states
    alpha = sparse_mass(rng, s, where)
    floor = 0.01
    expected = (1 - floor) * forward_step(model, plan, alpha)
    np.add.at(expected, plan.segment_start, floor / len(plan.segment_start))
    templates = model.arrays["state_y"].astype(np.float32)
    y = rng.normal(size=templates.shape[1])
    rows = 3
    sigma = model.arrays["emission_sigma"].astype(np.float64) * rng.uniform(0.5, 2.0, size=(rows, templates.shape[1]))
    row = rng.integers(0, rows, size=s)
    log_det = np.log(sigma).sum(axis=1)
    sp = SparseState(sparse_layout(plan))
    sp.filtered(alpha)
    sp.z[sp.listed("active")] = 1.0  # as an update leaves its kept states
    sp.predict(model, floor, max(beam, interior_beam))
    log_c, emin, zmean = sp.update(templates, y, 1.0 / sigma, row, log_det, beam, interior_beam)
    is_start = np.zeros(s, dtype=bool)
    is_start[plan.segment_start] = True
    ref_alpha, ref_c, ref_emin, ref_zmean = update_reference(expected, templates, y, 1.0 / sigma, row, log_det, beam, interior_beam, is_start)
    rank = sp.layout.rank
    np.testing.assert_allclose(sp.alpha[rank], ref_alpha, rtol=1e-9, atol=1e-15, err_msg=f"seed {seed}")
    assert (log_c, emin, zmean) == pytest.approx((ref_c, ref_emin, ref_zmean), rel=1e-9)
    keep = (expected > np.where(is_start, beam, max(beam, interior_beam)) * expected.max()) & (expected > 0)
    np.testing.assert_array_equal(sp.z[rank] >= 0, keep)
    kept = rank[keep]
    np.testing.assert_array_equal(sp.listed("active"), np.sort(kept[kept >= sp.g]))


@pytest.mark.parametrize("seed", SEEDS)
def test_a_frame_with_no_data_carries_the_whole_prediction(seed):
    model = random_model(seed)
    plan = forward_plan(model)
    rng = np.random.default_rng(800 + seed)
    alpha = sparse_mass(rng, model.num_states, "some")
    expected = forward_step(model, plan, alpha)
    sp = SparseState(sparse_layout(plan))
    sp.filtered(alpha)
    sp.predict(model, 0.0, 0.0)
    kernels.carry_prediction(sp.pred, sp.touched, sp.counts, sp.g, sp.alpha, sp.z, sp.active)
    np.testing.assert_allclose(sp.alpha[sp.layout.rank], expected, rtol=1e-12, atol=1e-15, err_msg=f"seed {seed}")
    assert np.all(sp.z == -1.0) and np.array_equal(sp.listed("active"), sp.listed("touched"))


def test_the_sparse_prior_is_uniform():
    model = random_model(0)
    sp = SparseState(sparse_layout(forward_plan(model)))
    s = model.num_states
    assert kernels.uniform_prediction(sp.pred, sp.touched, sp.counts, sp.g) == 1.0 / s
    assert np.all(sp.pred == 1.0 / s) and np.array_equal(sp.listed("touched"), np.arange(sp.g, s))
    kernels.uniform_mass(sp.alpha, sp.active, sp.counts, sp.g)
    assert np.all(sp.alpha == 1.0 / s) and np.array_equal(sp.listed("active"), np.arange(sp.g, s))


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("power", [1.0, 0.5])
@pytest.mark.parametrize("phase_only", [False, True], ids=["all", "phase"])
@pytest.mark.parametrize("where", ["everywhere", "some"])
@pytest.mark.parametrize("case", ["k3", "k-above-g", "ties"])
@pytest.mark.parametrize("phases", ["contiguous", "shuffled"])
def test_the_sparse_summarise_equals_the_numpy_reference(seed, power, phase_only, where, case, phases):
    """Also with K above the segments, with every segment's mass the same, and with
    a phase's segments apart (the phase posterior is summed run by run)."""
    model = random_model(seed)
    a = model.arrays
    rng = np.random.default_rng(900 + seed)
    alpha, k = summary_case(model, rng, case, where)
    g, p = len(a["segment_start"]), len(a["phase_next"])
    segment_phase = a["segment_phase"].astype(np.int64)
    if phases == "shuffled":
        segment_phase = rng.permutation(segment_phase)
        assert np.count_nonzero(np.diff(segment_phase)) > len(np.unique(segment_phase)) - 1 or g < 4  # some phase comes back
    sp = SparseState(sparse_layout(forward_plan(model)))
    sp.filtered(alpha)
    mass, best, top, w, cand, post = np.empty(g), np.empty(g, np.int64), np.empty(k, np.int64), np.empty(k), np.empty(k, np.int64), np.empty(p)
    kernels.summarise_sparse(sp.alpha, sp.active, sp.counts, sp.layout.bounds, sp.layout.segment_of, segment_phase, runs_of(segment_phase), sp.layout.order,
                             mass, best, power, top, w, cand, post, phase_only)
    ref_mass, ref_best, ref_top, ref_w, ref_cand, ref_post = summarise_reference(alpha, a["segment_start"], a["segment_length"], segment_phase, k, p, power, phase_only)
    n = len(ref_top)
    for got, want in zip((mass, sp.layout.order[best[ref_top]], top[:n], w[:n], cand[:n], post), (ref_mass, ref_best[ref_top], ref_top, ref_w, ref_cand, ref_post)):
        np.testing.assert_allclose(got, want, rtol=1e-12, err_msg=f"seed {seed}")  # best: written at the chosen segments
    assert np.all(w[n:] == 0.0)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("case", ["k3", "k-above-g", "ties"])
def test_the_sparse_summarise_takes_the_last_top_as_a_hint_only(seed, case):
    """``top`` on entry (the last summary's, so the scan can skip light segments)
    never changes the result: not a stale one, a wrong one or garbage."""
    model = random_model(seed)
    a = model.arrays
    rng = np.random.default_rng(950 + seed)
    alpha, k = summary_case(model, rng, case, "some")
    g, p = len(a["segment_start"]), len(a["phase_next"])
    sp = SparseState(sparse_layout(forward_plan(model)))
    sp.filtered(alpha)
    phases = a["segment_phase"].astype(np.int64)

    def summary(hint: np.ndarray) -> tuple[np.ndarray, ...]:
        mass, best, top, w, cand, post = np.empty(g), np.zeros(g, np.int64), hint.copy(), np.empty(k), np.empty(k, np.int64), np.empty(p)
        kernels.summarise_sparse(sp.alpha, sp.active, sp.counts, sp.layout.bounds, sp.layout.segment_of, phases, runs_of(phases), sp.layout.order,
                                 mass, best, 1.0, top, w, cand, post, False)
        return top, w, cand

    first = summary(np.full(k, -1))
    heaviest = np.resize(np.argsort(-alpha[sp.layout.order[:g]], kind="stable"), k)  # by start mass alone: some wrong
    for hint in (first[0], rng.integers(0, g, size=k), np.full(k, g + 7), heaviest, np.zeros(k, np.int64)):
        for got, want in zip(summary(hint), first):
            np.testing.assert_array_equal(got, want, err_msg=f"seed {seed}, hint {hint}")


@pytest.mark.parametrize("seed", SEEDS)
def test_interpolate_equals_the_numpy_reference(seed):
    rng = np.random.default_rng(400 + seed)
    k, x_dim, d, q = 12, 3 * 4 + 3, 6, 3  # more candidates than Gaussians: the per-Gaussian sums are exercised
    w = rng.dirichlet(np.ones(k))
    w[3] = 0.0  # a candidate without weight contributes nothing, its Gaussian's sum included
    w /= w.sum()
    cand_x = rng.normal(size=(k, x_dim)).astype(np.float32)
    cand_y = rng.normal(size=(k, d)).astype(np.float32)
    cand_q = rng.integers(-1, q, size=k)
    gain = rng.normal(size=(q, x_dim, d)).astype(np.float32)
    y = rng.normal(size=d)
    regress = rng.random(x_dim) < 0.5
    out = np.empty(x_dim)
    kernels.interpolate(w, cand_x, cand_y, cand_q, gain, y, regress, 12, out, np.empty(d), np.empty(k, dtype=np.bool_))
    want = interpolate_reference(w, cand_x, cand_y, cand_q, gain, y, regress, 12)
    np.testing.assert_allclose(out, want, rtol=1e-5, atol=1e-5, err_msg=f"seed {seed}")
    assert np.linalg.norm(out[:12].reshape(-1, 4), axis=1) == pytest.approx(np.ones(3))
    # Columns the mask leaves out are the plain weighted mean of the candidates.
    plain = w @ cand_x.astype(np.float64)
    free = np.flatnonzero(~regress[12:]) + 12
    np.testing.assert_allclose(out[free], plain[free], rtol=1e-5, atol=1e-5, err_msg=f"seed {seed}")


def test_known_answer_two_state_forward():
    """Two one-frame segments in one phase: A and the forward recursion by hand."""
    arrays = random_model(0).arrays
    d = 1
    arrays = {
        **arrays,
        "state_y": np.array([[0.0], [2.0]], dtype=np.float16),
        "state_x": np.zeros((2, 1), dtype=np.float16),
        "state_segment": np.array([0, 1], np.int32), "state_frame": np.zeros(2, np.int32),
        "segment_start": np.array([0, 1], np.int32), "segment_length": np.ones(2, np.int32),
        "segment_phase": np.zeros(2, np.int32), "segment_take": np.zeros(2, np.int32), "segment_original_length": np.ones(2, np.int32),
        "phase_behaviour": np.zeros(1, np.int32), "phase_index": np.zeros(1, np.int32), "phase_next": np.zeros(1, np.int32),
        "phase_frames": np.ones(1, np.int32), "phase_gauss_start": np.zeros(1, np.int32),
        "gauss_mu_x": np.zeros((1, 1), np.float32), "gauss_mu_y": np.zeros((1, d), np.float32), "gauss_gain": np.zeros((1, 1, d), np.float32),
        "gauss_cond_var": np.ones((1, 1), np.float32), "gauss_count": np.ones(1, np.int32), "emission_sigma": np.ones(d, np.float32),
    }
    t = Transitions(0.6, 0.3, 0.1, 0.5, 0.5, 0.0)
    model = HierarchicalModel(arrays, t, {"behaviours": ["walk"], "phases": [["walk", "p"]]})
    # By hand: stay 0.6; the 0.4 that leaves goes half to the own start, half
    # spread over both segments of the (same) next phase.
    a = np.array([[0.6 + 0.2 + 0.1, 0.1], [0.1, 0.6 + 0.2 + 0.1]])
    b = lambda y: np.exp(-0.5 * (y - np.array([0.0, 2.0])) ** 2) / np.sqrt(2 * np.pi)  # noqa: E731
    ys = [0.1, 1.9, 1.5]
    alpha = 0.5 * b(ys[0])
    for y in ys[1:]:
        alpha = (alpha @ a) * b(y)
    expected = np.log(alpha.sum())
    plan, arrs = plan_arrays(model)
    al, pred = np.full(2, 0.5), np.empty(2)
    inv, row, log_det = np.ones((1, 1)), np.zeros(2, dtype=np.int64), np.zeros(1)
    total = 0.0
    for i, y in enumerate(ys):
        if i:
            kernels.predict(al, *arrs, t.frame_self, t.frame_next, t.frame_skip, 0.0, pred, *scratch(plan))
        else:
            pred[:] = 0.5
        log_c, emin, _ = kernels.update(pred, model.arrays["state_y"].astype(np.float32), np.array([y]), inv, row, log_det, 0.0, 0.0, np.ones(2, dtype=bool), np.empty(2), al)
        total += log_c - 0.5 * emin - 0.5 * np.log(2 * np.pi)
    assert total == pytest.approx(expected, abs=1e-10)
    assert expected == pytest.approx(-4.79443, abs=1e-5)  # pinned: the hand recursion above


def test_the_likelihood_with_a_width_per_row_is_the_mixture_of_gaussians():
    """Two states, widths 1 and 2: one step gives log(0.5 N(y; 0, 1) + 0.5 N(y; 2, 4))."""
    sigma = np.array([[1.0], [2.0]])
    y = 1.5
    log_c, emin, _ = kernels.update(
        np.array([0.5, 0.5]), np.array([[0.0], [2.0]], dtype=np.float32), np.array([y]), 1.0 / sigma,
        np.array([0, 1]), np.log(sigma).sum(axis=1), 0.0, 0.0, np.ones(2, dtype=bool), np.empty(2), np.empty(2),
    )
    normal = lambda x, m, s: np.exp(-0.5 * ((x - m) / s) ** 2) / (s * np.sqrt(2 * np.pi))  # noqa: E731
    assert log_c - 0.5 * emin - 0.5 * np.log(2 * np.pi) == pytest.approx(np.log(0.5 * normal(y, 0, 1) + 0.5 * normal(y, 2, 2)), abs=1e-12)


def test_the_emissions_exp_equals_numpys_over_its_whole_range():
    x = -np.concatenate([np.random.default_rng(0).uniform(0.0, 708.0, 20_000), np.geomspace(1e-300, 1.0, 200), [0.0, 1e-12, 707.99]])
    got = np.array([kernels.exp_nonpositive(v) for v in x])
    np.testing.assert_allclose(got, np.exp(x), rtol=1e-13, atol=0.0)
    assert kernels.exp_nonpositive(-708.5) == 0.0 and kernels.exp_nonpositive(-1e6) == 0.0 and kernels.exp_nonpositive(np.nan) == 0.0
    assert kernels.exp_nonpositive(1e-13) == 1.0 and kernels.exp_nonpositive(50.0) == 1.0  # outside the domain: clamped, never off the table


def test_gather_converts_every_float16_bit_pattern_as_numpy_does():
    every = np.arange(65536, dtype=np.uint16).reshape(-1, 64)  # each half-precision pattern once
    rows = np.arange(len(every))[::-1].copy()  # every row, in another order
    out = np.empty((len(rows), 64), dtype=np.float32)
    kernels.gather(rows, every, out)
    expected = every.view(np.float16)[rows].astype(np.float32)
    np.testing.assert_array_equal(out, expected)  # NaNs compare equal in place


def test_push_shifts_the_history():
    h = np.zeros((3, 2))
    kernels.push(h, np.array([1.0, 2.0]))
    kernels.push(h, np.array([3.0, 4.0]))
    np.testing.assert_array_equal(h, [[0, 0], [1, 2], [3, 4]])


def test_forward_kinematics_equals_the_skeleton():
    rng = np.random.default_rng(7)
    parents = np.array([-1, 0, 1, 2, 1, 4])
    offsets = rng.normal(size=(6, 3))
    sk = Skeleton(tuple(f"j{i}" for i in range(6)), parents, offsets, tuple(() for _ in range(6)))
    local = quat.normalize(rng.normal(size=(6, 4)))
    root_q = quat.normalize(rng.normal(size=4))
    root_p = rng.normal(size=3)
    hips = 1
    folded = np.array([True, False, False, False, False, False])
    rot_g, pos_g = np.empty((6, 4)), np.empty((6, 3))
    postprocess.forward_kinematics(local, offsets, parents, hips, root_q, root_p, folded, rot_g, pos_g)
    ref_local = local.copy()
    ref_local[0] = quat.IDENTITY
    ref_local[1] = quat.multiply(root_q, local[1])
    trans = np.repeat(offsets[None], 1, axis=0).copy()
    trans[0, 0] = 0.0
    trans[0, 1] = root_p
    ref_rot, ref_pos = sk.forward_kinematics(ref_local[None], trans)
    np.testing.assert_allclose(pos_g[1:], ref_pos[0, 1:], atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(rot_g[1:] * ref_rot[0, 1:], axis=1)), 1.0, atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_two_bone_ik_reaches_a_reachable_target_and_keeps_the_foot(seed):
    rng = np.random.default_rng(500 + seed)
    parents = np.array([-1, 0, 1, 2])
    offsets = np.array([[0, 0, 0], [0.1, 0, 0], [0, -0.42, 0], [0, -0.40, 0.0]])
    local = quat.normalize(rng.normal(size=(4, 4)) * [1, 0.3, 0.3, 0.3] + [3, 0, 0, 0])
    rot_g, pos_g = np.empty((4, 4)), np.empty((4, 3))
    args = (offsets, parents, 0, np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(4, bool), rot_g, pos_g)
    postprocess.forward_kinematics(local, *args)
    target = pos_g[1] + np.array([0.0, -0.6, 0.0]) + 0.15 * rng.normal(size=3)
    foot = rot_g[3].copy()
    postprocess.two_bone_ik(local, rot_g, pos_g, 1, 2, 3, target, np.zeros(20))
    postprocess.forward_kinematics(local, *args)
    assert np.linalg.norm(pos_g[3] - target) < 1e-9, f"seed {seed}"
    assert abs(np.sum(rot_g[3] * foot)) == pytest.approx(1.0, abs=1e-9)


def test_blend_starts_only_on_a_jump_and_then_decays():
    n_rot, x_dim = 4, 5
    prev2 = np.array([1.0, 0, 0, 0, 0.0])
    prev = np.array([1.0, 0, 0, 0, 0.0])
    small = np.concatenate((quat.from_axis_angle(np.array([0.0, 1, 0]), np.radians(5.0)), [0.0]))
    big = np.concatenate((quat.from_axis_angle(np.array([0.0, 1, 0]), np.radians(40.0)), [1.0]))
    offset = np.array([1.0, 0, 0, 0, 0])
    out = np.empty(x_dim)
    cos15 = np.cos(np.radians(15.0) / 2)
    assert not postprocess.blend(small, prev, prev2, offset, True, cos15, 0.5, n_rot, out, np.zeros(8))
    np.testing.assert_allclose(out, small)
    assert postprocess.blend(big, prev, prev2, offset, True, cos15, 0.5, n_rot, out, np.zeros(8))
    # Half of the 40 degree jump is left after one frame (decay 0.5), and half of the value jump.
    assert np.degrees(2 * np.arccos(abs(out[0]))) == pytest.approx(20.0, abs=1e-6)
    assert out[4] == pytest.approx(0.5)
    assert not postprocess.blend(big, out, prev, offset, False, cos15, 0.5, n_rot, out.copy(), np.zeros(8))


def test_finish_pose_copies_views_and_clips_the_contacts_as_numpy_does():
    """``postprocess.finish_pose`` against the numpy it replaces: ``out = source``,
    the rotations reshaped, the contacts clipped to [0, 1] (NaN kept), and
    nothing written to the contacts without a contacts column; in place too."""
    rng = np.random.default_rng(3)
    n_rot, x_dim, at = 4 * 5, 27, 22
    source = rng.normal(size=x_dim)
    source[at], source[at + 1] = 1.7, np.nan
    out, local, contacts = np.zeros(x_dim), np.zeros((5, 4)), np.full(2, 9.0)
    postprocess.finish_pose(source, n_rot, at, out, local, contacts)
    assert np.array_equal(out, source, equal_nan=True)
    assert np.array_equal(local, source[:n_rot].reshape(-1, 4))
    assert np.array_equal(contacts, np.clip(source[at : at + 2], 0.0, 1.0), equal_nan=True)
    out[at + 1] = -0.2
    postprocess.finish_pose(out, n_rot, at, out, local, contacts)  # in place
    assert np.array_equal(contacts, [1.0, 0.0]) and np.array_equal(local, out[:n_rot].reshape(-1, 4))
    contacts[:] = 9.0
    postprocess.finish_pose(source, n_rot, -1, out, local, contacts)
    assert np.all(contacts == 9.0)
