"""The 3-Space driver over any pyserial URL, for both protocol generations.

``/dev/ttyACM0``, ``socket://127.0.0.1:7000`` or an emulator's pty all work: the
device is a URL (``serial.serial_for_url``). A reader thread owns the port:

1. connect: stop any running session (``F7 56 56``, the same bytes for both
   generations) and drain until the port is quiet; then tell the generations apart
   (:meth:`ThreeSpaceSensor.detect`, unless ``firmware`` names one): a 2.x sensor
   answers ``F7 DF DF`` (firmware version) with a ``ddMonYYYY`` date, firmware 3
   answers the settings probe ``UUU?UUU`` with ``<KEY_ERROR>``.
2. firmware 2.x: identify with firmware version, hardware version and serial number
   (bare F7 replies, each checked and retried); set the response header to 0x4F and
   read it back; from then on every command uses F9 and its framed reply: stream
   slots (untared orientation, corrected gyro, corrected accelerometer), timing
   (interval from the native rate, forever, no delay), axis directions (0x20:
   gaitcast's right-handed sensor frame), start streaming. Bytes are fed to the
   sans-I/O parser (:class:`gaitcast.protocol.threespace.ResponseParser`).
   Firmware 3: Yost's official API does set-up and framing
   (:mod:`gaitcast.daemon.sensor_tss3`, the ``tss3`` extra) with the same slots.
3. stream: blocking reads with a short timeout, stream packets turned into
   :class:`ImuSample` (m/s^2, rad/s, w-first quaternion, sensor time unwrapped and
   validated, mapped to the host's monotonic clock), the same for both generations.
4. trouble: a vanished port, a read error or no packet for ``stall_timeout``
   (the firmware stops silently on overflow) ends the session; the thread reports
   ``reconnecting`` and retries with exponential backoff, forever, until stopped.

Every wait has a deadline and sees stop (inside Yost's API too: its port checks);
nothing sleeps in the hope that bytes will have arrived.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import struct
import termios
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np
import serial

from gaitcast.daemon.sensor_clock import HostClockMap, SensorTimeline, sample_time
from gaitcast.errors import DeviceError
from gaitcast.models.sensor.features import FRAME_RATE
from gaitcast.models.sensor.virtual_imu import GRAVITY
from gaitcast.protocol import threespace as ts
from gaitcast.protocol import tss3

log = logging.getLogger(__name__)

SLOTS = ts.DRIVER_SLOTS
STREAM_FORMAT = ">" + ts.slots_result_format(SLOTS)
STREAM_SIZE = struct.calcsize(STREAM_FORMAT)
AXIS_GAITCAST = 0x20  # natural XYZ with X negated: +X left, +Y up the shin, +Z anterior
FIRMWARE_CHOICES = tss3.FIRMWARE_CHOICES


def _is_firmware_date(reply: bytes) -> bool:
    """A 2.x firmware version starts with its build date, ``ddMonYYYY``."""
    try:
        time.strptime(reply[:9].decode("ascii"), "%d%b%Y")
        return True
    except (ValueError, UnicodeDecodeError):
        return False


class _Session(Protocol):
    """A streaming session (:class:`_Stream2x`, or the firmware 3 ``Tss3Session``):
    its packets, and its count of framing trouble."""

    corrupt_bytes: int
    resyncs: int

    def poll(self) -> list[tuple[int, tuple]]: ...


class _Stream2x:
    """Stream packets of a configured 2.x session, as (timestamp, values)."""

    def __init__(self, port: serial.SerialBase, parser: ts.ResponseParser, early: list[ts.Response]) -> None:
        self.port, self.parser, self._early = port, parser, early
        # A read waits for the rest of a packet (or takes what is waiting): one
        # wake-up per packet, not one for its first byte and another for the rest;
        # never for bytes of the next packet (that would hold this one a period back).
        self._packet = parser.layout.size + (parser.stream_size or 0)

    @property
    def corrupt_bytes(self) -> int:
        return self.parser.corrupt_bytes

    @property
    def resyncs(self) -> int:
        return self.parser.resyncs

    def poll(self) -> list[tuple[int, tuple]]:
        """Packets read within one port timeout (first those that came with the start ack)."""
        responses, self._early = self._early, []
        want = max(self._packet - self.parser.pending(), self.port.in_waiting, 1)
        responses += [r for r in self.parser.feed(self.port.read(want)) if r.is_stream]
        return [(r.timestamp or 0, struct.unpack(STREAM_FORMAT, r.data)) for r in responses]


WAKE_BATCH = 64
"""Samples after which a waiting :meth:`ThreeSpaceSensor.read` wakes anyway."""

NAP_MARGIN_S = 0.010
"""How long before the frame-completing sample can arrive a reader that slept
waits for it on the port again (:meth:`ThreeSpaceSensor._stream`): more than a
sleep overshoots on a busy host (on this 2-core virtual machine, idle: p99 2.5 ms,
at most 10 ms, with the GIL of a busy daemon on top); the envelope's own error is
a tenth of a millisecond."""


class SensorState(str, enum.Enum):
    CONNECTING = "connecting"
    STREAMING = "streaming"
    RECONNECTING = "reconnecting"
    STOPPED = "stopped"


@dataclass(frozen=True)
class ImuSample:
    """One sensor sample.

    Attributes
    ----------
    sensor_time : float
        Seconds, the sensor's clock unwrapped; monotonic across reconnects.
    host_time_ns : int
        The sample time on the host's monotonic clock (``time.monotonic_ns``).
    receive_ns : int
        When the packet was read from the port (host monotonic ns).
    accel : sequence of 3 floats
        Specific force, m/s^2, sensor frame.
    gyro : sequence of 3 floats
        Angular rate, rad/s, sensor frame.
    quat : sequence of 4 floats
        Sensor orientation (untared), w-first.

    The reader makes them tuples (a numpy array per value and packet is most of
    a packet's cost at 200 Hz); any sequence of floats will do.
    """

    sensor_time: float
    host_time_ns: int
    receive_ns: int
    accel: Sequence[float]
    gyro: Sequence[float]
    quat: Sequence[float]


@dataclass(frozen=True)
class SensorInfo:
    firmware: str
    hardware: str
    serial: str
    generation: int = 2  # protocol generation: 2 (firmware 2.x) or 3 (TSS firmware 3)


@dataclass
class SensorCounters:
    """What the driver saw (a snapshot; see :attr:`ThreeSpaceSensor.counters`).

    ``corrupt`` counts corruption events: framing lost and found again (``resyncs``)
    plus timestamps rejected as corrupt (``timestamp_rejects``); ``corrupt_bytes`` the
    bytes discarded while resynchronising; ``gaps`` the samples missing by timestamp
    (lost to corruption, drops or a reconnect); ``duplicates`` samples that repeated
    the previous timestamp; ``dropped`` samples discarded because nobody read them;
    ``polls`` the reads of the port while streaming (a reader that sleeps between
    frames makes about three a frame, not one a packet).
    """

    packets: int = 0
    samples: int = 0
    corrupt: int = 0
    corrupt_bytes: int = 0
    resyncs: int = 0
    gaps: int = 0
    reconnects: int = 0
    stalls: int = 0
    timestamp_rejects: int = 0
    timestamp_wraps: int = 0
    duplicates: int = 0
    dropped: int = 0
    polls: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class ThreeSpaceSensor:
    """A 3-Space sensor streaming in a background thread.

    Parameters
    ----------
    url : str
        pyserial URL of the device.
    rate : float
        Native streaming rate, Hz (the stream interval is ``1e6 / rate`` us).
    axis_directions : int
        Axis-directions byte sent to the sensor (default: gaitcast's frame).
    accel_range : int
        Accelerometer range setting: 0 = 2 g, 1 = 4 g, 2 = 8 g (default: a running
        shin peaks near 4 g, the factory 2 g would clip it).
    read_timeout : float
        Seconds a blocking read waits.
    stall_timeout : float
        Seconds without a stream packet before the session is restarted (at least
        three sample intervals).
    backoff : tuple of float
        First and largest wait between reconnect attempts, seconds.
    buffer : int
        Samples held for the consumer; older ones are dropped (and counted).
    firmware : str
        ``"auto"`` (detect on every connect), ``"2"`` or ``"3"``.
    """

    def __init__(
        self,
        url: str,
        *,
        rate: float = 200.0,
        axis_directions: int = AXIS_GAITCAST,
        accel_range: int = 2,
        read_timeout: float = 0.02,
        stall_timeout: float = 1.0,
        backoff: tuple[float, float] = (0.2, 5.0),
        buffer: int = 4096,
        firmware: str = "auto",
    ) -> None:
        if not 1.0 <= rate <= 1000.0:
            raise ValueError(f"rate {rate} Hz: a 3-Space streams at 1 to 1000 Hz")
        if firmware not in FIRMWARE_CHOICES:
            raise ValueError(f"firmware {firmware!r}: one of {', '.join(FIRMWARE_CHOICES)}")
        if not 0 <= accel_range < len(ts.ACCEL_RANGE_G):
            raise ValueError(f"accel_range {accel_range}: 0, 1 or 2 ({', '.join(f'{g:g}' for g in ts.ACCEL_RANGE_G)} g)")
        self._axis_order = tss3.axis_order(axis_directions)  # firmware 3's form of the same setting (raises if invalid)
        self.firmware = firmware
        self.url = url
        self.rate = rate
        self.axis_directions = axis_directions
        self.accel_range = accel_range
        self.read_timeout = read_timeout
        self.stall_timeout = max(stall_timeout, 3.0 / rate)
        self.backoff = backoff
        self.state = SensorState.STOPPED
        self.info: SensorInfo | None = None
        self.last_error: str | None = None
        self._own = SensorCounters()  # what the driver counts itself
        self._framing: _Session | ts.ResponseParser | None = None  # what counts this session's corrupt bytes, resyncs
        self._closed = (0, 0)  # corrupt bytes and resyncs of earlier sessions
        self._timeline = SensorTimeline(1.0 / rate)
        self._clock = HostClockMap()
        self._samples: deque[ImuSample] = deque()
        self._buffer = buffer
        self._ready = threading.Condition()
        self._wake_at: float | None = None  # read()'s: notify it only from this sensor time on
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_sample_ns: int | None = None
        self._last_time: float | None = None  # the last sample's sensor time
        self._streamed = False

    # ------------------------------------------------------------ public

    @property
    def counters(self) -> SensorCounters:
        """A snapshot of every counter (read from any thread)."""
        c = dataclasses.replace(self._own)
        framing = self._framing
        c.corrupt_bytes = self._closed[0] + (framing.corrupt_bytes if framing else 0)
        c.resyncs = self._closed[1] + (framing.resyncs if framing else 0)
        tl = self._timeline
        c.timestamp_rejects, c.timestamp_wraps, c.duplicates, c.gaps = tl.rejected, tl.wraps, tl.duplicates, tl.gaps
        c.corrupt = c.resyncs + c.timestamp_rejects
        return c

    @property
    def drift_ppm(self) -> float:
        """How fast the sensor's clock runs against the host's, parts per million
        (positive: fast)."""
        return self._clock.drift_ppm

    @property
    def clock_health(self) -> dict[str, float | int]:
        """The host-clock map's state: ``drift_ppm``; ``windows`` in its fit (known
        from 3; 30 when settled); ``outliers``, windows it left out (spoiled by
        corrupt timestamps); ``retracted``, samples kept out of its envelope (found
        corrupt after they were handed out); ``residual_us``, the windows' median height above the
        fitted line (the transport's jitter, plus up to a filter tick)."""
        c = self._clock
        return {"drift_ppm": round(c.drift_ppm, 2), "windows": c.windows, "outliers": c.outliers, "retracted": c.retracted, "residual_us": round(c.residual_us, 1)}

    def start(self) -> None:
        """Start the reader thread (it connects, streams and reconnects by itself)."""
        if self._thread is not None:
            raise RuntimeError("already started")
        self._stop.clear()
        self.state = SensorState.CONNECTING
        self._thread = threading.Thread(target=self._run, name=f"3space-{self.url}", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 3.0) -> bool:
        """Stop streaming and the thread; True once the thread has ended (within
        ``timeout`` seconds: every wait inside it is short and checks for stop)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                return False
            self._thread = None
        return True

    def __enter__(self) -> ThreeSpaceSensor:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def read(self, timeout: float, wake_at: float | None = None) -> list[ImuSample]:
        """Every sample received so far; waits up to ``timeout`` s for the first one,
        or, with ``wake_at`` (sensor seconds), for one at or after that time (the
        one that completes a frame; or ``WAKE_BATCH`` samples): the caller then
        wakes once a frame, not once a sample, with no frame later for it.
        Returns what arrived (possibly nothing) when the time is up."""
        deadline = time.monotonic() + timeout
        with self._ready:
            self._wake_at = wake_at
            try:
                while not self._samples or not (
                    wake_at is None or self._samples[-1].sensor_time >= wake_at - 1e-9 or len(self._samples) >= WAKE_BATCH
                ):
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._ready.wait(left)
            finally:
                self._wake_at = None
            out = list(self._samples)
            self._samples.clear()
        return out

    def wait_for_state(self, state: SensorState, timeout: float) -> bool:
        """True once the driver reaches ``state`` within ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while self.state != state:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    # ------------------------------------------------------------ thread

    def _run(self) -> None:
        delay = self.backoff[0]
        while not self._stop.is_set():
            self._streamed = False
            try:
                self._session()
            except (DeviceError, serial.SerialException, OSError, termios.error, ValueError) as e:
                # The port vanished (a vanished tty fails with termios.error, which is
                # not an OSError), a bad URL, or a device that does not answer.
                self.last_error = str(e)
                log.warning("%s: %s", self.url, e)
            except Exception as e:  # noqa: BLE001 - the reader must outlive any failure
                self.last_error = f"{type(e).__name__}: {e}"
                log.exception("%s: unexpected error in the reader; reconnecting", self.url)
            if self._stop.is_set():
                break
            if self._streamed:
                delay = self.backoff[0]
            self.state = SensorState.RECONNECTING
            log.info("%s: reconnecting in %.1f s", self.url, delay)
            self._stop.wait(delay)
            delay = min(delay * 2, self.backoff[1])
        self.state = SensorState.STOPPED

    def _session(self) -> None:
        """One connection: set up, then stream until trouble (an exception) or stop."""
        self.state = SensorState.CONNECTING
        port = serial.serial_for_url(self.url, baudrate=115200, timeout=self.read_timeout, write_timeout=1.0)
        try:
            self._stop_and_drain(port)
            generation = self.detect(port) if self.firmware == "auto" else int(self.firmware)
            stream = self._start_tss3(port) if generation == 3 else self._start_2x(port)
            if self._last_sample_ns is not None:
                self._timeline.restart((time.monotonic_ns() - self._last_sample_ns) / 1e9)
                self._own.reconnects += 1
            self._clock.reset()
            self.state = SensorState.STREAMING
            self._streamed = True
            log.info("%s: streaming %g Hz from %s (firmware %s) serial %s", self.url, self.rate, self.info.hardware, self.info.firmware, self.info.serial)
            self._stream(stream)
        finally:
            if self._framing is not None:
                self._closed = (self._closed[0] + self._framing.corrupt_bytes, self._closed[1] + self._framing.resyncs)
                self._framing = None
            if self._stop.is_set():
                try:
                    port.write(ts.build_command("stop_streaming", header=False))
                except Exception:  # noqa: BLE001 - best effort: the port may be gone
                    pass
            port.close()

    # ------------------------------------------------------------ set-up

    def _check_stop(self) -> None:
        if self._stop.is_set():
            raise DeviceError("stopped while connecting")

    def _stop_and_drain(self, port: serial.SerialBase, quiet: float = 0.1, deadline: float = 3.0) -> None:
        """Stop any session and read until the port has been quiet for ``quiet`` s."""
        end = time.monotonic() + deadline
        port.write(ts.build_command("stop_streaming", header=False))
        last_data = time.monotonic()
        sends = 1
        while time.monotonic() - last_data < quiet:
            self._check_stop()
            if time.monotonic() > end:
                if sends >= 3:
                    raise DeviceError(f"still sending after {sends} stop commands in {deadline:.0f} s each")
                port.write(ts.build_command("stop_streaming", header=False))
                sends += 1
                end = time.monotonic() + deadline
            if port.read(max(1, port.in_waiting)):
                last_data = time.monotonic()
        port.reset_input_buffer()

    def detect(self, port: serial.SerialBase, tries: int = 3, timeout: float = 0.3) -> int:
        """The protocol generation of the (quiet) device on ``port``: 2 or 3.

        Raises DeviceError naming both probes and what came back when neither
        generation answers (or a firmware 3 sensor sits in its bootloader).
        """
        answers: dict[str, bytes] = {"2.x": b"", "3": b""}
        for _ in range(tries):
            reply = self._exchange(port, ts.build_command("get_firmware_version", header=False), timeout, size=12)
            answers["2.x"] = reply or answers["2.x"]
            if len(reply) == 12 and _is_firmware_date(reply):
                return 2
            reply = self._exchange(port, tss3.PROBE, timeout, done=lambda b: b"\r\n" in b or b.startswith(b"OK"))
            answers["3"] = reply or answers["3"]
            if tss3.KEY_ERROR.encode() in reply:
                return 3
            if reply.startswith(b"OK"):
                raise DeviceError("a firmware 3 sensor in its bootloader answered: boot its firmware (Yost's 3-Space Suite) and retry")
        raise DeviceError(
            "no 3-Space protocol answered: tried firmware 2.x (F7 DF DF, get firmware version: "
            f"got {answers['2.x'][:24]!r}) and firmware 3 (UUU?UUU settings probe: got {answers['3'][:24]!r}), "
            f"{tries} times each; check the device path, that nothing else holds the port, and the sensor's power"
        )

    def _exchange(self, port: serial.SerialBase, request: bytes, timeout: float, *, size: int | None = None, done=None) -> bytes:
        """Send ``request`` to a quiet port and read the reply: ``size`` bytes, or
        until ``done(bytes)``, or what came within ``timeout`` seconds."""
        port.reset_input_buffer()
        port.write(request)
        data = bytearray()
        end = time.monotonic() + timeout
        while time.monotonic() < end and not (len(data) >= size if size is not None else done(data)):
            self._check_stop()
            data += port.read(size - len(data) if size is not None else max(1, port.in_waiting))
        return bytes(data)

    def _bare(self, port: serial.SerialBase, name: str, timeout: float = 0.5) -> bytes:
        """Send an F7 command and read its fixed-size reply, within ``timeout``."""
        cmd = ts.command(name)
        size = cmd.result_size or 0
        data = self._exchange(port, ts.build_command(cmd.id, header=False), timeout, size=size)
        if len(data) < size:
            raise DeviceError(f"no answer to {name} ({len(data)} of {size} bytes in {timeout} s): is this a 3-Space 2.x sensor?")
        return bytes(data)

    def _checked(self, port: serial.SerialBase, name: str, valid, tries: int = 4) -> bytes:
        """A bare reply that passes ``valid`` twice in a row (F7 replies have no checksum)."""
        previous = reply = None
        for _ in range(tries * 2):
            reply = self._bare(port, name)
            if valid(reply):
                if reply == previous:
                    return reply
                previous = reply
            else:
                previous = None
        raise DeviceError(f"{name}: no consistent valid answer in {tries * 2} tries (last {reply!r})")

    def _identify(self, port: serial.SerialBase) -> SensorInfo:
        firmware = self._checked(port, "get_firmware_version", _is_firmware_date)
        hardware = self._checked(port, "get_hardware_version", lambda b: b.startswith(b"TSS-"))
        serial_no = self._checked(port, "get_serial_number", lambda b: True)
        # Set the header bare (which bitfield frames the reply to 0xDD is unverified),
        # then read it back until it says 0x4F.
        for _ in range(4):
            port.write(ts.build_command("set_response_header", ts.DRIVER_HEADER, header=False))
            if struct.unpack(">I", self._bare(port, "get_response_header"))[0] == ts.DRIVER_HEADER:
                break
        else:
            raise DeviceError("the sensor did not take response header 0x4F")
        return SensorInfo(
            firmware=firmware.decode("ascii", "replace"),
            hardware=hardware.decode("ascii", "replace").strip(),
            serial=f"{struct.unpack('>I', serial_no)[0]:08X}",
        )

    def _transact(self, port: serial.SerialBase, parser: ts.ResponseParser, name: str, *params, tries: int = 4) -> list[ts.Response]:
        """Send an F9 command until its framed reply arrives; returns the stream
        packets that came with it (none are thrown away)."""
        cmd = ts.command(name)
        stream: list[ts.Response] = []
        for _ in range(tries):
            parser.expect(cmd.id)
            port.write(ts.build_command(cmd.id, *params))
            end = time.monotonic() + 0.5
            answered = False
            while time.monotonic() < end and not answered:
                self._check_stop()
                for r in parser.feed(port.read(max(1, port.in_waiting))):
                    if r.is_stream:
                        stream.append(r)
                    elif r.echo == cmd.id:
                        if not r.success:
                            raise DeviceError(f"the sensor refused {name}{params}")
                        answered = True
                if name == "start_streaming" and stream:
                    answered = True  # the ack was lost, but the stream is flowing
            if answered:
                return stream
        raise DeviceError(f"no reply to {name} after {tries} tries")

    def _start_2x(self, port: serial.SerialBase) -> _Stream2x:
        """Identify, then slots, timing, axes, range, start: a streaming 2.x session."""
        self.info = self._identify(port)
        parser = ts.ResponseParser(ts.DRIVER_HEADER)
        self._framing = parser
        self._transact(port, parser, "set_stream_slots", *ts.slots_bytes(SLOTS))
        self._transact(port, parser, "set_stream_timing", int(round(1e6 / self.rate)), 0xFFFFFFFF, 0)
        self._transact(port, parser, "set_axis_directions", self.axis_directions)
        self._transact(port, parser, "set_accelerometer_range", self.accel_range)
        parser.stream_size = STREAM_SIZE
        return _Stream2x(port, parser, self._transact(port, parser, "start_streaming"))

    def _start_tss3(self, port: serial.SerialBase) -> _Session:
        """A streaming firmware 3 session through Yost's API (the ``tss3`` extra)."""
        try:
            from gaitcast.daemon.sensor_tss3 import Tss3Session
        except ImportError as e:
            raise DeviceError(f"a firmware 3 sensor needs Yost's yostlabs API: pip install 'gaitcast[tss3]' ({e})") from None
        session = Tss3Session(
            port,
            rate=self.rate,
            read_timeout=self.read_timeout,
            axis_order=self._axis_order,
            accel_g=ts.ACCEL_RANGE_G[self.accel_range],
            should_stop=self._stop.is_set,
        )
        self.info = SensorInfo(firmware=session.firmware, hardware=session.hardware, serial=session.serial, generation=3)
        self._framing = session
        return session

    # ------------------------------------------------------------ streaming

    def _stream(self, stream: _Session) -> None:
        """Turn the session's packets into samples until trouble or stop.

        Once a consumer has waited for the sample that completes a frame
        (:meth:`read`'s ``wake_at``; the next frames' follow every 1/30 s of
        sensor time) and the host-clock map is known, the thread sleeps until
        :data:`NAP_MARGIN_S` before that sample can arrive, and the
        packets before it wait in the port's buffer: it wakes about three times a
        frame instead of once a packet (a Python thread's wake-up, not the
        parsing, is most of a reader's cost at 200 Hz). The packets read from the
        buffer carry a late receive time; the map follows the lower envelope,
        which the packets read as they arrive keep defining."""
        last_packet = time.monotonic()
        early_ns = NAP_MARGIN_S * 1e9
        due = None  # sensor time from which a sample completes the consumer's next frame
        while not self._stop.is_set():
            packets = stream.poll()
            self._own.polls += 1
            now_ns = time.monotonic_ns()
            for timestamp, values in packets:
                self._on_packet(timestamp, values, now_ns)
            if packets:
                last_packet = time.monotonic()
                due = self._wake_at if self._wake_at is not None else due
                if due is not None and self._last_time is not None:
                    if due <= self._last_time + 1e-9:  # passed: the frame after the last sample's
                        due += (np.floor((self._last_time - due) * FRAME_RATE + 1e-6) + 1.0) / FRAME_RATE
                    self._nap(due, now_ns, early_ns)
            elif time.monotonic() - last_packet > self.stall_timeout:
                self._own.stalls += 1
                raise DeviceError(f"no stream packet for {self.stall_timeout:.1f} s (sensor stopped or overflowed)")

    def _nap(self, due: float, received_ns: int, early_ns: float) -> None:
        """Sleep until ``early_ns`` before a sample stamped ``due`` (sensor s) can
        arrive, at most a frame; not at all while packets arrive earlier than the
        map says they can (a clock that stepped, a map not yet caught up: it is
        no bound then)."""
        earliest, last = self._clock.earliest_ns(due), self._clock.earliest_ns(self._last_time)
        if earliest is None or received_ns < last - early_ns:
            return
        nap = (earliest - early_ns - time.monotonic_ns()) / 1e9
        if nap > 0:
            self._stop.wait(min(nap, 1.0 / FRAME_RATE))

    def _on_packet(self, timestamp: int, values: tuple, receive_ns: int) -> None:
        """One stream packet: u32 sensor timestamp (us) and its ten values
        (quaternion x, y, z, w; gyro rad/s; accelerometer g)."""
        self._own.packets += 1
        timed = sample_time(self._timeline, self._clock, timestamp, receive_ns)
        if timed is None:
            return
        t, host_ns = timed
        x, y, z, w, gx, gy, gz, ax, ay, az = values
        sample = ImuSample(
            sensor_time=t,
            host_time_ns=host_ns,
            receive_ns=receive_ns,
            accel=(ax * GRAVITY, ay * GRAVITY, az * GRAVITY),
            gyro=(gx, gy, gz),
            quat=(w, x, y, z),
        )
        self._last_sample_ns = receive_ns
        self._last_time = t
        with self._ready:
            if len(self._samples) >= self._buffer:
                self._samples.popleft()
                self._own.dropped += 1
            self._samples.append(sample)
            self._own.samples += 1
            if self._wake_at is None or t >= self._wake_at - 1e-9 or len(self._samples) >= WAKE_BATCH:
                self._ready.notify()
