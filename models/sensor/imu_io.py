"""Files of native-rate IMU samples (what ``gaitcast synth-imu -o`` writes and the
emulator replays).

Two formats, chosen by the file name:

``.npz`` (numpy): arrays ``t`` (N,) seconds, ``accel`` (N, 3) m/s^2, ``gyro`` (N, 3)
rad/s, ``quat`` (N, 4) w-first sensor -> world orientation, all float64, and
``meta``, a JSON string (format version, rate, source, placement, noise).

``.csv``: a first line ``# gaitcast-imu 1 {json meta}``, a header line
``t,accel_x,accel_y,accel_z,gyro_x,gyro_y,gyro_z,quat_w,quat_x,quat_y,quat_z``,
then one sample per line in the same units.

Axes are the sensor's (see :mod:`gaitcast.models.sensor.virtual_imu`).
"""

from __future__ import annotations

import json
import os

import numpy as np

from gaitcast.errors import DataError
from gaitcast.models.sensor.virtual_imu import ImuStream

FORMAT_VERSION = 1
CSV_COLUMNS = ["t", "accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z", "quat_w", "quat_x", "quat_y", "quat_z"]


def save_imu(path: str | os.PathLike, stream: ImuStream) -> None:
    """Write ``stream`` to ``path`` (``.npz`` or ``.csv``)."""
    path = os.fspath(path)
    meta = dict(stream.meta, format_version=FORMAT_VERSION, rate=stream.rate)
    if path.endswith(".csv"):
        table = np.column_stack((stream.t, stream.accel, stream.gyro, stream.quat))
        header = f"# gaitcast-imu {FORMAT_VERSION} {json.dumps(meta)}\n" + ",".join(CSV_COLUMNS)
        np.savetxt(path, table, delimiter=",", header=header, comments="", fmt="%.9g")
    elif path.endswith(".npz"):
        np.savez(path, t=stream.t, accel=stream.accel, gyro=stream.gyro, quat=stream.quat, meta=np.array(json.dumps(meta)))
    else:
        raise DataError(f"{path}: IMU files end in .npz or .csv")


def load_imu(path: str | os.PathLike) -> ImuStream:
    """Read an IMU file written by :func:`save_imu`.

    Raises
    ------
    DataError
        Unreadable file, wrong format version, or arrays of the wrong shape.
    """
    path = os.fspath(path)
    try:
        if path.endswith(".csv"):
            with open(path, encoding="utf-8") as f:
                first = f.readline()
                if not first.startswith("# gaitcast-imu "):
                    raise DataError(f"{path}:1: not a gaitcast IMU file (no '# gaitcast-imu' line)")
                meta = json.loads(first.split(" ", 3)[3])
                if f.readline().strip().split(",") != CSV_COLUMNS:
                    raise DataError(f"{path}:2: expected the columns {','.join(CSV_COLUMNS)}")
            table = np.loadtxt(path, delimiter=",", skiprows=2, ndmin=2)
            arrays = {"t": table[:, 0], "accel": table[:, 1:4], "gyro": table[:, 4:7], "quat": table[:, 7:11]}
        else:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in ("t", "accel", "gyro", "quat")}
                meta = json.loads(str(z["meta"]))
        if meta.get("format_version") != FORMAT_VERSION:
            raise DataError(f"{path}: IMU file format {meta.get('format_version')!r}, this gaitcast reads {FORMAT_VERSION}")
        rate = float(meta["rate"])
    except DataError:
        raise
    except (OSError, ValueError, KeyError, IndexError, TypeError, AttributeError) as e:
        raise DataError(f"{path}: cannot read IMU file: {e!r}") from None
    n = len(arrays["t"])
    for name, width in (("accel", 3), ("gyro", 3), ("quat", 4)):
        if arrays[name].shape != (n, width):
            raise DataError(f"{path}: {name} has shape {arrays[name].shape}, expected ({n}, {width})")
    if not (rate > 0 and np.isfinite(arrays["t"]).all() and np.all(np.diff(arrays["t"]) > 0)):
        raise DataError(f"{path}: the rate must be positive and the sample times increasing")
    return ImuStream(arrays["t"], arrays["accel"], arrays["gyro"], arrays["quat"], rate, meta)
