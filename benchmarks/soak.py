"""Soak: one daemon for a long time under injected faults.

    python benchmarks/soak.py [--minutes 30] [--json]

Real processes. The sensor is a sequence of emulators behind one stable device
path (``--link``, like a udev name), each running a few minutes with one fault set
and then killed (the port vanishes, as when a cable is pulled): clean, corrupt
bytes, dropped bytes, garbage at connect, already streaming at connect, timestamp
wrap, a silent overflow stop, an unplug inside the emulator. The daemon records
raw samples the whole time (``[record] enabled``). Beside it: a subscriber that
reads everything (it checks ``seq`` has no gaps it did not lose itself), a
subscriber that never reads, and a control client that every 20 s asks for
status, resets the heading, or restarts the recording.

At the end: did the daemon survive, its resident memory over time (growth from the
first minute to the end), the driver's and daemon's counters (every fault
counted), frames missed by the reading subscriber, and the recording read back.
Not a test (30 minutes): its numbers go into the closing note of the operations
issue.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

from gaitcast.children import Child
from gaitcast.clients.cmd_control import request
from gaitcast.clients.subscriber import PoseFrame, Subscriber

FAULTS = [
    ("clean", []),
    ("corrupt bytes 1e-4", ["--corrupt-rate", "1e-4"]),
    ("dropped bytes 1e-4", ["--drop-rate", "1e-4"]),
    ("garbage at connect", ["--garbage-at-connect"]),
    ("already streaming", ["--already-streaming"]),
    ("timestamp wrap", ["--timestamp-near-wrap"]),
    ("silent overflow stop after 60 s", ["--overflow-after", "60"]),
    ("unplugged 3 s after 60 s", ["--vanish-after", "60", "--vanish-for", "3"]),
]


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--fault-seconds", type=float, default=150.0, help="how long each emulator (fault set) lives")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    work = tempfile.mkdtemp(prefix="gaitcast-soak-")
    link = os.path.join(work, "tty")
    config = os.path.join(work, "soak.toml")
    with open(config, "w") as f:
        f.write(f'subject = "soak"\n[record]\nenabled = true\ndirectory = "{work}/recordings"\n')
    end = time.monotonic() + args.minutes * 60
    emulator = Child("emulate", ["--link", link, "--seed", "0"])
    daemon = Child("run", ["--config", config, "--serial-url", link, "--bind", "tcp://127.0.0.1:*", "--control", "tcp://127.0.0.1:*"])
    endpoint, control = daemon.address, daemon.next_address("control")
    stalled = Subscriber(endpoint, rcvhwm=10)  # never read
    faults_run, memory, control_errors = [], [], []
    frames = missed = 0
    next_fault = time.monotonic() + args.fault_seconds
    next_control = time.monotonic() + 20
    next_memory = time.monotonic()
    k = 0
    try:
        with Subscriber(endpoint) as sub:
            while time.monotonic() < end and daemon.process.poll() is None:
                out = sub.receive(timeout=0.2)
                if isinstance(out, PoseFrame):
                    frames += 1
                    missed += out.missed
                now = time.monotonic()
                if now >= next_memory:
                    memory.append((round((now - (end - args.minutes * 60)) / 60, 2), round(rss_mb(daemon.process.pid), 1)))
                    next_memory = now + 60
                if now >= next_control:
                    next_control = now + 20
                    command = [{"command": "status"}, {"command": "reset-heading"}, {"command": "record-stop"}, {"command": "record-start"}][k % 4]
                    k += 1
                    try:
                        reply = request(control, command, timeout=5)
                        if not reply["ok"]:
                            control_errors.append(f"{command['command']}: {reply.get('error')}")
                    except Exception as e:
                        control_errors.append(f"{command['command']}: {type(e).__name__}: {e}")
                if now >= next_fault:
                    next_fault = now + args.fault_seconds
                    emulator.stop()  # the port vanishes
                    name, fault = FAULTS[len(faults_run) % len(FAULTS)]
                    faults_run.append(name)
                    emulator = Child("emulate", ["--link", link, "--seed", str(len(faults_run)), *fault])
            status = request(control, {"command": "status"}, timeout=5)
    finally:
        stalled.close()
        alive = daemon.process.poll() is None
        code = daemon.stop()
        emulator.stop()
    from gaitcast.daemon.recording import RecordingReader

    read_back = []
    for name in sorted(os.listdir(os.path.join(work, "recordings"))):
        reader = RecordingReader(os.path.join(work, "recordings", name))
        for _ in reader.events():
            pass
        read_back.append({"file": name, **reader.stats.as_dict()})
    report = {
        "minutes": args.minutes, "daemon_survived": alive, "exit_code": code, "faults_run": faults_run,
        "frames_received": frames, "frames_missed_by_reader": missed, "control_errors": control_errors,
        "rss_mb_by_minute": memory, "rss_growth_mb": round(memory[-1][1] - memory[min(1, len(memory) - 1)][1], 1) if memory else None,
        "counters": {k: status.get(k) for k in ("samples", "dropped", "corrupt", "resyncs", "gaps", "reconnects", "empty_frames", "errors",
                                                "send_dropped", "frames", "recorded_samples", "recording_error")},
        "recordings": read_back, "work_dir": work,
    }
    print(json.dumps(report, indent=None if args.json else 2))


if __name__ == "__main__":
    main()
