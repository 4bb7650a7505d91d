"""The sparse forward step (``RuntimeConfig(forward="sparse")``, the default)
against the dense one on real input: the same filtered mass, segments and poses
frame by frame, for each window variant and the reactive loop, through frames
with no data; and no allocation per step. (The kernels themselves are checked
against their numpy references in test_kernels.)"""

import dataclasses

import numpy as np
import pytest

from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.learning.training import TrainConfig, prepare_take
from gaitcast.models.motion.samples import resolve_bvh, resolve_model
from gaitcast.models.runtime.reconstructor import Reconstructor, RuntimeConfig

ALPHA_TOL = 1e-9
"""Absolute tolerance on the filtered mass and on every pose value (the sparse
step sums some terms in another order: the differences seen are about 1e-14)."""


@pytest.fixture(scope="module")
def default_model():
    return HierarchicalModel.load(resolve_model("default"))


@pytest.fixture(scope="module")
def walk_with_gaps():
    """The bundled walk's features with a NaN frame (no data) every 50 frames and
    a 10-frame run of zeros (a sensor reading nothing)."""
    y = prepare_take(resolve_bvh("sample:walk"), 0, TrainConfig()).y.copy()
    y[7::50] = np.nan
    y[120:130] = 0.0
    return y


def assert_same_step(sparse: Reconstructor, dense: Reconstructor, a, b, where: str) -> None:
    """The two reconstructors' last steps agree (``a``, ``b``: their poses)."""
    np.testing.assert_allclose(sparse._alpha[sparse._rank], dense._alpha, rtol=0, atol=ALPHA_TOL, err_msg=where)
    np.testing.assert_array_equal(sparse._top, dense._top, err_msg=where)
    np.testing.assert_array_equal(sparse._cand_state, dense._cand_state, err_msg=where)
    np.testing.assert_allclose(sparse._weights, dense._weights, rtol=0, atol=ALPHA_TOL, err_msg=where)
    for field in dataclasses.fields(a):
        got, want = getattr(a, field.name), getattr(b, field.name)
        np.testing.assert_allclose(got, want, rtol=0, atol=ALPHA_TOL, err_msg=f"{where}: {field.name}")


CONFIGS = {
    "online": {},
    "window": {"variant": "window", "window": 5},
    "reactive": {"reactive": True},
    "reactive-phase": {"reactive": True, "candidates": "phase"},
}


@pytest.mark.parametrize("config", CONFIGS.values(), ids=CONFIGS.keys())
def test_the_sparse_step_equals_the_dense_one_on_the_default_model(default_model, walk_with_gaps, config):
    sparse = Reconstructor(default_model, RuntimeConfig(estimator="hmm", **config))
    dense = Reconstructor(default_model, RuntimeConfig(estimator="hmm", forward="dense", **config))
    assert sparse._sparse and not dense._sparse
    active = []
    for t, y in enumerate(walk_with_gaps):
        assert_same_step(sparse, dense, sparse.step(y), dense.step(y), f"frame {t}")
        active.append(sparse.active_states)
    # On this model the floor keeps every segment start (12,096) above the beam
    # cut; the rest of the mass sits on a few hundred other states.
    assert np.median(active) < 0.3 * default_model.num_states


SMALL_CONFIGS = {
    "online": {},
    "no-beam": {"beam": 0.0, "interior_beam": 0.0},
    "no-floor-wide-beam": {"floor": 0.0, "beam": 1e-3},
    "interior-beam-only": {"beam": 0.0, "interior_beam": 1e-3},
    "window": {"variant": "window", "window": 3},
    "reactive": {"reactive": True, "take_continuity": 0.0},
}


@pytest.mark.parametrize("config", SMALL_CONFIGS.values(), ids=SMALL_CONFIGS.keys())
def test_the_sparse_step_equals_the_dense_one_on_a_small_model(small_model, fixtures, config):
    """A model of two takes (segments of one frame and phases of one segment
    among them), on the run it was trained on and the bundled walk, one after the other."""
    model, _ = small_model
    y = np.concatenate([prepare_take(path, 0, TrainConfig()).y for path in (str(fixtures / "bandai_run.bvh"), resolve_bvh("sample:walk"))])
    y[30] = np.nan
    sparse = Reconstructor(model, RuntimeConfig(estimator="hmm", **config))
    dense = Reconstructor(model, RuntimeConfig(estimator="hmm", forward="dense", **config))
    for t, yt in enumerate(y):
        assert_same_step(sparse, dense, sparse.step(yt), dense.step(yt), f"frame {t}")
    sparse.reset()
    dense.reset()
    np.testing.assert_allclose(sparse._alpha[sparse._rank], dense._alpha, rtol=0, atol=0)
    for t, yt in enumerate(y[:5]):  # a reset is the prior again, in either order of the states
        assert_same_step(sparse, dense, sparse.step(yt), dense.step(yt), f"frame {t} after the reset")


def test_the_forward_setting_is_checked():
    with pytest.raises(ValueError, match="forward 'fast'"):
        RuntimeConfig(forward="fast")


@pytest.mark.parametrize("config", [{}, {"variant": "window", "window": 5}, {"reactive": True, "candidates": "phase"}, {"forward": "dense"}],
                         ids=["sparse-online", "sparse-window", "sparse-reactive-phase", "dense-online"])
def test_a_sparse_step_allocates_no_arrays(default_model, walk_with_gaps, config, step_allocation_peak):
    """As test_runtime's: the peak allocated over 100 steps (frames with no data
    among them) is the Pose and numba's dispatch of each kernel's arguments, no
    array (the smallest a mistake could make per step, an (S,) int list, is 510 kB)."""
    y = walk_with_gaps.copy()
    y[40:45] = np.nan
    peak = step_allocation_peak(Reconstructor(default_model, RuntimeConfig(estimator="hmm", **config)), y)
    assert peak < 2048, f"{peak} bytes allocated at the peak of a step"


@pytest.mark.parametrize("forward", ["sparse", "dense"])
def test_the_interior_beam_reaches_both_steps(small_model, forward):
    """``interior_beam`` is the interior states' cut in either step: with it, no
    state inside a segment whose prediction was at or below it holds mass, the
    starts below it still do, and fewer states hold mass than without it."""
    model, _ = small_model
    y = prepare_take(resolve_bvh("sample:walk"), 0, TrainConfig()).y[:60]
    cut = 0.05
    recs = [Reconstructor(model, RuntimeConfig(estimator="hmm", forward=forward, interior_beam=b)) for b in (0.0, cut)]
    active = np.zeros(2)
    starts_below = 0
    for yt in y:
        for r, rec in enumerate(recs):
            rec.step(yt)
            active[r] += rec.active_states
        rec = recs[1]
        start = np.arange(len(rec._alpha)) < len(rec._segment_start) if forward == "sparse" else rec._is_start
        below = rec._pred <= cut * rec._pred.max()
        assert np.all(rec._alpha[below & ~start] == 0.0)
        starts_below += np.count_nonzero(rec._alpha[below & start] > 0.0)
    assert starts_below > 0 and active[1] < active[0]
