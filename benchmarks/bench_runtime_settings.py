"""Benchmark: the cost of runtime settings, timed side by side in one process.

    python benchmarks/bench_runtime_settings.py [--copies 10] [--frames 300] [--rounds 2] [--json]

`gaitcast bench` times one configuration; on a virtual machine whose speed varies
from day to day its figures cannot say whether a settings change cost anything.
This times the defaults of before take continuity (2026-12-15: the next-phase
mass spread over every take) and the current ones, alternately, ``rounds``
times each, on the default model tiled ``copies`` times (10: 1.1 million
training frames), over a real walk's IMU features, one step at a time after a
warm-up; p50 and p99 per round, microseconds.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.learning.training import TrainConfig, prepare_take
from gaitcast.models.motion.samples import resolve_bvh, resolve_model
from gaitcast.models.runtime.reconstructor import Reconstructor, RuntimeConfig

SETTINGS = {
    # The HMM's settings: on a model with a learned estimator "auto" would run that one.
    "before take continuity (take_continuity = 0)": RuntimeConfig(estimator="hmm", take_continuity=0.0),
    "current defaults": RuntimeConfig(estimator="hmm"),
}


def time_steps(model: HierarchicalModel, config: RuntimeConfig, features: np.ndarray, skip: int = 30) -> dict:
    """p50 and p99 of one step (microseconds) over ``features`` (F, D), the first ``skip`` left out."""
    rec = Reconstructor(model, config)
    rec.warm_up()
    took = np.empty(len(features))
    for i, y in enumerate(features):
        t0 = time.perf_counter()
        rec.step(y)
        took[i] = time.perf_counter() - t0
    took = took[skip:] * 1e6
    return {"p50_us": round(float(np.percentile(took, 50)), 1), "p99_us": round(float(np.percentile(took, 99)), 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--copies", type=int, default=10, help="tile the default model this many times")
    ap.add_argument("--frames", type=int, default=300, help="frames timed per round")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    model = HierarchicalModel.load(resolve_model("default"))
    if args.copies > 1:
        model = model.tiled(args.copies)
    walk = prepare_take(resolve_bvh("sample:walk"), 0, TrainConfig())
    features = np.resize(walk.y, (args.frames, walk.y.shape[1]))  # the walk repeated if it is shorter
    results = []
    for r in range(args.rounds):
        for name, config in SETTINGS.items():
            results.append({"round": r + 1, "setting": name, **time_steps(model, config, features)})
            if not args.json:
                row = results[-1]
                print(f"round {row['round']}  {name:55s} p50 {row['p50_us']:9.1f} us  p99 {row['p99_us']:9.1f} us", flush=True)
    if args.json:
        print(json.dumps({"states": model.num_states, "frames_timed": args.frames, "results": results}))


if __name__ == "__main__":
    main()
