"""A 3-Space firmware 2.x sensor, emulated byte for byte (sans-I/O core).

:class:`EmulatedSensor` holds the sensor's state (response header, stream slots and
timing, tare, axis directions, ranges, filter mode, committed vs volatile settings,
the microsecond timestamp) and turns host bytes into reply bytes; :meth:`stream`
produces the stream packets due by a given time. The pty/TCP shell and the fault
injection that acts on the byte stream live in :mod:`gaitcast.daemon.cmd_emulate`.

Behaviour follows ``reference/threespace-protocol.md`` section 15: requests are
delimited by start byte and the command's fixed parameter length; bad checksums
and incomplete requests are ignored; F7 replies are bare (nothing for setters), F9
replies carry the header; stream packets have echo 0xFF and a header only when
streaming was started with F9. Where the reference marks a point unverified the
emulator follows its suggestion: an unknown command gets silence (F7) or a failure
header with length 0 (F9); the reply to 0xDD is framed with the new bitfield.

The data come from an :class:`ImuStream` in gaitcast's right-handed sensor frame
(+X left, +Y up the shin, +Z anterior). The 3-Space's natural frame is
left-handed (+X right), so natural = (-x, y, z); the axis-directions setting then
maps natural axes to output axes (gaitcast's driver sets 0x20, negate X, which gives
back gaitcast's frame).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import struct
from dataclasses import dataclass, field

import numpy as np

from gaitcast.models import quat
from gaitcast.models.sensor.virtual_imu import GRAVITY, ImuStream
from gaitcast.protocol import threespace as ts

U32 = 1 << 32
FIRMWARE_VERSION = b"01Jan2016A00"
# Padded so both official APIs' slicings ([4:-8] and [4:-10], stripped) read "USB".
HARDWARE_VERSION = b"TSS-USB".ljust(24) + b"v2.0".ljust(8)
NORTH_FIELD = np.array([0.0, -0.35, 0.25])  # gauss, world frame: dipping towards +Z
GYRO_RANGE_DPS = (250.0, 500.0, 2000.0)
# Setters that store one byte after a range check: id -> (setting, largest value).
_RANGED = {
    0x10: ("euler_order", 5),
    0x74: ("axis_directions", 0x3D),
    0x79: ("accel_range", 2),
    0x7B: ("filter_mode", 5),
    0x7D: ("gyro_range", 2),
    0x7E: ("compass_range", 7),
}


@dataclass
class Settings:
    """The settings a commit (0xE1) persists."""

    header_bits: int = 0
    slots: tuple[int, ...] = (ts.EMPTY_SLOT,) * 8
    timing: tuple[int, int, int] = (10000, 0xFFFFFFFF, 0)  # interval, duration, delay (us)
    axis_directions: int = 0
    accel_range: int = 0
    gyro_range: int = 2
    compass_range: int = 1
    filter_mode: int = 1
    euler_order: int = 5
    led_mode: int = 0
    led_color: tuple[float, float, float] = (0.0, 0.0, 1.0)
    tare: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # w-first
    stream_at_boot: bool = False  # a committed, running session (see --already-streaming)
    stream_header_at_boot: bool = False


def _axis_matrix(directions: int) -> np.ndarray:
    """Matrix taking gaitcast-frame vectors to the sensor's output axes."""
    natural = np.diag([-1.0, 1.0, 1.0])
    order = ts.AXIS_ORDERS[directions & 0x07] if (directions & 0x07) < 6 else ts.AXIS_ORDERS[0]
    swap = np.zeros((3, 3))
    for out_axis, in_axis in enumerate(order):
        swap[out_axis, in_axis] = 1.0
    signs = np.array([-1.0 if directions & bit else 1.0 for bit in ts.AXIS_NEGATE])
    return (signs[:, None] * swap) @ natural


@functools.lru_cache(maxsize=None)
def _layout(header_bits: int) -> ts.HeaderLayout:
    return ts.HeaderLayout(header_bits)


