"""``gaitcast evaluate``: how good a model is on takes it never saw, against
baselines on the same frames.

    gaitcast evaluate --model default --bvh held_out/*.bvh --label 'dataset-2_([a-z-]+)_'
    gaitcast evaluate --model my.gcm --bvh takes/*.bvh --noise high --misalign 10 --json
    gaitcast evaluate --model default --bvh take.bvh --plot eval-plots/
    gaitcast evaluate --cross-validate subjects --folds 5 --bvh ../shared/data/cmu-locomotion
    gaitcast evaluate --cross-corpus --bvh ../shared/data/cmu-locomotion ../shared/data/bandai-namco-2/bvh

``--cross-validate`` trains its own models, one per fold, on people the scored
takes do not show (:mod:`gaitcast.models.evaluation.cross_validation`), each with a learned
estimator unless ``--estimator hmm``, and reports per person and per behaviour;
``--model`` is not used then.

The model is scored with its estimator (``--estimator``; auto: the learned one if
the model has it), and every other estimator it has and each ``--compare`` runtime
setting are scored beside it on the same frames (``variants`` in the report):

    gaitcast evaluate --model default --bvh takes/ --compare paper:estimator=hmm,reactive=true,candidates=phase

Each take's shin IMU is synthesised as the emulator would stream it (native rate,
noise, decimation), the runtime reconstructs it frame by frame, and the result is
scored against the take's own poses: ``mpjpe_cm`` (root position removed),
``mpjpe_heading_cm`` (heading removed too), ``angle_deg``, ``jitter`` (m/s^3),
``root_speed_error`` (m/s), ``phase_agreement`` (and within a frame, ``phase_agreement_1f``), ``confidence``, ``by_group``.
Baselines (``nearest_neighbour``, ``knn_blend``, ``mean_pose``) are built from
the model's own training takes, found by name and hash in the directories of the
evaluated files or ``--train-dir``; their window and K are chosen on the model's
validation takes. See :mod:`gaitcast.models.evaluation.scoring`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
import typing

from gaitcast.argtypes import fold_numbers, positive_float, segment_frames
from gaitcast.errors import ConfigError
from gaitcast.models.evaluation.cross_validation import GROUPINGS, cross_validate
from gaitcast.models.evaluation.scoring import BASELINES, DEFAULT_LABEL, EvalConfig, evaluate
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.learning.network_training import NetworkConfig, network_config
from gaitcast.models.learning.training import TrainConfig
from gaitcast.models.motion.samples import expand_bvh, resolve_model
from gaitcast.models.runtime.reconstructor import ESTIMATORS, VARIANTS, RuntimeConfig
from gaitcast.models.sensor.virtual_imu import NoiseModel

KIND_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a word"}
RESERVED_NAMES = ("model", "hmm", "learned") + BASELINES
"""Runs a report has by these names: a --compare variant may not take one."""
METRICS = ("mpjpe_cm", "mpjpe_heading_cm", "angle_deg", "jitter", "root_speed_error", "phase_agreement", "phase_agreement_1f", "confidence")
HEADERS = ("mpjpe cm", "-heading", "angle deg", "jitter", "speed err", "phase", "phase 1f", "confidence")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast evaluate", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="default", help="model file, or 'default' (the bundled one)")
    p.add_argument("--bvh", nargs="+", required=True, help="takes to evaluate (never trained on), or folders of them")
    p.add_argument("--label", default=DEFAULT_LABEL, help="regular expression; its first group names a file's behaviour (default: the name without a trailing number)")
    p.add_argument("--frame-time", type=positive_float, help="seconds per BVH frame, overriding the header")
    p.add_argument("--noise", default="low", choices=NoiseModel.LEVELS, help="sensor noise of the evaluated takes (default low, as trained)")
    p.add_argument("--misalign", type=float, default=0.0, metavar="DEG", help="sensor mounting misalignment, degrees")
    p.add_argument("--sensor", choices=NoiseModel.SENSORS, default=EvalConfig.sensor, help="the evaluated takes' virtual sensor: realistic (an on-board AHRS's orientation, per-take biases, scale errors and strap placement; the default) or ideal (the true orientation); with --cross-validate, the training takes' too")
    p.add_argument("--variant", choices=VARIANTS, default="online", help="forward-pass window variant (default online)")
    p.add_argument("--window", type=int, default=RuntimeConfig.window, help="frames re-run by --variant window")
    p.add_argument("--cleanup", action="store_true", help="switch the foot clean-up on (off by default: it costs accuracy)")
    p.add_argument("--blend", type=float, default=RuntimeConfig.blend_half_life, metavar="S", help="velocity-based blending half-life, seconds (0: off, the default)")
    p.add_argument("--estimator", choices=ESTIMATORS, default="auto", help="the estimator scored as the model: the HMM, the learned one, or auto (the learned one if the model has it; default). Every estimator the model has is scored beside it; with --cross-validate, 'hmm' trains no network")
    p.add_argument("--network-steps", type=int, default=NetworkConfig.steps, metavar="N", help="with --cross-validate: optimiser steps of each fold's learned estimator (default %(default)s)")
    p.add_argument("--network-members", type=int, default=NetworkConfig.members, metavar="N", help="with --cross-validate: networks trained, an ensemble whose outputs the run time averages (default %(default)s; each costs a network's training time and run-time CPU)")
    p.add_argument("--compare", action="append", default=[], metavar="NAME:KEY=VALUE[,KEY=VALUE]", help="also score these runtime settings on the same frames (repeatable), e.g. 'reactive:estimator=hmm,reactive=true'; keys are the daemon's [runtime] keys")
    p.add_argument("--no-baselines", action="store_true", help="skip the baselines (they need the model's training takes)")
    p.add_argument("--train-dir", action="append", default=[], help="where the model's training takes are (repeatable; default: the evaluated files' directories)")
    p.add_argument("--plot", metavar="DIR", help="write one picture per label: truth vs reconstruction, phase posterior (needs gaitcast[plot])")
    p.add_argument("--cross-validate", choices=tuple(GROUPINGS), help="train per fold on some people and score on the others: by CMU subject, by Bandai style, or by corpus")
    p.add_argument("--cross-corpus", action="store_true", help="the same as --cross-validate corpora: train on every corpus but one, score on that one, for each")
    p.add_argument("--folds", type=int, default=5, help="folds of --cross-validate subjects|styles (default 5)")
    p.add_argument("--only-folds", type=fold_numbers, default=(), metavar="I,J", help="with --cross-validate: run only these folds of the same split (numbered from 1), to run a long protocol in parts")
    p.add_argument("--hold-out-behaviour", metavar="NAME", help="with --cross-validate: train no fold's model on this behaviour (e.g. run; as the report's 'by behaviour' names it) and compare the confidence on it with the known behaviours'")
    p.add_argument("--group-pattern", metavar="REGEX", help="with --cross-validate: a regular expression whose first group, searched in a take's path, names its person")
    p.add_argument("--segment-frames", type=segment_frames, default=TrainConfig.segment_frames, help="with --cross-validate: the models' segment budget (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def _row(name: str, m: dict) -> str:
    cells = [f"{m.get(k):>11.3f}" if isinstance(m.get(k), (int, float)) else f"{'-':>11}" for k in METRICS]
    return f"{name:<28}{m['frames']:>8}" + "".join(cells)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        re.compile(args.label)
    except re.error as e:
        raise ConfigError(f"--label {args.label!r}: not a regular expression ({e})") from None
    try:
        runtime = RuntimeConfig(variant=args.variant, window=args.window, foot_cleanup=args.cleanup, blend_half_life=args.blend, estimator=args.estimator)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if args.cross_corpus:
        if args.cross_validate not in (None, "corpora"):
            raise ConfigError(f"--cross-corpus and --cross-validate {args.cross_validate}: choose one")
        args.cross_validate = "corpora"
    for flag, value in (("--only-folds", args.only_folds), ("--hold-out-behaviour", args.hold_out_behaviour)):
        if value and not args.cross_validate:
            raise ConfigError(f"{flag}: only with --cross-validate (or --cross-corpus)")
    if args.cross_validate:
        return _cross_validate(args, runtime)
    model_path = resolve_model(args.model)
    model = HierarchicalModel.load(model_path)
    config = _eval_config(args, runtime)
    report = evaluate(model, expand_bvh(args.bvh), config, model_name=model_path, show_progress=sys.stderr.isatty(), plot_dir=args.plot)
    if args.json:
        return _print_json(report)
    print(f"model {model_path} ({report['sha256'][:12]}), {report['frames']} frames, noise {args.noise}, misalign {args.misalign} deg, {args.sensor} sensor")
    print(f"{'':<28}{'frames':>8}" + "".join(f"{h:>11}" for h in HEADERS))
    print(_row(f"model, {report['estimator']} (overall)", report["overall"]))
    for label, m in report["by_label"].items():
        print(_row(f"  {label}", m))
    for name, r in report["variants"].items():
        if name != report["estimator"]:
            print(_row(f"{name} (overall)", r["overall"]))
    for name, b in report.get("baselines", {}).items():
        print(_row(f"{name} (overall)", b["overall"]))
    print("mpjpe_cm by joint group: " + ", ".join(f"{g} {v:.2f}" for g, v in report["overall"]["by_group"].items()))
    if "baseline_choice" in report:
        c = report["baseline_choice"]
        print(f"baselines chosen on {c['chosen_on']}: nearest_neighbour W={c['nearest_neighbour']['window']}, knn_blend W={c['knn_blend']['window']} K={c['knn_blend']['k']}")
    if args.plot:
        print(f"wrote plots to {args.plot}")
    return 0


def parse_variant(text: str, base: RuntimeConfig) -> tuple[str, RuntimeConfig]:
    """``NAME:KEY=VALUE[,KEY=VALUE]`` -> (NAME, ``base`` with those settings), each
    value read as its setting's type (``true``/``false``, a number, a word; ``none``
    where a setting may be unset). Raises ConfigError naming the mistake."""
    name, _, settings = text.partition(":")
    if not name or not settings:
        raise ConfigError(f"--compare {text!r}: NAME:KEY=VALUE[,KEY=VALUE]")
    if name in RESERVED_NAMES:
        raise ConfigError(f"--compare {text!r}: {name!r} names a run the report has already ({', '.join(RESERVED_NAMES)}): choose another name")
    hints = typing.get_type_hints(RuntimeConfig)
    changes: dict = {}
    for item in settings.split(","):
        key, eq, value = item.partition("=")
        if not eq or key not in hints:
            raise ConfigError(f"--compare {text!r}: {item!r} is not KEY=VALUE with KEY one of {', '.join(sorted(hints))}")
        kinds = [k for k in typing.get_args(hints[key]) if k is not type(None)] or [hints[key]]
        if value == "none" and type(None) in typing.get_args(hints[key]):
            changes[key] = None
            continue
        kind = kinds[0]
        try:
            if kind is bool:
                if value not in ("true", "false"):
                    raise ValueError("true or false")
                changes[key] = value == "true"
            else:
                changes[key] = kind(value)
        except ValueError:
            raise ConfigError(f"--compare {text!r}: {key}={value!r} is not {KIND_NAMES.get(kind, kind.__name__)}") from None
    try:
        return name, dataclasses.replace(base, **changes)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"--compare {text!r}: {e}") from None


def _eval_config(args: argparse.Namespace, runtime: RuntimeConfig) -> EvalConfig:
    variants = dict(parse_variant(v, runtime) for v in args.compare)
    return EvalConfig(label=args.label, frame_time=args.frame_time, noise=args.noise, misalign=args.misalign, sensor=args.sensor, runtime=runtime, variants=variants,
                      baselines=not args.no_baselines, train_dirs=args.train_dir)


def _print_json(report: dict) -> int:
    json.dump(report, sys.stdout)
    sys.stdout.write("\n")
    return 0


def _cross_validate(args: argparse.Namespace, runtime: RuntimeConfig) -> int:
    if args.group_pattern:
        try:
            re.compile(args.group_pattern)
        except re.error as e:
            raise ConfigError(f"--group-pattern {args.group_pattern!r}: not a regular expression ({e})") from None
    config = _eval_config(args, runtime)
    network = network_config(args.network_steps, args.network_members) if args.estimator != "hmm" else None
    train_config = TrainConfig(segment_frames=args.segment_frames, network=network, sensor=args.sensor)
    report = cross_validate(expand_bvh(args.bvh), args.cross_validate, args.folds, train_config, config,
                            pattern=args.group_pattern, show_progress=sys.stderr.isatty(), only_folds=args.only_folds,
                            hold_out_behaviour=args.hold_out_behaviour)
    if args.json:
        return _print_json(report)
    print(f"{report['protocol']}: folds {','.join(map(str, report['settings']['folds_run']))} of {report['settings']['folds']}, noise {args.noise}, misalign {args.misalign} deg")
    print(f"{'':<28}{'frames':>8}" + "".join(f"{h:>11}" for h in HEADERS))
    for title, table in (("overall", {"": report["overall"]}), ("by person", report["by_person"]), ("by behaviour", report["by_behaviour"])):
        print(title)
        for name, methods in table.items():
            for method, m in methods.items():
                if m.get("frames"):
                    print(_row(f"  {name} {method}".rstrip() if name else f"  {method}", m))
    if "gain_over_knn_blend_pct" in report:
        print(f"model vs knn_blend on the same frames: {report['gain_over_knn_blend_pct']:+.1f} % (positive: the model is better)")
    if "held_out_behaviour" in report:
        h = report["held_out_behaviour"]
        print(f"{h['behaviour']} (trained on by no fold): confidence {h['novel']['confidence']}, MPJPE {h['novel']['mpjpe_cm']} cm; "
              f"known behaviours: confidence {h['known']['confidence']}, MPJPE {h['known']['mpjpe_cm']} cm")
    for f in report["folds"]:
        c = f.get("baseline_choice") or {}
        chosen = f" knn_blend W={c['knn_blend']['window']} K={c['knn_blend']['k']} ({c['chosen_on']})" if c else ""
        print(f"fold {f['fold']}: held out {', '.join(f['held_out'])}; trained on {f['training_takes']} takes, {f['states']} states;{chosen}")
    return 0
