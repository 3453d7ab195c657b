"""The sampler: ticks on UTC multiples, values interpolated at the tick time."""

from __future__ import annotations

import random

import numpy as np
import pytest

from trinav.config import SamplingConfig
from trinav.core import sampler as sampler_module
from trinav.core.clock import DataClock
from trinav.core.geometry import heading360, heading360_array, wrap180, wrap180_array
from trinav.core.records import Reading, ReadingBlock, Sample
from trinav.core.sampler import Sampler


def sampler(interval: float = 1.0, max_age: float = 0.5, n: int = 3) -> Sampler:
    return Sampler(n, SamplingConfig(interval=interval, window=60.0, max_age=max_age, min_samples=2))


def test_ticks_on_utc_multiples() -> None:
    s = sampler(interval=3600.0)
    assert s.first_tick_after(7200.0) == 10800.0
    assert s.first_tick_after(7199.5) == 7200.0
    s = sampler(interval=0.1)
    assert s.first_tick_after(12.34) == pytest.approx(12.4)


def test_interpolates_at_the_tick() -> None:
    s = sampler(n=2)
    s.start(9.5)
    s.add(Reading(0, 9.8, 10.0, 20.0, None))
    s.add(Reading(0, 10.2, 10.4, 20.4, None))
    s.add(Reading(1, 9.9, 11.0, 21.0, 350.0))
    s.add(Reading(1, 10.3, 11.0, 21.0, 10.0))
    s.add(Reading(0, 9.8, None, None, 359.0))
    s.add(Reading(0, 10.2, None, None, 1.0))
    (sample,) = s.due(10.3)
    assert sample.tick == 10.0
    a, b = sample.fixes
    assert a.lat == pytest.approx(10.2) and a.lon == pytest.approx(20.2)
    assert a.heading == pytest.approx(0.0) or a.heading == pytest.approx(360.0)  # across north
    assert b.heading == pytest.approx(350.0 + 20.0 * 0.1 / 0.4)


def test_due_steps_nothing_in_until_every_track_has_a_reading_after_the_tick() -> None:
    """Live, ``due`` runs at every wake-up after the tick: while some position or heading
    track has nothing after it and the clock is within max_age, it answers from each
    track's newest time and leaves the readings waiting; the tick then resolves, once the
    last track's reading comes, as if ``due`` had not been asked before."""
    s = sampler(n=2)
    s.start(9.5)
    s.add(Reading(0, 9.8, 10.0, 20.0, 359.0))
    s.add(Reading(1, 9.9, 11.0, 21.0, 350.0))
    s.add(Reading(0, 10.2, 10.4, 20.4, 1.0))
    assert s.due(10.25) == []  # INS 2 has nothing after the tick
    s.add(Reading(1, 10.3, 11.0, 21.0, None))  # its position, not yet its heading
    assert s.due(10.3) == []
    assert s._added_rows == 4  # nothing was stepped in
    s.add(Reading(1, 10.3, None, None, 10.0))
    (sample,) = s.due(10.35)
    b = sample.fixes[1]
    assert sample.tick == 10.0 and b.heading == pytest.approx(350.0 + 20.0 * 0.1 / 0.4)
    late = sampler(n=2)
    late.start(9.5)
    late.add(Reading(0, 9.8, 10.0, 20.0, 359.0))
    late.add(Reading(1, 9.9, 11.0, 21.0, 350.0))
    late.add(Reading(0, 10.2, 10.4, 20.4, 1.0))
    assert late.due(10.49) == []
    (aged,) = late.due(10.5)  # the clock at tick + max_age: INS 2's last reading is taken
    assert aged.tick == 10.0 and aged.fixes[1].heading == 350.0


def test_longitude_interpolated_across_the_antimeridian() -> None:
    s = sampler(n=1)
    s.start(9.5)
    s.add(Reading(0, 9.5, 0.0, 179.9, None))
    s.add(Reading(0, 10.5, 0.0, -179.9, None))
    (sample,) = s.due(10.6)
    assert abs(sample.fixes[0].lon) == pytest.approx(180.0)


