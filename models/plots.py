"""Pictures for people: matplotlib (an optional extra, ``gaitcast[plot]``), drawn
off-screen to PNG files."""

from __future__ import annotations

import os

import numpy as np

from gaitcast.errors import GaitcastError
from gaitcast.models.contacts import POINTS, FootContacts
from gaitcast.models.virtual_imu import ImuStream


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise GaitcastError("plots need matplotlib: pip install 'gaitcast[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _spans(mask: np.ndarray, times: np.ndarray, dt: float) -> list[tuple[float, float]]:
    """(start, width) of each run of True in ``mask``."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(times[a], times[b - 1] - times[a] + dt) for a, b in zip(starts, stops)]


def plot_imu(path: str | os.PathLike, stream: ImuStream, contacts: FootContacts, title: str) -> None:
    """Six IMU channels over time above the feet's contact timeline.

    Parameters
    ----------
    path : str
        PNG file to write.
    stream : ImuStream
        Native-rate samples.
    contacts : FootContacts
        Per mocap frame.
    title : str
    """
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(11, 7), sharex=True, gridspec_kw={"height_ratios": [3, 3, 1.6]})
    for ax, data, label in ((axes[0], stream.accel, "specific force (m/s²)"), (axes[1], stream.gyro, "angular rate (rad/s)")):
        for i, (axis, color) in enumerate(zip("xyz", ("tab:red", "tab:green", "tab:blue"))):
            ax.plot(stream.t, data[:, i], color=color, lw=0.9, label=axis)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", ncol=3, fontsize=8)
    # Shade the right foot's stance (heel or toe down) behind the signals: the sensor's foot.
    right = contacts.contacts["right_heel"] | contacts.contacts["right_toe"]
    dt = float(contacts.times[1] - contacts.times[0]) if len(contacts.times) > 1 else 0.0
    for ax in axes[:2]:
        for start, width in _spans(right, contacts.times, dt):
            ax.axvspan(start, start + width, color="0.85", zorder=0)
    ax = axes[2]
    for row, name in enumerate(POINTS):
        color = "tab:orange" if name.startswith("left") else "tab:purple"
        ax.broken_barh(_spans(contacts.contacts[name], contacts.times, dt), (row - 0.4, 0.8), color=color)
    ax.set_yticks(range(len(POINTS)), [n.replace("_", " ") for n in POINTS])
    ax.set_ylim(-0.6, len(POINTS) - 0.4)
    ax.invert_yaxis()
    ax.set_xlabel("time (s)")
    ax.set_title("foot contacts (grey behind the signals: right foot on the ground)", fontsize=9, loc="left")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(os.fspath(path), dpi=110)
    plt.close(fig)
