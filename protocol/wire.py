"""Wire protocol v1: topics and msgpack messages on ZeroMQ (see ``SPEC.md``).

Every message is two ZeroMQ frames: a topic ``gaitcast/<subject>/<kind>`` and a
msgpack map with string keys. Kinds: ``meta`` (the skeleton and conventions),
``pose`` (one 30 Hz frame), ``imu`` (that frame's IMU features) and ``status``
(once a second). Compatibility: fields are only ever added; a decoder ignores keys
it does not know and fills absent optional keys with their defaults; a breaking
change is a new major version under a new topic root (``gaitcast2/``).

Stdlib + msgpack only (no numpy): clients in game-engine bridges import this.
Arrays travel as little-endian float32 ``bin`` values; :func:`floats` and
:func:`pack_floats` convert them.
"""

from __future__ import annotations

import copy
import re
import sys
from array import array
from dataclasses import dataclass, field
from typing import Any

import msgpack

from gaitcast.errors import ProtocolError

VERSION = 1
"""Major version: the ``v`` of every payload, and the topic root's."""
ROOT = b"gaitcast/"
"""Topic root of major version 1; subscribe to it for every subject."""
KINDS = ("meta", "pose", "imu", "status")
SUBJECT_PATTERN = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")

# Flag bits of a pose's ``flags``.
FLAG_NO_SAMPLES = 1
"""No sensor sample fell in this frame's bin: the pose repeats the model's belief."""
FLAG_LOW_CONFIDENCE = 2
"""Confidence below :data:`LOW_CONFIDENCE`: the model cannot explain the input well."""
FLAG_RESET = 4
"""First frame after a reset (the start, a sensor silence over 0.5 s): the belief
starts again, the root stays where it was."""
LOW_CONFIDENCE = 0.3

_LITTLE = sys.byteorder == "little"


def check_subject(subject: str) -> str:
    """``subject`` if it is a valid subject id (1-64 of ``A-Z a-z 0-9 _ . -``).

    Raises
    ------
    ProtocolError
        It is not.
    """
    if not isinstance(subject, str) or not SUBJECT_PATTERN.match(subject):
        raise ProtocolError(f"subject id {subject!r}: use 1 to 64 letters, digits, '_', '.' or '-'")
    return subject


def topic(subject: str, kind: str) -> bytes:
    """The topic of a ``kind`` message of ``subject``, e.g. ``b"gaitcast/ped07/pose"``."""
    if kind not in KINDS:
        raise ProtocolError(f"message kind {kind!r}: one of {', '.join(KINDS)}")
    return ROOT + check_subject(subject).encode() + b"/" + kind.encode()


def subject_prefix(subject: str | None = None) -> bytes:
    """Subscription prefix for one subject's messages, or every subject's."""
    return ROOT if subject is None else ROOT + check_subject(subject).encode() + b"/"


def pack_floats(values: Any) -> bytes:
    """Little-endian float32 bytes of a flat sequence (or numpy array) of numbers."""
    tobytes = getattr(values, "astype", None)
    if tobytes is not None:  # numpy, without importing it
        return values.astype("<f4", copy=False).tobytes()
    a = array("f", values)
    if not _LITTLE:
        a.byteswap()
    return a.tobytes()


def floats(data: bytes) -> array:
    """The float32 values of a packed ``bin`` field (an ``array('f')``)."""
    if len(data) % 4:
        raise ProtocolError(f"packed float32 field of {len(data)} bytes (not a multiple of 4)")
    a = array("f")
    a.frombytes(data)
    if not _LITTLE:
        a.byteswap()
    return a


