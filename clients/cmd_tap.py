"""``gaitcast tap``: subscribe to daemons (or a broker) and print what arrives.

A live table, one line per pose (subject, seq, phase, confidence, foot contacts,
root position, latency, flags) and a line per status message; with ``--json`` one
JSON object per pose instead (decoded, rotations as a list of [w, x, y, z]). A
summary goes to stderr at the end: frames, frames missed in gaps, bad messages.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time

from gaitcast.argtypes import positive_float, positive_int, subject_id
from gaitcast.clients.subscriber import PoseFrame, Subscriber
from gaitcast.protocol.wire import Message


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast tap", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--endpoint", action="append", help="daemon or broker endpoint; repeat for several (default tcp://127.0.0.1:5555)")
    p.add_argument("--subject", type=subject_id, help="only this subject")
    p.add_argument("--count", type=positive_int, help="stop after this many poses")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds")
    p.add_argument("--json", action="store_true", help="one JSON object per pose on stdout")
    p.add_argument("--server-key", help="CURVE: the daemon's public key file")
    p.add_argument("--client-key", help="CURVE: this client's secret key file")
    return p


def frame_json(frame: PoseFrame) -> dict:
    """A pose as plain JSON data (what ``--json`` prints per line)."""
    r = frame.rotations
    out = {k: v for k, v in frame.fields.items() if not isinstance(v, (bytes, bytearray))}
    out.update(
        subject=frame.subject,
        phase_name=frame.phase_name,
        rotations=[[round(r[i + c], 6) for c in range(4)] for i in range(0, len(r), 4)],
        posterior=[round(v, 6) for v in frame.posterior],
        missed=frame.missed,
        latency_ms=round(frame.latency_ms, 3),
    )
    return out


def _row(frame: PoseFrame) -> str:
    f = frame.fields
    x, y, z = f["root_position"]
    left, right = f["contacts"]
    return (f"{frame.subject:>8} {frame.seq:7d}  {frame.phase_name:<18} conf {frame.confidence:4.2f}  "
            f"feet {'L' if left > 0.5 else '.'}{'R' if right > 0.5 else '.'}  root {x:7.2f} {y:5.2f} {z:7.2f}  "
            f"{frame.latency_ms:6.2f} ms  flags {f['flags']}" + (f"  missed {frame.missed}" if frame.missed else ""))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    start = time.monotonic()
    poses = 0
    with Subscriber(args.endpoint or ["tcp://127.0.0.1:5555"], args.subject, server_key=args.server_key, client_key=args.client_key) as sub:
        try:
            while not stop and (args.count is None or poses < args.count):
                left = None if args.duration is None else args.duration - (time.monotonic() - start)
                if left is not None and left <= 0:
                    break
                out = sub.receive(timeout=0.2 if left is None else min(0.2, left))
                if isinstance(out, PoseFrame):
                    poses += 1
                    print(json.dumps(frame_json(out)) if args.json else _row(out), flush=True)
                elif isinstance(out, Message) and out.kind == "status" and not args.json:
                    s = out.fields
                    print(f"{out.subject:>8} status {s['state']}: in {s['input_rate_hz']:.0f} Hz, out {s['output_rate_hz']:.1f} Hz, "
                          f"latency p99 {s['latency_ms_p99']:.2f} ms, corrupt {s['corrupt']}, reconnects {s['reconnects']}", flush=True)
        except KeyboardInterrupt:
            pass
        c = sub.counters
    print(f"tap: {poses} poses, {c.missed} missed in gaps, {c.bad} bad messages skipped, {c.restarts} daemon restarts", file=sys.stderr)
    return 0
