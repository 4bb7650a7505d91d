"""The systemd notify protocol, client side (stdlib only; small enough that a
dependency would cost more than it saves).

Under a ``Type=notify`` unit systemd sets ``NOTIFY_SOCKET`` (a path, or an abstract
socket name starting with ``@``) and reads datagrams of ``KEY=value`` lines from it:
``READY=1`` once the service is up, ``WATCHDOG=1`` at least every ``WatchdogSec``
(the daemon pings from its 30 Hz tick, so a stuck pipeline stops pinging and
systemd restarts it), ``STATUS=...`` for ``systemctl status``, ``STOPPING=1`` at
shutdown. Without ``NOTIFY_SOCKET`` every call does nothing.
"""

from __future__ import annotations

import logging
import os
import socket
import time

log = logging.getLogger(__name__)


class Notifier:
    """Send notifications to systemd (a no-op outside a notify unit).

    Parameters
    ----------
    address : str, optional
        The socket (default: ``$NOTIFY_SOCKET``).
    watchdog_interval : float, optional
        Seconds between ``WATCHDOG=1`` pings (default: half of ``$WATCHDOG_USEC``,
        as sd_notify(3) advises; none if unset).
    """

    def __init__(self, address: str | None = None, watchdog_interval: float | None = None) -> None:
        address = address if address is not None else os.environ.get("NOTIFY_SOCKET", "")
        self.enabled = bool(address)
        self._address = "\0" + address[1:] if address.startswith("@") else address
        self._socket: socket.socket | None = None
        if watchdog_interval is None:
            usec = os.environ.get("WATCHDOG_USEC", "")
            watchdog_interval = int(usec) / 2e6 if usec.isdigit() and int(usec) > 0 else None
        self.watchdog_interval = watchdog_interval
        self._last_ping = 0.0
        self.sent = 0
        if self.enabled:
            self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)

    def notify(self, **fields: str | int) -> bool:
        """Send ``KEY=value`` lines (``notify(READY=1, STATUS="up")``); False if
        not under systemd or the send failed (logged once, never raised)."""
        if self._socket is None:
            return False
        data = "\n".join(f"{k}={v}" for k, v in fields.items()).encode()
        try:
            self._socket.sendto(data, self._address)
        except OSError as e:
            if self.sent >= 0:
                log.warning("sd_notify to %s failed: %s", self._address, e)
            self.sent = -1  # warn once
            return False
        if self.sent >= 0:
            self.sent += 1
        return True

    def ready(self, status: str) -> None:
        self.notify(READY=1, STATUS=status)

    def tick(self) -> None:
        """Called every loop tick: pings the watchdog when one is due."""
        if self.watchdog_interval is None:
            return
        now = time.monotonic()
        if now - self._last_ping >= self.watchdog_interval:
            self._last_ping = now
            self.notify(WATCHDOG=1)

    def status(self, text: str) -> None:
        self.notify(STATUS=text)

    def stopping(self) -> None:
        self.notify(STOPPING=1)

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None
