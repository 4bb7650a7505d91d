"""``gaitcast broker``: clients connect to one address for every daemon."""

import subprocess
import sys
import time

import pytest
import zmq

from gaitcast.children import Child
from gaitcast.clients.cmd_broker import read_daemon_list
from gaitcast.clients.subscriber import PoseFrame, Subscriber
from gaitcast.errors import ConfigError
from gaitcast.protocol.wire import Message


def test_two_daemons_behind_one_broker(stack, tmp_path):
    a = stack()
    b = stack(daemon_args=("--subject", "ped02"))
    listing = tmp_path / "daemons.txt"
    listing.write_text(f"# the rig\n{a.endpoint}\n\n{b.endpoint}  # second PC\n")
    broker = Child("broker", ["--daemons", str(listing), "--bind", "tcp://127.0.0.1:*"])
    try:
        endpoint = broker.address
        seqs = {}
        with Subscriber(endpoint) as sub:
            deadline = time.monotonic() + 20
            while len(seqs) < 2 or min(len(v) for v in seqs.values()) < 90:  # 3 s of each
                assert time.monotonic() < deadline, {k: len(v) for k, v in seqs.items()}
                out = sub.receive(timeout=1.0)
                if isinstance(out, PoseFrame):
                    seqs.setdefault(out.subject, []).append(out.seq)
            assert sub.counters.missed == 0 and sub.counters.bad == 0
        for subject, got in seqs.items():
            assert got == list(range(got[0], got[0] + len(got))), subject
        # A late client gets both daemons' meta at once (subscriptions pass through).
        with Subscriber(endpoint) as late:
            t0, metas = time.monotonic(), set()
            while len(metas) < 2 and time.monotonic() - t0 < 3:
                out = late.receive(timeout=0.5)
                if isinstance(out, Message) and out.kind == "meta":
                    metas.add(out.subject)
            assert metas == {"ped01", "ped02"} and time.monotonic() - t0 < 1.5
        # At the broker too, a late joiner's first message of each subject is its meta.
        for _ in range(8):
            assert _first_kinds(endpoint) == {"ped01": "meta", "ped02": "meta"}
    finally:
        assert broker.stop() == 0


def _first_kinds(endpoint: str) -> dict[str, str]:
    """The kind of a new raw SUB socket's first message of each subject."""
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, b"gaitcast/")
    sub.connect(endpoint)
    firsts: dict[str, str] = {}
    try:
        while len(firsts) < 2:
            assert sub.poll(3000), f"nothing within 3 s ({firsts})"
            _, subject, kind = sub.recv_multipart()[0].decode().split("/")
            firsts.setdefault(subject, kind)
    finally:
        sub.close()
    return firsts


def test_daemon_list_with_keys_and_its_errors(tmp_path):
    good = tmp_path / "rig.txt"
    good.write_text("tcp://10.0.0.2:5555\ntcp://10.0.0.3:5555  /etc/gaitcast/keys/pc3.key  # CURVE\n")
    assert read_daemon_list(str(good)) == [("tcp://10.0.0.2:5555", None), ("tcp://10.0.0.3:5555", "/etc/gaitcast/keys/pc3.key")]
    bad = tmp_path / "list.txt"
    bad.write_text("tcp://10.0.0.2:5555\n10.0.0.3:5555\n")
    with pytest.raises(ConfigError, match="list.txt:2: '10.0.0.3:5555' is not an endpoint"):
        read_daemon_list(str(bad))
    bad.write_text("tcp://10.0.0.2:5555 a.key b.key\n")
    with pytest.raises(ConfigError, match="list.txt:1: .* is not an endpoint"):
        read_daemon_list(str(bad))
    with pytest.raises(ConfigError, match="cannot read"):
        read_daemon_list(str(tmp_path / "absent.txt"))


def test_curve_through_the_broker_admits_authorised_clients_only(emulator, tmp_path, curve_admits_only):
    """A CURVE daemon that admits only the broker's key; a CURVE broker that admits
    only the client's: the client gets poses, a stranger and a plain client nothing,
    and the broker refuses half a CURVE configuration."""
    keys, to_daemon, to_broker = tmp_path / "keys", tmp_path / "daemon-admits", tmp_path / "broker-admits"
    r = subprocess.run([sys.executable, "-m", "gaitcast", "keys", str(keys), "daemon", "broker", "client", "stranger"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for folder, name in ((to_daemon, "broker"), (to_broker, "client")):
        folder.mkdir()
        (folder / f"{name}.key").write_bytes((keys / f"{name}.key").read_bytes())
    config = tmp_path / "ped07.toml"
    config.write_text(f'subject = "ped07"\n[curve]\nserver_secret_key = "{keys / "daemon.key_secret"}"\nauthorized_clients = "{to_daemon}"\n')
    emu = emulator()
    daemon = Child("run", ["--config", str(config), "--serial-url", emu.url, "--bind", "tcp://127.0.0.1:*", "--control", ""])
    broker = None
    try:
        broker = Child("broker", [
            "--daemon", daemon.address, "--daemon-key", str(keys / "daemon.key"), "--client-key", str(keys / "broker.key_secret"),
            "--server-key", str(keys / "broker.key_secret"), "--authorized-clients", str(to_broker), "--bind", "tcp://127.0.0.1:*",
        ])
        curve_admits_only(broker.address, str(keys / "broker.key"), keys)
    finally:
        if broker is not None:
            assert broker.stop() == 0
        daemon.stop()
    half = subprocess.run(
        [sys.executable, "-m", "gaitcast", "broker", "--daemon", "tcp://127.0.0.1:1", "--daemon-key", str(keys / "daemon.key"), "--duration", "1"],
        capture_output=True, text=True, timeout=60,
    )
    assert half.returncode == 78 and "--client-key" in half.stderr, half.stderr
