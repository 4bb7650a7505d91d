"""Poses as VMC: the Virtual Motion Capture protocol (OSC over UDP) that Unity
(EVMC4U), Unreal (VMC4UE), Blender (VMC4B), VSeeFace, Warudo and VNyan receive.

One OSC bundle per frame holds, in this order (protocol.vmc.info, "Performer ->
Marionette"):

- ``/VMC/Ext/OK (int)1 (int)3 (int)0 (int)tracking``: the avatar is loaded and
  calibrated; ``tracking`` is 1, or 0 for a frame without sensor samples;
- ``/VMC/Ext/T (float)seconds``: the sender's time since it started (host monotonic clock);
- ``/VMC/Ext/Root/Pos "root" px py pz qx qy qz qw``: the avatar's root transform,
  on the floor under the hips, turned by the heading;
- ``/VMC/Ext/Bone/Pos NAME px py pz qx qy qz qw`` per bone: NAME is Unity's
  ``HumanBodyBones`` member of the canonical joint (``Hips``, ``LeftUpperLeg``,
  ...), position and rotation *local* (relative to the parent bone; the hips
  relative to the root: straight above it at the stream's root height).

**Frames.** gaitcast's world is right-handed, Y up, metres, the body facing +Z
with its left towards +X (protocol/SPEC.md). Unity's is left-handed, Y up,
metres, facing +Z with the right towards +X. The two differ by the mirror
``x -> -x``, so a position maps as ``(x, y, z) -> (-x, y, z)`` and a rotation as
``M R M`` with ``M = diag(-1, 1, 1)``: in quaternions ``(w, x, y, z) -> (w, x, -y,
-z)`` (the mirrored axis, and the angle's sense reversed by the reflection). The
avatar's left foot, at +X in gaitcast, lands at -X in Unity: its left. OSC sends
quaternions x, y, z, w.
"""

from __future__ import annotations

import logging
import socket
import struct
import time
from collections.abc import Sequence

import numpy as np

from gaitcast.errors import ConfigError, DataError

log = logging.getLogger(__name__)

DEFAULT_PORT = 39539
"""VMC's default receiving port (the Marionette side)."""

_XYZW = [1, 2, 3, 0]
"""A w-first quaternion's components in OSC's (VMC's) order x, y, z, w."""

_IMMEDIATELY = struct.pack(">Q", 1)
"""OSC timetag 1: process the bundle on arrival."""


def unity_bone(humanoid: str) -> str:
    """Unity's ``HumanBodyBones`` member of a VRM 1.0 humanoid bone name: the same
    name capitalised (``leftUpperLeg`` -> ``LeftUpperLeg``), as the canonical
    body's table says (``gaitcast.models.motion.canonical.unity_name``; the protocol
    stays free of the models)."""
    return humanoid[:1].upper() + humanoid[1:]


def to_unity_position(p: np.ndarray) -> np.ndarray:
    """gaitcast positions (..., 3) (right-handed) -> Unity's (left-handed): X mirrored."""
    out = np.array(p, dtype=np.float64)
    out[..., 0] *= -1.0
    return out


def to_unity_rotation(q: np.ndarray) -> np.ndarray:
    """gaitcast rotations (..., 4) ``(w, x, y, z)`` -> the same rotation in Unity's
    frame, ``(w, x, -y, -z)`` (still w first)."""
    out = np.array(q, dtype=np.float64)
    out[..., 2:] *= -1.0
    return out


def _osc_string(text: str) -> bytes:
    """An OSC string: UTF-8, NUL-terminated, padded with NULs to a multiple of 4."""
    b = text.encode() + b"\0"
    return b + b"\0" * (-len(b) % 4)