# Fields of each kind: name -> default (``REQUIRED``: a decoder rejects a message
# without it). New optional fields are appended here with a default, never removed.
REQUIRED = object()
FIELDS: dict[str, dict[str, Any]] = {
    "meta": {
        "v": REQUIRED,
        "subject": REQUIRED,
        "session": REQUIRED,
        "rate_hz": REQUIRED,
        "joints": REQUIRED,
        "parents": REQUIRED,
        "offsets": REQUIRED,
        "phases": REQUIRED,
        "root": 0,
        "daemon_version": "",
        "host": "",
        "sensor_serial": "",
        "model_id": "",
        "model_hash": "",
        "imu_features": [],
        "axes": {"up": "+Y", "forward": "+Z", "left": "+X", "handedness": "right", "units": "m"},
        "rotation": {"space": "local", "order": "wxyz", "convention": "child = parent * local, about the rest offsets"},
        "root_delta_frame": "heading",
        "licence": "",
        "humanoid": [],
        "estimator": "hmm",
    },
    "pose": {
        "v": REQUIRED,
        "seq": REQUIRED,
        "rot": REQUIRED,
        "session": "",
        "t_sensor": 0.0,
        "t_capture_ns": 0,
        "t_sample_ns": 0,
        "t_publish_ns": 0,
        "root_delta": [0.0, 0.0, 0.0],
        "yaw_delta": 0.0,
        "root_height": 0.0,
        "root_position": [0.0, 0.0, 0.0],
        "heading": 0.0,
        "phase": -1,
        "posterior": b"",
        "confidence": 0.0,
        "contacts": [0.0, 0.0],
        "flags": 0,
        "epoch": 0,
    },
    "imu": {
        "v": REQUIRED,
        "seq": REQUIRED,
        "features": REQUIRED,
        "t_sensor": 0.0,
        "samples": 0,
    },
    "status": {
        "v": REQUIRED,
        "state": REQUIRED,
        "session": "",
        "t_ns": 0,
        "uptime_s": 0.0,
        "frames": 0,
        "input_rate_hz": 0.0,
        "output_rate_hz": 0.0,
        "samples": 0,
        "dropped": 0,
        "corrupt": 0,
        "resyncs": 0,
        "gaps": 0,
        "reconnects": 0,
        "empty_frames": 0,
        "errors": 0,
        "send_dropped": 0,
        "inference_ms_p50": 0.0,
        "inference_ms_p99": 0.0,
        "latency_ms_p50": 0.0,
        "latency_ms_p99": 0.0,
        "stage_ms_p50": {},
        "stage_ms_p99": {},
        "subscribers": 0,
        "last_error": "",
        "recording": False,
        "recording_path": "",
        "recorded_samples": 0,
        "recording_error": "",
        "vmc_send_errors": 0,
        "clock_drift_ppm": 0.0,
        "clock_windows": 0,
        "clock_outliers": 0,
        "clock_retracted": 0,
        "clock_residual_us": 0.0,
    },
}


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_list_of(v: Any, check) -> bool:
    return isinstance(v, list) and all(check(x) for x in v)


def _is_str(v: Any) -> bool:
    return isinstance(v, str)


def _is_vector3(v: Any) -> bool:
    return isinstance(v, list) and len(v) == 3 and all(_is_number(x) for x in v)


# Types of the required fields; an optional field's type is its default's.
_REQUIRED_TYPES = {
    "v": _is_int, "subject": _is_str, "session": _is_str, "rate_hz": _is_number, "state": _is_str, "seq": _is_int,
    "joints": lambda v: _is_list_of(v, _is_str), "phases": lambda v: _is_list_of(v, _is_str),
    "parents": lambda v: _is_list_of(v, _is_int), "offsets": lambda v: _is_list_of(v, _is_vector3),
    "rot": lambda v: isinstance(v, (bytes, bytearray)), "features": lambda v: isinstance(v, (bytes, bytearray)),
}


def _type_ok(name: str, default: Any, value: Any) -> bool:
    if default is REQUIRED:
        return _REQUIRED_TYPES[name](value)
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, int):
        return _is_int(value)
    if isinstance(default, float):
        return _is_number(value)
    if isinstance(default, str):
        return isinstance(value, str)
    if isinstance(default, bytes):
        return isinstance(value, (bytes, bytearray))
    if isinstance(default, dict):
        return isinstance(value, dict)
    if isinstance(default, list):  # numbers of a fixed count, or (empty default) names
        if not default:
            return _is_list_of(value, _is_str)
        return isinstance(value, list) and len(value) == len(default) and all(_is_number(x) for x in value)
    return True


@dataclass
class Message:
    """One decoded message.

    Attributes
    ----------
    subject : str
    kind : str
        ``meta``, ``pose``, ``imu`` or ``status``.
    fields : dict
        The payload with every known field present (defaults filled in); unknown
        fields are kept too (a newer daemon's additions).
    """

    subject: str
    kind: str
    fields: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, key: str) -> Any:
        return self.fields[key]


