"""The one clock of a pipeline, in UTC seconds: the data's own time.

``DataClock`` (analyze, replays): the newest reading time seen; time stands still between
readings.  ``LiveClock`` (run): anchored on the readings' own times and advanced by the
monotonic clock between them, so ticks follow the INS's UTC (a replayed old log ticks in its
own time), a stepped system clock changes nothing, and with no input at all it falls back
to the system's UTC.

Each INS anchors its own clock (its last reading's time, carried on by the monotonic clock
since it was read).  The live clock is the slowest of those that agree with the median INS
(within ``STEP``): the sampler gives up on a reading when the clock is past tick + max_age,
and an INS whose reader runs late (its own thread, a loaded machine) must not be given up
on because the others have read further; an INS whose clock is far off does not hold the
clock back.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np

from trinav.core.records import Reading

STEP = 5.0  # s: a data time this far behind the clock is a step back, not jitter
STALE = 30.0  # s: an INS not heard from for this long no longer anchors the clock


class DataClock:
    def __init__(self) -> None:
        self.latest: float | None = None

    def observe(self, reading: Reading) -> None:
        self.observe_until(reading.time)

    def observe_until(self, t: float) -> None:
        """A reading of time t has been seen."""
        if self.latest is None or t > self.latest:
            self.latest = float(t)

    def running(self, times: np.ndarray) -> np.ndarray:
        """What ``now`` would be after each of these readings (not observed yet)."""
        now = np.maximum.accumulate(times)
        return now if self.latest is None else np.maximum(now, self.latest)

    def now(self) -> float:
        return self.latest if self.latest is not None else 0.0

    def stepped_back(self) -> bool:
        return False


class LiveClock:
    def __init__(
        self,
        monotonic: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self._monotonic = monotonic
        self._wall = wall
        self._offsets: dict[int, tuple[float, float]] = {}  # ins → (utc − monotonic, received)
        self._last: float | None = None
        self._stepped = False

    def observe(self, reading: Reading) -> None:
        self._offsets[reading.ins] = (reading.time - reading.received, reading.received)

    def now(self) -> float:
        mono = self._monotonic()
        fresh = [off for off, received in self._offsets.values() if mono - received < STALE]
        if fresh:
            # the median INS says what time it is: one INS with a wrong clock does not move it;
            # the slowest INS that agrees with it says how far every INS has got
            median = statistics.median(fresh)
            now = mono + min(off for off in fresh if off >= median - STEP)
        else:
            now = self._wall()
        if self._last is not None and now < self._last:
            if now < self._last - STEP:
                self._stepped = True  # a real step back: the sampler restarts its schedule
            else:
                now = self._last  # jitter of the anchors: time never runs backwards
        self._last = now
        return now

    def stepped_back(self) -> bool:
        stepped, self._stepped = self._stepped, False
        return stepped
