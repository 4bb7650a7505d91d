"""Checks only a real 3-Space can answer (run: pytest -m hardware --serial-url=URL).

Put the sensor flat and still on the bench. The clean-stream integration tests in
tests/integration/test_sensor_path.py also run against the sensor with these options.
Skipped, with that reason, when no --serial-url is given.
"""

import time

import numpy as np
import pytest

from gaitcast.daemon.sensor import SensorState, ThreeSpaceSensor
from gaitcast.models.virtual_imu import GRAVITY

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


def test_identity_is_a_2x_firmware(serial_url):
    sensor, _ = collect(serial_url, 0.5)
    info = sensor.info
    time.strptime(info.firmware[:9], "%d%b%Y")
    assert info.hardware.startswith("TSS-") and len(info.serial) == 8


def test_a_second_session_streams_again(serial_url):
    collect(serial_url, 0.5)
    _, samples = collect(serial_url, 1.0)  # the first left it stopped; connect again
    assert len(samples) > 150