def encode(subject: str, kind: str, fields: dict[str, Any]) -> list[bytes]:
    """The two frames of a message: topic and msgpack payload (``v`` is added).

    Raises
    ------
    ProtocolError
        Unknown kind, bad subject, or a required field missing.
    """
    spec = FIELDS.get(kind)
    if spec is None:
        raise ProtocolError(f"message kind {kind!r}: one of {', '.join(KINDS)}")
    payload = {"v": VERSION, **fields}
    missing = [k for k, d in spec.items() if d is REQUIRED and k not in payload]
    if missing:
        raise ProtocolError(f"{kind} message without {', '.join(missing)}")
    return [topic(subject, kind), msgpack.packb(payload, use_bin_type=True)]


def parse_topic(raw: bytes) -> tuple[str, str]:
    """(subject, kind) of a v1 topic.

    Raises
    ------
    ProtocolError
        Not a v1 topic.
    """
    if not raw.startswith(ROOT):
        raise ProtocolError(f"topic {raw[:40]!r} is not under {ROOT.decode()}")
    parts = raw[len(ROOT):].split(b"/")
    if len(parts) != 2:
        raise ProtocolError(f"topic {raw[:80]!r}: expected gaitcast/<subject>/<kind>")
    try:
        subject, kind = parts[0].decode("ascii"), parts[1].decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError(f"topic {raw[:80]!r} is not ASCII") from None
    if not SUBJECT_PATTERN.match(subject):
        raise ProtocolError(f"topic {raw[:80]!r}: bad subject id")
    if kind not in FIELDS:
        raise ProtocolError(f"topic {raw[:80]!r}: unknown message kind {kind!r}")
    return subject, kind


def decode(frames: list[bytes]) -> Message:
    """Decode one received message (its list of ZeroMQ frames).

    Raises
    ------
    ProtocolError
        Wrong frame count, a topic that is not v1, a payload that is not a
        msgpack map, another major version, or a required field missing. Clients
        count and skip these; they never end a stream.
    """
    if len(frames) != 2:
        raise ProtocolError(f"message of {len(frames)} frames (v1 has 2: topic, payload)")
    subject, kind = parse_topic(bytes(frames[0]))
    try:
        payload = msgpack.unpackb(frames[1], raw=False, strict_map_key=True)
    except Exception as e:  # msgpack raises several unrelated types on garbage
        raise ProtocolError(f"{kind} payload is not msgpack: {type(e).__name__}: {e}") from None
    if not isinstance(payload, dict):
        raise ProtocolError(f"{kind} payload is a {type(payload).__name__}, not a map")
    version = payload.get("v")
    if version != VERSION:
        raise ProtocolError(f"{kind} message of version {version!r} (this decoder reads {VERSION})")
    spec = FIELDS[kind]
    missing = [k for k, d in spec.items() if d is REQUIRED and k not in payload]
    if missing:
        raise ProtocolError(f"{kind} message without {', '.join(missing)}")
    wrong = [k for k, v in payload.items() if k in spec and not _type_ok(k, spec[k], v)]
    if wrong:
        raise ProtocolError(f"{kind} message of {subject}: wrong type of {', '.join(f'{k} ({type(payload[k]).__name__})' for k in wrong)}")
    # Defaults are copied (a client that edits a decoded list must not edit them),
    # only those the message leaves out.
    fields = {k: copy.deepcopy(d) if isinstance(d, (list, dict)) else d for k, d in spec.items() if d is not REQUIRED and k not in payload}
    fields.update(payload)
    return Message(subject, kind, fields)


def pose_struct_check(msg: Message, joints: int) -> None:
    """Check that a pose carries ``joints`` rotations (4 float32 each).

    Raises
    ------
    ProtocolError
        It does not (or ``rot`` is not bytes).
    """
    rot = msg.fields["rot"]
    if not isinstance(rot, (bytes, bytearray)) or len(rot) != joints * 16:
        size = len(rot) if isinstance(rot, (bytes, bytearray)) else type(rot).__name__
        raise ProtocolError(f"pose of {msg.subject}: rot of {size} bytes, {joints * 16} expected for {joints} joints")


__all__ = [
    "FIELDS", "FLAG_LOW_CONFIDENCE", "FLAG_NO_SAMPLES", "FLAG_RESET", "KINDS", "Message", "REQUIRED", "ROOT", "VERSION",
    "check_subject", "decode", "encode", "floats", "pack_floats", "parse_topic", "pose_struct_check", "subject_prefix", "topic",
]
