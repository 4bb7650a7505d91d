"""Benchmark: 3-Space stream parsing throughput on one core.

    python benchmarks/bench_codec.py [--packets 200000] [--json]

Frames driver-layout stream packets (header 0x4F, untared quaternion + gyro + accel:
48 bytes) fed in 4 KiB reads, clean and with 0.5 % of bytes corrupted, and reports
packets per second including the unpacking into floats. A real sensor streams at
most 1 kHz; the codec should manage 10 kHz with room to spare.
"""

from __future__ import annotations

import argparse
import json
import struct
import time

import numpy as np

from gaitcast.protocol import threespace as ts


def make_stream(n: int) -> bytes:
    layout = ts.HeaderLayout(ts.DRIVER_HEADER)
    out = bytearray()
    for i in range(n):
        data = struct.pack(">10f", *(float((i + k) % 13) for k in range(10)))
        out += layout.pack(success=0, timestamp=(5000 * i) % (1 << 32), echo=0xFF, checksum=ts.checksum(data), length=len(data)) + data
    return bytes(out)


def measure(stream: bytes, chunk: int = 4096) -> tuple[int, float]:
    parser = ts.ResponseParser(ts.DRIVER_HEADER, stream_size=40)
    start = time.perf_counter()
    n = 0
    for i in range(0, len(stream), chunk):
        for r in parser.feed(stream[i : i + chunk]):
            ts.parse_stream_data(r.data, ts.DRIVER_SLOTS)
            n += 1
    return n, time.perf_counter() - start


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--packets", type=int, default=200_000)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    clean = make_stream(args.packets)
    rng = np.random.default_rng(0)
    arr = np.frombuffer(clean, dtype=np.uint8).copy()
    hit = rng.random(len(arr)) < 0.005
    arr[hit] ^= rng.integers(1, 256, int(hit.sum()), dtype=np.uint8)
    result = {}
    for name, data in (("clean", clean), ("corrupt_0.5pct", arr.tobytes())):
        n, seconds = measure(data)
        result[name] = {"packets": n, "seconds": round(seconds, 3), "packets_per_s": round(n / seconds)}
    if args.json:
        print(json.dumps(result))
    else:
        for name, r in result.items():
            print(f"{name:>15}: {r['packets']} packets in {r['seconds']} s = {r['packets_per_s']:,} packets/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