@dataclass
class EmulatedSensor:
    """The sensor: feed it host bytes and a clock, get reply bytes and stream packets.

    Parameters
    ----------
    source : ImuStream
        Samples replayed in a loop at their own rate.
    serial_number : int
    boot_time : float
        Host clock (seconds) at power-up; the timestamp counts microseconds from it.
    timestamp_base : int
        The timestamp at power-up (``2**32 - 3e6`` for a wrap 3 s in).
    committed : Settings
        The settings stored in flash, loaded at power-up.
    filter_rate : float
        Filter-loop rate, Hz: timestamps are those of the latest loop tick (0: exact).
    drift_ppm : float
        How much faster than the host the sensor's clock runs.
    """

    STREAM_ECHO = ts.STREAM_ECHO
    BYTE_ORDER = ">"
    slots_format = staticmethod(ts.slots_result_format)

    source: ImuStream
    serial_number: int = 0x1234ABCD
    boot_time: float = 0.0
    timestamp_base: int = 0
    committed: Settings = field(default_factory=Settings)
    filter_rate: float = 0.0
    drift_ppm: float = 0.0

    def __post_init__(self) -> None:
        self.settings = dataclasses.replace(self.committed)
        self._inbox = bytearray()
        self.streaming = False
        self.stream_header = False
        self._next_due = 0.0
        self._stream_end = math.inf
        self.resets = 0  # software resets requested (the shell makes the port vanish)
        self.ignored = 0  # request bytes ignored (bad checksum, unknown, incomplete)
        self._last_start_byte = ts.START_BARE
        self.packets_sent = 0
        self._packed: dict[tuple, bytes] = {}  # (source index, settings) -> stream data
        if self.committed.stream_at_boot:
            self._start_stream(self.boot_time, self.committed.stream_header_at_boot)

    # ------------------------------------------------------------ state

    def timestamp(self, now: float) -> int:
        """The sensor's u32 microsecond clock at host time ``now`` (running
        ``drift_ppm`` fast, and read at the last filter-loop tick when
        ``filter_rate`` is set: the header carries the latest sample's time)."""
        elapsed = (now - self.boot_time) * (1.0 + self.drift_ppm * 1e-6)
        if self.filter_rate:
            elapsed = math.floor(elapsed * self.filter_rate + 1e-9) / self.filter_rate
        return (self.timestamp_base + int(round(elapsed * 1e6))) % U32

    def power_cycle(self, now: float) -> None:
        """Unplugged and plugged back, or reset: the committed settings, a clock
        from zero, streaming again only if a running session was committed."""
        self.boot_time = now
        self.timestamp_base = 0
        self.settings = dataclasses.replace(self.committed)
        self._inbox.clear()
        self.streaming = False
        if self.committed.stream_at_boot:
            self._start_stream(now, self.committed.stream_header_at_boot)

    def _sample(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Source accel (m/s^2), gyro (rad/s), orientation (w-first) at ``now``,
        looped, clipped to the configured ranges as the real sensor's would be."""
        s = self.source
        i = self._source_index(now)
        g, w = self._ranges()
        return np.clip(s.accel[i], -g, g), np.clip(s.gyro[i], -w, w), s.quat[i]

    def _source_index(self, now: float) -> int:
        """The looped source sample that plays at host time ``now``."""
        return int(round((now - self.boot_time) * self.source.rate)) % len(self.source)

    def _ranges(self) -> tuple[float, float]:
        """Accelerometer (m/s^2) and gyro (rad/s) full scale."""
        return ts.ACCEL_RANGE_G[self.settings.accel_range] * GRAVITY, float(np.radians(GYRO_RANGE_DPS[self.settings.gyro_range]))

    def _axes(self) -> np.ndarray:
        """Matrix taking gaitcast-frame vectors to the output axes."""
        return _axis_matrix(self.settings.axis_directions)

    def _values(self, command_id: int, now: float) -> tuple:
        """The result of a data command, in the output axes."""
        accel, gyro, q = self._sample(now)
        m = self._axes()
        det = float(np.linalg.det(m))

        def vec(v: np.ndarray) -> tuple:
            return tuple(float(x) for x in m @ v)

        def quat_xyzw(qq: np.ndarray) -> tuple:
            v = det * (m @ qq[1:])
            return (float(v[0]), float(v[1]), float(v[2]), float(qq[0]))

        tare = np.array(self.settings.tare)
        if command_id == 0x06:
            return quat_xyzw(q)
        if command_id == 0x00:
            return quat_xyzw(quat.multiply(quat.conjugate(tare), q))
        if command_id in (0x01, 0x07):
            qq = q if command_id == 0x07 else quat.multiply(quat.conjugate(tare), q)
            e = quat.to_euler(qq, "YXZ")  # pitch (X), yaw (Y), roll (Z), radians on the wire
            return (math.radians(e[1]), math.radians(e[0]), math.radians(e[2]))
        if command_id == 0x26:
            return vec(gyro)
        if command_id == 0x27:
            return vec(accel / GRAVITY)
        if command_id == 0x28:
            return vec(quat.rotate(quat.conjugate(q), NORTH_FIELD))
        if command_id == 0x25:
            return vec(gyro) + vec(accel / GRAVITY) + vec(quat.rotate(quat.conjugate(q), NORTH_FIELD))
        if command_id == 0x29:
            world = quat.rotate(q, accel) - np.array([0.0, GRAVITY, 0.0])
            return vec(world / GRAVITY)
        if command_id == 0x2B:
            return (24.5,)
        if command_id == 0x2C:
            return (24.5 * 9 / 5 + 32,)
        if command_id == 0x2D:
            return (1.0 if np.linalg.norm(gyro) < 0.05 else 0.0,)
        raise KeyError(command_id)

    def _getter(self, command_id: int) -> tuple | None:
        st = self.settings
        table = {
            0x51: st.slots,
            0x53: st.timing,
            0x80: (st.tare[1], st.tare[2], st.tare[3], st.tare[0]),
            0x8F: (st.axis_directions,),
            0x94: (st.accel_range,),
            0x98: (st.filter_mode,),
            0x9A: (st.gyro_range,),
            0x9B: (st.compass_range,),
            0x9C: (st.euler_order,),
            0xC8: (st.led_mode,),
            0xDE: (st.header_bits,),
            0xDF: (FIRMWARE_VERSION,),
            0xE6: (HARDWARE_VERSION,),
            0xED: (self.serial_number,),
            0xEF: st.led_color,
            0xFA: (0,),
        }
        return table.get(command_id)

    def _setter(self, command_id: int, params: tuple, now: float) -> bool:
        """Apply a setter; False when the sensor would refuse it."""
        st = self.settings
        if command_id == 0x50:
            try:
                fmt = ts.slots_result_format(tuple(params))
            except ts.ProtocolError:
                st.slots = (ts.EMPTY_SLOT,) * 8  # on failure all slots reset
                return False
            if struct.calcsize(">" + fmt) > 256:
                st.slots = (ts.EMPTY_SLOT,) * 8
                return False
            st.slots = tuple(params)
        elif command_id == 0x52:
            interval, duration, delay = params
            st.timing = (interval if interval == 0 or interval >= 1000 else 1000, duration, delay)
        elif command_id == 0x55:
            self._start_stream(now, self._last_start_byte == ts.START_HEADER)
        elif command_id == 0x56:
            self.streaming = False
        elif command_id == 0x5F:
            self.timestamp_base = (params[0] - int(round((now - self.boot_time) * 1e6))) % U32
        elif command_id == 0x60:
            st.tare = tuple(float(x) for x in self._sample(now)[2])
        elif command_id == 0x61:
            x, y, z, w = params
            st.tare = (w, x, y, z)
        elif command_id in _RANGED:
            name, largest = _RANGED[command_id]
            if params[0] > largest:
                return False
            setattr(st, name, params[0])
        elif command_id == 0xC4:
            st.led_mode = params[0]
        elif command_id == 0xEE:
            st.led_color = tuple(params)
        elif command_id == 0xDD:
            st.header_bits = params[0] & 0x7F
        elif command_id == 0xE0:
            self.settings = Settings()
        elif command_id == 0xE1:
            self.committed = dataclasses.replace(self.settings, stream_at_boot=False)
        elif command_id == 0xE2:
            self.resets += 1  # the shell makes the port vanish, then power_cycle()s
        elif command_id == 0x78:
            pass  # reset filter: nothing to reset in a replay
        else:
            return False
        return True

    # ------------------------------------------------------------ streaming

    def _start_stream(self, now: float, with_header: bool) -> None:
        interval, duration, delay = self.settings.timing
        self.streaming = True
        self.stream_header = with_header and self.settings.header_bits != 0
        self._stream_start = now + delay / 1e6
        self._sent = 0
        self._next_due = self._stream_start
        self._stream_end = math.inf if duration == 0xFFFFFFFF else self._stream_start + duration / 1e6

    @property
    def stream_interval(self) -> float:
        """Seconds between stream packets (interval 0: the 250 Hz filter loop)."""
        interval = self.settings.timing[0]
        return (interval or 4000) / 1e6

    def next_due(self) -> float:
        """Host time of the next stream packet (inf when not streaming)."""
        return self._next_due if self.streaming else math.inf

    def stream(self, now: float, max_packets: int = 1000) -> bytes:
        """Every stream packet due at or before ``now``, catching up after a stall."""
        out = bytearray()
        for _ in range(max_packets):
            if not self.streaming or self._next_due > now:
                break
            if self._next_due >= self._stream_end:
                self.streaming = False
                break
            due = self._next_due
            data = self._stream_data(due)
            if self.stream_header:
                out += self._header(self.STREAM_ECHO, True, data, due)
            out += data
            # Due times from the packet count, not a running sum: no drift, no float creep.
            self._sent += 1
            self.packets_sent += 1
            self._next_due = self._stream_start + self._sent * self.stream_interval
        return bytes(out)

    def prepare(self) -> None:
        """Compose the next stream packet's data before it is due (a sensor's
        firmware has it ready): its send then costs no packing, and the delay
        from its stamp to its write is the same on the source's first loop (packed
        then: ~80 us a packet) as after it (cached). Call it after writing."""
        if self.streaming and self._next_due < self._stream_end:
            self._stream_data(self._next_due)

    def _stream_data(self, now: float) -> bytes:
        # The data of a looped source sample under the same settings are the same
        # bytes: packed once (a crowd benchmark runs a dozen emulators beside the daemons).
        key = (self._source_index(now), tuple(vars(self.settings).values()))
        data = self._packed.get(key)
        if data is None:
            if len(self._packed) >= 4 * len(self.source):  # settings changed often: start afresh
                self._packed.clear()
            data = self._packed[key] = self._pack_slots(now)
        return data

    def _pack_slots(self, now: float) -> bytes:
        slots = tuple(s for s in self.settings.slots if s != ts.EMPTY_SLOT)
        values: tuple = ()
        for s in slots:
            values += self._values(s, now)
        return struct.pack(self.BYTE_ORDER + self.slots_format(slots), *values) if slots else b""

    # ------------------------------------------------------------ requests

    def _header(self, echo: int, success: bool, data: bytes, now: float) -> bytes:
        return _layout(self.settings.header_bits).pack(
            success=0 if success else 1,
            timestamp=self.timestamp(now),
            echo=echo,
            checksum=ts.checksum(data),
            logical_id=0xFE,
            serial=self.serial_number,
            length=len(data),
        )

    def _execute(self, command_id: int, params: tuple, now: float) -> tuple[bool, bytes]:
        """Run a command; (success, result bytes)."""
        cmd = ts.COMMANDS[command_id]
        if command_id == 0x54:
            return True, self._stream_data(now)
        if cmd.result and not cmd.params:
            values = self._getter(command_id)
            if values is None:
                values = self._values(command_id, now)
            return True, struct.pack(">" + cmd.result, *values)
        return self._setter(command_id, params, now), b""

    def receive(self, data: bytes, now: float) -> bytes:
        """Host bytes in, reply bytes out (binary and ASCII requests)."""
        self._inbox += data
        out = bytearray()
        buf = self._inbox
        while buf:
            start = buf[0]
            if start in (ts.START_BARE, ts.START_HEADER):
                if len(buf) < 2:
                    break
                cmd = ts.COMMANDS.get(buf[1])
                if cmd is None:
                    self.ignored += 1
                    if start == ts.START_HEADER and self.settings.header_bits:
                        out += self._header(buf[1], False, b"", now)
                    del buf[:2]
                    continue
                size = 3 + cmd.param_size
                if len(buf) < size:
                    break
                body = bytes(buf[1 : size - 1])
                if ts.checksum(body) != buf[size - 1]:
                    self.ignored += 1
                    del buf[:1]
                    continue
                params = struct.unpack(">" + cmd.params, body[1:]) if cmd.params else ()
                del buf[:size]
                self._last_start_byte = start
                ok, result = self._execute(cmd.id, params, now)
                if start == ts.START_HEADER and self.settings.header_bits:
                    out += self._header(cmd.id, ok, result if ok else b"", now)
                    out += result if ok else b""
                else:
                    out += result
            elif start in b":;":
                end = buf.find(b"\n")
                if end < 0:
                    if len(buf) > 256:
                        self.ignored += len(buf)
                        buf.clear()
                    break
                line = bytes(buf[: end + 1])
                del buf[: end + 1]
                out += self._ascii(line, now)
            else:
                self.ignored += 1
                del buf[:1]
        return bytes(out)

    def _ascii(self, line: bytes, now: float) -> bytes:
        try:
            request = ts.parse_ascii_command(line)
        except ts.ProtocolError:
            self.ignored += 1
            return b""  # the firmware ignores a malformed line
        self._last_start_byte = ts.START_BARE
        ok, result = self._execute(request.command.id, request.params, now)
        values: tuple = ()
        if ok and request.command.result:
            values = struct.unpack(">" + request.command.result, result)
        elif ok and request.command.id == 0x54:
            slots = tuple(s for s in self.settings.slots if s != ts.EMPTY_SLOT)
            values = struct.unpack(">" + ts.slots_result_format(slots), result) if slots else ()
        body = ts.format_ascii_values(values) if values else b""
        if not (request.header and self.settings.header_bits):
            return body
        layout = _layout(self.settings.header_bits)
        fields = layout.unpack(self._header(request.command.id, ok, body, now))
        head = ts.format_ascii_values(tuple(fields[n] for n, _ in layout.fields))
        return head.rstrip(b"\r\n") + b"," + body if body else head
