"""``gaitcast broker``: one address for every pedestrian on every PC.

A ZeroMQ XSUB/XPUB forwarder. Its XSUB side connects to each daemon's publishing
endpoint (a static list: ``--daemon`` per daemon, or ``--daemons FILE`` with one
endpoint per line, ``#`` comments allowed); its XPUB side binds one endpoint for
all clients. Subscriptions travel upstream, so a client subscribing to
``gaitcast/`` at the broker gets every daemon's messages. The broker keeps the last
``meta`` of every subject, and its XPUB is in manual mode: a client's subscription
takes effect only when the broker applies it and then sends the kept ``meta`` of
the subjects it matches, so at the broker too a client's first message of a
subject is its ``meta`` (the subscription also travels on to the daemons, which
answer with a fresh one). Messages are forwarded unchanged (the
daemons' own timestamps, for aligning pedestrians across PCs). A slow client only
loses its own messages (per-client queue of ``--send-hwm``).

A daemon that is down when the broker starts, or restarts later, is picked up by
ZeroMQ's reconnection. Counters go to the log every 10 s; SIGTERM or SIGINT stops
it within a second.

CURVE, on either side or both (``gaitcast keys`` makes the key files):

- towards daemons that are CURVE servers: ``--client-key broker.key_secret`` (the
  daemons list ``broker.key`` in their ``curve.authorized_clients``) and each
  daemon's public key, ``--daemon-key daemon.key`` for all of them or a second
  column in the daemon list (``tcp://10.0.0.12:5555  /etc/gaitcast/keys/pc12.key``);
  then every daemon needs one;
- towards clients: ``--server-key broker.key_secret --authorized-clients DIR``: the
  broker is a CURVE server admitting only the public keys in DIR; clients use
  ``broker.key`` as the server key.
"""

from __future__ import annotations

import argparse
import logging
import signal
import time

import zmq

from gaitcast.argtypes import positive_float, positive_int
from gaitcast.errors import ConfigError, bind_error
from gaitcast.protocol import security

log = logging.getLogger(__name__)


def read_daemon_list(path: str) -> list[tuple[str, str | None]]:
    """(endpoint, CURVE public key file or None) from a file: one daemon per line,
    the key file optional after the endpoint; blank lines and ``#`` comments ignored.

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
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if "://" not in fields[0] or len(fields) > 2:
            raise ConfigError(f"{path}:{number}: {' '.join(fields)!r} is not an endpoint like tcp://10.0.0.12:5555 (and an optional key file)")
        endpoints.append((fields[0], fields[1] if len(fields) == 2 else None))
    return endpoints


class Broker:
    """The forwarder's sockets and counters.

    Parameters
    ----------
    daemons : list of (str, str or None)
        Daemon endpoints to connect to, each with its CURVE public key file (None:
        plain; either all daemons have one or none).
    bind : str
        Endpoint clients connect to.
    send_hwm : int
        Per-client queue, messages.
    client_key : str, optional
        The broker's secret key file, presented to CURVE daemons.
    server_key, authorized_clients : str, optional
        The broker's secret key file and the folder of client public keys it
        admits: CURVE towards clients.
    """

    def __init__(
        self,
        daemons: list[tuple[str, str | None]],
        bind: str,
        send_hwm: int = 3000,
        context: zmq.Context | None = None,
        *,
        client_key: str | None = None,
        server_key: str | None = None,
        authorized_clients: str | None = None,
    ) -> None:
        keyed = [key is not None for _, key in daemons]
        if any(keyed) and not all(keyed):
            raise ConfigError("some daemons have a CURVE key and some not: give every daemon one (or --daemon-key for all)")
        if any(keyed) and not client_key:
            raise ConfigError("CURVE daemons need the broker's own --client-key (its .key_secret file)")
        if bool(server_key) != bool(authorized_clients):
            raise ConfigError("CURVE towards clients needs both --server-key and --authorized-clients")
        self._ctx = context or zmq.Context.instance()
        self._auth = security.start_authenticator(self._ctx, authorized_clients) if server_key else None
        self.upstream = self._ctx.socket(zmq.XSUB)
        self.downstream = self._ctx.socket(zmq.XPUB)
        for s in (self.upstream, self.downstream):
            s.setsockopt(zmq.LINGER, 0)
        self.downstream.setsockopt(zmq.SNDHWM, send_hwm)
        self.downstream.setsockopt(zmq.XPUB_MANUAL, 1)  # every (un)subscription up, applied by pump()
        self.upstream.setsockopt(zmq.RCVHWM, send_hwm)
        self.upstream.setsockopt(zmq.RECONNECT_IVL, 100)
        self.upstream.setsockopt(zmq.RECONNECT_IVL_MAX, 2000)
        try:
            if server_key:
                security.make_server(self.downstream, server_key)
            for endpoint, key in daemons:
                if key is not None:
                    security.make_client(self.upstream, key, client_key)  # applies to the connect below
                self.upstream.connect(endpoint)
            self.downstream.bind(bind)
        except ConfigError:
            self.close()
            raise
        except zmq.ZMQError as e:
            self.close()
            raise bind_error(f"broker (bind {bind})", e) from None
        self.endpoint = self.downstream.getsockopt_string(zmq.LAST_ENDPOINT)
        self.forwarded = 0
        self.subscriptions = 0
        self.metas: dict[bytes, list[bytes]] = {}
        """The last ``meta`` message (its frames) of each subject's topic."""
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
                    topic = parts[0].bytes
                    if topic.endswith(b"/meta"):
                        self.metas[topic] = [topic, parts[1].bytes]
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
                        self.downstream.setsockopt(zmq.SUBSCRIBE, msg[1:])
                        for topic, parts in self.metas.items():
                            if topic.startswith(msg[1:]):
                                self.downstream.send_multipart(parts)
                    elif msg[:1] == b"\x00":
                        self.subscriptions = max(0, self.subscriptions - 1)
                        self.downstream.setsockopt(zmq.UNSUBSCRIBE, msg[1:])
                    self.upstream.send(msg)

    def close(self) -> None:
        self.upstream.close(0)
        self.downstream.close(0)
        if self._auth is not None:
            self._auth.stop()
            self._auth = None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast broker", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--daemon", action="append", default=[], help="a daemon's publishing endpoint; repeat for each")
    p.add_argument("--daemons", help="file with one daemon endpoint per line (# comments)")
    p.add_argument("--bind", default="tcp://0.0.0.0:5600", help="endpoint clients connect to (default tcp://0.0.0.0:5600)")
    p.add_argument("--send-hwm", type=positive_int, default=3000, help="messages queued per client before it loses them (default 3000)")
    p.add_argument("--daemon-key", help="CURVE: the daemons' public key file (for every daemon without one in the list)")
    p.add_argument("--client-key", help="CURVE: the broker's secret key file, presented to CURVE daemons")
    p.add_argument("--server-key", help="CURVE towards clients: the broker's secret key file")
    p.add_argument("--authorized-clients", help="CURVE towards clients: folder of the client public keys admitted")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds (tests)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    daemons = [(d, None) for d in args.daemon] + (read_daemon_list(args.daemons) if args.daemons else [])
    if not daemons:
        raise ConfigError("no daemons: give --daemon ENDPOINT (repeat) or --daemons FILE")
    daemons = [(endpoint, key or args.daemon_key) for endpoint, key in daemons]
    broker = Broker(
        daemons, args.bind, args.send_hwm, client_key=args.client_key, server_key=args.server_key, authorized_clients=args.authorized_clients
    )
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
