"""A progress bar on stderr for commands that take a while (report, replay, analyze).

Drawn only when the stream is a terminal and the command has run for ``delay`` seconds
(a couple of seconds: a quick command prints nothing extra); never when stderr is a pipe or a
file, so logs and test captures stay clean.  Redraws are throttled, so ``update`` is cheap
enough to call for every reading.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from types import TracebackType
from typing import TextIO

DELAY = 2.0  # s before the bar appears
REDRAW = 0.2  # s between redraws
WIDTH = 30  # characters of the bar itself


def _fmt_seconds(s: float) -> str:
    s = int(max(s, 0))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


class Progress:
    """``with Progress(total, "report") as bar: bar.update(done)``.

    ``total`` and ``done`` are in any unit (lines, bytes, seconds of data); ``total`` None
    draws a counter without a bar.  ``enabled`` None means: when ``stream`` is a terminal."""

    def __init__(
        self,
        total: float | None,
        label: str,
        *,
        unit: str = "",
        stream: TextIO | None = None,
        delay: float = DELAY,
        enabled: bool | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled
        self.total = total
        self.label = label
        self.unit = unit
        self.delay = delay
        self._clock = clock
        self._start = clock()
        self._next_draw = self._start + delay
        self._drawn = False
        self.done = 0.0

    def update(self, done: float) -> None:
        self.done = done
        if not self.enabled:
            return
        now = self._clock()
        if now < self._next_draw:
            return
        self._next_draw = now + REDRAW
        self._draw(now)

    def advance(self, amount: float = 1.0) -> None:
        self.update(self.done + amount)

    def line(self, now: float) -> str:
        """The text of the bar (without the carriage return)."""
        elapsed = now - self._start
        done = self.done
        if self.total:
            frac = min(max(done / self.total, 0.0), 1.0)
            filled = int(frac * WIDTH)
            bar = "#" * filled + "-" * (WIDTH - filled)
            eta = elapsed * (1.0 - frac) / frac if frac > 0 else 0.0
            return f"{self.label} [{bar}] {frac * 100:5.1f}% {_fmt_seconds(elapsed)} eta {_fmt_seconds(eta)}"
        return f"{self.label} {done:,.0f}{self.unit} {_fmt_seconds(elapsed)}"

    def _draw(self, now: float) -> None:
        try:
            self.stream.write("\r" + self.line(now) + "\x1b[K")
            self.stream.flush()
            self._drawn = True
        except (OSError, ValueError):  # a closed terminal is no reason to fail the command
            self.enabled = False

    def close(self) -> None:
        """Erase the bar (safe to call twice)."""
        if self._drawn:
            try:
                self.stream.write("\r\x1b[K")
                self.stream.flush()
            except (OSError, ValueError):
                pass
            self._drawn = False
        self.enabled = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def count_lines(paths: list[str]) -> int:
    """Lines in the logs (fast: counts b'\\n' in 1 MiB blocks), the ``total`` of a bar that
    advances by line."""
    total = 0
    for path in paths:
        with open(path, "rb") as fh:
            while block := fh.read(1 << 20):
                total += block.count(b"\n")
    return total
