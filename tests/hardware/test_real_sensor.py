"""Checks only a real 3-Space can answer (run: pytest -m hardware --serial-url=URL).

Either protocol generation: the driver detects it. Put the sensor flat and still on
the bench, label up, except for the gyro test, which asks you to turn it by hand. The clean-stream integration tests in
tests/integration/test_sensor_path.py also run against the sensor with these options.
Skipped, with that reason, when no --serial-url is given.
"""

import time

import numpy as np
import pytest

from gaitcast.daemon.sensor import SensorState, ThreeSpaceSensor
from gaitcast.models.sensor.virtual_imu import GRAVITY

pytestmark = pytest.mark.hardware


def collect(url: str, seconds: float) -> tuple[ThreeSpaceSensor, list]:
    sensor = ThreeSpaceSensor(url, rate=200.0)
    sensor.start()
    try:
        assert sensor.wait_for_state(SensorState.STREAMING, 15.0), sensor.last_error
        samples, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            samples += sensor.read(timeout=0.1)
    finally:
        sensor.stop()
    return sensor, samples


def test_still_sensor_reads_one_g_and_no_rotation(serial_url):
    sensor, samples = collect(serial_url, 3.0)
    accel = np.array([s.accel for s in samples])
    gyro = np.array([s.gyro for s in samples])
    assert abs(np.linalg.norm(accel.mean(axis=0)) - GRAVITY) < 0.3
    assert np.abs(gyro.mean(axis=0)).max() < 0.05
    assert np.allclose(np.linalg.norm([s.quat for s in samples], axis=1), 1.0, atol=1e-3)


def test_flat_label_up_gravity_is_along_plus_y(serial_url):
    """gaitcast's sensor frame (+Y up the shin) from the axis settings the driver
    makes: 0x20 on 2.x, axis_order "-xyz" on firmware 3 (the emulator's assumption
    that both generations share the natural frame is checked here)."""
    _, samples = collect(serial_url, 2.0)
    accel = np.array([s.accel for s in samples]).mean(axis=0)
    assert accel[1] > 0.95 * GRAVITY and np.abs(accel[[0, 2]]).max() < 0.2 * GRAVITY, accel


def test_identity_of_either_generation(serial_url):
    sensor, _ = collect(serial_url, 0.5)
    info = sensor.info
    if info.generation == 2:
        time.strptime(info.firmware[:9], "%d%b%Y")
        assert info.hardware.startswith("TSS-") and len(info.serial) == 8
    else:
        assert info.generation == 3 and info.firmware and len(info.serial) == 16
        int(info.serial, 16)


def test_a_second_session_streams_again(serial_url):
    collect(serial_url, 0.5)
    _, samples = collect(serial_url, 1.0)  # the first left it stopped; connect again
    assert len(samples) > 150


def test_gyro_is_rad_per_s_against_the_sensors_own_orientation(serial_url):
    """Turn the sensor by hand, any way, during these 5 s: the gyro's angle per
    sample must match the orientation's own change (rad/s; deg/s would be 57x)."""
    _, samples = collect(serial_url, 5.0)
    q = np.array([s.quat for s in samples])
    gyro = np.array([s.gyro for s in samples])
    dt = np.diff([s.sensor_time for s in samples])
    turned = 2 * np.arccos(np.clip(np.abs((q[1:] * q[:-1]).sum(axis=1)), 0.0, 1.0))
    moving = turned > np.radians(0.2)
    assert np.degrees(turned.sum()) > 20, "no rotation seen: turn the sensor by hand while this test runs"
    ratio = np.median(np.linalg.norm(gyro[1:][moving], axis=1) * dt[moving] / turned[moving])
    assert 0.7 < ratio < 1.4, f"gyro angle / orientation angle = {ratio:.2f}"
