"""``gaitcast imu --serial-url URL``: decoded 30 Hz IMU features and the driver's
counters, live, for someone checking a sensor on the bench.

With ``--duration S --json`` it stops after S seconds and prints one JSON object:
frames, samples, the counters (corrupt, resyncs, reconnects, gaps, ...), the sensor's
identity and the observed rates.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from gaitcast.argtypes import positive_float
from gaitcast.daemon.sensor import FIRMWARE_CHOICES, ThreeSpaceSensor
from gaitcast.models.sensor.decimate import Decimator
from gaitcast.models.sensor.features import FRAME_RATE, ImuFeatureConfig, imu_frame_features, imu_sample_channels


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast imu", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--serial-url", required=True, help="pyserial URL: /dev/ttyACM0, socket://host:port, an emulator's pty")
    p.add_argument("--rate", type=positive_float, default=200.0, help="native streaming rate, Hz (default 200)")
    p.add_argument("--firmware", choices=FIRMWARE_CHOICES, default="auto", help="protocol generation: auto (detect), 2 or 3")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds")
    p.add_argument("--json", action="store_true", help="print one JSON summary at the end instead of a live table")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    config = ImuFeatureConfig()
    decimator = Decimator(config.sample_channels, FRAME_RATE)
    sensor = ThreeSpaceSensor(args.serial_url, rate=args.rate, firmware=args.firmware)
    frames = 0
    first_time = last_time = None
    monotonic_ok = True
    shown = None
    start = time.monotonic()
    sensor.start()
    try:
        while args.duration is None or time.monotonic() - start < args.duration:
            samples = sensor.read(timeout=0.1)
            if not args.json and (sensor.state, sensor.last_error) != shown:
                shown = (sensor.state, sensor.last_error)
                print(f"[{sensor.state.value}] {sensor.last_error or ''}", file=sys.stderr)
            if not samples:
                continue
            t = np.array([s.sensor_time for s in samples])
            if last_time is not None and t[0] <= last_time:
                monotonic_ok = False
            monotonic_ok &= bool(np.all(np.diff(t) > 0))
            first_time = t[0] if first_time is None else first_time
            last_time = t[-1]
            channels = imu_sample_channels(
                np.stack([s.accel for s in samples]), np.stack([s.gyro for s in samples]), np.stack([s.quat for s in samples]), config
            )
            out = decimator.push(t, channels)
            frames += len(out)
            if not args.json:
                for ft, row in zip(out.times, imu_frame_features(out.values, config)):
                    c = sensor.counters
                    print(f"{ft:9.3f} " + " ".join(f"{v:8.3f}" for v in row)
                          + f"  samples {c.samples} corrupt {c.corrupt} resyncs {c.resyncs} gaps {c.gaps} reconnects {c.reconnects}")
    except KeyboardInterrupt:
        pass
    finally:
        sensor.stop()
    elapsed = time.monotonic() - start
    if args.json:
        span = (last_time - first_time) if first_time is not None else 0.0
        summary = {
            "frames": frames,
            **sensor.counters.as_dict(),
            "state": sensor.state.value,
            "sensor": None if sensor.info is None else sensor.info.__dict__,
            "elapsed_s": round(elapsed, 3),
            "sensor_span_s": round(span, 6),
            "expected_samples": int(round(span * args.rate)) + 1 if first_time is not None else 0,
            "timestamps_monotonic": monotonic_ok,
            "drift_ppm": round(sensor.drift_ppm, 2),
            "clock": sensor.clock_health,
            "last_error": sensor.last_error,
        }
        print(json.dumps(summary))
    return 0
