"""Benchmark: which AHRS filter plays the realistic sensor's on-board orientation.

    python benchmarks/bench_ahrs.py [--bvh sample:walk] [--seed 1]

On the realistic virtual sensor of one take (strap, biases and noise drawn with
``--seed``), runs x-io's Fusion (``imufusion``, what ``--sensor realistic`` uses,
:data:`gaitcast.models.sensor.virtual_imu.AHRS_SETTINGS`) and, if the ``ahrs`` package is
installed (``pip install ahrs``; not a dependency), its Madgwick and Mahony
filters, each started at the true orientation; prints microseconds per sample and
the tilt error (degrees) of the gravity direction each estimates, against the
truth of the same strap.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from gaitcast.models import quat
from gaitcast.models.motion import canonical
from gaitcast.models.motion.retarget import load_take
from gaitcast.models.motion.samples import resolve_bvh
from gaitcast.models.sensor.virtual_imu import _EARTH_TO_WORLD, UP, NoiseModel, ahrs_orientation, synthesize_imu


def tilt_deg(truth: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    """Angle between the gravity directions (sensor frame) of two orientation series (N, 4)."""
    a, b = quat.rotate(quat.conjugate(truth), UP), quat.rotate(quat.conjugate(estimate), UP)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bvh", default="sample:walk")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    motion = load_take(resolve_bvh(args.bvh)).motion
    jm = canonical.joint_map(motion.skeleton)
    noise = NoiseModel.level("low", seed=args.seed, sensor="realistic")
    truth = synthesize_imu(motion, joint_map=jm, noise=dataclasses.replace(noise, orientation="ideal"))
    rows = []
    t0 = time.perf_counter()
    fusion = ahrs_orientation(truth.gyro, truth.accel, truth.rate, truth.quat[0])
    rows.append(("fusion (imufusion)", (time.perf_counter() - t0) / len(truth.t) * 1e6, tilt_deg(truth.quat, fusion)))
    try:
        from ahrs.filters import Madgwick, Mahony
    except ImportError:
        print("the ahrs package is not installed (pip install ahrs): Fusion only")
        Madgwick = Mahony = None
    if Madgwick is not None:
        to_world = quat.from_matrix(_EARTH_TO_WORLD)
        for name, make in (("madgwick (ahrs, gain 0.033)", lambda: Madgwick(frequency=truth.rate, gain=0.033)), ("mahony (ahrs)", lambda: Mahony(frequency=truth.rate))):
            f = make()
            q = np.empty((len(truth.t), 4))
            q[0] = quat.multiply(quat.conjugate(to_world), truth.quat[0])
            t0 = time.perf_counter()
            for i in range(1, len(q)):
                q[i] = f.updateIMU(q[i - 1], gyr=truth.gyro[i], acc=truth.accel[i])
            rows.append((name, (time.perf_counter() - t0) / len(q) * 1e6, tilt_deg(truth.quat, quat.canonical(quat.multiply(to_world, q)))))
    print(f"{args.bvh}: {len(truth.t)} samples at {truth.rate:g} Hz, realistic sensor seed {args.seed}")
    for name, us, tilt in rows:
        print(f"{name:<30} {us:7.1f} us/sample   tilt error mean {tilt.mean():5.2f} deg, p95 {np.percentile(tilt, 95):5.2f}, max {tilt.max():5.2f}")


if __name__ == "__main__":
    main()
