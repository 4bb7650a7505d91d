"""How reproducible the truth phase labels are that ``phase_agreement`` scores against.

    python benchmarks/phase_label_noise.py [--model default] [--data ../shared/data] [--change 0.2] [--json]

Each of the model's own validation takes (its provenance; found by name and hash
under ``--data``) is segmented as evaluation does (the model's segmentation
settings), then again with the contact thresholds (heel and toe heights, then
their speeds) ``--change`` higher and lower; reported per variant: the share of
the frames with a gait phase whose label is the same (``exact``), the same within
a frame (``within_a_frame``, as ``phase_agreement_1f``), and ``exact`` on forward
walking alone. The thresholds were set by eye (``ContactThresholds``), so these
are what an estimator's phase agreement cannot be told apart from.

Not a test: the numbers go into the README's "How good" and the closing note of
the estimator issue.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import replace

from gaitcast.models.evaluation.scoring import find_training_files, phase_labels
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.learning.training import TrainConfig, take_signals
from gaitcast.models.motion import canonical
from gaitcast.models.motion.retarget import load_take
from gaitcast.models.motion.samples import resolve_model
from gaitcast.models.sensor.virtual_imu import NoiseModel


def labels(path: str, config: TrainConfig) -> list[str | None]:
    """Per 30 Hz frame the take's ``behaviour/phase`` (None outside a gait phase), as evaluation labels it."""
    motion = load_take(path).motion
    sig = take_signals(motion, canonical.joint_map(motion.skeleton), config, NoiseModel.level("low", misalign_deg=0.0, seed=0, sensor="ideal"))
    return phase_labels(sig.segmentation)


def agreement(reference: list[str | None], other: list[str | None]) -> dict[str, float]:
    """``exact``, ``within_a_frame`` and ``walking_exact`` of ``other`` against ``reference``, and the frames counted."""
    n = exact = near = walking = walking_exact = 0
    for t in range(min(len(reference), len(other))):
        a = reference[t]
        if a is None:
            continue
        n += 1
        exact += a == other[t]
        near += a in other[max(t - 1, 0) : t + 2]
        if a.startswith("walk/"):
            walking += 1
            walking_exact += a == other[t]
    return {"frames": n, "exact": exact, "within_a_frame": near, "walking_frames": walking, "walking_exact": walking_exact}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="default")
    p.add_argument("--data", default=os.environ.get("GAITCAST_DATA", "../shared/data"))
    p.add_argument("--change", type=float, default=0.2, help="the thresholds' change, a fraction (default 0.2)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    model = HierarchicalModel.load(resolve_model(args.model))
    paths = find_training_files(model, [args.data], which="validation_files")
    base = TrainConfig.of_model(model)
    c = base.segmentation.contacts
    variants = {}
    for sign, word in ((1, "higher"), (-1, "lower")):
        f = 1.0 + sign * args.change
        variants[f"heights {word}"] = replace(c, heel_height=c.heel_height * f, toe_height=c.toe_height * f)
        variants[f"speeds {word}"] = replace(c, heel_speed=c.heel_speed * f, toe_speed=c.toe_speed * f)
    reference = {path: labels(path, base) for path in paths}
    report = {"model": args.model, "takes": len(paths), "change": args.change, "variants": {}}
    for name, contacts in variants.items():
        config = replace(base, segmentation=replace(base.segmentation, contacts=contacts))
        total: dict[str, int] = {}
        for path in paths:
            for key, value in agreement(reference[path], labels(path, config)).items():
                total[key] = total.get(key, 0) + value
        report["variants"][name] = {
            "frames": total["frames"], "exact": round(total["exact"] / total["frames"], 3), "within_a_frame": round(total["within_a_frame"] / total["frames"], 3),
            "walking_frames": total["walking_frames"], "walking_exact": round(total["walking_exact"] / max(total["walking_frames"], 1), 3),
        }
    if args.json:
        json.dump(report, sys.stdout)
        sys.stdout.write("\n")
        return
    print(f"{report['takes']} validation takes of {args.model}; contact thresholds {args.change:+.0%} / {-args.change:+.0%}")
    for name, v in report["variants"].items():
        print(f"  {name:16s} exact {v['exact']:.3f}, within a frame {v['within_a_frame']:.3f}, forward walking exact {v['walking_exact']:.3f} ({v['walking_frames']} frames)")


if __name__ == "__main__":
    main()
