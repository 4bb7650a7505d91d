"""``gaitcast keys DIR NAME [NAME ...]``: CURVE key pairs for daemons and clients.

Each NAME gets ``DIR/NAME.key`` (the public key: hand it out) and
``DIR/NAME.key_secret`` (the secret key: keep it on its machine, mode 0600). A
daemon's config names its own secret file (``curve.server_secret_key``) and a folder
holding the public files of the clients it admits (``curve.authorized_clients``);
a client needs the daemon's public file and its own secret file
(``--server-key``, ``--client-key``).
"""

from __future__ import annotations

import argparse
import os

import zmq.auth

from gaitcast.argtypes import subject_id
from gaitcast.errors import ConfigError


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gaitcast keys", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("directory")
    p.add_argument("names", nargs="+", type=subject_id, help="one key pair per name (letters, digits, _ . -)")
    args = p.parse_args(argv)
    try:
        os.makedirs(args.directory, exist_ok=True)
        for name in args.names:
            if os.path.exists(os.path.join(args.directory, f"{name}.key_secret")):
                raise ConfigError(f"{args.directory}/{name}.key_secret exists: not overwritten")
            public, secret = zmq.auth.create_certificates(args.directory, name)
            os.chmod(secret, 0o600)
            print(f"{name}: public {public}, secret {secret}")
    except OSError as e:
        raise ConfigError(f"{args.directory}: {e.strerror or e}") from None
    return 0
