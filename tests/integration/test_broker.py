"""``gaitcast broker``: clients connect to one address for every daemon."""

import time

import pytest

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
    finally:
        assert broker.stop() == 0


def test_daemon_list_errors(tmp_path):
    bad = tmp_path / "list.txt"
    bad.write_text("tcp://10.0.0.2:5555\n10.0.0.3:5555\n")
    with pytest.raises(ConfigError, match="list.txt:2: '10.0.0.3:5555' is not an endpoint"):
        read_daemon_list(str(bad))
    with pytest.raises(ConfigError, match="cannot read"):
        read_daemon_list(str(tmp_path / "absent.txt"))
