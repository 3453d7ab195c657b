"""The scheduler: ticks every ``interval`` seconds on UTC multiples of it, and the sample of
each INS *at the tick time*.

Readings come in column blocks (``add_block``: a log's chunk in ``analyze``, what arrived
since the last loop in ``run``; ``add`` is a block of one), each block taken as its readings
one after the other; ``resolution_bound`` tells ``analyze`` how far it can add before a tick
could be due, so that a day at hourly ticks is a few dozen blocks, not 777,600 calls.

For each INS and each of position and heading: interpolate between the INS's last reading at
or before the tick and its first after it (waiting for the latter at most ``max_age``);
else take the latest reading not older than ``max_age``; else the INS is missing at this
tick.  Speed and course over ground are not interpolated and hold no tick back: a tick
takes each INS's latest SOG/COG at or before it, not older than ``max_age`` (which has
always arrived when the positions after the tick that resolve it have).  A tick is
resolved when every INS has a reading after it or the clock is past tick + ``max_age``.
An INS with nothing recent before the tick is waited for too: live, its reading of the
tick may still be on its way (each INS has its own line and thread), and only the clock
says when it is too late.

The clock is passed in (``due(now)``): the data's own time in ``analyze``, the data-anchored
wall clock in ``run`` (daemon/core/clock.py).  Nothing here reads the system time.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from trinav.config import SamplingConfig
from trinav.core.geometry import heading360, wrap180
from trinav.core.records import InsFix, Reading, ReadingBlock, Sample

MAX_TRACK = 10_000  # readings kept per INS and kind, whatever the input rate
KINDS = 3  # tracks per INS: position, heading, motion (SOG/COG)
CATCH_UP_TICKS = 10  # a clock this many intervals (and ≥ 60 s) ahead skips the ticks between


@dataclass(slots=True)
class _Track:
    """Readings of one INS of one kind (position, heading or motion), in time order."""

    times: deque[float]
    values: deque[tuple[float, ...]]

    def add_block(self, times: np.ndarray, columns: tuple[np.ndarray, ...], tick: float | None) -> None:
        """Readings in arrival order (one value per row of ``columns``), as one at a time: a
        time older than the newest kept is dropped (the parser counts real backward jumps),
        the same time replaces the value (a second sentence of the same epoch); then only
        the last reading at or before ``tick`` and those after it are kept."""
        if not times.size:
            return
        newest = self.times[-1] if self.times else -math.inf
        before = np.maximum.accumulate(np.concatenate(([newest], times)))[:-1]  # newest kept before each
        used = np.flatnonzero(times >= before)
        if not used.size:
            return
        group = np.cumsum(times[used] > before[used])  # 0: the time of the newest already kept
        rows = used[np.append(group[1:] != group[:-1], True)]
        if group[0] == 0 and self.times:
            self.values[-1] = tuple(c[rows[0]].item() for c in columns)
            rows = rows[1:]
        kept = times[rows]
        at_or_before = int(np.searchsorted(kept, tick, side="right")) if tick is not None else 0
        self.extend_newer(
            kept.tolist(), list(zip(*(c[rows].tolist() for c in columns), strict=True)), at_or_before, tick
        )

    def extend_newer(
        self, times: list[float], values: list[tuple[float, ...]], at_or_before: int, tick: float | None
    ) -> None:
        """Append readings all newer than the track's newest and increasing, the first
        ``at_or_before`` of them at or before ``tick``."""
        if at_or_before:
            # what the track held is older than the newest reading at or before the tick: gone
            self.times.clear()
            self.values.clear()
            times, values = times[at_or_before - 1 :], values[at_or_before - 1 :]
        if len(times) > MAX_TRACK:
            self.times.clear()
            self.values.clear()
            times, values = times[-MAX_TRACK:], values[-MAX_TRACK:]
        self.times.extend(times)
        self.values.extend(values)
        while len(self.times) > MAX_TRACK:
            self.times.popleft()
            self.values.popleft()
        if tick is not None:
            self.prune(tick)

    def prune(self, tick: float) -> None:
        """Keep the last reading at or before ``tick`` and everything after it."""
        times, values = self.times, self.values
        while len(times) >= 2 and times[1] <= tick:
            times.popleft()
            values.popleft()

    def resolved(self, tick: float, now: float, max_age: float) -> bool:
        times = self.times
        return bool(times and times[-1] > tick) or now >= tick + max_age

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

    def latest(self, tick: float, max_age: float) -> tuple[float, ...] | None:
        """The last reading at or before ``tick``, not older than ``max_age``."""
        found = None
        for t, value in zip(self.times, self.values, strict=True):  # short: pruned to the tick
            if t > tick:
                break
            found = (t, value)
        if found is None or tick - found[0] > max_age:
            return None
        return found[1]


class Sampler:
    """Collects readings and turns them into one Sample per tick."""

    def __init__(self, n_ins: int, sampling: SamplingConfig) -> None:
        self.n_ins = n_ins
        self.interval = sampling.interval
        self.max_age = sampling.max_age
        self.positions = [_Track(deque(), deque()) for _ in range(n_ins)]
        self.headings = [_Track(deque(), deque()) for _ in range(n_ins)]
        self.motions = [_Track(deque(), deque()) for _ in range(n_ins)]  # (SOG, COG), NaN = none
        self.next_tick: float | None = None
        self.skipped_ticks = 0
        self._waiting: list[Reading] = []  # added one by one, not yet in the tracks

    def first_tick_after(self, t: float) -> float:
        """The first UTC multiple of ``interval`` strictly after t."""
        return (math.floor(t / self.interval + 1e-9) + 1) * self.interval

    def first_tick_at_or_after(self, t: float) -> float:
        """The first UTC multiple of ``interval`` at or after t."""
        return math.ceil(t / self.interval - 1e-9) * self.interval

    def start(self, now: float, *, at_first_reading: bool = False) -> None:
        """Schedule the first tick: strictly after ``now`` (the daemon, once its inputs are
        open: a reading at ``now`` is already past); recorded data start at their first
        reading (``at_first_reading``), which a tick exactly on it samples."""
        if self.next_tick is None:
            self.next_tick = (
                self.first_tick_at_or_after(now) if at_first_reading else self.first_tick_after(now)
            )

    def begin(self, t: float) -> None:
        """Recorded data start at their first reading, at ``t`` (``OfflineRun``)."""
        self.start(t, at_first_reading=True)

    def add(self, reading: Reading) -> None:
        """One reading: it waits with the others added since the tracks were last looked at,
        and they go in as one block (the same as one at a time: a block is its readings in
        order) when the tracks are next needed."""
        self._waiting.append(reading)

    def _take_waiting(self) -> None:
        if self._waiting:
            block, self._waiting = ReadingBlock.of(self._waiting), []
            self.add_block(block)

    def add_block(self, block: ReadingBlock) -> None:
        self._take_waiting()
        n = len(block)
        if not n:
            return
        tick = self.next_tick  # memory stays bounded between hourly ticks
        position = np.flatnonzero(~(np.isnan(block.lat) | np.isnan(block.lon)))
        heading = np.flatnonzero(~np.isnan(block.heading))
        motion = np.flatnonzero(~(np.isnan(block.sog) & np.isnan(block.cog)))
        # one track per INS and kind (3·ins: position, + 1: heading, + 2: motion), arrival order kept
        rows = np.concatenate((position, heading, motion))
        key = KINDS * block.ins[rows]
        key[position.size : position.size + heading.size] += 1
        key[position.size + heading.size :] += 2
        order = np.argsort(key, kind="stable")
        rows, key = rows[order], key[order]
        times = block.time[rows]
        # of consecutive readings of one time in a track, the last one's value is kept
        same = (times[1:] == times[:-1]) & (key[1:] == key[:-1])
        if same.any():
            last = np.flatnonzero(np.append(~same, True))
            rows, key, times = rows[last], key[last], times[last]
        bounds = np.searchsorted(key, np.arange(KINDS * self.n_ins + 1))
        # the common case, for every track at once: each track's readings increase.  Two shapes
        # of one rule: ``_Track.add_block`` is the whole rule, this its increasing case without
        # its dozen numpy calls per track, which a live block or a 1 s tick's block of a few
        # readings would pay nine times (tests/test_columnar.py holds the two equal)
        increasing = bool(np.all((times[1:] > times[:-1]) | (key[1:] != key[:-1])))
        if tick is not None:
            at_or_before = np.concatenate(([0], np.cumsum(times <= tick)))[bounds]
            counts = (at_or_before[1:] - at_or_before[:-1]).tolist()
        else:
            counts = [0] * (KINDS * self.n_ins)
        lat, lon, hdg = block.lat[rows], block.lon[rows], block.heading[rows]
        sog, cog = block.sog[rows], block.cog[rows]
        listed = times.tolist()
        kinds = (self.positions, self.headings, self.motions)
        for k, (a, b) in enumerate(zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True)):
            if a == b:
                continue
            ins, kind = divmod(k, KINDS)
            track = kinds[kind][ins]
            columns = ((lat[a:b], lon[a:b]), (hdg[a:b],), (sog[a:b], cog[a:b]))[kind]
            newest = track.times[-1] if track.times else -math.inf
            if not increasing or listed[a] < newest:
                track.add_block(times[a:b], columns, tick)
                continue
            count, skip = counts[k], 0
            if listed[a] == newest:  # a second sentence of the track's newest epoch
                track.values[-1] = tuple(c[0].item() for c in columns)
                skip, count = 1, max(count - 1, 0)
            skip += max(count - 1, 0)  # older than the last at or before the tick: pruned anyway
            if a + skip < b:
                values = list(zip(*(c[skip:].tolist() for c in columns), strict=True))
                track.extend_newer(listed[a + skip : b], values, min(count, 1), tick)
            elif tick is not None:
                track.prune(tick)

    def resolution_bound(self, block: ReadingBlock, now: np.ndarray, start: int) -> int:
        """The first row of ``block`` (from ``start``; ``now`` the clock after each row) at
        which ``due`` could give a sample, the rows before it added: before it, ``due`` would
        give nothing and change nothing.  ``len(block)`` when no row of it can."""
        self._take_waiting()
        tick = self.next_tick
        if tick is None:
            return start
        n = now.size
        first = start + int(np.searchsorted(now[start:], tick, side="left"))  # now >= tick
        if first >= n:
            return n
        m = self.max_age
        aged = first + int(np.searchsorted(now[first:], tick + m, side="left"))  # now >= tick + max_age
        bound = first
        window = slice(start, aged)
        for j, tracks in enumerate(zip(self.positions, self.headings, strict=True)):
            for kind, track in enumerate(tracks):
                if track.resolved(tick, -math.inf, m):
                    continue  # it holds no tick back
                # waiting for its first reading after the tick
                mine = (block.time[window] > tick) & (block.ins[window] == j)
                if kind == 0:
                    mine &= ~np.isnan(block.lat[window])
                else:
                    mine &= ~np.isnan(block.heading[window])
                hit = np.flatnonzero(mine)
                bound = max(bound, start + int(hit[0]) if hit.size else aged)
        return min(bound, aged)

    def due(self, now: float) -> list[Sample]:
        """All ticks that ``now`` resolves, oldest first."""
        if self.next_tick is None:
            self.start(now)
        assert self.next_tick is not None
        lag = now - self.max_age - self.next_tick
        if lag > max(CATCH_UP_TICKS * self.interval, 60.0):
            # the clock jumped ahead (a gap in a log, a stepped clock): no flood of empty ticks
            target = math.floor((now - self.max_age) / self.interval + 1e-9) * self.interval
            self.skipped_ticks += round((target - self.next_tick) / self.interval)
            self.next_tick = target
        samples: list[Sample] = []
        while self._resolved(self.next_tick, now):
            samples.append(self._sample(self.next_tick))
            self.next_tick += self.interval
        return samples

    def advance(self, now: float) -> list[Sample]:
        """``due``, by the name ``OfflineRun`` gives a schedule's results."""
        return self.due(now)

    def reset_schedule(self, now: float) -> None:
        """The clock stepped backwards: start the schedule again from ``now``."""
        self.next_tick = self.first_tick_after(now)

    def _resolved(self, tick: float, now: float) -> bool:
        if now < tick:
            return False
        self._take_waiting()
        m = self.max_age
        return all(tr.resolved(tick, now, m) for tr in self.positions) and all(
            tr.resolved(tick, now, m) for tr in self.headings
        )

    def _sample(self, tick: float) -> Sample:
        self._take_waiting()
        fixes = []
        for pos, hdg, motion in zip(self.positions, self.headings, self.motions, strict=True):
            p = pos.at(tick, self.max_age, (False, True))
            h = hdg.at(tick, self.max_age, (True,))
            v = motion.latest(tick, self.max_age)
            pos.prune(tick)
            hdg.prune(tick)
            motion.prune(tick)
            fixes.append(
                InsFix(
                    lat=p[0] if p else None,
                    lon=wrap180(p[1]) if p else None,
                    heading=heading360(h[0]) if h else None,
                    sog=None if v is None or math.isnan(v[0]) else v[0],
                    cog=None if v is None or math.isnan(v[1]) else v[1],
                )
            )
        return Sample(tick=tick, fixes=tuple(fixes))
