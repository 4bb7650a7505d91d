"""Benchmark: parse every Bandai locomotion take and synthesise its shin IMU.

    python benchmarks/bench_corpus.py [--data ../shared/data] [--workers 2] [--json]

Prints wall time, takes, mocap frames, IMU samples, and the per-take cost. Not a
test: numbers go into the closing note of the issue that changes them.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from concurrent.futures import ProcessPoolExecutor

LOCOMOTION = re.compile(r"dataset-2_(walk|run|walk-turn-left|walk-turn-right)_[a-z]+_\d+\.bvh$")


def one(path: str) -> tuple[int, int]:
    from gaitcast.models.bvh import read_bvh
    from gaitcast.models.virtual_imu import synthesize_imu

    motion = read_bvh(path)
    stream = synthesize_imu(motion)
    return motion.num_frames, len(stream)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=os.environ.get("GAITCAST_DATA", "../shared/data"))
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    folder = os.path.join(args.data, "bandai-namco-2", "bvh")
    if not os.path.isdir(folder):
        print(f"no Bandai data at {folder} (set --data or GAITCAST_DATA)", file=sys.stderr)
        return 1
    files = sorted(os.path.join(folder, f) for f in os.listdir(folder) if LOCOMOTION.search(f))
    start = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(one, files, chunksize=8))
    wall = time.perf_counter() - start
    out = {
        "takes": len(files),
        "mocap_frames": sum(r[0] for r in results),
        "imu_samples": sum(r[1] for r in results),
        "workers": args.workers,
        "wall_s": round(wall, 2),
        "ms_per_take": round(1000 * wall / max(len(files), 1), 2),
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{out['takes']} takes, {out['mocap_frames']} mocap frames -> {out['imu_samples']} IMU samples "
              f"in {out['wall_s']} s on {out['workers']} workers ({out['ms_per_take']} ms per take)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
