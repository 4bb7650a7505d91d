"""The oracle lookups (gaitcast.models.evaluation.oracle) on the fixture takes."""

from pathlib import Path

import numpy as np
import pytest

from gaitcast.models.evaluation import scoring as ev
from gaitcast.models.evaluation.oracle import KNOWLEDGE, heading_free_positions, lookup_errors, oracle_lookups, trajectory_keys
from gaitcast.models.motion.samples import resolve_bvh


@pytest.fixture(scope="module")
def takes(small_model, fixtures):
    model = small_model[0]
    paths = [resolve_bvh("sample:walk"), str(fixtures / "bandai_run.bvh")]
    return model, [ev.prepare(model, p, label="x", frame_time=None, noise="none", misalign=0.0, seed=i) for i, p in enumerate(paths)]


def test_trajectory_keys_hold_each_lag_with_the_first_frame_repeated():
    rel = np.arange(5 * 2 * 3, dtype=np.float32).reshape(5, 2, 3)
    keys = trajectory_keys(rel, [1], (0, 2))
    assert keys.shape == (5, 6)
    np.testing.assert_array_equal(keys[:, :3], rel[:, 1])
    np.testing.assert_array_equal(keys[4, 3:], rel[2, 1])
    np.testing.assert_array_equal(keys[1, 3:], rel[0, 1])  # before the first frame: the first frame


def test_nearest_rows_equal_a_full_sort():
    rng = np.random.default_rng(5)
    db, q = rng.normal(size=(300, 7)).astype(np.float32), rng.normal(size=(40, 7)).astype(np.float32)
    d2 = ((q[:, None].astype(np.float64) - db[None]) ** 2).sum(axis=2)
    idx, got = ev.nearest_rows(db, (db.astype(np.float64) ** 2).sum(axis=1).astype(np.float32), q, 6, chunk=16)
    np.testing.assert_array_equal(idx, np.argsort(d2, axis=1)[:, :6])
    np.testing.assert_allclose(got, np.sort(d2, axis=1)[:, :6], rtol=1e-4, atol=1e-4)


def test_lookup_errors_are_those_of_the_k_nearest_mean_across_chunks():
    rng = np.random.default_rng(6)
    db, pos = rng.normal(size=(200, 4)).astype(np.float32), rng.normal(size=(200, 3, 3)).astype(np.float32)
    q, truth = rng.normal(size=(50, 4)).astype(np.float32), rng.normal(size=(50, 3, 3)).astype(np.float32)
    got = lookup_errors(db, pos, q, truth, (1, 5), chunk=7)
    order = np.argsort(((q[:, None].astype(np.float64) - db[None]) ** 2).sum(axis=2), axis=1)
    for i, k in enumerate((1, 5)):
        want = np.linalg.norm(pos[order[:, :k]].mean(axis=1) - truth, axis=2)
        np.testing.assert_allclose(got[i], want, rtol=1e-5, atol=1e-5)


def test_a_take_in_its_own_database_is_found_exactly(takes):
    model, data = takes
    report = oracle_lookups(model, data, data)
    for name in KNOWLEDGE:
        assert report[name]["mpjpe_cm"] == pytest.approx(0.0, abs=1e-3), name
    assert report["legs"]["choice"]["legs"] is None  # known: nothing looked up
    assert report["legs"]["choice"]["arms"]["k"] >= 1 and report["right_shin"]["choice"]["legs"] is not None


def test_a_held_out_take_has_an_error_and_known_joints_none(takes):
    model, data = takes
    report = oracle_lookups(model, data[:1], data[1:])  # the run looked up among the walk's frames
    assert report["body"]["mpjpe_cm"] > 1.0
    assert report["legs"]["by_group"]["legs"] == 0.0  # known: output as they are
    assert report["right_shin"]["by_group"]["legs"] > 0.0  # only two of the leg joints known
    hips = model.joint_index("hips")
    body = [j for j in np.concatenate(list(model.joint_groups().values())) if j != hips]
    rel = heading_free_positions(data[1], np.array(body), hips)
    assert rel.shape == (len(data[1].y), len(body), 3) and np.all(np.isfinite(rel))


def test_the_benchmark_script_reports_every_oracle(small_model, fixtures, project_root, tmp_path):
    import json
    import subprocess
    import sys

    model_path = tmp_path / "m.gcm"
    small_model[0].save(str(model_path))
    walk = resolve_bvh("sample:walk")
    out = subprocess.run(
        [sys.executable, str(project_root / "benchmarks" / "oracle_lookups.py"), "--model", str(model_path), "--bvh", str(fixtures / "bandai_run.bvh"),
         "--train-dir", str(fixtures), "--train-dir", str(Path(walk).parent), "--json"],
        capture_output=True, text=True, check=True, timeout=300,
    )
    report = json.loads(out.stdout)
    assert set(report["oracles"]) == set(KNOWLEDGE) and report["frames"] > 0
    assert report["oracles"]["body"]["mpjpe_cm"] == pytest.approx(0.0, abs=1e-3)  # the run is in its own database


def test_a_wider_search_gives_the_same_blend_as_its_own():
    """The baselines' grid reuses one 16-nearest search for every K."""
    from gaitcast.models.evaluation.scoring import TakeData, WindowIndex, knn_features

    rng = np.random.default_rng(3)
    take = lambda n: TakeData("t", "l", rng.normal(size=(n, 9)), np.zeros(n), rng.normal(size=(n, 12)), None, None, None, None, np.zeros(n))  # noqa: E731
    index = WindowIndex([take(400)], 4, np.ones(9))
    y = rng.normal(size=(50, 9))
    wide = index.nearest(y, 16)
    for k in (4, 8, 16):
        np.testing.assert_allclose(knn_features(index, y, k, 8, wide), knn_features(index, y, k, 8))
