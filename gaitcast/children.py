"""``gaitcast`` sub-commands as child processes (the demo's emulator, daemon and
viewer; the tests' too)."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import tempfile
import time

from gaitcast.errors import ChildError


def python_command(*args: str) -> list[str]:
    """The command line of a Python child of this interpreter running ``args``
    (``-c CODE``, ``-m MODULE``, ...). ``-P``: never import from the current
    directory, which Python otherwise puts first on the child's path: run from a
    checkout of gaitcast, its ``gaitcast/`` folder would shadow the installed
    package (and its sub-packages, which live in other folders of the checkout)."""
    return [sys.executable, "-P", *args]


class Child:
    """``gaitcast <name> <args>`` in a subprocess, ready once it has printed its first
    stdout line (the emulator's device, the daemon's endpoint, the viewer's URL).
    Its stderr goes to a file, so a chatty child never blocks on a full pipe.

    Parameters
    ----------
    name : str
        Sub-command.
    args : list of str
    timeout : float
        Seconds to wait for the first line (a cold numba cache compiles first).
    env : dict, optional
        Extra environment variables.

    Raises
    ------
    ChildError
        It exited or stayed silent (:meth:`failure`).
    """

    def __init__(self, name: str, args: list[str], timeout: float = 120.0, env: dict[str, str] | None = None) -> None:
        self.name = name
        self._log = tempfile.TemporaryFile(mode="w+")
        self.process = subprocess.Popen(
            python_command("-m", "gaitcast", name, *args), stdout=subprocess.PIPE, stderr=self._log, text=True,
            env=None if env is None else {**os.environ, **env},
        )
        self.stderr = ""
        self.line = ""
        try:
            deadline = time.monotonic() + timeout
            while not self.line and self.process.poll() is None and time.monotonic() < deadline:
                if select.select([self.process.stdout], [], [], 0.2)[0]:
                    self.line = self.process.stdout.readline().strip()
        except BaseException:  # Ctrl-C while it starts: do not leave it running
            self.stop()
            raise
        if not self.line:
            error = self.failure("did not start")  # before stop(): its SIGTERM is not the child's exit code
            self.stop()
            raise error

    def failure(self, what: str) -> ChildError:
        """The error to raise for this child having ``what`` (exited, did not
        start): its own one-line error and exit code when it ended on one, else the
        end of its stderr (exit 1)."""
        code = self.process.poll()
        tail = self.tail()
        lines = tail.strip().splitlines()
        own = f"gaitcast {self.name}: error: "
        if code is not None and code > 1 and lines and lines[-1].startswith(own):
            return ChildError(f"gaitcast {self.name}: {lines[-1][len(own):]}", code)
        status = f" ({code})" if code is not None else ""
        return ChildError(f"gaitcast {self.name} {what}{status}:\n{tail}", code or 1)

    @property
    def address(self) -> str:
        """The address its first line announces (``publishing tcp://...``,
        ``broker tcp://...``, ``viewer http://...``; the emulator prints only its device)."""
        return self.line.rsplit(" ", 1)[-1]

    def next_address(self, label: str) -> str:
        """The address of its next stdout line if that line is ``<label> <address>``
        (the daemon's ``control tcp://...``), else ""."""
        words = self.process.stdout.readline().split()
        return words[1] if len(words) == 2 and words[0] == label else ""

    def tail(self, lines: int = 15) -> str:
        """The last lines of its stderr so far."""
        if self._log.closed:
            return "".join(self.stderr.splitlines(keepends=True)[-lines:])
        self._log.seek(0)
        return "".join(self._log.readlines()[-lines:])

    def stop(self, timeout: float = 10.0) -> int:
        """SIGTERM, wait (kill after ``timeout`` s); returns the exit code and keeps
        the whole stderr in ``stderr``."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if not self._log.closed:
            self._log.seek(0)
            self.stderr = self._log.read()
            self._log.close()
        self.process.stdout.close()
        return self.process.returncode
