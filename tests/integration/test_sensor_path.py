"""Driver against the emulator over a real pty and a real pyserial port, for both
protocol generations (``--firmware 2`` and ``--firmware 3``; the driver detects
which one it talks to).

The clean-stream tests also run against a real sensor: ``pytest -m hardware
--serial-url=/dev/ttyACM0`` (the ``hardware`` parameter is skipped otherwise).
"""

from __future__ import annotations

import json
import os
import select
import struct
import subprocess
import sys
import threading
import time
import tty
from dataclasses import dataclass

import numpy as np
import pytest
import serial

from gaitcast.daemon.sensor import SensorState, ThreeSpaceSensor
from gaitcast.models.sensor.decimate import Decimator
from gaitcast.models.sensor.virtual_imu import GRAVITY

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
                frames += len(decimator.push(np.array([s.sensor_time]), np.array([s.accel])))
        counters = sensor.counters.as_dict()
    finally:
        stopped = sensor.stop()
    assert stopped, "the reader thread did not end"
    return Run(np.array(times), np.array(accel), frames, counters, sensor)


@pytest.fixture(params=["2", "3"], ids=["fw2", "fw3"])
def firmware(request) -> str:
    return request.param


@pytest.fixture
def sensor_emulator(emulator, firmware):
    """``emulator(*args)`` speaking this test's firmware generation."""
    return lambda *args: emulator("--firmware", firmware, *args)


@pytest.fixture(params=["2", "3", pytest.param("hardware", marks=pytest.mark.hardware)], ids=["fw2", "fw3", "hardware"])
def clean_url(request, emulator):
    """(url, generation): the emulator in each generation, or the real sensor."""
    if request.param == "hardware":
        return request.getfixturevalue("serial_url"), None
    return emulator("--firmware", request.param, "--rate", str(RATE)).url, int(request.param)


def test_clean_stream_for_10_s(clean_url):
    url, generation = clean_url
    run = run_driver(url, 10.0)
    assert len(run.times) >= 0.999 * run.expected, run.counters
    assert np.all(np.diff(run.times) > 0), "sensor times must increase"
    span = run.times[-1] - run.times[0]
    assert abs(run.frames - span * 30.0) <= 1.0 + 1  # +-1, plus the bin still open
    assert run.counters["corrupt"] == 0 and run.counters["reconnects"] == 0
    # A sensor on a leg in (emulated) motion still averages about 1 g.
    assert 0.7 * GRAVITY < np.linalg.norm(run.accel, axis=1).mean() < 1.5 * GRAVITY
    info = run.sensor.info
    assert info is not None and len(info.serial) == (8 if info.generation == 2 else 16)
    assert info.hardware.startswith("TSS-") or info.generation == 3  # 2.x hardware strings are TSS-<kind>
    if generation is not None:
        assert info.generation == generation, "detection picked the emulator's generation"


