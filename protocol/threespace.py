"""Yost Labs 3-Space serial protocol, firmware 2.x (wired), sans-I/O.

Facts and their sources: ``../shared/reference/threespace-protocol.md`` (sections
3-8 and 15). Nothing here touches a port: build bytes with :func:`build_command`,
feed received bytes to :class:`ResponseParser`, get :class:`Response` objects back.

Wire facts this module relies on:

- A command is ``start, id, params..., checksum``; start ``0xF7`` asks for a bare
  reply, ``0xF9`` for a reply framed by the response header; the checksum is the sum
  of every byte after the start byte, mod 256. Numbers are big-endian; floats
  IEEE-754 single. Requests carry no length: each command's parameter length is
  fixed (:data:`COMMANDS`).
- The response header (bitfield set with 0xDD) has its fields in ascending bit order:
  success (1 byte, 0 = ok), timestamp (u32 microseconds), command echo (1 byte,
  0xFF on stream packets), checksum (sum of the data bytes mod 256), logical id
  (1), serial number (u32), data length (1).
- Responses have no start byte. The only way to find a packet boundary after
  corruption is to slide one byte at a time until a header's echo, length and
  checksum agree (what Yost's C++ API does); the header itself is not checksummed,
  so a corrupted timestamp has to be caught by whoever tracks time.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import cached_property

from gaitcast.errors import ProtocolError

START_BARE = 0xF7
START_HEADER = 0xF9
STREAM_ECHO = 0xFF
EMPTY_SLOT = 0xFF

# Response-header bits, ascending: (mask, name, struct code)
HEADER_FIELDS = (
    (0x01, "success", "B"),
    (0x02, "timestamp", "I"),
    (0x04, "echo", "B"),
    (0x08, "checksum", "B"),
    (0x10, "logical_id", "B"),
    (0x20, "serial", "I"),
    (0x40, "length", "B"),
)
HEADER_SUCCESS, HEADER_TIMESTAMP, HEADER_ECHO, HEADER_CHECKSUM = 0x01, 0x02, 0x04, 0x08
HEADER_LOGICAL_ID, HEADER_SERIAL, HEADER_LENGTH = 0x10, 0x20, 0x40
FRAMING_BITS = HEADER_ECHO | HEADER_CHECKSUM | HEADER_LENGTH
"""The bits without which a stream cannot be re-synchronised (0x4C)."""
DRIVER_HEADER = HEADER_SUCCESS | HEADER_TIMESTAMP | FRAMING_BITS
"""0x4F: what gaitcast's driver sets."""


@dataclass(frozen=True)
class Command:
    """One firmware 2.x command.

    Attributes
    ----------
    id : int
    name : str
    params : str
        struct codes of the parameters (big-endian), ``""`` for none.
    result : str or None
        struct codes of the result; ``None`` when the length depends on state
        (0x54, the streaming batch: the sum of the slots' results).
    """

    id: int
    name: str
    params: str = ""
    result: str | None = ""

    @property
    def param_size(self) -> int:
        return struct.calcsize(">" + self.params)

    @property
    def result_size(self) -> int | None:
        return None if self.result is None else struct.calcsize(">" + self.result)


def _table(*commands: Command) -> dict[int, Command]:
    return {c.id: c for c in commands}


