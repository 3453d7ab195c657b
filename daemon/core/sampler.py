"""The scheduler: ticks every ``interval`` seconds on UTC multiples of it, and the sample of
each INS *at the tick time*.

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

Readings come in column blocks, each taken as its readings one after the other: a reading
older than its track's newest is dropped (the parser counts real backward jumps), one of the
newest's time replaces its value (a second sentence of the same epoch).  One block path
serves both clocks: ``resolve`` (``analyze``) takes a log's chunk with the clock after each
of its rows and finds every tick the chunk resolves, and the row at which each resolves, at
once; live, ``add_block`` takes what arrived and ``due(now)`` resolves at one clock.  Both
are the same arithmetic as a reading at a time: each track's neighbours of every tick are
found by bisection of the staged times, and what a tick sees is what had arrived by its row.

The clock is passed in: the data's own time in ``analyze``, the data-anchored wall clock in
``run`` (daemon/core/clock.py).  Nothing here reads the system time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from trinav.config import SamplingConfig
from trinav.core.geometry import heading360_array, wrap180_array
from trinav.core.records import InsFix, Reading, ReadingBlock, Sample

MAX_TRACK = 10_000  # readings kept per INS and kind, whatever the input rate
KINDS = 3  # tracks per INS: position, heading, motion (SOG/COG)
CATCH_UP_TICKS = 10  # a clock this many intervals (and ≥ 60 s) ahead skips the ticks between
MAX_ADDED = 4096  # readings added before they are stepped in without waiting for a tick

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
_NO_ROWS = np.empty(0, np.int64)
_NO_TIMES = np.empty(0, np.float64)
_POSITION_HEADING = np.array([[0], [1]])  # the kinds of the tracks ``due`` waits for


@dataclass(slots=True)
class _Segment:
    """The ticks generated from one clock jump to the next (``Sampler._schedule``)."""

    start: int  # its first clock point
    before: float | None  # the tick pending when that point came, before any catch-up
    ticks: F64  # from the pending tick on, the last one after the segment's clock
    points: I64  # the clock point at which each resolves (past the segment: later)
    resolved: int  # how many resolve within the segment


class _Found(NamedTuple):
    """The (track, tick) cells a sample takes a value from: flat index (track × ticks +
    tick), track, tick time, the group at or before the tick, the last reading of the track
    that had arrived by the tick's row, and the groups begun by then (a group end)."""

    at: I64
    k: I64
    tick: F64
    g0: I64
    upto: I64
    groups: I64


class _Entries:
    """All tracks' readings of one step (those kept from before, at row −1, then the block's
    that the staging rule keeps), as columns sorted by track, in arrival order within a track.
    Readings of one track and time form a group: the track's one reading of that time,
    whose value is the group's last reading that had arrived."""

    __slots__ = (
        "bounds",
        "gbounds",
        "gid",
        "gkey",
        "glast",
        "grow",
        "gtime",
        "key",
        "row",
        "rsearch",
        "rspan",
        "v0",
        "v1",
    )

    def __init__(self, key: I64, time: F64, row: I64, v0: F64, v1: F64, n_tracks: int, n_rows: int) -> None:
        self.key, self.row, self.v0, self.v1 = key, row, v0, v1
        n = key.size
        new = np.ones(n, bool)
        new[1:] = (key[1:] != key[:-1]) | (time[1:] != time[:-1])
        starts = new.nonzero()[0]
        self.gid = np.cumsum(new) - 1  # each reading's group
        self.glast = np.append(starts[1:], n) - 1  # each group's last reading
        self.gkey, self.gtime, self.grow = key[starts], time[starts], row[starts]
        self.gbounds = self.gkey.searchsorted(np.arange(n_tracks + 1))
        self.bounds: list[int] = self.gbounds.tolist()
        # and by (track, row): the row after which a reading arrived (−1 to n_rows − 1)
        self.rspan = n_rows + 1
        self.rsearch = key * self.rspan + row + 1

    def first_after(self, tracks: Sequence[int], times: F64) -> I64:
        """The first group of each track with its time after each of the times (the track's
        end if none): a row per track."""
        bounds, gtime = self.bounds, self.gtime
        out = np.empty((len(tracks), times.size), np.int64)
        for i, k in enumerate(tracks):
            out[i] = gtime[bounds[k] : bounds[k + 1]].searchsorted(times, "right")
            out[i] += bounds[k]
        return out

    def arrived(self, tracks: I64, rows: I64) -> I64:
        """The last reading of each track that arrived by each row (before the track's
        first: none), broadcast."""
        return self.rsearch.searchsorted(tracks * self.rspan + rows + 1, "right") - 1


