"""Firmware 3 backend of the 3-Space driver: Yost's official ``yostlabs`` API on
the driver's own pyserial port.

The API is the protocol implementation (settings protocol, header caching, packet
framing and realignment); gaitcast keeps what it owns for both generations: the
port, the reader thread and its reconnect loop, the timestamp timeline, the host
clock map and the counters (:mod:`gaitcast.daemon.sensor`). Installed with the
``tss3`` extra (``pip install 'gaitcast[tss3]'``); imported only once a firmware 3
sensor has been detected, so firmware 2.x users do not need it.

How the API is used, and where it needed help:

- :class:`PortCom` hands it the already-open port (any pyserial URL, including
  ``socket://``, which the API's own class refuses), counts the bytes it consumes,
  says the port does not re-enumerate (reconnecting is the driver's job: the API
  must not scan USB), and raises :class:`Stopped` from inside the API's waits once
  the driver is stopping (they would otherwise run their course: 0.5 s per
  settings reply, the port's set-up timeout; 2 s per command, three tries).
- :class:`ThreespaceSensor` retries settings reads and writes (the API retries
  commands, not settings: one corrupted byte in any of the ~20 settings it reads
  while connecting would fail the connect) and logs the sensor's debug lines
  instead of printing them on standard output.
- Identity is read and settings are written before streaming starts; nothing is
  asked of the sensor while it streams.
- Streaming: ``updateStreaming(max_checks=1)`` parses at most one packet per call; a
  call after which the API is misaligned skipped corrupt bytes, and its
  ``misaligned`` flag rising is one resynchronisation.
"""

from __future__ import annotations

import logging
import time

import serial
from yostlabs.communication.serial import ThreespaceSerialComClass
from yostlabs.tss3.api import ThreespaceSensor as YostSensor
from yostlabs.tss3.errors import DiscoveryError, InvalidKeyError, ResponseError, ThreespaceError, UnregisteredKeyError

from gaitcast.errors import DeviceError
from gaitcast.protocol import tss3

log = logging.getLogger(__name__)

SETUP_TIMEOUT = 0.5  # the port's timeout while connecting: the API's wait for each settings reply
MAX_STEPS = 512  # packets or skipped bytes handled per poll
SETTINGS_TRIES = 6
# What a corrupted or truncated reply makes the API raise: its own errors, a key
# that reads as an unregistered or an invalid one, and the plain Python errors of
# parsing bytes that are not what it expected (undecodable text, a short buffer,
# a missing value, a number that is not one).
_GARBLED = (ResponseError, UnregisteredKeyError, InvalidKeyError, ValueError, IndexError, AttributeError, TypeError)


class Stopped(DeviceError):
    """The driver is stopping: raised from the port, inside the API's waits."""


class PortCom(ThreespaceSerialComClass):
    """The API's serial com class over a port the driver opened.

    Parameters
    ----------
    port : serial.SerialBase
        Open port (any pyserial URL).
    should_stop : callable
        True once the driver is stopping.
    """

    def __init__(self, port: serial.SerialBase, should_stop=lambda: False) -> None:  # noqa: D107 - the parent's would open a new port
        self.ser = port
        self.peek_buffer = bytearray()
        self.peek_length = 0
        self._ThreespaceSerialComClass__port_info = None
        self.should_stop = should_stop
        self.consumed = 0

    def read(self, num_bytes: int):
        data = super().read(num_bytes)
        self.consumed += len(data)
        return data

    def read_until(self, expected: bytes) -> bytes:
        data = super().read_until(expected)
        self.consumed += len(data)
        return data

    @property
    def length(self) -> int:
        # The API polls this in its waits: the place to see stop. What is waiting is
        # buffered here rather than summed with in_waiting, because a socket://
        # port's in_waiting says only whether bytes wait (0 or 1), not how many.
        if self.should_stop():
            raise Stopped("stopped while talking to the sensor")
        if self.ser.in_waiting:
            self.peek_buffer += self._read_waiting()
            self.peek_length = len(self.peek_buffer)
        return self.peek_length

    def _read_waiting(self) -> bytes:
        if isinstance(self.ser, serial.Serial):  # a tty: in_waiting is the count
            return self.ser.read(self.ser.in_waiting)
        timeout, self.ser.timeout = self.ser.timeout, 0
        try:
            return self.ser.read(4096)
        finally:
            self.ser.timeout = timeout

    @property
    def reenumerates(self) -> bool:
        return False

    def wait_for_data(self) -> None:
        """Block until one more byte arrives (or the port's timeout)."""
        self.peek(self.length + 1)


def drain(com: PortCom, quiet: float = 0.05, deadline: float = 1.0) -> None:
    """Discard input until none arrives for ``quiet`` seconds, for at most
    ``deadline`` (between set-up requests: what is left is a garbled reply)."""
    start = last = time.monotonic()
    while time.monotonic() - last < quiet and time.monotonic() - start < deadline:
        if com.read_all():
            last = time.monotonic()
        else:
            time.sleep(0.005)


