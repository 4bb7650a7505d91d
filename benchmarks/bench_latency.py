"""Benchmark: the daemon's latency with 1 and with 50 subscribers.

    python benchmarks/bench_latency.py [--seconds 20] [--subscribers 1 50] [--json]

Real processes: the emulator on a pty at 200 Hz, ``gaitcast run`` on the default
model, and N SUB sockets in this process (all read, so none is slow). Reported per
N, over every pose received:

- ``daemon``: from the arrival at the host of the sample that completed a frame
  (the driver's read) to the frame leaving the XPUB socket (``t_publish_ns -
  t_capture_ns``, both stamped by the daemon);
- ``end_to_end``: from that arrival to the frame's receipt by a subscriber here
  (same host clock);
- the daemon's own ``status`` figures (inference time, and latency measured after
  the send returned).

Not a test: numbers go into the closing note of the issue that changes them.
"""

from __future__ import annotations

import argparse
import json
import time

import zmq

from gaitcast.children import Child
from gaitcast.cmd_demo import percentile
from gaitcast.protocol import wire


def percentiles(values: list[float]) -> dict[str, float]:
    return {"p50": round(percentile(values, 50), 3), "p99": round(percentile(values, 99), 3), "max": round(max(values), 3), "n": len(values)}


def run(subscribers: int, seconds: float) -> dict:
    emulator = Child("emulate", ["--bvh", "sample:walk", "--rate", "200"])
    daemon = None
    ctx = zmq.Context()
    socks = []
    try:
        daemon = Child("run", ["--serial-url", emulator.line, "--bind", "tcp://127.0.0.1:*", "--control", "", "--subject", "bench"])
        endpoint = daemon.address
        poller = zmq.Poller()
        for _ in range(subscribers):
            s = ctx.socket(zmq.SUB)
            s.setsockopt(zmq.LINGER, 0)
            s.setsockopt(zmq.SUBSCRIBE, b"gaitcast/")
            s.connect(endpoint)
            poller.register(s, zmq.POLLIN)
            socks.append(s)
        daemon_ms, e2e_ms, status = [], [], {}
        seqs: dict[int, list[int]] = {i: [] for i in range(subscribers)}
        index = {s: i for i, s in enumerate(socks)}
        settle = time.monotonic() + 3.0  # first frames after start-up are not steady state
        end = settle + seconds
        while time.monotonic() < end:
            for sock, _ in poller.poll(100):
                while True:
                    try:
                        parts = sock.recv_multipart(zmq.NOBLOCK)
                    except zmq.Again:
                        break
                    now = time.time_ns()
                    msg = wire.decode(parts)
                    if time.monotonic() < settle:
                        continue
                    if msg.kind == "pose":
                        f = msg.fields
                        seqs[index[sock]].append(f["seq"])
                        daemon_ms.append((f["t_publish_ns"] - f["t_capture_ns"]) / 1e6)
                        e2e_ms.append((now - f["t_capture_ns"]) / 1e6)
                    elif msg.kind == "status":
                        status = msg.fields
        missed = sum(max(q) - min(q) + 1 - len(q) for q in seqs.values() if q)
        return {
            "subscribers": subscribers,
            "seconds": seconds,
            "frames_per_subscriber": round(sum(len(q) for q in seqs.values()) / subscribers, 1),
            "missed": missed,
            "daemon_ms": percentiles(daemon_ms),
            "end_to_end_ms": percentiles(e2e_ms),
            "status": {k: status.get(k) for k in ("inference_ms_p50", "inference_ms_p99", "latency_ms_p50", "latency_ms_p99", "stage_ms_p50", "stage_ms_p99", "output_rate_hz", "subscribers")},
        }
    finally:
        for s in socks:
            s.close(0)
        ctx.term()
        if daemon is not None:
            daemon.stop()
        emulator.stop()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--subscribers", type=int, nargs="+", default=[1, 50])
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    results = [run(n, args.seconds) for n in args.subscribers]
    if args.json:
        print(json.dumps(results, indent=2))
        return
    for r in results:
        d, e, s = r["daemon_ms"], r["end_to_end_ms"], r["status"]
        print(f"{r['subscribers']:3d} subscribers: sample -> sent p50 {d['p50']} ms, p99 {d['p99']} ms (max {d['max']}); "
              f"sample -> received p50 {e['p50']} ms, p99 {e['p99']} ms; inference p50 {s['inference_ms_p50']} ms, "
              f"p99 {s['inference_ms_p99']} ms; {r['frames_per_subscriber']} frames each, {r['missed']} missed")
        budget = ", ".join(f"{k} {s['stage_ms_p50'].get(k, 0):.3f}/{s['stage_ms_p99'].get(k, 0):.3f}" for k in s.get("stage_ms_p50", {}))
        print(f"    daemon budget p50/p99 ms: {budget}")


if __name__ == "__main__":
    main()
