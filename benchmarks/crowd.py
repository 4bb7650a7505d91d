"""Crowd rig on one machine: N emulators, N daemons, one broker, one client.

    python benchmarks/crowd.py [--daemons 16] [--seconds 60] [--rate 200] [--members 0] [--json]

Every process is real: each emulator replays the bundled walk on its own pty at
200 Hz, each daemon (bundled model) reads one, the broker connects to all daemons,
and this process subscribes to ``gaitcast/`` at the broker. Reported:

- per subject: frames received in the window, the rate, frames missed (seq gaps);
- per daemon: CPU (user + system time over the window / wall time, % of one core)
  and memory (RSS; PSS, the share of pages shared between the daemons, which is
  what N daemons cost together divided by N; USS, its private pages);
- timing: the jitter of ``t_sample_ns`` (each frame's instant through its daemon's
  sensor-clock map) against each daemon's ideal 30 Hz grid (a line fitted to it
  over seq), i.e. how well a client can align frames of different pedestrians by
  their host timestamps, on one clock; across PCs add the offset between their
  clocks (NTP on a LAN: about 0.1 to 1 ms; PTP: microseconds). Beside it the same
  for ``t_capture_ns`` (the arrival of the sample completing each frame), which
  carries the host's scheduling delays.

Not a test: the numbers go into the closing note of the operations issue.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import numpy as np

from gaitcast.children import Child
from gaitcast.clients.subscriber import PoseFrame, Subscriber

TICKS = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def memory_mb(pid: int) -> dict[str, float]:
    out = {}
    with open(f"/proc/{pid}/smaps_rollup") as f:
        for line in f:
            key, _, rest = line.partition(":")
            if key in ("Rss", "Pss", "Private_Clean", "Private_Dirty"):
                out[key] = int(rest.split()[0]) / 1024
    return {"rss": round(out["Rss"], 1), "pss": round(out["Pss"], 1), "uss": round(out["Private_Clean"] + out["Private_Dirty"], 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--daemons", type=int, default=16)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--rate", type=float, default=200.0, help="the sensors' native rate, Hz (default 200)")
    p.add_argument("--members", type=int, default=0, help="[runtime] members of every daemon: the learned estimator's ensemble members run (default 0: all the model holds)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    config = tempfile.NamedTemporaryFile("w", suffix=".toml", prefix="crowd-", delete=False)
    with config:
        config.write(f"[runtime]\nmembers = {args.members}\n")
    children: list[Child] = []
    daemons: list[Child] = []
    try:
        endpoints = []
        t_start = time.monotonic()
        for i in range(args.daemons):
            emu = Child("emulate", ["--bvh", "sample:walk", "--rate", f"{args.rate:g}", "--seed", str(i)])
            children.append(emu)
            d = Child("run", ["--serial-url", emu.line, "--bind", "tcp://127.0.0.1:*",
                              "--control", "", "--rate", f"{args.rate:g}", "--subject", f"ped{i:02d}", "--config", config.name])
            children.append(d)
            daemons.append(d)
            endpoints.append(d.address)
        started_s = time.monotonic() - t_start
        broker = Child("broker", [arg for e in endpoints for arg in ("--daemon", e)] + ["--bind", "tcp://127.0.0.1:*"])
        children.append(broker)
        frames: dict[str, list[tuple[int, int]]] = {}
        with Subscriber(broker.address) as sub:
            settle = time.monotonic() + 3.0
            while time.monotonic() < settle:
                sub.receive(timeout=0.1)
            cpu0 = {d.process.pid: cpu_seconds(d.process.pid) for d in daemons}
            t0 = time.monotonic()
            while time.monotonic() - t0 < args.seconds:
                out = sub.receive(timeout=0.5)
                if isinstance(out, PoseFrame):
                    frames.setdefault(out.subject, []).append((out.seq, int(out.fields["t_capture_ns"]), int(out.fields["t_sample_ns"])))
            wall = time.monotonic() - t0
            cpu = {pid: (cpu_seconds(pid) - c) / wall * 100 for pid, c in cpu0.items()}
            missed_by_client = sub.counters.missed
        memory = [memory_mb(d.process.pid) for d in daemons]
    finally:
        for c in reversed(children):
            c.stop()
        os.unlink(config.name)
    subjects = {}
    jitter: dict[str, list[np.ndarray]] = {"capture": [], "sample": []}
    for subject, got in sorted(frames.items()):
        seq = np.array([s for s, _, _ in got], dtype=float)
        for name, column in (("capture", 1), ("sample", 2)):
            t = np.array([g[column] for g in got], dtype=float) / 1e6
            jitter[name].append(t - np.polyval(np.polyfit(seq, t, 1), seq))
        subjects[subject] = {"frames": len(got), "rate_hz": round((len(got) - 1) / ((t[-1] - t[0]) / 1e3), 2),
                             "missed": int(seq[-1] - seq[0] + 1 - len(seq))}
    j = {name: np.abs(np.concatenate(parts)) if parts else np.zeros(1) for name, parts in jitter.items()}
    report = {
        "daemons": args.daemons, "seconds": args.seconds, "native_rate_hz": args.rate, "members": args.members, "start_up_s": round(started_s, 1),
        "subjects_received": len(subjects), "missed_total": sum(s["missed"] for s in subjects.values()), "missed_by_client": missed_by_client,
        "rate_hz_min": min((s["rate_hz"] for s in subjects.values()), default=0.0),
        "rate_hz_max": max((s["rate_hz"] for s in subjects.values()), default=0.0),
        "cpu_percent_per_daemon_mean": round(float(np.mean(list(cpu.values()))), 1),
        "cpu_percent_per_daemon_max": round(float(np.max(list(cpu.values()))), 1),
        "rss_mb_per_daemon_mean": round(float(np.mean([m["rss"] for m in memory])), 1),
        "pss_mb_per_daemon_mean": round(float(np.mean([m["pss"] for m in memory])), 1),
        "uss_mb_per_daemon_mean": round(float(np.mean([m["uss"] for m in memory])), 1),
        "capture_jitter_ms_p50": round(float(np.percentile(j["capture"], 50)), 3),
        "capture_jitter_ms_p99": round(float(np.percentile(j["capture"], 99)), 3),
        "sample_jitter_ms_p50": round(float(np.percentile(j["sample"], 50)), 3),
        "sample_jitter_ms_p99": round(float(np.percentile(j["sample"], 99)), 3),
        "subjects": subjects,
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return
    for k, v in report.items():
        if k != "subjects":
            print(f"{k:32s} {v}")


if __name__ == "__main__":
    main()
