"""The daemon's control channel: a ZeroMQ ROUTER socket taking JSON requests.

Bound to ``control.bind`` (``tcp://127.0.0.1:5556`` by default: this machine only;
with ``[curve]`` on it is a CURVE server like the publisher). One request, one
reply, each a JSON object; the loop answers between frames, so a request never
waits for more than a tick (a model reload pauses the stream while the new model
loads, about a second).

Requests (``{"command": ...}``) and their replies (always with ``"ok"``; on
failure ``"error"`` says why and nothing changed):

- ``status``: the ``status`` message's fields.
- ``reset-heading``: ``{"heading": radians (default 0), "position": [x, y, z]
  (default: where the root is now)}``: re-anchor the root; the gait belief stays.
- ``record-start`` / ``record-stop``: the raw-sample recording; replies the path
  (and, for a recording a write error stopped, that error in ``recording_error``).
- ``reload-model``: ``{"path": file (default: the configured one; relative paths
  are the daemon's, give absolute ones)}``: load, validate and warm up a model,
  then swap it in (a bad file leaves the old one); a running recording continues
  in a new file, since a replay uses one model per file.

ROUTER, not REP: a REP socket keeps one request-reply state for all its peers,
and after a raw TCP connection that is not ZeroMQ (a port scanner, a browser, a
``telnet``) hit the port, about a third of the following requests were never
answered (libzmq's REP alone does the same). A ROUTER sees each request with its
peer's envelope and answers that peer with it, so nothing one peer does can stall
another's reply. Clients are REQ (``gaitcast control``) or DEALER sockets: a REQ's
envelope ends with an empty frame, a DEALER may send none.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from typing import Any

import zmq

from gaitcast.errors import GaitcastError, bind_error

log = logging.getLogger(__name__)

Handler = Callable[[dict[str, Any]], dict[str, Any]]


def split_envelope(parts: list[bytes]) -> tuple[list[bytes], list[bytes]]:
    """A ROUTER message -> (envelope, body): the envelope is the peer's identity
    and, from a REQ, the frames up to and including the empty delimiter."""
    for i in range(1, len(parts)):
        if not parts[i]:
            return parts[: i + 1], parts[i + 1 :]
    return parts[:1], parts[1:]


class ControlServer:
    """A ROUTER socket dispatching JSON requests to handlers, each reply to the
    peer that asked.

    Parameters
    ----------
    endpoint : str
    handlers : dict of str to callable
        ``command -> handler(request) -> reply fields``; a handler raises
        :class:`GaitcastError` to refuse with its message.
    curve_secret : str, optional
        The daemon's secret key file (CURVE server).
    context : zmq.Context, optional
    """

    def __init__(self, endpoint: str, handlers: dict[str, Handler], curve_secret: str | None = None, context: zmq.Context | None = None) -> None:
        from gaitcast.protocol.security import make_server

        self.handlers = handlers
        self.requests = 0
        self.bad_requests = 0
        self.socket = (context or zmq.Context.instance()).socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.LINGER, 0)
        try:
            if curve_secret:
                make_server(self.socket, curve_secret)
            self.socket.bind(endpoint)
        except zmq.ZMQError as e:
            self.socket.close(0)
            raise bind_error(f"control.bind {endpoint}", e) from None
        except GaitcastError:
            self.socket.close(0)
            raise
        self.endpoint = self.socket.getsockopt_string(zmq.LAST_ENDPOINT)

    def poll(self) -> int:
        """Answer the requests waiting (never blocks); returns how many."""
        answered = 0
        while True:
            try:
                parts = self.socket.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return answered
            envelope, body = split_envelope(parts)
            # A request of several frames is one bad request, answered as one.
            reply = self.handle(body[0]) if len(body) == 1 else self._refuse("a request is one frame of JSON")
            try:
                self.socket.send_multipart([*envelope, json.dumps(reply).encode()])
            except zmq.ZMQError as e:  # the requester went away: nothing to answer
                log.warning("control reply not sent: %s", e)
            answered += 1

    def _refuse(self, why: str) -> dict[str, Any]:
        self.requests += 1
        self.bad_requests += 1
        return {"ok": False, "error": why}

    def handle(self, raw: bytes) -> dict[str, Any]:
        """The reply to one raw request (never raises)."""
        self.requests += 1
        try:
            request = json.loads(raw)
        except (ValueError, UnicodeDecodeError):
            self.bad_requests += 1
            return {"ok": False, "error": "request is not JSON"}
        if not isinstance(request, dict) or not isinstance(request.get("command"), str):
            self.bad_requests += 1
            return {"ok": False, "error": 'request must be a JSON object with "command"'}
        command = request["command"]
        handler = self.handlers.get(command)
        if handler is None:
            self.bad_requests += 1
            return {"ok": False, "error": f"unknown command {command!r}; commands: {', '.join(sorted(self.handlers))}"}
        try:
            return {"ok": True, **handler(request)}
        except GaitcastError as e:
            return {"ok": False, "error": str(e)}
        except (TypeError, ValueError) as e:  # a malformed argument
            self.bad_requests += 1
            return {"ok": False, "error": f"{command}: bad arguments: {e}"}
        except Exception as e:  # a bug: say so, keep serving
            log.exception("control command %s failed", command)
            return {"ok": False, "error": f"{command} failed: {type(e).__name__}: {e}"}

    def close(self) -> None:
        self.socket.close(0)