def test_a_reader_whose_consumer_waits_for_frames_sleeps_between_them(sensor_emulator, firmware):
    """A consumer that waits for the sample completing each 30 Hz frame, as the
    daemon does: once the clock map is known the reader sleeps between frames and
    still hands over every sample. A reader that never slept polls the port once a
    packet on 2.x, twice on firmware 3 (a wait, then the read); this one about half
    as often (measured: 2.x 0.45 polls a packet, firmware 3 0.95)."""
    emu = sensor_emulator("--rate", str(RATE))
    sensor = ThreeSpaceSensor(emu.url, rate=RATE)
    sensor.start()
    try:
        assert sensor.wait_for_state(SensorState.STREAMING, 15.0), sensor.last_error
        decimator, got = Decimator(3), []

        def consume(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                for s in sensor.read(timeout=0.1, wake_at=decimator.bin_end):
                    got.append(s.sensor_time)
                    decimator.push(np.array([s.sensor_time]), np.array([s.accel]))

        consume(4.0)  # the clock map is known after 3 windows of 1 s
        before = sensor.counters
        consume(4.0)
        after = sensor.counters
    finally:
        assert sensor.stop()
    packets, polls = after.packets - before.packets, after.polls - before.polls
    assert packets > 0.9 * 4.0 * RATE, after
    awake = 1.0 if firmware == "2" else 2.0  # polls a packet of a reader that never sleeps
    assert polls < 0.7 * awake * packets, (polls, packets, sensor.clock_health)
    assert after.gaps == 0 and after.dropped == 0 and np.all(np.diff(got) > 0)


def test_realistic_timestamps_filter_ticks_and_drift(sensor_emulator):
    # Stamped at the latest 250 Hz filter tick (4 or 8 ms steps at 5 ms streaming),
    # and a clock 80 ppm fast: no false gaps, nothing called corrupt.
    emu = sensor_emulator("--rate", str(RATE), "--filter-rate", "250", "--drift-ppm", "80")
    run = run_driver(emu.url, 6.0)
    c = run.counters
    assert len(run.times) >= 0.999 * run.expected, c
    assert c["corrupt"] == 0 and c["gaps"] == 0 and c["duplicates"] == 0, c
    assert np.all(np.diff(run.times) > 0)


def test_faults_corruption_drops_garbage_already_streaming_and_wrap(sensor_emulator):
    emu = sensor_emulator(
        "--rate", str(RATE), "--corrupt-rate", "0.005", "--drop-rate", "0.001",
        "--garbage-at-connect", "--already-streaming", "--timestamp-near-wrap", "7", "--seed", "11",
    )
    run = run_driver(emu.url, 10.0)
    stats = emu.stop()
    c = run.counters
    assert np.all(np.diff(run.times) > 0), "sensor times must stay monotonic"
    # The u32 clock wraps 7 s after power-up, well after either generation is
    # streaming on this line (2.x: 0.1 s, firmware 3: 0.5 to 2 s).
    assert run.times[0] < 2**32 / 1e6 < run.times[-1], "streamed across the wrap"
    assert c["timestamp_wraps"] == 1, "the u32 clock wrapped and was unwrapped"
    assert stats["bytes_corrupted"] > 100 and stats["bytes_dropped"] > 10
    assert stats["garbage_bytes"] > 0 and stats["packets_before_first_command"] > 0, "the faults happened"
    # Nearly every fault is caught: the rest share a packet with another, or hit a
    # timestamp's low byte, which no check can see and which does no harm.
    assert c["corrupt"] >= 0.5 * (stats["bytes_corrupted"] + stats["bytes_dropped"]), (c, stats)
    # Every missing sample is accounted for: received + counted gaps = produced.
    assert abs(len(run.times) + c["gaps"] - run.expected) <= max(2, 0.0025 * run.expected), c
    # Resynchronised within two packets: losses per corruption event.
    assert c["gaps"] <= 2 * c["corrupt"], c
    assert c["resyncs"] <= c["corrupt_bytes"] <= 100 * (stats["bytes_corrupted"] + stats["bytes_dropped"]), "bytes skipped to resynchronise"
    assert c["reconnects"] == 0


def test_port_vanishes_for_3_s_and_comes_back(sensor_emulator):
    emu = sensor_emulator("--rate", str(RATE), "--vanish-after", "4", "--vanish-for", "3")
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


def test_the_daemon_logs_the_open_error_while_down_and_not_once_streaming_again(stack):
    """The daemon's ``sensor <state>`` log lines: the reason rides on the states
    that are not streaming; the streaming line after the sensor is back carries no
    stale error."""
    from gaitcast.clients.subscriber import PoseFrame, Subscriber

    s = stack(emulator_args=("--vanish-after", "8", "--vanish-for", "2"))  # after a cold start (test_daemon's twin)
    with Subscriber(s.endpoint) as sub:
        deadline = time.monotonic() + 35
        while True:
            assert time.monotonic() < deadline, "no pose after the sensor came back"
            out = sub.receive(timeout=0.5)
            if isinstance(out, PoseFrame) and out.fields["epoch"] >= 1:
                break
    s.stop()
    states = [line.split("gaitcast.daemon.service: sensor ", 1)[1] for line in s.daemon.stderr.splitlines()
              if "gaitcast.daemon.service: sensor " in line and ": connecting at" not in line]
    streaming = [i for i, line in enumerate(states) if line.startswith("streaming")]
    assert len(streaming) >= 2, states
    down = states[streaming[0] + 1:streaming[-1]]
    assert down and all(line.split(":", 1)[0] in ("reconnecting", "connecting") for line in down), states
    assert any(": " in line for line in down), f"the reason the sensor is down is not logged: {states}"
    assert all(states[i] == "streaming" for i in streaming), f"a streaming line carries an error: {states}"


def test_silent_stop_overflow_restarts_streaming(sensor_emulator):
    emu = sensor_emulator("--rate", str(RATE), "--overflow-after", "2")
    run = run_driver(emu.url, 6.0)
    c = run.counters
    assert c["stalls"] == 1 and c["reconnects"] == 1, c
    assert run.times[-1] - run.times[0] > 4.0


def test_tcp_socket_url(sensor_emulator):
    emu = sensor_emulator("--rate", str(RATE), "--tcp", "0")
    assert emu.url.startswith("socket://127.0.0.1:")
    run = run_driver(emu.url, 3.0)
    assert len(run.times) >= 0.999 * run.expected


def _wait_for_error(sensor: ThreeSpaceSensor, seconds: float = 10.0) -> str:
    deadline = time.monotonic() + seconds
    while sensor.last_error is None and time.monotonic() < deadline:
        time.sleep(0.05)
    return sensor.last_error or ""


@pytest.mark.parametrize("device", ["silent", "echo"])
def test_a_device_that_answers_neither_generation_is_reported_not_frozen(device):
    """A silent port, and a loopback that sends every probe back: a clear error
    naming both probes and what came back, the reader retrying, stop() prompt."""
    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    done = threading.Event()

    def loopback():
        while not done.is_set():
            if select.select([master], [], [], 0.05)[0]:
                try:
                    os.write(master, os.read(master, 4096))
                except OSError:
                    return

    echo = threading.Thread(target=loopback, daemon=True)
    if device == "echo":
        echo.start()
    try:
        sensor = ThreeSpaceSensor(os.ttyname(slave), rate=RATE, backoff=(0.1, 0.2))
        sensor.start()
        error = _wait_for_error(sensor)
        assert sensor.state in (SensorState.CONNECTING, SensorState.RECONNECTING)
        assert "no 3-Space protocol answered" in error and "firmware 2.x (F7 DF DF" in error and "firmware 3 (UUU?UUU" in error, error
        if device == "echo":
            assert "got b'\\xf7\\xdf\\xdf" in error and "got b'UUU?UUU" in error, error
        assert sensor.stop(), "stop() returns once the reader has ended"
    finally:
        done.set()
        if echo.is_alive():
            echo.join(1.0)
        os.close(master)
        os.close(slave)


def test_firmware_3_without_the_official_api_says_what_to_install(emulator, monkeypatch):
    emu = emulator("--firmware", "3", "--rate", str(RATE))
    monkeypatch.setitem(sys.modules, "gaitcast.daemon.sensor_tss3", None)  # as if yostlabs were absent
    sensor = ThreeSpaceSensor(emu.url, rate=RATE, backoff=(0.1, 0.2))
    sensor.start()
    try:
        error = _wait_for_error(sensor)
        assert "pip install 'gaitcast[tss3]'" in error, error
        assert sensor.state != SensorState.STREAMING
    finally:
        assert sensor.stop()


def test_stop_is_prompt_while_firmware_3_set_up_struggles(emulator):
    """On a line too noisy to connect (5 % of bytes corrupted) Yost's API waits out
    garbled replies; stop() still ends the reader at once."""
    emu = emulator("--firmware", "3", "--rate", str(RATE), "--corrupt-rate", "0.05")
    sensor = ThreeSpaceSensor(emu.url, rate=RATE, backoff=(0.1, 0.2))
    sensor.start()
    time.sleep(2.0)
    assert sensor.state != SensorState.STREAMING
    t0 = time.monotonic()
    assert sensor.stop(timeout=3.0) and time.monotonic() - t0 < 0.5


def test_imu_command_json_summary(sensor_emulator, firmware):
    emu = sensor_emulator("--rate", str(RATE))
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
    assert summary["sensor"]["serial"] == ("1234ABCD" if firmware == "2" else "110000001234ABCD")
    assert summary["sensor"]["generation"] == int(firmware)


FAULTS = ("--rate", str(RATE), "--corrupt-rate", "0.005", "--drop-rate", "0.001", "--garbage-at-connect", "--already-streaming")


def imu_summary(emulator, drift: float, seconds: float) -> dict:
    """``gaitcast imu --json`` for ``seconds`` against an emulator with the fault
    line whose clock runs ``drift`` ppm fast."""
    emu = emulator(*FAULTS, "--drift-ppm", str(drift), "--seed", "5")
    proc = subprocess.Popen(
        [sys.executable, "-m", "gaitcast", "imu", "--serial-url", emu.url, "--rate", str(RATE), "--duration", str(seconds), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    out, err = proc.communicate(timeout=seconds + 65)
    assert proc.returncode == 0, err[-2000:]
    summary = json.loads(out)
    assert summary["corrupt"] > 0 and summary["clock"]["windows"] >= 20, summary
    return summary


def test_the_clock_map_stays_true_under_the_fault_line(emulator):
    """``gaitcast imu --json`` for 30 s against emulators with the fault line (corrupt
    bytes, drops, garbage at connect, already streaming), one whose clock runs
    true and one 80 ppm fast: the drift within 20 ppm of the truth for both
    (before the robust fit: 287 to 793 ppm off on the first; before the map took
    back the timestamps found corrupt and the emulator composed packets ahead,
    23 ppm off once in CI at 25 s; since, 25 s runs beside three busy processes:
    within 8 ppm). The issue's 5 ppm for the second needs a longer run than CI
    gives it: the next test, 60 s."""
    for drift in (0.0, 80.0):
        # One after the other: two emulators and two readers at once on a 2-core CI
        # machine delay the host's receive times by more than the clock map measures
        # (it once read -21 ppm for a true clock that way).
        summary = imu_summary(emulator, drift, 30.0)
        assert abs(summary["drift_ppm"] - drift) <= 20.0, summary["clock"]


@pytest.mark.skipif(os.environ.get("GAITCAST_LONG") != "1", reason="the 60 s acceptance run: set GAITCAST_LONG=1 (CI runs the 30 s one)")
def test_an_80_ppm_clock_under_the_fault_line_reads_within_5_ppm_in_a_minute(emulator):
    """The issue's +-5 ppm at 80 ppm under the fault line, through the real pty and
    driver (2026-12-24, idle: 81.18 over 60 s; without faults 79.09)."""
    assert abs(imu_summary(emulator, 80.0, 60.0)["drift_ppm"] - 80.0) <= 5.0


def test_a_packet_split_across_reads_is_handed_over_when_its_last_byte_arrives():
    """A real pty and pyserial port: half a stream packet, then the rest. The
    second read waits for the rest only, not for a whole packet's worth of bytes
    (which would hold the packet until the next one's first bytes came: a sample
    period late, a port timeout at a low rate)."""
    from gaitcast.daemon.sensor import STREAM_FORMAT, _Stream2x
    from gaitcast.protocol import threespace as ts

    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    port = serial.serial_for_url(os.ttyname(slave), baudrate=115200, timeout=1.0)
    try:
        size = struct.calcsize(STREAM_FORMAT)
        data = struct.pack(STREAM_FORMAT, *range(10))
        layout = ts.HeaderLayout(ts.DRIVER_HEADER)
        header = layout.pack(success=0, timestamp=123_456, echo=ts.STREAM_ECHO, checksum=ts.checksum(data), length=size)
        packet = header + data
        stream = _Stream2x(port, ts.ResponseParser(ts.DRIVER_HEADER, size), [])
        os.write(master, packet[:20])
        assert stream.poll() == []  # what came within the port's timeout: not a packet yet
        os.write(master, packet[20:])
        started = time.monotonic()
        got = stream.poll()
        assert time.monotonic() - started < 0.5, "waited for bytes beyond the packet"
        assert got == [(123_456, struct.unpack(STREAM_FORMAT, data))]
    finally:
        port.close()
        os.close(master)
        os.close(slave)
