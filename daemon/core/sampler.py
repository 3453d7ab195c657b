"""The scheduler: ticks every ``interval`` seconds on UTC multiples of it, and the sample of
each INS *at the tick time*.

Readings come in column blocks (``add_block``: what arrived since the last loop in ``run``;
``add`` is a block of one), each block taken as its readings one after the other.  A block
is sorted into its tracks once and may be added up to a row at a time (``add_until``: a
log's chunk in ``analyze``); ``resolution_bound`` tells ``analyze`` how far it can add before
a tick could be due, so that a day at hourly ticks is a few dozen additions, not 777,600.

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
from bisect import bisect_left, bisect_right
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise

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


class _Staged:
    """One track's readings of the block being added (``Sampler.add_until``), those kept by
    the rule of a block taken one reading after the other: a time older than the track's
    newest is dropped (the parser counts real backward jumps), the same time replaces the
    value (a second sentence of the same epoch).  So the kept times never decrease, and a
    tick's neighbours are found by bisection."""

    __slots__ = ("columns", "next", "rows", "times")

    def __init__(self, rows: list[int], times: list[float], columns: tuple[np.ndarray, ...]) -> None:
        self.rows = rows  # the block's rows, increasing
        self.times = times
        self.columns = columns  # the block's value columns of this kind
        self.next = 0  # the first not yet in the track

    def add_until(self, track: _Track, stop: int, tick: float | None) -> None:
        """Into the track, the readings of rows before ``stop``; then only the last at or
        before ``tick`` and those after it are kept, at most MAX_TRACK."""
        begin = self.next
        end = bisect_right(self.rows, stop - 1, begin)
        if end == begin:
            return
        self.next = end
        times = self.times
        first = begin
        if tick is not None:
            after = bisect_right(times, tick, begin, end)
            if after > begin:
                # the last at or before the tick holds its time's last value; the track's
                # readings and these before it are older or of its time: pruned anyway
                first = after - 1
                track.times.clear()
                track.values.clear()
        kept_times, kept_values, columns, rows = track.times, track.values, self.columns, self.rows
        for i in range(first, end):
            t = times[i]
            value = tuple([c[rows[i]].item() for c in columns])
            if kept_times and t == kept_times[-1]:
                kept_values[-1] = value
            else:
                kept_times.append(t)
                kept_values.append(value)
        while len(kept_times) > MAX_TRACK:
            kept_times.popleft()
            kept_values.popleft()
        if tick is not None:
            track.prune(tick)

    def first_after(self, tick: float) -> int | None:
        """The row of the first reading not yet added whose time is after ``tick``."""
        k = bisect_right(self.times, tick, self.next)
        return self.rows[k] if k < len(self.rows) else None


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
        # the block being added: its readings per track (3·ins: position, + 1: heading, + 2: motion)
        self._block: ReadingBlock | None = None
        self._staged: list[tuple[_Staged, _Track]] = []  # the tracks it has readings of
        self._waited: list[tuple[_Track, _Staged | None]] = []  # position and heading tracks
        self._stop = 0  # the rows of the block before it are in the tracks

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
        """All readings of the block, in order."""
        self.add_until(block, len(block))

    def add_until(self, block: ReadingBlock, stop: int) -> None:
        """The block's readings of the rows before ``stop`` (those before the last call's
        ``stop`` of the same block are in already): ``analyze`` adds a log's chunk up to
        each row at which a tick may resolve, and the chunk is sorted into its tracks once."""
        if block is not self._block:
            self._take_waiting()
            self._finish_block()
            if not len(block):
                return
            self._stage(block)
        tick = self.next_tick  # memory stays bounded between hourly ticks
        for staged, track in self._staged:
            staged.add_until(track, stop, tick)
        self._stop = stop
        if stop >= len(block):
            self._block = None

    def _finish_block(self) -> None:
        """The rest of the block being added, before another one."""
        if self._block is not None:
            self.add_until(self._block, len(self._block))

    def _stage(self, block: ReadingBlock) -> None:
        """Sort the block's readings into their tracks, as taken one after the other
        (``_Staged``): a reading is kept when its time is at least the track's newest before
        it, so a track whose times never decrease keeps them all."""
        position = np.flatnonzero(~(np.isnan(block.lat) | np.isnan(block.lon)))
        heading = np.flatnonzero(~np.isnan(block.heading))
        motion = np.flatnonzero(~(np.isnan(block.sog) & np.isnan(block.cog)))
        rows = np.concatenate((position, heading, motion))
        key = KINDS * block.ins[rows]
        key[position.size : position.size + heading.size] += 1
        key[position.size + heading.size :] += 2
        order = np.argsort(key, kind="stable")  # arrival order kept within a track
        rows, key = rows[order], key[order]
        times = block.time[rows]
        n_tracks = KINDS * self.n_ins
        kinds = (self.positions, self.headings, self.motions)
        tracks = [kinds[k % KINDS][k // KINDS] for k in range(n_tracks)]
        newest = np.array([tr.times[-1] if tr.times else -math.inf for tr in tracks])
        bounds = np.searchsorted(key, np.arange(n_tracks + 1))
        firsts = bounds[:-1][bounds[:-1] < bounds[1:]]  # each non-empty track's first reading
        previous = np.empty_like(times)  # the time before each reading in its track
        previous[1:] = times[:-1]
        previous[firsts] = newest[key[firsts]]
        back = np.flatnonzero(times < previous)
        if back.size:  # a track stepping back: the running maximum of its times says what stays
            kept = np.ones(times.size, bool)
            for k in np.unique(key[back]).tolist():
                a, b = int(bounds[k]), int(bounds[k + 1])
                before = np.maximum.accumulate(np.concatenate(([newest[k]], times[a:b])))[:-1]
                kept[a:b] = times[a:b] >= before
            rows, key, times = rows[kept], key[kept], times[kept]
            bounds = np.searchsorted(key, np.arange(n_tracks + 1))
        bounds_l = bounds.tolist()
        rows_l, times_l = rows.tolist(), times.tolist()
        columns = ((block.lat, block.lon), (block.heading,), (block.sog, block.cog))
        staged = [
            _Staged(rows_l[a:b], times_l[a:b], columns[k % KINDS]) if a < b else None
            for k, (a, b) in enumerate(pairwise(bounds_l))
        ]
        self._staged = [(st, tracks[k]) for k, st in enumerate(staged) if st is not None]
        # the position and heading tracks (those a tick waits for) and their readings to come
        self._waited = [(tracks[k], st) for k, st in enumerate(staged) if k % KINDS != 2]
        self._block = block
        self._stop = 0

    def resolution_bound(self, block: ReadingBlock, now: Sequence[float], start: int) -> int:
        """The first row of ``block`` (from ``start``; ``now`` the clock after each row) at
        which ``due`` could give a sample, the rows before it added: before it, ``due`` would
        give nothing and change nothing.  ``len(block)`` when no row of it can."""
        self._take_waiting()
        tick = self.next_tick
        if tick is None:
            return start
        n = len(now)
        first = bisect_left(now, tick, start)  # now >= tick
        if first >= n:
            return n
        if block is not self._block:
            self.add_until(block, start)  # the rows before start are in
        m = self.max_age
        aged = bisect_left(now, tick + m, first)  # now >= tick + max_age
        bound = first
        for track, staged in self._waited:
            times = track.times
            if times and times[-1] > tick:
                continue  # it holds no tick back
            # waiting for its first reading after the tick
            row = staged.first_after(tick) if staged is not None else None
            bound = max(bound, aged if row is None else min(row, aged))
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
