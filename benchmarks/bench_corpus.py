"""Benchmark: read every BVH take of the data folder, retarget it onto the canonical
body and synthesise its shin IMU (what ``gaitcast synth-imu --bvh`` does per file).

    python benchmarks/bench_corpus.py [--data ../shared/data] [--workers 2] [--only bandai] [--json]

Prints wall time, takes, mocap frames, IMU samples, the per-take cost, the rigs
met, and every file that failed (with its error). Exits 1 if any failed. Not a
test: numbers go into the closing note of the issue that changes them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor

# The CMU PFNN clips' headers say 0.0667 s per frame; they are 60 Hz (data README).
FRAME_TIME_OVERRIDES = {"pfnn-60hz": 1 / 60}


def one(path: str) -> tuple[str, int, int, str]:
    """(scheme, mocap frames, IMU samples, error) of one take."""
    from gaitcast.errors import GaitcastError
    from gaitcast.models.motion.retarget import load_take
    from gaitcast.models.sensor.virtual_imu import synthesize_imu

    frame_time = next((t for folder, t in FRAME_TIME_OVERRIDES.items() if f"{os.sep}{folder}{os.sep}" in path), None)
    try:
        body = load_take(path, frame_time=frame_time)
        stream = synthesize_imu(body.motion)
    except (GaitcastError, ValueError) as e:
        return "", 0, 0, f"{type(e).__name__}: {e}"
    return body.scheme, body.motion.num_frames, len(stream), ""


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=os.environ.get("GAITCAST_DATA", "../shared/data"))
    p.add_argument("--only", help="only files whose path contains this (e.g. bandai, cmu-locomotion)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    files = sorted(os.path.join(root, f) for root, _, names in os.walk(args.data) for f in names if f.endswith(".bvh"))
    files = [f for f in files if not args.only or args.only in f]
    if not files:
        print(f"no BVH files under {args.data} (set --data or GAITCAST_DATA)", file=sys.stderr)
        return 1
    start = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(one, files, chunksize=8))
    wall = time.perf_counter() - start
    failed = {f: r[3] for f, r in zip(files, results) if r[3]}
    out = {
        "takes": len(files),
        "failed": len(failed),
        "rigs": dict(Counter(r[0] for r in results if not r[3])),
        "mocap_frames": sum(r[1] for r in results),
        "imu_samples": sum(r[2] for r in results),
        "workers": args.workers,
        "wall_s": round(wall, 2),
        "ms_per_take": round(1000 * wall / max(len(files), 1), 2),
        "failures": failed,
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{out['takes']} takes ({', '.join(f'{k} {v}' for k, v in out['rigs'].items())}), {out['mocap_frames']} mocap frames "
              f"-> {out['imu_samples']} IMU samples in {out['wall_s']} s on {out['workers']} workers ({out['ms_per_take']} ms per take); "
              f"{out['failed']} failed")
        for f, e in failed.items():
            print(f"  {f}: {e}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