# Every command the reference marks D (driver) or E (emulator), plus the "e" ones the
# emulator answers. Strings are fixed length ("12s", "32s"), not null-terminated.
COMMANDS: dict[int, Command] = _table(
    Command(0x00, "get_tared_orientation_quaternion", result="4f"),
    Command(0x01, "get_tared_orientation_euler", result="3f"),
    Command(0x06, "get_untared_orientation_quaternion", result="4f"),
    Command(0x07, "get_untared_orientation_euler", result="3f"),
    Command(0x10, "set_euler_order", "B"),
    Command(0x25, "get_all_corrected_sensor_data", result="9f"),
    Command(0x26, "get_corrected_gyro", result="3f"),
    Command(0x27, "get_corrected_accelerometer", result="3f"),
    Command(0x28, "get_corrected_compass", result="3f"),
    Command(0x29, "get_corrected_linear_acceleration", result="3f"),
    Command(0x2B, "get_temperature_c", result="f"),
    Command(0x2C, "get_temperature_f", result="f"),
    Command(0x2D, "get_confidence_factor", result="f"),
    Command(0x50, "set_stream_slots", "8B"),
    Command(0x51, "get_stream_slots", result="8B"),
    Command(0x52, "set_stream_timing", "3I"),
    Command(0x53, "get_stream_timing", result="3I"),
    Command(0x54, "get_streaming_batch", result=None),
    Command(0x55, "start_streaming"),
    Command(0x56, "stop_streaming"),
    Command(0x5F, "update_timestamp", "I"),
    Command(0x60, "tare_current_orientation"),
    Command(0x61, "tare_with_quaternion", "4f"),
    Command(0x74, "set_axis_directions", "B"),
    Command(0x78, "reset_filter"),
    Command(0x79, "set_accelerometer_range", "B"),
    Command(0x7B, "set_filter_mode", "B"),
    Command(0x7D, "set_gyroscope_range", "B"),
    Command(0x7E, "set_compass_range", "B"),
    Command(0x80, "get_tare_quaternion", result="4f"),
    Command(0x8F, "get_axis_directions", result="B"),
    Command(0x94, "get_accelerometer_range", result="B"),
    Command(0x98, "get_filter_mode", result="B"),
    Command(0x9A, "get_gyroscope_range", result="B"),
    Command(0x9B, "get_compass_range", result="B"),
    Command(0x9C, "get_euler_order", result="B"),
    Command(0xC4, "set_led_mode", "B"),
    Command(0xC8, "get_led_mode", result="B"),
    Command(0xDD, "set_response_header", "I"),
    Command(0xDE, "get_response_header", result="I"),
    Command(0xDF, "get_firmware_version", result="12s"),
    Command(0xE0, "restore_factory_settings"),
    Command(0xE1, "commit_settings"),
    Command(0xE2, "software_reset"),
    Command(0xE6, "get_hardware_version", result="32s"),
    Command(0xED, "get_serial_number", result="I"),
    Command(0xEE, "set_led_color", "3f"),
    Command(0xEF, "get_led_color", result="3f"),
    Command(0xFA, "get_button_state", result="B"),
)
BY_NAME = {c.name: c for c in COMMANDS.values()}

# Slots gaitcast streams, in this order: untared orientation (x, y, z, w), corrected
# gyro (rad/s), corrected accelerometer (g).
DRIVER_SLOTS = (0x06, 0x26, 0x27)

# Axis directions (0x74): the low 3 bits pick the output order of the natural axes
# (output axis i is natural axis AXIS_ORDERS[bits][i]); 0x20, 0x10, 0x08 then negate
# output X, Y, Z.
AXIS_ORDERS = ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0))
AXIS_NEGATE = (0x20, 0x10, 0x08)
ACCEL_RANGE_G = (2.0, 4.0, 8.0)
"""Accelerometer range setting (0x79) 0, 1, 2 in g."""


def checksum(data: bytes) -> int:
    """Additive checksum: the byte sum mod 256."""
    return sum(data) & 0xFF


def command(name_or_id: str | int) -> Command:
    """The :class:`Command` called ``name_or_id``."""
    try:
        return BY_NAME[name_or_id] if isinstance(name_or_id, str) else COMMANDS[name_or_id]
    except KeyError:
        raise ProtocolError(f"unknown 3-Space command {name_or_id!r}") from None


def build_command(name_or_id: str | int, *params: int | float, header: bool = True) -> bytes:
    """The bytes of one binary command.

    Parameters
    ----------
    name_or_id : str or int
        Command name (see :data:`COMMANDS`) or id.
    *params : int or float
        Parameters in order (slots are 8 ints, timing 3 ints, ...).
    header : bool
        Start byte 0xF9 (reply framed by the response header) or 0xF7 (bare reply).
    """
    cmd = command(name_or_id)
    try:
        payload = struct.pack(">" + cmd.params, *params)
    except struct.error as e:
        raise ProtocolError(f"{cmd.name}: bad parameters {params!r}: {e}") from None
    body = bytes((cmd.id,)) + payload
    return bytes((START_HEADER if header else START_BARE,)) + body + bytes((checksum(body),))


def slots_bytes(slot_ids: tuple[int, ...]) -> tuple[int, ...]:
    """Eight slot ids: ``slot_ids`` padded with the empty slot 0xFF."""
    if len(slot_ids) > 8:
        raise ProtocolError("at most 8 stream slots")
    return tuple(slot_ids) + (EMPTY_SLOT,) * (8 - len(slot_ids))


def slots_result_format(slot_ids: tuple[int, ...]) -> str:
    """struct codes of one stream packet's data for these slots."""
    codes = ""
    for s in slot_ids:
        if s == EMPTY_SLOT:
            continue
        cmd = COMMANDS.get(s)
        if cmd is None or cmd.result is None or cmd.params or not cmd.result:
            raise ProtocolError(f"command 0x{s:02X} cannot stream")
        codes += cmd.result
    return codes


