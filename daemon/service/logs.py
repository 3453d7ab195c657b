"""Logging set-up: journald's format under systemd, a human one on a terminal; rate limiting.

Under systemd, stderr goes to the journal, which stamps the time itself and reads the
priority from a ``<N>`` prefix on each line (sd-daemon(3)); elsewhere each line carries
its own time.  A device that fails every 100 ms must not fill the journal: the
RateLimitFilter keeps the first ``burst`` lines of each message per ``interval``.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TextIO

HUMAN_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"
JOURNAL_FORMAT = "%(name)s: %(message)s"
HANDLER_NAME = "trinav"  # marks the handler setup_logging owns, so a second call replaces it
LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}


def syslog_priority(levelno: int) -> int:
    """The syslog priority of a logging level: 2 critical, 3 error, 4 warning, 6 info, 7 debug."""
    if levelno >= logging.CRITICAL:
        return 2
    if levelno >= logging.ERROR:
        return 3
    if levelno >= logging.WARNING:
        return 4
    return 6 if levelno >= logging.INFO else 7


class JournalFormatter(logging.Formatter):
    """``<N>logger: message``; every line of a traceback gets the prefix, or journald would
    file the continuation lines at the default priority (info)."""

    def __init__(self) -> None:
        super().__init__(JOURNAL_FORMAT)

    def format(self, record: logging.LogRecord) -> str:
        prefix = f"<{syslog_priority(record.levelno)}>"
        return "\n".join(prefix + line for line in super().format(record).splitlines() or [""])


def journal_attached(stream: TextIO, environ: Mapping[str, str] | None = None) -> bool:
    """True if ``stream`` is the journal's socket: JOURNAL_STREAM names its device:inode.

    INVOCATION_ID alone is not proof: a terminal started by a systemd user service
    (gnome-terminal) passes it on to every shell, where ``<6>`` prefixes would be noise.
    """
    expected = (os.environ if environ is None else environ).get("JOURNAL_STREAM")
    if not expected:
        return False
    try:
        st = os.fstat(stream.fileno())
    except (OSError, ValueError):  # no file descriptor (e.g. io.StringIO), or closed
        return False
    return expected == f"{st.st_dev}:{st.st_ino}"


@dataclass(slots=True)
class _Window:
    start: float
    passed: int = 1
    suppressed: int = 0


class RateLimitFilter(logging.Filter):
    """At most ``burst`` records per (logger, message template) per ``interval`` seconds.

    The first record after a window with suppressed records carries the count, e.g.
    ``port lost (suppressed 95 similar messages in the last 10.0 s)``.
    """

    MAX_KEYS = 256  # beyond this, forget quiet windows that have expired

    def __init__(self, interval: float = 10.0, burst: int = 5, clock: Callable[[], float] = time.monotonic):
        super().__init__()
        if interval <= 0 or burst < 1:
            raise ValueError(f"rate limit needs interval > 0 and burst >= 1, not {interval}, {burst}")
        self.interval = interval
        self.burst = burst
        self._clock = clock
        self._windows: dict[tuple[str, str], _Window] = {}
        self._lock = threading.Lock()  # driver threads log too; Handler.handle filters unlocked

    def filter(self, record: logging.LogRecord) -> bool:
        key = (record.name, str(record.msg))
        with self._lock:
            now = self._clock()
            window = self._windows.get(key)
            if window is not None and now - window.start < self.interval:
                if window.passed < self.burst:
                    window.passed += 1
                    return True
                window.suppressed += 1
                return False
            self._windows[key] = _Window(now)
            if len(self._windows) > self.MAX_KEYS:
                self._forget_quiet(now)
        if window is not None and window.suppressed:
            elapsed = now - window.start
            record.msg = (
                f"{record.getMessage()} (suppressed {window.suppressed} similar messages"
                f" in the last {elapsed:.1f} s)"
            )
            record.args = None
        return True

    def _forget_quiet(self, now: float) -> None:
        for key, window in list(self._windows.items()):
            if now - window.start >= self.interval and not window.suppressed:
                del self._windows[key]


QUIET_LIBRARIES = ("nmea2000", "can")


def setup_logging(
    level: str = "info", force_journal: bool | None = None, *, stream: TextIO | None = None
) -> logging.Handler:
    """Send the root logger to ``stream`` (stderr) at ``level``; returns the handler.

    ``force_journal`` None detects the journal (journal_attached), True/False forces the
    format.  Calling it again (e.g. on reload) replaces the handler instead of adding one.
    """
    levelno = LEVELS.get(level.lower())
    if levelno is None:
        raise ValueError(f"log level {level!r} is not one of {', '.join(LEVELS)}")
    out = sys.stderr if stream is None else stream
    journal = journal_attached(out) if force_journal is None else force_journal
    handler = logging.StreamHandler(out)
    handler.set_name(HANDLER_NAME)
    handler.setFormatter(JournalFormatter() if journal else logging.Formatter(HUMAN_FORMAT))
    handler.addFilter(RateLimitFilter())
    root = logging.getLogger()
    for old in [h for h in root.handlers if h.get_name() == HANDLER_NAME]:
        root.removeHandler(old)
        old.close()
    root.addHandler(handler)
    root.setLevel(levelno)
    # libraries that narrate every (re)open at INFO: their warnings still come through
    for chatty in QUIET_LIBRARIES:
        logging.getLogger(chatty).setLevel(max(levelno, logging.WARNING))
    return handler
