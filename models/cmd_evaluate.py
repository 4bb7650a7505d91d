"""``gaitcast evaluate``: how good a model is on takes it never saw, against
baselines on the same frames.

    gaitcast evaluate --model default --bvh held_out/*.bvh --label 'dataset-2_([a-z-]+)_'
    gaitcast evaluate --model my.gcm --bvh takes/*.bvh --noise high --misalign 10 --json
    gaitcast evaluate --model default --bvh take.bvh --plot eval-plots/

Each take's shin IMU is synthesised as the emulator would stream it (native rate,
noise, decimation), the runtime reconstructs it frame by frame, and the result is
scored against the take's own poses: ``mpjpe_cm`` (root position removed),
``mpjpe_heading_cm`` (heading removed too), ``angle_deg``, ``jitter`` (m/s^3),
``root_speed_error`` (m/s), ``phase_agreement``, ``confidence``, ``by_group``.
Baselines (``nearest_neighbour``, ``knn_blend``, ``mean_pose``) are built from
the model's own training takes, found by name and hash in the directories of the
evaluated files or ``--train-dir``; their window and K are chosen on the model's
validation takes. See :mod:`gaitcast.models.evaluation`.
"""

from __future__ import annotations

import argparse
import json
import re
import sys

from gaitcast.argtypes import positive_float
from gaitcast.errors import ConfigError
from gaitcast.models.evaluation import DEFAULT_LABEL, EvalConfig, evaluate
from gaitcast.models.hmm import HierarchicalModel
from gaitcast.models.runtime import VARIANTS, RuntimeConfig
from gaitcast.models.samples import resolve_bvh, resolve_model
from gaitcast.models.virtual_imu import NoiseModel

METRICS = ("mpjpe_cm", "mpjpe_heading_cm", "angle_deg", "jitter", "root_speed_error", "phase_agreement", "confidence")
HEADERS = ("mpjpe cm", "-heading", "angle deg", "jitter", "speed err", "phase", "confidence")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast evaluate", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="default", help="model file, or 'default' (the bundled one)")
    p.add_argument("--bvh", nargs="+", required=True, help="takes to evaluate (never trained on)")
    p.add_argument("--label", default=DEFAULT_LABEL, help="regular expression; its first group names a file's behaviour (default: the name without a trailing number)")
    p.add_argument("--frame-time", type=positive_float, help="seconds per BVH frame, overriding the header")
    p.add_argument("--noise", default="low", choices=NoiseModel.LEVELS, help="sensor noise of the evaluated takes (default low, as trained)")
    p.add_argument("--misalign", type=float, default=0.0, metavar="DEG", help="sensor mounting misalignment, degrees")
    p.add_argument("--variant", choices=VARIANTS, default="online", help="forward-pass window variant (default online)")
    p.add_argument("--window", type=int, default=RuntimeConfig.window, help="frames re-run by --variant window")
    p.add_argument("--cleanup", action="store_true", help="switch the foot clean-up on (off by default: it costs accuracy)")
    p.add_argument("--blend", type=float, default=RuntimeConfig.blend_half_life, metavar="S", help="velocity-based blending half-life, seconds (0: off, the default)")
    p.add_argument("--no-baselines", action="store_true", help="skip the baselines (they need the model's training takes)")
    p.add_argument("--train-dir", action="append", default=[], help="where the model's training takes are (repeatable; default: the evaluated files' directories)")
    p.add_argument("--plot", metavar="DIR", help="write one picture per label: truth vs reconstruction, phase posterior (needs gaitcast[plot])")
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
        runtime = RuntimeConfig(variant=args.variant, window=args.window, foot_cleanup=args.cleanup, blend_half_life=args.blend)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    model_path = resolve_model(args.model)
    model = HierarchicalModel.load(model_path)
    config = EvalConfig(label=args.label, frame_time=args.frame_time, noise=args.noise, misalign=args.misalign, runtime=runtime, baselines=not args.no_baselines, train_dirs=args.train_dir)
    report = evaluate(model, [resolve_bvh(p) for p in args.bvh], config, model_name=model_path, show_progress=not args.json and sys.stderr.isatty(), plot_dir=args.plot)
    if args.json:
        json.dump(report, sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(f"model {model_path} ({report['sha256'][:12]}), {report['frames']} frames, noise {args.noise}, misalign {args.misalign} deg")
    print(f"{'':<28}{'frames':>8}" + "".join(f"{h:>11}" for h in HEADERS))
    print(_row("model (overall)", report["overall"]))
    for label, m in report["by_label"].items():
        print(_row(f"  {label}", m))
    for name, b in report.get("baselines", {}).items():
        print(_row(f"{name} (overall)", b["overall"]))
    print("mpjpe_cm by joint group: " + ", ".join(f"{g} {v:.2f}" for g, v in report["overall"]["by_group"].items()))
    if "baseline_choice" in report:
        c = report["baseline_choice"]
        print(f"baselines chosen on {c['chosen_on']}: nearest_neighbour W={c['nearest_neighbour']['window']}, knn_blend W={c['knn_blend']['window']} K={c['knn_blend']['k']}")
    if args.plot:
        print(f"wrote plots to {args.plot}")
    return 0