class Sampler:
    """Collects readings and turns them into one Sample per tick."""

    def __init__(self, n_ins: int, sampling: SamplingConfig) -> None:
        self.n_ins = n_ins
        self.interval = sampling.interval
        self.max_age = sampling.max_age
        self.next_tick: float | None = None
        self.skipped_ticks = 0
        self._tracks = KINDS * n_ins  # track k: INS k // KINDS, kind k % KINDS
        self._waited = [k for k in range(self._tracks) if k % KINDS != 2]  # position, heading
        # the readings kept: one per track and time (its last value), by track, then time
        self._key = _NO_ROWS
        self._time = self._v0 = self._v1 = _NO_TIMES
        # added and not yet stepped: they go in with the next step (``due``), as added then,
        # since only a step moves the schedule (``start`` and ``reset_schedule`` step them first)
        self._added: list[ReadingBlock] = []
        self._added_rows = 0
        # each track's newest time of every reading added (kept or waiting): a track's kept
        # times never decrease, so this is its newest kept one; ``due`` reads it to tell,
        # without a step, that no tick can resolve yet
        self._newest = np.full(self._tracks, -math.inf)
        self._waited_tracks = np.array(self._waited, np.int64)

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
            self._add_now()
            self.next_tick = (
                self.first_tick_at_or_after(now) if at_first_reading else self.first_tick_after(now)
            )

    def begin(self, t: float) -> None:
        """Recorded data start at their first reading, at ``t`` (``OfflineRun``)."""
        self.start(t, at_first_reading=True)

    def add(self, reading: Reading) -> None:
        """One reading (a block of one)."""
        self.add_block(ReadingBlock.of([reading]))

    def add_block(self, block: ReadingBlock) -> None:
        """All readings of the block, in order; ``due`` resolves the ticks they complete."""
        if len(block):
            self._note_newest(block)
            self._added.append(block)
            self._added_rows += len(block)
            if self._added_rows > MAX_ADDED:  # hourly ticks live: memory stays bounded
                self._add_now()

    def _add_now(self) -> None:
        """Step the readings added so far in, at no clock."""
        if self._added:
            self._step(self._take_added(), _NO_ROWS, _NO_TIMES)

    def _take_added(self) -> ReadingBlock:
        block = ReadingBlock.concat(self._added)
        self._added, self._added_rows = [], 0
        return block

    def _note_newest(self, block: ReadingBlock) -> None:
        # a row's position track (kind 0) and heading track (kind 1), each with the row's time
        # where the row has one (both of lat and lon for a position), −∞ where not
        none = np.isnan(np.stack((block.lat + block.lon, block.heading)))
        tracks = (KINDS * block.ins + _POSITION_HEADING).ravel()  # ufunc.at is fast on one axis
        np.maximum.at(self._newest, tracks, np.where(none, -math.inf, block.time).ravel())

    def due(self, now: float) -> list[Sample]:
        """All ticks that ``now`` resolves, oldest first."""
        tick = self.next_tick
        if tick is not None:
            if now < tick:
                return []  # no tick can resolve, nor the clock lag behind
            if now < tick + self.max_age and not bool((self._newest[self._waited_tracks] > tick).all()):
                # a position or heading track has nothing after the tick and the clock still
                # waits for it (nor can it be far enough ahead for the catch-up): the step
                # would resolve nothing, and the readings wait for the next one as added
                return []
        block = self._take_added()
        samples, _ = self._step(block, np.array([len(block) - 1]), np.array([now], np.float64))
        return samples

    def advance(self, now: float) -> list[Sample]:
        """``due``, by the name ``OfflineRun`` gives a schedule's results."""
        return self.due(now)

    def feed(self, block: ReadingBlock, now: F64) -> list[Sample]:
        """``resolve``'s samples (``OfflineRun`` on a bare sampler)."""
        return self.resolve(block, now)[0]

    def resolve(self, block: ReadingBlock, now: F64) -> tuple[list[Sample], I64]:
        """The block's readings one after the other, ``due(now[row])`` after each row (``now``
        never decreasing): the samples of every tick they resolve, oldest first, and the row
        after which each resolved."""
        self._add_now()
        if len(block):
            self._note_newest(block)
        return self._step(block, np.arange(len(block)), now)

    def reset_schedule(self, now: float) -> None:
        """The clock stepped backwards: start the schedule again from ``now``."""
        self._add_now()
        self.next_tick = self.first_tick_after(now)

    # --- the block step ---------------------------------------------------------------------
    def _step(self, block: ReadingBlock, rows: I64, now: F64) -> tuple[list[Sample], I64]:
        """The block's readings one after the other, ``due(now[i])`` once the rows up to
        ``rows[i]`` are in (−1: none of them)."""
        entries = self._entries(block)
        segments = self._schedule(entries, rows, now)
        ticks = np.concatenate([s.ticks[: s.resolved] for s in segments]) if segments else _NO_TIMES
        points = np.concatenate([s.points[: s.resolved] for s in segments]) if segments else _NO_ROWS
        samples = self._samples(entries, ticks, rows[points]) if ticks.size else []
        self._keep(entries, rows, segments, float(ticks[-1]) if ticks.size else None)
        return samples, points

    def _entries(self, block: ReadingBlock) -> _Entries:
        """The kept readings and the block's, by track; the block's as the staging rule
        keeps them: a reading whose time is at least its track's newest before it."""
        carried = self._key.size
        if not len(block):
            return _Entries(self._key, self._time, np.full(carried, -1), self._v0, self._v1, self._tracks, 0)
        lat, lon, heading, sog, cog = block.lat, block.lon, block.heading, block.sog, block.cog
        position = (~(np.isnan(lat) | np.isnan(lon))).nonzero()[0]
        hdg = (~np.isnan(heading)).nonzero()[0]
        motion = (~(np.isnan(sog) & np.isnan(cog))).nonzero()[0]
        rows = np.concatenate((-np.ones(carried, np.int64), position, hdg, motion))
        key = np.concatenate((self._key, KINDS * block.ins[rows[carried:]]))
        key[carried + position.size : carried + position.size + hdg.size] += 1
        key[carried + position.size + hdg.size :] += 2
        time = np.concatenate((self._time, block.time[rows[carried:]]))
        v0 = np.concatenate((self._v0, lat[position], heading[hdg], sog[motion]))
        v1 = np.concatenate((self._v1, lon[position], np.full(hdg.size, math.nan), cog[motion]))
        order = np.argsort(key, kind="stable")  # the kept first, then arrival order
        key, time, rows, v0, v1 = key[order], time[order], rows[order], v0[order], v1[order]
        back = np.flatnonzero((time[1:] < time[:-1]) & (key[1:] == key[:-1]))
        if back.size:  # a track stepping back: the running maximum of its times says what stays
            kept = np.ones(time.size, bool)
            for k in np.unique(key[back + 1]).tolist():
                a, b = key.searchsorted([k, k + 1])
                newest = np.maximum.accumulate(time[a:b])
                kept[a + 1 : b] = time[a + 1 : b] >= newest[:-1]
            key, time, rows, v0, v1 = key[kept], time[kept], rows[kept], v0[kept], v1[kept]
        return _Entries(key, time, rows, v0, v1, self._tracks, len(block))

    def _schedule(self, entries: _Entries, rows: I64, now: F64) -> list[_Segment]:
        """The ticks resolved at each clock point ``now[i]`` (the rows up to ``rows[i]`` in),
        as ``due`` at each point in turn gives them: the catch-up rule where the clock is too
        far ahead, then every tick whose tracks all have a reading after it by that point, or
        whose ``max_age`` the clock is past.  The catch-up can only fire where the clock jumps
        by more than the lag it needs (the tick pending after a point was not yet aged
        there), so the points are taken a stretch between such jumps at a time."""
        points = now.size
        if not points:
            return []
        before = self.next_tick
        if self.next_tick is None:  # ``due``'s rule: the first tick after the clock
            self.next_tick = self.first_tick_after(float(now[0]))
        interval, max_age = self.interval, self.max_age
        lag_limit = max(CATCH_UP_TICKS * interval, 60.0)
        jumps = (np.flatnonzero(np.diff(now) > lag_limit / 2) + 1).tolist()
        gend = entries.gbounds[self._waited_tracks + 1][:, None]  # each waited track's end
        segments = []
        for start, end in pairwise([0, *jumps, points]):
            tick = self.next_tick
            assert tick is not None
            clock = float(now[start])
            if clock - max_age - tick > lag_limit:
                # the clock jumped ahead (a gap in a log, a stepped clock): no flood of empty ticks
                target = math.floor((clock - max_age) / interval + 1e-9) * interval
                self.skipped_ticks += round((target - tick) / interval)
                tick = target
            ticks = _tick_run(tick, interval, float(now[end - 1]))
            first = np.maximum(now.searchsorted(ticks, "left"), start)
            aged = now.searchsorted(ticks + max_age, "left")
            if entries.gtime.size:
                after = entries.first_after(self._waited, ticks)
                has = after < gend
                arrived = rows.searchsorted(entries.grow[np.minimum(after, entries.gtime.size - 1)])
                ready = np.where(has, arrived, points)
                first = np.maximum(first, np.minimum(ready, aged).max(axis=0))
            else:
                first = np.maximum(first, aged)
            resolved_at = np.maximum.accumulate(first)
            resolved = int(resolved_at.searchsorted(end, "left"))  # the last tick never does
            segments.append(_Segment(start, before, ticks, resolved_at, resolved))
            self.next_tick = before = float(ticks[resolved])
        return segments

    def _samples(self, entries: _Entries, ticks: F64, rows: I64) -> list[Sample]:
        """Each tick's sample from what had arrived by its row: per track, the group at or
        before the tick and the one after it (a + w·(b − a), w = (tick − t0)/(t1 − t0), the
        angles' difference wrapped), else the one before, not older than ``max_age``."""
        found = self._neighbours(entries, ticks, rows)
        v0, v1 = _interpolated(entries, found, self.max_age)
        return self._assembled(ticks, found.at, v0, v1)

    def _neighbours(self, entries: _Entries, ticks: F64, rows: I64) -> _Found:
        """The (track, tick) cells with a group at or before the tick among what had arrived
        by the tick's row, not older than ``max_age`` (at most MAX_TRACK groups back)."""
        n_tracks = self._tracks
        tracks = np.arange(n_tracks)[:, None]
        if entries.key.size:
            last = entries.arrived(tracks, rows[None, :])
            lastc = np.maximum(last, 0)
            has = (last >= 0) & (entries.key[lastc] == tracks)
            count = np.where(has, entries.gid[lastc] + 1, 0)  # the groups begun by then, as a group end
            before = np.minimum(entries.first_after(range(n_tracks), ticks), count) - 1
            at = np.flatnonzero(has & (before >= entries.gbounds[tracks]) & (before >= count - MAX_TRACK))
        else:  # no readings at all
            lastc = count = before = np.zeros((n_tracks, ticks.size), np.int64)
            at = _NO_ROWS
        k, i = np.divmod(at, ticks.size)
        tick, g0 = ticks[i], before.flat[at]
        fresh = (~(tick - entries.gtime[g0] > self.max_age)).nonzero()[0]
        at = at[fresh]
        return _Found(at, k[fresh], tick[fresh], g0[fresh], lastc.flat[at], count.flat[at])

    def _assembled(self, ticks: F64, at: I64, v0: F64, v1: F64) -> list[Sample]:
        """The Samples of the ticks from the cells found (``at``, flat over track and tick)
        and their two values: InsFix's five fields per INS, None where not found."""
        n_tracks = self._tracks
        shape = (self.n_ins, KINDS, ticks.size)
        found = np.zeros(n_tracks * ticks.size, bool)
        found[at] = True
        value0, value1 = np.zeros(found.size), np.zeros(found.size)
        value0[at], value1[at] = v0, v1
        found, value0, value1 = found.reshape(shape), value0.reshape(shape), value1.reshape(shape)
        sog, cog = value0[:, 2], value1[:, 2]
        fields = np.stack(
            (value0[:, 0], wrap180_array(value1[:, 0]), heading360_array(value0[:, 1]), sog, cog)
        )
        motion = found[:, 2]
        present = np.stack(
            (found[:, 0], found[:, 0], found[:, 1], motion & ~np.isnan(sog), motion & ~np.isnan(cog))
        )
        flat: list[float | None] = list(fields.ravel().tolist())
        for missing in np.flatnonzero(~present.ravel()).tolist():
            flat[missing] = None
        n, width = self.n_ins, ticks.size
        columns = [flat[c * n * width : (c + 1) * n * width] for c in range(5)]
        per_ins = [
            [InsFix(*f) for f in zip(*(c[j * width : (j + 1) * width] for c in columns), strict=True)]
            for j in range(n)
        ]
        return [Sample(t, fixes) for t, fixes in zip(ticks.tolist(), zip(*per_ins, strict=True), strict=True)]

    def _keep(self, entries: _Entries, rows: I64, segments: list[_Segment], sampled: float | None) -> None:
        """What the tracks keep for later ticks: per track the last group at or before the
        tick it was last pruned to and every group after it, at most MAX_TRACK.  A track is
        pruned to each tick sampled and, when readings are added to it, to the tick then
        pending: as a reading at a time (the tracks' prune is seen only after a step back of
        the schedule, ``reset_schedule``)."""
        n_tracks = self._tracks
        gkey = entries.gkey
        if not gkey.size:
            self._key, self._time, self._v0, self._v1 = _NO_ROWS, _NO_TIMES, _NO_TIMES, _NO_TIMES
            return
        prune = np.full(n_tracks, -math.inf if sampled is None else sampled)
        # the tracks readings were added to: the tick pending when their last one was
        bounds = entries.key.searchsorted(np.arange(n_tracks + 1))
        last = entries.row[np.maximum(bounds[1:] - 1, 0)]
        added = (bounds[1:] > bounds[:-1]) & (last >= 0)
        if added.any():
            pending = _pending(segments, rows, last[added], self.next_tick)
            prune[added] = np.maximum(prune[added], pending)
        floor = entries.first_after(range(n_tracks), prune).diagonal() - 1  # each at or before its own
        gb = entries.gbounds
        low = np.maximum(np.maximum(floor, gb[:-1]), gb[1:] - MAX_TRACK)
        keep = np.arange(gkey.size) >= low[gkey]
        last = entries.glast[keep]
        self._key, self._time = gkey[keep], entries.gtime[keep]
        self._v0, self._v1 = entries.v0[last], entries.v1[last]