class VmcEncoder:
    """Builds one VMC bundle per frame of one subject's skeleton.

    The bundle's layout is fixed by the skeleton, so it is laid out once and each
    frame only writes its numbers into it (python-osc's builder took 0.92 ms a
    frame on this machine, this 20 us, for the same bytes: ``benchmarks/bench_vmc.py``).

    Parameters
    ----------
    humanoid : sequence of str
        Per joint its VRM humanoid bone (``meta.humanoid``; "" for none).
    offsets : array_like, shape (J, 3)
        Rest offsets from the parent, metres (``meta.offsets``): each bone's local
        position (VMC's bones are relative to their parent, as the canonical body's).
    root : int
        The hips' joint index.

    Raises
    ------
    DataError
        The skeleton names no humanoid bones (a daemon from before the canonical
        body), or its hips are not the ``hips`` bone.
    """

    def __init__(self, humanoid: Sequence[str], offsets, root: int) -> None:
        self.bones = [(j, unity_bone(h)) for j, h in enumerate(humanoid) if h]
        if not self.bones:
            raise DataError("the stream names no humanoid bones (meta.humanoid): VMC needs a daemon of the canonical body (gaitcast 0.1.0 or later)")
        if not 0 <= root < len(humanoid) or humanoid[root] != "hips":
            raise DataError(f"the stream's root joint {root} is not the hips bone")
        self.root = int(root)
        self.local_positions = to_unity_position(np.asarray(offsets, dtype=np.float64).reshape(-1, 3))
        # The bundle: "#bundle", the timetag, then per message its size and bytes.
        messages = [
            _osc_string("/VMC/Ext/OK") + _osc_string(",iiii"),
            _osc_string("/VMC/Ext/T") + _osc_string(",f"),
            _osc_string("/VMC/Ext/Root/Pos") + _osc_string(",sfffffff") + _osc_string("root"),
        ] + [_osc_string("/VMC/Ext/Bone/Pos") + _osc_string(",sfffffff") + _osc_string(name) for _, name in self.bones]
        payloads = [16, 4] + [28] * (1 + len(self.bones))
        buf = bytearray(_osc_string("#bundle") + _IMMEDIATELY)
        self._at: list[int] = []
        for header, size in zip(messages, payloads):
            buf += struct.pack(">i", len(header) + size) + header
            self._at.append(len(buf))
            buf += bytes(size)
        self._buf = buf
        self._poses = np.zeros((1 + len(self.bones), 7), dtype=">f4")
        """Root, then each bone: px py pz qx qy qz qw (big-endian float32, OSC's)."""
        self._bone_joints = np.array([j for j, _ in self.bones])
        self._hips_row = 1 + [j for j, _ in self.bones].index(self.root)
        self._rot = np.zeros((len(humanoid), 4))

    @classmethod
    def of_meta(cls, meta: dict) -> VmcEncoder:
        """The encoder of a stream's ``meta`` message (a dict)."""
        return cls(meta.get("humanoid", []), meta["offsets"], int(meta.get("root", 0)))

    def bundle(self, rotations, root_position: Sequence[float], heading: float, t: float, tracking: bool = True) -> bytearray:
        """The OSC bundle of one frame.

        Parameters
        ----------
        rotations : array_like, shape (J, 4) or (4J,)
            Local joint rotations (w, x, y, z), the hips' heading-free (``pose.rot``).
        root_position : sequence of 3 floats
            The hips' world position, metres.
        heading : float
            Radians about +Y (``pose.heading``).
        t : float
            ``/VMC/Ext/T``: the sender's time, seconds.
        tracking : bool
            False for a frame without sensor samples.

        Returns
        -------
        bytearray
            One OSC bundle (timetag "immediately"): the encoder's own buffer, valid
            until the next call.
        """
        rot = self._rot
        rot[:] = np.reshape(rotations, rot.shape)
        poses = self._poses
        half = 0.5 * float(heading)
        # The root: on the floor under the hips, turned by the heading; yaw(h) is
        # (cos h/2, 0, sin h/2, 0), which to_unity_rotation makes (cos, 0, -sin, 0).
        poses[0] = (-float(root_position[0]), 0.0, float(root_position[2]), 0.0, -np.sin(half), 0.0, np.cos(half))
        bones = self._bone_joints
        poses[1:, :3] = self.local_positions[bones]
        poses[self._hips_row, :3] = (0.0, float(root_position[1]), 0.0)
        poses[1:, 3:] = to_unity_rotation(rot[bones])[:, _XYZW]
        buf, at = self._buf, self._at
        struct.pack_into(">iiii", buf, at[0], 1, 3, 0, 1 if tracking else 0)
        struct.pack_into(">f", buf, at[1], float(t))
        raw = poses.tobytes()
        for k in range(len(poses)):
            buf[at[2 + k] : at[2 + k] + 28] = raw[28 * k : 28 * k + 28]
        return buf


def parse_target(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``HOST`` alone: VMC's port 39539) -> (host, port).

    Raises
    ------
    ValueError
        No host, or a port outside 1..65535.
    """
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = text, str(DEFAULT_PORT)
    host = host.strip("[]")
    if not host:
        raise ValueError(f"{text!r}: expected HOST:PORT (VMC's port is {DEFAULT_PORT})")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"{text!r}: port {port!r}: 1 to 65535")
    return host, int(port)


class VmcSender:
    """Sends each frame's bundle to UDP receivers, never blocking; a failed send is
    counted (``send_errors``) and logged once, never fatal.

    Parameters
    ----------
    targets : list of (str, int)
        Receivers (host, port); host names are resolved once, here.

    Raises
    ------
    ConfigError
        A host name does not resolve.
    """

    def __init__(self, targets: list[tuple[str, int]]) -> None:
        self.addresses = []
        for host, port in targets:
            try:
                family, _, _, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
            except socket.gaierror as e:
                raise ConfigError(f"VMC receiver {host}:{port}: {e.strerror}") from None
            self.addresses.append((family, address))
        self._sockets = {}
        for family, _ in self.addresses:
            if family not in self._sockets:
                s = socket.socket(family, socket.SOCK_DGRAM)
                s.setblocking(False)
                self._sockets[family] = s
        self.encoder: VmcEncoder | None = None
        self._key: tuple | None = None
        self._started = time.monotonic()
        self.sent = 0
        self.send_errors = 0
        self._logged = False

    def use(self, meta: dict) -> bool:
        """Encode the skeleton of this ``meta`` from now on; returns whether it
        differs from the one in use (a repeated ``meta`` changes nothing).

        Raises
        ------
        DataError
            The skeleton has no humanoid bones (see :class:`VmcEncoder`).
        """
        key = (tuple(meta.get("humanoid", [])), tuple(map(tuple, meta["offsets"])), meta.get("root", 0))
        if key == self._key:
            return False
        self.encoder, self._key = VmcEncoder.of_meta(meta), key
        return True

    def send(self, rotations, root_position: Sequence[float], heading: float, tracking: bool = True) -> None:
        """Send one frame to every receiver (see :meth:`VmcEncoder.bundle`)."""
        data = self.encoder.bundle(rotations, root_position, heading, time.monotonic() - self._started, tracking)
        for family, address in self.addresses:
            try:
                self._sockets[family].sendto(data, address)
                self.sent += 1
            except OSError as e:  # a full buffer, a network down: this frame is lost for that receiver
                self.send_errors += 1
                if not self._logged:
                    self._logged = True
                    log.warning("VMC send to %s failed: %s (counted; later failures are not logged)", address, e)

    def close(self) -> None:
        for s in self._sockets.values():
            s.close()
