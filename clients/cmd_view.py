"""``gaitcast view``: the live skeleton in a browser.

Subscribes to one or many daemons (``--endpoint``, repeatable) and serves, on one
HTTP port (127.0.0.1 only by default):

- ``/`` (``index.html``), ``/viewer.js`` and ``/viewer.css``: a page, bundled with
  the package, that draws every subject's skeleton in 3D on a plain canvas;
- ``/ws``: a WebSocket bridge that forwards the daemons' messages to every page
  as JSON (one object per WebSocket text message, ``type`` says which):

  ``{"type": "hello", "version": 1, "endpoints": [...], "subject": null}``
      first, once.
  ``{"type": "meta", "subject", "session", "rate_hz", "joints", "parents",
  "offsets", "root", "phases", "model_id", "daemon_version", "host",
  "sensor_serial"}``
      each subject's skeleton: when the page connects, and when it changes.
  ``{"type": "pose", "subject", "session", "seq", "t_sensor", "rot",
  "root_position", "heading", "phase", "phase_name", "confidence", "contacts",
  "flags", "missed"}``
      up to 30 Hz per subject; ``rot`` is flat local quaternions (w, x, y, z) per
      joint, as on the wire.
  ``{"type": "status", "subject", "state", "output_rate_hz", "input_rate_hz",
  "latency_ms_p50", "last_error"}``
      about once a second.

Poses are latest-only for each page: a page that reads slowly never builds a
backlog, it is sent the newest pose of each subject when it is ready again (the
older ones are dropped and counted). At most about a second of poses waits in
the buffers on the way (an 8 KiB write buffer, a 16 KiB kernel send buffer). The
rate limit per subject is a token bucket of 30 Hz with a burst of 2, so network
jitter does not cost a 30 Hz daemon frames.

The first line on stdout is the page's address (``viewer http://127.0.0.1:8080/``);
``--port 0`` picks a free port. ``--open`` opens it in the default browser. SIGINT
or SIGTERM stops it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import signal
import socket
import threading
import time
import webbrowser
from collections.abc import Callable
from importlib import resources
from typing import Any
from urllib.parse import urlsplit

from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from gaitcast.argtypes import port, positive_float, subject_id
from gaitcast.clients.subscriber import PoseFrame, Subscriber
from gaitcast.errors import ConfigError
from gaitcast.protocol import wire

log = logging.getLogger(__name__)
# The websockets library logs every HTTP request at INFO: only its warnings here.
_server_log = logging.getLogger(__name__ + ".server")
_server_log.setLevel(logging.WARNING)

DEFAULT_ENDPOINT = "tcp://127.0.0.1:5555"
WS_PATH = "/ws"
MAX_POSE_RATE_HZ = 30.0
POSE_BURST = 2
# What may sit between the bridge and a slow page: the library's write buffer and
# the kernel's send buffer (Linux doubles it) - about a second of poses.
WRITE_LIMIT = 8192
SEND_BUFFER = 16384
STATIC_FILES = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/index.html": ("index.html", "text/html; charset=utf-8"),
    "/viewer.js": ("viewer.js", "text/javascript; charset=utf-8"),
    "/viewer.css": ("viewer.css", "text/css; charset=utf-8"),
}
# Everything the page loads comes from this server: no CDN, nothing else.
CONTENT_SECURITY_POLICY = "default-src 'self'; connect-src 'self'; img-src 'self' data:; base-uri 'none'; form-action 'none'"
LOOPBACK_NAMES = {"127.0.0.1", "localhost", "::1"}
# Sending order within one batch to a page: a subject's skeleton before its poses.
_KIND_ORDER = {"hello": 0, "meta": 1, "status": 2, "pose": 3}


def viewer_files():
    """The folder of the bundled page (``gaitcast.clients`` / ``viewer``)."""
    return resources.files("gaitcast.clients") / "viewer"


# --- JSON messages -----------------------------------------------------------


def meta_message(meta: wire.Message) -> dict[str, Any]:
    """The page's ``meta`` message of a daemon's ``meta``."""
    f = meta.fields
    return {
        "type": "meta",
        "subject": meta.subject,
        "session": f["session"],
        "rate_hz": float(f["rate_hz"]),
        "joints": [str(j) for j in f["joints"]],
        "parents": [int(p) for p in f["parents"]],
        "offsets": [[float(v) for v in o] for o in f["offsets"]],
        "root": int(f.get("root", 0)),
        "phases": [str(p) for p in f["phases"]],
        "model_id": str(f["model_id"]),
        "daemon_version": str(f["daemon_version"]),
        "host": str(f["host"]),
        "sensor_serial": str(f["sensor_serial"]),
    }


def pose_message(frame: PoseFrame) -> dict[str, Any]:
    """The page's ``pose`` message of a received frame (quaternions rounded to 5
    decimals, positions to 0.1 mm: plenty for drawing, a third of the JSON)."""
    f = frame.fields
    return {
        "type": "pose",
        "subject": frame.subject,
        "session": frame.session,
        "seq": frame.seq,
        "t_sensor": float(f["t_sensor"]),
        "rot": [round(v, 5) for v in frame.rotations],
        "root_position": [round(float(v), 4) for v in f["root_position"]],
        "heading": round(float(f["heading"]), 5),
        "phase": int(f["phase"]),
        "phase_name": frame.phase_name,
        "confidence": round(frame.confidence, 4),
        "contacts": [round(float(c), 3) for c in f["contacts"]],
        "flags": int(f["flags"]),
        "missed": frame.missed,
    }


def status_message(status: wire.Message) -> dict[str, Any]:
    """The page's ``status`` message of a daemon's ``status``."""
    f = status.fields
    return {
        "type": "status",
        "subject": status.subject,
        "state": str(f["state"]),
        "output_rate_hz": float(f["output_rate_hz"]),
        "input_rate_hz": float(f["input_rate_hz"]),
        "latency_ms_p50": float(f["latency_ms_p50"]),
        "last_error": str(f["last_error"]),
    }


def to_json(message: dict[str, Any]) -> str:
    """Compact JSON text of a message."""
    return json.dumps(message, separators=(",", ":"), allow_nan=False)


# --- the bridge --------------------------------------------------------------


class TokenBucket:
    """At most ``rate_hz`` events a second on average, in bursts of up to ``burst``.

    Parameters
    ----------
    rate_hz : float
    burst : int
    """

    def __init__(self, rate_hz: float, burst: int) -> None:
        self.interval = 1.0 / rate_hz
        self.burst = float(burst)
        self.tokens = float(burst)
        self.stamp = time.monotonic()

    def take(self, now: float) -> float:
        """0.0 if an event may go now (and count it), else the seconds to wait."""
        self.tokens = min(self.burst, self.tokens + (now - self.stamp) / self.interval)
        self.stamp = now
        if self.tokens >= 1.0 - 1e-9:  # (a timer set for the wait may fire a hair early)
            self.tokens = max(0.0, self.tokens - 1.0)
            return 0.0
        return (1.0 - self.tokens) * self.interval


class Page:
    """One connected page: what is still to be sent to it, newest only.

    ``pending`` maps (kind, subject) to the JSON text to send; a newer message of
    the same kind and subject replaces the one waiting (a dropped pose is counted).

    Parameters
    ----------
    websocket : ServerConnection
    """

    def __init__(self, websocket: ServerConnection) -> None:
        self.websocket = websocket
        self.pending: dict[tuple[str, str], str] = {}
        self.wake = asyncio.Event()
        self.sent = 0
        self.dropped = 0

    def offer(self, kind: str, subject: str, text: str) -> None:
        """Queue ``text``, replacing the same subject's unsent message of ``kind``."""
        key = (kind, subject)
        if kind == "pose" and key in self.pending:
            self.dropped += 1
        self.pending[key] = text
        self.wake.set()

    async def send_loop(self) -> None:
        """Send what is pending whenever there is some, until the page goes."""
        while True:
            await self.wake.wait()
            self.wake.clear()
            batch = sorted(self.pending.items(), key=lambda item: _KIND_ORDER[item[0][0]])
            self.pending = {}
            for _, text in batch:
                # Waits while the page's socket buffer is full; meanwhile newer
                # poses replace older ones in ``pending``.
                await self.websocket.send(text)
                self.sent += 1


