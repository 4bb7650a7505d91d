"""``gaitcast bench``: how fast the runtime is, by model size (the paper's Table 2).

    gaitcast bench                  # a table beside the paper's figures
    gaitcast bench --json           # one JSON object
    gaitcast bench --bundled-only   # the bundled models only (no training, no data folder)

Each bundled model is timed with each runtime estimator (``bundled`` rows:
``{"model", "estimator", "states", "p50_us", "p99_us"}``; the estimator is the
HMM forward pass, ``hmm``, or the learned estimator, ``learned``, for a model that
carries one: a step of the network, its pose features, root motion and forward
kinematics). An HMM row's ``p50_us`` and ``p99_us`` are the sparse forward step's
(the default, ``RuntimeConfig.forward``); ``dense_p50_us`` and ``dense_p99_us`` are
the dense step's on the same frames, timed in alternating blocks of frames so
that both see the same machine; ``active_p50`` and ``active_max`` count the states
holding mass after a step. The model-size rows (``inference``) carry the same.

Models of 500 to 10,000 training frames are trained here from real takes
(walking; walking and running; then turns and standing takes too, where the
paper's table has jumps and hops, which the Bandai set lacks), the 100,000- and
1,000,000-frame models are the bundled default model and ten copies of it.
Per-frame latency is one :meth:`Reconstructor.step` with the default
configuration (forward pass, top-K interpolation with regression, root motion
and forward kinematics; foot clean-up and blending are off by default) on one
core, over the IMU features of a real walking take. Warm-up is measured in a
fresh process from start to a warmed reconstructor (imports, model load,
kernel compilation from an empty numba cache: cold; loading that cache: cached).
``rss_mb`` is the peak resident memory of the benchmark.

``machine``: the same timing, in the same run (after the rows), of a fixed
numba loop (150,000 dependent multiply-adds, the same every call): its p50
tells how fast the machine runs this hour (a virtual machine's speed wanders),
its p99 the tail the machine itself adds to work that never varies, which no
kernel can remove (the README's "How fast" gives it for its machine).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np
from numba import njit

from gaitcast.children import python_command
from gaitcast.errors import DataError
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.motion.samples import BUNDLED_MODELS, resolve_bvh, resolve_model
from gaitcast.models.progress import progress
from gaitcast.models.runtime.reconstructor import Reconstructor, RuntimeConfig, available_estimators

# frames -> (motion set, seconds) from method.md section 9, Table 2 (i7-6700).
PAPER = {500: ("W", 0.025), 1000: ("W", 0.039), 2000: ("W", 0.073), 4000: ("W", 0.124), 5000: ("W-R", 0.292), 10000: ("W-R-J-H", 0.758)}
SMALL = (500, 1000, 2000, 4000, 5000, 10000)
LARGE = (100_000, 1_000_000)
_PATTERNS = {"W": ("_walk_",), "W-R": ("_walk_", "_run_"), "W-R-J-H": ("_walk_", "_run_", "_walk-turn-", "-hands_")}

_WARMUP_CHILD = """
import sys, time
t = time.perf_counter()
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.runtime.reconstructor import Reconstructor
Reconstructor(HierarchicalModel.load(sys.argv[1])).warm_up()
print(time.perf_counter() - t)
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=os.environ.get("GAITCAST_DATA", os.path.join("..", "shared", "data")), help="motion-capture folder with bandai-namco-2/ (default $GAITCAST_DATA or ../shared/data)")
    p.add_argument("--frames", type=int, default=600, help="frames timed per model (default 600)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--bundled-only", action="store_true", help="time the bundled models only (no model-size sweep, no data folder needed)")
    return p


