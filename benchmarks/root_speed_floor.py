"""How much of ``root_speed_error`` a steady speed estimate cannot remove.

    python benchmarks/root_speed_floor.py [--model default] [--every 3] [--json] BVH...

``root_speed_error`` compares the hips' horizontal speed frame by frame, and the
hips speed up and slow down within every stride. This scores, on the same takes
and the same way (:func:`gaitcast.models.evaluation.scoring.score`'s speed), the
learned estimator of ``--model`` (the ``estimator`` the model runs by default) beside
a constant at each take's own true mean speed (an oracle no estimator has), and
gives the estimator's bias of each take's mean speed. Every ``--every``-th of the
given takes is scored, synthesised as evaluation synthesises them.

On 2026-12-25 for the default on every third of Bandai's 175 forward walks
(``$(ls ../shared/data/bandai-namco-2/bvh/dataset-2_walk_*.bvh)``): the estimator
0.170 m/s, the constant 0.199, the estimator's take means off by 0.093.

Not a test: the numbers go into the README's "How good".
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from gaitcast.models.evaluation.scoring import EvalConfig, prepare_takes, run_model
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.motion.samples import resolve_model
from gaitcast.models.runtime.reconstructor import Reconstructor
from gaitcast.models.sensor.features import FRAME_RATE


def horizontal_speed(root: np.ndarray) -> np.ndarray:
    """(F, 3) positions, metres -> (F - 1,) horizontal speed, m/s."""
    return np.linalg.norm(np.diff(root[:, [0, 2]], axis=0), axis=1) * FRAME_RATE


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bvh", nargs="+")
    p.add_argument("--model", default="default")
    p.add_argument("--every", type=int, default=3, help="score every N-th take (default 3)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    model = HierarchicalModel.load(resolve_model(args.model))
    config = EvalConfig(baselines=False)
    takes = prepare_takes(model, sorted(args.bvh)[:: args.every], config, "synthesising", 10_000, config.noise, config.misalign, config.sensor, True)
    rec = Reconstructor(model)
    hips = model.joint_index("hips")
    estimator = constant = bias = 0.0
    frames = 0
    for take in takes:
        truth, predicted = horizontal_speed(take.truth_pos[:, hips]), horizontal_speed(run_model(rec, take).root)
        estimator += float(np.abs(predicted - truth).sum())
        constant += float(np.abs(truth.mean() - truth).sum())
        bias += abs(float(predicted.mean() - truth.mean())) * len(truth)
        frames += len(truth)
    report = {"model": args.model, "takes": len(takes), "frames": frames, "estimator": rec.estimator,
              "root_speed_error": round(estimator / frames, 3), "constant_at_true_mean": round(constant / frames, 3),
              "take_mean_bias": round(bias / frames, 3)}
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{report['takes']} takes, {frames} frames: {rec.estimator} {report['root_speed_error']} m/s; a constant at each take's "
              f"true mean speed {report['constant_at_true_mean']}; the {rec.estimator} estimate's take means off by {report['take_mean_bias']}")


if __name__ == "__main__":
    main()