class Bridge:
    """Daemons (ZeroMQ) -> every connected page (WebSocket), plus the static page.

    A thread reads the :class:`Subscriber` and hands JSON texts to the event loop,
    which rate-limits poses per subject and offers them to every :class:`Page`.

    Parameters
    ----------
    endpoints : list of str
        Daemon endpoints.
    subject : str, optional
        Only this subject.
    host : str
        The address the server is bound to (loopback: requests must name a
        loopback host, against DNS rebinding).
    """

    def __init__(self, endpoints: list[str], subject: str | None, host: str) -> None:
        self.endpoints = endpoints
        self.subject = subject
        self.loopback_only = host in LOOPBACK_NAMES
        self.metas: dict[str, str] = {}
        self.pages: set[Page] = set()
        self.buckets: dict[str, TokenBucket] = {}
        self.held: dict[str, str] = {}
        self.timers: dict[str, asyncio.TimerHandle] = {}
        self.poses_in = 0
        self.poses_out = 0
        self.throttled = 0
        self.pages_served = 0
        self.skipped = 0
        self.error = ""
        self._stop = threading.Event()
        self._on_error: Callable[[], None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.subscriber = Subscriber(endpoints, subject)
        self._thread = threading.Thread(target=self._read, name="view-subscriber", daemon=True)

    # -- ZeroMQ side (its own thread) --

    def start(self, loop: asyncio.AbstractEventLoop, on_error: Callable[[], None]) -> None:
        """Start reading the daemons; messages are delivered on ``loop``, and
        ``on_error`` is called there if reading fails for good."""
        self._loop = loop
        self._on_error = on_error
        self._thread.start()

    def stop(self) -> None:
        """Stop reading and close the subscriber (idempotent)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        if self._thread.is_alive():  # its socket is still in use: leave it to the process's exit
            log.warning("the subscriber thread did not stop within 2 s")
            return
        self.subscriber.close()

    def _read(self) -> None:
        try:
            self._read_loop()
        except Exception as e:  # a bug or a dead ZeroMQ context: stop, do not serve stale pages
            log.exception("reading the daemons failed")
            self.error = f"{type(e).__name__}: {e}"
            self._loop.call_soon_threadsafe(self._on_error)

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            out = self.subscriber.receive(timeout=0.1)
            if out is None:
                continue
            kind = "pose" if isinstance(out, PoseFrame) else out.kind
            convert = {"pose": pose_message, "meta": meta_message, "status": status_message}.get(kind)
            if convert is None:
                continue
            try:
                text = to_json(convert(out))
            except (TypeError, ValueError, KeyError) as e:  # a broken daemon: wrong types, NaN
                self.skipped += 1
                log.warning("skipped a %s of %s: %s: %s", kind, out.subject, type(e).__name__, e)
                continue
            self._loop.call_soon_threadsafe(self._deliver, kind, out.subject, text)

    # -- event loop side --

    def _deliver(self, kind: str, subject: str, text: str) -> None:
        if kind == "meta":
            if self.metas.get(subject) != text:
                log.info("skeleton of %s: %s", subject, "new" if subject not in self.metas else "changed")
                self.metas[subject] = text
                self._broadcast(kind, subject, text)
        elif kind == "status":
            self._broadcast(kind, subject, text)
        else:
            self.poses_in += 1
            if subject in self.held:
                self.throttled += 1
            self.held[subject] = text
            if subject not in self.timers:
                self._release(subject)

    def _release(self, subject: str) -> None:
        """Send the subject's held pose if its bucket allows, else retry when it will."""
        self.timers.pop(subject, None)
        bucket = self.buckets.get(subject)
        if bucket is None:
            bucket = self.buckets[subject] = TokenBucket(MAX_POSE_RATE_HZ, POSE_BURST)
        wait = bucket.take(time.monotonic())
        if wait > 0.0:
            self.timers[subject] = self._loop.call_later(wait, self._release, subject)
            return
        text = self.held.pop(subject, None)
        if text is not None:
            self.poses_out += 1
            self._broadcast("pose", subject, text)

    def _broadcast(self, kind: str, subject: str, text: str) -> None:
        for page in self.pages:
            page.offer(kind, subject, text)

    async def handle(self, websocket: ServerConnection) -> None:
        """A page's WebSocket: hello and the skeletons first, then everything new."""
        sock = websocket.transport.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
        page = Page(websocket)
        page.offer("hello", "", to_json({"type": "hello", "version": 1, "endpoints": self.endpoints, "subject": self.subject}))
        for subject, text in self.metas.items():
            page.offer("meta", subject, text)
        self.pages.add(page)
        self.pages_served += 1
        log.info("page connected from %s (%d now)", _peer(websocket), len(self.pages))
        sender = asyncio.create_task(page.send_loop())
        try:
            # Pages send nothing we need; reading notices when they go.
            async for _ in websocket:
                pass
        except ConnectionClosed:
            pass
        finally:
            self.pages.discard(page)
            sender.cancel()
            try:
                await sender
            except (asyncio.CancelledError, ConnectionClosed):
                pass
            log.info("page disconnected from %s: %d messages sent, %d poses dropped (slow page)", _peer(websocket), page.sent, page.dropped)

    # -- HTTP side --

    def process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        """The static page for plain GETs; None lets ``/ws`` upgrade to a WebSocket."""
        path = urlsplit(request.path).path
        host = request.headers.get("Host", "")
        if self.loopback_only and _hostname(host).lower() not in LOOPBACK_NAMES:
            return connection.respond(421, f"this viewer answers to 127.0.0.1 or localhost, not {host!r}\n")
        if path == WS_PATH:
            origin = request.headers.get("Origin")
            if origin is not None and urlsplit(origin).netloc != host:
                return connection.respond(403, "WebSocket from another origin refused\n")
            return None
        entry = STATIC_FILES.get(path)
        if entry is None:
            return connection.respond(404, f"not found: {path}\n")
        name, content_type = entry
        try:
            body = (viewer_files() / name).read_bytes()
        except FileNotFoundError:
            return connection.respond(404, f"not found: {path}\n")
        headers = Headers([
            ("Content-Type", content_type),
            ("Content-Length", str(len(body))),
            ("Cache-Control", "no-cache"),
            ("X-Content-Type-Options", "nosniff"),
            ("Content-Security-Policy", CONTENT_SECURITY_POLICY),
            ("Connection", "close"),
        ])
        return Response(200, "OK", headers, body)


def _hostname(host_header: str) -> str:
    """The host name of a ``Host`` header (``[::1]:8080`` -> ``::1``)."""
    if host_header.startswith("["):
        return host_header[1:].split("]", 1)[0]
    return host_header.rsplit(":", 1)[0] if host_header.count(":") == 1 else host_header


def _peer(websocket: ServerConnection) -> str:
    address = websocket.remote_address
    return f"{address[0]}:{address[1]}" if address else "?"


def page_url(host: str, port: int) -> str:
    """The address to print and open for a server bound to ``host``:``port``."""
    if host in ("", "0.0.0.0"):
        host = "127.0.0.1"
    elif host == "::":
        host = "::1"
    return f"http://[{host}]:{port}/" if ":" in host else f"http://{host}:{port}/"


async def serve_viewer(
    endpoints: list[str], subject: str | None = None, host: str = "127.0.0.1", port: int = 8080,
    duration: float | None = None, open_browser: bool = False,
) -> int:
    """Serve the page and the bridge until SIGINT, SIGTERM or ``duration`` seconds.

    Parameters
    ----------
    endpoints : list of str
        Daemon endpoints to subscribe to.
    subject : str, optional
        Only this subject.
    host : str
        Address to listen on (127.0.0.1: this machine only).
    port : int
        0 picks a free port.
    duration : float, optional
        Stop after this many seconds.
    open_browser : bool
        Open the page in the default browser.

    Returns
    -------
    int
        The exit code: 0, or 1 if reading the daemons failed.

    Raises
    ------
    ConfigError
        The address cannot be listened on, or an endpoint is invalid.
    """
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, stop.set)
    bridge = Bridge(endpoints, subject, host)
    try:
        try:
            server = await serve(
                bridge.handle, host, port, process_request=bridge.process_request,
                compression=None, max_size=2**16, write_limit=WRITE_LIMIT, close_timeout=1.0, logger=_server_log,
            )
        except OSError as e:
            raise ConfigError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None
        async with server:
            bound_port = server.sockets[0].getsockname()[1]
            url = page_url(host, bound_port)
            # The first stdout line, for scripts and tests to read the port.
            print(f"viewer {url}", flush=True)
            if host not in LOOPBACK_NAMES:
                log.warning("listening on %s: anyone who can reach this address can watch the poses", host)
            log.info("subscribed to %s%s", ", ".join(endpoints), f" (subject {subject})" if subject else "")
            bridge.start(loop, stop.set)
            if open_browser:
                webbrowser.open(url)
            try:
                await asyncio.wait_for(stop.wait(), duration)
            except TimeoutError:
                pass
            log.info("stopping")
    finally:
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(signum)
        for timer in bridge.timers.values():
            timer.cancel()
        bridge.stop()
    log.info(
        "served %d page(s); poses: %d received, %d forwarded, %d dropped by the %g Hz limit",
        bridge.pages_served, bridge.poses_in, bridge.poses_out, bridge.throttled, MAX_POSE_RATE_HZ,
    )
    return 1 if bridge.error else 0


def build_parser(prog: str = "gaitcast view") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--endpoint", action="append", help=f"daemon endpoint to subscribe to; repeat for several (default {DEFAULT_ENDPOINT})")
    p.add_argument("--subject", type=subject_id, help="only this subject (default: every subject)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve the page on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=port, default=8080, help="port of the page and its WebSocket (default 8080; 0 picks a free one)")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds (tests)")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``gaitcast view``; returns the exit code."""
    args = build_parser().parse_args(argv)
    endpoints = args.endpoint or [DEFAULT_ENDPOINT]
    return asyncio.run(serve_viewer(endpoints, args.subject, args.host, args.port, args.duration, args.open))
