"""``gaitcast train``: build a model file from BVH takes.

    gaitcast train --bvh ../shared/data/cmu-locomotion -o model.gcm
    gaitcast train --bvh ../shared/data/cmu-locomotion ../shared/data/bandai-namco-2/bvh --corpus-weight cmu=2 -o both.gcm

Takes may come on any rig the joint map recognises (Bandai, CMU, Mixamo, Character
Creator, Unreal, Rokoko, Xsens, ...) and at any frame rate: each is retargeted onto
the canonical body. A folder stands for every .bvh below it.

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
from dataclasses import replace

from gaitcast.argtypes import floor_window, non_negative_float, segment_frames
from gaitcast.errors import ConfigError
from gaitcast.models.learning.contacts import ContactThresholds
from gaitcast.models.learning.network_training import NetworkConfig, network_config
from gaitcast.models.learning.training import ANTI_ALIAS_HZ, TrainConfig, train
from gaitcast.models.motion.corpora import CORPORA
from gaitcast.models.motion.samples import expand_bvh
from gaitcast.models.sensor.virtual_imu import NoiseModel


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bvh", nargs="+", required=True, help="training takes or folders of them (any rigs, any frame rates)")
    p.add_argument("-o", "--output", required=True, help="model file to write")
    p.add_argument("--holdout", type=float, default=0.1, help="fraction of takes held out for validation (default 0.1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the split and the sensor noise")
    p.add_argument("--sensor", choices=NoiseModel.SENSORS, default=TrainConfig.sensor, help="the training takes' virtual sensor: realistic (an on-board AHRS's orientation, per-take biases, scale errors and strap placement; the default) or ideal (the true orientation)")
    p.add_argument("--misalign", type=float, default=TrainConfig.misalign_deg, metavar="DEG", help="turn each take's virtual sensor this far about a random axis (mounting variety; default %(default)s)")
    p.add_argument("--segment-frames", type=segment_frames, default=TrainConfig.segment_frames, help="segment budget: about this many 30 Hz frames of phase segments, shared by the corpora (default %(default)s: on the CMU corpus about 64k states, a file of about 15 MB)")
    p.add_argument("--anti-alias", type=float, default=ANTI_ALIAS_HZ, metavar="HZ", help="cutoff of the low-pass before the 30 Hz bins, in training and in the daemon (default %(default)s; 0: none, as models before 2026-12-20)")
    p.add_argument("--motion-cutoff", type=non_negative_float, default=TrainConfig.motion_cutoff_hz, metavar="HZ", help="low-pass the sensor's path in the mocap at this cutoff before the virtual sensor is synthesised (default %(default)s: not; 6, the walking-kinematics cutoff, measured 2026-12-20 in the README)")
    p.add_argument("--floor-window", type=floor_window, default=ContactThresholds.floor_window, metavar="S", help="seconds around each frame in which a foot point's floor level is taken for the contacts (default %(default)s; 0: the whole take, as models before 2026-12-20)")
    p.add_argument("--corpus-weight", action="append", default=[], metavar="NAME=W", help="a corpus' share of the budget (repeatable; corpora not named weigh 1): bandai-namco-2, cmu, other")
    p.add_argument("--learned", action="store_true", help="train the learned estimator too, into the same file (needs gaitcast[train]: JAX and optax)")
    p.add_argument("--network-steps", type=int, default=NetworkConfig.steps, metavar="N", help="with --learned: optimiser steps (default %(default)s)")
    p.add_argument("--network-members", type=int, default=NetworkConfig.members, metavar="N", help="with --learned: networks trained, an ensemble whose outputs the run time averages (default %(default)s; each costs a network's training time and run-time CPU)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not 0.0 <= args.holdout < 1.0:
        raise ConfigError(f"--holdout {args.holdout}: a fraction in [0, 1)")
    weights = []
    for item in args.corpus_weight:
        name, _, value = item.partition("=")
        try:
            weights.append((name, float(value)))
        except ValueError:
            raise ConfigError(f"--corpus-weight {item!r}: NAME=WEIGHT, the weight a number") from None
        if name not in CORPORA or weights[-1][1] < 0:
            raise ConfigError(f"--corpus-weight {item!r}: NAME=WEIGHT with NAME one of {', '.join(CORPORA)} and the weight at least 0 (0 leaves the corpus out)")
    if not 0.0 <= args.anti_alias < TrainConfig.native_rate / 2:
        raise ConfigError(f"--anti-alias {args.anti_alias}: 0 (none) or a cutoff below {TrainConfig.native_rate / 2:g} Hz (half the virtual sensor's rate)")
    network = network_config(args.network_steps, args.network_members) if args.learned else None
    paths = expand_bvh(args.bvh)
    features = replace(TrainConfig.features, anti_alias_hz=args.anti_alias)
    segmentation = replace(TrainConfig.segmentation, contacts=replace(TrainConfig.segmentation.contacts, floor_window=args.floor_window))
    command = "gaitcast train " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[2:]))
    # No re-wrapping here: a bad take is train's DataError (65), as in every command that reads BVH.
    model, summary = train(paths, TrainConfig(holdout=args.holdout, seed=args.seed, misalign_deg=args.misalign, sensor=args.sensor, motion_cutoff_hz=args.motion_cutoff,
                                           features=features, segmentation=segmentation,
                                           segment_frames=args.segment_frames, corpus_weights=tuple(weights), network=network), command=command, show_progress=not args.json)
    digest = model.save(args.output)
    summary.update(model=args.output, sha256=digest, size_mb=round(os.path.getsize(args.output) / 2**20, 2), licence=model.meta["licence"])
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
        return 0
    chosen = summary["validation"]["chosen"]
    print(f"trained on {summary['takes']} takes ({summary['frames']} frames), validated on {summary['validation_takes']}")
    print(f"{summary['phases']} phases, {summary['segments']} segments, {summary['states']} states; {summary['seconds']} s")
    for corpus, c in summary["corpora"].items():
        print(f"  corpus {corpus}: {c['kept_frames']} of {c['frames']} segment frames kept (weight {c['weight']:g})")
    for phase, n in summary["segments_per_phase"].items():
        print(f"  {phase:<24} {n:>6} segments")
    if chosen:
        print(f"chosen on validation: transitions {chosen['transitions']!r}, sigma x{chosen['sigma_factor']} "
              f"({chosen['log_likelihood_per_frame']:.2f} log-likelihood per frame)")
    if "learned_estimator" in summary:
        net = summary["learned_estimator"]
        print(f"learned estimator: {net['config']['steps']} steps on {net['frames']} frames, {net['seconds']} s; "
              f"training position error {100 * net['last']['position_m']:.2f} cm")
    print(f"wrote {args.output} ({summary['size_mb']} MB, sha256 {digest[:12]}...); licence: {summary['licence']}")
    return 0