@dataclass(frozen=True)
class HeaderLayout:
    """The response-header fields a bitfield switches on."""

    bits: int

    # Cached: the stream parser unpacks a header per packet (200 a second and more).
    @cached_property
    def fields(self) -> tuple[tuple[str, str], ...]:
        return tuple((name, code) for mask, name, code in HEADER_FIELDS if self.bits & mask)

    @cached_property
    def format(self) -> str:
        return ">" + "".join(code for _, code in self.fields)

    @cached_property
    def size(self) -> int:
        return struct.calcsize(self.format)

    @cached_property
    def _names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.fields)

    @cached_property
    def _struct(self) -> struct.Struct:
        return struct.Struct(self.format)

    def offset(self, name: str) -> int:
        """Byte offset of field ``name`` within the header."""
        codes = ""
        for field_name, code in self.fields:
            if field_name == name:
                return struct.calcsize(">" + codes)
            codes += code
        raise KeyError(name)

    def pack(self, **values: int) -> bytes:
        return self._struct.pack(*(values[name] for name in self._names))

    def unpack(self, data: bytes, offset: int = 0) -> dict[str, int]:
        return dict(zip(self._names, self._struct.unpack_from(data, offset)))


@dataclass(frozen=True)
class Response:
    """One framed reply or stream packet.

    Attributes
    ----------
    echo : int
        The command it answers, or :data:`STREAM_ECHO` for a stream packet.
    success : bool
    timestamp : int or None
        Sensor time, u32 microseconds (wraps every 71.6 min).
    data : bytes
        The result bytes.
    """

    echo: int
    success: bool
    timestamp: int | None
    data: bytes

    @property
    def is_stream(self) -> bool:
        return self.echo == STREAM_ECHO


class ResponseParser:
    """Frames header-carrying replies and stream packets out of a byte stream.

    Parameters
    ----------
    header_bits : int
        The response-header bitfield in force; must include echo, checksum and
        length (:data:`FRAMING_BITS`) so packets can be delimited and checked.
    stream_size : int or None
        Data bytes of one stream packet (from the slots); ``None``: not streaming.

    Attributes
    ----------
    packets, corrupt_bytes, resyncs : int
        Framed packets; bytes discarded while searching for a boundary; times the
        parser lost and then found the framing again.
    """

    def __init__(self, header_bits: int = DRIVER_HEADER, stream_size: int | None = None) -> None:
        if header_bits & FRAMING_BITS != FRAMING_BITS:
            raise ProtocolError(f"header 0x{header_bits:02X} lacks echo|checksum|length (0x4C): cannot frame packets")
        self.layout = HeaderLayout(header_bits)
        self._echo_at = self.layout.offset("echo")
        self.stream_size = stream_size
        self.expected: dict[int, int | None] = {}  # echo -> expected data length
        self._buffer = bytearray()
        self.packets = 0
        self.corrupt_bytes = 0
        self.resyncs = 0
        self._lost = False

    def expect(self, command_id: int, size: int | None = None) -> None:
        """Accept a reply to ``command_id`` (its table length unless ``size`` is given)."""
        self.expected[command_id] = size if size is not None else COMMANDS[command_id].result_size

    def feed(self, data: bytes) -> list[Response]:
        """Add received bytes; return the packets they completed, in order."""
        self._buffer += data
        out: list[Response] = []
        buf, hsize = self._buffer, self.layout.size
        pos = 0
        while len(buf) - pos >= hsize:
            h = self.layout.unpack(buf, pos)
            size = self._size_for(h)
            if size is None:
                pos = self._slide(buf, pos)
                continue
            end = pos + hsize + size
            if end > len(buf):
                break  # wait for the rest
            payload = bytes(buf[pos + hsize : end])
            if checksum(payload) != h["checksum"]:
                pos = self._slide(buf, pos)
                continue
            if self._lost:
                self.resyncs += 1
                self._lost = False
            out.append(Response(h["echo"], h.get("success", 0) == 0, h.get("timestamp"), payload))
            self.packets += 1
            if h["echo"] != STREAM_ECHO:
                self.expected.pop(h["echo"], None)
            pos = end
        del buf[:pos]
        return out

    def _size_for(self, h: dict[str, int]) -> int | None:
        """The data length a header must announce to be believed, or None."""
        echo, length = h["echo"], h["length"]
        if echo == STREAM_ECHO:
            if self.stream_size is None or length != self.stream_size or h.get("success", 0) != 0:
                return None
            return length
        if echo not in self.expected:
            return None
        want = self.expected[echo]
        if h.get("success", 0) != 0:
            return length if length == 0 else None  # a failure carries no data
        return length if want is None or length == want else None

    def _slide(self, buf: bytearray, pos: int) -> int:
        """Lost framing at ``pos``: the next position whose echo byte could start a
        packet (sliding one byte at a time, but skipping the hopeless ones fast)."""
        echoes = set(self.expected)
        if self.stream_size is not None:
            echoes.add(STREAM_ECHO)
        nxt = len(buf) - self.layout.size + 1
        for e in echoes:
            i = buf.find(bytes((e,)), pos + 1 + self._echo_at)
            if i >= 0:
                nxt = min(nxt, i - self._echo_at)
        nxt = max(nxt, pos + 1)
        self.corrupt_bytes += nxt - pos
        self._lost = True
        return nxt

    def pending(self) -> int:
        """Bytes held while waiting for the rest of a packet."""
        return len(self._buffer)


