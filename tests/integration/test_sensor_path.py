"""Driver against the emulator over a real pty and a real pyserial port.

The clean-stream tests also run against a real sensor: ``pytest -m hardware
--serial-url=/dev/ttyACM0`` (the ``hardware`` parameter is skipped otherwise).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tty
from dataclasses import dataclass

import numpy as np
import pytest

from gaitcast.daemon.sensor import SensorState, ThreeSpaceSensor
from gaitcast.models.decimate import Decimator
from gaitcast.models.virtual_imu import GRAVITY

RATE = 200.0


@dataclass
class Run:
    times: np.ndarray
    accel: np.ndarray
    frames: int
    counters: dict
    sensor: ThreeSpaceSensor

    @property
    def expected(self) -> int:
        """Samples the sensor produced between the first and last one received."""
        return int(round((self.times[-1] - self.times[0]) * RATE)) + 1


def run_driver(url: str, seconds: float, connect_timeout: float = 15.0, backoff=(0.2, 5.0)) -> Run:
    sensor = ThreeSpaceSensor(url, rate=RATE, backoff=backoff)
    sensor.start()
    try:
        assert sensor.wait_for_state(SensorState.STREAMING, connect_timeout), f"not streaming: {sensor.last_error}"
        decimator = Decimator(3)
        times, accel, frames = [], [], 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for s in sensor.read(timeout=0.1):
                times.append(s.sensor_time)
                accel.append(s.accel)
                frames += len(decimator.push(np.array([s.sensor_time]), s.accel[None]))
        counters = sensor.counters.as_dict()
    finally:
        stopped = sensor.stop()
    assert stopped, "the reader thread did not end"
    return Run(np.array(times), np.array(accel), frames, counters, sensor)


@pytest.fixture(params=["emulator", pytest.param("hardware", marks=pytest.mark.hardware)])
def clean_url(request, emulator):
    if request.param == "hardware":
        return request.getfixturevalue("serial_url")
    return emulator("--rate", str(RATE)).url


def test_clean_stream_for_10_s(clean_url):
    run = run_driver(clean_url, 10.0)
    assert len(run.times) >= 0.999 * run.expected, run.counters
    assert np.all(np.diff(run.times) > 0), "sensor times must increase"
    span = run.times[-1] - run.times[0]
    assert abs(run.frames - span * 30.0) <= 1.0 + 1  # +-1, plus the bin still open
    assert run.counters["corrupt"] == 0 and run.counters["reconnects"] == 0
    # A sensor on a leg in (emulated) motion still averages about 1 g.
    assert 0.7 * GRAVITY < np.linalg.norm(run.accel, axis=1).mean() < 1.5 * GRAVITY
    info = run.sensor.info
    assert info is not None and info.hardware.startswith("TSS-") and len(info.serial) == 8


def test_realistic_timestamps_filter_ticks_and_drift(emulator):
    # Stamped at the latest 250 Hz filter tick (4 or 8 ms steps at 5 ms streaming),
    # and a clock 80 ppm fast: no false gaps, nothing called corrupt.
    emu = emulator("--rate", str(RATE), "--filter-rate", "250", "--drift-ppm", "80")
    run = run_driver(emu.url, 6.0)
    c = run.counters
    assert len(run.times) >= 0.999 * run.expected, c
    assert c["corrupt"] == 0 and c["gaps"] == 0 and c["duplicates"] == 0, c
    assert np.all(np.diff(run.times) > 0)


def test_faults_corruption_drops_garbage_already_streaming_and_wrap(emulator):
    emu = emulator(
        "--rate", str(RATE), "--corrupt-rate", "0.005", "--drop-rate", "0.001",
        "--garbage-at-connect", "--already-streaming", "--timestamp-near-wrap", "--seed", "11",
    )
    run = run_driver(emu.url, 10.0)
    stats = emu.stop()
    c = run.counters
    assert np.all(np.diff(run.times) > 0), "sensor times must stay monotonic"
    assert c["timestamp_wraps"] == 1, "the u32 clock wrapped 3 s in and was unwrapped"
    assert stats["bytes_corrupted"] > 100 and stats["bytes_dropped"] > 10
    assert stats["garbage_bytes"] > 0 and stats["packets_before_first_command"] > 0, "the faults happened"
    # Nearly every fault is caught: the rest share a packet with another, or hit a
    # timestamp's low byte, which no check can see and which does no harm.
    assert c["corrupt"] >= 0.5 * (stats["bytes_corrupted"] + stats["bytes_dropped"]), (c, stats)
    # Every missing sample is accounted for: received + counted gaps = produced.
    assert abs(len(run.times) + c["gaps"] - run.expected) <= max(2, 0.0025 * run.expected), c
    # Resynchronised within two packets: losses per corruption event.
    assert c["gaps"] <= 2 * c["corrupt"], c
    assert c["reconnects"] == 0


def test_port_vanishes_for_3_s_and_comes_back(emulator):
    emu = emulator("--rate", str(RATE), "--vanish-after", "4", "--vanish-for", "3")
    run = run_driver(emu.url, 10.0, backoff=(0.1, 0.5))
    stats = emu.stop()
    c = run.counters
    assert stats["vanished"] == 1
    assert c["reconnects"] == 1, c
    assert np.all(np.diff(run.times) > 0)
    jump = np.diff(run.times).max()
    assert 2.9 < jump < 3.0 + 0.5 + 2.0, "the gap in sensor time is the outage (+ backoff + connecting)"
    assert abs(c["gaps"] - jump * RATE) < 0.5 * RATE, c
    assert run.times[-1] - run.times[np.argmax(np.diff(run.times)) + 1] > 1.0, "streams again after the return"


def test_silent_stop_overflow_restarts_streaming(emulator):
    emu = emulator("--rate", str(RATE), "--overflow-after", "2")
    run = run_driver(emu.url, 6.0)
    c = run.counters
    assert c["stalls"] == 1 and c["reconnects"] == 1, c
    assert run.times[-1] - run.times[0] > 4.0


def test_tcp_socket_url(emulator):
    emu = emulator("--rate", str(RATE), "--tcp", "0")
    assert emu.url.startswith("socket://127.0.0.1:")
    run = run_driver(emu.url, 3.0)
    assert len(run.times) >= 0.999 * run.expected


def test_a_silent_device_is_reported_not_frozen(tmp_path):
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        sensor = ThreeSpaceSensor(os.ttyname(slave), rate=RATE, backoff=(0.1, 0.2))
        sensor.start()
        deadline = time.monotonic() + 10
        while sensor.last_error is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sensor.state in (SensorState.CONNECTING, SensorState.RECONNECTING)
        assert "no answer to get_firmware_version" in (sensor.last_error or "")
        assert sensor.stop(), "stop() returns once the reader has ended"
    finally:
        os.close(master)
        os.close(slave)


def test_imu_command_json_summary(emulator):
    emu = emulator("--rate", str(RATE))
    result = subprocess.run(
        [sys.executable, "-m", "gaitcast", "imu", "--serial-url", emu.url, "--duration", "3", "--json"],
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    for key in ("frames", "samples", "corrupt", "resyncs", "reconnects", "gaps"):
        assert key in summary
    assert summary["samples"] >= 0.999 * summary["expected_samples"] > 0
    assert summary["timestamps_monotonic"] and summary["frames"] > 60
    assert summary["sensor"]["serial"] == "1234ABCD"
