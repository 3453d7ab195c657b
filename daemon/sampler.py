"""The scheduler: ticks every ``interval`` seconds on UTC multiples of it, and the sample of
each INS *at the tick time*.

For each INS and each of position and heading: interpolate between the INS's last reading at
or before the tick and its first after it (waiting for the latter at most ``max_age``);
else take the latest reading not older than ``max_age``; else the INS is missing at this
tick.  A tick is resolved when every INS has either a reading after it or no hope of one
(nothing within ``max_age`` before it, or the clock is past tick + ``max_age``).

The clock is passed in (``due(now)``): the data's own time in ``analyze``, the data-anchored
wall clock in ``run`` (daemon/clock.py).  Nothing here reads the system time.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from trinav.config import SamplingConfig
from trinav.estimator import wrap180
from trinav.records import InsFix, Reading, Sample

MAX_TRACK = 10_000  # readings kept per INS and kind, whatever the input rate
CATCH_UP_TICKS = 10  # a clock this many intervals (and ≥ 60 s) ahead skips the ticks between


@dataclass(slots=True)
class _Track:
    """Readings of one INS of one kind (position or heading), in time order."""

    times: deque[float]
    values: deque[tuple[float, ...]]

    def add(self, t: float, value: tuple[float, ...]) -> None:
        if self.times and t <= self.times[-1]:
            if t == self.times[-1]:
                self.values[-1] = value  # a second sentence of the same epoch
            return  # older than what we have: the parser counts real backward jumps
        self.times.append(t)
        self.values.append(value)
        if len(self.times) > MAX_TRACK:
            self.times.popleft()
            self.values.popleft()

    def prune(self, tick: float) -> None:
        """Keep the last reading at or before ``tick`` and everything after it."""
        times, values = self.times, self.values
        while len(times) >= 2 and times[1] <= tick:
            times.popleft()
            values.popleft()

    def resolved(self, tick: float, now: float, max_age: float) -> bool:
        times = self.times
        if not times or times[-1] > tick or now >= tick + max_age:
            return True
        return times[-1] < tick - max_age  # nothing recent before the tick: missing anyway

    def at(self, tick: float, max_age: float, angular: tuple[bool, ...]) -> tuple[float, ...] | None:
        times, values = self.times, self.values
        before = after = None
        for i, t in enumerate(times):  # short: pruned to the tick's neighbourhood
            if t <= tick:
                before = i
            else:
                after = i
                break
        if before is None or tick - times[before] > max_age:
            return None
        t0, v0 = times[before], values[before]
        if t0 == tick or after is None or times[after] - tick > max_age:
            return v0
        t1, v1 = times[after], values[after]
        w = (tick - t0) / (t1 - t0)
        out = []
        for a, b, wraps in zip(v0, v1, angular, strict=True):
            out.append(a + w * (wrap180(b - a) if wraps else b - a))
        return tuple(out)


def _normalise_lon(lon: float) -> float:
    return wrap180(lon)


def _normalise_heading(h: float) -> float:
    h = math.fmod(h, 360.0)
    return h + 360.0 if h < 0 else h


class Sampler:
    """Collects readings and turns them into one Sample per tick."""

    def __init__(self, n_ins: int, sampling: SamplingConfig) -> None:
        self.n_ins = n_ins
        self.interval = sampling.interval
        self.max_age = sampling.max_age
        self.positions = [_Track(deque(), deque()) for _ in range(n_ins)]
        self.headings = [_Track(deque(), deque()) for _ in range(n_ins)]
        self.next_tick: float | None = None
        self.skipped_ticks = 0

    def first_tick_after(self, t: float) -> float:
        """The first UTC multiple of ``interval`` strictly after t."""
        return (math.floor(t / self.interval + 1e-9) + 1) * self.interval

    def start(self, now: float) -> None:
        """Schedule the first tick (the daemon calls this once its inputs are open)."""
        if self.next_tick is None:
            self.next_tick = self.first_tick_after(now)

    def add(self, reading: Reading) -> None:
        tick = self.next_tick
        if reading.lat is not None and reading.lon is not None:
            track = self.positions[reading.ins]
            track.add(reading.time, (reading.lat, reading.lon))
            if tick is not None:
                track.prune(tick)  # memory stays bounded between hourly ticks
        if reading.heading is not None:
            track = self.headings[reading.ins]
            track.add(reading.time, (reading.heading,))
            if tick is not None:
                track.prune(tick)

    def due(self, now: float) -> list[Sample]:
        """All ticks that ``now`` resolves, oldest first."""
        if self.next_tick is None:
            self.start(now)
        assert self.next_tick is not None
        lag = now - self.max_age - self.next_tick
        if lag > max(CATCH_UP_TICKS * self.interval, 60.0):
            # the clock jumped ahead (a gap in a log, a stepped clock): no flood of empty ticks
            target = math.floor((now - self.max_age) / self.interval + 1e-9) * self.interval
            self.skipped_ticks += int(round((target - self.next_tick) / self.interval))
            self.next_tick = target
        samples: list[Sample] = []
        while self._resolved(self.next_tick, now):
            samples.append(self._sample(self.next_tick))
            self.next_tick += self.interval
        return samples

    def reset_schedule(self, now: float) -> None:
        """The clock stepped backwards: start the schedule again from ``now``."""
        self.next_tick = self.first_tick_after(now)

    def _resolved(self, tick: float, now: float) -> bool:
        if now < tick:
            return False
        m = self.max_age
        return all(tr.resolved(tick, now, m) for tr in self.positions) and all(
            tr.resolved(tick, now, m) for tr in self.headings
        )

    def _sample(self, tick: float) -> Sample:
        fixes = []
        for pos, hdg in zip(self.positions, self.headings, strict=True):
            p = pos.at(tick, self.max_age, (False, True))
            h = hdg.at(tick, self.max_age, (True,))
            pos.prune(tick)
            hdg.prune(tick)
            fixes.append(
                InsFix(
                    lat=p[0] if p else None,
                    lon=_normalise_lon(p[1]) if p else None,
                    heading=_normalise_heading(h[0]) if h else None,
                )
            )
        return Sample(tick=tick, fixes=tuple(fixes))
