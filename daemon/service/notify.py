"""sd_notify(3) without libsystemd: one datagram per message to ``$NOTIFY_SOCKET``.

Outside systemd (no ``NOTIFY_SOCKET``) every method is a no-op, so the daemon calls them
unconditionally.  A failed send is logged at DEBUG and never raised: losing a status line
must not stop the navigation data.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Mapping
from types import TracebackType

log = logging.getLogger(__name__)

STATUS_MAX = 200  # characters; `systemctl status` shows one line


def _status_line(text: str) -> str:
    """One printable line: newlines and other control characters become spaces."""
    line = "".join(" " if not ch.isprintable() else ch for ch in text).strip()
    return line if len(line) <= STATUS_MAX else line[: STATUS_MAX - 1] + "…"


class Notifier:
    """The daemon's side of the notify protocol; ``Notifier.from_env()`` under systemd."""

    def __init__(self, address: str | None, watchdog_usec: int | None = None) -> None:
        """``address`` as in ``NOTIFY_SOCKET`` ('@name' is abstract), None disables sending."""
        self._address: str | None = None
        if address:
            # Abstract namespace: systemd writes '@', the kernel wants a leading NUL.
            self._address = "\0" + address[1:] if address.startswith("@") else address
        self._watchdog_usec = watchdog_usec
        self._sock: socket.socket | None = None

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> Notifier:
        """Read NOTIFY_SOCKET, WATCHDOG_USEC and WATCHDOG_PID (os.environ by default)."""
        env = os.environ if environ is None else environ
        return cls(env.get("NOTIFY_SOCKET"), _watchdog_usec(env))

    @property
    def enabled(self) -> bool:
        return self._address is not None

    def ready(self) -> bool:
        return self.notify("READY=1")

    def status(self, text: str) -> bool:
        return self.notify("STATUS=" + _status_line(text))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def reloading(self) -> bool:
        """Start of a reload; send ``ready()`` when the new config is in force."""
        # systemd >= 253 matches the reload to its own clock by this timestamp.
        usec = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
        return self.notify(f"RELOADING=1\nMONOTONIC_USEC={usec}")

    def watchdog_interval(self) -> float | None:
        """Seconds between ``watchdog()`` pings (half of WatchdogSec), None if not asked for."""
        return None if self._watchdog_usec is None else self._watchdog_usec / 2e6

    def notify(self, message: str) -> bool:
        """Send ``message`` (newline-separated KEY=VALUE); True if the datagram went out."""
        if self._address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                # wait at most 0.1 s for room: a full queue (the unix default is 10 datagrams)
                # must not stall the loop, nor silently lose READY=1 or RELOADING=1 at once
                self._sock.settimeout(0.1)
            self._sock.sendto(message.encode(), self._address)
        except OSError as err:
            log.debug("sd_notify %r to %r failed: %s", message, self._address, err)
            return False
        return True

    def close(self) -> None:
        """Close the socket; safe to call twice, and later sends reopen it."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> Notifier:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _watchdog_usec(env: Mapping[str, str]) -> int | None:
    """WATCHDOG_USEC if it is meant for this process (sd_watchdog_enabled(3)), else None."""
    try:
        usec = int(env.get("WATCHDOG_USEC", ""))
        pid = env.get("WATCHDOG_PID")
        if pid is not None and int(pid) != os.getpid():
            return None  # inherited from the service's main process: not ours to ping
    except ValueError:
        return None
    return usec if usec > 0 else None
