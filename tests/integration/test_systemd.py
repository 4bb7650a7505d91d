"""The systemd integration of deploy/: the notify protocol of a real ``gaitcast run``
(READY, WATCHDOG, STATUS, STOPPING on a datagram socket the test binds, as systemd
does for a ``Type=notify`` unit), the template unit through ``systemd-analyze``,
the udev rule's syntax, and the example configs.

Not covered here: a real systemd as PID 1 starting the unit (the sandboxing, the
watchdog kill and restart). ``systemd-analyze`` parses and checks the unit file only.
"""

from __future__ import annotations

import os
import re
import select
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from gaitcast.daemon.cmd_run import build_parser
from gaitcast.daemon.config import load_config

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
UNIT = DEPLOY / "gaitcast@.service"
RULE = DEPLOY / "99-gaitcast-3space.rules"

STATUS_RE = re.compile(r"^(\w+): in (\d+) Hz, out ([\d.]+) Hz, latency p99 ([\d.]+) ms")


# --- (a) the notify protocol of a real daemon ---


class NotifyListener:
    """An AF_UNIX datagram socket where systemd would listen; ``messages`` are
    (monotonic receive time, {key: value}) in arrival order."""

    def __init__(self) -> None:
        # A short path: AF_UNIX paths are limited to 107 bytes.
        self.folder = tempfile.mkdtemp(prefix="gc-notify-")
        self.path = os.path.join(self.folder, "notify")
        self.socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.socket.bind(self.path)
        self.messages: list[tuple[float, dict[str, str]]] = []

    def drain(self) -> None:
        while select.select([self.socket], [], [], 0)[0]:
            data = self.socket.recv(65536).decode()
            self.messages.append((time.monotonic(), dict(line.split("=", 1) for line in data.split("\n") if line)))

    def close(self) -> None:
        self.socket.close()
        os.unlink(self.path)
        os.rmdir(self.folder)


def wait_for(condition, deadline: float, what: str, *, streams=(), on_wake=lambda: None, timeout: float = 0.05):
    """Call ``on_wake`` whenever the sockets or pipes in ``streams`` are readable
    (at most ``timeout`` s apart) until ``condition()`` or the deadline."""
    while not condition():
        left = deadline - time.monotonic()
        if left <= 0:
            raise AssertionError(f"timed out waiting for {what}")
        select.select(list(streams), [], [], min(timeout, left))
        on_wake()
    return condition()


def test_notify_protocol_of_a_real_daemon(emulator, tmp_path):
    emu = emulator()
    listener = NotifyListener()
    # The control channel off: its default port (5556) may be taken by another run.
    config = tmp_path / "test.toml"
    config.write_text('[control]\nbind = ""\n')
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID", "JOURNAL_STREAM")}
    env.update(NOTIFY_SOCKET=listener.path, WATCHDOG_USEC="200000")  # pings every 0.1 s
    stderr = open(tmp_path / "daemon.err", "w+")
    process = subprocess.Popen(
        [sys.executable, "-P", "-m", "gaitcast", "run", "--config", str(config), "--serial-url", emu.url, "--bind", "tcp://127.0.0.1:*"],
        stdout=subprocess.PIPE, stderr=stderr, text=True, env=env, cwd=tmp_path,
    )
    lines: list[str] = []

    def wake() -> None:
        listener.drain()
        while select.select([process.stdout], [], [], 0)[0]:
            line = process.stdout.readline()
            if not line:
                break
            lines.append(line.strip())

    def received(key: str) -> list[tuple[float, dict[str, str]]]:
        return [(t, m) for t, m in listener.messages if key in m]

    def log_tail() -> str:
        stderr.seek(0)
        return "".join(stderr.readlines()[-15:])

    try:
        streams = (listener.socket, process.stdout)
        # Start-up: model load, kernel warm-up (a cold numba cache compiles), bind.
        wait_for(lambda: received("READY") or process.poll() is not None, time.monotonic() + 150, "READY=1", streams=streams, on_wake=wake)
        assert process.poll() is None, f"the daemon exited {process.returncode}:\n{log_tail()}"
        t_ready, first = listener.messages[0]
        assert first["READY"] == "1", f"the first notification is not READY: {listener.messages[:3]}"
        # The "publishing" line was printed before READY was sent (after warm-up and
        # bind): it is in the pipe by now, even if READY was read first.
        wait_for(lambda: any(l.startswith("publishing ") for l in lines), time.monotonic() + 1.0, "the publishing line", streams=streams, on_wake=wake)
        endpoint = next(l for l in lines if l.startswith("publishing ")).split(" ", 1)[1]
        assert endpoint.startswith("tcp://127.0.0.1:")
        assert f"publishing gaitcast/ped01/ on {endpoint}" in first["STATUS"]

        # Running: a STATUS line with live rates once the sensor streams, and
        # watchdog pings all along.
        def streaming_status() -> bool:
            return any((m := STATUS_RE.match(s["STATUS"])) and m[1] == "streaming" and float(m[3]) > 0 for _, s in received("STATUS"))

        wait_for(streaming_status, time.monotonic() + 15, "a STATUS line with rates while streaming", streams=streams, on_wake=wake)
        settled = time.monotonic()
        wait_for(lambda: time.monotonic() >= settled + 2.5, settled + 3.0, "2.5 s of running", streams=streams, on_wake=wake)
        assert process.poll() is None, log_tail()

        statuses = [STATUS_RE.match(m["STATUS"]) for t, m in received("STATUS") if t > t_ready + 0.5]
        assert statuses and all(statuses), [m["STATUS"] for _, m in received("STATUS")]
        rates = [(int(m[2]), float(m[3])) for m in statuses if m[1] == "streaming"]
        assert len(rates) >= 2, statuses  # once a second
        in_hz, out_hz = rates[-1]
        assert 150 <= in_hz <= 250 and 24 <= out_hz <= 36, rates  # a 200 Hz sensor, 30 Hz poses

        pings = [t for t, m in received("WATCHDOG") if t > t_ready]
        assert all(m == {"WATCHDOG": "1"} for _, m in received("WATCHDOG"))
        gaps = [b - a for a, b in zip(pings, pings[1:])]
        assert len(pings) >= 20, pings
        # Half of WATCHDOG_USEC, sent on the first 30 Hz tick once due: 0.100-0.133 s
        # apart (in practice 4 ticks, 0.133 s: 3 ticks fall a hair short of 0.1 s).
        assert 0.095 <= statistics.median(gaps) <= 0.15, gaps
        # systemd would kill the service after 0.2 s without one; allow for a
        # machine shared with other jobs in all but a few.
        assert sum(g > 0.2 for g in gaps) <= 2 and max(gaps) < 0.5, gaps

        # SIGTERM: STOPPING=1, exit 0 within a second.
        process.send_signal(signal.SIGTERM)
        t_term = time.monotonic()
        wait_for(lambda: process.poll() is not None, t_term + 5, "the daemon to exit", streams=streams, on_wake=wake)
        elapsed = time.monotonic() - t_term
        listener.drain()
        assert process.returncode == 0, log_tail()
        assert elapsed < 1.0, elapsed
        stopping = received("STOPPING")
        assert len(stopping) == 1 and stopping[0][1] == {"STOPPING": "1"} and stopping[0][0] >= t_term, listener.messages[-3:]
        assert listener.messages[-1][1] == {"STOPPING": "1"}, "nothing after STOPPING"
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        process.stdout.close()
        stderr.close()
        listener.close()


