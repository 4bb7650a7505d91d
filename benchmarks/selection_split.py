"""Choose a training setting on people, not takes, and not on the reported folds.

    python benchmarks/selection_split.py [--data DIR] [--motion-cutoff HZ] [--variants JSON]

The CMU corpus is split by person exactly as ``gaitcast evaluate --cross-validate
subjects --folds 5`` splits it; a model (HMM and learned estimator) is trained on
the people of folds 3-4 and scored on fold 5's, with the learned estimator trained
once per variant (``--variants``: a JSON list of ``NetworkConfig`` overrides, e.g.
``'[{}, {"steps": 4000}]'``; the HMM is trained once). Folds 1-2, the ones the
README reports, are never touched. One JSON line per variant: the learned
estimator's metrics overall and by behaviour, and the HMM's MPJPE. On this
2-core machine about 5 minutes to prepare the takes and train the HMM, then 3 to
4 minutes a network (a variant of the default's three members: three networks).
The spread from the random start alone is large: on 2026-12-25 single networks of
seeds 0, 1 and 2 scored 7.63, 7.38 and 7.24 cm, so compare variants over seeds
(``{"members": 1, "seed": 1}``) before believing a few tenths.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

from gaitcast.models.evaluation.cross_validation import group_of, make_folds
from gaitcast.models.evaluation.scoring import EvalConfig, evaluate, merge
from gaitcast.models.learning.network_training import NetworkConfig, train_network
from gaitcast.models.learning.training import TrainConfig, fit, order_paths, prepare_takes
from gaitcast.models.motion.corpora import behaviour_of
from gaitcast.models.motion.samples import expand_bvh

METRICS = ("frames", "mpjpe_cm", "jitter", "jitter_truth", "root_speed_error", "phase_agreement", "phase_agreement_1f", "confidence")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=os.environ.get("GAITCAST_DATA", "../shared/data"))
    p.add_argument("--motion-cutoff", type=float, default=TrainConfig.motion_cutoff_hz, metavar="HZ")
    p.add_argument("--variants", default="[{}]", help="JSON list of NetworkConfig overrides (default: the default network)")
    args = p.parse_args()
    variants = json.loads(args.variants)
    paths = order_paths(expand_bvh([os.path.join(args.data, "cmu-locomotion")]))
    members: dict[str, list[str]] = {}
    for path in paths:
        members.setdefault(group_of(path, "subjects"), []).append(path)
    folds = make_folds(members, 5)
    train_people, scored_people = set(folds[2] + folds[3]), set(folds[4])
    scored = [p for p in paths if group_of(p, "subjects") in scored_people]
    config = replace(TrainConfig(), motion_cutoff_hz=args.motion_cutoff)
    prepared = prepare_takes([p for p in paths if group_of(p, "subjects") in train_people], config, show_progress=False)
    model, _ = fit(prepared, config)
    held = {e["file"] for e in model.meta["provenance"]["validation_files"]}
    training = [t for t in prepared if os.path.basename(t.path) not in held]
    validation = [t for t in prepared if os.path.basename(t.path) in held]
    cache: dict = {}
    for overrides in variants:
        started = time.perf_counter()
        arrays, summary = train_network(training, model, NetworkConfig(**overrides), show_progress=False, calibration=validation)
        model.arrays.update(arrays)
        model.meta["learned_estimator"] = summary
        report = evaluate(model, scored, EvalConfig(baselines=False), keep_parts=True, cache=cache)
        by: dict[str, list] = {}
        for path, sums in report["parts"].items():
            by.setdefault(behaviour_of(path) or "other", []).append(sums)
        print(json.dumps({
            "variant": overrides, "motion_cutoff_hz": args.motion_cutoff, "scored_people": len(scored_people), "seconds": round(time.perf_counter() - started),
            **{k: report["overall"].get(k) for k in METRICS},
            "hmm_mpjpe_cm": report["variants"].get("hmm", {}).get("overall", {}).get("mpjpe_cm"),
            "by_behaviour": {b: {k: merge(v).get(k) for k in METRICS} for b, v in sorted(by.items())},
        }), flush=True)


if __name__ == "__main__":
    main()
