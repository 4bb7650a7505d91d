"""Crash-safe recordings of a daemon's raw sensor samples (``.gcr`` files).

A recording keeps exactly what the live pipeline was fed: every
:class:`~gaitcast.daemon.sensor.ImuSample` in the order the daemon pushed it, in
float64 (the driver's values, bit for bit), and every silence flush
(:meth:`Pipeline.flush <gaitcast.daemon.pipeline.Pipeline.flush>`) with the host
time it was called with, and every heading reset (``Pipeline.re_anchor``). ``gaitcast replay`` feeds them through the same pipeline
again (:mod:`gaitcast.daemon.cmd_replay`).

Layout (all integers and floats little-endian)::

    header   magic      8 bytes  89 47 43 52 0D 0A 1A 0A  ("\\x89GCR\\r\\n\\x1a\\n")
             version    u16      format version, 1
             flags      u16      0 (reserved)
             length     u32      N, bytes of the JSON that follows
             json       N bytes  UTF-8 JSON object (see :func:`make_header`)
             crc        u32      CRC-32 of every header byte before it
    records  112 bytes each, until the end of the file:
             tag        2 bytes  b"RS" sample, b"RF" flush, b"RA" heading reset,
                                 b"RI" sensor info, b"RE" end
             reserved   u16      0
             body       104 bytes, by tag:
                 RS  sensor_time f64 (s), host_time_ns i64, receive_ns i64 (host
                     monotonic ns), accel 3 x f64 (m/s^2), gyro 3 x f64 (rad/s),
                     quat 4 x f64 (w, x, y, z)
                 RF  now_ns i64 (host monotonic ns passed to Pipeline.flush), zeros
                 RA  position 3 x f64 (m, world), heading f64 (rad): a heading
                     reset (Pipeline.re_anchor) before the next sample, zeros
                 RI  firmware, hardware, serial: UTF-8, NUL-separated, NUL-padded
                 RE  mono_ns i64, wall_ns i64 (host monotonic and Unix ns at the
                     close), samples i64 (RS records written), zeros
             crc        u32      CRC-32 of tag, reserved and body

Crash safety: records are only ever appended, each batch with one ``write(2)``
(a killed process loses nothing the daemon had read), and ``fsync(2)`` runs at most
every ``fsync_interval_s`` seconds and at the close (a power cut loses at most that
interval). Every record carries its own CRC, so a reader keeps everything before a
torn tail (a partial last record: counted in ``torn_bytes``) and skips a damaged
record anywhere (``corrupt_records``); records are fixed-size, so one damaged record
never hides the ones after it. A clean close appends an ``RE`` record
(``complete``); a file without one was cut short (a crash, a kill, a full disk).

Write errors (a full disk, a revoked permission) never propagate out of
:meth:`RecordingWriter.write`: the writer stops, logs once, keeps the error in
:attr:`RecordingWriter.error` (the daemon's ``status`` shows it) and what it had
written stays readable.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

from gaitcast.daemon.sensor import ImuSample, SensorInfo
from gaitcast.errors import DataError, GaitcastError
from gaitcast.files import fsync_directory

log = logging.getLogger(__name__)

MAGIC = b"\x89GCR\r\n\x1a\n"
"""First 8 bytes of every recording (a non-ASCII byte, then CR LF, ^Z, LF: a file
mangled by a text-mode copy no longer matches)."""
FORMAT_VERSION = 1
SUFFIX = ".gcr"

_HEAD = struct.Struct("<8sHHI")  # magic, version, flags, json length
_CRC = struct.Struct("<I")
_PREFIX = struct.Struct("<2sH")  # tag, reserved
BODY_SIZE = 104
RECORD_SIZE = _PREFIX.size + BODY_SIZE + _CRC.size
"""Bytes per record: 112."""
_SAMPLE = struct.Struct("<dqq3d3d4d")
_FLUSH = struct.Struct("<q")
_END = struct.Struct("<qqq")
_ANCHOR = struct.Struct("<4d")
assert _SAMPLE.size == BODY_SIZE and RECORD_SIZE == 112

TAG_SAMPLE, TAG_FLUSH, TAG_ANCHOR, TAG_INFO, TAG_END = b"RS", b"RF", b"RA", b"RI", b"RE"
MAX_HEADER_JSON = 1 << 20
"""Larger header lengths are damage, not a header."""


class RecordingError(GaitcastError, OSError):
    """A recording cannot be created (its folder or file cannot be written): the
    ``record.directory`` the configuration names is unusable, exit 78 like every
    path an option or the configuration names (it never ends the daemon: the
    control channel's ``record-start`` replies with it, ``[record] enabled`` logs it)."""

    exit_code = 78


@dataclass(frozen=True)
class Flush:
    """A silence flush of the live pipeline (``Pipeline.flush(now_ns)``).

    Attributes
    ----------
    now_ns : int
        Host monotonic ns the daemon passed to the flush (the closed frame's
        capture time).
    """

    now_ns: int


@dataclass(frozen=True)
class ReAnchor:
    """A heading reset of the live pipeline (``Pipeline.re_anchor(position, heading)``).

    Attributes
    ----------
    position : tuple of float
        Root position, metres, world frame.
    heading : float
        Radians.
    """

    position: tuple[float, float, float]
    heading: float


def _record(tag: bytes, body: bytes) -> bytes:
    head = _PREFIX.pack(tag, 0) + body.ljust(BODY_SIZE, b"\0")
    return head + _CRC.pack(zlib.crc32(head))


def pack_sample(s: ImuSample) -> bytes:
    """One ``RS`` record (112 bytes) of a sample."""
    a, g, q = s.accel, s.gyro, s.quat
    body = _SAMPLE.pack(
        float(s.sensor_time), int(s.host_time_ns), int(s.receive_ns),
        float(a[0]), float(a[1]), float(a[2]), float(g[0]), float(g[1]), float(g[2]),
        float(q[0]), float(q[1]), float(q[2]), float(q[3]),
    )
    return _record(TAG_SAMPLE, body)


def pack_flush(now_ns: int) -> bytes:
    """One ``RF`` record: the live pipeline was flushed at ``now_ns`` (host monotonic ns)."""
    return _record(TAG_FLUSH, _FLUSH.pack(int(now_ns)))


def pack_re_anchor(position: Any, heading: float) -> bytes:
    """One ``RA`` record: a heading reset to ``position`` (m) facing ``heading`` (rad)."""
    x, y, z = (float(v) for v in position)
    return _record(TAG_ANCHOR, _ANCHOR.pack(x, y, z, float(heading)))


def pack_info(info: SensorInfo) -> bytes:
    """One ``RI`` record: the sensor that streams from here on (firmware, hardware,
    serial, protocol generation: NUL-separated text)."""
    parts = (info.firmware, info.hardware, info.serial, str(info.generation))
    body = b"\0".join(v.encode("utf-8", "replace").replace(b"\0", b"") for v in parts)
    return _record(TAG_INFO, body[:BODY_SIZE])


def info_to_dict(info: SensorInfo | None) -> dict[str, Any] | None:
    """The header's ``sensor.info``."""
    return None if info is None else asdict(info)


def info_from_dict(info: dict[str, Any] | None) -> SensorInfo | None:
    """A header's ``sensor.info`` (recordings before firmware 3 support have no
    generation: 2)."""
    if not info:
        return None
    generation = info.get("generation", 2)
    return SensorInfo(info.get("firmware", ""), info.get("hardware", ""), info.get("serial", ""), generation if generation in (2, 3) else 2)


def pack_end(mono_ns: int, wall_ns: int, samples: int) -> bytes:
    """The ``RE`` record of a clean close."""
    return _record(TAG_END, _END.pack(int(mono_ns), int(wall_ns), int(samples)))


def make_header(
    subject: str, session: str, *, sensor_url: str = "", rate_hz: float = 0.0, sensor_info: SensorInfo | None = None,
    model: dict[str, Any] | None = None, runtime: dict[str, Any] | None = None, publish: dict[str, Any] | None = None,
    wall_ns: int | None = None, mono_ns: int | None = None, **extra: Any,
) -> dict[str, Any]:
    """The header of a new recording.

    Parameters
    ----------
    subject, session : str
        The daemon's subject id and session (replayed poses carry the same).
    sensor_url : str
        pyserial URL of the sensor.
    rate_hz : float
        Native streaming rate asked of the sensor, Hz.
    sensor_info : SensorInfo, optional
        Firmware, hardware and serial if already known (later changes are ``RI`` records).
    model : dict, optional
        ``{"path", "id", "hash"}``: the model spec as configured, its file name, its SHA-256.
    runtime : dict, optional
        The reconstructor's settings (:class:`~gaitcast.models.runtime.reconstructor.RuntimeConfig` as a dict).
    publish : dict, optional
        Publishing settings replay reproduces (``imu``, ``meta_interval_s``).
    wall_ns, mono_ns : int, optional
        The clock anchor: host Unix ns and host monotonic ns read together (now by
        default). Replay maps recorded monotonic times to wall clock with it.
    **extra
        More JSON-able keys.
    """
    if wall_ns is None or mono_ns is None:
        mono_ns, wall_ns = clock_anchor()
    return {
        "format": "gaitcast-recording",
        "version": FORMAT_VERSION,
        "subject": subject,
        "session": session,
        "started_wall_ns": int(wall_ns),
        "started_mono_ns": int(mono_ns),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(wall_ns / 1e9)),
        "sensor": {
            "url": sensor_url,
            "rate_hz": float(rate_hz),
            "info": info_to_dict(sensor_info),
        },
        "model": model or {},
        "runtime": runtime or {},
        "publish": publish or {},
        "record_size": RECORD_SIZE,
        **extra,
    }


