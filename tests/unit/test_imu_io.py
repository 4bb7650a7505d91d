import json

import numpy as np
import pytest

from gaitcast.errors import DataError
from gaitcast.models.sensor.imu_io import load_imu, save_imu
from gaitcast.models.sensor.virtual_imu import NoiseModel, synthesize_imu


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_round_trip(tmp_path, rest_motion, suffix):
    s = synthesize_imu(rest_motion, noise=NoiseModel.level("low", seed=3))
    path = tmp_path / f"imu{suffix}"
    save_imu(path, s)
    back = load_imu(path)
    for name in ("t", "accel", "gyro", "quat"):
        np.testing.assert_allclose(getattr(back, name), getattr(s, name), rtol=1e-8, atol=1e-9)
    assert back.rate == s.rate and back.meta["noise"]["seed"] == 3


def test_bad_files(tmp_path, rest_motion):
    with pytest.raises(DataError, match="end in .npz or .csv"):
        save_imu(tmp_path / "x.txt", synthesize_imu(rest_motion))
    plain = tmp_path / "plain.csv"
    plain.write_text("t,a\n1,2\n")
    with pytest.raises(DataError, match=r"plain.csv:1: not a gaitcast IMU file"):
        load_imu(plain)
    s = synthesize_imu(rest_motion)
    newer = tmp_path / "newer.npz"
    np.savez(newer, t=s.t, accel=s.accel, gyro=s.gyro, quat=s.quat, meta=np.array(json.dumps({"format_version": 99, "rate": 200})))
    with pytest.raises(DataError, match="IMU file format 99"):
        load_imu(newer)
    short = tmp_path / "short.npz"
    np.savez(short, t=s.t, accel=s.accel[:-1], gyro=s.gyro, quat=s.quat, meta=np.array(json.dumps({"format_version": 1, "rate": 200})))
    with pytest.raises(DataError, match=r"accel has shape"):
        load_imu(short)
    with pytest.raises(DataError, match="cannot read IMU file"):
        load_imu(tmp_path / "missing.npz")
