"""Instructions per call of the HMM step's sparse kernels and of a whole step, counted by valgrind.

    python benchmarks/kernel_instructions.py [--model default] [--calls 200] [--json]

Counts instructions, not seconds: on a virtual machine whose speed wanders by 2x
within minutes, the one measure of the kernels that repeats run to run (the
same total for the same code and inputs). It does not see caches or memory:
time them with ``gaitcast bench`` and ``benchmarks/bench_cold_step.py``.

The script runs itself under ``valgrind --tool=callgrind`` with instrumentation
off, steps the reconstructor through 150 frames of the bundled walk, then turns
counting on for ``--calls`` calls of each kernel on that frame's state (and for
as many whole steps), dumping the count after each. ``update_sparse`` is called
after restoring the state it overwrites; the restoring alone is counted and
taken off. Needs valgrind (Debian: valgrind).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile

PHASES = ("predict_sparse", "restore", "update_sparse", "summarise_sparse", "step")


def count(model: str, calls: int) -> None:
    """The inner run (under callgrind): the calls, a dump after each phase."""
    import numpy as np

    from gaitcast.models.learning.hmm import HierarchicalModel
    from gaitcast.models.learning.training import TrainConfig, prepare_take
    from gaitcast.models.motion.samples import resolve_bvh, resolve_model
    from gaitcast.models.runtime import kernels
    from gaitcast.models.runtime.reconstructor import Reconstructor, RuntimeConfig

    walk = prepare_take(resolve_bvh("sample:walk"), 0, TrainConfig()).y
    r = Reconstructor(HierarchicalModel.load(resolve_model(model)), RuntimeConfig(estimator="hmm", forward="sparse"))
    r.warm_up()
    for t in range(150):
        r.step(walk[t])
    y, cfg, g = walk[150].astype(np.float64), r.config, len(r._segments)

    def predict() -> float:
        return kernels.predict_sparse(r._alpha, r._active, r._counts, *r._sparse_plan, *r._frame_moves, cfg.floor, max(cfg.beam, cfg.interior_beam),
                                      r._pred, r._touched, *r._sparse_scratch)

    top = predict()
    saved = [a.copy() for a in (r._alpha, r._active, r._counts, r._z)]

    def restore() -> None:
        for a, s in zip((r._alpha, r._active, r._counts, r._z), saved):
            a[:] = s

    def update() -> None:
        restore()
        kernels.update_sparse(top, r._pred, r._touched, r._counts, g, r._sparse_templates, r._start_templates, r._start_runs, y, r._inv_sigma,
                              r._sparse_row, r._log_det, cfg.beam, cfg.interior_beam, r._z, r._alpha, r._active)

    def summarise() -> None:
        kernels.summarise_sparse(r._alpha, r._active, r._counts, r._bounds, r._segment_of, r._start_phase, r._phase_runs, r._order, r._segment_mass,
                                 r._segment_best, cfg.weight_power, r._top, r._weights, r._cand_state, r._phase_posterior, False)

    update()
    summarise()
    frames = iter(np.tile(walk, (calls // len(walk) + 2, 1))[151:])
    run = {"predict_sparse": predict, "restore": restore, "update_sparse": update, "summarise_sparse": summarise, "step": lambda: r.step(next(frames))}
    pid = str(os.getpid())
    subprocess.run(["callgrind_control", "--instr=on", pid], capture_output=True, check=True)
    for phase in PHASES:
        for _ in range(calls):
            run[phase]()
        subprocess.run(["callgrind_control", f"--dump={phase}", pid], capture_output=True, check=True)
    subprocess.run(["callgrind_control", "--instr=off", pid], capture_output=True, check=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="default", help="bundled model name or .gcm path (default: default)")
    ap.add_argument("--calls", type=int, default=200, help="calls counted per kernel (default 200)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.inner:
        count(args.model, args.calls)
        return 0
    if shutil.which("valgrind") is None or shutil.which("callgrind_control") is None:
        print("kernel_instructions: needs valgrind and callgrind_control (Debian: apt install valgrind)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "callgrind.out")
        done = subprocess.run(["valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={out}",
                               sys.executable, "-P", os.path.abspath(__file__), "--inner", "--model", args.model, "--calls", str(args.calls)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            print(f"kernel_instructions: the counted run failed:\n{done.stderr[-2000:]}", file=sys.stderr)
            return 1
        totals = {}
        for path in glob.glob(out + ".*"):
            with open(path) as f:
                text = f.read()
            trigger = next(line for line in text.splitlines() if line.startswith("desc: Trigger"))
            phase = trigger.rsplit(" ", 1)[-1]
            totals[phase] = int(next(line for line in text.splitlines() if line.startswith(("summary:", "totals:"))).split()[1])
    if set(totals) != set(PHASES):
        print(f"kernel_instructions: callgrind dumped {sorted(totals)}, not {list(PHASES)}", file=sys.stderr)
        return 1
    per_call = {p: totals[p] / args.calls for p in PHASES}
    per_call["update_sparse"] -= per_call.pop("restore")
    result = {"model": args.model, "calls": args.calls, "instructions_per_call": {k: round(v) for k, v in per_call.items()}}
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result["instructions_per_call"].items():
            print(f"{k:18s} {v / 1e6:6.3f} M instructions a call")
    return 0


if __name__ == "__main__":
    sys.exit(main())
