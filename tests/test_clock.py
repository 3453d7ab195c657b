"""The clock: a stepped system clock changes nothing while the INS anchor it; a jump of the
data's time neither floods ticks nor stalls them; one INS with a wrong clock does not move
it; readings going back in time are dropped and counted (test_badinput has the parser's
side, midnight and year rollover)."""

# ruff: noqa: F401, F811 - `service` is a fixture imported from test_service and used as an argument

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import pytest
from conftest import PtyPair, Reader
from test_service import Feeder, service, service_config, tnva, wait_for

from trinav.config import SamplingConfig
from trinav.core.clock import STALE, LiveClock
from trinav.core.records import Reading
from trinav.core.sampler import CATCH_UP_TICKS, Sampler

T0 = 1_797_000_000.0


class FakeTime:
    def __init__(self) -> None:
        self.mono = 1000.0
        self.wall = T0

    def advance(self, dt: float) -> None:
        self.mono += dt
        self.wall += dt


def reading(ins: int, t: float, received: float) -> Reading:
    return Reading(ins, t, 59.9, 10.7, None, received)


def test_anchored_clock_ignores_a_stepped_system_clock() -> None:
    ft = FakeTime()
    clock = LiveClock(lambda: ft.mono, lambda: ft.wall)
    for j in range(3):
        clock.observe(reading(j, T0, ft.mono))
    assert clock.now() == pytest.approx(T0)
    ft.wall -= 3600.0  # NTP steps the system clock back an hour
    ft.advance(1.0)
    assert clock.now() == pytest.approx(T0 + 1.0)
    assert not clock.stepped_back()
    ft.wall += 7200.0  # and forward
    ft.advance(1.0)
    assert clock.now() == pytest.approx(T0 + 2.0)


def test_no_input_falls_back_to_the_system_clock_and_sees_its_step_back() -> None:
    ft = FakeTime()
    clock = LiveClock(lambda: ft.mono, lambda: ft.wall)
    assert clock.now() == T0
    ft.wall -= 60.0
    assert clock.now() == T0 - 60.0
    assert clock.stepped_back() and not clock.stepped_back()  # reported once


def test_jitter_never_runs_the_clock_backwards() -> None:
    ft = FakeTime()
    clock = LiveClock(lambda: ft.mono, lambda: ft.wall)
    clock.observe(reading(0, T0, ft.mono))
    first = clock.now()
    clock.observe(reading(0, T0 - 0.2, ft.mono))  # a late anchor: 0.2 s behind
    assert clock.now() == first
    assert not clock.stepped_back()


def test_one_ins_with_a_wrong_clock_does_not_move_it() -> None:
    ft = FakeTime()
    clock = LiveClock(lambda: ft.mono, lambda: ft.wall)
    clock.observe(reading(0, T0, ft.mono))
    clock.observe(reading(1, T0 + 3600.0, ft.mono))  # INS-2 an hour ahead
    clock.observe(reading(2, T0, ft.mono))
    assert clock.now() == pytest.approx(T0)


def test_stale_anchors_fall_back_to_the_system_clock() -> None:
    ft = FakeTime()
    clock = LiveClock(lambda: ft.mono, lambda: ft.wall)
    clock.observe(reading(0, T0 - 100.0, ft.mono))  # an INS 100 s behind UTC
    assert clock.now() == pytest.approx(T0 - 100.0)
    ft.advance(STALE + 1.0)
    assert clock.now() == pytest.approx(ft.wall)  # silent for STALE: the system's UTC


def test_a_late_reader_is_not_given_up_on_because_the_others_read_further() -> None:
    """A log replayed at 5x (epochs every 0.2 s): INS-3's reader stalls 0.5 s at epoch 10 and
    then reads what it missed at once.  INS-1 and INS-2 have read epoch 12 by then, which
    moved the median clock 2 s past tick 10; INS-3's own clock (its last reading carried on
    by the monotonic clock) had not reached tick 10 + max_age, and the clock follows it: every
    tick has all three INS, as analyze of the same log has."""
    ft = FakeTime()
    clock = LiveClock(lambda: ft.mono, lambda: ft.wall)
    s = make_sampler()
    arrivals = []  # (wall offset, ins, epoch)
    for k in range(20):
        for j in range(3):
            at = k * 0.2 + 0.001 * j
            if j == 2 and k >= 10:
                at = max(at, 2.0 + 0.5)  # the stalled reader: epochs 10-12 read in one go
            arrivals.append((at, j, k))
    arrivals.sort()
    s.start(T0 + 0.5)
    start, samples, i = ft.mono, [], 0
    while i < len(arrivals):
        while i < len(arrivals) and arrivals[i][0] <= ft.mono - start:
            _, j, k = arrivals[i]
            r = Reading(j, T0 + k, 59.9 + j * 1e-4, 10.7, None, ft.mono)
            clock.observe(r)
            s.add(r)
            i += 1
        samples += s.due(clock.now())
        ft.advance(0.01)
    assert [x.tick - T0 for x in samples] == [float(k) for k in range(1, 19)]
    missing = [(x.tick - T0, j) for x in samples for j, f in enumerate(x.fixes) if f.lat is None]
    assert missing == []


def make_sampler(interval: float = 1.0) -> Sampler:
    return Sampler(3, SamplingConfig(interval=interval, window=60.0, max_age=0.5, min_samples=5))


