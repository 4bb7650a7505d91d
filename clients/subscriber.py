"""Subscribe to one or many gaitcast daemons and iterate decoded frames.

>>> from gaitcast.clients.subscriber import Subscriber
>>> with Subscriber("tcp://127.0.0.1:5555") as sub:      # doctest: +SKIP
...     for frame in sub.frames(count=30):
...         print(frame.subject, frame.seq, frame.phase_name, frame.rotation(0))

Each :class:`PoseFrame` carries the skeleton of the daemon that sent it (from its
``meta``, which the daemon sends to every new subscriber at once and then once a
second). Gaps are detected from ``seq`` per subject and session (``frame.missed``);
a restarted daemon (a new ``session``) starts a new sequence, not a gap. ZeroMQ
reconnects by itself when a daemon goes away and comes back. Messages that are
garbled or of another major version are counted in :attr:`Subscriber.counters`
and skipped, never raised.

For a game loop, :meth:`Subscriber.latest` drains what has arrived and returns only
the newest frame per subject (never blocks unless asked to wait).

Needs pyzmq and msgpack only (no numpy, no numba).
"""

from __future__ import annotations

import logging
import time
from array import array
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import zmq

from gaitcast.errors import ConfigError, GaitcastError, ProtocolError
from gaitcast.protocol import wire

log = logging.getLogger(__name__)


@dataclass
class Skeleton:
    """A daemon's skeleton and conventions, from its ``meta`` message.

    Attributes
    ----------
    joints : list of str
    parents : list of int
        Parent index per joint (-1 for the top).
    offsets : list of (x, y, z)
        Rest offsets from the parent, metres.
    root : int
        The joint the root motion moves (the hips); joints above it sit at its
        position with no rotation.
    phases : list of str
        Phase names, indexed by a pose's ``phase``.
    meta : dict
        The whole ``meta`` message.
    humanoid : list of str
        Per joint its VRM 1.0 humanoid bone name ("" for none); empty from a daemon
        before the canonical body.
    """

    joints: list[str]
    parents: list[int]
    offsets: list[list[float]]
    root: int
    phases: list[str]
    meta: dict[str, Any]
    session: str = ""
    humanoid: list[str] = field(default_factory=list)

    @classmethod
    def from_meta(cls, meta: wire.Message) -> Skeleton:
        f = meta.fields
        joints, parents, offsets = list(f["joints"]), [int(p) for p in f["parents"]], [list(map(float, o)) for o in f["offsets"]]
        if not (len(joints) == len(parents) == len(offsets)) or any(len(o) != 3 for o in offsets):
            raise ProtocolError(f"meta of {meta.subject}: joints, parents and offsets disagree in length")
        if any(not -1 <= p < i for i, p in enumerate(parents)):
            raise ProtocolError(f"meta of {meta.subject}: a parent index is not an earlier joint")
        root = int(f.get("root", 0))
        if not 0 <= root < len(joints):
            raise ProtocolError(f"meta of {meta.subject}: root {root} out of range")
        humanoid = [str(h) for h in f.get("humanoid") or []]
        if humanoid and len(humanoid) != len(joints):
            raise ProtocolError(f"meta of {meta.subject}: humanoid names {len(humanoid)} for {len(joints)} joints")
        return cls(joints, parents, offsets, root, list(f["phases"]), f, f["session"], humanoid)