class ThreespaceSensor(YostSensor):
    """Yost's sensor class with settings reads and writes retried, and debug lines logged.

    Reads and the writes gaitcast makes are idempotent, so a garbled reply is
    drained (the API leaves it where it failed, so a plain retry would fail the
    same way) and the request sent again. On the fault test's line (0.5 % of bytes
    corrupted) the unaided API connected for none of 5 seeds in 20 s; with this,
    for all of them in 0.5 to 2 s.

    (It keeps the parent's name: the API finds its handlers for special commands,
    such as ``startStreaming``, by ``_<class name>__<command>``, and the two debug
    methods below replace the parent's by the same name mangling.)
    """

    def read_settings(self, *keys: str):
        return self._retried(super().read_settings, *keys)

    def write_settings(self, **kwargs):
        return self._retried(super().write_settings, **kwargs)

    def _retried(self, call, *args, **kwargs):
        for attempt in range(SETTINGS_TRIES):
            try:
                return call(*args, **kwargs)
            except _GARBLED:
                if attempt == SETTINGS_TRIES - 1:
                    raise
                drain(self.com)

    def __default_debug_callback(self, msg: str, sensor: YostSensor) -> None:
        log.info("sensor debug: %s", msg.strip())

    def __empty_debug_cache(self) -> None:
        pass  # each line was logged as it came


class Tss3Session:
    """One streaming connection to a firmware 3 sensor.

    Parameters
    ----------
    port : serial.SerialBase
        Open, drained port.
    rate : float
        Stream rate, Hz.
    read_timeout : float
        Seconds a streaming read waits.
    axis_order : str
        The ``axis_order`` setting (gaitcast's frame: ``"-xyz"``).
    accel_g : float
        Accelerometer range, g.
    should_stop : callable
        True once the driver is stopping (set-up then ends with :class:`Stopped`).
    """

    def __init__(
        self, port: serial.SerialBase, *, rate: float, read_timeout: float, axis_order: str, accel_g: float, should_stop=lambda: False
    ) -> None:
        self.corrupt_bytes = 0
        self.resyncs = 0
        self._com = PortCom(port, should_stop)
        port.timeout = SETUP_TIMEOUT
        try:
            api = self._connect()
            if api.in_bootloader:
                raise DeviceError("the firmware 3 sensor is in its bootloader: boot its firmware (Yost's 3-Space Suite) and retry")
            settings = {
                "stream_slots": ",".join(str(s) for s in tss3.DRIVER_SLOTS),
                "stream_hz": float(rate),
                "stream_duration": 0.0,
                "stream_delay": 0.0,
                "header_timestamp": 1,
                "axis_order": axis_order,
            }
            primary = str(api.read_settings("primary_accel")["primary_accel"]).split(",")[0]
            if primary:
                settings[f"range_accel{primary}"] = int(accel_g)
            err, done = api.write_settings(**settings)
            if err:
                key = list(settings)[min(done, len(settings) - 1)]
                raise DeviceError(f"the firmware 3 sensor refused setting {key}={settings[key]!r}")
            self.firmware = str(api.firmware_version)
            self.hardware = str(api.readVersionHardware()).strip()
            self.serial = f"{api.serial_number:016X}"
            api.startStreaming()
        except (ThreespaceError, *_GARBLED) as e:
            raise DeviceError(f"firmware 3 set-up failed ({type(e).__name__}: {e})") from None
        self.api = api
        port.timeout = read_timeout

    def _connect(self, tries: int = 3) -> ThreespaceSensor:
        """The API's connect (stop, bootloader probe, reading its settings), tried
        again when the probe's reply is garbled (the API does not retry it)."""
        for attempt in range(tries):
            try:
                return ThreespaceSensor(self._com)
            except (DiscoveryError, *_GARBLED):
                if attempt == tries - 1:
                    raise
                drain(self._com)
        raise AssertionError("unreachable")

    def poll(self) -> list[tuple[int, tuple]]:
        """Stream packets received so far, as (u32 timestamp, (qx, qy, qz, qw, gx,
        gy, gz, ax, ay, az)); waits up to the read timeout when there are none."""
        api, com = self.api, self._com
        out = []
        try:
            for _ in range(MAX_STEPS):
                before, was_misaligned = com.consumed, api.misaligned
                api.updateStreaming(max_checks=1)
                packet = api.getOldestStreamingPacket()
                if packet is not None:
                    q, g, a = packet.data
                    out.append((packet.header.timestamp, (*q, *g, *a)))
                elif com.consumed == before:
                    break  # a partial packet: wait for the rest
                elif api.misaligned:  # (else a debug line was read)
                    self.corrupt_bytes += com.consumed - before
                    self.resyncs += int(not was_misaligned)
            if not out:
                com.wait_for_data()
        except (ThreespaceError, *_GARBLED) as e:
            raise DeviceError(f"firmware 3 stream: {type(e).__name__}: {e}") from None
        return out
