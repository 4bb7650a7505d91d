"""Benchmark: where the HMM step's time goes on the bundled default, part by part and by how far the belief spreads.

    python benchmarks/step_parts.py [--frames 600] [--repeats 3] [--json]

Steps the bundled default's HMM (the sparse forward pass, the runtime's default
settings) through the frames ``gaitcast bench`` times (the bundled walk, repeated
to ``--frames``), ``--repeats`` times from a reset, and times each step and, inside it, each part: the
prediction (``predict_sparse``), the update (``update_sparse``), the summary
(``summarise_sparse``), the interpolation of the K candidates with the
regression, the blending, the root motion and the forward kinematics; "other"
is the step less these (Python between them, the confidence, the pose). Each
part is timed by a wrapper around it (a few tenths of a microsecond each).

Reported, in microseconds: the step's p50 and p99 over all steps (what
``gaitcast bench`` reports) and over the settled steps, all but the first
``SETTLE`` (``gaitcast.models.runtime.cmd_bench``) after each reset (the first predicts from the uniform belief
over every state, and the next few from a belief still spread over thousands of
them: 51,729, 23,159, 9,822, 6,152, 4,595 and 3,296 interior states listed in
the first six steps of the bundled walk; a daemon meets this on starting and
after a forget only); each part's p50 and p99 over the settled steps and its
mean over their slowest 1 %; and the settled steps' time by the interior states
their prediction listed (where the belief spreads over many segments the cost
follows), with the interior states active before them (few, where the listed
ones come from the starts that caught mass at a phase boundary). ``gaitcast bench`` times the dense step in alternating blocks of
frames beside the sparse one, this benchmark the sparse one alone, so their
figures in one hour differ by more than the wrappers.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np

from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.motion.samples import resolve_model
from gaitcast.models.runtime import kernels
from gaitcast.models.runtime.cmd_bench import SETTLE, walk_features
from gaitcast.models.runtime.reconstructor import Reconstructor, RuntimeConfig

KERNELS = ("predict_sparse", "update_sparse", "summarise_sparse")
METHODS = ("_interpolate", "_blend", "_root_motion", "_forward_kinematics")
BINS = (0, 300, 1000, 2500, 8000, 10**9)
"""Edges of the bins of interior states listed by a step's prediction."""


def timed(function: Callable, spent: dict, label: str) -> Callable:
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
        before = np.empty(repeats * len(walk), dtype=np.int64)  # interior states active before the step
        settled = np.zeros(repeats * len(walk), dtype=bool)
        n = 0
        for _ in range(repeats):
            rec.reset()
            for t in range(len(walk)):
                spent.clear()
                before[n] = rec._counts[kernels.N_ACTIVE]
                start = time.perf_counter()
                rec.step(walk[t])
                times[n, 0] = time.perf_counter() - start
                times[n, 1:] = [spent.get(p, 0.0) for p in parts]
                listed[n] = rec._counts[kernels.N_TOUCHED]
                settled[n] = t >= SETTLE
                n += 1
    finally:
        for name, function in originals.items():
            setattr(kernels, name, function)
    times *= 1e6
    step = times[:, 0]

    def percentile(x: np.ndarray, q: float) -> float:
        return round(float(np.percentile(x, q)), 1)

    calm = times[settled]
    slowest = calm[:, 0] >= np.percentile(calm[:, 0], 99)
    report = {"steps": int(len(step)), "p50_us": percentile(step, 50), "p99_us": percentile(step, 99), "settle": SETTLE,
              "settled_steps": int(settled.sum()), "settled_p50_us": percentile(calm[:, 0], 50), "settled_p99_us": percentile(calm[:, 0], 99),
              "parts": {}, "by_listed": []}
    other = calm[:, 0] - calm[:, 1:].sum(axis=1)
    for name, column in zip(parts + ("other",), [calm[:, i] for i in range(1, len(parts) + 1)] + [other]):
        report["parts"][name.strip("_")] = {"p50_us": percentile(column, 50), "p99_us": percentile(column, 99), "slowest_1pct_mean_us": round(float(column[slowest].mean()), 1)}
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        inside = (listed[settled] >= lo) & (listed[settled] < hi)
        if inside.any():
            report["by_listed"].append({"listed": [lo, hi], "steps": int(inside.sum()), "p50_us": percentile(calm[inside, 0], 50),
                                        "active_before_p50": int(np.median(before[settled][inside]))})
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
    print(f"{report['steps']} steps: p50 {report['p50_us']} us, p99 {report['p99_us']}; "
          f"{report['settled_steps']} settled (all but the first {report['settle']} after each reset): p50 {report['settled_p50_us']}, p99 {report['settled_p99_us']}")
    print(f"settled steps: {'part':20s} {'p50':>8s} {'p99':>8s} {'slowest 1 %':>12s}")
    for name, row in report["parts"].items():
        print(f"               {name:20s} {row['p50_us']:8.1f} {row['p99_us']:8.1f} {row['slowest_1pct_mean_us']:12.1f}")
    print("settled steps by the interior states listed: states, steps, step p50 us, interior states active before them (median)")
    for row in report["by_listed"]:
        lo, hi = row["listed"]
        print(f"  {lo:>7d} {'to ' + str(hi) if hi < 10**9 else 'and more':>11}   {row['steps']:5d}   {row['p50_us']:8.1f}   {row['active_before_p50']:6d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