# --- (b) the unit file ---


def unit_settings(text: str) -> dict[str, list[str]]:
    """``Key`` -> its values in order (keys may repeat); comments left out."""
    settings: dict[str, list[str]] = {}
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";", "[")):
            continue
        key, value = line.split("=", 1)
        settings.setdefault(key, []).append(value)
    return settings


def test_unit_settings():
    s = unit_settings(UNIT.read_text())
    one = {k: v[-1] for k, v in s.items()}
    assert one["Type"] == "notify" and one["NotifyAccess"] == "main"
    assert one["WatchdogSec"] == "5" and one["TimeoutStartSec"] == "180"
    assert one["Restart"] == "on-failure" and one["RestartPreventExitStatus"] == "78"
    assert one["Environment"] == "NUMBA_CACHE_DIR=/var/cache/gaitcast/numba" and one["CacheDirectory"] == "gaitcast"
    assert one["WorkingDirectory"] == "/var/lib/gaitcast" and one["StateDirectory"] == "gaitcast"
    assert one["SupplementaryGroups"] == "dialout" and one["DevicePolicy"] == "closed"
    assert s["DeviceAllow"] == ["char-ttyACM rw", "char-ttyUSB rw"]
    # numba maps JIT-compiled code executable; a private /dev hides the tty; a user
    # namespace unmaps the dialout group.
    assert one.get("MemoryDenyWriteExecute", "no") == "no"
    assert one.get("PrivateDevices", "no") == "no" and one.get("PrivateUsers", "no") == "no"
    # The command line is one the daemon accepts.
    exe, *args = one["ExecStart"].replace("%i", "ped07").split()
    assert exe == "/opt/gaitcast/venv/bin/gaitcastd"
    parsed = build_parser().parse_args(args)
    assert parsed.config == "/etc/gaitcast/ped07.toml" and parsed.subject == "ped07"


def systemd_analyze() -> str:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        pytest.skip(reason="systemd-analyze not installed (Debian: apt-get install systemd); the unit file is not verified")
    return exe


def instance_copy(folder: Path, text: str | None = None) -> Path:
    """The template as instance ``gaitcast@ped07.service`` in ``folder`` (a template
    itself cannot be verified), its ExecStart pointed at this environment's real
    ``gaitcastd``: verify checks that the program exists and is executable, and
    /opt/gaitcast/venv is where an operator installs it, not where the tests run."""
    daemon = Path(sys.executable).parent / "gaitcastd"
    if not daemon.exists():
        daemon = Path(shutil.which("gaitcastd") or sys.executable)
    text = UNIT.read_text() if text is None else text
    assert "/opt/gaitcast/venv/bin/gaitcastd" in text
    path = folder / "gaitcast@ped07.service"
    path.write_text(text.replace("/opt/gaitcast/venv/bin/gaitcastd", str(daemon)))
    return path


