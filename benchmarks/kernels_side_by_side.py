"""Benchmark: the HMM step's sparse prediction and update, this checkout's against another commit's, on the same states.

    python benchmarks/kernels_side_by_side.py --against REV [--frames 400] [--json]

On a virtual machine whose speed wanders by 2x within minutes, two runs an hour
apart compare the hours, not the code. This steps the bundled default's HMM
through the bundled walk and, at every frame, times the reconstructor's sparse
step (``predict_sparse`` then ``update_sparse``, as the runtime calls them) with
each version's kernels on that frame's state (restored before each call), three times in alternating order, keeping each version's fastest, and
counts the frames on which the two versions' answers differ at all (the
returns, the filtered belief ``alpha`` and ``z``, the active list; not the
prediction's list, which this checkout's keeps shorter).
The first ``SETTLE`` steps after the reset are not timed (the first predicts from
the uniform belief over every state, the next few from one still spread over
thousands: see ``benchmarks/step_parts.py``). The frames are ``gaitcast bench``'s
(the bundled walk, repeated). The other commit's ``models/runtime/kernels.py`` is taken with ``git show`` and
imported from a temporary folder; its signatures must match this checkout's
(the one Python imports ``gaitcast`` from: with an editable install, the checkout).
Reported per version, in microseconds: p50 and p99 over all frames, p50 of the
light frames and of the fan-out frames (the tenth of frames whose prediction, this
checkout's, listed the most interior states: where the belief spreads out).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from types import ModuleType

import numpy as np

from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.motion.samples import resolve_model
from gaitcast.models.runtime import kernels
from gaitcast.models.runtime.cmd_bench import SETTLE, walk_features
from gaitcast.models.runtime.reconstructor import Reconstructor, RuntimeConfig

REPEATS = 3
KERNELS = ("predict_sparse", "update_sparse")


def load_kernels(rev: str, folder: str) -> ModuleType:
    """``models/runtime/kernels.py`` at ``rev`` of the checkout this file is in, imported as a module of its own."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    source = subprocess.run(["git", "-C", root, "show", f"{rev}:models/runtime/kernels.py"], capture_output=True, text=True, check=True).stdout
    path = os.path.join(folder, "kernels_other.py")
    with open(path, "w") as f:
        f.write(source)
    spec = importlib.util.spec_from_file_location("kernels_other", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def compare(other: ModuleType, frames: int) -> dict:
    """Per-frame fastest times (us) of both versions, the interior states listed,
    and the frames on which the two versions' outputs differ.

    Each version is timed through the reconstructor's own sparse step
    (``_sparse_filter_step``, the prediction then the update), its kernels swapped
    in, so the calls are the runtime's, argument for argument."""
    walk = walk_features(SETTLE + frames + 1)
    r = Reconstructor(HierarchicalModel.load(resolve_model("default")), RuntimeConfig(estimator="hmm", forward="sparse"))
    r.warm_up()
    state = (r._alpha, r._active, r._counts, r._z, r._pred, r._touched)
    versions = {"this": {name: getattr(kernels, name) for name in KERNELS}, "other": {name: getattr(other, name) for name in KERNELS}}
    times = {name: np.empty(frames) for name in versions}
    listed = np.empty(frames)
    differ = 0

    def restore(saved: list) -> None:
        for a, s in zip(state, saved):
            a[:] = s

    for t in range(SETTLE):
        r.step(walk[t])
    try:
        for t in range(frames):
            y = walk[SETTLE + t].astype(np.float64)
            saved = [a.copy() for a in state]
            order = list(versions) if t % 2 else list(versions)[::-1]
            best = dict.fromkeys(versions, np.inf)
            answers = {}
            for repeat in range(REPEATS):
                for name in order:
                    restore(saved)
                    for kernel, function in versions[name].items():
                        setattr(kernels, kernel, function)
                    start = time.perf_counter()
                    returns = r._sparse_filter_step(y, True, False)
                    best[name] = min(best[name], time.perf_counter() - start)
                    if repeat == REPEATS - 1:  # the answer: the returns, the filtered belief and its active list
                        n = r._counts[kernels.N_ACTIVE]
                        answers[name] = (returns, [r._alpha.copy(), r._z.copy(), r._active[:n].copy()])
                    if name == "this":
                        listed[t] = r._counts[kernels.N_TOUCHED]
                order.reverse()
            (returns_a, arrays_a), (returns_b, arrays_b) = answers.values()
            differ += returns_a != returns_b or not all(np.array_equal(a, b) for a, b in zip(arrays_a, arrays_b))
            for kernel, function in versions["this"].items():
                setattr(kernels, kernel, function)
            restore(saved)
            r.step(walk[SETTLE + t])
            for name in versions:
                times[name][t] = best[name] * 1e6
    finally:
        for kernel, function in versions["this"].items():
            setattr(kernels, kernel, function)
    return {"times": times, "listed": listed, "frames_differing": differ}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", required=True, metavar="REV", help="the commit whose kernels to compare with")
    ap.add_argument("--frames", type=int, default=400, help="frames timed (default 400, the bundled walk repeated)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        try:
            other = load_kernels(args.against, folder)
        except subprocess.CalledProcessError as e:
            print(f"kernels_side_by_side: git show {args.against}:models/runtime/kernels.py failed: {e.stderr.strip()}", file=sys.stderr)
            return 2
        got = compare(other, args.frames)
    fan = got["listed"] >= np.percentile(got["listed"], 90)
    report = {"against": args.against, "frames": args.frames, "settle": SETTLE, "frames_differing": got["frames_differing"]}
    for name, v in got["times"].items():
        report[name] = {"p50_us": round(float(np.percentile(v, 50)), 1), "p99_us": round(float(np.percentile(v, 99)), 1),
                        "light_p50_us": round(float(np.percentile(v[~fan], 50)), 1), "fan_out_p50_us": round(float(np.percentile(v[fan], 50)), 1)}
    if args.json:
        print(json.dumps(report))
    else:
        for name in got["times"]:
            r = report[name]
            label = "this checkout" if name == "this" else args.against
            print(f"{label:>14}: p50 {r['p50_us']:7.1f} us  p99 {r['p99_us']:7.1f}  light frames p50 {r['light_p50_us']:7.1f}  fan-out frames p50 {r['fan_out_p50_us']:7.1f}")
        print(f"frames where the two differ (the returns, the belief, its active list): {got['frames_differing']} of {args.frames}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
