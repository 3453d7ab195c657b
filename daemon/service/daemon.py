"""``trinav run``: the pipeline on live sources and the data-anchored clock, as a service.

The loop (one thread, the main one) takes readings, advances the clock, and at each tick
sends the sentences to the outputs, persists the sample (daemon/service/state.py), rewrites the
status file (daemon/service/status.py) and the one-line STATUS= for systemd.  It pings the systemd
watchdog itself, so a hung loop (not only a dead process) gets the service restarted.

State problems never stop it (daemon/service/state.py's StateKeeper): it runs without persistence
and tries again.  The serial ports are read by one thread (drivers/base.py's SelectLoop), a
CAN bus or a port URL by a thread each.  Between those input threads and the loop, readings
wait in a bounded queue (INPUT_QUEUE): a loop that falls behind drops the newest readings,
counted per INS, rather than let memory grow without bound.

Signals: SIGTERM/SIGINT stop (exit 0, STOPPING=1); SIGHUP reloads the configuration
in-process (RELOADING=1 … READY=1): the new file is validated first and a broken one is
logged and ignored; a valid one rebuilds the inputs and outputs, and the pipeline too if
its settings changed (then the window is restored from the state database).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import queue
import select
import signal
import sqlite3
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from trinav.config import SENTENCE_KINDS, Config, load
from trinav.core.clock import LiveClock
from trinav.core.emitter import Sentence, status_letter
from trinav.core.pipeline import Pipeline, Result, TickResult
from trinav.core.records import CHANNELS, INVALID, Reading, ReadingBlock
from trinav.drivers.base import BatchSink, SelectLoop, Source, open_sources, wait_first_opens
from trinav.errors import ConfigError
from trinav.service.acknowledge import make_ack_input
from trinav.service.notify import Notifier
from trinav.service.outputs import Output, UdpOutput, make_outputs
from trinav.service.state import StateKeeper, StateStore, keep_seconds, state_path, status_path, writable_dir
from trinav.service.status import FORMAT, alert_rows, channel_values, json_number, write_status

log = logging.getLogger("trinav.service")

# s: the longest the loop waits while no tick is due within it, so that the clock observes what
# arrived at least this often; a signal, an acknowledgement or a reading it asked for ends
# the wait at once
IDLE_WAIT = 1.0
# the data's clock is steady while it keeps to the monotonic rate within this between two turns
# of the loop and readings came within SETTLE: only then may readings wait for the next tick
STEADY_DRIFT = 0.05  # s
SETTLE = 2.0  # s
# the longest readings wait between the clock and the pipeline while no tick is due (the
# status's last reading is at most this old), in seconds and in readings
DRAIN_PERIOD = 1.0
PENDING_MAX = 4096
# Readings waiting for the loop, which takes all that wait every LOOP_PERIOD: about 18 s of three
# INS sending three sentences each at 50 Hz, when the loop stalls
INPUT_QUEUE = 8192
DROP_LOG_INTERVAL = 30.0  # s between two warnings of dropped readings (the first is at once)
FIRST_OPEN_WAIT = 5.0  # s: the longest READY waits for the inputs' first open

LOAD_SPAN_TICKS = 5  # ticks of emitted text measured before a line is judged too slow


class Wakeup:
    """What the loop sleeps on between turns: a pipe, woken by a byte written to it.  Its
    write end is the process's signal wake-up descriptor too (``signal.set_wakeup_fd``): a
    SIGTERM or SIGHUP ends the loop's wait at once, where a wait on a lock would run the
    handler and go back to sleep until its timeout."""

    def __init__(self) -> None:
        self.read_fd, self.write_fd = os.pipe()
        os.set_blocking(self.read_fd, False)
        os.set_blocking(self.write_fd, False)
        self._poll = select.poll()
        self._poll.register(self.read_fd, select.POLLIN)
        self._lock = threading.Lock()  # a write never meets a closed (maybe reused) descriptor
        self._closed = False

    def set(self) -> None:
        with self._lock:
            if self._closed:
                return
            with contextlib.suppress(BlockingIOError):  # the pipe is full: it is readable already
                os.write(self.write_fd, b"\0")

    def wait(self, timeout: float) -> None:
        """Until a byte is there or ``timeout`` s passed (a signal's byte included)."""
        if not self._closed:
            self._poll.poll(math.ceil(timeout * 1000.0))

    def clear(self) -> None:
        with self._lock:
            while not self._closed:
                try:
                    if not os.read(self.read_fd, 4096):
                        return
                except BlockingIOError:
                    return

    def close(self) -> None:
        """Safe to call twice; only once the signal wake-up no longer writes to it."""
        with self._lock:
            if not self._closed:
                self._closed = True
                os.close(self.read_fd)
                os.close(self.write_fd)


class StopEvent(threading.Event):
    """The daemon's ``stop``: set from another thread (a timer, a test) it ends the loop's
    wait too, as a signal's byte does."""

    def __init__(self, wakeup: Wakeup) -> None:
        super().__init__()
        self._wakeup = wakeup

    def set(self) -> None:
        super().set()
        self._wakeup.set()

    def set_by_signal(self) -> None:
        """From a signal handler: the signal's byte has woken the loop already, and the
        wake-up's lock may be held by the very thread the handler interrupted."""
        super().set()


class InputQueue:
    """The bounded queue of readings between the input threads and the loop.  A batch (what
    the select loop read from every port in one wake-up) goes in with one lock, and the loop
    takes everything waiting at once.  The loop says which readings should wake it: those
    of a data time after the tick it waits for, once every INS it names (those it has
    nothing after the tick of) has one (no earlier batch can resolve the tick: it waits for
    the next wake-up, which costs the input thread no notify and the loop no turn), every
    one, or none; a queue half full wakes it whatever it said.  What does not fit is
    dropped and its count returned."""

    def __init__(self, maxsize: int, wakeup: Wakeup | None = None) -> None:
        self.maxsize = maxsize
        self._readings: deque[Reading] = deque()
        self._lock = threading.Lock()
        self._wakeup = wakeup if wakeup is not None else Wakeup()
        self._woken = False
        self._waiting = False  # the loop waits in ``take`` and readings are to wake it
        self._after = -math.inf  # … those of a time after this
        self._lacking: Collection[int] = ()  # … once each of these INS has one
        self._newest: dict[int, float] = {}  # by INS, the latest time of the readings waiting
        self.taken_newest: dict[int, float] = {}  # the same of those the last ``take`` gave

    def put(self, batch: Sequence[Reading]) -> list[Reading]:
        """Add ``batch``; the readings that did not fit (the newest)."""
        newest: dict[int, float] = {}
        for reading in batch:
            if reading.time > newest.get(reading.ins, -math.inf):
                newest[reading.ins] = reading.time
        with self._lock:
            room = self.maxsize - len(self._readings)
            self._readings.extend(batch[:room] if room < len(batch) else batch)
            held = self._newest  # over a full queue too, which wakes it anyway
            for j, t in newest.items():
                if t > held.get(j, -math.inf):
                    held[j] = t
            notify = (self._waiting and self._wanted()) or 2 * len(self._readings) >= self.maxsize
            if notify:
                self._waiting = False
        if notify:
            self._wakeup.set()
        return list(batch[max(room, 0) :]) if room < len(batch) else []

    def _wanted(self) -> bool:
        """The readings waiting are some after ``_after``, one of each INS lacking among them."""
        after, held = self._after, self._newest
        return any(t > after for t in held.values()) and all(
            held.get(j, -math.inf) > after for j in self._lacking
        )

    def take(
        self, timeout: float, wake: bool = True, after: float = -math.inf, lacking: Collection[int] = ()
    ) -> list[Reading]:
        """Everything waiting, after waiting up to ``timeout`` for readings of a time after
        ``after``, one of each INS ``lacking`` among them (for none when ``wake`` is false),
        a ``wake`` or a signal (maybe nothing)."""
        with self._lock:
            held = len(self._readings)
            self._after, self._lacking = after, lacking
            wanted = wake and self._wanted()  # what would wake it is waiting already
            sleep = not self._woken and not wanted and 2 * held < self.maxsize and timeout > 0
            self._waiting = sleep and wake
        if sleep:  # a put or a wake from now on finds the byte it writes waiting for this
            self._wakeup.wait(timeout)
        with self._lock:
            self._waiting = False
            self._woken = False
            self._wakeup.clear()
            taken = list(self._readings)
            self._readings.clear()
            self.taken_newest, self._newest = self._newest, {}
        return taken

    def wake(self) -> None:
        """Let the loop's ``take`` return now (an acknowledgement came in); never from a signal
        handler, which could run while its own thread holds the lock."""
        with self._lock:
            self._woken = True
        self._wakeup.set()

    def qsize(self) -> int:
        return len(self._readings)


class LineLoad:
    """The characters per second one serial output is given, measured on what is emitted
    (every sentence kind, ticks and fusion epochs), against what its baud rate carries (8N1:
    ten bits a character).  One warning per output when the line cannot keep up on average:
    bursts within that are what the output's queue is for."""

    def __init__(self, output: Output, interval: float) -> None:
        self.output = output
        self.capacity = float(output.config.options["baudrate"]) / 10.0
        self.span = LOAD_SPAN_TICKS * interval
        self.first: float | None = None
        self.chars = 0
        self.warned = False

    def add(self, tick: float, sentences: list[Sentence]) -> str | None:
        """Count one result's text; the warning text, once, when the line is too slow."""
        if self.first is None:
            self.first = tick  # the text of the first result opens the span, it is not in it
            return None
        self.chars += sum(len(s.text) for s in sentences if self.output.accepts(s))
        elapsed = tick - self.first
        if self.warned or elapsed < self.span:
            return None
        need = self.chars / elapsed
        if need <= self.capacity:
            return None
        self.warned = True
        cfg = self.output.config
        return (
            f"{self.output.name}: {cfg.options['baudrate']} baud carries {self.capacity:.0f} characters/s,"
            f" the configured sentences ({', '.join(cfg.sentences)}) need {need:.0f}: the line is too slow"
            " for the configured sentences and rate; sentences will be dropped (raise the baud rate"
            " or the interval, or choose fewer sentences)"
        )


def _pipeline_settings(config: Config) -> tuple[object, ...]:
    """What the pipeline is built from: equal settings keep the pipeline on reload."""
    ins = tuple((e.name, e.apriori) for e in config.ins)
    return (
        config.sampling,
        config.estimator,
        config.emitter,
        config.fusion,
        config.integrity,
        config.alerts,
        ins,
    )


class Daemon:
    def __init__(
        self,
        config: Config,
        outputs: list[Output] | None = None,
        notifier: Notifier | None = None,
        input_queue: int = INPUT_QUEUE,
    ) -> None:
        self.config = config
        self.clock = LiveClock()
        self.notifier = notifier if notifier is not None else Notifier.from_env()
        self._wakeup = Wakeup()  # the loop's, for its life (each generation's queue wakes it)
        self.stop = StopEvent(self._wakeup)
        self.on_tick: list[Callable[[TickResult], None]] = []
        self.on_loop: list[Callable[[], None]] = []
        self.keeper = StateKeeper(config)
        self.status_file = _status_file(config)
        self.phase = "starting"  # "running" from the first tick, "stopped" at the end (the status file)
        self.restored = 0  # samples restored from the state database at the last (re)start
        self.first_tick: float | None = None  # the tick scheduled at the last (re)start
        self.input_queue = input_queue
        self.input_drops: Counter[int] = Counter()  # readings dropped on a full input queue, by INS
        self._drops_lock = threading.Lock()
        self._drop_logged_at: float | None = None
        self._reload_requested = False
        self._started = False
        self._loads: list[LineLoad] = []
        self._signal_wakeup = False  # signals write to it (``install_signal_handlers``)
        self._build(config, outputs)

    def _build(
        self,
        config: Config,
        outputs: list[Output] | None = None,
        sources: list[Source] | None = None,
        pipeline: Pipeline | None = None,
    ) -> None:
        """Pipeline, sources, outputs and queue of one configuration (nothing opened yet)."""
        self.pipeline = pipeline if pipeline is not None else Pipeline(config)
        self.sources: list[Source] = sources if sources is not None else open_sources(config.ins)
        self.outputs = outputs if outputs is not None else make_outputs(config.outputs)
        self.readings = InputQueue(self.input_queue, self._wakeup)
        self.ack_input = make_ack_input(config.alerts)  # ACK/ACN from outside, or None
        self.acks: queue.SimpleQueue[str] = queue.SimpleQueue()
        self._io_stop = threading.Event()  # stops this generation's input threads (reload)
        self._threads: list[threading.Thread] = []
        self._ports: SelectLoop | None = None  # the serial ports' select loop, once started

    @property
    def state(self) -> StateStore | None:
        """The open state store, or None (disabled, or not usable now: see ``keeper.problem``)."""
        return self.keeper.store

    @property
    def state_failures(self) -> int:
        return self.keeper.failures

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        """Open the state store (and restore the window), start outputs and inputs, schedule the
        first tick, and say so in the status file.  A state store that cannot be opened is
        tried again from the loop; nothing here stops the service for it."""
        if self.keeper.open():
            self._restore(self.pipeline)
        self._start_io()
        self._schedule()
        self._started = True
        self._write_status()

    def snapshot(self) -> dict[str, Any]:
        """Everything ``trinav status`` prints, as plain JSON values (the status file)."""
        config, pipeline = self.config, self.pipeline
        mono = time.monotonic()
        last = pipeline.last
        by_ins: dict[int, Any] = {}
        for src in self.sources:
            for j in src.ins:
                by_ins[j] = src
        ins = []
        for j, entry in enumerate(config.ins):
            source = by_ins.get(j)
            reading = pipeline.last_reading[j]
            ix = last.indices[j] if last is not None and j < len(last.indices) else None
            mark = last.marks[j] if last is not None and j < len(getattr(last, "marks", ())) else None
            row: dict[str, Any] = {
                "index": j + 1,
                "name": entry.name,
                "port": entry.options.get("port") or entry.options.get("channel"),
                "connected": bool(source.connected) if source is not None else None,
                "last_reading_age_s": json_number(mono - reading.received) if reading is not None else None,
                "valid": ix.valid if ix is not None else None,
                "status": status_letter(ix, mark) if ix is not None else None,  # as in $PTNVA
                "integrity": mark,
                "n": ix.n if ix is not None else 0,
                "rmse": channel_values(ix, "rmse") if ix is not None else None,
                "kurtosis": channel_values(ix, "kurtosis") if ix is not None else None,
                "limiting_error": channel_values(ix, "limiting_error") if ix is not None else None,
                "correlation": json_number(ix.correlation) if ix is not None else None,
                "apriori": dict(zip(CHANNELS, (json_number(v) for v in pipeline.apriori[j]), strict=True)),
                # a source shared by several INS (one CAN bus) reports its rejects on each of them
                "rejects": source.rejects.snapshot() if source is not None else {},
            }
            ins.append(row)
        state = self.state
        return {
            "format": FORMAT,
            "written": time.time(),
            "pid": os.getpid(),
            "phase": self.phase,  # starting (no tick yet), running, stopped
            "config": config.path,
            "interval": config.sampling.interval,
            "probability": config.estimator.probability,
            "first_tick": self.first_tick,
            "last_tick": last.tick if last is not None else None,
            "skipped_ticks": pipeline.sampler.skipped_ticks,
            "input": {
                "queue": self.input_queue,
                "waiting": self.readings.qsize(),
                "dropped": {config.ins[j].name: n for j, n in sorted(self.input_drops.items())},
            },
            "state": {
                "path": str(state.path) if state is not None else None,
                "problem": self.keeper.problem,  # why it is not persisting now (retried with backoff)
                "restored_samples": self.restored,
                "ticks_written": state.ticks_written if state is not None else 0,
                "mean_write_ms": (
                    json_number(1000.0 * state.write_seconds / state.ticks_written)
                    if state and state.ticks_written
                    else None
                ),
                "failures": self.state_failures,
            },
            "ins": ins,
            "rejects": self.rejects(),
            "outputs": [
                {
                    "name": out.name,
                    "sent": out.counts.get("sent", 0),
                    "dropped": out.counts.get("dropped", 0),  # whole sentences, never part of one
                    "dropped_by_reason": dict(out.drops),
                    **({"discarded_received": out.discarded} if isinstance(out, UdpOutput) else {}),
                }
                for out in self.outputs
            ],
            "alerts": alert_rows(pipeline.alerts),
            "status_line": self.status_line(),
        }

    def _write_status(self) -> None:
        write_status(self.status_file, self.snapshot)

    def _state_retry(self) -> None:
        """The loop's turn to retry the state store; before the first tick the window is
        restored from it, after that the ticks since wait in the keeper's backlog."""
        if self.keeper.open() and self.pipeline.last is None and not self.keeper.backlog:
            self._restore(self.pipeline)

    def _restore(self, pipeline: Pipeline) -> None:
        if self.state is None:
            return
        now = self.clock.now()
        try:
            self.restored = self.state.restore(pipeline, now)
        except sqlite3.Error as err:  # an I/O error reading: run on, the ticks still get written
            log.error("state: cannot restore from %s (%s); the window starts empty", self.state.path, err)
            self.restored = 0
            return
        if self.restored:
            log.info("state: %d samples restored from %s", self.restored, self.state.path)

    def _schedule(self) -> None:
        # The first tick leaves the inputs max_age to deliver a reading before it (ports are
        # opened as this runs), so that a restart's first tick is not V for want of data; and
        # it never repeats a stored tick (a restart within one interval).
        start = self.clock.now() + self.config.sampling.max_age
        try:
            last = self.state.last_tick() if self.state is not None else None
        except sqlite3.Error as err:
            log.warning("state: cannot read the last tick (%s)", err)
            last = None
        if last is not None and start < last <= start + self.config.sampling.interval:
            start = last
        self.pipeline.sampler.start(start)
        self.first_tick = self.pipeline.sampler.next_tick
        if self.pipeline.epochs is not None:
            self.pipeline.epochs.start(start)

    def _start_io(self) -> None:
        interval = self.config.sampling.interval
        self._loads = [
            LineLoad(out, interval)
            for out in self.outputs
            if out.config.driver == "serial" and out.config.options.get("baudrate")
        ]
        for out in self.outputs:
            out.start()
        batches = self._sink(self.readings)

        def one(reading: Reading) -> None:
            batches((reading,))

        # the serial ports in one select loop; a CAN bus or a port URL on a thread of its own,
        # blocking in its library's receive (python-can's recv, pyserial's URL handlers)
        ports = [src for src in self.sources if src.selectable]
        if ports:
            self._ports = SelectLoop(ports)
            self._thread("ports", self._ports.run, batches)
        for src in self.sources:
            if not src.selectable:
                self._thread(src.name, src.run, one)
        # READY only once every input has tried its first open: pyserial drops what arrived
        # before the open, so a port opened after READY loses the first sentences (a device
        # that is absent has tried, and does not hold READY back)
        wait_first_opens(self.sources, FIRST_OPEN_WAIT)
        if self.ack_input is not None:
            acks, readings = self.acks, self.readings

            def acknowledge(line: str) -> None:  # the alert's new state goes out at once
                acks.put(line)
                readings.wake()

            self._thread(self.ack_input.name, self.ack_input.run_lines, acknowledge)

    def _thread(
        self,
        name: str,
        body: Callable[[Callable[..., None], threading.Event], None],
        sink: Callable[..., None],
    ) -> None:
        t = threading.Thread(target=body, args=(sink, self._io_stop), name=f"input:{name}", daemon=True)
        t.start()
        self._threads.append(t)

    def _sink(self, readings: InputQueue) -> BatchSink:
        """What the input threads hand readings to: never blocks; a full queue drops the newest."""

        def put(batch: Sequence[Reading]) -> None:
            dropped = readings.put(batch)
            if not dropped:
                return
            with self._drops_lock:
                self.input_drops.update(reading.ins for reading in dropped)
                now = time.monotonic()
                if self._drop_logged_at is not None and now - self._drop_logged_at < DROP_LOG_INTERVAL:
                    return
                self._drop_logged_at = now
                total = sum(self.input_drops.values())
            log.warning(
                "the loop is behind the inputs: %d readings wait; dropping new ones (%d so far)",
                readings.qsize(),
                total,
            )

        return put

    def _stop_io(self) -> None:
        self._io_stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        for src in self.sources:
            src.shutdown()
        if self.ack_input is not None:
            self.ack_input.shutdown()
        for out in self.outputs:
            out.shutdown()

    def install_signal_handlers(self) -> None:
        def stop(signum: int, frame: FrameType | None) -> None:
            log.info("signal %s: stopping", signal.Signals(signum).name)
            self.stop.set_by_signal()

        def hangup(signum: int, frame: FrameType | None) -> None:
            self._reload_requested = True  # done by the loop, between ticks

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGHUP, hangup)
        # the signal's byte ends the loop's wait: a stop or a reload is seen at once
        signal.set_wakeup_fd(self._wakeup.write_fd, warn_on_full_buffer=False)
        self._signal_wakeup = True

    def run_forever(self) -> None:
        """The loop: readings in, ticks out, until ``stop`` is set."""
        clock = self.clock
        watchdog = self.notifier.watchdog_interval()
        last_ping = time.monotonic()
        if watchdog is not None:
            self.notifier.watchdog()
        pending: list[Reading] = []  # observed by the clock, not yet in the pipeline
        added = time.monotonic()
        wait, after, lacking = 0.0, -math.inf, frozenset[int]()
        newest: dict[int, float] = {}  # by INS, the latest time of every reading taken
        last_arrival, previous = -math.inf, (math.nan, math.nan)
        while not self.stop.is_set():
            readings, pipeline = self.readings, self.pipeline  # both change on reload
            arrived = readings.take(wait, True, after, lacking)
            for j, t in readings.taken_newest.items():
                if t > newest.get(j, -math.inf):
                    newest[j] = t
            for reading in arrived:
                clock.observe(reading)
            pending += arrived
            now, at = clock.now(), time.monotonic()
            if arrived:
                last_arrival = at
            # a first reading, a step of an INS clock, a replay faster than real time: every
            # reading can move the clock, so each wakes the loop as it comes
            steady = (
                abs((now - previous[0]) - (at - previous[1])) <= STEADY_DRIFT and at - last_arrival <= SETTLE
            )
            previous = (now, at)
            stepped = clock.stepped_back()
            due = pipeline.next_due()
            if (
                stepped
                or due is None
                or now >= due
                or len(pending) >= PENDING_MAX
                or time.monotonic() - added >= DRAIN_PERIOD
            ):
                # Readings go into the pipeline as one block when a tick or an epoch can be
                # due: before that ``advance`` gives nothing whatever they are, and a numpy
                # block costs about the same for 3 readings as for 200 (0.3 ms for both
                # samplers), where the loop wakes for every epoch of every INS (60 a second).
                if pending:
                    pipeline.add_block(ReadingBlock.of(pending))
                    pending = []
                added = time.monotonic()
                if stepped:
                    log.warning("the INS clock stepped back; restarting the tick schedule")
                    pipeline.sampler.reset_schedule(now)
                for result in pipeline.advance(now):
                    self._tick(result)
            if self.keeper.due(time.monotonic()):
                self._state_retry()
            while not self.acks.empty():
                self._acknowledge(self.acks.get_nowait(), now)
            if watchdog is not None and time.monotonic() - last_ping >= watchdog:
                self.notifier.watchdog()
                last_ping = time.monotonic()
            if self._reload_requested:
                self._reload_requested = False
                self.reload()
            for loop_hook in self.on_loop:
                loop_hook()
            due = pipeline.next_due()
            max_age = pipeline.config.sampling.max_age
            wait, after = self._wait(
                due, now, at, max_age, added if pending else None, last_ping, watchdog, self.keeper.retry_at
            )
            if not steady:
                after = -math.inf
            # the INS with nothing after the tick yet: a batch without a reading of each cannot resolve it
            lacking = frozenset(
                j
                for j in range(len(self.config.ins))
                if after > -math.inf and newest.get(j, -math.inf) <= after
            )
            if self._ports is not None:
                # what the ports give before the next tick is decoded when it is due, in one go
                self._ports.decode_at = 0.0 if due is None or after == -math.inf else at + (due - now)

    @staticmethod
    def _wait(
        due: float | None,
        now: float,
        at: float,
        max_age: float,
        added: float | None,
        last_ping: float,
        watchdog: float | None,
        retry_at: float | None = None,
    ) -> tuple[float, float]:
        """How long the loop may wait before something is due, and the data time after which
        a reading wakes it before that.  Only a reading after the tick due (the data's clock
        ``now`` was read at monotonic ``at`` and runs at the monotonic rate) can resolve it, so
        earlier ones wait for that reading, and the clock past the tick by ``max_age``
        resolves it whatever came: the wait ends then, or after IDLE_WAIT while the tick is
        further away.  The drain of readings held back (before the tick), the watchdog's
        ping and the state store's retry (monotonic ``retry_at``) are due too."""
        mono = time.monotonic()
        if due is None:
            wait, after, ahead = IDLE_WAIT, -math.inf, math.inf
        else:
            ahead = due - now - (mono - at)  # until the tick
            wait, after = (IDLE_WAIT if ahead > IDLE_WAIT else ahead + max_age), due
        if added is not None and added + DRAIN_PERIOD - mono < ahead:
            wait = min(wait, added + DRAIN_PERIOD - mono)
        if watchdog is not None:
            wait = min(wait, last_ping + watchdog - mono)
        if retry_at is not None:
            wait = min(wait, retry_at - mono)
        return max(wait, 0.0), after

    def _tick(self, result: Result) -> None:
        if result.sentences:
            for out in self.outputs:
                out.send(result.sentences)
        for line_load in self._loads:
            warning = line_load.add(result.tick, result.sentences)
            if warning:
                log.warning("%s", warning)
        if not isinstance(result, TickResult):
            return  # a fusion epoch: sentences only, no sample to persist
        # never raises: state never stops the data; the alerts' states go with the tick
        self.keeper.save(result.sample, self.pipeline.apriori, self.pipeline.alerts.snapshot())
        self.phase = "running"
        self._write_status()
        if self.notifier.enabled:  # the line is built only for a service manager that listens
            self.notifier.status(self.status_line())
        for hook in self.on_tick:
            hook(result)

    def _acknowledge(self, line: str, now: float) -> None:
        """An ACK/ACN line: the alert in its new state goes out at once."""
        kinds = self.pipeline.kinds
        changed = self.pipeline.alerts.acknowledge(line, now)
        if changed:
            # persisted and in the status file before the new state goes out: whoever sees
            # the acknowledged ALR/ALF finds trinav status (and a restart) saying so too
            self.keeper.save_alerts(self.pipeline.alerts.snapshot())
            self._write_status()
        sentences = [Sentence(k, text, now) for k, text in changed if k in kinds]
        if sentences:
            for out in self.outputs:
                out.send(sentences)

    # --- reload -------------------------------------------------------------------------------
    def reload(self) -> bool:
        """Re-read the configuration file; True if the new one is in force."""
        self.notifier.reloading()
        try:
            try:
                new = load(self.config.path)
            except ConfigError as err:
                log.error("reload: %s; still running with the previous configuration", err)
                return False
            return self._apply(new)
        finally:
            self.notifier.ready()

    def _apply(self, new: Config) -> bool:
        keep_pipeline = _pipeline_settings(new) == _pipeline_settings(self.config)
        try:  # everything that can fail, before anything of the running configuration stops
            sources = open_sources(new.ins)
            outputs = make_outputs(new.outputs)
            pipeline = self.pipeline if keep_pipeline else Pipeline(new)
        except Exception as err:  # e.g. a driver whose library is missing
            log.error(
                "reload: %s cannot be set up (%s); still running with the previous configuration",
                new.path,
                err,
            )
            return False
        self._stop_io()
        if state_path(new) != self.keeper.path:
            self.keeper.close()
            self.keeper = StateKeeper(new)
            self.keeper.open()
        else:
            self.keeper.names = [e.name for e in new.ins]
            self.keeper.keep = keep_seconds(new)
            if self.state is not None:
                self.state.names = list(self.keeper.names)
                self.state.keep = self.keeper.keep
        self.config = new
        self.status_file = _status_file(new)
        if keep_pipeline:
            pipeline.config = new
            pipeline.select({k for o in new.outputs for k in o.sentences} or SENTENCE_KINDS)
        self._build(new, outputs, sources, pipeline)
        if keep_pipeline:
            how = "estimator and window kept"
        else:
            self._restore(self.pipeline)
            self._schedule()
            how = (
                f"pipeline settings changed: estimator rebuilt from {self.restored} stored samples"
                if self.state is not None
                else "pipeline settings changed: estimator restarted empty (no state persistence now)"
            )
        self._start_io()
        log.warning(
            "reload: %s reloaded in-process, not restarted: %d inputs and %d outputs reopened; %s",
            new.path,
            len(self.sources),
            len(self.outputs),
            how,
        )
        return True

    def shutdown(self) -> None:
        """Safe to call twice.  The status file's last word is "stopped", with the final counts."""
        self.stop.set()
        self._stop_io()
        if self._started:
            self.phase = "stopped"
            self._write_status()
        self.keeper.close()
        self.notifier.close()
        if self._signal_wakeup:
            signal.set_wakeup_fd(-1)
            self._signal_wakeup = False
        self._wakeup.close()

    # --- what the status shows ------------------------------------------------------------------
    def rejects(self) -> dict[str, int]:
        total: dict[str, int] = {}
        for src in self.sources:
            for reason, count in src.rejects.snapshot().items():
                total[reason] = total.get(reason, 0) + count
        for reason, count in self.pipeline.alerts.rejects.items():  # refused ACK/ACN lines
            total[f"ack: {reason}"] = count
        return total

    def status_line(self) -> str:
        """STATUS=: INS valid, last tick, rejects by reason (the largest first)."""
        last = self.pipeline.last
        n = len(self.config.ins)
        marks = list(last.marks) if last is not None and last.marks else [None] * n
        valid = (
            sum(1 for ix, m in zip(last.indices, marks, strict=False) if ix.valid and m != INVALID)
            if last
            else 0
        )
        rejects = {k: v for k, v in self.rejects().items() if k != "comment" and v}
        total = sum(rejects.values())
        text = f"{valid}/{n} INS valid, last tick {_utc(last.tick if last else None)}, {total} rejected lines"
        if rejects:
            top = sorted(rejects.items(), key=lambda kv: -kv[1])[:3]
            text += " (" + ", ".join(f"{k} {v}" for k, v in top) + ")"
        dropped = sum(out.counts.get("dropped", 0) for out in self.outputs)
        if dropped:
            text += f", {dropped} sentences dropped"
        readings_dropped = sum(self.input_drops.values())
        if readings_dropped:
            text += f", {readings_dropped} readings dropped (loop behind)"
        if self.keeper.enabled and self.state is None:
            text += ", state not persisted"
        return text


def _status_file(config: Config) -> Path | None:
    """The status file; None (quietly) with persistence disabled and no default directory to
    write.  A directory that cannot be written now is tried at every tick (one warning)."""
    path = status_path(config)
    if state_path(config) is not None or writable_dir(path.parent):
        return path
    log.info("no status file (%s is not a writable directory)", path.parent)
    return None


def _utc(t: float | None) -> str:
    if t is None:
        return "none"
    centiseconds = round(t * 100)
    return time.strftime("%H:%M:%S", time.gmtime(centiseconds // 100)) + f".{centiseconds % 100:02d}Z"


def run(config: Config) -> int:
    daemon = Daemon(config)
    daemon.install_signal_handlers()
    daemon.start()
    daemon.notifier.ready()
    log.info(
        "running: %d INS, interval %g s, window %g s, %d outputs, state %s",
        len(config.ins),
        config.sampling.interval,
        config.sampling.window,
        len(daemon.outputs),
        daemon.state.path
        if daemon.state is not None
        else ("not persisted now, tried again" if daemon.keeper.enabled else "not persisted"),
    )
    try:
        daemon.run_forever()
    finally:
        daemon.notifier.stopping()
        daemon.shutdown()
    return 0