def test_waits_for_the_reading_after_the_tick_at_most_max_age() -> None:
    s = sampler(n=2, max_age=0.5)
    s.start(9.5)
    s.add(Reading(0, 9.9, 1.0, 1.0, None))
    s.add(Reading(1, 9.9, 2.0, 2.0, None))
    s.add(Reading(0, 10.1, 1.2, 1.2, None))
    assert s.due(10.2) == []  # INS-2 has nothing after the tick yet: wait
    (sample,) = s.due(10.5)  # max_age passed: INS-2's latest (0.1 s old) is used
    assert sample.fixes[0].lat == pytest.approx(1.1)
    assert sample.fixes[1].lat == 2.0


def test_too_old_is_missing() -> None:
    s = sampler(n=2, max_age=0.5)
    s.start(8.0)
    s.add(Reading(0, 8.9, 1.0, 1.0, None))  # INS-1 then silent
    s.add(Reading(1, 9.9, 2.0, 2.0, None))
    s.add(Reading(1, 10.1, 2.0, 2.0, None))
    samples = s.due(10.1)
    assert [x.tick for x in samples] == [9.0]  # INS-1 may still deliver for tick 10
    samples += s.due(10.5)
    assert [x.tick for x in samples] == [9.0, 10.0]
    assert samples[0].fixes[0].lat == 1.0  # 0.1 s old at tick 9
    assert samples[1].fixes[0].lat is None  # 1.1 s old at tick 10: missing


def test_a_clock_jump_does_not_flood_ticks() -> None:
    s = sampler(interval=1.0)
    s.start(0.0)
    assert len(s.due(3.5)) == 3  # nothing from any INS: each tick waited max_age for them
    samples = s.due(100_000.0)
    assert len(samples) <= 2
    assert s.skipped_ticks > 99_000


def test_an_ins_late_with_its_reading_of_the_tick_is_waited_for() -> None:
    """Live, each INS has its own line and thread: INS-2's reading of the tick can come after
    INS-1 has read past the tick.  Nothing of INS-2 within max_age before the tick is no
    reason to give up on it before the clock is past tick + max_age."""
    s = sampler(n=2)
    s.start(9.5)
    for t in (9.0, 10.0, 11.0):
        s.add(Reading(0, t, 1.0, 2.0, 45.0))
    s.add(Reading(1, 9.0, 1.5, 2.5, 45.0))
    assert s.due(10.4) == []  # INS-2's reading of 10.0 is still on its way
    s.add(Reading(1, 10.0, 1.25, 2.25, 45.0))
    assert s.due(10.4) == []  # and it may still send a later one to interpolate with
    s.add(Reading(1, 11.0, 1.5, 2.5, 45.0))
    (sample,) = s.due(10.4)
    assert sample.tick == 10.0
    assert [(f.lat, f.lon) for f in sample.fixes] == [(1.0, 2.0), (1.25, 2.25)]


def test_an_ins_that_never_comes_is_missing_once_the_clock_is_past_max_age() -> None:
    s = sampler(n=2)
    s.start(9.5)
    for t in (9.0, 10.0, 11.0):
        s.add(Reading(0, t, 1.0, 2.0, None))
    assert s.due(10.49) == []  # INS-2 (never heard) may still deliver
    (sample,) = s.due(10.5)
    assert sample.fixes[0].lat == 1.0 and sample.fixes[1].lat is None


