"""Pictures for people: matplotlib (an optional extra, ``gaitcast[plot]``), drawn
off-screen to PNG files."""

from __future__ import annotations

import os

import numpy as np

from gaitcast.errors import GaitcastError
from gaitcast.models.learning.contacts import POINTS, FootContacts
from gaitcast.models.sensor.virtual_imu import ImuStream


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


def plot_sensor_models(path: str | os.PathLike, ideal: ImuStream, true_orientation: ImuStream, realistic: ImuStream, title: str) -> None:
    """The ideal virtual sensor against the realistic one, over time: specific
    force (bias, scale, strap placement), the gravity direction in the sensor
    frame from the true orientation and from the on-board filter's, the filter's
    tilt error and its heading drift.

    Parameters
    ----------
    path : str
        PNG file to write.
    ideal : ImuStream
        Today's sensor (the true orientation, the nominal strap).
    true_orientation : ImuStream
        The realistic sensor's strap and signals with the true orientation.
    realistic : ImuStream
        The realistic sensor (its orientation from its AHRS).
    title : str
    """
    from gaitcast.models import quat
    from gaitcast.models.sensor.virtual_imu import UP

    plt = _pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(11, 9), sharex=True, gridspec_kw={"height_ratios": [3, 3, 1.6, 1.6]})
    colors = ("tab:red", "tab:green", "tab:blue")
    for i, (axis, color) in enumerate(zip("xyz", colors)):
        axes[0].plot(ideal.t, ideal.accel[:, i], color=color, lw=0.8, ls="--", alpha=0.7)
        axes[0].plot(realistic.t, realistic.accel[:, i], color=color, lw=0.9, label=axis)
    axes[0].set_ylabel("specific force (m/s²)")
    up_true = quat.rotate(quat.conjugate(true_orientation.quat), UP)
    up_est = quat.rotate(quat.conjugate(realistic.quat), UP)
    for i, (axis, color) in enumerate(zip("xyz", colors)):
        axes[1].plot(realistic.t, up_true[:, i], color=color, lw=0.8, ls="--", alpha=0.7)
        axes[1].plot(realistic.t, up_est[:, i], color=color, lw=0.9, label=f"up {axis}")
    axes[1].set_ylabel("gravity direction\n(sensor frame)")
    tilt = np.degrees(np.arccos(np.clip(np.sum(up_true * up_est, axis=1), -1.0, 1.0)))
    axes[2].plot(realistic.t, tilt, color="k", lw=0.9)
    axes[2].set_ylabel("tilt error (deg)")
    drift = np.degrees(np.unwrap(quat.yaw(realistic.quat)) - np.unwrap(quat.yaw(true_orientation.quat)))
    axes[3].plot(realistic.t, drift - drift[0], color="k", lw=0.9)
    axes[3].set_ylabel("heading drift (deg)")
    axes[3].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    for ax in axes[:2]:
        ax.legend(loc="upper right", ncol=3, fontsize=8)
    axes[0].set_title("dashed: the ideal sensor (nominal strap, no bias); solid: the realistic one", fontsize=9, loc="left")
    axes[1].set_title("dashed: from the true orientation; solid: from the sensor's own AHRS", fontsize=9, loc="left")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(os.fspath(path), dpi=110)
    plt.close(fig)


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


