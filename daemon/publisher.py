"""The daemon's ZeroMQ side: one XPUB socket, wire protocol v1.

XPUB rather than PUB because it hears subscriptions: every new subscription gets
the ``meta`` message at once, so a late joiner never waits for the once-a-second
copy. The socket is in ``XPUB_MANUAL`` mode: a subscription takes effect only when
:meth:`Publisher.poll_subscriptions` applies it, and that call sends ``meta`` right
after, from the thread that sends the poses, so a new subscriber's first message
is always the ``meta`` (in automatic mode libzmq starts delivering on its I/O
thread as soon as the subscription arrives, and a pose could overtake the meta).
Manual mode passes every subscribe and unsubscribe up, duplicates included.

Never blocking on a slow subscriber is ZeroMQ's PUB behaviour: each subscriber has
its own queue of ``send_hwm`` messages, and when a queue is full the messages for
that subscriber alone are dropped (it sees a gap in ``seq``; the others are not
affected, the daemon's memory stays bounded). ``send`` uses ``NOBLOCK``, so even a
misbehaving transport cannot stall the tick; an ``EAGAIN`` is counted as
``send_dropped``.
"""

from __future__ import annotations

import logging
from typing import Any

import zmq

from gaitcast.errors import bind_error
from gaitcast.protocol import wire

log = logging.getLogger(__name__)


class Publisher:
    """Bind an XPUB socket and publish v1 messages of one subject.

    Parameters
    ----------
    subject : str
    endpoints : list of str
        ZeroMQ endpoints to bind (``tcp://127.0.0.1:*`` picks a free port).
    meta : dict
        The ``meta`` fields (sent on every subscription and by :meth:`send_meta`).
    send_hwm : int
        Per-subscriber queue limit, messages.
    context : zmq.Context, optional
    curve_secret : str, optional
        The daemon's CURVE secret key file: the socket becomes a CURVE server
        (the authenticator that admits clients is the daemon's).

    Attributes
    ----------
    endpoints : list of str
        What was actually bound (ports resolved).
    subscriptions : int
        Live subscriptions (subscribes minus unsubscribes heard).
    send_dropped : int
        Messages ``send`` could not queue at all.
    """

    def __init__(
        self, subject: str, endpoints: list[str], meta: dict[str, Any], send_hwm: int = 300, context: zmq.Context | None = None,
        curve_secret: str | None = None,
    ) -> None:
        self.subject = wire.check_subject(subject)
        self.meta = meta
        self.subscriptions = 0
        self.send_dropped = 0
        self.sent = 0
        self._ctx = context or zmq.Context.instance()
        self.socket = self._ctx.socket(zmq.XPUB)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.SNDHWM, send_hwm)
        self.socket.setsockopt(zmq.XPUB_MANUAL, 1)
        self.endpoints: list[str] = []
        if curve_secret:
            from gaitcast.protocol.security import make_server

            try:
                make_server(self.socket, curve_secret)
            except Exception:
                self.socket.close(0)
                raise
        try:
            for endpoint in endpoints:
                self.socket.bind(endpoint)
                self.endpoints.append(self.socket.getsockopt_string(zmq.LAST_ENDPOINT))
        except zmq.ZMQError as e:
            self.socket.close(0)
            raise bind_error(f"cannot bind {endpoint}", e) from None

    def poll_subscriptions(self) -> int:
        """Read subscription messages (never blocks), apply each (manual mode: it
        applies to the subscriber it came from), then send ``meta`` if any was new,
        before any other message can reach the new subscriber. Returns how many new
        subscriptions were heard."""
        new = 0
        # Asked first: a receive that finds nothing raises, and that costs more
        # than the question on every turn of the main loop.
        while self.socket.get(zmq.EVENTS) & zmq.POLLIN:
            try:
                msg = self.socket.recv(zmq.NOBLOCK)
            except zmq.Again:
                break
            if not msg:
                continue
            if msg[0] == 1:
                self.socket.setsockopt(zmq.SUBSCRIBE, msg[1:])
                new += 1
                self.subscriptions += 1
            elif msg[0] == 0:
                self.socket.setsockopt(zmq.UNSUBSCRIBE, msg[1:])
                self.subscriptions = max(0, self.subscriptions - 1)
        if new:
            self.send_meta()
        return new

    def send(self, kind: str, fields: dict[str, Any]) -> bool:
        """Publish one message; False (and counted) if ZeroMQ could not take it."""
        return self.send_frames(wire.encode(self.subject, kind, fields))

    def send_frames(self, frames: list[bytes], block: bool = False) -> bool:
        """Publish an encoded message: never blocking, or (``block``, for replay
        with ``XPUB_NODROP``) up to the socket's send timeout; False (and counted)
        if ZeroMQ could not take it."""
        try:
            self.socket.send_multipart(frames, 0 if block else zmq.NOBLOCK, copy=False)
        except zmq.Again:
            self.send_dropped += 1
            return False
        except zmq.ZMQError as e:  # not expected on a bound XPUB; counted, never fatal
            self.send_dropped += 1
            log.warning("send failed: %s", e)
            return False
        self.sent += 1
        return True

    def send_meta(self) -> None:
        self.send("meta", self.meta)

    def close(self, linger_ms: int = 200) -> None:
        """Close the socket, giving queued messages (the last status) ``linger_ms`` to leave."""
        self.socket.close(linger=linger_ms)