def test_recorded_data_start_with_a_tick_on_their_first_reading() -> None:
    s = sampler(interval=3600.0, n=2)
    s.start(7200.0, at_first_reading=True)
    assert s.next_tick == 7200.0
    s.add(Reading(0, 7200.0, 1.0, 2.0, 3.0))
    s.add(Reading(1, 7200.0, 1.5, 2.5, 4.0))
    (sample,) = s.due(7200.0 + 0.5)
    assert sample.tick == 7200.0 and sample.fixes[1].lat == 1.5
    t = sampler(interval=3600.0)
    t.start(7200.0)  # live: the first tick is after the start
    assert t.next_tick == 10800.0
    u = sampler(interval=0.1)
    u.start(12.3, at_first_reading=True)
    assert u.next_tick == pytest.approx(12.3)


def test_a_tick_resolves_at_the_row_of_the_last_track_after_it() -> None:
    """``resolve``: a block's readings one after the other, the clock after each row; each
    tick comes with the row after which ``due`` gives it."""
    s = sampler(n=2, max_age=0.5)
    s.start(9.5)
    rows = [
        Reading(0, 9.9, 1.0, 1.0, 5.0),  # 0
        Reading(1, 9.9, 2.0, 2.0, 5.0),  # 1
        Reading(0, 10.1, 1.0, 1.0, None),  # 2: INS-1's position after tick 10, not its heading
        Reading(0, 10.1, None, None, 6.0),  # 3
        Reading(1, 10.2, 2.0, 2.0, 6.0),  # 4: the last track after the tick: 10 resolves here
        Reading(1, 10.3, 2.0, 2.0, 6.0),  # 5: nothing after 11, the clock short of 11.5
    ]
    samples, at = s.resolve(ReadingBlock.of(rows), np.array([9.9, 9.9, 10.1, 10.1, 10.2, 10.3]))
    assert [x.tick for x in samples] == [10.0] and at.tolist() == [4]
    assert samples[0].fixes[0].heading == pytest.approx(5.5)
    assert s.next_tick == 11.0


def test_a_tick_sees_what_had_arrived_by_its_row() -> None:
    """A second sentence of the reading after the tick, arriving after the tick resolved,
    is not in its sample (a reading at a time, it was not there yet); nor is a late reading
    of an INS given up on at tick + max_age."""
    s = sampler(n=2, max_age=0.5)
    s.start(9.5)
    rows = [
        Reading(0, 9.8, 1.0, 0.0, 0.0),  # 0
        Reading(1, 9.8, 3.0, 0.0, 0.0),  # 1
        Reading(1, 10.3, 4.0, 0.0, 0.0),  # 2
        Reading(0, 10.2, 2.0, 0.0, 0.0),  # 3: both after tick 10: it resolves here
        Reading(0, 10.2, 6.0, 0.0, 0.0),  # 4: its time's second value: too late for tick 10
        Reading(0, 11.6, 7.0, 0.0, 0.0),  # 5: the clock past 11.5: tick 11 resolves
        Reading(1, 11.1, 5.0, 0.0, 0.0),  # 6: INS-2's reading of 11, too late for it
    ]
    now = np.maximum.accumulate(np.array([r.time for r in rows]))
    samples, at = s.resolve(ReadingBlock.of(rows), now)
    assert at.tolist() == [3, 5]
    (a, b), (c, d) = (x.fixes for x in samples)
    assert a.lat == pytest.approx(1.5) and b.lat == pytest.approx(3.4)  # 1 + 0.5·(2 − 1); 3 + 0.4·1
    assert c.lat is None and d.lat is None  # 10.2 is 0.8 s before 11: too old; INS-2's 10.3 too


def test_a_clock_jump_inside_a_block_catches_up() -> None:
    """The catch-up rule where the clock jumps inside a block, as ``due`` after each row."""
    s = sampler(n=1, max_age=0.5)
    s.begin(100.0)
    times = [100.0, 100.6, 101.2, 5000.0, 5000.3, 5001.1]
    rows = [Reading(0, t, 1.0, 2.0, 3.0) for t in times]
    samples, at = s.resolve(ReadingBlock.of(rows), np.array(times))
    assert [x.tick for x in samples] == [100.0, 101.0, 4999.0, 5000.0, 5001.0]
    assert at.tolist() == [1, 2, 3, 4, 5]
    assert s.skipped_ticks == 4999 - 102
    assert samples[2].fixes[0].lat is None and samples[3].fixes[0].lat == 1.0


