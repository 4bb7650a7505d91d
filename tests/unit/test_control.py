"""The control channel's server over a real ZeroMQ socket (inproc): every request
gets a reply, bad ones an error, and nothing a client sends ends the daemon."""

import json

import pytest
import zmq

from gaitcast.daemon.control import ControlServer
from gaitcast.errors import ConfigError


def boom(request):
    raise RuntimeError("a bug")


@pytest.fixture
def pair():
    handlers = {
        "ping": lambda r: {"pong": r.get("n", 0)},
        "refuse": lambda r: (_ for _ in ()).throw(ConfigError("not now")),
        "typed": lambda r: {"x": float(r["x"])},
        "bug": boom,
    }
    server = ControlServer("inproc://control-test", handlers)
    client = zmq.Context.instance().socket(zmq.REQ)
    client.setsockopt(zmq.LINGER, 0)
    client.connect("inproc://control-test")
    yield server, client
    client.close(0)
    server.close()


def ask(server, client, *frames):
    client.send_multipart(list(frames))
    assert server.socket.poll(2000)
    assert server.poll() == 1
    assert client.poll(2000)
    return json.loads(client.recv())


def test_requests_and_refusals(pair):
    server, client = pair
    assert ask(server, client, b'{"command": "ping", "n": 3}') == {"ok": True, "pong": 3}
    assert ask(server, client, b'{"command": "refuse"}') == {"ok": False, "error": "not now"}
    assert ask(server, client, b'{"command": "typed", "x": "abc"}')["error"].startswith("typed: bad arguments")
    assert ask(server, client, b'{"command": "bug"}')["error"] == "bug failed: RuntimeError: a bug"
    assert ask(server, client, b"[1, 2]")["error"].startswith("request must be a JSON object")
    assert ask(server, client, b"\xff")["error"] == "request is not JSON"
    assert ask(server, client, b'{"command": "ping"}', b"extra")["error"] == "a request is one frame of JSON"
    assert ask(server, client, b'{"command": "ping"}') == {"ok": True, "pong": 0}  # still serving
    assert server.requests == 8 and server.bad_requests == 4
