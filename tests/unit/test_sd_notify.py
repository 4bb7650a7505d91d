"""The systemd notify client against real AF_UNIX datagram sockets (a path in
tmp_path and an abstract ``@name``), as systemd binds them: the payloads, the
watchdog interval from ``$WATCHDOG_USEC``, a no-op outside a notify unit, and a
vanished socket logged once, never raised."""

from __future__ import annotations

import logging
import os
import socket
import tempfile
import time

import pytest

from gaitcast.daemon.sd_notify import Notifier


@pytest.fixture
def notify_socket():
    """A bound datagram socket and its ``NOTIFY_SOCKET`` address (a path).
    A short directory: AF_UNIX paths are limited to 107 bytes, which a deep
    tmp_path can exceed."""
    folder = tempfile.mkdtemp(prefix="gc-sdn-")
    path = os.path.join(folder, "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(2.0)
    yield sock, path
    sock.close()
    if os.path.exists(path):
        os.unlink(path)
    os.rmdir(folder)


@pytest.fixture
def clean_env(monkeypatch):
    """No systemd variables from the environment the tests run in."""
    for name in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
        monkeypatch.delenv(name, raising=False)
    return monkeypatch


def receive(sock: socket.socket) -> dict[str, str]:
    data = sock.recv(4096).decode()
    return dict(line.split("=", 1) for line in data.split("\n"))


def test_ready_status_stopping_payloads(notify_socket, clean_env):
    sock, path = notify_socket
    clean_env.setenv("NOTIFY_SOCKET", path)
    n = Notifier()
    assert n.enabled
    n.ready("publishing gaitcast/ped07/ on tcp://0.0.0.0:5555; sensor connecting")
    assert receive(sock) == {"READY": "1", "STATUS": "publishing gaitcast/ped07/ on tcp://0.0.0.0:5555; sensor connecting"}
    n.status("streaming: in 200 Hz, out 30.0 Hz")
    assert receive(sock) == {"STATUS": "streaming: in 200 Hz, out 30.0 Hz"}
    n.stopping()
    assert receive(sock) == {"STOPPING": "1"}
    assert n.notify(STATUS="x", ERRNO=5) is True
    assert receive(sock) == {"STATUS": "x", "ERRNO": "5"}
    assert n.sent == 4
    n.close()
    n.close()  # idempotent
    assert n.notify(STATUS="after close") is False


def test_abstract_socket(clean_env):
    name = f"gaitcast-test-{os.getpid()}-{time.monotonic_ns()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)  # what "@name" in NOTIFY_SOCKET means
    sock.settimeout(2.0)
    try:
        clean_env.setenv("NOTIFY_SOCKET", "@" + name)
        n = Notifier()
        n.ready("up")
        assert receive(sock) == {"READY": "1", "STATUS": "up"}
        # An explicit address takes the same form.
        Notifier(address="@" + name).stopping()
        assert receive(sock) == {"STOPPING": "1"}
    finally:
        sock.close()


@pytest.mark.parametrize(
    "usec, interval",
    [("5000000", 2.5), ("200000", 0.1), ("", None), ("0", None), ("abc", None), ("-5", None)],
)
def test_watchdog_interval_is_half_of_watchdog_usec(clean_env, usec, interval):
    clean_env.setenv("WATCHDOG_USEC", usec)
    assert Notifier(address="").watchdog_interval == interval
    assert Notifier(address="", watchdog_interval=0.3).watchdog_interval == 0.3


def test_tick_pings_at_the_interval(notify_socket, clean_env):
    sock, path = notify_socket
    clean_env.setenv("NOTIFY_SOCKET", path)
    clean_env.setenv("WATCHDOG_USEC", "100000")  # pings every 50 ms
    n = Notifier()
    assert n.watchdog_interval == 0.05
    sock.setblocking(False)
    start = time.monotonic()
    pings = []
    while time.monotonic() - start < 0.5:
        n.tick()  # as from the 30 Hz loop, but far more often: only due pings go out
        try:
            pings.append((time.monotonic(), receive(sock)))
        except BlockingIOError:
            pass
        time.sleep(0.002)
    assert all(p == {"WATCHDOG": "1"} for _, p in pings)
    gaps = [b - a for (a, _), (b, _) in zip(pings, pings[1:])]
    assert 8 <= len(pings) <= 11, len(pings)  # 0.5 s / 0.05 s, the first one at once
    assert min(gaps) >= 0.045, gaps  # never more often than the interval (recv lags a little)


def test_tick_without_watchdog_sends_nothing(notify_socket, clean_env):
    sock, path = notify_socket
    n = Notifier(address=path)
    assert n.watchdog_interval is None
    for _ in range(5):
        n.tick()
    n.status("only this")
    assert receive(sock) == {"STATUS": "only this"}


def test_no_op_without_notify_socket(clean_env):
    clean_env.setenv("WATCHDOG_USEC", "200000")
    n = Notifier()
    assert not n.enabled and n._socket is None
    assert n.notify(READY=1) is False
    n.ready("x")
    n.tick()
    n.status("x")
    n.stopping()
    n.close()
    assert n.sent == 0


def test_a_vanished_socket_is_logged_once_and_never_raises(notify_socket, clean_env, caplog):
    sock, path = notify_socket
    n = Notifier(address=path)
    n.ready("up")
    assert receive(sock) == {"READY": "1", "STATUS": "up"}
    sock.close()
    os.unlink(path)  # systemd went away (or the address was wrong)
    with caplog.at_level(logging.WARNING, logger="gaitcast.daemon.sd_notify"):
        results = [n.notify(STATUS=f"{i}") for i in range(5)]
        n.tick()
        n.stopping()
    assert results == [False] * 5
    warnings = [r for r in caplog.records if r.name == "gaitcast.daemon.sd_notify"]
    assert len(warnings) == 1, [r.getMessage() for r in warnings]
    assert path in warnings[0].getMessage()
    n.close()


def test_a_socket_that_never_existed_is_logged_once(tmp_path, clean_env, caplog):
    n = Notifier(address=str(tmp_path / "absent"), watchdog_interval=0.0)
    with caplog.at_level(logging.WARNING, logger="gaitcast.daemon.sd_notify"):
        n.ready("up")
        for _ in range(3):
            n.tick()
    assert len([r for r in caplog.records if r.name == "gaitcast.daemon.sd_notify"]) == 1