def parse_stream_data(data: bytes, slot_ids: tuple[int, ...]) -> tuple:
    """Unpack one stream packet's data into the slots' values (a flat tuple)."""
    return struct.unpack(">" + slots_result_format(slot_ids), data)


# ---------------------------------------------------------------- ASCII mode
# A line is ":ID[,p1,p2,...]\n" (no header) or ";ID..." (header values first);
# replies are comma-separated values ending in CR LF. Wireless prefixes (">", "]")
# go to a dongle, which gaitcast does not speak.


@dataclass(frozen=True)
class AsciiCommand:
    """A parsed ASCII command line."""

    command: Command
    params: tuple
    header: bool


def parse_ascii_command(line: bytes | str) -> AsciiCommand:
    """Parse one ASCII command line (``b":38\\n"``, ``";82,5000,4294967295,0"``).

    Backspace edits the line as a terminal would. Raises :class:`ProtocolError` for
    an unknown prefix or command, or the wrong number or kind of parameters (the
    firmware ignores such a line).
    """
    text = line.decode("ascii", "replace") if isinstance(line, bytes) else line
    chars: list[str] = []
    for ch in text.rstrip("\r\n"):
        if ch == "\b":
            if chars:
                chars.pop()
        else:
            chars.append(ch)
    text = "".join(chars).strip()
    if not text or text[0] not in ":;":
        raise ProtocolError(f"ASCII command must start with ':' or ';': {text!r}")
    fields = [f for f in text[1:].replace(" ", ",").split(",") if f != ""]
    if not fields:
        raise ProtocolError("ASCII command without a command id")
    try:
        cmd = command(int(fields[0]))
    except ValueError:
        raise ProtocolError(f"ASCII command id {fields[0]!r} is not a number") from None
    kinds = _expand(cmd.params)
    if len(fields) - 1 != len(kinds):
        raise ProtocolError(f"{cmd.name} takes {len(kinds)} parameters, got {len(fields) - 1}")
    params = []
    for kind, field in zip(kinds, fields[1:]):
        try:
            value = float(field)
        except ValueError:
            raise ProtocolError(f"{cmd.name}: parameter {field!r} is not a number") from None
        if kind != "f":
            if not value.is_integer():
                raise ProtocolError(f"{cmd.name}: parameter {field!r} must be a whole number")
            value = int(value)
        params.append(value)
    try:
        struct.pack(">" + cmd.params, *params)
    except struct.error:
        raise ProtocolError(f"{cmd.name}: parameters {tuple(params)} out of range") from None
    return AsciiCommand(cmd, tuple(params), text[0] == ";")


def _expand(codes: str) -> list[str]:
    """One struct code per value: '3f' -> ['f', 'f', 'f']; '12s' -> ['s'] (one string)."""
    out, count = [], ""
    for ch in codes:
        if ch.isdigit():
            count += ch
        else:
            out += [ch] if ch == "s" else [ch] * int(count or 1)
            count = ""
    return out


def format_ascii_values(values: tuple) -> bytes:
    """An ASCII reply line: floats with 5 decimals, ints plain, bytes as text."""
    parts = []
    for v in values:
        if isinstance(v, float):
            parts.append(f"{v:.5f}")
        elif isinstance(v, bytes):
            parts.append(v.decode("ascii", "replace"))
        else:
            parts.append(str(v))
    return (",".join(parts) + "\r\n").encode("ascii")


def parse_ascii_values(line: bytes | str, result: str) -> tuple:
    """Values of an ASCII reply line for a result format (e.g. ``"3f"``)."""
    text = line.decode("ascii", "replace") if isinstance(line, bytes) else line
    fields = text.rstrip("\r\n").split(",")
    kinds = _expand(result)
    if len(fields) != len(kinds):
        raise ProtocolError(f"ASCII reply has {len(fields)} values, expected {len(kinds)}: {text!r}")
    try:
        return tuple(float(f) if k == "f" else (f.encode() if k == "s" else int(f)) for k, f in zip(kinds, fields))
    except ValueError:
        raise ProtocolError(f"ASCII reply {text!r} has a non-numeric value") from None