@dataclass
class PoseFrame:
    """One decoded ``pose`` message with its skeleton.

    Attributes
    ----------
    subject, session : str
    seq : int
    skeleton : Skeleton
    rotations : array of float
        Local joint rotations, flat, 4 per joint, (w, x, y, z).
    posterior : array of float
        Phase posterior (sums to one).
    fields : dict
        The whole message (timestamps, root motion, contacts, flags, ...).
    received_ns : int
        Host wall-clock ns when this client received it.
    missed : int
        Frames of this subject's session lost just before this one.
    """

    subject: str
    session: str
    seq: int
    skeleton: Skeleton
    rotations: array
    posterior: array
    fields: dict[str, Any]
    received_ns: int
    missed: int = 0

    def rotation(self, joint: int) -> tuple[float, float, float, float]:
        """Local rotation of ``joint``, (w, x, y, z)."""
        r = self.rotations
        return r[4 * joint], r[4 * joint + 1], r[4 * joint + 2], r[4 * joint + 3]

    @property
    def phase_name(self) -> str:
        p = self.fields["phase"]
        return self.skeleton.phases[p] if 0 <= p < len(self.skeleton.phases) else "?"

    @property
    def confidence(self) -> float:
        return float(self.fields["confidence"])

    @property
    def latency_ms(self) -> float:
        """Capture (sample arrival at the daemon's host) to receipt here, ms; meaningful
        across machines only with synchronised clocks (NTP/PTP)."""
        return (self.received_ns - int(self.fields["t_capture_ns"])) / 1e6


@dataclass
class Counters:
    """What a :class:`Subscriber` has seen."""

    messages: int = 0
    poses: int = 0
    bad: int = 0
    """Garbled, foreign or other-version messages (skipped)."""
    missed: int = 0
    """Frames lost in gaps of ``seq``."""
    duplicates: int = 0
    """Frames seen twice (the same daemon reached over two endpoints) or out of order."""
    before_meta: int = 0
    """Poses dropped because their daemon's ``meta`` had not arrived yet."""
    restarts: int = 0
    """New sessions of a subject already seen (a restarted daemon)."""
    last_error: str = ""


@dataclass
class _Source:
    skeleton: Skeleton | None = None
    session: str = ""
    last_seq: int = -1
    status: dict[str, Any] = field(default_factory=dict)