def clock_anchor() -> tuple[int, int]:
    """(monotonic ns, Unix ns) read as close together as this host allows: the
    pair of the tightest of five tries (the wall clock is read between two
    monotonic reads, which are averaged)."""
    best = None
    for _ in range(5):
        m0 = time.monotonic_ns()
        w = time.time_ns()
        m1 = time.monotonic_ns()
        if best is None or m1 - m0 < best[0]:
            best = (m1 - m0, (m0 + m1) // 2, w)
    return best[1], best[2]


def encode_header(header: dict[str, Any]) -> bytes:
    """The header's bytes: magic, version, length, JSON, CRC-32."""
    text = json.dumps(header, sort_keys=True, separators=(",", ":"), allow_nan=False).encode("utf-8")
    head = _HEAD.pack(MAGIC, FORMAT_VERSION, 0, len(text)) + text
    return head + _CRC.pack(zlib.crc32(head))


class RecordingWriter:
    """Append samples to a new recording.

    Parameters
    ----------
    path : str
        File to create (it must not exist; its folder is created).
    header : dict
        From :func:`make_header`.
    fsync_interval_s : float
        At most this many seconds between ``fsync`` calls while samples arrive
        (and so at most this much lost to a power cut); 0: after every write.
    background_sync : bool
        Run the ``fsync`` in a helper thread (the daemon's default: a slow disk must
        not stall the 30 Hz tick). False: in the caller (tests, tools).
    clock : callable, optional
        Seconds of a monotonic clock (default ``time.monotonic``) for the interval.

    Raises
    ------
    RecordingError
        The folder or the file cannot be created, or the header not written.

    Attributes
    ----------
    path : str
    samples : int
        ``RS`` records handed to the OS so far.
    bytes : int
        Bytes in the file so far (header included).
    fsyncs : int
        Completed ``fsync`` calls.
    synced_samples : int
        Samples covered by the last completed ``fsync`` (safe from a power cut).
    error : str
        "" while recording; the reason once a write or sync failed (recording has
        stopped then; what was written before stays).
    closed : bool
    """

    def __init__(
        self, path: str, header: dict[str, Any], fsync_interval_s: float = 1.0, background_sync: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.path = str(path)
        self.fsync_interval_s = float(fsync_interval_s)
        self.samples = 0
        self.flushes = 0
        self.bytes = 0
        self.fsyncs = 0
        self.synced_samples = 0
        self.error = ""
        self.closed = False
        self._info = info_from_dict(header.get("sensor", {}).get("info"))
        try:
            head = encode_header(header)
        except (TypeError, ValueError) as e:
            raise RecordingError(f"cannot encode the header of {self.path}: {e}") from None
        self._lock = threading.Lock()
        self._dirty = False
        self._clock = clock
        self._last_sync = clock()
        try:
            folder = os.path.dirname(self.path)
            if folder:
                os.makedirs(folder, exist_ok=True)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND | getattr(os, "O_CLOEXEC", 0), 0o644)
        except OSError as e:
            raise RecordingError(f"cannot create recording {self.path}: {e.strerror or e}") from None
        try:
            self._write_all(head)
            os.fsync(self._fd)
            self.fsyncs += 1
            fsync_directory(folder or ".")
        except OSError as e:
            os.close(self._fd)
            self.closed = True
            raise RecordingError(f"cannot write recording {self.path}: {e.strerror or e}") from None
        self._sync_wanted = threading.Event()
        self._syncer_stop = False
        self._syncer: threading.Thread | None = None
        if background_sync:
            self._syncer = threading.Thread(target=self._sync_loop, name="recording-fsync", daemon=True)
            self._syncer.start()

    # --- writing ---

    @property
    def active(self) -> bool:
        """True while samples are being recorded (not closed, no error)."""
        return not self.closed and not self.error

    def write(self, samples: Iterable[ImuSample], sensor_info: SensorInfo | None = None) -> bool:
        """Append ``samples`` (one ``write(2)``) and sync if the interval has passed.

        Parameters
        ----------
        samples : iterable of ImuSample
            In the order the pipeline gets them (may be empty: only the periodic sync).
        sensor_info : SensorInfo, optional
            The sensor's identity now; a change is recorded (``RI``) before the samples.

        Returns
        -------
        bool
            False once recording has stopped (an earlier or this write failed).
            Never raises on I/O errors.
        """
        chunks = []
        if sensor_info is not None and sensor_info != self._info:
            chunks.append(pack_info(sensor_info))
        n = 0
        for s in samples:
            chunks.append(pack_sample(s))
            n += 1
        with self._lock:
            if not self.active:
                return False
            if chunks and not self._append(b"".join(chunks)):
                return False
            if sensor_info is not None:
                self._info = sensor_info
            self.samples += n
        self.maybe_sync()
        return self.active

    def write_flush(self, now_ns: int) -> bool:
        """Record a silence flush of the pipeline at ``now_ns`` (host monotonic ns)."""
        with self._lock:
            if not self.active:
                return False
            if self._append(pack_flush(now_ns)):
                self.flushes += 1
        return self.active

    def write_re_anchor(self, position: Any, heading: float) -> bool:
        """Record a heading reset: the root at ``position`` (m, world) facing
        ``heading`` (rad) from the next frame on."""
        with self._lock:
            if not self.active:
                return False
            self._append(pack_re_anchor(position, heading))
        return self.active

    def maybe_sync(self, now: float | None = None) -> None:
        """``fsync`` if data was written and ``fsync_interval_s`` has passed since the
        last one (``now``: the clock's seconds)."""
        now = self._clock() if now is None else now
        if not self._dirty or now - self._last_sync < self.fsync_interval_s or not self.active:
            return
        self._last_sync = now
        self._dirty = False
        if self._syncer is not None:
            self._sync_wanted.set()
        else:
            self._sync()

    def close(self) -> dict[str, Any]:
        """Write the end record, ``fsync`` and close (idempotent; never raises).

        Returns
        -------
        dict
            ``path``, ``samples``, ``flushes``, ``bytes``, ``complete`` (the end record
            is on disk) and ``error`` ("" if none).
        """
        if self._syncer is not None:
            self._syncer_stop = True
            self._sync_wanted.set()
            self._syncer.join(5.0)
            self._syncer = None
        complete = False
        with self._lock:
            if not self.closed:
                if not self.error:
                    mono, wall = clock_anchor()
                    if self._append(pack_end(mono, wall, self.samples)):
                        self._sync()
                        complete = not self.error
                try:
                    os.close(self._fd)
                except OSError as e:
                    self._fail(e, "closing")
                self.closed = True
                self._complete = complete
        return self.summary()

    def summary(self) -> dict[str, Any]:
        """``path``, ``samples``, ``flushes``, ``bytes``, ``fsyncs``, ``complete`` and ``error``."""
        return {
            "path": self.path, "samples": self.samples, "flushes": self.flushes, "bytes": self.bytes, "fsyncs": self.fsyncs,
            "complete": bool(getattr(self, "_complete", False)), "error": self.error,
        }

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- internals ---

    def _append(self, data: bytes) -> bool:
        try:
            self._write_all(data)
        except OSError as e:
            self._fail(e, "writing")
            return False
        self._dirty = True
        return True

    def _write_all(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            self.bytes += n
            view = view[n:]

    def _sync(self) -> None:
        samples = self.samples
        try:
            os.fsync(self._fd)
        except OSError as e:
            self._fail(e, "syncing")
            return
        self.fsyncs += 1
        self.synced_samples = max(self.synced_samples, samples)

    def _sync_loop(self) -> None:
        while True:
            self._sync_wanted.wait()
            self._sync_wanted.clear()
            if self._syncer_stop or self.closed:
                return
            self._sync()

    def _fail(self, e: OSError, doing: str) -> None:
        if self.error:
            return
        self.error = f"{doing} {self.path}: {e.strerror or e} (recording stopped after {self.samples} samples)"
        log.error("recording: %s; the daemon goes on publishing", self.error)


@dataclass
class ReadStats:
    """What a reader met.

    Attributes
    ----------
    samples, flushes, re_anchors, infos : int
        Good ``RS``, ``RF``, ``RA``, ``RI`` records.
    corrupt_records : int
        Whole records skipped: bad CRC or an unknown tag (damage, or a newer writer).
    torn_bytes : int
        Bytes of a partial last record (a write cut short), skipped.
    complete : bool
        The ``RE`` record of a clean close was found.
    end : dict
        That record's ``mono_ns``, ``wall_ns``, ``samples`` (empty without it).
    """

    samples: int = 0
    flushes: int = 0
    re_anchors: int = 0
    infos: int = 0
    corrupt_records: int = 0
    torn_bytes: int = 0
    complete: bool = False
    end: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "samples": self.samples, "flushes": self.flushes, "re_anchors": self.re_anchors, "corrupt_records": self.corrupt_records,
            "torn_bytes": self.torn_bytes, "complete": self.complete,
        }


class RecordingReader:
    """Read a recording: the header at once, the records as they are iterated.

    Parameters
    ----------
    path : str

    Raises
    ------
    DataError
        Missing or unreadable file, not a recording, or a damaged header.

    Attributes
    ----------
    header : dict
    stats : ReadStats
        Filled in while iterating (complete after one full pass).
    sensor_info : SensorInfo or None
        The last sensor identity met (the header's, then ``RI`` records').
    """

    def __init__(self, path: str) -> None:
        self.path = str(path)
        try:
            with open(self.path, "rb") as f:
                head = f.read(_HEAD.size)
                if len(head) < _HEAD.size or head[:8] != MAGIC:
                    raise DataError(f"{self.path}: not a gaitcast recording (no {MAGIC!r} magic)")
                magic, version, _flags, length = _HEAD.unpack(head)
                if version != FORMAT_VERSION:
                    raise DataError(f"{self.path}: recording format version {version} (this gaitcast reads {FORMAT_VERSION})")
                if length > MAX_HEADER_JSON:
                    raise DataError(f"{self.path}: damaged header (JSON length {length})")
                text = f.read(length)
                crc = f.read(_CRC.size)
        except FileNotFoundError:
            raise DataError(f"{self.path}: no such recording") from None
        except IsADirectoryError:
            raise DataError(f"{self.path}: is a directory, not a recording") from None
        except OSError as e:
            raise DataError(f"{self.path}: cannot read: {e.strerror or e}") from None
        if len(text) < length or len(crc) < _CRC.size:
            raise DataError(f"{self.path}: truncated header ({len(head) + len(text) + len(crc)} bytes)")
        if _CRC.unpack(crc)[0] != zlib.crc32(head + text):
            raise DataError(f"{self.path}: damaged header (CRC mismatch)")
        try:
            self.header = json.loads(text.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as e:
            raise DataError(f"{self.path}: damaged header JSON: {e}") from None
        if not isinstance(self.header, dict) or self.header.get("format") != "gaitcast-recording":
            raise DataError(f"{self.path}: header is not a gaitcast recording's")
        for key in ("subject", "session", "started_wall_ns", "started_mono_ns"):
            if key not in self.header:
                raise DataError(f"{self.path}: header without {key!r}")
        self.data_offset = _HEAD.size + length + _CRC.size
        self.stats = ReadStats()
        self.sensor_info = info_from_dict((self.header.get("sensor") or {}).get("info"))

    def events(self, chunk_records: int = 4096) -> Iterator[ImuSample | Flush | ReAnchor]:
        """Samples, flushes and heading resets in file order; damaged records and a torn tail are
        skipped and counted in :attr:`stats` (reset at each call)."""
        self.stats = st = ReadStats()
        crc32, unpack_from = zlib.crc32, _SAMPLE.unpack_from
        with open(self.path, "rb") as f:
            f.seek(self.data_offset)
            while True:
                block = f.read(RECORD_SIZE * chunk_records)
                whole = len(block) // RECORD_SIZE * RECORD_SIZE
                for off in range(0, whole, RECORD_SIZE):
                    end = off + RECORD_SIZE - _CRC.size
                    if crc32(block[off:end]) != _CRC.unpack_from(block, end)[0]:
                        st.corrupt_records += 1
                        continue
                    tag = block[off : off + 2]
                    b = off + _PREFIX.size
                    if tag == TAG_SAMPLE:
                        v = unpack_from(block, b)
                        st.samples += 1
                        yield ImuSample(v[0], v[1], v[2], v[3:6], v[6:9], v[9:13])
                    elif tag == TAG_FLUSH:
                        st.flushes += 1
                        yield Flush(_FLUSH.unpack_from(block, b)[0])
                    elif tag == TAG_ANCHOR:
                        x, y, z, h = _ANCHOR.unpack_from(block, b)
                        st.re_anchors += 1
                        yield ReAnchor((x, y, z), h)
                    elif tag == TAG_INFO:
                        st.infos += 1
                        parts = [p.decode("utf-8", "replace") for p in block[b : b + BODY_SIZE].rstrip(b"\0").split(b"\0")] + ["", "", "", ""]
                        self.sensor_info = SensorInfo(*parts[:3], generation=3 if parts[3] == "3" else 2)
                    elif tag == TAG_END:
                        mono, wall, n = _END.unpack_from(block, b)
                        st.complete = True
                        st.end = {"mono_ns": mono, "wall_ns": wall, "samples": n}
                    else:
                        st.corrupt_records += 1
                if len(block) < RECORD_SIZE * chunk_records:
                    st.torn_bytes = len(block) - whole
                    return

    def samples(self) -> Iterator[ImuSample]:
        """Only the samples (see :meth:`events`)."""
        for e in self.events():
            if isinstance(e, ImuSample):
                yield e

    def __iter__(self) -> Iterator[ImuSample | Flush | ReAnchor]:
        return self.events()


def recording_name(subject: str, session: str, wall_ns: int | None = None) -> str:
    """``<subject>-<UTC yyyymmddThhmmssZ>-<session>.gcr``."""
    t = time.time() if wall_ns is None else wall_ns / 1e9
    return f"{subject}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime(t))}-{session}{SUFFIX}"


__all__ = [
    "FORMAT_VERSION", "Flush", "MAGIC", "RECORD_SIZE", "ReAnchor", "ReadStats", "RecordingError", "RecordingReader", "RecordingWriter",
    "clock_anchor", "encode_header", "make_header", "pack_end", "pack_flush", "pack_info", "pack_re_anchor", "pack_sample", "recording_name",
]