def _interpolated(entries: _Entries, found: _Found, max_age: float) -> tuple[F64, F64]:
    """The two values of each cell found: its group's last arrived reading, or, for a
    position or heading with the next group arrived, after the tick and within ``max_age``,
    a + w·(b − a), w = (tick − t0)/(t1 − t0), the heading's or the longitude's difference
    wrapped."""
    k, tick, g0, upto, count = found.k, found.tick, found.g0, found.upto, found.groups
    t0 = entries.gtime[g0]
    e0 = np.minimum(entries.glast[g0], upto)
    a0, a1 = entries.v0[e0], entries.v1[e0]
    kind = k % KINDS
    g1 = np.minimum(g0 + 1, entries.gtime.size - 1)
    t1 = entries.gtime[g1]
    between = ((g0 + 1 < count) & (kind != 2) & (t0 != tick) & ~(t1 - tick > max_age)).nonzero()[0]
    e1 = np.minimum(entries.glast[g1[between]], upto[between])
    w = (tick[between] - t0[between]) / (t1[between] - t0[between])
    b0, b1 = a0[between], a1[between]
    d0, d1 = entries.v0[e1] - b0, entries.v1[e1] - b1
    heading = kind[between] == 1
    wrapped = wrap180_array(np.where(heading, d0, d1))  # a heading's, or a longitude's
    v0, v1 = a0.copy(), a1.copy()
    v0[between] = b0 + w * np.where(heading, wrapped, d0)
    lon = ~heading
    v1[between[lon]] = b1[lon] + w[lon] * wrapped[lon]
    return v0, v1


def _tick_run(tick: float, interval: float, until: float) -> F64:
    """tick, tick + interval, … added one at a time (as the schedule does), the last one
    after ``until``."""
    count = max(2, int((until - tick) / interval) + 2)
    while True:
        steps = np.full(count, interval)
        steps[0] = tick
        ticks = np.add.accumulate(steps)  # sequential: each the previous plus the interval
        if ticks[-1] > until:
            return ticks
        count *= 2


def _pending(segments: list[_Segment], rows: I64, added: I64, after: float | None) -> F64:
    """The tick pending when the readings of these rows were added, before the first clock
    point with them in (``after``, the tick pending at the end, when none has; −∞ for none)."""
    points = rows.searchsorted(added)
    pending = np.full(added.size, -math.inf if after is None else after)
    ends = [s.start for s in segments[1:]] + [rows.size] if segments else []
    for segment, end in zip(segments, ends, strict=True):
        inside = (points >= segment.start) & (points < end)
        if inside.any():
            at = points[inside]
            later = segment.ticks[segment.points.searchsorted(at)]  # the first not resolved before
            before = -math.inf if segment.before is None else segment.before
            pending[inside] = np.where(at == segment.start, before, later)
    return pending
