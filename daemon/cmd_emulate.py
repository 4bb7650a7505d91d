"""``gaitcast emulate``: a 3-Space sensor on a pty (raw mode) or a TCP port.

The first line printed is the device to open: a stable symlink to the current pty
(it survives ``--vanish-after``, like a udev name does for a re-plugged sensor) or
``socket://127.0.0.1:PORT``. The sensor replays IMU samples synthesised from a BVH
take (or read from an IMU file) in a loop, and injects faults on request.

Fault options: ``--corrupt-rate P`` (each sent byte altered with probability P),
``--drop-rate P`` (each sent byte lost), ``--garbage-at-connect`` (random bytes before
anything else), ``--already-streaming`` (a committed session streaming, without
header, since power-up), ``--timestamp-near-wrap [S]`` (the u32 microsecond clock
wraps S s after start, default 3), ``--overflow-after S`` (streaming stops silently after S s, as the
firmware does when its buffer overflows), ``--vanish-after S --vanish-for S`` (the
sensor is unplugged and plugged back: the port disappears, then the sensor restarts
from its committed settings with its clock at zero). A software reset (0xE2) makes
the port vanish for 0.5 s, as a real one re-enumerates. Timing realism:
``--filter-rate HZ`` stamps packets with the latest filter-loop tick instead of the
exact send time, ``--drift-ppm X`` makes the sensor's clock run fast.

On exit it logs one line ``emulator stats {...}`` (JSON) on stderr: bytes sent,
bytes corrupted and dropped, packets, vanishings.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import select
import signal
import socket
import tempfile
import time
import tty
from dataclasses import asdict, dataclass

import numpy as np

from gaitcast.argtypes import positive_float, probability
from gaitcast.daemon.emulator import U32, EmulatedSensor, Settings
from gaitcast.daemon.emulator_tss3 import EmulatedSensor3, Settings3
from gaitcast.errors import ConfigError, DeviceError
from gaitcast.models.motion.retarget import load_take
from gaitcast.models.motion.samples import resolve_bvh
from gaitcast.models.sensor.imu_io import load_imu
from gaitcast.models.sensor.virtual_imu import NoiseModel, synthesize_imu
from gaitcast.protocol import threespace as ts
from gaitcast.protocol import tss3

log = logging.getLogger(__name__)


@dataclass
class Faults:
    """What goes wrong, and when (seconds from start)."""

    corrupt_rate: float = 0.0
    drop_rate: float = 0.0
    garbage_at_connect: bool = False
    already_streaming: bool = False
    timestamp_near_wrap: float | None = None  # seconds after power-up the u32 clock wraps
    overflow_after: float | None = None
    vanish_after: float | None = None
    vanish_for: float = 3.0


@dataclass
class Stats:
    bytes_sent: int = 0
    bytes_corrupted: int = 0
    bytes_dropped: int = 0
    bytes_unread: int = 0  # written while nobody read the port (pty buffer full)
    garbage_bytes: int = 0
    packets: int = 0
    packets_before_first_command: int = 0  # streamed by a session left running
    vanished: int = 0
    overflow_stops: int = 0


class FaultyWire:
    """Applies byte corruption and loss to everything the sensor sends."""

    def __init__(self, faults: Faults, rng: np.random.Generator, stats: Stats) -> None:
        self.faults, self.rng, self.stats = faults, rng, stats

    def apply(self, data: bytes) -> bytes:
        if not data or not (self.faults.corrupt_rate or self.faults.drop_rate):
            return data
        arr = np.frombuffer(data, dtype=np.uint8).copy()
        if self.faults.corrupt_rate:
            hit = self.rng.random(len(arr)) < self.faults.corrupt_rate
            arr[hit] ^= self.rng.integers(1, 256, size=int(hit.sum()), dtype=np.uint8)
            self.stats.bytes_corrupted += int(hit.sum())
        if self.faults.drop_rate:
            keep = self.rng.random(len(arr)) >= self.faults.drop_rate
            self.stats.bytes_dropped += int((~keep).sum())
            arr = arr[keep]
        return arr.tobytes()


class PtyPort:
    """A pseudo-terminal in raw mode behind a stable symlink."""

    def __init__(self, link: str) -> None:
        self.link = link
        self.master = self.slave = -1

    @property
    def url(self) -> str:
        return self.link

    def open(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # a cooked pty would eat binary bytes (0x0D, 0x11, 0x13, ...)
        tty.setraw(self.master)
        os.set_blocking(self.master, False)
        tmp = f"{self.link}.{os.getpid()}.tmp"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, self.link)

    def fileno(self) -> int:
        return self.master

    def read(self) -> bytes:
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, InterruptedError):
            return b""

    def write(self, data: bytes, stats: Stats) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master, view)
            except BlockingIOError:
                stats.bytes_unread += len(view)  # nobody is reading: the bytes are lost
                return
            stats.bytes_sent += n
            view = view[n:]

    def close(self) -> None:
        if os.path.lexists(self.link):
            os.unlink(self.link)
        for fd in (self.master, self.slave):
            if fd >= 0:
                os.close(fd)
        self.master = self.slave = -1

    def new_connection(self) -> bool:
        return False


class TcpPort:
    """One client at a time on 127.0.0.1 (pyserial URL ``socket://127.0.0.1:PORT``)."""

    def __init__(self, host: str, port: int) -> None:
        self.host, self.port = host, port
        self.listener: socket.socket | None = None
        self.client: socket.socket | None = None
        self._new = False

    @property
    def url(self) -> str:
        return f"socket://{self.host}:{self.port}"

    def open(self) -> None:
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind((self.host, self.port))
        self.port = self.listener.getsockname()[1]
        self.listener.listen(1)
        self.listener.setblocking(False)

    def fileno(self) -> int:
        return (self.client or self.listener).fileno()  # type: ignore[union-attr]

    def read(self) -> bytes:
        if self.client is None:
            try:
                self.client, _ = self.listener.accept()  # type: ignore[union-attr]
            except BlockingIOError:
                return b""
            self.client.setblocking(False)
            self.client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._new = True
            return b""
        try:
            data = self.client.recv(4096)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data:  # the client went away: wait for the next one
            self.client.close()
            self.client = None
        return data

    def write(self, data: bytes, stats: Stats) -> None:
        if self.client is None:
            stats.bytes_unread += len(data)
            return
        try:
            n = self.client.send(data)
        except BlockingIOError:
            n = 0
        except OSError:
            n = 0
        stats.bytes_sent += n
        stats.bytes_unread += len(data) - n

    def close(self) -> None:
        for s in (self.client, self.listener):
            if s is not None:
                s.close()
        self.client = self.listener = None

    def new_connection(self) -> bool:
        new, self._new = self._new, False
        return new


def _garbage(rng: np.random.Generator, stats: Stats) -> bytes:
    data = rng.integers(0, 256, size=int(rng.integers(50, 400)), dtype=np.uint8).tobytes()
    stats.garbage_bytes += len(data)
    return data


def run_emulator(
    sensor: EmulatedSensor,
    port: PtyPort | TcpPort,
    faults: Faults,
    *,
    seed: int = 0,
    duration: float | None = None,
    ready=None,
    should_stop=lambda: False,
) -> Stats:
    """Serve ``sensor`` on ``port`` until ``duration`` elapses or ``should_stop()``.

    ``ready(url)`` is called once the port exists.
    """
    rng = np.random.default_rng(seed)
    stats = Stats()
    wire = FaultyWire(faults, rng, stats)
    start = sensor.boot_time
    port.open()
    if faults.garbage_at_connect:
        port.write(_garbage(rng, stats), stats)
    # A session left running is already streaming before anyone can know the port.
    port.write(wire.apply(sensor.stream(time.monotonic())), stats)
    stats.packets_before_first_command = sensor.packets_sent
    if ready:
        ready(port.url)
    resets_seen = 0
    commanded = False
    vanish_at = start + faults.vanish_after if faults.vanish_after is not None else float("inf")
    overflow_at = start + faults.overflow_after if faults.overflow_after is not None else float("inf")
    try:
        while not should_stop():
            now = time.monotonic()
            if duration is not None and now - start >= duration:
                break
            if now >= vanish_at or sensor.resets > resets_seen:
                # Unplugged (or reset): the port goes away, the sensor powers off;
                # back, it starts from its committed settings with a fresh clock.
                away = faults.vanish_for if now >= vanish_at else 0.5
                resets_seen = sensor.resets
                vanish_at = float("inf")
                port.close()
                stats.vanished += 1
                log.info("port vanished for %.1f s", away)
                back = time.monotonic() + away
                while time.monotonic() < back and not should_stop():
                    time.sleep(min(0.05, max(0.0, back - time.monotonic())))
                port.open()
                sensor.power_cycle(time.monotonic())
                if faults.garbage_at_connect:
                    port.write(_garbage(rng, stats), stats)
                continue
            if sensor.streaming and now >= overflow_at:
                sensor.streaming = False  # the firmware stops the session without a word
                overflow_at = float("inf")
                stats.overflow_stops += 1
                log.info("streaming stopped silently (overflow)")
            timeout = max(0.0, min(sensor.next_due() - now, 0.05))
            readable, _, _ = select.select([port], [], [], timeout)
            now = time.monotonic()
            if readable:
                data = port.read()
                if port.new_connection() and faults.garbage_at_connect:
                    port.write(_garbage(rng, stats), stats)
                if data:
                    commanded = True
                    port.write(wire.apply(sensor.receive(data, now)), stats)
            packets = sensor.stream(now)
            if packets:
                port.write(wire.apply(packets), stats)
            sensor.prepare()
            if not commanded:
                stats.packets_before_first_command = sensor.packets_sent
            stats.packets = sensor.packets_sent
    finally:
        port.close()
    return stats


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast emulate", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--bvh", default="sample:walk", help="take to synthesise the IMU from (default sample:walk)")
    src.add_argument("--imu", help="recorded IMU file (.npz or .csv from gaitcast synth-imu -o)")
    p.add_argument("--rate", type=positive_float, default=200.0, help="native sample rate of the synthesised IMU, Hz")
    p.add_argument("--frame-time", type=positive_float, help="seconds per BVH frame, overriding the header")
    p.add_argument("--noise", choices=NoiseModel.LEVELS, default="low", help="sensor noise on the synthesised IMU")
    p.add_argument("--tcp", type=int, metavar="PORT", help="serve on 127.0.0.1:PORT (0: any free port) instead of a pty")
    p.add_argument("--link", help="symlink path for the pty (default: in a new temporary folder)")
    p.add_argument("--firmware", choices=("2", "3"), default="2", help="protocol generation: 2 (2.x, big-endian) or 3 (TSS firmware 3, what Yost's yostlabs API speaks)")
    p.add_argument("--serial-number", type=lambda s: int(s, 16), default=0x1234ABCD, help="hex serial number")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=positive_float, help="exit after this many seconds")
    p.add_argument("--corrupt-rate", type=probability, default=0.0, metavar="P")
    p.add_argument("--drop-rate", type=probability, default=0.0, metavar="P")
    p.add_argument("--garbage-at-connect", action="store_true")
    p.add_argument("--already-streaming", action="store_true")
    p.add_argument("--timestamp-near-wrap", type=positive_float, nargs="?", const=3.0, metavar="S", help="the u32 clock wraps S s after start (default 3)")
    p.add_argument("--overflow-after", type=positive_float, metavar="S")
    p.add_argument("--vanish-after", type=positive_float, metavar="S")
    p.add_argument("--vanish-for", type=positive_float, default=3.0, metavar="S")
    p.add_argument("--filter-rate", type=positive_float, metavar="HZ", help="stamp packets with the latest filter-loop tick at this rate (default: exact times)")
    p.add_argument("--drift-ppm", type=float, default=0.0, help="the sensor clock runs this many ppm fast")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.imu:
        stream = load_imu(args.imu)
    else:
        motion = load_take(resolve_bvh(args.bvh), frame_time=args.frame_time).motion
        stream = synthesize_imu(motion, rate=args.rate, noise=NoiseModel.level(args.noise, seed=args.seed))
    faults = Faults(
        corrupt_rate=args.corrupt_rate,
        drop_rate=args.drop_rate,
        garbage_at_connect=args.garbage_at_connect,
        already_streaming=args.already_streaming,
        timestamp_near_wrap=args.timestamp_near_wrap,
        overflow_after=args.overflow_after,
        vanish_after=args.vanish_after,
        vanish_for=args.vanish_for,
    )
    if args.firmware == "3":
        kind, settings, slots = EmulatedSensor3, Settings3, ts.DRIVER_SLOTS + (tss3.EMPTY_SLOT,) * (tss3.MAX_SLOTS - len(ts.DRIVER_SLOTS))
    else:
        kind, settings, slots = EmulatedSensor, Settings, ts.slots_bytes(ts.DRIVER_SLOTS)
    # --already-streaming: a previous user committed a running session (no header, 200 Hz) to flash.
    committed = settings(slots=slots, timing=(5000, 0xFFFFFFFF, 0), stream_at_boot=True) if faults.already_streaming else settings()
    now = time.monotonic()
    sensor = kind(
        stream,
        serial_number=args.serial_number,
        boot_time=now,
        timestamp_base=(U32 - int(faults.timestamp_near_wrap * 1e6)) if faults.timestamp_near_wrap else 0,
        committed=committed,
        filter_rate=args.filter_rate or 0.0,
        drift_ppm=args.drift_ppm,
    )
    made_folder = None
    if args.tcp is not None:
        port: PtyPort | TcpPort = TcpPort("127.0.0.1", args.tcp)
    else:
        if args.link is None:
            made_folder = tempfile.mkdtemp(prefix="gaitcast-emulator-")
        link = args.link or os.path.join(made_folder, "tty")
        if os.path.exists(link) and not os.path.islink(link):
            raise ConfigError(f"--link {link}: exists and is not a symlink")
        port = PtyPort(link)

    stop = {"now": False}

    def on_signal(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    def ready(url: str) -> None:
        print(url, flush=True)
        log.info("emulating a 3-Space firmware %s (serial %08X) at %s, %d samples at %g Hz looped", args.firmware, sensor.serial_number, url, len(stream), stream.rate)

    try:
        stats = run_emulator(sensor, port, faults, seed=args.seed, duration=args.duration, ready=ready, should_stop=lambda: stop["now"])
    except OSError as e:
        raise DeviceError(f"emulator port: {e}") from None
    finally:
        if made_folder:
            os.rmdir(made_folder)
    log.info("emulator stats %s", json.dumps(asdict(stats)))
    return 0
