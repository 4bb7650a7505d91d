"""``gaitcast control``: talk to a daemon's control channel.

    gaitcast control status
    gaitcast control reset-heading [--heading RAD] [--position X Y Z]
    gaitcast control record-start | record-stop
    gaitcast control reload-model [--path MODEL]

Prints the daemon's JSON reply; exits 0 when it says ``ok``, 1 when it refuses (the
reply's ``error`` says why), 69 when no daemon answers within ``--timeout``.
"""

from __future__ import annotations

import argparse
import json

import zmq

from gaitcast.argtypes import positive_float
from gaitcast.errors import UnavailableError

COMMANDS = ("status", "reset-heading", "record-start", "record-stop", "reload-model")


def request(endpoint: str, message: dict, timeout: float = 5.0, server_key: str | None = None, client_key: str | None = None) -> dict:
    """Send one request to a daemon's control channel and return its reply.

    Raises
    ------
    UnavailableError
        No reply within ``timeout`` seconds.
    """
    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    try:
        if server_key:
            from gaitcast.protocol.security import make_client

            make_client(sock, server_key, client_key)
        sock.connect(endpoint)
        sock.send(json.dumps(message).encode())
        if not sock.poll(int(timeout * 1000)):
            raise UnavailableError(f"no reply from {endpoint} within {timeout:g} s (daemon down, wrong endpoint, or CURVE keys refused)")
        return json.loads(sock.recv())
    finally:
        sock.close(0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast control", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("command", choices=COMMANDS)
    p.add_argument("--endpoint", default="tcp://127.0.0.1:5556", help="the daemon's control endpoint (default tcp://127.0.0.1:5556)")
    p.add_argument("--heading", type=float, help="reset-heading: the new heading, radians (default 0)")
    p.add_argument("--position", type=float, nargs=3, metavar=("X", "Y", "Z"), help="reset-heading: the root's new position, metres")
    p.add_argument("--path", help="reload-model: the model file (default: the configured one)")
    p.add_argument("--server-key", help="CURVE: the daemon's public key file")
    p.add_argument("--client-key", help="CURVE: this client's secret key file")
    p.add_argument("--timeout", type=positive_float, default=5.0, help="seconds to wait for the reply (default 5)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    message: dict = {"command": args.command}
    if args.heading is not None:
        message["heading"] = args.heading
    if args.position is not None:
        message["position"] = args.position
    if args.path is not None:
        message["path"] = args.path
    reply = request(args.endpoint, message, args.timeout, args.server_key, args.client_key)
    print(json.dumps(reply, indent=2))
    return 0 if reply.get("ok") else 1
