"""Benchmark: how long the daemon takes from SIGTERM to its exit.

    python benchmarks/stop_time.py [--runs 3] [--json]

Starts an emulator (200 Hz, the bundled walk) and, ``runs`` times, a daemon on it
(`gaitcast run`, no control channel); once the daemon streams and a few seconds
have passed it sends SIGTERM and times the exit, and when the daemon logged
``stopped after`` (the end of its own shutdown: sensor, sockets, recording). The
rest is the process ending. Seconds per run.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import threading
import time

from gaitcast.children import python_command


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    emulator = subprocess.Popen(python_command("-m", "gaitcast", "emulate", "--bvh", "sample:walk", "--rate", "200"), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    runs = []
    try:
        tty = emulator.stdout.readline().strip()
        for _ in range(args.runs):
            daemon = subprocess.Popen(
                python_command("-m", "gaitcast", "run", "--serial-url", tty, "--bind", "tcp://127.0.0.1:*", "--control", "", "--rate", "200", "--subject", "stop"),
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            )
            lines: list[tuple[float, str]] = []
            reader = threading.Thread(target=lambda: lines.extend((time.monotonic(), line) for line in daemon.stderr), daemon=True)
            reader.start()
            deadline = time.monotonic() + 120
            while not any("sensor streaming" in line for _, line in lines) and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(3.0)
            sent = time.monotonic()
            daemon.send_signal(signal.SIGTERM)
            code = daemon.wait(timeout=30)
            ended = time.monotonic()
            reader.join(2)
            closed = next((t for t, line in lines if "stopped after" in line), float("nan"))
            runs.append({"exit_s": round(ended - sent, 3), "shutdown_s": round(closed - sent, 3), "code": code})
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)
    if args.json:
        print(json.dumps({"runs": runs}))
    else:
        for r in runs:
            print(f"SIGTERM to exit {r['exit_s']:.3f} s (its own shutdown {r['shutdown_s']:.3f} s), exit code {r['code']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
