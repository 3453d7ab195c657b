"""Which readings wake the loop while a tick is due: only one of a data time after the tick
can resolve it, so earlier ones wait (in the queue) for that one or for the loop's timeout;
and how long the loop waits: until the clock is past the tick by ``max_age``, or at most
IDLE_WAIT while the tick is further away."""

from __future__ import annotations

import threading
import time

import pytest
from conftest import wait_for

from trinav.core.records import Reading
from trinav.service import daemon as daemon_module
from trinav.service.daemon import Daemon, InputQueue


def _at(t: float, ins: int = 0) -> Reading:
    return Reading(ins, t, 59.9, 10.7, None, t - 1000.0)


def _take_in_thread(
    queue: InputQueue, after: float, lacking: frozenset[int] = frozenset()
) -> tuple[threading.Thread, list[Reading]]:
    taken: list[Reading] = []
    thread = threading.Thread(
        target=lambda: taken.extend(queue.take(30.0, True, after, lacking)), daemon=True
    )
    thread.start()
    return thread, taken


@pytest.mark.timeout(60)
def test_only_a_reading_after_the_tick_wakes_the_loop() -> None:
    queue = InputQueue(100)
    thread, taken = _take_in_thread(queue, after=1010.0)
    wait_for(lambda: queue._waiting, 10, "the loop waiting")
    queue.put([_at(1009.95), _at(1010.0)])  # the tick's own epoch: not after it
    thread.join(0.2)  # a bounded look, not a wait for an event: the take must still be waiting
    assert thread.is_alive() and taken == [] and queue._waiting
    queue.put([_at(1010.05)])
    thread.join(10)
    assert not thread.is_alive() and taken == [_at(1009.95), _at(1010.0), _at(1010.05)]


@pytest.mark.timeout(60)
def test_the_loop_is_woken_once_each_ins_it_lacks_has_a_reading_after_the_tick() -> None:
    queue = InputQueue(100)
    thread, taken = _take_in_thread(queue, after=1010.0, lacking=frozenset({0, 2}))
    wait_for(lambda: queue._waiting, 10, "the loop waiting")
    queue.put([_at(1010.05, 0), _at(1010.05, 1), _at(1010.0, 2)])  # INS 3 at the tick, not after
    thread.join(0.2)  # a bounded look, not a wait for an event: the take must still be waiting
    assert thread.is_alive() and taken == [] and queue._waiting
    queue.put([_at(1010.05, 2)])
    thread.join(10)
    assert not thread.is_alive() and len(taken) == 4
    # what it gave, the latest of each INS: the loop's record of whom it lacks
    assert queue.taken_newest == {0: 1010.05, 1: 1010.05, 2: 1010.05}
    # lacking none, after nothing: any reading wakes it, whichever INS
    thread, taken = _take_in_thread(queue, after=-float("inf"))
    wait_for(lambda: queue._waiting, 10, "the loop waiting")
    queue.put([_at(1009.0, 1)])
    thread.join(10)
    assert not thread.is_alive() and taken == [_at(1009.0, 1)] and queue.taken_newest == {1: 1009.0}


@pytest.mark.timeout(60)
def test_a_reading_after_the_tick_already_waiting_ends_the_take_at_once() -> None:
    queue = InputQueue(100)
    queue.put([_at(1010.05), _at(1009.0)])  # came while the loop was busy, the later one first
    assert queue.take(30.0, True, after=1010.0) == [_at(1010.05), _at(1009.0)]
    # what it took no longer counts: the next take waits for a new one (here: its timeout)
    queue.put([_at(1009.5)])
    start = time.monotonic()
    assert queue.take(0.05, True, after=1010.0) == [_at(1009.5)]
    assert time.monotonic() - start >= 0.04


def _wait(due: float | None, now: float, added_ago: float | None = None) -> tuple[float, float, float]:
    """``Daemon._wait`` with the clock read at ``at`` = now (max_age 0.2 s, no watchdog) and
    the readings held back since ``added_ago`` s, and how late it ran after that: the wait
    it gives counts down from the monotonic time it reads itself."""
    mono = time.monotonic()
    added = None if added_ago is None else mono - added_ago
    wait, after = Daemon._wait(due, now, mono, 0.2, added, mono, None)
    return wait, after, time.monotonic() - mono


def test_the_wait_ends_max_age_past_the_tick_or_after_idle_wait() -> None:
    idle, drain = daemon_module.IDLE_WAIT, daemon_module.DRAIN_PERIOD

    def within(wait: float, expected: float, late: float) -> bool:
        # between what it is at the clock read and what it is ``late`` s on (a loaded
        # machine may stop the test between the two reads)
        return expected - late - 1e-9 <= wait <= expected + 1e-9

    # the tick 0.3 s away, max_age 0.2: wait 0.5 s for a reading after the tick
    wait, after, late = _wait(100.0, 99.7)
    assert after == 100.0 and within(wait, 0.5, late)
    # due already: until the clock is past it by max_age
    wait, after, late = _wait(100.0, 100.05)
    assert after == 100.0 and within(wait, 0.15, late)
    # far away: at most IDLE_WAIT, and readings held back drain before the tick
    wait, after, _ = _wait(100.0, 100.0 - 10 * idle)
    assert after == 100.0 and wait == idle
    wait, _, late = _wait(100.0, 100.0 - 10 * idle, drain / 2)
    assert within(wait, drain / 2, late)
    # … but not once the tick is nearer than the drain: the tick's readings take them in
    wait, _, late = _wait(100.0, 100.0 - drain / 4, drain / 2)
    assert within(wait, drain / 4 + 0.2, late)
    # nothing scheduled: every reading wakes it, and the drain is due too
    wait, after, late = _wait(None, 100.0, drain / 2)
    assert after == -float("inf") and within(wait, min(idle, drain / 2), late)
