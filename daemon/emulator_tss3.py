"""A 3-Space firmware 3 sensor, emulated well enough for Yost's official API.

:class:`EmulatedSensor3` is the firmware 2.x :class:`~gaitcast.daemon.emulator.EmulatedSensor`
(same source replay, clock, streaming scheduler and data commands: the ids of the
data commands did not change) speaking the firmware 3 protocol of
:mod:`gaitcast.protocol.tss3`: little-endian numbers, the key/value settings
protocol (binary and ASCII), the 6-bit header, stream packets echoing 84, and the
``UUU?UUU`` bootloader probe. The same shell (:mod:`gaitcast.daemon.cmd_emulate`)
serves it on a pty or TCP with the same faults.

What is emulated is what the official ``yostlabs`` API reads and writes while it
connects and streams (firmware version, serial number, valid command and component
lists, debug mode, header, stream slots and rate), plus the settings gaitcast's
driver sets (axis order, accelerometer range). Other keys answer ``<KEY_ERROR>``.
Unverified choices, to be checked with ``pytest -m hardware`` on a real sensor:
the factory header is 0 (the API then turns echo, checksum and length on), the
natural frame is the 2.x one (left-handed, ``axis_order`` permutes and negates it),
gyro rates are rad/s and accelerations g as in 2.x.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from dataclasses import dataclass, field

import numpy as np

from gaitcast.daemon.emulator import EmulatedSensor
from gaitcast.errors import ProtocolError
from gaitcast.models.sensor.virtual_imu import GRAVITY
from gaitcast.protocol import tss3

FIRMWARE_VERSION = "3.0.8"
HARDWARE_VERSION = "TSS-3 USB v1.0"
FAMILY_USB = 0x11  # serial-number family byte (bits 56-63) of a USB sensor
ACCEL_RANGES_G = (2, 4, 8, 16)
GYRO_RANGE_DPS = 2000.0
FILTER_RATE_HZ = 1000
MAX_REQUEST = 2048


@dataclass
class Settings3:
    """The settings ``commit`` persists (names as the keys; timing as in 2.x: interval,
    duration, delay in microseconds, duration 0xFFFFFFFF for ever)."""

    header_bits: int = 0
    slots: tuple[int, ...] = (tss3.EMPTY_SLOT,) * tss3.MAX_SLOTS
    timing: tuple[int, int, int] = (10000, 0xFFFFFFFF, 0)
    axis_order: str = "xyz"
    range_accel: int = 16
    debug_mode: int = 0
    filter_mode: int = 1
    led_mode: int = 0
    led_rgb: tuple[float, float, float] = (0.0, 0.0, 1.0)
    tare: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    stream_at_boot: bool = False
    stream_header_at_boot: bool = False


def axis_order_matrix(order: str) -> np.ndarray:
    """Matrix taking gaitcast-frame vectors to the output axes for an ``axis_order``
    such as ``"xyz"`` or ``"-xyz"`` (output axis i is the named natural axis, negated
    after a ``-``); raises ProtocolError for an invalid order."""
    axes, signs, sign = [], [], 1.0
    for ch in order.lower():
        if ch == "-" and sign > 0:
            sign = -1.0
        elif ch in "xyz":
            axes.append("xyz".index(ch))
            signs.append(sign)
            sign = 1.0
        else:
            raise ProtocolError(f"axis order {order!r}")
    if sorted(axes) != [0, 1, 2] or sign < 0:
        raise ProtocolError(f"axis order {order!r}")
    m = np.zeros((3, 3))
    for out_axis, (in_axis, s) in enumerate(zip(axes, signs)):
        m[out_axis, in_axis] = s
    return m @ np.diag([-1.0, 1.0, 1.0])  # the natural frame is left-handed (+X right)


@dataclass
class EmulatedSensor3(EmulatedSensor):
    """A firmware 3 sensor; the interface (``receive``, ``stream``, ``next_due``,
    ``power_cycle``, counters) is the 2.x emulator's. ``serial_number`` is the low
    32 bits of the 64-bit serial; the family byte says USB."""

    STREAM_ECHO = tss3.STREAM_ECHO
    BYTE_ORDER = "<"
    slots_format = staticmethod(tss3.slots_result_format)

    committed: Settings3 = field(default_factory=Settings3)

    # ------------------------------------------------------------ identity

    @property
    def serial64(self) -> int:
        return (FAMILY_USB << 56) | (self.serial_number & 0xFFFFFFFF)

    @property
    def short_serial(self) -> int:
        return (FAMILY_USB << 24) | (self.serial_number & 0xFFFFFF)

    def _ranges(self) -> tuple[float, float]:
        return self.settings.range_accel * GRAVITY, math.radians(GYRO_RANGE_DPS)

    def _axes(self) -> np.ndarray:
        return axis_order_matrix(self.settings.axis_order)

    # ------------------------------------------------------------ settings

    KEYS = {
        "serial_number": "U",
        "timestamp": "U",
        "version_firmware": "S",
        "version_hardware": "S",
        "update_rate_sensor": "u",
        "header": "b",
        **{f"header_{name}": "b" for _, name, _ in tss3.HEADER_FIELDS},
        "valid_commands": "S",
        "streamable_commands": "S",
        "stream_slots": "S",
        "stream_interval": "U",
        "stream_hz": "f",
        "stream_duration": "f",
        "stream_delay": "f",
        "debug_mode": "b",
        "axis_order": "S",
        "valid_accels": "S",
        "valid_gyros": "S",
        "valid_mags": "S",
        "valid_baros": "S",
        "primary_accel": "S",
        "range_accel0": "B",
        "valid_ranges_accel0": "S",
        "filter_mode": "b",
        "led_mode": "b",
        "led_rgb": "fff",
        "default": "",
        "commit": "",
        "reboot": "",
    }

    def read_setting(self, key: str, now: float) -> tuple | None:
        """A setting's values, None for an unknown or write-only key."""
        st = self.settings
        interval, duration, delay = st.timing
        bits = {f"header_{name}": mask for mask, name, _ in tss3.HEADER_FIELDS}
        if key in bits:
            return (int(bool(st.header_bits & bits[key])),)
        table = {
            "serial_number": lambda: self.serial64,
            "timestamp": lambda: self.timestamp(now),
            "version_firmware": lambda: FIRMWARE_VERSION,
            "version_hardware": lambda: HARDWARE_VERSION,
            "update_rate_sensor": lambda: FILTER_RATE_HZ,
            "header": lambda: st.header_bits,
            "valid_commands": lambda: ",".join(str(c) for c in sorted(tss3.COMMANDS)),
            "streamable_commands": lambda: ",".join(str(c) for c in tss3.STREAMABLE),
            "stream_slots": lambda: ",".join(str(s) for s in st.slots),
            "stream_interval": lambda: interval,
            "stream_hz": lambda: 1e6 / interval if interval else float(FILTER_RATE_HZ),
            "stream_duration": lambda: 0.0 if duration == 0xFFFFFFFF else duration / 1e6,
            "stream_delay": lambda: delay / 1e6,
            "debug_mode": lambda: st.debug_mode,
            "axis_order": lambda: st.axis_order,
            "valid_accels": lambda: "0",
            "valid_gyros": lambda: "0",
            "valid_mags": lambda: "0",
            "valid_baros": lambda: "",
            "primary_accel": lambda: "0",
            "range_accel0": lambda: st.range_accel,
            "valid_ranges_accel0": lambda: ",".join(str(r) for r in ACCEL_RANGES_G),
            "filter_mode": lambda: st.filter_mode,
            "led_mode": lambda: st.led_mode,
            "led_rgb": lambda: st.led_rgb,
        }
        if key not in table:
            return None
        value = table[key]()
        return value if isinstance(value, tuple) else (value,)

    def write_setting(self, key: str, values: tuple, now: float) -> bool:
        """Apply one setting; False when the sensor would refuse it."""
        st = self.settings
        interval, duration, delay = st.timing
        bits = {f"header_{name}": mask for mask, name, _ in tss3.HEADER_FIELDS}
        v = values[0] if values else None
        if key == "header":
            st.header_bits = int(v) & 0x3F
        elif key in bits:
            st.header_bits = (st.header_bits | bits[key]) if v else (st.header_bits & ~bits[key])
        elif key == "stream_slots":
            slots = []
            for item in str(v).split(","):
                try:
                    slot = int(item.split(":")[0])
                except ValueError:
                    return False
                if slot != tss3.EMPTY_SLOT and slot not in tss3.STREAMABLE:
                    return False
                slots.append(slot)
            if len(slots) > tss3.MAX_SLOTS:
                return False
            st.slots = tuple(slots) + (tss3.EMPTY_SLOT,) * (tss3.MAX_SLOTS - len(slots))
        elif key == "stream_interval":
            if v < 500:
                return False
            st.timing = (int(v), duration, delay)
        elif key == "stream_hz":
            if not 0 < v <= 2000:
                return False
            st.timing = (int(round(1e6 / v)), duration, delay)
        elif key == "stream_duration":
            st.timing = (interval, 0xFFFFFFFF if v == 0 else int(round(v * 1e6)), delay)
        elif key == "stream_delay":
            st.timing = (interval, duration, int(round(v * 1e6)))
        elif key == "timestamp":
            self.timestamp_base = (int(v) - int(round((now - self.boot_time) * 1e6))) % (1 << 32)
        elif key == "axis_order":
            try:
                axis_order_matrix(str(v))
            except ProtocolError:
                return False
            st.axis_order = str(v)
        elif key == "primary_accel":
            return str(v) == "0"  # the one accelerometer
        elif key == "range_accel0":
            if v not in ACCEL_RANGES_G:
                return False
            st.range_accel = int(v)
        elif key in ("debug_mode", "filter_mode", "led_mode"):
            setattr(st, key, int(v))
        elif key == "led_rgb":
            st.led_rgb = tuple(float(x) for x in values)
        elif key == "default":
            self.settings = Settings3()
        elif key == "commit":
            self.committed = dataclasses.replace(self.settings, stream_at_boot=False)
        elif key == "reboot":
            self.resets += 1
        else:
            return False  # read-only or unknown
        return True

    # ------------------------------------------------------------ commands

    def _header(self, echo: int, success: bool, data: bytes, now: float) -> bytes:
        return tss3.pack_header(
            self.settings.header_bits,
            status=0 if success else 1,
            timestamp=self.timestamp(now),
            echo=echo,
            checksum=tss3.checksum(data),
            serial=self.short_serial,
            length=len(data),
        )

    def _command(self, command_id: int, params: tuple, now: float) -> tuple[bool, bytes]:
        cmd = tss3.COMMANDS[command_id]
        if command_id == 84:
            return True, self._stream_data(now)
        if command_id == 94:
            return True, struct.pack("<Q", self.timestamp(now))
        if cmd.result:
            return True, struct.pack("<" + cmd.result, *self._values(command_id, now))
        if command_id == 85:
            self._start_stream(now, self._last_start_byte == tss3.START_HEADER)
        elif command_id == 86:
            self.streaming = False
        elif command_id == 95:
            self.write_setting("timestamp", params, now)
        elif command_id == 96:
            self.settings.tare = tuple(float(x) for x in self._sample(now)[2])
        elif command_id == 225:
            self.write_setting("commit", (), now)
        elif command_id == 226:
            self.resets += 1
        return True, b""  # 61, 120, 181: nothing to stop or reset in a replay

    # ------------------------------------------------------------ requests

    def receive(self, data: bytes, now: float) -> bytes:
        """Host bytes in, reply bytes out."""
        self._inbox += data
        buf = self._inbox
        out = bytearray()
        while buf:
            start = buf[0]
            if start in (tss3.START_BARE, tss3.START_HEADER):
                reply = self._binary_command(buf, now)
            elif start in (tss3.READ_SETTINGS, tss3.READ_SETTINGS_BARE):
                reply = self._binary_read(buf, now)
            elif start in (tss3.WRITE_SETTINGS, tss3.WRITE_SETTINGS_BARE):
                reply = self._binary_write(buf, now)
            elif start in b"?!":
                reply = self._ascii(buf, now)
            else:
                self.ignored += 1  # line noise, and the U's of the bootloader probe
                del buf[:1]
                continue
            if reply is None:  # incomplete: wait for more bytes
                if len(buf) > MAX_REQUEST:
                    self.ignored += 1
                    del buf[:1]
                    continue
                break
            out += reply
        return bytes(out)

    def _binary_command(self, buf: bytearray, now: float) -> bytes | None:
        if len(buf) < 2:
            return None
        start, cmd = buf[0], tss3.COMMANDS.get(buf[1])
        if cmd is None:
            self.ignored += 1
            reply = self._header(buf[1], False, b"", now) if start == tss3.START_HEADER else b""
            del buf[:2]
            return reply
        size = 3 + cmd.param_size
        if len(buf) < size:
            return None
        body = bytes(buf[1 : size - 1])
        if tss3.checksum(body) != buf[size - 1]:
            self.ignored += 1
            del buf[:1]
            return b""
        params = struct.unpack("<" + cmd.params, body[1:]) if cmd.params else ()
        del buf[:size]
        self._last_start_byte = start
        ok, result = self._command(cmd.id, params, now)
        if start == tss3.START_HEADER:
            return self._header(cmd.id, ok, result, now) + result
        return result

    def _binary_read(self, buf: bytearray, now: float) -> bytes | None:
        end = buf.find(b"\0", 1)
        if end < 0 or len(buf) < end + 2:
            return None
        keys = bytes(buf[1:end])
        ok = tss3.checksum(keys) == buf[end + 1]
        with_id = buf[0] == tss3.READ_SETTINGS
        del buf[: end + 2]
        if not ok:
            self.ignored += 1
            return b""
        body = bytearray()
        names = keys.decode("ascii", "replace").split(";")
        for i, key in enumerate(names):
            values = self.read_setting(key, now)
            if values is None:
                body += tss3.KEY_ERROR.encode() + b"\0"
            else:
                body += key.encode() + b"\0" + tss3.encode_value(self.KEYS[key], values)
            body += b";" if i < len(names) - 1 else b"\0"
        reply = bytes(body) + bytes([tss3.checksum(body)])
        return (struct.pack("<I", tss3.READ_ID) if with_id else b"") + reply

    def _binary_write(self, buf: bytearray, now: float) -> bytes | None:
        start, pos, pending = buf[0], 1, []
        while True:
            end = buf.find(b"\0", pos)
            if end < 0:
                return None
            key = bytes(buf[pos:end]).decode("ascii", "replace")
            codes = self.KEYS.get(key)
            if codes is None:
                # Without the key's format the value's length is unknown: the rest
                # of what arrived cannot be parsed.
                self.ignored += 1
                buf.clear()
                return self._write_reply(1, len(pending), start)
            decoded = tss3.decode_value(codes, bytes(buf), end + 1) if codes else ((), end + 1)
            if decoded is None or len(buf) <= decoded[1]:
                return None
            values, pos = decoded
            pending.append((key, values))
            sep = buf[pos]
            pos += 1
            if sep == 0:
                break
            if sep != ord(";"):
                self.ignored += 1
                del buf[:1]
                return b""
        if len(buf) <= pos:
            return None
        ok = tss3.checksum(bytes(buf[1:pos])) == buf[pos]
        del buf[: pos + 1]
        if not ok:
            self.ignored += 1
            return b""
        successes = 0
        for key, values in pending:
            if not self.write_setting(key, values, now):
                break
            successes += 1
        return self._write_reply(int(successes < len(pending)), successes, start)

    @staticmethod
    def _write_reply(err: int, successes: int, start: int) -> bytes:
        head = struct.pack("<I", tss3.WRITE_ID) if start == tss3.WRITE_SETTINGS else b""
        return head + bytes([err, successes, (err + successes) % 256])

    def _ascii(self, buf: bytearray, now: float) -> bytes | None:
        end = buf.find(b"\n")
        if end < 0:
            return None
        line = bytes(buf[:end]).decode("ascii", "replace").strip()
        del buf[: end + 1]
        items = [i for i in line[1:].split(";") if i]
        if line.startswith("?"):
            answers = []
            for key in items:
                values = self.read_setting(key, now)
                answers.append(tss3.KEY_ERROR if values is None else f"{key}={tss3.format_ascii(self.KEYS[key], values)}")
            return (";".join(answers) + "\r\n").encode()
        successes = 0
        for item in items:
            key, _, text = item.partition("=")
            codes = self.KEYS.get(key)
            try:
                values = tss3.parse_ascii(codes, text) if codes else ()
            except ProtocolError:
                break
            if codes is None or not self.write_setting(key, values, now):
                break
            successes += 1
        return f"{int(successes < len(items))},{successes}\r\n".encode()
