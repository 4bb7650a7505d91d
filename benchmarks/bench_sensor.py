"""Benchmark: the driver on each protocol generation (2.x: gaitcast's own codec;
firmware 3: Yost's official API), at several rates and on a faulty line.

    python benchmarks/bench_sensor.py [--seconds 10] [--rates 200 500 1000] [--fault-seeds 5] [--json]

Real processes and a real pty: ``gaitcast emulate --firmware F`` and the driver
(:class:`ThreeSpaceSensor`) in this process. Reported per generation and rate:

- ``received``: samples received / samples the sensor produced over the same span;
- ``cpu_percent``: this process's CPU time over the run (the reader thread does
  nearly all of it: the main thread only sleeps in ``read``), % of one core;
- ``connect_s``: from ``start()`` to streaming (includes detection).

And on the fault test's line (0.5 % bytes corrupted, 0.1 % dropped, garbage at
connect, a session already streaming), per seed: seconds to connect and the share
of samples received. Not a test: numbers go into the closing note.
"""

from __future__ import annotations

import argparse
import json
import time

from gaitcast.children import Child
from gaitcast.daemon.sensor import SensorState, ThreeSpaceSensor

FAULTS = ["--corrupt-rate", "0.005", "--drop-rate", "0.001", "--garbage-at-connect", "--already-streaming"]


def run(firmware: str, rate: float, seconds: float, extra: list[str] | None = None) -> dict:
    emulator = Child("emulate", ["--firmware", firmware, "--rate", str(rate), *(extra or [])])
    try:
        sensor = ThreeSpaceSensor(emulator.line, rate=rate)
        t0 = time.monotonic()
        sensor.start()
        if not sensor.wait_for_state(SensorState.STREAMING, 60.0):
            sensor.stop()
            return {"error": sensor.last_error}
        connect = time.monotonic() - t0
        cpu0, wall0 = time.process_time(), time.monotonic()
        times = []
        while time.monotonic() - wall0 < seconds:
            times += [s.sensor_time for s in sensor.read(timeout=0.1)]
        cpu = time.process_time() - cpu0
        wall = time.monotonic() - wall0
        counters = sensor.counters
        sensor.stop()
    finally:
        emulator.stop()
    produced = int(round((times[-1] - times[0]) * rate)) + 1
    return {
        "received": round(len(times) / produced, 5),
        "cpu_percent": round(100 * cpu / wall, 1),
        "connect_s": round(connect, 2),
        "resyncs": counters.resyncs,
        "gaps": counters.gaps,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--rates", type=float, nargs="+", default=[200.0, 500.0, 1000.0])
    p.add_argument("--fault-seeds", type=int, default=5)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    results: dict = {}
    for firmware in ("2", "3"):
        rows = {f"{rate:g} Hz": run(firmware, rate, args.seconds) for rate in args.rates}
        rows["faults"] = [run(firmware, 200.0, min(args.seconds, 5.0), FAULTS + ["--seed", str(seed)]) for seed in range(args.fault_seeds)]
        results[f"firmware {firmware}"] = rows
        if not args.json:
            for name, row in rows.items():
                for r in row if isinstance(row, list) else [row]:
                    print(f"firmware {firmware} {name:>8}: {r}", flush=True)
    if args.json:
        print(json.dumps(results))


if __name__ == "__main__":
    main()
