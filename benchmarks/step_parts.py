"""Benchmark: where the HMM step's time goes on the bundled default, part by part and by how far the belief spreads.

    python benchmarks/step_parts.py [--frames 600] [--repeats 3] [--json]

Steps the bundled default's HMM (the sparse forward pass, the runtime's default
settings) through the frames ``gaitcast bench`` times (the bundled walk, repeated
to ``--frames``), ``--repeats`` times from a reset, and times each step and, inside it, each part: the
prediction (``predict_sparse``), the update (``update_sparse``), the summary
(``summarise_sparse``), the interpolation of the K candidates with the
regression, the blending, the root motion and the forward kinematics; "other"
is the step less these (Python between them, the confidence, the pose). Each
part is timed by a wrapper around it (a few tenths of a microsecond each), so
the step's own figures here are a little above ``gaitcast bench``'s.

Reported, in microseconds: each part's p50 and p99 over all steps and its mean
over the slowest 1 % of steps; the step's time by the interior states its
prediction listed (where the belief spreads over many segments the cost
follows); and the step's p99 without the first two steps after each reset
(their prediction starts from the uniform belief over every state, which no
later step sees), beside the p99 of all steps, which ``gaitcast bench`` reports.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.motion.samples import resolve_model
from gaitcast.models.runtime import kernels
from gaitcast.models.runtime.cmd_bench import walk_features
from gaitcast.models.runtime.reconstructor import Reconstructor, RuntimeConfig

KERNELS = ("predict_sparse", "update_sparse", "summarise_sparse")
METHODS = ("_interpolate", "_blend", "_root_motion", "_forward_kinematics")
BINS = (0, 300, 1000, 2500, 8000, 10**9)
"""Edges of the bins of interior states listed by a step's prediction."""


def timed(function, spent: dict, label: str):
    """``function`` with its seconds added to ``spent[label]`` at each call."""

    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        result = function(*args, **kwargs)
        spent[label] = spent.get(label, 0.0) + time.perf_counter() - start
        return result

    return wrapper


def measure(frames: int, repeats: int) -> dict:
    """Per-step times (us) of the step and its parts, and the interior states listed."""
    walk = walk_features(frames)
    rec = Reconstructor(HierarchicalModel.load(resolve_model("default")), RuntimeConfig(estimator="hmm", forward="sparse"))
    rec.warm_up()
    spent: dict = {}
    originals = {name: getattr(kernels, name) for name in KERNELS}
    try:
        for name in KERNELS:
            setattr(kernels, name, timed(originals[name], spent, name))
        for name in METHODS:
            setattr(rec, name, timed(getattr(rec, name), spent, name))
        parts = KERNELS + METHODS
        times = np.empty((repeats * len(walk), len(parts) + 1))
        listed = np.empty(repeats * len(walk), dtype=np.int64)
        first = np.zeros(repeats * len(walk), dtype=bool)
        n = 0
        for _ in range(repeats):
            rec.reset()
            for t in range(len(walk)):
                spent.clear()
                start = time.perf_counter()
                rec.step(walk[t])
                times[n, 0] = time.perf_counter() - start
                times[n, 1:] = [spent.get(p, 0.0) for p in parts]
                listed[n] = rec._counts[kernels.N_TOUCHED]
                first[n] = t < 2
                n += 1
    finally:
        for name, function in originals.items():
            setattr(kernels, name, function)
    times *= 1e6
    step = times[:, 0]
    slowest = step >= np.percentile(step, 99)
    report = {"steps": int(len(step)), "p50_us": round(float(np.percentile(step, 50)), 1), "p99_us": round(float(np.percentile(step, 99)), 1),
              "p99_us_without_first_two": round(float(np.percentile(step[~first], 99)), 1), "parts": {}, "by_listed": []}
    other = step - times[:, 1:].sum(axis=1)
    for name, column in zip(parts + ("other",), [times[:, i] for i in range(1, len(parts) + 1)] + [other]):
        report["parts"][name.strip("_")] = {"p50_us": round(float(np.percentile(column, 50)), 1), "p99_us": round(float(np.percentile(column, 99)), 1),
                                            "slowest_1pct_mean_us": round(float(column[slowest].mean()), 1)}
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        inside = (listed >= lo) & (listed < hi)
        if inside.any():
            report["by_listed"].append({"listed": [lo, hi], "steps": int(inside.sum()), "p50_us": round(float(np.median(step[inside])), 1),
                                        "first_two_after_reset": int((inside & first).sum())})
    return report


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=600, help="frames a run steps through (default 600, as gaitcast bench)")
    p.add_argument("--repeats", type=int, default=3, help="runs from a reset (default 3)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args()
    report = measure(args.frames, args.repeats)
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{report['steps']} steps: p50 {report['p50_us']} us, p99 {report['p99_us']} (without the first two after each reset: {report['p99_us_without_first_two']})")
    print(f"{'part':20s} {'p50':>8s} {'p99':>8s} {'slowest 1 %':>12s}")
    for name, row in report["parts"].items():
        print(f"{name:20s} {row['p50_us']:8.1f} {row['p99_us']:8.1f} {row['slowest_1pct_mean_us']:12.1f}")
    print("interior states listed   steps   step p50 us   (of them first two after a reset)")
    for row in report["by_listed"]:
        lo, hi = row["listed"]
        print(f"{lo:>7d} to {hi if hi < 10**9 else 'all':>7}   {row['steps']:5d}   {row['p50_us']:11.1f}   {row['first_two_after_reset']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
