"""The queue between the input threads and the loop is bounded: a loop that falls behind
(here: not running at all) drops the newest readings, counted per INS, and memory stays
bounded; the loop then takes what waited."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest
from conftest import PtyPair
from expected import gga, hdt, rmc
from test_service import wait_for

from trinav.config import parse
from trinav.core.records import Reading
from trinav.service.daemon import Daemon, InputQueue, StopEvent, Wakeup
from trinav.service.notify import Notifier


@pytest.mark.timeout(60)
def test_a_stalled_loop_drops_readings_counted_per_ins(tmp_path: Path, three_ins: list[PtyPair]) -> None:
    config = parse(
        {
            "sampling": {"interval": 1.0, "window": 10.0, "max_age": 0.5},
            "state": {"path": str(tmp_path / "state.sqlite")},
            "ins": [
                {"name": f"INS-{j + 1}", "driver": "nmea0183", "port": p.path, "baudrate": 115200}
                for j, p in enumerate(three_ins)
            ],
        },
        str(tmp_path / "trinav.toml"),
    )
    daemon = Daemon(config, notifier=Notifier(None), input_queue=40)
    daemon.start()  # the input threads read; the loop is not running yet
    try:
        wait_for(lambda: all(src.connected for src in daemon.sources), 10, "the ports open")
        # a burst of GGA 10 ms apart (plausible times, as from a serial server that stalled):
        # one reading each, no untimed sentence whose time would follow the monotonic clock
        t0, step, epochs = float(int(time.time())), 0.01, 150
        three_ins[1].write("".join(gga(t0 + k * step, 59.9, 10.7) for k in range(epochs)))
        # 40 wait, every other one is dropped
        wait_for(lambda: sum(daemon.input_drops.values()) == epochs - 40, 20, "the readings dropped")
        assert daemon.readings.qsize() == 40
        assert set(daemon.input_drops) == {1}  # all of INS-2, the only one that spoke
        dropped = daemon.input_drops[1]
        data = daemon.snapshot()
        assert data["input"] == {"queue": 40, "waiting": 40, "dropped": {"INS-2": dropped}}
        assert f"{dropped} readings dropped" in daemon.status_line()

        loop = threading.Thread(target=daemon.run_forever, name="loop", daemon=True)
        loop.start()
        wait_for(lambda: daemon.readings.qsize() == 0, 10, "the loop takes what waited")
        later = t0 + epochs * step + 0.5
        three_ins[1].write(gga(later, 59.9, 10.7))
        wait_for(
            lambda: (r := daemon.pipeline.last_reading[1]) is not None and abs(r.time - later) < 1e-6,
            10,
            "a new reading through the loop",
        )
        assert daemon.input_drops[1] == dropped  # nothing more dropped once the loop runs
    finally:
        daemon.stop.set()
        daemon.shutdown()


# --- who wakes the loop -------------------------------------------------------------------------
def _reading(k: int) -> Reading:
    return Reading(0, 1000.0 + k, 59.9, 10.7, None, float(k))


def _take_in_thread(queue: InputQueue, timeout: float, wake: bool) -> tuple[threading.Thread, list[Reading]]:
    taken: list[Reading] = []
    thread = threading.Thread(target=lambda: taken.extend(queue.take(timeout, wake)), daemon=True)
    thread.start()
    return thread, taken


@pytest.mark.timeout(60)
def test_readings_wake_the_loop_only_when_it_asks_or_the_queue_is_half_full() -> None:
    queue = InputQueue(100)
    # the loop waits for data: one reading wakes it long before its timeout
    thread, taken = _take_in_thread(queue, 30.0, wake=True)
    wait_for(lambda: queue._waiting, 10, "the loop waiting")
    queue.put([_reading(0)])
    thread.join(10)
    assert not thread.is_alive() and taken == [_reading(0)]
    # the loop waits for its timer: readings below half the queue wait with it ...
    thread, taken = _take_in_thread(queue, 30.0, wake=False)
    queue.put([_reading(k) for k in range(1, 49)])
    thread.join(0.2)  # a bounded look, not a wait for an event: the take must still be waiting
    assert thread.is_alive() and taken == []
    # ... and the one that fills half of it wakes the loop, which takes them all in order
    queue.put([_reading(49), _reading(50)])
    thread.join(10)
    assert not thread.is_alive() and taken == [_reading(k) for k in range(1, 51)]
    # an acknowledgement wakes it whatever it asked, with nothing to take
    thread, taken = _take_in_thread(queue, 30.0, wake=False)
    queue.wake()
    thread.join(10)
    assert not thread.is_alive() and taken == []


@pytest.mark.timeout(60)
def test_the_select_loop_holds_chunks_until_decode_at_then_gives_the_same_readings(
    three_ins: list[PtyPair],
) -> None:
    """Chunks read while the consumer wants no reading yet are decoded later, each with its
    own reception time and in the order read: the readings of decoding them at once."""
    from trinav.config import InsConfig
    from trinav.drivers.base import RejectCounter, SelectLoop
    from trinav.drivers.nmea0183 import Nmea0183Source, NmeaParser

    def entry(j: int, port: str) -> InsConfig:
        return InsConfig(name=f"INS-{j + 1}", driver="nmea0183", options={"port": port, "baudrate": 115200})

    sources = [Nmea0183Source(j, entry(j, p.path)) for j, p in enumerate(three_ins)]
    loop = SelectLoop(sources)
    loop.decode_at = time.monotonic() + 3600.0  # nothing wanted before the next tick
    batches: list[list[Reading]] = []
    stop = threading.Event()
    thread = threading.Thread(target=loop.run, args=(batches.append, stop), daemon=True)
    thread.start()
    try:
        wait_for(lambda: all(src.connected for src in sources), 10, "the ports open")
        t0 = float(int(time.time()))
        written = []
        for k in range(4):  # four epochs of the three INS, each epoch read apart
            for j, pair in enumerate(three_ins):
                chunk = rmc(t0 + k, 59.9 + j, 10.7) + gga(t0 + k, 59.9 + j, 10.7) + hdt(10.0 * k)
                pair.write(chunk)
                written.append((j, chunk.encode()))
            wait_for(lambda k=k: len(loop._held) == 3 * (k + 1), 10, "the epoch read and held")
        assert batches == []
        held = list(loop._held)
        loop.decode_at = 0.0  # the tick is due: what was held is decoded now
        wait_for(lambda: batches, 10, "the held chunks decoded")
        assert len(batches) == 1 and len(batches[0]) == 4 * 3 * 3
        # the same readings as each chunk decoded at once, with the time it was read
        parsers = [
            NmeaParser(j, RejectCounter(), default_date=sources[j].parser._default_date) for j in range(3)
        ]
        expected = [r for src, chunk, received in held for r in parsers[src.ins[0]].feed(chunk, received)]
        assert [(src.ins[0], chunk) for src, chunk, _ in held] == written
        assert batches[0] == expected
        # and from then on each chunk is decoded as it is read
        three_ins[0].write(gga(t0 + 4, 59.9, 10.7))
        wait_for(lambda: len(batches) == 2, 10, "a chunk decoded at once")
        assert [r.time for r in batches[1]] == [t0 + 4]
    finally:
        stop.set()
        thread.join(10)
        for src in sources:
            src.shutdown()


@pytest.mark.timeout(60)
def test_a_signal_ends_the_loops_wait_at_once() -> None:
    """The loop sleeps on the pipe that is the signal wake-up descriptor: a SIGTERM or SIGHUP
    is seen as it comes, not when the wait would have ended."""
    wakeup = Wakeup()
    queue = InputQueue(100, wakeup)
    handled: list[int] = []
    previous = signal.signal(signal.SIGUSR1, lambda signum, frame: handled.append(signum))
    previous_fd = signal.set_wakeup_fd(wakeup.write_fd, warn_on_full_buffer=False)
    try:
        # waits for its timer; a signal before the wait leaves its byte for it just the same
        thread, taken = _take_in_thread(queue, 30.0, wake=False)
        os.kill(os.getpid(), signal.SIGUSR1)
        thread.join(10)  # far less than its 30 s: only the signal's byte can end it
        assert not thread.is_alive() and taken == []
        wait_for(lambda: handled == [signal.SIGUSR1], 10, "the handler run")
        # the byte was taken with the readings: the next wait is a whole one again
        thread, taken = _take_in_thread(queue, 30.0, wake=False)
        thread.join(0.2)  # a bounded look, not a wait for an event: the take must still be waiting
        assert thread.is_alive()
        queue.wake()
        thread.join(10)
        assert not thread.is_alive()
    finally:
        signal.set_wakeup_fd(previous_fd)
        signal.signal(signal.SIGUSR1, previous)
        wakeup.close()


@pytest.mark.timeout(60)
def test_stop_set_from_another_thread_ends_the_loops_wait_at_once() -> None:
    """A timer (``trinav demo --duration``) or a test stopping the daemon: ``stop.set()`` ends
    the loop's wait as a signal does."""
    wakeup = Wakeup()
    queue = InputQueue(100, wakeup)
    stop = StopEvent(wakeup)
    try:
        thread, taken = _take_in_thread(queue, 30.0, wake=False)
        threading.Timer(0.05, stop.set).start()
        thread.join(10)  # far less than its 30 s: only the stop's byte can end it
        assert not thread.is_alive() and taken == [] and stop.is_set()
    finally:
        wakeup.close()
