"""A gaitcast subject as a Lab Streaming Layer stream: its declaration, its samples,
its clock (the pure part of ``gaitcast lsl``; :mod:`~gaitcast.clients.cmd_lsl` runs it).

One stream per subject: name ``gaitcast <subject>``, content type ``MoCap``, 30 Hz
nominal, float32, ``source_id`` the subject's sensor serial number (``meta``'s
``sensor_serial``; ``gaitcast-<subject>`` while the daemon does not know it), so an
inlet recovers the stream after the bridge or the daemon restarts. A sample of a
body of J joints (J = 21 for the canonical body) has ``4 J + 8`` channels:

=================  ===============================  ==================  ==========
columns            what                             XDF channel type    unit
=================  ===============================  ==================  ==========
4j .. 4j+3         joint j's local rotation         OrientationA .. D   normalized
                   (w, x, y, z), in the order of
                   ``meta.joints``
4J .. 4J+2         root (hips) position x, y, z     PositionX, Y, Z     meters
                   (world, Y up)
4J+3               heading about +Y                 OrientationH        radians
4J+4               gait phase index (-1: none)      GaitPhase           index
4J+5               confidence (0..1)                Confidence          normalized
4J+6, 4J+7         left, right foot contact (0..1)  Contact             normalized
=================  ===============================  ==================  ==========

Meta-data (the stream's ``desc``) follows the XDF MoCap meta-data recommendation
(sccn/xdf wiki, "MoCap Meta Data"): ``channels/channel`` with ``label``, ``type``,
``unit`` and, for the joint and root channels, ``object`` (the joint's name); the
quaternion as ``OrientationA`` (the scalar part, w) and ``OrientationB/C/D`` (the
axial parts x, y, z), positions in meters, confidence normalized; and
``acquisition`` (manufacturer, model, serial number). Where gaitcast deviates:

- The quaternions are **local** joint rotations (each relative to its parent, the
  wire protocol's ``rot``), not orientations in the world frame as a marker-based
  system's rigid bodies are; the root's has the heading taken out. The forward
  kinematics to world rotations and positions is in ``protocol/SPEC.md``; the
  skeleton it needs is in ``desc/skeleton``.
- The heading is one Euler angle (``OrientationH``) with no pitch and roll
  channels beside it: the body's facing direction, 0 along +Z, positive towards +X.
- ``GaitPhase`` and ``Contact`` are not XDF types (the recommendation has none for
  them); the phase names an index means are in ``desc/phases``.
- Extra ``desc`` elements: ``skeleton`` (``root`` and per joint ``name``, ``parent``
  index, rest ``offset`` X/Y/Z in meters, VRM ``humanoid`` bone), ``phases``,
  ``axes`` and ``rotation`` (the conventions), ``gaitcast`` (subject, wire
  ``session``, ``model_id``, ``model_hash``, ``licence``, daemon version and host).
  They describe the meta the outlet was created from: an outlet outlives daemon
  restarts (a new session) and model reloads with the same layout, so ``session``
  and the model fields there are those of its first daemon run.

Timestamps: a pose's ``t_sample_ns`` (the frame's instant in the daemon host's Unix
ns, through its map of the sensor's clock; ``t_capture_ns``, the arrival of the
sample completing the frame, from a daemon before it) mapped onto LSL's clock (``pylsl.local_clock()``,
monotonic seconds) by one offset measured when the bridge starts
(:class:`LslClock`). On the daemon's own host that is exact up to the wall clock's
slew since; from a daemon on another PC it is as good as the two PCs' wall clocks
agree (NTP on a LAN: about a millisecond). A wall-clock step on the bridge's host
(not a slew) shifts every later timestamp by the step: restart the bridge after one.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pylsl

from gaitcast.clients.subscriber import PoseFrame

STREAM_TYPE = "MoCap"
NOMINAL_RATE_HZ = 30.0
TAIL_CHANNELS = 8
"""Channels after the joint quaternions: root x, y, z, heading, phase, confidence,
contacts left and right."""


@dataclass(frozen=True)
class Channel:
    """One column of a sample and its ``desc/channels/channel`` entry."""

    label: str
    type: str
    unit: str
    object: str = ""


_QUATERNION = (("w", "OrientationA"), ("x", "OrientationB"), ("y", "OrientationC"), ("z", "OrientationD"))


def channel_count(joints: int) -> int:
    """Channels of a sample for a body of ``joints`` joints: ``4 joints + 8``."""
    return 4 * joints + TAIL_CHANNELS


def channels(joints: Sequence[str], root: int = 0) -> list[Channel]:
    """The channel layout of a body.

    Parameters
    ----------
    joints : sequence of str
        Joint names, J of them (``meta.joints``).
    root : int
        Index of the root joint (``meta.root``): the object of the position and
        heading channels.

    Returns
    -------
    list of Channel
        ``4 J + 8`` of them, in sample order.
    """
    out = [Channel(f"{name}_{axis}", kind, "normalized", name) for name in joints for axis, kind in _QUATERNION]
    hips = joints[root]
    out += [Channel(f"root_{axis.lower()}", f"Position{axis}", "meters", hips) for axis in "XYZ"]
    out += [
        Channel("heading", "OrientationH", "radians", hips),
        Channel("phase", "GaitPhase", "index"),
        Channel("confidence", "Confidence", "normalized"),
        Channel("contact_left", "Contact", "normalized"),
        Channel("contact_right", "Contact", "normalized"),
    ]
    return out


def source_id(subject: str, meta: Mapping[str, Any]) -> str:
    """The stream's ``source_id``: the sensor's serial number, or ``gaitcast-<subject>``
    while the daemon has not read it (no sensor connected yet)."""
    return str(meta.get("sensor_serial") or "") or f"gaitcast-{subject}"


def outlet_key(meta: Mapping[str, Any]) -> tuple[int, str, tuple[str, ...]]:
    """What an outlet is bound to: (channel count, sensor serial ("" if unknown),
    phase names (the description's meaning of the phase channel))."""
    return channel_count(len(meta["joints"])), str(meta.get("sensor_serial") or ""), tuple(meta.get("phases", ()))


def needs_new_outlet(key: tuple[int, str, tuple[str, ...]], meta: Mapping[str, Any]) -> bool:
    """Whether ``meta`` needs another outlet than the one made for ``key``.

    A new layout (another joint count), another sensor or other phase names (a
    reloaded model of other phases: the description names them) do; a new session
    (the daemon restarted), a reloaded model of the same layout and phases, or a
    serial not known yet (a restarted daemon before its sensor connects) do not. A
    serial that becomes known where the outlet had none does: the stream's
    ``source_id`` is then the serial.
    """
    count, serial, phases = outlet_key(meta)
    return count != key[0] or (serial != "" and serial != key[1]) or phases != key[2]


def _text(parent: pylsl.XMLElement, name: str, value: Any) -> None:
    parent.append_child_value(name, repr(value) if isinstance(value, float) else str(value))


def stream_info(subject: str, meta: Mapping[str, Any]) -> pylsl.StreamInfo:
    """The declaration of ``subject``'s stream, with its whole ``desc``.

    Parameters
    ----------
    subject : str
    meta : mapping
        The subject's ``meta`` message fields (wire protocol v1, defaults filled in:
        ``Message.fields`` or ``Skeleton.meta``).

    Returns
    -------
    pylsl.StreamInfo
        ``channel_count(len(meta["joints"]))`` float32 channels at 30 Hz, type
        ``MoCap``; the layout is :func:`channels`.
    """
    joints = list(meta["joints"])
    root = int(meta.get("root", 0))
    layout = channels(joints, root)
    info = pylsl.StreamInfo(f"gaitcast {subject}", STREAM_TYPE, len(layout), NOMINAL_RATE_HZ, pylsl.cf_float32, source_id(subject, meta))
    desc = info.desc()
    chans = desc.append_child("channels")
    for ch in layout:
        c = chans.append_child("channel")
        _text(c, "label", ch.label)
        _text(c, "type", ch.type)
        _text(c, "unit", ch.unit)
        if ch.object:
            _text(c, "object", ch.object)
    acq = desc.append_child("acquisition")
    _text(acq, "manufacturer", "gaitcast")
    _text(acq, "model", f"one shin IMU (Yost 3-Space), model {meta.get('model_id', '')}")
    _text(acq, "serial_number", meta.get("sensor_serial", ""))
    skeleton = desc.append_child("skeleton")
    _text(skeleton, "root", root)
    humanoid = list(meta.get("humanoid") or [])
    for j, name in enumerate(joints):
        joint = skeleton.append_child("joint")
        _text(joint, "name", name)
        _text(joint, "parent", int(meta["parents"][j]))
        offset = joint.append_child("offset")
        for axis, value in zip("XYZ", meta["offsets"][j]):
            _text(offset, axis, float(value))
        if humanoid:
            _text(joint, "humanoid", humanoid[j])
    phases = desc.append_child("phases")
    for name in meta.get("phases", []):
        _text(phases, "phase", name)
    for group in ("axes", "rotation"):
        node = desc.append_child(group)
        for k, v in dict(meta.get(group) or {}).items():
            _text(node, k, v)
    g = desc.append_child("gaitcast")
    for k in ("subject", "session", "model_id", "model_hash", "licence", "daemon_version", "host"):
        _text(g, k, meta.get(k, ""))
    _text(g, "wire_version", meta.get("v", 1))
    return info


def new_sample(joints: int) -> np.ndarray:
    """A sample buffer for :func:`pose_sample`: float32, shape ``(4 joints + 8,)``."""
    return np.zeros(channel_count(joints), dtype=np.float32)


def pose_sample(frame: PoseFrame, out: np.ndarray) -> np.ndarray:
    """Fill ``out`` with ``frame`` in the layout of :func:`channels` (no allocation).

    Parameters
    ----------
    frame : PoseFrame
        A decoded pose of J joints.
    out : ndarray of float32, shape (4 J + 8,)
        Overwritten.

    Returns
    -------
    ndarray
        ``out``.

    Raises
    ------
    ValueError
        ``out`` is not of the frame's layout.
    """
    n = len(frame.rotations)
    if out.shape != (n + TAIL_CHANNELS,):
        raise ValueError(f"sample buffer of shape {out.shape} for a pose of {n // 4} joints (needs ({n + TAIL_CHANNELS},))")
    out[:n] = np.frombuffer(frame.rotations, dtype=np.float32)
    f = frame.fields
    position, contacts = f["root_position"], f["contacts"]
    out[n], out[n + 1], out[n + 2] = position[0], position[1], position[2]
    out[n + 3] = f["heading"]
    out[n + 4] = f["phase"]
    out[n + 5] = f["confidence"]
    out[n + 6], out[n + 7] = contacts[0], contacts[1]
    return out


class LslClock:
    """Host wall clock (Unix ns) -> LSL clock (``pylsl.local_clock()``, seconds).

    Parameters
    ----------
    offset_ns : int
        LSL clock minus wall clock, ns.
    """

    def __init__(self, offset_ns: int) -> None:
        self.offset_ns = int(offset_ns)

    @classmethod
    def measure(
        cls, tries: int = 9, local_clock: Callable[[], float] = pylsl.local_clock, wall_ns: Callable[[], int] = time.time_ns,
    ) -> LslClock:
        """The offset now: the wall clock read between two LSL clock readings, the
        tightest pair of ``tries`` (a pre-emption inside one pair only widens it)."""
        best = None
        for _ in range(tries):
            a = local_clock()
            w = wall_ns()
            b = local_clock()
            if best is None or b - a < best[0]:
                best = (b - a, round((a + b) * 0.5e9) - w)
        return cls(best[1])

    def __call__(self, t_ns: int) -> float:
        """LSL time, seconds, of wall-clock instant ``t_ns`` (Unix ns)."""
        # In integer ns first: a Unix time in float seconds keeps only ~0.5 us.
        return (int(t_ns) + self.offset_ns) * 1e-9
