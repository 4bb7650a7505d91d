"""Oracle lookups: how close a lookup into the training takes comes when it
knows part of the true motion exactly. A reference for the evaluation's numbers.

The hierarchical model and both window baselines build every output pose from
training poses (interpolated, and regressed a little towards the input). An
oracle that *knows* some joints' true positions over the recent past, finds the
K training frames whose motion of those joints is nearest, and averages their
poses shows what that knowledge is worth to such a lookup. It is a reference,
not a bound: a lookup weighted otherwise, a regression away from the training
poses, a longer past, or what the sensor measures that joint positions do not
(the shin's twist about its own axis, impact accelerations) can do better on
some joints.

Knowledge (``KNOWLEDGE``):

- ``body``: every joint's position now. Here the lookup's own error is reported
  for every joint: the database's coverage, how close its poses come to the
  evaluated ones at all;
- ``legs``: both legs' joint positions over the window;
- ``right_shin``: the right knee and ankle positions over the window (the two
  ends of the segment the sensor is strapped to, relative to the hips).

For ``legs`` and ``right_shin`` the known joints count with no error (the oracle
outputs them as they are) and every other joint group with the lookup's error.
The joints are the evaluation's (the hips' subtree, the hips left out), the
positions relative to the hips in each frame's true heading frame: the
evaluation's ``mpjpe_heading_cm``, which for an oracle that also knows the
heading is its ``mpjpe_cm`` too. Each joint group gets the best window and K of
a grid, chosen on the evaluated takes themselves.
"""

from __future__ import annotations

import numpy as np

from gaitcast.models import quat
from gaitcast.models.evaluation.scoring import TakeData, nearest_rows
from gaitcast.models.learning.hmm import HierarchicalModel

KNOWLEDGE = ("body", "legs", "right_shin")
WINDOWS = ((0,), (0, 3, 6), (0, 2, 4, 6, 8, 10, 12, 14))
"""Frame lags (30 Hz) of the known joints' positions: now; 0.2 s; 0.47 s (past only, as the runtime sees)."""
K_GRID = (1, 4, 8, 16, 32, 64, 128, 256)


def heading_free_positions(take: TakeData, body: np.ndarray, hips: int) -> np.ndarray:
    """The take's joint positions relative to the hips in each frame's heading
    frame, (F, len(body), 3) metres, float32."""
    rel = take.truth_pos[:, body] - take.truth_pos[:, hips : hips + 1]
    return quat.turn_about_up(rel, -take.heading).astype(np.float32)


def trajectory_keys(rel: np.ndarray, columns: list[int], lags: tuple[int, ...]) -> np.ndarray:
    """The known joints' positions at each lag, flattened.

    Parameters
    ----------
    rel : ndarray, shape (F, Jb, 3)
        One take's positions (:func:`heading_free_positions`).
    columns : list of int
        The known joints (columns of ``rel``).
    lags : tuple of int
        Frames back; frames before the first repeat it.

    Returns
    -------
    ndarray, shape (F, len(lags) * len(columns) * 3)
    """
    n, m = len(rel), max(lags)
    flat = rel[:, columns].reshape(n, -1)
    padded = np.concatenate((np.repeat(flat[:1], m, axis=0), flat))
    return np.concatenate([padded[m - lag : m - lag + n] for lag in lags], axis=1)


def lookup_errors(database: np.ndarray, db_pos: np.ndarray, queries: np.ndarray, truth: np.ndarray, ks: tuple[int, ...], chunk: int = 1024) -> np.ndarray:
    """Errors of the mean position of the ``k`` nearest database rows, for each ``k`` of ``ks``.

    Parameters
    ----------
    database : ndarray, shape (N, E), float32
    db_pos : ndarray, shape (N, Jb, 3), float32
        Keys and positions of the training frames.
    queries : ndarray, shape (Q, E), float32
    truth : ndarray, shape (Q, Jb, 3), float32
    ks : tuple of int
        Each at most N.

    Returns
    -------
    ndarray, shape (len(ks), Q, Jb)
        Metres.
    """
    norms = np.sum(database.astype(np.float64) ** 2, axis=1).astype(np.float32)
    out = np.empty((len(ks), len(queries), truth.shape[1]), dtype=np.float32)
    for a in range(0, len(queries), chunk):
        idx, _ = nearest_rows(database, norms, queries[a : a + chunk], max(ks))
        running = np.cumsum(db_pos[idx], axis=1, dtype=np.float64)  # (c, max k, Jb, 3)
        for i, k in enumerate(ks):
            out[i, a : a + len(idx)] = np.linalg.norm(running[:, k - 1] / k - truth[a : a + chunk], axis=2)
    return out


def oracle_lookups(model: HierarchicalModel, train: list[TakeData], takes: list[TakeData]) -> dict:
    """Each oracle of :data:`KNOWLEDGE` on ``takes`` with ``train`` as its database.

    Parameters
    ----------
    model : HierarchicalModel
        For the joint groups.
    train, takes : list of TakeData
        The database (the model's training takes) and the evaluated takes.

    Returns
    -------
    dict
        ``{knowledge: {"mpjpe_cm", "by_group": {group: cm}, "choice": {group:
        {"lags", "k"}, or None for a group the oracle knows}}}``.
    """
    groups = model.joint_groups()
    hips = model.joint_index("hips")
    joints = np.concatenate(list(groups.values()))
    body = joints[joints != hips]
    col = {int(j): i for i, j in enumerate(body)}
    group_cols = {g: [col[int(j)] for j in idx if int(j) in col] for g, idx in groups.items()}
    known = {
        "body": list(range(len(body))),
        "legs": group_cols["legs"],
        "right_shin": [col[model.joint_index(name)] for name in ("right_lower_leg", "right_foot")],
    }
    train_pos = [heading_free_positions(t, body, hips) for t in train]
    eval_pos = [heading_free_positions(t, body, hips) for t in takes]
    db_pos, truth = np.concatenate(train_pos), np.concatenate(eval_pos)
    ks = tuple(k for k in K_GRID if k <= len(db_pos))
    report = {}
    for name in KNOWLEDGE:
        exact = set(known[name]) if name != "body" else set()
        best: dict[str, tuple[float, dict | None]] = {}  # group -> (mean error, metres; its window and K)
        for lags in WINDOWS[:1] if name == "body" else WINDOWS:
            database = np.concatenate([trajectory_keys(p, known[name], lags) for p in train_pos])
            queries = np.concatenate([trajectory_keys(p, known[name], lags) for p in eval_pos])
            err = lookup_errors(database, db_pos, queries, truth, ks)  # (len(ks), F, Jb)
            err[:, :, sorted(exact)] = 0.0
            for g, c in group_cols.items():
                per_k = err[:, :, c].mean(axis=(1, 2))
                i = int(np.argmin(per_k))
                if g not in best or per_k[i] < best[g][0]:
                    best[g] = (float(per_k[i]), None if exact >= set(c) else {"lags": list(lags), "k": ks[i]})
        total = sum(best[g][0] * len(c) for g, c in group_cols.items()) / len(body)
        report[name] = {
            "mpjpe_cm": round(100 * total, 3),
            "by_group": {g: round(100 * best[g][0], 3) for g in group_cols},
            "choice": {g: best[g][1] for g in group_cols},
        }
    return report
