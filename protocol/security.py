"""ZeroMQ CURVE for gaitcast sockets: encryption plus authentication by key.

Keys are pyzmq's certificate files (``gaitcast keys DIR NAME`` makes
``NAME.key``, the public half to hand out, and ``NAME.key_secret``, which never
leaves its machine). A daemon with CURVE on is a CURVE server: it loads its
secret file, and a ZAP authenticator admits only clients whose public key file is
in the configured folder; everybody else's connection fails the handshake and gets
nothing. A client loads the daemon's public key and its own secret file. The
folder is read when the daemon starts: adding or revoking a client's key takes a
daemon restart.
"""

from __future__ import annotations

import os

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator

from gaitcast.errors import ConfigError


def load_keypair(path: str, need_secret: bool) -> tuple[bytes, bytes | None]:
    """(public, secret) key of a certificate file.

    Raises
    ------
    ConfigError
        Missing or unreadable file, or no secret key where one is needed.
    """
    try:
        public, secret = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path}: not a readable CURVE key file: {e}") from None
    if need_secret and not secret:
        raise ConfigError(f"{path}: holds no secret key (use the .key_secret file)")
    return public, secret


def make_server(socket: zmq.Socket, secret_file: str) -> None:
    """Make ``socket`` a CURVE server with the key pair of ``secret_file``."""
    public, secret = load_keypair(secret_file, need_secret=True)
    socket.curve_secretkey = secret
    socket.curve_publickey = public
    socket.curve_server = True


def make_client(socket: zmq.Socket, server_public_file: str, client_secret_file: str) -> None:
    """Make ``socket`` a CURVE client of the server whose public key is in
    ``server_public_file``, with the client's own key pair."""
    if not server_public_file or not client_secret_file:
        raise ConfigError("CURVE needs both the server's public key file and this client's secret key file")
    server_public, _ = load_keypair(server_public_file, need_secret=False)
    public, secret = load_keypair(client_secret_file, need_secret=True)
    socket.curve_serverkey = server_public
    socket.curve_publickey = public
    socket.curve_secretkey = secret


def start_authenticator(context: zmq.Context, authorized_folder: str) -> ThreadAuthenticator:
    """A ZAP authenticator on ``context`` admitting the CURVE clients whose public
    key files are in ``authorized_folder`` (start it before binding)."""
    if not authorized_folder or not os.path.isdir(authorized_folder):
        raise ConfigError(f"curve.authorized_clients {authorized_folder!r}: a folder of client public keys is required with CURVE on")
    auth = ThreadAuthenticator(context)
    auth.start()
    auth.configure_curve(domain="*", location=authorized_folder)
    return auth
