"""Benchmark: the cost of one VMC bundle (protocol/vmc.py) against python-osc's builder.

    python benchmarks/bench_vmc.py [--frames 5000] [--json]

Both encode the same frame of the bundled default model's skeleton (21 bones):
``VmcEncoder.bundle`` (the layout built once per skeleton, numbers written per
frame) and the same bundle built message by message with python-osc's
``OscBundleBuilder`` (what the daemon would pay per frame with the library). The
two byte strings are compared first. Not a test: the numbers go into the closing
note of the issue that changes them.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.motion.samples import resolve_model
from gaitcast.protocol.vmc import VmcEncoder


def python_osc_bundle(enc: VmcEncoder, rot: np.ndarray, root: list[float], heading: float, t: float) -> bytes:
    """The same bundle through python-osc, one builder per message."""
    def message(address, args):
        m = OscMessageBuilder(address)
        for value, kind in args:
            m.add_arg(value, kind)
        return m.build()

    def pose(p, q):  # q (w, x, y, z) in Unity's frame already
        return [(float(p[0]), "f"), (float(p[1]), "f"), (float(p[2]), "f"), (float(q[1]), "f"), (float(q[2]), "f"), (float(q[3]), "f"), (float(q[0]), "f")]

    b = OscBundleBuilder(IMMEDIATELY)
    b.add_content(message("/VMC/Ext/OK", [(1, "i"), (3, "i"), (0, "i"), (1, "i")]))
    b.add_content(message("/VMC/Ext/T", [(t, "f")]))
    half = 0.5 * heading
    b.add_content(message("/VMC/Ext/Root/Pos", [("root", "s"), *pose([-root[0], 0.0, root[2]], [np.cos(half), 0.0, -np.sin(half), 0.0])]))
    for j, name in enc.bones:
        p = [0.0, root[1], 0.0] if j == enc.root else enc.local_positions[j]
        w, x, y, z = rot[j]
        b.add_content(message("/VMC/Ext/Bone/Pos", [(name, "s"), *pose(p, [w, x, -y, -z])]))
    return b.build().dgram


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=5000)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    model = HierarchicalModel.load(resolve_model("default"))
    enc = VmcEncoder(model.meta["humanoid"]["bones"], model.arrays["skeleton_offsets"], 0)
    rng = np.random.default_rng(0)
    rot = rng.normal(size=(len(enc.bones), 4))
    rot /= np.linalg.norm(rot, axis=1, keepdims=True)
    root, heading, t = [1.0, 0.9, 2.0], 0.3, 12.5
    ours = bytes(enc.bundle(rot, root, heading, t))
    assert ours == python_osc_bundle(enc, rot, root, heading, t), "the two encoders disagree"
    out = {"bones": len(enc.bones), "bytes": len(ours)}
    for name, work in (("gaitcast_us", lambda: enc.bundle(rot, root, heading, t)), ("python_osc_us", lambda: python_osc_bundle(enc, rot, root, heading, t))):
        for _ in range(100):
            work()
        times = np.empty(args.frames)
        for i in range(args.frames):
            t0 = time.perf_counter_ns()
            work()
            times[i] = (time.perf_counter_ns() - t0) / 1e3
        out[name] = {"p50": round(float(np.percentile(times, 50)), 1), "p99": round(float(np.percentile(times, 99)), 1)}
    print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))


if __name__ == "__main__":
    main()