def random_readings(rng: random.Random, n: int, n_ins: int) -> list[Reading]:
    """Irregular times with repeats, steps back, gaps past max_age and clock jumps past the
    catch-up; positions, headings, SOG/COG and their mixes, some fields missing; longitudes
    and headings on both sides of ±180° and north."""
    t = [1000.0 + rng.random()] * n_ins
    out = []
    for _ in range(n):
        j = rng.randrange(n_ins)
        step = rng.choice([0.0, 0.0, 0.1, 0.25, 0.5, 1.0, 1.0, 2.5, -0.3, -3.0, 7.0, 40.0, 150.0])
        t[j] = round(t[j] + (5000.0 if rng.random() < 0.004 else step), 2)
        lat = 59.0 + rng.random()
        lon = rng.choice([179.9 + 0.2 * rng.random(), -180.0 + 0.1 * rng.random(), 10.0 + rng.random()])
        hdg = rng.choice([359.9, 0.1, 180.0, rng.uniform(0.0, 360.0)])
        sog, cog = rng.choice([None, 3.0]), rng.choice([None, 359.0, 2.0])
        kind = rng.random()
        if kind < 0.4:
            out.append(Reading(j, t[j], lat, lon, None, 0.0, sog, None))
        elif kind < 0.75:
            out.append(Reading(j, t[j], None, None, hdg))
        elif kind < 0.85:
            out.append(Reading(j, t[j], lat, lon, hdg, 0.0, sog, cog))
        elif kind < 0.9:
            out.append(Reading(j, t[j], lat, None, hdg))  # half a position: no position
        else:
            out.append(Reading(j, t[j], None, None, None, 0.0, sog, cog))
    return out


def offline(s: Sampler, readings: list[Reading], sizes: list[int]) -> list[tuple[int, Sample]]:
    """OfflineRun on a bare sampler over blocks of these sizes: each sample with the row (of
    all the readings) after which it resolved; -1 for the end of the data."""
    clock, out, i, k = DataClock(), [], 0, 0
    while i < len(readings):
        block = ReadingBlock.of(readings[i : i + sizes[k % len(sizes)]])
        now = clock.running(block.time)
        if clock.latest is None:
            s.begin(float(block.time[0]))
        samples, at = s.resolve(block, now)
        out += [(i + row, x) for row, x in zip(at.tolist(), samples, strict=True)]
        clock.observe_until(float(now[-1]))
        i, k = i + len(block), k + 1
    assert clock.latest is not None
    return out + [(-1, x) for x in s.due(clock.latest + s.max_age)]


