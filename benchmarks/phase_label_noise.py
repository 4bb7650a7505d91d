"""How reproducible the truth phase labels are that ``phase_agreement`` scores against.

    python benchmarks/phase_label_noise.py [--model default] [--data ../shared/data] [--change 0.2] [--json]

Each of the model's own validation takes (its provenance; found by name and hash
under ``--data``) is segmented as evaluation does (the model's segmentation
settings), then again with the contact thresholds (heel and toe heights, then
their speeds) ``--change`` higher and lower; reported per variant, scored as an
estimator's phases are (:func:`gaitcast.models.evaluation.scoring.phase_sums`,
the first segmentation as the truth): the share of the frames with a gait phase
whose label is the same (``exact``), the same as one within a frame
(``within_a_frame``, ``phase_agreement_1f``), and ``exact`` on forward walking alone. The thresholds were set by eye (``ContactThresholds``), so these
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

from gaitcast.errors import DataError
from gaitcast.models.evaluation.scoring import find_training_files, phase_labels, phase_sums
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.learning.segmentation import SegmentationConfig, segment_motion
from gaitcast.models.learning.training import TrainConfig
from gaitcast.models.motion import canonical
from gaitcast.models.motion.retarget import load_take
from gaitcast.models.motion.samples import resolve_model


def labels(path: str, config: SegmentationConfig) -> list[str | None]:
    """Per 30 Hz frame the take's ``behaviour/phase`` (None outside a gait phase), as evaluation labels it."""
    motion = load_take(path).motion
    return phase_labels(segment_motion(motion, canonical.joint_map(motion.skeleton), config))


def agreement(truth: list[str | None], other: list[str | None]) -> dict[str, int]:
    """Frames agreeing (``exact``, ``within_a_frame``, ``walking_exact``) and counted (``frames``, ``walking_frames``)."""
    both = phase_sums(truth, other)
    walking = phase_sums([a if a is not None and a.startswith("walk/") else None for a in truth], other)
    return {"exact": both["phase_agreement"][0], "within_a_frame": both["phase_agreement_1f"][0], "frames": both["phase_agreement"][1],
            "walking_exact": walking["phase_agreement"][0], "walking_frames": walking["phase_agreement"][1]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="default")
    p.add_argument("--data", default=os.environ.get("GAITCAST_DATA", "../shared/data"))
    p.add_argument("--change", type=float, default=0.2, help="the thresholds' change, a fraction (default 0.2)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    model = HierarchicalModel.load(resolve_model(args.model))
    paths = find_training_files(model, [args.data], "validation_files", hint="set --data to the folder the model was trained from")
    if not paths:
        raise DataError(f"{args.model}: the model records no validation takes")
    base = TrainConfig.of_model(model).segmentation
    c = base.contacts
    variants = {}
    for sign, word in ((1, "higher"), (-1, "lower")):
        f = 1.0 + sign * args.change
        variants[f"heights {word}"] = replace(c, heel_height=c.heel_height * f, toe_height=c.toe_height * f)
        variants[f"speeds {word}"] = replace(c, heel_speed=c.heel_speed * f, toe_speed=c.toe_speed * f)
    reference = {path: labels(path, base) for path in paths}
    report = {"model": args.model, "takes": len(paths), "change": args.change, "variants": {}}
    for name, contacts in variants.items():
        config = replace(base, contacts=contacts)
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
    try:
        main()
    except DataError as exc:  # a missing or changed take, no validation takes: said, not a traceback
        sys.exit(f"phase_label_noise: {exc}")