def small_model(files: list[str], frames: int, base: HierarchicalModel) -> HierarchicalModel:
    """A model trained on the first takes of ``files`` adding up to ``frames``."""
    from gaitcast.models.learning.training import TrainConfig, build_model, prepare_take

    takes, total = [], 0
    per_file = max(60, frames // max(1, len(files)))
    for i, path in enumerate(files):
        take = prepare_take(path, i, TrainConfig())
        take.y, take.x, take.shape = take.y[:per_file], take.x[:per_file], take.shape[:per_file]
        take.segments = [s for s in take.segments if s.stop <= per_file]
        takes.append(take)
        total += len(take.y)
        if total >= frames:
            break
    model = build_model(takes, TrainConfig(), base.transitions)
    model.arrays["emission_sigma"] = base.arrays["emission_sigma"]
    model.meta["k_segments"] = base.meta["k_segments"]
    model.meta["validation"] = base.meta.get("validation", {})  # the same emission widths at runtime
    model.meta["summary"] = {"frames": total}
    return model


BLOCK = 30
"""Frames each forward step is timed on before the other's turn (:func:`time_steps`)."""


def time_steps(model: HierarchicalModel, y: np.ndarray, estimator: str = "hmm") -> dict[str, float]:
    """``p50_us`` and ``p99_us`` of one :meth:`Reconstructor.step` over ``y`` (F,
    D) with ``estimator``, after warm-up.

    For the HMM those of the sparse forward step, and ``dense_p50_us`` and
    ``dense_p99_us`` of the dense one: two reconstructors step through the
    frames in turns of :data:`BLOCK` frames (the same frames, the same load on
    the machine). ``active_p50`` and ``active_max``: the states holding mass after
    each step, counted in a run of their own (the count reads every state).
    """
    forwards = ("sparse", "dense") if estimator == "hmm" else ("sparse",)
    recs = [Reconstructor(model, RuntimeConfig(estimator=estimator, forward=forward)) for forward in forwards]
    for rec in recs:
        rec.warm_up()
    seconds = np.empty((len(recs), len(y)))
    for first in range(0, len(y), BLOCK):
        for r, rec in enumerate(recs):
            for t in range(first, min(first + BLOCK, len(y))):
                start = time.perf_counter()
                rec.step(y[t])
                seconds[r, t] = time.perf_counter() - start
    row = {}
    for r, prefix in enumerate(("", "dense_")[: len(recs)]):
        row.update({f"{prefix}p{q}_us": round(float(np.percentile(seconds[r], q)) * 1e6, 1) for q in (50, 99)})
    if estimator == "hmm":
        rec = recs[0]
        rec.reset()
        active = np.empty(len(y))
        for t in range(len(y)):
            rec.step(y[t])
            active[t] = rec.active_states
        row.update(active_p50=int(np.percentile(active, 50)), active_max=int(active.max()))
    return row


MACHINE_WORK = 150_000
"""Dependent multiply-adds in :func:`machine_tail`'s loop (one after the other, so
no compiler can shorten it)."""


@njit(cache=True)
def _fixed_work(x: np.ndarray, rounds: int) -> float:
    """``rounds`` passes of dependent multiply-adds over ``x``: the same work every call."""
    s = 0.0
    for _ in range(rounds):
        for i in range(x.shape[0]):
            s = s * 0.5 + x[i]
    return s


def machine_tail(frames: int) -> dict[str, float]:
    """``p50_us``, ``p99_us`` and ``p99_over_p50`` of ``frames`` back-to-back calls
    of a fixed loop (:data:`MACHINE_WORK` multiply-adds), timed as
    :func:`time_steps` times a step (module docstring: ``machine``)."""
    x = np.random.default_rng(0).random(1000)
    rounds = MACHINE_WORK // len(x)
    _fixed_work(x, 1)
    seconds = np.empty(frames)
    for t in range(frames):
        start = time.perf_counter()
        _fixed_work(x, rounds)
        seconds[t] = time.perf_counter() - start
    p50, p99 = (float(np.percentile(seconds, q)) * 1e6 for q in (50, 99))
    return {"p50_us": round(p50, 1), "p99_us": round(p99, 1), "p99_over_p50": round(p99 / p50, 2)}


def warmup_seconds(model_path: str) -> dict:
    """Kernel warm-up in fresh processes: an empty numba cache, then that cache."""
    with tempfile.TemporaryDirectory(prefix="gaitcast-numba-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        run = lambda: float(subprocess.run(python_command("-c", _WARMUP_CHILD, model_path), env=env, check=True, capture_output=True, text=True).stdout.split()[-1])  # noqa: E731
        cold = run()
        return {"cold": round(cold, 2), "cached": round(run(), 2)}


SETTLE = 10
"""Steps after a reset before the HMM's belief has settled (the benchmarks that
leave them out: the first predicts from the uniform belief over every state, the
next few from one still spread over thousands of states)."""


def walk_features(frames: int) -> np.ndarray:
    """The input every step is timed on: the IMU features of the bundled walk (a
    Bandai-Namco take the default never saw), repeated to ``frames``; (frames, D)."""
    from gaitcast.models.learning.training import TrainConfig, prepare_take

    probe = prepare_take(resolve_bvh("sample:walk"), 0, TrainConfig())
    return np.tile(probe.y, (int(np.ceil(frames / len(probe.y))), 1))[:frames]


def bundled_rows(y: np.ndarray, default: HierarchicalModel) -> list[dict]:
    """One row per bundled model and runtime estimator, timed over ``y`` (F, D)
    (``default``: the bundled default, loaded already)."""
    rows = []
    for name in BUNDLED_MODELS:
        model = default if name == "default" else HierarchicalModel.load(resolve_model(name))
        for estimator in available_estimators(model):
            rows.append({"model": name, "estimator": estimator, "states": model.num_states, **time_steps(model, y, estimator)})
    return rows


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    default_path = resolve_model("default")
    base = HierarchicalModel.load(default_path)
    y = walk_features(args.frames)
    bundled = bundled_rows(y, base)
    bvh_dir = os.path.join(args.data, "bandai-namco-2", "bvh")
    files = sorted(glob.glob(os.path.join(bvh_dir, "*.bvh")))
    if not files and not args.bundled_only:
        raise DataError(f"{bvh_dir}: no BVH takes (the small models are trained from them; set --data or GAITCAST_DATA, or --bundled-only)")
    rows = []
    sizes = [] if args.bundled_only else [("small", n) for n in SMALL] + [("large", n) for n in LARGE]
    for kind, n in progress(sizes, desc="benchmarking", unit="model", enabled=not args.json and sys.stderr.isatty()):
        if kind == "small":
            pool = [f for f in files if any(p in os.path.basename(f) for p in _PATTERNS[PAPER[n][0]])]
            # Round-robin over the motion kinds, so W-R-J-H really holds all of them.
            groups = [[f for f in pool if p in os.path.basename(f)] for p in _PATTERNS[PAPER[n][0]]]
            ordered = [f for tup in zip(*groups) for f in tup]
            model = small_model(ordered, n, base)
        else:
            copies = max(1, int(np.ceil(n / base.meta["summary"]["frames"])))
            model = base.tiled(copies) if copies > 1 else base
        row = {
            "frames": int(model.meta.get("summary", {}).get("frames", n)),
            "nominal_frames": n,
            "states": model.num_states,
            "segments": int(len(model.arrays["segment_start"])),
            **time_steps(model, y),
        }
        if n in PAPER:
            row["paper_s"] = PAPER[n][1]
            row["paper_motions"] = PAPER[n][0]
        rows.append(row)
        del model
    report = {"bundled": bundled, "inference": rows, "machine": machine_tail(args.frames), "warmup_s": warmup_seconds(default_path), "rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1), "frames_timed": args.frames}
    if args.json:
        json.dump(report, sys.stdout)
        sys.stdout.write("\n")
        return 0
    dense = lambda r: f"{r['dense_p50_us']:>10.1f}{r['dense_p99_us']:>10.1f}{r['active_p50']:>9}" if "dense_p50_us" in r else f"{'':>29}"  # noqa: E731
    print("HMM rows: the sparse forward step, then the dense one on the same frames; active: states with mass after a step (median)")
    print(f"{'model':>10}{'estimator':>10}{'states':>9}{'p50 us':>10}{'p99 us':>10}{'dense p50':>10}{'dense p99':>10}{'active':>9}")
    for r in bundled:
        print(f"{r['model']:>10}{r['estimator']:>10}{r['states']:>9}{r['p50_us']:>10.1f}{r['p99_us']:>10.1f}{dense(r)}")
    if rows:
        print(f"\n{'frames':>9}{'states':>9}{'segments':>9}{'p50 us':>10}{'p99 us':>10}{'dense p50':>10}{'dense p99':>10}{'active':>9}   paper (i7-6700, per pose)")
    for r in rows:
        paper = f"{r['paper_s'] * 1e6:>9.0f} us ({r['paper_motions']})" if "paper_s" in r else ""
        print(f"{r['frames']:>9}{r['states']:>9}{r['segments']:>9}{r['p50_us']:>10.1f}{r['p99_us']:>10.1f}{dense(r)}   {paper}")
    m = report["machine"]
    print(f"this machine, a fixed loop ({MACHINE_WORK:,} multiply-adds) timed the same way: p50 {m['p50_us']:.1f} us, p99 {m['p99_us']:.1f} us ({m['p99_over_p50']}x)")
    w = report["warmup_s"]
    print(f"kernel warm-up: {w['cold']} s with an empty numba cache, {w['cached']} s cached; peak RSS {report['rss_mb']} MB")
    return 0
