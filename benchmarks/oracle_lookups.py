"""Oracle lookups beside `gaitcast evaluate`: how close a lookup into the model's
training takes comes when it knows part of the true motion exactly.

    python benchmarks/oracle_lookups.py --model default --bvh <takes> [--label REGEX] [--train-dir DIR] [--json]

Run on the same takes as `gaitcast evaluate` and read its figures beside the
method's `mpjpe_cm` (the oracle knows the heading too; see gaitcast.models.evaluation.oracle).
`right_shin` knows the exact 3D path of the right knee and ankle relative to the
hips over the last half second, `legs` that of both legs: references for what a
lookup gets from far more than one shin sensor measures, not bounds. About 6
minutes for the default model on its 79 validation takes, 10 for protocol (b).
"""

from __future__ import annotations

import argparse
import json
import os

from gaitcast.models.evaluation import scoring as ev
from gaitcast.models.evaluation.oracle import KNOWLEDGE, oracle_lookups
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.motion.samples import resolve_model


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="default")
    p.add_argument("--bvh", nargs="+", required=True, help="the evaluated takes")
    p.add_argument("--label", default=ev.DEFAULT_LABEL)
    p.add_argument("--train-dir", action="append", default=[], help="where the model's training takes are (default: the evaluated files' directories)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    model = HierarchicalModel.load(resolve_model(args.model))
    dirs = args.train_dir or sorted({os.path.dirname(os.path.abspath(f)) for f in args.bvh})
    show = not args.json
    config = ev.EvalConfig(label=args.label)  # only the true motion is used: no sensor noise
    train = ev.prepare_takes(model, ev.find_training_files(model, dirs, "train_files"), config, "database", 0, "none", 0.0, "ideal", show)
    takes = ev.prepare_takes(model, args.bvh, config, "evaluated takes", 0, "none", 0.0, "ideal", show)
    report = {"model": args.model, "frames": sum(len(t.y) for t in takes), "database_frames": sum(len(t.y) for t in train), "oracles": oracle_lookups(model, train, takes)}
    if args.json:
        print(json.dumps(report, indent=1))
        return
    print(f"{report['frames']} frames evaluated, {report['database_frames']} training frames; mpjpe_cm by joint group")
    print(f"{'knows':<12}{'mpjpe_cm':>9}{'legs':>7}{'spine':>7}{'arms':>7}{'hands':>7}")
    for name in KNOWLEDGE:
        b = report["oracles"][name]
        print(f"{name:<12}{b['mpjpe_cm']:>9.2f}" + "".join(f"{b['by_group'][g]:>7.2f}" for g in ("legs", "spine_head", "arms", "hands")))


if __name__ == "__main__":
    main()
