"""``gaitcast demo``: the whole product on one machine, no sensor needed.

Starts three real processes: the 3-Space emulator on a pty replaying a bundled take
(its IMU synthesised from the motion capture, as training does), the daemon on the
default model reading that pty over pyserial, and the browser viewer (its URL is
printed). This process subscribes too and, at the end (``--duration`` or Ctrl-C),
prints a summary: frames received, their rate, the latency from a sample's arrival
at the daemon to the frame's arrival here (p50, p99), the phases seen, frames
missed. ``--headless`` skips the viewer; ``--json`` prints the summary as one JSON
object with at least ``frames``, ``rate_hz``, ``latency_ms_p50``,
``latency_ms_p99`` and ``phases_seen``.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time

from gaitcast.argtypes import port, positive_float
from gaitcast.children import Child
from gaitcast.errors import GaitcastError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bvh", default="sample:walk", help="take the emulator replays (default: the bundled walk)")
    p.add_argument("--model", default="default", help="model file (default: the bundled one)")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds (default: at Ctrl-C)")
    p.add_argument("--headless", action="store_true", help="no viewer")
    p.add_argument("--port", type=port, default=8080, help="viewer port on 127.0.0.1 (default 8080; 0: a free one)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    return p


def percentile(values: list[float], q: float) -> float:
    """The nearest-rank ``q``-th percentile (0-100) of ``values`` (0 if empty)."""
    if not values:
        return 0.0
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))]


def main(argv: list[str] | None = None) -> int:
    from gaitcast.clients.subscriber import PoseFrame, Subscriber

    args = build_parser().parse_args(argv)
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    say = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    children: list[Child] = []
    frames = missed = 0
    latencies: list[float] = []
    daemon_latencies: list[float] = []
    phases: list[str] = []
    confidences: list[float] = []
    first = last = None
    try:
        emulator = Child("emulate", ["--bvh", args.bvh])
        children.append(emulator)
        say(f"emulator: a 3-Space replaying {args.bvh} on {emulator.line}")
        daemon = Child("run", ["--serial-url", emulator.line, "--model", args.model, "--bind", "tcp://127.0.0.1:*", "--control", "tcp://127.0.0.1:*", "--subject", "demo"])
        children.append(daemon)
        endpoint = daemon.address
        say(f"daemon: model {args.model}, publishing on {endpoint}")
        if not args.headless:
            viewer = Child("view", ["--endpoint", endpoint, "--port", str(args.port)])
            children.append(viewer)
            say(f"viewer: open {viewer.address} in a browser")
        say("Ctrl-C stops the demo" if args.duration is None else f"running for {args.duration:g} s")
        start = time.monotonic()
        with Subscriber(endpoint) as sub:
            try:
                while not stop and (args.duration is None or time.monotonic() - start < args.duration):
                    if any(c.process.poll() is not None for c in children):
                        dead = next(c for c in children if c.process.poll() is not None)
                        raise dead.failure("exited")
                    out = sub.receive(timeout=0.2)
                    if not isinstance(out, PoseFrame):
                        continue
                    frames += 1
                    missed += out.missed
                    first = first or out
                    last = out
                    latencies.append(out.latency_ms)
                    daemon_latencies.append((out.fields["t_publish_ns"] - out.fields["t_capture_ns"]) / 1e6)
                    confidences.append(out.confidence)
                    if out.phase_name not in phases:
                        phases.append(out.phase_name)
            except KeyboardInterrupt:
                pass
    finally:
        for child in reversed(children):
            child.stop()
    span = (last.received_ns - first.received_ns) / 1e9 if frames > 1 else 0.0
    summary = {
        "frames": frames,
        "rate_hz": round((frames - 1) / span, 2) if span > 0 else 0.0,
        "latency_ms_p50": round(percentile(latencies, 50), 3),
        "latency_ms_p99": round(percentile(latencies, 99), 3),
        "daemon_latency_ms_p50": round(percentile(daemon_latencies, 50), 3),
        "daemon_latency_ms_p99": round(percentile(daemon_latencies, 99), 3),
        "phases_seen": phases,
        "missed": missed,
        "confidence_mean": round(sum(confidences) / len(confidences), 3) if confidences else 0.0,
        "distance_m": round(sum((a - b) ** 2 for a, b in zip(last.fields["root_position"], first.fields["root_position"])) ** 0.5, 2) if frames else 0.0,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"\n{frames} frames at {summary['rate_hz']} Hz, {missed} missed; latency sample -> client p50 "
              f"{summary['latency_ms_p50']} ms, p99 {summary['latency_ms_p99']} ms; mean confidence {summary['confidence_mean']}; "
              f"walked {summary['distance_m']} m")
        print(f"phases seen ({len(phases)}): {', '.join(phases)}")
    if frames == 0:
        raise GaitcastError("no frames arrived from the daemon")
    return 0

