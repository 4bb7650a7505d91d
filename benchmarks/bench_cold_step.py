"""Benchmark: one reconstruction step back to back, and as the daemon runs it (a frame every 33 ms).

    python benchmarks/bench_cold_step.py [--estimator auto] [--members 0] [--frames 150] [--json]

`gaitcast bench` steps back to back, so every step finds the caches as the last
one left them; the daemon steps once a frame and sleeps in between, and on this
virtual machine a frame's code and data are mostly gone by the next one. This
times the same step (the bundled default, a real walk's IMU features) after each
of four pauses: none, ``time.sleep`` of a frame, a busy wait of a frame (no
idle state, the same time away), and a 64 MB sweep of memory (the caches emptied
without waiting). p50 and p99 in microseconds.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.learning.training import TrainConfig, prepare_take
from gaitcast.models.motion.samples import resolve_bvh, resolve_model
from gaitcast.models.runtime.reconstructor import Reconstructor, RuntimeConfig

FRAME_S = 1.0 / 30.0
WARM = 5


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--estimator", default="auto", help="auto (the model's default), hmm or learned")
    p.add_argument("--members", type=int, default=0, help="the learned estimator's ensemble members run (0: all the model holds)")
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    model = HierarchicalModel.load(resolve_model("default"))
    y = prepare_take(resolve_bvh("sample:walk"), 0, TrainConfig()).y
    rec = Reconstructor(model, RuntimeConfig(estimator=args.estimator, members=args.members))
    rec.warm_up()
    sweep = np.zeros(8_000_000)

    def busy() -> None:
        end = time.perf_counter() + FRAME_S
        while time.perf_counter() < end:
            pass

    def swept() -> None:
        sweep.__iadd__(1.0)

    pauses = {"back to back": lambda: None, "sleep a frame": lambda: time.sleep(FRAME_S), "busy-wait a frame": busy, "64 MB sweep": swept}
    report = {"estimator": rec.estimator, "frames": args.frames}
    for name, pause in pauses.items():
        seconds = np.empty(args.frames)
        for t in range(-WARM, args.frames):  # the first steps after a change of pause are not timed
            pause()
            start = time.perf_counter()
            rec.step(y[t % len(y)])
            if t >= 0:
                seconds[t] = time.perf_counter() - start
        report[name] = {f"p{q}_us": round(float(np.percentile(seconds, q)) * 1e6, 1) for q in (50, 99)}
    if args.json:
        print(json.dumps(report))
    else:
        print(f"estimator {report['estimator']}, {args.frames} steps after each pause")
        for name in pauses:
            print(f"  {name:18s} p50 {report[name]['p50_us']:8.1f} us   p99 {report[name]['p99_us']:8.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
