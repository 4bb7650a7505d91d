"""The firmware 3 emulator driven by Yost's official API (``yostlabs``, not our code)
over a real pty: it must connect, identify, configure and stream as it would
against a sensor, and stream the emulator's source values."""

from __future__ import annotations

import time

import numpy as np
import pytest
from yostlabs.tss3.api import ThreespaceSensor

from gaitcast.daemon.emulator_tss3 import FIRMWARE_VERSION, axis_order_matrix
from gaitcast.models.motion.bvh import read_bvh
from gaitcast.models.motion.samples import resolve_bvh
from gaitcast.models.sensor.virtual_imu import GRAVITY, NoiseModel, synthesize_imu

RATE = 200.0
SERIAL = 0x1234ABCD


@pytest.fixture(scope="module")
def source():
    """The samples ``gaitcast emulate`` replays by default (sample:walk, low noise, seed 0)."""
    return synthesize_imu(read_bvh(resolve_bvh("sample:walk")), rate=RATE, noise=NoiseModel.level("low", seed=0))


def test_official_api_connects_identifies_and_streams_accel_and_gyro(emulator, source):
    emu = emulator("--firmware", "3", "--rate", str(RATE), "--serial-number", f"{SERIAL:X}")
    sensor = ThreespaceSensor(emu.url)
    try:
        assert not sensor.in_bootloader
        assert sensor.serial_number == (0x11 << 56) | SERIAL and sensor.sensor_family == "USB"
        assert sensor.firmware_version == FIRMWARE_VERSION == sensor.readVersionFirmware()
        err, done = sensor.write_settings(stream_slots="39,38", stream_hz=RATE, header_timestamp=1)
        assert (err, done) == (0, 3)
        assert sensor.readStreamHz() == pytest.approx(RATE)
        sensor.startStreaming()
        packets = []
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            sensor.updateStreaming()
            while (p := sensor.getOldestStreamingPacket()) is not None:
                packets.append(p)
            time.sleep(0.002)
        sensor.stopStreaming()
    finally:
        sensor.cleanup()
    stamps = np.array([p.header.timestamp for p in packets], dtype=np.int64)
    expected = int(round((stamps[-1] - stamps[0]) * RATE / 1e6)) + 1
    assert expected >= 0.99 * 10.0 * RATE, "streamed for the whole 10 s at 200 Hz"
    assert len(packets) >= 0.999 * expected, f"{len(packets)} of {expected} packets"
    assert np.all(np.diff(stamps) > 0) and all(p.header.echo == 84 for p in packets)
    # Each packet holds the source sample at its timestamp, in the sensor's axes
    # (factory axis order "xyz": its left-handed natural frame), accel in g, gyro rad/s.
    m = axis_order_matrix("xyz")
    accel = np.array([p.data[0] for p in packets])
    gyro = np.array([p.data[1] for p in packets])
    index = np.rint(stamps * RATE / 1e6).astype(np.int64)
    errors = []
    for shift in (-1, 0, 1):  # a timestamp rounded to the microsecond at a half-sample boundary
        i = (index + shift) % len(source)
        want_a = (source.accel[i] / GRAVITY) @ m.T
        want_g = source.gyro[i] @ m.T
        errors.append(np.maximum(np.abs(accel - want_a).max(axis=1), np.abs(gyro - want_g).max(axis=1)))
    errors = np.array(errors)
    assert errors.min(axis=0).max() < 1e-5, "every packet is a source sample (float32 precision)"
    assert (errors.argmin(axis=0) == 1).mean() > 0.99, "at the sample its timestamp names"