def verify(exe: str, unit: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [exe, "verify", "--man=no", "--recursive-errors=no", str(unit)], capture_output=True, text=True, timeout=60, cwd=unit.parent,
    )


def test_systemd_analyze_verify(tmp_path):
    exe = systemd_analyze()
    result = verify(exe, instance_copy(tmp_path))
    # verify exits 0 on unknown keys and bad values too, it only warns: any line
    # about the unit is a failure.
    about_unit = [l for l in (result.stdout + result.stderr).splitlines() if "gaitcast@" in l]
    assert result.returncode == 0 and not about_unit, result.stdout + result.stderr


def test_systemd_analyze_verify_catches_mistakes(tmp_path):
    """The check above can fail: a typo and a bad value in a copy are reported."""
    exe = systemd_analyze()
    broken = UNIT.read_text().replace("WatchdogSec=5", "WatchdogSecs=5").replace("DevicePolicy=closed", "DevicePolicy=shut")
    result = verify(exe, instance_copy(tmp_path, broken))
    output = result.stdout + result.stderr
    assert "WatchdogSecs" in output and "shut" in output, output


def test_systemd_analyze_security(tmp_path):
    exe = systemd_analyze()
    unit = instance_copy(tmp_path)
    result = subprocess.run([exe, "security", "--offline=yes", str(unit)], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    match = re.search(r"Overall exposure level for \S+: ([\d.]+)", result.stdout)
    if match is None:
        pytest.skip(reason=f"systemd-analyze security --offline unsupported here: {result.stderr.strip()[:200]}")
    assert float(match[1]) <= 2.5, result.stdout  # 1.8 with systemd 252


# --- the udev rule ---

UDEV_KEY = re.compile(r'\s*([A-Z_]+)(\{[^}]*\})?\s*(==|!=|\+=|-=|:=|=)\s*"([^"]*)"\s*(,|$)')
UDEV_KEYS = {"ACTION", "SUBSYSTEM", "SUBSYSTEMS", "ATTRS", "ENV", "GROUP", "MODE", "SYMLINK", "GOTO", "LABEL", "KERNEL", "TAG"}


def test_udev_rule_syntax():
    """A syntax check where udevadm cannot do one (``udevadm verify`` came with
    systemd 254; Debian 12 has 252): each line is KEY[{attr}] OP "value" pairs,
    matches use ==/!=, every GOTO has its LABEL."""
    gotos, labels = set(), set()
    for n, line in enumerate(RULE.read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        pos = 0
        while pos < len(line):
            m = UDEV_KEY.match(line, pos)
            assert m, f"{RULE.name}:{n}: cannot parse at {line[pos:]!r}"
            key, op, value = m[1], m[3], m[4]
            assert key in UDEV_KEYS, f"{RULE.name}:{n}: unexpected key {key}"
            if key in ("ACTION", "SUBSYSTEM", "SUBSYSTEMS", "ATTRS", "KERNEL"):
                assert op in ("==", "!="), f"{RULE.name}:{n}: {key} is a match"
            if key == "GOTO":
                gotos.add(value)
            if key == "LABEL":
                labels.add(value)
            pos = m.end()
    assert gotos <= labels, gotos - labels
    text = RULE.read_text()
    assert 'ATTRS{idVendor}=="2476"' in text and 'SYMLINK+="gaitcast/$attr{serial}"' in text
    assert 'ENV{ID_MM_DEVICE_IGNORE}="1"' in text and 'GROUP="dialout"' in text and 'MODE="0660"' in text


def test_udevadm_verify():
    udevadm = shutil.which("udevadm")
    if udevadm is None:
        pytest.skip(reason="udevadm not installed (Debian: udev): the rule is checked only by the syntax test")
    probe = subprocess.run([udevadm, "verify", "--help"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(reason="udevadm has no verify command (systemd < 254)")
    result = subprocess.run([udevadm, "verify", "--no-summary", str(RULE)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and not result.stderr.strip(), result.stdout + result.stderr


# --- (c) the example configs ---


def test_example_configs_load():
    assert load_config(DEPLOY / "gaitcast.example.toml") == load_config()
    c = load_config(DEPLOY / "ped07.toml")
    assert c.subject == "ped07"
    assert c.sensor.url.startswith("/dev/gaitcast/")  # the udev rule's stable name
    assert c.publish.bind == ["tcp://0.0.0.0:5555"]
    # Relative: lands in the unit's WorkingDirectory, /var/lib/gaitcast/recordings.
    assert c.record.directory == "recordings"
    assert c.control.bind.startswith("tcp://127.0.0.1:") and c.curve.server_secret_key == ""


@pytest.mark.parametrize("name", ["gaitcast.example.toml", "ped07.toml"])
def test_check_config_accepts_them(name):
    result = subprocess.run(
        [sys.executable, "-P", "-m", "gaitcast", "run", "--config", str(DEPLOY / name), "--check-config"],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert 'subject = "' in result.stdout
