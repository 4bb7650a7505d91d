"""Measurement: how much of the virtual IMU's signal lies above what 30 Hz frames hold.

    python benchmarks/imu_spectra.py [--every 20] [--json]

For every ``--every``-th take of each corpus in ../shared/data (the CMU corpus at
24 fps, the Bandai one at 30), synthesises the ideal shin IMU at 200 Hz and prints
the share of the accelerometer's and the gyro's variance (their means removed)
above 8, 12 and 15 Hz (Welch periodograms), before and after the anti-alias
low-pass new models use (:data:`gaitcast.models.learning.training.ANTI_ALIAS_HZ`). The
figures the README quotes for the anti-alias filter come from here.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np
from scipy.signal import welch

from gaitcast.models.learning.training import ANTI_ALIAS_HZ, order_paths
from gaitcast.models.motion.retarget import load_take
from gaitcast.models.motion.samples import expand_bvh
from gaitcast.models.sensor.decimate import LowPass
from gaitcast.models.sensor.virtual_imu import synthesize_imu

RATE = 200.0
BANDS = (8.0, 12.0, 15.0)
CORPORA = {"cmu-locomotion (24 fps)": "cmu-locomotion", "bandai-namco-2 (30 fps)": "bandai-namco-2/bvh"}


def shares(x: np.ndarray) -> list[float]:
    """Share of the variance of ``x`` (n, 3) above each of :data:`BANDS`."""
    f, p = welch(x - x.mean(axis=0), fs=RATE, nperseg=min(256, len(x)), axis=0)
    p = p.sum(axis=1)
    return [float(p[f > b].sum() / p.sum()) for b in BANDS]


def measure(paths: list[str]) -> dict:
    rows = {"accel": [], "gyro": [], "accel_filtered": [], "gyro_filtered": []}
    for path in paths:
        s = synthesize_imu(load_take(path).motion, rate=RATE)
        for name, x in (("accel", s.accel), ("gyro", s.gyro)):
            rows[name].append(shares(x))
            rows[f"{name}_filtered"].append(shares(LowPass(3, RATE, ANTI_ALIAS_HZ).apply(x.copy())))
    return {"takes": len(paths), **{k: dict(zip((f"above_{b:g}_hz" for b in BANDS), np.round(np.mean(v, axis=0), 3).tolist())) for k, v in rows.items()}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data"))
    p.add_argument("--every", type=int, default=20, help="every N-th take of each corpus (default 20)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    report = {name: measure(order_paths(expand_bvh([os.path.join(args.data, sub)]))[:: args.every]) for name, sub in CORPORA.items()}
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(f"share of the variance above {', '.join(f'{b:g}' for b in BANDS)} Hz (200 Hz ideal sensor; 'filtered': after the {ANTI_ALIAS_HZ:g} Hz low-pass)")
    for name, r in report.items():
        print(f"{name}: {r['takes']} takes")
        for k in ("accel", "accel_filtered", "gyro", "gyro_filtered"):
            print(f"  {k:<15}" + "".join(f"{v:>8.3f}" for v in r[k].values()))


if __name__ == "__main__":
    main()
