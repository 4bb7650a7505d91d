"""``gaitcast synth-imu``: the virtual shin IMU of a BVH take.

Prints the 30 Hz IMU features (the model's input), writes the native-rate stream the
emulator replays (``-o FILE.npz|.csv``), or draws it (``--plot FILE.png``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

import numpy as np

from gaitcast.argtypes import positive_float
from gaitcast.errors import ConfigError
from gaitcast.models.learning.contacts import foot_contacts
from gaitcast.models.motion import canonical
from gaitcast.models.motion.bvh import UNIT_SCALES
from gaitcast.models.motion.retarget import load_take
from gaitcast.models.motion.samples import resolve_bvh
from gaitcast.models.sensor.features import FRAME_RATE, ImuFeatureConfig, imu_features
from gaitcast.models.sensor.imu_io import save_imu
from gaitcast.models.sensor.virtual_imu import NoiseModel, SensorPlacement, synthesize_imu


def units_arg(text: str) -> str | float:
    """argparse type: a unit name or metres per file unit."""
    if text == "auto" or text in UNIT_SCALES:
        return text
    return positive_float(text)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast synth-imu", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bvh", required=True, help="BVH take, or a bundled sample: sample:walk")
    p.add_argument("--rate", type=positive_float, default=200.0, help="native sensor rate, Hz (default 200)")
    p.add_argument("--frame-time", type=positive_float, help="seconds per BVH frame, overriding the header")
    p.add_argument("--units", type=units_arg, default="auto", help=f"BVH length unit: auto, {', '.join(UNIT_SCALES)}, or metres per unit")
    p.add_argument("--joint-map", help="JSON/TOML file mapping body parts to joint names (default: detected)")
    p.add_argument("--noise", choices=NoiseModel.LEVELS, default="none", help="sensor noise level (default none)")
    p.add_argument("--misalign", type=float, default=0.0, metavar="DEG", help="mounting misalignment, degrees")
    p.add_argument("--sensor", choices=NoiseModel.SENSORS, default="ideal", help="ideal (the true orientation) or realistic (the orientation of an on-board AHRS, drawn biases, scale errors and strap placement); with --plot, realistic draws it against the ideal one")
    p.add_argument("--seed", type=int, default=0, help="noise seed")
    p.add_argument("--gravity-direction", action="store_true", help="add the gravity direction to the features")
    p.add_argument("-o", "--output", help="write the native-rate stream (.npz or .csv)")
    p.add_argument("--plot", help="draw the six channels and foot contacts to this PNG")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.output and not args.output.endswith((".npz", ".csv")):
        raise ConfigError(f"--output {args.output!r}: the file name must end in .npz or .csv")
    body = load_take(resolve_bvh(args.bvh), frame_time=args.frame_time, units=args.units, joint_map=args.joint_map)
    motion, jm = body.motion, canonical.joint_map(body.motion.skeleton)
    noise = NoiseModel.level(args.noise, misalign_deg=args.misalign, seed=args.seed, sensor=args.sensor)
    stream = synthesize_imu(motion, joint_map=jm, placement=SensorPlacement(), noise=noise, rate=args.rate)
    config = ImuFeatureConfig(gravity_direction=args.gravity_direction)
    frames, features = imu_features(stream, config)

    if args.output:
        save_imu(args.output, stream)
    if args.plot:
        from gaitcast.models.plots import plot_imu

        title = f"virtual right-shin IMU, {os.path.basename(motion.source)} ({stream.rate:g} Hz, noise {args.noise}, {args.sensor} sensor)"
        if args.sensor == "realistic":
            from gaitcast.models.plots import plot_sensor_models

            ideal = synthesize_imu(motion, joint_map=jm, noise=NoiseModel.level(args.noise, misalign_deg=args.misalign, seed=args.seed), rate=args.rate)
            true_orientation = synthesize_imu(motion, joint_map=jm, noise=dataclasses.replace(noise, orientation="ideal"), rate=args.rate)
            plot_sensor_models(args.plot, ideal, true_orientation, stream, title)
        else:
            plot_imu(args.plot, stream, foot_contacts(motion, jm), title)

    summary = {
        "source": motion.source,
        "joint_map": body.scheme,
        "mocap_frames": motion.num_frames,
        "mocap_rate_hz": round(motion.rate, 6),
        "native_rate_hz": stream.rate,
        "samples": len(stream),
        "frames": len(frames),
        "frame_rate_hz": FRAME_RATE,
        "feature_names": config.names,
    }
    if args.output:
        summary["output"] = args.output
    if args.plot:
        summary["plot"] = args.plot
    if args.json:
        summary["times"] = frames.times.round(6).tolist()
        summary["features"] = features.round(6).tolist()
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(f"{motion.source}: {motion.num_frames} frames at {motion.rate:.3g} Hz, joint map {body.scheme}, retargeted onto the canonical body")
    print(f"virtual right-shin IMU: {len(stream)} samples at {stream.rate:g} Hz -> {len(frames)} frames at {FRAME_RATE:g} Hz")
    for key in ("output", "plot"):
        if key in summary:
            print(f"wrote {summary[key]}")
    if not (args.output or args.plot):
        print(" ".join(f"{n:>8}" for n in ["t_s"] + config.names))
        for t, row in zip(frames.times, features):
            print(" ".join(f"{v:8.3f}" for v in np.concatenate(([t], row))))
    return 0
