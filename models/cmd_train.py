"""``gaitcast train``: build a model file from BVH takes.

    gaitcast train --bvh ../shared/data/bandai-namco-2/bvh/*.bvh -o model.gcm

Prepares every take (features, virtual IMU, segmentation; a progress bar on a
terminal), registers the phase segments, builds the hierarchical HMM, chooses the
transition setting and emission width on a validation split held out by take
(``--holdout``), saves the model and prints a summary (``--json``: one object).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys

from gaitcast.errors import ConfigError
from gaitcast.models.samples import resolve_bvh
from gaitcast.models.training import TrainConfig, train


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bvh", nargs="+", required=True, help="training takes (one skeleton)")
    p.add_argument("-o", "--output", required=True, help="model file to write")
    p.add_argument("--holdout", type=float, default=0.1, help="fraction of takes held out for validation (default 0.1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the split and the sensor noise")
    p.add_argument("--misalign", type=float, default=TrainConfig.misalign_deg, metavar="DEG", help="turn each take's virtual sensor this far about a random axis (mounting variety; default %(default)s)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not 0.0 <= args.holdout < 1.0:
        raise ConfigError(f"--holdout {args.holdout}: a fraction in [0, 1)")
    paths = [resolve_bvh(p) for p in args.bvh]
    command = "gaitcast train " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[2:]))
    try:
        model, summary = train(paths, TrainConfig(holdout=args.holdout, seed=args.seed, misalign_deg=args.misalign), command=command, show_progress=not args.json)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    digest = model.save(args.output)
    summary.update(model=args.output, sha256=digest, size_mb=round(os.path.getsize(args.output) / 2**20, 2), licence=model.meta["licence"])
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
        return 0
    chosen = summary["validation"]["chosen"]
    print(f"trained on {summary['takes']} takes ({summary['frames']} frames), validated on {summary['validation_takes']}")
    print(f"{summary['phases']} phases, {summary['segments']} segments, {summary['states']} states; {summary['seconds']} s")
    for phase, n in summary["segments_per_phase"].items():
        print(f"  {phase:<24} {n:>6} segments")
    if chosen:
        print(f"chosen on validation: transitions {chosen['transitions']!r}, sigma x{chosen['sigma_factor']} "
              f"({chosen['log_likelihood_per_frame']:.2f} log-likelihood per frame)")
    print(f"wrote {args.output} ({summary['size_mb']} MB, sha256 {digest[:12]}...); licence: {summary['licence']}")
    return 0
