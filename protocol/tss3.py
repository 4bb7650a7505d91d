"""Yost Labs 3-Space firmware 3 ("TSS 3") serial protocol facts, sans-I/O.

gaitcast does not implement a firmware 3 driver: the official ``yostlabs`` package
is the protocol implementation (:mod:`gaitcast.daemon.sensor_tss3`). This module
holds what the emulator (:mod:`gaitcast.daemon.emulator_tss3`) and the generation
probe need. Sources: ``../shared/reference/threespace-protocol.md`` section 14 and the
``yostlabs`` package (2026.8.26), whose parser is the de facto specification.

Wire facts:

- Numbers are little-endian. Commands are framed as in 2.x: ``F7|F9, id, params,
  checksum`` (checksum = id + sum(params) mod 256); ``F9`` asks for a reply framed
  by the response header.
- The header (setting ``header``, 6 bits, fields in ascending bit order): status
  (i8), timestamp (u32 us, the low half of the u64 clock), echo (u8), checksum (u8,
  data bytes mod 256), short serial (u32), length (u16). Stream packets carry echo
  84 (the ``getStreamingBatch`` id).
- Settings are key/value. Binary read: ``FC key;key\\0 checksum`` -> u32 id
  :data:`READ_ID`, then ``key\\0 value`` pairs separated by ``;``, a ``\\0`` and a
  checksum over keys, values and separators. Binary write: ``FD key\\0 value;...\\0
  checksum`` -> :data:`WRITE_ID`, error, successes, their sum. ASCII: ``?key;key\\n``
  -> ``key=value;...\\r\\n`` and ``!key=value;...\\n`` -> ``err,successes\\r\\n``.
  Unknown keys answer :data:`KEY_ERROR`.
- Values: ``S`` a NUL-terminated string, ``U`` u64, ``u`` u32, ``b`` u8, ``B``
  u16, ``f`` float32, several codes for several values.
- ``UUU?UUU\\n`` tells firmware (``<KEY_ERROR>``: "UUU" is no key) from the
  bootloader (``OK``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from gaitcast.errors import ProtocolError
from gaitcast.protocol import threespace as ts

START_BARE = 0xF7
START_HEADER = 0xF9
READ_SETTINGS = 0xFC  # binary settings read, reply prefixed by READ_ID
WRITE_SETTINGS = 0xFD  # binary settings write, reply prefixed by WRITE_ID
READ_SETTINGS_BARE = 0xFA
WRITE_SETTINGS_BARE = 0xFB
READ_ID = 0xC695B5E1
WRITE_ID = 0x822AAE18
KEY_ERROR = "<KEY_ERROR>"
EMPTY_SLOT = 255
MAX_SLOTS = 16
STREAM_ECHO = 84  # getStreamingBatch
PROBE = b"UUU?UUU\n"
"""Firmware answers ``<KEY_ERROR>\\r\\n``, the bootloader ``OK``; a 2.x sensor nothing."""

HEADER_FIELDS = (
    (0x01, "status", "b"),
    (0x02, "timestamp", "I"),
    (0x04, "echo", "B"),
    (0x08, "checksum", "B"),
    (0x10, "serial", "I"),
    (0x20, "length", "H"),
)
_CODES = {"U": "Q", "u": "I", "b": "B", "B": "H", "f": "f", "S": "s"}


checksum = ts.checksum  # the same additive checksum (byte sum mod 256) as firmware 2.x


def pack_header(bits: int, **fields: int) -> bytes:
    """The response header for ``bits`` (missing fields are 0)."""
    out = b""
    for mask, name, code in HEADER_FIELDS:
        if bits & mask:
            out += struct.pack("<" + code, fields.get(name, 0))
    return out


@dataclass(frozen=True)
class Command:
    """One firmware 3 command: id, name, parameter and result struct codes (``<``)."""

    id: int
    name: str
    params: str = ""
    result: str = ""

    @property
    def param_size(self) -> int:
        return struct.calcsize("<" + self.params)


COMMANDS = {
    c.id: c
    for c in (
        Command(0, "getTaredOrientation", result="ffff"),
        Command(1, "getTaredOrientationAsEulerAngles", result="fff"),
        Command(6, "getUntaredOrientation", result="ffff"),
        Command(7, "getUntaredOrientationAsEulerAngles", result="fff"),
        Command(37, "getAllPrimaryCorrectedData", result="f" * 9),
        Command(38, "getPrimaryCorrectedGyroRate", result="fff"),
        Command(39, "getPrimaryCorrectedAccelVec", result="fff"),
        Command(40, "getPrimaryCorrectedMagVec", result="fff"),
        Command(41, "getPrimaryGlobalLinearAccel", result="fff"),
        Command(43, "getTemperatureCelsius", result="f"),
        Command(44, "getTemperatureFahrenheit", result="f"),
        Command(45, "getMotionlessConfidenceFactor", result="f"),
        Command(61, "stopDataLogging"),
        Command(84, "getStreamingBatch"),
        Command(85, "startStreaming"),
        Command(86, "stopStreaming"),
        Command(94, "getTimestamp", result="Q"),
        Command(95, "setTimestamp", params="Q"),
        Command(96, "tareWithCurrentOrientation"),
        Command(120, "resetFilter"),
        Command(181, "fileStopStream"),
        Command(225, "commitSettings"),
        Command(226, "softwareReset"),
    )
}
STREAMABLE = tuple(c.id for c in COMMANDS.values() if c.result and not c.params and c.id != 94)
DRIVER_SLOTS = ts.DRIVER_SLOTS
"""The 2.x ids, unchanged: untared orientation (x, y, z, w), corrected gyro, corrected accel."""
FIRMWARE_CHOICES = ("auto", "2", "3")
"""What a driver can be told to speak: detect, firmware 2.x, firmware 3."""


def axis_order(directions: int) -> str:
    """The ``axis_order`` setting equal to a 2.x axis-directions byte (``0x20`` ->
    ``"-xyz"``); raises ProtocolError for an invalid byte."""
    if directions & 0x07 >= len(ts.AXIS_ORDERS) or directions & ~0x3F:
        raise ProtocolError(f"axis directions 0x{directions:02X}")
    order = ts.AXIS_ORDERS[directions & 0x07]
    return "".join(("-" if directions & bit else "") + "xyz"[axis] for axis, bit in zip(order, ts.AXIS_NEGATE))


def command_bytes(command_id: int, *params: int | float, header: bool = True) -> bytes:
    """``F9|F7, id, params, checksum``."""
    cmd = COMMANDS[command_id]
    body = bytes([command_id]) + struct.pack("<" + cmd.params, *params)
    return bytes([START_HEADER if header else START_BARE]) + body + bytes([checksum(body)])


def slots_result_format(slots: tuple[int, ...]) -> str:
    """struct codes (``<``) of a streaming batch."""
    return "".join(COMMANDS[s].result for s in slots if s != EMPTY_SLOT)


# ------------------------------------------------------------------ setting values


def encode_value(codes: str, value) -> bytes:
    """Binary form of a setting value (``value``: one item or a tuple for several codes)."""
    values = value if isinstance(value, (tuple, list)) else (value,)
    if len(values) != len(codes):
        raise ProtocolError(f"{len(values)} values for format {codes!r}")
    out = b""
    for code, v in zip(codes, values):
        out += str(v).encode("ascii") + b"\0" if code == "S" else struct.pack("<" + _CODES[code], v)
    return out


def decode_value(codes: str, data: bytes, offset: int = 0) -> tuple[tuple, int] | None:
    """(values, next offset) from binary ``data``; None when ``data`` ends too soon."""
    values = []
    for code in codes:
        if code == "S":
            end = data.find(b"\0", offset)
            if end < 0:
                return None
            values.append(data[offset:end].decode("ascii", "replace"))
            offset = end + 1
        else:
            size = struct.calcsize("<" + _CODES[code])
            if len(data) < offset + size:
                return None
            values.append(struct.unpack_from("<" + _CODES[code], data, offset)[0])
            offset += size
    return tuple(values), offset


def format_ascii(codes: str, values: tuple) -> str:
    """``a,b,c`` as the ASCII settings protocol prints a value."""
    return ",".join(repr(float(v)) if c == "f" else str(v) for c, v in zip(codes, values))


def parse_ascii(codes: str, text: str) -> tuple:
    """Values of ``codes`` from ASCII ``text`` (a string setting takes the whole text)."""
    if codes == "S":
        return (text,)
    parts = text.split(",")
    if len(parts) != len(codes):
        raise ProtocolError(f"{text!r}: expected {len(codes)} values")
    try:
        return tuple(float(p) if c == "f" else int(p, 0) for c, p in zip(codes, parts))
    except ValueError:
        raise ProtocolError(f"{text!r}: not a value of format {codes!r}") from None