def test_a_jump_ahead_skips_instead_of_flooding() -> None:
    s = make_sampler()
    s.start(T0)
    for k in range(5):
        for j in range(3):
            s.add(reading(j, T0 + k * 0.5, 0.0))
    assert len(s.due(T0 + 2.0)) >= 1
    later = T0 + 3600.0
    for j in range(3):
        s.add(reading(j, later, 0.0))
    samples = s.due(later + 0.6)
    assert 1 <= len(samples) <= 2  # not 3600 empty ticks
    assert s.skipped_ticks >= 3590
    assert samples[-1].tick == later
    assert all(f.lat is not None for f in samples[-1].fixes)


def test_a_small_gap_is_ticked_through() -> None:
    """Below the catch-up threshold every tick is emitted (missing INS), none skipped."""
    s = make_sampler()
    s.start(T0)
    gap = (CATCH_UP_TICKS - 2) * 1.0
    for j in range(3):
        s.add(reading(j, T0 + gap, 0.0))
    samples = s.due(T0 + gap + 0.6)
    assert [x.tick for x in samples] == [T0 + k for k in range(1, int(gap) + 1)]
    assert s.skipped_ticks == 0


def test_reset_schedule_after_a_step_back() -> None:
    s = make_sampler()
    s.start(T0 + 3600.0)
    s.reset_schedule(T0 + 0.2)
    assert s.next_tick == T0 + 1.0
    for j in range(3):
        s.add(reading(j, T0 + 1.0, 0.0))
    assert [x.tick for x in s.due(T0 + 1.6)] == [T0 + 1.0]


def tick_seconds(rows: list[dict[str, str]]) -> list[float]:
    return [int(r["time"][:2]) * 3600 + int(r["time"][2:4]) * 60 + float(r["time"][4:]) for r in rows]


@pytest.mark.timeout(90)
def test_ins_time_jumps_ahead_an_hour(
    tmp_path: Path, three_ins: list[PtyPair], pty_pair: PtyPair, service
) -> None:
    reader = Reader(pty_pair.master)
    svc = service(service_config(tmp_path, [p.path for p in three_ins], pty_pair.path, window=5.0))
    with Feeder(list(three_ins)) as feeder:
        wait_for(lambda: len(tnva(reader)) >= 9, 30, "ticks before the jump")
        before = tick_seconds(tnva(reader))[-1]
        feeder.offset = 3600.0  # all three INS clocks step an hour ahead (e.g. a wrong leap)
        mark = len(reader.chunks)
        wait_for(
            lambda: any(t > before + 3000 for t in tick_seconds(tnva(reader, mark))),
            10,
            "ticks at the new time",
        )
        wait_for(lambda: len(tnva(reader, mark)) >= 3 * 12, 15, "a dozen ticks after the jump")
        rows = tnva(reader, mark)
        times = sorted(set(tick_seconds(rows)))
        # a handful of ticks between the two times at most, not 7200 empty ones
        assert sum(1 for t in times if before + 1 < t < before + 3599) <= 2, times[:10]
        late = [t for t in times if t > before + 3000]
        assert all(math.isclose(b - a, 0.5) for a, b in itertools.pairwise(late)), late
    assert svc.stop() == 0


@pytest.mark.timeout(90)
def test_ins_time_steps_back_ticks_go_on_and_readings_are_counted(
    tmp_path: Path,
    three_ins: list[PtyPair],
    pty_pair: PtyPair,
    service,
) -> None:
    reader = Reader(pty_pair.master)
    svc = service(service_config(tmp_path, [p.path for p in three_ins], pty_pair.path, window=5.0))
    status = tmp_path / "state.status.json"
    with Feeder(list(three_ins)) as feeder:
        wait_for(lambda: len(tnva(reader)) >= 9, 30, "ticks before the step")
        feeder.offset = -3600.0
        mark = len(reader.chunks)

        def backwards() -> int:
            try:
                return int(json.loads(status.read_text())["rejects"].get("time_backwards", 0))
            except (OSError, ValueError, KeyError):
                return 0

        wait_for(lambda: backwards() >= 3 * 10, 15, "time_backwards counted")
        wait_for(lambda: len(tnva(reader, mark)) >= 3 * 8, 15, "ticks go on (no stall)")
    assert svc.proc.poll() is None
    assert svc.stop() == 0


def test_heading_between_positions_keeps_the_ins_time_when_the_system_clock_is_off() -> None:
    """A 10 Hz HDT between 1 Hz GGAs, on a computer whose clock is an hour behind: the
    heading takes the INS's time carried on by the monotonic clock, not the system's."""
    from expected import gga, hdt

    from trinav.drivers.base import RejectCounter
    from trinav.drivers.nmea0183 import NmeaParser

    day = math.floor(T0 / 86400) * 86400
    parser = NmeaParser(
        0,
        RejectCounter(),
        default_date=lambda: day,
        wall_from_received=lambda received: T0 - 3600.0 + (received - 50.0),  # an hour off
    )
    (pos,) = parser.feed(gga(T0, 59.9, 10.7).encode(), 50.0)
    (same_epoch,) = parser.feed(hdt(10.0).encode(), 50.1)
    (between,) = parser.feed(hdt(11.0).encode(), 50.7)
    assert pos.time == T0 and same_epoch.time == T0
    assert between.time == pytest.approx(T0 + 0.7)
    # no timed sentence for 30 s: the system's clock, an hour behind, so dropped as backwards
    assert parser.feed(hdt(12.0).encode(), 80.0) == []
    assert parser.rejects.snapshot() == {"time_backwards": 1}