def plot_segmentation(path: str | os.PathLike, seg, title: str) -> None:
    """Contacts, crossing events and phase segments of one take over time.

    Parameters
    ----------
    path : str
        PNG file to write.
    seg : Segmentation
        From :func:`gaitcast.models.learning.segmentation.segment_motion`.
    title : str
    """
    from gaitcast.models.learning.segmentation import PHASES

    plt = _pyplot()
    t = seg.times
    dt = float(t[1] - t[0]) if len(t) > 1 else 1 / 30
    rows = [("right heel", seg.contacts["right_heel"]), ("right toe", seg.contacts["right_toe"]),
            ("left heel", seg.contacts["left_heel"]), ("left toe", seg.contacts["left_toe"]),
            ("LCE (left ahead)", seg.lce), ("RCE (right ahead)", seg.rce)]
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(12, 5.2), sharex=True, gridspec_kw={"height_ratios": [3, 1.3]})
    for i, (name, mask) in enumerate(rows):
        color = "tab:purple" if name.startswith(("right", "RCE")) else "tab:orange"
        ax.broken_barh(_spans(np.asarray(mask), t, dt), (i - 0.4, 0.8), color=color)
    ax.set_yticks(range(len(rows)), [r[0] for r in rows])
    ax.set_ylim(-0.6, len(rows) - 0.4)
    ax.invert_yaxis()
    ax.grid(axis="x", alpha=0.3)
    cmap = plt.get_cmap("tab10")
    seen: dict[str, int] = {}
    for s in seg.segments:
        bx.broken_barh([(t[s.start], (s.stop - s.start) * dt)], (0, 1), color=cmap(s.phase % 10), edgecolor="white", linewidth=0.5)
        if (s.stop - s.start) * dt > 0.12:
            bx.text(t[s.start] + (s.stop - s.start) * dt / 2, 0.5, str(s.phase), ha="center", va="center", fontsize=7, color="white")
        seen.setdefault(s.behaviour, s.start)
    for behaviour, start in seen.items():
        bx.text(t[start], 1.08, behaviour, fontsize=8, va="bottom")
    for c in seg.cycles:
        if not c.complete:
            bx.axvspan(t[min(c.start, len(t) - 1)], t[min(c.stop, len(t) - 1)], ymin=0, ymax=1, color="red", alpha=0.15, lw=0)
    bx.set_yticks([])
    bx.set_ylim(0, 1.4)
    bx.set_xlabel("time (s)")
    names = "; ".join(f"{i} {n}" for i, n in enumerate(PHASES["walk"]))
    bx.set_title(f"phases (walk: {names}); red: a cycle with a phase missing", fontsize=8, loc="left")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(os.fspath(path), dpi=110)
    plt.close(fig)


def plot_evaluation(path: str | os.PathLike, take, pred, pos_g: np.ndarray, names: list[str], phases: list[str], hips: int) -> None:
    """Ground truth against reconstruction over time for a few joints, and the
    phase posterior with the take's own phases marked.

    Parameters
    ----------
    take : gaitcast.models.evaluation.scoring.TakeData
    pred : gaitcast.models.evaluation.scoring.Prediction
    pos_g : ndarray, shape (F, J, 3)
        The prediction's global joint positions, metres.
    names : list of str
        Joint names; phases : phase names of the posterior's columns.
    """
    plt = _pyplot()
    n = len(pos_g)
    t = np.arange(n) / 30.0
    wanted = [j for j in ("LowerLeg_R", "Foot_R", "Foot_L", "Hand_L", "Hand_R", "Head") if j in names][:5]
    if len(wanted) < 3:
        wanted = names[-3:]
    fig, axes = plt.subplots(len(wanted) + 1, 1, figsize=(11, 2.0 * len(wanted) + 3.5), sharex=True,
                             gridspec_kw={"height_ratios": [1] * len(wanted) + [2]})
    for ax, name in zip(axes, wanted):
        j = names.index(name)
        for dim, label, colour in ((1, "height", "tab:blue"), (0, "x (root-relative)", "tab:orange"), (2, "z (root-relative)", "tab:green")):
            truth = take.truth_pos[:, j, dim] - (take.truth_pos[:, hips, dim] if dim != 1 else 0.0)
            est = pos_g[:, j, dim] - (pos_g[:, hips, dim] if dim != 1 else 0.0)
            ax.plot(t, truth, color=colour, lw=1.2, label=f"{label}, truth")
            ax.plot(t, est, color=colour, lw=1.0, ls="--", label=f"{label}, reconstruction")
        ax.set_ylabel(f"{name}\n(m)")
    axes[0].legend(loc="upper right", fontsize=7, ncol=3)
    ax = axes[-1]
    if pred.posterior is not None:
        ax.imshow(pred.posterior.T, aspect="auto", origin="lower", cmap="Greys", extent=(0, n / 30.0, -0.5, len(phases) - 0.5), vmin=0, vmax=1, interpolation="nearest")
        truth_idx = [phases.index(p) if p in phases else np.nan for p in take.phase_names]
        ax.plot(t, truth_idx, ".", color="tab:red", ms=2, label="the take's own phase (segmentation)")
        ax.set_yticks(range(len(phases)))
        ax.set_yticklabels(phases, fontsize=5)
        ax.legend(loc="upper right", fontsize=7)
    ax.set_xlabel("time (s)")
    ax.set_title("phase posterior (darker = more probable)", fontsize=9)
    fig.suptitle(f"evaluation: {os.path.basename(take.path)}  (solid: truth, dashed: reconstruction)")
    fig.tight_layout()
    fig.savefig(path, dpi=64)
    plt.close(fig)