@pytest.mark.parametrize("seed", range(10))
def test_a_block_resolves_as_its_readings_one_at_a_time(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every sample, and the row it resolves at, of a whole log in one block and in blocks
    of any size equal those of its readings one at a time (each in a block of one), field
    by field with ==; with tracks kept short (as MAX_TRACK does at any rate) in half of them."""
    rng = random.Random(seed)
    if seed % 2:
        monkeypatch.setattr(sampler_module, "MAX_TRACK", 3)
    n_ins = rng.choice([1, 2, 3])
    interval = rng.choice([1.0, 0.2, 2.0, 0.1])
    max_age = rng.choice([0.5, 0.75, 2.0])
    readings = random_readings(rng, 1200, n_ins)

    def run(sizes: list[int]) -> list[tuple[int, Sample]]:
        return offline(sampler(interval, max_age, n_ins), readings, sizes)

    want = run([1])
    assert len(want) > 300
    assert any(f.lon is not None and abs(f.lon) > 179.95 for _, x in want for f in x.fixes)
    assert sum(x.fixes[0].heading is None for _, x in want) not in (0, len(want))  # some ticks miss
    for sizes in ([len(readings)], [7], [1, 60, 3, 400]):
        got = run(sizes)
        assert len(got) == len(want)
        assert all(a == b for a, b in zip(got, want, strict=True))


@pytest.mark.parametrize("seed", range(6))
def test_live_blocks_added_at_once_or_one_by_one(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """Live: blocks added, ``due`` at a clock, the schedule reset after a step back.  Readings
    taken in as they are added (each add pruning the tracks to the tick then pending) or at
    the next ``due``: the same samples."""
    rng = random.Random(seed)
    n_ins = rng.choice([1, 2, 3])
    readings = random_readings(rng, 1200, n_ins)
    plan, i, clock = [], 0, readings[0].time
    while i < len(readings):
        part = readings[i : i + rng.choice([1, 3, 9, 30])]
        i += len(part)
        clock = max(clock, *(r.time for r in part)) + rng.choice([0.0, 0.0, 0.2, 0.6])
        stepped = rng.random() < 0.05
        if stepped:
            clock -= 30.0
        plan.append((part, clock, stepped))

    def run() -> list[list[Sample]]:
        s = sampler(0.2, 0.75, n_ins)
        s.start(readings[0].time - 0.3)
        out = []
        for part, now, stepped in plan:
            s.add_block(ReadingBlock.of(part))
            if stepped:
                s.reset_schedule(now)
            out.append(s.due(now))
        return out

    lazy = run()
    monkeypatch.setattr(sampler_module, "MAX_ADDED", 0)  # every block taken in as it comes
    assert run() == lazy
    assert sum(map(len, lazy)) > 300


def test_ticks_are_the_interval_added_one_at_a_time() -> None:
    """The schedule adds the interval to the last tick (its rounding carried along), as
    ``due`` does a tick at a time."""
    s = sampler(interval=0.1, max_age=0.05, n=1)
    s.begin(12.3)
    times = [12.3 + 0.01 * k for k in range(400)]
    samples = s.feed(ReadingBlock.of([Reading(0, t, 1.0, 2.0, None) for t in times]), np.array(times))
    tick, expected = 12.3, []
    for _ in samples:
        expected.append(tick)
        tick += 0.1
    assert [x.tick for x in samples] == expected and len(expected) > 30


def test_the_array_angle_rules_are_the_scalar_ones() -> None:
    angles = np.array(
        [
            -720.0,
            -540.0,
            -360.0,
            -180.0,
            -179.9,
            -0.0,
            0.0,
            1e-300,
            179.9,
            180.0,
            180.0000001,
            359.99999,
            360.0,
            540.0,
            1e6 + 0.3,
            -1e6 - 0.7,
        ]
    )
    rng = np.random.default_rng(4)
    angles = np.concatenate((angles, rng.uniform(-1000.0, 1000.0, 2000)))
    wrapped, heading = wrap180_array(angles), heading360_array(angles)
    for a, w, h in zip(angles.tolist(), wrapped.tolist(), heading.tolist(), strict=True):
        assert repr(w) == repr(wrap180(a)) and repr(h) == repr(heading360(a))


def test_a_repeated_time_replaces_the_value_and_an_older_one_is_dropped() -> None:
    s = sampler(n=1, max_age=0.75)
    s.start(9.5)
    rows = [(9.8, 1.0), (9.8, 2.0), (9.6, 9.0), (10.2, 3.0), (10.2, 4.0)]
    s.add_block(ReadingBlock.of([Reading(0, t, lat, 0.0, 10.0 * lat) for t, lat in rows]))
    (sample,) = s.due(10.3)
    # between 9.8 (its second value, 2.0) and 10.2 (4.0); 9.6 came after 9.8 and is dropped
    assert sample.fixes[0].lat == pytest.approx(3.0) and sample.fixes[0].heading == pytest.approx(30.0)
