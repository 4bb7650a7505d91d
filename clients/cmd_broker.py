"""``gaitcast broker``: one address for every pedestrian on every PC.

A ZeroMQ XSUB/XPUB forwarder. Its XSUB side connects to each daemon's publishing
endpoint (a static list: ``--daemon`` per daemon, or ``--daemons FILE`` with one
endpoint per line, ``#`` comments allowed); its XPUB side binds one endpoint for
all clients. Subscriptions travel upstream, so a client subscribing to
``gaitcast/`` at the broker gets every daemon's messages, and because both XPUB
sockets (the daemons' and the broker's) pass on every subscription, each new client
gets every daemon's ``meta`` at once. Messages are forwarded unchanged (the
daemons' own timestamps, for aligning pedestrians across PCs). A slow client only
loses its own messages (per-client queue of ``--send-hwm``).

A daemon that is down when the broker starts, or restarts later, is picked up by
ZeroMQ's reconnection. Counters go to the log every 10 s; SIGTERM or SIGINT stops
it within a second.
"""

from __future__ import annotations

import argparse
import logging
import signal
import time

import zmq

from gaitcast.argtypes import positive_float, positive_int
from gaitcast.errors import ConfigError, bind_error

log = logging.getLogger(__name__)


def read_daemon_list(path: str) -> list[str]:
    """Endpoints from a file: one per line, blank lines and ``#`` comments ignored.

    Raises
    ------
    ConfigError
        The file cannot be read or a line is not an endpoint.
    """
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the daemon list: {e.strerror or e}") from None
    endpoints = []
    for number, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        if "://" not in text:
            raise ConfigError(f"{path}:{number}: {text!r} is not an endpoint like tcp://10.0.0.12:5555")
        endpoints.append(text)
    return endpoints


class Broker:
    """The forwarder's sockets and counters.

    Parameters
    ----------
    daemons : list of str
        Daemon endpoints to connect to.
    bind : str
        Endpoint clients connect to.
    send_hwm : int
        Per-client queue, messages.
    """

    def __init__(self, daemons: list[str], bind: str, send_hwm: int = 3000, context: zmq.Context | None = None) -> None:
        self._ctx = context or zmq.Context.instance()
        self.upstream = self._ctx.socket(zmq.XSUB)
        self.downstream = self._ctx.socket(zmq.XPUB)
        for s in (self.upstream, self.downstream):
            s.setsockopt(zmq.LINGER, 0)
        self.downstream.setsockopt(zmq.SNDHWM, send_hwm)
        self.downstream.setsockopt(zmq.XPUB_VERBOSER, 1)  # every (un)subscription upstream: each client gets meta at once
        self.upstream.setsockopt(zmq.RCVHWM, send_hwm)
        self.upstream.setsockopt(zmq.RECONNECT_IVL, 100)
        self.upstream.setsockopt(zmq.RECONNECT_IVL_MAX, 2000)
        try:
            for endpoint in daemons:
                self.upstream.connect(endpoint)
            self.downstream.bind(bind)
        except zmq.ZMQError as e:
            self.close()
            raise bind_error(f"broker (bind {bind})", e) from None
        self.endpoint = self.downstream.getsockopt_string(zmq.LAST_ENDPOINT)
        self.forwarded = 0
        self.subscriptions = 0
        self._poller = zmq.Poller()
        self._poller.register(self.upstream, zmq.POLLIN)
        self._poller.register(self.downstream, zmq.POLLIN)

    def pump(self, timeout_ms: int = 100) -> None:
        """Forward what is waiting on either side (waits up to ``timeout_ms``)."""
        for sock, _ in self._poller.poll(timeout_ms):
            if sock is self.upstream:
                for _ in range(1000):  # drain, but let the other side have a turn
                    try:
                        parts = self.upstream.recv_multipart(zmq.NOBLOCK, copy=False)
                    except zmq.Again:
                        break
                    self.downstream.send_multipart(parts, copy=False)
                    self.forwarded += 1
            else:
                while True:
                    try:
                        msg = self.downstream.recv(zmq.NOBLOCK)
                    except zmq.Again:
                        break
                    if msg[:1] == b"\x01":
                        self.subscriptions += 1
                    elif msg[:1] == b"\x00":
                        self.subscriptions = max(0, self.subscriptions - 1)
                    self.upstream.send(msg)

    def close(self) -> None:
        self.upstream.close(0)
        self.downstream.close(0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast broker", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--daemon", action="append", default=[], help="a daemon's publishing endpoint; repeat for each")
    p.add_argument("--daemons", help="file with one daemon endpoint per line (# comments)")
    p.add_argument("--bind", default="tcp://0.0.0.0:5600", help="endpoint clients connect to (default tcp://0.0.0.0:5600)")
    p.add_argument("--send-hwm", type=positive_int, default=3000, help="messages queued per client before it loses them (default 3000)")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds (tests)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    daemons = list(args.daemon) + (read_daemon_list(args.daemons) if args.daemons else [])
    if not daemons:
        raise ConfigError("no daemons: give --daemon ENDPOINT (repeat) or --daemons FILE")
    broker = Broker(daemons, args.bind, args.send_hwm)
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    signal.signal(signal.SIGINT, lambda *a: stop.append(1))
    print(f"broker {broker.endpoint}", flush=True)  # first stdout line: where clients connect
    log.info("forwarding %d daemon(s) to %s", len(daemons), broker.endpoint)
    start = next_log = time.monotonic()
    try:
        while not stop and (args.duration is None or time.monotonic() - start < args.duration):
            broker.pump()
            if time.monotonic() >= next_log:
                next_log += 10.0
                log.info("forwarded %d messages, %d client subscriptions", broker.forwarded, broker.subscriptions)
    finally:
        broker.close()
    log.info("stopped after %d messages", broker.forwarded)
    return 0
