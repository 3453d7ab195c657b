"""The sampler: ticks on UTC multiples, values interpolated at the tick time."""

from __future__ import annotations

import pytest

from trinav.config import SamplingConfig
from trinav.core.records import Reading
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


def test_a_block_added_up_to_any_rows_equals_its_readings_one_at_a_time() -> None:
    """``add_until`` sorts a block into its tracks once and adds it up to a row at a time (as
    ``analyze`` does between ticks): the tracks and samples are those of the same readings
    added one at a time, with repeats of a time, steps back and a track left empty."""
    import random

    from trinav.core.records import ReadingBlock

    def tracks(s: Sampler) -> list:
        return [
            (list(tr.times), [tuple(None if v != v else v for v in value) for value in tr.values])
            for tr in (*s.positions, *s.headings, *s.motions)
        ]

    for seed in range(8):
        rng = random.Random(seed)
        t = [100.0, 100.0, 100.0]
        readings = []
        for _ in range(400):
            j = rng.randrange(2)  # INS-3 never delivers
            t[j] += rng.choice([0.0, 0.25, 0.5, 1.0, -0.75, 4.0])
            if rng.random() < 0.5:
                readings.append(Reading(j, t[j], 59.0 + rng.random(), 10.0 + rng.random(), None, 0.0, 3.0))
            else:
                readings.append(Reading(j, t[j], None, None, rng.uniform(0, 360)))
        block = ReadingBlock.of(readings)
        stops = [*sorted(rng.sample(range(1, len(readings)), 60)), len(readings)]
        staged, single = sampler(max_age=0.75), sampler(max_age=0.75)
        staged.start(100.0)
        single.start(100.0)
        got, want, done = [], [], 0
        for stop in stops:
            staged.add_until(block, stop)
            for reading in readings[done:stop]:
                single.add_block(ReadingBlock.of([reading]))
            done = stop
            now = max(r.time for r in readings[:stop])
            got += [tracks(staged), staged.due(now)]
            want += [tracks(single), single.due(now)]
        assert got == want
        assert sum(len(x) for x in got[1::2]) > 50  # ticks were resolved along the way


def test_resolution_bound_is_the_first_row_that_resolves_a_tick() -> None:
    from trinav.core.records import ReadingBlock

    s = sampler(n=2, max_age=0.5)
    s.start(9.5)
    rows = [
        Reading(0, 9.9, 1.0, 1.0, 5.0),  # 0
        Reading(1, 9.9, 2.0, 2.0, 5.0),  # 1
        Reading(0, 10.1, 1.0, 1.0, None),  # 2: INS-1's position after tick 10, not its heading
        Reading(0, 10.1, None, None, 6.0),  # 3
        Reading(1, 10.2, 2.0, 2.0, 6.0),  # 4: the last track after the tick: 10 resolves here
        Reading(1, 10.3, 2.0, 2.0, 6.0),  # 5
    ]
    block = ReadingBlock.of(rows)
    now = [9.9, 9.9, 10.1, 10.1, 10.2, 10.3]
    s.add_until(block, 1)
    assert s.next_tick == 10.0 and s.resolution_bound(block, now, 1) == 4
    s.add_until(block, 5)
    (sample,) = s.due(now[4])
    assert sample.tick == 10.0 and sample.fixes[0].heading == pytest.approx(5.5)
    # nothing after tick 11 and the clock short of 11.5: no row of the rest resolves it
    assert s.resolution_bound(block, now, 5) == 6


def test_a_repeated_time_replaces_the_value_and_an_older_one_is_dropped() -> None:
    from trinav.core.records import ReadingBlock

    s = sampler(n=1, max_age=0.75)
    s.start(9.5)
    rows = [(9.8, 1.0), (9.8, 2.0), (9.6, 9.0), (10.2, 3.0), (10.2, 4.0)]
    s.add_block(ReadingBlock.of([Reading(0, t, lat, 0.0, 10.0 * lat) for t, lat in rows]))
    (sample,) = s.due(10.3)
    # between 9.8 (its second value, 2.0) and 10.2 (4.0); 9.6 came after 9.8 and is dropped
    assert sample.fixes[0].lat == pytest.approx(3.0) and sample.fixes[0].heading == pytest.approx(30.0)
    assert list(s.positions[0].times) == [9.8, 10.2]