class Subscriber:
    """A SUB socket connected to one or many daemons.

    Parameters
    ----------
    endpoints : str or list of str
        Daemon (or broker) endpoints, ``tcp://host:port``.
    subject : str, optional
        Only this subject's messages (default: every subject).
    context : zmq.Context, optional
    rcvhwm : int
        Messages queued here before ZeroMQ drops (a reader that falls behind sees
        gaps, it never stalls the daemon).
    server_key, client_key : str, optional
        CURVE: the daemon's public key file and this client's secret key file
        (``gaitcast keys``); without them a CURVE daemon sends nothing.

    Raises
    ------
    ConfigError
        An endpoint ZeroMQ cannot parse (``localhost:5555`` without ``tcp://``).
    ProtocolError
        A bad subject id.
    """

    def __init__(
        self, endpoints: str | list[str], subject: str | None = None, context: zmq.Context | None = None, rcvhwm: int = 1000,
        server_key: str | None = None, client_key: str | None = None,
    ) -> None:
        self.endpoints = [endpoints] if isinstance(endpoints, str) else list(endpoints)
        self.counters = Counters()
        self.sources: dict[str, _Source] = {}
        self._ctx = context or zmq.Context.instance()
        self.socket = self._ctx.socket(zmq.SUB)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.RCVHWM, rcvhwm)
        self.socket.setsockopt(zmq.RECONNECT_IVL, 100)
        self.socket.setsockopt(zmq.RECONNECT_IVL_MAX, 2000)
        try:
            if server_key:
                from gaitcast.protocol.security import make_client

                make_client(self.socket, server_key, client_key)
            self.socket.setsockopt(zmq.SUBSCRIBE, wire.subject_prefix(subject))
            for endpoint in self.endpoints:
                try:
                    self.socket.connect(endpoint)
                except zmq.ZMQError as e:
                    raise ConfigError(f"cannot connect to {endpoint!r}: {e}") from None
        except GaitcastError:
            self.socket.close(0)
            raise
        self._poller = zmq.Poller()
        self._poller.register(self.socket, zmq.POLLIN)

    def __enter__(self) -> Subscriber:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.socket.close(0)

    def skeleton(self, subject: str) -> Skeleton | None:
        """The skeleton ``subject``'s daemon announced, if its meta has arrived."""
        src = self.sources.get(subject)
        return src.skeleton if src else None

    def status(self, subject: str) -> dict[str, Any]:
        """The last ``status`` message of ``subject`` (empty if none yet)."""
        src = self.sources.get(subject)
        return src.status if src else {}

    # --- receiving ---

    def receive(self, timeout: float | None = None) -> wire.Message | PoseFrame | None:
        """The next decodable message: a :class:`PoseFrame` for poses, the
        :class:`~gaitcast.protocol.wire.Message` for meta, imu and status; None
        when ``timeout`` seconds pass first (None: wait forever)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not self._poller.poll(None if wait is None else int(wait * 1000)):
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            out = self._handle(self.socket.recv_multipart(zmq.NOBLOCK))
            if out is not None:
                return out

    def _handle(self, parts: list[bytes]) -> wire.Message | PoseFrame | None:
        self.counters.messages += 1
        try:
            msg = wire.decode(parts)
            src = self.sources.setdefault(msg.subject, _Source())
            if msg.kind == "meta":
                src.skeleton = Skeleton.from_meta(msg)
                return msg
            if msg.kind == "status":
                src.status = msg.fields
                return msg
            if msg.kind != "pose":
                return msg
            session = msg.fields["session"]
            if src.skeleton is None or (session and session != src.skeleton.session):
                # No meta yet, or only a previous run's (a restarted daemon's first
                # poses can overtake its meta): that skeleton may not be this one.
                # A pose without a session (an older daemon) goes with what we have.
                self.counters.before_meta += 1
                return None
            wire.pose_struct_check(msg, len(src.skeleton.joints))
            return self._pose(msg, src)
        except ProtocolError as e:
            self.counters.bad += 1
            if str(e) != self.counters.last_error:
                log.warning("skipped a message: %s", e)
            self.counters.last_error = str(e)
            return None

    def _pose(self, msg: wire.Message, src: _Source) -> PoseFrame | None:
        f = msg.fields
        seq, session = f["seq"], f["session"]
        if not isinstance(seq, int) or seq < 0:
            raise ProtocolError(f"pose of {msg.subject}: seq {seq!r} is not a non-negative integer")
        missed = 0
        if session != src.session:
            if src.session:
                self.counters.restarts += 1
            src.session, src.last_seq = session, seq - 1
        if seq <= src.last_seq:
            self.counters.duplicates += 1
            return None
        missed = seq - src.last_seq - 1
        src.last_seq = seq
        self.counters.missed += missed
        self.counters.poses += 1
        posterior = f["posterior"]
        return PoseFrame(
            msg.subject, session, seq, src.skeleton, wire.floats(f["rot"]),
            wire.floats(posterior) if isinstance(posterior, (bytes, bytearray)) else array("f"), f, time.time_ns(), missed,
        )

    def frames(self, timeout: float | None = None, count: int | None = None) -> Iterator[PoseFrame]:
        """Pose frames as they arrive; ends after ``count`` frames, or when no
        frame arrives for ``timeout`` seconds (None: never)."""
        n = 0
        while count is None or n < count:
            deadline = None if timeout is None else time.monotonic() + timeout
            frame = None
            while frame is None:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return
                out = self.receive(left)
                if isinstance(out, PoseFrame):
                    frame = out
            n += 1
            yield frame

    def __iter__(self) -> Iterator[PoseFrame]:
        return self.frames()

    def latest(self, wait: float = 0.0) -> dict[str, PoseFrame]:
        """Latest-only mode for game loops: everything queued is read, and the
        newest frame per subject returned (waits up to ``wait`` s for a first pose)."""
        newest: dict[str, PoseFrame] = {}
        out = next(self.frames(timeout=wait, count=1), None) if wait > 0 else None
        while True:
            if isinstance(out, PoseFrame):
                newest[out.subject] = out
            try:
                parts = self.socket.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return newest
            out = self._handle(parts)
